//! Wavefront rendering. The recursion `I = I_local + kR I_R + kT I_T` is linear, so it
//! unrolls exactly into queues: each queued ray carries its pixel and the product of the
//! k's along its path (its weight) and adds `weight · I_local` of whatever it hits.
//!
//! Per tile, one bounce is five stages, each a function of its own:
//! `generate` (camera rays) → [`queue_order`] (coherence, bounces ≥ 1: the order in which
//! the queue is traced, sorted unless it is coherent already; the queue itself stays put)
//! → trace (the [`Intersector`], one call per queue, through that order) → `shade` (local
//! terms into a shadow queue, secondary rays into the next queue) → `trace_shadows` (the
//! shadow queue's occlusion, and the lit terms into the pixels). Tiles are independent, so
//! images are bit-identical for any thread count.

use super::camera::{sample_offset, PinholeCamera};
use super::film::Film;
use super::shade::{ambient, bounce, direct_lanes, surface, LightLanes, LitBlock, LitHit};
use crate::accel::{Coherence, HitBatch, Intersector, Ray, RayBatch, TraceMode};
use crate::math::lanes::{bits, load, F32s, I32s, LANES};
use crate::scene::Scene;
use glam::Vec3;
use rayon::prelude::*;
use std::sync::Mutex;
use std::time::Instant;

/// Flags that override the scene, and execution settings.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub max_depth: u32,
    /// Worker threads (0: all cores).
    pub threads: usize,
    /// Tile side in pixels.
    pub tile: u32,
    pub mode: TraceMode,
    /// Draw a progress bar on stderr (only shown when stderr is a terminal).
    pub progress: bool,
}

impl RenderOptions {
    pub fn from_scene(s: &Scene) -> Self {
        Self {
            width: s.settings.width,
            height: s.settings.height,
            spp: s.settings.spp,
            max_depth: s.settings.max_depth,
            threads: 0,
            tile: 32,
            mode: TraceMode::Packets,
            progress: false,
        }
    }
}

/// Rays traced by kind, and wall time.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct RenderStats {
    pub primary: u64,
    pub shadow: u64,
    pub secondary: u64,
    /// Contributions that were NaN or infinite and were kept out of the framebuffer (a bug
    /// if ever non-zero; the CLI warns).
    pub nonfinite: u64,
    /// Wall time of the render.
    pub seconds: f64,
    /// Time the tiles spent, summed over the threads; the part of it inside the
    /// intersector's calls; and the part in the shading stage (`shade`: surface frames,
    /// local terms, secondary directions). The rest is ray generation, the queues' sealing
    /// and sorting, and the shadow rays' accumulation.
    pub tile_seconds: f64,
    pub trace_seconds: f64,
    pub shade_seconds: f64,
}

impl RenderStats {
    pub fn total(&self) -> u64 {
        self.primary + self.shadow + self.secondary
    }
    fn add(&mut self, o: &RenderStats) {
        self.primary += o.primary;
        self.shadow += o.shadow;
        self.secondary += o.secondary;
        self.nonfinite += o.nonfinite;
        self.tile_seconds += o.tile_seconds;
        self.trace_seconds += o.trace_seconds;
        self.shade_seconds += o.shade_seconds;
    }
}

/// Path segments waiting to be traced: rays plus, per ray, its tile-local pixel and weight.
/// Rays are queued whole into `staged` and moved into the SoA `rays` by `PathQueue::seal`
/// before they are traced: one pass per column instead of eight capacity checks per ray
/// (640×480 recursive render: about 100 instructions per queued path before).
#[derive(Default)]
pub struct PathQueue {
    /// The sealed rays, parallel to `pixel` and `weight` once `PathQueue::seal` ran.
    pub rays: RayBatch,
    staged: Vec<Ray>,
    pub pixel: Vec<u32>,
    pub weight: Vec<Vec3>,
}

impl PathQueue {
    fn push(&mut self, r: Ray, pixel: u32, weight: Vec3) {
        self.staged.push(r);
        self.pixel.push(pixel);
        self.weight.push(weight);
    }
    fn seal(&mut self) {
        seal(&mut self.rays, &mut self.staged);
    }
    fn clear(&mut self) {
        self.rays.clear();
        self.staged.clear();
        self.pixel.clear();
        self.weight.clear();
    }
    pub fn len(&self) -> usize {
        self.pixel.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pixel.is_empty()
    }
}

/// Moves a queue's staged rays into its SoA `rays`, one pass per column.
fn seal(rays: &mut RayBatch, staged: &mut Vec<Ray>) {
    rays.extend_from_rays(staged);
    staged.clear();
}

/// Shadow rays: each adds `radiance` to its pixel unless occluded. Shading queues one ray
/// per lit light for each hit; they are kept light by light, so that a traced batch holds
/// rays that end at one light (coherent packets; native bounds them from the light,
/// `Frustum::converging`), and `seq` keeps the order they were queued in.
#[derive(Default)]
pub struct ShadowQueue {
    /// Per light index: the rays to it.
    pub lights: Vec<LightShadows>,
    /// (light, index in its queue) in the order shading queued them: the direct light goes
    /// into the pixels in this order, so each pixel's sum is added up as from one
    /// interleaved queue, whatever the number of lights.
    pub seq: Vec<(u32, u32)>,
}

/// The shadow rays to one light, each with its pixel, its radiance and (once traced)
/// whether it is blocked. Rays are staged as in [`PathQueue`] and sealed into `rays` when
/// the queue is traced.
#[derive(Default)]
pub struct LightShadows {
    pub rays: RayBatch,
    staged: Vec<Ray>,
    pub pixel: Vec<u32>,
    pub radiance: Vec<Vec3>,
    pub occluded: Vec<bool>,
}

impl ShadowQueue {
    fn clear(&mut self) {
        for l in &mut self.lights {
            l.rays.clear();
            l.staged.clear();
            l.pixel.clear();
            l.radiance.clear();
        }
        self.seq.clear();
    }

    fn push(&mut self, light: usize, ray: Ray, pixel: u32, radiance: Vec3) {
        if self.lights.len() <= light {
            self.lights.resize_with(light + 1, LightShadows::default);
        }
        let q = &mut self.lights[light];
        self.seq.push((light as u32, q.pixel.len() as u32));
        q.staged.push(ray);
        q.pixel.push(pixel);
        q.radiance.push(radiance);
    }

    /// Number of queued rays.
    fn len(&self) -> usize {
        self.seq.len()
    }
}

/// A rectangle of the image.
#[derive(Clone, Copy, Debug)]
struct Tile {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
}

/// Renders the scene through `accel`.
pub fn render(scene: &Scene, accel: &dyn Intersector, o: &RenderOptions) -> (Film, RenderStats) {
    let start = Instant::now();
    let cam = PinholeCamera::new(&scene.camera, o.width, o.height);
    let ts = o.tile.max(1);
    let tiles: Vec<Tile> = (0..o.height.div_ceil(ts))
        .flat_map(|ty| {
            (0..o.width.div_ceil(ts)).map(move |tx| {
                let (x0, y0) = (tx * ts, ty * ts);
                Tile {
                    x0,
                    y0,
                    w: ts.min(o.width - x0),
                    h: ts.min(o.height - y0),
                }
            })
        })
        .collect();
    let bar = progress_bar(o.progress, tiles.len() as u64);
    let work = || {
        // One set of queues per worker thread, locked by its owner only.
        let workers = rayon::current_num_threads().max(1);
        let queues: Vec<Mutex<TileQueues>> = (0..workers).map(|_| Mutex::default()).collect();
        tiles
            .par_iter()
            // One task per tile: rayon's adaptive splitting stopped at a few pieces, one
            // thread left alone with costly tiles (see `bench::jobs::Job::run`).
            .with_max_len(1)
            .map(|t| {
                let k = rayon::current_thread_index().unwrap_or(0) % workers;
                let mut w = queues[k].lock().unwrap_or_else(|e| e.into_inner());
                let r = render_tile(scene, &cam, accel, t, o, &mut w);
                bar.inc(1);
                r
            })
            .collect::<Vec<_>>()
    };
    let results = match rayon::ThreadPoolBuilder::new()
        .num_threads(o.threads)
        .build()
    {
        Ok(pool) => pool.install(work),
        Err(_) => work(),
    };
    bar.finish_and_clear();
    let mut film = Film::new(o.width, o.height);
    let mut stats = RenderStats::default();
    for (t, (px, st)) in tiles.iter().zip(results) {
        stats.add(&st);
        for y in 0..t.h {
            for x in 0..t.w {
                film.pixels[((t.y0 + y) * o.width + t.x0 + x) as usize] =
                    px[(y * t.w + x) as usize];
            }
        }
    }
    stats.seconds = start.elapsed().as_secs_f64();
    (film, stats)
}

fn progress_bar(on: bool, n: u64) -> indicatif::ProgressBar {
    if !on {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(n);
    if let Ok(s) = indicatif::ProgressStyle::with_template(
        "{spinner} rendering [{bar:40}] {pos}/{len} tiles, {elapsed} elapsed, ~{eta} left",
    ) {
        b.set_style(s.progress_chars("=> "));
    }
    b
}

/// A worker's queues, reused from tile to tile. Each stage clears what it fills, so a tile
/// starts from empty queues. Their memory is allocated a few times per thread, not grown
/// from nothing in every tile: before, a 640×480 render of the recursive scene made 98.9 k
/// reallocations, and their copies were 92 M of its 5.40 G instructions.
#[derive(Default)]
struct TileQueues {
    q: PathQueue,
    next: PathQueue,
    shadow: ShadowQueue,
    hits: HitBatch,
    lit: LitStage,
}

/// The hits that light can reach, [`LANES`] at a time for [`light`], and the lit terms of
/// the block, light by light. A block is lit as soon as it is full, while its hits are in
/// the L1 cache. (480×270 render of the recursive scene: a whole queue of 76-byte records
/// gathered lane by lane cost 43 M instructions more than these columns, a block of them
/// 35 M.)
#[derive(Default)]
struct LitStage {
    block: LitBlock,
    lights: Vec<LightLanes>,
}

fn render_tile(
    scene: &Scene,
    cam: &PinholeCamera,
    accel: &dyn Intersector,
    t: &Tile,
    o: &RenderOptions,
    w: &mut TileQueues,
) -> (Vec<Vec3>, RenderStats) {
    let start = Instant::now();
    let (mut traced, mut shaded) = (std::time::Duration::ZERO, std::time::Duration::ZERO);
    let mut acc = vec![Vec3::ZERO; (t.w * t.h) as usize];
    let mut st = RenderStats::default();
    let TileQueues {
        q,
        next,
        shadow,
        hits,
        lit,
    } = w;
    generate(cam, t, o.width, o.spp, q);
    st.primary = q.len() as u64;
    for depth in 0..=o.max_depth {
        if q.is_empty() {
            break;
        }
        q.seal();
        // Bounces ≥ 1 are sorted unless coherent already (stage 2, outside the trace time).
        let order = if depth == 0 {
            None
        } else {
            st.secondary += q.len() as u64;
            queue_order(&q.rays)
        };
        let t0 = Instant::now();
        if depth == 0 {
            accel.intersect(&q.rays, hits, o.mode, Coherence::Coherent);
        } else {
            let inc = Coherence::Incoherent;
            match order {
                Some(order) => accel.intersect_ordered(&q.rays, &order, hits, o.mode, inc),
                None => accel.intersect(&q.rays, hits, o.mode, inc),
            }
        }
        traced += t0.elapsed();
        next.clear();
        let ts = Instant::now();
        let recurse = depth < o.max_depth;
        st.nonfinite += shade(scene, q, hits, recurse, &mut acc, lit, shadow, next);
        shaded += ts.elapsed();
        st.shadow += shadow.len() as u64;
        traced += trace_shadows(accel, shadow, o.mode, &mut acc);
        st.nonfinite += guard(&mut acc);
        std::mem::swap(q, next);
    }
    let inv = 1.0 / o.spp as f32;
    for p in &mut acc {
        *p *= inv;
    }
    st.trace_seconds = traced.as_secs_f64();
    st.shade_seconds = shaded.as_secs_f64();
    st.tile_seconds = start.elapsed().as_secs_f64();
    (acc, st)
}

/// Pixels per packet block, `(w, h)`: about [`LANES`] samples in a near-square block (4×4
/// pixels at 16 lanes and 1 spp), so a coherent packet is a tile, not a 16×1 sliver of a
/// row (teapot 262 k, 1920×1080 camera rays: 15 % fewer node visits per ray, primary
/// packets 1.05-1.08×).
fn packet_block(spp: u32) -> (u32, u32) {
    let pixels = (LANES as u32 / spp.max(1)).max(1);
    let w = 1u32 << pixels.ilog2().div_ceil(2);
    (w, (pixels / w).max(1))
}

/// Stage 1: camera rays for every sample of every pixel of the tile, weight 1, in blocks of
/// [`packet_block`] pixels (row by row within a block, the samples of a pixel together).
/// Each pixel's samples keep their order, so its sum is the same whatever the block.
fn generate(cam: &PinholeCamera, t: &Tile, width: u32, spp: u32, q: &mut PathQueue) {
    q.clear();
    let (bw, bh) = packet_block(spp);
    for by in (0..t.h).step_by(bh as usize) {
        for bx in (0..t.w).step_by(bw as usize) {
            for y in by..(by + bh).min(t.h) {
                for x in bx..(bx + bw).min(t.w) {
                    let (gx, gy) = (t.x0 + x, t.y0 + y);
                    let pixel = gy * width + gx;
                    for s in 0..spp {
                        let (sx, sy) = sample_offset(pixel, s, spp);
                        q.push(
                            cam.ray(gx as f32 + sx, gy as f32 + sy),
                            y * t.w + x,
                            Vec3::ONE,
                        );
                    }
                }
            }
        }
    }
}

/// Stage 3: shade every hit of the queue. Misses add `weight · background`; hits add
/// `weight · ambient` at once, go by blocks of `lit` to [`light`] (one shadow ray per lit
/// light into `shadow`), and (when `recurse`) queue reflection/refraction rays whose weight
/// stays above the cut. Returns the number of non-finite contributions dropped.
#[allow(clippy::too_many_arguments)] // the stage's queues, each its own
#[must_use = "the count of dropped non-finite contributions feeds the render's warning"]
fn shade(
    scene: &Scene,
    q: &PathQueue,
    hits: &HitBatch,
    recurse: bool,
    acc: &mut [Vec3],
    lit: &mut LitStage,
    shadow: &mut ShadowQueue,
    next: &mut PathQueue,
) -> u64 {
    let mut dropped = 0u64;
    shadow.clear();
    lit.block.clear();
    let min_w = scene.settings.min_weight;
    for i in 0..q.len() {
        let (px, w) = (q.pixel[i], q.weight[i]);
        let h = hits.get(i);
        if !h.is_hit() {
            dropped += add(acc, px, w * scene.settings.background);
            continue;
        }
        let ray = q.rays.get(i);
        let d = ray.dir.normalize();
        let s = surface(scene, &ray, &h);
        let m = &scene.materials[s.material];
        dropped += add(acc, px, w * ambient(m, s.color, scene.settings.ambient));
        let lit_origin = s.spawn_point(true);
        let h = LitHit {
            origin: lit_origin,
            ng: s.ng,
            ns: s.ns,
            v: -d,
            color: s.color,
            weight: w,
            kd: m.kd,
            ks: m.ks,
            shininess: m.shininess,
            pixel: px,
        };
        if lit.block.push(&h) {
            dropped += light(scene, lit, shadow);
        }
        if !recurse {
            continue;
        }
        let b = bounce(m, &s, d);
        if let Some((dir, k)) = b.reflect {
            let nw = w * k;
            if nw.max_element() >= min_w {
                // Reflected rays leave on the lit side: from the shadow rays' origin.
                next.push(Ray::new(lit_origin, dir, 0.0, f32::INFINITY), px, nw);
            }
        }
        if let Some((dir, k)) = b.refract {
            let nw = w * k;
            if nw.max_element() >= min_w {
                next.push(
                    Ray::new(s.spawn_point(false), dir, 0.0, f32::INFINITY),
                    px,
                    nw,
                );
            }
        }
    }
    if !lit.block.is_empty() {
        dropped += light(scene, lit, shadow);
    }
    dropped
}

/// Stage 3, second half: the direct light of a block of hits, the whole block at once for
/// each light ([`direct_lanes`]), and one shadow ray per lit light carrying
/// `weight · direct`, queued hit by hit and light by light as the hit-by-hit loop queued
/// them, so the pixels' sums are bit for bit the same (the images of every scene in
/// `scenes/` are byte-identical to the loop's). Empties the block; returns the number of
/// non-finite contributions dropped.
#[must_use = "the count of dropped non-finite contributions feeds the render's warning"]
fn light(scene: &Scene, lit: &mut LitStage, shadow: &mut ShadowQueue) -> u64 {
    let LitStage { block, lights } = lit;
    let lanes = block.lanes();
    lights.clear();
    lights.extend(
        scene
            .lights
            .iter()
            .map(|l| direct_lanes(&lanes, l.position, l.color)),
    );
    let mut dropped = 0u64;
    for j in 0..block.len() {
        let (o, px) = (block.origin(j), block.pixel(j));
        for (li, (l, t)) in scene.lights.iter().zip(lights.iter()).enumerate() {
            dropped += (t.nonfinite >> j & 1) as u64;
            if t.queued >> j & 1 == 1 {
                let ray = Ray::new(o, l.position - o, 0.0, 1.0 - 1e-4);
                shadow.push(li, ray, px, t.radiance.lane(j));
            }
        }
    }
    block.clear();
    dropped
}

/// Stage 4: the occlusion of the shadow queue, one batch per light, and the direct light of
/// every unblocked shadow ray into its pixel, in the order the rays were queued. Returns
/// the time spent in the intersector.
fn trace_shadows(
    accel: &dyn Intersector,
    shadow: &mut ShadowQueue,
    mode: TraceMode,
    acc: &mut [Vec3],
) -> std::time::Duration {
    let mut traced = std::time::Duration::ZERO;
    for q in &mut shadow.lights {
        seal(&mut q.rays, &mut q.staged);
        let t0 = Instant::now();
        accel.occluded(&q.rays, &mut q.occluded, mode, Coherence::Incoherent);
        traced += t0.elapsed();
    }
    for &(l, k) in &shadow.seq {
        let (q, k) = (&shadow.lights[l as usize], k as usize);
        if !q.occluded[k] {
            acc[q.pixel[k] as usize] += q.radiance[k];
        }
    }
    traced
}

/// Guard: a non-finite value never reaches the framebuffer. Sets such pixels to zero and
/// returns how many there were; the scan is one `is_finite` a register of lanes, and a
/// pixel at a time only in a register that holds a non-finite value.
#[must_use = "the count of dropped non-finite pixels feeds the render's warning"]
fn guard(acc: &mut [Vec3]) -> u64 {
    let flat: &[f32] = wide::bytemuck::cast_slice(acc);
    let mut blocks = flat.chunks_exact(LANES);
    let clean = blocks.by_ref().all(|c| bits(!load(c, 0).is_finite()) == 0)
        && blocks.remainder().iter().all(|x| x.is_finite());
    if clean {
        return 0;
    }
    let mut n = 0;
    for p in acc.iter_mut() {
        if !p.is_finite() {
            *p = Vec3::ZERO;
            n += 1;
        }
    }
    n
}

/// Adds a contribution to a pixel unless it is NaN or infinite (returns 1 then).
#[inline]
#[must_use = "the count of dropped non-finite contributions feeds the render's warning"]
fn add(acc: &mut [Vec3], px: u32, c: Vec3) -> u64 {
    if c.is_finite() {
        acc[px as usize] += c;
        0
    } else {
        1
    }
}

/// Sort key of a ray, 12 bits: the direction octant first (opposite octants never share a
/// packet), then the origin's 3-bit-per-axis Morton code within `[lo, lo + 1/inv_ext]`.
/// 4096 cells hold about 16 rays each in a 64 k-ray queue: a packet's worth. Finer keys
/// (7-bit Morton, quantised direction) measured no faster in packets and cost radix passes.
#[inline]
pub fn sort_key(o: Vec3, d: Vec3, lo: Vec3, inv_ext: Vec3) -> u32 {
    let oct = (d.x < 0.0) as u32 | ((d.y < 0.0) as u32) << 1 | ((d.z < 0.0) as u32) << 2;
    let g = ((o - lo) * (inv_ext * 7.999)).clamp(Vec3::ZERO, Vec3::splat(7.0));
    let (x, y, z) = (g.x as u32, g.y as u32, g.z as u32);
    let morton = spread3(x) | spread3(y) << 1 | spread3(z) << 2;
    oct << 9 | morton
}

/// Spreads 3 bits so that two zero bits follow each.
#[inline]
fn spread3(x: u32) -> u32 {
    (x & 1) | (x & 2) << 2 | (x & 4) << 4
}

/// Number of distinct keys.
const CELLS: usize = 1 << 12;

/// Stage 2: the permutation that orders `rays` by [`sort_key`], a stable counting sort over
/// 4096 cells (bounds, keys, count, place). 64 k-ray reflection queue of the teapot:
/// 5 ns/ray (it was 28 ns/ray before the SIMD key loop and the run-wise count).
#[must_use]
pub fn sort_order(rays: &RayBatch) -> Vec<u32> {
    order_of(&keys(rays))
}

/// A queue whose rays, in the order given, form runs of one [`sort_key`] this long on
/// average is traced as given: its packets are already coherent.
pub const COHERENT_RUN: usize = 2 * LANES;

/// Stage 2 of a bounce: the order in which a queue is traced, `None` for the order given.
/// The keys are computed either way (1.5 ns/ray); when the queue's rays already come in runs
/// of one key averaging [`COHERENT_RUN`] or more, sorting them only breaks packets up at
/// cell boundaries. Teapot 262 k, bench queues of 64 k rays (then): reflection, refraction and
/// shadow rays from the camera hits run 80-240 rays long and are kept as given; gens 2-4
/// run 6-19 and random rays 1, and are sorted.
#[must_use]
pub fn queue_order(rays: &RayBatch) -> Option<Vec<u32>> {
    let k = keys(rays);
    let runs = runs(&k).count();
    if runs * COHERENT_RUN <= k.len() {
        None
    } else {
        Some(order_of(&k))
    }
}

/// [`sort_key`] of every ray of the batch, within the bounds of its origins.
fn keys(rays: &RayBatch) -> Vec<u16> {
    let (lo, hi) = origin_bounds(rays);
    let inv = Vec3::ONE / (hi - lo).max(Vec3::splat(1e-30));
    let mut keys = vec![0u16; rays.len()];
    origin_keys(rays, lo, inv, &mut keys);
    keys
}

/// The stable counting sort of `keys`: the permutation that orders them.
fn order_of(keys: &[u16]) -> Vec<u32> {
    let n = keys.len();
    // Coherent queues hold long runs of one key; counting and placing a run at once keeps
    // the per-ray increments of one counter from queueing behind each other in memory.
    let mut start = vec![0u32; CELLS + 1];
    for (k, len) in runs(keys) {
        start[k as usize + 1] += len;
    }
    for c in 0..CELLS {
        start[c + 1] += start[c];
    }
    let mut out = vec![0u32; n];
    let mut i = 0u32;
    for (k, len) in runs(keys) {
        let s = start[k as usize] as usize;
        for (j, o) in out[s..s + len as usize].iter_mut().enumerate() {
            *o = i + j as u32;
        }
        start[k as usize] += len;
        i += len;
    }
    out
}

/// The runs of equal keys, in order: (key, length).
fn runs(keys: &[u16]) -> impl Iterator<Item = (u16, u32)> + '_ {
    keys.chunk_by(|a, b| a == b).map(|r| (r[0], r.len() as u32))
}

/// Bounds of the finite ray origins, per axis (a non-finite coordinate is skipped).
fn origin_bounds(rays: &RayBatch) -> (Vec3, Vec3) {
    let axis = |c: &[f32]| {
        let (inf, ninf) = (F32s::splat(f32::INFINITY), F32s::splat(f32::NEG_INFINITY));
        let (mut lo, mut hi) = (inf, ninf);
        let mut blocks = c.chunks_exact(LANES);
        for b in &mut blocks {
            let x = F32s::new(b.try_into().expect("LANES floats"));
            let ok = x.is_finite();
            lo = lo.fast_min(ok.select(x, inf));
            hi = hi.fast_max(ok.select(x, ninf));
        }
        let lanes = lo.to_array().into_iter().zip(hi.to_array());
        let r = lanes.fold((f32::INFINITY, f32::NEG_INFINITY), |r, (l, h)| {
            (r.0.min(l), r.1.max(h))
        });
        let tail = blocks.remainder().iter().filter(|x| x.is_finite());
        tail.fold(r, |r, &x| (r.0.min(x), r.1.max(x)))
    };
    let (x, y, z) = (axis(&rays.ox), axis(&rays.oy), axis(&rays.oz));
    (Vec3::new(x.0, y.0, z.0), Vec3::new(x.1, y.1, z.1))
}

/// [`sort_key`] of every ray, `LANES` rays at a time (the tail one by one). Measured on
/// 64 k-ray reflection queues: 1.5 ns/ray, against 7.3 for the scalar loop
/// (and 8.5 → 1.4 ns/ray for [`origin_bounds`]).
fn origin_keys(rays: &RayBatch, lo: Vec3, inv: Vec3, keys: &mut [u16]) {
    let n = rays.len();
    let full = n - n % LANES;
    let zero = F32s::splat(0.0);
    let seven = F32s::splat(7.0);
    // `fast_max(x, 0)` returns 0 for a NaN `x`, as `sort_key`'s clamp and cast do.
    let cell = |c: &[f32], i: usize, lo: f32, inv: f32| -> I32s {
        ((load(c, i) - F32s::splat(lo)) * F32s::splat(inv * 7.999))
            .fast_max(zero)
            .fast_min(seven)
            .fast_trunc_int()
    };
    let spread3 =
        |x: I32s| (x & I32s::splat(1)) | (x & I32s::splat(2)) << 2 | (x & I32s::splat(4)) << 4;
    let neg =
        |c: &[f32], i: usize, bit: f32| load(c, i).simd_lt(zero).select(F32s::splat(bit), zero);
    for i in (0..full).step_by(LANES) {
        let oct: I32s = (neg(&rays.dx, i, 1.0) + neg(&rays.dy, i, 2.0) + neg(&rays.dz, i, 4.0))
            .fast_trunc_int();
        let (x, y, z) = (
            cell(&rays.ox, i, lo.x, inv.x),
            cell(&rays.oy, i, lo.y, inv.y),
            cell(&rays.oz, i, lo.z, inv.z),
        );
        let k: I32s = oct << 9 | spread3(x) | spread3(y) << 1 | spread3(z) << 2;
        for (dst, &k) in keys[i..i + LANES].iter_mut().zip(k.to_array().iter()) {
            *dst = k as u16;
        }
    }
    for i in full..n {
        let r = rays.get(i);
        keys[i] = sort_key(r.org, r.dir, lo, inv) as u16;
    }
}

#[cfg(test)]
#[path = "wavefront_tests.rs"]
mod tests;
