//! Reflection and refraction directions (Dolezal §3–4).

use glam::Vec3;

/// Mirror direction of the unit incident direction `i` about the unit normal `n`
/// (Dolezal §3: `R = I + 2N cos α` with `cos α = -N·I`).
#[inline]
pub fn reflect(i: Vec3, n: Vec3) -> Vec3 {
    let cos_a = -n.dot(i);
    i + 2.0 * cos_a * n
}

/// Refracted direction by Snell's law (Dolezal §4: `sin α / sin β = n2 / n1`), for the unit
/// incident direction `i`, the unit normal `n` on the incident side (`n·i < 0`) and
/// `eta = n1 / n2`. `None` beyond the critical angle: total internal reflection.
///
/// `T = eta I + (eta cos α − cos β) N`, `cos β = sqrt(1 − eta² (1 − cos² α))`, Dolezal's
/// formula written with `eta = 1/n` of its notation.
#[inline]
pub fn refract(i: Vec3, n: Vec3, eta: f32) -> Option<Vec3> {
    let cos_a = (-n.dot(i)).clamp(-1.0, 1.0);
    let k = 1.0 - eta * eta * (1.0 - cos_a * cos_a);
    if k < 0.0 {
        return None;
    }
    let cos_b = k.sqrt();
    Some(eta * i + (eta * cos_a - cos_b) * n)
}

/// Schlick's approximation of the Fresnel reflectance at incidence cosine `cos_a` between
/// media with `eta = n1/n2`. Uses the transmitted cosine when leaving the denser medium.
#[inline]
pub fn schlick(cos_a: f32, eta: f32) -> f32 {
    let r0 = ((1.0 - eta) / (1.0 + eta)).powi(2);
    let cos = if eta > 1.0 {
        let k = 1.0 - eta * eta * (1.0 - cos_a * cos_a);
        if k < 0.0 {
            return 1.0;
        }
        k.sqrt()
    } else {
        cos_a
    };
    r0 + (1.0 - r0) * (1.0 - cos).powi(5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflection_keeps_angle_and_plane() {
        let n = Vec3::Y;
        let i = Vec3::new(1.0, -1.0, 0.0).normalize();
        let r = reflect(i, n);
        assert!((r - Vec3::new(1.0, 1.0, 0.0).normalize()).length() < 1e-6);
        assert!((r.length() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn snell_law_holds() {
        let n = Vec3::Y;
        for deg in [0.0f32, 10.0, 30.0, 60.0, 89.0] {
            let a = deg.to_radians();
            let i = Vec3::new(a.sin(), -a.cos(), 0.0);
            let eta = 1.0 / 1.5;
            let t = refract(i, n, eta).expect("entering a denser medium never reflects totally");
            assert!((t.length() - 1.0).abs() < 1e-5);
            let sin_b = t.x;
            // n1 sin α = n2 sin β
            assert!((1.0 * a.sin() - 1.5 * sin_b).abs() < 1e-5, "deg {deg}");
            assert!(t.y < 0.0);
        }
    }

    #[test]
    fn total_internal_reflection_beyond_critical_angle() {
        let n = Vec3::Y; // normal on the incident (glass) side
        let eta = 1.5f32; // glass -> air
        let crit = (1.0 / eta).asin();
        let just_below = crit - 1e-3;
        let just_above = crit + 1e-3;
        let dir = |a: f32| Vec3::new(a.sin(), -a.cos(), 0.0);
        let t = refract(dir(just_below), n, eta).expect("below the critical angle it refracts");
        assert!(t.y.abs() < 0.1, "grazing near the critical angle: {t:?}");
        assert!(refract(dir(just_above), n, eta).is_none());
        assert_eq!(schlick(just_above.cos(), eta), 1.0);
    }

    #[test]
    fn schlick_at_normal_incidence_is_r0() {
        let r = schlick(1.0, 1.0 / 1.5);
        assert!((r - 0.04).abs() < 1e-6);
        assert!(schlick(0.01, 1.0 / 1.5) > 0.9);
    }
}
