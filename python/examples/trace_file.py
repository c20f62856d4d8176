"""Trace a ray file with packtrace and print what it reached.

    python python/examples/trace_file.py SCENE RAYS.npy [--threads N] [--steps N]

Loads SCENE (.toml or .obj), reads RAYS.npy (float32, (N, 8)), traces it once on
`--threads` threads, and prints rays, hits and Mrays/s. The script is type-checked with
`mypy --strict` in CI against the package's stubs.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import packtrace


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("rays")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--steps", type=int, default=None)
    a = p.parse_args(argv)
    try:
        scene = packtrace.Scene.load(a.scene, steps=a.steps, threads=a.threads)
    except packtrace.SceneError as e:
        print(f"{e.path}:{e.line}:{e.column}: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    rays = np.load(a.rays)
    t0 = time.perf_counter()
    hits = scene.trace(rays, threads=a.threads)
    dt = time.perf_counter() - t0
    n_hit = int((hits["prim"] >= 0).sum())
    print(f"{len(rays)} rays, {n_hit} hits, {scene.triangles} triangles: "
          f"{dt:.3f} s, {len(rays) / dt / 1e6:.2f} Mrays/s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
