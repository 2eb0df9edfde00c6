//! Where recordings go and how they are written: opening a stream to a file or a
//! viewer, the `.partial` each file is written as (locked against a second writer),
//! flushing (regularly, and watched for a writer that is held), closing and moving
//! into place.

use std::path::Path;

use anyhow::{Context, Result};
use rerun::{RecordingStream, RecordingStreamBuilder};

use super::{blueprint, rrd_file, send_layout, Layout, APP_ID};

/// Where a recording goes.
#[derive(Clone, Debug, PartialEq)]
pub enum Sink {
    File(std::path::PathBuf),
    /// Start a `rerun` viewer (must be on PATH) and stream to it.
    Spawn,
    /// Stream to a running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

/// A recording laid out as a walking one, its camera the viewer's choice.
pub fn open(sink: &Sink, recording_name: &str) -> Result<RecordingStream> {
    open_with(sink, recording_name, blueprint(None, true))
}

/// [`open`] with another default layout.
pub fn open_with(sink: &Sink, recording_name: &str, layout: impl Into<Layout>) -> Result<RecordingStream> {
    let rec = open_bare(sink, recording_name)?;
    send_layout(&rec, layout.into())?;
    Ok(rec)
}

/// A stream to `sink`, no blueprint sent yet.
fn open_bare(sink: &Sink, recording_name: &str) -> Result<RecordingStream> {
    check_logging_on()?;
    let b = RecordingStreamBuilder::new(APP_ID).recording_name(recording_name);
    Ok(match sink {
        Sink::File(path) => {
            crate::fsutil::check_not_folder(path)?;
            crate::fsutil::create_parent(path)?;
            let partial = partial_path(path);
            claim(&partial)?;
            let (rec, status) = at_background_priority(|| stream_to_file(b, &partial)).inspect_err(|_| release(&partial))?;
            watch_claim(&partial, status);
            rec
        }
        Sink::Spawn => b.spawn().context("cannot spawn a Rerun viewer (is `rerun` on PATH?)")?,
        Sink::Connect(addr) => {
            check_listening(addr)?;
            b.connect_grpc_opts(addr.clone()).with_context(|| format!("cannot connect to viewer at {addr}"))?
        }
    })
}

/// A stream written to `partial` by our [`rrd_file::RrdFile`] (rerun's `FileSink`
/// does not say when it fails), and what happens to that writing.
fn stream_to_file(b: RecordingStreamBuilder, partial: &Path) -> Result<(RecordingStream, std::sync::Arc<rrd_file::WriteStatus>)> {
    let sink = rrd_file::RrdFile::create(partial)?;
    let status = sink.status();
    let (_, store_info, properties, batcher_config, batcher_hooks, _) = b.into_args();
    let rec = RecordingStream::new(store_info, properties, batcher_config, batcher_hooks, Box::new(sink)).with_context(|| format!("cannot write recording {}", partial.display()))?;
    Ok((rec, status))
}

/// rerun's `RERUN` environment variable (`off`, `0`, `false`) makes every stream a
/// disabled one that takes everything and keeps nothing: an empty file, a blank
/// viewer. Said instead.
pub fn check_logging_on() -> Result<()> {
    if !rerun::decide_logging_enabled(true) {
        anyhow::bail!("rerun's logging is off in this environment (RERUN={}): nothing would be recorded or shown; unset RERUN", std::env::var("RERUN").unwrap_or_default());
    }
    Ok(())
}

/// Runs `f` on a thread at background priority (nice 10), so the threads it starts
/// inherit it: rerun's chunk batcher and sending thread and our file writer, which
/// encode and write a recording while the simulation runs. On a machine with few
/// cores the scheduler then gives the simulation's thread precedence over them.
pub(super) fn at_background_priority<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| {
        s.spawn(|| {
            lower_this_threads_priority();
            f()
        })
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    })
}

/// Nice 10 for the calling thread (Linux keeps the nice value per thread). Failing
/// leaves the priority as it was: it only changes who waits when cores are short.
pub fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain system calls on the calling thread's own id.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 10);
    }
}

/// Where a recording is written until it is complete: `NAME.rrd.partial`, renamed
/// to `NAME.rrd` at the end, so a failed run never replaces an earlier recording
/// (and a killed one leaves a readable `.partial`, flushed every simulated second).
pub fn partial_path(path: &Path) -> std::path::PathBuf {
    crate::fsutil::with_suffix(path, ".partial")
}

/// A recording written to `NAME.rrd.partial` and moved to `NAME.rrd` by
/// [`FileLog::finish`] (training curves, evaluation results).
pub struct FileLog {
    pub rec: RecordingStream,
    partial: std::path::PathBuf,
    out: std::path::PathBuf,
}

impl FileLog {
    pub fn create(out: &Path, title: &str, layout: impl Into<Layout>) -> Result<Self> {
        let rec = open_with(&Sink::File(out.to_path_buf()), title, layout)?;
        Ok(Self { rec, partial: partial_path(out), out: out.to_path_buf() })
    }

    /// Where the recording ends up.
    pub fn path(&self) -> &Path {
        &self.out
    }

    /// Writes out everything logged so far (the `.partial` stays readable if the
    /// process dies after this).
    pub fn flush(&self) -> Result<()> {
        flush_file(&self.rec, &self.partial, FLUSH_STALL_TIMEOUT)
    }

    /// [`flush_regularly`] of this file, to run on another thread (the stream is shared,
    /// not moved).
    pub fn flusher(&self) -> impl FnOnce() -> Result<()> + Send + 'static {
        let (rec, sink) = (self.rec.clone(), Sink::File(self.out.clone()));
        move || flush_regularly(&rec, &sink)
    }

    /// Where it is written until it is finished.
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// Gives up a recording whose writer is not held: stopped at an error (its stream's
    /// close then writes nothing), or held with a handle already forgotten by the flush
    /// that found it ([`flush_or_give_up`]). The stream closed, the file left as its
    /// `.partial`, its lock let go.
    pub fn give_up(self) {
        drop(self.rec);
        release(&self.partial);
    }

    /// Gives up a recording whose writer may be held ([`WriteWatch`]) or is still
    /// writing: left as its `.partial`, its lock let go, its stream not waited for
    /// (dropping its last handle would join the writer's thread).
    pub fn abandon(self) {
        std::mem::forget(self.rec);
        release(&self.partial);
    }

    /// Flushes and moves the recording into place.
    pub fn finish(self) -> Result<()> {
        self.finish_within(FLUSH_STALL_TIMEOUT)
    }

    /// Drops a recording that has nothing worth keeping (a run that failed before its
    /// first row): its `.partial` removed, its lock let go.
    pub fn discard(self) {
        drop(self.rec);
        let _ = std::fs::remove_file(&self.partial);
        release(&self.partial);
    }

    /// [`Self::finish`], giving up after `stall` with no progress. A recording that
    /// cannot be flushed stays the `.partial` it is, and lets its lock go now rather
    /// than at exit (the lab's next recording takes another name, since this
    /// `.partial` is there; a later `--out` of this name may empty it).
    fn finish_within(self, stall: std::time::Duration) -> Result<()> {
        if let Err(e) = flush_file(&self.rec, &self.partial, stall) {
            self.give_up();
            return Err(e);
        }
        close_file(self.rec, &self.out)
    }
}

/// Closes a file recording (dropping the stream writes the footer) and moves its
/// `.partial` to `path`.
pub fn close_file(rec: RecordingStream, path: &Path) -> Result<()> {
    close_file_as(rec, path, path)
}

/// [`close_file`], the recording meant for `path` moved to `to` instead.
/// A recording whose writing failed (its footer included) is not moved: it stays the
/// `.partial` it is, readable up to the error.
pub fn close_file_as(rec: RecordingStream, path: &Path, to: &Path) -> Result<()> {
    drop(rec);
    let partial = partial_path(path);
    let moved = match write_error(&partial) {
        Some(e) => Err(anyhow::anyhow!("{e}; the recording is left as {}, readable up to there", partial.display())),
        None => std::fs::rename(&partial, to).with_context(|| format!("cannot move {} to {}", partial.display(), to.display())),
    };
    release(&partial);
    moved
}

/// Where a run cut short by Ctrl-C puts its recording meant for `path`: `path` itself,
/// unless a recording is there already (an earlier run's, which the cut run must not
/// replace); then the first of `NAME.interrupted.rrd`, `NAME.interrupted-2.rrd`, ...
/// that is free.
pub fn interrupted_path(path: &Path) -> std::path::PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    unused_recording_path(path.parent().unwrap_or(Path::new("")), &format!("{stem}.interrupted"))
}

/// `dir/STEM.rrd`, or `STEM-2.rrd`, `STEM-3.rrd`, ...: the first no recording has (nor
/// a `.partial` of one), so a recording started within the same stamp as another
/// never replaces it.
pub fn unused_recording_path(dir: &Path, stem: &str) -> std::path::PathBuf {
    (1..)
        .map(|k| dir.join(if k == 1 { format!("{stem}.rrd") } else { format!("{stem}-{k}.rrd") }))
        .find(|p| !p.exists() && !partial_path(p).exists())
        .expect("an unbounded range of names")
}

/// The `.partial`s this process writes, each held with an exclusive lock (`flock`):
/// two runs given one `--out` would otherwise write into one file, each truncating
/// the other's stream. The lock goes with the process, so a killed run's file is
/// taken over by the next.
/// Beside each lock, its writer's status once the file is being written.
static WRITING: std::sync::Mutex<std::collections::BTreeMap<std::path::PathBuf, Claim>> = std::sync::Mutex::new(std::collections::BTreeMap::new());

struct Claim {
    _lock: std::fs::File,
    status: Option<std::sync::Arc<rrd_file::WriteStatus>>,
}

fn writing() -> std::sync::MutexGuard<'static, std::collections::BTreeMap<std::path::PathBuf, Claim>> {
    WRITING.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Locks `partial` for this run, or says who holds it. What is there already is taken
/// over (and emptied) only if it is a recording's, as a killed run leaves one: a link
/// or another file at that name was written through.
fn claim(partial: &Path) -> Result<()> {
    if let Ok(meta) = std::fs::symlink_metadata(partial) {
        use crate::fsutil::{begins_as_recording, read_head, RRD_MAGIC};
        let ours = meta.is_file() && read_head(partial, RRD_MAGIC.len()).is_ok_and(|head| begins_as_recording(&head));
        if !ours {
            anyhow::bail!("{} is there and is not a recording being written (a link, or another file): remove it or choose another name", partial.display());
        }
    }
    let file = crate::fsutil::lock_partial(partial, "recording")?;
    writing().insert(partial.to_path_buf(), Claim { _lock: file, status: None });
    Ok(())
}

/// Keeps the status of the writing of `partial` (claimed) beside its lock.
fn watch_claim(partial: &Path, status: std::sync::Arc<rrd_file::WriteStatus>) {
    if let Some(c) = writing().get_mut(partial) {
        c.status = Some(status);
    }
}

/// What happens to the writing of `partial`, a recording this process writes.
fn write_status(partial: &Path) -> Option<std::sync::Arc<rrd_file::WriteStatus>> {
    writing().get(partial).and_then(|c| c.status.clone())
}

/// Why the writing of `partial`, a recording this process writes, failed, if it did.
pub fn write_error(partial: &Path) -> Option<String> {
    write_status(partial).and_then(|s| s.error().map(str::to_string))
}

/// Lets `partial` go (after it was moved into place, or given up).
pub(super) fn release(partial: &Path) {
    writing().remove(partial);
}

/// Fails fast when nothing listens at a viewer URL (the SDK would retry forever).
fn check_listening(url: &str) -> Result<()> {
    use std::net::ToSocketAddrs;
    let rest = url.split_once("://").map(|(_, r)| r).unwrap_or(url);
    let hostport = rest.split('/').next().unwrap_or(rest);
    let addrs: Vec<_> = hostport
        .to_socket_addrs()
        .with_context(|| format!("viewer address '{url}' has no host:port (e.g. rerun+http://127.0.0.1:9876/proxy)"))?
        .collect();
    for a in &addrs {
        if std::net::TcpStream::connect_timeout(a, std::time::Duration::from_secs(2)).is_ok() {
            return Ok(());
        }
    }
    anyhow::bail!("no Rerun viewer is listening at {url} (start one with `rerun --port PORT`, the viewer of `pip install rerun-sdk==0.36.3`)")
}

/// The flush a long recording makes once per simulated second, so a killed run
/// leaves a readable file: a file's is started and not waited for (waiting for rerun's
/// writer cost the loop ~20 ms a time on a 2-core VM, `dldl bench lab --record`); a
/// viewer's is [`flush`].
pub fn flush_regularly(rec: &RecordingStream, sink: &Sink) -> Result<()> {
    match sink {
        Sink::File(path) => {
            // A flush not waited for says nothing itself: the writer's error, and a
            // disk about to fill, are asked here.
            let partial = partial_path(path);
            if let Some(e) = write_error(&partial) {
                anyhow::bail!("{e}");
            }
            if let Some(free) = crate::fsutil::free_bytes(&partial).filter(|f| *f < DISK_FULL_BELOW) {
                anyhow::bail!("cannot write recording {}: its disk is full ({free} bytes free)", partial.display());
            }
            rec.flush_async().with_context(|| format!("cannot write recording {}", path.display()))
        }
        Sink::Spawn | Sink::Connect(_) => flush(rec, sink),
    }
}

/// Flushes a stream: blocking for a file; for a viewer at most a few seconds, so a
/// viewer that isn't there is an error instead of a hang.
pub fn flush(rec: &RecordingStream, sink: &Sink) -> Result<()> {
    match sink {
        Sink::File(path) => flush_file(rec, &partial_path(path), FLUSH_STALL_TIMEOUT),
        Sink::Spawn | Sink::Connect(_) => rec
            .flush_with_timeout(std::time::Duration::from_secs(5))
            .with_context(|| format!("the Rerun viewer ({sink:?}) did not take the data within 5 s; is it running?")),
    }
}

/// How long a flush may go without progress before it counts as stuck: a writer that
/// fails says so at once ([`rrd_file`]), but one held inside a write (a network disk
/// that stopped answering) holds every flush behind it. A 300 s `dldl record` wrote
/// its 20 MB in 6 s here, so a minute with the file not growing is no slow disk.
pub const FLUSH_STALL_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);

/// Flushes a file recording written to `partial`: [`flush_or_give_up`] watching it grow.
fn flush_file(rec: &RecordingStream, partial: &Path, stall: std::time::Duration) -> Result<()> {
    flush_or_give_up(rec, &format!("recording {}", partial.display()), Some(partial), stall)
}

/// Flushes `rec` (`what` in errors), waiting as long as `file` (if any) keeps
/// growing, and giving up once it counts as stuck ([`WriteWatch`]).
pub fn flush_or_give_up(rec: &RecordingStream, what: &str, file: Option<&Path>, stall: std::time::Duration) -> Result<()> {
    let mut watch = file.map(|f| WriteWatch::new(f, stall));
    let since = std::time::Instant::now();
    loop {
        match rec.flush_with_timeout(stall.min(std::time::Duration::from_secs(1))) {
            Ok(()) => return Ok(()),
            Err(rerun::sink::SinkFlushError::Timeout) => {
                let why = match &mut watch {
                    Some(w) => w.stuck(),
                    None => (since.elapsed() >= stall).then(|| format!("it made no progress for {} s", stall.as_secs_f64())),
                };
                if let Some(why) = why {
                    // The stream's sending thread waits on for ever, and dropping the
                    // stream's last handle would join it: this one is never dropped.
                    std::mem::forget(rec.clone());
                    anyhow::bail!("cannot write {what}: {why}");
                }
            }
            Err(e) => match file.and_then(write_error) {
                // The writer's own error names the file.
                Some(why) => anyhow::bail!("{why}"),
                None => return Err(e).with_context(|| format!("cannot write {what}")),
            },
        }
    }
}

/// Below this many bytes free, a file recording's disk counts as full: its regular
/// flush is an error ([`flush_regularly`]), before its writes fail and the disk has
/// no room left for anything else.
pub const DISK_FULL_BELOW: u64 = 1 << 20;

/// Watches a recording being written, for a writer held inside a write: every flush
/// then waits behind it, and so would a thread that flushes, for as long as it is held.
pub struct WriteWatch {
    file: std::path::PathBuf,
    stall: std::time::Duration,
    last: Option<u64>,
    since: std::time::Instant,
    /// Its writer's, when this process writes it: where the hold is.
    status: Option<std::sync::Arc<rrd_file::WriteStatus>>,
}

impl WriteWatch {
    pub fn new(file: &Path, stall: std::time::Duration) -> Self {
        let mut w = Self { file: file.to_path_buf(), stall, last: None, since: std::time::Instant::now(), status: write_status(file) };
        w.last = w.size();
        w
    }

    fn size(&self) -> Option<u64> {
        std::fs::metadata(&self.file).ok().map(|m| m.len())
    }

    /// Why the writing counts as stopped, looked at now: the file has not grown for
    /// `stall`, and where the hold is, when its writer is known: inside its write, or
    /// before the file (the writer waiting for bytes). A write that fails is no stop:
    /// the flush says it at once.
    pub fn stuck(&mut self) -> Option<String> {
        let now = self.size();
        if now != self.last {
            (self.last, self.since) = (now, std::time::Instant::now());
            return None;
        }
        if self.since.elapsed() < self.stall {
            return None;
        }
        let stall = self.stall.as_secs_f64();
        if let Some(e) = self.status.as_ref().and_then(|s| s.error()) {
            return Some(format!("it took no bytes for {stall} s, its writer stopped ({e})"));
        }
        Some(match self.status.as_ref().map(|s| s.in_write_for()) {
            Some(Some(held)) => format!("it took no bytes for {stall} s, its writer inside one write for {:.1} s (a disk that stopped answering?)", held.as_secs_f64()),
            Some(None) => format!("it took no bytes for {stall} s while its writer waited for them: what held them was before the file (the viewer's stream?)"),
            None => format!("its writer made no progress for {stall} s (held inside a write?)"),
        })
    }
}

/// True if `path` ends in `.rrd`.
pub fn is_rrd(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "rrd")
}

/// The nice value of each of this process's threads named `name` (Linux /proc), for tests.
#[cfg(all(test, target_os = "linux"))]
pub(crate) fn nice_of_threads(name: &str) -> Vec<i64> {
    let mut nice = vec![];
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim() != name {
            continue;
        }
        // A thread of another test may end between the listing and this read.
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else { continue };
        // Fields after the parenthesised command; nice is field 19 of stat(5).
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        nice.push(rest.split(' ').nth(16).unwrap().parse().unwrap());
    }
    nice
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording that grows is not stuck; one that stops is, once it has not grown
    /// for the stall (its disk here is not full).
    #[test]
    fn a_write_watch_counts_a_file_stuck_only_once_it_stops_growing_for_the_stall() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.rrd.partial");
        let mut f = std::fs::File::create(&path).unwrap();
        assert!(crate::fsutil::free_bytes(&path).is_some_and(|b| b >= super::DISK_FULL_BELOW), "this test's disk has room");
        let mut w = super::WriteWatch::new(&path, std::time::Duration::from_millis(500));
        f.write_all(b"RRF2").unwrap();
        assert_eq!(w.stuck(), None, "it grew");
        assert_eq!(w.stuck(), None, "not grown, within the stall");
        std::thread::sleep(std::time::Duration::from_millis(600));
        assert!(w.stuck().is_some_and(|why| why.contains("made no progress for 0.5 s")));
        f.write_all(b"more").unwrap();
        assert_eq!(w.stuck(), None, "it grew again");
        // A folder that does not exist yet is asked of its nearest that does.
        assert!(crate::fsutil::free_bytes(&dir.path().join("a/b/c")).is_some());
    }

    /// A watched recording that takes no bytes for the stall says where the hold is:
    /// its writer inside one write, or waiting for bytes (the hold before the file).
    #[test]
    fn a_write_watch_says_whether_the_writer_is_held_inside_a_write() {
        /// Once armed, holds each write until `open` goes.
        struct Gate(std::sync::Arc<std::sync::atomic::AtomicBool>, std::sync::mpsc::Receiver<()>);
        impl std::io::Write for Gate {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                if self.0.load(std::sync::atomic::Ordering::SeqCst) {
                    let _ = self.1.recv();
                }
                Ok(buf.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let stall = std::time::Duration::from_millis(300);
        let look = |partial: &Path| {
            let mut w = WriteWatch::new(partial, stall);
            std::thread::sleep(stall + std::time::Duration::from_millis(100));
            w.stuck().unwrap_or_default()
        };
        for held in [false, true] {
            let partial = dir.path().join(format!("{held}.rrd.partial"));
            claim(&partial).unwrap();
            let (open, gate) = std::sync::mpsc::channel();
            let armed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let sink = at_background_priority(|| rrd_file::RrdFile::to(Gate(armed.clone(), gate), &partial)).unwrap();
            watch_claim(&partial, sink.status());
            let sinks: Vec<Box<dyn rerun::sink::LogSink>> = vec![Box::new(sink)];
            let rec = RecordingStreamBuilder::new(APP_ID).set_sinks(sinks).unwrap();
            // What the stream sends first is written, the gate open.
            rec.flush_blocking().unwrap();
            armed.store(held, std::sync::atomic::Ordering::SeqCst);
            if held {
                rec.log("x", &rerun::Points2D::new([[0.0, 0.0]])).unwrap();
                rec.flush_async().unwrap();
                // The writer (at nice 10) in its write, on a loaded machine too.
                let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
                while write_status(&partial).unwrap().in_write_for().is_none() && std::time::Instant::now() < deadline {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
            }
            let why = look(&partial);
            // Opened before any assert: the stream's drop waits for the writer.
            drop(open);
            drop(rec);
            release(&partial);
            let want = if held { "its writer inside one write for" } else { "while its writer waited for them" };
            assert!(why.contains("took no bytes for 0.3 s") && why.contains(want), "held {held}: {why}");
        }
    }

    #[test]
    fn a_recording_name_in_use_gets_the_next_number() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        assert_eq!(super::unused_recording_path(d, "lab-g1-open-7"), d.join("lab-g1-open-7.rrd"));
        std::fs::write(d.join("lab-g1-open-7.rrd"), b"").unwrap();
        assert_eq!(super::unused_recording_path(d, "lab-g1-open-7"), d.join("lab-g1-open-7-2.rrd"));
        std::fs::write(d.join("lab-g1-open-7-2.rrd.partial"), b"").unwrap();
        assert_eq!(super::unused_recording_path(d, "lab-g1-open-7"), d.join("lab-g1-open-7-3.rrd"), "one being written counts");
    }

    /// A stream holding one logged row whose sink never answers a flush, as a writer
    /// held inside a write (and rerun's own, stopped by a write error).
    fn stuck_stream() -> RecordingStream {
        struct Stuck;
        impl rerun::sink::LogSink for Stuck {
            fn send(&self, _: rerun::log::LogMsg) {}
            fn flush_blocking(&self, _: std::time::Duration) -> Result<(), rerun::sink::SinkFlushError> {
                loop {
                    std::thread::sleep(std::time::Duration::from_secs(3600));
                }
            }
        }
        let sinks: Vec<Box<dyn rerun::sink::LogSink>> = vec![Box::new(Stuck)];
        let rec = RecordingStreamBuilder::new(APP_ID).set_sinks(sinks).unwrap();
        rec.log("x", &rerun::Points2D::new([[0.0, 0.0]])).unwrap();
        rec
    }

    /// A flush that nothing answers (a writer held inside a write) is
    /// an error naming the file after the timeout, and the stream can then be dropped
    /// without joining its stuck sending thread.
    #[test]
    fn a_flush_that_never_finishes_is_an_error_not_a_hang() {
        let rec = stuck_stream();
        let partial = Path::new("out.rrd.partial");
        let err = flush_file(&rec, partial, std::time::Duration::from_millis(200)).unwrap_err();
        assert!(format!("{err:#}").contains("cannot write recording out.rrd.partial: its writer made no progress for 0.2 s"), "{err:#}");
        drop(rec);
    }

    /// A file recording that cannot be flushed is an error, and its `.partial` is
    /// free to be written again at once (its lock was let go).
    #[test]
    fn a_recording_that_cannot_be_finished_lets_its_partial_go() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("r.rrd");
        let partial = partial_path(&out);
        claim(&partial).unwrap();
        let log = FileLog { rec: stuck_stream(), partial: partial.clone(), out: out.clone() };
        let err = log.finish_within(std::time::Duration::from_millis(200)).unwrap_err();
        assert!(format!("{err:#}").contains("made no progress"), "{err:#}");
        assert!(partial.exists() && !out.exists(), "the recording stays the .partial it is");
        let again = open(&Sink::File(out.clone()), "again").unwrap();
        close_file(again, &out).unwrap();
        assert!(out.exists());
    }

    /// A file recording's writer thread runs below the caller's priority, and the
    /// caller's own priority is untouched.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_recordings_writer_thread_runs_at_background_priority() {
        let dir = tempfile::tempdir().unwrap();
        let before = unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) };
        let rec = open(&Sink::File(dir.path().join("t.rrd")), "priority").unwrap();
        // The thread names itself once it first runs, which at nice 10 on a busy
        // machine may be a while.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let writers = loop {
            let w = nice_of_threads("rrd_writer");
            if !w.is_empty() || std::time::Instant::now() > deadline {
                break w;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        assert!(!writers.is_empty(), "the recording's writer thread was found");
        assert!(writers.iter().all(|&n| n >= 10), "writer nice values {writers:?}");
        assert_eq!(unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) }, before);
        rec.flush_blocking().unwrap();
    }

    #[test]
    fn a_recording_path_being_written_is_refused_until_it_is_closed() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("r.rrd");
        let sink = Sink::File(out.clone());
        let first = open(&sink, "first").unwrap();
        let e = format!("{:#}", open(&sink, "second").unwrap_err());
        assert!(e.contains("r.rrd.partial is being written by another recording"), "{e}");
        close_file(first, &out).unwrap();
        let again = open(&sink, "again").unwrap();
        close_file(again, &out).unwrap();
        assert!(out.exists());
    }

    /// A `.partial` a killed run left (a recording's, or empty) is taken over; a link or
    /// another file at that name is refused and left as it is (it was written through).
    #[test]
    fn only_a_recordings_partial_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let notes = dir.path().join("notes.txt");
        std::fs::write(&notes, b"precious").unwrap();
        let linked = dir.path().join("l.rrd");
        std::os::unix::fs::symlink(&notes, partial_path(&linked)).unwrap();
        let text = dir.path().join("t.rrd");
        std::fs::write(partial_path(&text), b"notes").unwrap();
        for out in [&linked, &text] {
            let e = format!("{:#}", open(&Sink::File(out.clone()), "refused").unwrap_err());
            assert!(e.contains(".rrd.partial is there and is not a recording being written"), "{e}");
        }
        assert_eq!(std::fs::read(&notes).unwrap(), b"precious");
        assert_eq!(std::fs::read(partial_path(&text)).unwrap(), b"notes");
        let killed = dir.path().join("k.rrd");
        std::fs::write(partial_path(&killed), b"RRF2 and the rest of a killed run's").unwrap();
        let rec = open(&Sink::File(killed.clone()), "taken over").unwrap();
        close_file(rec, &killed).unwrap();
        assert!(killed.exists() && !partial_path(&killed).exists());
    }
}
