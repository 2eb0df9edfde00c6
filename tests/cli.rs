//! The `dldl` binary: help for every command, clear errors instead of panics.

use std::path::Path;
use std::process::Command;

mod common;

use common::dldl;

/// The subcommands `dldl <path> --help` lists (without `help`).
fn subcommands(path: &[String]) -> Vec<String> {
    let out = dldl(&[path.iter().map(String::as_str).collect::<Vec<_>>(), vec!["--help"]].concat());
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let Some(list) = text.split("Commands:\n").nth(1) else { return vec![] };
    list.lines().take_while(|l| !l.trim().is_empty()).filter_map(|l| l.split_whitespace().next()).filter(|c| *c != "help").map(String::from).collect()
}

#[test]
fn every_command_has_help() {
    // Walk the command tree from `dldl --help`, so a new command is covered too.
    let mut todo = vec![vec![]];
    let mut seen = 0;
    while let Some(path) = todo.pop() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--help");
        let out = dldl(&args);
        assert!(out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"), "{args:?}");
        seen += 1;
        for c in subcommands(&path) {
            todo.push([path.clone(), vec![c]].concat());
        }
    }
    // The top level, 14 commands and their subcommands (bench's 6, robot's, ...).
    assert_eq!(seen, 27, "did the help format change, or a command come or go?");
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.urdf");
    std::fs::write(&bad, "<robot name=\"x\"><link name=").unwrap();
    let bad = bad.to_string_lossy().to_string();
    // A port nothing listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let viewer = format!("rerun+http://127.0.0.1:{port}/proxy");
    let never_made = dir.path().join("no-such-dir");
    let train_out = never_made.join("x").to_string_lossy().to_string();
    let g1_model = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.safetensors");
    for args in [
        vec!["record", "--seconds", "0.1", "--connect", viewer.as_str()],
        vec!["robot", "info", "--urdf", bad.as_str()],
        vec!["record", "--robot", "t800", "--seconds", "0.1"],
        vec!["record", "--task", "roof", "--seconds", "0.1"],
        vec!["record", "--seconds", "0.1", "--dt", "0.003"],
        vec!["record", "--seconds", "0.1", "--out", "x.txt"],
        // A negative number is read as the value (clap took it for a flag `-1`: exit 2).
        vec!["record", "--seconds", "-1"],
        vec!["train", "--dataset", "no-such.mcap", "--out", train_out.as_str()],
        vec!["encode", "--checkpoint", bad.as_str(), "--dataset", "no-such.mcap"],
    ] {
        let out = dldl(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.starts_with("error:") && !err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!never_made.exists(), "a failed train left its output folder behind");
    // README's relative model paths, run outside the checkout: the error says where the
    // checkout's file is (sweep's too, not how to train one into assets/).
    let there = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.safetensors");
    for args in [
        vec!["record", "--checkpoint", "assets/models/g1-open.safetensors", "--seconds", "0.1"],
        vec!["sweep", "--checkpoints", "assets/models/{robot}-{task}.safetensors", "--awac", "none", "--tasks", "open"],
    ] {
        let err = String::from_utf8_lossy(&dldl(&args).stderr).to_string();
        assert!(err.contains(&format!("relative to the current folder; the checkout's is {there}")) && !err.contains("dldl train"), "{args:?}: {err}");
    }
    // An unknown task is said before the warning that the model is evaluated off its own.
    let err = String::from_utf8_lossy(&dldl(&["eval", "--checkpoint", g1_model, "--task", "sidestep"]).stderr).to_string();
    assert!(err.contains("task sidestep") && err.contains("no task 'sidestep'") && !err.contains("evaluated on"), "{err}");
    // Thread counts past any machine's, before any work (40 000 stalled a training start).
    for args in [
        vec!["train", "--dataset", "no-such.mcap", "--out", train_out.as_str(), "--threads", "40000"],
        vec!["collect", "--episodes", "1", "--seconds", "0.1", "--jobs", "0", "--out", &format!("{train_out}.mcap")],
        vec!["eval", "--checkpoint", g1_model, "--evals", "1", "--steps", "2", "--jobs", "5000", "--out", train_out.as_str()],
    ] {
        let out = dldl(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.code() == Some(1) && err.contains("must be 1..=1024"), "{args:?}: {err}");
    }
    assert!(!never_made.exists(), "a refused run left its output folder behind");
    // Flag values past any use, each refused at once and named (a flag fuzz found
    // these running for minutes or hours, or failing after the work; 2026-12-25).
    let out = never_made.join("o").to_string_lossy().to_string();
    for (args, says) in [
        (vec!["eval", "--checkpoint", g1_model, "--evals", "1", "--steps", "2", "--c", "256", "--out", out.as_str()], "--c 256: each must be 1..=128"),
        (vec!["eval", "--checkpoint", g1_model, "--evals", "1", "--steps", "2", "--c", "128,10", "--out", out.as_str()], "2098152 cells per setting, more than 2097152"),
        (vec!["bench", "sim", "--dt", "0.002,nan", "--seconds", "1"], "--dt NaN: the physics step"),
        (vec!["bench", "sim", "--robots", "g1,t800", "--seconds", "1"], "--robots: unknown robot 't800'"),
        (vec!["bench", "sim", "--iterations", "2,2", "--seconds", "1"], "--iterations names 2 twice"),
        (vec!["bench", "controller", "--robots", "g1,g1"], "--robots names g1 twice"),
        (vec!["check-controller", "--robots", "g1,g1"], "--robots names g1 twice"),
        (vec!["check-controller", "--sweep-out", &format!("{out}.csv")], "--sweep-out, --sweep-seconds and --seed set the sweep's styles: give --sweep"),
        (vec!["check-controller", "--seed", "3"], "give --sweep STYLES too"),
        (vec!["check-controller", "--sweep", "1", "--sweep-seconds", "0.1", "--robots", "g1,t800"], "unknown robot 't800'"),
        (vec!["check-controller", "--sweep", "1", "--sweep-seconds", "1e-320"], "--sweep-seconds: an episode of 1e-320 s"),
        (vec!["record", "--seconds", "1e-320", "--out", &format!("{out}.rrd")], "--seconds: an episode of 1e-320 s"),
        (vec!["collect", "--seconds", "1e-320", "--out", &format!("{out}.mcap")], "--seconds: an episode of 1e-320 s"),
        (vec!["eval", "--checkpoint", g1_model, "--evals", "1", "--steps", "2", "--c", "128,128", "--out", out.as_str()], "--c names 128 twice"),
        (vec!["check-controller", "--sweep", "2", "--only", "forward"], "--only and --contacts choose and list the scenarios"),
        (vec!["check-controller", "--sweep", "1000000000"], "--sweep 1000000000: must be 1..=100000"),
        (vec!["check-controller", "--seeds", "1000000000"], "--seeds 1000000000: must be 1..=100000"),
        (vec!["collect", "--episodes", "4294967295", "--out", &format!("{out}.mcap")], "--episodes 4294967295: must be 1..=1000000"),
        (vec!["record", "--controller", "walk", "--speed", "1e9", "--seconds", "0.2", "--out", &format!("{out}.rrd")], "--speed 1e9: must be a number within +-10"),
        (vec!["record", "--controller", "walk", "--style", "stance_width=1e308", "--seconds", "0.2", "--out", &format!("{out}.rrd")], "stance_width is 1e308: past 10"),
        (vec!["stand", "--seconds", "0"], "--seconds: duration 0 s must be a positive"),
        (vec!["bench", "fused", "--seconds", "1e-320"], "--seconds: an episode of 1e-320 s is shorter than one control step"),
        // Digits only, as `-0` is refused.
        (vec!["record", "--checkpoint", g1_model, "--latent", "+1", "--seconds", "0.1", "--out", &format!("{out}.rrd")], "--latent +1: expected `random` or a library index"),
    ] {
        let run = dldl(&args);
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.code() == Some(1) && err.contains(says), "{args:?}: {err}");
    }
    assert!(!never_made.exists(), "a refused run left its output folder behind");
    // --steps is named as the flag, not the config key.
    let err = String::from_utf8_lossy(&dldl(&["train", "--dataset", "no-such.mcap", "--out", train_out.as_str(), "--steps", "0"]).stderr).to_string();
    assert!(err.starts_with("error: --steps 0: main-loop iterations must be 1..="), "{err}");
    // Two flags for one key: refused, not one silently winning; a cadence error names
    // its --set. Both before the dataset (not there) is read.
    let err = String::from_utf8_lossy(&dldl(&["train", "--dataset", "no-such.mcap", "--out", train_out.as_str(), "--steps", "5", "--set", "steps=6"]).stderr).to_string();
    assert!(err.starts_with("error: --steps 5 and --set steps=6 both set the main-loop iterations"), "{err}");
    let err = String::from_utf8_lossy(&dldl(&["train", "--dataset", "no-such.mcap", "--out", train_out.as_str(), "--set", "seed=1", "--set", "seed=2"]).stderr).to_string();
    assert!(err.starts_with("error: --set seed=1 and --set seed=2 both set `seed`: give one"), "{err}");
    // The training bench takes --set the same way, and refuses the same, before any step.
    let err = String::from_utf8_lossy(&dldl(&["bench", "train", "--set", "seed=1", "--set", "seed=2"]).stderr).to_string();
    assert!(err.starts_with("error: --set seed=1 and --set seed=2 both set `seed`: give one"), "{err}");
    let err = String::from_utf8_lossy(&dldl(&["train", "--dataset", "no-such.mcap", "--out", train_out.as_str(), "--set", "log_every=7"]).stderr).to_string();
    assert!(err.starts_with("error: the config from --set log_every=7: cannot train with it: checkpoint_every (500)"), "{err}");
    // 1e-320 is positive, and its period inf passed the physics steps' check.
    for (hz, says) in [("0", "0"), ("nan", "NaN"), ("1e-320", "1e-320"), ("1e5", "100000")] {
        let err = String::from_utf8_lossy(&dldl(&["record", "--seconds", "1", "--control-hz", hz, "--out", &dir.path().join("hz.rrd").to_string_lossy()]).stderr).to_string();
        assert!(err.starts_with(&format!("error: --control-hz {says}")) && err.contains("the control rate must be within [1, 10000] Hz"), "{err}");
    }
    let err = String::from_utf8_lossy(&dldl(&["collect", "--episodes", "1", "--seconds", "0.1", "--action-noise", "1e9", "--out", &dir.path().join("n.mcap").to_string_lossy()]).stderr).to_string();
    assert!(err.starts_with("error: --action-noise 1000000000 is past 2"), "{err}");
    // A shard that takes no evaluation writes results of no episode (merged as any
    // shard), and says so.
    let shard_out = dir.path().join("sh").to_string_lossy().to_string();
    let out = dldl(&["eval", "--checkpoint", g1_model, "--evals", "1", "--steps", "2", "--shard", "1/2", "--out", &shard_out]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success() && err.contains("--shard 1/2 takes no evaluation of --evals 1 (it runs those i with i % 2 == 1): its files will hold no episode"), "{err}");
    assert!(Path::new(&format!("{shard_out}.json")).exists());
    // record takes the x eval scores.
    let err = String::from_utf8_lossy(&dldl(&["record", "--checkpoint", g1_model, "--x", "1e30", "--seconds", "0.1"]).stderr).to_string();
    assert!(err.starts_with("error: --x 1000000000000000000000000000000: must be a number in [-50, 50]"), "{err}");
    // A robot that is not the checkpoint's: an error naming both.
    let out = dldl(&["record", "--checkpoint", g1_model, "--robot", "h1_2", "--seconds", "0.1"]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: --robot h1_2, but checkpoint") && err.contains("for robot 'g1'"), "{err}");
    // Without --robot the lab takes the checkpoint's (an H1-2 model was refused against
    // the default g1): the next check, the latent, is what it stops at here.
    let h1_side = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/h1_2-side.safetensors");
    let out = dldl(&["lab", "--offscreen", "--quit-after", "0", "--checkpoint", h1_side, "--latent", "99999"]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.code() == Some(1) && err.starts_with("error: --latent") && !err.contains("--robot"), "{err}");
    // The lab alike, before any window or offscreen device (it ran Phi alone, exit 0).
    let out = dldl(&["lab", "--offscreen", "--quit-after", "0", "--checkpoint", g1_model, "--robot", "h1_2"]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: --robot h1_2, but checkpoint") && err.contains("(give --robot g1, or leave it out)"), "{err}");
    let err = String::from_utf8_lossy(&dldl(&["robot", "info", "--urdf", &bad]).stderr).to_string();
    assert!(err.contains("broken.urdf"), "{err}");
    // An exported model cannot be encoded with: said before the dataset is read.
    let err = String::from_utf8_lossy(&dldl(&["encode", "--checkpoint", g1_model, "--dataset", "no-such.mcap", "--out", &dir.path().join("l.latents.json").to_string_lossy()]).stderr).to_string();
    assert!(err.contains("g1-open.safetensors is an exported model") && err.contains("encode its training checkpoint"), "{err}");
}

#[test]
fn commands_never_write_over_what_they_did_not_make() {
    let dir = tempfile::tempdir().unwrap();
    let keep = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p.to_string_lossy().to_string()
    };
    let g1_model = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.safetensors");
    let model = std::fs::read(g1_model).unwrap();
    // The dataset bench removes its scratch file: never one that was there.
    let precious = keep("precious.mcap", b"someone's data");
    let out = dldl(&["bench", "dataset", "--transitions", "10", "--out", &precious]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("exists"));
    // Export writes over an exported model, not over anything else (a training
    // checkpoint, the one it reads included).
    let other = keep("notes.safetensors", b"not a model");
    let out = dldl(&["export", "--checkpoint", g1_model, "--out", &other]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("does not read as an exported model"), "{}", String::from_utf8_lossy(&out.stderr));
    let exported = keep("exported.safetensors", &model);
    let out = dldl(&["export", "--checkpoint", &exported, "--out", &exported]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Into a folder not there yet, as every other command's output: it is made.
    let deep = dir.path().join("models/new/mine.safetensors");
    let out = dldl(&["export", "--checkpoint", g1_model, "--out", deep.to_str().unwrap()]);
    assert!(out.status.success() && deep.is_file() && deep.with_file_name("mine.latents.json").is_file(), "{}", String::from_utf8_lossy(&out.stderr));
    // A corrupt earlier export is said as corrupt (not as a training checkpoint), with
    // what to do, and left as it is.
    let mut bytes = std::fs::read(&deep).unwrap();
    *bytes.last_mut().unwrap() ^= 1;
    std::fs::write(&deep, &bytes).unwrap();
    let err = String::from_utf8_lossy(&dldl(&["export", "--checkpoint", g1_model, "--out", deep.to_str().unwrap()]).stderr).to_string();
    assert!(err.contains("does not read as an exported model") && err.contains("does not match the digest") && err.contains("remove it"), "{err}");
    assert_eq!(std::fs::read(&deep).unwrap(), bytes);
    assert_eq!(std::fs::read(&precious).unwrap(), b"someone's data");
    assert_eq!(std::fs::read(&other).unwrap(), b"not a model");
    // An output that is the command's own input is refused before anything runs.
    let before = std::fs::read(&exported).unwrap();
    let bag = keep("bag.mcap", &std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/g1_ros2_bag.mcap")).unwrap());
    let bag_partial = keep("bagp.mcap.partial", &std::fs::read(&bag).unwrap());
    keep("left.mcap.partial", b"episodes of a collect stopped by Ctrl-C");
    let left = bag.replace("bag.mcap", "left.mcap");
    let library = keep("exported.latents.json", &std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.latents.json")).unwrap());
    let exported_library = library.trim_end_matches(".json").to_string();
    let train_log = keep("run.train.rrd", b"a training run's curves");
    let eval_rrd = keep("ev.rrd", b"an evaluation's heat maps");
    keep("ev.json", br#"{"entries": [], "robot": "g1"}"#);
    keep("ev2.json", br#"{"entries": [], "robot": "g1"}"#);
    // Another evaluation running to that name (held here as it would hold it).
    let held = bag.replace("bag.mcap", "held");
    let _running = dldl::fsutil::OutputLock::take(Path::new(&held), "evaluation").unwrap();
    // And a training run to it (its lock is its own: its files are not an evaluation's).
    let _training = dldl::fsutil::OutputLock::take(Path::new(&format!("{held}.train")), "training run").unwrap();
    let held_dataset = format!("{held}.mcap");
    let _collecting = dldl::data::store::hold_dataset_name(Path::new(&held_dataset)).unwrap();
    let under_a_file = format!("{precious}/ev");
    let notes = keep("notes.rrd", b"someone's notes");
    let bag2 = keep("bag2.mcap", &std::fs::read(&bag).unwrap());
    let stray = keep("stray.latents.json", br#"{"foo": 1}"#);
    let sweep_csv = keep("cc-g1.csv", b"someone's table");
    for (args, says) in [
        (vec!["encode", "--checkpoint", exported.as_str(), "--dataset", bag.as_str(), "--out", exported.as_str()], "should end in .json"),
        (vec!["dataset", "import-ros2", bag.as_str(), "--out", bag.as_str()], "is the input"),
        // Nor may the .partial it writes first be the bag.
        (vec!["dataset", "import-ros2", bag_partial.as_str(), "--out", bag_partial.trim_end_matches(".partial")], "which is the bag being read"),
        // A dataset there already, or the .partial an interrupted run left, is kept.
        (vec!["collect", "--episodes", "1", "--seconds", "0.1", "--out", precious.as_str()], "exists: pass --replace"),
        (vec!["dataset", "import-ros2", bag.as_str(), "--out", precious.as_str()], "exists: pass --replace"),
        // A task label that `--tasks` and the outputs' names could not take.
        (vec!["dataset", "import-ros2", bag.as_str(), "--out", &bag.replace("bag.mcap", "new.mcap"), "--task", ""], "--task: task name \"\" is not a word"),
        (vec!["collect", "--episodes", "1", "--seconds", "0.1", "--out", left.as_str()], "do not read as a dataset of this tool's"),
        // Sizes past any use are refused before anything runs.
        (vec!["eval", "--checkpoint", exported.as_str(), "--evals", "100000000000", "--steps", "2"], "--evals must be 1..=1000000"),
        (vec!["sweep", "--checkpoints", exported.as_str(), "--tasks", "open,,"], "--tasks has an empty name"),
        (vec!["bench", "dataset", "--transitions", "0", "--out", left.as_str()], "--transitions must be at least 1"),
        (vec!["bench", "dataset", "--transitions", "18446744073709551615", "--out", left.as_str()], "is past 10000000"),
        // record and the dataset plot replace their own recordings, not a training
        // run's log or an evaluation's.
        (vec!["record", "--seconds", "0.1", "--out", train_log.as_str()], "is named as a training run's log is"),
        (vec!["dataset", "info", bag.as_str(), "--plot", train_log.as_str()], "is named as a training run's log is"),
        (vec!["record", "--seconds", "0.1", "--out", eval_rrd.as_str()], "is the name of the evaluation"),
        // Nor a file that is no recording, nor a bag --replace would write over.
        (vec!["record", "--seconds", "0.1", "--out", notes.as_str()], "exists and is not a Rerun recording"),
        (vec!["dataset", "info", bag.as_str(), "--plot", notes.as_str()], "exists and is not a Rerun recording"),
        (vec!["collect", "--episodes", "1", "--seconds", "0.1", "--out", bag2.as_str(), "--replace"], "is not a dataset of this tool's (a message before any layout record)"),
        (vec!["dataset", "import-ros2", bag.as_str(), "--out", bag2.as_str(), "--replace"], "is not a dataset of this tool's (a message before any layout record)"),
        (vec!["check-controller", "--robots", "g1", "--sweep", "2", "--sweep-seconds", "0.2", "--sweep-out", &sweep_csv.replace("cc-g1.csv", "cc.csv")], "cc-g1.csv exists and is not a controller sweep's CSV"),
        // Export writes (or removes) only a latent library beside its model.
        (vec!["export", "--checkpoint", g1_model, "--out", &stray.replace(".latents.json", ".safetensors")], "stray.latents.json exists and is not a latent library"),
        // Nor take those names when the file is not there (yet, or any more).
        (vec!["record", "--seconds", "0.1", "--out", &bag.replace("bag.mcap", "new.train.rrd")], "is named as a training run's log is"),
        (vec!["record", "--seconds", "0.1", "--out", &bag.replace("bag.mcap", "ev2.rrd")], "is the name of the evaluation"),
        // An evaluation's files must not be what it reads (its model's latent library).
        (vec!["eval", "--checkpoint", exported.as_str(), "--evals", "1", "--steps", "2", "--out", exported_library.as_str()], "is the input"),
        // Refused before the episodes, not after them when the files are written: the
        // results would be lost, or left beside the other run's recording.
        (vec!["eval", "--checkpoint", exported.as_str(), "--evals", "1", "--steps", "2", "--out", held.as_str()], "held.dldl-lock is being written by another evaluation"),
        (vec!["eval", "--checkpoint", exported.as_str(), "--evals", "1", "--steps", "2", "--out", under_a_file.as_str()], "precious.mcap is a file, not a folder"),
        // A merge into a running evaluation's name alike (it wrote beside its recording).
        (vec!["archive", "merge", &bag.replace("bag.mcap", "ev.json"), &bag.replace("bag.mcap", "ev2.json"), "--out", held.as_str()], "held.dldl-lock is being written by another evaluation"),
        // A recording to an evaluation's NAME.rrd while it runs: each checked the name
        // only at its start, and the recording ended beside the evaluation's NAME.json.
        (vec!["record", "--seconds", "0.1", "--out", &format!("{held}.rrd")], "held.dldl-lock is being written by another evaluation, merge or recording"),
        // And a training run: one started while the first had its CSV but no checkpoint
        // yet was told to remove the first's files.
        (vec!["train", "--dataset", precious.as_str(), "--steps", "1", "--out", held.as_str()], "held.train.dldl-lock is being written by another training run"),
        // A dataset another run is writing to the name: each run found it free and
        // moved its file there, the last over the first's.
        (vec!["collect", "--episodes", "1", "--seconds", "0.1", "--out", held_dataset.as_str()], "held.mcap.dataset.dldl-lock is being written by another dataset writer (the same output path)"),
        (vec!["dataset", "import-ros2", bag.as_str(), "--out", held_dataset.as_str()], "held.mcap.dataset.dldl-lock is being written by another dataset writer (the same output path)"),
        (vec!["dataset", "salvage", precious.as_str(), "--out", held_dataset.as_str()], "held.mcap.dataset.dldl-lock is being written by another dataset writer (the same output path)"),
    ] {
        let out = dldl(&args);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.code() == Some(1) && err.contains(says), "{args:?}: {err}");
    }
    // A recording named for the dataset being written is not refused as one: its lock
    // is `held.mcap.dldl-lock`, the dataset's `held.mcap.dataset.dldl-lock`.
    let rec = dldl(&["record", "--seconds", "0.1", "--out", &format!("{held_dataset}.rrd")]);
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    assert!(std::fs::read(&exported).unwrap() == before, "encode wrote over its checkpoint");
    assert_eq!(std::fs::read(&precious).unwrap(), b"someone's data");
    assert_eq!(std::fs::read(bag.replace("bag.mcap", "left.mcap.partial")).unwrap(), b"episodes of a collect stopped by Ctrl-C");
    assert_eq!(std::fs::read(&train_log).unwrap(), b"a training run's curves");
    assert_eq!(std::fs::read(&eval_rrd).unwrap(), b"an evaluation's heat maps");
    assert_eq!(std::fs::read(&notes).unwrap(), b"someone's notes");
    assert_eq!(std::fs::read(&sweep_csv).unwrap(), b"someone's table");
    // A library that cannot be written (a full disk: Linux's /dev/full) stops the
    // export before its model: a new model had been left without its library.
    #[cfg(target_os = "linux")]
    {
        let full = dir.path().join("full.safetensors");
        std::os::unix::fs::symlink("/dev/full", dir.path().join("full.latents.json.tmp")).unwrap();
        let out = dldl(&["export", "--checkpoint", g1_model, "--out", full.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("cannot write") && err.contains("full.latents.json.tmp"), "{err}");
        assert!(!full.exists(), "the model was written without its library");
    }
    // A link to a recording passes the check (it is read through), and the new
    // recording takes the link's name as a rename does: the one it led to is kept.
    #[cfg(unix)]
    {
    let rec = dir.path().join("mine.rrd");
    let first = dldl(&["record", "--seconds", "0.1", "--out", rec.to_str().unwrap()]);
    assert!(first.status.success() && !String::from_utf8_lossy(&first.stdout).contains("replacing"), "{}", String::from_utf8_lossy(&first.stderr));
    // Its own earlier recording it replaces, and says so.
    let again = dldl(&["record", "--seconds", "0.1", "--out", rec.to_str().unwrap()]);
    assert!(again.status.success() && String::from_utf8_lossy(&again.stdout).contains("mine.rrd (replacing an earlier recording)"), "{}", String::from_utf8_lossy(&again.stdout));
    let mine = std::fs::read(&rec).unwrap();
    let link = dir.path().join("link.rrd");
    std::os::unix::fs::symlink(&rec, &link).unwrap();
    let out = dldl(&["record", "--seconds", "0.2", "--out", link.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(&rec).unwrap(), mine, "the recording the link led to changed");
    assert!(std::fs::symlink_metadata(&link).unwrap().is_file() && std::fs::read(&link).unwrap() != mine, "the new recording is at the link's name");
    }
    // An empty file at the name holds nothing to lose: --replace writes over it.
    let empty = keep("empty.mcap", b"");
    let out = dldl(&["collect", "--episodes", "1", "--seconds", "0.1", "--out", &empty, "--replace"]);
    assert!(out.status.success() && dldl::data::read(Path::new(&empty), false).is_ok(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(&bag2).unwrap(), std::fs::read(&bag).unwrap());
    assert_eq!(std::fs::read(&stray).unwrap(), br#"{"foo": 1}"#);
    assert!(!Path::new(&stray.replace(".latents.json", ".safetensors")).exists(), "export wrote its model before refusing");
    std::fs::remove_file(&library).unwrap();
    // Export reads the library before it writes: a bad one leaves the old model and
    // its library; none beside the checkpoint removes the replaced model's.
    let library = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.latents.json")).unwrap();
    let old_library = keep("exported.latents.json", &library);
    let source = keep("source.safetensors", &model);
    let bad_library = keep("source.latents.json", b"{not json");
    let out = dldl(&["export", "--checkpoint", &source, "--out", &exported]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("source.latents.json"), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read(&exported).unwrap() == before && std::fs::read(&old_library).unwrap() == library, "a failed export changed the old model or its library");
    // Another robot's library is refused alike.
    std::fs::copy(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/h1_2-open.latents.json"), &bad_library).unwrap();
    let out = dldl(&["export", "--checkpoint", &source, "--out", &exported]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("a library of robot h1_2"), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read(&exported).unwrap() == before, "a refused export changed the old model");
    std::fs::remove_file(&bad_library).unwrap();
    let out = dldl(&["export", "--checkpoint", &source, "--out", &exported]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!Path::new(&old_library).exists(), "the replaced model's library is left beside the new model");
}

#[test]
fn a_latent_library_entry_of_the_wrong_size_names_the_library_file() {
    let dir = tempfile::tempdir().unwrap();
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models");
    let model = dir.path().join("m.safetensors");
    std::fs::copy(format!("{models}/g1-open.safetensors"), &model).unwrap();
    let mut lib: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(format!("{models}/g1-open.latents.json")).unwrap()).unwrap();
    lib["episodes"][3]["latent"].as_array_mut().unwrap().truncate(5);
    std::fs::write(dir.path().join("m.latents.json"), lib.to_string()).unwrap();
    let out = dldl(&["record", "--checkpoint", model.to_str().unwrap(), "--latent", "0", "--seconds", "0.1", "--out", dir.path().join("r.rrd").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("m.latents.json: entry 3") && err.contains("has 5 values"), "{err}");
    // A finite latent past any posterior mean (every step fell back to Phi, with no
    // word), and a negative std, are damage too.
    for (key, value, says) in [("latent", 1e30, "has a latent component 1e30: not finite or past 1e4"), ("latent_std", -0.5, "has a posterior std -5e-1: not a number from 0 to 1e4")] {
        let mut lib: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(format!("{models}/g1-open.latents.json")).unwrap()).unwrap();
        lib["episodes"][3][key][0] = serde_json::json!(value);
        std::fs::write(dir.path().join("m.latents.json"), lib.to_string()).unwrap();
        let out = dldl(&["record", "--checkpoint", model.to_str().unwrap(), "--latent", "3", "--seconds", "0.1", "--out", dir.path().join("r.rrd").to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("m.latents.json: entry 3 (episode") && err.contains(says), "{key}: {err}");
    }
    // Another robot's library beside the model is refused, naming both.
    let mut lib: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(format!("{models}/g1-open.latents.json")).unwrap()).unwrap();
    lib["robot"] = serde_json::json!("h1_2");
    std::fs::write(dir.path().join("m.latents.json"), lib.to_string()).unwrap();
    let out = dldl(&["record", "--checkpoint", model.to_str().unwrap(), "--latent", "0", "--seconds", "0.1", "--out", dir.path().join("r.rrd").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("m.latents.json: a library of robot h1_2, but") && err.contains("m.safetensors is g1's"), "{err}");
    // The model itself is fine: random latents need no library, and say why it is not used.
    let out = dldl(&["record", "--checkpoint", model.to_str().unwrap(), "--latent", "random", "--seconds", "0.1", "--out", dir.path().join("r.rrd").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.contains("a library of robot h1_2") && err.contains("random latents still work"), "{err}");
}

/// eval names the model or library that does not fit, before any episode (the error
/// had come from inside evaluation 0, naming neither).
#[test]
fn eval_names_a_model_of_another_layout_and_an_empty_library_before_any_episode() {
    let dir = tempfile::tempdir().unwrap();
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models");
    let mut ck = dldl::learn::Checkpoint::read(Path::new(&format!("{models}/g1-open.safetensors"))).unwrap();
    ck.layout.obs_names.swap(3, 4);
    let swapped = dir.path().join("swapped.safetensors");
    ck.export_acting(&swapped).unwrap();
    let out = dir.path().join("ev").to_string_lossy().to_string();
    let err = String::from_utf8_lossy(&dldl(&["eval", "--checkpoint", swapped.to_str().unwrap(), "--evals", "1", "--steps", "2", "--out", &out]).stderr).to_string();
    assert!(err.contains("error: checkpoint") && err.contains("swapped.safetensors: the policy's observation component 3 is"), "{err}");
    let model = dir.path().join("m.safetensors");
    std::fs::copy(format!("{models}/g1-open.safetensors"), &model).unwrap();
    let mut lib: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(format!("{models}/g1-open.latents.json")).unwrap()).unwrap();
    lib["episodes"] = serde_json::json!([]);
    std::fs::write(dir.path().join("m.latents.json"), lib.to_string()).unwrap();
    let err = String::from_utf8_lossy(&dldl(&["eval", "--checkpoint", model.to_str().unwrap(), "--latents", "library", "--evals", "1", "--steps", "2", "--out", &out]).stderr).to_string();
    assert!(err.contains("m.latents.json: the latent library holds no entry"), "{err}");
    assert!(!Path::new(&format!("{out}.json")).exists());
    // A library encoded for another policy (its id not the model's: a run trained on
    // since) is named before the progress bar, whose first line shows at once off a
    // terminal: it had drawn "0/1 episodes" first.
    lib["episodes"] = serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(format!("{models}/g1-open.latents.json")).unwrap()).unwrap()["episodes"].clone();
    lib["policy_id"] = serde_json::json!("0123456789abcdef");
    std::fs::write(dir.path().join("m.latents.json"), lib.to_string()).unwrap();
    let err = String::from_utf8_lossy(&dldl(&["eval", "--checkpoint", model.to_str().unwrap(), "--latents", "library", "--evals", "1", "--steps", "2", "--out", &out]).stderr).to_string();
    assert!(err.contains("m.latents.json: encoded for another policy") && !err.contains("episodes"), "{err}");
    assert!(!Path::new(&format!("{out}.json")).exists());
}

#[test]
fn bench_lab_times_the_embedded_viewers_channel() {
    // Two short rounds: the lab loop logging to the window's channel, a thread taking
    // what it sends in the viewer's place.
    let out = dldl(&["bench", "lab", "--seconds", "4", "--rounds", "2", "--to", "viewer"]);
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let line = stdout.lines().find(|l| l.contains("logging on (viewer)")).unwrap_or_else(|| panic!("{stdout}"));
    let n: usize = line.split(", ").last().and_then(|s| s.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("{line}"));
    // 50 steps of some fifty entities, sent as columns, and the header: many messages.
    assert!(n > 20 && line.ends_with("messages to the viewer's channel"), "{line}");
    assert!(stdout.contains("logging share:"), "{stdout}");
    // The three loops run one workload: the lab loops once ran the lab's entry 0, which
    // falls within a second, against the bare rollout's walking entry.
    let episodes = stdout.lines().find(|l| l.contains("episodes finished:")).unwrap_or_else(|| panic!("{stdout}"));
    let counts: Vec<&str> = episodes.split(", ").map(|p| p.rsplit(' ').next().unwrap()).collect();
    assert!(counts.len() == 3 && counts.iter().all(|c| *c == counts[0]), "{episodes}");
    // And step it alike, to the bit (the counts alone are all 0 in 4 s).
    assert!(stdout.contains("the robots' last states (time, base pose, joints and their rates) in the three: identical"), "{stdout}");
}

/// rerun's `RERUN=off` would leave an empty file reported as written: it is an error
/// instead, and no file is left.
#[test]
fn with_reruns_logging_off_record_says_so_and_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("off.rrd");
    let out = Command::new(env!("CARGO_BIN_EXE_dldl")).env("RERUN", "off").args(["record", "--seconds", "0.1", "--out", path.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("RERUN=off") && !err.contains("panicked"), "{err}");
    assert!(!path.exists() && !dldl::viz::partial_path(&path).exists());
    // An evaluation says so before its episodes, not after them with its results written.
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.safetensors");
    let name = dir.path().join("ev");
    let out = Command::new(env!("CARGO_BIN_EXE_dldl")).env("RERUN", "off").args(["eval", "--checkpoint", model, "--evals", "1", "--steps", "2", "--out", name.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("RERUN=off"), "{err}");
    assert!(!dir.path().join("ev.json").exists(), "the episodes ran");
}

/// A negative value after a flag is the value: `--lateral -0.1` steps right.
#[test]
fn negative_numbers_are_values() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("right.rrd");
    let run = dldl(&["record", "--controller", "walk", "--alone", "--lateral", "-0.1", "--turn", "-0.1", "--seconds", "3", "--out", out.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success() && out.exists(), "{}", String::from_utf8_lossy(&run.stderr));
    // "mean velocity (+vx, +vy) m/s": to the right is vy < 0.
    let vy: f64 = said.split("mean velocity (").nth(1).and_then(|v| v.split([',', ')']).nth(1)).and_then(|v| v.trim().parse().ok()).unwrap_or_else(|| panic!("{said}"));
    assert!(vy < -0.03, "stepped at vy {vy} for --lateral -0.1: {said}");
    // Its own recording it replaces.
    let again = dldl(&["record", "--seconds", "0.1", "--out", out.to_str().unwrap()]);
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
}

/// Export refuses a checkpoint still in T_init (its policy as initialised) and a
/// library with no entry, writing nothing.
#[test]
fn export_refuses_an_untrained_policy_and_an_empty_library() {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_checkpoint(&common::walking_g1(), dir.path());
    let (ck, to) = (dir.path().join("tiny.safetensors"), dir.path().join("e.safetensors"));
    let out = dldl(&["export", "--checkpoint", ck.to_str().unwrap(), "--out", to.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("at step 0, within its 1000 T_init steps"), "{err}");
    assert!(!to.exists());
    // The shipped model with its library emptied.
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models");
    let model = dir.path().join("m.safetensors");
    std::fs::copy(format!("{models}/g1-open.safetensors"), &model).unwrap();
    let mut lib: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(format!("{models}/g1-open.latents.json")).unwrap()).unwrap();
    lib["episodes"] = serde_json::json!([]);
    std::fs::write(dir.path().join("m.latents.json"), serde_json::to_string(&lib).unwrap()).unwrap();
    let out = dldl(&["export", "--checkpoint", model.to_str().unwrap(), "--out", to.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("m.latents.json: the latent library holds no entry"), "{err}");
    assert!(!to.exists());
}

/// `record --checkpoint` runs eval's three modes, each under a default name saying
/// which (three runs had all written recordings/g1-open.rrd), and refuses what a
/// mode does not use.
#[test]
fn record_runs_evals_modes_under_names_that_say_them() {
    let dir = tempfile::tempdir().unwrap();
    let g1_model = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/g1-open.safetensors");
    let run = |extra: &[&str]| {
        let args = [&["record", "--checkpoint", g1_model, "--seconds", "0.1"], extra].concat();
        Command::new(env!("CARGO_BIN_EXE_dldl")).current_dir(dir.path()).args(args).output().unwrap()
    };
    for (extra, said, file) in [
        (&["--mode", "baseline"][..], "no latent, Phi alone", "g1-open-open-phi.rrd"),
        (&["--mode", "policy", "--latent", "2"][..], "library latent 2, pi alone", "g1-open-open-pi-latent2.rrd"),
        (&["--x", "-3.6", "--seed", "4"][..], "random latent (seed 4), x -3.6", "g1-open-open-x-3.6-seed4.rrd"),
        (&["--x", "-3.6", "--seed", "4", "--stochastic"][..], "random latent (seed 4), x -3.6, stochastic", "g1-open-open-x-3.6-stochastic-seed4.rrd"),
    ] {
        let out = run(extra);
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(out.status.success() && text.contains(said), "{extra:?}: {text} {}", String::from_utf8_lossy(&out.stderr));
        assert!(dir.path().join("recordings").join(file).is_file(), "{extra:?}: {text}");
    }
    for (extra, why) in [
        (&["--mode", "policy", "--x", "3"][..], "--x: pi alone (--mode policy) has no x"),
        (&["--mode", "baseline", "--latent", "2"][..], "--latent 2: Phi alone (--mode baseline) takes no latent"),
    ] {
        let out = run(extra);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.code() == Some(1) && err.starts_with(&format!("error: {why}")), "{extra:?}: {err}");
    }
    // A checkpoint named as `train --out` takes it, without its extension: said which file is meant.
    let plain = run(&[]);
    let err = String::from_utf8_lossy(&plain.stderr).to_string();
    assert!(plain.status.success() && !err.contains("did you mean"), "{err}");
    let bare = g1_model.trim_end_matches(".safetensors");
    let out = Command::new(env!("CARGO_BIN_EXE_dldl")).args(["record", "--checkpoint", bare, "--seconds", "0.1"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(err.contains(&format!("(did you mean {g1_model}?)")), "{err}");
    // A shipped robot's files not where a variable points: which variable, and to where.
    let out = Command::new(env!("CARGO_BIN_EXE_dldl")).env("DLDL_ROBOTS", "/no/such/robots").args(["record", "--seconds", "0.1"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(err.contains("robot 'g1': no /no/such/robots/g1/robot.toml; DLDL_ROBOTS is set to '/no/such/robots': point it at a folder holding g1/robot.toml"), "{err}");
}
