//! Whitted shading (Dolezal §2–4):
//! `I = ka·C·I_a + Σ_visible lights (kd·C·(N·L) + ks·(R·V)ⁿ)·C_light + kR·I_R + kT·I_T`.
//!
//! This module turns one hit into its surface frame, its local terms per light and its
//! secondary directions; the wavefront decides which rays to trace.

use crate::accel::{Hit, Ray};
use crate::math::lanes::{bits, F32s, Vec3s, LANES};

use crate::math::optics::{reflect, refract, schlick};
use crate::scene::{DirectPatch, Material, Scene};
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

/// Builds the surface frame of a hit: its geometric part ([`frame`]), then its shading
/// normal, material and colour ([`shading`]).
pub fn surface(scene: &Scene, ray: &Ray, hit: &Hit) -> Surface {
    let f = frame(scene, ray, hit);
    let (ns, material, color) = shading(scene, ray, hit, &f);
    Surface {
        p: f.p,
        p_err: f.p_err,
        ng: f.ng,
        ns,
        entering: f.entering,
        material,
        color,
    }
}

/// What a hit's triangle and ray alone give: the hit point, its error bound and the unit
/// geometric normal, as wound and on the incident side. The shading stage computes it
/// a block of hits at a time (`super::frame::frames`, bit for bit this function).
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub p: Vec3,
    pub p_err: Vec3,
    /// `(p1 − p0) × (p2 − p0)` normalised (`+Z` for a degenerate triangle).
    pub raw_ng: Vec3,
    pub ng: Vec3,
    pub entering: bool,
    /// The vertex normals interpolated at the hit and normalised (`raw_ng` where they
    /// cancel): the shading normal of objects with neither flat normals nor patches.
    pub n_smooth: Vec3,
}

/// The geometric frame of a hit.
pub fn frame(scene: &Scene, ray: &Ray, hit: &Hit) -> Frame {
    if let Some(d) = scene.direct_of(hit.prim) {
        return direct_frame(d, ray, hit);
    }
    let tri = scene.mesh.tris[scene.triangle_of(hit.prim).expect("a hit")];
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
    let raw_ng = (p1 - p0).cross(p2 - p0).normalize_or(Vec3::Z);
    let entering = raw_ng.dot(ray.dir) < 0.0;
    let [n0, n1, n2] = tri.map(|i| scene.mesh.normals[i as usize]);
    Frame {
        p,
        p_err,
        raw_ng,
        ng: if entering { raw_ng } else { -raw_ng },
        entering,
        n_smooth: (n0 * w + n1 * hit.u + n2 * hit.v).normalize_or(raw_ng),
    }
}

/// The frame of `hit` on the direct patch `d` (its prim, [`Scene::direct`]): the point
/// `Q(u, v)` at the hit's patch parameters, evaluated in f64 and rounded once, its
/// rounding bound, and the analytic normal `∂Q/∂u × ∂Q/∂v` (Dolezal §5), turned outward by
/// the patch's vote, as both the geometric and the shading normal.
pub fn direct_frame(d: &DirectPatch, ray: &Ray, hit: &Hit) -> Frame {
    use crate::geometry::subpatch::{eval_grid, grid};
    let (q, qu, qv) = eval_grid(&grid(&d.patch), hit.u as f64, hit.v as f64);
    let p = q.as_vec3();
    // One rounding of an f64 point on the surface: γ7·max|p| covers it with room, and is
    // the floor the triangle frames use.
    let p_err = glam::Vec3::splat(GAMMA7 * p.abs().max_element());
    let n = qu.cross(qv);
    let n = if n.length() > 1e-12 * qu.length().max(qv.length()).powi(2) {
        n.normalize().as_vec3()
    } else {
        // A collapsed edge (the lid knob's pole, the bottom's centre): the limit normal.
        d.patch.normal(hit.u, hit.v)
    };
    let raw_ng = if d.outward { n } else { -n };
    let entering = raw_ng.dot(ray.dir) < 0.0;
    Frame {
        p,
        p_err,
        raw_ng,
        ng: if entering { raw_ng } else { -raw_ng },
        entering,
        n_smooth: raw_ng,
    }
}

/// The rest of a hit's surface: the unit shading normal on the side of `f.ng`, the
/// material index and the surface colour (material colour or solid texture at the
/// object-space point).
pub fn shading(scene: &Scene, ray: &Ray, hit: &Hit, f: &Frame) -> (Vec3, usize, Vec3) {
    let obj = scene.object_of(hit.prim);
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
        f.raw_ng
    } else if let Some(e) = exact {
        e.n
    } else if let Some((patch, uv)) = scene.patch_at(hit) {
        patch.normal(uv[0], uv[1])
    } else {
        f.n_smooth
    };
    let p_shade = exact.map_or(f.p, |e| e.p);
    // Shading normal on the same side as the geometric one.
    let ns = if ns_raw.dot(f.ng) < 0.0 {
        -ns_raw
    } else {
        ns_raw
    };
    let m = &scene.materials[obj.material];
    let color = match &m.texture {
        Some(t) => super::texture::eval(t, obj.world_to_object.transform_point3(p_shade)),
        None => m.color,
    };
    (ns, obj.material, color)
}

/// `γ7 = 7ε / (1 − 7ε)` with ε = 2⁻²⁴, the bound on seven chained roundings.
pub const GAMMA7: f32 = 7.0 * (f32::EPSILON * 0.5) / (1.0 - 7.0 * (f32::EPSILON * 0.5));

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
        m.ks * spec_pow(rv.max(0.0), m.shininess)
    } else {
        0.0
    };
    (m.kd * ndl * color + Vec3::splat(spec)) * light
}

/// Largest exponent [`spec_pow`] raises by squaring: 16 bits.
const WHOLE_POW_MAX: f32 = 65535.0;

/// `x^n`, the specular lobe's power `(R·V)ⁿ`. For a whole `n` up to `WHOLE_POW_MAX`
/// (every shipped shininess is whole) by repeated squaring in `f64`, rounded once to
/// `f32`: the product's relative error is at most about `2n · 2⁻⁵³` (below 10⁻¹¹ at
/// `n = 300`), far under half an `f32` ulp, so the result is `xⁿ` correctly rounded but
/// for the rarest ties, as glibc's `powf` (which also works in `f64`) gives it (test). Any
/// other `n` goes to `powf`. The lanes form ([`direct_lanes`]) squares a whole block at
/// once; glibc's `powf` was 4-6 % of a 1080p render of the recursive scene.
#[inline]
pub fn spec_pow(x: f32, n: f32) -> f32 {
    if let Some(k) = whole_exponent(n) {
        // Left to right over the exponent's bits: square, then multiply where a bit is set.
        let b = x as f64;
        let mut r = 1.0f64;
        for bit in (0..u32::BITS - k.leading_zeros()).rev() {
            r *= r;
            if k >> bit & 1 == 1 {
                r *= b;
            }
        }
        r as f32
    } else {
        x.powf(n)
    }
}

/// `n` as the whole exponent [`spec_pow`] squares by, if it is one.
#[inline(always)]
fn whole_exponent(n: f32) -> Option<u32> {
    ((0.0..=WHOLE_POW_MAX).contains(&n) && n.fract() == 0.0).then_some(n as u32)
}

/// [`spec_pow`] of the lanes of `want`, bit for bit: the whole exponents squared in `f64`
/// lanes (eight a register), branch-free over the bits of the largest (a lane whose
/// exponent has fewer squares 1 first, exactly); the others by `powf` one lane at a time.
#[inline]
fn spec_pow_lanes(x: &[f32; LANES], n: &[f32; LANES], want: u32) -> [f32; LANES] {
    use wide::f64x8;
    let whole: [Option<u32>; LANES] = std::array::from_fn(|j| whole_exponent(n[j]));
    let k: [f64; LANES] = std::array::from_fn(|j| whole[j].map_or(0.0, |k| k as f64));
    let top = k.iter().fold(0u32, |a, &b| a | b as u32);
    let mut p = [0.0f64; LANES];
    for (h, out) in p.chunks_exact_mut(8).enumerate() {
        let xs = f64x8::new(std::array::from_fn(|j| x[8 * h + j] as f64));
        let mut rem = f64x8::new(std::array::from_fn(|j| k[8 * h + j]));
        let mut r = f64x8::splat(1.0);
        for bit in (0..u32::BITS - top.leading_zeros()).rev() {
            let step = f64x8::splat((1u32 << bit) as f64);
            r *= r;
            let set = rem.simd_ge(step);
            r = set.select(r * xs, r);
            rem = set.select(rem - step, rem);
        }
        out.copy_from_slice(&r.to_array());
    }
    std::array::from_fn(|j| {
        if want >> j & 1 == 0 {
            0.0
        } else if whole[j].is_some() {
            p[j] as f32
        } else {
            x[j].powf(n[j])
        }
    })
}

/// What the direct term of a block of hits needs, lane `j` for hit `j`: the shadow rays'
/// origin, the frame, the unit direction to the viewer, the surface colour, the path
/// weight and the material's `kd`, `ks` and `n`. The shading stage fills it from the
/// block's [`Frames`](super::frame::Frames) and its per-hit colours and materials.
#[derive(Clone, Copy, Debug)]
pub struct LitLanes {
    pub origin: Vec3s,
    pub ng: Vec3s,
    pub ns: Vec3s,
    pub v: Vec3s,
    pub color: Vec3s,
    pub weight: Vec3s,
    pub kd: F32s,
    pub ks: F32s,
    pub shininess: F32s,
    /// Bit `j` set for the lanes that hold a hit; the others hold values of no meaning.
    pub filled: u32,
}

/// The lit terms of one light for a block of hits: `weight · direct` per lane, the lanes
/// whose shadow ray is to be traced, and the lanes whose term is not finite (dropped).
pub struct LightLanes {
    pub radiance: Vec3s,
    pub queued: u32,
    pub nonfinite: u32,
}

/// `glam`'s `Vec3::dot` lane by lane, unfused ([`Vec3s::dot_glam`]; `Vec3s::dot` fuses,
/// and would not give the scalar path's bits).
#[inline(always)]
fn dot(a: Vec3s, b: Vec3s) -> F32s {
    a.dot_glam(b)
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
/// IEEE operations in its order (`direct` with `glam`'s dot, division and [`spec_pow`]), so the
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
    let want = (0..LANES).fold(0u32, |m, j| {
        let (rv, ks, n) = (rv_a[j], ks_a[j], sh_a[j]);
        m | ((ndl_bits >> j & 1 == 1 && ks > 0.0 && (rv > 0.0 || n <= 0.0)) as u32) << j
    });
    let spec = if want == 0 {
        zero
    } else {
        let base = rv_a.map(|rv| rv.max(0.0));
        let p = spec_pow_lanes(&base, &sh_a, want);
        F32s::new(std::array::from_fn(|j| {
            if want >> j & 1 == 1 {
                ks_a[j] * p[j]
            } else {
                0.0
            }
        }))
    };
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

/// What [`bounce`] needs of a block of hits, lane `j` for hit `j`: the unit ray
/// direction, the normals on the incident side, and the material's coefficients.
#[derive(Clone, Copy, Debug)]
pub struct BounceIn {
    pub d: Vec3s,
    pub ns: Vec3s,
    pub ng: Vec3s,
    pub kr: F32s,
    pub kt: F32s,
    pub ior: F32s,
    /// Bit `j`: the ray is entering its object; its material reweights by Fresnel.
    pub entering: u32,
    pub fresnel: u32,
}

/// [`Bounce`] of a block: the directions in every lane, the coefficients, and the lanes
/// that have each ray.
#[derive(Clone, Copy, Debug)]
pub struct BounceLanes {
    pub reflect_dir: Vec3s,
    pub kr: F32s,
    pub refract_dir: Vec3s,
    pub kt: F32s,
    pub reflect: u32,
    pub refract: u32,
}

/// [`bounce`] for the hits of `mask` in lanes, bit for bit (test): glam's unfused dot
/// products and [`reflect`]/[`refract`]'s operations in their order; Schlick's term, in
/// the few lanes that need it, is the scalar [`schlick`].
pub fn bounce_lanes(b: &BounceIn, mask: u32) -> BounceLanes {
    let (zero, one) = (F32s::splat(0.0), F32s::splat(1.0));
    let scale = |a: Vec3s, s: F32s| Vec3s::new(s * a.x, s * a.y, s * a.z);
    let clamp = |x: F32s, lo: F32s, hi: F32s| {
        let x = x.simd_lt(lo).select(lo, x);
        x.simd_gt(hi).select(hi, x)
    };
    let entering = crate::math::lanes::mask_from_bits(b.entering);
    let eta = entering.select(one / b.ior, b.ior);
    let (mut kr, mut kt) = (b.kr, b.kt);
    let fresnel = b.fresnel & bits(kt.simd_gt(zero)) & mask;
    if fresnel != 0 {
        let cos = clamp(-dot(b.d, b.ns), zero, one).to_array();
        let eta_a = eta.to_array();
        let f = F32s::new(std::array::from_fn(|j| {
            if fresnel >> j & 1 == 1 {
                schlick(cos[j], eta_a[j])
            } else {
                0.0
            }
        }));
        let m = crate::math::lanes::mask_from_bits(fresnel);
        kr = m.select(kr + kt * f, kr);
        kt = m.select(kt * (one - f), kt);
    }
    // refract(d, ns, eta): T = eta d + (eta cos α − cos β) ns, none where k < 0.
    let cos_a = clamp(-dot(b.ns, b.d), F32s::splat(-1.0), one);
    let k = one - eta * eta * (one - cos_a * cos_a);
    let t = scale(b.d, eta) + scale(b.ns, eta * cos_a - k.sqrt());
    let transmits = kt.simd_gt(zero);
    let through = transmits & !k.simd_lt(zero) & dot(t, b.ng).simd_lt(zero);
    // Total internal reflection (or a direction under the surface): kT goes to kR.
    let tir = transmits & !through;
    kr = tir.select(kr + kt, kr);
    kt = tir.select(zero, kt);
    let reflect_about = |n: Vec3s| b.d + scale(n, F32s::splat(2.0) * -dot(n, b.d));
    let r = reflect_about(b.ns);
    let above = dot(r, b.ng).simd_gt(zero);
    let rg = reflect_about(b.ng);
    let r = Vec3s::new(
        above.select(r.x, rg.x),
        above.select(r.y, rg.y),
        above.select(r.z, rg.z),
    );
    BounceLanes {
        reflect_dir: r.normalize_glam(),
        kr,
        refract_dir: t.normalize_glam(),
        kt,
        reflect: bits(kr.simd_gt(zero)) & mask,
        refract: bits(through) & mask,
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
#[path = "shade_tests.rs"]
mod tests;
