//! The dataset's message types, protobuf-encoded, with their schema built in code
//! (a FileDescriptorSet) so the MCAP file carries it and `mcap info`, Python's
//! `mcap-protobuf-support` and Foxglove can decode it without our sources.
//!
//! Protobuf rather than JSON: a transition of ~170 floats is ~0.7 kB packed
//! instead of ~4 kB of text, and decodes without number parsing.

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

pub const PACKAGE: &str = "dldl";
pub const TRANSITION: &str = "dldl.Transition";
pub const EPISODE: &str = "dldl.Episode";

/// One control step: (s, a, r, s', done) plus the base state for analysis.
#[derive(Clone, PartialEq, Message)]
pub struct Transition {
    #[prost(uint32, tag = "1")]
    pub episode: u32,
    #[prost(uint32, tag = "2")]
    pub step: u32,
    #[prost(float, repeated, tag = "3")]
    pub obs: Vec<f32>,
    #[prost(float, repeated, tag = "4")]
    pub action: Vec<f32>,
    #[prost(float, tag = "5")]
    pub reward: f32,
    #[prost(float, repeated, tag = "6")]
    pub next_obs: Vec<f32>,
    /// The episode ended after this step (terminated or truncated).
    #[prost(bool, tag = "7")]
    pub done: bool,
    /// Ended by failure (fall, contact), not by the time limit.
    #[prost(bool, tag = "8")]
    pub terminated: bool,
    /// World base pose: x, y, z, qx, qy, qz, qw.
    #[prost(float, repeated, tag = "9")]
    pub base_pose: Vec<f32>,
    /// World base velocity: vx, vy, vz, wx, wy, wz.
    #[prost(float, repeated, tag = "10")]
    pub base_velocity: Vec<f32>,
}

/// One episode's description. Style parameters are for analysis; training never reads them.
#[derive(Clone, PartialEq, Message)]
pub struct Episode {
    #[prost(uint32, tag = "1")]
    pub episode: u32,
    #[prost(string, tag = "2")]
    pub robot: String,
    #[prost(string, tag = "3")]
    pub task: String,
    #[prost(uint64, tag = "4")]
    pub seed: u64,
    #[prost(uint32, tag = "5")]
    pub steps: u32,
    /// "time_limit", "fall", "contact", ...
    #[prost(string, tag = "6")]
    pub termination: String,
    #[prost(string, repeated, tag = "7")]
    pub style_names: Vec<String>,
    #[prost(double, repeated, tag = "8")]
    pub style_values: Vec<f64>,
}

/// The termination of an imported log's one episode: it ends where the log does.
pub const LOG_END: &str = "log_end";

/// Whether an episode with this termination ran its whole length: to the time limit
/// (no fall, no contact), or to the end of an imported log.
pub fn ran_its_length(termination: &str) -> bool {
    termination == crate::control::episode::Ending::TimeLimit.label() || termination == LOG_END
}

impl Episode {
    /// [`ran_its_length`] for this episode.
    pub fn ran_its_length(&self) -> bool {
        ran_its_length(&self.termination)
    }
}

fn field(name: &str, number: i32, ty: Type, repeated: bool) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(if repeated { Label::Repeated } else { Label::Optional } as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.to_string()),
        ..Default::default()
    }
}

/// The serialized FileDescriptorSet of both messages (MCAP schema encoding "protobuf").
pub fn descriptor_set() -> Vec<u8> {
    let transition = DescriptorProto {
        name: Some("Transition".into()),
        field: vec![
            field("episode", 1, Type::Uint32, false),
            field("step", 2, Type::Uint32, false),
            field("obs", 3, Type::Float, true),
            field("action", 4, Type::Float, true),
            field("reward", 5, Type::Float, false),
            field("next_obs", 6, Type::Float, true),
            field("done", 7, Type::Bool, false),
            field("terminated", 8, Type::Bool, false),
            field("base_pose", 9, Type::Float, true),
            field("base_velocity", 10, Type::Float, true),
        ],
        ..Default::default()
    };
    let episode = DescriptorProto {
        name: Some("Episode".into()),
        field: vec![
            field("episode", 1, Type::Uint32, false),
            field("robot", 2, Type::String, false),
            field("task", 3, Type::String, false),
            field("seed", 4, Type::Uint64, false),
            field("steps", 5, Type::Uint32, false),
            field("termination", 6, Type::String, false),
            field("style_names", 7, Type::String, true),
            field("style_values", 8, Type::Double, true),
        ],
        ..Default::default()
    };
    let file = FileDescriptorProto {
        name: Some("dldl.proto".into()),
        package: Some(PACKAGE.into()),
        message_type: vec![transition, episode],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::episode::Ending;

    #[test]
    fn an_episode_ran_its_length_at_the_time_limit_or_the_logs_end_only() {
        assert!(ran_its_length(Ending::TimeLimit.label()) && ran_its_length(LOG_END));
        assert!(!ran_its_length(Ending::Contact.label()) && !ran_its_length("fall") && !ran_its_length(""));
    }
}
