//! Import of real-robot logs: a ROS 2 bag recorded as MCAP (CDR messages) with
//! `sensor_msgs/JointState` and `sensor_msgs/Imu`, optionally a commanded-joint
//! JointState topic and `nav_msgs/Odometry`, resampled to the control rate into
//! one dataset episode in our layout (README, "Importing a ROS 2 bag").

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use mcap::records::Record;

use super::mcap_read::{chunk_records, read_top_level, Stop, TopLevel};
use super::messages::{Episode, Transition};
use super::store::{DatasetWriter, Stats, MAX_VALUE};
use crate::control::episode::Reward;
use crate::robot::Robot;
use crate::sim::observation::{action_of_targets, assemble};

/// Little-endian CDR reader (the ROS 2 default encapsulation); alignment is
/// relative to the end of the 4-byte encapsulation header.
struct Cdr<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cdr<'a> {
    fn new(data: &'a [u8]) -> Result<Self> {
        if data.len() < 4 {
            bail!("CDR message shorter than its header");
        }
        match (data[0], data[1]) {
            (0x00, 0x01) => Ok(Self { data: &data[4..], pos: 0 }),
            (0x00, 0x00) => bail!("big-endian CDR is not supported"),
            other => bail!("unknown CDR encapsulation {other:?}"),
        }
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8]> {
        self.pos = self.pos.div_ceil(align) * align;
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len()).context("CDR message ends early")?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4 bytes")))
    }

    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8, 8)?.try_into().expect("8 bytes")))
    }

    fn string(&mut self) -> Result<String> {
        let n = self.u32()? as usize;
        let bytes = self.take(n, 1)?;
        let bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        Ok(String::from_utf8_lossy(bytes).into_owned())
    }

    fn f64s(&mut self, n: usize) -> Result<Vec<f64>> {
        (0..n).map(|_| self.f64()).collect()
    }

    fn seq_f64(&mut self) -> Result<Vec<f64>> {
        let n = self.u32()? as usize;
        if n > self.data.len() {
            bail!("CDR sequence of {n} doubles in a {}-byte message", self.data.len());
        }
        self.f64s(n)
    }

    /// std_msgs/Header: the stamp in seconds.
    fn header(&mut self) -> Result<f64> {
        let sec = self.u32()? as i32;
        let nsec = self.u32()?;
        self.string()?;
        Ok(sec as f64 + nsec as f64 * 1e-9)
    }
}

#[derive(Clone, Debug)]
struct JointState {
    name: Vec<String>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    effort: Vec<f64>,
}

/// How far past its limits (rad) a logged joint position is refused: a real robot's
/// joints stay within them, up to sensor noise and a little overshoot.
const FAR_PAST_LIMIT: f64 = 1.0;

fn joint_state(data: &[u8]) -> Result<JointState> {
    let mut c = Cdr::new(data)?;
    c.header()?;
    let n = c.u32()? as usize;
    if n > data.len() {
        bail!("JointState with {n} names in a {}-byte message", data.len());
    }
    let name: Vec<String> = (0..n).map(|_| c.string()).collect::<Result<_>>()?;
    let js = JointState { name, position: c.seq_f64()?, velocity: c.seq_f64()?, effort: c.seq_f64()? };
    // sensor_msgs/JointState: each array is empty or one value per name.
    for (what, v) in [("positions", &js.position), ("velocities", &js.velocity), ("efforts", &js.effort)] {
        if !v.is_empty() && v.len() != n {
            bail!("JointState with {n} names and {} {what} (each array is empty or one per name)", v.len());
        }
    }
    Ok(js)
}

#[derive(Clone, Debug)]
struct Imu {
    orientation: UnitQuaternion<f64>,
    angular_velocity: Vector3<f64>,
}

fn imu(data: &[u8]) -> Result<Imu> {
    let mut c = Cdr::new(data)?;
    c.header()?;
    let q = c.f64s(4)?;
    c.f64s(9)?;
    let w = c.f64s(3)?;
    let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
    if !(quat.norm() > 0.5 && quat.norm() < 1.5) {
        bail!("IMU orientation {q:?} is not a unit quaternion");
    }
    Ok(Imu { orientation: UnitQuaternion::from_quaternion(quat), angular_velocity: Vector3::new(w[0], w[1], w[2]) })
}

/// nav_msgs/Odometry: the twist's linear part (child frame, i.e. the base).
fn odometry(data: &[u8]) -> Result<Vector3<f64>> {
    let mut c = Cdr::new(data)?;
    c.header()?;
    c.string()?;
    c.f64s(7 + 36)?;
    let v = c.f64s(3)?;
    anyhow::ensure!(v.iter().all(|x| x.is_finite()), "its twist {v:?} is not finite (is the topic nav_msgs/Odometry?)");
    Ok(Vector3::new(v[0], v[1], v[2]))
}

#[derive(Clone, Debug)]
pub struct Ros2Topics {
    pub joints: String,
    pub imu: String,
    /// Commanded joint positions (JointState); without it the action is the next
    /// sample's measured position (a proxy, said in a warning).
    pub command: Option<String>,
    /// Base velocity (nav_msgs/Odometry, twist in the base frame); without it the
    /// observation's base linear velocity is zero (a warning says so).
    pub odometry: Option<String>,
    /// Align the topics on their messages' header stamps (when each was measured)
    /// instead of the bag's log time (when the recorder received it, after each topic's
    /// own transport delay).
    pub header_stamps: bool,
}

impl Default for Ros2Topics {
    fn default() -> Self {
        Self { joints: "/joint_states".into(), imu: "/imu".into(), command: None, odometry: None, header_stamps: false }
    }
}

/// A message's std_msgs/Header stamp in ns since the epoch (every type imported begins
/// with one; a simulation's clock starts at 0).
fn header_stamp_ns(data: &[u8]) -> Result<u64> {
    let mut c = Cdr::new(data)?;
    let (sec, nsec) = (c.u32()? as i32, c.u32()?);
    if sec < 0 || nsec >= 1_000_000_000 {
        bail!("its header stamp ({sec} s, {nsec} ns) is not a time");
    }
    Ok(sec as u64 * 1_000_000_000 + nsec as u64)
}

/// The longest time without a message on a topic that resampling bridges (s).
const MAX_GAP_S: f64 = 1.0;
/// How far back a topic's log time may step in file order (messages written a little
/// out of order), in ns.
const MAX_BACKWARDS_NS: u64 = 100_000_000;
/// The most control steps one import makes (a day at 50 Hz is 4.3 million).
const MAX_TICKS: usize = 10_000_000;

/// What an import did, for the command's report.
#[derive(Clone, Debug)]
pub struct ImportReport {
    pub transitions: usize,
    pub seconds: f64,
    pub warnings: Vec<String>,
    pub stats: Stats,
}

/// `targets` clamped to the robot's joint limits, as a simulated step executes them
/// (collected actions are the executed, clamped targets), and how many were past them.
fn within_limits(robot: &Robot, targets: &[f64]) -> (Vec<f64>, usize) {
    let joints = &robot.model.joints;
    let past = targets.iter().zip(joints).filter(|(t, j)| **t < j.lower || **t > j.upper).count();
    (targets.iter().zip(joints).map(|(t, j)| t.clamp(j.lower, j.upper)).collect(), past)
}

/// Converts the bag at `bag` for `robot` into the dataset `out` (task label `task`).
pub fn import(bag: &Path, robot: &Robot, topics: &Ros2Topics, control_hz: f64, task: &str, out: &Path) -> Result<ImportReport> {
    crate::sim::check_control_hz(control_hz)?;
    // Log times stay integer nanoseconds until made relative to the first message:
    // absolute epoch seconds in f64 are only good to ~0.2 us, which moved samples
    // stamped on a control tick to the tick before.
    let mut raw: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    let wanted: Vec<&String> = [Some(&topics.joints), Some(&topics.imu), topics.command.as_ref(), topics.odometry.as_ref()].into_iter().flatten().collect();
    // Channel id -> (topic, message encoding).
    let mut channels: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut on_record = |r: Record<'_>| -> Result<()> {
        // Ctrl-C or SIGTERM (once `interrupt::watch` runs): nothing is written yet.
        crate::interrupt::check()?;
        match r {
            Record::Channel(c) => {
                channels.insert(c.id, (c.topic, c.message_encoding));
            }
            Record::Message { header, data } => {
                let (topic, encoding) = channels.get(&header.channel_id).with_context(|| format!("a message on channel {} before that channel's record", header.channel_id))?;
                if wanted.contains(&topic) {
                    if encoding != "cdr" {
                        bail!("topic {topic} is '{encoding}', expected ROS 2 CDR");
                    }
                    let t = if topics.header_stamps {
                        header_stamp_ns(&data).with_context(|| format!("a message on {topic} at log time {} ns", header.log_time))?
                    } else {
                        header.log_time
                    };
                    raw.entry(topic.clone()).or_default().push((t, data.into_owned()));
                }
            }
            _ => {}
        }
        Ok(())
    };
    let stopped = read_top_level(bag, |item| match item {
        TopLevel::Record(r) => on_record(r),
        TopLevel::Chunk(body) => chunk_records(body, &mut on_record),
    })
    .with_context(|| format!("cannot import {}", bag.display()))?;
    match stopped {
        Some(not @ Stop::NotMcap) => bail!("{} is {not}: a bag recorded with `ros2 bag record -s mcap` is one", bag.display()),
        Some(e) => bail!("{} is not a readable MCAP file: {e}", bag.display()),
        None => {}
    }
    // Messages a little out of order are sorted below; a topic whose time jumps back
    // further is two logs in one file, which sorting would interleave.
    let clock = if topics.header_stamps { "header stamp" } else { "log time" };
    for (topic, msgs) in &raw {
        // A topic stamped 0 throughout is one whose publisher does not stamp (a
        // simulation's clock starts at 0, and goes on).
        if topics.header_stamps && msgs.len() > 1 && msgs.iter().all(|(t, _)| *t == 0) {
            bail!("{}: on {topic} every message's header stamp is 0 (its publisher does not stamp them): import it on the log time, without --header-stamps", bag.display());
        }
        if let Some(k) = (1..msgs.len()).find(|&k| msgs[k - 1].0.saturating_sub(msgs[k].0) > MAX_BACKWARDS_NS) {
            let back = (msgs[k - 1].0 - msgs[k].0) as f64 * 1e-9;
            bail!(
                "{}: on {topic} the {clock} goes back {back:.3} s at message {k}: two logs in one file, or a clock that was set back while recording? (split the bag at that message, by message order: a cut by time cannot part times that overlap; then import the parts on their own)",
                bag.display()
            );
        }
    }
    let t_first = raw.values().flat_map(|v| v.iter().map(|(t, _)| *t)).min().unwrap_or(0);
    let mut series: BTreeMap<String, Vec<(f64, Vec<u8>)>> =
        raw.into_iter().map(|(k, v)| (k, v.into_iter().map(|(t, d)| ((t - t_first) as f64 * 1e-9, d)).collect())).collect();
    for t in &wanted {
        if !series.contains_key(*t) {
            let mut all: Vec<&str> = channels.values().map(|(topic, _)| topic.as_str()).collect();
            all.sort_unstable();
            all.dedup();
            bail!("{}: no messages on {t} (the file's topics: {})", bag.display(), if all.is_empty() { "none".to_string() } else { all.join(", ") });
        }
    }
    for s in series.values_mut() {
        s.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    // Resampled on the control grid from where every topic has begun to where the
    // first one ends (zero-order hold).
    let start = series.values().map(|s| s[0].0).fold(f64::NEG_INFINITY, f64::max);
    let end = series.values().map(|s| s[s.len() - 1].0).fold(f64::INFINITY, f64::min);
    // The hold bridges a short dropout; a long one would repeat one sample for seconds
    // (and a clock jump of years asked for terabytes), so it is refused.
    let mut warnings = Vec::new();
    for (topic, s) in &series {
        let within = s.windows(2).filter(|w| w[1].0 > start && w[0].0 < end).map(|w| (w[1].0 - w[0].0, w[0].0));
        let Some((gap, at)) = within.max_by(|a, b| a.0.total_cmp(&b.0)) else { continue };
        if gap > MAX_GAP_S {
            bail!("{}: {topic} has no message for {gap:.3} s after {at:.3} s (at most {MAX_GAP_S} s is bridged); split the bag at the gap", bag.display());
        }
        // Named when it is longer than two control periods and than three of the topic's own.
        let mut periods: Vec<f64> = s.windows(2).map(|w| w[1].0 - w[0].0).collect();
        periods.sort_by(f64::total_cmp);
        let median = periods.get(periods.len() / 2).copied().unwrap_or(0.0);
        if gap > (2.0 / control_hz).max(3.0 * median) {
            warnings.push(format!("{topic}: the longest gap, {:.0} ms after {at:.3} s, is held at its last sample", gap * 1e3));
        }
    }
    let decode_js = |topic: &str| -> Result<Vec<(f64, JointState)>> {
        series[topic].iter().map(|(t, d)| Ok((*t, joint_state(d).with_context(|| format!("{}: bad JointState on {topic} at {t:.3} s", bag.display()))?))).collect()
    };
    let joints = decode_js(&topics.joints)?;
    let imus: Vec<(f64, Imu)> = series[&topics.imu].iter().map(|(t, d)| Ok((*t, imu(d).with_context(|| format!("{}: bad Imu on {} at {t:.3} s", bag.display(), topics.imu))?))).collect::<Result<_>>()?;
    let commands = topics.command.as_deref().map(decode_js).transpose()?;
    let odom: Option<Vec<(f64, Vector3<f64>)>> = topics
        .odometry
        .as_deref()
        .map(|topic| series[topic].iter().map(|(t, d)| Ok((*t, odometry(d).with_context(|| format!("{}: bad Odometry on {topic} at {t:.3} s", bag.display()))?))).collect::<Result<_>>())
        .transpose()?;

    // Each robot joint's index in a JointState, by name.
    let index = |js: &JointState, what: &str| -> Result<Vec<usize>> {
        // One of the robot's joints named twice is two positions for one joint (and,
        // often, another missing); a joint the robot has not is not read.
        let robots = |n: &String| robot.model.joints.iter().any(|j| j.name == *n);
        if let Some((k, n)) = js.name.iter().enumerate().find(|(k, n)| robots(n) && js.name[..*k].contains(n)) {
            bail!("{}: {what} names joint '{n}' twice (entries {} and {k})", bag.display(), js.name.iter().position(|m| m == n).unwrap_or(0));
        }
        robot
            .model
            .joints
            .iter()
            .map(|j| js.name.iter().position(|n| *n == j.name).with_context(|| format!("{}: {what} has no joint '{}' of robot {}", bag.display(), j.name, robot.config.name)))
            .collect()
    };
    if commands.is_none() {
        warnings.push("no command topic: the action is the next sample's measured joint position".to_string());
    }
    if odom.is_none() {
        warnings.push("no odometry topic: base linear velocity is 0 in the observation and the reward has no progress term".to_string());
    }
    warnings.push("no gait clock in a real log: clock_sin/cos are 0/1".to_string());

    let dt = 1.0 / control_hz;
    // The grid's phase from the command topic (its first message at or after the
    // start); each tick samples the observation topics at the tick, and takes the
    // first command at or after the joint sample it used, before the next tick (the
    // controller's answer to that state, whatever its jitter), else the command in
    // force. On a grid phased by whichever topic began last, a command published just
    // after its state (1 ms) was paired with the state before, or not, by the topics'
    // start order alone; commands slower than the grid hold, the observations go on.
    let start = match &topics.command {
        Some(c) => series[c].iter().map(|m| m.0).find(|&t| t >= start - dt * 1e-3).unwrap_or(start),
        None => start,
    };
    if end < start || (end - start) / dt < 2.0 {
        bail!("{}: the topics overlap for less than 3 control steps", bag.display());
    }
    if (end - start) / dt >= MAX_TICKS as f64 {
        bail!("{}: {:.0} s of log is over {MAX_TICKS} control steps at {control_hz} Hz; split the bag", bag.display(), end - start);
    }
    let ticks = ((end - start) / dt).floor() as usize + 1;
    // The latest sample at tick t; one stamped on the tick belongs to it, within a
    // thousandth of a period.
    let tol = dt * 1e-3;
    fn at<T>(s: &[(f64, T)], t: f64, tol: f64) -> &T {
        &s[index_at(s, t, tol)].1
    }
    fn index_at<T>(s: &[(f64, T)], t: f64, tol: f64) -> usize {
        s.partition_point(|(ts, _)| *ts <= t + tol).saturating_sub(1)
    }
    let reward = Reward::for_robot(robot);
    // Recorded on a robot (or another simulator): not our physics.
    let lay = crate::data::Layout { physics: None, ..crate::data::collect::layout(robot, task, &crate::sim::SimParams { control_hz, ..Default::default() }) };
    let n = robot.model.joints.len();
    let mut obs_rows = Vec::with_capacity(ticks);
    let mut actions = Vec::with_capacity(ticks);
    let mut rewards = Vec::with_capacity(ticks);
    let mut first_heading = None;
    let (mut poses, mut velocities) = (Vec::with_capacity(ticks), Vec::with_capacity(ticks));
    let mut prev_action = vec![0.0; n];
    let (mut no_velocity, mut no_effort, mut clamped) = (false, false, 0usize);
    for k in 0..ticks {
        crate::interrupt::check()?;
        let t = start + k as f64 * dt;
        let js_index = index_at(&joints, t, tol);
        let (js_time, js) = (joints[js_index].0, &joints[js_index].1);
        let command = commands.as_ref().map(|c| {
            let answer = c.partition_point(|(tc, _)| *tc < js_time - tol);
            let i = if answer < c.len() && c[answer].0 < t + dt - tol { answer } else { index_at(c, t, tol) };
            &c[i].1
        });
        let idx = index(js, &topics.joints)?;
        let q: Vec<f64> = idx.iter().map(|&i| js.position.get(i).copied().unwrap_or(f64::NAN)).collect();
        if let Some(j) = q.iter().position(|v| !v.is_finite()) {
            let why = if js.position.get(idx[j]).is_some() { "a non-finite position" } else { "no position" };
            bail!("{}: {} at {t:.3} s has {why} for {}", bag.display(), topics.joints, robot.model.joints[j].name);
        }
        // JointState may leave velocity empty: then the change from the topic's
        // message before this one, over their own time apart (a dropped message, a
        // topic slower or faster than the grid); 0 at the topic's first message. Said
        // in a warning: it had been 0 all through, silently, and with it the reward's
        // energy term.
        // (Looked up only where a velocity is missing: the names' match costs every tick.)
        let missing = idx.iter().any(|&i| js.velocity.get(i).is_none());
        let before = js_index.checked_sub(1).map(|b| &joints[b]).filter(|(tb, _)| missing && *tb < js_time);
        let before_idx = before.map(|(_, b)| index(b, &topics.joints)).transpose()?;
        let qd: Vec<f64> = idx
            .iter()
            .enumerate()
            .map(|(j, &i)| {
                js.velocity.get(i).copied().unwrap_or_else(|| {
                    no_velocity = true;
                    match (before, &before_idx) {
                        (Some((tb, b)), Some(bi)) => b.position.get(bi[j]).map_or(0.0, |qb| (q[j] - qb) / (js_time - tb)),
                        _ => 0.0,
                    }
                })
            })
            .collect();
        // A continuous joint (limits +-pi) may log an unwrapped angle.
        let far = |j: usize, v: f64| {
            let s = &robot.model.joints[j];
            let continuous = s.lower <= -std::f64::consts::PI + 1e-6 && s.upper >= std::f64::consts::PI - 1e-6;
            !continuous && (v < s.lower - FAR_PAST_LIMIT || v > s.upper + FAR_PAST_LIMIT)
        };
        // Each input named where it is not a number (the written episode would only say
        // which transition).
        let effort: Vec<f64> = idx
            .iter()
            .map(|&i| {
                js.effort.get(i).copied().unwrap_or_else(|| {
                    no_effort = true;
                    0.0
                })
            })
            .collect();
        for (what, values) in [("velocity", &qd), ("effort", &effort)] {
            if let Some(j) = values.iter().position(|v| !v.is_finite()) {
                bail!("{}: {} at {t:.3} s has a non-finite {what} for {}", bag.display(), topics.joints, robot.model.joints[j].name);
            }
        }
        if let Some((j, v)) = q.iter().enumerate().find(|(j, v)| far(*j, **v)) {
            bail!("{}: {} at {t:.3} s puts {} at {v} rad, far outside its limits [{:.3}, {:.3}] (not this robot's joint, or not radians?)", bag.display(), topics.joints, robot.model.joints[j].name, robot.model.joints[j].lower, robot.model.joints[j].upper);
        }
        let im = at(&imus, t, tol);
        if !(im.orientation.coords.iter().chain(im.angular_velocity.iter()).all(|v| v.is_finite())) {
            bail!("{}: {} at {t:.3} s has a non-finite orientation or angular velocity", bag.display(), topics.imu);
        }
        let inv = im.orientation.inverse();
        let gravity = inv * Vector3::new(0.0, 0.0, -1.0);
        let linvel = odom.as_ref().map(|o| *at(o, t, tol)).unwrap_or_else(Vector3::zeros);
        if !linvel.iter().all(|v| v.is_finite()) {
            bail!("{}: {} at {t:.3} s has a non-finite linear velocity", bag.display(), topics.odometry.as_deref().unwrap_or("odometry"));
        }
        let targets: Vec<f64> = match command {
            Some(cmd) => index(cmd, topics.command.as_deref().unwrap_or(""))?.iter().map(|&i| cmd.position.get(i).copied().unwrap_or(f64::NAN)).collect(),
            None => {
                let next = at(&joints, t + dt, tol);
                index(next, &topics.joints)?.iter().map(|&i| next.position.get(i).copied().unwrap_or(f64::NAN)).collect()
            }
        };
        if targets.iter().any(|v| !v.is_finite()) {
            bail!("{}: commanded positions at {t:.3} s are missing or not finite", bag.display());
        }
        let (targets, past) = within_limits(robot, &targets);
        clamped += past;
        let action = action_of_targets(robot, &targets);
        // The observation from the measured signals; no gait clock in a real log (phase 0).
        let s = assemble(robot, &gravity, &im.angular_velocity, &linvel, &q, &qd, &prev_action, 0.0);
        // Reward: progress along the heading at the start, power from effort x velocity.
        let (_, _, yaw) = im.orientation.euler_angles();
        let heading = *first_heading.get_or_insert(yaw);
        let world_v = im.orientation * linvel;
        let v_dir = world_v.x * heading.cos() + world_v.y * heading.sin();
        let power: f64 = effort.iter().zip(&qd).map(|(e, v)| (e * v).abs()).sum();
        let r = reward.of(if odom.is_some() { v_dir } else { 0.0 }, power, false);
        if !(r.is_finite() && r.abs() <= MAX_VALUE as f64) {
            bail!("{}: at {t:.3} s the reward is {r:e} (power from {}'s effort x velocity {power:e} W), past the {MAX_VALUE:e} a dataset holds", bag.display(), topics.joints);
        }
        rewards.push(r);
        // Base pose: orientation from the IMU, position unknown (0); velocity in the world frame.
        let o = im.orientation.coords;
        poses.push([0.0, 0.0, 0.0, o.x, o.y, o.z, o.w]);
        let w = im.orientation * im.angular_velocity;
        velocities.push([world_v.x, world_v.y, world_v.z, w.x, w.y, w.z]);
        // Finite in f64 is not yet a dataset's value (1e300 rad/s; or 1e7 rad/s, a
        // difference over stamps a microsecond apart): said here, with its time and name.
        for (what, values, names) in [("observation", &s, &lay.obs_names), ("action", &action, &lay.action_names)] {
            if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !(v.is_finite() && v.abs() <= MAX_VALUE as f64)) {
                bail!("{}: at {t:.3} s {what} component '{}' is {v:e}, past the {MAX_VALUE:e} a dataset holds", bag.display(), names[i]);
            }
        }
        obs_rows.push(s);
        prev_action = action.clone();
        actions.push(action);
    }
    if no_velocity {
        warnings.push(format!("{} carries no joint velocities: qd is each joint's position change from the topic's message before, over their time apart", topics.joints));
    }
    if no_effort {
        warnings.push(format!("{} carries no joint efforts: the reward's energy term is 0", topics.joints));
    }
    if clamped > 0 {
        warnings.push(format!("{clamped} target joint positions (commanded, or the next measured without a command topic) were past their joint limits and are taken clamped, as the simulation executes a target"));
    }
    debug_assert_eq!(lay.obs_names.len(), obs_rows[0].len());
    crate::interrupt::check()?;
    let mut writer = DatasetWriter::create(out, lay)?;
    let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let steps = ticks - 1; // the last sample has no next observation
    let transitions: Vec<Transition> = (0..steps)
        .map(|k| Transition {
            episode: 0,
            step: k as u32,
            obs: f(&obs_rows[k]),
            action: f(&actions[k]),
            // As in simulation: the reward scores the state the step led to.
            reward: rewards[k + 1] as f32,
            next_obs: f(&obs_rows[k + 1]),
            done: k + 1 == steps,
            terminated: false,
            base_pose: f(&poses[k + 1]),
            base_velocity: f(&velocities[k + 1]),
        })
        .collect();
    let episode = Episode {
        episode: 0,
        robot: robot.config.name.clone(),
        task: task.into(),
        seed: 0,
        steps: steps as u32,
        termination: super::messages::LOG_END.into(),
        style_names: vec![],
        style_values: vec![],
    };
    // A failed import leaves no `.partial` behind (the next one would take it over).
    if let Err(e) = writer.write_episode(&episode, &transitions) {
        super::store::discard_saying(writer);
        return Err(e.context(format!("{}: the values imported from {}", out.display(), bag.display())));
    }
    let stats = writer.finish()?;
    // Said by the caller (`dldl dataset import-ros2` prints each as a note).
    Ok(ImportReport { transitions: steps, seconds: steps as f64 * dt, warnings, stats })
}

#[cfg(test)]
mod tests {
    /// A target past a limit is taken at the limit and counted; one within is kept.
    #[test]
    fn targets_past_the_joint_limits_are_clamped_and_counted() {
        let robot = crate::robot::Robot::by_name("g1").unwrap();
        let joints = &robot.model.joints;
        let mut targets: Vec<f64> = joints.iter().map(|j| 0.5 * (j.lower + j.upper)).collect();
        targets[3] = joints[3].upper + 1.0;
        targets[5] = joints[5].lower - 0.1;
        let (clamped, past) = super::within_limits(&robot, &targets);
        assert_eq!(past, 2);
        assert_eq!((clamped[3], clamped[5], clamped[0]), (joints[3].upper, joints[5].lower, targets[0]));
    }
}
