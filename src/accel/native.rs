//! The native backend: our BVH, single-ray and packet kernels behind [`Intersector`].

use super::bvh::{BuildError, BuildQuality, Bvh};
use super::packet::{self, Packet};
use super::stats::{Counters, NoStats, Stats};
use super::triangles::refine_bary;
use super::wide::{collapse, WideNode};
use super::{single, Coherence, Hit, HitBatch, Intersector, Ray, RayBatch, TraceMode};
use crate::math::lanes::LANES;
use glam::Vec3;

/// Native tracer over one BVH.
pub struct NativeIntersector {
    /// The BVH2 (packets) and the triangles.
    pub bvh: Bvh,
    /// The same tree collapsed 8-wide (single rays).
    pub wide: Vec<WideNode>,
    count: usize,
}

impl NativeIntersector {
    pub fn new(tris: &[[Vec3; 3]], quality: BuildQuality) -> Result<Self, BuildError> {
        let bvh = Bvh::build(tris, quality)?;
        let wide = collapse(&bvh);
        Ok(Self {
            bvh,
            wide,
            count: tris.len(),
        })
    }

    /// Nearest hits of a batch with any counter sink (see [`Counters`]).
    pub fn intersect_with<S: Stats>(
        &self,
        rays: &RayBatch,
        hits: &mut HitBatch,
        mode: TraceMode,
        stats: &mut S,
    ) {
        hits.reset(rays.len());
        match mode {
            TraceMode::Single => {
                for i in 0..rays.len() {
                    hits.set(
                        i,
                        single::intersect(&self.bvh, &self.wide, &rays.get(i), stats),
                    );
                }
            }
            TraceMode::Packets => {
                for start in (0..rays.len()).step_by(LANES) {
                    let n = (rays.len() - start).min(LANES);
                    let p = Packet::load(rays, start, n);
                    let h = packet::intersect(&self.bvh, &p, stats);
                    for l in 0..n {
                        let row = h.row[l];
                        if row >= 0 {
                            let r = rays.get(start + l);
                            let fb = (h.u.as_array()[l], h.v.as_array()[l]);
                            let (u, v) =
                                refine_bary(r.org, r.dir, &self.bvh.tris.row(row as usize), fb);
                            hits.set(
                                start + l,
                                Hit {
                                    t: h.t.as_array()[l],
                                    u,
                                    v,
                                    prim: self.bvh.tris.prim[row as usize],
                                },
                            );
                        }
                    }
                }
            }
        }
    }

    /// Occlusion of a batch with any counter sink.
    pub fn occluded_with<S: Stats>(
        &self,
        rays: &RayBatch,
        out: &mut Vec<bool>,
        mode: TraceMode,
        stats: &mut S,
    ) {
        out.clear();
        out.resize(rays.len(), false);
        match mode {
            TraceMode::Single => {
                for (i, o) in out.iter_mut().enumerate() {
                    *o = single::occluded(&self.bvh, &self.wide, &rays.get(i), stats);
                }
            }
            TraceMode::Packets => {
                for start in (0..rays.len()).step_by(LANES) {
                    let n = (rays.len() - start).min(LANES);
                    let p = Packet::load(rays, start, n);
                    let b = packet::occluded(&self.bvh, &p, stats);
                    for l in 0..n {
                        out[start + l] = b >> l & 1 == 1;
                    }
                }
            }
        }
    }

    /// Counters of tracing a batch (a separate, counting instantiation of the kernels).
    pub fn count(&self, rays: &RayBatch, mode: TraceMode, occlusion: bool) -> Counters {
        let mut c = Counters::default();
        if occlusion {
            self.occluded_with(rays, &mut Vec::new(), mode, &mut c);
        } else {
            self.intersect_with(rays, &mut HitBatch::default(), mode, &mut c);
        }
        c
    }
}

impl Intersector for NativeIntersector {
    fn name(&self) -> &'static str {
        "native"
    }
    fn triangle_count(&self) -> usize {
        self.count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        single::intersect(&self.bvh, &self.wide, ray, &mut NoStats)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        single::occluded(&self.bvh, &self.wide, ray, &mut NoStats)
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, _coh: Coherence) {
        self.intersect_with(rays, hits, mode, &mut NoStats)
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, _coh: Coherence) {
        self.occluded_with(rays, out, mode, &mut NoStats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::triangles::intersect_one;
    use crate::math::rng::SplitMix;

    fn soup(n: usize, seed: u64) -> Vec<[Vec3; 3]> {
        let mut r = SplitMix(seed);
        (0..n)
            .map(|_| {
                let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 4.0;
                let mut p =
                    || c + (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 0.8;
                [p(), p(), p()]
            })
            .collect()
    }

    fn random_rays(n: usize, seed: u64) -> RayBatch {
        let mut r = SplitMix(seed);
        let mut b = RayBatch::with_capacity(n);
        for _ in 0..n {
            let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 6.0 - 1.0;
            let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
            b.push(Ray::new(o, d, 0.0, f32::INFINITY));
        }
        b
    }

    /// Brute force over every triangle: the reference the BVH kernels must equal.
    fn brute(tris: &[[Vec3; 3]], r: &Ray) -> Hit {
        let mut best = Hit::MISS;
        for (i, t) in tris.iter().enumerate() {
            if let Some((t, u, v)) = intersect_one(r.org, r.dir, t, r.tnear, best.t.min(r.tfar)) {
                if t < best.t {
                    best = Hit {
                        t,
                        u,
                        v,
                        prim: i as i32,
                    };
                }
            }
        }
        best
    }

    #[test]
    fn single_and_packet_kernels_equal_brute_force() {
        let tris = soup(2000, 11);
        let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
        let rays = random_rays(3001, 5);
        let mut hs = HitBatch::default();
        let mut hp = HitBatch::default();
        acc.intersect(&rays, &mut hs, TraceMode::Single, Coherence::Incoherent);
        acc.intersect(&rays, &mut hp, TraceMode::Packets, Coherence::Incoherent);
        let mut hits = 0;
        for i in 0..rays.len() {
            let b = brute(&tris, &rays.get(i));
            for h in [hs.get(i), hp.get(i)] {
                assert_eq!(h.is_hit(), b.is_hit(), "ray {i}");
                if b.is_hit() {
                    assert!(
                        (h.t - b.t).abs() <= 1e-6 * b.t.max(1.0),
                        "ray {i}: {h:?} vs {b:?}"
                    );
                    if h.prim == b.prim {
                        assert!((h.u - b.u).abs() < 1e-5 && (h.v - b.v).abs() < 1e-5);
                    }
                }
            }
            hits += b.is_hit() as usize;
        }
        assert!(hits > 500, "the test set must actually hit things: {hits}");
    }

    #[test]
    fn occlusion_agrees_with_nearest_hit() {
        let tris = soup(1000, 2);
        let acc = NativeIntersector::new(&tris, BuildQuality::Fast).unwrap();
        let mut rays = random_rays(2000, 9);
        for t in rays.tfar.iter_mut().step_by(2) {
            *t = 0.7;
        }
        let mut h = HitBatch::default();
        acc.intersect(&rays, &mut h, TraceMode::Single, Coherence::Incoherent);
        for mode in [TraceMode::Single, TraceMode::Packets] {
            let mut o = Vec::new();
            acc.occluded(&rays, &mut o, mode, Coherence::Incoherent);
            for i in 0..rays.len() {
                assert_eq!(o[i], h.get(i).is_hit(), "ray {i} {mode:?}");
            }
        }
    }

    #[test]
    fn invalid_rays_are_misses() {
        let tris = soup(50, 1);
        let acc = NativeIntersector::new(&tris, BuildQuality::Fast).unwrap();
        let c = Vec3::splat(2.0);
        let bad = [
            Ray::new(Vec3::splat(f32::NAN), Vec3::X, 0.0, 10.0),
            Ray::new(c, Vec3::new(f32::INFINITY, 0.0, 0.0), 0.0, 10.0),
            Ray::new(c, Vec3::ZERO, 0.0, 10.0),
            Ray::new(c - Vec3::X * 5.0, Vec3::X, 5.0, 1.0),
            Ray::new(c, Vec3::X, f32::NAN, 10.0),
        ];
        let b = RayBatch::from_rays(&bad);
        for mode in [TraceMode::Single, TraceMode::Packets] {
            let mut h = HitBatch::default();
            acc.intersect(&b, &mut h, mode, Coherence::Incoherent);
            assert!(h.prim.iter().all(|&p| p == -1));
            assert!(h.t.iter().all(|t| *t == f32::INFINITY));
            let mut o = Vec::new();
            acc.occluded(&b, &mut o, mode, Coherence::Incoherent);
            assert!(o.iter().all(|x| !x));
        }
    }
}
