//! Offline datasets: transitions and episode descriptions in MCAP files.

pub mod collect;
pub mod mcap_read;
pub mod messages;
pub mod ros2;
pub mod store;

pub use messages::{Episode, Transition};
pub use store::{read, Dataset, DatasetWriter, Layout, Physics, Stats};
