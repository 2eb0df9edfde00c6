//! Fused execution and evaluation: fallbacks on unusable policy outputs, and a tiny
//! end-to-end sweep through the command line (table, files, determinism across jobs
//! and shards).

use std::path::Path;
use std::sync::Arc;

mod common;
use common::{tiny_checkpoint, walking_g1};

use dldl::control::poe::fuse;
use dldl::eval::{Execution, Rollout};
use dldl::learn::act::Policy;
use dldl::robot::Robot;
use dldl::sim::scene::default_scene_path;

fn rollout(robot: &Arc<Robot>, policy: Policy, x: f64) -> Rollout {
    Rollout::new(robot, &default_scene_path(), "open", Default::default(), 1.0, 3)
        .unwrap()
        .with_policy(Arc::new(policy), vec![0.5, -0.5], Execution::Fused { x, stochastic: false })
        .unwrap()
}

#[test]
fn the_acting_policy_is_the_trained_network() {
    use burn::tensor::{Tensor, TensorData};
    let robot = walking_g1();
    let dir = tempfile::tempdir().unwrap();
    let mut ck = tiny_checkpoint(&robot, dir.path());
    let s = ck.dims.state;
    // A normaliser that moves every component: acting must apply it to the state (and
    // not to the latent) as training did.
    ck.norm = dldl::learn::data::Normalizer { mean: (0..s).map(|k| 0.1 * k as f32 - 0.5).collect(), std: (0..s).map(|k| 0.5 + 0.05 * k as f32).collect() };
    let policy = Policy::from_checkpoint(&ck).unwrap();
    let exact = Policy::exact_from_checkpoint(&ck).unwrap();
    let device = dldl::learn::device("cpu").unwrap();
    let net = ck.policy(&device).unwrap();
    let obs: Vec<f64> = (0..s).map(|k| ((k * 37 % 11) as f64 - 5.0) * 0.3).collect();
    let z = [0.7f32, -0.2];
    let obs32: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
    let input: Vec<f32> = ck.norm.apply(&obs32).into_iter().chain(z).collect();
    let out = net.forward(Tensor::<2>::from_data(TensorData::new(input, [1, s + 2]), &device), ck.config.log_std_min, ck.config.log_std_max);
    let mean = out.mean.into_data().try_to_vec::<f32>().unwrap();
    let log_std = out.log_std.into_data().try_to_vec::<f32>().unwrap();
    let (d, e) = (policy.act(&obs, &z).unwrap(), exact.act(&obs, &z).unwrap());
    for k in 0..mean.len() {
        assert!((e.mean[k] - mean[k] as f64).abs() < 1e-5, "f32 path, component {k}");
        assert!((e.var[k] - (2.0 * log_std[k] as f64).exp()).abs() < 1e-5);
        // f16 weights: within a few parts in a thousand of the output scale.
        assert!((d.mean[k] - mean[k] as f64).abs() < 5e-3, "f16 path, component {k}: {} vs {}", d.mean[k], mean[k]);
    }
    assert!(policy.act(&obs[1..], &z).is_err(), "a short observation is an error");
    // Acting rounds the weights to f16 on every CPU (with F16C or without): it acts as
    // the same model with its weights rounded beforehand, bit for bit.
    let mut rounded = ck.clone();
    for (_, t) in rounded.tensors.iter_mut().filter(|(n, _)| n.starts_with("nets.policy.") && n.ends_with("weight")) {
        t.values.iter_mut().for_each(|v| *v = half::f16::from_f32(*v).to_f32());
    }
    let r = Policy::from_checkpoint(&rounded).unwrap().act(&obs, &z).unwrap();
    assert_eq!(d.mean.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), r.mean.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    // A weight past f16's range would act as infinity (every step a fallback): refused.
    let mut big = ck.clone();
    big.tensors.get_mut("nets.policy.net.layers.0.weight").unwrap().values[3] = 1e6;
    let e = format!("{:#}", Policy::from_checkpoint(&big).unwrap_err());
    assert!(e.contains("nets.policy") && e.contains("past what an f16 holds"), "{e}");
}

#[test]
fn unusable_policy_outputs_fall_back_to_phi_and_are_counted() {
    let robot = walking_g1();
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(&robot, dir.path());
    let out_bias = "nets.policy.net.layers.2.bias";
    let a = robot.model.joints.len();

    // NaN in pi's mean: every step executes Phi's mean and is counted as non-finite.
    let mut bad = ck.clone();
    bad.tensors.get_mut(out_bias).unwrap().values[0] = f32::NAN;
    let mut r = rollout(&robot, Policy::from_checkpoint(&bad).unwrap(), -2.4);
    for _ in 0..10 {
        let s = r.step().unwrap();
        assert_eq!(s.fallback, Some(dldl::control::poe::Fallback::NonFinitePolicy));
        assert_eq!(s.step.action, s.step.mu_phi, "Phi's mean is what runs");
        assert!(s.step.state.q.iter().all(|q| q.is_finite()));
    }
    assert_eq!((r.fallbacks.non_finite, r.fallbacks.out_of_bounds), (10, 0));

    // Pushed over with the NaN policy: the step that fell fell back too, so the
    // fallbacks are every step taken, and the record's steps (the share's denominator)
    // count that step, which survival does not.
    let mut r = rollout(&robot, Policy::from_checkpoint(&bad).unwrap(), -2.4);
    for _ in 0..5 {
        r.step().unwrap();
    }
    r.ep.sim.push(nalgebra::Vector3::new(0.0, 200.0, 0.0), 0.1).unwrap();
    let o = r.run(|_, s| {
        assert!(s.fallback.is_some());
        Ok(())
    })
    .unwrap();
    assert!(matches!(o.ending.as_str(), "fall" | "contact"), "{}", o.ending);
    assert_eq!(o.survival_steps + 1, r.ep.steps);
    assert_eq!(o.fallbacks.total(), r.ep.steps);
    let record = dldl::eval::evaluate::EvalRecord { index: 0, seed: 3, latent: vec![], library_episode: None, survival_steps: o.survival_steps, velocity: o.velocity, ending: o.ending.clone(), fallback_steps: o.fallbacks.total(), profile: vec![] };
    assert_eq!(record.steps_taken(), record.fallback_steps, "a fallback share of 1");

    // NaN in a hidden unit: the ReLU must pass it on (f32::max(NaN, 0) is 0).
    let mut hidden_nan = ck.clone();
    hidden_nan.tensors.get_mut("nets.policy.net.layers.0.bias").unwrap().values[0] = f32::NAN;
    let mut r = rollout(&robot, Policy::from_checkpoint(&hidden_nan).unwrap(), -2.4);
    for _ in 0..3 {
        assert_eq!(r.step().unwrap().fallback, Some(dldl::control::poe::Fallback::NonFinitePolicy));
    }

    // A policy trained at another control rate does not act at this one.
    let mut slow = Policy::from_checkpoint(&ck).unwrap();
    slow.control_hz = 25.0;
    let e = Rollout::new(&robot, &default_scene_path(), "open", Default::default(), 1.0, 3).unwrap().with_policy(Arc::new(slow), vec![0.5, -0.5], Execution::Baseline).err().unwrap();
    assert!(e.to_string().contains("trained at 25 Hz control, this run steps at 50 Hz"), "{e}");

    // A policy that fails inside a step (here the PoE refuses x = NaN) after Phi has
    // been asked: the physics goes ahead with Phi's action. `step` is an error; the
    // step is kept for `step_kept` and `run`'s callback (a log shows it and why).
    let mut r = rollout(&robot, Policy::from_checkpoint(&ck).unwrap(), f64::NAN);
    let (s, failed) = r.step_kept().unwrap();
    let why = format!("{:#}", failed.expect("the policy's error"));
    assert!(why.contains("the policy failed in this step; it went ahead with Phi's action") && why.contains("x is NaN"), "{why}");
    assert_eq!((s.policy_failed.as_deref(), &s.step.action, r.ep.steps), (Some(why.as_str()), &s.step.mu_phi, 1));
    assert!(format!("{:#}", r.step().err().expect("an error")).contains("x is NaN"));
    assert_eq!(r.ep.steps, 2, "the physics stepped");
    let mut seen = vec![];
    let e = r
        .run(|r, s| {
            seen.push((r.ep.steps, s.policy_failed.is_some()));
            Ok(())
        })
        .unwrap_err();
    assert!(format!("{e:#}").contains("x is NaN"));
    assert_eq!(seen, vec![(3, true)], "run's callback sees the failed step, then it ends");
    // `record` of such a rollout: the step and the event saying why are in the file
    // left behind.
    let mut r = rollout(&robot, Policy::from_checkpoint(&ck).unwrap(), f64::NAN);
    let out = dir.path().join("failed.rrd");
    let e = dldl::viz::session::record_rollout(&mut r, &dldl::viz::Sink::File(out.clone()), None).unwrap_err();
    assert!(format!("{e:#}").contains("x is NaN"), "{e:#}");
    let partial = dldl::viz::partial_path(&out);
    assert!(!out.exists() && partial.exists(), "the failed run's file is left as its .partial");
    assert_eq!(common::pose_steps_partial(&partial, "g1", robot.model.links.len()), 1, "the failed step (record logs no start pose)");
    let events = common::event_texts(&partial);
    assert!(events.iter().any(|t| t.starts_with("g1, t = 0.02 s: the policy failed in this step") && t.contains("x is NaN")), "{events:?}");

    // A mean far past the joint limits (1000 action units on the last joint).
    let mut far = ck.clone();
    far.tensors.get_mut(out_bias).unwrap().values[a - 1] = 1000.0;
    let mut r = rollout(&robot, Policy::from_checkpoint(&far).unwrap(), 0.0);
    for _ in 0..10 {
        let s = r.step().unwrap();
        let Some(dldl::control::poe::Fallback::OutOfBounds(past)) = &s.fallback else { panic!("{:?}", s.fallback) };
        assert_eq!(past.iter().map(|p| p.joint).collect::<Vec<_>>(), vec![a - 1], "only the last joint is past its limit");
    }
    assert_eq!((r.fallbacks.non_finite, r.fallbacks.out_of_bounds), (0, 10));
    assert_eq!(r.fallbacks.past_limit.iter().sum::<u64>(), 10);
    assert_eq!(r.fallbacks.past_limit[a - 1], 10, "counted against the last joint");
    assert_eq!(r.outcome().fallbacks.total(), 10);
}

/// The QD score and descriptor of a rollout, counted here from its steps: every step
/// at a time limit; at a fall, the steps before the one that fell. The velocity is the
/// mean base velocity over those steps.
#[test]
fn a_rollouts_survival_and_velocity_are_its_steps_before_an_ending_fall() {
    let robot = walking_g1();
    for push in [None, Some(200.0)] {
        let mut r = Rollout::new(&robot, &default_scene_path(), "open", Default::default(), 1.0, 3).unwrap();
        let mut velocities = vec![];
        let mut last_ending = None;
        while !r.is_over() {
            if velocities.len() == 5 {
                if let Some(side) = push {
                    // A sideways shove of 200 N·s over 0.1 s: far past what Phi recovers from (30).
                    r.ep.sim.push(nalgebra::Vector3::new(0.0, side, 0.0), 0.1).unwrap();
                }
            }
            let s = r.step().unwrap();
            velocities.push(s.step.state.base_linvel);
            last_ending = s.step.ending.clone();
        }
        let counted = match (push, last_ending) {
            (None, Some(dldl::control::episode::Ending::TimeLimit)) => velocities.len(),
            (Some(_), Some(dldl::control::episode::Ending::Fall(_) | dldl::control::episode::Ending::Contact)) => velocities.len() - 1,
            (p, e) => panic!("push {p:?} ended with {e:?}"),
        };
        let o = r.outcome();
        assert_eq!(o.survival_steps as usize, counted, "push {push:?}: {} steps", velocities.len());
        let mean = velocities[..counted].iter().sum::<nalgebra::Vector3<f64>>() / counted as f64;
        let v = [mean.x, mean.y, mean.z];
        assert!(o.velocity.iter().zip(v).all(|(a, b)| (a - b).abs() < 1e-12), "push {push:?}: {:?} vs {v:?}", o.velocity);
        if push.is_none() {
            assert_eq!(counted, 50, "1 s at 50 Hz");
            assert!(v[0] > 0.05, "Phi walks forward in the open zone: {v:?}");
        } else {
            assert!(counted > 5 && counted < 50);
        }
    }
}

#[test]
fn the_executed_action_is_the_poe_mean_of_phi_and_pi() {
    let robot = walking_g1();
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(&robot, dir.path());
    let policy = Policy::from_checkpoint(&ck).unwrap();
    for x in [-2.4, f64::NEG_INFINITY, f64::INFINITY] {
        let mut r = rollout(&robot, policy.clone(), x);
        let mut fused = 0;
        for _ in 0..5 {
            let obs = r.ep.observation().to_vec();
            let d = policy.act(&obs, &[0.5, -0.5]).unwrap();
            let s = r.step().unwrap();
            if s.fallback.is_some() {
                continue;
            }
            let f = fuse(&s.step.mu_phi, x, &d.mean, &d.var).unwrap();
            // What the physics ran is mu_f after the joint-limit clamp of the targets.
            let max_diff = s.step.action.iter().zip(&f.mean).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(max_diff < 1e-9, "x {x}: executed action differs from mu_f by {max_diff}");
            // Phi's weight per joint is var_pi / (var_pi + exp(x)) (Eq. 38), averaged.
            let share = d.var.iter().map(|v| if x == f64::NEG_INFINITY { 1.0 } else { v / (v + x.exp()) }).sum::<f64>() / d.var.len() as f64;
            assert!((s.phi_share - share).abs() < 1e-12, "x {x}: Phi's share {} against {share}", s.phi_share);
            fused += 1;
        }
        assert!(fused >= 3, "x {x}: only {fused} of 5 steps were fused");
    }
}

/// Stochastic execution runs a draw of N(mu_f, Sigma_f) (Eqs. 36-38): the executed
/// actions, standardised by the fused mean and variance, are standard normal; the draws
/// are the rollout's seed's, the same on a rerun and others for another seed.
#[test]
fn stochastic_execution_samples_the_fused_gaussian_from_the_rollouts_seed() {
    let robot = walking_g1();
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(&robot, dir.path());
    let policy = Arc::new(Policy::from_checkpoint(&ck).unwrap());
    let x = -2.4;
    let run = |seed: u64| {
        let mut r = Rollout::new(&robot, &default_scene_path(), "open", Default::default(), 1.0, seed)
            .unwrap()
            .with_policy(policy.clone(), vec![0.5, -0.5], Execution::Fused { x, stochastic: true })
            .unwrap();
        let (mut actions, mut standardised) = (vec![], vec![]);
        for _ in 0..12 {
            let obs = r.ep.observation().to_vec();
            let d = policy.act(&obs, &[0.5, -0.5]).unwrap();
            let s = r.step().unwrap();
            if s.fallback.is_none() {
                let f = fuse(&s.step.mu_phi, x, &d.mean, &d.var).unwrap();
                standardised.extend(s.step.action.iter().zip(f.mean.iter().zip(&f.var)).map(|(a, (m, v))| (a - m) / v.sqrt()));
            }
            actions.push(s.step.action);
        }
        (actions, standardised)
    };
    let (a, z) = run(3);
    assert!(z.len() >= 8 * robot.model.joints.len(), "{} fused components", z.len());
    let n = z.len() as f64;
    let mean = z.iter().sum::<f64>() / n;
    let std = (z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 0.25 && (0.8..1.2).contains(&std), "standardised draws: mean {mean}, std {std} over {n}");
    assert_eq!(run(3).0, a, "the same seed, the same draws");
    assert_ne!(run(4).0[0], a[0], "another seed, other draws");
}

/// AWAC's policy is trained without a latent (zeros in its place): acting, it ignores
/// the z it is given, where a DLDL policy does not.
#[test]
fn a_latent_free_policy_ignores_the_latent() {
    let robot = walking_g1();
    let dir = tempfile::tempdir().unwrap();
    let mut ck = tiny_checkpoint(&robot, dir.path());
    let obs: Vec<f64> = (0..ck.dims.state).map(|k| (k as f64 * 0.37).sin()).collect();
    let act = |ck: &dldl::learn::Checkpoint, z: &[f32]| Policy::from_checkpoint(ck).unwrap().act(&obs, z).unwrap().mean;
    assert_ne!(act(&ck, &[0.9, -0.9]), act(&ck, &[-0.9, 0.9]), "DLDL's policy reads z");
    ck.config.latent_free = true;
    assert_eq!(act(&ck, &[0.9, -0.9]), act(&ck, &[-0.9, 0.9]));
    assert_eq!(act(&ck, &[0.9, -0.9]), act(&ck, &[0.0, 0.0]), "as with zeros in z's place");
}

fn dldl_cmd(args: &[&str]) -> String {
    let out = common::dldl(args);
    assert!(out.status.success(), "dldl {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn entries(path: &Path) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v["entries"].clone()
}

#[test]
fn a_tiny_sweep_produces_the_table_the_same_for_any_jobs_and_shards() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let robot = walking_g1();
    let mut cfg = dldl::data::collect::CollectConfig::new("open", 2);
    cfg.seconds = 1.0;
    dldl::data::collect::collect(&robot, &cfg, Path::new(&d("g1.mcap")), |_| {}).unwrap();
    let tiny = ["--steps", "4", "--set", "init_steps=2", "--set", "latent_dim=2", "--set", "batch_size=16", "--set", "policy_hidden=16", "--set", "critic_hidden=16", "--set", "posterior_hidden=16", "--set", "likelihood_hidden=16"];
    let data = d("g1.mcap");
    let mut train = vec!["train", "--dataset", data.as_str()];
    let (ck, awac) = (d("ck"), d("ck-awac"));
    dldl_cmd(&[&train[..], &["--out", &ck], &tiny[..]].concat());
    train.push("--awac");
    // --awac sets init_steps=0 itself (with T_init steps it would be refused).
    let awac_args: Vec<&str> = ["--steps", "4", "--set", "latent_dim=2", "--set", "batch_size=16", "--set", "policy_hidden=16", "--set", "critic_hidden=16"].to_vec();
    dldl_cmd(&[&train[..], &["--out", &awac], &awac_args[..]].concat());
    dldl_cmd(&["encode", "--checkpoint", &format!("{ck}.safetensors"), "--dataset", &d("g1.mcap")]);

    let sweep = |extra: &[&str], out: &str| {
        let base = [
            "sweep", "--checkpoints", &format!("{ck}.safetensors"), "--awac", &format!("{awac}.safetensors"), "--tasks", "open", "--x", "-2.4,-4.8", "--evals", "3",
            "--steps", "25", "--c", "2,7", "--latents", "library", "--out", out,
        ];
        dldl_cmd(&[&base[..], extra].concat())
    };
    let table = sweep(&["--jobs", "2"], &d("whole"));
    for row in ["DLDL x=-2.4", "DLDL x=-4.8", "Phi alone", "pi alone", "AWAC x=-2.4", "AWAC x=-4.8", "Forward walking", "c=2", "c=7", "coverage"] {
        assert!(table.contains(row), "no `{row}` in the table:\n{table}");
    }
    let whole = entries(&dir.path().join("whole.json"));
    assert_eq!(whole.as_array().unwrap().len(), 6);
    for e in whole.as_array().unwrap() {
        assert_eq!(e["report"]["records"].as_array().unwrap().len(), 3);
        assert_eq!(e["report"]["archives"].as_array().unwrap().len(), 2);
        // DLDL rows record the library latent each evaluation drew; AWAC and Phi's none.
        let latent_free = e["row"]["kind"] != "Dldl" && e["row"]["kind"] != "PolicyOnly";
        for r in e["report"]["records"].as_array().unwrap() {
            assert_eq!(r["latent"].as_array().unwrap().is_empty(), latent_free, "{}: {r}", e["row"]);
        }
    }
    for ext in ["csv", "txt", "rrd"] {
        assert!(dir.path().join(format!("whole.{ext}")).exists(), "no whole.{ext}");
    }
    // Each archive is its records' (velocity descriptor, survival score), rebuilt here;
    // the CSV's QD and coverage are those archives'; every row of the task ran the same
    // seeds, and the DLDL rows the same library latents.
    let result = dldl::eval::sweep::SweepResult::load_json(Path::new(&d("whole.json"))).unwrap();
    let csv = std::fs::read_to_string(d("whole.csv")).unwrap();
    let mut csv_rows = csv.lines().skip(1);
    let seeds = |e: &dldl::eval::sweep::Entry| e.report.records.iter().map(|r| r.seed).collect::<Vec<_>>();
    let latents = |e: &dldl::eval::sweep::Entry| e.report.records.iter().map(|r| r.latent.clone()).collect::<Vec<_>>();
    let dldl_rows: Vec<_> = result.entries.iter().filter(|e| matches!(e.row.kind, dldl::eval::sweep::RowKind::Dldl | dldl::eval::sweep::RowKind::PolicyOnly)).collect();
    assert_eq!(dldl_rows.len(), 3);
    assert!(dldl_rows.iter().all(|e| latents(e) == latents(dldl_rows[0])));
    for e in &result.entries {
        assert_eq!(seeds(e), seeds(&result.entries[0]), "{}", e.row.label());
        for a in &e.report.archives {
            let mut rebuilt = dldl::eval::archive::Archive::new(a.lower.clone(), a.upper.clone(), a.cells).unwrap();
            for r in &e.report.records {
                rebuilt.add(&r.velocity, r.survival_steps as f64).unwrap();
            }
            assert_eq!(rebuilt.scores, a.scores, "{} c={}", e.row.label(), a.cells);
            let filled: Vec<f64> = a.scores.iter().flatten().copied().collect();
            let row: Vec<&str> = csv_rows.next().unwrap().split(',').collect();
            assert_eq!((row[1], row[3]), (e.row.label().as_str(), a.cells.to_string().as_str()));
            assert_eq!(row[4].parse::<f64>().unwrap(), filled.iter().sum::<f64>(), "{row:?}");
            assert_eq!(row[5].parse::<usize>().unwrap(), filled.len());
            // Written in full: k / 343 (c = 7) is not a 6-decimal number, and a few cells
            // of c = 256 had read 0.
            assert_eq!(row[6].parse::<f64>().unwrap(), filled.len() as f64 / (a.cells as f64).powi(3), "{row:?}");
        }
    }
    // The same evaluations on one thread, and split in two shards then merged.
    sweep(&["--jobs", "1"], &d("one"));
    assert_eq!(entries(&dir.path().join("one.json")), whole, "--jobs changed the results");
    let said = sweep(&["--shard", "0/2"], &d("s0"));
    assert!(said.contains("QD score (Eq. 35) of 2 evaluations (shard 0/2 of a run of 3) per cell"), "{said}");
    sweep(&["--shard", "1/2", "--jobs", "1"], &d("s1"));
    dldl_cmd(&["archive", "merge", &d("s0.json"), &d("s1.json"), "--out", &d("merged")]);
    assert_eq!(entries(&dir.path().join("merged.json")), whole, "merged shards differ from the whole");
    // Merging a shard with itself is refused (an evaluation in two shards).
    let out = common::dldl(&["archive", "merge", &d("s0.json"), &d("s0.json"), "--out", &d("bad")]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("in two shards"));
    // Two shards of three are not a whole result, nor are shards of different splits.
    sweep(&["--shard", "0/3"], &d("t0"));
    sweep(&["--shard", "1/3"], &d("t1"));
    for (inputs, why) in [(["t0.json", "t1.json"], "shard 2/3 of the 3 missing"), (["s0.json", "t1.json"], "different splits: 0/2, 1/3")] {
        let out = common::dldl(&["archive", "merge", &d(inputs[0]), &d(inputs[1]), "--out", &d("part")]);
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && e.contains(why), "{inputs:?}: {e}");
    }
    assert!(!dir.path().join("part.json").exists());
    // A shard cut short or edited is refused, not averaged as whole.
    let s1: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d("s1.json")).unwrap()).unwrap();
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = s1.clone();
        f(&mut v);
        std::fs::write(d("edited.json"), serde_json::to_string(&v).unwrap()).unwrap();
        let out = common::dldl(&["archive", "merge", &d("s0.json"), &d("edited.json"), "--out", &d("part")]);
        assert!(!out.status.success(), "merged an edited shard");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let e = edit(&|v| v["entries"][0]["report"]["records"] = serde_json::json!([]));
    assert!(e.contains("evaluations [0, 2] held, not 0..3 once each"), "{e}");
    // Shards of other settings or of another run (models, execution, physics).
    let e = edit(&|v| v["entries"][0]["task"] = serde_json::json!("side"));
    assert!(e.contains("the results hold different settings (tasks, x or rows): open DLDL x=-2.4, "), "{e}");
    let e = edit(&|v| v["run"]["stochastic"] = serde_json::json!(true));
    assert!(e.contains("the results are of different runs: executing the mean against a sample (--stochastic)"), "{e}");
    let e = edit(&|v| {
        v.as_object_mut().unwrap().remove("run");
    });
    assert!(e.contains("written by an older dldl"), "{e}");
    let e = edit(&|v| v["run"]["models"]["open"][0] = serde_json::json!("other.safetensors (1 bytes)"));
    assert!(e.contains("other.safetensors (1 bytes)"), "{e}");
    let e = edit(&|v| v["entries"][0]["report"]["records"][0]["survival_steps"] = serde_json::json!(1_000_000_000));
    assert!(e.contains("survived 1000000000 steps of an episode of 25"), "{e}");
    let e = edit(&|v| {
        let scores = v["entries"][0]["report"]["archives"][0]["scores"].as_array_mut().unwrap();
        *scores.iter_mut().find(|s| !s.is_null()).unwrap() = serde_json::json!(-5.0);
    });
    assert!(e.contains("holds a score of -5, not 0..=25 survival steps"), "{e}");
    let e = edit(&|v| v["entries"][0]["report"]["records"][0]["velocity"][0] = serde_json::json!(1e30));
    assert!(e.contains("edited.json: open DLDL x=-2.4 evaluation") && e.contains("has mean velocity [1e30,") && e.contains("not within 100 m/s"), "{e}");
    assert!(!dir.path().join("part.json").exists());
    // A sweep's models must be there and be --robot's, before any evaluation runs.
    let out = common::dldl(&["sweep", "--checkpoints", &d("none-{task}.safetensors"), "--awac", "none", "--tasks", "open"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("not found: ") && e.contains("none-open.safetensors (task open of --checkpoints: `dldl train") && !e.contains("not in git"), "{e}");
    // The default names (`checkpoints/`, not in git) get the fresh clone's hint; every
    // missing model is named at once, the AWAC ones with their own command.
    let out = common::dldl(&["sweep", "--awac", "none", "--tasks", "open"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("checkpoints/g1-open.safetensors (task open") && e.contains("assets/models/{robot}-{task}.safetensors"), "{e}");
    let out = common::dldl(&["sweep"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{e}");
    for t in ["open", "side", "sneak"] {
        assert!(e.contains(&format!("checkpoints/g1-{t}.safetensors (task {t} of --checkpoints")) && e.contains(&format!("checkpoints/g1-{t}-awac.safetensors (task {t} of --awac: `dldl train --awac")), "{t}: {e}");
    }
    let out = common::dldl(&["sweep", "--robot", "h1_2", "--checkpoints", &format!("{ck}.safetensors"), "--awac", "none", "--tasks", "open"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("is a model of robot g1, not --robot h1_2"), "{e}");
    // An AWAC model takes no latent: asked for a library's, the tools say so (not
    // "run encode", which refuses it); a random one it runs, saying it takes none.
    let awac_ck = format!("{awac}.safetensors");
    let fails = |args: &[&str]| {
        let out = common::dldl(args);
        assert!(!out.status.success(), "dldl {args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let e = fails(&["eval", "--checkpoint", &awac_ck, "--latents", "library", "--evals", "1", "--steps", "2"]);
    assert!(e.contains("AWAC (latent-free) model: it takes no latent"), "{e}");
    let e = fails(&["encode", "--checkpoint", &awac_ck, "--dataset", &data]);
    assert!(e.contains("there is nothing to encode"), "{e}");
    let e = fails(&["record", "--checkpoint", &awac_ck, "--latent", "0", "--seconds", "0.1", "--out", &d("aw.rrd")]);
    assert!(e.contains("takes no latent"), "{e}");
    let said = dldl_cmd(&["record", "--checkpoint", &awac_ck, "--seconds", "0.1", "--out", &d("aw.rrd")]);
    assert!(said.contains("no latent (AWAC)"), "{said}");
    let e = fails(&[&train[..], &["--out", &d("aw2"), "--set", "latent_free=false"], &awac_args[..]].concat());
    assert!(e.contains("--set latent_free=false contradicts it"), "{e}");
    // Given as the DLDL model too, an AWAC one would make its rows twice (one hidden).
    let e = fails(&["sweep", "--checkpoints", &awac_ck, "--awac", &awac_ck, "--tasks", "open", "--x", "-2.4", "--evals", "1", "--steps", "2", "--no-comparisons", "--out", &d("dup")]);
    assert!(e.contains("open: the row AWAC x=-2.4 comes twice"), "{e}");
    // Flags a mode does not use are refused, not ignored.
    let ck_file = format!("{ck}.safetensors");
    for (mode, flag, why) in [("baseline", "--stochastic", "nothing to sample"), ("baseline", "--x=-1", "Phi alone (--mode baseline) has no x"), ("policy", "--x=-1", "pi alone (--mode policy) has no x")] {
        let e = fails(&["eval", "--checkpoint", &ck_file, "--mode", mode, flag, "--evals", "1", "--steps", "2"]);
        assert!(e.contains(why), "{mode} {flag}: {e}");
    }
    let e = fails(&["eval", "--checkpoint", &ck_file, "--mode", "baseline", "--latents", "library", "--evals", "1", "--steps", "2"]);
    assert!(e.contains("takes no latent"), "{e}");
    // An AWAC model's policy alone is not labelled as DLDL's pi.
    let said = dldl_cmd(&["eval", "--checkpoint", &awac_ck, "--mode", "policy", "--evals", "1", "--steps", "2", "--c", "2", "--out", &d("awac-alone")]);
    assert!(said.contains("AWAC alone") && !said.contains("pi alone"), "{said}");
    // A shard holding no evaluation still checks its task (it wrote results for one the
    // scene does not have).
    let e = fails(&["eval", "--checkpoint", &ck_file, "--task", "roof", "--evals", "2", "--steps", "5", "--c", "2", "--shard", "5/10", "--out", &d("none")]);
    assert!(e.contains("task roof") && e.contains("no task 'roof'"), "{e}");
    // Shards of a model changed between them, its name and size the same, do not merge:
    // the run records the file's content.
    std::fs::create_dir_all(d("m")).unwrap();
    let moved = d("m/model.safetensors");
    std::fs::copy(&ck_file, &moved).unwrap();
    dldl_cmd(&["eval", "--checkpoint", &moved, "--evals", "2", "--steps", "5", "--c", "2", "--shard", "0/2", "--out", &d("m/s0")]);
    let mut bytes = std::fs::read(&moved).unwrap();
    // The lowest mantissa byte of the file's last f32: another, still finite weight,
    // with the header's digest of the data made again (as a retrained model's is).
    let at = bytes.len() - 4;
    bytes[at] ^= 1;
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut digest = dldl::fsutil::Fnv1a::default();
    digest.eat(&bytes[8 + n..]);
    let header = String::from_utf8(bytes[8..8 + n].to_vec()).unwrap();
    let key = "\"content_fnv1a\":\"";
    let k = 8 + header.find(key).unwrap() + key.len();
    bytes[k..k + 16].copy_from_slice(digest.hex().as_bytes());
    std::fs::write(&moved, bytes).unwrap();
    dldl_cmd(&["eval", "--checkpoint", &moved, "--evals", "2", "--steps", "5", "--c", "2", "--shard", "1/2", "--out", &d("m/s1")]);
    let e = fails(&["archive", "merge", &d("m/s0.json"), &d("m/s1.json"), "--out", &d("m/merged")]);
    assert!(e.contains("different runs") && e.contains("model.safetensors") && e.contains("content"), "{e}");
    // A shard's default name says which it is: two shards in one folder replaced each other.
    let said = dldl_cmd(&["eval", "--checkpoint", &ck_file, "--evals", "2", "--steps", "5", "--c", "2", "--shard", "1/2"]);
    assert!(said.contains("wrote evals/ck-open-x-2.4-shard1of2.json") && !said.contains("replacing"), "{said}");
    // As do the settings that make another evaluation of the setting (they had replaced
    // each other's files); a rerun of one replaces its files, saying so.
    let cwd = tempfile::tempdir().unwrap();
    for rerun in [false, true] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dldl")).current_dir(cwd.path()).args(["eval", "--checkpoint", &ck_file, "--evals", "2", "--steps", "5", "--c", "2", "--stochastic", "--seed", "3"]).output().unwrap();
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success() && said.contains("wrote evals/ck-open-x-2.4-stochastic-seed3.json") && said.contains("(replacing an earlier evaluation's)") == rerun, "{said}");
    }
    // encode always writes its own library name, whatever a cut-short run left there.
    std::fs::write(d("ck.latents.json"), "{\"checkpoint\": ").unwrap();
    dldl_cmd(&["encode", "--checkpoint", &format!("{ck}.safetensors"), "--dataset", &data]);
    dldl::learn::encode::LatentLibrary::load(Path::new(&d("ck.latents.json"))).expect("a library again");
}

/// A model whose joints are in another order (same sizes) is refused by the rollout,
/// naming the first component that differs: it would act on the wrong joints.
#[test]
fn a_policy_of_another_joint_order_is_refused() {
    let robot = walking_g1();
    let dir = tempfile::tempdir().unwrap();
    let mut ck = tiny_checkpoint(&robot, dir.path());
    ck.layout.action_names.swap(0, 1);
    let policy = Arc::new(Policy::from_checkpoint(&ck).unwrap());
    let r = Rollout::new(&robot, &default_scene_path(), "open", Default::default(), 1.0, 3).unwrap();
    let e = format!("{:#}", r.with_policy(policy, vec![0.0; 2], Execution::Fused { x: -2.4, stochastic: false }).err().unwrap());
    let joints = &robot.model.joints;
    assert!(e.contains(&format!("the policy's action component 0 is '{}', robot g1's is '{}'", joints[1].name, joints[0].name)), "{e}");
}

/// A file the run reads changed while it ran (here the scene, which each episode reads
/// again): the results would mix two versions under the first's fingerprint, and are
/// refused, naming it. Unchanged, the same run goes through.
#[test]
fn a_file_changed_during_a_run_is_refused() {
    use dldl::eval::evaluate::Shard;
    use dldl::eval::sweep::{run, SweepConfig};
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("warehouse.toml");
    std::fs::copy(default_scene_path(), &scene).unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/g1-open.safetensors");
    let cfg = SweepConfig {
        tasks: vec!["open".into()],
        xs: vec![-2.4],
        cells: vec![2],
        evals: 2,
        steps: 5,
        seed: 0,
        checkpoints: [("open".to_string(), model)].into(),
        awac: Default::default(),
        baseline: false,
        policy_only: false,
        library: false,
        stochastic: false,
        scene: scene.clone(),
        params: Default::default(),
        robot: None,
    };
    let whole = Shard { part: 0, count: 1 };
    run(&cfg, whole, &|| {}).unwrap();
    let edit = std::sync::Once::new();
    let e = run(&cfg, whole, &|| edit.call_once(|| std::fs::write(&scene, std::fs::read_to_string(&scene).unwrap() + "\n# edited\n").unwrap())).unwrap_err();
    assert!(format!("{e:#}").contains("warehouse.toml changed while the run read it"), "{e:#}");
}

/// `train --eval-episodes`: each checkpoint written is scored by eval's own run, a row
/// of NAME.eval.csv each, and the last row is what `dldl eval` prints for the final
/// checkpoint with the same setting. A dataset with nowhere to run is refused before
/// any output is made.
#[test]
fn training_time_evaluation_scores_each_checkpoint_as_eval_does() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let mut cfg = dldl::data::collect::CollectConfig::new("open", 2);
    cfg.seconds = 1.0;
    dldl::data::collect::collect(&walking_g1(), &cfg, Path::new(&d("g1.mcap")), |_| {}).unwrap();
    let sets = ["init_steps=2", "latent_dim=2", "batch_size=16", "policy_hidden=16", "critic_hidden=16", "posterior_hidden=16", "likelihood_hidden=16", "log_every=2", "checkpoint_every=2"];
    let mut args = vec!["train".to_string(), "--dataset".into(), d("g1.mcap"), "--out".into(), d("ck"), "--steps".into(), "4".into(), "--eval-episodes".into(), "2".into(), "--eval-steps".into(), "40".into()];
    args.extend(sets.iter().flat_map(|s| ["--set".to_string(), s.to_string()]));
    dldl_cmd(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let csv = std::fs::read_to_string(d("ck.eval.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.iter().map(|r| r[0]).collect::<Vec<_>>(), vec!["2", "4", "6"], "{csv}");
    dldl_cmd(&["eval", "--checkpoint", &d("ck.safetensors"), "--evals", "2", "--steps", "40", "--c", "10", "--out", &d("e")]);
    let result = dldl::eval::sweep::SweepResult::load_json(Path::new(&d("e.json"))).unwrap();
    let report = &result.entries[0].report;
    let last = rows.last().unwrap();
    assert_eq!(last[5].parse::<f64>().unwrap(), report.mean_survival(), "{csv}");
    assert_eq!(last[6].parse::<f64>().unwrap(), report.archives[0].qd_score(), "{csv}");
    assert_eq!(last[8].parse::<u64>().unwrap(), report.fallbacks.steps, "{csv}");
    // It takes none of training's random numbers: the same run without it, the same bytes.
    let plain: Vec<String> = args.iter().take(7).cloned().chain(args.iter().skip(11).cloned()).map(|s| s.replace(&d("ck"), &d("plain"))).collect();
    dldl_cmd(&plain.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(std::fs::read(d("plain.safetensors")).unwrap(), std::fs::read(d("ck.safetensors")).unwrap());
    assert!(!Path::new(&d("plain.eval.csv")).exists());
    // At the dataset's physics: data at 25 Hz is scored at 25 Hz (it had failed at the
    // first checkpoint, eval's default 50 Hz refusing the policy).
    let mut slow = dldl::data::collect::CollectConfig::new("open", 2);
    slow.seconds = 1.0;
    slow.params.control_hz = 25.0;
    dldl::data::collect::collect(&walking_g1(), &slow, Path::new(&d("g1-25.mcap")), |_| {}).unwrap();
    let at25: Vec<String> = args.iter().map(|s| s.replace(&d("g1.mcap"), &d("g1-25.mcap")).replace(&d("ck"), &d("ck25"))).collect();
    dldl_cmd(&at25.iter().map(String::as_str).collect::<Vec<_>>());
    let row25 = std::fs::read_to_string(d("ck25.eval.csv")).unwrap().lines().last().unwrap().to_string();
    dldl_cmd(&["eval", "--checkpoint", &d("ck25.safetensors"), "--evals", "2", "--steps", "40", "--c", "10", "--control-hz", "25", "--out", &d("e25")]);
    let r25 = dldl::eval::sweep::SweepResult::load_json(Path::new(&d("e25.json"))).unwrap();
    assert_eq!(row25.split(',').nth(5).unwrap().parse::<f64>().unwrap(), r25.entries[0].report.mean_survival(), "{row25}");
    // --eval-steps alone would be ignored: refused.
    let out = common::dldl(&["train", "--dataset", &d("g1.mcap"), "--out", &d("x"), "--eval-steps", "10"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--eval-episodes"), "{}", String::from_utf8_lossy(&out.stderr));
    // An imported log's task is no warehouse zone: refused, nothing written.
    let bag = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/g1_ros2_bag.mcap");
    dldl_cmd(&["dataset", "import-ros2", bag, "--robot", "g1", "--out", &d("real.mcap")]);
    let out = common::dldl(&["train", "--dataset", &d("real.mcap"), "--out", &d("real"), "--steps", "2", "--eval-episodes", "2"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("--eval-episodes: the dataset is robot 'g1' in task 'real'"), "{e}");
    assert!(!Path::new(&d("real.metrics.csv")).exists() && !Path::new(&d("real.train.rrd")).exists());
}
