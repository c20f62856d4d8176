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
pub use super::options::{RenderOptions, RenderStats};
use super::queues::{PathQueue, Samples, ShadowQueue};
use super::shade::{
    ambient, bounce_lanes, direct_lanes, shading, BounceIn, Frame, LightLanes, LitLanes,
};
use super::sort::queue_order;
use crate::accel::{Coherence, HitBatch, Intersector, Ray, TraceMode};
use crate::math::lanes::{bits, load, set_lanes, F32s, Vec3s, LANES};
use crate::scene::Scene;
use glam::Vec3;
use rayon::prelude::*;
use std::sync::Mutex;
use std::time::Instant;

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

#[cfg(test)]
#[path = "wavefront_tests.rs"]
mod tests;
