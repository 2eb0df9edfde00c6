//! Training curves as a Rerun recording: every metric column against `train_step`.

use std::path::Path;

use anyhow::Result;
use rerun::blueprint::{Blueprint, Grid, TimeSeriesView};

use super::{paths, FileLog};

/// An open training-curve recording, written to `NAME.rrd.partial` and renamed when finished.
pub struct TrainingLog(FileLog);

fn blueprint() -> Blueprint {
    let titles = ["Losses of pi, q, l, L_I and T_init", "Critic: TD loss, mean Q, advantage", "Advantage weights", "Posterior: std and mutual information (nats)", "Posterior's KL to the prior N(0, I) (nats)"];
    Blueprint::new(Grid::new(titles.iter().zip(paths::TRAIN_GROUPS).map(|(title, group)| TimeSeriesView::new(*title).with_origin(paths::train_group(group)).into())))
}

impl TrainingLog {
    pub fn create(out: &Path, title: &str) -> Result<Self> {
        Ok(Self(FileLog::create(out, title, blueprint())?))
    }

    /// One row of metrics; NaN columns (not computed at this step) are skipped.
    pub fn log(&self, step: usize, columns: &[(&str, f64)]) -> Result<()> {
        let rec = &self.0.rec;
        rec.set_time_sequence(paths::TRAIN_STEP, step as i64);
        for (name, v) in columns {
            if v.is_finite() {
                rec.log(paths::train_metric(name), &rerun::Scalars::new([*v]))?;
            }
        }
        Ok(())
    }

    /// See [`FileLog::discard`].
    pub fn discard(self) {
        self.0.discard()
    }

    /// Flushes and moves the recording into place.
    pub fn finish(self) -> Result<()> {
        self.0.finish()
    }
}
