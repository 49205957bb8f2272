"""The training augmentation of :mod:`asgpose.datasets.augment`, per batch in torch.

Same ranges (:class:`~asgpose.datasets.augment.AugmentConfig`), same order (box jitter, flip,
colour jitter, blur, noise) and the same flip label rule (``R' = F R F``), done on a whole
batch with a handful of tensor ops in the training process, so no worker process competes
with the network for the cores. Each op rounds to whole grey levels and clips to [0, 255], as
the uint8 path does.

Geometry: the crop of the jittered box is ``affine_grid`` + ``grid_sample`` (bilinear, zeros
outside, as ``cv2.warpAffine`` with a black border), with the half-pixel term that makes its
sampling points those of ``asgpose.crop.crop``: training crops and the runtime's crops are
sampled alike.

Every random draw comes from the ``torch.Generator`` passed in; seed it from
``(seed, epoch, rank, step)`` and a batch is reproducible whatever came before it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from asgpose import preprocess
from asgpose.datasets.augment import AugmentConfig

#: Luma weights (augment.color_jitter's BGR ones) in RGB order.
_LUMA_RGB = torch.tensor([0.299, 0.587, 0.114])[None, :, None, None]
_BGR_TO_RGB = torch.tensor([2, 1, 0])
#: The mirror of the image x axis: ``R' = F R F`` (augment.flip_pose).
_FLIP = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))


def _uniform(n: int, lo: float, hi: float, g: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g)


def _quantise(x: torch.Tensor) -> torch.Tensor:
    """Whole grey levels in [0, 255], like a uint8 image (round half up, as ``+0.5`` then
    truncation does in the numpy path). In place."""
    return x.clamp_(0.0, 255.0).add_(0.5).floor_().clamp_(max=255.0)


def crop_theta(zoom: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor, flip: torch.Tensor,
               in_hw: tuple[int, int], out_size: int) -> torch.Tensor:
    """``(B, 2, 3)`` ``affine_grid`` matrices of the jittered whole-image box.

    ``zoom``, ``dx``, ``dy``: ``(B,)`` box scale and centre shift (fractions of the image);
    ``flip``: ``(B,)`` bool, mirror the output. The ``(s W / S - 1) / W`` term moves
    ``grid_sample``'s pixel-centre sampling onto ``cv2.warpAffine``'s (pixel ``j`` of the crop
    samples ``x0 + j * s W / S``).
    """
    h, w = in_hw
    sx = torch.where(flip, -zoom, zoom)
    tx = 2.0 * dx - (zoom * w / out_size - 1.0) / w
    ty = 2.0 * dy - (zoom * h / out_size - 1.0) / h
    zero = torch.zeros_like(zoom)
    return torch.stack([torch.stack([sx, zero, tx], 1), torch.stack([zero, zoom, ty], 1)], 1)


def blur_matrices(sigma: torch.Tensor, n: int) -> torch.Tensor:
    """``(B, n, n)`` matrices ``K`` of a 1-D Gaussian blur of ``sigma`` ``(B,)`` pixels over
    ``n`` samples, the border mirrored with the edge repeated (``cv2.BORDER_REFLECT``), so
    that ``K @ X @ K^T`` blurs an ``n x n`` image. Radius ``round(3 sigma)`` of the largest
    sigma, as OpenCV sizes 8-bit kernels; sigma 0 gives the identity."""
    smax = float(sigma.max()) if sigma.numel() else 0.0
    r = max(int(round(3.0 * smax)), 1)
    t = torch.arange(-r, r + 1)
    s = sigma.float().clamp(min=1e-6)[:, None]
    wts = torch.exp(-0.5 * (t[None].float() / s) ** 2)
    wts = torch.where(sigma[:, None] > 0, wts, (t[None] == 0).float())
    wts = wts / wts.sum(1, keepdim=True)
    j = torch.arange(n)[:, None] + t[None]  # (n, 2r+1) source sample of each tap
    j = torch.where(j < 0, -j - 1, j)
    j = torch.where(j >= n, 2 * n - 1 - j, j).clamp_(0, n - 1)
    b = sigma.shape[0]
    K = torch.zeros(b, n, n)
    return K.scatter_add_(2, j.expand(b, n, -1), wts[:, None, :].expand(b, n, -1).contiguous())


def gaussian_blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Per-image isotropic Gaussian blur. ``x`` ``(B, C, H, W)``, ``sigma`` ``(B,)`` pixels
    (0: unchanged); see :func:`blur_matrices`. Two batched matrix products: cheaper on a CPU
    than a depthwise convolution with one kernel per image."""
    _, _, h, w = x.shape
    kv = blur_matrices(sigma, h)[:, None]
    kh = kv if h == w else blur_matrices(sigma, w)[:, None]
    return torch.matmul(torch.matmul(kv, x), kh.transpose(-1, -2))


def points_to_output(points: torch.Tensor, theta: torch.Tensor, in_hw: tuple[int, int]
                     ) -> torch.Tensor:
    """Input-image pixels ``(B, K, 2)`` -> where the warp by ``theta`` ``(B, 2, 3)`` puts
    them, in the output's normalised coordinates ``(B, K, 2)``: ``-1`` and ``1`` are the
    output's outer pixel edges (``align_corners=False``), whatever its size.

    ``affine_grid`` maps an output point ``u`` to the input point ``A u + c`` (normalised);
    the inverse takes a point the other way. Pixel ``j``'s centre is at ``(2 j + 1) / W - 1``.
    """
    h, w = in_hw
    scale = torch.tensor([2.0 / w, 2.0 / h], dtype=points.dtype)
    u_in = (points + 0.5) * scale - 1.0
    A, c = theta[:, :, :2].to(points.dtype), theta[:, :, 2].to(points.dtype)
    return torch.linalg.solve(A, (u_in - c[:, None, :]).transpose(1, 2)).transpose(1, 2)


def normalised_to_pixels(u: torch.Tensor, size: int) -> torch.Tensor:
    """Normalised output coordinates ``(..., 2)`` -> pixels of a ``size`` square image
    (centre of pixel ``j`` at ``j``), the inverse of :func:`points_to_output`'s convention."""
    return (u + 1.0) * (0.5 * size) - 0.5


def augment_batch(images: torch.Tensor, R: torch.Tensor, size: int,
                  cfg: AugmentConfig | None, generator: torch.Generator,
                  points: torch.Tensor | None = None, flip_perm: Sequence[int] | None = None,
                  ) -> tuple[torch.Tensor, ...]:
    """Augmented network input of a batch of whole-image crops.

    ``images``: ``(B, H, W, 3)`` uint8 BGR; ``R``: ``(B, 3, 3)``. Returns ``x`` ``(B, 3, size,
    size)`` float32, normalised as :func:`asgpose.preprocess.to_input` (RGB, ImageNet
    statistics), and the labels of the augmented images. ``cfg`` None: no augmentation (a
    resize to ``size`` when needed).

    ``points``: ``(B, K, 3)`` face points ``(x, y, visible)`` in input pixels; when given, a
    third output ``(B, K, 3)`` holds them in the augmented image's normalised coordinates
    (:func:`points_to_output`), with the visible flag kept. A mirrored image swaps the face's
    sides, so its points are re-ordered by ``flip_perm`` (required with ``cfg.flip``: the
    index of each point's mirror twin, e.g. :data:`asgpose.synth.mesh.AFLW21_FLIP`). The
    points take no random draw: the images and labels are those of the call without them.

    Every draw is made for the whole batch, in a fixed order, whether or not an op applies,
    so the draws of one image do not depend on the others'; the ops then run on the images
    they apply to only.
    """
    b, h, w, _ = images.shape
    # RGB and (B, 3, H, W) on the uint8 copy (a quarter of the bytes), then float.
    x = images.permute(0, 3, 1, 2).index_select(1, _BGR_TO_RGB).float()
    R = R.float()
    if cfg is None:
        theta = crop_theta(torch.ones(b), torch.zeros(b), torch.zeros(b),
                           torch.zeros(b, dtype=torch.bool), (h, w), size)
        if (h, w) != (size, size):
            x = _quantise(_warp(x, theta, size))
        out = (_normalise_(x), R)
        return out if points is None else (*out, _moved_points(points, theta, (h, w)))
    if points is not None and cfg.flip and flip_perm is None:
        raise ValueError("flipped face points need flip_perm (each point's mirror twin)")
    g = generator
    zoom = _uniform(b, *cfg.zoom, g)
    dx = _uniform(b, -cfg.shift, cfg.shift, g)
    dy = _uniform(b, -cfg.shift, cfg.shift, g)
    flip = (torch.rand(b, generator=g) < 0.5) if cfg.flip else torch.zeros(b, dtype=torch.bool)
    theta = crop_theta(zoom, dx, dy, flip, (h, w), size)
    x = _quantise(_warp(x, theta, size))
    if cfg.flip:
        R = torch.where(flip[:, None, None], _FLIP @ R @ _FLIP, R)
    if points is not None:
        points = _moved_points(points, theta, (h, w))
        if cfg.flip:
            perm = torch.as_tensor(list(flip_perm), dtype=torch.long)
            points = torch.where(flip[:, None, None], points[:, perm], points)

    # Colour jitter: per-channel gain, saturation, contrast, brightness (augment.color_jitter).
    on = torch.rand(b, generator=g) < cfg.jitter_p
    br = _uniform(b, -cfg.brightness, cfg.brightness, g) * 255.0
    ct = _uniform(b, 1 - cfg.contrast, 1 + cfg.contrast, g)
    sat = _uniform(b, 1 - cfg.saturation, 1 + cfg.saturation, g)
    # Gains drawn in BGR order like the numpy path, applied to the RGB channels.
    gain = (1 - cfg.channel_gain + 2 * cfg.channel_gain * torch.rand(b, 3, generator=g)).flip(1)
    i = on.nonzero()[:, 0]
    if len(i):
        y = x[i] * gain[i, :, None, None]
        gray = (y * _LUMA_RGB).sum(1, keepdim=True)
        y = y.sub_(gray).mul_(sat[i, None, None, None]).add_(gray)
        m = gray.mean(dim=(1, 2, 3), keepdim=True)
        y = y.sub_(m).mul_(ct[i, None, None, None]).add_(m + br[i, None, None, None])
        x[i] = _quantise(y)

    on = torch.rand(b, generator=g) < cfg.blur_p
    sigma = _uniform(b, *cfg.blur_sigma, g)
    i = on.nonzero()[:, 0]
    if len(i):
        x[i] = _quantise(gaussian_blur(x[i], sigma[i]))

    on = torch.rand(b, generator=g) < cfg.noise_p
    std = _uniform(b, *cfg.noise_std, g)
    # One generator per batch, so the noise of the images it applies to is drawn afterwards:
    # their draws depend on which images those are, which is fixed by the draws above.
    i = on.nonzero()[:, 0]
    if len(i):
        noise = torch.randn((len(i), *x.shape[1:]), generator=g)
        x[i] = _quantise(noise.mul_(std[i, None, None, None]).add_(x[i]))
    return (_normalise_(x), R) if points is None else (_normalise_(x), R, points)


def _moved_points(points: torch.Tensor, theta: torch.Tensor, in_hw: tuple[int, int]
                  ) -> torch.Tensor:
    """``(B, K, 3)`` pixels + visible -> normalised output coordinates + visible."""
    p = points.double()
    xy = points_to_output(p[..., :2], theta.double(), in_hw)
    return torch.cat([xy, p[..., 2:3]], dim=-1).float()


def _warp(x: torch.Tensor, theta: torch.Tensor, size: int) -> torch.Tensor:
    grid = F.affine_grid(theta, [x.shape[0], x.shape[1], size, size], align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


_SCALE = (1.0 / (255.0 * torch.tensor(preprocess.STD)))[None, :, None, None]
_OFFSET = (-torch.tensor(preprocess.MEAN) / torch.tensor(preprocess.STD))[None, :, None, None]


def _normalise_(x_rgb: torch.Tensor) -> torch.Tensor:
    """0..255 RGB ``(B, 3, S, S)`` -> the network input of ``preprocess.to_input``, in
    place: ``(x / 255 - mean) / std``."""
    return x_rgb.mul_(_SCALE).add_(_OFFSET)


def batch_seed(seed: int, epoch: int, rank: int, step: int) -> int:
    """The augmentation seed of one batch: a pure function of its place in the run."""
    import numpy as np

    return int(np.random.SeedSequence([seed, epoch, rank, step, 0xBA7C]).generate_state(1)[0])


__all__ = ["augment_batch", "batch_seed", "crop_theta", "gaussian_blur", "normalised_to_pixels",
           "points_to_output"]
