"""Texture preparation: transparent texels take their opaque neighbours' colour."""

from __future__ import annotations

import numpy as np

from asgpose.synth.textures import bleed_colors


def _img(size: int = 21) -> np.ndarray:
    img = np.zeros((size, size, 4), np.uint8)  # black and transparent
    return img


def test_one_opaque_texel_colours_its_neighbourhood_up_to_the_iterations():
    img = _img()
    img[10, 10] = (10, 20, 30, 255)
    out = bleed_colors(img, iterations=3)
    np.testing.assert_array_equal(out[..., 3], img[..., 3])  # alpha kept
    # Within 3 texels (Chebyshev) every texel took the colour; beyond, still black.
    near = np.zeros((21, 21), bool)
    near[7:14, 7:14] = True
    assert (out[near][:, :3] == (10, 20, 30)).all()
    assert (out[~near][:, :3] == 0).all()


def test_a_texel_between_two_colours_takes_their_mean_and_opaque_texels_stay():
    img = _img(5)
    img[2, 1] = (100, 0, 50, 255)
    img[2, 3] = (0, 200, 150, 200)
    out = bleed_colors(img, iterations=1)
    np.testing.assert_array_equal(out[2, 2], (50, 100, 100, 0))
    np.testing.assert_array_equal(out[2, 1], img[2, 1])
    np.testing.assert_array_equal(out[2, 3], img[2, 3])
    # A texel seeing only the first colour takes it whole.
    np.testing.assert_array_equal(out[2, 0, :3], (100, 0, 50))


def test_a_fully_opaque_or_fully_transparent_image_is_unchanged():
    full = np.full((6, 6, 4), 77, np.uint8)
    full[..., 3] = 255
    np.testing.assert_array_equal(bleed_colors(full), full)
    empty = _img(6)
    np.testing.assert_array_equal(bleed_colors(empty), empty)
