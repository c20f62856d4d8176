"""packtrace on a Dask cluster: one scene, rays spread over the workers, hits in ray order.

    from dask.distributed import Client
    import packtrace.distributed as ptd
    client = Client("tcp://scheduler:8786")           # or LocalCluster(), a dask-jobqueue cluster
    hits = ptd.trace(client, "scenes/teapot.toml", rays, chunk=1 << 20)
    occ = ptd.occluded(client, "scenes/teapot.toml", rays)

    ptd.trace_file(client, "scenes/teapot.toml", "/shared/rays.npy", "/shared/hits.npy")

`rays` is an (N, 8) float32 NumPy array, split into chunks of `chunk` rays, one task each;
or a `dask.array` of shape (N, 8), whose row chunks are the tasks and whose result is a
`dask.array` of HIT_DTYPE (or uint8 for `occluded`), for inputs larger than one machine's
memory. Each worker loads the scene and builds its BVH once and keeps it (keyed by path,
options and the file's modification time, or by the arrays' digest), and traces a chunk
with as many threads as it runs Dask threads. The hits are the same bits as one process's
`Scene.load(path).trace(rays)`.

Every worker needs the scene file at the same path (a shared file system), or else pass
the scene as arrays: `scene=(vertices, faces)`, which are sent to the workers.

`trace_file` keeps rays and hits off the network: the rays are a RAYS.npy file on a file
system every worker shares, each task reads its own rows of it (memory-mapped) and writes
its hits into their rows of the output, so only row ranges pass through the client and
the scheduler.

Needs the optional extra: `pip install .[distributed]`.
"""

from __future__ import annotations

import hashlib
import os
import threading
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

from . import HIT_DTYPE, Scene, _native

SceneSource = Union[str, "os.PathLike[str]", Tuple[npt.ArrayLike, npt.ArrayLike]]

#: The scenes this process has built, by key (one per worker process).
_CACHE: Dict[Tuple[Any, ...], Scene] = {}
_LOCK = threading.Lock()


def _key(scene: SceneSource, steps: Optional[int], refine: bool) -> Tuple[Any, ...]:
    """The cache key of a scene: its path, options and mtime; or its arrays' digest."""
    if isinstance(scene, tuple):
        v = np.ascontiguousarray(scene[0], dtype=np.float32)
        f = np.ascontiguousarray(scene[1], dtype=np.int32)
        h = hashlib.sha256(v.tobytes())
        h.update(f.tobytes())
        return ("arrays", h.hexdigest())
    path = os.path.abspath(os.fspath(scene))
    return ("file", path, steps, refine, os.stat(path).st_mtime_ns)


def _scene(scene: SceneSource, steps: Optional[int], refine: bool) -> Scene:
    """This worker's scene, loaded and built once (the load's threads: the worker's)."""
    key = _key(scene, steps, refine)
    with _LOCK:
        s = _CACHE.get(key)
        if s is None:
            if isinstance(scene, tuple):
                s = Scene.from_mesh(scene[0], scene[1])
            else:
                s = Scene.load(scene, steps=steps, refine=refine)
            _CACHE[key] = s
    return s


def _threads() -> int:
    """The Dask threads of the worker running this task (1 outside a worker)."""
    try:
        from distributed import get_worker

        return max(1, int(get_worker().state.nthreads))
    except (ImportError, ValueError, AttributeError):
        return 1


def _trace_chunk(
    rays: npt.NDArray[np.float32], scene: SceneSource, steps: Optional[int], refine: bool
) -> npt.NDArray[np.void]:
    return _scene(scene, steps, refine).trace(rays, threads=_threads())


def _occluded_chunk(
    rays: npt.NDArray[np.float32], scene: SceneSource, steps: Optional[int], refine: bool
) -> npt.NDArray[np.uint8]:
    return _scene(scene, steps, refine).occluded(rays, threads=_threads())


def _checked(scene: SceneSource, chunk: int) -> SceneSource:
    """The scene as the workers take it (a path made absolute), after the checks every
    call makes before its first task: a chunk of at least one ray, a scene file that
    exists."""
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1 ray, not {chunk}")
    if isinstance(scene, tuple):
        return scene
    path = os.path.abspath(os.fspath(scene))
    if not os.path.exists(path):
        raise FileNotFoundError(2, "No such file or directory", path)
    return path


def _run(client: Any, fn: Any, scene: SceneSource, rays: Any, chunk: int,
         steps: Optional[int], refine: bool, dtype: Any) -> Any:
    scene = _checked(scene, chunk)
    try:
        import dask.array as da
    except ImportError as e:  # pragma: no cover - the extra is missing
        raise ImportError("packtrace.distributed needs Dask: pip install .[distributed]") from e
    if isinstance(rays, da.Array):
        if rays.ndim != 2 or rays.shape[1] != 8:
            raise ValueError(f"rays must have shape (N, 8), not {rays.shape}")
        r = rays.astype(np.float32).rechunk({1: 8})  # type: ignore[no-untyped-call]
        return r.map_blocks(fn, scene, steps, refine, dtype=dtype, drop_axis=1)
    r = np.ascontiguousarray(rays, dtype=np.float32)
    if r.ndim != 2 or r.shape[1] != 8:
        raise ValueError(f"rays must have shape (N, 8), not {r.shape}")
    src = client.scatter(scene, broadcast=True) if isinstance(scene, tuple) else scene
    # The chunks go to the workers directly (scatter), not inside the task graph through
    # the scheduler, which warns about and slows down graphs of tens of megabytes.
    parts = client.scatter([r[s:s + chunk] for s in range(0, len(r), chunk)])
    futures = client.map(fn, parts, scene=src, steps=steps, refine=refine, pure=False)
    out = client.gather(futures)
    return np.concatenate(out) if out else np.empty(0, dtype=dtype)


def trace(client: Any, scene: SceneSource, rays: Any, chunk: int = 1 << 20,
          steps: Optional[int] = None, refine: bool = False) -> Any:
    """Nearest hits of `rays` on the cluster of `client`, in ray order: a structured array
    of HIT_DTYPE (a dask.array of it for dask.array rays). `scene`: a scene or mesh path
    every worker can read, or `(vertices, faces)`; `steps`, `refine` as `Scene.load`."""
    return _run(client, _trace_chunk, scene, rays, chunk, steps, refine, HIT_DTYPE)


def occluded(client: Any, scene: SceneSource, rays: Any, chunk: int = 1 << 20,
             steps: Optional[int] = None, refine: bool = False) -> Any:
    """Occlusion of `rays` on the cluster, in ray order: (N,) uint8 (a dask.array of it
    for dask.array rays)."""
    return _run(client, _occluded_chunk, scene, rays, chunk, steps, refine, np.uint8)


def _file_rows(start: int, stop: int, scene: SceneSource, steps: Optional[int], refine: bool,
               rays_path: str, out_path: str, occluded: bool) -> int:
    """One task of `trace_file`: rays `start:stop` of the shared file, read from their
    bytes, traced and written into the same rows of the shared output by the library's
    streaming driver (`Scene._trace_rows`: no NumPy copy of rays or hits)."""
    s = _scene(scene, steps, refine)
    return int(s._s._trace_rows(rays_path, out_path, start, stop, _threads(), occluded))


def trace_file(client: Any, scene: SceneSource, rays_path: Union[str, "os.PathLike[str]"],
               hits_path: Union[str, "os.PathLike[str]"], chunk: int = 1 << 20,
               steps: Optional[int] = None, refine: bool = False,
               occluded: bool = False) -> int:
    """Traces the RAYS.npy file `rays_path` into `hits_path` (OCC.npy with `occluded`) on
    the cluster of `client`, both on a file system every worker shares: one task per
    `chunk` rows, each reading its rows memory-mapped and writing its hits into the same
    rows of the output, which the client preallocates with `packtrace trace`'s header.
    No ray or hit passes through the client or the scheduler, and the file is one
    process's `packtrace trace` output byte for byte. The output is written beside its
    target and renamed when every task is done (on a failure it is removed and the old
    file left). Returns the number of rays."""
    scene = _checked(scene, chunk)
    src = os.path.abspath(os.fspath(rays_path))
    dst = os.path.abspath(os.fspath(hits_path))
    rays = np.load(src, mmap_mode="r")  # FileNotFoundError, or ValueError for a bad file
    if rays.dtype != np.float32 or rays.ndim != 2 or rays.shape[1] != 8 or not rays.flags.c_contiguous:
        raise ValueError(f"{src}: rays must be C-order float32 of shape (N, 8), not "
                         f"{rays.dtype} {rays.shape}")
    n = int(rays.shape[0])
    del rays
    header = _native.answers_header(n, occluded)
    width = 1 if occluded else HIT_DTYPE.itemsize
    tmp = os.path.join(os.path.dirname(dst), f".{os.path.basename(dst)}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(header)
        f.truncate(len(header) + n * width)  # sparse: the tasks fill the rows
    try:
        src_scene = client.scatter(scene, broadcast=True) if isinstance(scene, tuple) else scene
        starts = list(range(0, n, chunk))
        futures = client.map(_file_rows, starts, [min(s + chunk, n) for s in starts],
                             scene=src_scene, steps=steps, refine=refine, rays_path=src,
                             out_path=tmp, occluded=occluded, pure=False)
        done = sum(client.gather(futures))
        if done != n:
            raise RuntimeError(f"the tasks traced {done} of {n} rays")
        os.replace(tmp, dst)
    except BaseException:
        try:
            os.remove(tmp)
        except FileNotFoundError:
            pass
        raise
    return n
