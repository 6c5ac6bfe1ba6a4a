"""``magbias estimate`` and ``magbias simulate``: offline tools, no database."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from app.errors import InvalidInputError
from app.services.indices import parse_upload
from app.spacecraft_config import SpacecraftConfig
from calib_core import (
    Comparison,
    EstimateResult,
    GeomagneticIndices,
    IndexSeries,
    OemError,
    Telemetry,
    Tle,
    TleError,
    estimate,
    estimate_all,
    iso_to_unix,
    parse_oem,
    parse_orbit_text,
    unix_to_iso,
)


class _Progress:
    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.t0 = time.monotonic()

    def __call__(self, msg: str) -> None:
        if not self.quiet:
            print(f"[{time.monotonic() - self.t0:6.1f} s] {msg}", file=sys.stderr, flush=True)


def _fail(msg: str, code: int = 2) -> int:
    print(f"magbias: error: {msg}", file=sys.stderr)
    return code


def _read_passes(paths: list[str], sensor_range_nT: float, say: _Progress) -> Telemetry:
    from app.telemetry_io import PassValidationError, parse_pass

    parts: list[Telemetry] = []
    for i, p in enumerate(paths, 1):
        body = Path(p).read_bytes()
        ctype = "application/json" if p.lower().endswith(".json") else "text/csv"
        try:
            tm = parse_pass(body, ctype, sensor_range_nT=sensor_range_nT)
        except PassValidationError as exc:
            raise ValueError(f"{p}: {exc}") from exc
        say(f"read {p} ({len(tm)} samples) [{i}/{len(paths)}]")
        parts.append(tm)
    try:
        return Telemetry.concatenate(parts)
    except ValueError as exc:
        raise ValueError(f"the passes cannot be combined: {exc}") from exc


def _load_config(path: str | None) -> SpacecraftConfig:
    if path is None:
        return SpacecraftConfig()
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"config {path}: {exc}") from exc
    if isinstance(data, dict) and "config" in data and "estimation" not in data:
        data = data["config"]  # accept a whole spacecraft object too
    try:
        return SpacecraftConfig.model_validate(data)
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise ValueError(f"config {path}: {errs}") from exc


def _fmt(x: float | None, valid: bool = True) -> str:
    if x is None or not np.isfinite(x):
        return "       -"
    s = f"{x:9.1f}"
    return s if valid else f"({s.strip()})".rjust(9)


def _print_result(res: EstimateResult) -> None:
    d = res.to_dict()
    print(f"method           {d['method']}")
    print(f"data used        {d['valid_from']} .. {d['valid_to']} (epoch {d['epoch']})")
    print(
        f"samples          {d['samples_used']} used, {d['samples_rejected']} rejected, "
        f"{d['samples_total']} total; {d['windows']} windows"
    )
    print("axis       bias_nT  sigma_nT  geo_res_nT  valid")
    geo = d["geometric_residual_nT"] or [None, None, None]
    for i, ax in enumerate("xyz"):
        v = d["valid_axes"][i]
        print(
            f"{ax:4s} {_fmt(d['bias_nT'][i], v)} {_fmt(d['sigma_nT'][i])}"
            f"   {_fmt(geo[i])}    {'yes' if v else 'NO'}"
        )
    if d["per_mode"]:
        for mode, mb in d["per_mode"].items():
            vals = ", ".join(
                f"{ax}={_fmt(b, v).strip()}±{_fmt(s).strip()}"
                for ax, b, s, v in zip(
                    "xyz", mb["bias_nT"], mb["sigma_nT"], mb["valid_axes"], strict=True
                )
            )
            print(f"  mode {mode}: {vals}")
    _print_model(d)
    if d["residual_rms_nT"] is not None:
        print(f"residual RMS vs IGRF-14 after correction: {d['residual_rms_nT']:.1f} nT")
    if not any(d["valid_axes"]):
        reason = d.get("diagnostics", {}).get("reason")
        print("no axis is determined by these data" + (f": {reason}" if reason else ""))
    for span in d.get("ephemeris_sources") or []:
        print(f"ephemeris {span['source']}: {span['from']} .. {span['to']}")
    print("(values in parentheses are invalid axes: information only, never applied)")


def _pm(x: float, s: float, valid: bool, fmt: str = ".3g") -> str:
    cell = f"{x:{fmt}}±{s:{fmt}}"
    return cell if valid else f"({cell})"


def _print_model(d: dict[str, Any]) -> None:
    """The full sensor model's terms: drift degree, K, D, dt (parentheses: invalid)."""
    poly = d.get("poly") or {}
    sel = poly.get("degree_selection")
    how = f"auto ({sel.get('test', 'test')})" if sel else "configured"
    print(f"drift degree     {poly.get('degree', 0)} ({how})")
    for name, k in (d.get("regressors") or {}).items():
        cells = "  ".join(
            f"{ax}={_pm(c, s, v)}"
            for ax, c, s, v in zip("xyz", k["coefficients"], k["sigma"], k["valid"], strict=True)
        )
        print(f"K {name:14s} {cells} nT/unit, h_ref {k['reference']:.4g}")
        if k.get("reason"):
            print(f"  {name}: {k['reason']}")
    if d.get("regressors") is None and d.get("config", {}).get("regressors"):
        note = (d.get("diagnostics") or {}).get("regressors") or {}
        print(f"K                not estimated by {d['method']}: {note.get('reason', '')}")
    sc = d.get("scale")
    if sc:
        for i, ax in enumerate("xyz"):
            row = "  ".join(
                _pm(sc["matrix"][i][j], sc["sigma"][i][j], sc["valid"][i][j], ".2e")
                for j in range(3)
            )
            print(f"{'D' if i == 0 else ' '} {ax}              {row}")
    ts = d.get("time_shift_s")
    if ts:
        print(f"time shift       {_pm(ts['value'], ts['sigma'], ts['valid'])} s")


def _print_comparison(cmp: Comparison) -> None:
    names = list(cmp.results)
    print("method           " + "".join(f"{ax:>22s}" for ax in ("x", "y", "z")))
    for m in names:
        r = cmp.results[m]
        cells = []
        for i in range(3):
            b, s, v = r.bias_nT[i], r.sigma_nT[i], r.valid_axes[i]
            cell = f"{b:9.1f} ± {s:6.1f}" if v else "invalid".rjust(18)
            cells.append(f"{cell:>22s}")
        print(f"{m:16s} " + "".join(cells))
    for d in cmp.differences():
        ds = "  ".join("-" if x is None else f"{x:+.1f}σ" for x in d["difference_sigma"])
        print(f"{d['b']} - {d['a']}: {ds}")
    for m, why in cmp.skipped.items():
        print(f"{m}: skipped ({why})")


def _read_indices(args: argparse.Namespace, say: _Progress) -> GeomagneticIndices | None:
    """The --kp and --dst files (None when neither is given)."""
    series: dict[str, IndexSeries | None] = {"kp": None, "dst": None}
    for kind in series:
        path = getattr(args, kind, None)
        if path is None:
            continue
        try:
            parsed = parse_upload(kind, Path(path).read_bytes())
        except InvalidInputError as exc:
            raise ValueError(f"{path}: {exc.detail}") from None
        series[kind] = IndexSeries.of(kind, parsed.time_unix, parsed.value)
        say(f"{len(parsed.time_unix)} {kind} value(s) from {path}")
    if series["kp"] is None and series["dst"] is None:
        return None
    return GeomagneticIndices(kp=series["kp"], dst=series["dst"])


def _print_selection(selection: dict[str, Any] | None) -> None:
    for rule, rep in (selection or {}).items():
        where = "" if rep["applied"] else f", NOT applied on {rep['samples_not_covered']} samples"
        print(f"selection {rule} = {rep['threshold']:g}: {rep['samples_removed']} removed{where}")
        for span in rep["removed_spans"]:
            print(f"  excluded {span['from']} .. {span['to']} ({span['samples']} samples)")
        for span in rep["not_applied"]:
            print(f"  not covered {span['from']} .. {span['to']} ({span['samples']} samples)")


def estimate_command(args: argparse.Namespace) -> int:
    say = _Progress(args.quiet)
    try:
        cfg_model = _load_config(args.config)
        method = args.method or cfg_model.estimation.method
        oem_files = list(args.oem or [])
        if not args.tle and not oem_files:
            return _fail("give --tle FILE or --oem FILE (or both)")
        tles: list[Tle] = []
        if args.tle:
            try:
                tles = parse_orbit_text(Path(args.tle).read_text())
            except OSError as exc:
                return _fail(f"cannot read TLE file: {exc}")
            say(f"{len(tles)} element set(s) from {args.tle}")
        try:
            oems = [parse_oem(Path(f).read_text(), source=f"oem:{Path(f).name}") for f in oem_files]
        except OSError as exc:
            return _fail(f"cannot read OEM file: {exc}")
        for f, oem in zip(oem_files, oems, strict=True):
            say(f"ephemeris {unix_to_iso(oem.start_unix)} .. {unix_to_iso(oem.end_unix)} from {f}")
        tm = _read_passes(list(args.passes), cfg_model.sensor_range_nT, say)
        cfg = cfg_model.to_estimation_config()
        indices = _read_indices(args, say)
        if method == "all":
            cmp = estimate_all(tm, tles, cfg, progress=say, indices=indices, oems=oems)
            say("done")
            _print_comparison(cmp)
            out: dict[str, Any] = cmp.to_dict()
        else:
            res = estimate(tm, tles, cfg, method=method, progress=say, indices=indices, oems=oems)
            say("done")
            _print_result(res)
            _print_selection(res.selection)
            out = res.to_dict()
    except (ValueError, TleError, OemError, OSError) as exc:
        return _fail(str(exc))
    if args.json:
        print(json.dumps(out, separators=(",", ":")))
    return 0


def _triple(text: str, name: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3:
        raise ValueError(f"--{name} needs three comma-separated numbers, got {text!r}")
    return vals


def _sim_spec(args: argparse.Namespace) -> Any:
    """The SimulationSpec of ``magbias simulate``'s flags (ValueError naming a bad flag)."""
    from calib_core import SimulationSpec, schedule_for

    mount = np.eye(3)
    if args.mount:
        vals = [float(x) for x in args.mount.split(",")]
        if len(vals) != 9:
            raise ValueError("--mount needs 9 comma-separated numbers (row-major)")
        mount = np.asarray(vals).reshape(3, 3)
    by_mode: dict[str, Any] = {}
    if args.bias_sun:
        by_mode["sun"] = _triple(args.bias_sun, "bias-sun")
    k_t = _triple(args.temperature_coeff, "temperature-coeff")
    if any(k_t) and args.temperature_amplitude == 0.0:
        raise ValueError("--temperature-coeff needs --temperature-amplitude K (> 0)")
    return SimulationSpec(
        start_unix=iso_to_unix(args.start),
        hours=args.hours,
        step_s=args.step,
        schedule=schedule_for(args.modes, args.ep_hours, args.sp_hours),
        bias_nT=_triple(args.bias, "bias"),
        drift_nT_per_day=_triple(args.drift, "drift"),
        drift2_nT_per_day2=_triple(args.drift2, "drift2"),
        temperature_amplitude_K=args.temperature_amplitude,
        temperature_coeff_nT_per_K=k_t,
        battery_current_amplitude_A=args.battery_current,
        battery_coeff_nT_per_A=_triple(args.battery_coeff, "battery-coeff"),
        mtq_current_column=args.mtq_current,
        time_shift_s=args.time_shift,
        bias_by_mode_nT=by_mode,
        noise_nT=args.noise,
        external_nT=args.external,
        jitter_deg=args.jitter_deg,
        mtq_fraction=args.mtq_fraction,
        gap_fraction=args.gap_fraction,
        scale=_triple(args.scale, "scale"),
        mount=mount,
        altitude_km=args.altitude_km,
        inclination_deg=args.inclination_deg,
        seed=args.seed,
    )


def simulate_command(args: argparse.Namespace) -> int:
    from app.telemetry_io import write_pass_csv
    from calib_core import simulate

    say = _Progress(False)
    try:
        spec = _sim_spec(args)
        say(f"simulating {args.hours} h at {args.step} s ({args.modes})")
        sim = simulate(spec)
    except ValueError as exc:
        return _fail(str(exc))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tm = sim.telemetry
    keep_cols = Telemetry(
        time_unix=tm.time_unix,
        b_nT=tm.b_nT,
        mode=tm.mode,
        quat_wxyz=tm.quat_wxyz if args.quaternions else None,
        r_km=tm.r_km if args.ephemeris else None,
        v_km_s=tm.v_km_s if args.ephemeris else None,
        mtq=tm.mtq,
        temperature_C=tm.temperature_C,
        hk=tm.hk,
    )
    files: list[str] = []
    if args.pass_hours:
        edges = np.arange(tm.time_unix[0], tm.time_unix[-1] + 1, args.pass_hours * 3600.0)
        which = np.searchsorted(edges, keep_cols.time_unix, side="right") - 1
        for k in np.unique(which):
            part = keep_cols.select(which == k)
            name = f"pass_{int(k):03d}.csv"
            (out / name).write_bytes(write_pass_csv(part))
            files.append(name)
    else:
        (out / "pass.csv").write_bytes(write_pass_csv(keep_cols))
        files.append("pass.csv")
    (out / "tle.txt").write_text(f"{sim.tle.line1}\n{sim.tle.line2}\n")
    truth = dict(sim.truth)
    truth["files"] = files
    (out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    say(f"wrote {len(files)} pass file(s), tle.txt and truth.json to {out}")
    print(str(out))
    return 0
