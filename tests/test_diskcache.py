"""The renderer's disk cache (asgpose.synth.diskcache): the parsed proxy meshes come back as
the same arrays, a changed source file is parsed again, and the cache can be turned off."""

from __future__ import annotations

import os

import numpy as np

from asgpose.synth import diskcache, mh_formats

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
