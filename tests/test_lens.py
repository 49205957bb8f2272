"""Radial lens distortion (engine VERSION 10) against identities and known answers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from asgpose import crop as crop_mod
from asgpose.synth import lens
from asgpose.synth.camera import perspective_camera

CAM = perspective_camera(640, 480, 90.0)


@pytest.mark.parametrize("delta", [-0.12, -0.03, 0.01])
def test_distortion_round_trips_and_scales_the_corner_as_drawn(delta):
    d = lens.Distortion(k=delta / lens.corner_radius(CAM) ** 2)
    rng = np.random.default_rng(0)
    p = rng.uniform([-100, -100], [740, 580], (500, 2))
    np.testing.assert_allclose(lens.undistort_points(lens.distort_points(p, CAM, d), CAM, d), p,
                               atol=1e-9)
    np.testing.assert_allclose(lens.distort_points(lens.undistort_points(p, CAM, d), CAM, d), p,
                               atol=1e-9)
    centre = np.array([CAM.cx, CAM.cy])
    np.testing.assert_allclose(lens.distort_points(centre, CAM, d), centre)
    # A pinhole point that the lens shows at the corner: radius scaled by 1 + delta there.
    corner = np.array([CAM.cx - 0.5 * CAM.width, CAM.cy - 0.5 * CAM.height])
    src = lens.undistort_points(corner, CAM, d)
    ratio = np.linalg.norm(corner - centre) / np.linalg.norm(src - centre)
    assert ratio == pytest.approx(1.0 + delta) and d.corner_scale(CAM) == pytest.approx(1 + delta)
    # Barrel pulls points toward the centre, pincushion pushes them out; along the radius.
    q = lens.distort_points(p, CAM, d)
    r0, r1 = np.linalg.norm(p - centre, axis=1), np.linalg.norm(q - centre, axis=1)
    assert (np.sign(r1 - r0) == np.sign(delta)).mean() > 0.99
    cross = (p - centre)[:, 0] * (q - centre)[:, 1] - (p - centre)[:, 1] * (q - centre)[:, 0]
    np.testing.assert_allclose(cross / np.maximum(r0 * r1, 1e-9), 0.0, atol=1e-9)


def test_no_distortion_is_the_identity_and_nan_stays_nan():
    d = lens.Distortion(k=0.0)
    p = np.array([[3.0, 7.0], [np.nan, np.nan], [600.0, 20.0]])
    np.testing.assert_array_equal(lens.distort_points(p, CAM, d), p)
    np.testing.assert_array_equal(lens.undistort_points(p, CAM, d), p)


def test_sampled_lenses_stay_in_their_ranges():
    rng = np.random.default_rng(1)
    got = {fov: [lens.sample_distortion(rng, perspective_camera(640, 480, fov))
                 for _ in range(2000)] for fov in (25.0, 95.0)}
    for fov, ds in got.items():
        cam = perspective_camera(640, 480, fov)
        on = [d.corner_scale(cam) - 1.0 for d in ds if d is not None]
        assert len(on) / len(ds) == pytest.approx(lens.DISTORTED_P, abs=0.04)
        most = 0.03 if fov == 25.0 else 0.12
        assert min(on) >= -most and max(on) <= lens.CORNER_PINCUSHION
        assert min(on) < -0.9 * most  # the range is used to its end
    # A wide lens bends more than a tele one.
    assert np.mean([d.k * lens.corner_radius(perspective_camera(640, 480, 95.0)) ** 2
                    for d in got[95.0] if d]) < np.mean(
        [d.k * lens.corner_radius(perspective_camera(640, 480, 25.0)) ** 2
         for d in got[25.0] if d])


def _checker(h: int, w: int) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    img = (((x // 24) + (y // 24)) % 2 * 200 + 30).astype(np.uint8)
    img = np.dstack([img, (x * 255 // w).astype(np.uint8), (y * 255 // h).astype(np.uint8)])
    # Soft edges: resampling differences stay small next to what the lens moves.
    return cv2.GaussianBlur(img, (0, 0), 2.5)


@pytest.mark.parametrize("box, bent", [((420.0, 300.0, 620.0, 470.0), True),
                                       ((250.0, 170.0, 390.0, 310.0), False)])
def test_a_warped_pinhole_crop_is_the_crop_of_the_distorted_frame(box, bent):
    """Identity: warp(crop of the pinhole frame) == crop of the whole frame seen through the
    lens, for an off-centre and a central (non-square) box, and points follow the pixels."""
    d = lens.Distortion(k=-0.1 / lens.corner_radius(CAM) ** 2)
    full = _checker(CAM.height, CAM.width)
    # The whole distorted frame: each pixel shows the pinhole pixel it undistorts to.
    j, i = np.meshgrid(np.arange(CAM.width, dtype=np.float64),
                       np.arange(CAM.height, dtype=np.float64))
    src = lens.undistort_points(np.stack([j, i], axis=-1), CAM, d).astype(np.float32)
    distorted = cv2.remap(full, src[..., 0], src[..., 1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)
    size = 96
    want = crop_mod.crop(distorted, np.array(box), size)
    w = lens.crop_warp(np.array(box), size, CAM, d)
    assert w.source_size >= size
    got = w.apply(crop_mod.crop(full, w.source_box, w.source_size))
    # Two resamplings against three: they differ by interpolation only.
    assert np.abs(got.astype(int) - want.astype(int)).mean() < 2.0
    # Off centre the lens moves the picture by pixels; at the centre it hardly bends it.
    plain = np.abs(crop_mod.crop(full, np.array(box), size).astype(int) - want.astype(int))
    assert (plain.mean() > 10.0) if bent else (plain.mean() < 2.0)
    # A pinhole-crop point lands where the distorted crop shows it.
    A = crop_mod.crop_affine(w.source_box, w.source_size)
    frame_pt = np.array([0.5 * (box[0] + box[2]) + 7.0, 0.5 * (box[1] + box[3]) - 5.0])
    pin = lens.undistort_points(frame_pt, CAM, d)
    q = np.array([A[0, 0] * pin[0] + A[0, 2], A[1, 1] * pin[1] + A[1, 2]])
    B = crop_mod.crop_affine(np.array(box), size)
    np.testing.assert_allclose(w.points(q, CAM, d),
                               [B[0, 0] * frame_pt[0] + B[0, 2], B[1, 1] * frame_pt[1] + B[1, 2]],
                               atol=1e-9)
