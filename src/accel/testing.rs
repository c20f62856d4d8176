//! Test scenes shared by the traversal tests.

use crate::math::rng::SplitMix;
use glam::Vec3;

/// `n` random triangles with corners within `size / 2` of centres uniform in a cube of
/// side `extent`, from `seed`.
pub fn soup(n: usize, seed: u64, extent: f32, size: f32) -> Vec<[Vec3; 3]> {
    let mut r = SplitMix(seed);
    let mut v = |s: f32| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * s;
    (0..n)
        .map(|_| {
            let c = v(extent);
            [c, c + v(size) - size / 2.0, c + v(size) - size / 2.0]
        })
        .collect()
}
