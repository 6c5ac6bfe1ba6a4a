"""``magbias estimate --oem FILE``: an OEM of the TLE's own SGP4 states estimates like the TLE,
with or without the TLE; a malformed OEM is a clear error naming its line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib_core import oem_from_teme, parse_tle_text, propagate, write_oem_kvn


def _magbias(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim_oem")
    p = _magbias("simulate", "--out", str(out), "--hours", "12", "--step", "30")
    assert p.returncode == 0, p.stderr
    (tle,) = parse_tle_text((out / "tle.txt").read_text())
    t = tle.epoch_unix + np.arange(-3600.0, 14 * 3600.0, 60.0)
    r, v, _ = propagate([tle], t)
    oem = oem_from_teme(t, r, v, object_name="SIM", object_id="2026-001A", ref_frame="GCRF")
    (out / "orbit.oem").write_text(write_oem_kvn(oem))
    return out


def _estimate(sim_dir: Path, *orbit: str) -> dict[str, object]:
    truth = json.loads((sim_dir / "truth.json").read_text())
    passes = [str(sim_dir / f) for f in truth["files"]]
    p = _magbias("estimate", *passes, *orbit, "--method", "twostep", "--json")
    assert p.returncode == 0, p.stderr
    out: dict[str, object] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def test_oem_estimates_like_the_tle(sim_dir: Path) -> None:
    ref = _estimate(sim_dir, "--tle", str(sim_dir / "tle.txt"))
    got = _estimate(sim_dir, "--oem", str(sim_dir / "orbit.oem"))
    assert got["valid_axes"] == ref["valid_axes"] == [True, True, True]
    sigma = np.asarray(ref["sigma_nT"])
    diff = np.abs(np.asarray(got["bias_nT"]) - np.asarray(ref["bias_nT"]))
    assert (diff < 0.01 * sigma).all(), diff
    assert [s["source"] for s in got["ephemeris_sources"]] == ["oem:orbit.oem"]  # type: ignore[attr-defined,index]
    assert ref["ephemeris_sources"][0]["source"].startswith("tle:")  # type: ignore[index]


def test_bad_oem_file_is_a_clear_error(sim_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.oem"
    text = (sim_dir / "orbit.oem").read_text().replace("REF_FRAME = GCRF", "REF_FRAME = MOD")
    bad.write_text(text)
    truth = json.loads((sim_dir / "truth.json").read_text())
    p = _magbias("estimate", str(sim_dir / truth["files"][0]), "--oem", str(bad))
    line = text.splitlines().index("REF_FRAME = MOD") + 1
    assert p.returncode == 2 and f"OEM line {line}: REF_FRAME 'MOD'" in p.stderr, p.stderr
    p = _magbias("estimate", str(sim_dir / truth["files"][0]))
    assert p.returncode == 2 and "--tle FILE or --oem FILE" in p.stderr
