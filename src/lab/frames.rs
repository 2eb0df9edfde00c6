//! The window's recent frames: how often it draws (the interval between frames) and how
//! much of each frame is the UI thread's own work (the viewer's and the panel's update).
//! The two differ by painting: under a software rasterizer painting is most of the
//! frame, on a GPU it is little, so the work says what frame rate the UI itself allows.

use std::collections::VecDeque;
use std::fmt;
use std::time::Instant;

/// Frames kept for the figures (a few seconds at 30-60 fps).
const KEPT: usize = 240;

#[derive(Default)]
pub struct FrameStats {
    intervals: VecDeque<f64>,
    work: VecDeque<f64>,
    last_start: Option<Instant>,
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
    /// A frame's update began at `now`.
    pub fn started(&mut self, now: Instant) {
        if let Some(t) = self.last_start.replace(now) {
            push(&mut self.intervals, (now - t).as_secs_f64());
        }
    }

    /// The frame that began at the last [`FrameStats::started`] finished its update now.
    pub fn finished(&mut self, now: Instant) {
        if let Some(t) = self.last_start {
            push(&mut self.work, (now - t).as_secs_f64());
        }
    }

    /// None until two frames have begun and one has finished.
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

fn mean_p95(v: &VecDeque<f64>) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let mut s: Vec<f64> = v.iter().copied().collect();
    s.sort_by(f64::total_cmp);
    Some((s.iter().sum::<f64>() / s.len() as f64, s[(s.len() * 95 / 100).min(s.len() - 1)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn intervals_and_work_are_kept_apart() {
        let mut f = FrameStats::default();
        let t0 = Instant::now();
        assert_eq!(f.summary(), None);
        // 100 frames 50 ms apart, each updating for 10 ms; then one slow frame.
        for i in 0..100 {
            let start = t0 + Duration::from_millis(50 * i);
            f.started(start);
            f.finished(start + Duration::from_millis(10));
        }
        let s = f.summary().unwrap();
        assert!((s.interval_mean - 0.050).abs() < 1e-9 && (s.work_mean - 0.010).abs() < 1e-9, "{s:?}");
        assert!(s.to_string().starts_with("frame time 50.0 ms mean, 50.0 ms p95 (20 fps); UI work 10.0 ms"), "{s}");
        f.started(t0 + Duration::from_millis(50 * 100 + 500));
        f.finished(t0 + Duration::from_millis(50 * 100 + 900));
        let s = f.summary().unwrap();
        assert!(s.interval_mean > 0.050 && s.work_mean > 0.010 && s.interval_p95 == 0.050, "{s:?}");
        // Only the recent frames count.
        for i in 0..=KEPT as u64 {
            let start = t0 + Duration::from_secs(10) + Duration::from_millis(20 * i);
            f.started(start);
            f.finished(start + Duration::from_millis(5));
        }
        let s = f.summary().unwrap();
        assert!((s.interval_mean - 0.020).abs() < 1e-9 && (s.work_mean - 0.005).abs() < 1e-9, "{s:?}");
    }
}
