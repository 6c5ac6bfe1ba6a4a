"""SVG of the corrected field's residual to IGRF-14 (from ``GET /series?quantity=residual``):
one panel per magnetometer axis with the per-bucket min-max band and the mean line, broken
at empty buckets (a gap is drawn as a gap, never bridged), and a last panel with the daily
RMS misfit |corrected - IGRF| (nT) as bars, one per day with data."""

from __future__ import annotations

from collections.abc import Sequence
from html import escape
from typing import Any

import numpy as np

from calib_core import FloatArray, iso_to_unix

from .plots import AXES, Frame, _frame_box, _num, _time_axis, _value_label, nice_ticks

WIDTH, PANEL_H, GAP_H, LEFT, RIGHT = 900.0, 110.0, 26.0, 70.0, 16.0
COLOUR, RMS_COLOUR = "#0072B2", "#D55E00"


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """[a, b) index runs of consecutive True."""
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _arrays(buckets: Sequence[dict[str, Any]], key: str) -> FloatArray:
    return np.array(
        [[np.nan if b[a] is None else b[a][key] for a in AXES] for b in buckets], dtype=float
    ).reshape(len(buckets), 3)


def _value_axis(parts: list[str], f: Frame, v0: float, v1: float, label: str) -> None:
    ticks = nice_ticks(v0, v1, 4)
    step = float(ticks[1] - ticks[0]) if ticks.size > 1 else 1.0
    for v, y in zip(ticks, f.y(ticks, v0, v1), strict=True):
        parts.append(
            f'<text class="tick" x="{_num(f.left - 6)}" y="{_num(y + 4)}" text-anchor="end" '
            f'font-size="11" fill="#444">{escape(_value_label(float(v), step))}</text>'
        )
    parts.append(
        f'<text x="{_num(f.left + 4)}" y="{_num(f.top + 13)}" font-size="12" '
        f'fill="#222">{escape(label)}</text>'
    )


def _range(lo: FloatArray, hi: FloatArray) -> tuple[float, float]:
    vals = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
    if vals.size == 0:
        return -1.0, 1.0
    v0, v1 = float(vals.min()), float(vals.max())
    pad = 0.08 * (v1 - v0) if v1 > v0 else 1.0
    return v0 - pad, v1 + pad


def _axis_panel(parts: list[str], f: Frame, tr: tuple[float, float], j: int, s: Any) -> None:
    t0s, t1s, lo, hi, mean = s
    v0, v1 = _range(lo[:, j], hi[:, j])
    _time_axis(parts, f, *tr, labels=False)
    _value_axis(parts, f, v0, v1, f"{AXES[j]}: corrected − IGRF (nT)")
    mid = 0.5 * (t0s + t1s)
    for a, b in _runs(np.isfinite(mean[:, j])):
        xs = np.r_[f.x(t0s[a:b], *tr), f.x(t1s[a:b], *tr)]
        order = np.argsort(xs, kind="stable")
        top = np.r_[hi[a:b, j], hi[a:b, j]][order]
        bottom = np.r_[lo[a:b, j], lo[a:b, j]][order]
        xs = xs[order]
        pts = " ".join(
            f"{_num(x)},{_num(y)}"
            for x, y in zip(
                np.r_[xs, xs[::-1]], np.r_[f.y(top, v0, v1), f.y(bottom, v0, v1)[::-1]], strict=True
            )
        )
        parts.append(
            f'<polygon class="band" data-axis="{AXES[j]}" points="{pts}" fill="{COLOUR}" '
            f'fill-opacity="0.18" stroke="none"/>'
        )
        d = "M" + " L".join(
            f"{_num(x)},{_num(y)}"
            for x, y in zip(f.x(mid[a:b], *tr), f.y(mean[a:b, j], v0, v1), strict=True)
        )
        parts.append(
            f'<path class="mean" data-axis="{AXES[j]}" d="{d}" fill="none" stroke="{COLOUR}" '
            f'stroke-width="1.2"/>'
        )
    _frame_box(parts, f)


def _rms_panel(
    parts: list[str], f: Frame, tr: tuple[float, float], daily: Sequence[dict[str, Any]]
) -> None:
    rms = np.sqrt(np.nansum(_arrays(daily, "rms") ** 2, axis=1))
    has = np.array([d["count"] > 0 for d in daily], dtype=bool)
    v1 = float(rms[has].max()) * 1.1 if has.any() else 1.0
    _time_axis(parts, f, *tr, labels=True)
    _value_axis(parts, f, 0.0, v1, "daily RMS misfit |corrected − IGRF| (nT)")
    for d, r, ok in zip(daily, rms, has, strict=True):
        if not ok:
            continue
        x0, x1 = f.x([iso_to_unix(d["start"]), iso_to_unix(d["end"])], *tr)
        y = float(f.y(r, 0.0, v1))
        parts.append(
            f'<rect class="rms" data-day="{escape(d["start"][:10])}" x="{_num(x0 + 1)}" '
            f'y="{_num(y)}" width="{_num(max(x1 - x0 - 2, 1.0))}" '
            f'height="{_num(f.top + f.height - y)}" fill="{RMS_COLOUR}">'
            f"<title>{escape(d['start'][:10])}: {r:.1f} nT RMS, {d['count']} samples</title></rect>"
        )
    _frame_box(parts, f)


def residual_svg(
    buckets: Sequence[dict[str, Any]],
    daily: Sequence[dict[str, Any]],
    t_range: tuple[float, float],
) -> str:
    """The residual panels (x, y, z) and the daily RMS misfit panel."""
    n = len(buckets)
    t0s = np.array([iso_to_unix(b["start"]) for b in buckets]).reshape(n)
    t1s = np.array([iso_to_unix(b["end"]) for b in buckets]).reshape(n)
    s = (t0s, t1s, _arrays(buckets, "min"), _arrays(buckets, "max"), _arrays(buckets, "mean"))
    height = 4 * (PANEL_H + GAP_H) + 10
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="residual" viewBox="0 0 {_num(WIDTH)} '
        f'{_num(height)}" role="img" aria-label="residual of the corrected field to IGRF-14">'
    ]
    w = WIDTH - LEFT - RIGHT
    for j in range(3):
        _axis_panel(parts, Frame(LEFT, 8 + j * (PANEL_H + GAP_H), w, PANEL_H), t_range, j, s)
    _rms_panel(parts, Frame(LEFT, 8 + 3 * (PANEL_H + GAP_H), w, PANEL_H), t_range, daily)
    parts.append("</svg>")
    return "".join(parts)
