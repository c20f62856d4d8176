"""packtrace from Python: scenes, rays and images as NumPy arrays.

    import packtrace
    s = packtrace.Scene.load("scenes/teapot.toml")   # or Scene.from_mesh(vertices, faces)
    hits = s.trace(rays)        # rays: (N, 8) float32 -> structured array as HITS.npy
    occ = s.occluded(rays)      # (N,) uint8, 1 where something lies in [tnear, tfar]
    packtrace.trace_file(s, "rays.npy", "hits.npy")   # files of any size, streamed
    img = s.render(width=640, height=480, spp=4)   # (H, W, 3) float32, linear RGB

The GIL is released while loading, tracing and rendering; each runs on all cores unless
`threads=` says otherwise.

Errors: a file that cannot be read raises `FileNotFoundError` or `PermissionError` (an
`OSError` with `errno` and `filename`); a scene or mesh that does not parse raises
`SceneError` (a `ValueError`) with `.path`, `.line` and `.column`; bad arrays and
arguments raise `ValueError`.
"""

from __future__ import annotations

import os
from typing import Dict, Optional, Union

import numpy as np
import numpy.typing as npt

from . import _native
from ._native import SceneError

__version__: str = _native.__version__

__all__ = ["HIT_DTYPE", "Scene", "SceneError", "__version__", "trace_file"]

#: The dtype of HITS.npy: a miss is t = inf, u = v = 0, prim = -1.
HIT_DTYPE = np.dtype([("t", "<f4"), ("u", "<f4"), ("v", "<f4"), ("prim", "<i4")])


def _rays(rays: npt.ArrayLike) -> npt.NDArray[np.float32]:
    r = np.ascontiguousarray(rays, dtype=np.float32)
    if r.ndim != 2 or r.shape[1] != 8:
        raise ValueError(f"rays must have shape (N, 8), not {r.shape}")
    return r


class Scene:
    """A scene (TOML scene file, OBJ mesh, or arrays) and its BVH."""

    def __init__(self, native: _native.Scene) -> None:
        self._s = native

    @classmethod
    def load(
        cls,
        path: Union[str, os.PathLike[str]],
        steps: Optional[int] = None,
        refine: bool = False,
        threads: int = 0,
        direct: bool = False,
    ) -> Scene:
        """Loads a .toml scene or an .obj mesh and builds its BVH.

        steps: tessellate every Bézier object on a uniform steps × steps grid per patch
        (the command line's --steps); refine: move hits on Bézier objects onto the bicubic
        surface (--refine: trace gives the refined t, render the exact normal); threads:
        the load and the BVH build run on this many threads (0: all cores); direct: trace
        every Bézier object's patches themselves (--direct): a hit's prim is then its
        patch's index and (u, v) the patch parameters, other objects' triangles after
        the patches.

        Raises FileNotFoundError / PermissionError for a file that cannot be read (the
        scene or one it names), SceneError for one that does not parse."""
        return cls(_native.Scene.load(os.fspath(path), steps, refine, threads, direct))

    @classmethod
    def from_mesh(cls, vertices: npt.ArrayLike, faces: npt.ArrayLike, threads: int = 0) -> Scene:
        """A scene of one mesh: vertices (V, 3) float32, faces (F, 3) int32, 0-based; the
        BVH is built on `threads` threads (0: all cores)."""
        v = np.ascontiguousarray(vertices, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.int32)
        return cls(_native.Scene.from_mesh(v, f, threads))

    @property
    def triangles(self) -> int:
        """Triangles under the BVH."""
        return self._s.triangles

    def trace(self, rays: npt.ArrayLike, threads: int = 0) -> npt.NDArray[np.void]:
        """Nearest hits of (N, 8) float32 rays, as a structured array of HIT_DTYPE, on
        `threads` threads (0: all cores)."""
        t, u, v, prim = self._s._trace(_rays(rays), threads)
        out = np.empty(t.shape[0], dtype=HIT_DTYPE)
        out["t"], out["u"], out["v"], out["prim"] = t, u, v, prim
        return out

    def trace_file(
        self,
        rays: Union[str, os.PathLike[str]],
        hits: Union[str, os.PathLike[str]],
        threads: int = 0,
        occluded: bool = False,
    ) -> Dict[str, float]:
        """See `packtrace.trace_file`."""
        r = os.fspath(rays)
        if r != "-":
            os.stat(r)  # FileNotFoundError / PermissionError, with errno and filename
        n, answered, read, trace, write = self._s.trace_file(r, os.fspath(hits), threads, occluded)
        return {"rays": n, "hits": answered, "read_seconds": read,
                "trace_seconds": trace, "write_seconds": write}

    def occluded(self, rays: npt.ArrayLike, threads: int = 0) -> npt.NDArray[np.uint8]:
        """Any-hit of (N, 8) float32 rays: (N,) uint8, on `threads` threads (0: all cores)."""
        return self._s.occluded(_rays(rays), threads)

    def render(
        self,
        width: Optional[int] = None,
        height: Optional[int] = None,
        spp: Optional[int] = None,
        depth: Optional[int] = None,
        threads: int = 0,
    ) -> npt.NDArray[np.float32]:
        """The image, (H, W, 3) float32 linear RGB; defaults from the scene file; on
        `threads` threads (0: all cores)."""
        return self._s.render(width=width, height=height, spp=spp, depth=depth, threads=threads)


def trace_file(
    scene: Scene,
    rays: Union[str, os.PathLike[str]],
    hits: Union[str, os.PathLike[str]],
    threads: int = 0,
    occluded: bool = False,
) -> Dict[str, float]:
    """Traces the RAYS.npy file `rays` into the HITS.npy file `hits` (OCC.npy with
    `occluded`) as `packtrace trace` does: in blocks of 256 k rays, reading, tracing and
    writing side by side, so memory does not grow with the file. The file is the command's
    byte for byte; a regular output is written beside its target and renamed when whole.
    Returns {"rays", "hits" (rays with a hit), "read_seconds", "trace_seconds",
    "write_seconds"}.

    Raises FileNotFoundError / PermissionError for a ray file that cannot be read,
    ValueError for one that is not a RAYS file (its message names the byte), OSError for
    an output that cannot be written."""
    return scene.trace_file(rays, hits, threads=threads, occluded=occluded)
