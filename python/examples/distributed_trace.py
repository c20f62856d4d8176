"""Trace a large ray file on a Dask cluster and compare with one process.

    python python/examples/distributed_trace.py SCENE RAYS.npy [--workers 2] [--chunk N]
                                              [--scheduler tcp://host:8786] [--steps N]

Without --scheduler it starts a LocalCluster of --workers processes of one thread each.
It traces the file once to warm the workers (each loads and builds the scene once), then
times one more pass on the cluster and one pass in this process on as many threads, checks
that the hits are the same bytes, and prints both rates. Needs `pip install .[distributed]`.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import packtrace
import packtrace.distributed as ptd


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("rays")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--chunk", type=int, default=1 << 20)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--scheduler", default=None)
    a = p.parse_args(argv)
    from dask.distributed import Client, LocalCluster

    rays = np.load(a.rays, mmap_mode="r")
    if a.scheduler:
        client = Client(a.scheduler)  # type: ignore[no-untyped-call]
    else:
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=a.workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)  # type: ignore[no-untyped-call]
    with client:
        ptd.trace(client, a.scene, rays, chunk=a.chunk, steps=a.steps)  # warm-up
        t0 = time.perf_counter()
        many = ptd.trace(client, a.scene, rays, chunk=a.chunk, steps=a.steps)
        t_cluster = time.perf_counter() - t0
    scene = packtrace.Scene.load(a.scene, steps=a.steps)
    t0 = time.perf_counter()
    one = scene.trace(rays, threads=a.workers)
    t_one = time.perf_counter() - t0
    same = many.tobytes() == one.tobytes()
    n = len(rays)
    print(f"{n} rays: cluster ({a.workers} workers) {n / t_cluster / 1e6:.2f} Mrays/s, "
          f"one process ({a.workers} threads) {n / t_one / 1e6:.2f} Mrays/s; "
          f"hits {'identical' if same else 'DIFFER'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
