//! The window's recent frames: how often it draws (the interval between frames) and how
//! much of each frame is the UI thread's own work (the viewer's and the panel's update).
//! The two differ by painting: under a software rasterizer painting is most of the
//! frame, on a GPU it is little, so the work says what frame rate the UI itself allows.

use std::collections::VecDeque;
use std::fmt;
use std::time::Instant;

/// Frames kept for the figures (a few seconds at 30-60 fps).
pub const KEPT: usize = 240;

#[derive(Default)]
pub struct FrameStats {
    intervals: VecDeque<f64>,
    work: VecDeque<f64>,
    /// When the last frame's first pass began, and that frame's number.
    last: Option<(Instant, u64)>,
    /// The interval to the next frame is not counted (the window was hidden).
    gap: bool,
}

/// Mean and 95th percentile (s) of the recent frames' intervals and work.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameSummary {
    pub interval_mean: f64,
    pub interval_p95: f64,
    pub work_mean: f64,
    pub work_p95: f64,
}

impl FrameStats {
    /// One pass of the window's update (`logic`, then `ui`) of frame `frame` (egui's
    /// `cumulative_frame_nr`), from `began` to `ended`. A frame egui runs twice (a
    /// pass discarded and run again) counts once, from its first pass to its last.
    pub fn pass(&mut self, frame: u64, began: Instant, ended: Instant) {
        match self.last {
            Some((first, nr)) if nr == frame => {
                if let Some(w) = self.work.back_mut() {
                    *w = (ended - first).as_secs_f64();
                }
                return;
            }
            Some((prev, _)) if !self.gap => push(&mut self.intervals, (began - prev).as_secs_f64()),
            _ => {}
        }
        self.last = Some((began, frame));
        self.gap = false;
        push(&mut self.work, (ended - began).as_secs_f64());
    }

    /// The window updated without drawing (hidden): the time until it draws again is
    /// not a frame interval.
    pub fn hidden(&mut self) {
        self.gap = true;
    }

    /// None until two frames have been drawn.
    pub fn summary(&self) -> Option<FrameSummary> {
        let (interval_mean, interval_p95) = mean_p95(&self.intervals)?;
        let (work_mean, work_p95) = mean_p95(&self.work)?;
        Some(FrameSummary { interval_mean, interval_p95, work_mean, work_p95 })
    }
}

impl fmt::Display for FrameSummary {
    /// E.g. "frame time 150.2 ms mean, 190.0 ms p95 (7 fps); UI work 12.1 ms mean, 20.3 ms p95".
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "frame time {:.1} ms mean, {:.1} ms p95 ({:.0} fps); UI work {:.1} ms mean, {:.1} ms p95",
            self.interval_mean * 1e3,
            self.interval_p95 * 1e3,
            1.0 / self.interval_mean.max(1e-6),
            self.work_mean * 1e3,
            self.work_p95 * 1e3
        )
    }
}

fn push(v: &mut VecDeque<f64>, x: f64) {
    v.push_back(x);
    if v.len() > KEPT {
        v.pop_front();
    }
}

/// Mean and 95th percentile of `v`; None when empty.
pub fn mean_p95<'a>(v: impl IntoIterator<Item = &'a f64>) -> Option<(f64, f64)> {
    let mut s: Vec<f64> = v.into_iter().copied().collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    Some((s.iter().sum::<f64>() / s.len() as f64, s[(s.len() * 95 / 100).min(s.len() - 1)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn intervals_and_work_are_kept_apart() {
        let mut f = FrameStats::default();
        let t0 = Instant::now();
        assert_eq!(f.summary(), None);
        // 100 frames 50 ms apart, each updating for 10 ms; then one slow frame.
        for i in 0..100 {
            let start = t0 + 50 * i * MS;
            f.pass(i as u64, start, start + 10 * MS);
        }
        let s = f.summary().unwrap();
        assert!((s.interval_mean - 0.050).abs() < 1e-9 && (s.work_mean - 0.010).abs() < 1e-9, "{s:?}");
        assert!(s.to_string().starts_with("frame time 50.0 ms mean, 50.0 ms p95 (20 fps); UI work 10.0 ms"), "{s}");
        f.pass(100, t0 + 5500 * MS, t0 + 5900 * MS);
        let s = f.summary().unwrap();
        assert!(s.interval_mean > 0.050 && s.work_mean > 0.010 && s.interval_p95 == 0.050, "{s:?}");
        // Only the recent frames count.
        for i in 0..=KEPT as u32 {
            let start = t0 + 10_000 * MS + 20 * i * MS;
            f.pass(1000 + i as u64, start, start + 5 * MS);
        }
        let s = f.summary().unwrap();
        assert!((s.interval_mean - 0.020).abs() < 1e-9 && (s.work_mean - 0.005).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn a_frame_run_twice_counts_once_and_a_hidden_spell_is_not_an_interval() {
        let mut f = FrameStats::default();
        let t0 = Instant::now();
        f.pass(0, t0, t0 + 10 * MS);
        // Frame 1 is discarded and run again: one frame, its work from first to last pass.
        f.pass(1, t0 + 50 * MS, t0 + 58 * MS);
        f.pass(1, t0 + 58 * MS, t0 + 64 * MS);
        let s = f.summary().unwrap();
        assert!((s.interval_mean - 0.050).abs() < 1e-9, "{s:?}");
        assert!((s.work_p95 - 0.014).abs() < 1e-9 && (s.work_mean - 0.012).abs() < 1e-9, "{s:?}");
        // Hidden for 10 s: the next frame starts the intervals afresh.
        f.hidden();
        f.pass(2, t0 + 10_000 * MS, t0 + 10_010 * MS);
        f.pass(3, t0 + 10_050 * MS, t0 + 10_060 * MS);
        let s = f.summary().unwrap();
        assert!((s.interval_mean - 0.050).abs() < 1e-9 && s.interval_p95 == 0.050, "{s:?}");
    }
}
