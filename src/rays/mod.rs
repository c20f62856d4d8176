//! Ray-set generators, shared by `packtrace rays`, `check`, `bench`, the tests and the
//! criterion benches: camera rays, bounce rays (shadow, reflection, refraction) of any
//! generation, uniform random rays, random rays that hit, and rays aimed exactly at shared
//! edges and vertices.

use crate::accel::build::bvh::{BuildError, BuildQuality};
use crate::accel::{Coherence, HitBatch, Intersector, NativeIntersector, Ray, RayBatch, TraceMode};
use crate::math::optics::{reflect, refract};
use crate::math::rng::SplitMix;
use crate::render::camera::{sample_offset, PinholeCamera};
use crate::render::shade::surface;
use crate::scene::Scene;
use glam::Vec3;
use std::collections::HashMap;

/// The ray sets [`make_rays`] makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RayKind {
    /// Camera rays of the scene (row-major, one per pixel centre).
    Primary,
    /// Uniform origins in the scene bounds, uniform directions.
    Random,
    /// Origins on a sphere around the scene, aimed at random points of its surface.
    RandomHit,
    /// Aimed exactly at interior edges and vertices, from outside the bounds.
    Edges,
    /// Shadow rays from the hits of the camera rays to the first light.
    Shadow,
    /// Mirror rays from the hits of the camera rays.
    Reflection,
    /// Refracted rays from the hits of the camera rays.
    Refraction,
    /// Mirror rays of generations 2, 3 and 4, one set (deep bounces).
    Secondary,
}

impl RayKind {
    pub const ALL: [RayKind; 8] = [
        RayKind::Primary,
        RayKind::Random,
        RayKind::RandomHit,
        RayKind::Edges,
        RayKind::Shadow,
        RayKind::Reflection,
        RayKind::Refraction,
        RayKind::Secondary,
    ];
    /// The name the CLI and the JSON reports use.
    pub fn name(self) -> &'static str {
        match self {
            RayKind::Primary => "primary",
            RayKind::Random => "random",
            RayKind::RandomHit => "random-hit",
            RayKind::Edges => "edges",
            RayKind::Shadow => "shadow",
            RayKind::Reflection => "reflection",
            RayKind::Refraction => "refraction",
            RayKind::Secondary => "secondary",
        }
    }
    /// One line on what the set holds, for `--help`.
    pub fn about(self) -> &'static str {
        match self {
            RayKind::Primary => "camera rays of the scene, row-major, one per pixel centre",
            RayKind::Random => {
                "uniform origins in the scene bounds, uniform directions (most miss)"
            }
            RayKind::RandomHit => {
                "origins on a sphere around the scene, each aimed at a random point of a random triangle"
            }
            RayKind::Edges => {
                "aimed exactly at interior edges and vertices, from outside the bounds"
            }
            RayKind::Shadow => {
                "from the hits of the camera rays (or of G-1 mirror bounces) to the first light"
            }
            RayKind::Reflection => {
                "mirror rays from the hits of the camera rays (generation G: G bounces)"
            }
            RayKind::Refraction => "refracted rays from the hits of the camera rays",
            RayKind::Secondary => {
                "mirror rays of generations 2 to 4 in one set (--generation is ignored)"
            }
        }
    }
    /// Whether the set is traced for occlusion (any hit) rather than the nearest hit.
    pub fn occlusion(self) -> bool {
        self == RayKind::Shadow
    }
}

/// Makes a ray set of the given kind: `n` rays for the random and edge kinds (seeded by
/// `seed`), camera-based kinds at `size`, bounce kinds of generation `generation` (1: from
/// the camera hits). Bounce kinds build a native BVH of the scene to find their hits.
pub fn make_rays(
    scene: &Scene,
    kind: RayKind,
    n: usize,
    seed: u64,
    size: (u32, u32),
    generation: u32,
) -> Result<RayBatch, BuildError> {
    Ok(match kind {
        RayKind::Primary => primary(scene, size.0, size.1, 1),
        RayKind::Random => random(scene, n, seed),
        RayKind::RandomHit => random_hit(scene, n, seed)?,
        RayKind::Edges => edges(scene, n, seed),
        RayKind::Secondary => {
            let mut all = RayBatch::default();
            for g in 2..=4 {
                let r = make_rays(scene, RayKind::Reflection, n, seed, size, g)?;
                all.append(&r);
            }
            all
        }
        RayKind::Shadow | RayKind::Reflection | RayKind::Refraction => {
            let accel = scene_accel(scene)?;
            let accel = accel.as_ref();
            let mut rays = primary(scene, size.0, size.1, 1);
            let k = match kind {
                RayKind::Shadow => BounceKind::Shadow,
                RayKind::Reflection => BounceKind::Reflection,
                _ => BounceKind::Refraction,
            };
            for g in 1..=generation {
                // Shadow rays of generation G leave the hits of G - 1 mirror bounces.
                let step = if g < generation && k == BounceKind::Shadow {
                    BounceKind::Reflection
                } else {
                    k
                };
                rays = bounce(scene, accel, &rays, step);
            }
            rays
        }
    })
}

/// The scene's own tracer for the rays that need hits: the native BVH over its triangles,
/// or with direct patches ([`Scene::direct`]) the direct backend over them and the rest.
fn scene_accel(scene: &Scene) -> Result<Box<dyn Intersector + Send>, BuildError> {
    if scene.direct.is_empty() {
        return Ok(Box::new(NativeIntersector::new(
            &scene.triangles(),
            BuildQuality::default(),
        )?));
    }
    Ok(Box::new(scene.direct_intersector()?))
}

/// Secondary ray kinds made from a bounce.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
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
                let o = s.spawn_point(true);
                out.push(Ray::new(o, light - o, 0.0, 1.0 - 1e-4));
            }
            BounceKind::Reflection => out.push(Ray::new(
                s.spawn_point(true),
                reflect(d, s.ns),
                0.0,
                f32::INFINITY,
            )),
            BounceKind::Refraction => {
                let m = &scene.materials[s.material];
                let ior = if m.kt > 0.0 { m.ior } else { 1.5 };
                let eta = if s.entering { 1.0 / ior } else { ior };
                if let Some(t) = refract(d, s.ns, eta) {
                    out.push(Ray::new(s.spawn_point(false), t, 0.0, f32::INFINITY));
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

/// `n` rays that reach the surface, as incoherent work does (a path tracer's bounces, an
/// occlusion query between two objects): origins uniform on a sphere of 1.5× the bounds'
/// half-diagonal around their centre, each aimed at a uniform random point (uniform
/// barycentrics) of a triangle drawn uniformly among those of non-zero area, so `t = 1`
/// lies on that point, and `tfar = +inf`. Only rays that see their target are kept: a
/// candidate whose first hit (native BVH) is another triangle, in front of the target, is
/// drawn again. If fewer than one candidate in 64 sees its target (a scene closed around
/// its triangles), the set is filled with unchecked candidates.
///
/// Weighted by area, 94.8 % of the teapot scene's rays (1 M triangles) aimed at its floor's
/// two triangles; unchecked, 42 % of those aimed at the teapot ended on the floor's
/// underside: one wide node and one leaf per ray, a set that timed per-ray overhead, not
/// traversal. Without triangles of non-zero area: no rays.
pub fn random_hit(scene: &Scene, n: usize, seed: u64) -> Result<RayBatch, BuildError> {
    let tris = scene.triangles();
    // Degenerate triangles (a patch's pole) have no interior to aim at.
    let live: Vec<u32> = (0..tris.len())
        .filter(|&i| {
            let t = &tris[i];
            let area = (t[1] - t[0]).cross(t[2] - t[0]).length();
            area > 0.0 && area.is_finite()
        })
        .map(|i| i as u32)
        .collect();
    // Targets: each direct patch (a uniform point of its parameter square), then each live
    // triangle; prims as the scene's tracer numbers them.
    let base = scene.prim_base();
    let targets = base + live.len();
    let mut out = RayBatch::with_capacity(if targets == 0 { 0 } else { n });
    if targets == 0 {
        return Ok(out);
    }
    let accel = scene_accel(scene)?;
    let (lo, hi) = scene.bounds();
    let c = (lo + hi) * 0.5;
    let radius = (hi - lo).length().max(1e-6) * 0.75;
    let mut r = SplitMix(seed);
    let (mut drawn, mut hits) = (0usize, HitBatch::default());
    while out.len() < n {
        let want = n - out.len();
        let check = drawn < 64 * n;
        let batch = if check { want.max(4096) } else { want };
        let mut cand = RayBatch::with_capacity(batch);
        let mut target = Vec::with_capacity(batch);
        for _ in 0..batch {
            let k = ((r.next_f64() * targets as f64) as usize).min(targets - 1);
            let (mut a, mut b) = (r.next_f32(), r.next_f32());
            let (p, prim) = if k < base {
                (scene.direct[k].patch.eval(a, b), k as i32)
            } else {
                let i = live[k - base] as usize;
                let t = &tris[i];
                if a + b > 1.0 {
                    (a, b) = (1.0 - a, 1.0 - b);
                }
                (
                    t[0] + (t[1] - t[0]) * a + (t[2] - t[0]) * b,
                    (base + i) as i32,
                )
            };
            let o = c + uniform_dir(&mut r) * radius;
            cand.push(Ray::new(o, p - o, 0.0, f32::INFINITY));
            target.push(prim);
        }
        drawn += batch;
        if check {
            accel.intersect(&cand, &mut hits, TraceMode::Packets, Coherence::Incoherent);
        }
        for i in 0..batch {
            if out.len() < n && (!check || hits.prim[i] == target[i]) {
                out.push(cand.get(i));
            }
        }
    }
    Ok(out)
}

fn uniform_dir(r: &mut SplitMix) -> Vec3 {
    let z = 2.0 * r.next_f32() - 1.0;
    let a = std::f32::consts::TAU * r.next_f32();
    let s = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(s * a.cos(), s * a.sin(), z)
}

/// `n` rays from random points outside the scene's bounding sphere aimed exactly at an
/// interior vertex (every edge around it shared by two triangles, vertices compared
/// bit-exactly) or at a point of an edge between two interior vertices. Direction =
/// target − origin, so the target lies at t = 1; `tfar = +inf`. Silhouettes are avoided:
/// every triangle at the target and at the edge's ends faces the ray the same way
/// (|n̂·d̂| > 1e-3, one sign), since a ray grazing a fold, or passing a mesh boundary, may
/// rightly miss a target that rounding moved by an ulp. A watertight tracer hits every one
/// at `t <= 1`. A mesh without shared edges (a soup) gets rays at its own edges and
/// corners instead, which carry no such guarantee.
pub fn edges(scene: &Scene, n: usize, seed: u64) -> RayBatch {
    edge_rays(scene, n, seed, false)
}

/// As [`edges`]; with `vertices_only` every target is a vertex, which (unlike a point of an
/// edge) is exactly representable however far the scene lies from the origin.
pub fn edge_rays(scene: &Scene, n: usize, seed: u64, vertices_only: bool) -> RayBatch {
    type Key = [u32; 3];
    /// Per undirected edge: how many triangles use it, its ends, their normals.
    type EdgeUse = (u32, Vec3, Vec3, Vec<Vec3>);
    let key = |p: Vec3| p.to_array().map(f32::to_bits);
    let mut edge: HashMap<(Key, Key), EdgeUse> = HashMap::new();
    let mut fan: HashMap<Key, (bool, Vec<Vec3>)> = HashMap::new();
    for i in 0..scene.mesh.tris.len() {
        let t = scene.mesh.triangle(i);
        let nrm = (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero();
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let (ka, kb) = (key(a), key(b));
            let e = if ka < kb { (ka, kb) } else { (kb, ka) };
            let rec = edge.entry(e).or_insert((0, a, b, Vec::new()));
            rec.0 += 1;
            rec.3.push(nrm);
            fan.entry(ka).or_insert((false, Vec::new())).1.push(nrm);
        }
    }
    let mut interior: Vec<(Vec3, Vec3, Key, Key, Vec<Vec3>)> = Vec::new();
    let mut boundary = Vec::new();
    let mut list: Vec<_> = edge.into_iter().collect();
    list.sort_by_key(|e| e.0);
    for ((ka, kb), (c, a, b, normals)) in list {
        if c != 2 {
            for k in [ka, kb] {
                if let Some(f) = fan.get_mut(&k) {
                    f.0 = true;
                }
            }
            boundary.push((a, b, ka, kb, normals));
        } else {
            interior.push((a, b, ka, kb, normals));
        }
    }
    // A soup has no shared edges: aim at its own edges and corners then (no hit guarantee).
    let soup = interior.is_empty();
    if soup {
        interior = boundary;
        for f in fan.values_mut() {
            f.0 = false;
        }
    }
    let mut out = RayBatch::with_capacity(n);
    if interior.is_empty() {
        return out;
    }
    let (lo, hi) = scene.bounds();
    let c = (lo + hi) * 0.5;
    let radius = (hi - lo).length().max(1e-6) * 1.5;
    let facing = |ns: &[Vec3], d: Vec3| {
        let d = d.normalize();
        ns.iter().all(|m| m.dot(d) > 1e-3) || ns.iter().all(|m| m.dot(d) < -1e-3)
    };
    let mut r = SplitMix(seed);
    let mut tries = 0usize;
    while out.len() < n && tries < 100 * n + 1000 {
        tries += 1;
        let (p, q, kp, kq, ns) = &interior[(r.next_u64() % interior.len() as u64) as usize];
        let o = c + uniform_dir(&mut r) * radius;
        let pick = if vertices_only {
            r.next_u64() % 2
        } else {
            r.next_u64() % 3
        };
        let (target, normals) = match pick {
            0 if !fan[kp].0 => (*p, &fan[kp].1),
            1 if !fan[kq].0 => (*q, &fan[kq].1),
            _ if vertices_only => continue,
            // Away from the ends: near a vertex the fan around it decides, not this edge.
            _ => (*p + (*q - *p) * (0.01 + 0.98 * r.next_f32()), ns),
        };
        // Edge points must also clear boundaries and silhouettes at the edge's ends (on a
        // short edge, rounding puts the target within reach of a vertex).
        let ends_ok = |k: &Key| !fan[k].0 && facing(&fan[k].1, target - o);
        if facing(normals, target - o) && ends_ok(kp) && ends_ok(kq) {
            out.push(Ray::new(o, target - o, 0.0, f32::INFINITY));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::build::bvh::BuildQuality;
    use crate::accel::{Coherence, HitBatch, Intersector, NativeIntersector, TraceMode};

    /// The shipped teapot scene tessellated at `steps`.
    fn teapot(steps: u32) -> Scene {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/teapot.toml");
        let limits = crate::scene::Limits {
            steps_override: Some(steps),
            ..Default::default()
        };
        crate::scene::load(&path, &limits).unwrap()
    }

    /// On the shipped teapot scene (teapot and a two-triangle floor), random-hit rays are
    /// traversal work: under 1 % end on the floor (area weighting sent 94.8 % there, and
    /// unchecked origins below the floor another 42 % of the rest), and every ray sees its
    /// target: its first hit is at `t = 1` (within rounding; 0.1 % of grazing rays allowed).
    #[test]
    fn random_hit_rays_aim_at_triangles_not_at_area() {
        let scene = teapot(16);
        let tris = scene.triangles();
        // The floor: the object whose triangles are the fewest (two).
        let per_object = |o: u32| scene.tri_object.iter().filter(|&&x| x == o).count();
        let floor_obj = (0..scene.objects.len() as u32)
            .min_by_key(|&o| per_object(o))
            .unwrap();
        assert_eq!(per_object(floor_obj), 2, "the floor is two triangles");
        let native = NativeIntersector::new(&tris, BuildQuality::default()).unwrap();
        let rays = random_hit(&scene, 20_000, 3).unwrap();
        assert_eq!(rays.len(), 20_000);
        let mut hits = HitBatch::default();
        native.intersect(&rays, &mut hits, TraceMode::Packets, Coherence::Incoherent);
        let floor = hits
            .prim
            .iter()
            .filter(|&&p| p >= 0 && scene.tri_object[p as usize] == floor_obj)
            .count();
        assert!(floor < 200, "{floor} of 20 000 rays end on the floor");
        let off = (0..rays.len())
            .filter(|&i| (hits.t[i] - 1.0).abs() > 1e-4 || hits.t[i].is_nan())
            .count();
        // Grazing rays meet their target's plane with an ill-conditioned t: a few ulps of
        // the f32 target point move it by more than 1e-4.
        assert!(
            off <= 20,
            "{off} of 20 000 rays first hit away from their target point"
        );
    }

    /// `trace`'s default path: single rays for random rays that hit (their packets split at
    /// once and visit more nodes per ray than single rays), packets for camera rays, their
    /// shadow rays and the uniform random set, decided from counts on a sample. A rule that
    /// picked by coherence alone would send shadow rays (spread origins) to single rays.
    #[test]
    fn the_default_path_is_single_rays_for_random_hits_and_packets_for_the_rest() {
        let scene = teapot(32);
        let native = NativeIntersector::new(&scene.triangles(), BuildQuality::default()).unwrap();
        let pick = |rays: &RayBatch, occ: bool| {
            native.preferred_mode(rays, None, Coherence::detect(rays), occ)
        };
        let hit = random_hit(&scene, 1 << 14, 5).unwrap();
        assert_eq!(pick(&hit, false), TraceMode::Single);
        let cam = primary(&scene, 160, 120, 1);
        assert_eq!(pick(&cam, false), TraceMode::Packets);
        let shadow = make_rays(&scene, RayKind::Shadow, 0, 0, (160, 120), 1).unwrap();
        assert!(shadow.len() > 1000);
        assert_eq!(pick(&shadow, true), TraceMode::Packets);
        let uniform = random(&scene, 1 << 14, 5);
        assert_eq!(pick(&uniform, false), TraceMode::Packets);
    }
}
