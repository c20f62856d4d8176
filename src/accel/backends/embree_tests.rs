//! Tests of the Embree backend: struct layouts, flags, and the trait paths.
use super::*;

const TRI: [[Vec3; 3]; 1] = [[
    Vec3::new(0.0, 0.0, 0.0),
    Vec3::new(1.0, 0.0, 0.0),
    Vec3::new(0.0, 1.0, 0.0),
]];

/// Guard bytes after both ray-hit structs: Embree must not write past them. With the
/// 4.2 layouts (80 / 1280 bytes) it writes `instPrimID` 4 / 64 bytes past the end.
#[test]
fn embree_writes_nothing_past_our_rayhit_structs() {
    let e = EmbreeIntersector::new(&TRI, SceneFlags::Robust).unwrap();
    assert!(e.version >= VERSION_MIN, "version {}", e.version);
    #[repr(C)]
    struct Guarded1 {
        rh: RtcRayHit,
        guard: [u8; 64],
    }
    let mut g = Guarded1 {
        rh: RtcRayHit {
            ray: EmbreeIntersector::ray1(&Ray::new(
                Vec3::new(0.25, 0.5, 1.0),
                Vec3::new(0.0, 0.0, -1.0),
                0.0,
                10.0,
            )),
            hit: RtcHit {
                ng: [0.0; 3],
                u: 0.0,
                v: 0.0,
                prim_id: INVALID_ID,
                geom_id: INVALID_ID,
                inst_id: [INVALID_ID],
                inst_prim_id: [INVALID_ID],
            },
        },
        guard: [0xAB; 64],
    };
    // SAFETY: g.rh has the ≥4.3 layout and lives across the call.
    unsafe {
        sys::rtcIntersect1(
            e.scene,
            &mut g.rh as *mut RtcRayHit as *mut sys::RTCRayHit,
            &mut EmbreeIntersector::args(Coherence::Incoherent),
        )
    };
    assert_eq!(g.rh.hit.geom_id, 0);
    assert!((g.rh.ray.tfar - 1.0).abs() < 1e-6);
    assert!((g.rh.hit.u - 0.25).abs() < 1e-6 && (g.rh.hit.v - 0.5).abs() < 1e-6);
    assert!(
        g.guard.iter().all(|&b| b == 0xAB),
        "Embree wrote past RtcRayHit"
    );

    #[repr(C, align(64))]
    struct Guarded16 {
        rh: RtcRayHit16,
        guard: [u8; 256],
    }
    // SAFETY: all-zero is valid for these plain-data structs.
    let mut g: Box<Guarded16> = Box::new(unsafe { std::mem::zeroed() });
    g.guard = [0xAB; 256];
    for l in 0..16 {
        g.rh.ray.org_x[l] = 0.1 + 0.02 * l as f32;
        g.rh.ray.org_y[l] = 0.2;
        g.rh.ray.org_z[l] = 1.0;
        g.rh.ray.dir_z[l] = -1.0;
        g.rh.ray.tfar[l] = 10.0;
        g.rh.ray.mask[l] = u32::MAX;
        g.rh.hit.geom_id[l] = INVALID_ID;
    }
    let valid = Valid16([-1; 16]);
    // SAFETY: as above, 16 valid lanes, 64-byte aligned struct.
    unsafe {
        sys::rtcIntersect16(
            valid.0.as_ptr(),
            e.scene,
            &mut g.rh as *mut RtcRayHit16 as *mut sys::RTCRayHit16,
            &mut EmbreeIntersector::args(Coherence::Coherent),
        )
    };
    assert!(g.rh.hit.geom_id.iter().all(|&id| id == 0));
    assert!(
        g.guard.iter().all(|&b| b == 0xAB),
        "Embree wrote past RtcRayHit16"
    );

    #[repr(C, align(32))]
    struct Guarded8 {
        rh: RtcRayHit8,
        guard: [u8; 128],
    }
    // SAFETY: all-zero is valid for these plain-data structs.
    let mut g: Box<Guarded8> = Box::new(unsafe { std::mem::zeroed() });
    g.guard = [0xAB; 128];
    for l in 0..8 {
        g.rh.ray.org_x[l] = 0.1 + 0.02 * l as f32;
        g.rh.ray.org_y[l] = 0.2;
        g.rh.ray.org_z[l] = 1.0;
        g.rh.ray.dir_z[l] = -1.0;
        g.rh.ray.tfar[l] = 10.0;
        g.rh.ray.mask[l] = u32::MAX;
        g.rh.hit.geom_id[l] = INVALID_ID;
    }
    let valid = Valid8([-1; 8]);
    // SAFETY: as above, 8 valid lanes, 32-byte aligned struct.
    unsafe {
        sys::rtcIntersect8(
            valid.0.as_ptr(),
            e.scene,
            &mut g.rh as *mut RtcRayHit8 as *mut sys::RTCRayHit8,
            &mut EmbreeIntersector::args(Coherence::Coherent),
        )
    };
    assert!(g.rh.hit.geom_id.iter().all(|&id| id == 0));
    assert!(
        (g.rh.hit.u[7] - 0.24).abs() < 1e-6,
        "lane 7's u: {}",
        g.rh.hit.u[7]
    );
    assert!(
        g.guard.iter().all(|&b| b == 0xAB),
        "Embree wrote past RtcRayHit8"
    );
}

/// Our ray-hit mirrors keep the bindings' ray structs at offset 0 and the ≥4.3 hit right
/// after them, at the sizes the bindings give (only `instPrimID` is added at the end).
#[test]
fn packet_layouts_follow_the_bindings() {
    use std::mem::{offset_of, size_of};
    assert_eq!(offset_of!(RtcRayHit8, hit), size_of::<sys::RTCRay8>());
    assert_eq!(offset_of!(RtcRayHit16, hit), size_of::<sys::RTCRay16>());
    assert_eq!(size_of::<RtcHit8>(), size_of::<sys::RTCHit8>() + 8 * 4);
    assert_eq!(size_of::<RtcHit16>(), size_of::<sys::RTCHit16>() + 16 * 4);
    assert_eq!(
        offset_of!(RtcHit8, geom_id),
        offset_of!(sys::RTCHit8, geomID)
    );
    assert_eq!(
        offset_of!(RtcHit16, geom_id),
        offset_of!(sys::RTCHit16, geomID)
    );
}

/// Embree's own packet width is the CPU's: 16 lanes with AVX-512, else 8, and a new
/// scene traces with it.
#[test]
fn packet_width_follows_the_cpu() {
    let want = if std::arch::is_x86_feature_detected!("avx512f") {
        PacketWidth::W16
    } else {
        PacketWidth::W8
    };
    assert_eq!(PacketWidth::native(), want);
    let e = EmbreeIntersector::new(&TRI, SceneFlags::Robust).unwrap();
    assert_eq!(e.width, want);
}

/// The flags the backend sends are the bindings' values, and those are Embree 4's
/// documented ones (rtcore_common.h: `RTC_RAY_QUERY_FLAG_COHERENT = (1 << 16)`,
/// rtcore_scene.h: `RTC_SCENE_FLAG_ROBUST = (1 << 2)`). The scene flags are read back
/// from the committed scene, so a flag that does not reach Embree fails here.
#[test]
fn flags_sent_are_the_bindings_values() {
    let (coh, feat) = EmbreeIntersector::query(Coherence::Coherent);
    assert_eq!(coh, sys::RTCRayQueryFlags::COHERENT);
    assert_eq!(coh.0, 1 << 16, "Embree 4's RTC_RAY_QUERY_FLAG_COHERENT");
    assert_eq!(feat, sys::RTCFeatureFlags::RTC_FEATURE_FLAG_ALL);
    let (inc, _) = EmbreeIntersector::query(Coherence::Incoherent);
    assert_eq!(inc, sys::RTCRayQueryFlags::INCOHERENT);
    assert_eq!(inc.0, 0);
    let a = EmbreeIntersector::args(Coherence::Coherent);
    assert_eq!(a.flags, sys::RTCRayQueryFlags::COHERENT);
    let o = EmbreeIntersector::occ_args(Coherence::Coherent);
    assert_eq!(o.flags, sys::RTCRayQueryFlags::COHERENT);
    for (f, want) in [(SceneFlags::Robust, 1 << 2), (SceneFlags::Default, 0)] {
        let e = EmbreeIntersector::new(&TRI, f).unwrap();
        assert_eq!(e.scene_flags_in_effect(), f.to_rtc());
        assert_eq!(e.scene_flags_in_effect().0, want, "{f:?}");
    }
}

#[test]
fn trait_paths_agree_on_a_known_hit() {
    let e = EmbreeIntersector::new(&TRI, SceneFlags::Default).unwrap();
    let r = Ray::new(
        Vec3::new(0.25, 0.5, 2.0),
        Vec3::new(0.0, 0.0, -2.0),
        0.0,
        f32::INFINITY,
    );
    let h = e.intersect1(&r);
    assert_eq!(h.prim, 0);
    assert!((h.t - 1.0).abs() < 1e-6);
    let b = RayBatch::from_rays(&[
        r,
        Ray::new(Vec3::splat(f32::NAN), Vec3::X, 0.0, 1.0),
        Ray::new(Vec3::new(5.0, 5.0, 1.0), -Vec3::Z, 0.0, 9.0),
    ]);
    for w in [PacketWidth::W8, PacketWidth::W16] {
        let mut hb = HitBatch::default();
        e.intersect_as(w, &b, &mut hb, TraceMode::Packets, Coherence::Incoherent);
        assert_eq!(hb.prim, vec![0, -1, -1], "{w:?}");
        assert!((hb.t[0] - 1.0).abs() < 1e-6, "{w:?}");
        let mut o = Vec::new();
        e.occluded_as(w, &b, &mut o, TraceMode::Packets, Coherence::Incoherent);
        assert_eq!(o, vec![true, false, false], "{w:?}");
    }
    assert!(e.occluded1(&r));
}

/// Packet calls of both widths from stacks of every 16-byte offset, on a real tree, give
/// the right hits.
/// The guard against the fault itself is the compile-time `align_of::<Valid16>() == 64`:
/// Embree loads the valid mask with an aligned 64-byte vector load, the mask was once a
/// plain `[i32; 16]` on the stack, and `bench` crashed in some runs (a build with the mask
/// 4-byte aligned crashed in 1 of 2 runs of `bench --steps 125 --kinds primary,shadow`;
/// this small test did not trigger the faulting path).
#[test]
fn packet_calls_work_at_any_stack_depth() {
    // A 64 × 64 grid of quads in z = 0 (a real tree: Embree's packet kernels only run their
    // vector loads of the mask past the root), and camera-like rays onto it.
    let mut tris = Vec::new();
    for i in 0..64 {
        for j in 0..64 {
            let p = |a: i32, b: i32| Vec3::new((i + a) as f32, (j + b) as f32, 0.0);
            tris.push([p(0, 0), p(1, 0), p(1, 1)]);
            tris.push([p(0, 0), p(1, 1), p(0, 1)]);
        }
    }
    let e = EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap();
    let rays: Vec<Ray> = (0..4096)
        .map(|i| {
            let target = Vec3::new((i % 64) as f32 + 0.3, (i / 64) as f32 + 0.6, 0.0);
            let o = Vec3::new(32.0, 32.0, 50.0);
            Ray::new(o, target - o, 0.0, 10.0)
        })
        .collect();
    let b = RayBatch::from_rays(&rays);
    // A frame with N bytes of locals shifts its callee's stack by N (rounded to 16):
    // N = 16, 32, 48, 64 cover every 16-byte offset modulo 64.
    #[inline(never)]
    fn shifted<const N: usize>(f: &dyn Fn()) {
        let pad = std::hint::black_box([0u8; N]);
        f();
        std::hint::black_box(pad);
    }
    let run = || {
        for w in [PacketWidth::W8, PacketWidth::W16] {
            let mut h = HitBatch::default();
            e.intersect_as(w, &b, &mut h, TraceMode::Packets, Coherence::Coherent);
            assert!(
                h.prim.iter().all(|&p| p >= 0),
                "every ray hits the grid ({w:?})"
            );
            let mut o = Vec::new();
            e.occluded_as(w, &b, &mut o, TraceMode::Packets, Coherence::Incoherent);
            assert!(o.iter().all(|&x| x), "{w:?}");
        }
    };
    shifted::<16>(&run);
    shifted::<32>(&run);
    shifted::<48>(&run);
    shifted::<64>(&run);
}
