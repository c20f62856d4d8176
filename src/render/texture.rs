//! Solid (3D) textures (Dolezal, Pic. 5), evaluated at the object-space hit point, so a pattern
//! moves with its object and has no seams.

use super::noise::turbulence;
use crate::scene::{Texture, TextureKind};
use glam::Vec3;

/// Colour of the texture at object-space point `q`.
pub fn eval(t: &Texture, q: Vec3) -> Vec3 {
    let s = q / t.scale;
    let k = match t.kind {
        // Alternating unit cubes.
        TextureKind::Checker => {
            let f = s.floor();
            ((f.x as i64 + f.y as i64 + f.z as i64) & 1) as f32
        }
        // Veins: 0.5 + 0.5 sin(π (x + turbulence · turb(q))).
        TextureKind::Marble => {
            let phase = std::f32::consts::PI * (s.x + t.turbulence * turbulence(s, t.octaves));
            0.5 + 0.5 * phase.sin()
        }
        // Rings around the y axis: fract(r + turbulence · turb(q)), sharpened.
        TextureKind::Wood => {
            let r = (s.x * s.x + s.z * s.z).sqrt() * 4.0 + t.turbulence * turbulence(s, t.octaves);
            let f = r - r.floor();
            (f * std::f32::consts::TAU)
                .sin()
                .mul_add(0.5, 0.5)
                .powf(3.0)
        }
    };
    t.colors[0].lerp(t.colors[1], k.clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tex(kind: TextureKind) -> Texture {
        Texture {
            kind,
            scale: 0.5,
            colors: [Vec3::ZERO, Vec3::ONE],
            turbulence: 2.0,
            octaves: 4,
        }
    }

    #[test]
    fn textures_are_deterministic_and_in_range() {
        for kind in [TextureKind::Checker, TextureKind::Marble, TextureKind::Wood] {
            let t = tex(kind);
            let mut r = crate::math::rng::SplitMix(4);
            let mut seen_lo = false;
            let mut seen_hi = false;
            for _ in 0..2000 {
                let q = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 4.0 - 2.0;
                let c = eval(&t, q);
                assert!(c.min_element() >= 0.0 && c.max_element() <= 1.0);
                if kind == TextureKind::Checker {
                    // Cells of side `scale`: the parity of the cell's integer coordinates.
                    let cell = |x: f32| (x / 0.5).floor() as i64;
                    let odd = (cell(q.x) + cell(q.y) + cell(q.z)).rem_euclid(2) == 1;
                    assert_eq!(c, if odd { Vec3::ONE } else { Vec3::ZERO }, "{q}");
                } else {
                    // Solid noise textures are continuous: a step of 1e-4 changes little.
                    let d = (eval(&t, q + Vec3::splat(1e-4)) - c).abs().max_element();
                    assert!(d < 0.05, "{kind:?} jumps by {d} at {q}");
                }
                seen_lo |= c.x < 0.25;
                seen_hi |= c.x > 0.75;
            }
            assert!(seen_lo && seen_hi, "{kind:?} must use both colours");
        }
    }

    #[test]
    fn checker_alternates_between_neighbour_cells() {
        let t = tex(TextureKind::Checker);
        let a = eval(&t, Vec3::new(0.25, 0.25, 0.25));
        let b = eval(&t, Vec3::new(0.75, 0.25, 0.25));
        assert_ne!(a, b);
        assert_eq!(a, eval(&t, Vec3::new(0.75, 0.75, 0.25)));
    }
}
