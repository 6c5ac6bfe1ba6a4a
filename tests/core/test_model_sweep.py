"""A reduced run (8 seeded runs of 1-3 days) of bench/model_sweep.py, the honesty sweep of the
full sensor model: every valid bias, K coefficient and dt within 3 sigma + its floor. One day
does not determine the full model (p ~ 20 unknowns, about 15 orbit batches): those runs report
it invalid, so the check also asks that most runs determined something (not a vacuous pass)."""

from __future__ import annotations

import importlib.util
import sys
from types import ModuleType

import numpy as np

from tests.helpers import ROOT

BENCH = ROOT / "bench" / "model_sweep.py"


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("model_sweep", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["model_sweep"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_reduced_sweep_is_honest() -> None:
    ms = _bench()
    s = ms.sweep(8, seed=101, methods=("attitude_ls", "twostep"))
    assert s.runs == 8
    assert s.dishonest == {"bias": 0, "K": 0, "dt": 0}, "\n".join(s.lines)
    # not a vacuous pass: every run of two or more days determines the bias on every axis
    multi = [r for r in s.detail if r["days"] >= 2]
    assert multi and all(r["valid_axes"] == 3 for r in multi), s.lines
    assert s.checked["K"] >= len(multi), s.lines
    assert all(np.isfinite(v) for v in s.excess.values())


def test_a_draw_mixes_every_term() -> None:
    d = _bench().draw(7)
    spec = d.spec
    assert 1 <= d.days <= 3 and d.schedule in ("earth", "sun", "mixed")
    assert np.all(np.asarray(spec.drift_nT_per_day) != 0)
    assert np.all(np.asarray(spec.drift2_nT_per_day2) != 0)
    assert spec.temperature_amplitude_K > 0 and spec.battery_current_amplitude_A > 0
    assert np.count_nonzero(np.asarray(spec.scale)) == 9 and spec.time_shift_s != 0
