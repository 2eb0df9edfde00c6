//! `dldl dataset info`: what a dataset holds and how diverse it is.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::data;

#[derive(clap::Subcommand, Debug)]
pub enum DatasetCommand {
    /// Episodes, transitions, reward and survival per task, spread of styles and velocities.
    Info {
        /// The dataset (.mcap).
        file: PathBuf,
        /// Keep the intact chunks of a truncated or corrupt file.
        #[arg(long)]
        salvage: bool,
        /// Also write the spread of episode mean velocities as a Rerun recording
        /// (open it with `rerun FILE.rrd`).
        #[arg(long, value_name = "FILE.rrd")]
        plot: Option<PathBuf>,
    },
    /// Copy the whole episodes of a truncated or corrupt dataset (an interrupted
    /// `collect`'s .partial) into a new dataset that trains.
    Salvage {
        /// The damaged dataset (.mcap, or a collect's .mcap.partial); only read.
        file: PathBuf,
        /// The new dataset (.mcap; must not exist).
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a ROS 2 bag (MCAP, CDR) with sensor_msgs/JointState and sensor_msgs/Imu
    /// into one dataset episode in our layout, resampled to the control rate.
    ImportRos2 {
        /// The ROS 2 bag (.mcap, CDR messages).
        bag: PathBuf,
        /// Robot the log is from (its joints are matched by name).
        #[arg(long, default_value = "g1")]
        robot: String,
        /// The dataset to write (.mcap).
        #[arg(long)]
        out: PathBuf,
        /// sensor_msgs/JointState topic with the measured positions, velocities, efforts.
        #[arg(long, default_value = "/joint_states")]
        joints: String,
        /// sensor_msgs/Imu topic (its frame taken as the base frame).
        #[arg(long, default_value = "/imu")]
        imu: String,
        /// JointState topic with the commanded positions (the action); without it the
        /// action is the next sample's measured position.
        #[arg(long)]
        command: Option<String>,
        /// nav_msgs/Odometry topic for the base linear velocity (twist in the base frame).
        #[arg(long)]
        odometry: Option<String>,
        /// Align the topics on their messages' header stamps (when each was measured)
        /// instead of the bag's log time (when the recorder received it: each topic's
        /// transport delay shifts it).
        #[arg(long)]
        header_stamps: bool,
        /// The rate the topics are resampled to, one transition a tick (Hz): the control
        /// rate a model trained on the dataset acts at (eval and the lab step at 50).
        #[arg(long, default_value_t = 50.0)]
        control_hz: f64,
        /// Task label stored in the dataset.
        #[arg(long, default_value = "real")]
        task: String,
        /// Write over a dataset already at --out (without it, one there is refused).
        #[arg(long)]
        replace: bool,
    },
}

pub fn run(cmd: DatasetCommand) -> Result<()> {
    match cmd {
        DatasetCommand::ImportRos2 { bag, robot, out, joints, imu, command, odometry, header_stamps, control_hz, task, replace } => {
            crate::fsutil::check_output("--out", &out, "mcap", &[&bag])?;
            crate::data::store::check_task_name(&task).context("--task")?;
            // The import writes OUT.partial first: that must not be the bag either.
            let partial = crate::fsutil::with_suffix(&out, ".partial");
            if crate::fsutil::same_file(&partial, &bag) {
                anyhow::bail!("--out {}: the import writes {} first, which is the bag being read; give another name", out.display(), partial.display());
            }
            let _hold = crate::data::store::hold_replaceable(&out, replace)?;
            let robot = crate::robot::Robot::by_name(&robot)?;
            let topics = crate::data::ros2::Ros2Topics { joints, imu, command, odometry, header_stamps };
            crate::interrupt::watch()?;
            let spin = crate::progress::spinner(format!("importing {}", bag.display()));
            let r = crate::data::ros2::import(&bag, &robot, &topics, control_hz, &task, &out);
            spin.finish_and_clear();
            let r = match r {
                Err(e) if crate::interrupt::is_interrupted(&e) => return Err(crate::interrupt::nothing_written(&out)),
                other => other?,
            };
            for w in &r.warnings {
                println!("  note: {w}");
            }
            println!("wrote {}: 1 episode, {} transitions ({:.1} s at {control_hz} Hz) from {}", out.display(), r.transitions, r.seconds, bag.display());
            Ok(())
        }
        DatasetCommand::Info { file, salvage, plot } => info(&file, salvage, plot.as_deref()),
        DatasetCommand::Salvage { file, out } => {
            crate::interrupt::watch()?;
            let s = data::store::salvage(&file, &out)?;
            let mut left = String::new();
            if s.partial_episodes > 0 {
                left += &format!("; left out {} only partly there", crate::progress::counted(s.partial_episodes as u64, "episode"));
            }
            if s.broken_episodes > 0 {
                left += &format!("; left out {} ending before their last step or holding a value that is not finite", crate::progress::counted(s.broken_episodes as u64, "episode"));
            }
            if s.duplicate_records > 0 {
                left += &format!("; ignored {} second records of an episode", s.duplicate_records);
            }
            println!("wrote {}: {} whole episodes, {} transitions{left}", out.display(), s.episodes, s.transitions);
            let read = match (&s.lost, s.partial_episodes + s.broken_episodes + s.duplicate_records) {
                (Some(lost), _) => lost.as_str(),
                (None, 0) => "the file was whole, nothing lost",
                (None, _) => "every chunk was readable, but some episodes were not whole or sound (left out, as said)",
            };
            println!("  reading {}: {read}", file.display());
            Ok(())
        }
    }
}

fn spread(values: &[f64]) -> String {
    if values.is_empty() {
        return "-".into();
    }
    let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    format!("min {lo:+.3}  mean {mean:+.3}  max {hi:+.3}")
}

/// The first value of `d` that is not finite (or too large for training), and what
/// refuses it: what the networks read (`learn::data::check_values`: train), then the
/// base pose and velocity (the QD descriptor and the plot read them; salvage leaves
/// such an episode out).
fn bad_value(d: &data::Dataset) -> Option<String> {
    if let Err(e) = crate::learn::data::check_values(d) {
        return Some(format!("{e:#}; `dldl train` refuses this dataset"));
    }
    for (name, values, width) in [("base pose", &d.base_pose, 7), ("base velocity", &d.base_velocity, 6)] {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            let t = i / width;
            return Some(format!(
                "the dataset's {name} component {} is {} at transition {t} (episode {}, step {}); train does not read it, the figures below and --plot do, and `dldl dataset salvage` leaves that episode out",
                i % width,
                values[i],
                d.episode[t],
                d.step[t]
            ));
        }
    }
    None
}

fn info(file: &std::path::Path, salvage: bool, plot: Option<&std::path::Path>) -> Result<()> {
    let _hold = match plot {
        Some(out) => {
            crate::fsutil::check_output("--plot", out, "rrd", &[file])?;
            Some(crate::fsutil::hold_recording_name("--plot", out)?)
        }
        None => None,
    };
    data::store::check_not_being_written(file)?;
    let d = data::read(file, salvage)?;
    let l = d.layout();
    let bytes = std::fs::metadata(file)?.len();
    println!("{}: robot {}, task {}, {} Hz", file.display(), l.robot, l.task, l.control_hz);
    match &l.physics {
        Some(p) => println!("  physics: {p}"),
        None => println!("  physics: not recorded (imported, or collected before the file said)"),
    }
    println!("  layout: {} observation, {} action components", l.obs_names.len(), l.action_names.len());
    let per = if d.is_empty() { "no transitions".to_string() } else { format!("{:.0} bytes/transition", bytes as f64 / d.len() as f64) };
    println!("  {} episodes, {} transitions, {per} on disk", d.episodes.len(), d.len());
    if let Some(lost) = &d.lost {
        println!("  SALVAGED: {lost}");
    }
    // Said before the figures it spoils (a NaN return, a NaN mean velocity).
    if let Some(why) = bad_value(&d) {
        println!("  BAD VALUE: {why}");
    }
    // Per episode: return, length, average base velocity. The velocity is eval's QD
    // descriptor: over the steps before an ending fall or contact (that step's state is
    // the fall's, not the behaviour's).
    let mut returns: BTreeMap<u32, f64> = BTreeMap::new();
    let mut velocity: BTreeMap<u32, ([f64; 3], usize)> = BTreeMap::new();
    for i in 0..d.len() {
        *returns.entry(d.episode[i]).or_default() += d.reward[i] as f64;
        if d.terminated[i] {
            continue;
        }
        let v = velocity.entry(d.episode[i]).or_default();
        for k in 0..3 {
            v.0[k] += d.base_velocity[i * 6 + k] as f64; // `read` checked 6 per row
        }
        v.1 += 1;
    }
    let mut by_task: BTreeMap<&str, (usize, usize, f64, f64)> = BTreeMap::new();
    let mut terminations: BTreeMap<&str, usize> = BTreeMap::new();
    for e in &d.episodes {
        let t = by_task.entry(e.task.as_str()).or_default();
        t.0 += 1;
        // Survived: ran to the time limit (or to the end of an imported log).
        if e.ran_its_length() {
            t.1 += 1;
        }
        t.2 += returns.get(&e.episode).copied().unwrap_or(0.0);
        t.3 += e.steps as f64;
        *terminations.entry(e.termination.as_str()).or_default() += 1;
    }
    for (task, (n, survived, ret, steps)) in &by_task {
        println!(
            "  task {task}: {n} episodes, survival {:.1} %, mean return {:.2}, mean length {:.0} steps",
            100.0 * *survived as f64 / *n as f64,
            ret / *n as f64,
            steps / *n as f64
        );
    }
    println!("  terminations: {terminations:?}");
    let mut styles: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for e in &d.episodes {
        for (n, v) in e.style_names.iter().zip(&e.style_values) {
            styles.entry(n.as_str()).or_default().push(*v);
        }
    }
    for (name, values) in &styles {
        println!("  style {name:<16} {}", spread(values));
    }
    for (k, axis) in ["vx", "vy", "vz"].iter().enumerate() {
        let means: Vec<f64> = velocity.values().map(|(s, n)| s[k] / *n as f64).collect();
        println!("  episode mean {axis} (m/s)   {}", spread(&means));
    }
    if velocity.len() < d.episodes.len() {
        println!("  ({} episodes ended at their first step and have no mean velocity)", d.episodes.len() - velocity.len());
    }
    if let Some(out) = plot {
        let points: Vec<crate::viz::dataset::EpisodePoint> = d
            .episodes
            .iter()
            .filter_map(|e| {
                let (s, n) = velocity.get(&e.episode)?;
                Some(crate::viz::dataset::EpisodePoint {
                    velocity: [s[0] / *n as f64, s[1] / *n as f64, s[2] / *n as f64],
                    termination: e.termination.clone(),
                })
            })
            .collect();
        crate::viz::dataset::write_velocity_plot(out, &format!("{} velocity spread", file.display()), &points)?;
        println!("  wrote the velocity spread to {} (green: ran to the time limit or the log's end, red: fell, orange: contact)", out.display());
    }
    Ok(())
}
