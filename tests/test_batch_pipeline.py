"""The per-batch training pipeline: packed renders, torch augmentation, precision choice.

Known answers: the torch crop of a jittered box is ``asgpose.crop.crop``'s (within one grey
level), the blur is OpenCV's, the normalisation is ``preprocess.to_input``'s, a mirrored
batch carries ``F R F``; a pack holds exactly the decoded files; a run on the packed path
resumes bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from _asgdata import tiny_config, write_csv_dataset

from asgpose import config, crop, geometry, precision, preprocess
from asgpose import train as tr
from asgpose.datasets import batch_augment as ba
from asgpose.datasets import packed, read_dataset
from asgpose.datasets.augment import AugmentConfig, gaussian_blur

torch.set_num_threads(1)


def _smooth_image(seed: int = 0, size: int = 64) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
    return cv2.GaussianBlur(img, (0, 0), 2.0)


def _to_float(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(img)[None].permute(0, 3, 1, 2).float()


def _from_float(x: torch.Tensor) -> np.ndarray:
    return x[0].permute(1, 2, 0).numpy()


@pytest.mark.parametrize("zoom,dx,dy,flip,out", [
    (1.0, 0.0, 0.0, False, 64), (0.7, 0.05, -0.08, False, 64), (1.15, -0.1, 0.03, True, 64),
    (0.9, 0.02, 0.01, False, 48), (0.6, 0.0, 0.1, True, 40)])
def test_torch_crop_is_the_crop_of_the_jittered_box(zoom, dx, dy, flip, out):
    img = _smooth_image()
    n = img.shape[0]
    c = np.array([n / 2 + dx * n, n / 2 + dy * n])
    box = np.r_[c - zoom * n / 2, c + zoom * n / 2]
    ref = crop.crop(img, box, out).astype(np.float32)
    if flip:
        ref = ref[:, ::-1]
    theta = ba.crop_theta(torch.tensor([zoom]), torch.tensor([dx]), torch.tensor([dy]),
                          torch.tensor([flip]), (n, n), out)
    got = _from_float(ba._quantise(ba._warp(_to_float(img), theta, out)))
    diff = np.abs(got - ref)
    assert diff.max() <= 1.0 and diff.mean() < 0.02  # OpenCV's fixed-point interpolation


def test_identity_crop_is_exact_and_blur_matches_opencv():
    img = _smooth_image(1)
    theta = ba.crop_theta(torch.ones(1), torch.zeros(1), torch.zeros(1),
                          torch.zeros(1, dtype=torch.bool), (64, 64), 64)
    assert np.array_equal(_from_float(ba._quantise(ba._warp(_to_float(img), theta, 64))), img)
    for sigma in (0.3, 0.8, 1.5):
        ref = gaussian_blur(img, sigma).astype(np.float32)
        got = _from_float(ba._quantise(ba.gaussian_blur(_to_float(img), torch.tensor([sigma]))))
        assert np.abs(got - ref).max() <= 1.0 and np.abs(got - ref).mean() < 0.05
    # sigma 0 leaves an image unchanged, next to one that is blurred.
    two = torch.cat([_to_float(img), _to_float(img)])
    out = ba.gaussian_blur(two, torch.tensor([0.0, 1.0]))
    assert torch.allclose(out[0], two[0], atol=1e-3) and not torch.allclose(out[1], two[1])
    # Each row of a blur matrix sums to 1 (brightness kept, border mirrored).
    K = ba.blur_matrices(torch.tensor([1.5]), 16)
    assert torch.allclose(K.sum(-1), torch.ones(1, 16))


def test_no_augmentation_is_the_runtime_input_and_flip_maps_the_label():
    imgs = np.stack([_smooth_image(s, 32) for s in range(8)])
    R = torch.from_numpy(geometry.euler_deg_to_matrix(np.array(
        [[10.0, 30.0, -5.0], [0, -60, 20], [-20, 5, 0], [0, 0, 0]] * 2)).astype(np.float32))
    x, R_out = ba.augment_batch(torch.from_numpy(imgs), R, 32, None, torch.Generator())
    assert np.allclose(x.numpy(), preprocess.to_input(imgs), atol=1e-5)
    assert torch.equal(R_out, R)
    # Flip only: every image is the mirror of its crop (or the crop), its label F R F.
    cfg = AugmentConfig(shift=0.0, zoom=(1.0, 1.0), flip=True, jitter_p=0, blur_p=0, noise_p=0)
    x, R_out = ba.augment_batch(torch.from_numpy(imgs), R, 32, cfg,
                                torch.Generator().manual_seed(3))
    plain, mirror = preprocess.to_input(imgs), preprocess.to_input(imgs[:, :, ::-1])
    flipped = [bool(np.allclose(x[i].numpy(), mirror[i], atol=1e-5)) for i in range(8)]
    for i in range(8):
        assert flipped[i] or np.allclose(x[i].numpy(), plain[i], atol=1e-5)
        want = geometry.mirror_x(R[i].double().numpy()) if flipped[i] else R[i].double().numpy()
        assert np.allclose(R_out[i].numpy(), want, atol=1e-6)
    assert 0 < sum(flipped) < 8  # seed 3 mirrors some of the eight, not all


def test_augmentation_is_seeded_and_changes_pixels():
    imgs = torch.from_numpy(np.stack([_smooth_image(s, 32) for s in range(6)]))
    R = torch.eye(3).expand(6, 3, 3)
    cfg = AugmentConfig(flip=True)
    a = ba.augment_batch(imgs, R, 32, cfg, torch.Generator().manual_seed(5))
    b = ba.augment_batch(imgs, R, 32, cfg, torch.Generator().manual_seed(5))
    c = ba.augment_batch(imgs, R, 32, cfg, torch.Generator().manual_seed(6))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])
    plain = torch.from_numpy(preprocess.to_input(imgs.numpy()))
    assert not torch.allclose(a[0], plain, atol=1e-3)
    assert ba.batch_seed(0, 1, 0, 2) == ba.batch_seed(0, 1, 0, 2) != ba.batch_seed(0, 1, 0, 3)


def test_pack_holds_the_decoded_images_and_is_rebuilt_when_they_change(tmp_path):
    write_csv_dataset(tmp_path / "d", n=10, size=24, seed=0)
    recs = read_dataset(tmp_path / "d", "csv")
    p = packed.pack_records(recs, tmp_path / "pack")
    assert len(p) == 10 and p.images.shape == (10, 24, 24, 3)
    for i in (0, 7):
        assert np.array_equal(p.images[i], cv2.imread(str(recs[i].image)))
        assert np.allclose(p.labels[i], recs[i].R, atol=1e-6)
    imgs, R = p.gather([7, 2, 7])
    assert np.array_equal(imgs[0], p.images[7]) and np.array_equal(imgs[1], p.images[2])
    assert np.allclose(R[2], recs[7].R, atol=1e-6)
    meta = (tmp_path / "pack" / "meta.json").stat().st_mtime_ns
    packed.pack_records(recs, tmp_path / "pack")  # current: reused, not rewritten
    assert (tmp_path / "pack" / "meta.json").stat().st_mtime_ns == meta
    # Another image file (another size on disk) -> another fingerprint -> a new pack.
    img = cv2.imread(str(recs[3].image))
    cv2.imwrite(str(recs[3].image), 255 - img, [cv2.IMWRITE_PNG_COMPRESSION, 0])
    p2 = packed.pack_records(recs, tmp_path / "pack")
    assert np.array_equal(p2.images[3], 255 - img)


def test_records_with_a_box_or_mixed_sizes_are_not_packable(tmp_path):
    write_csv_dataset(tmp_path / "boxed", n=4, size=24, with_box=True)
    with pytest.raises(packed.NotPackable, match="protocol box"):
        packed.pack_records(read_dataset(tmp_path / "boxed", "csv"), tmp_path / "p1")
    write_csv_dataset(tmp_path / "mixed", n=4, size=24)
    recs = read_dataset(tmp_path / "mixed", "csv")
    cv2.imwrite(str(recs[2].image), np.zeros((30, 24, 3), np.uint8))
    with pytest.raises(packed.NotPackable, match="24x30"):
        packed.pack_records(recs, tmp_path / "p2")
    assert not (tmp_path / "p2" / "meta.json").exists()


@pytest.mark.parametrize("flags,bf16", [
    ({"avx2", "amx_bf16", "amx_tile"}, True), ({"avx512f", "avx512_bf16"}, True),
    ({"avx2", "fma"}, False)])
def test_amp_auto_follows_the_cpu(flags, bf16):
    p = precision.choose("auto", "auto", "cpu", flags=flags)
    assert p.bf16 is bf16 and p.channels_last is bf16 and p.name == ("bf16" if bf16 else "fp32")
    assert p.reason
    forced = precision.choose(True, False, "cpu", flags={"avx2"})
    assert forced.bf16 and not forced.channels_last and "forced" in forced.reason
    assert precision.choose("auto", "auto", "cuda", flags=set()).bf16
    assert precision.native_bf16(None) == (False, "CPU flags unreadable: fp32")


def test_cpu_flags_are_read_from_cpuinfo(tmp_path):
    f = tmp_path / "cpuinfo"
    f.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 amx_bf16\n\nprocessor\t: 1\n")
    assert precision.cpu_flags(f) == {"fpu", "sse", "avx2", "amx_bf16"}
    assert precision.cpu_flags(tmp_path / "missing") is None


@pytest.fixture(scope="module")
def renders(tmp_path_factory) -> Path:
    """Whole-image crops without a box, as ``asgpose synth`` writes them."""
    root = tmp_path_factory.mktemp("renders")
    write_csv_dataset(root / "train", n=12, size=40, seed=0)
    write_csv_dataset(root / "val", n=8, size=40, seed=1)
    return root


def test_auto_pipeline_packs_renders_and_reads_boxed_data_per_sample(renders, tmp_path):
    c = config.parse(tiny_config(renders / "train", None, epochs=1) | {})
    c = config.parse(config.apply_overrides(c.to_dict(), ["data.pipeline=auto"]))
    src = tr.build_batches(c)
    assert src.name == "batch" and len(src) == 12
    assert (renders / "train" / "packed" / "meta.json").is_file()
    write_csv_dataset(tmp_path / "boxed", n=8, size=40, with_box=True)
    c2 = config.parse(config.apply_overrides(c.to_dict(), [
        f"data.train=[{{format: csv, root: {tmp_path / 'boxed'}}}]"]))
    assert tr.build_batches(c2).name == "sample"
    c3 = config.parse(config.apply_overrides(c2.to_dict(), ["data.pipeline=batch"]))
    with pytest.raises(config.ConfigError, match="data.pipeline batch: records with a "
                                                 "protocol box"):
        tr.build_batches(c3)


def _batch_cfg(renders: Path, **train) -> dict:
    cfg = tiny_config(renders / "train", renders / "val", **train)
    cfg["data"]["pipeline"] = "batch"
    cfg["data"]["pack_dir"] = str(renders / "pack_tests")
    return cfg


def test_packed_pipeline_trains_logs_its_speed_and_resumes_bit_identical(renders, tmp_path):
    cfg = _batch_cfg(renders, epochs=2, checkpoint_every_steps=2)
    state = tr.train(cfg, tmp_path / "full", progress=False)
    assert (state["epoch"], state["global_step"]) == (2, 6)
    recs = [json.loads(s) for s in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    for r in recs:
        assert r["train_img_s"] > 0 and r["wall_s"] > 0 and r["precision"] == "fp32"
        assert np.isfinite(r["val"]["mae"])
    tr.train(cfg, tmp_path / "cut", progress=False, stop_at_step=3)  # last.pt at step 2
    tr.train({}, tmp_path / "cut", resume=True, progress=False)
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_packed_and_per_sample_pipelines_see_the_same_samples(renders):
    """Same order, same labels; without augmentation the same network input (40 px files
    resized to 32: within one grey level, 1 / (255 * 0.224) after normalisation)."""
    cfg = tiny_config(renders / "train", None, epochs=1)
    cfg["data"]["aug"] = None
    cfg["data"]["pack_dir"] = str(renders / "pack_tests")
    from torch.utils.data import DistributedSampler

    from asgpose.sampling import SkipSampler

    out = {}
    for pipe in ("sample", "batch"):
        cfg["data"]["pipeline"] = pipe
        src = tr.build_batches(config.parse(cfg))
        base = DistributedSampler(range(len(src)), num_replicas=1, rank=0, seed=3,
                                  drop_last=True)
        out[pipe] = list(src.epoch(0, SkipSampler(base), 0))
    assert len(out["sample"]) == len(out["batch"]) == 3
    for (xs, Rs), (xb, Rb) in zip(out["sample"], out["batch"], strict=True):
        assert torch.allclose(Rs, Rb, atol=1e-6)
        assert (xs - xb).abs().max() < 0.018 and (xs - xb).abs().mean() < 0.002
