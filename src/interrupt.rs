//! Ctrl-C (SIGINT) or SIGTERM as a request to stop. The first ends the run at the next
//! point where it can say what it kept (a line on stderr says it is stopping); one more,
//! over a second after the first, exits at once, as without this. SIGTERM is what a
//! batch scheduler (SLURM at its time limit), `kill` and `timeout` send, so a `train`
//! ended by one keeps a checkpoint to resume from, as Ctrl-C does:
//! - `dldl record` and the lab end after the control step under way (the lab closes
//!   its window) and close the recording under its own name, not as a `.partial`;
//! - `train` ends after the training step under way and saves a checkpoint there, with
//!   the metrics window so far and its short row (`--resume` goes on from it, with the
//!   rows of a run never stopped); pressed while its dataset or checkpoint loads, it
//!   stops there and writes nothing;
//! - `collect` starts no more episodes; the batches written are in the `.partial`;
//! - `eval` and `sweep` start no more evaluations and write nothing (one in the
//!   last of them may let the run finish and write as usual);
//! - `encode` and `dataset import-ros2` stop and write nothing (before they write,
//!   their output's earlier version as it was);
//! - `bench dataset` and `bench lab` remove their scratch files.
//!
//! Other commands keep the default (their outputs are written to a temporary file and
//! renamed, so a kill loses none).

use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::OnceLock;

use anyhow::Result;

/// The signal that asked first; 0 until one has. One atomic, so whoever sees a request
/// sees which signal made it.
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// The handler's registration, once: its error, if it failed.
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// Starts watching for Ctrl-C (SIGINT) and SIGTERM; later calls do nothing.
pub fn watch() -> Result<()> {
    INSTALLED.get_or_init(install).clone().map_err(|e| anyhow::anyhow!("cannot watch for Ctrl-C and SIGTERM: {e}"))
}

#[cfg(unix)]
fn install() -> Result<(), String> {
    use std::sync::atomic::AtomicU64;
    static FIRST_NS: AtomicU64 = AtomicU64::new(0);
    const STOPPING_INT: &[u8] = b"\nCtrl-C: stopping at the next safe point (Ctrl-C again, a second from now, quits at once)\n";
    const STOPPING_TERM: &[u8] = b"\nSIGTERM: stopping at the next safe point (a second signal, a second from now, quits at once)\n";
    // Only atomics, clock_gettime, write(2) and _exit: all async-signal-safe. A second
    // signal within a second of the first is the same request (GNU `timeout -s INT`
    // sends SIGINT to the process and to its group); a later one exits at once (status
    // 128 + its number, as a shell reports a signal's death).
    fn handler(signal: i32, stopping: &'static [u8]) -> impl Fn() + Sync + Send + 'static {
        move || {
            let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
            // SAFETY: clock_gettime writes the timespec it is given.
            unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
            let now = (ts.tv_sec as u64).saturating_mul(1_000_000_000).saturating_add(ts.tv_nsec as u64).max(1);
            match FIRST_NS.compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst) {
                Ok(_) => {
                    SIGNAL.store(signal, Ordering::SeqCst);
                    // SAFETY: writing a static buffer to stderr.
                    unsafe { libc::write(2, stopping.as_ptr().cast(), stopping.len()) };
                }
                Err(t) if now.saturating_sub(t) > 1_000_000_000 => signal_hook::low_level::exit(128 + signal),
                Err(_) => {}
            }
        }
    }
    use signal_hook::consts::{SIGINT, SIGTERM};
    for (signal, stopping) in [(SIGINT, STOPPING_INT), (SIGTERM, STOPPING_TERM)] {
        // SAFETY: the handler does only async-signal-safe work (above).
        unsafe { signal_hook::low_level::register(signal, handler(signal, stopping)) }.map_err(|e| e.to_string())?;
    }
    Ok(())
}

#[cfg(not(unix))]
fn install() -> Result<(), String> {
    Ok(())
}

/// Ctrl-C was pressed, or SIGTERM came, since [`watch`] (never, without it).
pub fn requested() -> bool {
    SIGNAL.load(Ordering::Relaxed) != 0
}

/// What asked the run to stop, for its messages: "Ctrl-C" or "SIGTERM".
pub fn cause() -> &'static str {
    if SIGNAL.load(Ordering::Relaxed) == libc::SIGTERM { "SIGTERM" } else { "Ctrl-C" }
}

/// The status a stopped run exits with: 128 + the signal's number, as a shell reports
/// a process the signal killed (130 for Ctrl-C, 143 for SIGTERM).
pub fn exit_status() -> i32 {
    // No signal seen (an `Interrupted` made by hand) reads as Ctrl-C's, as `cause` does.
    128 + match SIGNAL.load(Ordering::Relaxed) {
        0 => libc::SIGINT,
        s => s,
    }
}

/// The error a run ends with when Ctrl-C or SIGTERM stopped it; `main` exits with
/// [`exit_status`] on it.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted ({})", cause())
    }
}

impl std::error::Error for Interrupted {}

/// [`Interrupted`], with `what` the run kept (or did not write) said before it.
pub fn stopped<C: std::fmt::Display + Send + Sync + 'static>(what: C) -> anyhow::Error {
    anyhow::Error::new(Interrupted).context(what)
}

/// `Err(Interrupted)` once a stop is requested: a loop's `?` ends the run there.
pub fn check() -> Result<()> {
    if requested() {
        return Err(Interrupted.into());
    }
    Ok(())
}

/// [`stopped`] for a command that writes `out` only at its end: nothing written, and
/// what is at `out` (an earlier run's file) as it was.
pub fn nothing_written(out: &std::path::Path) -> anyhow::Error {
    let kept = if out.exists() { format!("{} is as it was", out.display()) } else { format!("no {} made", out.display()) };
    stopped(format!("stopped: nothing written ({kept})"))
}

/// `e` is (or wraps) [`Interrupted`].
pub fn is_interrupted(e: &anyhow::Error) -> bool {
    e.downcast_ref::<Interrupted>().is_some()
}
