"""MakeHuman (CC0) assets -> random head instances for the renderer.

Everything that does not depend on the sampled identity is done once in
:class:`MakeHumanAssets` (mesh crop, target tables restricted to the vertices in use, proxy
parsing, landmark vertex ids). :meth:`MakeHumanAssets.sample` then costs 15-30 ms (draw the
identity, apply morphs, fit proxies, assemble arrays), plus once per texture file its loading.
The files are read by :mod:`asgpose.synth.mh_formats`, the textures loaded and made by
:mod:`asgpose.synth.textures`, the landmark vertices found by :mod:`asgpose.synth.landmarks`.

MakeHuman's frame: x = subject's left, y up, z forward (the face looks toward +z), decimetres.
The head frame of the renderer (``mesh`` module) is ``(x, -y, -z) * 0.1`` about the head centre,
turned into the canonical face's frame fitted to the identity (engine VERSION 5,
:mod:`asgpose.synth.head_frame`; VERSION 4 keeps MakeHuman's axes: :data:`RECIPES`), and
optionally tilted by ``frame_pitch_deg``.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from asgpose import geometry
from asgpose.synth import appearance, body, diskcache, head_frame, headwear, uvmap
from asgpose.synth.landmarks import find_landmarks
from asgpose.synth.mesh import (
    AFLW21_NAMES,
    LANDMARK_NAMES,
    HeadInstance,
    Material,
    vertex_normals,
)
from asgpose.synth.mh_formats import Mhclo, fit_proxy, group_names, load_mhclo, load_obj
from asgpose.synth.textures import lash_texture, load_texture, mouth_texture

#: Body vertices kept: above NECK_TOP_Y (dm; chin ~ 6.2, head top 8.5), or down to
#: NECK_CUT_Y inside the neck column (radius NECK_RADIUS about x = 0, z = NECK_Z): the neck
#: without the shoulders.
NECK_CUT_Y, NECK_TOP_Y, NECK_RADIUS, NECK_Z = 5.4, 6.0, 0.56, 0.22
#: The neck fades (alpha / collar colour) over this distance (dm, along the surface) from the cut.
NECK_FADE_DM = 0.4
#: Skin faces below this height (dm) are drawn two-sided (the inside seen through the neck).
LOW_SKIN_Y = 6.4
#: VERSION 6: the specular of skin under facial hair, a fraction of the identity's skin's.
BEARD_SPECULAR = 0.3
TARGET_SCALE = 1e-3  # int16 target offsets -> decimetres
DM = 0.1  # decimetres -> metres
#: Shape-target groups sampled for identity (small random weights).
SHAPE_GROUPS = ("head", "nose", "chin", "cheek", "eyes", "mouth", "forehead", "ears", "eyebrows",
                "neck")
RACES = ("african", "asian", "caucasian")
#: Expression units usable on a closed-mouth head without a rig (weights kept small).
EXPRESSION_UNITS = (
    "eye-left-opened-up", "eye-right-opened-up", "eye-left-slit", "eye-right-slit",
    "eyebrows-left-down", "eyebrows-left-extern-up", "eyebrows-left-inner-up", "eyebrows-left-up",
    "eyebrows-right-down", "eyebrows-right-extern-up", "eyebrows-right-inner-up",
    "eyebrows-right-up", "mouth-compression", "mouth-corner-puller", "mouth-depression",
    "mouth-elevation", "mouth-open", "mouth-pursing", "mouth-retraction",
    "mouth-upward-retraction", "nose-compression", "nose-left-dilatation",
    "nose-right-dilatation",
)


@dataclass(frozen=True)
class HeadRecipe:
    """What one engine VERSION asks of a MakeHuman head, beyond the random draws (which every
    version makes alike, so a version's identities are the same people, reshaped).

    ``canonical_frame``: the label frame is the canonical face's (per identity,
    :func:`asgpose.synth.head_frame.canonical_from_makehuman`); False keeps MakeHuman's axes.
    ``chin``: the named landmark that is the ``chin`` face point ("chin": the 45-degree
    gnathion; "menton": low on the front of the chin, toward where MediaPipe's and AFLW's chin
    points lie). ``bias``: shape-target weights added to every identity (face proportions).
    """

    canonical_frame: bool = True
    chin: str = "menton"
    bias: dict[str, float] = field(default_factory=dict)
    #: VERSION 6: the neck, shoulders and upper torso of the base mesh (:mod:`~.body`), which
    #: the engine turns apart from the head; False: the head and neck column, fading out.
    upper_body: bool = False
    #: VERSION 6: an :class:`~asgpose.synth.appearance.Look` per identity (clothing, facial
    #: hair, skin tone, freckles, make-up, hair colour), drawn after VERSION 5's draws.
    looks: bool = False
    #: VERSION 8: a :class:`~asgpose.synth.headwear.Headwear` (beanie, cap, headphones) for
    #: some identities, drawn after every earlier draw.
    headwear: bool = False


#: VERSION 5's shape-target offsets: the sampled identities' mid-face is long for the
#: canonical face (the reference for the mean: MediaPipe's model, no real image). In the
#: canonical frame, with VERSION 5's chin point, frontal renders of val identities had
#: (nose tip - eye line) / (chin - eye line) 0.360 against the canonical's 0.312, (mouth -
#: eye line) / (chin - eye line) 0.656 against 0.573, and (chin - eye line) / outer eye corner
#: distance 1.30 against 1.35: the nose and the mouth sit low, the chin is a little short.
#: These raise the nose 3 mm and the mouth 6 mm and lengthen the chin 5 mm, which brings all
#: three to the canonical's (solved on 40 val identities; ``experiments/face_proportions.py``).
PROPORTION_BIAS = {"chin/chin-height-incr": 0.22, "nose/nose-trans-up": 1.0,
                   "mouth/mouth-trans-up": 1.0}

#: Head recipe per engine VERSION (``asgpose.synth.engine.VERSION``).
RECIPES: dict[str, HeadRecipe] = {
    "4": HeadRecipe(canonical_frame=False, chin="chin"),
    "5": HeadRecipe(bias=PROPORTION_BIAS),
    "6": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True),
    # VERSION 7 changes the engine's framing only (engine.FACING_FRAMING).
    "7": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True),
    # VERSION 8 adds headwear here and light matched to the background in the engine.
    "8": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True, headwear=True),
    # VERSION 9 shades VERSION 8's heads with shadows (engine.SHADOWED).
    "9": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True, headwear=True),
    # VERSION 10 sees VERSION 9's heads through distorting lenses (engine.DISTORTED_LENS).
    "10": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True, headwear=True),
    # VERSION 11 tests VERSION 9's shadows per pixel (engine.PIXEL_SHADOWS).
    "11": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True, headwear=True),
    # VERSION 12 adds the occluders' shadows in the engine (engine.OCCLUDER_SHADOWS).
    "12": HeadRecipe(bias=PROPORTION_BIAS, upper_body=True, looks=True, headwear=True),
}
#: The recipe :meth:`MakeHumanAssets.sample` and :meth:`~MakeHumanAssets.build` use when given
#: none: VERSION 5's head (and neck), which the head-only tools and tests measure. The engine
#: always names its version's recipe (``engine.HeadSource``), VERSION 6's upper body included.
CURRENT_RECIPE_VERSION = "5"


def _to_head_frame(p: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """MakeHuman dm (x left, y up, z forward) -> head frame metres (x left, y down, z back)."""
    return ((p - centre) * np.array([DM, -DM, -DM])).astype(np.float32)


@dataclass
class _Proxy:
    clo: Mhclo
    faces: np.ndarray  #: (F, 3)
    uvs: np.ndarray  #: (F, 3, 2) texture coords, v down
    texture: str | None


def _load_proxy(mhclo_path: Path, texture: Path | None) -> _Proxy:
    clo = load_mhclo(mhclo_path)
    obj = load_obj(mhclo_path.parent / clo.obj_file)
    if len(obj.vertices) != len(clo.refs):
        raise ValueError(f"{mhclo_path}: {len(clo.refs)} fitted vertices, obj has "
                         f"{len(obj.vertices)}")
    uv = obj.texcoords[obj.face_uvs].copy()
    uv[..., 1] = 1.0 - uv[..., 1]
    return _Proxy(clo, obj.faces, uv.astype(np.float32), str(texture) if texture else None)


class MakeHumanAssets:
    """A MakeHuman asset folder prepared for sampling head instances.

    ``assets_dir`` holds ``3dobjs/base.npz`` (or ``base.obj``), ``targets.npz``,
    ``skins/textures``, ``eyes``, ``eyebrows``, ``hair``.
    """

    def __init__(self, assets_dir: str | Path, texture_size: int = 512,
                 eyes: str = "low-poly", frame_pitch_deg: float = 0.0) -> None:
        """``frame_pitch_deg``: an extra tilt of the head at R = I, project sign (+ = it looks
        up), after the recipe's frame (:class:`HeadRecipe`: the canonical face's in VERSION 5;
        MakeHuman's upright axes in VERSION 4, which put the ear axis and the lower orbit rims
        level within a few degrees, the Frankfurt horizontal). 0 in the engine.
        """
        root = Path(assets_dir).expanduser()
        self.frame_pitch_deg = float(frame_pitch_deg)
        self._Q0 = geometry.to_camera_orientation(
            geometry.euler_deg_to_matrix([self.frame_pitch_deg, 0.0, 0.0])).astype(np.float32)
        base = root / "3dobjs" / "base.npz"
        if not base.is_file() or not (root / "targets.npz").is_file():
            raise FileNotFoundError(f"{root} is not a MakeHuman asset folder "
                                    "(needs 3dobjs/base.npz and targets.npz)")
        self.root = root
        self._base_file = base
        self.texture_size = int(texture_size)
        z = np.load(base, allow_pickle=False)
        coord = z["coord"].astype(np.float64)
        fvert = z["fvert"].astype(np.int64)
        fuvs = z["fuvs"].astype(np.int64)
        texco = z["texco"].astype(np.float64)
        group = z["group"].astype(np.int64)
        names = group_names(z)
        gid = {n: i for i, n in enumerate(names)}

        # Head and neck of the body, plus teeth and tongue (seen when the mouth opens).
        body_faces = group == gid["body"]
        keep = body_faces & _neck_keep(coord)[fvert].all(axis=1)
        extra = np.isin(group, [gid[g] for g in ("helper-upper-teeth", "helper-lower-teeth",
                                                 "helper-tongue") if g in gid])
        lashes = np.isin(group, [i for n, i in gid.items() if "eyelashes" in n])
        quads = np.concatenate([fvert[keep], fvert[extra], fvert[lashes]])
        quv = np.concatenate([fuvs[keep], fuvs[extra], fuvs[lashes]])
        self._n_body_quads = int(keep.sum())
        tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
        tuv = np.concatenate([quv[:, [0, 1, 2]], quv[:, [0, 2, 3]]])
        kind = np.concatenate([np.zeros(int(keep.sum()), np.int64),
                               np.ones(int(extra.sum()), np.int64),
                               np.full(int(lashes.sum()), 2, np.int64)])
        kind = np.concatenate([kind, kind])
        ok = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
        tri, tuv, kind = tri[ok], tuv[ok], kind[ok]
        # The tongue/teeth groups share no vertices with the skin; shade them flat.
        extra_groups = group[np.concatenate([np.where(keep)[0], np.where(extra)[0],
                                             np.where(lashes)[0]])]
        extra_groups = np.concatenate([extra_groups, extra_groups])[ok]

        # Proxies.
        eye_dir = root / "eyes" / eyes
        self.eye_proxy = _load_proxy(eye_dir / f"{eyes}.mhclo", None) \
            if (eye_dir / f"{eyes}.mhclo").is_file() else None
        self.eye_colors = sorted(p.stem for p in (root / "eyes" / "materials").glob("*_eye.png"))
        self.eyebrows = sorted(p.name for p in (root / "eyebrows").glob("*")
                               if (p / f"{p.name}.mhclo").is_file()
                               and (p / f"{p.name}.png").is_file())
        self._proxy_cache: dict[str, _Proxy] = {}

        # Landmarks on the base mesh (MakeHuman ids), found from geometry, targets and brows.
        self._targets_file = root / "targets.npz"
        tz = np.load(self._targets_file, allow_pickle=False)
        self.base_landmarks = find_landmarks(
            coord, fvert, group, gid, tz, [self._proxy("eyebrows", b).clo for b in self.eyebrows])
        self.hairs = sorted(p.name for p in (root / "hair").glob("*")
                            if (p / f"{p.name}.mhclo").is_file() and _hair_texture(p))
        self.skins = sorted(str(p.relative_to(root / "skins" / "textures"))
                            for p in (root / "skins" / "textures").glob("*.png"))
        if not self.skins:
            raise FileNotFoundError(f"{root}/skins/textures has no skin texture")

        # Vertex set in use: kept faces, proxy references, landmark and scale vertices.
        used = [tri.ravel(), np.array(list(self.base_landmarks["vertex_ids"]), np.int64)]
        for _, clo in self._all_clos():
            used += [clo.refs.ravel(), np.array([v for a, b, _ in clo.scales.values()
                                                 for v in (a, b)], np.int64)]
        used += [self.base_landmarks["ear_l"], self.base_landmarks["ear_r"]]
        used = np.unique(np.concatenate(used))
        # VERSION 6's upper body: more of the body's skin, its vertices after the head's (so
        # every earlier version's vertex ids and arrays stay as they were).
        torso_q = body_faces & body.torso_keep(coord)[fvert].all(axis=1) & ~keep
        torso_tri = np.concatenate([fvert[torso_q][:, [0, 1, 2]], fvert[torso_q][:, [0, 2, 3]]])
        torso_tuv = np.concatenate([fuvs[torso_q][:, [0, 1, 2]], fuvs[torso_q][:, [0, 2, 3]]])
        ok_t = ((torso_tri[:, 0] != torso_tri[:, 1]) & (torso_tri[:, 1] != torso_tri[:, 2])
                & (torso_tri[:, 0] != torso_tri[:, 2]))
        torso_tri, torso_tuv = torso_tri[ok_t], torso_tuv[ok_t]
        self.used = np.concatenate([used, np.setdiff1d(np.unique(torso_tri), used)])
        self.remap = np.full(len(coord), -1, np.int64)
        self.remap[self.used] = np.arange(len(self.used))
        self.coord = coord[self.used]
        self.faces = self.remap[tri]
        self.torso_faces = self.remap[torso_tri]
        tuv_t = texco[torso_tuv].copy()
        tuv_t[..., 1] = 1.0 - tuv_t[..., 1]
        self.torso_uvs = tuv_t.astype(np.float32)
        uv = texco[tuv].copy()
        uv[..., 1] = 1.0 - uv[..., 1]
        self.uvs = uv.astype(np.float32)
        self.face_kind = kind  # 0 skin, 1 mouth interior (teeth, tongue), 2 eyelash fins
        self.face_low = (kind == 0) & (self.coord[self.faces][:, :, 1].mean(axis=1) < LOW_SKIN_Y)
        self.face_group = extra_groups
        self.gid = gid
        # Every used vertex of the head travels with the instance (a few thousand, cheap);
        # faces use a part. VERSION 6 instances carry the upper body's too.
        self.n_render_verts = len(used)
        self.n_body_verts = len(self.used)
        # Teeth and tongue have their own boundaries: measure on the skin only.
        self.neck_dist = _cached_distance(base, self.coord, self.faces[kind == 0],
                                          self.n_render_verts)
        self.cap_edges, self.cap_uvs = _boundary_edges(self.faces[kind == 0], self.uvs[kind == 0])

        # Target tables restricted to the vertices in use.
        self.targets = _cached_targets(self._targets_file, tz, self.remap)
        # Targets that move the head: the upper body's vertices must not add any (the random
        # identities of every version draw from this list).
        self.shape_targets = sorted(k for k in self.targets if k.split("/", 1)[0] in SHAPE_GROUPS
                                    and (self.targets[k][0] < self.n_render_verts).any())
        self._surface: np.ndarray | None = None
        named = {k: coord[v] for k, v in self.base_landmarks["named"].items()}
        self.face_regions = appearance.face_regions(
            named, coord[self.base_landmarks["ear_l"]].mean(axis=0))

    def body_skin(self) -> tuple[np.ndarray, np.ndarray]:
        """VERSION 6's skin triangles: ``(F, 3)`` vertex ids (head, neck, then the upper body's)
        and their ``(F, 3, 2)`` uvs; teeth, tongue and lash fins left out."""
        skin = self.face_kind == 0
        return (np.concatenate([self.faces[skin], self.torso_faces]),
                np.concatenate([self.uvs[skin], self.torso_uvs]))

    def paint_size(self) -> int:
        """Side of VERSION 6's painted skin maps: :data:`appearance.PAINT_SIZE`, or the
        texture size when that is smaller."""
        return min(appearance.PAINT_SIZE, self.texture_size)

    def surface_map(self) -> np.ndarray:
        """``(S, S, 3)`` rest position (dm) under each texel of the painted skin map
        (S = :meth:`paint_size`), NaN off the skin (:mod:`asgpose.synth.uvmap`); built on
        first use (~0.1 s), for VERSION 6's paint."""
        if self._surface is None:
            faces, uvs = self.body_skin()
            corners, size = self.coord[faces], self.paint_size()
            self._surface = diskcache.cached(
                _derived_entry(self._base_file, "surface-map", (uvs, corners), size),
                lambda: {"pos": uvmap.surface_positions(uvs, corners, size)},
                lambda got: got.get("pos", np.empty(0)).shape == (size, size, 3))["pos"]
        return self._surface

    def _all_clos(self):
        if self.eye_proxy is not None:
            yield "eyes", self.eye_proxy.clo
        for b in self.eyebrows:
            yield b, self._proxy("eyebrows", b).clo
        for h in self.hairs:
            yield h, self._proxy("hair", h).clo

    def _proxy(self, kind: str, name: str) -> _Proxy:
        key = f"{kind}/{name}"
        if key not in self._proxy_cache:
            d = self.root / kind / name
            tex = d / f"{name}.png" if kind == "eyebrows" else _hair_texture(d)
            self._proxy_cache[key] = _load_proxy(d / f"{name}.mhclo", tex)
        return self._proxy_cache[key]

    # -----------------------------------------------------------------------------------------
    def morph(self, weights: dict[str, float]) -> np.ndarray:
        """Base coordinates of the used vertices with targets applied. -> ``(U, 3)`` dm."""
        c = self.coord.copy()
        for name, w in weights.items():
            if w == 0.0 or name not in self.targets:
                continue
            idx, vec = self.targets[name]
            c[idx] += w * vec
        return c

    def sample_weights(self, rng: np.random.Generator, morph_scale: float = 1.0,
                       expression: bool = True, bias: dict[str, float] | None = None
                       ) -> tuple[dict[str, float], dict]:
        """Random macro (gender, age, race, muscle, weight), shape and expression weights.

        ``bias``: target weights added after the draws (the same draws with or without it).
        """
        gender = float(rng.uniform(0.0, 1.0))
        age = float(rng.uniform(0.35, 1.0))  # ~17 to 90 years (MakeHuman's age scale)
        muscle = float(rng.uniform(0.2, 0.8))
        weight = float(rng.uniform(0.15, 0.85))
        race = rng.dirichlet(np.full(3, 0.6))
        w = macro_weights(gender, age, muscle, weight, race)
        # Face shape: a handful of small local targets (pairs like -incr/-decr are exclusive).
        k = int(rng.integers(6, 16))
        for name in rng.choice(self.shape_targets, size=min(k, len(self.shape_targets)),
                               replace=False):
            _add(w, str(name), float(rng.uniform(0.0, 0.6)) * morph_scale)
        expr = {}
        if expression:
            for unit in rng.choice(EXPRESSION_UNITS, size=int(rng.integers(0, 4)), replace=False):
                s = float(rng.uniform(0.0, 0.5 if unit == "mouth-open" else 0.7))
                expr[str(unit)] = s
                for r, rw in zip(RACES, race, strict=True):
                    _add(w, f"expression/units/{r}/{unit}", rw * s)
        for name, value in (bias or {}).items():
            _add(w, name, value)
        meta = {"gender": gender, "age": age, "muscle": muscle, "weight": weight,
                "race": [float(x) for x in race], "expression": expr}
        return w, meta

    def sample(self, rng: np.random.Generator, *, morph_scale: float = 1.0,
               expression: bool = True, hair: str | None = None, skin: str | None = None,
               eyebrows: str | None = None, eye_color: str | None = None,
               neck: str = "fade", collar_color: tuple[float, float, float] | None = None,
               recipe: HeadRecipe | None = None) -> HeadInstance:
        """A random identity. ``hair="none"`` for bald; names as in ``self.hairs`` etc.

        ``neck``: ``"fade"`` (the neck fades out toward the cut) or ``"collar"`` (the lower neck
        takes ``collar_color``, a random shirt colour by default, then fades). ``recipe``: the
        engine version's (:data:`RECIPES`; default the current one).
        """
        recipe = RECIPES[CURRENT_RECIPE_VERSION] if recipe is None else recipe
        weights, meta = self.sample_weights(rng, morph_scale, expression, recipe.bias)
        skin = skin or str(rng.choice(self.skins))
        hair = hair or str(rng.choice(self.hairs + ["none"]))
        eyebrows = eyebrows or (str(rng.choice(self.eyebrows)) if self.eyebrows else None)
        eye_color = eye_color or (str(rng.choice(self.eye_colors)) if self.eye_colors else None)
        if neck == "collar" and collar_color is None:
            collar_color = tuple(float(x) for x in rng.uniform(0.05, 0.8, size=3))
        meta.update(skin=skin, hair=hair, eyebrows=eyebrows, eye_color=eye_color, neck=neck,
                    skin_specular=float(rng.uniform(0.05, 0.25)),
                    skin_shininess=float(rng.uniform(8.0, 30.0)))
        if recipe.looks:  # after every earlier draw: the same person, restyled
            meta["look"] = appearance.sample_look(rng, meta["gender"], meta["age"])
        if recipe.headwear:  # after every earlier draw, like the look
            meta["headwear"] = headwear.sample_headwear(rng)
        return self.build(weights, meta, collar_color, recipe)

    def build(self, weights: dict[str, float], meta: dict,
              collar_color: tuple[float, float, float] | None = None,
              recipe: HeadRecipe | None = None) -> HeadInstance:
        """Assemble the instance for given target weights and choices (see :meth:`sample`).

        ``recipe``: its frame and chin point (its ``bias`` is for :meth:`sample`: ``weights``
        are used as given). Default: the current engine version's.
        """
        recipe = RECIPES[CURRENT_RECIPE_VERSION] if recipe is None else recipe
        S = self.texture_size
        c_used = self.morph(weights)
        full = np.zeros((len(self.remap), 3))  # proxies index the full base mesh
        full[self.used] = c_used
        lm = self.base_landmarks
        centre = 0.5 * (full[lm["ear_l"]].mean(axis=0) + full[lm["ear_r"]].mean(axis=0))

        upper = recipe.upper_body
        look = meta.get("look") if recipe.looks else None
        n_skin = self.n_body_verts if upper else self.n_render_verts
        parts_v = [c_used[:n_skin]]
        parts_f = [self.faces]
        parts_uv = [self.uvs]
        # Skin: culled, except the neck and under the jaw, whose inside shows through the
        # neck opening (drawn dark: culling would show the background there). The upper body
        # closes that opening: all culled.
        mat_ids = [np.select([self.face_kind == 1, self.face_kind == 2,
                              self.face_low & (not upper)], [1, 3, 2], 0)]
        skin_tex = load_texture(str(self.root / "skins" / "textures" / meta["skin"]), S)
        if look is not None:
            skin_tex = appearance.paint_skin(skin_tex, self.surface_map(), self.face_regions,
                                             look)
        spec, shine = meta.get("skin_specular", 0.15), meta.get("skin_shininess", 20.0)
        materials = [
            Material(skin_tex, specular=spec, shininess=shine, kind="skin"),
            Material(mouth_texture(S), specular=0.3, shininess=30.0, cull=True, kind="other"),
            Material(skin_tex, specular=spec, shininess=shine, cull=False,
                     back_color=(0.06, 0.06, 0.16), kind="skin"),
            # The helper eyelash fins as a translucent dark film: a lash line, not strands
            # (there is no eyelash texture in the assets).
            Material(lash_texture(S), specular=0.0, alpha_test=0.9, blend=True, cull=False,
                     kind="lash"),
            # Neck cap: two-sided and lit on both sides (the fan folds over the uneven cut).
            Material(skin_tex, specular=0.0, cull=False, blend=True, kind="skin"),
            # The fading neck band: blended, not depth-writing, so hair and the cap behind a
            # transparent neck stay visible.
            Material(skin_tex, specular=spec, shininess=shine, blend=True, kind="skin"),
        ]
        # Teeth and tongue: pick texels of the flat-colour texture.
        teeth = np.isin(self.face_group, [self.gid.get("helper-upper-teeth", -1),
                                          self.gid.get("helper-lower-teeth", -1)])
        parts_uv[0] = parts_uv[0].copy()
        parts_uv[0][self.face_kind == 1] = np.array([0.75, 0.5], np.float32)
        parts_uv[0][teeth] = np.array([0.25, 0.5], np.float32)
        parts_uv[0][self.face_kind == 2] = np.array([0.5, 0.5], np.float32)
        if upper:
            # 6: the top (the painted skin map, matt), 7: the faces at the torso's cuts,
            # two-sided with a dark inside, 8: skin under facial hair (matt: hair scatters
            # the light the skin would reflect; per face, each about a pixel at 128 px).
            materials += [Material(skin_tex, specular=0.04, shininess=6.0, kind="cloth"),
                          Material(skin_tex, specular=0.04, shininess=6.0, cull=False,
                                   back_color=(0.04, 0.04, 0.05), kind="cloth"),
                          Material(skin_tex, specular=BEARD_SPECULAR * spec, shininess=6.0,
                                   kind="skin")]
            rim = (self.cut_distance()[self.torso_faces] < body.CUT_RIM_DM).any(axis=1)
            parts_f.append(self.torso_faces)
            parts_uv.append(self.torso_uvs)
            mat_ids.append(np.where(rim, 7, 6))
            if look is not None:
                bearded = appearance.facial_hair_faces(self._face_centroids(), self.face_regions,
                                                       look)
                mat_ids[0] = np.where(bearded & (mat_ids[0] == 0), 8, mat_ids[0])
        offset = n_skin
        hair_rgb = None if look is None else look.hair_color

        hw = meta.get("headwear") if recipe.headwear else None
        hw_at = None
        if hw is not None:
            nr = self.n_render_verts
            hw_at = headwear.anchors(c_used[:nr], {k: full[v] for k, v in lm["named"].items()},
                                     full[lm["ear_l"]].mean(axis=0),
                                     full[lm["ear_r"]].mean(axis=0))

        def add_proxy(px: _Proxy, tex: np.ndarray, mat: Material, lift: float = 0.0,
                      under_hat: bool = False):
            nonlocal offset
            p = fit_proxy(px.clo, full)
            if lift:
                n = vertex_normals(p, px.faces).astype(np.float64)
                p = p + lift * n
            f, uv = px.faces, px.uvs
            if under_hat and hw is not None:  # hair inside the crown would poke through it
                keep = ~headwear.inside_crown(p, hw, hw_at)[f].any(axis=1)
                f, uv = f[keep], uv[keep]
            parts_v.append(p)
            parts_f.append(f + offset)
            parts_uv.append(uv)
            materials.append(mat)
            mat_ids.append(np.full(len(f), len(materials) - 1, np.int64))
            offset += len(p)
            return p

        if self.eye_proxy is not None and meta.get("eye_color"):
            tex = load_texture(str(self.root / "eyes" / "materials" / f"{meta['eye_color']}.png"),
                               S)
            add_proxy(self.eye_proxy, tex, Material(tex, specular=0.6, shininess=60.0,
                                                            kind="eye"))
        if meta.get("eyebrows"):
            px = self._proxy("eyebrows", meta["eyebrows"])
            tex = load_texture(px.texture, S)
            if hair_rgb is not None:  # brows a shade darker than the hair
                tex = appearance.recolor_hair(tex, tuple(0.8 * c for c in hair_rgb))
            # Lifted 1 mm (0.01 dm) off the skin: brows are authored almost on it (z-fighting).
            add_proxy(px, tex, Material(tex, specular=0.05, shininess=10.0, alpha_test=0.5,
                                        blend=True, cull=False, kind="brow"), lift=0.01)
        if meta.get("hair") and meta["hair"] != "none":
            px = self._proxy("hair", meta["hair"])
            tex = load_texture(px.texture, S)
            if hair_rgb is not None:
                tex = appearance.recolor_hair(tex, hair_rgb)
            # Culled: the cards' back sides face the scalp; drawing them cost 20 % of the
            # render time and changed no pixel we could see (front, profile, back, up, down).
            hair_v = add_proxy(px, tex, Material(tex, specular=0.12, shininess=12.0,
                                                 alpha_test=0.5, blend=True, cull=True,
                                                 kind="hair"), under_hat=True)
        else:
            hair_v = np.zeros((0, 3))
        if hw is not None:
            nr = self.n_render_verts
            head_faces = self.faces[(self.face_kind == 0) & (self.faces < nr).all(axis=1)]
            skin_n = vertex_normals(c_used[:nr], self.faces[(self.faces < nr).all(axis=1)])
            seed = int(1e6 * sum(hw.color)) % (2 ** 31)
            for part in headwear.build_parts(c_used[:nr], skin_n.astype(np.float64),
                                             head_faces, hair_v, hw, hw_at, seed):
                parts_v.append(part.vertices)
                parts_f.append(part.faces + offset)
                parts_uv.append(part.uvs)
                materials.append(Material(part.texture, specular=part.specular,
                                          shininess=part.shininess, cull=False,
                                          back_color=part.back_color, kind="cloth"))
                mat_ids.append(np.full(len(part.faces), len(materials) - 1, np.int64))
                offset += len(part.vertices)
        # Neck cap: a fan over the cut, so that from below the neck does not open onto the
        # background; it fades with the neck (its rim is on the cut, alpha 0).
        cap_rim = np.zeros(0, np.int64)
        cap_centre = -1
        if len(self.cap_edges) and not upper:
            # Own rim vertices, so the cap shades flat instead of taking the neck's sideways
            # normals.
            rim, local = np.unique(self.cap_edges, return_inverse=True)
            local = local.reshape(-1, 2) + offset
            cap_rim = np.arange(offset, offset + len(rim))
            cap_centre = offset + len(rim)
            # Flat, at the cut's lowest point: over the uneven cut a fan would fold and blend
            # twice where it overlaps itself.
            disc = c_used[rim].copy()
            disc[:, 1] = disc[:, 1].min()
            parts_v.append(np.concatenate([disc, disc.mean(axis=0, keepdims=True)]))
            a, b = local[:, 0], local[:, 1]
            parts_f.append(np.stack([b, a, np.full_like(a, cap_centre)], axis=1))
            # One skin texel for the whole cap: the rim's uvs run around the neck's UV strip.
            corners = self.cap_uvs.reshape(-1, 2)
            uv_c = corners[np.argmin(((corners - corners.mean(axis=0)) ** 2).sum(axis=1))]
            parts_uv.append(np.broadcast_to(uv_c, (len(a), 3, 2)))
            mat_ids.append(np.full(len(a), 4, np.int64))
            offset = cap_centre + 1
        # Extra (face-less) landmark vertices.
        extra_names = ["head_center", "right_eye_center", "left_eye_center"]
        extra = [centre, full[lm["eye_center_r"]], full[lm["eye_center_l"]]]
        parts_v.append(np.asarray(extra))
        verts_mh = np.concatenate(parts_v)
        if recipe.canonical_frame:
            # The identity's own canonical fit (its morphs turn the face: 1.9 deg of pitch
            # from identity to identity), after the frame_pitch_deg tilt.
            M = self._Q0.astype(np.float64) @ head_frame.canonical_from_makehuman(weights)

            def to_frame(p: np.ndarray) -> np.ndarray:
                return (_to_head_frame(p, centre).astype(np.float64) @ M.T).astype(np.float32)
        else:  # VERSION 4: MakeHuman's axes, float32 as ever (its renders stay byte-identical)
            def to_frame(p: np.ndarray) -> np.ndarray:
                return _to_head_frame(p, centre) @ self._Q0.T
        verts = to_frame(verts_mh)
        neck_weight = neck_pivot = None
        if upper:
            # The body's constants are rest heights; the macro targets move the whole body
            # (age and gender change its height), so they are taken relative to the chin and
            # the head centre of this identity.
            chin_id = self.remap[lm["named"][recipe.chin]]
            chin_y = float(c_used[chin_id, 1])
            base_y = chin_y - (float(self.coord[chin_id, 1]) - body.NECK_BASE_Y)
            neck_weight = body.neck_weights(verts_mh[:, 1], chin_y, base_y)
            pivot = np.asarray(body.PIVOT_MH) + centre - self._rest_centre()
            neck_pivot = to_frame(pivot[None]).astype(np.float64)[0]
        faces = np.concatenate(parts_f).astype(np.int32)
        uvs = np.concatenate(parts_uv).astype(np.float32)
        fmat = np.concatenate(mat_ids).astype(np.int32)
        normals = vertex_normals(verts, faces)
        # Winding: MakeHuman is counter-clockwise in a right-handed frame; the head frame flips
        # y and z (a rotation), so the outward test still holds and nothing is reversed.

        V = len(verts)
        ids = {}
        for k, v in lm["named"].items():
            ids[k] = int(self.remap[v])
        first_extra = V - len(extra)
        for k, name in enumerate(extra_names):
            ids[name] = first_extra + k
        ids["chin"] = ids[recipe.chin]

        # Neck fade / collar (base-mesh heights, so morphs do not move the band).
        alpha = np.ones(V, np.float32)
        vcol = np.zeros((V, 4), np.float32)
        nr = self.n_render_verts
        ramp = np.clip(self.neck_dist[:nr] / NECK_FADE_DM, 0.0, 1.0)
        if upper:
            pass  # no cut near the head: nothing fades
        elif meta.get("neck") == "collar" and collar_color is not None:
            band = np.clip(self.neck_dist[:nr] / (2.0 * NECK_FADE_DM), 0.0, 1.0)
            vcol[:nr, :3] = collar_color
            vcol[:nr, 3] = np.clip((1.0 - band) * 3.0, 0.0, 1.0)
            alpha[:nr] = np.clip(ramp * 4.0, 0.0, 1.0)
            if cap_centre >= 0:
                vcol[cap_rim] = (*collar_color, 1.0)
                vcol[cap_centre] = (*collar_color, 1.0)
        else:
            alpha[:nr] = ramp * ramp * (3 - 2 * ramp)
        alpha[cap_rim] = 0.0  # the cap fades in from the cut like the neck fades out
        # (VERSION 6: alpha is 1 everywhere, so no face joins the band.)
        band = np.isin(fmat, [0, 2]) & (alpha[faces] < 1.0).any(axis=1)
        fmat = np.where(band, 5, fmat).astype(np.int32)
        alpha[: self.n_render_verts][self.face_kind_vertex_mask()] = 1.0

        missing = [k for k in LANDMARK_NAMES if k not in ids]
        if missing:
            raise RuntimeError(f"landmarks not found: {missing}")
        meta = dict(meta)
        meta["weights"] = {k: round(float(v), 4) for k, v in weights.items() if v}
        meta["frame"] = "canonical" if recipe.canonical_frame else "makehuman"
        return HeadInstance(
            vertices=verts, normals=normals, faces=faces, uvs=uvs, face_material=fmat,
            vertex_alpha=alpha, vertex_color=vcol, materials=materials,
            landmarks={k: ids[k] for k in LANDMARK_NAMES},
            face_points=np.array([ids[k] for k in AFLW21_NAMES], np.int32),
            name=f"mh:{meta.get('skin')}:{meta.get('hair')}:{meta.get('eyebrows')}",
            meta=meta, neck_weight=neck_weight, neck_pivot=neck_pivot,
        )

    def _face_centroids(self) -> np.ndarray:
        """``(F, 3)`` rest centroids (dm) of the head's faces (``self.faces``); cached."""
        if getattr(self, "_centroids", None) is None:
            self._centroids = self.coord[self.faces].mean(axis=1)
        return self._centroids

    def _rest_centre(self) -> np.ndarray:
        """``(3,)`` head centre (dm) of the unmorphed base mesh."""
        lm = self.base_landmarks
        return 0.5 * (self.coord[self.remap[lm["ear_l"]]].mean(axis=0)
                      + self.coord[self.remap[lm["ear_r"]]].mean(axis=0))

    def cut_distance(self) -> np.ndarray:
        """Surface distance (dm) from each upper-body vertex to the skin's cuts (the torso's
        bottom and the arms). ``(n_body_verts,)``; built on first use."""
        if getattr(self, "_cut_distance", None) is None:
            faces, _ = self.body_skin()
            self._cut_distance = _cached_distance(self._base_file, self.coord, faces,
                                                  self.n_body_verts)
        return self._cut_distance

    def named_vertex(self, name: str) -> int:
        """Vertex id, in every instance this builds, of a named base landmark
        (``base_landmarks["named"]``: eye corners, nose tip, subnasale, menton, ...)."""
        return int(self.remap[self.base_landmarks["named"][name]])

    def face_kind_vertex_mask(self) -> np.ndarray:
        """Vertices of teeth and tongue (never faded). ``(n_render_verts,)`` bool."""
        m = np.zeros(self.n_render_verts, bool)
        m[self.faces[self.face_kind == 1].ravel()] = True
        return m


@functools.lru_cache(maxsize=4)
def load_assets(assets_dir: str | Path, texture_size: int = 512,
                frame_pitch_deg: float = 0.0) -> MakeHumanAssets:
    """:class:`MakeHumanAssets`, cached per process (loading takes a few seconds)."""
    return MakeHumanAssets(assets_dir, texture_size, frame_pitch_deg=frame_pitch_deg)


# ---------------------------------------------------------------------------------------------
# Mesh crop and identity sliders


def _neck_keep(coord: np.ndarray) -> np.ndarray:
    """Vertices of the head and neck column. ``(V, 3)`` MakeHuman coords -> ``(V,)`` bool."""
    x, y, z = coord[:, 0], coord[:, 1], coord[:, 2]
    column = x**2 + (z - NECK_Z) ** 2 < NECK_RADIUS**2
    return (y > NECK_TOP_Y) | ((y > NECK_CUT_Y) & column)


#: Format of the arrays derived from the asset files that the disk cache keeps
#: (:func:`_derived_entry`); bump it when the code that derives them changes.
DERIVED_CACHE_FORMAT = 1


def _derived_entry(source: Path, name: str, inputs: tuple[np.ndarray, ...], *params: object):
    """The disk-cache entry (:mod:`asgpose.synth.diskcache`) of the array ``name`` derived
    from ``inputs``, which came from the asset file ``source``.

    Every process that loads the assets (``asgpose synth``'s main process and each worker)
    derived the same arrays: ~0.8 s per process, a quarter of it importing scipy for two
    shortest-path searches. The key holds a digest of the inputs themselves, so a change
    upstream of them (which vertices are kept, say) misses instead of handing back stale
    arrays."""
    h = hashlib.sha256()
    for a in inputs:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return diskcache.entry_path("meshes", source, DERIVED_CACHE_FORMAT, name, h.hexdigest(),
                                *params)


def _cached_distance(source: Path, coord: np.ndarray, faces: np.ndarray, n: int) -> np.ndarray:
    """:func:`_distance_to_boundary`, kept in the disk cache. -> ``(n,)``."""
    return diskcache.cached(
        _derived_entry(source, "boundary-distance", (coord, faces), n),
        lambda: {"d": _distance_to_boundary(coord, faces, n)},
        lambda got: got.get("d", np.empty(0)).shape == (n,))["d"]


def _restricted_targets(tz, remap: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The shape, macro and expression targets of ``targets.npz`` (``tz``) on the vertices in
    use: name -> (vertex ids after ``remap``, ``(k, 3)`` float32 offsets, dm)."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for key in tz.files:
        if not key.endswith(".index"):
            continue
        name = key[len("targets/"):-len(".index")]
        grp = name.split("/", 1)[0]
        if grp not in SHAPE_GROUPS and grp not in ("macrodetails", "expression"):
            continue
        if grp == "macrodetails" and "/" in name[len("macrodetails/"):]:
            continue  # height / proportions: body only
        idx = tz[key].astype(np.int64)
        r = remap[idx]
        m = r >= 0
        if not m.any():
            continue
        vec = tz[key[:-6] + ".vector"].astype(np.float32)[m] * TARGET_SCALE
        out[name] = (r[m], vec)
    return out


def _cached_targets(source: Path, tz, remap: np.ndarray
                    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:func:`_restricted_targets`, kept in the disk cache as four arrays (reading ~1,300
    compressed members of ``targets.npz`` costs each process ~0.2 s)."""

    def build() -> dict[str, np.ndarray]:
        t = _restricted_targets(tz, remap)
        return {"names": np.array(list(t), dtype=str),
                "counts": np.array([len(i) for i, _ in t.values()], np.int64),
                "ids": np.concatenate([i for i, _ in t.values()]).astype(np.int64),
                "vecs": np.concatenate([v for _, v in t.values()]).astype(np.float32)}

    def valid(got: dict[str, np.ndarray]) -> bool:
        return ({"names", "counts", "ids", "vecs"} <= set(got)
                and len(got["names"]) == len(got["counts"])
                and int(got["counts"].sum()) == len(got["ids"]) == len(got["vecs"]))

    got = diskcache.cached(_derived_entry(source, "targets", (remap,), TARGET_SCALE,
                                          SHAPE_GROUPS), build, valid)
    ends = np.cumsum(got["counts"])
    return {str(name): (got["ids"][e - c:e], got["vecs"][e - c:e])
            for name, c, e in zip(got["names"], got["counts"], ends, strict=True)}


def _distance_to_boundary(coord: np.ndarray, faces: np.ndarray, n: int) -> np.ndarray:
    """Surface distance (along edges) from each vertex to the mesh boundary. -> ``(n,)``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1)
    uniq, count = np.unique(key, axis=0, return_counts=True)
    boundary = np.unique(uniq[count == 1])
    if len(boundary) == 0:
        return np.full(n, np.inf)
    w = np.linalg.norm(coord[uniq[:, 0]] - coord[uniq[:, 1]], axis=1)
    g = coo_matrix((w, (uniq[:, 0], uniq[:, 1])), shape=(n, n)).tocsr()
    d = dijkstra(g, directed=False, indices=boundary, min_only=True)
    return np.asarray(d)


def _boundary_edges(faces: np.ndarray, uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed boundary edges ``(E, 2)`` as their faces wind them, and their uvs ``(E, 2, 2)``."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    euv = np.concatenate([uvs[:, [0, 1]], uvs[:, [1, 2]], uvs[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = count[inv.ravel()] == 1
    return e[once], euv[once].astype(np.float32)


def macro_weights(gender: float, age: float, muscle: float, weight: float,
                  race: np.ndarray | tuple[float, float, float]) -> dict[str, float]:
    """MakeHuman's macro sliders (each in [0, 1]; ``race``: african, asian, caucasian shares
    summing to 1) -> macrodetails target weights, as MakeHuman blends them."""
    w: dict[str, float] = {}
    gw = {"female": 1.0 - gender, "male": gender}
    aw = _age_weights(age)
    mw = _tri_weights(muscle, "muscle")
    ww = _tri_weights(weight, "weight")
    for g, a_ in gw.items():
        for a, b_ in aw.items():
            for r, rw in zip(RACES, race, strict=True):
                _add(w, f"macrodetails/{r}-{g}-{a}", rw * a_ * b_)
            for m, c_ in mw.items():
                for x, d_ in ww.items():
                    _add(w, f"macrodetails/universal-{g}-{a}-{m}-{x}", a_ * b_ * c_ * d_)
    return w


#: MakeHuman's default human (every slider at its default: gender 0.5, age 0.5 = 25 years,
#: muscle and weight 0.5, the three races 1/3 each): the reference of the head frame's
#: per-identity table (``head_frame``), near the middle of the sampled identities.
DEFAULT_HUMAN = {"gender": 0.5, "age": 0.5, "muscle": 0.5, "weight": 0.5,
                 "race": (1 / 3, 1 / 3, 1 / 3)}


def _add(w: dict[str, float], key: str, value: float) -> None:
    if value:
        w[key] = w.get(key, 0.0) + float(value)


def _age_weights(a: float) -> dict[str, float]:
    """MakeHuman's age blend: baby 0, child 0.1875, young 0.5, old 1."""
    if a < 0.1875:
        return {"baby": 1 - a / 0.1875, "child": a / 0.1875}
    if a < 0.5:
        t = (a - 0.1875) / (0.5 - 0.1875)
        return {"child": 1 - t, "young": t}
    t = (a - 0.5) / 0.5
    return {"young": 1 - t, "old": t}


def _tri_weights(v: float, what: str) -> dict[str, float]:
    """min / average / max blend of a [0, 1] slider (MakeHuman's muscle and weight)."""
    if v < 0.5:
        return {f"min{what}": 1 - 2 * v, f"average{what}": 2 * v}
    return {f"average{what}": 2 - 2 * v, f"max{what}": 2 * v - 1}


def _hair_texture(d: Path) -> Path | None:
    for p in sorted(d.glob("*.png")):
        if "normal" not in p.stem and "spec" not in p.stem and "thumb" not in p.stem:
            return p
    return None
