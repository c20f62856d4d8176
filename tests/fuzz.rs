//! Generated inputs for every input path (scene TOML, .bpt, OBJ, RAYS .npy, command line):
//! none may panic, hang or allocate without bound; bad ones are errors with a position.
//! The normal suite runs 256 cases per property from a fixed seed, so that CI is
//! reproducible; a long run with fresh inputs is
//! `PROPTEST_SEED=random PROPTEST_CASES=20000 cargo test --release --test fuzz`
//! (`PROPTEST_SEED=N` replays seed N). Failures found that way go to
//! `fuzz.proptest-regressions`, which every run replays first.

mod common;
use packtrace::geometry::mesh::parse_obj;
use packtrace::io::npy;
use packtrace::scene::{bpt::parse_bpt, parse_toml, Limits};
use proptest::prelude::*;

fn seed() -> proptest::test_runner::RngSeed {
    common::seed(0x7061_636b_7472)
}

fn limits() -> Limits {
    // A small budget: a generated scene may ask for huge tessellations.
    Limits {
        max_triangles: 200_000,
        ..Limits::default()
    }
}

/// Byte-level mutations of a valid text: overwrite, insert or delete at random places.
fn mutate(base: &str, edits: &[(usize, u8, u8)]) -> String {
    let mut b = base.as_bytes().to_vec();
    for &(at, op, byte) in edits {
        let i = at % (b.len() + 1);
        match op % 3 {
            0 if i < b.len() => b[i] = byte,
            1 => b.insert(i, byte),
            _ if i < b.len() => {
                b.remove(i);
            }
            _ => {}
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

const SCENE: &str = include_str!("../scenes/recursive.toml");
const TOKENS: &[&str] = &[
    "nan",
    "inf",
    "-1",
    "0",
    "1e40",
    "99999999999",
    "\"x\"",
    "[",
    "]",
    "=",
    "\n",
    "[[objects]]",
    "type = \"sphere\"",
    "type = \"bezier\"",
    "steps = 1024",
    "rings = 4096",
    "width = 16384",
    "spp = 4096",
];

proptest! {
    // PROPTEST_CASES raises the count for a long run.
    #![proptest_config(ProptestConfig { cases: common::cases(), rng_seed: seed(), .. ProptestConfig::default() })]

    #[test]
    fn scene_toml_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..12)) {
        let text = mutate(SCENE, &edits);
        let dir = common::scenes_dir();
        match parse_toml(&text, &dir.join("fuzz.toml"), &limits()) {
            Ok(s) => prop_assert!(s.mesh.tris.len() as u64 <= 200_000),
            Err(e) => prop_assert!(e.to_string().contains("fuzz.toml") || e.to_string().contains(".bpt")),
        }
    }

    #[test]
    fn scene_toml_token_soup_never_panics(picks in proptest::collection::vec(0usize..TOKENS.len(), 1..30), at in any::<usize>()) {
        let mut text = SCENE.to_string();
        let i = text.char_indices().map(|(i, _)| i).nth(at % text.chars().count()).unwrap_or(0);
        let ins: String = picks.iter().map(|&k| format!("{} ", TOKENS[k])).collect();
        text.insert_str(i, &ins);
        let _ = parse_toml(&text, &common::scenes_dir().join("fuzz.toml"), &limits());
    }

    #[test]
    fn bpt_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..8)) {
        let base = "2\n3 3\n0 0 0 1 0 0 2 0 0 3 0 0\n0 1 0 1 1 1 2 1 0 3 1 0\n0 2 0 1 2 1 2 2 0 3 2 0\n0 3 0 1 3 0 2 3 0 3 3 0\n3 3\n0 0 0 1 0 0 2 0 0 3 0 0\n0 1 0 1 1 1 2 1 0 3 1 0\n0 2 0 1 2 1 2 2 0 3 2 0\n0 3 0 1 3 0 2 3 0 3 3 0\n";
        if let Err(e) = parse_bpt(&mutate(base, &edits)) {
            prop_assert!(e.line >= 1 && e.col >= 1 && !e.msg.is_empty());
        }
    }

    #[test]
    fn obj_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..16)) {
        let base = common::torus_obj(6, 4);
        match parse_obj(&mutate(&base, &edits)) {
            Ok(m) => prop_assert!(m.tris.iter().all(|t| t.iter().all(|&i| (i as usize) < m.positions.len()))),
            Err(e) => prop_assert!(e.line >= 1 && e.col >= 1),
        }
    }

    #[test]
    fn ray_files_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 0..10), n in 0usize..20) {
        let mut r = packtrace::accel::RayBatch::default();
        for i in 0..n {
            r.push(packtrace::accel::Ray::new(glam::Vec3::splat(i as f32), glam::Vec3::X, 0.0, 1.0));
        }
        let mut b = npy::write_rays(&r);
        for &(at, op, byte) in &edits {
            let i = at % (b.len() + 1);
            match op % 3 {
                0 if i < b.len() => b[i] = byte,
                1 => b.insert(i, byte),
                _ if i < b.len() => { b.remove(i); }
                _ => {}
            }
        }
        if let Ok(rays) = npy::read_rays(&b) {
            prop_assert!(rays.len() <= b.len() / 32);
        }
    }

    #[test]
    fn any_ray_is_a_hit_or_a_clean_miss(o in proptest::array::uniform3(prop_oneof![any::<f32>(), -10f32..10.0]), d in proptest::array::uniform3(prop_oneof![any::<f32>(), -1f32..1.0]), tn in prop_oneof![any::<f32>(), 0f32..1.0], tf in prop_oneof![any::<f32>(), Just(f32::INFINITY)]) {
        use packtrace::accel::{Intersector, Ray};
        thread_local! {
            static ACC: packtrace::accel::NativeIntersector = {
                let s = packtrace::scene::load(&common::scenes_dir().join("teapot.toml"), &Limits::default()).unwrap();
                packtrace::accel::NativeIntersector::new(&s.triangles(), packtrace::accel::build::bvh::BuildQuality::Fast).unwrap()
            };
        }
        let r = Ray::new(glam::Vec3::from(o), glam::Vec3::from(d), tn, tf);
        ACC.with(|a| {
            let h = a.intersect1(&r);
            if h.prim >= 0 {
                assert!(r.is_valid() && h.t >= r.tnear && h.t <= r.tfar && h.t.is_finite());
                assert!((0.0..=1.0).contains(&h.u) && (0.0..=1.0).contains(&h.v));
            } else {
                assert_eq!(h.t, f32::INFINITY);
            }
            assert_eq!(a.occluded1(&r), h.prim >= 0, "occlusion and nearest hit disagree on {r:?}");
        });
    }

    #[test]
    fn command_lines_never_panic(args in proptest::collection::vec(prop_oneof![
        Just("render".to_string()), Just("trace".to_string()), Just("rays".to_string()), Just("bench".to_string()),
        Just("-o".to_string()), Just("--width".to_string()), Just("--spp".to_string()), Just("--threads".to_string()),
        Just("--backend".to_string()), Just("embree".to_string()), Just("0".to_string()), Just("-5".to_string()),
        Just("99999999999999".to_string()), Just("x.png".to_string()), "[a-z0-9.-]{0,8}"], 0..8)) {
        use clap::Parser;
        let mut v = vec!["packtrace".to_string()];
        v.extend(args);
        let _ = packtrace::cli::Cli::try_parse_from(v);
    }
}

#[test]
fn huge_images_are_refused_before_allocating() {
    let o = common::run(&[
        "render",
        "scenes/teapot.toml",
        "-o",
        "/tmp/x.png",
        "--width",
        "20000",
        "--height",
        "20000",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("20000"));
}

#[test]
fn huge_tessellations_are_refused_with_the_figure() {
    let text = SCENE.replace("steps = 10", "steps = 1024");
    let e = parse_toml(
        &text,
        &common::scenes_dir().join("big.toml"),
        &Limits::default(),
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("over the budget") && e.to_string().contains("MiB"),
        "{e}"
    );
    assert!(e.to_string().contains("big.toml:"), "{e}");
}

/// A header's count has no limit of its own (a stream may hold any number of rays), but
/// the data must be there: a header that claims more rows than the file holds is refused
/// by its data length, and one whose bytes overflow 64 bits by its count.
#[test]
fn ray_files_are_held_to_their_header_s_count() {
    let h = npy::write_rays(&packtrace::accel::RayBatch::default());
    let at = h.windows(6).position(|w| w == b"(0, 8)").unwrap();
    let with_shape = |shape: &[u8]| {
        let mut big = h[..at].to_vec();
        big.extend_from_slice(shape);
        big.extend_from_slice(&h[at + 6..]);
        big
    };
    let e = npy::read_rays(&with_shape(b"(999999999999, 8)")).unwrap_err();
    assert!(
        e.contains("data bytes for shape (999999999999, 8), expected 31999999999968"),
        "{e}"
    );
    let e = npy::read_rays(&with_shape(b"(1152921504606846976, 8)")).unwrap_err();
    assert!(e.contains("more bytes than a file can hold"), "{e}");
}
