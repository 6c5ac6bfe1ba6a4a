"""CDF product with ISTP/IACG attributes, written with ``cdflib`` (pure Python, maintained by
the MAVEN SDC and used by pyspedas; no NASA CDF C library to build here).

Variables: ``Epoch`` (CDF_TIME_TT2000, support_data), ``B_raw`` and ``B_corrected`` (CDF_DOUBLE
[3] nT, magnetometer frame, VAR_TYPE data, DEPEND_0 Epoch, LABL_PTR_1 to ``B_raw_labl`` /
``B_corrected_labl``), the label variables (CDF_CHAR [3], metadata). With ``bias`` also
``B_bias`` (the total bias applied), ``B_onboard`` (the bias already subtracted on board) and
``B_residual`` (bias - onboard), the CSV's ``bias_*``, ``ob_*`` and ``residual_*``, each with
the same attributes and its label variable. The applied estimate ids,
methods and validity ranges are global attributes (``magbias_estimate_ids``,
``magbias_methods``, ``magbias_validity``) and attributes of ``B_corrected``
(``magbias_applied_ids``, ``magbias_applied_methods``, ``magbias_applied_validity``,
``magbias_terms_applied``).

cdflib writes a variable's data in one call; to keep memory bounded the variables are defined
first and their records then appended block by block through cdflib's record-block writer
(``_write_var_data_sparse``, one VVR per block and variable), so only one chunk is in memory.
TT2000 comes from a vectorised conversion with cdflib's leap second table (its own per-sample
conversion takes ~17 us a sample).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from cdflib import cdfepoch, cdfwrite
from numpy.typing import NDArray

from .common import BIAS_QUANTITIES, Chunk, ProductMeta, bias_vectors, unix_to_ns

#: 2000-01-01T11:58:55.816 UTC, the TT2000 origin (J2000 TT) in Unix time
_J2000_UNIX_S = 946_727_935
_J2000_UNIX_FRAC_NS = 816_000_000
#: TAI - UTC at J2000
_DAT_J2000_S = 32
FILLVAL_DOUBLE = -1.0e31
FILLVAL_TT2000 = -9_223_372_036_854_775_808
#: the CDF variables of ``BIAS_QUANTITIES`` (bias, ob, residual), in that order
BIAS_VARIABLES = ("B_bias", "B_onboard", "B_residual")


def _leap_table() -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(Unix second at which TAI-UTC changes, new TAI-UTC) since 1972 (integral leap seconds),
    from cdflib's table (CDFLeapSeconds.txt)."""
    import datetime as dt

    starts, dat = [], []
    for y, m, d, value, drift1, drift2 in cdfepoch.LTS:
        if drift1 == 0.0 and drift2 == 0.0 and y >= 1972:
            starts.append(int(dt.datetime(int(y), int(m), int(d), tzinfo=dt.UTC).timestamp()))
            dat.append(int(value))
    return np.asarray(starts, dtype=np.int64), np.asarray(dat, dtype=np.int64)


_LEAP_STARTS, _LEAP_DAT = _leap_table()


def unix_to_tt2000(t_unix: NDArray[np.float64]) -> NDArray[np.int64]:
    """Unix seconds (UTC) to CDF TT2000 nanoseconds: SI nanoseconds since J2000 TT, with every
    leap second between. Times before 1972 are refused (TAI-UTC was not integral)."""
    if t_unix.size and float(np.min(t_unix)) < float(_LEAP_STARTS[0]):
        raise ValueError("CDF TT2000 export needs times from 1972 on")
    idx = np.searchsorted(_LEAP_STARTS, np.floor(t_unix), side="right") - 1
    leap_ns = (_LEAP_DAT[idx] - _DAT_J2000_S) * 1_000_000_000
    ns = unix_to_ns(t_unix) - (_J2000_UNIX_S * 1_000_000_000 + _J2000_UNIX_FRAC_NS)
    out: NDArray[np.int64] = ns + leap_ns
    return out


def _entries(values: dict[str, Any]) -> dict[str, dict[int, Any]]:
    out: dict[str, dict[int, Any]] = {}
    for k, v in values.items():
        items = v if isinstance(v, list) else [v]
        out[k] = {i: x for i, x in enumerate(items)} if items else {0: " "}
    return out


def _global_attrs(meta: ProductMeta) -> dict[str, Any]:
    name = meta.spacecraft_name
    validity = [f"{e['id']}: {e['valid_from']}/{e['valid_to']}" for e in meta.estimates]
    return {
        "Project": "magbias",
        "Source_name": f"{name}>NORAD {meta.norad_id}",
        "Discipline": "Space Physics>Magnetospheric Science",
        "Data_type": "L2>corrected magnetometer field",
        "Descriptor": "MAG>Magnetometer",
        "Data_version": "1",
        "Logical_source": f"{name.lower()}_l2_mag",
        "Logical_file_id": f"{name.lower()}_l2_mag_{meta.generated[:10].replace('-', '')}_v1",
        "Logical_source_description": "magnetometer field, raw and bias-corrected",
        "Mission_group": name,
        "Instrument_type": "Magnetic Fields (space)",
        "PI_name": "magbias",
        "PI_affiliation": "magbias",
        "TEXT": "corrected = (I + D)^-1 (raw - bias(t) - K (h - h_ref)), the terms listed in "
        "magbias_applied_terms (magbias_correction: bias, bias+regressors or full), from the "
        "estimates listed in magbias_estimate_ids (methods magbias_methods, validity "
        "magbias_validity)",
        "Generated_by": "magbias",
        "Generation_date": meta.generated,
        "magbias_spacecraft_id": str(meta.spacecraft_id),
        "magbias_estimate_ids": [str(i) for i in meta.estimate_ids] or ["none"],
        "magbias_methods": meta.methods or ["none"],
        "magbias_validity": validity or ["none"],
        "magbias_correction": meta.correction,
        "magbias_applied_terms": _terms_entries(meta) or ["none"],
        "magbias_regressors_missing": [
            f"pass {m['pass_id']}: estimate {m['estimate_id']} needs {','.join(m['columns'])} "
            "(bias only)"
            for m in meta.regressors_missing
        ]
        or ["none"],
        "magbias_uncorrected": [
            f"{u['mode'] + ':' if u['mode'] else ''}{u['axis']} {u['from']}/{u['to']}"
            for u in meta.uncorrected
        ]
        or ["none"],
    }


def _terms_entries(meta: ProductMeta) -> list[str]:
    """``12: bias,regressors:temperature,scale`` per applied estimate."""
    return [f"{e['id']}: {','.join(e.get('terms', ['bias']))}" for e in meta.estimates]


def _vector_attrs(meta: ProductMeta, name: str, what: str) -> dict[str, Any]:
    rng = float(meta.sensor_range_nT)
    return {
        "FIELDNAM": name,
        "CATDESC": what,
        "VAR_TYPE": "data",
        "DEPEND_0": "Epoch",
        "LABL_PTR_1": f"{name}_labl",
        "UNITS": "nT",
        "SI_conversion": "1.0e-9>T",
        "FILLVAL": [FILLVAL_DOUBLE, "CDF_DOUBLE"],
        "VALIDMIN": [-2.0 * rng, "CDF_DOUBLE"],
        "VALIDMAX": [2.0 * rng, "CDF_DOUBLE"],
        "SCALEMIN": [-rng, "CDF_DOUBLE"],
        "SCALEMAX": [rng, "CDF_DOUBLE"],
        "DISPLAY_TYPE": "time_series",
        "FORMAT": "F12.3",
        "COORDINATE_SYSTEM": "magnetometer",
    }


def _tt2000_bound(unix: float) -> int:
    if not np.isfinite(unix):
        return -FILLVAL_TT2000 - 1
    return int(unix_to_tt2000(np.array([unix]))[0])


def _define_epoch(cdf: cdfwrite.CDF, meta: ProductMeta) -> None:
    cdf.write_var(
        {
            "Variable": "Epoch",
            "Data_Type": cdfwrite.CDF.CDF_TIME_TT2000,
            "Num_Elements": 1,
            "Rec_Vary": True,
            "Dim_Sizes": [],
        },
        var_attrs={
            "FIELDNAM": "Epoch",
            "CATDESC": "sample time, TT2000",
            "VAR_TYPE": "support_data",
            "UNITS": "ns",
            "TIME_BASE": "J2000",
            "TIME_SCALE": "Terrestrial Time",
            "MONOTON": "INCREASE",
            "FILLVAL": [FILLVAL_TT2000, "CDF_TIME_TT2000"],
            "VALIDMIN": [_tt2000_bound(meta.from_unix), "CDF_TIME_TT2000"],
            "VALIDMAX": [_tt2000_bound(meta.to_unix), "CDF_TIME_TT2000"],
        },
    )


def _define_vector(cdf: cdfwrite.CDF, name: str, what: str, attrs: dict[str, Any]) -> None:
    """A (records, 3) double variable and its label variable (LABL_PTR_1)."""
    vec_spec = {"Data_Type": cdfwrite.CDF.CDF_DOUBLE, "Num_Elements": 1, "Rec_Vary": True}
    cdf.write_var({**vec_spec, "Variable": name, "Dim_Sizes": [3]}, var_attrs=attrs)
    labels = np.array([f"B{a} {name[2:]}".ljust(14) for a in "xyz"])
    cdf.write_var(
        {
            "Variable": f"{name}_labl",
            "Data_Type": cdfwrite.CDF.CDF_CHAR,
            "Num_Elements": 14,
            "Rec_Vary": False,
            "Dim_Sizes": [3],
        },
        var_attrs={
            "FIELDNAM": f"{name}_labl",
            "CATDESC": f"labels of {what}",
            "VAR_TYPE": "metadata",
        },
        var_data=labels,
    )


def _append_records(cdf: cdfwrite.CDF, chunks: Iterable[Chunk], bias: bool) -> int:
    """Append every chunk's records to the defined variables, block by block."""
    vectors = ("B_raw", "B_corrected", *(BIAS_VARIABLES if bias else ()))
    nums = {n: cdf.zvars.index(n) for n in ("Epoch", *vectors)}
    double = cdfwrite.CDF.CDF_DOUBLE
    total = 0
    with cdf.path.open("rb+") as f:
        for chunk in chunks:
            t, raw, corr = chunk[0], chunk[1], chunk[2]
            n = t.shape[0]
            if n == 0:
                continue
            block = (total, total + n - 1)
            values = [raw, corr, *(bias_vectors(chunk) if bias else ())]
            columns = [("Epoch", cdfwrite.CDF.CDF_TIME_TT2000, unix_to_tt2000(t))]
            columns += [
                (name, double, np.ascontiguousarray(v, dtype=np.float64))
                for name, v in zip(vectors, values, strict=True)
            ]
            for name, dtype, data in columns:
                f.seek(0, 2)
                cdf._write_var_data_sparse(f, True, nums[name], dtype, 1, True, (*block, data))
            total += n
    return total


def write_cdf(path: Path, chunks: Iterable[Chunk], meta: ProductMeta, *, bias: bool = False) -> int:
    """Write the product to ``path``; returns the number of samples. ``bias``: also the
    per-sample bias variables (module docstring)."""
    path.unlink(missing_ok=True)
    corrected_attrs = _vector_attrs(meta, "B_corrected", "magnetic field, bias-corrected")
    corrected_attrs["magbias_applied_ids"] = " ".join(map(str, meta.estimate_ids)) or "none"
    corrected_attrs["magbias_applied_methods"] = " ".join(meta.methods) or "none"
    # CDF attribute names are shared by both scopes: this one may not repeat a global name
    corrected_attrs["magbias_terms_applied"] = "; ".join(_terms_entries(meta)) or "none"
    corrected_attrs["magbias_applied_validity"] = (
        "; ".join(f"{e['id']}: {e['valid_from']}/{e['valid_to']}" for e in meta.estimates) or "none"
    )
    with cdfwrite.CDF(path, cdf_spec={"Majority": "row_major"}) as cdf:
        cdf.write_globalattrs(_entries(_global_attrs(meta)))
        _define_epoch(cdf, meta)
        raw_what = "magnetic field as measured"
        _define_vector(cdf, "B_raw", raw_what, _vector_attrs(meta, "B_raw", raw_what))
        _define_vector(cdf, "B_corrected", "magnetic field, bias-corrected", corrected_attrs)
        if bias:
            for name, (_, what) in zip(BIAS_VARIABLES, BIAS_QUANTITIES, strict=True):
                _define_vector(cdf, name, what, _vector_attrs(meta, name, what))
        return _append_records(cdf, chunks, bias)
