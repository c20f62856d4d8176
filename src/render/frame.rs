//! The geometric frames of a block of hits, [`LANES`] at a time: for each lane, what
//! [`frame`](super::shade::frame) computes from the triangle and the ray (hit point, error
//! bound, normals, interpolated vertex normal), the unit ray direction, and the two spawn
//! points ([`offset_origin`](super::shade::offset_origin) on either side). Lane by lane
//! these are the scalar path's IEEE operations in its order (glam's dot and cross without
//! fused multiply-adds, its division and square root), so every lane is bit for bit the
//! scalar result (test): the image does not change, while the square roots and divisions
//! of a block run in one register each instead of a chain per hit.

use super::shade::GAMMA7;
use crate::accel::{HitBatch, RayBatch};
use crate::math::lanes::{bits, set_lanes, F32s, I32s, Vec3s, LANES};

use crate::scene::Scene;

/// The frames of one block of a queue; lanes outside the block's hit mask hold values of
/// no meaning.
#[derive(Clone, Copy, Debug)]
pub struct Frames {
    /// Hit point from the barycentrics.
    pub p: Vec3s,
    /// Per-component bound on the rounding error of `p`.
    pub p_err: Vec3s,
    /// The triangle's unit normal as wound (`+Z` where degenerate).
    pub raw_ng: Vec3s,
    /// `raw_ng` turned to the incident side.
    pub ng: Vec3s,
    /// Bit `j`: ray `j` arrived on the side the winding faces.
    pub entering: u32,
    /// Unit ray direction.
    pub d: Vec3s,
    /// The interpolated vertex normals, normalised (`raw_ng` where they cancel).
    pub n_smooth: Vec3s,
    /// Spawn point on the incident side (shadow and reflected rays) and on the other side
    /// (refracted rays).
    pub outside: Vec3s,
    pub inside: Vec3s,
}

/// Frames of rays `start..start + LANES` of `rays` (fewer at the end) whose bit is set in
/// `hit_mask`; every such ray has a hit in `hits`.
pub fn frames(
    scene: &Scene,
    rays: &RayBatch,
    hits: &HitBatch,
    start: usize,
    hit_mask: u32,
) -> Frames {
    // Gather: the three vertices of each hit's triangle, its barycentrics, its ray and its
    // three vertex normals.
    let base = scene.prim_base();
    let direct_mask = if base == 0 {
        0
    } else {
        set_lanes(hit_mask).fold(0u32, |m, j| {
            m | ((hits.prim[start + j] < base as i32) as u32) << j
        })
    };
    let mut g = [[0.0f32; LANES]; 23];
    for j in set_lanes(hit_mask & !direct_mask) {
        let i = start + j;
        let tri = scene.mesh.tris[hits.prim[i] as usize - base];
        for (k, &vi) in tri.iter().enumerate() {
            let (v, n) = (
                scene.mesh.positions[vi as usize],
                scene.mesh.normals[vi as usize],
            );
            g[3 * k][j] = v.x;
            g[3 * k + 1][j] = v.y;
            g[3 * k + 2][j] = v.z;
            g[14 + 3 * k][j] = n.x;
            g[15 + 3 * k][j] = n.y;
            g[16 + 3 * k][j] = n.z;
        }
        g[9][j] = hits.u[i];
        g[10][j] = hits.v[i];
        g[11][j] = rays.dx[i];
        g[12][j] = rays.dy[i];
        g[13][j] = rays.dz[i];
    }
    let c = |k: usize| F32s::new(g[k]);
    let v3 = |k: usize| Vec3s::new(c(k), c(k + 1), c(k + 2));
    let (p0, p1, p2) = (v3(0), v3(3), v3(6));
    let (u, v) = (c(9), c(10));
    let dir = v3(11);

    let w = F32s::splat(1.0) - u - v;
    let p = p0 * w + p1 * u + p2 * v;
    let gamma = F32s::splat(GAMMA7);
    let floor = gamma * max_element(max3(max3(abs3(p0), abs3(p1)), abs3(p2)));
    let sum = abs3(p0 * w) + abs3(p1 * u) + abs3(p2 * v);
    let p_err = max3(sum * gamma, Vec3s::new(floor, floor, floor));
    let raw_ng = normalize_or(cross(p1 - p0, p2 - p0), Vec3s::splat(glam::Vec3::Z));
    let n_smooth = normalize_or(v3(14) * w + v3(17) * u + v3(20) * v, raw_ng);
    let entering = dot(raw_ng, dir).simd_lt(F32s::splat(0.0));
    let ng = Vec3s::new(
        entering.select(raw_ng.x, -raw_ng.x),
        entering.select(raw_ng.y, -raw_ng.y),
        entering.select(raw_ng.z, -raw_ng.z),
    );
    let d = dir.normalize_glam();
    let mut f = Frames {
        p,
        p_err,
        raw_ng,
        ng,
        entering: bits(entering) & hit_mask,
        d,
        n_smooth,
        outside: offset_origin(p, ng, p_err),
        inside: offset_origin(p, -ng, p_err),
    };
    if direct_mask != 0 {
        put_direct(&mut f, scene, rays, hits, start, direct_mask);
    }
    f
}

/// Lanes of direct patch hits: the scalar [`direct_frame`](super::shade::direct_frame)
/// written into their lanes (the patch's f64 evaluation has no lanes form).
fn put_direct(
    f: &mut Frames,
    scene: &Scene,
    rays: &RayBatch,
    hits: &HitBatch,
    start: usize,
    mask: u32,
) {
    use super::shade::offset_origin as scalar_offset;
    let mut cols = vectors(f).map(|v| [v.x.to_array(), v.y.to_array(), v.z.to_array()]);
    for j in set_lanes(mask) {
        let (ray, hit) = (rays.get(start + j), hits.get(start + j));
        let d = scene.direct_of(hit.prim).expect("a direct prim");
        let s = super::shade::direct_frame(d, &ray, &hit);
        let vals = [
            s.p,
            s.p_err,
            s.raw_ng,
            s.ng,
            ray.dir.normalize(),
            s.n_smooth,
            scalar_offset(s.p, s.ng, s.p_err),
            scalar_offset(s.p, -s.ng, s.p_err),
        ];
        for (c, v) in cols.iter_mut().zip(vals) {
            c[0][j] = v.x;
            c[1][j] = v.y;
            c[2][j] = v.z;
        }
        f.entering = (f.entering & !(1 << j)) | ((s.entering as u32) << j);
    }
    for (v, c) in vectors(f).into_iter().zip(cols) {
        *v = Vec3s::new(F32s::new(c[0]), F32s::new(c[1]), F32s::new(c[2]));
    }
}

/// The vector fields of a block's frames, in the order [`put_direct`] fills them.
fn vectors(f: &mut Frames) -> [&mut Vec3s; 8] {
    [
        &mut f.p,
        &mut f.p_err,
        &mut f.raw_ng,
        &mut f.ng,
        &mut f.d,
        &mut f.n_smooth,
        &mut f.outside,
        &mut f.inside,
    ]
}

/// glam's `Vec3::dot`, unfused ([`Vec3s::dot_glam`]).
#[inline(always)]
fn dot(a: Vec3s, b: Vec3s) -> F32s {
    a.dot_glam(b)
}

/// glam's `Vec3::cross` (multiplication commutes exactly, so `Vec3s::cross` is the same).
#[inline(always)]
fn cross(a: Vec3s, b: Vec3s) -> Vec3s {
    a.cross(b)
}

#[inline(always)]
fn abs3(a: Vec3s) -> Vec3s {
    Vec3s::new(a.x.abs(), a.y.abs(), a.z.abs())
}

/// glam's `Vec3::max`, `if a > b { a } else { b }` per component.
#[inline(always)]
fn max1(a: F32s, b: F32s) -> F32s {
    a.simd_gt(b).select(a, b)
}

#[inline(always)]
fn max3(a: Vec3s, b: Vec3s) -> Vec3s {
    Vec3s::new(max1(a.x, b.x), max1(a.y, b.y), max1(a.z, b.z))
}

/// glam's `Vec3::max_element`: `max(max(x, y), z)`.
#[inline(always)]
fn max_element(a: Vec3s) -> F32s {
    max1(max1(a.x, a.y), a.z)
}

/// glam's `Vec3::normalize_or(fallback)`: `a · (1 / |a|)` where that reciprocal is finite
/// and positive, else `fallback`.
#[inline(always)]
fn normalize_or(a: Vec3s, fallback: Vec3s) -> Vec3s {
    let rcp = F32s::splat(1.0) / dot(a, a).sqrt();
    let ok = rcp.is_finite() & rcp.simd_gt(F32s::splat(0.0));
    Vec3s::new(
        ok.select(a.x * rcp, fallback.x),
        ok.select(a.y * rcp, fallback.y),
        ok.select(a.z * rcp, fallback.z),
    )
}

/// [`offset_origin`](super::shade::offset_origin) in lanes.
#[inline(always)]
fn offset_origin(p: Vec3s, n: Vec3s, err: Vec3s) -> Vec3s {
    let d = max1(
        dot(abs3(n), err),
        F32s::splat(GAMMA7) * max_element(abs3(p)),
    );
    let o = p + n * d;
    Vec3s::new(away(o.x, n.x), away(o.y, n.y), away(o.z, n.z))
}

/// `x.next_up()` where `dir > 0`, `x.next_down()` where `dir < 0`, else `x`, in lanes
/// (Rust's definitions): one step in the bit pattern, away from zero or towards it by the
/// signs of `x` and `dir`; a zero steps to the smallest subnormal of `dir`'s sign; a NaN,
/// and an infinity in the direction of the step, stay.
#[inline(always)]
pub fn away(x: F32s, dir: F32s) -> F32s {
    let zero = F32s::splat(0.0);
    let (up, down) = (dir.simd_gt(zero), dir.simd_lt(zero));
    let (pos, neg) = (x.simd_gt(zero), x.simd_lt(zero));
    let int = |m: F32s| -> I32s { wide::bytemuck::cast(m) };
    // A true mask is −1: plus one in the pattern away from zero, minus one towards it.
    let delta = int((up & neg) | (down & pos)) - int((up & pos) | (down & neg));
    let stepped: F32s = wide::bytemuck::cast(int(x) + delta);
    let tiny = up.select(
        F32s::splat(f32::from_bits(1)),
        F32s::splat(f32::from_bits(0x8000_0001)),
    );
    let out = x.simd_eq(zero).select(tiny, stepped);
    let inf = F32s::splat(f32::INFINITY);
    let stays = !(up | down) | (up & x.simd_eq(inf)) | (down & x.simd_eq(-inf)) | x.simd_ne(x);
    stays.select(x, out)
}

#[cfg(test)]
mod tests {
    use super::super::shade::{frame, offset_origin as scalar_offset};
    use super::*;
    use crate::accel::{Hit, Ray};
    use crate::math::rng::SplitMix;
    use glam::Vec3;

    fn scalar_away(x: f32, dir: f32) -> f32 {
        if dir > 0.0 {
            x.next_up()
        } else if dir < 0.0 {
            x.next_down()
        } else {
            x
        }
    }

    #[test]
    fn away_is_next_up_and_next_down_bit_for_bit() {
        let specials = [
            0.0f32,
            -0.0,
            f32::from_bits(1),
            -f32::from_bits(1),
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1.0,
            -1.0,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            1e-39,
            -3.5e30,
        ];
        let dirs = [1.0f32, -1.0, 0.0, -0.0, f32::NAN, 1e-30, -f32::INFINITY];
        let mut r = SplitMix(11);
        let mut xs: Vec<f32> = specials.to_vec();
        xs.extend((0..4000).map(|_| f32::from_bits(r.next_u64() as u32)));
        for (k, chunk) in xs.chunks(LANES).enumerate() {
            let mut a = [0.0f32; LANES];
            let mut ds = [0.0f32; LANES];
            for (j, &x) in chunk.iter().enumerate() {
                a[j] = x;
                ds[j] = dirs[(j + k) % dirs.len()];
            }
            let got = away(F32s::new(a), F32s::new(ds)).to_array();
            for j in 0..chunk.len() {
                let want = scalar_away(a[j], ds[j]);
                assert!(
                    got[j].to_bits() == want.to_bits() || (got[j].is_nan() && want.is_nan()),
                    "x {:e} ({:#x}) dir {}: {:e} against {:e}",
                    a[j],
                    a[j].to_bits(),
                    ds[j],
                    got[j],
                    want
                );
            }
        }
    }

    /// Every lane of [`frames`] against the scalar [`frame`], the normalised direction and
    /// the two spawn points, bit for bit, on the hits of rays at a real scene: partial
    /// blocks, misses in the mask's gaps, both sides of the surfaces.
    #[test]
    fn frames_are_the_scalar_frames_bit_for_bit() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/recursive.toml");
        let scene = crate::scene::load(&path, &Default::default()).unwrap();
        let accel =
            crate::accel::NativeIntersector::new(&scene.triangles(), Default::default()).unwrap();
        let mut r = SplitMix(3);
        let mut rays = RayBatch::default();
        let (lo, hi) = (Vec3::new(-6.0, 0.5, -5.0), Vec3::new(6.0, 6.0, 8.0));
        for _ in 0..6000 {
            let o = lo + (hi - lo) * Vec3::new(r.next_f32(), r.next_f32(), r.next_f32());
            let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 2.0 - 1.0;
            rays.push(Ray::new(
                o,
                d * (0.5 + 3.0 * r.next_f32()),
                0.0,
                f32::INFINITY,
            ));
        }
        let mut hits = crate::accel::HitBatch::default();
        use crate::accel::Intersector;
        let mode = crate::accel::TraceMode::Single;
        accel.intersect(&rays, &mut hits, mode, crate::accel::Coherence::Incoherent);
        let (mut checked, mut entering, mut leaving) = (0, 0, 0);
        for start in (0..rays.len()).step_by(LANES) {
            let n = LANES.min(rays.len() - start);
            let mask = (0..n)
                .filter(|&j| hits.prim[start + j] >= 0)
                .fold(0u32, |m, j| m | 1 << j);
            let f = frames(&scene, &rays, &hits, start, mask);
            for j in (0..n).filter(|&j| mask >> j & 1 == 1) {
                let (ray, hit): (Ray, Hit) = (rays.get(start + j), hits.get(start + j));
                let s = frame(&scene, &ray, &hit);
                let b = |v: Vec3| v.to_array().map(f32::to_bits);
                assert_eq!(b(f.p.lane(j)), b(s.p), "ray {}", start + j);
                assert_eq!(b(f.p_err.lane(j)), b(s.p_err));
                assert_eq!(b(f.raw_ng.lane(j)), b(s.raw_ng));
                assert_eq!(b(f.ng.lane(j)), b(s.ng));
                assert_eq!(b(f.n_smooth.lane(j)), b(s.n_smooth));
                assert_eq!(f.entering >> j & 1 == 1, s.entering);
                assert_eq!(b(f.d.lane(j)), b(ray.dir.normalize()));
                assert_eq!(b(f.outside.lane(j)), b(scalar_offset(s.p, s.ng, s.p_err)));
                assert_eq!(b(f.inside.lane(j)), b(scalar_offset(s.p, -s.ng, s.p_err)));
                checked += 1;
                if s.entering {
                    entering += 1;
                } else {
                    leaving += 1;
                }
            }
            assert_eq!(f.entering & !mask, 0);
        }
        assert!(
            checked > 2000 && entering > 150 && leaving > 150,
            "{checked} {entering} {leaving}"
        );
    }
}
