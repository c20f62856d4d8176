//! Ray sets in the RAYS format: camera rays, first-bounce shadow/reflection/refraction rays,
//! random rays, and rays aimed exactly at shared edges and vertices.

use crate::accel::{Coherence, HitBatch, Intersector, Ray, RayBatch, TraceMode};
use crate::math::optics::{reflect, refract};
use crate::math::rng::SplitMix;
use crate::render::camera::{sample_offset, PinholeCamera};
use crate::render::shade::{offset_origin, surface};
use crate::scene::Scene;
use glam::Vec3;
use std::collections::HashMap;

/// Secondary ray kinds made from a bounce.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum BounceKind {
    Shadow,
    Reflection,
    Refraction,
}

/// Camera rays of the scene at `width × height` with `spp` samples, row by row.
pub fn primary(scene: &Scene, width: u32, height: u32, spp: u32) -> RayBatch {
    let cam = PinholeCamera::new(&scene.camera, width, height);
    let mut b = RayBatch::with_capacity((width * height * spp) as usize);
    for y in 0..height {
        for x in 0..width {
            for s in 0..spp {
                let (sx, sy) = sample_offset(y * width + x, s, spp);
                b.push(cam.ray(x as f32 + sx, y as f32 + sy));
            }
        }
    }
    b
}

/// Rays of the next generation from the hits of `rays`: shadow rays to the first light
/// (or above the scene without lights), mirror rays, or refracted rays (ior of the hit
/// material, 1.5 when it has none; total internal reflection gives no ray).
pub fn bounce(
    scene: &Scene,
    accel: &dyn Intersector,
    rays: &RayBatch,
    kind: BounceKind,
) -> RayBatch {
    let mut hits = HitBatch::default();
    accel.intersect(rays, &mut hits, TraceMode::Packets, Coherence::Incoherent);
    let (lo, hi) = scene.bounds();
    let light = scene
        .lights
        .first()
        .map(|l| l.position)
        .unwrap_or((lo + hi) * 0.5 + Vec3::Y * (hi - lo).length());
    let mut out = RayBatch::with_capacity(rays.len());
    for i in 0..rays.len() {
        let h = hits.get(i);
        if !h.is_hit() {
            continue;
        }
        let r = rays.get(i);
        let s = surface(scene, &r, &h);
        let d = r.dir.normalize();
        match kind {
            BounceKind::Shadow => {
                let o = offset_origin(s.p, s.ng);
                out.push(Ray::new(o, light - o, 0.0, 1.0 - 1e-4));
            }
            BounceKind::Reflection => out.push(Ray::new(
                offset_origin(s.p, s.ng),
                reflect(d, s.ns),
                0.0,
                f32::INFINITY,
            )),
            BounceKind::Refraction => {
                let m = &scene.materials[s.material];
                let ior = if m.kt > 0.0 { m.ior } else { 1.5 };
                let eta = if s.entering { 1.0 / ior } else { ior };
                if let Some(t) = refract(d, s.ns, eta) {
                    out.push(Ray::new(offset_origin(s.p, -s.ng), t, 0.0, f32::INFINITY));
                }
            }
        }
    }
    out
}

/// `n` rays with origins uniform in the scene's bounds (grown by 10 %) and directions
/// uniform on the sphere.
pub fn random(scene: &Scene, n: usize, seed: u64) -> RayBatch {
    let (lo, hi) = scene.bounds();
    let (lo, hi) = if lo.is_finite() {
        (lo - (hi - lo) * 0.05, hi + (hi - lo) * 0.05)
    } else {
        (Vec3::splat(-1.0), Vec3::ONE)
    };
    let mut r = SplitMix(seed);
    let mut b = RayBatch::with_capacity(n);
    for _ in 0..n {
        let o = lo + (hi - lo) * Vec3::new(r.next_f32(), r.next_f32(), r.next_f32());
        b.push(Ray::new(o, uniform_dir(&mut r), 0.0, f32::INFINITY));
    }
    b
}

fn uniform_dir(r: &mut SplitMix) -> Vec3 {
    let z = 2.0 * r.next_f32() - 1.0;
    let a = std::f32::consts::TAU * r.next_f32();
    let s = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(s * a.cos(), s * a.sin(), z)
}

/// `n` rays from random points outside the scene's bounding sphere aimed exactly at a point
/// of an interior edge (one shared by two triangles, vertices compared bit-exactly) or at an
/// interior vertex (every edge around it shared). Direction = target − origin, so the
/// target lies at t = 1; `tfar = +inf`. A watertight tracer hits every one at `t <= 1`.
pub fn edges(scene: &Scene, n: usize, seed: u64) -> RayBatch {
    let key = |p: Vec3| p.to_array().map(f32::to_bits);
    let mut edge_count: HashMap<([u32; 3], [u32; 3]), (u32, Vec3, Vec3)> = HashMap::new();
    for i in 0..scene.mesh.tris.len() {
        let t = scene.mesh.triangle(i);
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let (ka, kb) = (key(a), key(b));
            let e = if ka < kb { (ka, kb) } else { (kb, ka) };
            edge_count.entry(e).or_insert((0, a, b)).0 += 1;
        }
    }
    let mut open_vertex: HashMap<[u32; 3], bool> = HashMap::new();
    let mut interior = Vec::new();
    let mut keys: Vec<_> = edge_count.into_iter().collect();
    keys.sort_by(|a, b| a.0.cmp(&b.0));
    for ((ka, kb), (c, a, b)) in keys {
        let open = c != 2;
        for k in [ka, kb] {
            *open_vertex.entry(k).or_insert(false) |= open;
        }
        if !open {
            interior.push((a, b, ka, kb));
        }
    }
    let mut b = RayBatch::with_capacity(n);
    if interior.is_empty() {
        return b;
    }
    let (lo, hi) = scene.bounds();
    let c = (lo + hi) * 0.5;
    let radius = (hi - lo).length().max(1e-6) * 1.5;
    let mut r = SplitMix(seed);
    while b.len() < n {
        let (p, q, kp, kq) = interior[(r.next_u64() % interior.len() as u64) as usize];
        let target = match r.next_u64() % 3 {
            0 if !open_vertex[&kp] => p,
            1 if !open_vertex[&kq] => q,
            _ => p + (q - p) * r.next_f32(),
        };
        let o = c + uniform_dir(&mut r) * radius;
        b.push(Ray::new(o, target - o, 0.0, f32::INFINITY));
    }
    b
}
