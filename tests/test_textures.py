"""Texture preparation: transparent texels take their opaque neighbours' colour."""

from __future__ import annotations

import os

import cv2
import numpy as np

from asgpose.synth import diskcache, textures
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


def _png(tmp_path, name="t.png"):
    img = np.zeros((64, 64, 4), np.uint8)
    img[20:40, 20:40] = (10, 200, 30, 255)
    p = tmp_path / name
    cv2.imwrite(str(p), img)
    return str(p)


def test_the_disk_cache_returns_the_prepared_bytes_and_survives_a_bad_entry(tmp_path,
                                                                            monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(diskcache.CACHE_ENV, str(cache))
    path = _png(tmp_path)
    want = textures.prepare_texture(path, 32)
    textures.load_texture.cache_clear()
    got = textures.load_texture(path, 32)  # prepared, then written
    assert np.array_equal(got, want) and not got.flags.writeable
    (entry,) = (cache / "textures").glob("*.npz")
    assert not list(cache.rglob("*.tmp*")) and not list(cache.rglob(".*"))
    textures.load_texture.cache_clear()
    assert np.array_equal(textures.load_texture(path, 32), want)  # read back
    entry.write_bytes(b"not an array")  # a torn or foreign file: prepared again
    textures.load_texture.cache_clear()
    assert np.array_equal(textures.load_texture(path, 32), want)
    assert np.array_equal(np.load(entry)["image"], want)  # and rewritten whole
    textures.load_texture.cache_clear()


def test_the_cache_key_follows_the_file_and_size_and_can_be_turned_off(tmp_path,
                                                                       monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(diskcache.CACHE_ENV, str(cache))
    path = _png(tmp_path)
    a = textures._cache_file(path, 32)
    assert a.parent == cache / "textures" and a != textures._cache_file(path, 64)
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    img[0, 0] = (1, 2, 3, 255)  # another file at the same path: another key
    cv2.imwrite(path, img)
    os.utime(path, ns=(1, 1))
    assert textures._cache_file(path, 32) != a
    monkeypatch.setenv(diskcache.CACHE_ENV, "off")
    assert textures.cache_dir() is None
    textures.load_texture.cache_clear()
    textures.load_texture(path, 32)
    assert not cache.exists() or not list(cache.rglob("*.npz"))
    textures.load_texture.cache_clear()
