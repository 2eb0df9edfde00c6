//! Ctrl-C as a request to stop. The first Ctrl-C ends the run at the next point where
//! it can say what it kept (a line on stderr says it is stopping); one more, over a
//! second after the first, exits at once, as without this:
//! - `dldl record` and the lab end after the control step under way (the lab closes
//!   its window) and close the recording under its own name, not as a `.partial`;
//! - `train` finishes the metrics window under way, then saves a checkpoint there
//!   (`--resume` goes on from it, with the rows of a run never stopped); pressed while
//!   its dataset or checkpoint loads, it stops there and writes nothing;
//! - `collect` starts no more episodes; the batches written are in the `.partial`;
//! - `eval` and `sweep` start no more evaluations and write nothing (one in the
//!   last of them may let the run finish and write as usual);
//! - `bench dataset` and `bench lab` remove their scratch files.
//!
//! Other commands keep the default (their outputs are written to a temporary file and
//! renamed, so a kill loses none).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

use anyhow::Result;

static REQUESTED: AtomicBool = AtomicBool::new(false);
/// The handler's registration, once: its error, if it failed.
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// Starts watching for Ctrl-C (SIGINT); later calls do nothing.
pub fn watch() -> Result<()> {
    INSTALLED.get_or_init(install).clone().map_err(|e| anyhow::anyhow!("cannot watch for Ctrl-C: {e}"))
}

#[cfg(unix)]
fn install() -> Result<(), String> {
    use std::sync::atomic::AtomicU64;
    static FIRST_NS: AtomicU64 = AtomicU64::new(0);
    const STOPPING: &[u8] = b"\nCtrl-C: stopping at the next safe point (Ctrl-C again, a second from now, quits at once)\n";
    // Only atomics, clock_gettime, write(2) and _exit: all async-signal-safe. A second
    // SIGINT within a second of the first is the same Ctrl-C (GNU `timeout -s INT`
    // sends it to the process and to its group); a later one exits at once (status
    // 130, as a shell reports SIGINT).
    let handler = || {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: clock_gettime writes the timespec it is given.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        let now = (ts.tv_sec as u64).saturating_mul(1_000_000_000).saturating_add(ts.tv_nsec as u64).max(1);
        match FIRST_NS.compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst) {
            Ok(_) => {
                REQUESTED.store(true, Ordering::SeqCst);
                // SAFETY: writing a static buffer to stderr.
                unsafe { libc::write(2, STOPPING.as_ptr().cast(), STOPPING.len()) };
            }
            Err(t) if now.saturating_sub(t) > 1_000_000_000 => signal_hook::low_level::exit(130),
            Err(_) => {}
        }
    };
    // SAFETY: the handler does only async-signal-safe work (above).
    unsafe { signal_hook::low_level::register(signal_hook::consts::SIGINT, handler) }.map(|_| ()).map_err(|e| e.to_string())
}

#[cfg(not(unix))]
fn install() -> Result<(), String> {
    Ok(())
}

/// Ctrl-C was pressed since [`watch`] (never, without it).
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// The error a run ends with when Ctrl-C stopped it; `main` exits with 130 on it.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted (Ctrl-C)")
    }
}

impl std::error::Error for Interrupted {}

/// [`Interrupted`], with `what` the run kept (or did not write) said before it.
pub fn stopped<C: std::fmt::Display + Send + Sync + 'static>(what: C) -> anyhow::Error {
    anyhow::Error::new(Interrupted).context(what)
}

/// `e` is (or wraps) [`Interrupted`].
pub fn is_interrupted(e: &anyhow::Error) -> bool {
    e.downcast_ref::<Interrupted>().is_some()
}
