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
use super::frame::{frames, Frames};
use super::shade::{
    ambient, bounce_lanes, direct_lanes, shading, BounceIn, Frame, LightLanes, LitLanes,
};
use crate::accel::{Coherence, HitBatch, Intersector, Ray, RayBatch, TraceMode};
use crate::math::lanes::{
    append_lanes, append_lanes_u32, bits, load, set_lanes, F32s, I32s, Vec3s, LANES,
};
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
    /// Appends the camera rays of `s` (weight 1) straight to the sealed columns; nothing
    /// may be staged.
    fn push_camera(&mut self, cam: &PinholeCamera, s: &Samples) {
        debug_assert!(self.staged.is_empty());
        let n = s.n;
        let d = cam.dirs(F32s::new(s.x), F32s::new(s.y));
        let (o, r) = (cam.origin(), &mut self.rays);
        for (col, v) in [
            (&mut r.ox, o.x),
            (&mut r.oy, o.y),
            (&mut r.oz, o.z),
            (&mut r.tnear, 0.0),
        ] {
            col.extend(std::iter::repeat_n(v, n));
        }
        r.tfar.extend(std::iter::repeat_n(f32::INFINITY, n));
        for (col, v) in [(&mut r.dx, d.x), (&mut r.dy, d.y), (&mut r.dz, d.z)] {
            col.extend_from_slice(&v.to_array()[..n]);
        }
        self.pixel.extend_from_slice(&s.pixel[..n]);
        self.weight.extend(std::iter::repeat_n(Vec3::ONE, n));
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
    /// Scratch of `push_block`: per light, the index its next ray gets.
    cursor: Vec<u32>,
}

/// The shadow rays to one light, each with its pixel, its radiance (x, y, z columns) and
/// (once traced) whether it is blocked.
#[derive(Default)]
pub struct LightShadows {
    pub rays: RayBatch,
    pub pixel: Vec<u32>,
    pub radiance: [Vec<f32>; 3],
    pub occluded: Vec<bool>,
}

impl LightShadows {
    /// Radiance of ray `k`.
    #[inline]
    pub fn radiance(&self, k: usize) -> Vec3 {
        let [x, y, z] = &self.radiance;
        Vec3::new(x[k], y[k], z[k])
    }
}

impl ShadowQueue {
    fn clear(&mut self) {
        for l in &mut self.lights {
            l.rays.clear();
            l.pixel.clear();
            l.radiance.iter_mut().for_each(Vec::clear);
        }
        self.seq.clear();
    }

    /// Queues the shadow rays of a block of hits, lane `j` for hit `j`: to each light `li`
    /// at `lights[li].position`, a ray from `origin` in every lane of `terms[li].queued`, carrying
    /// that lane of `terms[li].radiance` to `pixel[j]`. The columns are appended light by
    /// light; `seq` gets the rays hit by hit and, within a hit, light by light.
    fn push_block(
        &mut self,
        origin: Vec3s,
        lights: &[crate::scene::Light],
        terms: &[LightLanes],
        pixel: &[u32; LANES],
    ) {
        if self.lights.len() < lights.len() {
            self.lights.resize_with(lights.len(), LightShadows::default);
        }
        let mut any = 0u32;
        // Each light's queue length before the block: the index of its next ray.
        self.cursor.clear();
        for ((q, l), t) in self.lights.iter_mut().zip(lights).zip(terms) {
            let m = t.queued;
            any |= m;
            self.cursor.push(q.pixel.len() as u32);
            let dir = Vec3s::splat(l.position) - origin;
            let r = &mut q.rays;
            for (col, v) in [
                (&mut r.ox, origin.x),
                (&mut r.oy, origin.y),
                (&mut r.oz, origin.z),
                (&mut r.dx, dir.x),
                (&mut r.dy, dir.y),
                (&mut r.dz, dir.z),
            ] {
                append_lanes(col, v, m);
            }
            let n = m.count_ones() as usize;
            r.tnear.extend(std::iter::repeat_n(0.0, n));
            r.tfar.extend(std::iter::repeat_n(1.0 - 1e-4, n));
            append_lanes_u32(&mut q.pixel, pixel, m);
            let [x, y, z] = &mut q.radiance;
            append_lanes(x, t.radiance.x, m);
            append_lanes(y, t.radiance.y, m);
            append_lanes(z, t.radiance.z, m);
        }
        for j in set_lanes(any) {
            for (li, t) in terms.iter().enumerate() {
                if t.queued >> j & 1 == 1 {
                    self.seq.push((li as u32, self.cursor[li]));
                    self.cursor[li] += 1;
                }
            }
        }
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
    // Each finished tile is copied in from its worker's pixel buffer: no tile keeps its
    // pixels past its own render (a 1080p image is 25 MB of them).
    let film = Mutex::new(Film::new(o.width, o.height));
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
                let st = render_tile(scene, &cam, accel, t, o, &mut w);
                let mut f = film.lock().unwrap_or_else(|e| e.into_inner());
                for (y, row) in w.acc.chunks_exact(t.w as usize).enumerate() {
                    let at = ((t.y0 + y as u32) * o.width + t.x0) as usize;
                    f.pixels[at..at + row.len()].copy_from_slice(row);
                }
                drop(f);
                bar.inc(1);
                st
            })
            .collect::<Vec<_>>()
    };
    let results = crate::pool::with_threads(o.threads, work);
    bar.finish_and_clear();
    let mut stats = RenderStats::default();
    for st in &results {
        stats.add(st);
    }
    stats.seconds = start.elapsed().as_secs_f64();
    (film.into_inner().unwrap_or_else(|e| e.into_inner()), stats)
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
    /// The tile's pixels, row by row; what `render_tile` leaves here is the tile's image.
    acc: Vec<Vec3>,
    q: PathQueue,
    next: PathQueue,
    shadow: ShadowQueue,
    hits: HitBatch,
    lit: LitStage,
}

/// The per-light terms of a block for [`light`], reused from block to block.
#[derive(Default)]
struct LitStage {
    lights: Vec<LightLanes>,
}

fn render_tile(
    scene: &Scene,
    cam: &PinholeCamera,
    accel: &dyn Intersector,
    t: &Tile,
    o: &RenderOptions,
    w: &mut TileQueues,
) -> RenderStats {
    let start = Instant::now();
    let (mut traced, mut shaded) = (std::time::Duration::ZERO, std::time::Duration::ZERO);
    let mut st = RenderStats::default();
    let TileQueues {
        acc,
        q,
        next,
        shadow,
        hits,
        lit,
    } = w;
    acc.clear();
    acc.resize((t.w * t.h) as usize, Vec3::ZERO);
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
        st.nonfinite += shade(scene, q, hits, recurse, acc, lit, shadow, next);
        shaded += ts.elapsed();
        st.shadow += shadow.len() as u64;
        traced += trace_shadows(accel, shadow, o.mode, acc);
        st.nonfinite += guard(acc);
        std::mem::swap(q, next);
    }
    let inv = 1.0 / o.spp as f32;
    for p in acc.iter_mut() {
        *p *= inv;
    }
    st.trace_seconds = traced.as_secs_f64();
    st.shade_seconds = shaded.as_secs_f64();
    st.tile_seconds = start.elapsed().as_secs_f64();
    st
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
/// Each pixel's samples keep their order, so its sum is the same whatever the block. The
/// directions are computed [`LANES`] samples at a time ([`PinholeCamera::dirs`]) and go
/// straight into the queue's columns.
fn generate(cam: &PinholeCamera, t: &Tile, width: u32, spp: u32, q: &mut PathQueue) {
    q.clear();
    let (bw, bh) = packet_block(spp);
    let mut s = Samples::default();
    for by in (0..t.h).step_by(bh as usize) {
        for bx in (0..t.w).step_by(bw as usize) {
            for y in by..(by + bh).min(t.h) {
                for x in bx..(bx + bw).min(t.w) {
                    let (gx, gy) = (t.x0 + x, t.y0 + y);
                    let pixel = gy * width + gx;
                    for k in 0..spp {
                        let (sx, sy) = sample_offset(pixel, k, spp);
                        let j = s.n;
                        (s.x[j], s.y[j], s.pixel[j]) =
                            (gx as f32 + sx, gy as f32 + sy, y * t.w + x);
                        s.n += 1;
                        if s.n == LANES {
                            q.push_camera(cam, &s);
                            s.n = 0;
                        }
                    }
                }
            }
        }
    }
    q.push_camera(cam, &s);
}

/// Up to [`LANES`] camera samples: image point and tile-local pixel.
#[derive(Default)]
struct Samples {
    x: [f32; LANES],
    y: [f32; LANES],
    pixel: [u32; LANES],
    n: usize,
}

/// Stage 3: shade every hit of the queue, [`LANES`] rays at a time. The block's geometric
/// frames, view directions and spawn points are computed in lanes ([`frames`]); then, ray
/// by ray in queue order, misses add `weight · background` and hits add `weight · ambient`
/// (shading normal, material and colour per hit, [`shading`]); the block's hits go to
/// [`light`] (one shadow ray per lit light into `shadow`), and (when `recurse`) queue
/// reflection/refraction rays whose weight stays above the cut. Every contribution is added
/// in the order of the hit-by-hit loop this replaced, so images are bit for bit the same.
/// Returns the number of non-finite contributions dropped.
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
    let set = &scene.settings;
    for start in (0..q.len()).step_by(LANES) {
        let n = LANES.min(q.len() - start);
        let hit_mask = (0..n).fold(0u32, |m, j| m | ((hits.prim[start + j] >= 0) as u32) << j);
        let f = frames(scene, &q.rays, hits, start, hit_mask);
        let mut b = BlockShading::default();
        for j in 0..n {
            let (i, px, w) = (start + j, q.pixel[start + j], q.weight[start + j]);
            if hit_mask >> j & 1 == 0 {
                dropped += add(acc, px, w * set.background);
                continue;
            }
            let (ns, mi, color) = shading(scene, &q.rays.get(i), &hits.get(i), &frame_of(&f, j));
            let m = &scene.materials[mi];
            dropped += add(acc, px, w * ambient(m, color, set.ambient));
            b.put(j, ns, color, w, m, px);
        }
        if hit_mask == 0 {
            continue;
        }
        dropped += light(scene, &f, &b, hit_mask, lit, shadow);
        if !recurse {
            continue;
        }
        let c = |k: usize| F32s::new(b.cols[k]);
        let bounced = bounce_lanes(
            &BounceIn {
                d: f.d,
                ns: Vec3s::new(c(0), c(1), c(2)),
                ng: f.ng,
                kr: c(12),
                kt: c(13),
                ior: c(14),
                entering: f.entering,
                fresnel: b.fresnel,
            },
            hit_mask,
        );
        for j in set_lanes(bounced.reflect | bounced.refract) {
            let (px, w) = (b.pixel[j], q.weight[start + j]);
            if bounced.reflect >> j & 1 == 1 {
                let nw = w * bounced.kr.to_array()[j];
                if nw.max_element() >= set.min_weight {
                    // Reflected rays leave on the lit side: from the shadow rays' origin.
                    let (o, dir) = (f.outside.lane(j), bounced.reflect_dir.lane(j));
                    next.push(Ray::new(o, dir, 0.0, f32::INFINITY), px, nw);
                }
            }
            if bounced.refract >> j & 1 == 1 {
                let nw = w * bounced.kt.to_array()[j];
                if nw.max_element() >= set.min_weight {
                    let (o, dir) = (f.inside.lane(j), bounced.refract_dir.lane(j));
                    next.push(Ray::new(o, dir, 0.0, f32::INFINITY), px, nw);
                }
            }
        }
    }
    dropped
}

/// Lane `j` of a block's frames as the scalar [`Frame`].
#[inline]
fn frame_of(f: &Frames, j: usize) -> Frame {
    Frame {
        p: f.p.lane(j),
        p_err: f.p_err.lane(j),
        raw_ng: f.raw_ng.lane(j),
        ng: f.ng.lane(j),
        entering: f.entering >> j & 1 == 1,
        n_smooth: f.n_smooth.lane(j),
    }
}

/// What shading found per hit of a block, lane by lane: the shading normal, colour and
/// weight (x, y, z each), the material's `kd`, `ks`, `n`, `kR`, `kT` and index of
/// refraction; whether it reweights by Fresnel; the pixel.
#[derive(Default)]
struct BlockShading {
    cols: [[f32; LANES]; 15],
    fresnel: u32,
    pixel: [u32; LANES],
}

impl BlockShading {
    #[allow(clippy::too_many_arguments)] // one hit's fields, each its own
    #[inline]
    fn put(
        &mut self,
        j: usize,
        ns: Vec3,
        color: Vec3,
        weight: Vec3,
        m: &crate::scene::Material,
        px: u32,
    ) {
        let fields = [
            ns.x,
            ns.y,
            ns.z,
            color.x,
            color.y,
            color.z,
            weight.x,
            weight.y,
            weight.z,
            m.kd,
            m.ks,
            m.shininess,
            m.kr,
            m.kt,
            m.ior,
        ];
        for (c, v) in self.cols.iter_mut().zip(fields) {
            c[j] = v;
        }
        self.fresnel = self.fresnel & !(1 << j) | (m.fresnel as u32) << j;
        self.pixel[j] = px;
    }
}

/// Stage 3, second half: the direct light of a block of hits, the whole block at once for
/// each light ([`direct_lanes`]), and one shadow ray per lit light carrying
/// `weight · direct`, queued hit by hit and light by light as the hit-by-hit loop queued
/// them, so the pixels' sums are bit for bit the same. Returns the number of non-finite
/// contributions dropped.
#[must_use = "the count of dropped non-finite contributions feeds the render's warning"]
fn light(
    scene: &Scene,
    f: &Frames,
    b: &BlockShading,
    hit_mask: u32,
    lit: &mut LitStage,
    shadow: &mut ShadowQueue,
) -> u64 {
    let c = |k: usize| F32s::new(b.cols[k]);
    let v3 = |k: usize| Vec3s::new(c(k), c(k + 1), c(k + 2));
    let lanes = LitLanes {
        origin: f.outside,
        ng: f.ng,
        ns: v3(0),
        v: -f.d,
        color: v3(3),
        weight: v3(6),
        kd: c(9),
        ks: c(10),
        shininess: c(11),
        filled: hit_mask,
    };
    let lights = &mut lit.lights;
    lights.clear();
    lights.extend(
        scene
            .lights
            .iter()
            .map(|l| direct_lanes(&lanes, l.position, l.color)),
    );
    let dropped = lights.iter().map(|t| t.nonfinite.count_ones() as u64).sum();
    shadow.push_block(f.outside, &scene.lights, lights, &b.pixel);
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
        let t0 = Instant::now();
        accel.occluded(&q.rays, &mut q.occluded, mode, Coherence::Incoherent);
        traced += t0.elapsed();
    }
    for &(l, k) in &shadow.seq {
        let (q, k) = (&shadow.lights[l as usize], k as usize);
        if !q.occluded[k] {
            acc[q.pixel[k] as usize] += q.radiance(k);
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
