"""Training: configs as data, logs, checkpoints, and exact resume from a mid-epoch checkpoint."""

from __future__ import annotations

import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _asgdata import tiny_config, write_csv_dataset
from torch.utils.data import DistributedSampler

from asgpose import config, sampling
from asgpose import train as tr
from asgpose.ema import WeightEma

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("traindata")
    write_csv_dataset(root / "train", n=12, seed=0)
    write_csv_dataset(root / "val", n=8, seed=1)
    return root


def _log(run: Path) -> list[dict]:
    """metrics.jsonl without its timings (which differ between any two runs)."""
    recs = [json.loads(s) for s in (run / "metrics.jsonl").read_text().splitlines()]
    for r in recs:
        assert r.pop("train_img_s") > 0 and r.pop("wall_s") > 0
    return recs


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_two_epochs_write_log_and_checkpoints(data, tmp_path):
    cfg = tiny_config(data / "train", data / "val")
    state = tr.train(cfg, tmp_path / "run", progress=False)
    assert (state["epoch"], state["global_step"]) == (2, 6)  # 12 images / batch 4 = 3 steps
    lines = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [1, 2]
    assert lines[0]["lr"] == pytest.approx(1e-3) and lines[1]["lr"] == pytest.approx(0.95e-3)
    for r in lines:
        assert np.isfinite(r["loss"]) and {"loss_kl", "loss_mse"} <= set(r)
        assert r["val"]["n"] == 8 and np.isfinite(r["val"]["mae"])
    last = torch.load(tmp_path / "run" / "last.pt", map_location="cpu", weights_only=True)
    assert last["epoch"] == 2 and last["step_in_epoch"] == 0
    assert last["scheduler"]["last_epoch"] == 2
    assert {"python", "numpy", "torch"} <= set(last["rng"])
    # best.pt is the epoch with the lowest validation MAE, loadable by the models' loader.
    from asgpose.models import load_checkpoint

    best_epoch = 1 + int(np.argmin([r["val"]["mae"] for r in lines]))
    model, best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["epoch"] == best_epoch and model.config["backbone"] == "tiny"
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == cfg


@pytest.mark.parametrize("workers", [0, pytest.param(2, marks=pytest.mark.slow)])
def test_resume_mid_epoch_is_bit_identical(data, tmp_path, workers):
    """A run killed after step 3 (last checkpoint at step 2, mid-epoch 1) and resumed ends with
    the same weights, optimizer state and log as a run that was never interrupted."""
    cfg = tiny_config(data / "train", data / "val", checkpoint_every_steps=2)
    cfg["data"]["num_workers"] = workers
    cfg["data"]["aug"] = {"noise_p": 1.0, "shift": 0.2}
    tr.train(cfg, tmp_path / "full", progress=False)

    tr.train(cfg, tmp_path / "cut", progress=False, stop_at_step=3)
    mid = torch.load(tmp_path / "cut" / "last.pt", map_location="cpu", weights_only=True)
    assert (mid["epoch"], mid["step_in_epoch"], mid["global_step"]) == (0, 2, 2)
    # Whatever the process did to the global RNGs after the checkpoint is undone on resume.
    random.random(), np.random.rand(), torch.rand(3)
    tr.train({}, tmp_path / "cut", resume=True, progress=False)

    a, b = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "cut" / "last.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    oa = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["optimizer"]["state"]
    ob = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["optimizer"]["state"]
    for k in oa:
        assert torch.equal(oa[k]["exp_avg_sq"], ob[k]["exp_avg_sq"])
    assert _log(tmp_path / "full") == _log(tmp_path / "cut")
    assert torch.equal(_weights(tmp_path / "full" / "best.pt")["head.weight"],
                       _weights(tmp_path / "cut" / "best.pt")["head.weight"])


def test_resume_at_epoch_boundary_with_augmentation_changes_nothing(data, tmp_path):
    cfg = tiny_config(data / "train", None, epochs=2)
    cfg["data"]["aug"] = {"shift": 0.2, "noise_p": 1.0}
    tr.train(cfg, tmp_path / "full", progress=False)
    cfg2 = json.loads(json.dumps(cfg))
    cfg2["train"]["epochs"] = 1
    tr.train(cfg2, tmp_path / "cut", progress=False)
    # Extending a finished run by one epoch.
    tr.train({}, tmp_path / "cut", resume=True, progress=False, resume_overrides=["epochs=2"])
    a, b = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "cut" / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not (tmp_path / "full" / "best.pt").exists()  # no validation set: no best.pt


def test_different_seed_gives_different_weights(data, tmp_path):
    cfg = tiny_config(data / "train", None, epochs=1)
    tr.train(cfg, tmp_path / "a", progress=False)
    cfg["seed"] = 4
    tr.train(cfg, tmp_path / "b", progress=False)
    a, b = _weights(tmp_path / "a" / "last.pt"), _weights(tmp_path / "b" / "last.pt")
    assert not torch.equal(a["head.weight"], b["head.weight"])


def test_epoch_seeded_items_depend_only_on_epoch_and_index():
    class Draw(torch.utils.data.Dataset):
        def __len__(self):
            return 4

        def __getitem__(self, i):
            return (random.random(), float(np.random.rand()), float(torch.rand(())))

    ds = sampling.EpochSeeded(Draw(), seed=1)
    before = (random.getstate(), np.random.get_state()[1].copy(), torch.get_rng_state())
    first = [ds[i] for i in range(4)]
    assert [ds[i] for i in reversed(range(4))] == first[::-1]
    assert random.getstate() == before[0]
    assert np.array_equal(np.random.get_state()[1], before[1])
    assert torch.equal(torch.get_rng_state(), before[2])
    ds.set_epoch(1)
    assert ds[0] != first[0]


def test_skip_sampler_resumes_the_order():
    base = DistributedSampler(range(10), num_replicas=1, rank=0, shuffle=True, seed=0)
    base.set_epoch(3)
    full = list(base)
    skip = sampling.SkipSampler(base, 4)
    assert list(skip) == full[4:] and len(skip) == 6


def test_overrides_and_config_errors(tmp_path):
    cfg = config.load_config(REPO / "configs" / "resnet18_224.yaml")
    assert cfg["train"]["epochs"] == 50 and cfg["train"]["lr"] == 1e-4
    assert cfg["train"]["batch_size"] == 64 and cfg["train"]["lr_gamma"] == 0.95
    assert cfg["model"]["input_size"] == 224 and cfg["model"]["backbone"] == "resnet18"
    c = config.apply_overrides(cfg, ["epochs=3", "model.backbone=tiny", "data.val=null"])
    assert (c["train"]["epochs"], c["model"]["backbone"], c["data"]["val"]) == (3, "tiny", None)
    assert cfg["train"]["epochs"] == 50  # the input is not modified
    with pytest.raises(config.ConfigError, match="no config key"):
        config.apply_overrides(cfg, ["nosuchkey=1"])
    with pytest.raises(config.ConfigError, match="KEY=VALUE"):
        config.apply_overrides(cfg, ["epochs"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("trian: {epochs: 2}\n")
    with pytest.raises(config.ConfigError, match="unknown section"):
        config.load_config(bad)
    with pytest.raises(config.ConfigError, match="not found"):
        config.load_config(tmp_path / "missing.yaml")
    c = config.apply_overrides(cfg, ["data.train=[{format: csv, root: /nonexistent/x}]"])
    with pytest.raises(config.ConfigError, match="data root not found"):
        config.validate_config(c)


def test_refuses_to_overwrite_a_run_and_resume_needs_a_checkpoint(data, tmp_path):
    cfg = tiny_config(data / "train", None, epochs=1)
    with pytest.raises(config.ConfigError, match="no checkpoint"):
        tr.train(cfg, tmp_path / "r", resume=True, progress=False)
    tr.train(cfg, tmp_path / "r", progress=False)
    with pytest.raises(config.ConfigError, match="already holds a run"):
        tr.train(cfg, tmp_path / "r", progress=False)


def test_cli_train_runs_and_bad_input_is_one_line(data, tmp_path):
    from typer.testing import CliRunner

    from asgpose.cli import app

    cfg = tiny_config(data / "train", data / "val", epochs=2)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg))
    runner = CliRunner()
    r = runner.invoke(app, ["train", "--config", str(tmp_path / "cfg.json"), "--out",
                            str(tmp_path / "o"), "--set", "epochs=1", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "done: 1 epochs, 3 steps" in r.stdout and (tmp_path / "o" / "best.pt").is_file()
    for args in (["--config", str(tmp_path / "nope.yaml")],
                 ["--config", str(tmp_path / "cfg.json"), "--set", "bogus=1"],
                 ["--config", str(tmp_path / "cfg.json"), "--out", str(tmp_path / "o")],
                 ["--out", str(tmp_path / "none"), "--resume"]):
        r = runner.invoke(app, ["train", *args, "--no-progress"])
        assert r.exit_code == 2 and isinstance(r.exception, SystemExit), (args, r.output)
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error: "), r.stderr


@pytest.mark.slow
def test_torchrun_two_processes_gloo(data, tmp_path):
    """DDP through torchrun on CPU (gloo): both ranks step in lockstep, rank 0 writes."""
    if shutil.which("torchrun", path=str(Path(sys.executable).parent)) is None:
        pytest.skip("torchrun not installed beside the interpreter")
    cfg = tiny_config(data / "train", None, epochs=1, batch_size=2)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg))
    torchrun = str(Path(sys.executable).parent / "torchrun")
    r = subprocess.run([torchrun, "--nproc_per_node=2", "--master_port=29533", "-m",
                        "asgpose.cli", "train", "--config", str(tmp_path / "cfg.json"),
                        "--out", str(tmp_path / "ddp"), "--no-progress"],
                       capture_output=True, text=True, cwd=REPO,
                       env={**__import__("os").environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    last = torch.load(tmp_path / "ddp" / "last.pt", weights_only=True)
    # 12 images over 2 ranks = 6 each, batch 2 -> 3 steps per epoch.
    assert (last["epoch"], last["global_step"]) == (1, 3)


def test_sigterm_checkpoints_the_step_in_flight_and_resume_is_exact(data, tmp_path,
                                                                     monkeypatch):
    import os
    import signal

    cfg = tiny_config(data / "train", None, epochs=2)
    tr.train(cfg, tmp_path / "full", progress=False)

    build = tr.build_train_dataset

    class KillAt(torch.utils.data.Dataset):
        """Sends SIGTERM to this process while loading the 5th sample of epoch 2."""

        def __init__(self, ds):
            self.ds, self.seen = ds, 0

        def set_epoch(self, e):
            self.epoch = e
            self.ds.set_epoch(e)

        def __len__(self):
            return len(self.ds)

        def __getitem__(self, i):
            if self.epoch == 1:
                self.seen += 1
                if self.seen == 5:
                    os.kill(os.getpid(), signal.SIGTERM)
            return self.ds[i]

    monkeypatch.setattr(tr, "build_train_dataset", lambda c, r=None: KillAt(build(c, r)))
    with pytest.raises(tr.TrainingInterrupted, match="signal 15 at epoch 2 step 2"):
        tr.train(cfg, tmp_path / "cut", progress=False)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handler restored
    monkeypatch.setattr(tr, "build_train_dataset", build)
    mid = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)
    assert (mid["epoch"], mid["step_in_epoch"], mid["global_step"]) == (1, 2, 5)
    tr.train({}, tmp_path / "cut", resume=True, progress=False)
    a, b = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "cut" / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_bf16_autocast_and_channels_last_on_cpu(data, tmp_path):
    cfg = tiny_config(data / "train", data / "val", epochs=1, amp=True, channels_last=True)
    state = tr.train(cfg, tmp_path / "amp", progress=False)
    rec = state["history"][0]
    assert np.isfinite(rec["loss"]) and np.isfinite(rec["val"]["mae"])
    w = _weights(tmp_path / "amp" / "last.pt")
    assert all(v.dtype != torch.bfloat16 for v in w.values())  # weights stay float32


def test_monitor_sources_are_logged_and_select_picks_best(data, tmp_path):
    from _asgdata import write_yaw_dataset

    from asgpose.models import load_checkpoint

    write_yaw_dataset(tmp_path / "yaw", [-40.0, -5.0, 10.0, 60.0, 20.0])
    cfg = tiny_config(data / "train", data / "val", epochs=3)
    cfg["data"]["monitor"] = [{"format": "aflw-yaw", "root": str(tmp_path / "yaw"),
                               "name": "real", "limit": 4},
                              {"format": "csv", "root": str(data / "train"), "name": "tr"}]
    cfg["data"]["select"] = "real.yaw"
    tr.train(cfg, tmp_path / "run", progress=False)
    lines = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    for r in lines:
        assert r["real"]["n"] == 4 and r["real"]["mae"] is None  # yaw-only, limited to 4
        assert r["tr"]["n"] == 12 and r["val"]["n"] == 8
    best_epoch = 1 + int(np.argmin([r["real"]["yaw"] for r in lines]))
    _, best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["best"] == {"metric": "yaw", "value": pytest.approx(lines[best_epoch - 1]
                                                                     ["real"]["yaw"]),
                            "epoch": best_epoch, "source": "real"}
    assert best["real"]["yaw"] == pytest.approx(lines[best_epoch - 1]["real"]["yaw"])


def test_default_select_is_val_mae_and_bad_monitor_configs_are_errors(data, tmp_path):
    cfg = tiny_config(data / "train", data / "val", epochs=1)
    assert config.select_spec(cfg) == ("val", None)
    assert config.select_spec(tiny_config(data / "train", None)) == (None, None)
    good = {"format": "csv", "root": str(data / "val"), "name": "m"}
    for monitor, select, match in (
            ([good, good], "auto", "used twice"),
            ([{**good, "name": "val"}], "auto", "reserved"),
            ([{**good, "name": "a.b"}], "auto", "has a dot"),
            ([{"format": "csv", "root": str(data / "val")}], "auto", "format, root, name"),
            ([{**good, "root": str(tmp_path / "none")}], "auto", "data root not found"),
            ([{**good, "limit": 0}], "auto", "limit"),
            ([good], "other.mae", "no validation source named 'other'"),
            ([good], "mae", "SOURCE.METRIC")):
        c = json.loads(json.dumps(cfg))
        c["data"]["monitor"], c["data"]["select"] = monitor, select
        with pytest.raises(config.ConfigError, match=match):
            config.validate_config(c)
    c = json.loads(json.dumps(tiny_config(data / "train", None)))
    c["data"]["select"] = "val.mae"
    with pytest.raises(config.ConfigError, match="needs data.val"):
        config.validate_config(c)


def test_epoch_samples_slices_one_pass_per_k_epochs(data, tmp_path, monkeypatch):
    """12 images, batch 4, epoch_samples 4: 3 epochs of 1 step cover each pass exactly once."""
    seen: list[int] = []
    build = tr.build_train_dataset

    class Spy(torch.utils.data.Dataset):
        def __init__(self, ds):
            self.ds = ds

        def set_epoch(self, e):
            self.ds.set_epoch(e)

        def __len__(self):
            return len(self.ds)

        def __getitem__(self, i):
            seen.append(int(i))
            return self.ds[i]

    monkeypatch.setattr(tr, "build_train_dataset", lambda c, r=None: Spy(build(c, r)))
    cfg = tiny_config(data / "train", None, epochs=6, epoch_samples=4)
    state = tr.train(cfg, tmp_path / "run", progress=False)
    assert (state["epoch"], state["global_step"]) == (6, 6)
    assert sorted(seen[:12]) == list(range(12)) and sorted(seen[12:]) == list(range(12))
    assert seen[:12] != seen[12:]  # each pass has its own order
    assert sampling.SkipSampler(range(10), 2, 5).__len__() == 3
    assert list(sampling.SkipSampler(range(10), 2, 5)) == [2, 3, 4]
    with pytest.raises(config.ConfigError, match="epoch_samples"):
        config.validate_config(tiny_config(data / "train", None, epoch_samples=2))


def test_cosine_factor_warms_up_then_ends_at_the_floor():
    f = [tr.cosine_factor(i, 10, 2, 0.1) for i in range(10)]
    assert f[0] == pytest.approx(0.5) and f[1] == pytest.approx(1.0)
    assert f[2] == pytest.approx(1.0) and f[-1] == pytest.approx(0.1)
    assert all(a >= b for a, b in zip(f[1:], f[2:], strict=False))  # monotone after warm-up
    assert tr.cosine_factor(5, 10, 0, 0.0) == pytest.approx(0.5 * (1 + np.cos(np.pi * 5 / 9)))


def test_adamw_cosine_logs_its_lr_and_resume_is_bit_identical(data, tmp_path):
    cfg = tiny_config(data / "train", data / "val", checkpoint_every_steps=2, epochs=2,
                      optimizer="adamw", weight_decay=0.05, schedule="cosine", warmup_steps=2,
                      lr_min_ratio=0.1)
    tr.train(cfg, tmp_path / "full", progress=False)
    lines = [json.loads(s) for s in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    # 3 steps per epoch, 6 in all: the lr logged at an epoch's end is that of its last step.
    assert [r["lr"] for r in lines] == pytest.approx(
        [1e-3 * tr.cosine_factor(i, 6, 2, 0.1) for i in (2, 5)])
    assert lines[-1]["lr"] == pytest.approx(1e-4)
    opt = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["optimizer"]
    assert opt["param_groups"][0]["weight_decay"] == 0.05
    # Killed after step 4 (checkpoint at step 4, mid-epoch 2) and resumed.
    tr.train(cfg, tmp_path / "cut", progress=False, stop_at_step=4)
    tr.train({}, tmp_path / "cut", resume=True, progress=False)
    a, b = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "cut" / "last.pt")
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert _log(tmp_path / "full") == _log(tmp_path / "cut")


@pytest.mark.parametrize("key,value", [("optimizer", "sgd"), ("schedule", "step"),
                                       ("warmup_steps", -1), ("lr_min_ratio", 2.0)])
def test_bad_optimizer_and_schedule_settings_are_config_errors(data, key, value, tmp_path):
    cfg = tiny_config(data / "train", None, **{key: value})
    with pytest.raises(config.ConfigError, match=f"train.{key}"):
        tr.train(cfg, tmp_path / "run", progress=False)


def test_a_checkpoint_from_before_the_schedule_keys_resumes_as_adam_exponential(data, tmp_path):
    cfg = tiny_config(data / "train", None, epochs=1)
    tr.train(cfg, tmp_path / "run", progress=False)
    p = tmp_path / "run" / "last.pt"
    ckpt = torch.load(p, weights_only=True)
    for k in ("optimizer", "schedule", "warmup_steps", "lr_min_ratio"):
        del ckpt["train_config"]["train"][k]
    torch.save(ckpt, p)
    tr.train({}, tmp_path / "run", resume=True, progress=False, resume_overrides=["epochs=2"])
    lines = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["lr"] for r in lines] == pytest.approx([1e-3, 0.95e-3])


def test_weight_ema_is_the_running_average():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    ema = WeightEma(net, decay=0.5)
    w0 = net[0].weight.detach().clone()
    seen = [w0]
    for _ in range(4):
        with torch.no_grad():
            net[0].weight.add_(1.0)
        net[1].num_batches_tracked += 7
        ema.update(net)
        seen.append(net[0].weight.detach().clone())
    # Warm-up: d = (1 + n) / (10 + n) = 0.1, 0.18, 0.25, 0.31 for these first four updates.
    expect = w0
    for n, w in enumerate(seen[1:]):
        d = min(0.5, (1.0 + n) / (10.0 + n))
        expect = d * expect + (1 - d) * w
    torch.testing.assert_close(ema.module[0].weight, expect)
    assert int(ema.module[1].num_batches_tracked) == 28  # integer buffers are copied
    assert not any(p.requires_grad for p in ema.module.parameters())
    again = WeightEma(net, decay=0.5)
    again.load_state_dict(ema.state_dict())
    assert again.updates == 4
    torch.testing.assert_close(again.module[0].weight, ema.module[0].weight)


def test_ema_run_saves_the_average_as_best_and_resumes_exactly(data, tmp_path):
    cfg = tiny_config(data / "train", data / "val", checkpoint_every_steps=2, epochs=1,
                      ema_decay=0.9)
    tr.train(cfg, tmp_path / "full", progress=False)
    last = torch.load(tmp_path / "full" / "last.pt", map_location="cpu", weights_only=True)
    assert last["ema"]["updates"] == 3
    avg, raw, best = last["ema"]["state_dict"], last["state_dict"], \
        _weights(tmp_path / "full" / "best.pt")
    # One epoch: best.pt is that epoch, and it holds the average, not the raw weights.
    assert all(torch.equal(best[k], avg[k]) for k in avg)
    assert not torch.equal(avg["head.weight"], raw["head.weight"])
    # Killed after step 3 (checkpoint at step 2) and resumed: the average is the same.
    tr.train(cfg, tmp_path / "cut", progress=False, stop_at_step=3)
    tr.train({}, tmp_path / "cut", resume=True, progress=False)
    cut = torch.load(tmp_path / "cut" / "last.pt", map_location="cpu", weights_only=True)
    assert all(torch.equal(cut["ema"]["state_dict"][k], avg[k]) for k in avg)
    assert _log(tmp_path / "full") == _log(tmp_path / "cut")
    with pytest.raises(config.ConfigError, match="train.ema_decay"):
        tr.train(tiny_config(data / "train", None, ema_decay=1.0), tmp_path / "bad",
                 progress=False)
