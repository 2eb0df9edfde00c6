//! Training curves as a Rerun recording: every metric column against `train_step`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rerun::blueprint::{Blueprint, Grid, TimeSeriesView};
use rerun::{RecordingStream, RecordingStreamBuilder};

use super::{partial_path, paths, APP_ID};

/// An open training-curve recording, written to `NAME.rrd.partial` and renamed when finished.
pub struct TrainingLog {
    rec: RecordingStream,
    partial: PathBuf,
    out: PathBuf,
}

fn blueprint() -> Blueprint {
    let view = |title: &str, group: &str| TimeSeriesView::new(title).with_origin(format!("{}/{group}", paths::TRAIN)).into();
    Blueprint::new(Grid::new([
        view("Losses of pi, q, l, L_I and T_init", "loss"),
        view("Critic: TD loss, mean Q, advantage", "critic"),
        view("Advantage weights", "weights"),
        view("Posterior: std and mutual information (nats)", "posterior"),
    ]))
}

impl TrainingLog {
    pub fn create(out: &Path, title: &str) -> Result<Self> {
        crate::fsutil::create_parent(out)?;
        let partial = partial_path(out);
        let rec = RecordingStreamBuilder::new(APP_ID)
            .recording_name(title)
            .with_blueprint(blueprint())
            .save(&partial)
            .with_context(|| format!("cannot write {}", partial.display()))?;
        Ok(Self { rec, partial, out: out.to_path_buf() })
    }

    /// One row of metrics; NaN columns (not computed at this step) are skipped.
    pub fn log(&self, step: usize, columns: &[(&str, f64)]) -> Result<()> {
        self.rec.set_time_sequence(paths::TRAIN_STEP, step as i64);
        for (name, v) in columns {
            if v.is_finite() {
                self.rec.log(paths::train_metric(name), &rerun::Scalars::new([*v]))?;
            }
        }
        Ok(())
    }

    /// Flushes and moves the recording into place.
    pub fn finish(self) -> Result<()> {
        self.rec.flush_blocking().with_context(|| format!("cannot write {}", self.partial.display()))?;
        drop(self.rec);
        std::fs::rename(&self.partial, &self.out).with_context(|| format!("cannot move {} to {}", self.partial.display(), self.out.display()))
    }
}
