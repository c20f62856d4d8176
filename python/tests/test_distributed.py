"""packtrace.distributed on a LocalCluster of two worker processes: the hits are one
process's, byte for byte, for NumPy and dask.array rays, from a path and from arrays."""

import os

import numpy as np
import pytest

import packtrace

if os.environ.get("CI") == "true":
    import dask.array as da  # CI installs the extra: a missing Dask fails, not skips
    from dask.distributed import Client, LocalCluster
else:
    da = pytest.importorskip("dask.array")
    from dask.distributed import Client, LocalCluster

import packtrace.distributed as ptd
from test_packtrace import ROOT, TEAPOT
from test_packtrace import camera_rays as rays


@pytest.fixture(scope="module")
def client():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as c:
        yield c


def test_hits_are_one_process_bit_for_bit(client):
    r = rays(50_000, 3)
    one = packtrace.Scene.load(TEAPOT, steps=16).trace(r)
    many = ptd.trace(client, TEAPOT, r, chunk=7_000, steps=16)
    assert many.dtype == packtrace.HIT_DTYPE
    assert many.tobytes() == one.tobytes()
    # Both workers took part, and each built the scene once (its cache).
    seen = client.run(lambda: len(ptd._CACHE))
    assert len(seen) == 2 and all(n == 1 for n in seen.values()), seen
    occ = ptd.occluded(client, TEAPOT, r, chunk=9_000, steps=16)
    assert np.array_equal(occ, packtrace.Scene.load(TEAPOT, steps=16).occluded(r))


def test_dask_array_rays_give_a_dask_array_of_hits(client):
    r = rays(30_000, 4)
    lazy = ptd.trace(client, TEAPOT, da.from_array(r, chunks=(6_000, 8)), steps=16)
    assert isinstance(lazy, da.Array) and lazy.dtype == packtrace.HIT_DTYPE
    got = lazy.compute()
    assert got.tobytes() == packtrace.Scene.load(TEAPOT, steps=16).trace(r).tobytes()


def test_a_scene_made_from_arrays_needs_no_shared_file(client):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 1, 2], [0, 1, 3]], np.int32)
    r = np.zeros((1000, 8), np.float32)
    r[:, 0:2] = np.random.default_rng(5).uniform(-0.2, 1.0, size=(1000, 2))
    r[:, 2], r[:, 5], r[:, 7] = 2.0, -1.0, np.inf
    many = ptd.trace(client, (v, f), r, chunk=300)
    assert many.tobytes() == packtrace.Scene.from_mesh(v, f).trace(r).tobytes()


def test_bad_input_is_refused_before_any_task(client):
    with pytest.raises(FileNotFoundError):
        ptd.trace(client, ROOT / "scenes" / "missing.toml", rays(10, 1))
    with pytest.raises(ValueError):
        ptd.trace(client, TEAPOT, np.zeros((4, 7), np.float32))
    with pytest.raises(ValueError):
        ptd.trace(client, TEAPOT, rays(10, 1), chunk=0)


def test_trace_file_keeps_rays_and_hits_on_the_shared_file_system(client, tmp_path):
    r = rays(60_000, 6)
    np.save(tmp_path / "r.npy", r)
    scene = packtrace.Scene.load(TEAPOT, steps=16)
    scene.trace_file(tmp_path / "r.npy", tmp_path / "one.npy")
    n = ptd.trace_file(client, TEAPOT, tmp_path / "r.npy", tmp_path / "many.npy",
                       chunk=7_000, steps=16)
    assert n == len(r)
    # One process's file, header and all, byte for byte; no temporary left.
    assert (tmp_path / "many.npy").read_bytes() == (tmp_path / "one.npy").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["many.npy", "one.npy", "r.npy"]
    ptd.trace_file(client, TEAPOT, tmp_path / "r.npy", tmp_path / "occ.npy", chunk=9_000,
                   steps=16, occluded=True)
    scene.trace_file(tmp_path / "r.npy", tmp_path / "occ1.npy", occluded=True)
    assert (tmp_path / "occ.npy").read_bytes() == (tmp_path / "occ1.npy").read_bytes()
    # A file that is not (N, 8) float32 is refused before any task.
    with pytest.raises(ValueError, match="float32 of shape"):
        np.save(tmp_path / "bad.npy", np.zeros((4, 7), np.float32))
        ptd.trace_file(client, TEAPOT, tmp_path / "bad.npy", tmp_path / "x.npy")
    with pytest.raises(FileNotFoundError):
        ptd.trace_file(client, TEAPOT, tmp_path / "missing.npy", tmp_path / "x.npy")
    assert not (tmp_path / "x.npy").exists()
