//! Controllers that turn the simulated state into joint targets.

pub mod stand;
pub mod check;
pub mod episode;
pub mod navigate;
pub mod poe;
pub mod statics;
pub mod walk;

pub use stand::{BalanceInfo, StandController};
