"""``magbias estimate --kp FILE --dst FILE``: quiet-time selection offline, on a simulated storm
day (the CLI in-process; the same day as tests/service/test_api_indices.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.telemetry_io import write_pass_csv
from calib_core import (
    SimulationSpec,
    iso_to_unix,
    schedule_for,
    simulate,
    storm_indices,
    unix_to_iso,
)

START = iso_to_unix("2026-03-20T00:00:00Z")


def _index_csv(t: np.ndarray, v: np.ndarray) -> str:
    rows = "".join(f"{unix_to_iso(float(a))},{b:.3f}\n" for a, b in zip(t, v, strict=True))
    return "time,value\n" + rows


def test_estimate_with_kp_and_dst_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = SimulationSpec(
        start_unix=START,
        hours=24.0,
        step_s=30.0,
        schedule=schedule_for("mixed"),
        seed=2,
        storm_nT=300.0,
        storm_start_h=6.0,
        storm_hours=9.0,
    )
    sim = simulate(spec)
    (tk, kp), (td, dst) = storm_indices(spec)
    (tmp_path / "pass.csv").write_bytes(write_pass_csv(sim.telemetry))
    (tmp_path / "tle.txt").write_text(f"{sim.tle.line1}\n{sim.tle.line2}\n")
    (tmp_path / "kp.csv").write_text(_index_csv(tk, kp))
    (tmp_path / "dst.csv").write_text(_index_csv(td, dst))
    sel = {"kp_max": 2.0, "dst_abs_max_nT": 30.0, "exclude_abs_mlat_above_deg": 60.0}
    (tmp_path / "sc.json").write_text(json.dumps({"estimation": {"selection": sel}}))
    base = [
        "estimate",
        str(tmp_path / "pass.csv"),
        "--tle",
        str(tmp_path / "tle.txt"),
        "--method",
        "twostep",
    ]
    base += ["--config", str(tmp_path / "sc.json"), "--quiet", "--json"]
    assert main([*base, "--kp", str(tmp_path / "kp.csv"), "--dst", str(tmp_path / "dst.csv")]) == 0
    out = capsys.readouterr().out
    res = json.loads(out.strip().splitlines()[-1])
    assert "excluded 2026-03-20T06:00:00.000Z .. 2026-03-20T14:59:30.000Z" in out
    s = res["selection"]
    assert s["dst_abs_max_nT"]["applied"] and s["kp_max"]["applied"]
    assert s["exclude_abs_mlat_above_deg"]["latitude"].startswith("dipole")
    assert s["exclude_abs_mlat_above_deg"]["samples_removed"] > 0
    err = np.linalg.norm(np.asarray(res["bias_nT"]) - sim.bias_true_nT[-1])
    assert err < 8.0
    # without --dst the Dst rule is reported not applied anywhere (and removes nothing)
    assert main([*base, "--kp", str(tmp_path / "kp.csv")]) == 0
    out = capsys.readouterr().out
    res = json.loads(out.strip().splitlines()[-1])
    dst_rule = res["selection"]["dst_abs_max_nT"]
    assert dst_rule["applied"] is False and dst_rule["samples_removed"] == 0
    assert dst_rule["samples_not_covered"] == len(sim.telemetry)
    assert "NOT applied" in out
    # a bad index file: exit 2, the message names the file, row and field
    (tmp_path / "bad.csv").write_text("time,value\n2026-03-20T00:00:00Z,lots\n")
    assert main([*base, "--kp", str(tmp_path / "bad.csv")]) == 2
    assert "bad.csv: row 1, field 'value'" in capsys.readouterr().err
