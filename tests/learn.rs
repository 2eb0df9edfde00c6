//! The DLDL trainer: mode discovery on synthetic data, real-data sanity, bit-exact
//! resume, checkpoint errors, and the `train` / `encode` commands.

use std::path::Path;
use std::process::Command;

use dldl::data::messages::{Episode, Transition};
use dldl::data::store::{DatasetWriter, Layout};
use dldl::learn::checkpoint::{self, Checkpoint};
use dldl::learn::encode::LatentLibrary;
use dldl::learn::data::TrainingData;
use dldl::learn::trainer::{Dims, Dldl};
use dldl::learn::TrainConfig;

/// Small networks so the suite stays fast; everything else is Table II.
fn tiny(extra: &[&str]) -> TrainConfig {
    let mut set: Vec<String> = [
        "batch_size=64",
        "latent_dim=2",
        "policy_hidden=32",
        "critic_hidden=32",
        "posterior_hidden=32",
        "likelihood_hidden=32",
        "init_steps=10",
        "steps=20",
        "log_every=5",
        "checkpoint_every=1000",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    set.extend(extra.iter().map(|s| s.to_string()));
    TrainConfig::load(None, &set).unwrap()
}

/// The four action modes of the synthetic dataset, in a 2-D action space.
const MODES: [[f32; 2]; 4] = [[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]];

/// One constant state, four action modes (one episode each, `steps` transitions),
/// action noise 0.05, reward 0: nothing but the mode distinguishes the data.
fn write_modes(path: &Path, steps: u32) {
    write_modes_as(path, steps, "synthetic")
}

/// [`write_modes`], its layout labelled with `robot`.
fn write_modes_as(path: &Path, steps: u32, robot: &str) {
    write_modes_in(path, steps, robot, "modes")
}

/// [`write_modes_as`], its task (zone) `task`.
fn write_modes_in(path: &Path, steps: u32, robot: &str, task: &str) {
    let layout = Layout {
        robot: robot.into(),
        task: task.into(),
        control_hz: 50.0,
        obs_names: vec!["s0".into(), "s1".into(), "s2".into()],
        action_names: vec!["a0".into(), "a1".into()],
        physics: None,
    };
    let mut w = DatasetWriter::create(path, layout).unwrap();
    let mut noise = 0x2545_F491_4F6C_DD1Du64;
    let mut next = || {
        noise ^= noise << 13;
        noise ^= noise >> 7;
        noise ^= noise << 17;
        ((noise >> 11) as f64 / (1u64 << 53) as f64) as f32 - 0.5
    };
    for (k, mode) in MODES.iter().enumerate() {
        let ep = Episode {
            episode: k as u32,
            robot: robot.into(),
            task: task.into(),
            seed: k as u64,
            steps,
            termination: "time_limit".into(),
            style_names: vec!["mode".into()],
            style_values: vec![k as f64],
        };
        let state = vec![0.3f32, -0.2, 0.5];
        let tr: Vec<Transition> = (0..steps)
            .map(|i| Transition {
                episode: k as u32,
                step: i,
                obs: state.clone(),
                action: vec![mode[0] + 0.1 * next(), mode[1] + 0.1 * next()],
                reward: 0.0,
                next_obs: state.clone(),
                done: i + 1 == steps,
                terminated: false,
                base_pose: vec![0.0; 7],
                base_velocity: vec![0.0; 6],
            })
            .collect();
        w.write_episode(&ep, &tr).unwrap();
    }
    w.finish().unwrap();
}

fn run(dldl: &mut Dldl, data: &TrainingData, steps: usize) -> Vec<dldl::learn::StepMetrics> {
    (0..steps).map(|_| dldl.train_step(data, true).unwrap()).collect()
}

/// The synthetic dataset written to `dir`, read back, as the trainer sees it.
fn modes_data(dir: &Path, steps: u32) -> (std::path::PathBuf, dldl::data::store::Dataset, TrainingData) {
    let file = dir.join("modes.mcap");
    write_modes(&file, steps);
    let ds = dldl::data::read(&file, false).unwrap();
    let data = TrainingData::from_dataset(&ds, None).unwrap();
    (file, ds, data)
}

fn device() -> burn::tensor::Device {
    dldl::learn::device("cpu").unwrap()
}

#[test]
fn the_posterior_separates_four_action_modes_and_the_policy_reproduces_them() {
    let dir = tempfile::tempdir().unwrap();
    let (file, ds, data) = modes_data(dir.path(), 256);
    let config = tiny(&["init_steps=300", "steps=600", "batch_size=128", "policy_hidden=64", "posterior_hidden=64", "likelihood_hidden=64"]);
    let dims = Dims { state: 3, action: 2, latent: config.latent_dim };
    let mut dldl = Dldl::new(config.clone(), dims, &device());
    let metrics = run(&mut dldl, &data, config.init_steps + config.steps);
    let path = dir.path().join("modes.safetensors");
    checkpoint::save(&dldl, &data.layout, &data.norm, &path).unwrap();
    let ck = Checkpoint::read(&path).unwrap();

    // Posterior mean of every transition, clustered into four groups.
    // Limits that the two modes with a0 = 1 leave: half the data sits past them.
    let limits = (vec![-2.0, -2.0], vec![0.5, 2.0]);
    let lib = dldl::learn::encode::encode(&ck, &ds, (&path, &file), Some(&limits), &device()).unwrap();
    assert_eq!(lib.episodes.len(), 4);
    let fit = lib.library_fit.clone().unwrap();
    assert!(fit.fit < 0.25, "policy with the library latents is {:.3} action units off the data", fit.fit);
    let outside = fit.outside_limits.unwrap();
    assert!((outside - 0.5).abs() < 0.05, "policy mean outside the limits on {outside:.3} of the states (the a0 = 1 modes: 0.5)");
    assert!((lib.data_at_limits.unwrap() - 0.5).abs() < 1e-9, "data at the limits: {:?}", lib.data_at_limits);
    assert!(lib.random_fit.as_ref().is_some_and(|f| f.fit.is_finite() && f.outside_limits.is_some()));
    // The library names its policy: the model's export takes it, another policy (a
    // retrain at the same path) is refused it.
    let lib_path = dir.path().join("modes.latents.json");
    lib.save(&lib_path).unwrap();
    let exported = dir.path().join("modes-acting.safetensors");
    ck.export_acting(&exported).unwrap();
    let ex = Checkpoint::read(&exported).unwrap();
    assert_eq!(ex.policy_id(), ck.policy_id());
    LatentLibrary::load_for(&lib_path, &exported, &ex).expect("the export's own library");
    let mut other = ck.clone();
    other.tensors.iter_mut().find(|(n, _)| n.starts_with("nets.policy.")).unwrap().1.values[0] += 0.5;
    let e = format!("{:#}", LatentLibrary::load_for(&lib_path, &path, &other).unwrap_err());
    assert!(e.contains("encoded for another policy") && e.contains("modes.latents.json"), "{e}");
    let posterior = ck.posterior(&device()).unwrap();
    let x: Vec<f32> = (0..data.len).flat_map(|i| [data.state[i * 3], data.state[i * 3 + 1], data.state[i * 3 + 2], data.action[i * 2], data.action[i * 2 + 1]]).collect();
    let x = burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(x, [data.len, 5]), &device());
    let z = posterior.forward(x, -5.0, 2.0).mean.into_data().try_to_vec::<f32>().unwrap();
    let labels = kmeans(&z, 2, 4);
    let purity = purity(&labels, &data.episode, 4);
    let mi = metrics.last().unwrap().mi_estimate;
    assert!(purity >= 0.9, "cluster purity {purity:.3} (MI estimate {mi:.3} nats, ln 4 = 1.386)");

    // The policy given each mode's latent acts like that mode.
    let policy = ck.policy(&device()).unwrap();
    for (k, mode) in MODES.iter().enumerate() {
        let latent = &lib.episodes[k].latent;
        let s = &data.state[0..3];
        let input: Vec<f32> = s.iter().chain(latent.iter()).cloned().collect();
        let input = burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(input, [1, 5]), &device());
        let a = policy.forward(input, -5.0, 2.0).mean.into_data().try_to_vec::<f32>().unwrap();
        let err = ((a[0] - mode[0]).powi(2) + (a[1] - mode[1]).powi(2)).sqrt();
        assert!(err < 0.25, "mode {k} {mode:?}: policy acts {a:?} (error {err:.3}) with latent {latent:?}");
    }
}

/// Lloyd's k-means with farthest-point initialisation (deterministic).
fn kmeans(x: &[f32], dim: usize, k: usize) -> Vec<usize> {
    let n = x.len() / dim;
    let p = |i: usize| &x[i * dim..(i + 1) * dim];
    let d2 = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(u, v)| (u - v).powi(2)).sum::<f32>();
    let mut centres: Vec<Vec<f32>> = vec![p(0).to_vec()];
    while centres.len() < k {
        let far = (0..n).max_by(|&i, &j| {
            let di = centres.iter().map(|c| d2(p(i), c)).fold(f32::MAX, f32::min);
            let dj = centres.iter().map(|c| d2(p(j), c)).fold(f32::MAX, f32::min);
            di.total_cmp(&dj)
        });
        centres.push(p(far.unwrap()).to_vec());
    }
    let mut labels = vec![0; n];
    for _ in 0..20 {
        for (i, label) in labels.iter_mut().enumerate() {
            *label = (0..k).min_by(|&a, &b| d2(p(i), &centres[a]).total_cmp(&d2(p(i), &centres[b]))).unwrap();
        }
        for (c, centre) in centres.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&i| labels[i] == c).collect();
            if !members.is_empty() {
                for (d, v) in centre.iter_mut().enumerate() {
                    *v = members.iter().map(|&i| p(i)[d]).sum::<f32>() / members.len() as f32;
                }
            }
        }
    }
    labels
}

/// Fraction of points whose cluster's majority mode is their own.
fn purity(labels: &[usize], truth: &[u32], k: usize) -> f64 {
    let mut hit = 0;
    for c in 0..k {
        let mut counts = [0usize; 4];
        for (l, t) in labels.iter().zip(truth) {
            if *l == c {
                counts[*t as usize] += 1;
            }
        }
        hit += counts.iter().max().unwrap();
    }
    hit as f64 / labels.len() as f64
}

#[test]
fn on_collected_walking_data_the_losses_are_finite_and_critic_and_likelihood_fall() {
    let robot = std::sync::Arc::new(dldl::robot::Robot::by_name("g1").unwrap().for_walking());
    let mut cfg = dldl::data::collect::CollectConfig::new("open", 2);
    cfg.seconds = 2.0;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("g1.mcap");
    dldl::data::collect::collect(&robot, &cfg, &file, |_| {}).unwrap();
    let ds = dldl::data::read(&file, false).unwrap();
    let data = TrainingData::from_dataset(&ds, None).unwrap();
    let config = tiny(&["init_steps=100", "steps=300", "latent_dim=4"]);
    let dims = Dims { state: data.state_dim, action: data.action_dim, latent: 4 };
    let mut dldl = Dldl::new(config.clone(), dims, &device());
    let m = run(&mut dldl, &data, config.init_steps + config.steps);
    for r in &m {
        // What the step computed is finite (NaN only where it computed nothing).
        let computed = if r.init {
            vec![("loss_init", r.loss_init)]
        } else if r.policy_step {
            vec![("loss_critic", r.loss_critic), ("q_mean", r.q_mean), ("loss_policy", r.loss_policy), ("loss_posterior", r.loss_posterior), ("loss_likelihood", r.loss_likelihood), ("loss_mi", r.loss_mi)]
        } else {
            vec![("loss_critic", r.loss_critic), ("q_mean", r.q_mean)]
        };
        for (name, v) in computed {
            assert!(v.is_finite(), "step {}: {name} = {v}", r.step);
        }
        for (name, v) in r.columns() {
            assert!(!v.is_infinite(), "step {}: {name} = {v}", r.step);
        }
    }
    let mean = |rows: &[dldl::learn::StepMetrics], f: fn(&dldl::learn::StepMetrics) -> f64| {
        let v: Vec<f64> = rows.iter().map(f).filter(|v| v.is_finite()).collect();
        assert!(!v.is_empty());
        v.iter().sum::<f64>() / v.len() as f64
    };
    let main = &m[config.init_steps..];
    let (early, late) = (&main[..40], &main[main.len() - 40..]);
    let (c0, c1) = (mean(early, |r| r.loss_critic), mean(late, |r| r.loss_critic));
    let (l0, l1) = (mean(early, |r| r.loss_likelihood), mean(late, |r| r.loss_likelihood));
    let (i0, i1) = (mean(&m[..20], |r| r.loss_init), mean(&m[80..100], |r| r.loss_init));
    assert!(c1 < c0, "critic loss {c0:.4} -> {c1:.4}");
    assert!(l1 < l0, "likelihood loss {l0:.4} -> {l1:.4}");
    assert!(i1 < i0, "T_init loss {i0:.4} -> {i1:.4}");
    for r in main.iter().filter(|r| r.loss_policy.is_finite()) {
        assert!(r.loss_posterior.is_finite() && r.loss_mi.is_finite() && r.w_pi_max.is_finite(), "{r:?}");
    }
}

#[test]
fn a_resumed_run_equals_an_uninterrupted_one_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, data) = modes_data(dir.path(), 32);
    let config = tiny(&["init_steps=5", "steps=16"]);
    let dims = Dims { state: 3, action: 2, latent: 2 };

    let mut whole = Dldl::new(config.clone(), dims, &device());
    let m_whole = run(&mut whole, &data, 21);

    // Stop at step 9: in the main loop, between a policy step and a critic-only one.
    let mut first = Dldl::new(config.clone(), dims, &device());
    let mut m_split = run(&mut first, &data, 9);
    let path = dir.path().join("half.safetensors");
    checkpoint::save(&first, &data.layout, &data.norm, &path).unwrap();
    drop(first);
    let ck = Checkpoint::read(&path).unwrap();
    assert_eq!(ck.step, 9);
    // An Adam moment of the wrong size is refused, naming it (Adam had reset it to
    // zero, or, with only `v` short, indexed past its end).
    for kind in [".m.", ".v."] {
        let mut bad = ck.clone();
        let key = bad.tensors.keys().find(|k| k.starts_with("adam.policy") && k.contains(kind)).unwrap().clone();
        let t = bad.tensors.get_mut(&key).unwrap();
        t.values.truncate(1);
        t.shape = vec![1];
        let e = format!("{:#}", bad.into_trainer(&device()).err().unwrap());
        assert!(e.contains(&format!("tensor `{key}` has shape [1]")), "{e}");
    }
    // A negative second moment is a corrupt file, not a run that diverges once resumed.
    let mut bad = ck.clone();
    let key = bad.tensors.keys().find(|k| k.starts_with("adam.policy") && k.contains(".v.")).unwrap().clone();
    bad.tensors.get_mut(&key).unwrap().values[2] = -1e-3;
    let e = format!("{:#}", bad.into_trainer(&device()).err().unwrap());
    assert!(e.contains(&format!("tensor `{key}` holds a negative second moment (-0.001) at index 2")), "{e}");
    let mut resumed = ck.into_trainer(&device()).unwrap();
    m_split.extend(run(&mut resumed, &data, 12));

    assert_eq!(checkpoint::parameters(&whole), checkpoint::parameters(&resumed), "parameters differ");
    assert_eq!(whole.optim, resumed.optim, "optimizer states differ");
    let key = |v: &[dldl::learn::StepMetrics]| v.iter().map(|m| format!("{:?}", m.columns())).collect::<Vec<_>>();
    assert_eq!(key(&m_whole), key(&m_split), "metrics differ");

    // And as files: the same bytes (safetensors' metadata map alone would come out in
    // HashMap order), also for the exported acting part.
    let (a, b) = (dir.path().join("whole.safetensors"), dir.path().join("resumed.safetensors"));
    checkpoint::save(&whole, &data.layout, &data.norm, &a).unwrap();
    checkpoint::save(&resumed, &data.layout, &data.norm, &b).unwrap();
    assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "checkpoint files differ");
    let (ea, eb) = (dir.path().join("a.acting.safetensors"), dir.path().join("b.acting.safetensors"));
    Checkpoint::read(&a).unwrap().export_acting(&ea).unwrap();
    Checkpoint::read(&b).unwrap().export_acting(&eb).unwrap();
    assert!(std::fs::read(&ea).unwrap() == std::fs::read(&eb).unwrap(), "exported files differ");
    assert_eq!(Checkpoint::read(&ea).unwrap().step, 21);
}

#[test]
fn bad_checkpoints_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (file, ds, data) = modes_data(dir.path(), 8);
    let config = tiny(&[]);
    let dldl = Dldl::new(config, Dims { state: 3, action: 2, latent: 2 }, &device());
    let path = dir.path().join("c.safetensors");
    checkpoint::save(&dldl, &data.layout, &data.norm, &path).unwrap();

    // A dataset of another layout (a G1 one) does not fit.
    let ck = Checkpoint::read(&path).unwrap();
    let mut other = data.layout.clone();
    other.obs_names.push("extra".into());
    let e = ck.check_layout(&other, &path).unwrap_err();
    assert!(format!("{e:#}").contains("observation layout differs (4 vs 3 components"), "{e:#}");
    other.robot = "h1_2".into();
    let e = format!("{:#}", ck.check_layout(&other, &path).unwrap_err());
    assert!(e.contains("c.safetensors: the dataset is for robot 'h1_2', expected 'synthetic'"), "{e}");

    // encode makes no library of NaN latents: a non-finite dataset value is named by its
    // transition and component, and a posterior whose finite weights overflow is refused.
    let encode = |ck: &Checkpoint, ds: &dldl::data::store::Dataset| dldl::learn::encode::encode(ck, ds, (&path, &file), None, &device()).map(|_| ());
    encode(&ck, &ds).unwrap();
    let mut nan_ds = ds.clone();
    nan_ds.obs[4] = f32::NAN;
    let e = format!("{:#}", encode(&ck, &nan_ds).unwrap_err());
    assert!(e.contains(&format!("the dataset's observation component '{}' is NaN at transition 1 (episode", ds.layout().obs_names[1])), "{e}");
    // Nor of a finite value no observation reaches: it trained into a normaliser that
    // no checkpoint reader takes (train refuses it the same way, `TrainingData`).
    nan_ds.obs[4] = 3e38;
    let e = format!("{:#}", encode(&ck, &nan_ds).unwrap_err());
    assert!(e.contains(&format!("the dataset's observation component '{}' is 3e38 at transition 1 (episode", ds.layout().obs_names[1])) && e.contains("past 1e6"), "{e}");
    let e = format!("{:#}", dldl::learn::data::TrainingData::from_dataset(&nan_ds, None).unwrap_err());
    assert!(e.contains("is 3e38 at transition 1") && e.contains("past 1e6: no observation is that large"), "{e}");
    // Nor of another control rate's steps (resume refuses them too).
    let mut slow_ds = ds.clone();
    slow_ds.layout.as_mut().unwrap().control_hz = 25.0;
    let e = format!("{:#}", encode(&ck, &slow_ds).unwrap_err());
    assert!(e.contains("its steps are at 25 Hz") && e.contains("trained on steps at 50 Hz"), "{e}");
    let mut huge = ck.clone();
    for (i, v) in huge.tensors.get_mut("nets.posterior.net.layers.0.weight").unwrap().values.iter_mut().enumerate() {
        *v = if i % 2 == 0 { 3e38 } else { -3e38 };
    }
    let e = format!("{:#}", encode(&huge, &ds).unwrap_err());
    assert!(e.contains("has a latent component NaN: not finite") && e.contains("no library written"), "{e}");

    // A tensor of the wrong shape names the tensor.
    let mut bad = ck.clone();
    bad.tensors.get_mut("nets.q1.layers.0.weight").unwrap().shape = vec![1, 1];
    let e = bad.into_trainer(&device()).err().unwrap();
    assert!(format!("{e:#}").contains("tensor `nets.q1.layers.0.weight` has shape [1, 1]"), "{e:#}");

    // A non-finite value only training reads (a target network's) passes for acting and
    // is refused for resuming, naming it.
    let mut inf_v = ck.clone();
    let key = inf_v.tensors.keys().find(|k| k.starts_with("targets.")).unwrap().clone();
    inf_v.tensors.get_mut(&key).unwrap().values[0] = f32::INFINITY;
    assert!(dldl::learn::act::Policy::from_checkpoint(&inf_v).is_ok());
    let e = format!("{:#}", inf_v.into_trainer(&device()).err().unwrap());
    assert!(e.contains(&format!("tensor `{key}` holds a non-finite value at index 0")), "{e}");
    // A weight past f16's range is refused by export, which writes nothing.
    let mut big = ck.clone();
    big.tensors.get_mut("nets.policy.net.layers.0.weight").unwrap().values[3] = 1e6;
    let to = dir.path().join("big.safetensors");
    let e = format!("{:#}", big.export_acting(&to).unwrap_err());
    assert!(e.contains("`nets.policy.net.layers.0.weight` holds 1000000 at index 3, past what an f16 holds"), "{e}");
    assert!(!to.exists());

    // A normaliser that divides by zero, and a config naming layers the file does not
    // hold (read before anything is built: 2^40 units would not fit in memory).
    // Each as an exported model written by `export_acting`; the error reading it back.
    let read_back = |edit: &dyn Fn(&mut Checkpoint), name: &str| {
        let mut c = ck.clone();
        edit(&mut c);
        let p = dir.path().join(name);
        c.export_acting(&p).unwrap();
        format!("{:#}", Checkpoint::read(&p).unwrap_err())
    };
    let e = read_back(&|c| c.norm.std[1] = 0.0, "zero-std.safetensors");
    assert!(e.contains("zero-std.safetensors") && e.contains("`norm.std` component 1"), "{e}");
    // Finite but past any observation: every step fell back to Phi, with no word.
    let e = read_back(&|c| c.norm.mean[0] = 3e38, "far-mean.safetensors");
    assert!(e.contains("far-mean.safetensors") && e.contains("`norm.mean` component 0") && e.contains("is 3e38, past 1e6"), "{e}");
    let e = read_back(&|c| c.tensors.get_mut("nets.policy.net.layers.1.bias").unwrap().values[1] = f32::NAN, "nan.safetensors");
    assert!(e.contains("nan.safetensors: tensor `nets.policy.net.layers.1.bias` holds a non-finite value at index 1"), "{e}");
    let e = read_back(&|c| c.config.policy_hidden = 1 << 40, "huge.safetensors");
    assert!(e.contains("huge.safetensors") && e.contains("hidden width 1099511627776"), "{e}");
    let e = read_back(&|c| c.config.policy_layers = 1 << 40, "deep.safetensors");
    assert!(e.contains("deep.safetensors") && e.contains("layer count 1099511627776"), "{e}");
    // Within the config's bounds, the tensors are checked against it.
    let e = read_back(&|c| c.config.policy_hidden += 1, "wider.safetensors");
    assert!(e.contains("wider.safetensors: its config and its tensors disagree") && e.contains("nets.policy.net.layers.0.weight"), "{e}");
    let e = read_back(&|c| c.config.policy_layers += 1, "deeper.safetensors");
    assert!(e.contains("deeper.safetensors: its config and its tensors disagree"), "{e}");
    // A full checkpoint's other networks are checked too.
    let mut wide = Dldl::new(tiny(&[]), Dims { state: 3, action: 2, latent: 2 }, &device());
    wide.config.critic_hidden += 1;
    let p = dir.path().join("wide.safetensors");
    checkpoint::save(&wide, &data.layout, &data.norm, &p).unwrap();
    let e = format!("{:#}", Checkpoint::read(&p).unwrap_err());
    assert!(e.contains("`nets.q1.layers.0.weight` is ["), "{e}");
    assert!(Checkpoint::read(&path).is_ok());

    // Truncated and foreign files name the file.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = Checkpoint::read(&cut).unwrap_err();
    assert!(format!("{e:#}").contains("cut.safetensors: not a safetensors file"), "{e:#}");
    std::fs::write(&cut, b"hello").unwrap();
    let e = format!("{:#}", Checkpoint::read(&cut).unwrap_err());
    assert!(e.contains("cut.safetensors"), "{e}");
    // One bit flipped in a weight, the header whole: refused by the digest in the header
    // (safetensors checks sizes only; the file had loaded as another model). The last
    // byte is in the data section, a checkpoint and an export alike.
    let exported = dir.path().join("exported.safetensors");
    ck.export_acting(&exported).unwrap();
    for (name, good) in [("flipped.safetensors", &path), ("flipped-export.safetensors", &exported)] {
        let mut bytes = std::fs::read(good).unwrap();
        *bytes.last_mut().unwrap() ^= 0x10;
        let flipped = dir.path().join(name);
        std::fs::write(&flipped, &bytes).unwrap();
        let e = format!("{:#}", Checkpoint::read(&flipped).unwrap_err());
        assert!(e.contains(&format!("{name}: its tensor data does not match the digest in its header")), "{e}");
    }
    Checkpoint::read(&exported).unwrap();
    // A file written before the digest (the export with its key taken out of the
    // header) is read unchecked: a flipped low bit of its first value passes.
    let bytes = std::fs::read(&exported).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    assert!(header["__metadata__"].as_object_mut().unwrap().remove("content_fnv1a").is_some());
    let mut head = serde_json::to_vec(&header).unwrap();
    head.resize(head.len().div_ceil(8) * 8, b' ');
    let mut old = (head.len() as u64).to_le_bytes().to_vec();
    old.extend_from_slice(&head);
    let data = old.len();
    old.extend_from_slice(&bytes[8 + n..]);
    old[data] ^= 0x01;
    let before = dir.path().join("before-the-digest.safetensors");
    std::fs::write(&before, &old).unwrap();
    Checkpoint::read(&before).unwrap();
}

#[test]
fn target_networks_start_as_copies_of_the_trained_ones() {
    let d = Dldl::new(tiny(&[]), Dims { state: 3, action: 2, latent: 2 }, &device());
    use dldl::learn::params::export;
    assert_eq!(export(&d.targets.policy), export(&d.nets.policy));
    assert_eq!(export(&d.targets.q1), export(&d.nets.q1));
    assert_eq!(export(&d.targets.q2), export(&d.nets.q2));
    assert_ne!(export(&d.nets.q1), export(&d.nets.q2), "the twin critics start apart");
    assert!(!d.targets.q1.layers[0].weight.val().is_autodiff(), "targets are not differentiated");
}

#[test]
fn sampled_policy_actions_are_held_to_the_datasets_action_range() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, data) = modes_data(dir.path(), 16);
    for k in 0..2 {
        let col: Vec<f32> = data.action.iter().skip(k).step_by(2).cloned().collect();
        assert_eq!(data.action_low[k], col.iter().cloned().fold(f32::INFINITY, f32::min));
        assert_eq!(data.action_high[k], col.iter().cloned().fold(f32::NEG_INFINITY, f32::max));
    }
    let batch = data.batch(&[0, 1], &device());
    let wild = burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(vec![5.0f32, -5.0, 0.5, 0.25], [2, 2]), &device());
    let on = Dldl::new(tiny(&[]), Dims { state: 3, action: 2, latent: 2 }, &device());
    let held = on.bound(wild.clone(), &batch).into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(held, vec![data.action_high[0], data.action_low[1], 0.5, 0.25]);
    let off = Dldl::new(tiny(&["clamp_policy_actions=false"]), Dims { state: 3, action: 2, latent: 2 }, &device());
    assert_eq!(off.bound(wild, &batch).into_data().try_to_vec::<f32>().unwrap(), vec![5.0, -5.0, 0.5, 0.25]);
}

#[test]
fn a_mean_target_action_changes_the_critic_target_and_nothing_drawn_before_it() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, data) = modes_data(dir.path(), 16);
    let dims = Dims { state: 3, action: 2, latent: 2 };
    let first_step = |extra: &[&str]| {
        let mut set = vec!["init_steps=0"];
        set.extend_from_slice(extra);
        Dldl::new(tiny(&set), dims, &device()).train_step(&data, true).unwrap()
    };
    let (sampled, mean) = (first_step(&[]), first_step(&["target_action_mean=true"]));
    assert!(mean.loss_critic.is_finite());
    // The same batch and latent (drawn before line 6): the same Q(s, a, z). Another
    // bootstrap action: another TD loss.
    assert_eq!(sampled.q_mean, mean.q_mean);
    assert_ne!(sampled.loss_critic, mean.loss_critic);
}

/// `posterior_kl_weight` (not in Algorithm 1) pulls line 13's posterior toward N(0, I):
/// at a large weight the same run's library latents sit far closer to its centre.
/// (At 0 the term is not built at all: the trainer adds it only above 0.)
#[test]
fn the_posterior_kl_weight_holds_the_latents_near_the_prior() {
    let dir = tempfile::tempdir().unwrap();
    let (file, ds, data) = modes_data(dir.path(), 64);
    let dims = Dims { state: 3, action: 2, latent: 2 };
    let library_rms = |extra: &[&str]| {
        let mut set = vec!["init_steps=0", "steps=300", "posterior_hidden=64", "likelihood_hidden=64"];
        set.extend_from_slice(extra);
        let mut dldl = Dldl::new(tiny(&set), dims, &device());
        let metrics = run(&mut dldl, &data, 300);
        let path = dir.path().join("kl.safetensors");
        checkpoint::save(&dldl, &data.layout, &data.norm, &path).unwrap();
        let lib = dldl::learn::encode::encode(&Checkpoint::read(&path).unwrap(), &ds, (&path, &file), None, &device()).unwrap();
        let z: Vec<f32> = lib.episodes.iter().flat_map(|e| e.latent.clone()).collect();
        // The `kl_prior` metric over the last 50 steps, beside the library.
        let kl: Vec<f64> = metrics[250..].iter().map(|m| m.kl_prior).collect();
        assert!(kl.iter().all(|v| v.is_finite() && *v >= 0.0), "{kl:?}");
        ((z.iter().map(|v| (v * v) as f64).sum::<f64>() / z.len() as f64).sqrt(), kl.iter().sum::<f64>() / kl.len() as f64)
    };
    let ((free, free_kl), (held, held_kl)) = (library_rms(&[]), library_rms(&["posterior_kl_weight=50"]));
    assert!(held < 0.5 * free, "library latent rms {held} with the KL term, {free} without");
    // And the metric shows it while training.
    assert!(held_kl < 0.5 * free_kl, "kl_prior {held_kl} with the KL term, {free_kl} without");
    assert!(TrainConfig::load(None, &["posterior_kl_weight=-1".into()]).is_err());
    let e = format!("{:#}", TrainConfig::load(None, &["latent_free=true".into(), "init_steps=0".into(), "posterior_kl_weight=1".into()]).unwrap_err());
    assert!(e.contains("no posterior for posterior_kl_weight"), "{e}");
}

fn dldl_cmd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dldl")).args(args).output().unwrap()
}

/// `dldl train` of a tiny DLDL (T_init 4) on `dataset` to `out`, `steps` main-loop
/// steps, logging every `log_every`.
fn tiny_train(dataset: &str, out: &str, steps: usize, log_every: usize, checkpoint_every: usize) -> Vec<String> {
    let run = ["train", "--dataset", dataset, "--out", out, "--steps", &steps.to_string()].map(String::from);
    let sizes = ["batch_size=16", "latent_dim=2", "policy_hidden=16", "critic_hidden=16", "posterior_hidden=16", "likelihood_hidden=16", "init_steps=4"].map(String::from);
    let every = [format!("log_every={log_every}"), format!("checkpoint_every={checkpoint_every}")];
    run.into_iter().chain(sizes.into_iter().chain(every).flat_map(|s| ["--set".to_string(), s])).collect()
}

#[test]
fn train_resume_and_encode_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("modes.mcap");
    write_modes(&file, 16);
    let out = dir.path().join("ck/run");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    let args = tiny_train(f, o, 6, 2, 4);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let r = dldl_cmd(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let ckpt = dir.path().join("ck/run.safetensors");
    assert_eq!(Checkpoint::read(&ckpt).unwrap().step, 10);
    let csv = dldl::learn::metrics::read(&dir.path().join("ck/run.metrics.csv")).unwrap();
    assert_eq!(csv.iter().map(|r| r.step).collect::<Vec<_>>(), vec![1, 3, 5, 7, 9]);
    assert!(dir.path().join("ck/run.train.rrd").exists());

    // Starting again over an existing checkpoint is refused; --resume extends it.
    let r = dldl_cmd(&args);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("pass --resume"));
    // The first command again with --resume: its --set values are the checkpoint's, so
    // taken; the run is at its total, so nothing is trained and no file touched.
    let files = ["ck/run.safetensors", "ck/run.metrics.csv", "ck/run.train.rrd"].map(|f| std::fs::read(dir.path().join(f)).unwrap());
    let mut again = args.clone();
    again.push("--resume");
    let r = dldl_cmd(&again);
    let said = String::from_utf8_lossy(&r.stdout).to_string();
    assert!(r.status.success() && said.contains("is at step 10, its run's total (6 main-loop steps and T_init's 4): nothing to train") && said.contains("give more than 6"), "{said} {}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(files, ["ck/run.safetensors", "ck/run.metrics.csv", "ck/run.train.rrd"].map(|f| std::fs::read(dir.path().join(f)).unwrap()));
    // A --set that is not the checkpoint's is refused, naming it with both values.
    let mut other = again.clone();
    other.extend(["--set", "alpha_q=0.5"]);
    let e = String::from_utf8_lossy(&dldl_cmd(&other).stderr).to_string();
    assert!(e.contains("would change alpha_q (the checkpoint's 1.0, given 0.5)"), "{e}");
    // Compared with the checkpoint's, not held to the defaults' checkpoint_every (500).
    let e = String::from_utf8_lossy(&dldl_cmd(&["train", "--dataset", f, "--out", o, "--set", "log_every=7", "--resume"]).stderr).to_string();
    assert!(e.contains("log_every (the checkpoint's 2, given 7)") && !e.contains("must be a multiple"), "{e}");
    // Only some of its --set: the rest are the defaults, said so.
    let e = String::from_utf8_lossy(&dldl_cmd(&["train", "--dataset", f, "--out", o, "--set", "batch_size=16", "--resume"]).stderr).to_string();
    assert!(e.contains("latent_dim (the checkpoint's 2, the default, not given here, 16)") && !e.contains("batch_size"), "{e}");
    let r = dldl_cmd(&["train", "--dataset", f, "--out", o, "--steps", "10", "--resume"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(Checkpoint::read(&ckpt).unwrap().step, 14);
    let csv = dldl::learn::metrics::read(&dir.path().join("ck/run.metrics.csv")).unwrap();
    assert_eq!(csv.iter().map(|r| r.step).collect::<Vec<_>>(), vec![1, 3, 5, 7, 9, 11, 13]);
    // Training time counts on from the first run's, and its rows read as they were written.
    let seconds: Vec<f64> = csv.iter().map(|r| r.values.iter().find(|(k, _)| k == "seconds").unwrap().1).collect();
    assert!(seconds.windows(2).all(|w| w[0] <= w[1]), "{seconds:?}");
    let text = std::fs::read_to_string(dir.path().join("ck/run.metrics.csv")).unwrap();
    assert!(text.lines().skip(1).all(|l| l.split(',').nth(2).is_some_and(|s| !s.contains('e'))), "{text}");
    // --resume goes only forward: a total before the checkpoint's step is refused, and
    // the metrics stay.
    let r = dldl_cmd(&["train", "--dataset", f, "--out", o, "--steps", "2", "--resume"]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("ends before the checkpoint's step 14"), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(dldl::learn::metrics::read(&dir.path().join("ck/run.metrics.csv")).unwrap().len(), 7);

    // A `steps` among the first command's --set is the new total, as --steps is (it had
    // been dropped, the run going on to its old total).
    let mut by_set: Vec<&str> = [&args[..5], &args[7..]].concat();
    assert_eq!(args[5], "--steps");
    by_set.extend(["--set", "steps=12", "--resume"]);
    let r = dldl_cmd(&by_set);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(Checkpoint::read(&ckpt).unwrap().step, 16);
    // An --out in a folder not there yet is made.
    let deep = dir.path().join("libs/new/run.latents.json");
    let r = dldl_cmd(&["encode", "--checkpoint", ckpt.to_str().unwrap(), "--dataset", f, "--out", deep.to_str().unwrap()]);
    assert!(r.status.success() && deep.exists(), "{}", String::from_utf8_lossy(&r.stderr));
    let r = dldl_cmd(&["encode", "--checkpoint", ckpt.to_str().unwrap(), "--dataset", f]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let lib = dldl::learn::encode::LatentLibrary::load(&dir.path().join("ck/run.latents.json")).unwrap();
    assert_eq!(lib.episodes.len(), 4);
    assert_eq!(lib.episodes[2].style["mode"], 2.0);
    assert_eq!(lib.episodes[2].latent.len(), 2);
    // Training on past the library's policy says so, with the command that encodes it
    // again (eval and the lab refuse the library after it).
    let r = dldl_cmd(&["train", "--dataset", f, "--out", o, "--steps", "14", "--resume"]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success() && e.contains("run.latents.json: encoded from the checkpoint at step 16") && e.contains("`dldl encode --checkpoint"), "{e}");
    // Another zone's episodes encode, with a warning that eval and the lab run them in
    // the checkpoint's zone.
    let elsewhere = dir.path().join("elsewhere.mcap");
    write_modes_in(&elsewhere, 16, "synthetic", "elsewhere");
    let r = dldl_cmd(&["encode", "--checkpoint", ckpt.to_str().unwrap(), "--dataset", elsewhere.to_str().unwrap(), "--out", dir.path().join("elsewhere.latents.json").to_str().unwrap()]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success() && e.contains("episodes from task 'elsewhere'") && e.contains("trained on 'modes'"), "{e}");
    assert!(!String::from_utf8_lossy(&dldl_cmd(&["encode", "--checkpoint", ckpt.to_str().unwrap(), "--dataset", f]).stderr).contains("episodes from task"));

    // A bad override is an error naming the key, and leaves no folder behind (the
    // output's folder is made only once the inputs and the config are good).
    let r = dldl_cmd(&["train", "--dataset", f, "--out", dir.path().join("new/x").to_str().unwrap(), "--set", "nope=1"]);
    assert!(String::from_utf8_lossy(&r.stderr).contains("unknown config key `nope`"));
    assert!(!dir.path().join("new").exists(), "a failed train left its output folder behind");
    // What a run stopped before its first checkpoint left is not replaced unasked.
    std::fs::write(dir.path().join("failed.metrics.csv"), "step,phase\n").unwrap();
    let r = dldl_cmd(&["train", "--dataset", f, "--out", dir.path().join("failed").to_str().unwrap()]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && e.contains("failed.metrics.csv is there without a checkpoint"), "{e}");
    // Data labelled as one of our robots must be that robot's layout (a model of it
    // would train, then be refused by every rollout).
    let g1 = dir.path().join("not-g1.mcap");
    write_modes_as(&g1, 16, "g1");
    let r = dldl_cmd(&["train", "--dataset", g1.to_str().unwrap(), "--out", dir.path().join("g1run").to_str().unwrap(), "--steps", "2"]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && e.contains("not-g1.mcap"), "{e}");
    assert!(!dir.path().join("g1run.metrics.csv").exists());
}

/// A run that ended inside a metrics window (its total off the log_every grid),
/// resumed with more steps, goes on with that window: its CSV and checkpoint are an
/// unstopped run's (it had kept a short row and started a new window there).
#[test]
fn a_finished_run_resumed_further_has_the_metrics_of_an_unstopped_one() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("modes.mcap");
    write_modes(&file, 16);
    let f = file.to_str().unwrap();
    let run = |out: &str, steps: usize| {
        let args = tiny_train(f, dir.path().join(out).to_str().unwrap(), steps, 3, 3);
        let r = dldl_cmd(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    };
    // T_init 4 then 12 steps, logging every 3: rows after steps 3, 4, 6, 9, 12, 15, 16.
    run("whole", 12);
    // 4 steps (a total of 8, a short window 7..8), then on to 12.
    run("parts", 4);
    let r = dldl_cmd(&["train", "--dataset", f, "--out", dir.path().join("parts").to_str().unwrap(), "--steps", "12", "--resume"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let read = |name: &str| std::fs::read(dir.path().join(name)).unwrap();
    assert!(read("whole.safetensors") == read("parts.safetensors"), "the checkpoints differ");
    // Every column but the wall-clock seconds.
    let rows = |name: &str| -> Vec<String> {
        String::from_utf8(read(name)).unwrap().lines().map(|l| l.split(',').enumerate().filter(|(i, _)| *i != 2).map(|(_, c)| c).collect::<Vec<_>>().join(",")).collect()
    };
    assert_eq!(rows("parts.metrics.csv"), rows("whole.metrics.csv"));
}

/// A metrics window that would span the end of T_init ends there: no row averages
/// T_init steps with main-loop ones under either phase's name.
#[test]
fn a_metrics_window_ends_where_t_init_does() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("modes.mcap");
    write_modes(&file, 16);
    let out = dir.path().join("run");
    // T_init 4, logging every 3 steps: windows end after steps 3, 4 (T_init's end), 6, 9, 10.
    let args = tiny_train(file.to_str().unwrap(), out.to_str().unwrap(), 6, 3, 3);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let r = dldl_cmd(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let csv = dldl::learn::metrics::read(&dir.path().join("run.metrics.csv")).unwrap();
    let value = |r: &dldl::learn::metrics::Row, k: &str| r.values.iter().find(|(n, _)| n == k).unwrap().1;
    let rows: Vec<(usize, f64)> = csv.iter().map(|r| (r.step, value(r, "phase"))).collect();
    assert_eq!(rows, vec![(2, 1.0), (3, 1.0), (5, 0.0), (8, 0.0), (9, 0.0)]);
    // The T_init rows carry no critic loss, the main-loop rows no T_init loss.
    for r in &csv {
        let init = value(r, "phase") == 1.0;
        assert_eq!(value(r, "loss_init").is_finite(), init, "{r:?}");
        assert_eq!(value(r, "loss_critic").is_finite(), !init, "{r:?}");
    }
    // The closing line counts the last window's steps: one (step 9).
    let said = String::from_utf8_lossy(&r.stdout);
    assert!(said.contains("last 1 steps to step 9"), "{said}");
}

/// Ctrl-C during `train`, inside a metrics window and before its first periodic
/// checkpoint: the run stops after the step under way (not at the window's end, which
/// a scheduler's grace period may not wait for), saved there with the window so far,
/// and `--resume` goes on to the checkpoint and rows of a run never stopped. The
/// SIGINT comes twice at once (as GNU `timeout -s INT` sends it): that is one Ctrl-C.
#[cfg(target_os = "linux")]
#[test]
fn ctrl_c_during_train_saves_a_checkpoint_to_resume_from() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("modes.mcap");
    write_modes(&file, 16);
    let out = dir.path().join("run");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    // T_init 4 steps, then windows of 100 000: the stop lands inside the first main-loop one.
    const WINDOW: usize = 100_000;
    let args = tiny_train(f, o, 10_000_000, WINDOW, 10_000_000);
    let child = Command::new(env!("CARGO_BIN_EXE_dldl")).args(&args).stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    // Once it has logged T_init's row (it watches for Ctrl-C before its first step).
    let csv = dir.path().join("run.metrics.csv");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 2 {
        assert!(std::time::Instant::now() < deadline, "no metrics rows in 60 s");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // And once it has run 100 ms of CPU more (tens of main-loop steps, whatever the
    // machine's load): a signal sent at once had landed before the first, on T_init's
    // boundary, when the child was slow to be scheduled.
    let after_row = cpu_ticks(child.id());
    while cpu_ticks(child.id()) < after_row + 10 {
        assert!(std::time::Instant::now() < deadline, "no main-loop steps in 60 s");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    for _ in 0..2 {
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    }
    let done = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&done.stderr).to_string();
    assert_eq!(done.status.code(), Some(130), "{err}");
    let said: usize = err.split("stopped at step ").nth(1).and_then(|s| s.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("{err}"));
    assert!(err.contains("--resume` goes on from it"), "{err}");
    let ckpt = dir.path().join("run.safetensors");
    let stopped = Checkpoint::read(&ckpt).unwrap();
    assert_eq!(stopped.step, said);
    // Inside a window: its sums are saved, and its short row written (as at a run's
    // end off the grid), without the MI estimate only a window's last step makes.
    let rows = |csv: &std::path::Path| dldl::learn::metrics::read(csv).unwrap().iter().map(|r| r.step).collect::<Vec<_>>();
    assert!(said > 4 && said < WINDOW, "the stop was not inside a window (step {said}): {err}");
    assert!(stopped.metrics_window.is_some(), "no metrics window saved at step {said}");
    assert_eq!(rows(&csv), vec![3, said - 1], "{err}");
    let short = dldl::learn::metrics::read(&csv).unwrap().pop().unwrap();
    let value = |k: &str| short.values.iter().find(|(n, _)| n == k).unwrap().1;
    assert!(value("loss_critic").is_finite() && value("mi_estimate").is_nan(), "{short:?}");
    // Resumed to the total it stopped at: nothing to train, the files as they are.
    let before = [std::fs::read(&ckpt).unwrap(), std::fs::read(&csv).unwrap()];
    let r = dldl_cmd(&["train", "--dataset", f, "--out", o, "--steps", &(said - 4).to_string(), "--resume"]);
    assert!(r.status.success() && String::from_utf8_lossy(&r.stdout).contains("nothing to train"), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(before == [std::fs::read(&ckpt).unwrap(), std::fs::read(&csv).unwrap()]);
    let main_steps = (said - 4 + 3).to_string();
    let r = dldl_cmd(&["train", "--dataset", f, "--out", o, "--steps", &main_steps, "--resume"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(Checkpoint::read(&ckpt).unwrap().step, said + 3, "--steps is the main loop's, after T_init's 4");
    // The same run unstopped.
    let whole = dir.path().join("whole");
    let args = tiny_train(f, whole.to_str().unwrap(), said - 4 + 3, WINDOW, 10_000_000);
    let r = dldl_cmd(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(std::fs::read(&ckpt).unwrap() == std::fs::read(dir.path().join("whole.safetensors")).unwrap(), "the checkpoints differ");
    // Every column but the wall-clock seconds.
    let columns = |p: &std::path::Path| -> Vec<String> {
        std::fs::read_to_string(p).unwrap().lines().map(|l| l.split(',').enumerate().filter(|(i, _)| *i != 2).map(|(_, c)| c).collect::<Vec<_>>().join(",")).collect()
    };
    assert_eq!(columns(&csv), columns(&dir.path().join("whole.metrics.csv")));
    assert_eq!(rows(&csv), vec![3, said + 2], "T_init's row and the run's last, short one");
}

/// User and system CPU time of process `pid` so far, in clock ticks (/proc/PID/stat).
#[cfg(target_os = "linux")]
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name's closing parenthesis: state is the first, utime
    // and stime the 12th and 13th.
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    fields.get(11).zip(fields.get(12)).map_or(0, |(u, s)| u.parse::<u64>().unwrap_or(0) + s.parse::<u64>().unwrap_or(0))
}

/// SIGTERM while `encode` works: it stops, says so and writes nothing, not even the
/// output's folder. The signal is sent once the process has installed its handler
/// (the SIGTERM bit of `SigCgt` in /proc), so it lands in the reading and encoding of
/// a dataset large enough to take a while (200 000 transitions). The child runs at
/// nice 19: on a loaded machine (the other tests of this binary training beside it)
/// this test's thread had seen the handler only after the child had finished.
#[cfg(target_os = "linux")]
#[test]
fn sigterm_during_encode_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (small, big) = (dir.path().join("small.mcap"), dir.path().join("big.mcap"));
    write_modes(&small, 16);
    write_modes(&big, 50_000);
    let run = dir.path().join("run");
    let args = tiny_train(small.to_str().unwrap(), run.to_str().unwrap(), 2, 2, 2);
    let r = dldl_cmd(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let out = dir.path().join("new/lib.json");
    let ckpt = dir.path().join("run.safetensors");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dldl"));
    // SAFETY: setpriority(2) on the child itself, between fork and exec.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut cmd, || {
            libc::setpriority(libc::PRIO_PROCESS, 0, 19);
            Ok(())
        });
    }
    let mut child = cmd
        .args(["encode", "--checkpoint", ckpt.to_str().unwrap(), "--dataset", big.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let caught = |pid: u32| -> bool {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        let mask = status.lines().find_map(|l| l.strip_prefix("SigCgt:")).and_then(|m| u64::from_str_radix(m.trim(), 16).ok()).unwrap_or(0);
        mask & (1 << (libc::SIGTERM - 1)) != 0
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !caught(child.id()) {
        assert!(child.try_wait().unwrap().is_none(), "encode ended before its handler was seen");
        assert!(std::time::Instant::now() < deadline, "no SIGTERM handler in 60 s");
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let done = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&done.stderr).to_string();
    assert_eq!(done.status.code(), Some(143), "{err}");
    assert!(err.contains(&format!("stopped: nothing written (no {} made)", out.display())), "{err}");
    assert!(!dir.path().join("new").exists(), "the stopped encode made its output's folder");
}

/// An update that leaves non-finite weights behind is not saved over the last
/// checkpoint, which stays as it was (and resumable).
#[test]
fn non_finite_weights_are_not_saved_over_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, data) = modes_data(dir.path(), 8);
    // Learning rates no run should use: the first updates throw the weights past f32.
    let mut dldl = Dldl::new(tiny(&["lr_likelihood=1e38", "lr_posterior=1e38"]), Dims { state: 3, action: 2, latent: 2 }, &device());
    let path = dir.path().join("c.safetensors");
    checkpoint::save(&dldl, &data.layout, &data.norm, &path).unwrap();
    let before = std::fs::read(&path).unwrap();
    for _ in 0..4 {
        let _ = dldl.train_step(&data, false);
    }
    let e = format!("{:#}", checkpoint::save(&dldl, &data.layout, &data.norm, &path).unwrap_err());
    assert!(e.contains("not saved at step") && e.contains("holds a non-finite value") && e.contains("c.safetensors is as it was"), "{e}");
    assert!(std::fs::read(&path).unwrap() == before, "the last checkpoint was replaced");
    assert!(Checkpoint::read(&path).unwrap().into_trainer(&device()).is_ok());
}
