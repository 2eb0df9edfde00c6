//! File-writing helpers shared by every stage that writes: nothing half-written replaces a file.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// A shipped file or folder (`robots`, `assets/...`) by its path in the checkout: under
/// `DLDL_HOME` when set, else under the current directory when it has one (a checkout
/// other than the one the binary was built from, e.g. a copied binary or a shared
/// target dir), else under the checkout the binary was built from.
pub fn shipped(rel: &str) -> PathBuf {
    if let Some(home) = std::env::var_os("DLDL_HOME") {
        return PathBuf::from(home).join(rel);
    }
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// `path` with `suffix` appended to its file name (`a.rrd` -> `a.rrd.partial`).
pub fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    path.with_file_name(name)
}

/// A file to be written must not be a folder's path: said before the work that makes
/// it, not when it is moved into place after.
pub fn check_not_folder(path: &Path) -> Result<()> {
    if path.is_dir() {
        anyhow::bail!("{} is a folder: give the path of the file to write", path.display());
    }
    Ok(())
}

/// An output path given as `flag` must end in `.ext` and must not be one of the
/// command's `inputs` (writing it would replace what is being read).
pub fn check_output(flag: &str, out: &Path, ext: &str, inputs: &[&Path]) -> Result<()> {
    check_not_folder(out)?;
    if out.extension().is_none_or(|e| e != ext) {
        anyhow::bail!("{flag} {} should end in .{ext}", out.display());
    }
    check_not_input(flag, out, inputs)
}

/// Whether `a` and `b` name one file that exists (however each is spelled).
pub fn same_file(a: &Path, b: &Path) -> bool {
    matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y)
}

/// Whether `path` holds a JSON object with every one of `keys`: an existing output a
/// command may write over is one it wrote (of any version, or with bad values).
pub fn json_with_keys(path: &Path, keys: &[&str]) -> bool {
    let Ok(text) = std::fs::read_to_string(path) else { return false };
    serde_json::from_str::<serde_json::Value>(&text).is_ok_and(|v| keys.iter().all(|k| v.get(k).is_some()))
}

/// A recording `record` or `dataset info --plot` is to write at `out` must not be (or
/// pass for) another tool's: a training run's log (`NAME.train.rrd`) or an
/// evaluation's (`NAME.rrd` beside its result `NAME.json`), there or not. Their own
/// earlier recordings they may replace.
pub fn check_not_others_recording(flag: &str, out: &Path) -> Result<()> {
    let name = out.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    if name.ends_with(".train.rrd") {
        anyhow::bail!("{flag} {} is named as a training run's log is (`dldl train` writes NAME.train.rrd): give another name", out.display());
    }
    let result = out.with_extension("json");
    if json_with_keys(&result, &["entries", "robot"]) {
        anyhow::bail!("{flag} {} is the name of the evaluation {}'s recording: give another name", out.display(), result.display());
    }
    Ok(())
}

/// An output file must not be one of the command's `inputs`: writing it would replace
/// what is being read.
pub fn check_not_input(flag: &str, out: &Path, inputs: &[&Path]) -> Result<()> {
    if let Some(input) = inputs.iter().find(|i| same_file(out, i)) {
        anyhow::bail!("{flag} {} is the input {}; writing it would replace what is being read", out.display(), input.display());
    }
    Ok(())
}

/// Opens `partial` (not emptied) locked (`flock`) for this process, or says another
/// `what` holds it: two runs given one output would otherwise write into one file.
/// The lock goes with the process, so a killed run's file is taken over by the next.
pub fn lock_partial(partial: &Path, what: &str) -> Result<std::fs::File> {
    for _ in 0..3 {
        let file = std::fs::OpenOptions::new().write(true).create(true).truncate(false).open(partial).with_context(|| format!("cannot write {}", partial.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => anyhow::bail!("{} is being written by another {what} (the same output path); wait for it or choose another", partial.display()),
            Err(std::fs::TryLockError::Error(e)) => return Err(e).with_context(|| format!("cannot lock {}", partial.display())),
        }
        // The file opened may be one another run moved into place just before its lock
        // went: the name must still be this file.
        if still_named(&file, partial) {
            return Ok(file);
        }
    }
    anyhow::bail!("{} kept being replaced while it was being locked", partial.display())
}

#[cfg(unix)]
fn still_named(file: &std::fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    matches!((file.metadata(), std::fs::metadata(path)), (Ok(a), Ok(b)) if (a.dev(), a.ino()) == (b.dev(), b.ino()))
}

#[cfg(not(unix))]
fn still_named(_: &std::fs::File, _: &Path) -> bool {
    true
}

/// Creates the folder `path` will be written into, if it has one.
pub fn create_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(())
}

/// Writes `contents` to `path` through a temporary file and a rename, so a crash never
/// leaves half a file behind.
pub fn write_atomic(path: &Path, contents: impl AsRef<[u8]>) -> Result<()> {
    check_not_folder(path)?;
    let tmp = with_suffix(path, ".tmp");
    std::fs::write(&tmp, contents).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}
