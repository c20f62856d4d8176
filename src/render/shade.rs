//! Whitted shading (seed §2–4):
//! `I = ka·C·I_a + Σ_visible lights (kd·C·(N·L) + ks·(R·V)ⁿ)·C_light + kR·I_R + kT·I_T`.
//!
//! This module turns one hit into its surface frame, its local terms per light and its
//! secondary directions; the wavefront decides which rays to trace.

use crate::accel::{Hit, Ray};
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
/// `v` the unit direction to the viewer.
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
    let away = |x: f32, dir: f32| {
        if dir > 0.0 {
            x.next_up()
        } else if dir < 0.0 {
            x.next_down()
        } else {
            x
        }
    };
    Vec3::new(away(o.x, n.x), away(o.y, n.y), away(o.z, n.z))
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
