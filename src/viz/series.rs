//! Per-step data held back and sent as columns (`RecordingStream::send_columns`), one
//! chunk per entity per batch of steps. Logged row by row, every link pose, plot and
//! marker of a control step costs the SDK a row of its own, which was most of the
//! lab's logging time (README, "The lab"). Only the changing components go per row:
//! sizes and colours are logged once, static (`StepLog::header`).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rerun::external::arrow::buffer::ScalarBuffer;
use rerun::{EntityPath, RecordingStream, TimeColumn, TimePoint, Timeline};

enum Values {
    /// `lengths[i]` values per row (a plot with that many series).
    Scalars { values: Vec<f64>, lengths: Vec<usize> },
    Transforms { translations: Vec<[f32; 3]>, rotations: Vec<rerun::Quaternion> },
    /// `lengths[i]` points per row (0: nothing drawn at that time).
    Points { positions: Vec<[f32; 3]>, lengths: Vec<usize> },
    Arrows { vectors: Vec<[f32; 3]>, origins: Vec<[f32; 3]>, lengths: Vec<usize> },
    /// One strip per row.
    Strips { strips: Vec<Vec<[f32; 3]>> },
}

struct Series {
    path: EntityPath,
    /// The buffer's rows (time points) this entity has a value at.
    rows: Vec<usize>,
    values: Values,
}

/// Rows of time series for one stream, each row at the stream's time when it began.
#[derive(Default)]
pub struct SeriesBuffer {
    times: Vec<TimePoint>,
    /// When the first held row began.
    since: Option<Instant>,
    series: Vec<Series>,
    index: HashMap<EntityPath, usize>,
}

impl SeriesBuffer {
    /// Rows held.
    pub fn rows(&self) -> usize {
        self.times.len()
    }

    /// Wall time since the first held row began.
    pub fn age(&self) -> Duration {
        self.since.map_or(Duration::ZERO, |t| t.elapsed())
    }

    /// Starts a row at `rec`'s current time on this thread (what `rec.log` would stamp).
    /// A row on other timelines than the held ones sends those first.
    pub fn begin_row(&mut self, rec: &RecordingStream) -> Result<()> {
        let now = rec.now();
        if self.times.first().is_some_and(|t| !t.iter().map(|(n, _)| n).eq(now.iter().map(|(n, _)| n))) {
            self.send(rec)?;
        }
        self.since.get_or_insert_with(Instant::now);
        self.times.push(now);
        Ok(())
    }

    /// `values` at `path` in the current row (one plot series per value).
    pub fn scalars(&mut self, path: &EntityPath, values: impl IntoIterator<Item = f64>) {
        let s = self.entry(path, || Values::Scalars { values: vec![], lengths: vec![] });
        if let Values::Scalars { values: v, lengths } = s {
            let before = v.len();
            v.extend(values);
            lengths.push(v.len() - before);
        }
    }

    /// A pose at `path` in the current row.
    pub fn transform(&mut self, path: &EntityPath, translation: [f32; 3], rotation: rerun::Quaternion) {
        let s = self.entry(path, || Values::Transforms { translations: vec![], rotations: vec![] });
        if let Values::Transforms { translations, rotations } = s {
            translations.push(translation);
            rotations.push(rotation);
        }
    }

    /// Points at `path` in the current row (Points3D positions).
    pub fn points(&mut self, path: &EntityPath, positions: impl IntoIterator<Item = [f32; 3]>) {
        if let Values::Points { positions: p, lengths } = self.entry(path, || Values::Points { positions: vec![], lengths: vec![] }) {
            let before = p.len();
            p.extend(positions);
            lengths.push(p.len() - before);
        }
    }

    /// Arrows at `path` in the current row (Arrows3D vectors from origins).
    pub fn arrows(&mut self, path: &EntityPath, arrows: impl IntoIterator<Item = ([f32; 3], [f32; 3])>) {
        if let Values::Arrows { vectors, origins, lengths } = self.entry(path, || Values::Arrows { vectors: vec![], origins: vec![], lengths: vec![] }) {
            let before = vectors.len();
            for (v, o) in arrows {
                vectors.push(v);
                origins.push(o);
            }
            lengths.push(vectors.len() - before);
        }
    }

    /// One line strip at `path` in the current row.
    pub fn strip(&mut self, path: &EntityPath, strip: Vec<[f32; 3]>) {
        if let Values::Strips { strips } = self.entry(path, || Values::Strips { strips: vec![] }) {
            strips.push(strip);
        }
    }

    fn entry(&mut self, path: &EntityPath, new: impl FnOnce() -> Values) -> &mut Values {
        assert!(!self.times.is_empty(), "begin_row before adding values");
        let row = self.times.len() - 1;
        let k = *self.index.entry(path.clone()).or_insert_with(|| {
            self.series.push(Series { path: path.clone(), rows: vec![], values: new() });
            self.series.len() - 1
        });
        let s = &mut self.series[k];
        s.rows.push(row);
        &mut s.values
    }

    /// Sends every held row, one `send_columns` per entity.
    pub fn send(&mut self, rec: &RecordingStream) -> Result<()> {
        if self.times.is_empty() {
            return Ok(());
        }
        for s in &mut self.series {
            if s.rows.is_empty() {
                continue;
            }
            let indexes: Vec<TimeColumn> = self.times[s.rows[0]]
                .iter()
                .map(|(name, cell)| {
                    let times: Vec<i64> = s.rows.iter().map(|r| self.times[*r].get(name).map_or(i64::MIN, |t| t.get())).collect();
                    TimeColumn::new(None, Timeline::new(*name, cell.typ), ScalarBuffer::from(times))
                })
                .collect();
            let columns: Vec<rerun::SerializedComponentColumn> = match &mut s.values {
                Values::Scalars { values, lengths } => rerun::Scalars::new(values.drain(..)).columns(std::mem::take(lengths))?.collect(),
                Values::Transforms { translations, rotations } => rerun::Transform3D::update_fields()
                    .with_many_translation(translations.drain(..))
                    .with_many_quaternion(rotations.drain(..))
                    .columns_of_unit_batches()?
                    .collect(),
                Values::Points { positions, lengths } => {
                    rerun::Points3D::update_fields().with_positions(positions.drain(..)).columns(std::mem::take(lengths))?.collect()
                }
                Values::Arrows { vectors, origins, lengths } => rerun::Arrows3D::update_fields()
                    .with_vectors(vectors.drain(..))
                    .with_origins(origins.drain(..))
                    .columns(std::mem::take(lengths))?
                    .collect(),
                Values::Strips { strips } => {
                    let n = strips.len();
                    rerun::LineStrips3D::update_fields().with_strips(strips.drain(..)).columns(std::iter::repeat_n(1, n))?.collect()
                }
            };
            rec.send_columns(s.path.clone(), indexes, columns).with_context(|| format!("cannot send the series of {}", s.path))?;
            s.rows.clear();
        }
        self.times.clear();
        self.since = None;
        Ok(())
    }
}
