//! Progress bars on stderr. On a terminal, indicatif's; otherwise (a run redirected to a
//! log, under nohup or CI) indicatif draws nothing, so the bar's line is written as a
//! plain line every [`LOG_EVERY`]: a long run says how far it is wherever it runs.

use std::io::{self, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// `n` and `noun`, plural but for one ("1 step", "0 steps", "2 steps"): for the
/// counts a command prints.
pub fn counted(n: impl Into<u64>, noun: &str) -> String {
    let n = n.into();
    format!("{n} {noun}{}", if n == 1 { "" } else { "s" })
}

/// How often a bar is written as a line when stderr is not a terminal.
pub const LOG_EVERY: Duration = Duration::from_secs(30);

/// A bar of `len` steps drawn with indicatif's `template`.
pub fn bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len), target());
    bar.set_style(ProgressStyle::with_template(template).expect("valid template"));
    bar
}

/// [`bar`] at `pos` of `len` already done (a resumed run): drawn first from there,
/// its rate and ETA counting only what this run does.
pub fn bar_from(len: u64, pos: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden());
    bar.set_style(ProgressStyle::with_template(template).expect("valid template"));
    bar.set_position(pos);
    bar.reset_eta();
    bar.set_draw_target(target());
    bar
}

/// A spinner with the elapsed time, for work with no count to show.
pub fn spinner(what: String) -> ProgressBar {
    let s = ProgressBar::with_draw_target(None, target());
    s.set_style(ProgressStyle::with_template("{spinner} {msg} {elapsed}").expect("valid template"));
    s.set_message(what);
    s.enable_steady_tick(Duration::from_millis(200));
    s
}

fn target() -> ProgressDrawTarget {
    if std::io::IsTerminal::is_terminal(&io::stderr()) {
        ProgressDrawTarget::stderr()
    } else {
        // Drawn at most once a second; `Lines` keeps one draw in LOG_EVERY.
        ProgressDrawTarget::term_like_with_hz(Box::new(Lines::new(Box::new(io::stderr()), LOG_EVERY)), 1)
    }
}

/// A "terminal" that writes each finished draw of a bar as one line, at most one every
/// `every` (the first at once); cursor moves and clears, meaningless in a log, are dropped.
pub struct Lines {
    out: Mutex<(Box<dyn Write + Send>, String, Option<Instant>)>,
    every: Duration,
}

impl std::fmt::Debug for Lines {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lines").field("every", &self.every).finish()
    }
}

impl Lines {
    pub fn new(out: Box<dyn Write + Send>, every: Duration) -> Self {
        Self { out: Mutex::new((out, String::new(), None)), every }
    }
}

impl TermLike for Lines {
    fn width(&self) -> u16 {
        120
    }
    fn move_cursor_up(&self, _: usize) -> io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> io::Result<()> {
        self.write_str(s)
    }
    fn write_str(&self, s: &str) -> io::Result<()> {
        let mut out = self.out.lock().unwrap_or_else(|e| e.into_inner());
        out.1.push_str(s);
        Ok(())
    }
    fn clear_line(&self) -> io::Result<()> {
        Ok(())
    }
    /// The end of a draw: its text is the bar's line.
    fn flush(&self) -> io::Result<()> {
        let mut guard = self.out.lock().unwrap_or_else(|e| e.into_inner());
        let (out, text, last) = &mut *guard;
        let line = text.replace('\r', "").trim().to_string();
        text.clear();
        if line.is_empty() || last.is_some_and(|t| t.elapsed() < self.every) {
            return Ok(());
        }
        *last = Some(Instant::now());
        writeln!(out, "{line}")?;
        out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// A shared buffer standing in for stderr.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn drawn(every: Duration) -> String {
        let out = Shared::default();
        let bar = ProgressBar::with_draw_target(Some(10), ProgressDrawTarget::term_like(Box::new(Lines::new(Box::new(out.clone()), every))));
        bar.set_style(ProgressStyle::with_template("{pos}/{len} steps").unwrap());
        for k in 1..=3 {
            bar.set_position(k);
        }
        bar.abandon();
        let bytes = out.0.lock().unwrap().clone();
        String::from_utf8(bytes).unwrap()
    }

    #[test]
    fn off_a_terminal_a_bar_is_a_line_a_while() {
        // Every draw a line when nothing holds it back, the position in each.
        let all = drawn(Duration::ZERO);
        assert!(all.lines().any(|l| l == "3/10 steps") && all.lines().all(|l| l.ends_with("/10 steps")), "{all:?}");
        // Within the interval, only the first.
        let first = drawn(Duration::from_secs(3600));
        assert_eq!(first.lines().count(), 1, "{first:?}");
    }
}
