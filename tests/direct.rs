//! Direct patches (`direct = true`, `--direct`): rays on the exact bicubic surface at its
//! silhouettes, its poles (the lid knob's top and the bottom's centre, where an edge
//! collapses to a point), its seams between patches, rays leaving it (no self-hits), and
//! scenes that mix patches with other objects.

mod common;
use glam::Vec3;
use packtrace::accel::{Hit, Ray, RayBatch};
use packtrace::check::direct::{off_surface, pairs_right, scene_size, silhouette_pairs};
use packtrace::math::rng::SplitMix;
use packtrace::render::shade::surface;
use packtrace::scene::{parse_toml, Limits, Scene};
use packtrace::{Backend, TraceOptions, Tracer};

fn load(name: &str, direct: bool, steps: Option<u32>) -> Scene {
    packtrace::Scene::load(
        &common::scenes_dir().join(name),
        &Limits {
            direct_all: direct,
            steps_override: steps,
            ..Limits::default()
        },
    )
    .unwrap()
}

fn direct_teapot() -> (Scene, Tracer) {
    let s = load("teapot_alone.toml", true, None);
    let t = s.tracer(Backend::Native).unwrap();
    (s, t)
}

/// Pairs 5·10⁻⁷ of the teapot's size either side of the surface: the direct tracer answers
/// at least 99.9 % of them right; a 64-step tessellation (262 k triangles) does not come
/// close, so the pairs are a test that chords fail.
#[test]
fn silhouette_pairs_are_answered_on_the_exact_surface() {
    let (s, t) = direct_teapot();
    let (pairs, reach) = silhouette_pairs(&s.direct, scene_size(&s), 3000, 7, t.intersector());
    assert!(pairs.len() >= 5000, "{} rays", pairs.len());
    let (right, n) = pairs_right(&t.trace(&pairs, &TraceOptions::default()), reach);
    assert!(right as f64 >= 0.999 * n as f64, "direct: {right} of {n}");
    let tess = load("teapot_alone.toml", false, Some(64));
    let tt = tess.tracer(Backend::Native).unwrap();
    let (chords, _) = pairs_right(&tt.trace(&pairs, &TraceOptions::default()), reach);
    assert!(
        (chords as f64) < 0.9 * n as f64,
        "tessellation: {chords} of {n}"
    );
}

/// Hits lie on their patch: `|Q(u, v) − (o + t d)|` at most 10⁻⁵ of the scene's size for
/// every hit of rays from everywhere (the target is p99.9; every one holds here), prim a
/// patch index and (u, v) in its square.
#[test]
fn hits_are_points_of_their_patch() {
    let (s, t) = direct_teapot();
    let rays = packtrace::rays::random_hit(&s, 20_000, 3).unwrap();
    let hits = t.trace(&rays, &TraceOptions::default());
    let size = scene_size(&s);
    let mut n = 0;
    for i in 0..rays.len() {
        let h = hits.get(i);
        let Some(d) = s.direct_of(h.prim) else {
            continue;
        };
        n += 1;
        assert!(
            (0.0..=1.0).contains(&h.u) && (0.0..=1.0).contains(&h.v),
            "{h:?}"
        );
        let off = off_surface(d, &rays.get(i), &h) / size;
        assert!(off <= 1e-5, "ray {i}: {off:e} of the size off its patch");
    }
    assert!(n > 19_000, "{n} patch hits");
}

/// The points where a patch edge collapses (the knob's top, the bottom's centre): rays
/// straight at them and a hair beside them hit, on the surface, with a unit normal along
/// the axis there.
#[test]
fn poles_are_hit_with_the_axis_normal() {
    let (s, t) = direct_teapot();
    // The points where a patch's edge collapses: its four control points are one.
    let poles: Vec<Vec3> = s
        .direct
        .iter()
        .flat_map(|d| (0..4).map(move |e| d.patch.edge(e)))
        .filter(|e| e.iter().all(|p| *p == e[0]))
        .map(|e| e[0])
        .collect();
    let top = poles
        .iter()
        .copied()
        .fold(Vec3::NEG_INFINITY, |a, p| if p.y > a.y { p } else { a });
    let bottom = poles
        .iter()
        .copied()
        .fold(Vec3::INFINITY, |a, p| if p.y < a.y { p } else { a });
    assert!(
        top.y > bottom.y + 2.0,
        "the knob's top {top} and the bottom's centre {bottom}"
    );
    for (pole, dir) in [(top, -Vec3::Y), (bottom, Vec3::Y)] {
        for off in [
            Vec3::ZERO,
            Vec3::new(1e-6, 0.0, 0.0),
            Vec3::new(0.0, 0.0, -3e-7),
            Vec3::new(2e-3, 0.0, 1e-3),
        ] {
            let ray = Ray::new(pole + off - dir * 2.0, dir, 0.0, f32::INFINITY);
            let h = t.intersector().intersect1(&ray);
            assert!(h.is_hit(), "ray at the pole {pole} + {off} misses");
            assert!((h.t - 2.0).abs() < 1e-3, "{h:?}");
            let f = surface(&s, &ray, &h);
            assert!(
                (f.ns.length() - 1.0).abs() < 1e-5 && f.ns.y.abs() > 0.99,
                "{:?}",
                f.ns
            );
        }
    }
}

/// Rays aimed at points of the patches' edges, from all around: none slips through a seam
/// between two patches (each meets the surface at or before its target).
#[test]
fn no_ray_slips_through_a_seam() {
    let (s, t) = direct_teapot();
    let (lo, hi) = s.bounds();
    let c = (lo + hi) * 0.5;
    // Seams: edges two patches share (the same four control points, either way round),
    // not collapsed ones.
    let edges: Vec<(usize, usize, [Vec3; 4])> = (0..s.direct.len())
        .flat_map(|k| (0..4).map(move |e| (k, e)))
        .map(|(k, e)| (k, e, s.direct[k].patch.edge(e)))
        .collect();
    let reversed = |e: &[Vec3; 4]| [e[3], e[2], e[1], e[0]];
    let seams: Vec<(usize, usize)> = edges
        .iter()
        .filter(|(k, _, e)| {
            !e.iter().all(|p| *p == e[0])
                && edges
                    .iter()
                    .any(|(k2, _, f)| k2 != k && (f == e || reversed(f) == *e))
        })
        .map(|&(k, e, _)| (k, e))
        .collect();
    assert!(seams.len() > 40, "{} seam edges", seams.len());
    let mut r = SplitMix(5);
    let mut rays = RayBatch::default();
    for _ in 0..20_000 {
        let (k, edge) = seams[(r.next_f64() * seams.len() as f64) as usize % seams.len()];
        let d = &s.direct[k];
        let x = r.next_f32();
        let (u, v) = [(0.0, x), (1.0, x), (x, 0.0), (x, 1.0)][edge];
        let target = d.patch.eval(u, v);
        let o = c + Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5)
            .normalize()
            * 8.0;
        // Not grazing: a ray tangent to the surface at its target may rightly pass beside
        // a target that f32 rounding moved off the surface.
        if d.patch.normal(u, v).dot((target - o).normalize()).abs() > 0.05 {
            rays.push(Ray::new(o, target - o, 0.0, f32::INFINITY));
        }
    }
    assert!(rays.len() > 15_000);
    let hits = t.trace(&rays, &TraceOptions::default());
    let slipped: Vec<usize> = (0..rays.len())
        .filter(|&i| !(hits.get(i).is_hit() && hits.t[i] <= 1.0 + 1e-5))
        .collect();
    assert!(
        slipped.is_empty(),
        "{} rays through a seam, first {:?}: {:?}",
        slipped.len(),
        slipped.first().map(|&i| rays.get(i)),
        slipped.first().map(|&i| hits.get(i))
    );
}

/// Rays leaving the surface from the renderer's spawn points, shadow and mirror rays on
/// the lit side and refracted rays into the glass, meet no surface within 10⁻⁴ of the
/// scene's size: no self-hits (acne) on the exact surface.
#[test]
fn rays_leaving_the_surface_do_not_hit_it_again() {
    let (s, t) = direct_teapot();
    let rays = packtrace::rays::random_hit(&s, 20_000, 9).unwrap();
    let hits = t.trace(&rays, &TraceOptions::default());
    let size = scene_size(&s) as f32;
    let mut r = SplitMix(2);
    let mut leaving = RayBatch::default();
    for i in 0..rays.len() {
        let (ray, h): (Ray, Hit) = (rays.get(i), hits.get(i));
        if !h.is_hit() {
            continue;
        }
        let f = surface(&s, &ray, &h);
        for outside in [true, false] {
            // A direction at a random angle into the side the ray leaves by, down to 3°.
            let n = if outside { f.ng } else { -f.ng };
            let a = Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5);
            let tangent = (a - n * a.dot(n)).normalize_or_zero();
            let lift = 0.05 + 0.95 * r.next_f32();
            let dir = (n * lift + tangent * (1.0 - lift * lift).sqrt()).normalize();
            leaving.push(Ray::new(f.spawn_point(outside), dir, 0.0, f32::INFINITY));
        }
    }
    let again = t.trace(&leaving, &TraceOptions::default());
    let near = (0..leaving.len())
        .filter(|&i| again.get(i).is_hit() && again.t[i] < 1e-4 * size)
        .count();
    assert!(leaving.len() > 30_000);
    assert_eq!(near, 0, "self-hits among {} leaving rays", leaving.len());
}

/// A scene that mixes direct patches with a sphere, a plane and a tessellated teapot:
/// patches are prims 0..P in scene order, triangles after them with the tessellated
/// tracer's own hits (shifted by P), and it renders.
#[test]
fn direct_patches_mix_with_every_object_type() {
    let dir = common::scenes_dir();
    let text = |direct: bool| {
        format!(
            r#"
[camera]
position = [0.0, 4.0, 12.0]
look_at = [0.0, 1.0, 0.0]
fov = 40
[image]
width = 64
height = 48
[[objects]]
type = "bezier"
file = "teapot.bpt"
direct = {direct}
[[objects]]
type = "sphere"
center = [4.0, 1.0, 0.0]
radius = 1.0
[[objects]]
type = "plane"
size = 20.0
[[objects]]
type = "bezier"
file = "teapot.bpt"
steps = 6
translate = [-5.0, 0.0, -2.0]
"#
        )
    };
    let path = dir.join("mixed.toml");
    let mixed = parse_toml(&text(true), &path, &Limits::default()).unwrap();
    let plain = parse_toml(&text(false), &path, &Limits::default()).unwrap();
    assert_eq!(mixed.direct.len(), 32, "one direct object of 32 patches");
    assert!(mixed.direct.iter().all(|d| d.object == 0));
    let (tm, tp) = (
        mixed.tracer(Backend::Native).unwrap(),
        plain.tracer(Backend::Native).unwrap(),
    );
    let rays = packtrace::rays::random(&mixed, 20_000, 4);
    let (hm, hp) = (
        tm.trace(&rays, &TraceOptions::default()),
        tp.trace(&rays, &TraceOptions::default()),
    );
    let first = plain.mesh.tris.len() - mixed.mesh.tris.len();
    let (mut patches, mut others, mut silhouettes) = (0, 0, 0);
    for i in 0..rays.len() {
        let (a, b) = (hm.get(i), hp.get(i));
        if a.prim >= 32 && b.prim as usize >= first {
            // Both meet another object first: the same triangle, the same bits.
            assert_eq!(a.prim as usize - 32 + first, b.prim as usize, "ray {i}");
            assert_eq!((a.t, a.u, a.v), (b.t, b.u, b.v));
            others += 1;
        } else if a.is_hit() && a.prim < 32 {
            patches += 1;
        } else if a.prim >= 32 {
            // Past the exact silhouette but on the tessellated teapot's chords.
            silhouettes += 1;
        }
    }
    assert!(patches > 500 && others > 2000, "{patches} {others}");
    assert!(
        silhouettes * 100 < patches,
        "{silhouettes} rays past the exact silhouette"
    );
    let o = packtrace::RenderOptions::from_scene(&mixed);
    let (film, stats) = mixed.render(&tm, &o);
    assert_eq!((film.width, film.height), (64, 48));
    assert!(stats.primary == 64 * 48);
}

/// Keys: `direct` is a Bézier object's; elsewhere it is an error naming the key.
#[test]
fn direct_is_a_bezier_key() {
    let text = "[camera]\nposition = [0.0, 0.0, 5.0]\nlook_at = [0.0, 0.0, 0.0]\n[[objects]]\ntype = \"sphere\"\ndirect = true\n";
    let e = parse_toml(text, "s.toml".as_ref(), &Limits::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no key `direct`") && e.contains("s.toml:6"),
        "{e}"
    );
}

/// `check --direct` on a given ray file: it passes, and says how the silhouette pairs went.
#[test]
fn check_direct_passes_on_the_teapot() {
    let tmp = tempfile::tempdir().unwrap();
    let rays = tmp.path().join("r.npy");
    let scene = common::scenes_dir().join("teapot_alone.toml");
    let s = scene.to_str().unwrap();
    let out = common::run(&[
        "rays",
        "primary",
        s,
        "-o",
        rays.to_str().unwrap(),
        "--width",
        "160",
        "--height",
        "90",
        "--direct",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = common::run(&[
        "check",
        s,
        "--direct",
        "--rays",
        rays.to_str().unwrap(),
        "--steps",
        "96",
        "-n",
        "2000",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("direct wrong 0")
            && text.contains("silhouettes: 1000 pairs")
            && text.contains("PASS"),
        "{text}"
    );
}
