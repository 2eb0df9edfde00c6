//! The training-metrics CSV: one row every `log_every` steps (and at the end of T_init), kept consistent with
//! the checkpoint on resume (rows past the checkpoint's step are dropped).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::trainer::StepMetrics;
use crate::fsutil::write_atomic;

pub struct MetricsCsv {
    file: File,
    path: PathBuf,
    /// The training seconds of the rows kept from before a resume: the column goes on
    /// counting from them.
    seconds_before: f64,
}

fn header() -> String {
    let cols: Vec<&str> = StepMetrics::column_names();
    format!("step,phase,seconds,{}\n", cols.join(","))
}

/// A CSV row read back: step and the named values.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub step: usize,
    pub values: Vec<(String, f64)>,
}

impl MetricsCsv {
    /// A new file (replacing any earlier one) with only the header.
    pub fn create(path: &Path) -> Result<Self> {
        write_atomic(path, header())?;
        Self::open(path)
    }

    /// Keeps the rows of an earlier run before `step` (the checkpoint's) and appends after them.
    pub fn resume(path: &Path, step: usize) -> Result<(Self, Vec<Row>)> {
        let (rows, notes) = if path.exists() { read_noting(path)? } else { (vec![], vec![]) };
        // Rows in step order, each step once: a repeated or earlier step is left out.
        let mut kept: Vec<Row> = vec![];
        let mut out_of_order = vec![];
        for r in rows.into_iter().filter(|r| r.step < step) {
            if kept.last().is_some_and(|l| r.step <= l.step) {
                out_of_order.push(r.step.to_string());
            } else {
                kept.push(r);
            }
        }
        if !notes.is_empty() || !out_of_order.is_empty() {
            let mut said = notes;
            if !out_of_order.is_empty() {
                said.push(format!("rows of steps {} repeat or go back", out_of_order.join(", ")));
            }
            log::warn!("{}: left out on resuming: {}", path.display(), said.join("; "));
        }
        let rows = kept;
        let mut text = header();
        for r in &rows {
            text.push_str(&format_row(r));
        }
        write_atomic(path, &text)?;
        let seconds_before = rows.last().and_then(|r| r.values.iter().find(|(k, _)| k == "seconds")).map_or(0.0, |(_, v)| *v).max(0.0);
        let csv = Self { seconds_before, ..Self::open(path)? };
        Ok((csv, rows))
    }

    fn open(path: &Path) -> Result<Self> {
        let file = OpenOptions::new().append(true).open(path).with_context(|| format!("cannot open {}", path.display()))?;
        Ok(Self { file, path: path.to_path_buf(), seconds_before: 0.0 })
    }

    /// A row at `seconds` of this run's training (counted on from a resumed run's).
    pub fn append(&mut self, m: &StepMetrics, seconds: f64) -> Result<()> {
        let seconds = self.seconds_before + seconds;
        let mut line = format!("{},{},{seconds:.3}", m.step, if m.init { "init" } else { "main" });
        for (_, v) in m.columns() {
            push_cell(&mut line, v);
        }
        line.push('\n');
        self.file.write_all(line.as_bytes()).with_context(|| format!("cannot write {}", self.path.display()))
    }
}

fn format_row(r: &Row) -> String {
    let mut line = format!("{}", r.step);
    for (k, v) in &r.values {
        if k == "phase" {
            line.push_str(if *v == 1.0 { ",init" } else { ",main" });
        } else if k == "seconds" {
            // As `append` wrote it.
            line.push_str(&format!(",{v:.3}"));
        } else {
            push_cell(&mut line, *v);
        }
    }
    line.push('\n');
    line
}

/// `,value`, or a bare `,` for a value the step did not compute. The shortest text
/// that reads back as `v` exactly: a resumed run's Rerun curves are re-logged from
/// these rows, and with 7 digits they had been rounded against the first run's log.
fn push_cell(line: &mut String, v: f64) {
    line.push(',');
    if v.is_finite() {
        line.push_str(&format!("{v:e}"));
    }
}

/// Reads a metrics CSV; empty cells are NaN. The `phase` column comes back as 1 (init) or 0.
pub fn read(path: &Path) -> Result<Vec<Row>> {
    read_noting(path).map(|(rows, _)| rows)
}

/// [`read`], with a note for each line left out (cut short, or not a row).
fn read_noting(path: &Path) -> Result<(Vec<Row>, Vec<String>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let names: Vec<String> = lines.next().unwrap_or_default().split(',').map(String::from).collect();
    anyhow::ensure!(names.first().map(String::as_str) == Some("step"), "{}: not a DLDL metrics file", path.display());
    let (mut rows, mut notes) = (vec![], vec![]);
    for (n, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != names.len() {
            // A row cut short by a crash, or a line that is not a row.
            notes.push(format!("line {} has {} of the {} columns", n + 2, cells.len(), names.len()));
            continue;
        }
        let step = cells[0].parse().with_context(|| format!("{}: bad step on row {}", path.display(), n + 2))?;
        let values = names[1..]
            .iter()
            .zip(&cells[1..])
            .map(|(k, c)| {
                let v = match *c {
                    "init" => 1.0,
                    "main" => 0.0,
                    "" => f64::NAN,
                    s => s.parse().unwrap_or(f64::NAN),
                };
                (k.clone(), v)
            })
            .collect();
        rows.push(Row { step, values });
    }
    Ok((rows, notes))
}

/// Averages each metric over the steps of one logging window (NaN entries, the
/// columns a step did not compute, are left out), so policy-step losses show up
/// whichever step closes the window.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub struct Window {
    /// The step the window began at.
    pub from: usize,
    sums: Vec<(f64, usize)>,
}

impl Window {
    /// An empty window beginning at step `from`.
    pub fn starting_at(from: usize) -> Self {
        Self { from, sums: vec![] }
    }

    pub fn add(&mut self, m: &StepMetrics) {
        let cols = m.columns();
        if self.sums.is_empty() {
            self.sums = vec![(0.0, 0); cols.len()];
        }
        for (s, (_, v)) in self.sums.iter_mut().zip(cols) {
            if v.is_finite() {
                s.0 += v;
                s.1 += 1;
            }
        }
    }

    /// As a checkpoint holds it (f64s round-trip exactly).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("numbers and counts serialise")
    }

    /// A window saved by [`Self::to_json`] in `what` (for the message).
    pub fn from_json(text: &str, what: &str) -> anyhow::Result<Self> {
        use anyhow::Context;
        serde_json::from_str(text).with_context(|| format!("{what}: bad metrics_window"))
    }

    /// No step since the window (re)started.
    pub fn is_empty(&self) -> bool {
        self.sums.is_empty()
    }

    /// The window's means in the shape of the last step's metrics; the window restarts
    /// at step `next`.
    pub fn take(&mut self, last: &StepMetrics, next: usize) -> StepMetrics {
        let mut out = last.clone();
        let means: Vec<f64> = self.sums.iter().map(|(s, n)| if *n > 0 { s / *n as f64 } else { f64::NAN }).collect();
        out.set_columns(&means);
        self.sums.clear();
        self.from = next;
        out
    }
}

#[cfg(test)]
mod tests {
    /// A damaged CSV resumes with its whole rows in step order, each step once; the
    /// rest is left out (and warned of), not kept twice or silently.
    #[test]
    fn resume_keeps_whole_rows_in_step_order_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        let width = super::header().trim_end().split(',').count();
        let row = |step: usize| format!("{step},main,1.000{}\n", ",0.5".repeat(width - 3));
        let text = [super::header(), row(9), "hello,world\n".into(), row(19), row(19), row(14), row(29), row(39)[..10].to_string()].concat();
        std::fs::write(&path, text).unwrap();
        let (_, kept) = super::MetricsCsv::resume(&path, 30).unwrap();
        assert_eq!(kept.iter().map(|r| r.step).collect::<Vec<_>>(), vec![9, 19, 29]);
        assert_eq!(super::read(&path).unwrap().len(), 3, "the file holds the kept rows");
    }

    /// A row reads back as the values appended, to the bit (not to 7 digits).
    #[test]
    fn a_row_reads_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        let mut csv = super::MetricsCsv::create(&path).unwrap();
        let mut m = crate::learn::StepMetrics::new(7, false);
        let values: Vec<f64> = (0..m.columns().len()).map(|k| (0.1 + 0.2) * (k as f64 + 1.0).powf(7.3) / 3.0).collect();
        m.set_columns(&values);
        csv.append(&m, 1.0).unwrap();
        let rows = super::read(&path).unwrap();
        let got: Vec<f64> = rows[0].values.iter().skip(2).map(|(_, v)| *v).collect();
        assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), values.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    }
}
