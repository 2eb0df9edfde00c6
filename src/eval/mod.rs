//! Evaluation (Sec. III-C): rollouts of the fused controller, the QD archive and score
//! (Eq. 35), and the Table III sweep over x and c.

pub mod archive;
pub mod evaluate;
pub mod rollout;
pub mod sweep;

pub use archive::{Added, Archive};
pub use rollout::{Execution, Outcome, Rollout, RolloutStep};
