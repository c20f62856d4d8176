//! The front door: load a [`Scene`], build a [`Tracer`] over it (Embree's scene → commit
//! → query), then [`Tracer::trace`], [`Tracer::occluded`] or [`Scene::render`]. The CLI,
//! the Python module, the benches and the tests all come in through here.
//!
//! ```
//! use packtrace::{Backend, Limits, Scene, TraceOptions};
//! let scene = Scene::load("scenes/teapot.toml".as_ref(), &Limits::default())?;
//! let tracer = scene.tracer(Backend::Native)?;            // builds the BVH
//! let rays = packtrace::rays::make_rays(&scene, packtrace::RayKind::Primary, 0, 1, (64, 48), 1)
//!     .expect("camera rays");
//! let hits = tracer.trace(&rays, &TraceOptions::default());
//! assert_eq!(hits.len(), 64 * 48);
//! assert!(hits.prim.iter().any(|&p| p >= 0));
//! # Ok::<(), packtrace::Error>(())
//! ```

use crate::accel::build::bvh::{BuildQuality, Bvh};
use crate::accel::build::source::{Indexed, Triangles};
use crate::accel::{HitBatch, Intersector, NativeIntersector, RayBatch, TraceMode};
use crate::driver::{self, RayPath, TraceStats};
use crate::error::Error;
use crate::geometry::mesh::TriMesh;
use crate::render::{film::Film, RenderOptions, RenderStats};
use crate::scene::{Limits, Scene};
use glam::Vec3;
use std::path::Path;

/// The backends of the [`Intersector`] trait.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// Our BVH and SIMD kernels.
    Native,
    /// Intel Embree 4 (feature `embree`).
    Embree,
    /// The exact referee ([`crate::check::referee`]) as a reference tracer: every answer
    /// exact, the t correctly rounded; slow (big-integer arithmetic near edges), for small
    /// meshes and ray sets.
    Exact,
}

/// The order a batch is traced in; hits always come back in the batch's order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Order {
    /// As given.
    #[default]
    Given,
    /// The wavefront's order, in queues of 64 k rays: sorted by its key unless a queue's
    /// rays already come in runs of one key.
    Sorted,
}

/// Which kernels trace a batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Paths {
    /// Native: per 64 k-ray block, single rays or packets, whichever visits fewer nodes on
    /// a sample of the block (decided from counts, so deterministic). Embree: packets.
    #[default]
    Auto,
    /// Every ray singly.
    Single,
    /// Every ray in packets.
    Packets,
}

/// How [`Tracer::trace`] and [`Tracer::occluded`] run.
#[derive(Clone, Copy, Debug, Default)]
pub struct TraceOptions {
    /// Worker threads; 0: the pool the call runs in (all cores, unless inside
    /// [`crate::with_threads`]).
    pub threads: usize,
    /// The order rays are traced in.
    pub order: Order,
    /// Single rays, packets, or the per-block choice.
    pub paths: Paths,
}

/// What a trace did besides its answers: the path each chunk took.
#[derive(Clone, Debug, Default)]
pub struct TraceReport {
    /// Each chunk's path, in chunk order.
    pub modes: Vec<TraceMode>,
    rays: usize,
    sorted: bool,
}

impl TraceReport {
    /// Rays traced singly, not in packets.
    pub fn single_rays(&self) -> usize {
        driver::single_rays(&self.modes, self.rays, self.sorted)
    }
}

/// A backend built over a scene's triangles, ready to answer queries. The native backend
/// is kept as itself, so counting passes and build statistics reach its BVH.
pub enum Tracer {
    /// The native BVH.
    Native(Box<NativeIntersector>),
    /// Another backend, behind the trait.
    Other(Box<dyn Intersector + Send>),
}

impl Tracer {
    /// Builds `backend` over `tris` on the current pool (see [`crate::with_threads`]):
    /// prim `i` of every hit is `tris[i]`.
    ///
    /// ```
    /// use glam::Vec3;
    /// use packtrace::{Backend, Tracer, TraceOptions};
    /// use packtrace::accel::{Ray, RayBatch};
    /// let tris = [[Vec3::ZERO, Vec3::X, Vec3::Y]];
    /// let tracer = Tracer::new(&tris, Backend::Native)?;
    /// let mut rays = RayBatch::default();
    /// rays.push(Ray::new(Vec3::new(0.25, 0.25, 1.0), -Vec3::Z, 0.0, f32::INFINITY));
    /// rays.push(Ray::new(Vec3::new(2.0, 2.0, 1.0), -Vec3::Z, 0.0, f32::INFINITY));
    /// let occ = tracer.occluded(&rays, &TraceOptions::default());
    /// assert_eq!(occ, [true, false]);
    /// # Ok::<(), packtrace::Error>(())
    /// ```
    pub fn new(tris: &[[Vec3; 3]], backend: Backend) -> Result<Tracer, Error> {
        match backend {
            Backend::Native => Self::native_over(tris),
            Backend::Embree => embree(tris).map(Tracer::Other),
            Backend::Exact => Ok(exact(tris)),
        }
    }

    /// [`Tracer::new`] over an indexed mesh (prim `i` is face `i`): the native build reads
    /// the mesh in place, so it holds no triangle list beside it (Embree is handed one).
    /// Errors if a face names a missing position.
    pub fn from_indexed(
        positions: &[Vec3],
        faces: &[[u32; 3]],
        backend: Backend,
    ) -> Result<Tracer, Error> {
        let mesh = indexed(positions, faces)?;
        match backend {
            Backend::Native => Self::native_over(&mesh),
            Backend::Embree | Backend::Exact => {
                let tris: Vec<[Vec3; 3]> = (0..faces.len()).map(|i| mesh.tri(i)).collect();
                if backend == Backend::Exact {
                    Ok(exact(&tris))
                } else {
                    embree(&tris).map(Tracer::Other)
                }
            }
        }
    }

    /// [`Tracer::from_indexed`] over a mesh it takes, freed as soon as the native build
    /// has read it into its triangle blocks, before the 8-wide collapse: the peak of a
    /// trace of a large mesh holds the mesh or the collapse's working set, not both.
    pub fn from_mesh(mesh: TriMesh, backend: Backend) -> Result<Tracer, Error> {
        if backend != Backend::Native {
            return Self::from_indexed(&mesh.positions, &mesh.tris, backend);
        }
        let n = mesh.tris.len();
        let bvh = {
            let m = indexed(&mesh.positions, &mesh.tris)?;
            Bvh::build_from(&m, BuildQuality::default()).map_err(|e| Error::Input(e.to_string()))?
        };
        drop(mesh);
        Ok(Tracer::Native(Box::new(NativeIntersector::from_bvh(
            bvh, n,
        ))))
    }

    fn native_over<T: Triangles + ?Sized>(tris: &T) -> Result<Tracer, Error> {
        let n = NativeIntersector::from_triangles(tris, BuildQuality::default())
            .map_err(|e| Error::Input(e.to_string()))?;
        Ok(Tracer::Native(Box::new(n)))
    }

    /// The backend behind the trait.
    pub fn intersector(&self) -> &dyn Intersector {
        match self {
            Tracer::Native(n) => n.as_ref(),
            Tracer::Other(b) => b.as_ref(),
        }
    }

    /// The native BVH, if this is the native backend.
    pub fn native(&self) -> Option<&NativeIntersector> {
        match self {
            Tracer::Native(n) => Some(n),
            Tracer::Other(_) => None,
        }
    }

    /// The backend's name, as the command line spells it.
    pub fn name(&self) -> &'static str {
        self.intersector().name()
    }

    /// Triangles under the structure.
    pub fn triangle_count(&self) -> usize {
        self.intersector().triangle_count()
    }

    fn path(&self, paths: Paths) -> RayPath<'_> {
        match (paths, self.native()) {
            (Paths::Single, _) => RayPath::Fixed(TraceMode::Single),
            (Paths::Auto, Some(n)) => RayPath::Auto(n),
            _ => RayPath::Fixed(TraceMode::Packets),
        }
    }

    fn report(&self, modes: Vec<TraceMode>, rays: &RayBatch, o: &TraceOptions) -> TraceReport {
        TraceReport {
            modes,
            rays: rays.len(),
            sorted: o.order == Order::Sorted,
        }
    }

    /// Nearest hits: `hits[i]` is ray `i`'s (a miss is t = +inf, prim = -1).
    pub fn trace(&self, rays: &RayBatch, o: &TraceOptions) -> HitBatch {
        let mut hits = HitBatch::default();
        self.trace_into(rays, o, &mut hits);
        hits
    }

    /// [`Tracer::trace`] into the caller's columns, with the path each chunk took. Columns
    /// of the batch's length are written in place (no allocation, no page faults: size
    /// them once and trace again); others are resized first.
    pub fn trace_into(
        &self,
        rays: &RayBatch,
        o: &TraceOptions,
        hits: &mut HitBatch,
    ) -> TraceReport {
        let sorted = o.order == Order::Sorted;
        let modes = driver::trace_into(
            self.intersector(),
            rays,
            (self.path(o.paths), o.threads, sorted),
            hits,
        );
        self.report(modes, rays, o)
    }

    /// Occlusion: `out[i]` is whether anything lies in ray `i`'s `[tnear, tfar]`.
    pub fn occluded(&self, rays: &RayBatch, o: &TraceOptions) -> Vec<bool> {
        let mut out = Vec::new();
        self.occluded_into(rays, o, &mut out);
        out
    }

    /// [`Tracer::occluded`] into the caller's buffer, written in place when it has the
    /// batch's length (else resized first), with the path each chunk took.
    pub fn occluded_into(
        &self,
        rays: &RayBatch,
        o: &TraceOptions,
        out: &mut Vec<bool>,
    ) -> TraceReport {
        let sorted = o.order == Order::Sorted;
        let modes = driver::occlude_into(
            self.intersector(),
            rays,
            (self.path(o.paths), o.threads, sorted),
            out,
        );
        self.report(modes, rays, o)
    }

    /// Per-ray traversal counters of the trace that gave `report`, by a second, counting
    /// pass over the same chunks on the same paths (native backend only; `None` else).
    pub fn count(
        &self,
        rays: &RayBatch,
        report: &TraceReport,
        occluded: bool,
    ) -> Option<TraceStats> {
        let c = self.counters(rays, report, occluded)?;
        Some(TraceStats::of(c, rays.len()))
    }

    /// The raw counters of [`Tracer::count`], to be summed over batches.
    pub fn counters(
        &self,
        rays: &RayBatch,
        report: &TraceReport,
        occluded: bool,
    ) -> Option<crate::accel::stats::Counters> {
        let n = self.native()?;
        Some(driver::trace_counters(
            n,
            rays,
            (&report.modes, report.sorted),
            occluded,
        ))
    }
}

/// The indexed triangles of a mesh, or the input error of a face that names a missing
/// position.
fn indexed<'a>(positions: &'a [Vec3], faces: &'a [[u32; 3]]) -> Result<Indexed<'a>, Error> {
    Indexed::new(positions, faces).ok_or_else(|| {
        Error::Input(format!(
            "a face names a vertex past the {} positions",
            positions.len()
        ))
    })
}

/// The exact referee as a backend.
fn exact(tris: &[[Vec3; 3]]) -> Tracer {
    Tracer::Other(Box::new(crate::check::referee::Referee::new(tris)))
}

/// The Embree backend with robust scene flags, its device on the current pool's thread
/// count, so that `--threads` bounds its build too.
#[cfg(feature = "embree")]
fn embree(tris: &[[Vec3; 3]]) -> Result<Box<dyn Intersector + Send>, Error> {
    use crate::accel::backends::embree::{EmbreeIntersector, SceneFlags};
    let threads = Some(rayon::current_num_threads());
    EmbreeIntersector::with_threads(tris, SceneFlags::Robust, threads)
        .map(|e| Box::new(e) as Box<dyn Intersector + Send>)
        .map_err(Error::Backend)
}

#[cfg(not(feature = "embree"))]
fn embree(_: &[[Vec3; 3]]) -> Result<Box<dyn Intersector + Send>, Error> {
    Err(Error::Input(
        "this build has no Embree backend: build with `--features embree` after scripts/setup-embree".into(),
    ))
}

impl Scene {
    /// Loads a `.toml` scene or an `.obj` mesh on the current pool (tessellation,
    /// orientation votes and refinement set-up included).
    pub fn load(path: &Path, limits: &Limits) -> Result<Scene, Error> {
        Ok(crate::scene::load(path, limits)?)
    }

    /// Builds `backend` over the scene's triangles ([`Tracer::new`]), read from its mesh
    /// in place ([`Tracer::from_indexed`]). A scene with direct patches
    /// ([`Scene::direct`]) gets the direct backend over them and its triangles, whichever
    /// backend is asked for but Embree and the referee, which trace triangles only.
    pub fn tracer(&self, backend: Backend) -> Result<Tracer, Error> {
        if self.direct.is_empty() {
            return Tracer::from_indexed(&self.mesh.positions, &self.mesh.tris, backend);
        }
        if backend != Backend::Native {
            return Err(Error::Input(format!(
                "the {} backend traces triangles only: drop --direct (or `direct = true`), or trace with the native backend",
                if backend == Backend::Embree { "embree" } else { "exact" }
            )));
        }
        self.direct_intersector()
            .map(|d| Tracer::Other(Box::new(d)))
            .map_err(|e| Error::Input(e.to_string()))
    }

    /// Renders the scene through `tracer` (Whitted shading, sorted wavefronts), on
    /// `o.threads` threads.
    ///
    /// ```
    /// use packtrace::{Backend, Limits, RenderOptions, Scene};
    /// let scene = Scene::load("scenes/teapot.toml".as_ref(), &Limits::default())?;
    /// let tracer = scene.tracer(Backend::Native)?;
    /// let o = RenderOptions { width: 32, height: 24, spp: 1, ..RenderOptions::from_scene(&scene) };
    /// let (film, stats) = scene.render(&tracer, &o);
    /// assert_eq!((film.width, film.height), (32, 24));
    /// assert_eq!(stats.primary, 32 * 24);
    /// # Ok::<(), packtrace::Error>(())
    /// ```
    pub fn render(&self, tracer: &Tracer, o: &RenderOptions) -> (Film, RenderStats) {
        crate::render::render(self, tracer.intersector(), o)
    }
}
