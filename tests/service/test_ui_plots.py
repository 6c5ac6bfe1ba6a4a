"""The dashboard's SVG plots: well-formed, and the drawn points read back, against the plot's
own drawn axes, as the numbers they were given (to 0.2 px); validity and off-scale marks;
the mode segmentation against a plain loop."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from app.ui import plots
from calib_core import iso_to_unix

NS = {"s": "http://www.w3.org/2000/svg"}
SVG = "{http://www.w3.org/2000/svg}"
T0 = iso_to_unix("2026-03-20T00:00:00Z")
DAY = 86400.0
PX_TOL = 0.2  # px: coordinates are written with 0.1 px resolution


def _history(n: int = 6, seed: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = T0 + DAY * np.arange(n, dtype=np.float64)
    b = np.array([1000.0, -800.0, 600.0]) + rng.normal(0, 20, (n, 3))
    s = rng.uniform(5, 15, (n, 3))
    valid = np.ones((n, 3), dtype=bool)
    return {"t": t, "b": b, "s": s, "valid": valid}


def _svg(**kw: object) -> ET.Element:
    h = _history()
    args = {
        "t_unix": h["t"],
        "bias_nT": h["b"],
        "sigma_nT": h["s"],
        "valid_axes": h["valid"],
        "methods": ["twostep"] * len(h["t"]),
    }
    args.update(kw)
    return ET.fromstring(plots.bias_history_svg(**args))  # type: ignore[arg-type]


def _panel(root: ET.Element, axis: str) -> ET.Element:
    (g,) = [g for g in root.iter(SVG + "g") if g.get("data-axis") == axis]
    return g


def _frame(panel: ET.Element) -> tuple[float, float, float, float]:
    r = panel.find("s:rect[@class='frame']", NS)
    assert r is not None
    return tuple(float(r.get(k, "nan")) for k in ("x", "y", "width", "height"))  # type: ignore[return-value]


def _value_map(panel: ET.Element) -> tuple[float, float]:
    """Slope and intercept of value -> pixel y, fitted to the drawn tick labels."""
    left = _frame(panel)[0]
    vals, ys = [], []
    for t in panel.findall("s:text[@class='tick']", NS):
        if float(t.get("x", "0")) < left:  # value ticks sit left of the frame
            vals.append(float((t.text or "").replace("\u2009", "").replace(",", "")))
            ys.append(float(t.get("y", "nan")) - 4.0)
    assert len(vals) >= 3
    slope, icpt = np.polyfit(vals, ys, 1)
    resid = np.asarray(ys) - (slope * np.asarray(vals) + icpt)
    assert np.max(np.abs(resid)) < PX_TOL, "value ticks are not on one linear scale"
    return float(slope), float(icpt)


def test_points_read_back_as_the_given_numbers() -> None:
    h = _history()
    root = _svg(t_range=(T0 - DAY / 2, T0 + 5.5 * DAY))
    for k, axis in enumerate("xyz"):
        panel = _panel(root, axis)
        x0, _y0, w, _h = _frame(panel)
        slope, icpt = _value_map(panel)
        pts = panel.findall("s:circle[@data-valid='true']", NS)
        assert len(pts) == len(h["t"])
        cx = np.array([float(p.get("cx", "nan")) for p in pts])
        cy = np.array([float(p.get("cy", "nan")) for p in pts])
        # time: the axis spans the frame's width over t_range
        want_x = x0 + (h["t"] - (T0 - DAY / 2)) / (6 * DAY) * w
        assert np.max(np.abs(cx - want_x)) < PX_TOL
        # value: read back through the drawn tick scale
        read_nT = (cy - icpt) / slope
        px_per_nT = abs(slope)
        assert np.max(np.abs(read_nT - h["b"][:, k])) < PX_TOL / px_per_nT + 1e-9
        # the band spans b ± sigma at each point
        band = panel.find("s:polygon[@class='band']", NS)
        assert band is not None
        xy = np.array([[float(v) for v in p.split(",")] for p in band.get("points", "").split()])
        n = len(h["t"])
        upper, lower = xy[:n, 1], xy[n:, 1][::-1]
        got_sigma = (lower - upper) / (2 * px_per_nT)
        assert np.max(np.abs(got_sigma - h["s"][:, k])) < PX_TOL / px_per_nT


def test_invalid_points_are_hollow_and_off_scale_ones_sit_on_the_edge() -> None:
    h = _history()
    valid = h["valid"].copy()
    b = h["b"].copy()
    valid[1, 0] = False  # in range: hollow circle
    valid[2, 1] = False
    b[2, 1] = -800.0 + 2700.0  # far above the valid range: triangle on the top edge
    valid[3, 2] = False
    b[3, 2] = 600.0 - 2700.0  # far below
    root = _svg(bias_nT=b, valid_axes=valid)
    x, y, z = (_panel(root, a) for a in "xyz")
    assert len(x.findall("s:circle[@data-valid='true']", NS)) == 5
    (hollow,) = x.findall("s:circle[@data-valid='false']", NS)
    assert hollow.get("fill") == "#fff"
    assert "NOT valid" in (hollow.findtext("s:title", "", NS))
    (up,) = y.findall("s:polygon[@data-valid='false']", NS)
    assert up.get("data-direction") == "up"
    top = _frame(y)[1]
    tip_y = [float(p.split(",")[1]) for p in up.get("points", "").split()]
    assert min(tip_y) == pytest.approx(top, abs=PX_TOL)
    (down,) = z.findall("s:polygon[@data-valid='false']", NS)
    assert down.get("data-direction") == "down"
    f = _frame(z)
    assert max(float(p.split(",")[1]) for p in down.get("points", "").split()) == pytest.approx(
        f[1] + f[3], abs=PX_TOL
    )
    # the off-scale values do not stretch the scale: the valid points keep it
    slope, _ = _value_map(y)
    assert abs(slope) > 0.5  # px per nT: ~100 nT of valid spread over ~150 px


def test_methods_get_their_own_series_and_names_are_escaped() -> None:
    h = _history(n=6)
    methods = ["twostep", "attitude_ls", "twostep", "attitude_ls", "<script>x</script>", "twostep"]
    text = plots.bias_history_svg(h["t"], h["b"], h["s"], h["valid"], methods)
    assert "<script>" not in text
    root = ET.fromstring(text)
    assert root.find(".//s:script", NS) is None
    panel = _panel(root, "x")
    by_method: dict[str, int] = {}
    for c in panel.findall("s:circle", NS):
        by_method[c.get("data-method", "")] = by_method.get(c.get("data-method", ""), 0) + 1
    assert by_method == {"twostep": 3, "attitude_ls": 2, "<script>x</script>": 1}
    colours = {c.get("data-method"): c.get("fill") for c in panel.findall("s:circle", NS)}
    assert len(set(colours.values())) == 3


def test_empty_history_says_so() -> None:
    empty = np.empty((0, 3))
    root = ET.fromstring(
        plots.bias_history_svg([], empty, empty, np.empty((0, 3), bool), [], t_range=(T0, T0 + DAY))
    )
    texts = [t.text for t in root.iter(SVG + "text") if t.get("class") == "empty"]
    assert texts == ["no estimate in this window"] * 3
    assert root.find(".//s:circle[@class]", NS) is None


def test_nice_ticks_are_round_and_inside() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.uniform(-5000, 5000)
        w = 10 ** rng.uniform(-1, 4)
        ticks = plots.nice_ticks(a, a + w)
        assert 2 <= ticks.size <= 11
        assert ticks.min() >= a - 1e-9 * w and ticks.max() <= a + w + 1e-9 * w
        step = float(np.diff(ticks)[0])
        mant = step / 10 ** np.floor(np.log10(step))
        assert min(abs(mant - m) for m in (1, 2, 5, 10)) < 1e-6
        assert np.allclose(np.diff(ticks), step)


def test_time_ticks_are_utc_aligned() -> None:
    ticks, step = plots.time_ticks(T0 + 3700, T0 + 7 * DAY)
    assert step == DAY
    assert np.all(np.mod(ticks, DAY) == 0)  # UTC midnights
    assert ticks[0] >= T0 + 3700 and ticks[-1] <= T0 + 7 * DAY


def _segments_loop(t: np.ndarray, modes: np.ndarray, gap: float) -> list[tuple[float, float, str]]:
    out: list[tuple[float, float, str]] = []
    start = 0
    for i in range(1, len(t) + 1):
        if i == len(t) or modes[i] != modes[i - 1] or t[i] - t[i - 1] > gap:
            out.append((float(t[start]), float(t[i - 1]), str(modes[start])))
            start = i
    return out


def test_mode_segments_match_a_plain_loop() -> None:
    rng = np.random.default_rng(7)
    n = 3000
    dt = np.where(rng.random(n) < 0.01, 900.0, 10.0)
    t = T0 + np.cumsum(dt)
    blocks = np.repeat(rng.choice(["earth", "sun", "slew"], size=n // 50), 50)
    got = plots.mode_segments(t, blocks, max_gap_s=120.0)
    want = _segments_loop(t, blocks, 120.0)
    assert [(g.start_unix, g.end_unix, g.mode) for g in got] == want
    assert plots.mode_segments([], [], max_gap_s=1.0) == []


def test_timeline_draws_passes_and_modes() -> None:
    segs = [
        plots.Segment(T0, T0 + 6 * 3600, "earth"),
        plots.Segment(T0 + 6 * 3600 + 10, T0 + 8 * 3600, "sun"),
        plots.Segment(T0 + 8 * 3600 + 10, T0 + 9 * 3600, "slew"),
    ]
    svg = plots.mode_timeline_svg(segs, [(T0, T0 + 9 * 3600, 41)], t_range=(T0, T0 + DAY))
    root = ET.fromstring(svg)
    rects = list(root.iter(SVG + "rect"))
    modes = [r.get("data-mode") for r in rects if r.get("class") == "segment"]
    assert modes == ["earth", "sun", "slew"]
    (p,) = [r for r in rects if r.get("class") == "pass"]
    assert p.get("data-pass-id") == "41"
    labels = [t.text for t in root.iter(SVG + "text") if t.get("class") == "row-label"]
    assert labels == ["passes", "EP (Earth-pointing)", "SP (Sun-pointing)", "slew"]
    # rows: each mode on its own row
    segments = [r for r in rects if r.get("class") == "segment"]
    ys = {r.get("data-mode"): float(r.get("y", "nan")) for r in segments}
    assert len(set(ys.values())) == 3
    # widths proportional to duration (6 h vs 2 h), to a pixel
    w = {r.get("data-mode"): float(r.get("width", "nan")) for r in rects if r.get("data-mode")}
    assert w["earth"] / w["sun"] == pytest.approx(6 / (2 - 10 / 3600), rel=0.02)
    assert re.search(r"\d\d-\d\d|\d\d:\d\d", svg)
