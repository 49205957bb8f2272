"""MakeHuman's file formats: Wavefront OBJ meshes, ``.mhclo`` proxy fittings, the base mesh's
packed face-group names, and the rule that fits a proxy onto a (morphed) base mesh.

Parsing only: which files make up an asset folder is :mod:`asgpose.synth.makehuman`'s job.
:func:`read_obj` also reads MediaPipe's canonical face (:mod:`asgpose.synth.head_frame`).
:func:`load_obj` and :func:`load_mhclo` are the same parses kept on disk between processes
(:mod:`asgpose.synth.diskcache`): text parsing costs every rendering worker ~0.6 s.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asgpose.synth import diskcache

#: Bumped whenever :func:`read_obj` or :func:`read_mhclo` changes what it returns.
MESH_CACHE_FORMAT = 1


@dataclass
class ObjMesh:
    """Wavefront OBJ as polygons: quads/triangles are split into triangles."""

    vertices: np.ndarray  #: (N, 3) float64
    texcoords: np.ndarray  #: (M, 2) float64, OBJ convention (v up)
    faces: np.ndarray  #: (F, 3) int64 vertex ids
    face_uvs: np.ndarray  #: (F, 3) int64 texcoord ids

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"vertices": self.vertices, "texcoords": self.texcoords, "faces": self.faces,
                "face_uvs": self.face_uvs}

    @classmethod
    def from_arrays(cls, a: Mapping[str, np.ndarray]) -> ObjMesh:
        return cls(a["vertices"], a["texcoords"], a["faces"], a["face_uvs"])


def read_obj(path: Path) -> ObjMesh:
    """Minimal OBJ reader (v, vt, f with v/vt[/vn]); polygons fan-triangulated."""
    verts, tcs, faces, fuvs = [], [], [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("vt "):
                tcs.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("f "):
                items = [it.split("/") for it in line.split()[1:]]
                vi = [int(it[0]) - 1 for it in items]
                ti = [int(it[1]) - 1 if len(it) > 1 and it[1] else 0 for it in items]
                for k in range(1, len(vi) - 1):
                    if len({vi[0], vi[k], vi[k + 1]}) == 3:
                        faces.append((vi[0], vi[k], vi[k + 1]))
                        fuvs.append((ti[0], ti[k], ti[k + 1]))
    return ObjMesh(np.asarray(verts, np.float64), np.asarray(tcs or [[0.0, 0.0]], np.float64),
                   np.asarray(faces, np.int64).reshape(-1, 3),
                   np.asarray(fuvs, np.int64).reshape(-1, 3))


@dataclass
class Mhclo:
    """A proxy fitting: each proxy vertex = sum of 3 weighted base vertices + scaled offset."""

    name: str
    obj_file: str
    refs: np.ndarray  #: (N, 3) int64 base vertex ids
    weights: np.ndarray  #: (N, 3) float64
    offsets: np.ndarray  #: (N, 3) float64, MakeHuman frame, in units of the reference scale
    scales: dict[int, tuple[int, int, float]]  #: axis -> (vertex a, vertex b, reference distance)

    def to_arrays(self) -> dict[str, np.ndarray]:
        # The scales as rows (axis, a, b, reference): vertex ids are exact in float64.
        rows = [(axis, a, b, ref) for axis, (a, b, ref) in sorted(self.scales.items())]
        return {"name": np.array(self.name), "obj_file": np.array(self.obj_file),
                "refs": self.refs, "weights": self.weights, "offsets": self.offsets,
                "scales": np.array(rows, np.float64).reshape(-1, 4)}

    @classmethod
    def from_arrays(cls, a: Mapping[str, np.ndarray]) -> Mhclo:
        scales = {int(r[0]): (int(r[1]), int(r[2]), float(r[3])) for r in a["scales"]}
        return cls(str(a["name"]), str(a["obj_file"]), a["refs"], a["weights"], a["offsets"],
                   scales)


def read_mhclo(path: Path) -> Mhclo:
    """Parse the header (``name``, ``obj_file``, ``x/y/z_scale``) and the ``verts`` block."""
    name, obj_file = path.stem, path.stem + ".obj"
    scales: dict[int, tuple[int, int, float]] = {}
    refs, weights, offsets = [], [], []
    in_verts = False
    with open(path, encoding="utf-8", errors="replace") as fh:
        for raw in fh:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            key = parts[0]
            if key[0].isdigit() or key[0] == "-":
                if not in_verts:
                    continue  # numbers of another block (delete_verts ...)
                if len(parts) >= 9:
                    refs.append([int(p) for p in parts[:3]])
                    weights.append([float(p) for p in parts[3:6]])
                    offsets.append([float(p) for p in parts[6:9]])
                else:  # a vertex glued to one base vertex
                    refs.append([int(parts[0])] * 3)
                    weights.append([1.0, 0.0, 0.0])
                    offsets.append([0.0, 0.0, 0.0])
                continue
            if key in ("delete_verts", "weights", "vertexgroups", "end"):
                in_verts = False
            elif key == "verts":
                in_verts = True
            elif key == "name" and len(parts) > 1:
                name = parts[1]
            elif key == "obj_file" and len(parts) > 1:
                obj_file = parts[1]
            elif key in ("x_scale", "y_scale", "z_scale") and len(parts) >= 4:
                scales["xyz".index(key[0])] = (int(parts[1]), int(parts[2]), float(parts[3]))
    return Mhclo(name, obj_file, np.asarray(refs, np.int64), np.asarray(weights, np.float64),
                 np.asarray(offsets, np.float64), scales)


def load_obj(path: Path) -> ObjMesh:
    """:func:`read_obj`, through the disk cache: the same arrays."""
    got = diskcache.cached(diskcache.entry_path("meshes", path, MESH_CACHE_FORMAT, "obj"),
                           lambda: read_obj(path).to_arrays(),
                           lambda a: set(a) == {"vertices", "texcoords", "faces", "face_uvs"})
    return ObjMesh.from_arrays(got)


def load_mhclo(path: Path) -> Mhclo:
    """:func:`read_mhclo`, through the disk cache: the same fitting."""
    keys = {"name", "obj_file", "refs", "weights", "offsets", "scales"}
    got = diskcache.cached(diskcache.entry_path("meshes", path, MESH_CACHE_FORMAT, "mhclo"),
                           lambda: read_mhclo(path).to_arrays(), lambda a: set(a) == keys)
    return Mhclo.from_arrays(got)


def fit_proxy(clo: Mhclo, coords: np.ndarray) -> np.ndarray:
    """Proxy vertex positions on a (morphed) base mesh ``coords`` ``(V, 3)`` -> ``(N, 3)``.

    Offsets were authored on a reference body: each axis is scaled by the current distance
    between the header's two vertices over the reference distance (MakeHuman's rule), so
    the proxy follows a wider/taller head.
    """
    scale = np.ones(3)
    for axis, (a, b, ref) in clo.scales.items():
        if ref > 0:
            scale[axis] = abs(coords[a, axis] - coords[b, axis]) / ref
    p = np.einsum("nk,nkd->nd", clo.weights, coords[clo.refs])
    return p + clo.offsets * scale



def group_names(npz: Mapping[str, np.ndarray]) -> list[str]:
    """Face-group names of ``3dobjs/base.npz``: one byte string ``fgstr`` cut at ``fgidx``."""
    s = npz["fgstr"].tobytes()
    idx = list(npz["fgidx"]) + [len(s)]
    return [s[idx[i]:idx[i + 1]].decode() for i in range(len(idx) - 1)]
