//! Per-step data held back and sent as columns (`RecordingStream::send_columns`), one
//! chunk per entity per batch of steps. Logged row by row, every link pose, plot and
//! marker of a control step costs the SDK a row of its own: half of the lab's
//! logging CPU (docs/lab.md). Only the changing components go per row:
//! sizes and colours are logged once, static (`StepLog::header`).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rerun::external::arrow::buffer::ScalarBuffer;
use rerun::{EntityPath, RecordingStream, TimeColumn, TimePoint, Timeline};

enum Values {
    /// `lengths[i]` values per row (a plot with that many series).
    Scalars { values: Vec<f64>, lengths: Vec<usize> },
    /// Poses into named child frames, one per row (several rows share a time).
    Transforms { translations: Vec<[f32; 3]>, rotations: Vec<rerun::Quaternion>, frames: Vec<rerun::components::TransformFrameId> },
    /// An entity's own translation (into its implicit frame), one per row.
    Translations { translations: Vec<[f32; 3]> },
    /// `lengths[i]` points per row (0: nothing drawn at that time).
    Points { positions: Vec<[f32; 3]>, lengths: Vec<usize> },
    Arrows { vectors: Vec<[f32; 3]>, origins: Vec<[f32; 3]>, lengths: Vec<usize> },
    /// One strip per row.
    Strips { strips: Vec<Vec<[f32; 3]>> },
}

struct Series {
    path: EntityPath,
    /// The buffer's rows (time points) this entity has a value at (a row repeats for
    /// each child frame of [`SeriesBuffer::frame_transform`]).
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
        self.add(path, || Values::Scalars { values: vec![], lengths: vec![] }, |held| match held {
            Values::Scalars { values: v, lengths } => {
                push_row(v, lengths, values);
                true
            }
            _ => false,
        });
    }

    /// The pose of child frame `frame` at `path` in the current row; each frame of a
    /// row is a row of its own in the chunk, at the row's time.
    pub fn frame_transform(&mut self, path: &EntityPath, frame: &rerun::components::TransformFrameId, translation: [f32; 3], rotation: rerun::Quaternion) {
        self.add(path, || Values::Transforms { translations: vec![], rotations: vec![], frames: vec![] }, |held| match held {
            Values::Transforms { translations, rotations, frames } => {
                translations.push(translation);
                rotations.push(rotation);
                frames.push(frame.clone());
                true
            }
            _ => false,
        });
    }

    /// The translation of the entity at `path` in the current row (a Transform3D of its own).
    pub fn translation(&mut self, path: &EntityPath, translation: [f32; 3]) {
        self.add(path, || Values::Translations { translations: vec![] }, |held| match held {
            Values::Translations { translations } => {
                translations.push(translation);
                true
            }
            _ => false,
        });
    }

    /// Points at `path` in the current row (Points3D positions).
    pub fn points(&mut self, path: &EntityPath, positions: impl IntoIterator<Item = [f32; 3]>) {
        self.add(path, || Values::Points { positions: vec![], lengths: vec![] }, |held| match held {
            Values::Points { positions: p, lengths } => {
                push_row(p, lengths, positions);
                true
            }
            _ => false,
        });
    }

    /// Arrows at `path` in the current row (Arrows3D vectors from origins).
    pub fn arrows(&mut self, path: &EntityPath, arrows: impl IntoIterator<Item = ([f32; 3], [f32; 3])>) {
        self.add(path, || Values::Arrows { vectors: vec![], origins: vec![], lengths: vec![] }, |held| match held {
            Values::Arrows { vectors, origins, lengths } => {
                let before = vectors.len();
                for (v, o) in arrows {
                    vectors.push(v);
                    origins.push(o);
                }
                lengths.push(vectors.len() - before);
                true
            }
            _ => false,
        });
    }

    /// One line strip at `path` in the current row.
    pub fn strip(&mut self, path: &EntityPath, strip: Vec<[f32; 3]>) {
        self.add(path, || Values::Strips { strips: vec![] }, |held| match held {
            Values::Strips { strips } => {
                strips.push(strip);
                true
            }
            _ => false,
        });
    }

    /// Adds the current row to `path`'s series with `fill`, which reports whether the
    /// held values are of its kind (a path keeps one kind; a mismatch adds nothing).
    fn add(&mut self, path: &EntityPath, new: impl FnOnce() -> Values, fill: impl FnOnce(&mut Values) -> bool) {
        assert!(!self.times.is_empty(), "begin_row before adding values");
        let row = self.times.len() - 1;
        let k = *self.index.entry(path.clone()).or_insert_with(|| {
            self.series.push(Series { path: path.clone(), rows: vec![], values: new() });
            self.series.len() - 1
        });
        let s = &mut self.series[k];
        if fill(&mut s.values) {
            s.rows.push(row);
        } else {
            debug_assert!(false, "{path} holds another kind of value");
        }
    }

    /// Sends every held row, one `send_columns` per entity. The buffer is empty
    /// afterwards, also on an error (which says how many rows it lost).
    pub fn send(&mut self, rec: &RecordingStream) -> Result<()> {
        if self.times.is_empty() {
            return Ok(());
        }
        let times = std::mem::take(&mut self.times);
        self.since = None;
        let mut chunks = vec![];
        let mut error = None;
        for s in &mut self.series {
            let rows = std::mem::take(&mut s.rows);
            let empty = s.values.emptied();
            let values = std::mem::replace(&mut s.values, empty);
            if rows.is_empty() || error.is_some() {
                continue;
            }
            match columns(&times, &rows, values) {
                Ok((indexes, columns)) => chunks.push((s.path.clone(), indexes, columns)),
                Err(e) => error = Some(e.context(format!("{}: cannot make the columns of {} rows; every held row is dropped", s.path, times.len()))),
            }
        }
        if let Some(e) = error {
            return Err(e);
        }
        for (path, indexes, columns) in chunks {
            rec.send_columns(path.clone(), indexes, columns).with_context(|| format!("cannot send the series of {path}"))?;
        }
        Ok(())
    }
}

/// Appends one row of `row` to `values`, with its length.
fn push_row<T>(values: &mut Vec<T>, lengths: &mut Vec<usize>, row: impl IntoIterator<Item = T>) {
    let before = values.len();
    values.extend(row);
    lengths.push(values.len() - before);
}

impl Values {
    /// The same kind, holding nothing.
    fn emptied(&self) -> Values {
        match self {
            Values::Scalars { .. } => Values::Scalars { values: vec![], lengths: vec![] },
            Values::Transforms { .. } => Values::Transforms { translations: vec![], rotations: vec![], frames: vec![] },
            Values::Translations { .. } => Values::Translations { translations: vec![] },
            Values::Points { .. } => Values::Points { positions: vec![], lengths: vec![] },
            Values::Arrows { .. } => Values::Arrows { vectors: vec![], origins: vec![], lengths: vec![] },
            Values::Strips { .. } => Values::Strips { strips: vec![] },
        }
    }
}

/// The time columns of `rows` (every held row has the same timelines: `begin_row`)
/// and the component columns of `values`, one row each.
fn columns(times: &[TimePoint], rows: &[usize], values: Values) -> Result<(Vec<TimeColumn>, Vec<rerun::SerializedComponentColumn>)> {
    let indexes = times[rows[0]]
        .iter()
        .map(|(name, cell)| {
            let t: Vec<i64> = rows.iter().map(|r| times[*r].get(name).expect("every held row has the same timelines").get()).collect();
            TimeColumn::new(None, Timeline::new(*name, cell.typ), ScalarBuffer::from(t))
        })
        .collect();
    let columns = match values {
        Values::Scalars { values, lengths } => rerun::Scalars::new(values).columns(lengths)?.collect(),
        Values::Transforms { translations, rotations, frames } => rerun::Transform3D::update_fields()
            .with_many_translation(translations)
            .with_many_quaternion(rotations)
            .with_many_child_frame(frames)
            .columns_of_unit_batches()?
            .collect(),
        Values::Translations { translations } => rerun::Transform3D::update_fields().with_many_translation(translations).columns_of_unit_batches()?.collect(),
        Values::Points { positions, lengths } => rerun::Points3D::update_fields().with_positions(positions).columns(lengths)?.collect(),
        Values::Arrows { vectors, origins, lengths } => rerun::Arrows3D::update_fields().with_vectors(vectors).with_origins(origins).columns(lengths)?.collect(),
        Values::Strips { strips } => {
            let n = strips.len();
            rerun::LineStrips3D::update_fields().with_strips(strips).columns(std::iter::repeat_n(1, n))?.collect()
        }
    };
    Ok((indexes, columns))
}
