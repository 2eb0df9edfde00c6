//! A recording's file writer that says when it fails: rerun's own encoder, on a
//! thread of its own as rerun's `FileSink` runs it, its first write error kept.
//!
//! rerun 0.36's `FileSink` logs a write error (a full disk, a file-size limit) and its
//! thread ends, while the sink goes on taking rows. A flush queued behind the error is
//! never answered (the queued command, holding the flush's reply channel, stays in the
//! channel while the sink holds its sender), so a blocking flush waited for ever, and
//! one not waited for said nothing: the lab "recorded" into a stopped writer, and only
//! a 60 s stall rule ([`super::WriteWatch`]) could tell. This writer keeps answering:
//! after an error every flush is that error, at once, and the rows are dropped.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rerun::external::re_build_info::CrateVersion;
use rerun::external::re_log_encoding::{EncodeError, Encoder, EncodingOptions};
use rerun::log::LogMsg;
use rerun::sink::{LogSink, SinkFlushError};

/// Messages queued for the writer thread before `send` waits (rerun's `FileSink` holds
/// as many).
const QUEUE: usize = 1024;

/// What happened to a file's writing, shared by the writer and whoever watches it.
#[derive(Debug)]
pub struct WriteStatus {
    path: PathBuf,
    error: OnceLock<String>,
    /// When the write under way (to the file: a message, a flush, the footer) began.
    writing_since: std::sync::Mutex<Option<Instant>>,
}

impl WriteStatus {
    /// Why the file stopped being written (the first error), if it did.
    pub fn error(&self) -> Option<&str> {
        self.error.get().map(String::as_str)
    }

    /// How long the writer has been inside its write under way; None while it waits
    /// for something to write.
    pub fn in_write_for(&self) -> Option<Duration> {
        self.writing_since.lock().unwrap_or_else(std::sync::PoisonError::into_inner).map(|t| t.elapsed())
    }

    /// `f`, a write to the file, marked as under way while it runs; a panic in it is
    /// its error (unwinding, the encoder's drop would write its footer again).
    fn writing<T>(&self, f: impl FnOnce() -> Result<T, EncodeError>) -> Result<T, String> {
        let mark = |at| *self.writing_since.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = at;
        mark(Some(Instant::now()));
        let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        mark(None);
        match out {
            Ok(done) => done.map_err(|e| e.to_string()),
            Err(_) => Err("its writer panicked".to_string()),
        }
    }

    fn fail(&self, what: impl std::fmt::Display) {
        let _ = self.error.set(format!("cannot write recording {}: {what}", self.path.display()));
    }
}

enum Command {
    Send(LogMsg),
    Flush(SyncSender<Result<(), String>>),
}

/// A rerun sink encoding to one file (the `.rrd` stream rerun's `FileSink` writes,
/// compressed, its footer at the end); [`WriteStatus`] says if that failed.
pub struct RrdFile {
    tx: Option<SyncSender<Command>>,
    thread: Option<std::thread::JoinHandle<()>>,
    status: Arc<WriteStatus>,
}

impl RrdFile {
    /// Creates (or empties) `path` and starts writing it; the writer thread takes the
    /// caller's priority.
    pub fn create(path: &Path) -> Result<Self> {
        let file = std::fs::File::create(path).with_context(|| format!("cannot write recording {}", path.display()))?;
        Self::to(file, path)
    }

    /// Writes to `out`, named `path` in errors.
    pub fn to(out: impl Write + Send + 'static, path: &Path) -> Result<Self> {
        let encoder = Encoder::new_eager(CrateVersion::LOCAL, EncodingOptions::PROTOBUF_COMPRESSED, out).with_context(|| format!("cannot write recording {}", path.display()))?;
        let status = Arc::new(WriteStatus { path: path.to_path_buf(), error: OnceLock::new(), writing_since: Default::default() });
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let thread = std::thread::Builder::new()
            .name("rrd_writer".into())
            .spawn({
                let status = status.clone();
                move || {
                    // A panic outside a write (each write catches its own) is said as
                    // a write error is; the queued flushes then find the channel gone
                    // (`rx` dropped with this thread).
                    if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| write(encoder, &rx, &status))).is_err() {
                        status.fail("its writer thread panicked");
                    }
                }
            })
            .context("cannot start a recording's writer thread")?;
        Ok(Self { tx: Some(tx), thread: Some(thread), status })
    }

    pub fn status(&self) -> Arc<WriteStatus> {
        self.status.clone()
    }
}

/// The writer thread: encodes what comes until the sink is dropped, then ends the
/// stream (its footer). After an error it writes nothing more, and answers each flush
/// with the error.
fn write<W: Write>(encoder: Encoder<W>, rx: &Receiver<Command>, status: &WriteStatus) {
    let mut encoder = Some(encoder);
    // A failed encoder is unwrapped, not dropped: its drop would try the footer again.
    let stop = |encoder: &mut Option<Encoder<W>>, e: &str| {
        status.fail(e);
        let _ = encoder.take().map(Encoder::into_inner);
    };
    for cmd in rx {
        match cmd {
            Command::Send(msg) => {
                if let Some(e) = encoder.as_mut().and_then(|enc| status.writing(|| enc.append(&msg)).err()) {
                    stop(&mut encoder, &e);
                }
            }
            Command::Flush(reply) => {
                if let Some(e) = encoder.as_mut().and_then(|enc| status.writing(|| enc.flush_blocking()).err()) {
                    stop(&mut encoder, &e);
                }
                let _ = reply.send(status.error().map_or(Ok(()), |e| Err(e.to_string())));
            }
        }
    }
    if let Some(mut enc) = encoder {
        match status.writing(|| enc.finish().and_then(|()| enc.flush_blocking())) {
            Ok(()) => drop(enc.into_inner()),
            Err(e) => stop(&mut Some(enc), &e),
        }
    }
}

impl LogSink for RrdFile {
    fn send(&self, msg: LogMsg) {
        // Once failed, rows go nowhere: the next flush says why.
        if self.status.error().is_none() {
            if let Some(tx) = &self.tx {
                let _ = tx.send(Command::Send(msg));
            }
        }
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        let failed = |message: &str| SinkFlushError::Failed { message: message.to_string() };
        if let Some(e) = self.status.error() {
            return Err(failed(e));
        }
        let (reply, answer) = std::sync::mpsc::sync_channel(1);
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(Command::Flush(reply)).is_ok());
        let stopped = || failed(self.status.error().unwrap_or("the recording's writer thread has stopped"));
        if !sent {
            return Err(stopped());
        }
        // A timeout past any deadline (Duration::MAX, a blocking flush) waits as recv().
        match answer.recv_timeout(timeout) {
            Ok(result) => result.map_err(|e| failed(&e)),
            Err(RecvTimeoutError::Timeout) => Err(SinkFlushError::Timeout),
            // Its thread says why before it lets the channel go.
            Err(RecvTimeoutError::Disconnected) => Err(stopped()),
        }
    }

    fn defers_finalization_to_shutdown(&self) -> bool {
        true
    }
}

impl Drop for RrdFile {
    /// Ends the stream (the footer) and waits for it: a recording is whole once its
    /// stream is dropped.
    fn drop(&mut self) {
        drop(self.tx.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Takes `room` bytes, then fails as a full disk does (or, `panics`, panics once).
    struct Room(Arc<std::sync::Mutex<Vec<u8>>>, usize, bool);

    impl Write for Room {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let mut held = self.0.lock().unwrap();
            if held.len() + buf.len() > self.1 {
                // Once: the encoder's drop, unwinding, writes its footer here again.
                if std::mem::take(&mut self.2) {
                    drop(held);
                    panic!("a writer that panics");
                }
                return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
            }
            held.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// A writer to `out` started at background priority, as every recording's is
    /// (the priority test in viz finds each `rrd_writer` thread of the process).
    fn to(out: Room, path: &Path) -> RrdFile {
        super::super::stream::at_background_priority(|| RrdFile::to(out, path)).unwrap()
    }

    fn stream(sink: RrdFile) -> rerun::RecordingStream {
        let sinks: Vec<Box<dyn LogSink>> = vec![Box::new(sink)];
        rerun::RecordingStreamBuilder::new(super::super::APP_ID).set_sinks(sinks).unwrap()
    }

    fn log_rows(rec: &rerun::RecordingStream, n: usize) {
        for i in 0..n {
            rec.set_time_sequence("step", i as i64);
            rec.log("p", &rerun::Points3D::new([[i as f32, 0.0, 0.0]; 64])).unwrap();
        }
    }

    /// With room, the stream is written whole (it decodes, footer and all); a write
    /// that fails is said by the next flush at once, and by each after it, and no
    /// byte is written after it.
    #[test]
    fn a_write_error_is_said_at_the_next_flush_and_nothing_is_written_after_it() {
        let path = Path::new("r.rrd.partial");
        let roomy = Arc::new(std::sync::Mutex::new(vec![]));
        let rec = stream(to(Room(roomy.clone(), usize::MAX, false), path));
        log_rows(&rec, 20);
        rec.flush_blocking().unwrap();
        drop(rec);
        let bytes = roomy.lock().unwrap().clone();
        let msgs: Vec<_> = rerun::external::re_log_encoding::DecoderApp::decode_lazy(std::io::Cursor::new(&bytes)).collect::<Result<_, _>>().unwrap();
        assert!(msgs.len() > 2, "{} messages", msgs.len());

        let tight = Arc::new(std::sync::Mutex::new(vec![]));
        let sink = to(Room(tight.clone(), bytes.len() / 3, false), path);
        let status = sink.status();
        let rec = stream(sink);
        log_rows(&rec, 20);
        let e = rec.flush_with_timeout(Duration::from_secs(30)).unwrap_err().to_string();
        assert!(e.contains("cannot write recording r.rrd.partial: Failed to write: No space left on device"), "{e}");
        assert!(status.error().is_some_and(|s| e.contains(s)), "{e}");
        let written = tight.lock().unwrap().len();
        log_rows(&rec, 20);
        assert!(rec.flush_with_timeout(Duration::from_secs(30)).is_err(), "still failed");
        drop(rec);
        assert_eq!(tight.lock().unwrap().len(), written, "nothing written after the error, the footer included");
    }

    /// A write that panics is said as a write error is, and no flush waits.
    #[test]
    fn a_write_that_panics_is_said_at_the_next_flush() {
        let held = Arc::new(std::sync::Mutex::new(vec![]));
        let sink = to(Room(held, 200, true), Path::new("p.rrd.partial"));
        let status = sink.status();
        let rec = stream(sink);
        log_rows(&rec, 20);
        let e = rec.flush_with_timeout(Duration::from_secs(30)).unwrap_err().to_string();
        assert!(e.contains("cannot write recording p.rrd.partial"), "{e}");
        assert!(status.error().is_some_and(|s| s.contains("its writer panicked")), "{:?}", status.error());
        assert_eq!(status.in_write_for(), None, "no write under way");
    }
}
