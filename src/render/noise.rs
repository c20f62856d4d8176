//! Gradient (Perlin) noise and turbulence, the basis of the solid textures.

use glam::Vec3;

/// Ken Perlin's reference permutation (2002), doubled to avoid index wrapping.
const PERM: [u8; 256] = [
    151, 160, 137, 91, 90, 15, 131, 13, 201, 95, 96, 53, 194, 233, 7, 225, 140, 36, 103, 30, 69,
    142, 8, 99, 37, 240, 21, 10, 23, 190, 6, 148, 247, 120, 234, 75, 0, 26, 197, 62, 94, 252, 219,
    203, 117, 35, 11, 32, 57, 177, 33, 88, 237, 149, 56, 87, 174, 20, 125, 136, 171, 168, 68, 175,
    74, 165, 71, 134, 139, 48, 27, 166, 77, 146, 158, 231, 83, 111, 229, 122, 60, 211, 133, 230,
    220, 105, 92, 41, 55, 46, 245, 40, 244, 102, 143, 54, 65, 25, 63, 161, 1, 216, 80, 73, 209, 76,
    132, 187, 208, 89, 18, 169, 200, 196, 135, 130, 116, 188, 159, 86, 164, 100, 109, 198, 173,
    186, 3, 64, 52, 217, 226, 250, 124, 123, 5, 202, 38, 147, 118, 126, 255, 82, 85, 212, 207, 206,
    59, 227, 47, 16, 58, 17, 182, 189, 28, 42, 223, 183, 170, 213, 119, 248, 152, 2, 44, 154, 163,
    70, 221, 153, 101, 155, 167, 43, 172, 9, 129, 22, 39, 253, 19, 98, 108, 110, 79, 113, 224, 232,
    178, 185, 112, 104, 218, 246, 97, 228, 251, 34, 242, 193, 238, 210, 144, 12, 191, 179, 162,
    241, 81, 51, 145, 235, 249, 14, 239, 107, 49, 192, 214, 31, 181, 199, 106, 157, 184, 84, 204,
    176, 115, 121, 50, 45, 127, 4, 150, 254, 138, 236, 205, 93, 222, 114, 67, 29, 24, 72, 243, 141,
    128, 195, 78, 66, 215, 61, 156, 180,
];

#[inline]
fn p(i: i32) -> i32 {
    PERM[(i & 255) as usize] as i32
}

#[inline]
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn grad(h: i32, x: f32, y: f32, z: f32) -> f32 {
    let h = h & 15;
    let u = if h < 8 { x } else { y };
    let v = if h < 4 {
        y
    } else if h == 12 || h == 14 {
        x
    } else {
        z
    };
    (if h & 1 == 0 { u } else { -u }) + (if h & 2 == 0 { v } else { -v })
}

/// Improved Perlin noise in about [-1, 1]; zero at integer lattice points.
pub fn perlin(q: Vec3) -> f32 {
    let f = q.floor();
    let (xi, yi, zi) = (f.x as i64 as i32, f.y as i64 as i32, f.z as i64 as i32);
    let (x, y, z) = (q.x - f.x, q.y - f.y, q.z - f.z);
    let (u, v, w) = (fade(x), fade(y), fade(z));
    let a = p(xi) + yi;
    let (aa, ab) = (p(a) + zi, p(a + 1) + zi);
    let b = p(xi + 1) + yi;
    let (ba, bb) = (p(b) + zi, p(b + 1) + zi);
    let lerp = |t: f32, a: f32, b: f32| a + t * (b - a);
    lerp(
        w,
        lerp(
            v,
            lerp(u, grad(p(aa), x, y, z), grad(p(ba), x - 1.0, y, z)),
            lerp(
                u,
                grad(p(ab), x, y - 1.0, z),
                grad(p(bb), x - 1.0, y - 1.0, z),
            ),
        ),
        lerp(
            v,
            lerp(
                u,
                grad(p(aa + 1), x, y, z - 1.0),
                grad(p(ba + 1), x - 1.0, y, z - 1.0),
            ),
            lerp(
                u,
                grad(p(ab + 1), x, y - 1.0, z - 1.0),
                grad(p(bb + 1), x - 1.0, y - 1.0, z - 1.0),
            ),
        ),
    )
}

/// Turbulence: `Σ_{i<octaves} |noise(2ⁱ q)| / 2ⁱ`.
pub fn turbulence(q: Vec3, octaves: u32) -> f32 {
    let mut sum = 0.0;
    let mut f = 1.0;
    for _ in 0..octaves {
        sum += perlin(q * f).abs() / f;
        f *= 2.0;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_zero_on_lattice_and_varies() {
        let mut r = crate::math::rng::SplitMix(1);
        let mut min: f32 = 0.0;
        let mut max: f32 = 0.0;
        for _ in 0..10_000 {
            let q = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 50.0 - 25.0;
            let n = perlin(q);
            assert!(n.abs() <= 1.1, "{n}");
            min = min.min(n);
            max = max.max(n);
        }
        assert!(min < -0.5 && max > 0.5);
        assert_eq!(perlin(Vec3::new(3.0, -2.0, 7.0)), 0.0);
        // Turbulence is the sum of |noise| over octaves of halving weight: one octave is
        // |noise| itself, each octave adds a term in [0, 1.1 / 2^k].
        for _ in 0..1000 {
            let q = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 20.0 - 10.0;
            assert_eq!(turbulence(q, 1), perlin(q).abs());
            for k in 1..6u32 {
                let step = turbulence(q, k + 1) - turbulence(q, k);
                let w = 1.0 / (1u32 << k) as f32;
                assert!(
                    (-1e-6..=1.1 * w + 1e-6).contains(&step),
                    "octave {k}: {step}"
                );
            }
        }
    }
}
