//! Whitted shading (seed §2–4):
//! `I = ka·C·I_a + Σ_visible lights (kd·C·(N·L) + ks·(R·V)ⁿ)·C_light + kR·I_R + kT·I_T`.
//!
//! This module turns one hit into its surface frame, its local terms per light and its
//! secondary directions; the wavefront decides which rays to trace.

use crate::accel::{Hit, Ray};
use crate::math::lanes::{bits, F32s, Vec3s, LANES};
use crate::math::optics::{reflect, refract, schlick};
use crate::scene::{Material, Scene};
use glam::Vec3;

/// The surface at a hit, normals turned to face the incoming ray.
#[derive(Clone, Copy, Debug)]
pub struct Surface {
    /// Hit point from the barycentrics (more accurate than `o + t d`).
    pub p: Vec3,
    /// Per-component bound on the rounding error of `p`.
    pub p_err: Vec3,
    /// Unit geometric normal on the incident side.
    pub ng: Vec3,
    /// Unit shading normal on the incident side.
    pub ns: Vec3,
    /// The ray arrived from the side the triangle's winding faces (outside of a closed,
    /// outward-wound object): it is entering the object.
    pub entering: bool,
    pub material: usize,
    /// Surface colour (material colour or solid texture at the object-space point).
    pub color: Vec3,
}

/// Builds the surface frame of a hit.
pub fn surface(scene: &Scene, ray: &Ray, hit: &Hit) -> Surface {
    let prim = hit.prim as usize;
    let tri = scene.mesh.tris[prim];
    let [p0, p1, p2] = tri.map(|i| scene.mesh.positions[i as usize]);
    let w = 1.0 - hit.u - hit.v;
    let p = p0 * w + p1 * hit.u + p2 * hit.v;
    // Interpolation error bound (pbrt-v4, §6.8): γ7 (|w p0| + |u p1| + |v p2|).
    // Floored per component by γ7·max|vertex|: a coordinate can be exact (a hit at the
    // origin of a large quad), yet the next test computes t with the rounding of the
    // vertex coordinates; a start one ulp off the plane would give a self-hit at t = ±0.
    let floor = GAMMA7 * p0.abs().max(p1.abs()).max(p2.abs()).max_element();
    let p_err = (GAMMA7 * ((p0 * w).abs() + (p1 * hit.u).abs() + (p2 * hit.v).abs()))
        .max(Vec3::splat(floor));
    let obj = &scene.objects[scene.tri_object[prim] as usize];
    let raw_ng = (p1 - p0).cross(p2 - p0).normalize_or(Vec3::Z);
    // Refined hits (`refine`) shade with the exact normal at the point on the bicubic
    // surface, and texture there; rays still leave from the triangle's point, the surface
    // they are traced against. Patches with analytic normals shade with the patch's normal
    // ∂Q/∂u × ∂Q/∂v at the hit's patch parameters, not an interpolation of vertex normals
    // (lid knob close-up at steps 12: 0.33 % of pixels off the fine reference by > 0.1,
    // against 0.53 % interpolated and 0.44 % with averaged normals).
    let exact = if obj.refine {
        scene.refine_hit(ray, hit)
    } else {
        None
    };
    let ns_raw = if obj.flat {
        raw_ng
    } else if let Some(e) = exact {
        e.n
    } else if let Some((patch, uv)) = scene.patch_at(hit) {
        patch.normal(uv[0], uv[1])
    } else {
        let [n0, n1, n2] = tri.map(|i| scene.mesh.normals[i as usize]);
        (n0 * w + n1 * hit.u + n2 * hit.v).normalize_or(raw_ng)
    };
    let p_shade = exact.map_or(p, |e| e.p);
    let entering = raw_ng.dot(ray.dir) < 0.0;
    let ng = if entering { raw_ng } else { -raw_ng };
    // Shading normal on the same side as the geometric one.
    let ns = if ns_raw.dot(ng) < 0.0 {
        -ns_raw
    } else {
        ns_raw
    };
    let m = &scene.materials[obj.material];
    let color = match &m.texture {
        Some(t) => super::texture::eval(t, obj.world_to_object.transform_point3(p_shade)),
        None => m.color,
    };
    Surface {
        p,
        p_err,
        ng,
        ns,
        entering,
        material: obj.material,
        color,
    }
}

/// `γ7 = 7ε / (1 − 7ε)` with ε = 2⁻²⁴, the bound on seven chained roundings.
const GAMMA7: f32 = 7.0 * (f32::EPSILON * 0.5) / (1.0 - 7.0 * (f32::EPSILON * 0.5));

impl Surface {
    /// Origin for a ray leaving on the side the geometric normal faces (`outside`) or the
    /// other side: the hit point moved along the normal past its own error bound.
    pub fn spawn_point(&self, outside: bool) -> Vec3 {
        offset_origin(self.p, if outside { self.ng } else { -self.ng }, self.p_err)
    }
}

/// Ambient term `ka · C · I_a`.
pub fn ambient(m: &Material, color: Vec3, ambient: Vec3) -> Vec3 {
    m.ka * color * ambient
}

/// Direct term of one light, before its shadow test: `(kd·C·(N·L) + ks·(R·V)ⁿ)·C_light`,
/// zero where the light is behind the surface. `l` is the unit direction to the light,
/// `v` the unit direction to the viewer. The renderer evaluates it in lanes
/// ([`direct_lanes`]); this scalar form is the definition they are tested against.
pub fn direct(m: &Material, color: Vec3, n: Vec3, v: Vec3, l: Vec3, light: Vec3) -> Vec3 {
    let ndl = n.dot(l);
    if ndl <= 0.0 {
        return Vec3::ZERO;
    }
    let r = reflect(-l, n);
    let rv = r.dot(v);
    // `powf(0, n) = 0` for every n > 0: the call is skipped for lobes facing away.
    let spec = if m.ks > 0.0 && (rv > 0.0 || m.shininess <= 0.0) {
        m.ks * rv.max(0.0).powf(m.shininess)
    } else {
        0.0
    };
    (m.kd * ndl * color + Vec3::splat(spec)) * light
}

/// What the direct term of one hit needs, queued by the shading stage for [`direct_lanes`]:
/// the shadow rays' origin, the frame, the unit direction to the viewer, the surface colour,
/// the path weight, the material's `kd`, `ks` and `n`, and the pixel.
#[derive(Clone, Copy, Debug, Default)]
pub struct LitHit {
    pub origin: Vec3,
    pub ng: Vec3,
    pub ns: Vec3,
    pub v: Vec3,
    pub color: Vec3,
    pub weight: Vec3,
    pub kd: f32,
    pub ks: f32,
    pub shininess: f32,
    pub pixel: u32,
}

/// Up to [`LANES`] [`LitHit`]s, column by column: pushing a hit is one store a field, and
/// [`LitBlock::lanes`] one load a field (a block of records gathered lane by lane cost
/// 46 instructions a hit).
#[derive(Clone, Debug, Default)]
pub struct LitBlock {
    /// Lane `j` of each column is a field of hit `j`, in [`LitHit`]'s order: origin,
    /// ng, ns, v, color and weight (x, y, z each), then kd, ks and shininess.
    cols: [[f32; LANES]; 21],
    pixel: [u32; LANES],
    len: usize,
}

impl LitBlock {
    /// Appends a hit; returns `true` when the block is full.
    #[inline]
    pub fn push(&mut self, h: &LitHit) -> bool {
        let j = self.len;
        let fields = [
            h.origin.x,
            h.origin.y,
            h.origin.z,
            h.ng.x,
            h.ng.y,
            h.ng.z,
            h.ns.x,
            h.ns.y,
            h.ns.z,
            h.v.x,
            h.v.y,
            h.v.z,
            h.color.x,
            h.color.y,
            h.color.z,
            h.weight.x,
            h.weight.y,
            h.weight.z,
            h.kd,
            h.ks,
            h.shininess,
        ];
        for (c, f) in self.cols.iter_mut().zip(fields) {
            c[j] = f;
        }
        self.pixel[j] = h.pixel;
        self.len += 1;
        self.len == LANES
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn clear(&mut self) {
        self.len = 0;
    }
    /// Shadow-ray origin of hit `j`.
    #[inline]
    pub fn origin(&self, j: usize) -> Vec3 {
        Vec3::new(self.cols[0][j], self.cols[1][j], self.cols[2][j])
    }
    #[inline]
    pub fn pixel(&self, j: usize) -> u32 {
        self.pixel[j]
    }
    /// The block in lanes; the lanes past its length hold whatever an earlier block left
    /// there and are not `filled`.
    #[inline]
    pub fn lanes(&self) -> LitLanes {
        let c = |i: usize| F32s::new(self.cols[i]);
        let v = |i: usize| Vec3s::new(c(i), c(i + 1), c(i + 2));
        LitLanes {
            origin: v(0),
            ng: v(3),
            ns: v(6),
            v: v(9),
            color: v(12),
            weight: v(15),
            kd: c(18),
            ks: c(19),
            shininess: c(20),
            filled: ((1u64 << self.len) - 1) as u32,
        }
    }
}

/// A [`LitBlock`] in lanes: lane `j` is its hit `j`.
pub struct LitLanes {
    origin: Vec3s,
    ng: Vec3s,
    ns: Vec3s,
    v: Vec3s,
    color: Vec3s,
    weight: Vec3s,
    kd: F32s,
    ks: F32s,
    shininess: F32s,
    /// Bit `j` set for the lanes that hold a hit.
    filled: u32,
}

/// The lit terms of one light for a block of hits: `weight · direct` per lane, the lanes
/// whose shadow ray is to be traced, and the lanes whose term is not finite (dropped).
pub struct LightLanes {
    pub radiance: Vec3s,
    pub queued: u32,
    pub nonfinite: u32,
}

/// `glam`'s `Vec3::dot` lane by lane: `(x·x' + y·y') + z·z'`, no fused multiply-add
/// (`Vec3s::dot` fuses, and would not give the scalar path's bits).
#[inline(always)]
fn dot(a: Vec3s, b: Vec3s) -> F32s {
    a.x * b.x + a.y * b.y + a.z * b.z
}

#[inline(always)]
fn mul(a: Vec3s, b: Vec3s) -> Vec3s {
    Vec3s::new(a.x * b.x, a.y * b.y, a.z * b.z)
}

#[inline(always)]
fn finite(a: Vec3s) -> F32s {
    a.x.is_finite() & a.y.is_finite() & a.z.is_finite()
}

/// The shading stage's light test and [`direct`] for [`LANES`] hits and one light at
/// `pos` of colour `light`. Per lane, as the scalar stage does: the light at distance 0
/// or at a non-finite distance is skipped, and so is a light on the far side of the
/// geometric normal (`L·Ng ≤ 0`); a term of zero is not queued; a term whose product with
/// the weight is not finite is dropped and counted. Lane by lane these are the scalar path's
/// IEEE operations in its order (`direct` with `glam`'s dot, division and `powf`), so the
/// image is bit for bit the one of the hit-by-hit loop (test); the square root, the three
/// divisions and the dot products of eight hits run in one register each, where the scalar
/// loop waited on each hit's chain of them.
pub fn direct_lanes(h: &LitLanes, pos: Vec3, light: Vec3) -> LightLanes {
    let zero = F32s::splat(0.0);
    let to_light = Vec3s::splat(pos) - h.origin;
    let dist = dot(to_light, to_light).sqrt();
    let reach = dist.simd_ne(zero) & dist.is_finite();
    let l = Vec3s::new(to_light.x / dist, to_light.y / dist, to_light.z / dist);
    // `!(x <= 0)`, not `x > 0`: a NaN passes on, as it does in the scalar tests.
    let facing = !dot(l, h.ng).simd_le(zero);
    let ndl = dot(h.ns, l);
    let lit = !ndl.simd_le(zero);
    // reflect(−l, n) = −l + 2 cos_a n with cos_a = −(n · −l).
    let i = -l;
    let cos_a = -dot(h.ns, i);
    let r = i + h.ns * (F32s::splat(2.0) * cos_a);
    let rv = dot(r, h.v);
    let considered = bits(reach & facing) & h.filled;
    let (rv_a, ks_a, sh_a) = (rv.to_array(), h.ks.to_array(), h.shininess.to_array());
    let ndl_bits = bits(lit) & considered;
    let spec = F32s::new(std::array::from_fn(|j| {
        let (rv, ks, n) = (rv_a[j], ks_a[j], sh_a[j]);
        if ndl_bits >> j & 1 == 1 && ks > 0.0 && (rv > 0.0 || n <= 0.0) {
            ks * rv.max(0.0).powf(n)
        } else {
            0.0
        }
    }));
    let kn = h.kd * ndl;
    let c = Vec3s::new(
        (kn * h.color.x + spec) * F32s::splat(light.x),
        (kn * h.color.y + spec) * F32s::splat(light.y),
        (kn * h.color.z + spec) * F32s::splat(light.z),
    );
    let c = Vec3s::new(
        lit.select(c.x, zero),
        lit.select(c.y, zero),
        lit.select(c.z, zero),
    );
    let radiance = mul(h.weight, c);
    let zero_c = c.x.simd_eq(zero) & c.y.simd_eq(zero) & c.z.simd_eq(zero);
    let ok = finite(radiance);
    LightLanes {
        radiance,
        queued: bits(ok & !zero_c) & considered,
        nonfinite: bits(!ok) & considered,
    }
}

/// Secondary directions and their coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounce {
    pub reflect: Option<(Vec3, f32)>,
    pub refract: Option<(Vec3, f32)>,
}

/// Reflection about the shading normal and refraction by Snell's law. The ratio of indices
/// flips on leaving (`eta = 1/ior` entering, `ior` leaving). Beyond the critical angle the
/// transmitted weight goes to reflection (total internal reflection). With `fresnel`, kR
/// and kT are reweighted by Schlick's term: `kR' = kR + kT F`, `kT' = kT (1 − F)`.
pub fn bounce(m: &Material, s: &Surface, d: Vec3) -> Bounce {
    let mut kr = m.kr;
    let mut kt = m.kt;
    let eta = if s.entering { 1.0 / m.ior } else { m.ior };
    if m.fresnel && kt > 0.0 {
        let f = schlick((-d.dot(s.ns)).clamp(0.0, 1.0), eta);
        kr += kt * f;
        kt *= 1.0 - f;
    }
    let mut t_dir = None;
    if kt > 0.0 {
        match refract(d, s.ns, eta) {
            Some(t) if t.dot(s.ng) < 0.0 => t_dir = Some(t.normalize()),
            _ => {
                kr += kt;
                kt = 0.0;
            }
        }
    }
    let reflect_dir = || {
        let r = reflect(d, s.ns);
        // A shading normal can tilt the mirror direction under the surface: mirror about
        // the geometric normal then.
        if r.dot(s.ng) > 0.0 {
            r
        } else {
            reflect(d, s.ng)
        }
        .normalize()
    };
    Bounce {
        reflect: (kr > 0.0).then(|| (reflect_dir(), kr)),
        refract: t_dir.map(|t| (t, kt)),
    }
}

/// Moves `p` off the surface along the unit normal `n` by the projection of its error bound
/// `err` onto `n` (at least γ7·max|p|), then one more ulp away per component (pbrt-v4, `OffsetRayOrigin`): a
/// ray from there cannot re-hit the surface it leaves, at any scene scale or distance from
/// the origin, and starts no farther off than the hit point's own uncertainty.
pub fn offset_origin(p: Vec3, n: Vec3, err: Vec3) -> Vec3 {
    // A floor of γ7·max|p|: a coordinate can be exact (a hit on the plane y = 0 has no error
    // in y), yet the next intersection test computes t with the rounding of the largest
    // coordinate; one ulp above the plane would leave a tracer a t of ±0.
    let d = n.abs().dot(err).max(GAMMA7 * p.abs().max_element());
    let o = p + n * d;
    Vec3::new(away(o.x, n.x), away(o.y, n.y), away(o.z, n.z))
}

/// `x.next_up()` where `dir > 0`, `x.next_down()` where `dir < 0`, else `x`.
#[inline]
fn away(x: f32, dir: f32) -> f32 {
    if dir > 0.0 {
        x.next_up()
    } else if dir < 0.0 {
        x.next_down()
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mat() -> Material {
        Material {
            ks: 0.0,
            ..Material::default()
        }
    }

    #[test]
    fn lambert_follows_n_dot_l() {
        let m = mat();
        let n = Vec3::Y;
        let v = Vec3::Y;
        for deg in [0.0f32, 30.0, 60.0, 85.0] {
            let a = deg.to_radians();
            let l = Vec3::new(a.sin(), a.cos(), 0.0);
            let c = direct(&m, Vec3::ONE, n, v, l, Vec3::ONE);
            assert!((c.x - m.kd * a.cos()).abs() < 1e-6, "{deg}");
        }
        assert_eq!(direct(&m, Vec3::ONE, n, v, -Vec3::Y, Vec3::ONE), Vec3::ZERO);
    }

    #[test]
    fn specular_peaks_at_mirror_direction() {
        let m = Material {
            kd: 0.0,
            ks: 1.0,
            shininess: 20.0,
            ..Material::default()
        };
        let l = Vec3::new(1.0, 1.0, 0.0).normalize();
        let mirror = Vec3::new(-1.0, 1.0, 0.0).normalize();
        let peak = direct(&m, Vec3::ONE, Vec3::Y, mirror, l, Vec3::ONE).x;
        let off = direct(&m, Vec3::ONE, Vec3::Y, Vec3::Y, l, Vec3::ONE).x;
        assert!((peak - 1.0).abs() < 1e-5 && off < 0.01);
    }

    fn surf(entering: bool) -> Surface {
        Surface {
            p: Vec3::ZERO,
            p_err: Vec3::ZERO,
            ng: Vec3::Y,
            ns: Vec3::Y,
            entering,
            material: 0,
            color: Vec3::ONE,
        }
    }

    #[test]
    fn total_internal_reflection_moves_transmission_to_reflection() {
        let m = Material {
            kr: 0.1,
            kt: 0.8,
            ior: 1.5,
            ..Material::default()
        };
        // Leaving glass at 60° (critical angle ≈ 41.8°).
        let a = 60f32.to_radians();
        let d = Vec3::new(a.sin(), -a.cos(), 0.0);
        let b = bounce(&m, &surf(false), d);
        assert!(b.refract.is_none());
        let (r, k) = b.reflect.unwrap();
        assert!((k - 0.9).abs() < 1e-6);
        assert!(r.y > 0.0);
        // At 30° it refracts, bending away from the normal.
        let a = 30f32.to_radians();
        let b = bounce(&m, &surf(false), Vec3::new(a.sin(), -a.cos(), 0.0));
        let (t, k) = b.refract.unwrap();
        assert!((k - 0.8).abs() < 1e-6);
        assert!((t.x - 1.5 * a.sin()).abs() < 1e-5);
    }

    /// The lane form of the light test and the direct term against the scalar path it
    /// replaced (`wavefront::shade` before `direct_lanes`), bit for bit, on hits that
    /// reach every branch: lights behind the surface, at the hit point, at infinity, lobes
    /// facing away, zero and non-finite weights, materials with and without specular terms.
    #[test]
    fn direct_lanes_is_the_scalar_light_loop_bit_for_bit() {
        let mut r = crate::math::rng::SplitMix(5);
        let unit = |r: &mut crate::math::rng::SplitMix| {
            Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5)
                .normalize_or(Vec3::Y)
        };
        let (mut queued, mut dropped) = (0, 0);
        for round in 0..4000 {
            let n = 1 + round % LANES;
            let block: Vec<LitHit> = (0..n)
                .map(|_| {
                    let ng = unit(&mut r);
                    let ns = (ng + 0.3 * unit(&mut r)).normalize();
                    let w = match r.next_u64() % 16 {
                        0 => Vec3::ZERO,
                        1 => Vec3::splat(f32::INFINITY),
                        2 => Vec3::splat(f32::MAX),
                        _ => Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()),
                    };
                    LitHit {
                        origin: Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 4.0,
                        ng,
                        ns,
                        v: unit(&mut r),
                        color: Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()),
                        weight: w,
                        kd: r.next_f32(),
                        ks: [0.0, 0.5, 1.0][(r.next_u64() % 3) as usize],
                        shininess: [0.0, 1.0, 20.0, 200.0][(r.next_u64() % 4) as usize],
                        pixel: 0,
                    }
                })
                .collect();
            let mut lit = LitBlock::default();
            for h in &block {
                lit.push(h);
            }
            let lanes = lit.lanes();
            let pos = match round % 7 {
                0 => block[0].origin,
                1 => Vec3::splat(f32::INFINITY),
                _ => Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 8.0 - 2.0,
            };
            let light = Vec3::new(0.8, 0.7, 1.0);
            let got = direct_lanes(&lanes, pos, light);
            for (j, h) in block.iter().enumerate() {
                // The scalar loop of the shading stage, verbatim.
                let m = Material {
                    kd: h.kd,
                    ks: h.ks,
                    shininess: h.shininess,
                    ..Material::default()
                };
                let (mut q, mut bad, mut rad) = (false, false, Vec3::ZERO);
                let to_light = pos - h.origin;
                let dist = to_light.length();
                if dist != 0.0 && dist.is_finite() {
                    let ld = to_light / dist;
                    if ld.dot(h.ng) > 0.0 || ld.dot(h.ng).is_nan() {
                        let c = direct(&m, h.color, h.ns, h.v, ld, light);
                        let wc = h.weight * c;
                        if c == Vec3::ZERO || !wc.is_finite() {
                            bad = !wc.is_finite();
                        } else {
                            (q, rad) = (true, wc);
                        }
                    }
                }
                assert_eq!(got.queued >> j & 1 == 1, q, "round {round} lane {j}");
                assert_eq!(got.nonfinite >> j & 1 == 1, bad, "round {round} lane {j}");
                if q {
                    assert_eq!(
                        got.radiance.lane(j).to_array().map(f32::to_bits),
                        rad.to_array().map(f32::to_bits)
                    );
                }
                queued += q as u32;
                dropped += bad as u32;
            }
            assert_eq!(got.queued >> n, 0);
            assert_eq!(got.nonfinite >> n, 0);
        }
        assert!(
            queued > 1000 && dropped > 100,
            "queued {queued}, dropped {dropped}"
        );
    }

    #[test]
    fn offset_scales_with_magnitude() {
        for s in [1e-4f32, 1.0, 1e4, 1e6] {
            let p = Vec3::splat(s);
            let err = GAMMA7 * p.abs() * 3.0;
            let o = offset_origin(p, Vec3::Y, err);
            let moved = o.y - p.y;
            assert!(moved > err.y, "scale {s}: must clear the error bound");
            assert!(moved <= s * 1e-5, "scale {s}: moved {moved}");
            assert_eq!(o.x, p.x);
        }
    }
}
