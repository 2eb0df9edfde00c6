//! The lab: one window with the Rerun viewer embedded and a control panel beside it
//! (`app`; `offscreen` draws the same app with no window), the simulation-and-inference loop in its own thread (`sim_loop`), the
//! state they share (`controls`), the checkpoint it acts with (`model`), the panel
//! (`panel`) and the window's frame times (`frames`). Without a display, `cargo run --release` records what the lab would
//! show instead.

pub mod app;
pub mod controls;
pub mod frames;
pub mod model;
pub mod offscreen;
pub mod panel;
pub mod sim_loop;

use std::path::PathBuf;

pub use controls::{Controls, LatentChoice, Mode, Status};
pub use panel::Panel;
pub use sim_loop::SimLoop;

/// Where the shipped models (`dldl export`) live.
pub fn models_dir() -> PathBuf {
    crate::fsutil::shipped("assets/models")
}

/// The model the lab opens with: G1 in the open zone.
pub fn default_model() -> PathBuf {
    models_dir().join("g1-open.safetensors")
}

/// The library entry the lab starts with: the first of an episode that ran its full
/// length (the first entry may be an episode that fell within a second, and its
/// latent falls again); entry 0 without one.
pub fn default_latent(library: Option<&crate::learn::encode::LatentLibrary>) -> usize {
    library.and_then(|l| l.first_whole_episode()).unwrap_or(0)
}

/// [`default_latent`] of the library beside `model` (none there: entry 0).
pub fn default_latent_of(model: &std::path::Path) -> anyhow::Result<usize> {
    let path = crate::eval::sweep::library_path(model);
    let library = if path.exists() { Some(crate::learn::encode::LatentLibrary::load(&path)?) } else { None };
    Ok(default_latent(library.as_ref()))
}

/// True when a window can be opened (an X11 or Wayland display is set).
pub fn has_display() -> bool {
    ["DISPLAY", "WAYLAND_DISPLAY"].iter().any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}

/// What a caught panic said (its `&str` or `String` payload; empty otherwise).
pub fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| panic.downcast_ref::<String>().cloned()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_panics_message_is_read_from_either_payload() {
        let formatted = std::panic::catch_unwind(|| panic!("at step {}", 3)).unwrap_err();
        assert_eq!(super::panic_message(formatted.as_ref()), "at step 3");
        let plain = std::panic::catch_unwind(|| panic!("plain")).unwrap_err();
        assert_eq!(super::panic_message(plain.as_ref()), "plain");
    }
}
