//! Embree as its own authors would hold an OBJ: the yardstick of `trace`'s memory.
//!
//! `cargo run --release --features embree --example embree_obj -- MESH.obj RAYS.npy [MAX_ISA]`
//!
//! A minimal program over Embree's C API: the OBJ's `v` and `f` lines read line by line
//! into one vertex and one index array (polygons as fans, as `trace` reads them), handed to
//! Embree as shared buffers (no copy), a robust scene of HIGH build quality committed on
//! all cores, and every ray of RAYS.npy traced with `rtcIntersect1` into 16-byte hits. It
//! prints the rays, the hits and the wall times; run it under `/usr/bin/time -f %M` beside
//! `packtrace trace MESH.obj --rays RAYS.npy -o HITS.npy` to compare peak memory
//! (docs/PERFORMANCE.md, "Memory").

use embree4_sys as sys;
use packtrace::accel::backends::embree_layout::{RtcHit, RtcRayHit};
use std::io::BufRead;

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let (obj, rays, isa) = match &args[..] {
        [_, obj, rays] => (obj, rays, None),
        [_, obj, rays, isa] => (obj, rays, Some(isa)),
        _ => return Err("usage: embree_obj MESH.obj RAYS.npy [MAX_ISA]".into()),
    };
    // Embree's device config: `max_isa=avx2` holds it to AVX2 on an AVX-512 machine.
    let config = std::ffi::CString::new(isa.map_or(String::new(), |i| format!("max_isa={i}")))
        .map_err(|e| e.to_string())?;
    let t0 = std::time::Instant::now();
    let f = std::fs::File::open(obj).map_err(|e| format!("{obj}: {e}"))?;
    let (mut v, mut idx): (Vec<f32>, Vec<u32>) = (Vec::new(), Vec::new());
    let mut face: Vec<u32> = Vec::new();
    for line in std::io::BufReader::new(f).lines() {
        let line = line.map_err(|e| format!("{obj}: {e}"))?;
        let mut t = line.split_whitespace();
        match t.next() {
            Some("v") => v.extend(t.take(3).map(|x| x.parse::<f32>().unwrap_or(f32::NAN))),
            Some("f") => {
                face.clear();
                face.extend(t.map(|x| {
                    let i: i64 = x.split('/').next().unwrap_or("0").parse().unwrap_or(0);
                    if i < 0 {
                        (v.len() / 3) as i64 + i
                    } else {
                        i - 1
                    }
                    .max(0) as u32
                }));
                for k in 1..face.len().saturating_sub(1) {
                    idx.extend([face[0], face[k], face[k + 1]]);
                }
            }
            _ => {}
        }
    }
    // Embree reads vertex buffers 16 bytes at a time: one float of room after the last.
    v.push(0.0);
    let load = t0.elapsed();
    let (nv, nt) = ((v.len() - 1) / 3, idx.len() / 3);
    // SAFETY: the handles are created here and used while alive; the shared buffers (`v`,
    // `idx`) outlive the scene, which is released before them at the end of main; the
    // counts given are those of the buffers; `config` is a NUL-terminated string that
    // outlives the call that reads it.
    let (device, scene, build) = unsafe {
        let device = sys::rtcNewDevice(config.as_ptr());
        if device.is_null() {
            return Err("rtcNewDevice failed".into());
        }
        let tb = std::time::Instant::now();
        let scene = sys::rtcNewScene(device);
        sys::rtcSetSceneFlags(scene, sys::RTCSceneFlags::ROBUST);
        sys::rtcSetSceneBuildQuality(scene, sys::RTCBuildQuality::HIGH);
        let geom = sys::rtcNewGeometry(device, sys::RTCGeometryType::TRIANGLE);
        sys::rtcSetGeometryBuildQuality(geom, sys::RTCBuildQuality::HIGH);
        let fmt = (sys::RTCFormat::FLOAT3, sys::RTCFormat::UINT3);
        sys::rtcSetSharedGeometryBuffer(
            geom,
            sys::RTCBufferType::VERTEX,
            0,
            fmt.0,
            v.as_ptr().cast(),
            0,
            12,
            nv,
        );
        sys::rtcSetSharedGeometryBuffer(
            geom,
            sys::RTCBufferType::INDEX,
            0,
            fmt.1,
            idx.as_ptr().cast(),
            0,
            12,
            nt,
        );
        sys::rtcCommitGeometry(geom);
        sys::rtcAttachGeometry(scene, geom);
        sys::rtcReleaseGeometry(geom);
        sys::rtcCommitScene(scene);
        if sys::rtcGetDeviceError(device) != sys::RTCError::NONE {
            return Err("the scene build failed".into());
        }
        (device, scene, tb.elapsed())
    };
    let r = packtrace::read_rays(rays.as_ref()).map_err(|e| e.to_string())?;
    let tt = std::time::Instant::now();
    let mut hits: Vec<(f32, f32, f32, i32)> = vec![(f32::INFINITY, 0.0, 0.0, -1); r.len()];
    // SAFETY: all-zero is a valid RTCIntersectArguments (no context, no callbacks).
    let mut a: sys::RTCIntersectArguments = unsafe { std::mem::zeroed() };
    (a.flags, a.feature_mask) = (
        sys::RTCRayQueryFlags::INCOHERENT,
        sys::RTCFeatureFlags::RTC_FEATURE_FLAG_ALL,
    );
    for (i, h) in hits.iter_mut().enumerate() {
        let mut rh = RtcRayHit {
            ray: sys::RTCRay {
                org_x: r.ox[i],
                org_y: r.oy[i],
                org_z: r.oz[i],
                tnear: r.tnear[i],
                dir_x: r.dx[i],
                dir_y: r.dy[i],
                dir_z: r.dz[i],
                time: 0.0,
                tfar: r.tfar[i],
                mask: u32::MAX,
                id: 0,
                flags: 0,
            },
            hit: RtcHit {
                ng: [0.0; 3],
                u: 0.0,
                v: 0.0,
                prim_id: u32::MAX,
                geom_id: u32::MAX,
                inst_id: [u32::MAX],
                inst_prim_id: [u32::MAX],
            },
        };
        // SAFETY: rh has Embree >= 4.3's RTCRayHit layout and lives across the call.
        unsafe { sys::rtcIntersect1(scene, (&mut rh as *mut RtcRayHit).cast(), &mut a) };
        if rh.hit.geom_id != u32::MAX {
            *h = (rh.ray.tfar, rh.hit.u, rh.hit.v, rh.hit.prim_id as i32);
        }
    }
    let trace = tt.elapsed();
    // SAFETY: releasing the handles made above, before the shared buffers are dropped.
    unsafe {
        sys::rtcReleaseScene(scene);
        sys::rtcReleaseDevice(device);
    }
    let n_hit = hits.iter().filter(|h| h.3 >= 0).count();
    println!(
        "{obj}: {nt} triangles, {nv} vertices; {} rays, {n_hit} hits; load {:.3} s, build {:.3} s, trace {:.3} s",
        r.len(),
        load.as_secs_f64(),
        build.as_secs_f64(),
        trace.as_secs_f64()
    );
    drop((v, idx));
    Ok(())
}
