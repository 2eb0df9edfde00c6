//! MCAP records read with every length bounded. mcap's readers trust a record's
//! length by default: a corrupt one panicked (an overflow in mcap 0.25) or asked for
//! terabytes. Here a top-level record is at most the file's size, a record inside a
//! chunk at most the chunk's stated size (and 1 GiB uncompressed), so a damaged file
//! is an error.

use std::fs::File;
use std::io::{Read, Seek};
use std::path::Path;

use anyhow::{bail, Context, Result};
use mcap::records::{op, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// The largest record inside a chunk we unpack.
const CHUNK_RECORD_LIMIT: u64 = 1 << 30;

/// A top-level record, or a chunk still packed (its body after the opcode and length).
pub enum TopLevel<'a> {
    Record(Record<'a>),
    Chunk(&'a [u8]),
}

/// Where a file stopped being read before its last byte.
#[derive(Clone, Debug, PartialEq)]
pub enum Stop {
    /// Truncated or corrupt: why.
    Unreadable(String),
    /// Not an MCAP file: its first bytes are not MCAP's magic.
    NotMcap,
    /// Read whole to its end magic, with `bytes` more after it from byte `at` (a tail
    /// appended, or two files joined into one).
    AfterEnd { bytes: u64, at: u64 },
}

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stop::Unreadable(why) => f.write_str(why),
            Stop::NotMcap => f.write_str("not an MCAP file (it does not begin with MCAP's magic bytes)"),
            Stop::AfterEnd { bytes, at } => write!(f, "{bytes} byte{} after the file's end magic, from byte {at} (appended to, or two files joined?)", if *bytes == 1 { "" } else { "s" }),
        }
    }
}

/// Reads the file at `path` record by record, in order, handing each to `f`; chunks are
/// handed packed, for [`chunk_records`]. Returns where the file stopped being read
/// ([`Stop`]), or None when it read to its end; an error from `f` or from reading the
/// file is returned as is.
pub fn read_top_level(path: &Path, mut f: impl FnMut(TopLevel<'_>) -> Result<()>) -> Result<Option<Stop>> {
    let mut file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let file_len = file.metadata().with_context(|| format!("cannot read {}", path.display()))?.len();
    let options = LinearReaderOptions::default()
        .with_emit_chunks(true)
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX));
    // The magic, checked here: another file is said to be one (not "bad magic"), and
    // one shorter than the magic is not read as "ended in the middle of a record".
    let mut head = vec![];
    (&mut file).take(mcap::MAGIC.len() as u64).read_to_end(&mut head).with_context(|| format!("cannot read {}", path.display()))?;
    if !mcap::MAGIC.starts_with(&head) {
        return Ok(Some(Stop::NotMcap));
    }
    if head.len() < mcap::MAGIC.len() {
        return Ok(Some(Stop::Unreadable(match head.len() {
            0 => "the file is empty (0 bytes)".into(),
            n => format!("the file ends after {n} bytes, inside MCAP's 8-byte magic"),
        })));
    }
    file.rewind().with_context(|| format!("cannot read {}", path.display()))?;
    let mut reader = LinearReader::new_with_options(options);
    while let Some(event) = reader.next_event() {
        match event {
            // The limit is the file's size: a record longer than the whole file.
            Err(mcap::McapError::RecordTooLarge { opcode, len }) => {
                return Ok(Some(Stop::Unreadable(format!("a record (opcode {opcode:#04x}) says it holds {len} bytes, more than the whole file's {file_len}: the file was cut short inside it, or that length is corrupt"))));
            }
            Err(e) => return Ok(Some(Stop::Unreadable(plain(&e)))),
            Ok(LinearReadEvent::ReadRequest(n)) => {
                let got = file.read(reader.insert(n)).with_context(|| format!("cannot read {}", path.display()))?;
                reader.notify_read(got);
            }
            Ok(LinearReadEvent::Record { opcode: op::CHUNK, data }) => f(TopLevel::Chunk(data))?,
            Ok(LinearReadEvent::Record { opcode, data }) => match mcap::parse_record(opcode, data) {
                Ok(r) => f(TopLevel::Record(r))?,
                Err(e) => return Ok(Some(Stop::Unreadable(format!("bad record (opcode {opcode:#04x}): {}", plain(&e))))),
            },
        }
    }
    // The reader stops at the end magic, having asked for exactly the bytes up to it:
    // what follows was never read, and is not passed over in silence. (mcap's own
    // `check_finishes_after_end_magic` says so too, but not where.)
    let at = file.stream_position().with_context(|| format!("cannot read {}", path.display()))?;
    if at < file_len {
        return Ok(Some(Stop::AfterEnd { bytes: file_len - at, at }));
    }
    Ok(None)
}

/// The records of a packed chunk (`body`, as [`TopLevel::Chunk`] gives it), unpacked
/// and handed to `f` in order. A chunk that is damaged (bad lengths, bad compressed
/// data, a CRC that does not match) is an error, possibly after some of its records.
pub fn chunk_records(body: &[u8], mut f: impl FnMut(Record<'_>) -> Result<()>) -> Result<()> {
    let (uncompressed, compressed) = match mcap::parse_record(op::CHUNK, body).map_err(|e| anyhow::anyhow!("bad chunk header: {}", plain(&e)))? {
        Record::Chunk { header, .. } => (header.uncompressed_size, header.compressed_size),
        _ => bail!("not a chunk"),
    };
    if uncompressed > CHUNK_RECORD_LIMIT {
        bail!("a chunk of {uncompressed} bytes uncompressed (this reader unpacks at most {CHUNK_RECORD_LIMIT})");
    }
    // The chunk as a file of one record: mcap's reader then unpacks it with our limit.
    // The limit also applies to the compressed bytes (an empty zstd chunk is 9 of them),
    // which the top-level reader already held to the file's size.
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(uncompressed.max(compressed).max(1) as usize);
    let mut reader = LinearReader::new_with_options(options);
    let head: Vec<u8> = std::iter::once(op::CHUNK).chain((body.len() as u64).to_le_bytes()).collect();
    let (mut head, mut rest) = (&head[..], body);
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| anyhow::anyhow!("bad chunk: {}", plain(&e)))? {
            LinearReadEvent::ReadRequest(n) => {
                let from = if head.is_empty() { &mut rest } else { &mut head };
                let k = n.min(from.len());
                reader.insert(k).copy_from_slice(&from[..k]);
                reader.notify_read(k);
                *from = &from[k..];
            }
            LinearReadEvent::Record { opcode, data } => f(mcap::parse_record(opcode, data).map_err(|e| anyhow::anyhow!("bad record (opcode {opcode:#04x}) in a chunk: {}", plain(&e)))?)?,
        }
    }
    Ok(())
}

/// An mcap error as one plain line: its parser's (binrw's) message carries terminal
/// colour codes, a boxed backtrace and the parser's source paths, which read as a
/// crash. Kept: the message, the error and what was being parsed.
pub fn plain(e: &mcap::McapError) -> String {
    // The message and its sources, as `{:#}` shows a chain.
    let mut text = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        text = format!("{}: {s}", text.trim_end_matches([':', ' ']));
        source = s.source();
    }
    // Colour codes: ESC [ ... m.
    let mut clean = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            chars.by_ref().find(|&c| c == 'm');
        } else {
            clean.push(c);
        }
    }
    let parts: Vec<&str> = clean
        .lines()
        .map(|l| l.trim())
        // The box's rules, the source lines, and the frame numbers.
        .filter(|l| !l.is_empty() && !l.contains('━') && !l.starts_with("at "))
        .map(|l| l.split_once(": ").filter(|(n, _)| n.chars().all(|c| c.is_ascii_digit())).map_or(l, |(_, rest)| rest))
        .map(|l| l.strip_prefix("Error: ").unwrap_or(l))
        .collect();
    parts.join(" ").replace(":  ", ": ").replace(" While parsing", ", while parsing").trim_end_matches(':').to_string()
}
