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

/// The columns after `step`, in the file's order.
fn row_columns() -> Vec<&'static str> {
    [vec!["phase", "seconds"], StepMetrics::column_names()].concat()
}

fn header() -> String {
    format!("step,{}\n", row_columns().join(","))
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
        // A column this version no longer writes (renamed or dropped) is not kept.
        let written = row_columns();
        let mut dropped: Vec<&str> = vec![];
        for (k, _) in kept.iter().flat_map(|r| &r.values) {
            if !written.contains(&k.as_str()) && !dropped.contains(&k.as_str()) {
                dropped.push(k);
            }
        }
        if !notes.is_empty() || !out_of_order.is_empty() || !dropped.is_empty() {
            let mut said = notes;
            if !out_of_order.is_empty() {
                said.push(format!("rows of steps {} repeat or go back", out_of_order.join(", ")));
            }
            if !dropped.is_empty() {
                said.push(format!("column{} {} (no longer written)", if dropped.len() == 1 { "" } else { "s" }, dropped.join(", ")));
            }
            log::warn!("{}: left out on resuming: {}", path.display(), said.join("; "));
        }
        let rows = kept;
        let mut text = header();
        for r in &rows {
            text.push_str(&format_row(r, &written));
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

/// A kept row in `columns` (the current [`row_columns`]), by name: a column the earlier
/// run did not write is left empty (a row written by position had shifted every column after).
fn format_row(r: &Row, columns: &[&str]) -> String {
    let mut line = format!("{}", r.step);
    for &k in columns {
        let Some((_, v)) = r.values.iter().find(|(name, _)| name == k) else {
            line.push(',');
            continue;
        };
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

/// The metric columns before `kl_prior` (2026-12-24), in order: a window saved by a
/// checkpoint then holds its sums in this order, without their names.
const COLUMNS_BEFORE_NAMES: [&str; 16] = [
    "loss_init", "loss_critic", "loss_policy", "loss_posterior", "loss_likelihood", "loss_mi", "q_mean", "advantage_mean",
    "advantage_max", "w_pi_mean", "w_pi_max", "w_pi_clamped", "w_q_mean", "w_q_max", "posterior_std", "mi_estimate",
];

/// Averages each metric over the steps of one logging window (NaN entries, the
/// columns a step did not compute, are left out), so policy-step losses show up
/// whichever step closes the window.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Window {
    /// The step the window began at.
    pub from: usize,
    /// The column of each of `sums`, by name: a window saved before a column was added
    /// goes on with the others (by position, `add` would have dropped the new one and
    /// `take` panicked on the count).
    #[serde(default)]
    names: Vec<String>,
    sums: Vec<(f64, usize)>,
}

impl Window {
    /// An empty window beginning at step `from`.
    pub fn starting_at(from: usize) -> Self {
        Self { from, names: vec![], sums: vec![] }
    }

    pub fn add(&mut self, m: &StepMetrics) {
        for (name, v) in m.columns() {
            let k = match self.names.iter().position(|n| n == name) {
                Some(k) => k,
                None => {
                    self.names.push(name.to_string());
                    self.sums.push((0.0, 0));
                    self.sums.len() - 1
                }
            };
            if v.is_finite() {
                self.sums[k].0 += v;
                self.sums[k].1 += 1;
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
        let mut w: Self = serde_json::from_str(text).with_context(|| format!("{what}: bad metrics_window"))?;
        if w.names.is_empty() && !w.sums.is_empty() {
            anyhow::ensure!(w.sums.len() == COLUMNS_BEFORE_NAMES.len(), "{what}: bad metrics_window: {} unnamed sums, not {}", w.sums.len(), COLUMNS_BEFORE_NAMES.len());
            w.names = COLUMNS_BEFORE_NAMES.map(String::from).to_vec();
        }
        anyhow::ensure!(w.names.len() == w.sums.len(), "{what}: bad metrics_window: {} names for {} sums", w.names.len(), w.sums.len());
        Ok(w)
    }

    /// No step since the window (re)started.
    pub fn is_empty(&self) -> bool {
        self.sums.is_empty()
    }

    /// The window's means in the shape of the last step's metrics; the window restarts
    /// at step `next`.
    pub fn take(&mut self, last: &StepMetrics, next: usize) -> StepMetrics {
        let mut out = last.clone();
        let mean = |name: &str| match self.names.iter().position(|n| n == name).map(|k| self.sums[k]) {
            Some((s, n)) if n > 0 => s / n as f64,
            _ => f64::NAN,
        };
        let means: Vec<f64> = last.columns().iter().map(|(name, _)| mean(name)).collect();
        out.set_columns(&means);
        self.names.clear();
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

    /// A window a checkpoint saved before `kl_prior` (its sums unnamed, in the old
    /// column order) goes on by name: its means land in their own columns, and the new
    /// column holds the steps after the resume. By position, `take` had panicked.
    #[test]
    fn a_window_saved_before_a_column_was_added_goes_on_by_name() {
        let old = format!(r#"{{"from": 40, "sums": [{}]}}"#, (0..16).map(|k| format!("[{}, 2]", 2.0 * (k as f64 + 1.0))).collect::<Vec<_>>().join(", "));
        let mut w = super::Window::from_json(&old, "old.safetensors").unwrap();
        let mut m = crate::learn::StepMetrics::new(42, false);
        m.kl_prior = 9.0;
        m.loss_critic = 5.0;
        w.add(&m);
        let row = w.take(&m, 43);
        // Each old column k held 2 (k + 1) over 2 steps: a mean of k + 1.
        let got: std::collections::BTreeMap<&str, f64> = row.columns().into_iter().collect();
        for (k, name) in super::COLUMNS_BEFORE_NAMES.iter().enumerate() {
            let want = if *name == "loss_critic" { (2.0 * 2.0 + 5.0) / 3.0 } else { k as f64 + 1.0 };
            assert_eq!(got[name], want, "{name}");
        }
        assert_eq!(got["kl_prior"], 9.0);
        assert!(super::Window::from_json(r#"{"from": 1, "sums": [[1.0, 1]]}"#, "bad.safetensors").unwrap_err().to_string().contains("bad.safetensors: bad metrics_window: 1 unnamed sums, not 16"));
        // Round trip of a new window keeps the names.
        let mut w = super::Window::starting_at(0);
        w.add(&m);
        let back = super::Window::from_json(&w.to_json(), "new").unwrap().take(&m, 1);
        let bits = |m: &crate::learn::StepMetrics| m.columns().into_iter().map(|(n, v)| (n, v.to_bits())).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&m));
    }

    /// A metrics CSV written before `kl_prior` resumes with its rows in their own
    /// columns (by name), the new column empty in them.
    #[test]
    fn an_older_csv_resumes_by_column_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        let names = super::COLUMNS_BEFORE_NAMES;
        let row = |step: usize| format!("{step},main,1.500,{}\n", (0..names.len()).map(|k| format!("{}", k + 1)).collect::<Vec<_>>().join(","));
        // With a column this version does not write: left out (and warned).
        let row = |step: usize| format!("{},7", row(step).trim_end());
        std::fs::write(&path, format!("step,phase,seconds,{},gone\n{}\n{}\n", names.join(","), row(9), row(19))).unwrap();
        let (_, kept) = super::MetricsCsv::resume(&path, 30).unwrap();
        assert_eq!(kept.len(), 2);
        let back = super::read(&path).unwrap();
        assert_eq!(back.len(), 2);
        let get = |r: &super::Row, name: &str| r.values.iter().find(|(n, _)| n == name).map(|(_, v)| *v).unwrap();
        for (k, name) in names.iter().enumerate() {
            assert_eq!(get(&back[1], name), k as f64 + 1.0, "{name}");
        }
        assert!(get(&back[1], "kl_prior").is_nan());
        assert!(back[1].values.iter().all(|(n, _)| n != "gone") && !std::fs::read_to_string(&path).unwrap().contains("gone"));
        assert_eq!((get(&back[1], "phase"), get(&back[1], "seconds")), (0.0, 1.5));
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
