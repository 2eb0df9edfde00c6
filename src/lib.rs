//! dldl-lab: Discovery and Learning of Diverse Locomotion, in one Rust tool.
//!
//! The pipeline runs left to right and no module imports one to its right:
//! `robot -> sim -> control -> data -> learn -> eval -> viz -> lab / cli`.

pub mod cli;
pub mod control;
pub mod data;
pub mod eval;
pub mod fsutil;
pub mod interrupt;
pub mod lab;
pub mod learn;
pub mod progress;
pub mod robot;
pub mod sim;
pub mod viz;
