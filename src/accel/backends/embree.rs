//! Intel Embree 4 behind the [`Intersector`] trait (feature `embree`): the only FFI of the
//! project. Triangles are handed over in input order, so Embree's primID is our prim id.
//! The hit structs are [`super::embree_layout`]'s (Embree ≥ 4.3's layout), the packet
//! calls [`super::embree_packets`]'.

use crate::accel::{Coherence, Hit, HitBatch, Intersector, Ray, RayBatch, TraceMode};
use embree4_sys as sys;
use glam::Vec3;

pub use super::embree_layout::*;
pub use super::isa::{DeviceConfig, EmbreeIsa};

/// Oldest and newest library versions whose hit layout matches the structs above.
const VERSION_MIN: isize = 40300;
const VERSION_MAX: isize = 49999;

/// Embree scene flags to build with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneFlags {
    /// RTC_SCENE_FLAG_ROBUST: Embree's watertight (Plücker) triangle test on vertex
    /// leaves, and its plain binned-SAH build even at HIGH quality.
    Robust,
    /// No flags: the faster Möller-Trumbore test on leaves with precomputed edges (not
    /// watertight); HIGH quality adds spatial splits, which on our scenes trace no faster
    /// than the MEDIUM build without them (README, performance).
    Default,
}

impl SceneFlags {
    /// The bindings' value of these flags.
    pub fn to_rtc(self) -> sys::RTCSceneFlags {
        match self {
            SceneFlags::Robust => sys::RTCSceneFlags::ROBUST,
            SceneFlags::Default => sys::RTCSceneFlags::NONE,
        }
    }
}

/// Lanes of Embree's packet calls: `rtcIntersect8`/`rtcOccluded8` or the 16-wide ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PacketWidth {
    W8,
    W16,
}

impl PacketWidth {
    /// Embree's own width on this CPU: 16 with AVX-512, else 8. Embree runs a packet
    /// call wider than its ISA's vectors without its packet kernels: on an AVX2 machine
    /// its coherent 16-wide camera packets ran at 1.00× its incoherent ones (the flag had
    /// no effect), and 8-wide ones at 1.41× (1.71× with robust flags; README, performance).
    pub fn native() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            return PacketWidth::W16;
        }
        PacketWidth::W8
    }
}

/// An Embree device and committed scene over one triangle list.
pub struct EmbreeIntersector {
    pub(crate) device: sys::RTCDevice,
    pub(crate) scene: sys::RTCScene,
    pub(crate) count: usize,
    pub version: isize,
    pub flags: SceneFlags,
    /// The packet calls [`TraceMode::Packets`] makes (default: [`PacketWidth::native`]).
    pub width: PacketWidth,
    /// Wall time from the new scene to its commit: buffers filled and BVH built (device
    /// creation, which starts Embree's thread pool, is not in it).
    pub build_time: std::time::Duration,
}

// SAFETY: after rtcCommitScene an Embree scene is immutable and Embree documents
// rtcIntersect*/rtcOccluded* as safe to call concurrently from any thread; the handles are
// only released in Drop, which takes `&mut self`.
unsafe impl Send for EmbreeIntersector {}
// SAFETY: see Send: shared `&self` only issues concurrent read-only queries.
unsafe impl Sync for EmbreeIntersector {}

impl EmbreeIntersector {
    /// Builds with HIGH quality and the given flags, on all cores.
    pub fn new(tris: &[[Vec3; 3]], flags: SceneFlags) -> Result<Self, String> {
        Self::with_threads(tris, flags, None)
    }

    /// As [`Self::new`], with `threads` build threads (None: Embree's default, all cores).
    pub fn with_threads(
        tris: &[[Vec3; 3]],
        flags: SceneFlags,
        threads: Option<usize>,
    ) -> Result<Self, String> {
        Self::with_config(
            tris,
            flags,
            &DeviceConfig {
                threads,
                max_isa: None,
            },
        )
    }

    /// As [`Self::new`], on a device made with `config` (build threads, highest ISA).
    pub fn with_config(
        tris: &[[Vec3; 3]],
        flags: SceneFlags,
        config: &DeviceConfig,
    ) -> Result<Self, String> {
        let cfg = std::ffi::CString::new(config.to_string()).expect("no NUL");
        // SAFETY: cfg is a valid NUL-terminated string for the duration of the call.
        let device = unsafe { sys::rtcNewDevice(cfg.as_ptr()) };
        if device.is_null() {
            return Err("Embree: rtcNewDevice failed".into());
        }
        // SAFETY: device is a live device handle.
        let version = unsafe { sys::rtcGetDeviceProperty(device, sys::RTCDeviceProperty::VERSION) };
        if !(VERSION_MIN..=VERSION_MAX).contains(&version) {
            // SAFETY: releasing the device we created.
            unsafe { sys::rtcReleaseDevice(device) };
            return Err(format!(
                "Embree library version {version} is not supported: its RTCRayHit layout is known for 4.3 to 4.x only (run scripts/setup-embree for Embree 4.4)"
            ));
        }
        let start = std::time::Instant::now();
        // SAFETY: every call below uses handles created here and buffers Embree allocated
        // with exactly the sizes written; the scene is committed before use.
        let scene = unsafe {
            let scene = sys::rtcNewScene(device);
            sys::rtcSetSceneFlags(scene, flags.to_rtc());
            sys::rtcSetSceneBuildQuality(scene, sys::RTCBuildQuality::HIGH);
            if !tris.is_empty() {
                let geom = sys::rtcNewGeometry(device, sys::RTCGeometryType::TRIANGLE);
                sys::rtcSetGeometryBuildQuality(geom, sys::RTCBuildQuality::HIGH);
                let n = tris.len();
                let vb = sys::rtcSetNewGeometryBuffer(
                    geom,
                    sys::RTCBufferType::VERTEX,
                    0,
                    sys::RTCFormat::FLOAT3,
                    12,
                    3 * n,
                ) as *mut f32;
                let ib = sys::rtcSetNewGeometryBuffer(
                    geom,
                    sys::RTCBufferType::INDEX,
                    0,
                    sys::RTCFormat::UINT3,
                    12,
                    n,
                ) as *mut u32;
                if vb.is_null() || ib.is_null() {
                    sys::rtcReleaseGeometry(geom);
                    sys::rtcReleaseScene(scene);
                    sys::rtcReleaseDevice(device);
                    return Err(format!("Embree: cannot allocate buffers for {n} triangles"));
                }
                let vs = std::slice::from_raw_parts_mut(vb, 9 * n);
                let is = std::slice::from_raw_parts_mut(ib, 3 * n);
                for (i, t) in tris.iter().enumerate() {
                    for k in 0..3 {
                        vs[9 * i + 3 * k..9 * i + 3 * k + 3].copy_from_slice(&t[k].to_array());
                        is[3 * i + k] = (3 * i + k) as u32;
                    }
                }
                sys::rtcCommitGeometry(geom);
                sys::rtcAttachGeometry(scene, geom);
                sys::rtcReleaseGeometry(geom);
            }
            sys::rtcCommitScene(scene);
            scene
        };
        let build_time = start.elapsed();
        // SAFETY: device is live.
        let err = unsafe { sys::rtcGetDeviceError(device) };
        if err != sys::RTCError::NONE {
            // SAFETY: releasing what we created.
            unsafe {
                sys::rtcReleaseScene(scene);
                sys::rtcReleaseDevice(device);
            }
            return Err(format!("Embree: scene build failed: {err:?}"));
        }
        let mut e = Self {
            device,
            scene,
            count: tris.len(),
            version,
            flags,
            width: PacketWidth::native(),
            build_time,
        };
        if !e.native_packets().contains(&16) {
            e.width = PacketWidth::W8; // held below AVX-512 by max_isa
        }
        Ok(e)
    }

    /// Ray-query flags (the coherence hint) and the all-features mask, shared by both
    /// argument structs. Every value comes from the bindings: a hand-copied
    /// `RTC_RAY_QUERY_FLAG_COHERENT` of `1` (it is `1 << 16`) once sent no hint at all.
    fn query(coh: Coherence) -> (sys::RTCRayQueryFlags, sys::RTCFeatureFlags) {
        let flags = match coh {
            Coherence::Coherent => sys::RTCRayQueryFlags::COHERENT,
            Coherence::Incoherent => sys::RTCRayQueryFlags::INCOHERENT,
        };
        (flags, sys::RTCFeatureFlags::RTC_FEATURE_FLAG_ALL)
    }

    /// The packet widths among 4, 8 and 16 that this device traces with packet kernels of
    /// its own (`RTC_DEVICE_PROPERTY_NATIVE_RAY*_SUPPORTED`): the proof that a `max_isa`
    /// took effect (16 is gone below AVX-512; wider calls then run as single rays).
    pub fn native_packets(&self) -> Vec<u32> {
        use sys::RTCDeviceProperty as P;
        [
            (4, P::NATIVE_RAY4_SUPPORTED),
            (8, P::NATIVE_RAY8_SUPPORTED),
            (16, P::NATIVE_RAY16_SUPPORTED),
        ]
        .into_iter()
        // SAFETY: self.device is a live device handle; the properties are read-only.
        .filter(|&(_, p)| unsafe { sys::rtcGetDeviceProperty(self.device, p) } != 0)
        .map(|(w, _)| w)
        .collect()
    }

    /// The scene flags Embree reports for the committed scene (`rtcGetSceneFlags`).
    pub fn scene_flags_in_effect(&self) -> sys::RTCSceneFlags {
        // SAFETY: self.scene is a live, committed scene handle.
        unsafe { sys::rtcGetSceneFlags(self.scene) }
    }

    fn args(coh: Coherence) -> sys::RTCIntersectArguments {
        // SAFETY: all-zero is a valid RTCIntersectArguments (null context, no callbacks).
        let mut a: sys::RTCIntersectArguments = unsafe { std::mem::zeroed() };
        (a.flags, a.feature_mask) = Self::query(coh);
        a
    }

    fn occ_args(coh: Coherence) -> sys::RTCOccludedArguments {
        // SAFETY: all-zero is a valid RTCOccludedArguments (null context, no callbacks).
        let mut a: sys::RTCOccludedArguments = unsafe { std::mem::zeroed() };
        (a.flags, a.feature_mask) = Self::query(coh);
        a
    }

    fn ray1(r: &Ray) -> sys::RTCRay {
        sys::RTCRay {
            org_x: r.org.x,
            org_y: r.org.y,
            org_z: r.org.z,
            tnear: r.tnear,
            dir_x: r.dir.x,
            dir_y: r.dir.y,
            dir_z: r.dir.z,
            time: 0.0,
            tfar: r.tfar,
            mask: u32::MAX,
            id: 0,
            flags: 0,
        }
    }

    fn intersect1_with(&self, r: &Ray, args: &mut sys::RTCIntersectArguments) -> Hit {
        if !r.is_valid() {
            return Hit::MISS;
        }
        let mut rh = RtcRayHit {
            ray: Self::ray1(r),
            hit: RtcHit {
                ng: [0.0; 3],
                u: 0.0,
                v: 0.0,
                prim_id: INVALID_ID,
                geom_id: INVALID_ID,
                inst_id: [INVALID_ID],
                inst_prim_id: [INVALID_ID],
            },
        };
        // SAFETY: rh has the ≥4.3 RTCRayHit layout (checked version), lives across the call.
        unsafe {
            sys::rtcIntersect1(
                self.scene,
                &mut rh as *mut RtcRayHit as *mut sys::RTCRayHit,
                args,
            )
        };
        if rh.hit.geom_id == INVALID_ID {
            Hit::MISS
        } else {
            Hit {
                t: rh.ray.tfar,
                u: rh.hit.u,
                v: rh.hit.v,
                prim: rh.hit.prim_id as i32,
            }
        }
    }
}

impl Drop for EmbreeIntersector {
    fn drop(&mut self) {
        // SAFETY: handles created in `with_threads`, released exactly once.
        unsafe {
            sys::rtcReleaseScene(self.scene);
            sys::rtcReleaseDevice(self.device);
        }
    }
}

impl Intersector for EmbreeIntersector {
    fn name(&self) -> &'static str {
        "embree"
    }
    fn triangle_count(&self) -> usize {
        self.count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.intersect1_with(ray, &mut Self::args(Coherence::Incoherent))
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        let mut r = Self::ray1(ray);
        // SAFETY: RTCRay's layout is unchanged since 4.0; r lives across the call.
        unsafe {
            sys::rtcOccluded1(
                self.scene,
                &mut r,
                &mut Self::occ_args(Coherence::Incoherent),
            )
        };
        r.tfar == f32::NEG_INFINITY
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, coh: Coherence) {
        self.intersect_as(self.width, rays, hits, mode, coh)
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, coh: Coherence) {
        self.occluded_as(self.width, rays, out, mode, coh)
    }
}

impl EmbreeIntersector {
    /// Nearest hits of a batch with packet calls of `width` lanes ([`TraceMode::Packets`]).
    pub fn intersect_as(
        &self,
        width: PacketWidth,
        rays: &RayBatch,
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
    ) {
        hits.reset(rays.len());
        let mut args = Self::args(coh);
        match mode {
            TraceMode::Single => {
                for i in 0..rays.len() {
                    hits.set(i, self.intersect1_with(&rays.get(i), &mut args));
                }
            }
            TraceMode::Packets => match width {
                PacketWidth::W16 => self.intersect_all16(rays, hits, &mut args),
                PacketWidth::W8 => self.intersect_all8(rays, hits, &mut args),
            },
        }
    }
    /// Occlusion of a batch with packet calls of `width` lanes ([`TraceMode::Packets`]).
    pub fn occluded_as(
        &self,
        width: PacketWidth,
        rays: &RayBatch,
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
    ) {
        out.clear();
        out.resize(rays.len(), false);
        let mut args = Self::occ_args(coh);
        match mode {
            TraceMode::Single => {
                for (i, o) in out.iter_mut().enumerate() {
                    let r = rays.get(i);
                    if r.is_valid() {
                        let mut rr = Self::ray1(&r);
                        // SAFETY: as in occluded1.
                        unsafe { sys::rtcOccluded1(self.scene, &mut rr, &mut args) };
                        *o = rr.tfar == f32::NEG_INFINITY;
                    }
                }
            }
            TraceMode::Packets => match width {
                PacketWidth::W16 => self.occluded_all16(rays, out, &mut args),
                PacketWidth::W8 => self.occluded_all8(rays, out, &mut args),
            },
        }
    }
}

/// One Embree scene traced with packet calls of a given width (`bench` measures both).
pub struct EmbreeAt {
    pub scene: std::sync::Arc<EmbreeIntersector>,
    pub width: PacketWidth,
}

impl EmbreeAt {
    /// One scene at each packet width, named as `bench` reports the paths: `packets8`,
    /// `packets16`.
    pub fn each_width(scene: EmbreeIntersector) -> [(&'static str, Box<dyn Intersector>); 2] {
        let scene = std::sync::Arc::new(scene);
        let at = |width| -> Box<dyn Intersector> {
            Box::new(EmbreeAt {
                scene: scene.clone(),
                width,
            })
        };
        [
            ("packets8", at(PacketWidth::W8)),
            ("packets16", at(PacketWidth::W16)),
        ]
    }
}

impl Intersector for EmbreeAt {
    fn name(&self) -> &'static str {
        "embree"
    }
    fn triangle_count(&self) -> usize {
        self.scene.count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.scene.intersect1(ray)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        self.scene.occluded1(ray)
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, coh: Coherence) {
        self.scene.intersect_as(self.width, rays, hits, mode, coh)
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, coh: Coherence) {
        self.scene.occluded_as(self.width, rays, out, mode, coh)
    }
}

#[cfg(test)]
#[path = "embree_tests.rs"]
mod tests;
