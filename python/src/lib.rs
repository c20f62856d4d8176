//! `import packtrace`: scenes, rays and images as NumPy arrays. The Python package
//! (`python/packtrace/__init__.py`) wraps this extension module: it turns the hit columns
//! into the structured dtype of HITS.npy.

// pyo3 0.22's `#[pymethods]` expansion converts every `PyResult` error into `PyErr`
// again, which clippy flags on each method (pyo3 issue 4327, fixed in 0.23).
#![allow(clippy::useless_conversion)]

use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use packtrace::accel::{Ray, RayBatch};
use packtrace::geometry::TriMesh;
use packtrace::{Backend, Limits, RenderOptions, TraceOptions, Tracer};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyPermissionError, PyValueError};
use pyo3::prelude::*;

// pyo3 0.22's `create_exception!` tests a cfg of its own (`gil-refs`) that this crate
// does not declare.
#[allow(unexpected_cfgs)]
mod exceptions {
    use pyo3::exceptions::PyValueError;
    pyo3::create_exception!(
    packtrace,
    SceneError,
    PyValueError,
    "A scene or mesh that does not parse: the command line's message, with `path`, `line` and `column` (1-based; None where unknown)."
    );
}
use exceptions::SceneError;

/// The Python exception of a front-door error: a file that cannot be read is an `OSError`
/// (`FileNotFoundError`, `PermissionError`) with errno and filename; a scene or mesh that
/// does not parse is a `SceneError` (a `ValueError`) carrying its file, line and column;
/// anything else a `ValueError`.
fn py_err(py: Python<'_>, e: packtrace::Error) -> PyErr {
    if let packtrace::Error::Output(m) = &e {
        return PyOSError::new_err(m.clone());
    }
    let packtrace::Error::Scene(se) = &e else {
        return value_err(e);
    };
    if let Some(io) = &se.io {
        let args = (
            io.errno.unwrap_or(0),
            io.what.clone(),
            io.file.display().to_string(),
        );
        return match io.kind {
            std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(args),
            std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(args),
            _ => PyOSError::new_err(args),
        };
    }
    let err = SceneError::new_err(e.to_string());
    let v = err.value_bound(py);
    let (line, column) = se.pos.unzip();
    let set = v
        .setattr("path", se.file.display().to_string())
        .and_then(|()| v.setattr("line", line))
        .and_then(|()| v.setattr("column", column));
    match set {
        Ok(()) => err,
        Err(e) => e,
    }
}

/// The columns (t, u, v, prim) of HITS.npy as NumPy arrays.
type Columns<'py> = (
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<i32>>,
);

/// A loaded scene and its native BVH.
#[pyclass(module = "packtrace._native")]
struct Scene {
    scene: packtrace::Scene,
    tracer: Tracer,
}

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Rays of an (N, 8) float32 array (ox oy oz dx dy dz tnear tfar), C order.
fn ray_batch(rays: &PyReadonlyArray2<f32>) -> PyResult<RayBatch> {
    let shape = rays.shape();
    if shape[1] != 8 {
        return Err(value_err(format!(
            "rays must have shape (N, 8), not {shape:?}"
        )));
    }
    let flat = rays
        .as_slice()
        .map_err(|_| value_err("rays must be a C-contiguous float32 array"))?;
    let mut b = RayBatch::with_capacity(shape[0]);
    for r in flat.chunks_exact(8) {
        b.push(Ray::new(
            glam::Vec3::new(r[0], r[1], r[2]),
            glam::Vec3::new(r[3], r[4], r[5]),
            r[6],
            r[7],
        ));
    }
    Ok(b)
}

impl Scene {
    /// The streaming options of `trace_file` and `_trace_rows`: hits refined where the
    /// scene refines, as `_trace` does.
    fn stream_options(&self, occluded: bool) -> packtrace::StreamOptions<'_> {
        packtrace::StreamOptions {
            occluded,
            refine: self.scene.refines().then_some(&self.scene),
            ..Default::default()
        }
    }

    fn from_scene(scene: packtrace::Scene) -> PyResult<Self> {
        let tracer = scene.tracer(Backend::Native).map_err(value_err)?;
        Ok(Self { scene, tracer })
    }
}

#[pymethods]
impl Scene {
    /// Loads a scene file (.toml) or a mesh (.obj) and builds its BVH on `threads` threads
    /// (0: all cores); `steps`, `refine` and `direct` are the command line's `--steps`,
    /// `--refine` and `--direct`.
    #[staticmethod]
    #[pyo3(signature = (path, steps=None, refine=false, threads=0, direct=false))]
    fn load(
        py: Python<'_>,
        path: &str,
        steps: Option<u32>,
        refine: bool,
        threads: usize,
        direct: bool,
    ) -> PyResult<Self> {
        if steps.is_some_and(|n| !(1..=1024).contains(&n)) {
            return Err(value_err("steps must be in 1..=1024"));
        }
        let limits = Limits {
            steps_override: steps,
            refine_all: refine,
            direct_all: direct,
            ..Default::default()
        };
        let scene = py.allow_threads(|| {
            packtrace::with_threads(threads, || {
                packtrace::Scene::load(std::path::Path::new(path), &limits)
            })
        });
        let scene = scene.map_err(|e| py_err(py, e))?;
        py.allow_threads(|| packtrace::with_threads(threads, || Self::from_scene(scene)))
    }

    /// A scene of one mesh: vertices (V, 3) float32, faces (F, 3) int32 (0-based); its BVH
    /// built on `threads` threads (0: all cores).
    #[staticmethod]
    #[pyo3(signature = (vertices, faces, threads=0))]
    fn from_mesh(
        py: Python<'_>,
        vertices: PyReadonlyArray2<f32>,
        faces: PyReadonlyArray2<i32>,
        threads: usize,
    ) -> PyResult<Self> {
        let (vs, fs) = (vertices.shape(), faces.shape());
        if vs[1] != 3 || fs[1] != 3 {
            return Err(value_err(format!(
                "vertices must be (V, 3) and faces (F, 3), not {vs:?} and {fs:?}"
            )));
        }
        let v = vertices
            .as_slice()
            .map_err(|_| value_err("vertices must be C-contiguous"))?;
        let f = faces
            .as_slice()
            .map_err(|_| value_err("faces must be C-contiguous"))?;
        let mut m = TriMesh::default();
        for p in v.chunks_exact(3) {
            m.positions.push(glam::Vec3::new(p[0], p[1], p[2]));
            m.normals.push(glam::Vec3::Z);
        }
        for (k, t) in f.chunks_exact(3).enumerate() {
            let mut tri = [0u32; 3];
            for (j, &i) in t.iter().enumerate() {
                if i < 0 || i as usize >= vs[0] {
                    return Err(value_err(format!(
                        "face {k}: vertex index {i} is not in 0..{}",
                        vs[0]
                    )));
                }
                tri[j] = i as u32;
            }
            m.tris.push(tri);
        }
        m.apply_normal_mode(Default::default());
        py.allow_threads(|| {
            packtrace::with_threads(threads, || {
                Self::from_scene(packtrace::Scene::from_mesh(m, "mesh"))
            })
        })
    }

    /// Triangles in the scene.
    #[getter]
    fn triangles(&self) -> usize {
        self.tracer.triangle_count()
    }

    /// Nearest hits: the columns (t, u, v, prim) of HITS.npy, on `threads` threads (0:
    /// all cores).
    #[pyo3(signature = (rays, threads=0))]
    fn _trace<'py>(
        &self,
        py: Python<'py>,
        rays: PyReadonlyArray2<'py, f32>,
        threads: usize,
    ) -> PyResult<Columns<'py>> {
        let b = ray_batch(&rays)?;
        // The very driver of `packtrace trace`: 4 k-ray chunks on the threads, each chunk's
        // coherence hint from its own rays, so the hits are the command's bit for bit.
        // Objects with `refine = true` get their refined t, as in `packtrace trace`.
        let o = TraceOptions {
            threads,
            ..Default::default()
        };
        let h = py.allow_threads(|| {
            packtrace::with_threads(threads, || {
                let mut h = self.tracer.trace(&b, &o);
                let _ = self.scene.refine_hits(&b, &mut h);
                h
            })
        });
        Ok((
            PyArray1::from_vec_bound(py, h.t),
            PyArray1::from_vec_bound(py, h.u),
            PyArray1::from_vec_bound(py, h.v),
            PyArray1::from_vec_bound(py, h.prim),
        ))
    }

    /// Streams the RAYS.npy file `rays` into the HITS.npy file `hits` (with `occluded`,
    /// OCC.npy), block by block in bounded memory, as `packtrace trace` does (the same
    /// front door, the same bits, refined where the scene refines). Returns (rays, rays
    /// answered, read, trace and write seconds).
    #[pyo3(signature = (rays, hits, threads=0, occluded=false))]
    fn trace_file(
        &self,
        py: Python<'_>,
        rays: std::path::PathBuf,
        hits: std::path::PathBuf,
        threads: usize,
        occluded: bool,
    ) -> PyResult<(u64, u64, f64, f64, f64)> {
        let o = self.stream_options(occluded);
        let r = py
            .allow_threads(|| {
                packtrace::with_threads(threads, || {
                    packtrace::trace_file(&self.tracer, &rays, &hits, &o)
                })
            })
            .map_err(|e| py_err(py, e))?;
        Ok((
            r.rays,
            r.answered,
            r.read_seconds,
            r.trace_seconds,
            r.write_seconds,
        ))
    }

    /// Rows `start..stop` of the RAYS.npy file `rays` traced into the same rows of the
    /// answers file `out`, which holds the header of the whole file's answers
    /// (`answers_header`): one task of `packtrace.distributed.trace_file`. Returns the
    /// rays traced.
    #[pyo3(signature = (rays, out, start, stop, threads=0, occluded=false))]
    #[allow(clippy::too_many_arguments)]
    fn _trace_rows(
        &self,
        py: Python<'_>,
        rays: std::path::PathBuf,
        out: std::path::PathBuf,
        start: u64,
        stop: u64,
        threads: usize,
        occluded: bool,
    ) -> PyResult<u64> {
        let o = self.stream_options(occluded);
        let r = py
            .allow_threads(|| {
                packtrace::with_threads(threads, || {
                    packtrace::stream::trace_rows(&self.tracer, &rays, start..stop, &out, &o)
                })
            })
            .map_err(|e| py_err(py, e))?;
        Ok(r.rays)
    }

    /// Occlusion: (N,) uint8, 1 where something lies in [tnear, tfar], on `threads`
    /// threads (0: all cores).
    #[pyo3(signature = (rays, threads=0))]
    fn occluded<'py>(
        &self,
        py: Python<'py>,
        rays: PyReadonlyArray2<'py, f32>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyArray1<u8>>> {
        let b = ray_batch(&rays)?;
        let o = TraceOptions {
            threads,
            ..Default::default()
        };
        let occ = py.allow_threads(|| self.tracer.occluded(&b, &o));
        let occ: Vec<u8> = occ.into_iter().map(u8::from).collect();
        Ok(PyArray1::from_vec_bound(py, occ))
    }

    /// Renders the scene: (H, W, 3) float32, linear RGB.
    #[pyo3(signature = (width=None, height=None, spp=None, depth=None, threads=0))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        width: Option<u32>,
        height: Option<u32>,
        spp: Option<u32>,
        depth: Option<u32>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let mut o = RenderOptions::from_scene(&self.scene);
        o.width = width.unwrap_or(o.width);
        o.height = height.unwrap_or(o.height);
        o.spp = spp.unwrap_or(o.spp);
        o.max_depth = depth.unwrap_or(o.max_depth);
        o.progress = false;
        o.threads = threads;
        if o.width == 0
            || o.height == 0
            || o.width > 16384
            || o.height > 16384
            || o.spp == 0
            || o.spp > 4096
        {
            return Err(value_err(
                "width and height must be in 1..=16384, spp in 1..=4096",
            ));
        }
        let (film, _) = py.allow_threads(|| self.scene.render(&self.tracer, &o));
        let flat: Vec<f32> = film.pixels.iter().flat_map(|p| p.to_array()).collect();
        let arr = PyArray1::from_vec_bound(py, flat);
        arr.reshape([o.height as usize, o.width as usize, 3])
    }
}

/// The header of a HITS.npy file of `n` rows (OCC.npy with `occluded`), byte for byte
/// the one `packtrace trace` writes: `packtrace.distributed.trace_file` writes it before
/// its workers fill the rows.
#[pyfunction]
#[pyo3(signature = (n, occluded=false))]
fn answers_header(py: Python<'_>, n: u64, occluded: bool) -> Bound<'_, pyo3::types::PyBytes> {
    let h = if occluded {
        packtrace::io::npy::occ_header(n)
    } else {
        packtrace::io::npy::hits_header(n)
    };
    pyo3::types::PyBytes::new_bound(py, &h)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Scene>()?;
    m.add_function(wrap_pyfunction!(answers_header, m)?)?;
    m.add("SceneError", m.py().get_type_bound::<SceneError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
