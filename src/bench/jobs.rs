//! Timed jobs: one configuration (backend, path, order, flags, query, threads) and the closure
//! that traces its ray set once. Rays are cut into [`CHUNK`]-ray queues outside the timing;
//! everything a caller would pay per queue (the coherence decision, the wavefront sort, the
//! conversion into Embree's structs) is inside it.

use crate::accel::{Coherence, HitBatch, Intersector, RayBatch, TraceMode};
use crate::render::sort::queue_order;
use std::time::{Duration, Instant};

/// Rays per queue: the unit a thread takes. With 16 k rays the gens 2-4 set (472 k rays at
/// 1080p) makes 29 tasks, so two threads end within a small task of each other; 64 k-ray
/// queues made 8, of which two threads could split no better than 4 : 3.2 (at most 1.8×
/// one thread, less as the generations differ in cost).
pub const CHUNK: usize = 1 << 14;

/// How a job traces its queues.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path {
    /// One ray at a time (`rtcIntersect1`).
    Single,
    /// SIMD packets in the given order (`rtcIntersect8` or `rtcIntersect16` for Embree).
    Packets,
    /// Each queue in its wavefront order ([`queue_order`]: sorted unless its keys come in
    /// runs), then packets; the sort is timed.
    Wavefront,
}

impl Path {
    pub fn name(self) -> &'static str {
        match self {
            Path::Single => "single",
            Path::Packets => "packets",
            Path::Wavefront => "wavefront",
        }
    }
}

/// Embree's ray-query flag of a row, spelled as in the report.
pub fn query_name(c: Coherence) -> &'static str {
    match c {
        Coherence::Coherent => "coherent",
        Coherence::Incoherent => "incoherent",
    }
}

/// What one job is: the row it fills in the report.
#[derive(Clone, Copy, Debug)]
pub struct JobSpec {
    pub backend: &'static str,
    pub path: Path,
    /// The path as the report spells it: [`Path::name`], except Embree's packets, which
    /// name their width (`packets8`, `packets16`).
    pub path_name: &'static str,
    /// `given`, or `sorted` (rays pre-sorted by our key outside the timing).
    pub order: &'static str,
    /// Embree scene flags (`robust`/`default`); `-` for native.
    pub flags: &'static str,
    /// `coherent`/`incoherent` for Embree's query flag; `auto` for native, which decides
    /// per queue from the rays ([`Coherence::detect`], timed) as `trace` does.
    pub query: &'static str,
    pub threads: usize,
}

/// A configuration and the trace it times.
pub struct Job<'a> {
    pub spec: JobSpec,
    pub acc: &'a dyn Intersector,
    pub queues: &'a [RayBatch],
    pub occlusion: bool,
    /// `None`: decide per queue ([`Coherence::detect`]).
    pub coherence: Option<Coherence>,
}

/// One timed pass: the whole trace, and the wavefront sort's share of it.
#[derive(Clone, Copy, Debug, Default)]
pub struct Pass {
    pub trace: Duration,
    pub sort: Duration,
}

impl Job<'_> {
    /// Traces every queue once on `spec.threads` threads (the pool starts outside the
    /// timing) and returns the time.
    pub fn run(&self, pool: Option<&rayon::ThreadPool>) -> Pass {
        use rayon::prelude::*;
        let work = |q: &RayBatch| trace_queue(self, q);
        match pool {
            Some(p) if self.spec.threads > 1 => {
                let t0 = Instant::now();
                // One task per queue: rayon's adaptive splitting stops at a few pieces, and
                // on a set whose queues differ in cost (shadow rays: 2-9.5 ms a queue, the
                // costly ones first) one thread was left with a third of the work to run
                // alone (2 threads 1.47x one).
                let sort = p.install(|| {
                    self.queues
                        .par_iter()
                        .with_max_len(1)
                        .map(work)
                        .sum::<Duration>()
                });
                Pass {
                    trace: t0.elapsed(),
                    sort: sort / self.spec.threads as u32,
                }
            }
            _ => {
                let t0 = Instant::now();
                let sort = self.queues.iter().map(work).sum::<Duration>();
                Pass {
                    trace: t0.elapsed(),
                    sort,
                }
            }
        }
    }
}

/// Traces one queue as the job says; returns the time its wavefront sort took.
fn trace_queue(job: &Job, q: &RayBatch) -> Duration {
    let coh = job.coherence.unwrap_or_else(|| Coherence::detect(q));
    let (acc, occ) = (job.acc, job.occlusion);
    let mode = match job.spec.path {
        Path::Single => TraceMode::Single,
        Path::Packets | Path::Wavefront => TraceMode::Packets,
    };
    let (order, sort) = if job.spec.path == Path::Wavefront {
        let t = Instant::now();
        let o = queue_order(q);
        (o, t.elapsed())
    } else {
        (None, Duration::ZERO)
    };
    match (order, occ) {
        (Some(o), true) => acc.occluded_ordered(q, &o, &mut Vec::new(), mode, coh),
        (Some(o), false) => acc.intersect_ordered(q, &o, &mut HitBatch::default(), mode, coh),
        (None, true) => acc.occluded(q, &mut Vec::new(), mode, coh),
        (None, false) => acc.intersect(q, &mut HitBatch::default(), mode, coh),
    }
    sort
}

/// A batch cut into queues of [`CHUNK`] rays, copied once.
pub fn queues(rays: &RayBatch) -> Vec<RayBatch> {
    (0..rays.len())
        .step_by(CHUNK)
        .map(|s| rays.range(s, (s + CHUNK).min(rays.len())))
        .collect()
}

/// The native jobs at `threads`: single rays, packets and the sorted wavefront on the rays
/// as given, and single rays and packets on the same rays pre-sorted by our key outside the
/// timing (`sorted`, the input Embree's sorted rows get).
pub fn native_jobs<'a>(
    native: &'a dyn Intersector,
    given: &'a [RayBatch],
    sorted: &'a [RayBatch],
    occlusion: bool,
    threads: usize,
) -> Vec<Job<'a>> {
    let runs = [
        (Path::Single, "given", given),
        (Path::Packets, "given", given),
        (Path::Wavefront, "given", given),
        (Path::Single, "sorted", sorted),
        (Path::Packets, "sorted", sorted),
    ];
    runs.into_iter()
        .map(|(path, order, queues)| Job {
            spec: JobSpec {
                backend: "native",
                path,
                path_name: path.name(),
                order,
                flags: "-",
                query: "auto",
                threads,
            },
            acc: native,
            queues,
            occlusion,
            coherence: None,
        })
        .collect()
}

/// The Embree jobs at `threads`: rtcIntersect1/rtcOccluded1 and the packet calls of each
/// width in `embree` (8 and 16 lanes) × given and sorted order × coherent and incoherent
/// query flag, for each scene-flag setting. The best of them is "Embree at its best".
/// Entries of `embree` are (scene flags, packet path name, intersector); single rays are
/// timed once per scene flags, from its first entry.
pub fn embree_jobs<'a>(
    embree: &'a [(&'static str, &'static str, Box<dyn Intersector>)],
    given: &'a [RayBatch],
    sorted: &'a [RayBatch],
    occlusion: bool,
    threads: usize,
) -> Vec<Job<'a>> {
    let mut jobs = Vec::new();
    for (i, (flags, packets, e)) in embree.iter().enumerate() {
        let first = embree[..i].iter().all(|(f, _, _)| f != flags);
        let paths = [(Path::Single, "single"), (Path::Packets, *packets)];
        for (path, path_name) in paths.into_iter().filter(|p| first || p.0 == Path::Packets) {
            for (order, queues) in [("given", given), ("sorted", sorted)] {
                for coh in [Coherence::Coherent, Coherence::Incoherent] {
                    jobs.push(Job {
                        spec: JobSpec {
                            backend: "embree",
                            path,
                            path_name,
                            order,
                            flags,
                            query: query_name(coh),
                            threads,
                        },
                        acc: e.as_ref(),
                        queues,
                        occlusion,
                        coherence: Some(coh),
                    });
                }
            }
        }
    }
    jobs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::Ray;
    use glam::Vec3;

    /// The queues hold every ray once, in order, none longer than a chunk; and a set the
    /// size of the 1080p gens 2-4 set makes enough of them that two threads can split it
    /// within 4 % (64 k-ray queues: 7.2 of them, 4 against 3.2 at best, 11 %).
    #[test]
    fn queues_cover_the_set_in_order_and_balance_two_threads() {
        let mut b = RayBatch::default();
        for i in 0..(2 * CHUNK + 5) {
            b.push(Ray::new(Vec3::splat(i as f32), Vec3::X, 0.0, 1.0));
        }
        let q = queues(&b);
        assert_eq!(
            q.iter().map(|q| q.len()).collect::<Vec<_>>(),
            [CHUNK, CHUNK, 5]
        );
        let firsts: Vec<f32> = q.iter().map(|q| q.ox[0]).collect();
        assert_eq!(firsts, [0.0, CHUNK as f32, 2.0 * CHUNK as f32]);
        // Whole queues and a last part: the better of the two threads' shares at best.
        let units = 472_536.0 / CHUNK as f64;
        let whole = units.floor();
        let (a, b) = ((whole / 2.0).ceil(), (whole / 2.0).floor() + units - whole);
        let worst = a.max(b) / (units / 2.0);
        assert!(
            worst <= 1.04,
            "{units:.2} queues: a thread gets {worst:.3}x its half"
        );
    }
}
