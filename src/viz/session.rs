//! A recorded session: the standing loop with every control step logged.

use anyhow::{Context, Result};

use super::{flush, log_event, log_floor, log_robot_shapes, log_scene, log_step, open, partial_path, Sink};
use crate::control::stand::{run_standing, StandReport};
use crate::control::StandController;
use crate::sim::contact::describe_contact;
use crate::sim::{Other, Sim};

/// The standing loop with every control step logged to `sink`.
pub fn record_standing(sim: &mut Sim, sink: &Sink, seconds: f64) -> Result<StandReport> {
    let robot = sim.robot.clone();
    let rec = open(sink, &format!("{} standing", robot.config.name))?;
    let result = record_into(sim, &rec, sink, seconds);
    match (sink, &result) {
        (Sink::File(path), Ok(_)) => {
            drop(rec); // writes the footer and closes the file
            let partial = partial_path(path);
            std::fs::rename(&partial, path)
                .with_context(|| format!("cannot move {} to {}", partial.display(), path.display()))?;
        }
        (Sink::File(path), Err(_)) => log::warn!("incomplete recording left in {}", partial_path(path).display()),
        // Dropping a stream whose viewer went away blocks on its retries; we are exiting anyway.
        (_, Err(_)) => std::mem::forget(rec),
        (_, Ok(_)) => {}
    }
    result
}

fn record_into(sim: &mut Sim, rec: &rerun::RecordingStream, sink: &Sink, seconds: f64) -> Result<StandReport> {
    let robot = sim.robot.clone();
    match &sim.scene {
        Some(scene) => log_scene(rec, scene)?,
        None => {
            let p = sim.state().base.translation.vector;
            log_floor(rec, [p.x, p.y], [2.0, 2.0])?;
        }
    }
    log_robot_shapes(rec, &robot)?;
    let ctrl = StandController::new(robot.clone());
    let flush_every = sim.params.control_hz.round().max(1.0) as u64;
    let bar = indicatif::ProgressBar::new((seconds * sim.params.control_hz).round() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {elapsed} (eta {eta})").expect("valid template"));
    let scene = sim.scene.clone();
    let mut seen: Vec<(usize, Other)> = Vec::new();
    let report = run_standing(sim, &ctrl, seconds, |step, state, contacts, info| {
        log_step(rec, &robot, step, state, contacts, Some(info))?;
        for pair in &contacts.non_foot {
            // A self-contact is listed from both links: report it once.
            let mirrored = matches!(pair.1, Other::Link(m) if m < pair.0);
            if !mirrored && !seen.contains(pair) {
                seen.push(*pair);
                let text = format!("t = {:.2} s: {}", state.time, describe_contact(&robot, scene.as_deref(), pair));
                log::info!("{text}");
                log_event(rec, &text)?;
            }
        }
        // Flush once per simulated second so a killed run leaves a readable file.
        if step % flush_every == 0 {
            flush(rec, sink)?;
        }
        bar.inc(1);
        Ok(())
    })?;
    bar.finish_and_clear();
    if let Some(f) = &report.fall {
        log_event(rec, &format!("fell at t = {:.2} s: {f:?}", report.seconds))?;
    }
    flush(rec, sink)?;
    Ok(report)
}

