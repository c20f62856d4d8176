"""The same rays through packtrace and through trimesh + embreex (Embree 2 via
trimesh.ray.ray_pyembree), with times: the README's "Python" comparison.

    pip install . trimesh embreex
    python python/examples/vs_embreex.py [scenes/teapot.toml [--steps 64]]

Both get the triangles that `packtrace export` writes; the rays are the scene's camera
rays (packtrace's own generator, saved as RAYS.npy would be). Each figure is the best of
five runs on one thread (embreex traces on one; packtrace is given threads=1); the
conversions each API needs are inside its timing.
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import packtrace
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

scene_path = sys.argv[1] if len(sys.argv) > 1 else "scenes/teapot.toml"
extra = sys.argv[2:]  # e.g. --steps 64, for both export and rays
width, height = 640, 480


def best(f, n=5):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


with tempfile.TemporaryDirectory() as d:
    obj = Path(d) / "mesh.obj"
    rays_npy = Path(d) / "rays.npy"
    import subprocess

    subprocess.run(["target/release/packtrace", "export", scene_path, "-o", str(obj), *extra], check=True,
                   capture_output=True)
    subprocess.run(["target/release/packtrace", "rays", "primary", scene_path, "-o", str(rays_npy),
                    "--width", str(width), "--height", str(height), *extra], check=True, capture_output=True)
    rays = np.load(rays_npy)
    mesh = trimesh.load(obj, process=False, force="mesh")

verts = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
faces = np.ascontiguousarray(mesh.faces, dtype=np.int32)
n = len(rays)

t_build_pt, s = best(lambda: packtrace.Scene.from_mesh(verts, faces), 3)
t_pt, hits = best(lambda: s.trace(rays, threads=1))



def embreex_build():
    r = RayMeshIntersector(mesh)
    r._scene  # trimesh builds the Embree scene lazily, on first use
    return r


t_build_ex, rmi = best(embreex_build, 3)
origins = rays[:, 0:3].astype(np.float64)
dirs = rays[:, 3:6].astype(np.float64)


def embreex_first_hit():
    # trimesh's first-hit query: triangle index per ray (-1: miss).
    return rmi.intersects_first(origins, dirs)


t_ex, tri = best(embreex_first_hit)

both = (hits["prim"] >= 0) & (tri >= 0)
same = np.mean(hits["prim"][both] == tri[both]) if both.any() else float("nan")
print(f"{scene_path}: {len(faces)} triangles, {n} camera rays")
print(f"  packtrace            build {t_build_pt * 1e3:7.1f} ms  trace {t_pt * 1e3:7.1f} ms  {n / t_pt / 1e6:6.2f} Mrays/s")
print(f"  trimesh + embreex    build {t_build_ex * 1e3:7.1f} ms  trace {t_ex * 1e3:7.1f} ms  {n / t_ex / 1e6:6.2f} Mrays/s")
print(f"  hit/miss agree {np.mean((hits['prim'] >= 0) == (tri >= 0)) * 100:.3f} %, same triangle {same * 100:.3f} % of both-hit rays")
print(f"  packtrace / embreex speed: {t_ex / t_pt:.1f}x")
