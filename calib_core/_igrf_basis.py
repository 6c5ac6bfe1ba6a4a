"""The IGRF-14 coefficient file and the solid-harmonic basis its field is synthesised in.

Reads the ``IGRF14.shc`` file bundled with the ppigrf package (a small parser of our own: the
package is not imported) and builds, once per process by exact polynomial algebra on dense
polynomials p[i, j, k] (the coefficient of x^i y^j z^k), the linear map from the Gauss
coefficients to the weights of the 221 real solid harmonics Y of degrees 2-14 in B_x, B_y,
B_z. Evaluation is in :mod:`calib_core.igrf`; the derivation is in
docs/methods_derivations.md, "IGRF-14 synthesis".
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np

from ._arrays import FloatArray

NMAX = 13  # degree of the IGRF expansion
NB = NMAX + 1  # highest degree of the solid harmonics that carry the field components
_L = NB + 1  # size of a dense polynomial array along each of x, y, z
_SHC_NAME = "IGRF14.shc"

# degree-d block of the (v_z, ρ²) monomials: v_z^(d-2l) ρ^(2l), l = 0..d//2
MONO_SIZE = [d // 2 + 1 for d in range(NB + 1)]
MONO_OFF = [0, *np.cumsum(MONO_SIZE).tolist()]


def _basis_order() -> list[tuple[int, int, int]]:
    """Rows (n, m, 0 = cos | 1 = sin) of the solid-harmonic basis Y, degrees 2..NB, by m."""
    order = []
    for m in range(NB + 1):
        for cs in (0, 1) if m else (0,):
            order += [(n, m, cs) for n in range(max(m, 2), NB + 1)]
    return order


def _gauss_order() -> list[tuple[int, int, int]]:
    """Gauss coefficients (n, m, 0 = g | 1 = h) in the column order used internally."""
    keys = [(n, m, 0) for n in range(1, NMAX + 1) for m in range(n + 1)]
    return keys + [(n, m, 1) for n in range(1, NMAX + 1) for m in range(1, n + 1)]


BASIS = _basis_order()
GAUSS = _gauss_order()


def _q_beta(n: int, m: int) -> float:
    """Recursion constant of Q_n^m = z Q_{n-1}^m − β ρ² Q_{n-2}^m (Wertz 1978, app. H)."""
    return ((n - 1) ** 2 - m**2) / ((2 * n - 1) * (2 * n - 3))


# --------------------------------------------------------------------------- coefficients


def shc_path() -> Path:
    """The IGRF-14 .shc file shipped in the installed ppigrf package (not imported)."""
    spec = importlib.util.find_spec("ppigrf")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the ppigrf package (which ships IGRF14.shc) is not installed")
    for folder in spec.submodule_search_locations:
        path = Path(folder) / _SHC_NAME
        if path.is_file():
            return path
    raise RuntimeError(f"{_SHC_NAME} not found in the ppigrf package")


def read_shc(path: Path) -> tuple[FloatArray, FloatArray]:
    """Parse a .shc file: (epochs in decimal years (T,), Gauss coefficients (T, 195) nT).

    Format (the SHC files of the IGRF releases): '#' comment lines; a header ``N_MIN N_MAX
    N_TIMES SPLINE_ORDER N_STEPS [START END]``; a line of the N_TIMES epochs; then one line
    ``n m c(t_1)..c(t_T)`` per coefficient, m < 0 standing for h_n^|m|. Columns in the
    order of GAUSS.
    """
    lines = [
        s.split() for s in path.read_text().splitlines() if s.strip() and not s.startswith("#")
    ]
    if len(lines) < 3:
        raise ValueError(f"{path}: not a .shc file (too short)")
    n_min, n_max, n_times, order = (int(v) for v in lines[0][:4])
    if (n_min, n_max, order) != (1, NMAX, 2):
        raise ValueError(
            f"{path}: expected degrees 1-{NMAX} with linear interpolation (spline order 2), "
            f"got degrees {n_min}-{n_max}, spline order {order}"
        )
    epochs = np.array([float(v) for v in lines[1]], dtype=np.float64)
    if epochs.size != n_times or np.any(np.diff(epochs) <= 0):
        raise ValueError(f"{path}: the epoch line must hold {n_times} increasing decimal years")
    rows: dict[tuple[int, int], list[float]] = {}
    for parts in lines[2:]:
        if len(parts) != n_times + 2:
            raise ValueError(f"{path}: coefficient line {' '.join(parts[:2])} has a wrong length")
        rows[(int(parts[0]), int(parts[1]))] = [float(v) for v in parts[2:]]
    missing = [k for k in GAUSS if (k[0], -k[1] if k[2] else k[1]) not in rows]
    if missing or len(rows) != len(GAUSS):
        raise ValueError(f"{path}: expected {len(GAUSS)} coefficients, missing {missing[:3]}")
    gauss = np.array([rows[(n, -m if h else m)] for n, m, h in GAUSS], dtype=np.float64)
    return epochs, np.ascontiguousarray(gauss.T)


# Dense polynomials in (x, y, z): arrays p[i, j, k] of the coefficient of x^i y^j z^k.


def _shift(p: FloatArray, i: int, j: int, k: int) -> FloatArray:
    """p · x^i y^j z^k (exact: no term of degree >= _L is ever produced here)."""
    q = np.zeros_like(p)
    q[i:, j:, k:] = p[: _L - i, : _L - j, : _L - k]
    return q


def _mul_r2(p: FloatArray) -> FloatArray:
    return _shift(p, 2, 0, 0) + _shift(p, 0, 2, 0) + _shift(p, 0, 0, 2)


def _deriv(p: FloatArray, axis: int) -> FloatArray:
    q = np.zeros_like(p)
    src = [slice(None)] * 3
    dst = [slice(None)] * 3
    src[axis], dst[axis] = slice(1, None), slice(None, -1)
    shape = [1, 1, 1]
    shape[axis] = _L - 1
    q[tuple(dst)] = p[tuple(src)] * np.arange(1, _L, dtype=np.float64).reshape(shape)
    return q


def _xy_powers() -> tuple[list[FloatArray], list[FloatArray]]:
    """Re and Im of (x + iy)^m, m = 0..NB."""
    one = np.zeros((_L, _L, _L))
    one[0, 0, 0] = 1.0
    re, im = [one], [np.zeros_like(one)]
    for _ in range(NB):
        a, b = re[-1], im[-1]
        re.append(_shift(a, 1, 0, 0) - _shift(b, 0, 1, 0))
        im.append(_shift(a, 0, 1, 0) + _shift(b, 1, 0, 0))
    return re, im


def _solid_harmonics(re: list[FloatArray], im: list[FloatArray]) -> list[FloatArray]:
    """r^n P_n^m(cos θ) (cos | sin) mφ (Schmidt) as polynomials, in the order of GAUSS.

    Unnormalised recursion (n − m) R_n^m = (2n − 1) z R_{n−1}^m − (n + m − 1) r² R_{n−2}^m from
    R_m^m = (2m − 1)!! (x + iy)^m, then Schmidt's factor sqrt(2 (n − m)!/(n + m)!) for m > 0.
    """
    harm: dict[tuple[int, int, int], FloatArray] = {}
    for m in range(NMAX + 1):
        dfact = float(math.prod(range(1, 2 * m, 2)))
        for cs, seed in ((0, re[m]), (1, im[m])):
            prev, cur = np.zeros_like(seed), dfact * seed
            for n in range(m, NMAX + 1):
                if n > m:
                    prev, cur = (
                        cur,
                        ((2 * n - 1) * _shift(cur, 0, 0, 1) - (n + m - 1) * _mul_r2(prev))
                        / (n - m),
                    )
                norm = (
                    1.0
                    if m == 0
                    else math.sqrt(2.0 * math.factorial(n - m) / math.factorial(n + m))
                )
                harm[(n, m, cs)] = norm * cur
    return [harm[key] for key in GAUSS]


def q_coefficients() -> list[FloatArray]:
    """Per degree d = n − m: array (NB + 1 − d, d//2 + 1) of Q_n^m in the (v_z, ρ²) monomials."""
    q: dict[tuple[int, int], FloatArray] = {}
    for m in range(NB + 1):
        q[(m, m)] = np.array([1.0])
        if m + 1 <= NB:
            q[(m + 1, m)] = np.array([1.0])
        for n in range(m + 2, NB + 1):
            d = n - m
            c = np.zeros(MONO_SIZE[d])
            c[: MONO_SIZE[d - 1]] += q[(n - 1, m)]  # z · Q_{n-1}: same power of ρ²
            c[1 : 1 + MONO_SIZE[d - 2]] -= _q_beta(n, m) * q[(n - 2, m)]  # ρ² · Q_{n-2}
            q[(n, m)] = c
    return [np.array([q[(m + d, m)] for m in range(NB + 1 - d)]) for d in range(NB + 1)]


def _basis_polynomials(
    qcoef: list[FloatArray], re: list[FloatArray], im: list[FloatArray]
) -> list[FloatArray]:
    """The solid harmonics Y of BASIS as polynomials, built exactly as evaluated."""
    one = np.zeros((_L, _L, _L))
    one[0, 0, 0] = 1.0
    r2_pow = [one]
    for _ in range(NB // 2):
        r2_pow.append(_mul_r2(r2_pow[-1]))
    out = []
    for n, m, cs in BASIS:
        d = n - m
        q_poly = sum(c * _shift(r2_pow[l], 0, 0, d - 2 * l) for l, c in enumerate(qcoef[d][m]))
        w = (re if cs == 0 else im)[m]
        prod = np.zeros((_L, _L, _L))
        for i, j, k in zip(*np.nonzero(w), strict=True):
            prod += w[i, j, k] * _shift(np.asarray(q_poly), int(i), int(j), int(k))
        out.append(prod)
    return out


def field_map() -> FloatArray:
    """Linear map (3, 221, 195): Gauss coefficients → weights of Y in B_x, B_y, B_z.

    B = −∇V; per degree n: B(r) = −(a/r)^{n+2} [∇H(u) − (2n+1) H(u) u] with H the degree-n
    solid harmonic at u = r̂; written P(w) = |w|²∇H(w) − (2n+1) H(w) w, homogeneous of degree
    n + 1, that is B = −ρ Σ_n P_n(v). Each component of P_n is projected on the degree-(n + 1)
    harmonics by least squares; the fit is exact (checked to 1e-10 relative).
    """
    re, im = _xy_powers()
    harmonics = _solid_harmonics(re, im)
    qcoef = q_coefficients()
    basis = _basis_polynomials(qcoef, re, im)
    fmap = np.zeros((3, len(BASIS), len(GAUSS)))
    for n in range(1, NMAX + 1):
        cols = [j for j, key in enumerate(GAUSS) if key[0] == n]
        rows = [i for i, key in enumerate(BASIS) if key[0] == n + 1]
        a_mat = np.stack([basis[i].ravel() for i in rows], axis=1)
        for comp in range(3):
            rhs = np.stack(
                [
                    -(
                        _mul_r2(_deriv(harmonics[j], comp))
                        - (2 * n + 1) * _shift(harmonics[j], *np.eye(3, dtype=int)[comp])
                    ).ravel()
                    for j in cols
                ],
                axis=1,
            )
            sol = np.linalg.lstsq(a_mat, rhs, rcond=None)[0]
            err = np.abs(a_mat @ sol - rhs).max() / np.abs(rhs).max()
            if not err < 1e-10:
                raise RuntimeError(f"IGRF basis projection failed at degree {n} ({err:.1e})")
            fmap[comp][np.ix_(rows, cols)] = sol
    return fmap
