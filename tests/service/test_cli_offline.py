"""``magbias simulate`` and ``magbias estimate`` through the real console entry point."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib_core import iso_to_unix, true_bias_at


def _magbias(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
        check=False,
    )


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    p = _magbias(
        "simulate",
        "--out",
        str(out),
        "--hours",
        "24",
        "--step",
        "20",
        "--modes",
        "earth",
        "--bias",
        "900,-700,500",
        "--pass-hours",
        "8",
        "--quaternions",
    )
    assert p.returncode == 0, p.stderr
    return out


def test_simulate_writes_passes_tle_and_truth(sim_dir: Path) -> None:
    truth = json.loads((sim_dir / "truth.json").read_text())
    assert truth["bias_nT"] == [900.0, -700.0, 500.0]
    assert truth["files"] == ["pass_000.csv", "pass_001.csv", "pass_002.csv"]
    header = (sim_dir / truth["files"][0]).read_text().splitlines()[0].split(",")
    assert {"time", "bx", "by", "bz", "mode", "qw", "qx", "qy", "qz", "mtq"} <= set(header)
    lines = (sim_dir / "tle.txt").read_text().split("\n")
    assert lines[0].startswith("1 ") and lines[1].startswith("2 ")


def test_estimate_json_last_line(sim_dir: Path) -> None:
    truth = json.loads((sim_dir / "truth.json").read_text())
    cfg = sim_dir / "sc.json"
    cfg.write_text(json.dumps({"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}))
    passes = [str(sim_dir / f) for f in truth["files"]]
    p = _magbias(
        "estimate",
        *passes,
        "--tle",
        str(sim_dir / "tle.txt"),
        "--method",
        "orbit_geometry",
        "--config",
        str(cfg),
        "--json",
    )
    assert p.returncode == 0, p.stderr
    assert "running orbit_geometry" in p.stderr  # progress output on stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["method"] == "orbit_geometry"
    assert all(res["valid_axes"])
    want = true_bias_at(truth, iso_to_unix(res["epoch"]))
    np.testing.assert_allclose(res["bias_nT"], want, atol=15.0)


def test_estimate_reports_bad_input_clearly(sim_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("time,bx,by,bz,mode\n2026-03-20T00:00:00Z,1,2,x,earth\n")
    p = _magbias("estimate", str(bad), "--tle", str(sim_dir / "tle.txt"), "--json")
    assert p.returncode == 2
    assert "bz" in p.stderr and "row 1" in p.stderr
    badtle = tmp_path / "tle.txt"
    badtle.write_text("1 25544U garbage\n")
    p = _magbias("estimate", str(bad), "--tle", str(badtle))
    assert p.returncode == 2 and "TLE" in p.stderr


def test_simulate_full_model_flags_and_estimate_prints_the_terms(tmp_path: Path) -> None:
    out = tmp_path / "full"
    p = _magbias(
        "simulate", "--out", str(out), "--hours", "24", "--step", "10", "--quaternions",
        "--drift2", "2,-2,1", "--temperature-amplitude", "12", "--temperature-coeff", "5,-5,5",
        "--battery-current", "2", "--battery-coeff", "20,-15,10", "--time-shift", "0.3",
        "--scale", "0.01,-0.005,0.008",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    truth = json.loads((out / "truth.json").read_text())
    assert truth["drift2_nT_per_day2"] == [2.0, -2.0, 1.0] and truth["time_shift_s"] == 0.3
    assert truth["regressors"]["temperature"]["coefficients_nT_per_unit"] == [5.0, -5.0, 5.0]
    assert truth["regressors"]["hk_battery_A"]["coefficients_nT_per_unit"] == [20.0, -15.0, 10.0]
    header = (out / "pass.csv").read_text().split("\n", 1)[0].split(",")
    assert {"temperature", "hk_battery_A"} <= set(header)
    cfg = tmp_path / "cfg.json"
    est = {"regressors": ["temperature", "hk_battery_A"], "poly_degree": "auto"}
    est["attitude_ls"] = {"full": True, "time_shift": True}
    cfg.write_text(json.dumps({"estimation": est}))
    p = _magbias(
        "estimate", str(out / "pass.csv"), "--tle", str(out / "tle.txt"), "--method",
        "attitude_ls", "--config", str(cfg), "--json", "--quiet",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    text = p.stdout
    assert "drift degree     " in text and "auto (Wald F-test" in text
    assert "K temperature" in text and "K hk_battery_A" in text
    assert "D x" in text and "time shift" in text
    res = json.loads(text.strip().splitlines()[-1])
    assert abs(res["time_shift_s"]["value"] - 0.3) <= 3 * res["time_shift_s"]["sigma"]
    k = res["regressors"]["temperature"]
    err = np.array(k["coefficients"]) - [5.0, -5.0, 5.0]
    assert np.all(np.abs(err) <= 3.0 * np.array(k["sigma"])), k  # one day, every term: honest
