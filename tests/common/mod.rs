//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use dldl::data::collect::layout;
use dldl::learn::checkpoint::{self, Checkpoint};
use dldl::learn::data::Normalizer;
use dldl::learn::trainer::{Dims, Dldl};
use dldl::learn::TrainConfig;
use dldl::robot::Robot;
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};

pub fn walking_g1() -> Arc<Robot> {
    Arc::new(Robot::by_name("g1").unwrap().for_walking())
}

/// An untrained policy with tiny networks for the G1's layout, read back from a checkpoint.
pub fn tiny_checkpoint(robot: &Robot, dir: &Path) -> Checkpoint {
    let layout = layout(robot, "open", &Default::default());
    let set: Vec<String> = ["latent_dim=2", "policy_hidden=16", "critic_hidden=8", "posterior_hidden=8", "likelihood_hidden=8"].iter().map(|s| s.to_string()).collect();
    let config = TrainConfig::load(None, &set).unwrap();
    let dims = Dims { state: layout.obs_names.len(), action: layout.action_names.len(), latent: 2 };
    let dldl = Dldl::new(config, dims, &dldl::learn::device("cpu").unwrap());
    let norm = Normalizer { mean: vec![0.0; dims.state], std: vec![1.0; dims.state] };
    let path = dir.join("tiny.safetensors");
    checkpoint::save(&dldl, &layout, &norm, &path).unwrap();
    Checkpoint::read(&path).unwrap()
}

/// A latent library of `n` entries beside the tiny checkpoint in `dir` (2-dim latents).
pub fn tiny_library(dir: &Path, n: usize) -> dldl::learn::encode::LatentLibrary {
    use dldl::learn::encode::{EpisodeLatent, LatentLibrary};
    let episodes = (0..n)
        .map(|i| {
            let t = i as f32 / n.max(1) as f32;
            let style = [("body_height".to_string(), 0.6 + 0.05 * i as f64), ("step_length".to_string(), 0.1 + 0.02 * i as f64)].into_iter().collect();
            EpisodeLatent { episode: 10 + i as u32, task: "open".into(), seed: i as u64, steps: 100, termination: "time_limit".into(), style, latent: vec![-0.8 + 1.6 * t, 0.5 - t], latent_std: vec![0.1, 0.1] }
        })
        .collect();
    let lib = LatentLibrary { checkpoint: "tiny.safetensors".into(), dataset: "none".into(), robot: "g1".into(), latent_dim: 2, policy_fit: 0.0, library_fit: None, random_fit: None, data_at_limits: None, policy_id: None, episodes };
    lib.save(&dir.join("tiny.latents.json")).unwrap();
    lib
}

/// The recording store's chunks in `path`, in file order. `whole`: the file must
/// decode to its end (a panic otherwise); else the chunks up to the first message
/// that does not decode, as a viewer loads a file still being written.
fn for_each_chunk(path: &std::path::Path, whole: bool, mut f: impl FnMut(Chunk)) {
    let file = match std::fs::File::open(path) {
        Ok(file) => file,
        Err(e) if whole => panic!("{}: {e}", path.display()),
        Err(_) => return,
    };
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg = match msg {
            Ok(msg) => msg,
            Err(e) if whole => panic!("{}: {e}", path.display()),
            Err(_) => break,
        };
        if let LogMsg::ArrowMsg(store, arrow) = msg {
            if store.kind() == rerun::StoreKind::Recording {
                f(Chunk::from_arrow_msg(&arrow).unwrap());
            }
        }
    }
}

/// Per child frame, its translations in file order.
pub type PosesByFrame = BTreeMap<String, Vec<[f32; 3]>>;

/// The robots' link poses in a recording: per child frame of every `link_poses`
/// entity, the translations it was given in file order (each control step gives each
/// link one); and the transform frame each static entity is drawn in (`CoordinateFrame`).
pub fn frames(path: &std::path::Path) -> (PosesByFrame, BTreeMap<String, String>) {
    use rerun::components::TransformFrameId;
    let (mut poses, mut drawn_in) = (PosesByFrame::new(), BTreeMap::new());
    let child = rerun::Transform3D::descriptor_child_frame().component;
    let translation = rerun::Transform3D::descriptor_translation().component;
    let frame = rerun::CoordinateFrame::descriptor_frame().component;
    for_each_chunk(path, true, |chunk| {
        if !chunk.is_static() && chunk.entity_path().to_string().ends_with("/link_poses") {
            let frames = chunk.iter_component::<TransformFrameId>(child);
            let translations = chunk.iter_slices::<[f32; 3]>(translation);
            for (f, t) in frames.zip(translations) {
                assert_eq!((f.as_slice().len(), t.len()), (1, 1), "one pose into one frame a row");
                poses.entry(f.as_slice()[0].to_string()).or_default().push(t[0]);
            }
        }
        if chunk.is_static() {
            if let Some(f) = chunk.iter_component::<TransformFrameId>(frame).next().and_then(|row| row.as_slice().first().map(|f| f.to_string())) {
                drawn_in.insert(chunk.entity_path().to_string(), f);
            }
        }
    });
    (poses, drawn_in)
}

/// The `timeline` times of `entity`'s rows, in file order, in a recording (one still
/// being written included: up to its first message that does not decode).
pub fn times_of(path: &std::path::Path, entity: &str, timeline: &'static str) -> Vec<i64> {
    let (mut times, name) = (vec![], rerun::TimelineName::from(timeline));
    for_each_chunk(path, false, |chunk| {
        if chunk.entity_path().to_string() == entity {
            if let Some(t) = chunk.timelines().get(&name) {
                times.extend(t.times_raw().iter().copied());
            }
        }
    });
    times
}

/// The events view's texts in a recording (one whole or left by a failed run), in file order.
pub fn event_texts(path: &std::path::Path) -> Vec<String> {
    let (entity, mut texts) = (format!("/{}", dldl::viz::paths::events()), vec![]);
    for_each_chunk(path, false, |chunk| {
        if chunk.entity_path().to_string() == entity {
            texts.extend(chunk.iter_slices::<String>(rerun::TextLog::descriptor_text().component).flatten().map(|t| t.as_str().to_string()));
        }
    });
    texts
}

/// Control steps of robot `name` in a recording still being written: the rows of its
/// `link_poses` entity over its links.
pub fn pose_steps_partial(path: &std::path::Path, name: &str, links: usize) -> usize {
    decode_partial(path).get(&format!("/world/robot/{name}/link_poses")).copied().unwrap_or(0) / links
}

/// Rows per temporal entity in a recording still being written (or left by a killed
/// process): the messages up to the first that does not decode, as a viewer loads it.
pub fn decode_partial(path: &std::path::Path) -> BTreeMap<String, usize> {
    let mut temporal: BTreeMap<String, usize> = BTreeMap::new();
    for_each_chunk(path, false, |chunk| {
        if !chunk.is_static() {
            *temporal.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
        }
    });
    temporal
}

/// `dldl ARGS` in a scratch folder (a default output would land there, not in the
/// checkout), without the environment that points it elsewhere or turns logging off.
pub fn dldl(args: &[&str]) -> std::process::Output {
    let scratch = tempfile::tempdir().unwrap();
    std::process::Command::new(env!("CARGO_BIN_EXE_dldl"))
        .args(args)
        .current_dir(scratch.path())
        .env_remove("DLDL_HOME")
        .env_remove("DLDL_ROBOTS")
        .env_remove("RERUN")
        .output()
        .unwrap()
}

/// The entity paths of a recording's blueprint store (views, their properties).
pub fn blueprint_entities(path: &std::path::Path) -> BTreeSet<String> {
    let mut paths = BTreeSet::new();
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(std::fs::File::open(path).unwrap())) {
        if let LogMsg::ArrowMsg(store, arrow) = msg.unwrap() {
            if store.kind() == rerun::StoreKind::Blueprint {
                paths.insert(Chunk::from_arrow_msg(&arrow).unwrap().entity_path().to_string());
            }
        }
    }
    paths
}

/// How many views a recording's blueprint lays out (its `/view/<id>` entities).
pub fn blueprint_views(path: &std::path::Path) -> usize {
    blueprint_entities(path).iter().filter(|e| e.strip_prefix("/view/").is_some_and(|id| !id.contains('/'))).count()
}

/// Per entity: temporal rows, the static entities, the timelines.
pub fn decode(path: &std::path::Path) -> (BTreeMap<String, usize>, BTreeSet<String>, BTreeSet<String>) {
    let mut temporal: BTreeMap<String, usize> = BTreeMap::new();
    let mut statics: BTreeSet<String> = BTreeSet::new();
    let mut timelines: BTreeSet<String> = BTreeSet::new();
    for_each_chunk(path, true, |chunk| {
        let entity = chunk.entity_path().to_string();
        if chunk.is_static() {
            statics.insert(entity);
        } else {
            *temporal.entry(entity).or_default() += chunk.num_rows();
            timelines.extend(chunk.timelines().keys().map(|t| t.as_str().to_string()));
        }
    });
    (temporal, statics, timelines)
}

/// Rows of one entity from a recording: (step, values) in row order, over all chunks.
pub fn rows_of<S: for<'a> re_viewer::external::re_chunk::ChunkComponentSlicer<Item<'a> = &'a [T]>, T: Copy>(
    path: &std::path::Path,
    entity: &str,
    component: rerun::ComponentIdentifier,
) -> Vec<(i64, Vec<T>)> {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::log::{Chunk, LogMsg};
    let mut rows = vec![];
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(std::fs::File::open(path).unwrap())) {
        if let LogMsg::ArrowMsg(store, arrow) = msg.unwrap() {
            let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
            if store.kind() != rerun::StoreKind::Recording || chunk.entity_path().to_string() != entity || chunk.is_static() {
                continue;
            }
            let steps = chunk.timelines().get(&rerun::TimelineName::from("step")).unwrap().times_raw().to_vec();
            rows.extend(steps.into_iter().zip(chunk.iter_slices::<S>(component).map(|v| v.to_vec())));
        }
    }
    rows
}
