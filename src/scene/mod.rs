//! Scene files → [`Scene`]: camera, lights, materials, and every object tessellated into one
//! triangle mesh (the triangle order of that mesh is the prim id everywhere).

pub mod bpt;
pub mod error;
mod keys;
mod raw;
mod toml_scene;

use crate::accel::backends::direct::DirectIntersector;
use crate::accel::backends::native::NativeIntersector;
use crate::accel::build::bvh::BuildError;
use crate::accel::build::bvh::BuildQuality;
use crate::accel::{Hit, HitBatch, Intersector, Ray, RayBatch};
use crate::geometry::orient::{orient_outward, Orientation};
use crate::geometry::refine::{refine, SurfaceHit};
use crate::geometry::Patch;
use crate::geometry::TriMesh;
use glam::{Affine3A, Vec3};
use std::path::Path;

pub use error::{IoCause, SceneError};
pub use toml_scene::{load_toml, parse_toml, Limits};

/// Pinhole camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub position: Vec3,
    pub look_at: Vec3,
    pub up: Vec3,
    /// Vertical field of view in degrees.
    pub fov: f32,
}

/// Image and path settings.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    /// Longest path in bounces after the primary hit (0: local shading only).
    pub max_depth: u32,
    /// Paths whose weight (largest channel of the product of k's) falls below this end.
    pub min_weight: f32,
    pub background: Vec3,
    /// Ambient light intensity (Dolezal's constant ambient term).
    pub ambient: Vec3,
}

/// A point light; `color` already includes the intensity.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    pub position: Vec3,
    pub color: Vec3,
}

/// Solid texture kinds (Dolezal, Pic. 5), evaluated at the object-space hit point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TextureKind {
    Checker,
    Marble,
    Wood,
}

/// A solid texture: `colors[0]` and `colors[1]` blended by a pattern of period `scale`.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub kind: TextureKind,
    pub scale: f32,
    pub colors: [Vec3; 2],
    /// Strength of the turbulence perturbation (marble veins, wood rings).
    pub turbulence: f32,
    /// Octaves of noise summed into the turbulence.
    pub octaves: u32,
}

/// Phong material (Dolezal §3–4).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub color: Vec3,
    pub ka: f32,
    pub kd: f32,
    pub ks: f32,
    pub shininess: f32,
    /// Reflection coefficient kR.
    pub kr: f32,
    /// Transmission coefficient kT.
    pub kt: f32,
    /// Index of refraction of the object's inside (outside is 1).
    pub ior: f32,
    /// Weight kR and kT by Schlick's Fresnel term.
    pub fresnel: bool,
    pub texture: Option<Texture>,
}

impl Default for Material {
    fn default() -> Self {
        Self {
            color: Vec3::splat(0.8),
            ka: 0.1,
            kd: 0.8,
            ks: 0.2,
            shininess: 32.0,
            kr: 0.0,
            kt: 0.0,
            ior: 1.5,
            fresnel: false,
            texture: None,
        }
    }
}

/// One object of the scene after tessellation.
#[derive(Clone, Debug)]
pub struct Object {
    pub name: String,
    pub material: usize,
    /// World → object transform (solid textures are evaluated in object space).
    pub world_to_object: Affine3A,
    /// Shading uses the triangle's own normal.
    pub flat: bool,
    /// Hits are moved onto the bicubic surface (`refine = true` or `--refine`).
    pub refine: bool,
}

/// A loaded scene: settings plus one mesh of all triangles, each tagged with its object.
#[derive(Clone, Debug)]
pub struct Scene {
    pub camera: Camera,
    pub settings: Settings,
    pub lights: Vec<Light>,
    pub materials: Vec<Material>,
    pub objects: Vec<Object>,
    pub mesh: TriMesh,
    /// `tri_object[prim]` = index into `objects`.
    pub tri_object: Vec<u32>,
    /// The world-space patches of the Bézier objects shaded with analytic normals (the
    /// patch's normal at the hit's patch parameters) or refined onto the bicubic surface
    /// (`refine = true` or `--refine`); empty when there are none.
    pub patches: Vec<Patch>,
    /// `tri_patch[prim]` = index into `patches`, or [`NO_PATCH`]; empty when `patches` is.
    /// The corner patch parameters are `mesh.uv` of the triangle's vertices.
    pub tri_patch: Vec<u32>,
    /// Direct mode (`direct = true` or `--direct`): the patches rays meet themselves, in
    /// scene order (each direct object's patches in file order, one object after
    /// another). Prim `k < direct.len()` of a hit is `direct[k]` at patch parameters
    /// `(u, v)`; prim `direct.len() + i` is the mesh's triangle `i`.
    pub direct: Vec<DirectPatch>,
}

/// A patch traced directly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirectPatch {
    /// World-space control points.
    pub patch: Patch,
    /// Index into `objects`.
    pub object: u32,
    /// `∂Q/∂u × ∂Q/∂v` points out of the object (else the normal is turned).
    pub outward: bool,
}

/// A triangle that is not refined.
pub const NO_PATCH: u32 = u32::MAX;

impl Scene {
    /// Appends a direct object's patches, each with its outward vote.
    pub(crate) fn add_direct(&mut self, object: u32, patches: &[Patch], outward: Vec<bool>) {
        self.direct
            .extend(patches.iter().zip(outward).map(|(p, o)| DirectPatch {
                patch: *p,
                object,
                outward: o,
            }));
    }

    /// The first triangle prim: the number of direct patches (0 without direct mode).
    #[inline]
    pub fn prim_base(&self) -> usize {
        self.direct.len()
    }

    /// The mesh triangle of a hit prim, `None` for a direct patch or a miss.
    #[inline]
    pub fn triangle_of(&self, prim: i32) -> Option<usize> {
        usize::try_from(prim).ok()?.checked_sub(self.direct.len())
    }

    /// The direct patch of a hit prim, `None` for a triangle or a miss.
    #[inline]
    pub fn direct_of(&self, prim: i32) -> Option<&DirectPatch> {
        self.direct.get(usize::try_from(prim).ok()?)
    }

    /// The object a hit prim belongs to.
    #[inline]
    pub fn object_of(&self, prim: i32) -> &Object {
        let k = match self.direct_of(prim) {
            Some(d) => d.object,
            None => self.tri_object[self.triangle_of(prim).expect("a hit prim")],
        };
        &self.objects[k as usize]
    }

    /// Appends the patch references of the next object's triangles (`tri_patch` indexes
    /// `patches`; [`NO_PATCH`] for unrefined triangles).
    pub(crate) fn add_patches(&mut self, patches: &[Patch], tri_patch: &[u32]) {
        let base = self.patches.len() as u32;
        self.patches.extend_from_slice(patches);
        self.tri_patch.extend(tri_patch.iter().map(|&k| {
            if k == NO_PATCH {
                NO_PATCH
            } else {
                base + k
            }
        }));
    }

    /// The patch of a hit's triangle and the hit's patch parameters, interpolated from the
    /// triangle's corners; `None` for triangles without patch data.
    pub fn patch_at(&self, hit: &Hit) -> Option<(&Patch, [f32; 2])> {
        let prim = self.triangle_of(hit.prim)?;
        let k = *self.tri_patch.get(prim)?;
        if k == NO_PATCH {
            return None;
        }
        let [a, b, c] = self.mesh.tris[prim].map(|i| self.mesh.uv[i as usize]);
        let w = 1.0 - hit.u - hit.v;
        let uv = [
            w * a[0] + hit.u * b[0] + hit.v * c[0],
            w * a[1] + hit.u * b[1] + hit.v * c[1],
        ];
        Some((&self.patches[k as usize], uv))
    }

    /// The hit moved onto the bicubic surface of its patch ([`refine`]), when its object
    /// is refined and Newton converges; `None` keeps the triangle hit.
    pub fn refine_hit(&self, ray: &Ray, hit: &Hit) -> Option<SurfaceHit> {
        let (patch, uv0) = self.patch_at(hit)?;
        let prim = self.triangle_of(hit.prim)?;
        if !self.objects[self.tri_object[prim] as usize].refine {
            return None;
        }
        let [p0, p1, p2] = self.mesh.tris[prim].map(|i| self.mesh.positions[i as usize]);
        // The tessellation lies within a triangle's size of the surface.
        let reach = 2.0
            * (p1 - p0)
                .length()
                .max((p2 - p1).length())
                .max((p0 - p2).length());
        refine(
            patch,
            uv0,
            ray.org,
            ray.dir,
            hit.t,
            (ray.tnear, ray.tfar),
            reach,
        )
    }

    /// Drops what answering ray queries does not read once the triangles are taken: the
    /// shading normals always, and when no object refines its hits ([`Scene::refine_hits`]
    /// reads the mesh, its patch parameters and the object of each triangle) the mesh and
    /// the triangle-to-object map too. Rendering needs them all: call this only in a
    /// caller that traces (`packtrace trace`: the 4.2 M-triangle teapot OBJ's peak drops
    /// by the mesh, about 117 MB).
    pub fn keep_only_for_queries(&mut self) {
        self.keep_only_for_queries_and_mesh();
        if !self.refines() {
            self.mesh = TriMesh::default();
        }
    }

    /// [`Scene::keep_only_for_queries`] but for the mesh's positions and faces, which a
    /// build reads in place ([`Scene::tracer`]): call it before the build, and
    /// `keep_only_for_queries` after it.
    pub fn keep_only_for_queries_and_mesh(&mut self) {
        self.mesh.normals = Vec::new();
        if !self.refines() {
            self.tri_object = Vec::new();
        }
    }

    /// The direct backend over the scene's direct patches and its triangles (prims:
    /// patches first, [`Scene::direct`]); what [`Scene::tracer`](crate::Scene::tracer)
    /// builds for a scene that has direct patches.
    pub fn direct_intersector(&self) -> Result<DirectIntersector, BuildError> {
        let patches: Vec<Patch> = self.direct.iter().map(|d| d.patch).collect();
        DirectIntersector::new(&patches, &self.triangles())
    }

    /// Whether any object refines its hits.
    pub fn refines(&self) -> bool {
        self.objects.iter().any(|o| o.refine)
    }

    /// Replaces the `t` of every refined hit of a batch by its refined `t` (`trace
    /// --refine`); `u, v, prim` stay the triangle's. Returns how many were refined.
    pub fn refine_hits(&self, rays: &RayBatch, hits: &mut HitBatch) -> usize {
        if !self.refines() {
            return 0;
        }
        let mut n = 0;
        for i in 0..hits.t.len() {
            let h = hits.get(i);
            if let Some(s) = self.refine_hit(&rays.get(i), &h) {
                hits.t[i] = s.t;
                n += 1;
            }
        }
        n
    }

    /// The triangles in prim order, as the intersectors take them.
    pub fn triangles(&self) -> Vec<[Vec3; 3]> {
        (0..self.mesh.tris.len())
            .map(|i| self.mesh.triangle(i))
            .collect()
    }

    /// Axis-aligned bounds of all vertices and direct patches' control points.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.mesh
            .positions
            .iter()
            .chain(self.direct.iter().flat_map(|d| d.patch.p.iter()))
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
                (a.min(*p), b.max(*p))
            })
    }

    /// A bare scene around a mesh (for `trace`/`check` on an OBJ): camera looking at it.
    pub fn from_mesh(mesh: TriMesh, name: &str) -> Scene {
        let n = mesh.tris.len();
        let mut s = Scene {
            camera: Camera {
                position: Vec3::new(0.0, 0.0, 5.0),
                look_at: Vec3::ZERO,
                up: Vec3::Y,
                fov: 40.0,
            },
            settings: Settings {
                width: 640,
                height: 480,
                spp: 1,
                max_depth: 3,
                min_weight: 0.01,
                background: Vec3::splat(0.1),
                ambient: Vec3::splat(0.1),
            },
            lights: vec![],
            materials: vec![Material::default()],
            objects: vec![Object {
                name: name.into(),
                material: 0,
                world_to_object: Affine3A::IDENTITY,
                flat: false,
                refine: false,
            }],
            mesh,
            tri_object: vec![0; n],
            patches: Vec::new(),
            tri_patch: Vec::new(),
            direct: Vec::new(),
        };
        let (lo, hi) = s.bounds();
        if lo.is_finite() && hi.is_finite() {
            let c = (lo + hi) * 0.5;
            let r = (hi - lo).length().max(1e-6);
            s.camera.look_at = c;
            s.camera.position = c + Vec3::new(0.3, 0.4, 1.0).normalize() * r * 1.6;
            s.lights.push(Light {
                position: c + Vec3::new(1.0, 2.0, 1.5) * r,
                color: Vec3::ONE,
            });
        }
        s
    }
}

/// Winds an object's mesh consistently and outward ([`orient_outward`]), voting with rays
/// traced by the native backend over the mesh alone.
pub fn orient(mesh: &mut TriMesh) -> Orientation {
    orient_outward(mesh, |m, rays| {
        let tris: Vec<[Vec3; 3]> = (0..m.tris.len()).map(|i| m.triangle(i)).collect();
        let Ok(accel) = NativeIntersector::new(&tris, BuildQuality::Fast) else {
            return Vec::new();
        };
        rays.iter()
            .map(|r| {
                let h = accel.intersect1(&Ray::new(r.org, r.dir, 0.0, f32::INFINITY));
                h.is_hit().then_some(h.prim as u32)
            })
            .collect()
    })
}

/// Loads a `.toml` scene, or an `.obj` mesh as a bare scene.
pub fn load(path: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let is_obj = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    if is_obj {
        let m = load_obj(path, !limits.queries_only)?;
        if m.tris.len() as u64 > limits.max_triangles {
            return Err(SceneError::new(
                path,
                None,
                format!(
                    "{} triangles exceed the budget of {} (raise it with --max-triangles)",
                    m.tris.len(),
                    limits.max_triangles
                ),
            ));
        }
        Ok(Scene::from_mesh(m, &path.display().to_string()))
    } else {
        load_toml(path, limits)
    }
}

/// Reads a file to text with an error naming it.
pub(crate) fn read_text(path: &Path) -> Result<String, SceneError> {
    std::fs::read_to_string(path).map_err(|e| {
        SceneError::new(path, None, format!("cannot read the file: {e}")).with_io(&e, path)
    })
}

/// Reads an OBJ mesh, with its averaged shading normals if `normals`.
pub fn load_obj(path: &Path, normals: bool) -> Result<TriMesh, SceneError> {
    use crate::geometry::mesh::{read_obj_with, ObjReadError};
    let io = |e: std::io::Error| {
        SceneError::new(path, None, format!("cannot read the file: {e}")).with_io(&e, path)
    };
    let f = std::fs::File::open(path).map_err(io)?;
    read_obj_with(f, normals).map_err(|e| match e {
        ObjReadError::Io(e) => io(e),
        ObjReadError::Parse(e) => SceneError::new(path, Some((e.line, e.col)), e.msg),
    })
}
