"""The renderer's disk cache (asgpose.synth.diskcache): the parsed proxy meshes and the arrays
derived from the asset files come back as the same arrays, a changed source file or input is
built again, and the cache can be turned off."""

from __future__ import annotations

import os

import numpy as np

from asgpose.synth import diskcache, makehuman, mh_formats

OBJ = """# a quad, a triangle, a degenerate triangle and a face without texcoords
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0.5
vt 0 0
vt 1 0
vt 1 1
f 1/1 2/2 3/3 4/1
f 1/1 3/3 4/2
f 1/1 1/1 2/2
f 2//1 3//1 4//1
"""

MHCLO = """# header
name demo
obj_file demo.obj
x_scale 1 2 0.5
z_scale 3 4 1.25
verts 0
1 2 3 0.5 0.25 0.25 0.1 0.2 0.3
7
delete_verts
1 2 3
"""


def _write(tmp_path):
    obj, clo = tmp_path / "demo.obj", tmp_path / "demo.mhclo"
    obj.write_text(OBJ)
    clo.write_text(MHCLO)
    return obj, clo


def _same_obj(a: mh_formats.ObjMesh, b: mh_formats.ObjMesh) -> bool:
    return all(getattr(a, f).dtype == getattr(b, f).dtype
               and np.array_equal(getattr(a, f), getattr(b, f))
               for f in ("vertices", "texcoords", "faces", "face_uvs"))


def test_parsed_meshes_come_back_from_disk_as_the_same_arrays(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(diskcache.CACHE_ENV, str(cache))
    obj, clo = _write(tmp_path)
    want = mh_formats.read_obj(obj)
    # The known answer of the parse itself: the quad fans into 2, the degenerate one drops.
    assert want.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 3], [1, 2, 3]]
    assert want.face_uvs.tolist() == [[0, 1, 2], [0, 2, 0], [0, 2, 1], [0, 0, 0]]
    first = mh_formats.load_obj(obj)  # parsed, then written
    assert len(list((cache / "meshes").glob("*.npz"))) == 1
    second = mh_formats.load_obj(obj)  # read back
    assert _same_obj(first, want) and _same_obj(second, want)
    c = mh_formats.read_mhclo(clo)
    for got in (mh_formats.load_mhclo(clo), mh_formats.load_mhclo(clo)):
        assert (got.name, got.obj_file, got.scales) == ("demo", "demo.obj",
                                                        {0: (1, 2, 0.5), 2: (3, 4, 1.25)})
        assert got.scales == c.scales and got.refs.dtype == np.int64
        assert np.array_equal(got.refs, [[1, 2, 3], [7, 7, 7]])
        assert np.array_equal(got.weights, c.weights) and np.array_equal(got.offsets, c.offsets)
    assert len(list((cache / "meshes").glob("*.npz"))) == 2


def test_a_changed_file_is_parsed_again_and_a_bad_entry_rebuilt(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(diskcache.CACHE_ENV, str(cache))
    obj, _ = _write(tmp_path)
    mh_formats.load_obj(obj)
    obj.write_text(OBJ.replace("v 0 1 0.5", "v 0 1 0.75"))
    os.utime(obj, ns=(1, 1))
    assert mh_formats.load_obj(obj).vertices[3, 2] == 0.75
    (entry,) = [e for e in (cache / "meshes").glob("*.npz")
                if e == diskcache.entry_path("meshes", obj, mh_formats.MESH_CACHE_FORMAT, "obj")]
    entry.write_bytes(b"torn")
    assert _same_obj(mh_formats.load_obj(obj), mh_formats.read_obj(obj))
    assert diskcache.load_entry(entry) is not None  # rewritten whole


def test_the_cache_can_be_turned_off(tmp_path, monkeypatch):
    monkeypatch.setenv(diskcache.CACHE_ENV, "off")
    assert diskcache.cache_root() is None and diskcache.cache_dir("meshes") is None
    obj, _ = _write(tmp_path)
    assert diskcache.entry_path("meshes", obj, 1) is None
    assert _same_obj(mh_formats.load_obj(obj), mh_formats.read_obj(obj))
    monkeypatch.delenv(diskcache.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert diskcache.cache_dir("meshes") == tmp_path / "xdg" / "asgpose" / "meshes"


def _strip(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A 1 x n strip of unit squares (two triangles each) along x: vertices ``(2n + 2, 3)``
    at x = 0..n, y = 0 / 1; faces ``(2n, 3)``."""
    x = np.repeat(np.arange(n + 1, dtype=np.float64), 2)
    coord = np.stack([x, np.tile([0.0, 1.0], n + 1), np.zeros_like(x)], axis=1)
    faces = [[2 * i, 2 * i + 2, 2 * i + 1] for i in range(n)]
    faces += [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(n)]
    return coord, np.array(faces, np.int64)


def test_boundary_distances_come_back_from_disk_and_follow_their_inputs(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(diskcache.CACHE_ENV, str(cache))
    source = tmp_path / "base.npz"
    source.write_bytes(b"the asset file the inputs came from")
    coord, faces = _strip(3)
    # Every vertex of a strip lies on its boundary: the known answer is 0 everywhere, and a
    # vertex no face uses is unreachable.
    want = np.concatenate([np.zeros(len(coord)), [np.inf]])
    first = makehuman._cached_distance(source, coord, faces, len(coord) + 1)
    assert np.array_equal(first, want)
    assert np.array_equal(makehuman._distance_to_boundary(coord, faces, len(coord) + 1), want)
    (entry,) = (cache / "meshes").glob("*.npz")
    entry.write_bytes(b"torn")  # a torn entry is built again
    assert np.array_equal(makehuman._cached_distance(source, coord, faces, len(coord) + 1), want)
    # Other inputs miss instead of handing back the stale entry: a fan around a centre vertex.
    ring = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 7)[:-1]])
    fan = np.vstack([[0.0, 0.0, 0.0], ring])
    tri = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)], np.int64)
    d = makehuman._cached_distance(source, fan, tri, 7)
    assert abs(d[0] - 1.0) < 1e-12 and np.array_equal(d[1:], np.zeros(6))  # 1 from the rim
    assert len(list((cache / "meshes").glob("*.npz"))) == 2


class _Targets:
    """What ``_restricted_targets`` reads of ``np.load(targets.npz)``: ``files`` and items."""

    def __init__(self, arrays: dict[str, np.ndarray]):
        self.arrays, self.files = arrays, list(arrays)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]


def test_target_tables_come_back_from_disk_as_the_same_tables(tmp_path, monkeypatch):
    monkeypatch.setenv(diskcache.CACHE_ENV, str(tmp_path / "cache"))
    source = tmp_path / "targets.npz"
    source.write_bytes(b"stand-in")
    vec = np.array([[1000, 0, -2000], [10, 20, 30], [5, 5, 5]], np.int16)
    tz = _Targets({
        "targets/nose/nose-up.index": np.array([0, 2, 4]),
        "targets/nose/nose-up.vector": vec,
        "targets/armslegs/long.index": np.array([0]),  # not a head group: left out
        "targets/armslegs/long.vector": vec[:1],
        "targets/chin/chin-out.index": np.array([4]),  # only vertices not in use: left out
        "targets/chin/chin-out.vector": vec[:1],
        "targets/macrodetails/height/tall.index": np.array([0]),  # body height: left out
        "targets/macrodetails/height/tall.vector": vec[:1],
        "targets/expression/smile.index": np.array([2]),
        "targets/expression/smile.vector": vec[1:2],
    })
    remap = np.array([0, -1, 1, -1, -1])  # vertices 0 and 2 in use
    want = {"nose/nose-up": ([0, 1], [[1.0, 0.0, -2.0], [0.01, 0.02, 0.03]]),
            "expression/smile": ([1], [[0.01, 0.02, 0.03]])}
    for got in (makehuman._cached_targets(source, tz, remap),  # built, then read back
                makehuman._cached_targets(source, tz, remap)):
        assert list(got) == list(want)
        for name, (ids, offsets) in want.items():
            assert got[name][0].dtype == np.int64 and got[name][0].tolist() == ids
            assert got[name][1].dtype == np.float32
            np.testing.assert_allclose(got[name][1], offsets, rtol=1e-6)
    assert len(list((tmp_path / "cache" / "meshes").glob("*.npz"))) == 1
