//! `dldl bench sim`: physics steps per second, robots standing under the balance loop.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};

use crate::control::stand::run_standing;
use crate::control::StandController;
use crate::robot::Robot;
use crate::sim::{use_mass_matrix, MassMatrix, Sim, SimParams};

#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Physics steps/s for each robot standing, one thread.
    Sim(SimBenchArgs),
    /// Dataset write and read rates and bytes per transition, on synthetic G1-sized data.
    Dataset(DatasetBenchArgs),
    /// Walking controller: compute time per control step and real-time factor of sim + controller.
    Controller(ControllerBenchArgs),
    /// One Algorithm 1 iteration at Table II sizes on random data (compare with
    /// ../shared/bench/torch_dldl_step.py at the same dimensions and threads).
    Train(TrainBenchArgs),
    /// Fused action at batch 1 (policy pi plus the PoE, Eqs. 36-38) and a fused rollout's real-time factor.
    Fused(FusedBenchArgs),
    /// The lab's loop without a window: real-time factor with logging off and on.
    Lab(LabBenchArgs),
}

#[derive(clap::Args, Debug)]
pub struct LabBenchArgs {
    /// Model to act with (default: the shipped G1 open-zone model).
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// A second robot beside the first (the lab's side-by-side view).
    #[arg(long)]
    pub second: bool,
    /// Rounds, each running the bare rollout, the loop logging off and logging on for
    /// seconds/rounds: interleaved so a machine's drift in speed hits all three alike.
    /// Each keeps its state (and its recording) from round to round.
    #[arg(long, default_value_t = 4)]
    pub rounds: usize,
    /// Also record to a file with the panel's record toggle (a second stream, flushed
    /// once per simulated second), as the lab does while recording.
    #[arg(long)]
    pub record: bool,
    /// Where the logging loop's stream goes: an .rrd file (as `dldl record` writes), or
    /// the embedded viewer's in-process channel (as the lab window sends; a thread takes
    /// the messages and drops them, so the viewer's own ingestion is not timed).
    #[arg(long, value_enum, default_value_t = LogTo::Rrd)]
    pub to: LogTo,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum LogTo {
    Rrd,
    Viewer,
}

#[derive(clap::Args, Debug)]
pub struct FusedBenchArgs {
    /// A DLDL checkpoint; without one, an untrained Table II-sized G1 policy (same cost).
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Timed fused actions.
    #[arg(long, default_value_t = 5000, value_parser = parse_fused_iters)]
    pub iters: usize,
    /// Simulated seconds of the timed rollout.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
}

#[derive(clap::Args, Debug)]
pub struct TrainBenchArgs {
    /// Robot whose observation/action sizes to use (G1: 80 and 23).
    #[arg(long, default_value = "g1")]
    pub robot: String,
    /// Timed iterations (after the warm-up), an even number: the policy updates every
    /// 2nd iteration, so the times are taken in pairs.
    #[arg(long, default_value_t = 40, value_parser = parse_even_iters)]
    pub iters: usize,
    /// Iterations run before the timed ones (not timed), at most 1000000.
    #[arg(long, default_value_t = 6, value_parser = parse_warmup)]
    pub warmup: usize,
    /// CPU threads for the tensor kernels.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Override a config field (e.g. --set batch_size=128).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Where the tensors live: cpu, or cuda / libtorch in a build with that feature.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

#[derive(clap::Args, Debug)]
pub struct ControllerBenchArgs {
    /// Robots to time.
    #[arg(long, value_delimiter = ',', default_value = "g1,h1_2")]
    pub robots: Vec<String>,
    /// Simulated seconds of walking per robot.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
}

/// The most transitions `bench dataset` writes (~4.7 GB).
const MAX_BENCH_TRANSITIONS: usize = 10_000_000;

#[derive(clap::Args, Debug)]
pub struct DatasetBenchArgs {
    /// Transitions to write, then read back whole into memory (at most 10 million:
    /// ~4.7 GB on disk).
    #[arg(long, default_value_t = 1_000_000)]
    pub transitions: usize,
    /// Where to write the scratch file (removed afterwards; must not exist).
    #[arg(long, default_value = "datasets/bench.mcap")]
    pub out: std::path::PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct SimBenchArgs {
    /// Robots to time.
    #[arg(long, value_delimiter = ',', default_value = "g1,h1_2")]
    pub robots: Vec<String>,
    /// Physics steps (s) to time.
    #[arg(long, value_delimiter = ',', default_value = "0.002,0.005")]
    pub dt: Vec<f64>,
    /// Solver substeps per physics step.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub iterations: Vec<usize>,
    /// Simulated seconds per configuration.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Mass-matrix assembly to time, each in turn: our patched rapier's and the published one's.
    #[arg(long, value_delimiter = ',', default_value = "patched,dense")]
    pub mass_matrix: Vec<MassMatrix>,
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Sim(a) => sim(a),
        BenchCommand::Dataset(a) => dataset(a),
        BenchCommand::Train(a) => train(a),
        BenchCommand::Controller(a) => controller(a),
        BenchCommand::Fused(a) => fused(a),
        BenchCommand::Lab(a) => lab(a),
    }
}

/// Median and 99th percentile of the fused-action latency over observations the
/// baseline visits, then a fused rollout (x = -2.4) timed whole and by part.
fn fused(a: FusedBenchArgs) -> Result<()> {
    use crate::eval::{Execution, Rollout};
    use crate::learn::act::Policy;
    crate::control::episode::control_steps_for("--seconds", a.seconds, SimParams::default().control_hz)?;
    let ck = match &a.checkpoint {
        Some(p) => crate::learn::Checkpoint::read(p)?,
        None => {
            let dir = std::env::temp_dir().join(format!("dldl-bench-fused-{}", std::process::id()));
            let robot = Robot::by_name("g1")?.for_walking();
            let layout = crate::data::collect::layout(&robot, "open", &SimParams::default());
            let config = crate::learn::TrainConfig::default();
            let dims = crate::learn::Dims { state: layout.obs_names.len(), action: layout.action_names.len(), latent: config.latent_dim };
            let dldl = crate::learn::Dldl::new(config, dims, &crate::learn::device("cpu")?);
            let norm = crate::learn::data::Normalizer { mean: vec![0.0; dims.state], std: vec![1.0; dims.state] };
            let path = dir.join("untrained.safetensors");
            crate::learn::checkpoint::save(&dldl, &layout, &norm, &path)?;
            let ck = crate::learn::Checkpoint::read(&path);
            let _ = std::fs::remove_dir_all(&dir);
            ck?
        }
    };
    let robot = Arc::new(Robot::by_name(&ck.layout.robot)?.for_walking());
    let policy = Arc::new(Policy::from_checkpoint(&ck)?);
    let z = vec![0.25f32; policy.latent_dim];
    // The supplement's x, for the timed fusion, the comparison and the rollout alike.
    let x = -2.4;
    let task = ck.layout.task.clone();
    let scene = crate::sim::scene::default_scene_path();
    // Observations and Phi's actions from the baseline walking the task.
    let mut r = Rollout::new(&robot, &scene, &task, SimParams::default(), 4.0, 0)?;
    let mut samples = vec![];
    while !r.is_over() {
        let obs = r.ep.observation().to_vec();
        let s = r.step()?;
        samples.push((obs, s.step.mu_phi.clone()));
    }
    let (lower, upper) = crate::sim::observation::action_limits(&robot);
    // pi on each state, once: checked here (NaN weights would time a fallback and
    // compare NaN with NaN as "no change"), compared with the f32 network below.
    let name = a.checkpoint.as_ref().map_or("the untrained policy".to_string(), |p| p.display().to_string());
    let outputs = samples.iter().map(|(obs, _)| policy.act(obs, &z)).collect::<Result<Vec<_>>>()?;
    if let Some(k) = outputs.iter().position(|d| !d.mean.iter().chain(&d.var).all(|v| v.is_finite())) {
        anyhow::bail!("{name}: pi's output is not finite on state {k} of the baseline walk (NaN or infinite weights?)");
    }
    let mut times = Vec::with_capacity(a.iters);
    for i in 0..a.iters {
        let (obs, mu_phi) = &samples[i % samples.len()];
        let t = Instant::now();
        let d = policy.act(obs, &z)?;
        let f = crate::control::poe::fuse_checked(mu_phi, x, &d.mean, &d.var, &lower, &upper)?;
        std::hint::black_box(&f);
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    // What the f16 weights change: pi's mean against the f32 network on the same inputs.
    let exact = Policy::exact_from_checkpoint(&ck)?;
    let mut max_diff = 0f64;
    for ((obs, _), h) in samples.iter().zip(&outputs) {
        let e = exact.act(obs, &z)?;
        max_diff = h.mean.iter().zip(&e.mean).map(|(a, b)| (a - b).abs()).fold(max_diff, f64::max);
    }
    times.sort_by(|x, y| x.total_cmp(y));
    let pct = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
    println!("fused action at batch 1 (pi {}x{} + PoE), one thread: median {:.1} us, p99 {:.1} us over {} calls", ck.config.policy_layers, ck.config.policy_hidden, pct(0.5), pct(0.99), a.iters);
    let t = Instant::now();
    for (obs, _) in samples.iter().cycle().take(1000) {
        std::hint::black_box(exact.act(obs, &z)?);
    }
    println!(
        "  with f32 weights: mean {:.1} us per action; f16 changes pi's mean by at most {max_diff:.2e} action units over {} states",
        t.elapsed().as_secs_f64() * 1e3,
        samples.len()
    );
    // How far pi is from Phi on Phi's own states, the data's distribution (the dataset is
    // Phi's actions plus noise): a policy that learned the data stays close and inside the
    // joint limits here, before any closed-loop drift. pi's std decides its weight in the
    // fused action (Eq. 38): an overconfident pi takes the action from Phi wherever it is.
    let m = pi_against_phi(&policy, &z, &samples, x, &lower, &upper)?;
    let worst = (0..m.gap.len()).max_by(|&i, &j| m.gap[i].total_cmp(&m.gap[j])).context("no joints")?;
    println!(
        "  on Phi's own states: pi's mean past a joint limit on {:.1} % of {} states; mean |pi - Phi| {:.3} action units over joints, largest {} {:.3}",
        100.0 * m.past,
        samples.len(),
        m.gap.iter().sum::<f64>() / m.gap.len() as f64,
        robot.model.joints[worst].name,
        m.gap[worst]
    );
    println!(
        "  pi's std {:.3} action units (mean over joints); |pi - Phi| is {:.1} of pi's stds (0.8 if its std were honest); Phi's weight in mu_f at x = {x}: {:.3}",
        m.std, m.error_in_stds, m.phi_weight
    );
    let mut r = Rollout::new(&robot, &scene, &task, SimParams::default(), a.seconds, 0)?.with_policy(policy, z, Execution::Fused { x, stochastic: false })?;
    let t = Instant::now();
    let o = r.run(|_, _| Ok(()))?;
    let wall = t.elapsed().as_secs_f64();
    println!(
        "fused rollout on {task}: {:.1} s simulated in {wall:.2} s wall = {:.1}x real time ({} steps, {}, {} fallbacks)",
        r.ep.sim.time(),
        r.ep.sim.time() / wall,
        o.survival_steps,
        o.ending,
        o.fallbacks.total()
    );
    Ok(())
}

/// How pi's action compares with Phi's on the same states (`pi_against_phi`).
#[derive(Debug)]
struct PiVsPhi {
    /// Per joint, the mean |mu_pi - mu_Phi|.
    gap: Vec<f64>,
    /// Share of the states on which pi's mean is past a joint limit.
    past: f64,
    /// pi's standard deviation, mean over joints and states.
    std: f64,
    /// The mean of |mu_pi - mu_Phi| / sigma_pi: about 0.8 for a policy whose std is
    /// honest about its error (the mean |N(0, 1)|), far more for an overconfident one.
    error_in_stds: f64,
    /// Phi's weight in the fused mean (Eq. 38), mean over joints and states, at `x`.
    phi_weight: f64,
}

/// pi against Phi on `samples` (observation, Phi's mean action), with the PoE at `x`.
fn pi_against_phi(policy: &crate::learn::act::Policy, z: &[f32], samples: &[(Vec<f64>, Vec<f64>)], x: f64, lower: &[f64], upper: &[f64]) -> Result<PiVsPhi> {
    ensure!(!samples.is_empty(), "no states to compare pi and Phi on");
    let mut gap = vec![0.0; lower.len()];
    let (mut past, mut std, mut error_in_stds, mut phi_weight) = (0usize, 0.0, 0.0, 0.0);
    for (obs, mu_phi) in samples {
        let d = policy.act(obs, z)?;
        for (j, (p, f)) in d.mean.iter().zip(mu_phi).enumerate() {
            let sigma = d.var[j].sqrt();
            gap[j] += (p - f).abs();
            std += sigma;
            error_in_stds += (p - f).abs() / sigma;
        }
        phi_weight += crate::control::poe::fuse(mu_phi, x, &d.mean, &d.var)?.phi_share();
        past += usize::from(crate::control::poe::within_bounds(&d.mean, lower, upper).is_err());
    }
    let (n, values) = (samples.len() as f64, (samples.len() * lower.len()) as f64);
    Ok(PiVsPhi {
        gap: gap.into_iter().map(|g| g / n).collect(),
        past: past as f64 / n,
        std: std / values,
        error_in_stds: error_in_stds / values,
        phi_weight: phi_weight / n,
    })
}

fn sim(a: SimBenchArgs) -> Result<()> {
    crate::control::episode::control_steps_for("--seconds", a.seconds, SimParams::default().control_hz)?;
    // Every value checked before the first is timed: a bad last one had failed after
    // the others' minutes.
    super::check_once("--robots", &a.robots)?;
    super::check_once("--dt", &a.dt)?;
    super::check_once("--iterations", &a.iterations)?;
    let kinds: Vec<String> = a.mass_matrix.iter().map(|m| format!("{m:?}").to_lowercase()).collect();
    super::check_once("--mass-matrix", &kinds)?;
    let robots = a.robots.iter().map(|n| Robot::by_name(n).map(Arc::new).context("--robots")).collect::<Result<Vec<_>>>()?;
    for &dt in &a.dt {
        for &iterations in &a.iterations {
            SimParams { dt, iterations: Some(iterations), ..SimParams::default() }.validate()?;
        }
    }
    println!("robot  dof  dt_ms  iters  mass_matrix  steps_per_s  controller_us  realtime_x  height_drift_mm  foot_slide_mm  result");
    for (name, robot) in a.robots.iter().zip(robots) {
        for &dt in &a.dt {
            for (&iterations, &mass_matrix) in a.iterations.iter().flat_map(|i| a.mass_matrix.iter().map(move |m| (i, m))) {
                use_mass_matrix(mass_matrix);
                let params = SimParams { dt, iterations: Some(iterations), ..SimParams::default() };
                let mut sim = Sim::new(robot.clone(), None, params)?;
                let ctrl = StandController::new(robot.clone());
                // The standing loop as `dldl stand` runs it; the controller's share is timed apart.
                let t = Instant::now();
                let rep = run_standing(&mut sim, &ctrl, a.seconds, |_, _, _, _| Ok(()))?;
                let total = t.elapsed().as_secs_f64();
                let state = sim.state();
                let reps = 200;
                let t = Instant::now();
                for _ in 0..reps {
                    std::hint::black_box(ctrl.act(&state));
                }
                let ctrl_s = t.elapsed().as_secs_f64() / reps as f64;
                let control_steps = (rep.seconds * params.control_hz).round();
                let physics_s = (total - ctrl_s * control_steps).max(1e-9);
                let steps = control_steps * params.substeps() as f64;
                println!(
                    "{:<6} {:>4} {:>6} {:>6} {:>12} {:>12.0} {:>14.1} {:>11.1} {:>16.2} {:>14.2}  {}",
                    name,
                    robot.model.joints.len(),
                    dt * 1e3,
                    iterations,
                    format!("{mass_matrix:?}").to_lowercase(),
                    steps / physics_s,
                    ctrl_s * 1e6,
                    rep.seconds / total,
                    rep.height_drift * 1e3,
                    rep.foot_slide * 1e3,
                    if rep.fall.is_some() { "FELL" } else { "standing" }
                );
            }
        }
    }
    use_mass_matrix(MassMatrix::Patched);
    Ok(())
}

/// Smooth pseudo-random signals (compress like sensor data, not like noise or zeros).
fn signal(t: usize, i: usize) -> f32 {
    let f = 0.05 + 0.013 * i as f64;
    ((t as f64 * f).sin() + 0.01 * (((t * 7919 + i * 104729) % 1000) as f64 / 1000.0)) as f32
}

fn dataset(a: DatasetBenchArgs) -> Result<()> {
    use crate::data::{read, DatasetWriter, Episode, Layout, Transition};
    let robot = Robot::by_name("g1")?;
    let obs_names = crate::sim::observation::layout(&robot);
    let action_names: Vec<String> = robot.model.joints.iter().map(|j| j.name.clone()).collect();
    let (od, ad) = (obs_names.len(), action_names.len());
    let layout = Layout { robot: "g1".into(), task: "open".into(), control_hz: 50.0, obs_names, action_names, physics: None };
    ensure!(a.transitions >= 1, "--transitions must be at least 1");
    ensure!(a.transitions <= MAX_BENCH_TRANSITIONS, "--transitions {} is past {MAX_BENCH_TRANSITIONS} (the file is read back whole into memory)", a.transitions);
    let per_episode = 1000;
    let episodes = a.transitions.div_ceil(per_episode);
    // The file is removed afterwards: never one that was there before.
    if a.out.exists() {
        bail!("--out {} exists; the bench writes a scratch file there and removes it, so give a new path", a.out.display());
    }
    crate::interrupt::watch()?;
    let t = Instant::now();
    let mut w = DatasetWriter::create(&a.out, layout)?;
    let mut written = 0;
    // The scratch file given up, and what became of it.
    let scrap = |w: crate::data::DatasetWriter| {
        let partial = w.partial().to_path_buf();
        let removed = if crate::data::store::discard_saying(w) { "was removed" } else { "could not be removed" };
        format!("the scratch file {} {removed}", partial.display())
    };
    for e in 0..episodes {
        if crate::interrupt::requested() {
            return Err(crate::interrupt::stopped(format!("stopped; {}", scrap(w))));
        }
        let n = per_episode.min(a.transitions - written);
        let ts: Vec<Transition> = (0..n)
            .map(|s| {
                let k = written + s;
                Transition {
                    episode: e as u32,
                    step: s as u32,
                    obs: (0..od).map(|i| signal(k, i)).collect(),
                    action: (0..ad).map(|i| signal(k, i + od)).collect(),
                    reward: signal(k, 999),
                    next_obs: (0..od).map(|i| signal(k + 1, i)).collect(),
                    done: s + 1 == n,
                    terminated: false,
                    base_pose: (0..7).map(|i| signal(k, 1000 + i)).collect(),
                    base_velocity: (0..6).map(|i| signal(k, 1010 + i)).collect(),
                }
            })
            .collect();
        let ep = Episode { episode: e as u32, robot: "g1".into(), task: "open".into(), seed: e as u64, steps: n as u32, termination: "time_limit".into(), ..Default::default() };
        if let Err(e) = w.write_episode(&ep, &ts) {
            // A scratch file left holding episodes would be refused by the next bench.
            return Err(e.context(scrap(w)));
        }
        written += n;
    }
    w.finish()?;
    let write_s = t.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&a.out)?.len();
    let t = Instant::now();
    let d = read(&a.out, false)?;
    let read_s = t.elapsed().as_secs_f64();
    std::fs::remove_file(&a.out)?;
    println!(
        "dataset bench: {} transitions ({od} obs, {ad} actions): write {:.0}/s ({write_s:.2} s incl. making the data), read into arrays {:.0}/s ({read_s:.2} s), {:.0} bytes/transition",
        d.len(),
        written as f64 / write_s,
        d.len() as f64 / read_s,
        bytes as f64 / d.len() as f64
    );
    Ok(())
}

fn controller(a: ControllerBenchArgs) -> Result<()> {
    use crate::control::walk::{GaitStyle, Walker};
    let steps = crate::control::episode::control_steps_for("--seconds", a.seconds, SimParams::default().control_hz)?;
    super::check_once("--robots", &a.robots)?;
    let robots = a.robots.iter().map(|n| Robot::by_name(n).map(|r| Arc::new(r.for_walking())).context("--robots")).collect::<Result<Vec<_>>>()?;
    println!("robot  speed  controller_us_per_step  realtime_x  result");
    for (name, robot) in a.robots.iter().zip(robots) {
        let speed = if name == "g1" { 0.3 } else { 0.4 };
        let mut sim = Sim::new(robot.clone(), None, SimParams::default())?;
        let mut walker = Walker::new(robot.clone(), &sim.state(), GaitStyle::forward(&robot, speed), 1.0 / sim.params.control_hz)?;
        let (mut ctrl_s, mut fell, mut ran) = (0.0, false, 0u64);
        let t_all = Instant::now();
        for _ in 0..steps {
            ran += 1;
            let state = sim.state();
            let t = Instant::now();
            let (targets, _, _) = walker.act(&state);
            ctrl_s += t.elapsed().as_secs_f64();
            sim.set_targets(&targets)?;
            sim.step_control();
            if sim.fall(&sim.state()).is_some() {
                fell = true;
                break;
            }
        }
        let total = t_all.elapsed().as_secs_f64();
        println!(
            "{:<6} {:>5} {:>23.1} {:>11.1}  {}",
            name,
            speed,
            // Over the steps run: a fall ends the run early.
            ctrl_s / ran as f64 * 1e6,
            sim.time() / total,
            if fell { "FELL" } else { "walking" }
        );
    }
    Ok(())
}

/// Times Algorithm 1 iterations like `torch_dldl_step.py`: the median over pairs of
/// iterations (one with the policy/inference update, one without), halved.
fn train(a: TrainBenchArgs) -> Result<()> {
    use crate::learn::data::{Normalizer, TrainingData};
    use crate::learn::trainer::{Dims, Dldl};
    use rand::{Rng, SeedableRng};
    super::train::set_threads(Some(a.threads))?;
    let robot = Robot::by_name(&a.robot)?;
    let layout = crate::data::collect::layout(&robot, "bench", &SimParams::default());
    let (s, act) = (layout.obs_names.len(), layout.action_names.len());
    crate::learn::config::check_each_key_once(&a.set)?;
    let mut config = crate::learn::TrainConfig::load(None, &a.set)?;
    // Its sizes must fit; it runs no main loop, logs and checkpoints nothing.
    config.check_fits()?;
    config.init_steps = 0;
    let n = 4096;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut draw = |k: usize| (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
    let data = TrainingData {
        layout,
        state_dim: s,
        action_dim: act,
        len: n,
        norm: Normalizer { mean: vec![0.0; s], std: vec![1.0; s] },
        state: draw(n * s),
        action: draw(n * act),
        reward: draw(n),
        next_state: draw(n * s),
        not_done: vec![1.0; n],
        episode: vec![0; n],
        action_low: vec![-1.0; act],
        action_high: vec![1.0; act],
    };
    let dims = Dims { state: s, action: act, latent: config.latent_dim };
    let mut dldl = Dldl::new(config.clone(), dims, &crate::learn::device(&a.device)?);
    for _ in 0..a.warmup {
        dldl.train_step(&data, false)?;
    }
    dldl.profile = Some(Default::default());
    let mut times = vec![];
    for _ in 0..a.iters {
        let t = Instant::now();
        dldl.train_step(&data, false)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mut pairs: Vec<f64> = times.chunks_exact(2).map(|p| (p[0] + p[1]) / 2.0).collect();
    pairs.sort_by(f64::total_cmp);
    let q = |f: f64| pairs[((pairs.len() - 1) as f64 * f).round() as usize];
    println!(
        "dldl_train_step median_ms={:.2} p10_ms={:.2} p90_ms={:.2} iters={} threads={} s={s} a={act} z={} batch={} hidden={} device={}",
        q(0.5), q(0.1), q(0.9), a.iters, a.threads, config.latent_dim, config.batch_size, config.critic_hidden, a.device
    );
    if let Some(p) = &dldl.profile {
        let total: f64 = p.iter().map(|(_, v)| v).sum();
        println!("where the time goes (ms per iteration, averaged over {} iterations):", a.iters);
        for (name, v) in p {
            println!("  {name:<28} {:7.2}  ({:4.1} %)", v / a.iters as f64 * 1e3, 100.0 * v / total);
        }
    }
    Ok(())
}

/// The calling thread's CPU time, seconds.
fn thread_cpu_seconds() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime fills the timespec we pass.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// Process CPU time (user + system), seconds.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills the struct we pass.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

/// The lab's loop (`lab::SimLoop`, as the window runs it, at full speed) with the
/// viewer stream disabled, then logging everything to an .rrd file or (`--to viewer`)
/// the embedded viewer's channel (and with `--record` also to the record toggle's file); and, as the ceiling, the bare fused
/// rollout it steps (`eval::Rollout`, restarted the same way). Each loop runs on
/// through the rounds, as the lab runs one session with one recording; a logging
/// round ends with a flush, so its writer's backlog is timed in that round.
fn lab(a: LabBenchArgs) -> Result<()> {
    use std::sync::Mutex;
    use crate::eval::{Execution, Rollout};
    use crate::lab::sim_loop::{LoopTimes, OpenViewer};
    use crate::lab::{Controls, LatentChoice, SimLoop};
    crate::control::episode::control_steps_for("--seconds", a.seconds, SimParams::default().control_hz)?;
    ensure!(a.rounds >= 1, "--rounds must be at least 1");
    let model = a.checkpoint.clone().unwrap_or_else(crate::lab::default_model);
    let m = crate::lab::model::Model::load(&model)?;
    let params = SimParams::default();
    let scene = crate::sim::scene::default_scene_path();
    let steps = (a.seconds / a.rounds as f64 * params.control_hz).round() as u64;
    ensure!(steps >= 1, "--seconds {} over --rounds {} is under one control step a round ({} Hz)", a.seconds, a.rounds, params.control_hz);
    let dir = std::env::temp_dir().join(format!("dldl-bench-lab-{}", std::process::id()));
    let robot = Arc::new(crate::robot::Robot::by_name(&m.robot)?.for_walking());
    // The lab's own default latent (and the next entry for the second robot).
    let k = crate::lab::default_latent(m.library.as_ref());
    let choices: Vec<LatentChoice> = std::iter::once(LatentChoice::Library(k)).chain(a.second.then_some(LatentChoice::Library(k + 1))).collect();
    let latents = choices.iter().map(|c| m.latent(c)).collect::<Result<Vec<_>>>()?;
    // The lab's own default, so this times what the lab runs.
    let x = crate::lab::controls::starting_x(&m.robot, &m.task);
    let execution = Execution::Fused { x, stochastic: false };
    let new = |seed| -> Result<Vec<Rollout>> {
        latents.iter().map(|z| Rollout::new(&robot, &scene, &m.task, params, 40.0, seed)?.with_policy(m.policy.clone(), z.clone(), execution)).collect()
    };
    let (mut bare, mut seed) = (new(0)?, 0);
    let viewer_file = dir.join("viewer.rrd");
    // With `--to viewer`: the lab window's channel, and a thread in the viewer's place.
    let (channel, taker) = if a.to == LogTo::Viewer {
        let (tx, rx) = re_viewer::external::re_log_channel::log_channel(re_viewer::external::re_log_channel::LogSource::Sdk);
        let taker = std::thread::Builder::new().name("viewer-stand-in".into()).spawn(move || std::iter::from_fn(|| rx.recv().ok()).count()).context("cannot start the viewer's stand-in thread")?;
        (Some(tx), Some(taker))
    } else {
        (None, None)
    };
    let mut loops = vec![];
    for logging in [false, true] {
        let mut c = Controls::new(&m.robot, &m.task, Some(model.clone()));
        c.speed = f64::INFINITY;
        // The same latents as the bare rollout: the lab's default entry 0 falls within a second.
        c.latent = choices[0].clone();
        c.second = choices.get(1).cloned();
        c.record = logging && a.record;
        let open: OpenViewer = match (logging, &channel) {
            (false, _) => Box::new(|_: &str, _: crate::viz::Layout| Ok(rerun::RecordingStream::disabled())),
            (true, Some(tx)) => crate::lab::app::embedded_viewer_stream(tx.clone()),
            (true, None) => {
                let path = viewer_file.clone();
                Box::new(move |title: &str, layout: crate::viz::Layout| crate::viz::open_with(&crate::viz::Sink::File(path.clone()), title, layout))
            }
        };
        let mut sim = SimLoop::new(Arc::new(Mutex::new(c)), scene.clone(), params, 40.0, open);
        sim.recordings = dir.clone();
        sim.tick()?; // loads the model and logs the header (not timed)
        sim.flush()?;
        loops.push(sim);
    }
    // Each lab loop's first tick ran one step: so does the bare rollout (not timed).
    let mut pool = None;
    step_bare(&mut bare, &mut pool)?;
    // (wall, cpu) of the bare rollout, logging off, logging on.
    let mut totals = [(0.0, 0.0); 3];
    // Where the lab loop's thread spent that wall time, logging off and on.
    let mut split = [LoopTimes::default(); 2];
    let mut loop_cpu = [0.0; 2];
    // The rounds' closing flushes (wall s), logging off and on.
    let mut closing = [0.0; 2];
    let bar = crate::progress::bar(3 * a.rounds as u64, "{bar:40} {pos}/{len} loop runs  {elapsed}");
    crate::interrupt::watch()?;
    for _ in 0..a.rounds {
        if crate::interrupt::requested() {
            bar.finish_and_clear();
            drop(loops);
            let _ = std::fs::remove_dir_all(&dir);
            return Err(crate::interrupt::stopped(format!("stopped; nothing measured, the scratch folder {} was removed", dir.display())));
        }
        // The bare rollout(s), restarted with the next seed when over, as the lab does.
        let (t0, cpu0) = (Instant::now(), cpu_seconds());
        for _ in 0..steps {
            if bare.iter().all(|r| r.is_over()) {
                seed += 1;
                bare = new(seed)?;
            }
            // As the lab steps them (two side by side on two cores).
            step_bare(&mut bare, &mut pool)?;
        }
        totals[0].0 += t0.elapsed().as_secs_f64();
        totals[0].1 += cpu_seconds() - cpu0;
        bar.inc(1);
        for (k, sim) in loops.iter_mut().enumerate() {
            let (before, start) = (sim.times, sim.session_steps());
            let (t0, cpu0, own0) = (Instant::now(), cpu_seconds(), thread_cpu_seconds());
            while sim.session_steps() < start + steps {
                sim.tick()?;
            }
            let tf = Instant::now();
            sim.flush()?;
            closing[k] += tf.elapsed().as_secs_f64();
            loop_cpu[k] += thread_cpu_seconds() - own0;
            totals[k + 1].0 += t0.elapsed().as_secs_f64();
            totals[k + 1].1 += cpu_seconds() - cpu0;
            let (s, t) = (&mut split[k], sim.times);
            s.physics += t.physics - before.physics;
            s.handoff += t.handoff - before.handoff;
            s.logging_here += t.logging_here - before.logging_here;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    // Restarted `seed` times, and the last may have just finished.
    let bare_done = seed + u64::from(bare.iter().all(|r| r.is_over()));
    // Episodes finished in each loop: alike when the three run the same workload.
    let loops_done: Vec<u64> = loops.iter().map(|l| crate::lab::controls::lock(&l.status).episodes).collect();
    // And the robots where they are now: one code path steps them alike, to the bit.
    let poses = |rs: &[Rollout]| rs.iter().map(|r| r.ep.sim.state()).map(|s| (s.time, s.base, s.q, s.qd)).collect::<Vec<_>>();
    let same_state = loops.iter().all(|l| poses(&l.rollouts) == poses(&bare));
    drop(loops); // closes the files
    drop(channel);
    let messages = taker.map(|t| t.join().map_err(|_| anyhow::anyhow!("the viewer's stand-in thread panicked"))).transpose()?;
    let size = |p: &std::path::Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let viewer_bytes = size(&crate::viz::partial_path(&viewer_file));
    let record_bytes: u64 = std::fs::read_dir(&dir).map(|d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("lab-")).map(|e| size(&e.path())).sum()).unwrap_or(0);
    let _ = std::fs::remove_dir_all(&dir);
    let simulated = (steps * a.rounds as u64) as f64 / params.control_hz;
    let robots = if a.second { "two robots" } else { "one robot" };
    println!("lab loop ({robots}, {}, {simulated} s simulated in {} interleaved rounds, fused x {x}, library latent {k}):", model.display(), a.rounds);
    let to_viewer = match messages {
        Some(n) => format!("{n} messages to the viewer's channel"),
        None => format!("{:.1} MB to the viewer's stand-in .rrd", viewer_bytes as f64 / 1e6),
    };
    let logged = if a.record { format!(", {to_viewer}, {:.1} MB to the record toggle's", record_bytes as f64 / 1e6) } else { format!(", {to_viewer}") };
    let on = match (a.record, a.to) {
        (true, _) => "lab loop, logging + record",
        (false, LogTo::Rrd) => "lab loop, logging on (.rrd)",
        (false, LogTo::Viewer) => "lab loop, logging on (viewer)",
    };
    for (i, ((wall, cpu), what)) in totals.iter().zip(["bare rollout (eval's loop)", "lab loop, logging off", on]).enumerate() {
        println!("  {what:28} {:6.1}x real time (wall {wall:.2} s, CPU {cpu:.2} s){}", simulated / wall, if i == 2 { logged.as_str() } else { "" });
    }
    let [bare, off, on] = totals;
    println!("  episodes finished: bare rollout {bare_done}, logging off {}, logging on {}", loops_done[0], loops_done[1]);
    println!("  the robots' last states (time, base pose, joints and their rates) in the three: {}", if same_state { "identical" } else { "DIFFER: the loops did not step one workload" });
    println!("  the loop's own cost: {:.1} % of wall time over the bare rollout", 100.0 * (1.0 - bare.0 / off.0));
    println!("  logging share: {:.1} % of wall time, {:.1} % of CPU time", 100.0 * (1.0 - off.0 / on.0), 100.0 * (1.0 - off.1 / on.1));
    // A round's closing flush logs what the logging thread would have overlapped with
    // the next steps, and waits for the writer: a lab that plays on never makes one.
    println!(
        "  without the rounds' closing flushes ({:.2} s logging on, which a playing lab does not make): {:.1} % of wall time",
        closing[1],
        100.0 * (1.0 - (off.0 - closing[0]) / (on.0 - closing[1]))
    );
    // The physics slowing down while other threads log (its thread preempted, or the
    // cores sharing caches and memory) shows as more physics time, not as waiting. The
    // loop thread's own CPU time leaves out rayon's pool, which steps two robots.
    for ((t, own), (wall, ..), what) in [((split[0], loop_cpu[0]), off, "logging off"), ((split[1], loop_cpu[1]), on, "logging on ")] {
        let s = |d: std::time::Duration| d.as_secs_f64();
        let rest = wall - s(t.physics) - s(t.handoff) - s(t.logging_here);
        println!(
            "  loop thread, {what}: physics {:.2} s, hand-offs to the logging thread {:.2} s, logging on the loop thread {:.2} s, the rest {:.2} s; its own CPU time {own:.2} s",
            s(t.physics),
            s(t.handoff),
            s(t.logging_here),
            rest
        );
    }
    Ok(())
}

/// `bench train --iters`: an even count of at least 2 (the times go in pairs, one
/// with the policy update and one without).
fn parse_even_iters(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 2 && n % 2 == 0 && n <= 1_000_000 => Ok(n),
        Ok(n) => Err(format!("{n}: an even number from 2 to 1000000 (the policy updates every 2nd iteration; the times are taken in pairs)")),
        Err(e) => Err(format!("'{s}': {e}")),
    }
}

/// `bench train --warmup`: at most a million (more is a typo, run untimed).
fn parse_warmup(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n <= 1_000_000 => Ok(n),
        Ok(n) => Err(format!("{n}: at most 1000000 warm-up iterations")),
        Err(e) => Err(format!("'{s}': {e}")),
    }
}

/// `bench fused --iters`: at least 1 (the median of no calls is nothing).
fn parse_fused_iters(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=100_000_000).contains(&n) => Ok(n),
        Ok(n) => Err(format!("{n}: from 1 to 100000000 timed calls")),
        Err(e) => Err(format!("'{s}': {e}")),
    }
}

/// One step of the bare rollouts as the lab steps them
/// ([`crate::lab::sim_loop::step_rollouts`]); a step the policy failed in is an error.
fn step_bare(bare: &mut [crate::eval::Rollout], pool: &mut Option<rayon::ThreadPool>) -> Result<()> {
    for s in crate::lab::sim_loop::step_rollouts(bare, pool)?.into_iter().flatten() {
        if let (_, Some(e)) = s? {
            return Err(e);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pi_against_phi` on the shipped model: Phi's action set to pi's own mean, moved
    /// by a known amount on one joint, gives that gap there and none elsewhere; the
    /// past-limit share is the one `within_bounds` gives state by state.
    #[test]
    fn pi_against_phi_measures_the_gap_and_the_limit_share() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/g1-open.safetensors");
        let policy = crate::learn::act::Policy::from_checkpoint(&crate::learn::Checkpoint::read(&path).unwrap()).unwrap();
        let robot = Robot::by_name("g1").unwrap();
        let (lower, upper) = crate::sim::observation::action_limits(&robot);
        let z = vec![0.25f32; policy.latent_dim];
        let (mut samples, mut past) = (vec![], 0);
        for k in 0..3 {
            let obs = vec![0.3 * k as f64 - 0.2; policy.state_dim];
            let mut mu = policy.act(&obs, &z).unwrap().mean;
            past += usize::from(crate::control::poe::within_bounds(&mu, &lower, &upper).is_err());
            mu[2] += 0.5 * (k as f64 - 1.0); // gaps 0.5, 0, 0.5 on joint 2
            samples.push((obs, mu));
        }
        let m = pi_against_phi(&policy, &z, &samples, -2.4, &lower, &upper).unwrap();
        assert!((m.gap[2] - 1.0 / 3.0).abs() < 1e-12, "joint 2: {}", m.gap[2]);
        assert!(m.gap.iter().enumerate().all(|(j, g)| j == 2 || *g == 0.0), "{:?}", m.gap);
        assert_eq!(m.past, past as f64 / 3.0);
        // The std, the error in stds and Phi's weight (Eq. 38), worked out from pi's own
        // outputs on the three states.
        let (mut std, mut err, mut w) = (0.0, 0.0, 0.0);
        for (obs, mu) in &samples {
            let d = policy.act(obs, &z).unwrap();
            for j in 0..mu.len() {
                let s = d.var[j].sqrt();
                std += s;
                err += (d.mean[j] - mu[j]).abs() / s;
                w += d.var[j] / (d.var[j] + (-2.4f64).exp()) / mu.len() as f64;
            }
        }
        let values = (3 * lower.len()) as f64;
        assert!((m.std - std / values).abs() < 1e-12 && m.std > 0.0);
        assert!((m.error_in_stds - err / values).abs() < 1e-9 && m.error_in_stds > 0.0, "the 0.5 gaps count");
        assert!((m.phi_weight - w / 3.0).abs() < 1e-12 && m.phi_weight > 0.0 && m.phi_weight < 1.0);
        assert!(pi_against_phi(&policy, &z, &[], -2.4, &lower, &upper).is_err());
    }
}
