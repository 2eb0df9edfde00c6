//! Datasets as MCAP files: chunked, zstd-compressed, protobuf messages with the
//! schema embedded, a layout metadata record at the start (robot, task, every
//! observation and action component's name) and a statistics record at the end
//! (normalisation). Read back streaming, chunk by chunk, into training arrays.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use mcap::records::{MessageHeader, Metadata, Record};
use prost::Message;
use serde::{Deserialize, Serialize};

use super::mcap_read::{chunk_records, read_top_level, Stop, TopLevel};
use super::messages::{descriptor_set, Episode, Transition, EPISODE, TRANSITION};

pub const FORMAT: &str = "dldl-dataset/1";
/// The fastest control rate a dataset may say it was made at (as `import-ros2` takes).
const MAX_CONTROL_HZ: f64 = 10_000.0;
pub const TRANSITION_TOPIC: &str = "/dldl/transition";
pub const EPISODE_TOPIC: &str = "/dldl/episode";
const LAYOUT_RECORD: &str = "dldl.layout";
/// The largest observation, action or reward (in size) a dataset may hold, as the
/// networks read them: joint angles, rates and base velocities are far below it. A
/// finite 3e38 had trained into a normaliser that no checkpoint reader takes.
pub const MAX_VALUE: f32 = 1e6;
const STATS_RECORD: &str = "dldl.stats";

/// What the numbers in a dataset mean.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub robot: String,
    pub task: String,
    pub control_hz: f64,
    pub obs_names: Vec<String>,
    pub action_names: Vec<String>,
    /// The physics the data was simulated with (`dldl collect`). None for imported
    /// data, and in files written before 2026-12-18 (later), which did not say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physics: Option<Physics>,
}

/// The simulation settings behind a dataset: a policy cloned from it saw these dynamics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Physics {
    /// Physics step (s).
    pub dt: f64,
    /// Solver substeps per physics step.
    pub solver_iterations: usize,
}

impl std::fmt::Display for Physics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.solver_iterations;
        write!(f, "dt {} ms, {n} solver substep{}", self.dt * 1e3, if n == 1 { "" } else { "s" })
    }
}

/// Per-component mean and standard deviation (normalisation statistics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub obs_mean: Vec<f64>,
    pub obs_std: Vec<f64>,
    pub action_mean: Vec<f64>,
    pub action_std: Vec<f64>,
}

impl Physics {
    /// How a run simulating `self` differs from `recorded`, the physics of a dataset
    /// (or of a model's training data), with how to get the recorded one; None when
    /// they agree or it did not say.
    pub fn differs_from(&self, recorded: Option<Physics>) -> Option<String> {
        recorded
            .filter(|p| p != self)
            .map(|p| format!("its data was simulated with {p}, this run simulates {self} (`--iterations` / `--dt` give the data's)"))
    }
}

/// A dataset's chunks: about this many bytes uncompressed.
const CHUNK_BYTES: u64 = 4 << 20;

/// The name the hints offer `dldl dataset salvage` for what a run writing `out` left:
/// not `out` itself, whose writer would start in the `.partial` being salvaged.
pub fn salvaged_name(out: &Path) -> PathBuf {
    crate::fsutil::with_suffix(&out.with_extension(""), "-salvaged.mcap")
}

/// A task's name as a dataset holds it: a word, which `--tasks` lists (comma-separated),
/// scene zones and output names take. An empty one imported was only refused later,
/// by eval, as an empty `--tasks` entry.
pub fn check_task_name(name: &str) -> Result<()> {
    if name.is_empty() || name.chars().any(|c| c.is_whitespace() || c.is_control() || matches!(c, ',' | '/' | '\\')) {
        bail!("task name {name:?} is not a word (no spaces, commas or slashes)");
    }
    Ok(())
}

impl Layout {
    /// A layout a dataset can hold: names for both sides and a control rate. (The task
    /// name is checked where a dataset is written, not here: files written before the
    /// check stay readable.)
    pub fn validate(&self) -> Result<()> {
        if self.obs_names.is_empty() || self.action_names.is_empty() {
            bail!("the layout names {} observation and {} action components; both need at least one", self.obs_names.len(), self.action_names.len());
        }
        if !(self.control_hz.is_finite() && self.control_hz > 0.0) {
            bail!("the layout's control rate {} Hz is not a positive number", self.control_hz);
        }
        if self.control_hz > MAX_CONTROL_HZ {
            bail!("the layout's control rate {} Hz is past {MAX_CONTROL_HZ} Hz", self.control_hz);
        }
        for (kind, names) in [("observation", &self.obs_names), ("action", &self.action_names)] {
            if let Some(k) = (1..names.len()).find(|&k| names[..k].contains(&names[k])) {
                bail!("the layout names {kind} component '{}' twice (#{k})", names[k]);
            }
        }
        if let Some(p) = &self.physics {
            if !(p.dt.is_finite() && (1e-4..=0.02).contains(&p.dt)) {
                bail!("the layout's physics dt {} s is outside [0.1 ms, 20 ms]", p.dt);
            }
            if !crate::robot::config::SOLVER_ITERATIONS.contains(&p.solver_iterations) {
                bail!("the layout's {} solver substeps are outside {:?}", p.solver_iterations, crate::robot::config::SOLVER_ITERATIONS);
            }
        }
        Ok(())
    }

    /// Why `t` does not fit this layout, if it does not.
    fn misfit(&self, t: &Transition) -> Option<String> {
        let (od, ad) = (self.obs_names.len(), self.action_names.len());
        let sizes = [t.obs.len(), t.next_obs.len(), t.action.len(), t.base_pose.len(), t.base_velocity.len()];
        (sizes != [od, od, ad, 7, 6]).then(|| {
            format!(
                "transition {}/{}: sizes {}/{}/{}/{}/{} (obs, next obs, action, base pose, base velocity) do not fit the layout ({od}/{od}/{ad}/7/6)",
                t.episode, t.step, sizes[0], sizes[1], sizes[2], sizes[3], sizes[4]
            )
        })
    }

    /// A dataset made for another robot or observation/action layout is an error.
    pub fn check_matches(&self, expected: &Layout, what: &str) -> Result<()> {
        if self.robot != expected.robot {
            bail!("{what} is for robot '{}', expected '{}'", self.robot, expected.robot);
        }
        for (kind, a, b) in [("observation", &self.obs_names, &expected.obs_names), ("action", &self.action_names, &expected.action_names)] {
            if a != b {
                let first = a.iter().zip(b.iter()).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
                bail!(
                    "{what}: {kind} layout differs ({} vs {} components; first difference at #{first}: {:?} vs {:?})",
                    a.len(),
                    b.len(),
                    a.get(first),
                    b.get(first)
                );
            }
        }
        Ok(())
    }
}

/// Welford's running mean and variance per component.
#[derive(Clone, Debug)]
struct Running {
    n: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl Running {
    fn new(dim: usize) -> Self {
        Self { n: 0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }

    fn push(&mut self, x: &[f32]) {
        self.n += 1;
        for ((m, s), &v) in self.mean.iter_mut().zip(&mut self.m2).zip(x) {
            let v = v as f64;
            let d = v - *m;
            *m += d / self.n as f64;
            *s += d * (v - *m);
        }
    }

    /// Mean and std; a constant component gets std 1 so normalising leaves it at 0.
    fn finish(&self) -> (Vec<f64>, Vec<f64>) {
        let std = self
            .m2
            .iter()
            .map(|s| {
                let sd = if self.n > 1 { (s / (self.n - 1) as f64).sqrt() } else { 0.0 };
                if sd > 1e-6 { sd } else { 1.0 }
            })
            .collect();
        (self.mean.clone(), std)
    }
}

/// An mcap writer given up, not dropped, once a write to it fails: mcap 0.25 leaves its
/// inner writer unset when starting a chunk fails (a disk with no byte left, where the
/// chunk's first seek flushes the buffer), and its drop then panicked finishing the
/// file. The file itself went with the failed write, or is closed at exit.
struct McapOut<W: std::io::Write + std::io::Seek>(Option<mcap::Writer<W>>);

impl<W: std::io::Write + std::io::Seek> McapOut<W> {
    /// `f` on the writer, errors naming `partial`; after one, every call fails.
    fn with<T>(&mut self, partial: &Path, f: impl FnOnce(&mut mcap::Writer<W>) -> mcap::McapResult<T>) -> Result<T> {
        let Some(w) = self.0.as_mut() else { bail!("cannot write {}: an earlier write to it failed", partial.display()) };
        f(w).inspect_err(|_| std::mem::forget(self.0.take())).with_context(|| format!("cannot write {}", partial.display()))
    }

    /// The stream under the writer, finished first.
    fn finish(mut self, partial: &Path) -> Result<W> {
        self.with(partial, |w| w.finish())?;
        Ok(self.0.take().context("the finished writer is there")?.into_inner())
    }
}

pub struct DatasetWriter {
    writer: McapOut<BufWriter<File>>,
    path: PathBuf,
    partial: PathBuf,
    layout: Layout,
    transition_channel: u16,
    episode_channel: u16,
    sequence: u32,
    transitions: u64,
    /// The episodes written: each once (`read` refuses a second record).
    written: std::collections::BTreeSet<u32>,
    obs_stats: Running,
    action_stats: Running,
}

impl DatasetWriter {
    /// Writes to `PATH.partial`; [`DatasetWriter::finish`] renames it to `path`.
    pub fn create(path: &Path, layout: Layout) -> Result<Self> {
        Self::with_chunk_size(path, layout, CHUNK_BYTES)
    }

    /// As [`DatasetWriter::create`], with chunks of about `chunk_bytes` uncompressed.
    pub fn with_chunk_size(path: &Path, layout: Layout, chunk_bytes: u64) -> Result<Self> {
        check_task_name(&layout.task).context("the layout's task").with_context(|| format!("cannot write dataset {}", path.display()))?;
        Self::any_task(path, layout, chunk_bytes)
    }

    /// [`Self::with_chunk_size`] without the task-name check: salvage copies a dataset
    /// as it was written, an older file's task name included.
    fn any_task(path: &Path, layout: Layout, chunk_bytes: u64) -> Result<Self> {
        layout.validate().with_context(|| format!("cannot write dataset {}", path.display()))?;
        crate::fsutil::create_parent(path)?;
        crate::fsutil::check_not_folder(path)?;
        let partial = crate::fsutil::with_suffix(path, ".partial");
        // Locked before it is emptied; one an interrupted or killed run left holds its
        // episodes, which are not thrown away unasked.
        let file = crate::fsutil::lock_partial(&partial, "run")?;
        let left = file.metadata().map_or(0, |m| m.len());
        // One that holds our layout and no message (a run stopped before its first
        // episode, a failed one: the mcap writer's drop still writes its header) holds
        // nothing to keep; one with messages, or one that is not a dataset of ours, is
        // not ours to empty.
        if left > 0 {
            match leftover(&partial)? {
                Leftover::Empty => log::warn!("{}: a leftover of {left} bytes with our layout and no complete chunk of episodes (a run stopped before its first, or cut inside it), taken over", partial.display()),
                Leftover::Messages => bail!(
                    "{} holds {left} bytes an interrupted run left: `dldl dataset salvage {} --out {}` makes a dataset of its whole episodes; remove it to start again",
                    partial.display(),
                    partial.display(),
                    salvaged_name(path).display()
                ),
                Leftover::Foreign(why) => bail!("{} is in the way ({left} bytes that do not read as a dataset of this tool's: {why}); remove it to start again", partial.display()),
            }
        }
        file.set_len(0).with_context(|| format!("cannot empty {}", partial.display()))?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(chunk_bytes))
            .profile("")
            .library(concat!("dldl-lab ", env!("CARGO_PKG_VERSION")));
        // The header, schemas, channels and layout; a failure among them (a full disk)
        // takes the emptied `.partial` with it, still locked.
        let setup = || -> Result<(McapOut<BufWriter<File>>, u16, u16)> {
            let mut writer = McapOut(Some(options.create(BufWriter::new(file)).with_context(|| format!("cannot write {}", partial.display()))?));
            let schema = descriptor_set();
            let transition_schema = writer.with(&partial, |w| w.add_schema(TRANSITION, "protobuf", &schema))?;
            let episode_schema = writer.with(&partial, |w| w.add_schema(EPISODE, "protobuf", &schema))?;
            let transition_channel = writer.with(&partial, |w| w.add_channel(transition_schema, TRANSITION_TOPIC, "protobuf", &BTreeMap::new()))?;
            let episode_channel = writer.with(&partial, |w| w.add_channel(episode_schema, EPISODE_TOPIC, "protobuf", &BTreeMap::new()))?;
            let mut meta = BTreeMap::new();
            meta.insert("format".to_string(), FORMAT.to_string());
            meta.insert("layout".to_string(), serde_json::to_string(&layout)?);
            writer.with(&partial, |w| w.write_metadata(&Metadata { name: LAYOUT_RECORD.into(), metadata: meta }))?;
            Ok((writer, transition_channel, episode_channel))
        };
        let (writer, transition_channel, episode_channel) = setup().inspect_err(|_| {
            let _ = std::fs::remove_file(&partial);
        })?;
        Ok(Self {
            writer,
            path: path.to_path_buf(),
            partial,
            obs_stats: Running::new(layout.obs_names.len()),
            action_stats: Running::new(layout.action_names.len()),
            layout,
            transition_channel,
            episode_channel,
            sequence: 0,
            transitions: 0,
            written: Default::default(),
        })
    }

    /// Gives the dataset up: its `.partial` removed (a scratch file, a copy that failed),
    /// while still locked so no other run has taken it in between.
    pub fn discard(self) -> Result<()> {
        let removed = std::fs::remove_file(&self.partial).with_context(|| format!("cannot remove {}", self.partial.display()));
        drop(self);
        removed
    }

    /// The file being written, moved to its path by [`Self::finish`].
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// Appends one episode: its description, then its transitions in order.
    pub fn write_episode(&mut self, episode: &Episode, transitions: &[Transition]) -> Result<()> {
        self.check_episode(episode, transitions)?;
        let dt_ns = (1e9 / self.layout.control_hz) as u64;
        let time = self.transitions * dt_ns;
        self.write(self.episode_channel, time, &episode.encode_to_vec())?;
        for t in transitions {
            self.obs_stats.push(&t.obs);
            self.action_stats.push(&t.action);
            let time = self.transitions * dt_ns;
            self.write(self.transition_channel, time, &t.encode_to_vec())?;
            self.transitions += 1;
        }
        self.written.insert(episode.episode);
        Ok(())
    }

    /// Why [`Self::write_episode`] would refuse this episode, before anything is
    /// written: what `read` holds a dataset to (`check_episodes`), the layout's sizes,
    /// and finite values.
    fn check_episode(&self, episode: &Episode, transitions: &[Transition]) -> Result<()> {
        let e = episode.episode;
        ensure!(!self.written.contains(&e), "episode {e} is written already");
        ensure!(transitions.len() == episode.steps as usize, "episode {e}: {} transitions, its record says {} steps", transitions.len(), episode.steps);
        if let Some((k, t)) = transitions.iter().enumerate().find(|(k, t)| t.episode != e || t.step as usize != *k) {
            bail!("episode {e}: transition {k} is step {} of episode {}", t.step, t.episode);
        }
        if let Some((_, before)) = transitions.split_last() {
            if let Some(t) = before.iter().find(|t| t.done || t.terminated) {
                bail!("episode {e}: step {} ends it ({}), but step {} follows", t.step, if t.terminated { "terminated" } else { "done" }, t.step + 1);
            }
        }
        for t in transitions {
            if let Some(why) = self.layout.misfit(t) {
                bail!(why);
            }
            let fields: [(&str, &[f32]); 6] = [("obs", &t.obs), ("next_obs", &t.next_obs), ("action", &t.action), ("reward", std::slice::from_ref(&t.reward)), ("base_pose", &t.base_pose), ("base_velocity", &t.base_velocity)];
            if let Some((name, values)) = fields.iter().find(|(_, v)| !v.iter().all(|x| x.is_finite())) {
                let i = values.iter().position(|x| !x.is_finite()).unwrap_or(0);
                bail!("transition {}/{} has a non-finite value: {name}[{i}] = {}", t.episode, t.step, values[i]);
            }
            // What the networks read (the base pose and velocity are eval's).
            if let Some((name, values)) = fields[..4].iter().find(|(_, v)| v.iter().any(|x| x.abs() > MAX_VALUE)) {
                let i = values.iter().position(|x| x.abs() > MAX_VALUE).unwrap_or(0);
                bail!("transition {}/{} has {name}[{i}] = {:e}, past {MAX_VALUE:e}: no observation, action or reward is that large", t.episode, t.step, values[i]);
            }
        }
        Ok(())
    }

    fn write(&mut self, channel: u16, time: u64, data: &[u8]) -> Result<()> {
        let header = MessageHeader { channel_id: channel, sequence: self.sequence, log_time: time, publish_time: time };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.with(&self.partial, |w| w.write_to_known_channel(&header, data))
    }

    /// Writes the statistics record and the summary, then moves the file into place.
    pub fn finish(mut self) -> Result<Stats> {
        let (obs_mean, obs_std) = self.obs_stats.finish();
        let (action_mean, action_std) = self.action_stats.finish();
        let stats = Stats { obs_mean, obs_std, action_mean, action_std };
        let mut meta = BTreeMap::new();
        meta.insert("stats".to_string(), serde_json::to_string(&stats)?);
        meta.insert("transitions".to_string(), self.transitions.to_string());
        meta.insert("episodes".to_string(), self.written.len().to_string());
        self.writer.with(&self.partial, |w| w.write_metadata(&Metadata { name: STATS_RECORD.into(), metadata: meta }))?;
        let inner = self.writer.finish(&self.partial)?;
        let file = inner.into_inner().map_err(|e| anyhow::anyhow!("cannot flush {}: {}", self.partial.display(), e.error()))?;
        file.sync_all().with_context(|| format!("cannot flush {}", self.partial.display()))?;
        // Moved while still locked: another run cannot claim the name in between.
        std::fs::rename(&self.partial, &self.path)
            .with_context(|| format!("cannot move {} to {}", self.partial.display(), self.path.display()))?;
        drop(file);
        Ok(stats)
    }
}

/// A dataset in memory, column by column (row-major `n x dim` arrays).
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    pub layout: Option<Layout>,
    pub stats: Option<Stats>,
    pub episodes: Vec<Episode>,
    pub episode: Vec<u32>,
    pub step: Vec<u32>,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub done: Vec<bool>,
    pub terminated: Vec<bool>,
    pub base_pose: Vec<f32>,
    pub base_velocity: Vec<f32>,
    /// With `salvage`: what could not be read.
    pub lost: Option<String>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    pub fn layout(&self) -> &Layout {
        self.layout.as_ref().expect("read() fails without a layout record")
    }

    fn push(&mut self, t: Transition) {
        self.episode.push(t.episode);
        self.step.push(t.step);
        self.obs.extend(t.obs);
        self.action.extend(t.action);
        self.reward.push(t.reward);
        self.next_obs.extend(t.next_obs);
        self.done.push(t.done);
        self.terminated.push(t.terminated);
        self.base_pose.extend(t.base_pose);
        self.base_velocity.extend(t.base_velocity);
    }
}

/// Reads a dataset. A truncated or corrupt file is an error naming it; with
/// `salvage`, the complete, intact chunks are kept and `lost` says what was not.
pub fn read(path: &Path, salvage: bool) -> Result<Dataset> {
    let mut data = Dataset::default();
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let (mut chunks_ok, mut chunks_bad) = (0usize, 0usize);
    let mut bad_stats = false;
    let stopped = read_top_level(path, |item| {
        let mut rows = Vec::new();
        match item {
            TopLevel::Chunk(body) => {
                // Parse the whole chunk before keeping any of it.
                match chunk_records(body, |r| handle(r, &mut channels, &mut rows, &mut data.layout)) {
                    Ok(()) => chunks_ok += 1,
                    Err(e) if salvage => {
                        chunks_bad += 1;
                        log::warn!("{}: skipping a corrupt chunk: {e:#}", path.display());
                        return Ok(());
                    }
                    Err(e) => bail!("dataset {} has a corrupt chunk (#{}): {e:#}; `dldl dataset salvage {} --out NEW.mcap` keeps its whole episodes", path.display(), chunks_ok + 1, path.display()),
                }
            }
            TopLevel::Record(record) => {
                if let Record::Metadata(m) = &record {
                    if m.name == STATS_RECORD {
                        // Metadata has no CRC: one flipped byte spoils it. Salvage keeps the
                        // episodes without it (the statistics are the writer's summary).
                        let parsed = m.metadata.get("stats").context("stats record without stats").and_then(|s| serde_json::from_str(s).context("bad stats record"));
                        match parsed {
                            Ok(stats) => data.stats = Some(stats),
                            Err(e) if salvage => {
                                log::warn!("{}: skipping a corrupt statistics record: {e:#}", path.display());
                                bad_stats = true;
                            }
                            Err(e) => bail!("dataset {}: {e:#}; `dldl dataset salvage {} --out NEW.mcap` keeps its whole episodes", path.display(), path.display()),
                        }
                    }
                }
                handle(record, &mut channels, &mut rows, &mut data.layout).with_context(|| format!("dataset {}", path.display()))?;
            }
        }
        for row in rows {
            match row {
                Row::Transition(t) => data.push(t),
                Row::Episode(e) => data.episodes.push(e),
            }
        }
        Ok(())
    })?;
    // Cut short, or read whole with more after its end: said as what it is.
    let failure = match stopped {
        None => None,
        Some(not @ Stop::NotMcap) => bail!("{} is {not}: give a dataset `dldl collect` or `dldl dataset import-ros2` wrote", path.display()),
        Some(Stop::Unreadable(why)) => Some(("is truncated or corrupt", format!("unreadable after {chunks_ok} chunks ({} transitions): {why}", data.len()))),
        Some(after @ Stop::AfterEnd { .. }) => Some(("has bytes past its end", format!("read whole ({chunks_ok} chunks, {} transitions), then {after}", data.len()))),
    };
    let Some(layout) = data.layout.clone() else {
        match failure {
            Some((_, f)) => bail!("{} is truncated or corrupt before its layout record: {f}", path.display()),
            None => bail!("{} is not a dldl dataset (no layout record)", path.display()),
        }
    };
    let mut lost = Vec::new();
    if let Some((what, f)) = failure {
        if !salvage {
            // Salvage keeps whole episodes: with no episode record read, none is.
            let then = if data.episodes.is_empty() {
                "no episode of it was read whole, so there is nothing to salvage".to_string()
            } else {
                format!("`dldl dataset salvage {} --out NEW.mcap` keeps its whole episodes", path.display())
            };
            bail!("dataset {} {what}: {f}; {then}", path.display());
        }
        lost.push(format!("the rest of the file ({f})"));
    }
    if chunks_bad > 0 {
        lost.push(format!("{chunks_bad} corrupt chunk(s)"));
    }
    if bad_stats {
        lost.push("the corrupt statistics record".into());
    }
    // `handle` checked each row against the layout; the arrays as a whole, again.
    let (od, ad, n) = (layout.obs_names.len(), layout.action_names.len(), data.len());
    let sizes = [data.obs.len(), data.next_obs.len(), data.action.len(), data.base_pose.len(), data.base_velocity.len()];
    if sizes != [n * od, n * od, n * ad, n * 7, n * 6] {
        bail!("dataset {}: its {n} transitions do not fit its layout ({od} obs, {ad} actions)", path.display());
    }
    if !salvage {
        if let Err(e) = check_episodes(&data) {
            bail!("dataset {}: {e:#}; `dldl dataset salvage {} --out NEW.mcap` keeps its whole episodes", path.display(), path.display());
        }
    }
    if !lost.is_empty() {
        let what = format!("kept {n} transitions of {} episodes; lost {}", data.episodes.len(), lost.join(" and "));
        log::warn!("{}: {what}", path.display());
        data.lost = Some(what);
    }
    Ok(data)
}

/// Each episode has one record, and its transitions are steps 0..steps in order with
/// no other episode's between them (as `write_episode` writes them), only the last
/// ending it (done, terminated); every transition belongs to a recorded episode. A file that breaks this would be trained on with
/// transitions counted twice or out of place.
fn check_episodes(d: &Dataset) -> Result<()> {
    let mut records: BTreeMap<u32, &Episode> = BTreeMap::new();
    for e in &d.episodes {
        if records.insert(e.episode, e).is_some() {
            bail!("episode {} has two records", e.episode);
        }
    }
    // Episodes whose transitions ended, with their count; the one being read.
    let mut ended: BTreeMap<u32, usize> = BTreeMap::new();
    let mut current: Option<(u32, usize)> = None;
    for (i, (&e, &step)) in d.episode.iter().zip(&d.step).enumerate() {
        let Some(rec) = records.get(&e) else {
            bail!("transition {i} is of episode {e}, which has no episode record");
        };
        let k = match current {
            Some((c, k)) if c == e => k,
            _ => {
                if let Some((c, k)) = current {
                    ended.insert(c, k);
                }
                if ended.contains_key(&e) {
                    bail!("episode {e}'s transitions are split (transition {i} comes after another episode's)");
                }
                0
            }
        };
        if step as usize != k {
            bail!("transition {i} is step {step} of episode {e}, expected step {k}");
        }
        if k >= rec.steps as usize {
            bail!("episode {e} has more transitions than the {} steps its record says", rec.steps);
        }
        // An ending before the last step would cut the bootstrapped return there (the
        // critic's mask) while the episode goes on.
        if k > 0 && (d.done[i - 1] || d.terminated[i - 1]) {
            bail!("transition {} (episode {e}, step {}) ends its episode ({}), but step {k} follows", i - 1, k - 1, if d.terminated[i - 1] { "terminated" } else { "done" });
        }
        current = Some((e, k + 1));
    }
    if let Some((c, k)) = current {
        ended.insert(c, k);
    }
    for e in &d.episodes {
        let held = ended.get(&e.episode).copied().unwrap_or(0);
        if held != e.steps as usize {
            bail!("episode {} has {held} transitions, its record says {} steps", e.episode, e.steps);
        }
    }
    Ok(())
}

/// [`DatasetWriter::discard`] on the way out of an error: a removal that fails is
/// warned of (false), and the error that ended the run is the one returned.
pub fn discard_saying(w: DatasetWriter) -> bool {
    w.discard().map_err(|e| log::warn!("{e:#}")).is_ok()
}

/// What a leftover `.partial` holds, as far as [`leftover`] read it.
enum Leftover {
    /// Our layout record and no message: nothing to keep.
    Empty,
    /// Our layout and at least one message (episodes are written record first), or a
    /// damaged chunk that may have held some.
    Messages,
    /// No layout record of ours before the first message or the end: why.
    Foreign(String),
}

/// Stops [`leftover`]'s reading at the first message.
#[derive(Debug)]
struct FirstMessage;

impl std::fmt::Display for FirstMessage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a message")
    }
}

impl std::error::Error for FirstMessage {}

/// Reads `path` only as far as its first message: a leftover of a long run is not
/// read whole (or into memory) to find that it holds something.
fn leftover(path: &Path) -> Result<Leftover> {
    fn look(r: Record<'_>, layout: &mut Option<String>) -> Result<()> {
        match r {
            Record::Message { .. } => return Err(FirstMessage.into()),
            Record::Metadata(m) if m.name == LAYOUT_RECORD => *layout = Some(m.metadata.get("format").cloned().unwrap_or_default()),
            _ => {}
        }
        Ok(())
    }
    // The format its layout record names, once read.
    let mut layout: Option<String> = None;
    let mut damaged = None;
    let stopped = read_top_level(path, |item| match item {
        TopLevel::Chunk(body) => chunk_records(body, |r| look(r, &mut layout)).map_err(|e| {
            if !e.is::<FirstMessage>() {
                damaged = Some(format!("{e:#}"));
            }
            FirstMessage.into()
        }),
        TopLevel::Record(r) => look(r, &mut layout),
    });
    let ours = layout.as_deref() == Some(FORMAT);
    let why = match (stopped, layout) {
        (Err(e), _) if !e.is::<FirstMessage>() => return Err(e),
        (Err(_), _) if ours => return Ok(Leftover::Messages),
        (Ok(_), _) if ours => return Ok(Leftover::Empty),
        (_, Some(other)) => format!("a dataset of format '{other}', not {FORMAT}"),
        (Err(_), None) => damaged.unwrap_or_else(|| "a message before any layout record".into()),
        (Ok(Some(why)), None) => format!("unreadable before its layout record: {why}"),
        (Ok(None), None) => "no layout record".into(),
    };
    Ok(Leftover::Foreign(why))
}

/// Who holds a dataset's name (in the message a second writer gets).
pub const DATASET_WRITERS: &str = "dataset writer";

/// A run's hold on the dataset it is to write at `out` (`OUT.dataset.dldl-lock`, not
/// `NAME.dldl-lock`, which a recording `NAME.rrd` takes), taken before its checks of
/// `out` and kept until its file is in place: a second run to the name is refused, not
/// left to pass the same checks and then move its file over the first's. (The
/// writer's lock on `OUT.partial` covers only the writing: a run that found `out`
/// free just before another moved its file there wrote over it unasked.)
pub fn hold_dataset_name(out: &Path) -> Result<crate::fsutil::OutputLock> {
    crate::fsutil::OutputLock::take(&crate::fsutil::with_suffix(out, ".dataset"), DATASET_WRITERS)
}

/// The dataset `collect` or `import-ros2` is to write at `out`, held
/// ([`hold_dataset_name`]) and then checked as [`check_replaceable`]: held first, so
/// that no other run moves its file there after the check.
pub fn hold_replaceable(out: &Path, replace: bool) -> Result<crate::fsutil::OutputLock> {
    let hold = hold_dataset_name(out)?;
    check_replaceable(out, replace)?;
    Ok(hold)
}

/// A dataset at `out` is kept unless `replace`, and even then written over only if it
/// is a dataset of this tool's (read as far as its first message) or empty; a ROS 2
/// bag, or any other file at the name, is not.
fn check_replaceable(out: &Path, replace: bool) -> Result<()> {
    let Ok(meta) = std::fs::metadata(out) else { return Ok(()) };
    if !replace {
        bail!("{} exists: pass --replace to write over it, or choose another --out", out.display());
    }
    if meta.len() == 0 {
        return Ok(());
    }
    if let Leftover::Foreign(why) = leftover(out)? {
        bail!("{} exists and is not a dataset of this tool's ({why}): --replace writes only over one; choose another --out", out.display());
    }
    Ok(())
}

/// Refuses a dataset another run is writing (a running `collect`'s `.partial`): read
/// now it is cut at its last chunk, and was said to be corrupt and to need salvage.
pub fn check_not_being_written(path: &Path) -> Result<()> {
    if crate::fsutil::held_by_another_run(path) {
        bail!("{} is being written by a running run (it holds the file's lock): wait for it to finish, or stop it (Ctrl-C, or SIGTERM from `kill PID`, keeps its whole episodes there)", path.display());
    }
    Ok(())
}

/// What [`salvage`] kept of a damaged dataset.
pub struct Salvaged {
    pub episodes: usize,
    pub transitions: usize,
    /// Episodes only partly there (a lost chunk held the rest), left out.
    pub partial_episodes: usize,
    /// Whole episodes that end before their last step (which reading refuses) or hold
    /// a non-finite value (which train refuses, and the writer), left out.
    pub broken_episodes: usize,
    /// Second records of an episode, left out (its first is kept).
    pub duplicate_records: usize,
    /// What could not be read (None: the file was whole).
    pub lost: Option<String>,
}

/// Copies the whole episodes of a truncated or corrupt dataset at `input` (an
/// interrupted `collect`'s `.partial`, a file cut short) into a new one at `out`: each
/// episode whose record and every transition survived, in order.
pub fn salvage(input: &Path, out: &Path) -> Result<Salvaged> {
    check_not_being_written(input)?;
    // Its own `.partial` is where the writer goes first: the input an interrupted
    // collect left would be emptied before it is read.
    let partial = crate::fsutil::with_suffix(out, ".partial");
    crate::fsutil::check_output("--out", out, "mcap", &[input])?;
    if crate::fsutil::same_file(input, &partial) {
        bail!("--out {}: its writer starts in {}, the input; give another name (e.g. {})", out.display(), partial.display(), salvaged_name(out).display());
    }
    // Held from before its check of `out` until its file is there (see the function).
    let _hold = hold_dataset_name(out)?;
    if out.exists() {
        bail!("--out {} exists: salvage writes a new dataset, never over one (give another name)", out.display());
    }
    let d = read(input, true)?;
    let mut w = DatasetWriter::any_task(out, d.layout().clone(), CHUNK_BYTES)?;
    let (od, ad) = (d.layout().obs_names.len(), d.layout().action_names.len());
    let mut rows: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, &e) in d.episode.iter().enumerate() {
        rows.entry(e).or_default().push(i);
    }
    let (mut episodes, mut transitions, mut partial_episodes, mut broken_episodes) = (0, 0, 0, 0);
    let mut seen = std::collections::BTreeSet::new();
    let mut duplicates = 0;
    for ep in &d.episodes {
        // A second record of an episode would copy its transitions twice.
        if !seen.insert(ep.episode) {
            duplicates += 1;
            continue;
        }
        if crate::interrupt::requested() {
            let _ = discard_saying(w);
            return Err(crate::interrupt::stopped(format!("stopped: nothing written ({} is as it was)", input.display())));
        }
        let held = rows.get(&ep.episode).map(Vec::as_slice).unwrap_or_default();
        let whole = held.len() == ep.steps as usize && held.iter().enumerate().all(|(k, &i)| d.step[i] as usize == k);
        if !whole {
            partial_episodes += 1;
            continue;
        }
        let ts: Vec<Transition> = held
            .iter()
            .map(|&i| Transition {
                episode: d.episode[i],
                step: d.step[i],
                obs: d.obs[i * od..(i + 1) * od].to_vec(),
                action: d.action[i * ad..(i + 1) * ad].to_vec(),
                reward: d.reward[i],
                next_obs: d.next_obs[i * od..(i + 1) * od].to_vec(),
                done: d.done[i],
                terminated: d.terminated[i],
                base_pose: d.base_pose[i * 7..(i + 1) * 7].to_vec(),
                base_velocity: d.base_velocity[i * 6..(i + 1) * 6].to_vec(),
            })
            .collect();
        // Whole, but not a dataset's episode, as the writer would refuse it: one ending
        // before its last step (which reading refuses too), or holding a value that is
        // not finite (or past `MAX_VALUE`, where the networks read it). Its checks come
        // before anything is written.
        if w.check_episode(ep, &ts).is_err() {
            broken_episodes += 1;
            continue;
        }
        if let Err(e) = w.write_episode(ep, &ts) {
            // Not left behind holding episodes: a rerun would refuse its own scratch.
            let _ = discard_saying(w);
            return Err(e.context(format!("nothing written ({} is as it was)", input.display())));
        }
        episodes += 1;
        transitions += ts.len();
    }
    // Transitions whose episode record was lost are not an episode either.
    partial_episodes += rows.keys().filter(|e| !d.episodes.iter().any(|ep| ep.episode == **e)).count();
    if episodes == 0 {
        let _ = discard_saying(w);
        let lost = d.lost.as_deref().map(|l| format!("; {l}")).unwrap_or_default();
        bail!("{}: no whole episode to keep ({} transitions read, {partial_episodes} episodes in part, {broken_episodes} ending early or holding a value not finite or too large{lost})", input.display(), d.len());
    }
    w.finish()?;
    Ok(Salvaged { episodes, transitions, partial_episodes, broken_episodes, duplicate_records: duplicates, lost: d.lost })
}

enum Row {
    Transition(Transition),
    Episode(Episode),
}

fn handle(record: Record<'_>, channels: &mut BTreeMap<u16, String>, rows: &mut Vec<Row>, layout: &mut Option<Layout>) -> Result<()> {
    match record {
        Record::Channel(c) => {
            channels.insert(c.id, c.topic.clone());
        }
        Record::Metadata(m) if m.name == LAYOUT_RECORD => {
            let format = m.metadata.get("format").map(String::as_str).unwrap_or("");
            if format != FORMAT {
                bail!("unsupported dataset format '{format}' (this build reads {FORMAT})");
            }
            let l = m.metadata.get("layout").context("layout record without layout")?;
            let parsed: Layout = serde_json::from_str(l).context("bad layout record")?;
            parsed.validate().context("bad layout record")?;
            // Rows are checked against the layout held when they come: a second one
            // would give the arrays another meaning halfway.
            if layout.is_some() {
                bail!("a second layout record");
            }
            *layout = Some(parsed);
        }
        Record::Message { header, data } => match channels.get(&header.channel_id).map(String::as_str) {
            Some(TRANSITION_TOPIC) => {
                let t = Transition::decode(&*data).context("bad transition message")?;
                match layout.as_ref().map(|l| l.misfit(&t)) {
                    None => bail!("transition {}/{} before the layout record", t.episode, t.step),
                    Some(Some(why)) => bail!(why),
                    Some(None) => rows.push(Row::Transition(t)),
                }
            }
            Some(EPISODE_TOPIC) => rows.push(Row::Episode(Episode::decode(&*data).context("bad episode message")?)),
            Some(_) => {}
            None => bail!("message on unknown channel {}", header.channel_id),
        },
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;
    use std::io::{Cursor, Seek, SeekFrom, Write};
    use std::rc::Rc;

    use super::*;

    /// A stream that takes bytes until it is full, then fails every write, flush and
    /// seek, as a disk with no byte left.
    struct Filling {
        bytes: Cursor<Vec<u8>>,
        full: Rc<Cell<bool>>,
    }

    impl Filling {
        fn check(&self) -> std::io::Result<()> {
            if self.full.get() {
                return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
            }
            Ok(())
        }
    }

    impl Write for Filling {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.check()?;
            self.bytes.write(buf)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            self.check()
        }
    }

    impl Seek for Filling {
        fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
            self.check()?;
            self.bytes.seek(to)
        }
    }

    /// The first chunk (the schema's) cannot start on a full disk: an error naming the file,
    /// every later write refused, and the writer dropped without the panic mcap's drop
    /// gave (`collect` onto a disk with 0 bytes free exited 101).
    #[test]
    fn a_dataset_whose_first_chunk_cannot_start_is_an_error_not_a_panic() {
        let full = Rc::new(Cell::new(false));
        let stream = Filling { bytes: Cursor::new(vec![]), full: full.clone() };
        let partial = Path::new("d.mcap.partial");
        let mut out = McapOut(Some(mcap::WriteOptions::new().create(stream).unwrap()));
        // The header is written; the schema's chunk starts with a seek, which fails.
        full.set(true);
        let e = format!("{:#}", out.with(partial, |w| w.add_schema(TRANSITION, "protobuf", &descriptor_set())).unwrap_err());
        assert!(e.contains("cannot write d.mcap.partial") && e.contains("No space left"), "{e}");
        let again = format!("{:#}", out.with(partial, |w| w.add_schema(EPISODE, "protobuf", &descriptor_set())).unwrap_err());
        assert!(again.contains("an earlier write to it failed"), "{again}");
        assert!(out.finish(partial).is_err());
    }
}
