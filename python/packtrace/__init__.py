"""packtrace from Python: scenes, rays and images as NumPy arrays.

    import packtrace
    s = packtrace.Scene.load("scenes/teapot.toml")   # or Scene.from_mesh(vertices, faces)
    hits = s.trace(rays)        # rays: (N, 8) float32 -> structured array as HITS.npy
    occ = s.occluded(rays)      # (N,) uint8, 1 where something lies in [tnear, tfar]
    img = s.render(width=640, height=480, spp=4)   # (H, W, 3) float32, linear RGB

The GIL is released while tracing and rendering; tracing runs on all cores unless
`threads=` says otherwise.
"""

import numpy as np

from . import _native

__version__ = _native.__version__

#: The dtype of HITS.npy: a miss is t = inf, u = v = 0, prim = -1.
HIT_DTYPE = np.dtype([("t", "<f4"), ("u", "<f4"), ("v", "<f4"), ("prim", "<i4")])


def _rays(rays):
    r = np.ascontiguousarray(rays, dtype=np.float32)
    if r.ndim != 2 or r.shape[1] != 8:
        raise ValueError(f"rays must have shape (N, 8), not {r.shape}")
    return r


class Scene:
    """A scene (TOML scene file, OBJ mesh, or arrays) and its BVH."""

    def __init__(self, native):
        self._s = native

    @classmethod
    def load(cls, path, steps=None, refine=False, threads=0):
        """Loads a .toml scene or an .obj mesh; errors name the file, line and column.

        steps: tessellate every Bézier object on a uniform steps × steps grid per patch
        (the command line's --steps); refine: move hits on Bézier objects onto the bicubic
        surface (--refine: trace gives the refined t, render the exact normal); threads:
        the load and the BVH build run on this many threads (0: all cores)."""
        return cls(_native.Scene.load(str(path), steps, refine, threads))

    @classmethod
    def from_mesh(cls, vertices, faces, threads=0):
        """A scene of one mesh: vertices (V, 3) float32, faces (F, 3) int32, 0-based; the
        BVH is built on `threads` threads (0: all cores)."""
        v = np.ascontiguousarray(vertices, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.int32)
        return cls(_native.Scene.from_mesh(v, f, threads))

    @property
    def triangles(self):
        return self._s.triangles

    def trace(self, rays, threads=0):
        """Nearest hits of (N, 8) float32 rays, as a structured array of HIT_DTYPE, on
        `threads` threads (0: all cores)."""
        t, u, v, prim = self._s._trace(_rays(rays), threads)
        out = np.empty(t.shape[0], dtype=HIT_DTYPE)
        out["t"], out["u"], out["v"], out["prim"] = t, u, v, prim
        return out

    def occluded(self, rays, threads=0):
        """Any-hit of (N, 8) float32 rays: (N,) uint8, on `threads` threads (0: all cores)."""
        return self._s.occluded(_rays(rays), threads)

    def render(self, width=None, height=None, spp=None, depth=None, threads=0):
        """The image, (H, W, 3) float32 linear RGB; defaults from the scene file; on
        `threads` threads (0: all cores)."""
        return self._s.render(width=width, height=height, spp=spp, depth=depth, threads=threads)
