"""The Python module against the command line and against known answers."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

import packtrace

ROOT = pathlib.Path(__file__).resolve().parents[2]
TEAPOT = ROOT / "scenes" / "teapot.toml"


def camera_rays(n=20000, seed=1):
    """Rays from one eye towards random points around the teapot."""
    g = np.random.default_rng(seed)
    o = np.array([0.0, 4.6, 11.0], np.float32)
    target = g.uniform([-3.5, -0.5, -2.5], [3.5, 3.5, 2.5], size=(n, 3)).astype(np.float32)
    r = np.zeros((n, 8), np.float32)
    r[:, 0:3] = o
    r[:, 3:6] = target - o
    r[:, 7] = np.inf
    return r


def test_trace_gives_the_command_lines_hits(tmp_path):
    s = packtrace.Scene.load(TEAPOT)
    rays = camera_rays()
    hits = s.trace(rays)
    assert hits.dtype == packtrace.HIT_DTYPE and hits.shape == (len(rays),)
    assert (hits["prim"] >= 0).sum() > 1000, "the rays reach the teapot"
    exe = ROOT / "target" / "release" / "packtrace"
    if not exe.exists():
        pytest.skip("no release binary to compare with (cargo build --release)")
    np.save(tmp_path / "r.npy", rays)
    subprocess.run([str(exe), "trace", str(TEAPOT), "--rays", str(tmp_path / "r.npy"),
                    "-o", str(tmp_path / "h.npy"), "-q"], check=True)
    cli = np.load(tmp_path / "h.npy")
    assert cli.dtype == hits.dtype
    assert np.array_equal(cli["prim"], hits["prim"])
    assert np.array_equal(cli["t"], hits["t"])
    assert np.array_equal(cli["u"], hits["u"]) and np.array_equal(cli["v"], hits["v"])


def test_trace_file_streams_the_command_s_file_byte_for_byte(tmp_path):
    s = packtrace.Scene.load(TEAPOT, steps=16)
    rays = camera_rays(300_000, 2)  # two stream blocks and a part
    np.save(tmp_path / "r.npy", rays)
    rep = packtrace.trace_file(s, tmp_path / "r.npy", tmp_path / "h.npy", threads=2)
    assert rep["rays"] == len(rays) and rep["hits"] == int((s.trace(rays)["prim"] >= 0).sum())
    got = np.load(tmp_path / "h.npy")
    assert got.tobytes() == s.trace(rays).tobytes()
    rep = s.trace_file(tmp_path / "r.npy", tmp_path / "o.npy", occluded=True)
    assert np.array_equal(np.load(tmp_path / "o.npy"), s.occluded(rays))
    exe = ROOT / "target" / "release" / "packtrace"
    if exe.exists():
        subprocess.run([str(exe), "trace", str(TEAPOT), "--steps", "16", "--rays",
                        str(tmp_path / "r.npy"), "-o", str(tmp_path / "c.npy"), "-q"], check=True)
        assert (tmp_path / "c.npy").read_bytes() == (tmp_path / "h.npy").read_bytes()
    with pytest.raises(FileNotFoundError):
        packtrace.trace_file(s, tmp_path / "missing.npy", tmp_path / "x.npy")
    (tmp_path / "bad.npy").write_bytes(b"not a numpy file")
    with pytest.raises(ValueError, match="bad magic"):
        packtrace.trace_file(s, tmp_path / "bad.npy", tmp_path / "x.npy")
    with pytest.raises(OSError, match="cannot write"):
        packtrace.trace_file(s, tmp_path / "r.npy", "/dev/full")
    assert not (tmp_path / "x.npy").exists()


def test_occluded_is_exactly_the_rays_that_hit():
    s = packtrace.Scene.load(TEAPOT)
    rays = camera_rays(5000, seed=2)
    occ = s.occluded(rays)
    assert occ.dtype == np.uint8 and occ.shape == (5000,)
    assert np.array_equal(occ.astype(bool), s.trace(rays)["prim"] >= 0)
    # Shorten every ray to end before its hit: nothing is in the way any more.
    short = rays.copy()
    t = s.trace(rays)["t"]
    short[:, 7] = np.where(np.isfinite(t), t * 0.5, np.inf)
    assert not s.occluded(short)[np.isfinite(t)].any()


def test_from_mesh_hits_a_known_triangle_with_embree_barycentrics():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    s = packtrace.Scene.from_mesh(v, f)
    assert s.triangles == 2
    rays = np.array([[0.75, 0.25, 2, 0, 0, -1, 0, np.inf],
                     [0.25, 0.75, 2, 0, 0, -2, 0, np.inf],
                     [5.0, 5.0, 2, 0, 0, -1, 0, np.inf],
                     [0.5, 0.2, 2, 0, 0, -1, 0, 1.0]], np.float32)
    h = s.trace(rays)
    assert list(h["prim"]) == [0, 1, -1, -1]
    assert h["t"][0] == pytest.approx(2.0) and h["t"][1] == pytest.approx(1.0)
    # Hit point (1-u-v) p0 + u p1 + v p2 in the face's vertex order.
    for i, face in [(0, f[0]), (1, f[1])]:
        p = v[face]
        point = (1 - h["u"][i] - h["v"][i]) * p[0] + h["u"][i] * p[1] + h["v"][i] * p[2]
        assert np.allclose(point[:2], rays[i, :2], atol=1e-6)
    assert h["t"][2] == np.inf and h["u"][2] == 0 and h["v"][2] == 0


def test_bad_arrays_are_value_errors():
    s = packtrace.Scene.load(TEAPOT)
    with pytest.raises(ValueError, match=r"\(N, 8\)"):
        s.trace(np.zeros((4, 7), np.float32))
    with pytest.raises(ValueError, match="vertex index"):
        packtrace.Scene.from_mesh(np.zeros((3, 3), np.float32), np.array([[0, 1, 3]], np.int32))
    with pytest.raises(FileNotFoundError):
        packtrace.Scene.load(ROOT / "scenes" / "no-such-scene.toml")
    with pytest.raises(ValueError):
        s.render(width=0, height=4)


def test_render_is_an_hwc_float_image_of_the_scene():
    s = packtrace.Scene.load(TEAPOT)
    img = s.render(width=40, height=30, spp=1)
    assert img.shape == (30, 40, 3) and img.dtype == np.float32
    assert np.isfinite(img).all()
    background = img[0, 0]
    assert (np.abs(img - background).max(axis=2) > 1e-3).mean() > 0.1, "the teapot is in view"
    again = s.render(width=40, height=30, spp=1)
    assert np.array_equal(img, again), "renders are deterministic"


def test_trace_from_threads_agrees():
    import concurrent.futures as cf
    s = packtrace.Scene.load(TEAPOT)
    rays = camera_rays(8000, seed=3)
    want = s.trace(rays)
    with cf.ThreadPoolExecutor(2) as ex:
        got = list(ex.map(lambda _: s.trace(rays), range(4)))
    for g in got:
        assert np.array_equal(g, want)


def test_thread_counts_give_the_same_hits():
    s = packtrace.Scene.load(TEAPOT)
    rays = camera_rays()
    want = s.trace(rays)
    for threads in (1, 2):
        assert np.array_equal(s.trace(rays, threads=threads), want)
        assert np.array_equal(s.occluded(rays, threads=threads), s.occluded(rays))


def test_load_takes_steps_and_refine():
    coarse = packtrace.Scene.load(TEAPOT, steps=4)
    fine = packtrace.Scene.load(TEAPOT, steps=16)
    assert coarse.triangles < packtrace.Scene.load(TEAPOT).triangles < fine.triangles
    rays = camera_rays()
    plain = coarse.trace(rays)
    refined = packtrace.Scene.load(TEAPOT, steps=4, refine=True).trace(rays)
    assert np.array_equal(plain["prim"], refined["prim"])
    assert np.array_equal(plain["u"], refined["u"])
    moved = plain["t"] != refined["t"]
    assert moved.sum() > 100, moved.sum()
    with pytest.raises(ValueError):
        packtrace.Scene.load(TEAPOT, steps=0)


def test_load_direct_meets_the_patches_as_the_command_line_does(tmp_path):
    s = packtrace.Scene.load(TEAPOT, direct=True)
    rays = camera_rays()
    hits = s.trace(rays)
    # The teapot's 32 patches are prims 0..31, the floor's two triangles 32 and 33.
    assert s.triangles == 2
    on_patch = (hits["prim"] >= 0) & (hits["prim"] < 32)
    assert on_patch.sum() > 1000, "the rays reach the teapot's patches"
    assert set(np.unique(hits["prim"][hits["prim"] >= 32])) <= {32, 33}
    uv = np.stack([hits["u"][on_patch], hits["v"][on_patch]])
    assert ((uv >= 0) & (uv <= 1)).all(), "(u, v) are patch parameters"
    exe = ROOT / "target" / "release" / "packtrace"
    if not exe.exists():
        pytest.skip("no release binary to compare with (cargo build --release)")
    np.save(tmp_path / "r.npy", rays)
    subprocess.run([str(exe), "trace", str(TEAPOT), "--direct", "--rays", str(tmp_path / "r.npy"),
                    "-o", str(tmp_path / "h.npy"), "-q"], check=True)
    cli = np.load(tmp_path / "h.npy")
    for k in ("t", "u", "v", "prim"):
        assert np.array_equal(cli[k], hits[k]), k


def test_missing_and_unreadable_files_are_os_errors(tmp_path):
    missing = tmp_path / "missing.toml"
    with pytest.raises(FileNotFoundError) as e:
        packtrace.Scene.load(missing)
    assert e.value.filename == str(missing) and e.value.errno == 2
    assert isinstance(e.value, OSError)
    # A scene that names a missing file: the error names that file.
    scene = tmp_path / "s.toml"
    scene.write_text('[camera]\nposition = [0, 0, 5]\nlook_at = [0, 0, 0]\n'
                     '[[objects]]\ntype = "mesh"\nfile = "gone.obj"\n')
    with pytest.raises(FileNotFoundError) as e:
        packtrace.Scene.load(scene)
    assert e.value.filename == str(tmp_path / "gone.obj")
    if os.geteuid() != 0:  # root reads any file
        locked = tmp_path / "locked.toml"
        locked.write_text("[camera]\n")
        locked.chmod(0)
        with pytest.raises(PermissionError):
            packtrace.Scene.load(locked)


def test_scene_errors_carry_file_line_and_column(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[camera]\nposition = [0, 0, 5]\nlook_at = [0, 0, 0]\nfov = "wide"\n')
    with pytest.raises(packtrace.SceneError) as e:
        packtrace.Scene.load(bad)
    err = e.value
    assert isinstance(err, ValueError)
    assert (err.path, err.line) == (str(bad), 4) and err.column is not None and err.column >= 1
    # The message is the command line's.
    exe = ROOT / "target" / "release" / "packtrace"
    if exe.exists():
        cli = subprocess.run([str(exe), "export", str(bad), "-o", str(tmp_path / "x.obj")],
                             capture_output=True, text=True)
        assert cli.returncode == 2
        assert cli.stderr.strip() == f"error: {err}"
    # A mesh that does not parse is a SceneError too; a positionless one has None.
    obj = tmp_path / "bad.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    with pytest.raises(packtrace.SceneError) as e:
        packtrace.Scene.load(obj)
    assert e.value.line == 3
    # Bad rays are still ValueError, and not SceneError.
    s = packtrace.Scene.load(TEAPOT, steps=4)
    with pytest.raises(ValueError) as e:
        s.trace(np.zeros((3, 7), np.float32))
    assert not isinstance(e.value, packtrace.SceneError)


def test_threads_bound_load_and_trace():
    s = packtrace.Scene.load(TEAPOT, steps=16, threads=1)
    rays = camera_rays(3000, seed=5)
    a, b = s.trace(rays, threads=1), s.trace(rays, threads=2)
    assert np.array_equal(a, b)
    img = s.render(width=32, height=24, spp=1, threads=1)
    assert img.shape == (24, 32, 3) and np.isfinite(img).all()
