"""Trace a large ray file on a Dask cluster and compare with one process.

    python python/examples/distributed_trace.py SCENE RAYS.npy [--workers 2] [--chunk N]
                                              [--scheduler tcp://host:8786] [--steps N]

Without --scheduler it starts a LocalCluster of --workers processes of one thread each.
It traces the file once to warm the workers (each loads and builds the scene once), then
times one pass of each cluster path, the array one (`ptd.trace`: rays sent to the
workers, hits gathered) and the file one (`ptd.trace_file`: rows read and written by the
workers beside RAYS.npy), and one pass in this process on as many threads
(`packtrace.trace_file`), checks that all give the same bytes, and prints the rates.
Needs `pip install .[distributed]`.
"""

from __future__ import annotations

import argparse
import os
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
    out = os.path.join(os.path.dirname(os.path.abspath(a.rays)), ".distributed_trace")
    with client:
        ptd.trace(client, a.scene, rays, chunk=a.chunk, steps=a.steps)  # warm-up
        t0 = time.perf_counter()
        many = ptd.trace(client, a.scene, rays, chunk=a.chunk, steps=a.steps)
        t_array = time.perf_counter() - t0
        t0 = time.perf_counter()
        ptd.trace_file(client, a.scene, a.rays, out + "_cluster.npy", chunk=a.chunk, steps=a.steps)
        t_file = time.perf_counter() - t0
    scene = packtrace.Scene.load(a.scene, steps=a.steps)
    t0 = time.perf_counter()
    packtrace.trace_file(scene, a.rays, out + "_one.npy", threads=a.workers)
    t_one = time.perf_counter() - t0
    one = np.load(out + "_one.npy")
    with open(out + "_cluster.npy", "rb") as f, open(out + "_one.npy", "rb") as g:
        same = many.tobytes() == one.tobytes() and f.read() == g.read()
    os.remove(out + "_cluster.npy")
    os.remove(out + "_one.npy")
    n = len(rays)
    print(f"{n} rays: cluster ({a.workers} workers) arrays {n / t_array / 1e6:.2f} Mrays/s, "
          f"files {n / t_file / 1e6:.2f} Mrays/s; one process ({a.workers} threads, "
          f"trace_file) {n / t_one / 1e6:.2f} Mrays/s; hits {'identical' if same else 'DIFFER'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
