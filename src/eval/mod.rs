//! Evaluation: the QD archive and score (Eq. 35). Rollouts and sweeps come with issue 6.

pub mod archive;

pub use archive::{Added, Archive};
