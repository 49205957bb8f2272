"""Image effects, backgrounds and occluders of the synthetic pipeline (no rendering)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from asgpose.synth import backgrounds, occluders, post
from asgpose.synth.mesh import AFLW21_NAMES


def _img(seed: int = 0, size: int = 64) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)


def test_motion_blur_spreads_a_dot_along_its_direction_only():
    img = np.zeros((31, 31, 3), np.uint8)
    img[15, 15] = 255
    out = post.motion_blur(img, length=9, angle_deg=0).astype(np.float64)
    assert out[15, 11:20, 0].min() > 0  # along x
    assert out[10, :, 0].max() == 0 and out[20, :, 0].max() == 0  # not along y
    vert = post.motion_blur(img, length=9, angle_deg=90).astype(np.float64)
    assert vert[11:20, 15, 0].min() > 0 and vert[:, 10, 0].max() == 0


def test_defocus_keeps_the_mean_and_removes_detail():
    img = _img(1)
    out = post.defocus(img, 2.0)
    assert abs(out.mean() - img.mean()) < 2.0
    assert out.std() < 0.6 * img.std()


def test_gray_and_nir_looks_are_grey_three_channel_images():
    img = _img(2)
    g = post.to_gray(img)
    assert g.shape == img.shape
    assert (g[..., 0] == g[..., 1]).all() and (g[..., 1] == g[..., 2]).all()
    mask = np.zeros(img.shape[:2], bool)
    mask[16:48, 16:48] = True
    n = post.nir_look(img, np.random.default_rng(0), mask=mask, eyes=np.array([[20.0, 20.0]]),
                      eye_radius=3)
    assert n.shape == img.shape and (n[..., 0] == n[..., 2]).all()
    assert n[20, 20, 0] < 60  # the pupil is dark


def test_noise_and_jpeg_change_the_image_within_bounds():
    img = np.full((64, 64, 3), 128, np.uint8)
    noisy = post.gaussian_noise(img, 8.0, np.random.default_rng(0))
    d = noisy.astype(np.float64) - 128
    assert 6.0 < d.std() < 10.0 and abs(d.mean()) < 1.0
    mono = post.gaussian_noise(img, 8.0, np.random.default_rng(0), colour=False)
    assert (mono[..., 0] == mono[..., 1]).all()
    j = post.jpeg(_img(3), 30)
    assert j.shape == (64, 64, 3) and not np.array_equal(j, _img(3))


def test_random_effects_are_deterministic_in_the_generator():
    a, ia = post.random_effects(_img(4), np.random.default_rng(9))
    b, ib = post.random_effects(_img(4), np.random.default_rng(9))
    assert np.array_equal(a, b) and ia == ib and a.dtype == np.uint8


def test_backgrounds_use_only_licensed_photos_without_people():
    assert not {"astronaut.png", "camera.png", "lfw_subset.npy"} & set(backgrounds.PHOTO_LICENSES)
    if backgrounds.photo_dir() is None:
        pytest.skip("scikit-image is not installed")
    photos = backgrounds.load_photos()
    assert len(photos) == len(backgrounds.PHOTO_LICENSES)
    assert all(p.ndim == 3 and p.shape[2] == 3 and max(p.shape[:2]) <= 512 for p in photos)


def test_backgrounds_have_the_asked_size_and_are_reproducible():
    for seed in range(12):
        a = backgrounds.random_background(np.random.default_rng(seed), 40, 56)
        b = backgrounds.random_background(np.random.default_rng(seed), 40, 56)
        assert a.shape == (40, 56, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    n = backgrounds.value_noise(np.random.default_rng(0), 32, 32)
    assert n.min() == pytest.approx(0.0) and n.max() == pytest.approx(1.0)


def _frontal_points() -> np.ndarray:
    """AFLW21-like points of a frontal face in a 128 x 128 crop."""
    p = {
        "right_brow_outer": (38, 44), "right_brow_center": (46, 41), "right_brow_inner": (56, 43),
        "left_brow_inner": (72, 43), "left_brow_center": (82, 41), "left_brow_outer": (90, 44),
        "right_eye_outer": (40, 52), "right_eye_center": (47, 52), "right_eye_inner": (54, 52),
        "left_eye_inner": (74, 52), "left_eye_center": (81, 52), "left_eye_outer": (88, 52),
        "right_ear": (28, 60), "nose_right": (57, 72), "nose_tip": (64, 70),
        "nose_left": (71, 72), "left_ear": (100, 60), "mouth_right": (52, 86),
        "mouth_center": (64, 87), "mouth_left": (76, 86), "chin": (64, 104),
    }
    return np.array([p[n] for n in AFLW21_NAMES], np.float64)


def test_glasses_are_drawn_around_the_eyes_and_nowhere_else():
    img = np.full((128, 128, 3), 200, np.uint8)
    pts = _frontal_points()
    assert occluders.draw_glasses(img, pts, np.random.default_rng(0))
    changed = (img != 200).any(axis=2)
    ys, xs = np.nonzero(changed)
    assert changed.sum() > 50
    assert ys.min() > 35 and ys.max() < 70  # eye band (temples reach the ears at y = 60)
    assert not changed[80:, :].any()


def test_mask_covers_mouth_and_chin_not_the_eyes():
    img = np.full((128, 128, 3), 90, np.uint8)
    pts = _frontal_points()
    assert occluders.draw_mask(img, pts, np.random.default_rng(1))
    changed = (img != 90).any(axis=2)
    assert changed[86, 64] and changed[100, 64]
    assert not changed[52, 47] and not changed[52, 81]


def test_occluders_need_visible_landmarks():
    img = np.zeros((64, 64, 3), np.uint8)
    pts = np.full((21, 2), np.nan)
    assert not occluders.draw_glasses(img, pts, np.random.default_rng(0))
    assert not occluders.draw_mask(img, pts, np.random.default_rng(0))
    assert occluders.random_occluder(img, pts, np.random.default_rng(0), p=1.0) == ""
    assert not img.any()


def test_color_jitter_known_answers():
    img = _img(5)
    assert np.array_equal(post.color_jitter(img), img)
    grey = post.color_jitter(img, saturation=0.0)
    assert np.abs(grey.astype(int) - post.to_gray(img).astype(int)).max() <= 1
    dark = post.color_jitter(img, brightness=0.5)
    assert np.abs(dark.astype(int) - img.astype(int) // 2).max() <= 1
    flat = post.color_jitter(img, contrast=0.0)
    assert flat.std(axis=(0, 1)).max() < 0.6
    g = post.color_jitter(np.full((4, 4, 3), 64, np.uint8), gamma=0.5)
    assert g[0, 0, 0] == round(255 * (64 / 255) ** 0.5)


def _square_scene():
    image = np.full((64, 64, 3), 100, np.uint8)
    foot = np.zeros((64, 64))
    foot[27:37, 27:37] = 1.0  # a 10 px occluder centred on (31.5, 31.5)
    image[foot > 0] = 255
    return image, foot


def test_an_occluders_shadow_lands_away_from_the_light_by_gap_over_depth():
    """Light up and to the right of the camera axis (toward the light: +x, -y, -z, at 45
    degrees in each of x and y): a surface 3 cm behind a 500 px/m occluder receives its shadow
    15 px left and 15 px down, darkened by the key light's share; the occluder itself is not
    darkened."""
    image, foot = _square_scene()
    d = np.array([1.0, -1.0, -1.0])
    out = occluders.cast_shadow(image, foot, np.ones((64, 64)), d, 500.0, 0.03, 0.6)
    on = foot > 0
    assert np.array_equal(out[on], image[on])
    dark = (100.0 - out[..., 0]) / 100.0
    dark[on] = 0.0
    ys, xs = np.mgrid[0:64, 0:64]
    cx, cy = (dark * xs).sum() / dark.sum(), (dark * ys).sum() / dark.sum()
    assert cx == pytest.approx(31.5 - 15, abs=1.0) and cy == pytest.approx(31.5 + 15, abs=1.0)
    # The core: the key light's share times a 10 px square's blurred peak (penumbra sigma
    # a quarter of the gap, 3.75 px).
    sigma = 0.25 * 0.03 * 500.0
    assert dark.max() == pytest.approx(0.6 * math.erf(5 / (sigma * math.sqrt(2))) ** 2, abs=0.02)
    assert dark[:, 45:].max() == 0.0 and dark[:20, :].max() == 0.0  # none toward the light


def test_no_occluder_shadow_off_the_face_or_from_behind():
    image, foot = _square_scene()
    d = np.array([0.5, -0.5, -1.0])
    same = occluders.cast_shadow(image, foot, np.zeros((64, 64)), d, 500.0, 0.03, 0.6)
    assert np.array_equal(same, image)  # nothing rendered there: the far background
    behind = occluders.cast_shadow(image, foot, np.ones((64, 64)), np.array([0.5, 0, 1.0]),
                                   500.0, 0.03, 0.6)
    assert behind is image


def test_each_occluder_reports_its_footprint_without_changing_its_draws():
    pts = np.array([[30.0 + 2 * i, 40.0 + (i % 5) * 6] for i in range(21)])
    seen = set()
    for seed in range(40):
        a, b = _img(seed), _img(seed)
        foot = np.zeros((64, 64), np.uint8)
        na = occluders.random_occluder(a, pts, np.random.default_rng(seed), p=1.0)
        nb = occluders.random_occluder(b, pts, np.random.default_rng(seed), p=1.0, mask=foot)
        assert na == nb and np.array_equal(a, b)
        if na and foot.any():  # the footprint lies where the image changed (a block can
            # land outside the crop)
            changed = (a != _img(seed)).any(axis=2)
            assert changed[foot > 128].mean() > 0.9, na
            seen.add(na)
    assert seen == set(occluders.OCCLUDERS)


def test_key_light_share_is_the_key_lights_part_of_the_light():
    assert occluders.key_light_share(np.zeros(3), np.ones((1, 3))) == 1.0
    assert occluders.key_light_share(np.full(3, 0.7), np.ones((1, 3))) == pytest.approx(0.5)
    assert occluders.key_light_share(np.zeros(3), np.ones((2, 3))) == pytest.approx(0.7 / 1.2)
    assert occluders.key_light_share(np.ones(3), np.zeros((0, 3))) == 0.0
