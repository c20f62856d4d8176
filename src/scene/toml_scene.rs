//! The TOML scene format (documented in the README). Every number is checked while it is
//! deserialised, so an error points at the offending value's line and column.

use super::bpt::parse_bpt;
use super::error::SceneError;
use super::raw::*;
use super::{
    load_obj, read_text, Camera, Light, Material, Object, Scene, Settings, Texture, NO_PATCH,
};
use crate::geometry::mesh::NormalMode;
use crate::geometry::tessellate::{tessellate, Tessellation};
use crate::geometry::{shapes, Patch, TriMesh};
use glam::{Affine3A, EulerRot, Quat, Vec3};
use std::path::{Path, PathBuf};

/// Resource limits checked before any large allocation.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Most triangles a scene may tessellate to (a trace holds about 165 bytes each at its
    /// peak, BVH build included: README, "Limits and errors").
    pub max_triangles: u64,
    /// Tessellate every Bézier object on a uniform grid of this many steps instead of its
    /// own setting (benchmarks at a chosen triangle count).
    pub steps_override: Option<u32>,
    /// Refine the hits of every Bézier object onto its bicubic surface (`--refine`), as if
    /// each said `refine = true`.
    pub refine_all: bool,
    /// Trace every Bézier object's patches themselves (`--direct`), as if each said
    /// `direct = true`.
    pub direct_all: bool,
    /// The scene is loaded for ray queries only (`trace`): an OBJ mesh gets no shading
    /// normals. Averaging them welds the vertices through a hash table, about 60 bytes a
    /// vertex while it runs: at 262 k triangles a quarter of `trace`'s peak.
    pub queries_only: bool,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_triangles: 20_000_000,
            steps_override: None,
            refine_all: false,
            direct_all: false,
            queries_only: false,
        }
    }
}

/// Loads a TOML scene file and tessellates its objects.
pub fn load_toml(path: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let text = read_text(path)?;
    parse_toml(&text, path, limits)
}

/// Parses scene text as if read from `path` (relative files resolve beside it).
pub fn parse_toml(text: &str, path: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let raw: RawScene = toml::from_str(text).map_err(|e| {
        let pos = e.span().map(|s| super::error::line_col(text, s.start));
        SceneError::new(path, pos, e.message().trim().to_string())
    })?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    build(raw, path, text, &dir, limits)
}

fn build(
    raw: RawScene,
    path: &Path,
    text: &str,
    dir: &Path,
    limits: &Limits,
) -> Result<Scene, SceneError> {
    let err_at = |at: usize, msg: String| SceneError::at(path, text, at, msg);
    let camera = Camera {
        position: v3(raw.camera.position),
        look_at: v3(raw.camera.look_at),
        up: v3(raw.camera.up),
        fov: raw.camera.fov.0,
    };
    let fwd = camera.look_at - camera.position;
    if fwd.length_squared() == 0.0 || fwd.cross(camera.up).length_squared() == 0.0 {
        return Err(SceneError::new(path, None, "[camera]: look_at must differ from position, and up must not be parallel to the view direction"));
    }
    let i = raw.image;
    let settings = Settings {
        width: i.width.0,
        height: i.height.0,
        spp: i.spp.0,
        max_depth: i.max_depth.0,
        min_weight: i.min_weight.0,
        background: col(raw.world.background),
        ambient: col(raw.world.ambient),
    };
    let lights = raw
        .lights
        .iter()
        .map(|l| Light {
            position: v3(l.position),
            color: col(l.color) * l.intensity.0,
        })
        .collect();
    let mut names: Vec<String> = Vec::new();
    let mut materials = Vec::new();
    for (name, m) in raw.materials {
        let d = Material::default();
        materials.push(Material {
            color: m.color.map(col).unwrap_or(d.color),
            ka: m.ambient.map_or(d.ka, |x| x.0),
            kd: m.diffuse.map_or(d.kd, |x| x.0),
            ks: m.specular.map_or(d.ks, |x| x.0),
            shininess: m.shininess.map_or(d.shininess, |x| x.0),
            kr: m.reflection.map_or(d.kr, |x| x.0),
            kt: m.transmission.map_or(d.kt, |x| x.0),
            ior: m.ior.map_or(d.ior, |x| x.0),
            fresnel: m.fresnel,
            texture: m.texture.map(|t| Texture {
                kind: t.kind,
                scale: t.scale.0.max(1e-6),
                colors: [col(t.colors[0]), col(t.colors[1])],
                turbulence: t.turbulence.0,
                octaves: t.octaves.0,
            }),
        });
        names.push(name);
    }
    let default_material = materials.len();
    materials.push(Material::default());

    let mut scene = Scene {
        camera,
        settings,
        lights,
        materials,
        objects: Vec::new(),
        mesh: TriMesh::default(),
        tri_object: Vec::new(),
        patches: Vec::new(),
        tri_patch: Vec::new(),
        direct: Vec::new(),
    };
    for (k, o) in raw.objects.into_iter().enumerate() {
        let at = o.span().start;
        let o = o.into_inner();
        let material = match &o.material {
            None => default_material,
            Some(m) => names.iter().position(|n| n == m.get_ref()).ok_or_else(|| {
                err_at(
                    m.span().start,
                    format!(
                        "unknown material '{}' (defined: {})",
                        m.get_ref(),
                        if names.is_empty() {
                            "none".into()
                        } else {
                            names.join(", ")
                        }
                    ),
                )
            })?,
        };
        let xf = transform(&o);
        let name = o
            .name
            .clone()
            .unwrap_or_else(|| format!("object {} ({:?})", k + 1, o.kind).to_lowercase());
        let mode = o.normals.unwrap_or_default();
        let direct = o.kind == Kind::Bezier && (o.direct.unwrap_or(false) || limits.direct_all);
        if direct {
            let obj = scene.objects.len() as u32;
            let (mesh, patches) =
                object_mesh(&o, &xf, path, text, dir, &vote_limits(limits), at, 0)?;
            if let Some((patches, tri_patch)) = patches {
                scene.add_direct(obj, &patches, outward_votes(mesh, &patches, &tri_patch));
            }
            scene.objects.push(Object {
                name,
                material,
                world_to_object: xf.inverse(),
                flat: mode == NormalMode::Flat,
                refine: false,
            });
            continue;
        }
        let refine = o.refine.unwrap_or(false) || limits.refine_all;
        let (mut mesh, patches) = object_mesh(
            &o,
            &xf,
            path,
            text,
            dir,
            limits,
            at,
            scene.mesh.tris.len() as u64,
        )?;
        if matches!(o.kind, Kind::Bezier | Kind::Mesh | Kind::Sphere) {
            super::orient(&mut mesh);
        }
        mesh.apply_normal_mode(mode);
        // Analytic normals of patches and refinement both look up the hit's patch.
        let keep = refine || mode == NormalMode::Analytic;
        match patches {
            Some((patches, tri_patch)) if keep => scene.add_patches(&patches, &tri_patch),
            _ => scene.add_patches(&[], &vec![NO_PATCH; mesh.tris.len()]),
        }
        let obj = scene.objects.len() as u32;
        scene
            .tri_object
            .extend(std::iter::repeat_n(obj, mesh.tris.len()));
        scene.mesh.append(&mesh);
        scene.objects.push(Object {
            name,
            material,
            world_to_object: xf.inverse(),
            flat: mode == NormalMode::Flat,
            refine: refine && o.kind == Kind::Bezier,
        });
    }
    if scene.patches.is_empty() {
        scene.tri_patch = Vec::new();
        scene.mesh.uv = Vec::new();
    }
    Ok(scene)
}

/// The limits of a direct object's tessellation, made only for its orientation votes: a
/// uniform grid of [`VOTE_STEPS`] steps per patch, whatever its own setting.
fn vote_limits(limits: &Limits) -> Limits {
    Limits {
        steps_override: Some(VOTE_STEPS),
        ..limits.clone()
    }
}

/// Steps of the grid a direct object is oriented by (128 triangles a patch).
const VOTE_STEPS: u32 = 8;

/// Whether each patch's own normal `∂Q/∂u × ∂Q/∂v` points outward: the mesh is wound
/// outward ([`super::orient`]), and each patch takes the side most of its triangles'
/// normals agree with (weighted by area) at their centres.
fn outward_votes(mut mesh: TriMesh, patches: &[Patch], tri_patch: &[u32]) -> Vec<bool> {
    super::orient(&mut mesh);
    let mut votes = vec![0.0f64; patches.len()];
    for (i, &k) in tri_patch.iter().enumerate() {
        if k == NO_PATCH {
            continue;
        }
        let [a, b, c] = mesh.tris[i].map(|v| v as usize);
        let (p0, p1, p2) = (mesh.positions[a], mesh.positions[b], mesh.positions[c]);
        let n = (p1 - p0).cross(p2 - p0);
        let uv = [mesh.uv[a], mesh.uv[b], mesh.uv[c]];
        let (u, v) = (
            (uv[0][0] + uv[1][0] + uv[2][0]) / 3.0,
            (uv[0][1] + uv[1][1] + uv[2][1]) / 3.0,
        );
        let (du, dv) = patches[k as usize].derivs(u, v);
        votes[k as usize] += n.dot(du.cross(dv).normalize_or_zero()) as f64;
    }
    votes.into_iter().map(|w| w >= 0.0).collect()
}

/// `T · Rz · Ry · Rx · S` from the object's translate, rotate (degrees) and scale.
fn transform(o: &RawObject) -> Affine3A {
    let t = o.translate.map(v3).unwrap_or(Vec3::ZERO);
    let r = o.rotate.map(v3).unwrap_or(Vec3::ZERO);
    let s = match o.scale.as_ref().map(|s| s.get_ref()) {
        None => Vec3::ONE,
        Some(Scale::Uniform(f)) => Vec3::splat(f.0),
        Some(Scale::Axes(a)) => v3(*a),
    };
    let q = Quat::from_euler(
        EulerRot::ZYX,
        r.z.to_radians(),
        r.y.to_radians(),
        r.x.to_radians(),
    );
    Affine3A::from_scale_rotation_translation(s, q, t)
}

/// A Bézier object's world-space patches and each of its triangles' patch index.
type PatchRefs = (Vec<Patch>, Vec<u32>);

#[allow(clippy::too_many_arguments)]
fn object_mesh(
    o: &RawObject,
    xf: &Affine3A,
    path: &Path,
    text: &str,
    dir: &Path,
    limits: &Limits,
    at: usize,
    so_far: u64,
) -> Result<(TriMesh, Option<PatchRefs>), SceneError> {
    let err = |msg: String| SceneError::at(path, text, at, msg);
    if let Err(msg) = super::keys::check_keys(o) {
        // Point at the offending key where it can be found.
        let key = msg.split('`').nth(1).unwrap_or("");
        return Err(SceneError::at(
            path,
            text,
            super::keys::key_position(text, at, key),
            msg,
        ));
    }
    if let Some(s) = &o.scale {
        let bad = match s.get_ref() {
            Scale::Uniform(f) => f.0 == 0.0,
            Scale::Axes(a) => a.iter().any(|f| f.0 == 0.0),
        };
        if bad {
            return Err(SceneError::at(
                path,
                text,
                s.span().start,
                "scale must not be zero",
            ));
        }
    }
    let budget = |n: u64| {
        if so_far + n > limits.max_triangles {
            Err(err(format!(
                "this object would bring the scene to {} triangles, over the budget of {} (a trace of them peaks at about {} MiB); use coarser steps/flatness or raise --max-triangles",
                so_far + n,
                limits.max_triangles,
                (so_far + n) * 390 / (1 << 20)
            )))
        } else {
            Ok(())
        }
    };
    let mut mesh = match o.kind {
        Kind::Bezier => {
            let patches: Vec<Patch> = match (&o.file, &o.patches) {
                (Some(f), None) => {
                    let p = resolve(dir, f.get_ref());
                    let t = std::fs::read_to_string(&p).map_err(|e| SceneError::at(path, text, f.span().start, format!("cannot read '{}': {e}", p.display())).with_io(&e, &p))?;
                    parse_bpt(&t).map_err(|e| SceneError::new(&p, Some((e.line, e.col)), e.msg))?
                }
                (None, Some(list)) => {
                    let mut v = Vec::new();
                    for p in list {
                        if p.get_ref().len() != 16 {
                            return Err(SceneError::at(path, text, p.span().start, format!("a bicubic patch needs 16 control points, found {}", p.get_ref().len())));
                        }
                        let mut cp = [Vec3::ZERO; 16];
                        for (c, q) in cp.iter_mut().zip(p.get_ref()) {
                            *c = v3(*q);
                        }
                        v.push(Patch { p: cp });
                    }
                    v
                }
                _ => return Err(err("a bezier object needs exactly one of `file` (a .bpt) or `patches` (inline control points)".into())),
            };
            let world: Vec<Patch> = patches
                .iter()
                .map(|p| p.map(|q| xf.transform_point3(q)))
                .collect();
            let tess = match (limits.steps_override, o.steps, o.flatness) {
                (Some(s), _, _) => Tessellation::Uniform {
                    steps: s.clamp(1, MAX_STEPS),
                },
                (None, _, Some(f)) => Tessellation::Adaptive {
                    flatness: f.0,
                    max_steps: o.max_steps.map_or(64, |n| n.0),
                },
                (None, s, None) => Tessellation::Uniform {
                    steps: s.map_or(8, |n| n.0),
                },
            };
            budget(tess.triangle_bound(&world))?;
            let (mesh, tri_patch) = tessellate(&world, &tess);
            return Ok((mesh, Some((world, tri_patch))));
        }
        Kind::Mesh => {
            let f = o
                .file
                .as_ref()
                .ok_or_else(|| err("a mesh object needs `file` (a Wavefront .obj)".into()))?;
            let p = resolve(dir, f.get_ref());
            let m = load_obj(&p, true)?;
            budget(m.tris.len() as u64)?;
            m
        }
        Kind::Sphere => {
            let rings = o.rings.map_or(32, |n| n.0);
            let segs = o.segments.map_or(2 * rings, |n| n.0);
            budget(2 * rings as u64 * segs as u64)?;
            shapes::sphere(
                o.center.map(v3).unwrap_or(Vec3::ZERO),
                o.radius.map_or(1.0, |r| r.0),
                rings,
                segs,
            )
        }
        Kind::Plane => {
            let steps = o.steps.map_or(1, |n| n.0);
            budget(2 * steps as u64 * steps as u64)?;
            shapes::plane(o.size.map_or(10.0, |s| s.0), steps)
        }
        Kind::Quad => {
            let p = o.points.ok_or_else(|| {
                err(
                    "a quad needs `points`: four corners, counter-clockwise seen from the front"
                        .into(),
                )
            })?;
            shapes::quad(p.map(v3), o.steps.map_or(1, |n| n.0))
        }
    };
    mesh.transform(xf);
    Ok((mesh, None))
}

/// `f` relative to the scene file's folder `dir` (an absolute `f` as it is).
fn resolve(dir: &Path, f: &str) -> PathBuf {
    dir.join(f) // Path::join keeps an absolute `f` whole
}
