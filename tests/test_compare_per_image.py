"""scripts/compare_per_image.py: paired yaw-error differences on known data."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import REPO, load_script

cmp = load_script(REPO / "scripts" / "compare_per_image.py")


def _write(path, names, true, err) -> None:
    lines = ["name,pred_pitch,pred_yaw,pred_roll,true_yaw,err_yaw,confidence"]
    lines += [f"{n},0,0,0,{t},{e},0.9" for n, t, e in zip(names, true, err, strict=True)]
    path.write_text("\n".join(lines) + "\n")


def test_a_constant_gain_is_found_exactly_whatever_the_row_order(tmp_path):
    rng = np.random.default_rng(0)
    names = [f"im{i}.jpg" for i in range(300)]
    true = rng.uniform(-95, 95, 300)
    err = rng.uniform(1, 20, 300)  # above the gain: the file holds signed errors, abs()ed
    _write(tmp_path / "a.csv", names, true, err)
    order = rng.permutation(300)  # B lists the same faces in another order
    _write(tmp_path / "b.csv", [names[i] for i in order], true[order], err[order] - 0.5)
    res = cmp.compare(cmp.read_errors(tmp_path / "a.csv"), cmp.read_errors(tmp_path / "b.csv"))
    assert res["all"]["mean"] == pytest.approx(-0.5)
    assert res["all"]["se"] < 1e-9 and res["all"]["ci"] == pytest.approx((-0.5, -0.5))
    assert sum(res[k]["n"] for k in ("0-30", "30-60", "60-99")) == 300


def test_noise_alone_gives_an_interval_around_zero(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 20, 4000)
    b = a + rng.normal(0, 1.0, 4000)
    r = cmp.paired(a, b, boot=1000)
    assert r["ci"][0] < 0 < r["ci"][1]
    assert r["se"] == pytest.approx(1.0 / np.sqrt(4000), rel=0.15)


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "x.csv").write_text("name,foo\na,1\n")
    assert cmp.main([str(tmp_path / "x.csv"), str(tmp_path / "x.csv")]) == 2
    assert cmp.main([str(tmp_path / "none.csv"), str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err)
