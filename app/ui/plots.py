"""Server-side SVG plots of the dashboard (numpy only, no plotting library).

- :func:`bias_history_svg`: the bias history, one panel per magnetometer axis (x, y, z; nT),
  time in UTC. Per method: the ±1σ band and a line through the valid estimates, filled dots
  for valid axes, hollow dots for axes that are not valid (their number is information only,
  never applied: docs/http.md, "Result fields"). The value range comes from the valid points;
  an invalid point outside it is drawn as a hollow triangle on the panel edge, pointing the way
  it lies.
- :func:`mode_timeline_svg`: the passes and the attitude-mode segments (EP, SP, other labels)
  on the same time axis.

Every element that carries data has ``data-*`` attributes (axis, method, validity) and a
``<title>`` tooltip with the numbers, so that the plots can be checked and read without
scripts. Colours are presentation attributes (no inline style, so a strict CSP holds).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib_core import FloatArray, unix_to_iso

AXES = ("x", "y", "z")
#: Okabe-Ito colours (distinguishable with colour-vision deficiencies)
METHOD_COLOURS = {
    "orbit_geometry": "#0072B2",
    "twostep": "#D55E00",
    "attitude_ls": "#009E73",
}
_OTHER_COLOURS = ("#CC79A7", "#E69F00", "#56B4E9", "#000000")
MODE_COLOURS = {"earth": "#0072B2", "sun": "#E69F00"}
MODE_LABELS = {"earth": "EP (Earth-pointing)", "sun": "SP (Sun-pointing)"}

_TIME_STEPS_S = (
    600,
    1800,
    3600,
    2 * 3600,
    3 * 3600,
    6 * 3600,
    12 * 3600,
    86400,
    2 * 86400,
    7 * 86400,
    14 * 86400,
    28 * 86400,
    56 * 86400,
    91 * 86400,
    182 * 86400,
    364 * 86400,
)


@dataclass(frozen=True)
class Frame:
    """Pixel geometry of one panel: the data area is [left, left + width] x [top, top + height]."""

    left: float
    top: float
    width: float
    height: float

    def x(self, t: ArrayLike, t0: float, t1: float) -> FloatArray:
        """Pixel x of Unix times ``t`` on the time axis [t0, t1]."""
        return self.left + (np.asarray(t, dtype=np.float64) - t0) / (t1 - t0) * self.width

    def y(self, v: ArrayLike, v0: float, v1: float) -> FloatArray:
        """Pixel y of values ``v`` on the value axis [v0, v1] (up is larger)."""
        return self.top + (v1 - np.asarray(v, dtype=np.float64)) / (v1 - v0) * self.height


def colour_of(method: str, known: Sequence[str] = ()) -> str:
    """The colour of an estimator (a stable fallback for unknown names)."""
    if method in METHOD_COLOURS:
        return METHOD_COLOURS[method]
    i = list(known).index(method) if method in known else len(method)
    return _OTHER_COLOURS[i % len(_OTHER_COLOURS)]


def nice_ticks(v0: float, v1: float, target: int = 6) -> FloatArray:
    """Round tick values (1, 2 or 5 × 10^k apart) inside [v0, v1], about ``target`` of them
    (the round step nearest, in ratio, to span / target)."""
    if not (math.isfinite(v0) and math.isfinite(v1)) or v1 <= v0:
        return np.array([v0], dtype=np.float64)
    raw = (v1 - v0) / max(target, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1.0, 2.0, 5.0, 10.0)), key=lambda c: abs(math.log(c / raw)))
    first = math.ceil(v0 / step - 1e-9) * step
    ticks = np.arange(first, v1 + step * 1e-9, step)
    return np.asarray(np.round(ticks / step) * step, dtype=np.float64)


def time_ticks(t0: float, t1: float, target: int = 7) -> tuple[FloatArray, float]:
    """UTC tick times (multiples of a round step since 1970-01-01) and the step in seconds."""
    span = max(t1 - t0, 1.0)
    step = next((s for s in _TIME_STEPS_S if span / s <= target), _TIME_STEPS_S[-1])
    first = math.ceil(t0 / step) * step
    return np.arange(first, t1 + 1e-6, step, dtype=np.float64), float(step)


def _time_label(t: float, step_s: float) -> str:
    iso = unix_to_iso(t, "minutes")  # 2026-03-20T06:00Z
    date, clock = iso[:10], iso[11:16]
    if step_s >= 86400:
        return date[5:] if step_s < 364 * 86400 else date[:7]
    return f"{date[5:]} {clock}" if clock == "00:00" else clock


def _num(v: float) -> str:
    return f"{v:.1f}"


def _value_label(v: float, step: float) -> str:
    digits = max(0, -math.floor(math.log10(step))) if step > 0 else 0
    return f"{v:,.{digits}f}".replace(",", "\u2009")


def _value_range(lo: FloatArray, hi: FloatArray, fallback: FloatArray) -> tuple[float, float]:
    """Padded range of the valid band [lo, hi]; of ``fallback`` values if none is finite."""
    vals = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
    if vals.size == 0:
        vals = fallback[np.isfinite(fallback)]
    if vals.size == 0:
        return -1.0, 1.0
    v0, v1 = float(vals.min()), float(vals.max())
    pad = 0.08 * (v1 - v0) if v1 > v0 else max(abs(v0) * 0.01, 1.0)
    return v0 - pad, v1 + pad


def _time_axis(parts: list[str], f: Frame, t0: float, t1: float, labels: bool) -> None:
    ticks, step = time_ticks(t0, t1)
    for t, x in zip(ticks, f.x(ticks, t0, t1), strict=True):
        parts.append(
            f'<line class="grid" x1="{_num(x)}" y1="{_num(f.top)}" x2="{_num(x)}" '
            f'y2="{_num(f.top + f.height)}" stroke="#e3e6ea" stroke-width="1"/>'
        )
        if labels:
            parts.append(
                f'<text class="tick" x="{_num(x)}" y="{_num(f.top + f.height + 14)}" '
                f'text-anchor="middle" font-size="11" fill="#444">'
                f"{escape(_time_label(float(t), step))}</text>"
            )


def _frame_box(parts: list[str], f: Frame) -> None:
    parts.append(
        f'<rect class="frame" x="{_num(f.left)}" y="{_num(f.top)}" width="{_num(f.width)}" '
        f'height="{_num(f.height)}" fill="none" stroke="#9aa3ad" stroke-width="1"/>'
    )


def _point_title(t: float, axis: str, method: str, b: float, s: float, valid: bool) -> str:
    sig = f" ± {s:.1f}" if math.isfinite(s) else ""
    state = "valid" if valid else "NOT valid (information only, never applied)"
    return f"{unix_to_iso(t, 'seconds')} UTC · b{axis} = {b:.1f}{sig} nT (1σ) · {method} · {state}"


def bias_history_svg(
    t_unix: ArrayLike,
    bias_nT: ArrayLike,
    sigma_nT: ArrayLike,
    valid_axes: ArrayLike,
    methods: Sequence[str],
    *,
    t_range: tuple[float, float] | None = None,
    width: int = 960,
    panel_height: int = 150,
) -> str:
    """The bias history as one SVG document (see the module docstring).

    ``t_unix`` (N,) estimate epochs, Unix s UTC; ``bias_nT``/``sigma_nT`` (N, 3) in the
    magnetometer frame, nT (NaN where missing); ``valid_axes`` (N, 3) booleans; ``methods`` (N,)
    estimator names. ``t_range``: the time axis (default: the epochs' span).
    """
    t = np.asarray(t_unix, dtype=np.float64).reshape(-1)
    n = t.size
    b = np.asarray(bias_nT, dtype=np.float64).reshape(n, 3)
    s = np.asarray(sigma_nT, dtype=np.float64).reshape(n, 3)
    ok = np.asarray(valid_axes, dtype=bool).reshape(n, 3)
    m = np.asarray([str(x) for x in methods], dtype=object).reshape(n)
    t0, t1 = _history_time_range(t, t_range)
    names = sorted(set(m.tolist()), key=lambda k: (k not in METHOD_COLOURS, k))
    left, right, top_pad, gap, bottom = 78.0, 16.0, 34.0, 26.0, 40.0
    height = top_pad + 3 * panel_height + 2 * gap + bottom
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="plot bias-history" '
        f'viewBox="0 0 {width} {_num(height)}" width="100%" role="img" '
        f'aria-label="Bias history per magnetometer axis, nT, UTC" '
        f'font-family="system-ui, sans-serif">',
        "<title>Bias history: magnetometer frame, nT (±1σ bands), time UTC</title>",
    ]
    _legend(parts, names, left)
    inside = (t >= t0) & (t <= t1)
    for k, axis in enumerate(AXES):
        f = Frame(left, top_pad + k * (panel_height + gap), width - left - right, panel_height)
        parts.append(f'<g class="panel" data-axis="{axis}">')
        _time_axis(parts, f, t0, t1, labels=k == 2)
        _axis_panel(parts, f, (t0, t1), axis, names, t, b[:, k], s[:, k], ok[:, k], m, inside)
        parts.append("</g>")
    parts.append(
        f'<text class="axis-label" x="{_num(left + (width - left - right) / 2)}" '
        f'y="{_num(height - 6)}" text-anchor="middle" font-size="12" fill="#222">'
        f"time (UTC)</text>"
    )
    parts.append("</svg>")
    return "".join(parts)


def _history_time_range(t: FloatArray, t_range: tuple[float, float] | None) -> tuple[float, float]:
    """The time axis of the bias history: ``t_range``, else the epochs' span (a day around a
    single epoch, or the first day of 1970 without any)."""
    if t_range is None:
        t0, t1 = (float(t.min()), float(t.max())) if t.size else (0.0, 86400.0)
    else:
        t0, t1 = float(t_range[0]), float(t_range[1])
    if t1 <= t0:
        t0, t1 = t0 - 43200.0, t0 + 43200.0
    return t0, t1


def _axis_panel(
    parts: list[str],
    f: Frame,
    tr: tuple[float, float],
    axis: str,
    names: Sequence[str],
    t: FloatArray,
    bk: FloatArray,
    sk: FloatArray,
    valid: NDArray[np.bool_],
    m: NDArray[np.object_],
    inside: NDArray[np.bool_],
) -> None:
    """Value axis, frame and every method's series of one magnetometer axis panel; the value
    range comes from the valid estimates inside the time axis."""
    okk = valid & np.isfinite(bk)
    sk_band = np.where(np.isfinite(sk), sk, 0.0)
    sel = okk & inside
    v0, v1 = _value_range((bk - sk_band)[sel], (bk + sk_band)[sel], bk[inside & np.isfinite(bk)])
    _value_axis(parts, f, axis, v0, v1)
    _frame_box(parts, f)
    if not np.any(inside & np.isfinite(bk)):
        parts.append(
            f'<text class="empty" x="{_num(f.left + f.width / 2)}" '
            f'y="{_num(f.top + f.height / 2)}" text-anchor="middle" font-size="13" '
            f'fill="#777">no estimate in this window</text>'
        )
    for name in names:
        colour = colour_of(name, names)
        mine = (m == name) & inside
        _series(parts, f, tr, (v0, v1), axis, name, colour, t, bk, sk, okk, mine)


def _value_axis(parts: list[str], f: Frame, axis: str, v0: float, v1: float) -> None:
    """Grid lines, tick labels and the axis label of a panel's value axis [v0, v1], nT."""
    yt = nice_ticks(v0, v1)
    ystep = float(yt[1] - yt[0]) if yt.size > 1 else 1.0
    for v, y in zip(yt, f.y(yt, v0, v1), strict=True):
        parts.append(
            f'<line class="grid" x1="{_num(f.left)}" y1="{_num(y)}" '
            f'x2="{_num(f.left + f.width)}" y2="{_num(y)}" stroke="#e3e6ea" stroke-width="1"/>'
            f'<text class="tick" x="{_num(f.left - 6)}" y="{_num(y + 4)}" text-anchor="end" '
            f'font-size="11" fill="#444">{escape(_value_label(float(v), ystep))}</text>'
        )
    parts.append(
        f'<text class="axis-label" x="14" y="{_num(f.top + f.height / 2)}" '
        f'transform="rotate(-90 14 {_num(f.top + f.height / 2)})" text-anchor="middle" '
        f'font-size="12" fill="#222">b{axis} [nT]</text>'
    )


def _legend(parts: list[str], names: Sequence[str], left: float) -> None:
    x = left
    parts.append('<g class="legend" font-size="12" fill="#222">')
    for name in names:
        c = colour_of(name, names)
        parts.append(
            f'<rect x="{_num(x)}" y="8" width="22" height="12" fill="{c}" fill-opacity="0.2" '
            f'stroke="{c}"/><circle cx="{_num(x + 11)}" cy="14" r="3.5" fill="{c}"/>'
            f'<text x="{_num(x + 28)}" y="18">{escape(name)}</text>'
        )
        x += 36 + 7.2 * len(name)
    parts.append(
        f'<circle cx="{_num(x + 6)}" cy="14" r="4" fill="#555"/>'
        f'<text x="{_num(x + 14)}" y="18">valid</text>'
        f'<circle cx="{_num(x + 60)}" cy="14" r="4" fill="#fff" stroke="#555" stroke-width="1.5"/>'
        f'<text x="{_num(x + 68)}" y="18">not valid (never applied)</text>'
        f'<text x="{_num(x + 240)}" y="18">band: ±1σ</text>'
    )
    parts.append("</g>")


def _series(
    parts: list[str],
    f: Frame,
    tr: tuple[float, float],
    vr: tuple[float, float],
    axis: str,
    method: str,
    colour: str,
    t: FloatArray,
    b: FloatArray,
    s: FloatArray,
    ok: NDArray[np.bool_],
    mine: NDArray[np.bool_],
) -> None:
    """Band, line and points of one method on one axis panel."""
    attrs = f'data-axis="{axis}" data-method="{escape(method)}"'
    good = np.flatnonzero(mine & ok)
    good = good[np.argsort(t[good], kind="stable")]
    if good.size:
        tg, bg = t[good], b[good]
        sg = np.where(np.isfinite(s[good]), s[good], 0.0)
        xs = f.x(tg, *tr)
        hi = np.clip(f.y(bg + sg, *vr), f.top, f.top + f.height)
        lo = np.clip(f.y(bg - sg, *vr), f.top, f.top + f.height)
        if good.size > 1:
            pts = " ".join(
                f"{_num(a)},{_num(c)}"
                for a, c in zip(np.r_[xs, xs[::-1]], np.r_[hi, lo[::-1]], strict=True)
            )
            parts.append(
                f'<polygon class="band" {attrs} points="{pts}" fill="{colour}" '
                f'fill-opacity="0.16" stroke="none"/>'
            )
            ys = f.y(bg, *vr)
            d = "M" + " L".join(f"{_num(a)},{_num(c)}" for a, c in zip(xs, ys, strict=True))
            parts.append(
                f'<path class="line" {attrs} d="{d}" fill="none" stroke="{colour}" '
                f'stroke-width="1.5"/>'
            )
        else:
            parts.append(
                f'<line class="band" {attrs} x1="{_num(xs[0])}" y1="{_num(hi[0])}" '
                f'x2="{_num(xs[0])}" y2="{_num(lo[0])}" stroke="{colour}" stroke-width="2" '
                f'stroke-opacity="0.5"/>'
            )
    idx = np.flatnonzero(mine & np.isfinite(b))
    if not idx.size:
        return
    xs = f.x(t[idx], *tr)
    ys = f.y(b[idx], *vr)
    for i, x, y in zip(idx, xs, ys, strict=True):
        valid = bool(ok[i])
        tip = escape(_point_title(float(t[i]), axis, method, float(b[i]), float(s[i]), valid))
        if valid:
            parts.append(
                f'<circle class="pt valid" {attrs} data-valid="true" cx="{_num(x)}" '
                f'cy="{_num(y)}" r="3.5" fill="{colour}"><title>{tip}</title></circle>'
            )
        elif f.top <= y <= f.top + f.height:
            parts.append(
                f'<circle class="pt invalid" {attrs} data-valid="false" cx="{_num(x)}" '
                f'cy="{_num(y)}" r="4" fill="#fff" stroke="{colour}" stroke-width="1.5">'
                f"<title>{tip}</title></circle>"
            )
        else:
            up = y < f.top
            ye = f.top if up else f.top + f.height
            yb = ye + 8 if up else ye - 8
            tri = f"{_num(x - 5)},{_num(yb)} {_num(x + 5)},{_num(yb)} {_num(x)},{_num(ye)}"
            parts.append(
                f'<polygon class="pt invalid offscale" {attrs} data-valid="false" '
                f'data-direction="{"up" if up else "down"}" points="{tri}" fill="#fff" '
                f'stroke="{colour}" stroke-width="1.5"><title>{tip} · off scale</title></polygon>'
            )


@dataclass(frozen=True)
class Segment:
    """A contiguous stretch of one attitude mode, [start, end] in Unix s UTC."""

    start_unix: float
    end_unix: float
    mode: str


def mode_segments(t_unix: ArrayLike, modes: ArrayLike, *, max_gap_s: float) -> list[Segment]:
    """Contiguous single-mode stretches of time-ordered samples (a gap longer than ``max_gap_s``
    also ends a stretch). Vectorised: one pass over the change points."""
    t = np.asarray(t_unix, dtype=np.float64).reshape(-1)
    md = np.asarray(modes).reshape(-1)
    if t.size == 0:
        return []
    brk = np.flatnonzero((md[1:] != md[:-1]) | (np.diff(t) > max_gap_s)) + 1
    starts = np.r_[0, brk]
    ends = np.r_[brk - 1, t.size - 1]
    return [
        Segment(float(t[a]), float(t[e]), str(md[a]))
        for a, e in zip(starts.tolist(), ends.tolist(), strict=True)
    ]


def mode_timeline_svg(
    segments: Sequence[Segment],
    passes: Sequence[tuple[float, float, int]],
    *,
    t_range: tuple[float, float],
    width: int = 960,
) -> str:
    """Passes (id, span) and attitude-mode segments on a UTC time axis, one row per mode.

    ``passes``: (start_unix, end_unix, pass_id). A segment or pass shorter than a pixel is
    drawn one pixel wide so that it stays visible.
    """
    t0, t1 = float(t_range[0]), float(t_range[1])
    if t1 <= t0:
        t0, t1 = t0 - 43200.0, t0 + 43200.0
    present = {sg.mode for sg in segments}
    labels = [k for k in MODE_LABELS if k in present] + sorted(present - set(MODE_LABELS))
    rows = ["passes", *labels]
    row_h, left, right, top = 22.0, 150.0, 16.0, 8.0
    height = top + row_h * len(rows) + 30
    f = Frame(left, top, width - left - right, row_h * len(rows))
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="plot mode-timeline" '
        f'viewBox="0 0 {width} {_num(height)}" width="100%" role="img" '
        f'aria-label="Passes and attitude modes over time, UTC" '
        f'font-family="system-ui, sans-serif">',
        "<title>Passes and attitude-mode timeline (UTC)</title>",
    ]
    _time_axis(parts, f, t0, t1, labels=True)
    for r, name in enumerate(rows):
        y = top + r * row_h
        label = "passes" if name == "passes" else MODE_LABELS.get(name, name)
        parts.append(
            f'<text class="row-label" x="{_num(left - 8)}" y="{_num(y + row_h / 2 + 4)}" '
            f'text-anchor="end" font-size="12" fill="#222">{escape(label)}</text>'
        )

    def span(a: float, e: float) -> tuple[float, float] | None:
        if e < t0 or a > t1:
            return None
        xa, xe = f.x([max(a, t0), min(e, t1)], t0, t1)
        return float(xa), float(max(xe - xa, 1.0))

    for i, (a, e, pid) in enumerate(passes):
        sp = span(a, e)
        if sp is None:
            continue
        fill = "#5f6b78" if i % 2 == 0 else "#8a96a3"
        tip = escape(f"pass {pid}: {unix_to_iso(a, 'seconds')} – {unix_to_iso(e, 'seconds')} UTC")
        parts.append(
            f'<rect class="pass" data-pass-id="{int(pid)}" x="{_num(sp[0])}" '
            f'y="{_num(top + 4)}" width="{_num(sp[1])}" height="{_num(row_h - 8)}" '
            f'fill="{fill}"><title>{tip}</title></rect>'
        )
    for sg in segments:
        sp = span(sg.start_unix, sg.end_unix)
        if sp is None:
            continue
        r = rows.index(sg.mode)
        colour = MODE_COLOURS.get(sg.mode, _OTHER_COLOURS[r % len(_OTHER_COLOURS)])
        hours = (sg.end_unix - sg.start_unix) / 3600.0
        tip = escape(
            f"{MODE_LABELS.get(sg.mode, sg.mode)}: {unix_to_iso(sg.start_unix, 'seconds')} – "
            f"{unix_to_iso(sg.end_unix, 'seconds')} UTC ({hours:.2f} h)"
        )
        parts.append(
            f'<rect class="segment" data-mode="{escape(sg.mode)}" x="{_num(sp[0])}" '
            f'y="{_num(top + r * row_h + 4)}" width="{_num(sp[1])}" height="{_num(row_h - 8)}" '
            f'fill="{colour}"><title>{tip}</title></rect>'
        )
    _frame_box(parts, f)
    parts.append("</svg>")
    return "".join(parts)
