"""``magbias estimate --tle`` reads an OMM file (JSON, KVN) as it reads the TLE it came from."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sgp4 import exporter

from calib_core import parse_tle_text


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
    out = tmp_path_factory.mktemp("sim_omm")
    p = _magbias("simulate", "--out", str(out), "--hours", "12", "--step", "30")
    assert p.returncode == 0, p.stderr
    (tle,) = parse_tle_text((out / "tle.txt").read_text())
    # sgp4's own OMM writer, independent of the reader under test
    tle.satrec.intldesg = "26001A"  # the simulator leaves the launch designator blank
    fields = exporter.export_omm(tle.satrec, "SIMSAT")
    (out / "orbit.json").write_text(json.dumps([fields]))
    (out / "orbit.kvn").write_text(
        "CCSDS_OMM_VERS = 2.0\n" + "".join(f"{k} = {v}\n" for k, v in fields.items())
    )
    return out


def _estimate(sim_dir: Path, orbit: str) -> dict[str, object]:
    truth = json.loads((sim_dir / "truth.json").read_text())
    passes = [str(sim_dir / f) for f in truth["files"]]
    p = _magbias("estimate", *passes, "--tle", str(sim_dir / orbit), "--json")
    assert p.returncode == 0, p.stderr
    out: dict[str, object] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def test_omm_files_estimate_like_the_tle(sim_dir: Path) -> None:
    ref = _estimate(sim_dir, "tle.txt")
    for orbit in ("orbit.json", "orbit.kvn"):
        got = _estimate(sim_dir, orbit)
        assert got["valid_axes"] == ref["valid_axes"]
        # the same elements: the estimates agree far inside their sigma (sub-millimetre orbits)
        np.testing.assert_allclose(got["bias_nT"], ref["bias_nT"], atol=1e-3)  # type: ignore[arg-type]


def test_bad_omm_file_is_a_clear_error(sim_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.kvn"
    bad.write_text("CCSDS_OMM_VERS = 2.0\nMEAN_MOTION = fast\n")
    truth = json.loads((sim_dir / "truth.json").read_text())
    p = _magbias("estimate", str(sim_dir / truth["files"][0]), "--tle", str(bad))
    assert p.returncode == 2 and "OMM field" in p.stderr
