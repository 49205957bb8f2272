"""The 21 AFLW-like face points that the renders mark: their names, in the order every
``(21, .)`` array of points uses, and each point's mirror twin. Pure data, importable anywhere
(the renderer marks them; training re-orders them when it mirrors a crop).
"""

from __future__ import annotations

#: AFLW-like 21 face points (the subject's right/left), the set whose visible box frames a crop.
AFLW21_NAMES = (
    "right_brow_outer", "right_brow_center", "right_brow_inner",
    "left_brow_inner", "left_brow_center", "left_brow_outer",
    "right_eye_outer", "right_eye_center", "right_eye_inner",
    "left_eye_inner", "left_eye_center", "left_eye_outer",
    "right_ear", "nose_right", "nose_tip", "nose_left", "left_ear",
    "mouth_right", "mouth_center", "mouth_left", "chin",
)


def _mirror_name(name: str) -> str:
    for a, b in (("right", "left"), ("left", "right")):
        if a in name:
            return name.replace(a, b)
    return name


#: Index in :data:`AFLW21_NAMES` of each point's mirror twin (a mirrored image shows the
#: subject's right eye where the left one was); midline points are their own twins.
AFLW21_FLIP = tuple(AFLW21_NAMES.index(_mirror_name(n)) for n in AFLW21_NAMES)
