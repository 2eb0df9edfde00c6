//! The `dldl` binary: help for every command, clear errors instead of panics.

use std::process::Command;

fn dldl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dldl")).args(args).output().unwrap()
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["record", "--help"],
        vec!["stand", "--help"],
        vec!["bench", "sim", "--help"],
        vec!["robot", "info", "--help"],
        vec!["robot", "convert", "--help"],
        vec!["train", "--help"],
        vec!["encode", "--help"],
        vec!["bench", "train", "--help"],
    ] {
        let out = dldl(&args);
        assert!(out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"), "{args:?}");
    }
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
        vec!["train", "--dataset", "no-such.mcap", "--out", train_out.as_str()],
        vec!["encode", "--checkpoint", bad.as_str(), "--dataset", "no-such.mcap"],
    ] {
        let out = dldl(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.starts_with("error:") && !err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!never_made.exists(), "a failed train left its output folder behind");
    // A robot that is not the checkpoint's: an error naming both.
    let out = dldl(&["record", "--checkpoint", g1_model, "--robot", "h1_2", "--seconds", "0.1"]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: --robot h1_2, but checkpoint") && err.contains("for robot 'g1'"), "{err}");
    let err = String::from_utf8_lossy(&dldl(&["robot", "info", "--urdf", &bad]).stderr).to_string();
    assert!(err.contains("broken.urdf"), "{err}");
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
}
