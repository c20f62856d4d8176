//! Pinhole camera and stratified pixel samples.

use crate::accel::Ray;
use crate::math::lanes::{F32s, Vec3s};
use crate::math::rng::unit;
use crate::scene::Camera;
use glam::Vec3;

/// Camera frame precomputed for ray generation.
#[derive(Clone, Debug)]
pub struct PinholeCamera {
    origin: Vec3,
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    width: u32,
    height: u32,
}

impl PinholeCamera {
    pub fn new(c: &Camera, width: u32, height: u32) -> Self {
        let forward = (c.look_at - c.position).normalize();
        let right = forward.cross(c.up).normalize();
        let up = right.cross(forward);
        let h = (c.fov.to_radians() * 0.5).tan();
        let aspect = width as f32 / height as f32;
        Self {
            origin: c.position,
            forward,
            right: right * h * aspect,
            up: up * h,
            width,
            height,
        }
    }

    /// The ray through image point `(x, y)` in pixels (origin top-left, y down); unit
    /// direction.
    pub fn ray(&self, x: f32, y: f32) -> Ray {
        let px = 2.0 * x / self.width as f32 - 1.0;
        let py = 1.0 - 2.0 * y / self.height as f32;
        let d = (self.forward + self.right * px + self.up * py).normalize();
        Ray::new(self.origin, d, 0.0, f32::INFINITY)
    }

    /// The rays' common origin.
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// The unit directions of [`ray`](Self::ray) through the image points `(x, y)`, lane
    /// by lane bit for bit (glam's unfused operations in its order).
    pub fn dirs(&self, x: F32s, y: F32s) -> Vec3s {
        let (one, two) = (F32s::splat(1.0), F32s::splat(2.0));
        let px = two * x / F32s::splat(self.width as f32) - one;
        let py = one - two * y / F32s::splat(self.height as f32);
        let d =
            Vec3s::splat(self.forward) + Vec3s::splat(self.right) * px + Vec3s::splat(self.up) * py;
        d.normalize_glam()
    }
}

/// Offset in `[0,1)²` of sample `s` of `spp` in pixel `pixel`: a jittered `m × m` grid
/// (`m = ⌊√spp⌋`) for the first `m²` samples, uniform jitter for the rest; one sample sits
/// at the pixel centre. Deterministic in its inputs.
pub fn sample_offset(pixel: u32, s: u32, spp: u32) -> (f32, f32) {
    if spp == 1 {
        return (0.5, 0.5);
    }
    let key = ((pixel as u64) << 20 | s as u64) * 2;
    let (jx, jy) = (unit(key), unit(key + 1));
    let m = (spp as f32).sqrt() as u32;
    if s < m * m {
        (
            ((s % m) as f32 + jx) / m as f32,
            ((s / m) as f32 + jy) / m as f32,
        )
    } else {
        (jx, jy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::lanes::LANES;

    #[test]
    fn centre_ray_looks_at_target() {
        let c = Camera {
            position: Vec3::new(0.0, 0.0, 5.0),
            look_at: Vec3::ZERO,
            up: Vec3::Y,
            fov: 40.0,
        };
        let cam = PinholeCamera::new(&c, 200, 100);
        let r = cam.ray(100.0, 50.0);
        assert!((r.dir - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-6);
        // top edge is at half the vertical fov
        let top = cam.ray(100.0, 0.0);
        assert!((top.dir.angle_between(r.dir).to_degrees() - 20.0).abs() < 1e-3);
        assert!(top.dir.y > 0.0);
        assert!(cam.ray(0.0, 50.0).dir.x < 0.0);
    }

    #[test]
    fn lane_directions_are_the_scalar_rays_bit_for_bit() {
        let c = Camera {
            position: Vec3::new(1.5, 4.2, 10.0),
            look_at: Vec3::new(0.0, 1.2, 0.0),
            up: Vec3::Y,
            fov: 40.0,
        };
        let cam = PinholeCamera::new(&c, 1920, 1080);
        let mut r = crate::math::rng::SplitMix(2);
        for _ in 0..500 {
            let xs: [f32; LANES] = std::array::from_fn(|_| r.next_f32() * 1920.0);
            let ys: [f32; LANES] = std::array::from_fn(|_| r.next_f32() * 1080.0);
            let d = cam.dirs(F32s::new(xs), F32s::new(ys));
            for j in 0..LANES {
                let want = cam.ray(xs[j], ys[j]).dir.to_array().map(f32::to_bits);
                assert_eq!(d.lane(j).to_array().map(f32::to_bits), want);
            }
        }
    }

    #[test]
    fn strata_cover_the_pixel() {
        let mut cells = [0; 4];
        for s in 0..4 {
            let (x, y) = sample_offset(9, s, 4);
            assert!((0.0..1.0).contains(&x) && (0.0..1.0).contains(&y));
            cells[(x * 2.0) as usize + 2 * (y * 2.0) as usize] += 1;
        }
        assert_eq!(cells, [1; 4]);
    }
}
