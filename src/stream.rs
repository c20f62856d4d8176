//! Streaming trace: a RAYS.npy stream traced block by block in bounded memory, each block's
//! hits (or occlusion bytes) written as soon as it is traced. The front door of `packtrace
//! trace` and of Python's `trace_file`: [`trace_file`].
//!
//! Three stages, one owner each, with bounded queues between them (pbrt-v4's wavefront
//! style, at the scale of a file):
//! - the reader (a thread of its own) fills ray blocks from the stream ([`RayReader`]);
//! - the tracer (the calling thread, with the pool of the call) traces a block at a time
//!   with [`Tracer::trace_into`] or [`Tracer::occluded_into`];
//! - the writer (a thread of its own) encodes and writes each block's answers.
//!
//! Blocks come back to their first stage once used, so at most `2·QUEUE + 2` ray blocks
//! and as many answer blocks exist at once, whatever the ray count: peak memory is the
//! scene's and the blocks', not the file's.
//!
//! Invariant: the answers are the bits of the whole batch traced at once, for any path,
//! order and thread count. A block holds a whole number of the driver's 64 k-ray blocks
//! and starts at a multiple of one, so the driver's chunks, sorted queues and per-block
//! path choices fall where they fall for the whole file; and every path gives the same
//! bits for a ray (the invariant of [`crate::driver`]).

use crate::accel::stats::Counters;
use crate::accel::{HitBatch, RayBatch};
use crate::error::Error;
use crate::io::npy::{self, RayReader};
use crate::scene::Scene;
use crate::tracer::{TraceOptions, TraceReport, Tracer};
use std::io::{Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Rays per block on up to four threads: 2¹⁸ (8 MiB of rays, 4 MiB of hits). On more
/// threads a block is 2¹⁶ rays per thread, so each gets sixteen 4 k-ray chunks of work.
pub const BLOCK_RAYS: usize = 1 << 18;

/// The driver's block: a stream block is a whole number of them.
const DRIVER_BLOCK: usize = 1 << 16;

/// Blocks waiting in each queue (reader → tracer, tracer → writer).
const QUEUE: usize = 1;

/// Rays per block for a pool of `threads`.
pub fn block_rays(threads: usize) -> usize {
    BLOCK_RAYS.max(threads * DRIVER_BLOCK)
}

/// A ray stream whose header has been read: a file or standard input.
pub type RayInput = RayReader<Box<dyn Read + Send>>;

/// Opens a RAYS file (`-`: standard input) and reads its header. A regular file whose
/// length is not the header's is refused here, before anything is traced or written;
/// errors name the file.
pub fn open_rays(p: &Path) -> Result<RayInput, Error> {
    let named = |e: String| Error::Input(format!("{}: {e}", shown(p)));
    if p.as_os_str() == "-" {
        let stdin: Box<dyn Read + Send> = Box::new(std::io::stdin());
        return RayReader::new(stdin).map_err(named);
    }
    let cannot = |e: std::io::Error| Error::Input(format!("{}: cannot read: {e}", p.display()));
    let f = std::fs::File::open(p).map_err(cannot)?;
    let meta = f.metadata().map_err(cannot)?;
    // Unbuffered: the reader reads 1 MiB at a time into its own buffer.
    let r: Box<dyn Read + Send> = Box::new(f);
    let reader = RayReader::new(r).map_err(named)?;
    if meta.is_file() && meta.len() != reader.file_len() {
        return Err(named(reader.length_error(meta.len())));
    }
    Ok(reader)
}

/// Reads a RAYS file (`-`: standard input) block by block into the ray columns; errors name
/// the file. A regular file is checked against its header's length before any of it is
/// read.
pub fn read_rays(p: &Path) -> Result<RayBatch, Error> {
    use crate::io::npy;
    if p.as_os_str() == "-" {
        return npy::read_rays_from(std::io::stdin().lock())
            .map_err(|e| Error::Input(format!("standard input: {e}")));
    }
    let reader = open_rays(p)?;
    reader
        .read_all()
        .map_err(|e| Error::Input(format!("{}: {e}", p.display())))
}

/// The name of a ray input in messages.
fn shown(p: &Path) -> String {
    if p.as_os_str() == "-" {
        "standard input".into()
    } else {
        p.display().to_string()
    }
}

/// How [`trace_file`] and [`trace_stream`] run.
#[derive(Clone, Copy, Default)]
pub struct StreamOptions<'a> {
    /// Threads (0: the pool of the call), order and paths of every block.
    pub trace: TraceOptions,
    /// Occlusion (one byte a ray) instead of nearest hits.
    pub occluded: bool,
    /// Move the hits on the scene's refined Bézier objects onto their surface
    /// ([`Scene::refine_hits`], `trace --refine`).
    pub refine: Option<&'a Scene>,
    /// Count each block's traversal steps after its timed trace (native backend; the
    /// report's `counters`).
    pub count: bool,
    /// Called after each block with the rays answered so far and the total.
    pub progress: Option<&'a (dyn Fn(u64, u64) + Sync)>,
}

/// What a stream did besides its answers.
#[derive(Clone, Debug, Default)]
pub struct StreamReport {
    /// Rays read and answered.
    pub rays: u64,
    /// Rays with a hit (or occluded).
    pub answered: u64,
    /// Blocks traced.
    pub blocks: u64,
    /// Busy time of each stage: reading and converting, tracing (the kernels only, as
    /// `bench` times them), encoding and writing.
    pub read_seconds: f64,
    pub trace_seconds: f64,
    pub write_seconds: f64,
    /// Refinement of hits onto the surface, and how many moved.
    pub refine_seconds: f64,
    pub refined: u64,
    /// Rays traced singly rather than in packets.
    pub single_rays: u64,
    /// The most rays held in blocks at once (read and not yet traced, or being traced).
    pub peak_rays_held: u64,
    /// Traversal counters over every block (with [`StreamOptions::count`]).
    pub counters: Option<Counters>,
}

/// Why a stream stopped.
#[derive(Debug)]
pub enum StreamError {
    /// The rays: a short or over-long stream, or one that cannot be read.
    Input(String),
    /// The output could not be written.
    Output(std::io::Error),
}

/// Traces the rays of `rays` (`-`: standard input) into `out` (`-`: standard output), the
/// hits file (or with `o.occluded` the occlusion file) written block by block.
///
/// Faults leave nothing half-written in place: a regular output file is written to a
/// temporary beside it and renamed when complete ([`crate::io::output`]), so a bad ray
/// stream, a full disk or an interrupt (SIGINT, SIGTERM: exit 130, the temporary removed)
/// leaves the old file, or none. To standard output, a device or a FIFO, the blocks
/// already written stay written and the error follows them. Errors: the rays' are
/// [`Error::Input`], the output's [`Error::Output`], each naming its file.
pub fn trace_file(
    tracer: &Tracer,
    rays: &Path,
    out: &Path,
    o: &StreamOptions,
) -> Result<StreamReport, Error> {
    let input = open_rays(rays)?;
    let (mut report, mut bad_input) = (None, None);
    let written = crate::io::output::write_with(out, |w| match trace_stream(tracer, input, w, o) {
        Ok(r) => {
            report = Some(r);
            Ok(())
        }
        Err(StreamError::Output(e)) => Err(e),
        Err(StreamError::Input(e)) => {
            bad_input = Some(e);
            Err(std::io::Error::other("the rays stopped"))
        }
    });
    if let Some(e) = bad_input {
        return Err(Error::Input(format!("{}: {e}", shown(rays))));
    }
    written.map_err(Error::Output)?;
    Ok(report.expect("a stream that wrote its output reports"))
}

/// A block's answers, reused from block to block.
enum Answers {
    Hits(HitBatch),
    Occ(Vec<bool>),
}

impl Answers {
    fn new(occluded: bool) -> Self {
        if occluded {
            Answers::Occ(Vec::new())
        } else {
            Answers::Hits(HitBatch::default())
        }
    }

    /// Traces `rays` into these columns; the trace's report and the rays answered.
    fn trace(&mut self, t: &Tracer, rays: &RayBatch, o: &TraceOptions) -> (TraceReport, u64) {
        match self {
            Answers::Hits(h) => {
                let r = t.trace_into(rays, o, h);
                (r, h.prim.iter().filter(|&&p| p >= 0).count() as u64)
            }
            Answers::Occ(v) => {
                let r = t.occluded_into(rays, o, v);
                (r, v.iter().filter(|&&b| b).count() as u64)
            }
        }
    }

    /// Writes the block's rows in one call: encoded whole into `buf`, they pass a
    /// buffered writer's buffer by (one copy less than rows in pieces).
    fn write_rows(&self, w: &mut dyn Write, buf: &mut Vec<u8>) -> std::io::Result<()> {
        match self {
            Answers::Hits(h) => npy::encode_hit_rows(h, 0..h.len(), buf),
            Answers::Occ(v) => npy::encode_occ_rows(v, buf),
        }
        w.write_all(buf)
    }
}

/// [`trace_file`]'s stream: the rays of `input` traced into `out` (header and rows), the
/// reader and the writer on threads of their own beside the calling thread, which traces
/// on the current pool.
pub fn trace_stream(
    tracer: &Tracer,
    input: RayInput,
    out: &mut (dyn Write + Send),
    o: &StreamOptions,
) -> Result<StreamReport, StreamError> {
    let header = answers_header(input.rows(), o.occluded);
    stream_rows(tracer, input, out, o, header)
}

/// The header of an answers file of `n` rows: hits, or occlusion bytes.
fn answers_header(n: u64, occluded: bool) -> Vec<u8> {
    if occluded {
        npy::occ_header(n)
    } else {
        npy::hits_header(n)
    }
}

/// Traces the rows `rows` of the RAYS file `rays` into the same rows of the answers file
/// `out`, which must exist with the header `packtrace trace` would write for the whole
/// ray file (and at least the rows' bytes, or it grows): a task's share of a file shared
/// by several processes (`packtrace.distributed.trace_file`). Only those rows are read
/// and written, in place (no temporary: the caller publishes the whole file).
pub fn trace_rows(
    tracer: &Tracer,
    rays: &Path,
    rows: std::ops::Range<u64>,
    out: &Path,
    o: &StreamOptions,
) -> Result<StreamReport, Error> {
    use std::io::{Seek, SeekFrom};
    let cannot = |e: std::io::Error| Error::Input(format!("{}: cannot read: {e}", rays.display()));
    let named = |e: String| Error::Input(format!("{}: {e}", rays.display()));
    let f = std::fs::File::open(rays).map_err(cannot)?;
    let whole = RayReader::new(f).map_err(named)?;
    let total = whole.rows();
    let input = whole
        .rows_only(rows.start, rows.end.saturating_sub(rows.start))
        .map_err(named)?
        .boxed();
    let width = if o.occluded { 1 } else { 16 };
    let at = answers_header(total, o.occluded).len() as u64 + rows.start * width;
    let failed = |e: std::io::Error| Error::Output(format!("{}: cannot write: {e}", out.display()));
    let mut w = std::fs::OpenOptions::new()
        .write(true)
        .open(out)
        .map_err(failed)?;
    w.seek(SeekFrom::Start(at)).map_err(failed)?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, w);
    match stream_rows(tracer, input, &mut w, o, Vec::new()) {
        Ok(r) => Ok(r),
        Err(StreamError::Input(e)) => Err(named(e)),
        Err(StreamError::Output(e)) => Err(failed(e)),
    }
}

/// [`trace_stream`] with the given header (empty: rows only).
fn stream_rows(
    tracer: &Tracer,
    mut input: RayInput,
    out: &mut (dyn Write + Send),
    o: &StreamOptions,
    header: Vec<u8>,
) -> Result<StreamReport, StreamError> {
    let total = input.rows();
    let block = block_rays(rayon::current_num_threads());
    let (held, peak) = (AtomicU64::new(0), AtomicU64::new(0));
    std::thread::scope(|s| {
        let (ray_tx, ray_rx) = mpsc::sync_channel::<Result<RayBatch, String>>(QUEUE);
        let (spare_rays, spare_rays_rx) = mpsc::channel::<RayBatch>();
        let (ans_tx, ans_rx) = mpsc::sync_channel::<Answers>(QUEUE);
        let (spare_ans, spare_ans_rx) = mpsc::channel::<Answers>();
        let (held, peak) = (&held, &peak);
        let reader = s.spawn(move || {
            let mut busy = Duration::ZERO;
            loop {
                let mut b = spare_rays_rx.try_recv().unwrap_or_default();
                b.clear();
                let t = Instant::now();
                let got = input.read_into(block, &mut b);
                busy += t.elapsed();
                let msg = match got {
                    Ok(0) => return busy,
                    Ok(n) => {
                        let now = held.fetch_add(n as u64, Ordering::Relaxed) + n as u64;
                        peak.fetch_max(now, Ordering::Relaxed);
                        Ok(b)
                    }
                    Err(e) => Err(e),
                };
                let stop = msg.is_err();
                // A closed queue: the tracer stopped (the writer failed).
                if ray_tx.send(msg).is_err() || stop {
                    return busy;
                }
            }
        });
        let writer = s.spawn(move || -> std::io::Result<Duration> {
            let t = Instant::now();
            out.write_all(&header)?;
            let mut busy = t.elapsed();
            let mut buf = Vec::new();
            for a in ans_rx {
                let t = Instant::now();
                a.write_rows(out, &mut buf)?;
                busy += t.elapsed();
                let _ = spare_ans.send(a);
            }
            let t = Instant::now();
            out.flush()?;
            Ok(busy + t.elapsed())
        });
        let mut rep = StreamReport {
            counters: o.count.then(Counters::default),
            ..Default::default()
        };
        let mut bad = None;
        let mut trace = Duration::ZERO;
        for msg in ray_rx.iter() {
            let rays = match msg {
                Ok(r) => r,
                Err(e) => {
                    bad = Some(e);
                    break;
                }
            };
            let mut a = spare_ans_rx
                .try_recv()
                .unwrap_or_else(|_| Answers::new(o.occluded));
            let t = Instant::now();
            let (report, answered) = a.trace(tracer, &rays, &o.trace);
            trace += t.elapsed();
            after_block(tracer, o, (&rays, &mut a, &report), &mut rep);
            rep.answered += answered;
            rep.rays += rays.len() as u64;
            rep.blocks += 1;
            held.fetch_sub(rays.len() as u64, Ordering::Relaxed);
            let _ = spare_rays.send(rays);
            if ans_tx.send(a).is_err() {
                break; // the writer failed: its error is below
            }
            if let Some(p) = o.progress {
                p(rep.rays, total);
            }
        }
        // Closing the queues stops the reader (if it is still reading) and lets the
        // writer finish the blocks it was given.
        drop(ray_rx);
        drop(ans_tx);
        let read = reader.join().expect("the reader does not panic");
        let written = writer.join().expect("the writer does not panic");
        if let Some(e) = bad {
            return Err(StreamError::Input(e));
        }
        rep.read_seconds = read.as_secs_f64();
        rep.trace_seconds = trace.as_secs_f64();
        rep.write_seconds = written.map_err(StreamError::Output)?.as_secs_f64();
        rep.peak_rays_held = peak.load(Ordering::Relaxed);
        Ok(rep)
    })
}

/// A block's untimed work after its trace: refinement and the counting pass, and its
/// share of the report.
fn after_block(
    tracer: &Tracer,
    o: &StreamOptions,
    (rays, a, report): (&RayBatch, &mut Answers, &TraceReport),
    rep: &mut StreamReport,
) {
    rep.single_rays += report.single_rays() as u64;
    if let (Some(scene), Answers::Hits(h)) = (o.refine, &mut *a) {
        let t = Instant::now();
        rep.refined += scene.refine_hits(rays, h) as u64;
        rep.refine_seconds += t.elapsed().as_secs_f64();
    }
    if let Some(c) = rep.counters.as_mut() {
        if let Some(k) = tracer.counters(rays, report, o.occluded) {
            c.add(&k);
        }
    }
}
