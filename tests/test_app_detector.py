"""YuNet detector: vendored file, decode, NMS, letterbox, and face counts on real photos."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest
from asgapp import detector as D

from tests.conftest import shared_path


@pytest.fixture(scope="module")
def yunet() -> D.YuNet:
    return D.YuNet(threads=1)


def test_vendored_model_is_the_pinned_file():
    p = D.default_yunet_path()
    assert hashlib.sha256(p.read_bytes()).hexdigest() == D.YUNET_SHA256
    lic = (p.parent / "LICENSE").read_text()
    assert "Shiqi Yu" in lic and "MIT" in lic


def test_letterbox_size():
    assert D.letterbox_size(640, 480, 640) == (1.0, 640, 480)
    assert D.letterbox_size(640, 360, 640) == (1.0, 640, 384)
    s, w, h = D.letterbox_size(1920, 1080, 640)
    assert s == pytest.approx(1 / 3) and (w, h) == (640, 384)
    # Never enlarged.
    assert D.letterbox_size(100, 50, 640) == (1.0, 128, 64)


def test_iou_and_nms():
    a = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [100, 100, 110, 110]], float)
    iou = D.iou_matrix(a, a)
    assert iou[0, 1] == pytest.approx(50 / 150)
    assert iou[0, 2] == 0 and np.allclose(np.diag(iou), 1)
    # 1/3 > 0.3: the lower-scored overlapping box goes; best score first.
    keep = D.nms(a, np.array([0.7, 0.9, 0.8]), 0.3)
    assert keep.tolist() == [1, 2]
    assert D.nms(a, np.array([0.7, 0.9, 0.8]), 0.4).tolist() == [1, 2, 0]


def _fake_outputs(w: int, h: int) -> dict[str, np.ndarray]:
    out = {}
    for s in D.STRIDES:
        n = (w // s) * (h // s)
        out[f"cls_{s}"] = np.zeros((1, n, 1), np.float32)
        out[f"obj_{s}"] = np.zeros((1, n, 1), np.float32)
        out[f"bbox_{s}"] = np.zeros((1, n, 4), np.float32)
        out[f"kps_{s}"] = np.zeros((1, n, 10), np.float32)
    return out


def test_decode_known_anchor():
    w, h = 64, 32
    out = _fake_outputs(w, h)
    # Stride 16: cols = 4; anchor 5 is row 1, col 1. Score sqrt(0.81 * 1) = 0.9.
    out["cls_16"][0, 5, 0] = 0.81
    out["obj_16"][0, 5, 0] = 1.0
    out["bbox_16"][0, 5] = [0.5, 0.25, np.log(2.0), np.log(3.0)]
    out["kps_16"][0, 5, :2] = [0.25, -0.5]
    # Below the threshold: ignored.
    out["cls_8"][0, 0, 0] = 0.3
    out["obj_8"][0, 0, 0] = 1.0
    det = D.decode(out, w, h, scale=0.5, min_face=0)
    assert len(det) == 1
    assert det.scores[0] == pytest.approx(0.9)
    # Centre (1.5 * 16, 1.25 * 16) = (24, 20), size (32, 48); then / 0.5.
    assert np.allclose(det.boxes[0], np.array([8, -4, 40, 44]) * 2)
    assert np.allclose(det.landmarks[0, 0], np.array([1.25 * 16, 0.5 * 16]) * 2)
    # The minimum face size is in frame pixels (shorter side 64 here).
    assert len(D.decode(out, w, h, scale=0.5, min_face=65)) == 0


def test_free_shapes_runs_any_multiple_of_32(yunet):
    img = np.zeros((200, 300, 3), np.uint8)
    blob, scale = D.to_blob(img, 640)
    assert blob.shape == (1, 3, 224, 320) and scale == 1.0
    assert len(yunet.detect(img)) == 0


def test_broken_detector_file(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(D.AppError) as e:
        D.YuNet(bad)
    assert e.value.code == D.ExitCode.MODEL_INVALID


@pytest.mark.shared
@pytest.mark.parametrize("rel, n", [("scikit-image/astronaut.png", 1),
                                    ("matplotlib/grace_hopper.jpg", 1),
                                    ("ultralytics/zidane.jpg", 2),
                                    ("insightface/t1.jpg", 6)])
def test_face_counts(yunet, rel, n):
    img = cv2.imread(str(shared_path("data", "faces", *rel.split("/"))))
    det = yunet.detect(img)
    assert len(det) == n
    assert np.all(det.scores >= D.SCORE_THRESHOLD)
    assert np.all(np.diff(det.scores) <= 0)
    # Landmark order: image-left eye left of image-right eye, same for the mouth corners.
    assert np.all(det.landmarks[:, 0, 0] < det.landmarks[:, 1, 0])
    assert np.all(det.landmarks[:, 3, 0] < det.landmarks[:, 4, 0])
    # Eyes and nose inside the box.
    for b, lm in zip(det.boxes, det.landmarks, strict=True):
        assert np.all((lm[:3, 0] > b[0]) & (lm[:3, 0] < b[2]))
        assert np.all((lm[:3, 1] > b[1]) & (lm[:3, 1] < b[3]))


@pytest.mark.shared
def test_reduced_resolution_still_finds_the_astronaut(yunet):
    img = cv2.imread(str(shared_path("data", "faces", "scikit-image", "astronaut.png")))
    small = D.YuNet(det_size=320, threads=1).detect(img)
    full = yunet.detect(img)
    assert len(small) == 1
    assert D.iou_matrix(small.boxes, full.boxes)[0, 0] > 0.8


def test_freed_shapes_give_the_same_outputs_as_the_original():
    import onnxruntime as ort

    data = D.default_yunet_path().read_bytes()
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.intra_op_num_threads = 1
    orig = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
    freed = ort.InferenceSession(D.free_io_shapes(data), opts,
                                 providers=["CPUExecutionProvider"])
    assert orig.get_inputs()[0].shape == [1, 3, 640, 640]
    assert not freed.get_inputs()[0].shape
    x = np.random.default_rng(0).uniform(0, 255, (1, 3, 640, 640)).astype(np.float32)
    for a, b in zip(orig.run(None, {"input": x}), freed.run(None, {"input": x}), strict=True):
        assert np.array_equal(a, b)
