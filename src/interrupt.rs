//! Ctrl-C as a request to stop. `dldl record` and the lab watch for it: the first
//! Ctrl-C ends the run after the control step under way (the lab closes its window),
//! and the recording is closed under its own name rather than left as a `.partial`;
//! a second Ctrl-C exits at once, as without this. Other commands keep the default
//! (their outputs are written to a temporary file and renamed, so a kill loses none).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use anyhow::{Context, Result};

static REQUESTED: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// Starts watching for Ctrl-C (SIGINT); later calls do nothing.
pub fn watch() -> Result<()> {
    if REQUESTED.get().is_some() {
        return Ok(());
    }
    let flag = Arc::new(AtomicBool::new(false));
    #[cfg(unix)]
    {
        use signal_hook::consts::SIGINT;
        // Registered first, so it runs first: a Ctrl-C with the flag already set
        // exits (status 130, as a shell reports SIGINT).
        signal_hook::flag::register_conditional_shutdown(SIGINT, 130, flag.clone()).context("cannot watch for Ctrl-C")?;
        signal_hook::flag::register(SIGINT, flag.clone()).context("cannot watch for Ctrl-C")?;
    }
    REQUESTED.set(flag).ok();
    Ok(())
}

/// Ctrl-C was pressed since [`watch`] (never, without it).
pub fn requested() -> bool {
    REQUESTED.get().is_some_and(|f| f.load(Ordering::Relaxed))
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

/// `e` is (or wraps) [`Interrupted`].
pub fn is_interrupted(e: &anyhow::Error) -> bool {
    e.downcast_ref::<Interrupted>().is_some()
}
