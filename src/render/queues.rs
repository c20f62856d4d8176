//! The wavefront's queues, each a plain struct of columns with one owner (its tile's
//! worker): the path queue of one bounce and the shadow queue of its lit terms.

use super::camera::PinholeCamera;
use super::shade::LightLanes;
use crate::accel::{Ray, RayBatch};
use crate::math::lanes::{append_lanes, append_lanes_u32, set_lanes, F32s, Vec3s, LANES};
use glam::Vec3;

/// Path segments waiting to be traced: rays plus, per ray, its tile-local pixel and weight.
/// Rays are queued whole into `staged` and moved into the SoA `rays` by `PathQueue::seal`
/// before they are traced: one pass per column instead of eight capacity checks per ray
/// (640×480 recursive render: about 100 instructions per queued path before).
#[derive(Default)]
pub struct PathQueue {
    /// The sealed rays, parallel to `pixel` and `weight` once `PathQueue::seal` ran.
    pub rays: RayBatch,
    pub(crate) staged: Vec<Ray>,
    pub pixel: Vec<u32>,
    pub weight: Vec<Vec3>,
}

impl PathQueue {
    pub(crate) fn push(&mut self, r: Ray, pixel: u32, weight: Vec3) {
        self.staged.push(r);
        self.pixel.push(pixel);
        self.weight.push(weight);
    }
    pub(crate) fn seal(&mut self) {
        seal(&mut self.rays, &mut self.staged);
    }
    /// Appends the camera rays of `s` (weight 1) straight to the sealed columns; nothing
    /// may be staged.
    pub(crate) fn push_camera(&mut self, cam: &PinholeCamera, s: &Samples) {
        debug_assert!(self.staged.is_empty());
        let n = s.n;
        let d = cam.dirs(F32s::new(s.x), F32s::new(s.y));
        let (o, r) = (cam.origin(), &mut self.rays);
        for (col, v) in [
            (&mut r.ox, o.x),
            (&mut r.oy, o.y),
            (&mut r.oz, o.z),
            (&mut r.tnear, 0.0),
        ] {
            col.extend(std::iter::repeat_n(v, n));
        }
        r.tfar.extend(std::iter::repeat_n(f32::INFINITY, n));
        for (col, v) in [(&mut r.dx, d.x), (&mut r.dy, d.y), (&mut r.dz, d.z)] {
            col.extend_from_slice(&v.to_array()[..n]);
        }
        self.pixel.extend_from_slice(&s.pixel[..n]);
        self.weight.extend(std::iter::repeat_n(Vec3::ONE, n));
    }
    pub(crate) fn clear(&mut self) {
        self.rays.clear();
        self.staged.clear();
        self.pixel.clear();
        self.weight.clear();
    }
    pub fn len(&self) -> usize {
        self.pixel.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pixel.is_empty()
    }
}

/// Moves a queue's staged rays into its SoA `rays`, one pass per column.
pub(crate) fn seal(rays: &mut RayBatch, staged: &mut Vec<Ray>) {
    rays.extend_from_rays(staged);
    staged.clear();
}

/// Shadow rays: each adds `radiance` to its pixel unless occluded. Shading queues one ray
/// per lit light for each hit; they are kept light by light, so that a traced batch holds
/// rays that end at one light (coherent packets; native bounds them from the light,
/// `Frustum::converging`), and `seq` keeps the order they were queued in.
#[derive(Default)]
pub struct ShadowQueue {
    /// Per light index: the rays to it.
    pub lights: Vec<LightShadows>,
    /// (light, index in its queue) in the order shading queued them: the direct light goes
    /// into the pixels in this order, so each pixel's sum is added up as from one
    /// interleaved queue, whatever the number of lights.
    pub seq: Vec<(u32, u32)>,
    /// Scratch of `push_block`: per light, the index its next ray gets.
    pub(crate) cursor: Vec<u32>,
}

/// The shadow rays to one light, each with its pixel, its radiance (x, y, z columns) and
/// (once traced) whether it is blocked.
#[derive(Default)]
pub struct LightShadows {
    pub rays: RayBatch,
    pub pixel: Vec<u32>,
    pub radiance: [Vec<f32>; 3],
    pub occluded: Vec<bool>,
}

impl LightShadows {
    /// Radiance of ray `k`.
    #[inline]
    pub fn radiance(&self, k: usize) -> Vec3 {
        let [x, y, z] = &self.radiance;
        Vec3::new(x[k], y[k], z[k])
    }
}

impl ShadowQueue {
    pub(crate) fn clear(&mut self) {
        for l in &mut self.lights {
            l.rays.clear();
            l.pixel.clear();
            l.radiance.iter_mut().for_each(Vec::clear);
        }
        self.seq.clear();
    }

    /// Queues the shadow rays of a block of hits, lane `j` for hit `j`: to each light `li`
    /// at `lights[li].position`, a ray from `origin` in every lane of `terms[li].queued`, carrying
    /// that lane of `terms[li].radiance` to `pixel[j]`. The columns are appended light by
    /// light; `seq` gets the rays hit by hit and, within a hit, light by light.
    pub(crate) fn push_block(
        &mut self,
        origin: Vec3s,
        lights: &[crate::scene::Light],
        terms: &[LightLanes],
        pixel: &[u32; LANES],
    ) {
        if self.lights.len() < lights.len() {
            self.lights.resize_with(lights.len(), LightShadows::default);
        }
        let mut any = 0u32;
        // Each light's queue length before the block: the index of its next ray.
        self.cursor.clear();
        for ((q, l), t) in self.lights.iter_mut().zip(lights).zip(terms) {
            let m = t.queued;
            any |= m;
            self.cursor.push(q.pixel.len() as u32);
            let dir = Vec3s::splat(l.position) - origin;
            let r = &mut q.rays;
            for (col, v) in [
                (&mut r.ox, origin.x),
                (&mut r.oy, origin.y),
                (&mut r.oz, origin.z),
                (&mut r.dx, dir.x),
                (&mut r.dy, dir.y),
                (&mut r.dz, dir.z),
            ] {
                append_lanes(col, v, m);
            }
            let n = m.count_ones() as usize;
            r.tnear.extend(std::iter::repeat_n(0.0, n));
            r.tfar.extend(std::iter::repeat_n(1.0 - 1e-4, n));
            append_lanes_u32(&mut q.pixel, pixel, m);
            let [x, y, z] = &mut q.radiance;
            append_lanes(x, t.radiance.x, m);
            append_lanes(y, t.radiance.y, m);
            append_lanes(z, t.radiance.z, m);
        }
        for j in set_lanes(any) {
            for (li, t) in terms.iter().enumerate() {
                if t.queued >> j & 1 == 1 {
                    self.seq.push((li as u32, self.cursor[li]));
                    self.cursor[li] += 1;
                }
            }
        }
    }

    /// Number of queued rays.
    pub(crate) fn len(&self) -> usize {
        self.seq.len()
    }
}

/// Up to [`LANES`] camera samples: image point and tile-local pixel.
#[derive(Default)]
pub(crate) struct Samples {
    pub(crate) x: [f32; LANES],
    pub(crate) y: [f32; LANES],
    pub(crate) pixel: [u32; LANES],
    pub(crate) n: usize,
}
