//! Evaluation results as a Rerun recording: each setting's archives as vx-vy heat maps
//! (one per c, best score over vz), its survival histogram, and every evaluation's
//! velocity profile against `eval_step`.

use std::path::Path;

use anyhow::Result;
use rerun::blueprint::{Blueprint, Grid, TensorView, TimeSeriesView};
use rerun::external::arrow::buffer::ScalarBuffer;

use super::{paths, FileLog};
use crate::eval::evaluate::{EvalReport, PROFILE_EVERY};
use crate::eval::Archive;

/// Bins of the survival histogram.
const SURVIVAL_BINS: usize = 20;

pub struct EvalLog(FileLog);

/// The default layout: for the first setting, its heat maps, velocity profiles and
/// survival histogram (every other setting is in the entity tree).
fn blueprint(task: &str, row: &str, cells: &[usize]) -> Blueprint {
    let mut views: Vec<rerun::blueprint::ContainerLike> = cells
        .iter()
        .map(|&c| TensorView::new(format!("{task} {row}: archive c={c} (vx x vy, best over vz)")).with_origin(paths::eval_archive(task, row, c)).into())
        .collect();
    for axis in ["vx", "vy", "vz"] {
        views.push(TimeSeriesView::new(format!("{task} {row}: {axis} of each evaluation")).with_origin(paths::eval_velocities(task, row, axis)).into());
    }
    views.push(rerun::blueprint::BarChartView::new(format!("{task} {row}: survival steps")).with_origin(paths::eval_survival(task, row)).into());
    Blueprint::new(Grid::new(views))
}

impl EvalLog {
    /// Written to `out.partial` and renamed by [`EvalLog::finish`]. The blueprint shows
    /// `first` = (task, row).
    pub fn create(out: &Path, title: &str, first: (&str, &str), cells: &[usize]) -> Result<Self> {
        Ok(Self(FileLog::create(out, title, blueprint(first.0, first.1, cells))?))
    }

    /// One setting's results.
    pub fn log(&self, task: &str, row: &str, report: &EvalReport, max_steps: u64) -> Result<()> {
        let rec = &self.0.rec;
        for a in &report.archives {
            let (c, map) = heat_map(a);
            let data = rerun::datatypes::TensorData::new(vec![c as u64, c as u64], rerun::datatypes::TensorBuffer::F32(ScalarBuffer::from(map)));
            rec.log_static(paths::eval_archive(task, row, a.cells), &rerun::Tensor::new(data).with_dim_names(["vy", "vx"]))?;
        }
        let mut bins = vec![0f64; SURVIVAL_BINS];
        for r in &report.records {
            let b = ((r.survival_steps as f64 / max_steps.max(1) as f64) * SURVIVAL_BINS as f64) as usize;
            bins[b.min(SURVIVAL_BINS - 1)] += 1.0;
        }
        rec.log_static(paths::eval_survival(task, row), &rerun::BarChart::new(bins))?;
        for r in &report.records {
            for (k, p) in r.profile.iter().enumerate() {
                // Point k is the state after control step k * PROFILE_EVERY + 1 (the
                // first after the first step), as `record`'s `step` counts them.
                rec.set_time_sequence(paths::EVAL_STEP, (k as u64 * PROFILE_EVERY + 1) as i64);
                for (axis, v) in ["vx", "vy", "vz"].iter().zip(p) {
                    rec.log(paths::eval_velocity(task, row, r.index, axis), &rerun::Scalars::new([*v as f64]))?;
                }
            }
        }
        Ok(())
    }

    /// Flushes and moves the recording into place.
    pub fn finish(self) -> Result<()> {
        self.0.finish()
    }
}

/// The archive's best score per (vy, vx) cell over vz, row-major with vy rows
/// (0 where empty); assumes the 3-D velocity archive.
pub fn heat_map(a: &Archive) -> (usize, Vec<f32>) {
    let c = a.cells;
    let mut map = vec![0f32; c * c];
    for ix in 0..c {
        for iy in 0..c {
            let best = (0..c).filter_map(|iz| a.scores[(ix * c + iy) * c + iz]).fold(0.0, f64::max);
            map[iy * c + ix] = best as f32;
        }
    }
    (c, map)
}
