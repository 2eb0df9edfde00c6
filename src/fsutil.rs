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

/// Where a relative `path` not found here is in the checkout ([`shipped`]'s lookup),
/// if it is there: for the error that names it (README's commands run from the
/// checkout, and its `assets/models/...` read relative to the current folder).
pub fn in_checkout(path: &Path) -> Option<PathBuf> {
    if path.is_absolute() || path.exists() {
        return None;
    }
    let there = shipped(path.to_str()?);
    (there != path && there.exists()).then_some(there)
}

/// `path` with `suffix` appended to its file name (`a.rrd` -> `a.rrd.partial`).
pub fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    path.with_file_name(name)
}

/// A file to be written must not be a folder's path, nor lie under a file (its folder
/// could not be made): said before the work that makes it, not when it is moved into
/// place after.
pub fn check_not_folder(path: &Path) -> Result<()> {
    if path.is_dir() {
        anyhow::bail!("{} is a folder: give the path of the file to write", path.display());
    }
    check_folder_can_be(path)
}

/// The folders above `path` are folders, or can be made: the nearest that exists is
/// a folder this process may write in (a sweep to a read-only folder had run whole,
/// then failed to write its CSV).
fn check_folder_can_be(path: &Path) -> Result<()> {
    let mut dirs = path.ancestors().skip(1).take_while(|d| !d.as_os_str().is_empty());
    let nearest = dirs.find(|d| d.exists());
    if let Some(file) = nearest.filter(|d| !d.is_dir()) {
        anyhow::bail!("{} cannot be written: {} is a file, not a folder", path.display(), file.display());
    }
    #[cfg(unix)]
    {
        use std::os::unix::ffi::OsStrExt;
        let dir = nearest.unwrap_or(Path::new("."));
        if let Ok(name) = std::ffi::CString::new(dir.as_os_str().as_bytes()) {
            // SAFETY: faccessat(2) reads the NUL-terminated path it is given. Asked for
            // the effective ids, which create the file.
            if unsafe { libc::faccessat(libc::AT_FDCWD, name.as_ptr(), libc::W_OK | libc::X_OK, libc::AT_EACCESS) } != 0 {
                anyhow::bail!("{} cannot be written: folder {} is not writable here ({})", path.display(), dir.display(), std::io::Error::last_os_error());
            }
        }
    }
    Ok(())
}

/// Bytes an unprivileged writer may still put on the filesystem holding `path` (or
/// its nearest folder that exists); `None` where that cannot be asked.
pub fn free_bytes(path: &Path) -> Option<u64> {
    #[cfg(unix)]
    {
        use std::os::unix::ffi::OsStrExt;
        let there = path.ancestors().find(|p| p.exists() && !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let name = std::ffi::CString::new(there.as_os_str().as_bytes()).ok()?;
        let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
        // SAFETY: a NUL-terminated path and a statvfs to fill, both live for the call.
        if unsafe { libc::statvfs(name.as_ptr(), &mut st) } != 0 {
            return None;
        }
        Some((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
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

/// How every Rerun recording file begins (rerun's `RRF2`, and the `RRF0`/`RRF1` of
/// earlier versions).
pub const RRD_MAGIC: &[u8] = b"RRF";

/// The first `n` bytes of `path` (fewer if it is shorter). Callers look at its kind
/// first: a FIFO's would wait for a writer.
pub fn read_head(path: &Path, n: usize) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut head = vec![];
    std::fs::File::open(path)?.take(n as u64).read_to_end(&mut head)?;
    Ok(head)
}

/// Whether a file beginning with `head` (its first [`RRD_MAGIC`] bytes) is a Rerun
/// recording's, or empty (one just made).
pub fn begins_as_recording(head: &[u8]) -> bool {
    head.is_empty() || head == RRD_MAGIC
}

/// A recording `record` or `dataset info --plot` is to write at `out`, checked as
/// [`check_not_others_recording`] and held for the run: `NAME.dldl-lock`, which an
/// evaluation or merge of that NAME holds too (it writes NAME.rrd beside its
/// NAME.json: a recording started while one ran ended beside its results, since each
/// checked the name only at its start).
pub fn hold_recording_name(flag: &str, out: &Path) -> Result<OutputLock> {
    check_not_others_recording(flag, out)?;
    OutputLock::take(&out.with_extension(""), NAME_LOCK_HOLDERS)
}

/// A recording `record` or `dataset info --plot` is to write at `out` must not be (or
/// pass for) another tool's: a training run's log (`NAME.train.rrd`), an
/// evaluation's (`NAME.rrd` beside its result `NAME.json`), there or not, or a file
/// that is no recording. Their own earlier recordings they may replace.
fn check_not_others_recording(flag: &str, out: &Path) -> Result<()> {
    let name = out.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    if name.ends_with(".train.rrd") {
        anyhow::bail!("{flag} {} is named as a training run's log is (`dldl train` writes NAME.train.rrd): give another name", out.display());
    }
    let result = out.with_extension("json");
    if json_with_keys(&result, &["entries", "robot"]) {
        anyhow::bail!("{flag} {} is the name of the evaluation {}'s recording: give another name", out.display(), result.display());
    }
    // Nor any file that is not a Rerun recording (a text file given `--out x.rrd`).
    // (Through a link to one, as the writer goes; a FIFO or device is not read.)
    if let Ok(meta) = std::fs::metadata(out) {
        if !meta.is_file() {
            anyhow::bail!("{flag} {} exists and is not a file: give another name", out.display());
        }
        let magic = read_head(out, RRD_MAGIC.len()).with_context(|| format!("{flag} {} exists and cannot be read to see what it is", out.display()))?;
        if !begins_as_recording(&magic) {
            anyhow::bail!("{flag} {} exists and is not a Rerun recording (it does not begin as an .rrd does): give another name", out.display());
        }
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

/// Whether another run holds `path` locked as [`lock_partial`] locks it (a `.partial`
/// being written): a reader then sees a file cut at its last chunk, which it would call
/// truncated or corrupt. Not opened as a FIFO waits, and a file that cannot be opened is
/// left for the reader to say.
pub fn held_by_another_run(path: &Path) -> bool {
    let Ok(file) = open_without_waiting(path) else { return false };
    matches!(file.try_lock_shared(), Err(std::fs::TryLockError::WouldBlock))
}

/// `path` opened to read, without waiting: opening a FIFO waits for a writer (a hang);
/// a regular file reads the same either way.
pub fn open_without_waiting(path: &Path) -> std::io::Result<std::fs::File> {
    let mut open = std::fs::OpenOptions::new();
    open.read(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::custom_flags(&mut open, libc::O_NONBLOCK);
    open.open(path)
}

/// FNV-1a (64 bit): a fingerprint that stays the same across builds and machines
/// (std's hasher may change between Rust releases). Not cryptographic: it catches
/// mistakes, as two files of one size with other contents.
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    pub fn eat(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }

    /// 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// A sink bytes are hashed into (`std::io::copy` feeds it a file in pieces).
impl std::io::Write for Fnv1a {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.eat(bytes);
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// [`Fnv1a`] of a file's contents, read in pieces (a model may be large), or why it
/// could not be read.
pub fn file_fingerprint(path: &Path) -> String {
    let mut h = Fnv1a::default();
    match std::fs::File::open(path).and_then(|mut f| std::io::copy(&mut f, &mut h)) {
        Ok(_) => h.hex(),
        Err(e) => format!("unreadable ({e})"),
    }
}

/// What an [`OutputLock`]'s file holds: a file at its name holding anything else is
/// not one of ours and is left alone (`--out Cargo` had deleted a `Cargo.lock`).
const LOCK_MARK: &[u8] = b"dldl output lock\n";

/// Who holds `NAME.dldl-lock` (in the refusal): the runs whose files share a NAME (an
/// evaluation's NAME.json and NAME.rrd, a merge's, a recording's NAME.rrd).
pub const NAME_LOCK_HOLDERS: &str = "evaluation, merge or recording";

/// One run's hold on the outputs it writes as `NAME.*` (`NAME.dldl-lock`, locked as
/// [`lock_partial`] locks): a second run given the same name is refused before its
/// work, not left to write its results over the first's, beside the first's other
/// files. Dropped, the lock file goes, and the folders made for it if nothing else was
/// written there; a killed run's is taken over by the next.
pub struct OutputLock {
    path: PathBuf,
    /// The folders made for it, deepest first.
    made: Vec<PathBuf>,
    _file: std::fs::File,
}

impl OutputLock {
    /// Takes `NAME.dldl-lock` for a run of `what` (in messages).
    pub fn take(name: &Path, what: &str) -> Result<Self> {
        use std::io::Write;
        let path = with_suffix(name, ".dldl-lock");
        // An empty one is a lock another run has just made and not yet marked. Read no
        // more than a mark's length, and never from what is not a plain file (a FIFO
        // there would hang the read).
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            let there = if meta.is_file() { read_head(&path, LOCK_MARK.len() + 1).ok() } else { None };
            if !there.is_some_and(|t| t.is_empty() || t == LOCK_MARK) {
                anyhow::bail!("{} is there and is not a dldl lock: give another --out", path.display());
            }
        }
        let made = path.ancestors().skip(1).take_while(|d| !d.as_os_str().is_empty() && !d.exists()).map(Path::to_path_buf).collect();
        create_parent(&path)?;
        let mut file = lock_partial(&path, what)?;
        file.set_len(0).and_then(|()| file.write_all(LOCK_MARK)).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(Self { path, made, _file: file })
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while still locked: a run waiting on this file finds it gone (its
        // lock is then on a name no longer there, and it opens the new one).
        let _ = std::fs::remove_file(&self.path);
        // Only empty ones: remove_dir refuses the others.
        for dir in &self.made {
            let _ = std::fs::remove_dir(dir);
        }
    }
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
    check_folder_can_be(path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(())
}

/// Writes `contents` to `path` through a temporary file and a rename, so a crash never
/// leaves half a file behind. A write that fails (a full disk) removes its temporary
/// file: left, it kept the disk full.
pub fn write_atomic(path: &Path, contents: impl AsRef<[u8]>) -> Result<()> {
    stage(path, contents)?.put_in_place()
}

/// `contents` written beside `path` (`path.tmp`), not yet in its place: for two files
/// that go together (a model and its library), each staged before either is moved.
/// Dropped unplaced, the temporary file goes.
pub struct Staged {
    /// None once put in place: the name is no longer this write's.
    tmp: Option<PathBuf>,
    path: PathBuf,
}

/// Stages `contents` for `path`; a write that fails (a full disk) removes its
/// temporary file: left, it kept the disk full.
pub fn stage(path: &Path, contents: impl AsRef<[u8]>) -> Result<Staged> {
    check_not_folder(path)?;
    let tmp = with_suffix(path, ".tmp");
    let staged = Staged { tmp: Some(tmp.clone()), path: path.to_path_buf() };
    std::fs::write(&tmp, contents).with_context(|| format!("cannot write {}", tmp.display()))?;
    Ok(staged)
}

impl Staged {
    /// Moves the staged file to its path.
    pub fn put_in_place(mut self) -> Result<()> {
        let tmp = self.tmp.take().expect("staged until put in place");
        let moved = std::fs::rename(&tmp, &self.path).with_context(|| format!("cannot move {} to {}", tmp.display(), self.path.display()));
        if moved.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        moved
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        // Not put in place: its temporary file goes. Once moved, the `.tmp` name may be
        // another write's, and is left alone.
        if let Some(tmp) = &self.tmp {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_hold_on_one_output_name_is_refused_and_a_dropped_one_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let name = dir.path().join("made/evals/run");
        let first = OutputLock::take(&name, "evaluation").unwrap();
        let e = format!("{:#}", OutputLock::take(&name, "evaluation").err().expect("a second hold"));
        assert!(e.contains("run.dldl-lock is being written by another evaluation"), "{e}");
        drop(first);
        assert!(!dir.path().join("made").exists(), "the lock file and the folders made for it are gone");
        // Taken again once free; a folder with a result in it stays.
        let again = OutputLock::take(&name, "evaluation").unwrap();
        std::fs::write(with_suffix(&name, ".json"), "{}").unwrap();
        drop(again);
        assert!(with_suffix(&name, ".json").exists() && !with_suffix(&name, ".dldl-lock").exists());
        // A killed run's lock is taken over; a file there that is not a lock is kept.
        std::fs::write(with_suffix(&name, ".dldl-lock"), LOCK_MARK).unwrap();
        drop(OutputLock::take(&name, "evaluation").unwrap());
        let other = dir.path().join("Cargo");
        std::fs::write(with_suffix(&other, ".dldl-lock"), "[[package]]").unwrap();
        let e = format!("{:#}", OutputLock::take(&other, "evaluation").err().expect("not a lock"));
        assert!(e.contains("is not a dldl lock"), "{e}");
        assert_eq!(std::fs::read_to_string(with_suffix(&other, ".dldl-lock")).unwrap(), "[[package]]");
        // Nor is a FIFO there read (the read would wait for a writer for ever).
        #[cfg(unix)]
        {
            let fifo = dir.path().join("pipe");
            let c = std::ffi::CString::new(with_suffix(&fifo, ".dldl-lock").to_str().unwrap()).unwrap();
            assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
            let e = format!("{:#}", OutputLock::take(&fifo, "evaluation").err().expect("not a lock"));
            assert!(e.contains("is not a dldl lock"), "{e}");
        }
    }

    #[test]
    fn a_failed_atomic_write_keeps_the_old_file_and_leaves_no_temporary_one() {
        // A full disk: Linux's /dev/full takes no byte.
        #[cfg(target_os = "linux")]
        {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("ck.safetensors");
            std::fs::write(&path, "old").unwrap();
            std::os::unix::fs::symlink("/dev/full", with_suffix(&path, ".tmp")).unwrap();
            let e = format!("{:#}", write_atomic(&path, "new").unwrap_err());
            assert!(e.contains("cannot write") && e.contains("ck.safetensors.tmp"), "{e}");
            assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
            assert!(std::fs::symlink_metadata(with_suffix(&path, ".tmp")).is_err(), "the temporary file is left");
        }
    }

    #[test]
    fn a_file_in_the_way_of_an_outputs_folder_is_said_before_the_work() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("data.mcap");
        std::fs::write(&file, "x").unwrap();
        let e = format!("{:#}", check_not_folder(&file.join("deeper/out.json")).unwrap_err());
        assert!(e.contains("data.mcap is a file, not a folder"), "{e}");
        check_not_folder(&dir.path().join("new/deeper/out.json")).unwrap();
    }
}
