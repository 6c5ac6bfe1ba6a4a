"""The Parquet writer alone, on synthetic chunks: mode labels in runs crossing chunk and row
group boundaries read back as written, one dictionary per row group; the float columns are
byte-stream-split (not dictionary-encoded), the times delta-encoded; times and values
round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from app.products import parquet as pq_product
from app.products.common import Chunk, ProductMeta, unix_to_ns
from tests.helpers.factories import T0_UNIX


def _chunks(n: int, size: int) -> tuple[list[Chunk], np.ndarray]:
    rng = np.random.default_rng(7)
    t = T0_UNIX + 0.1 * np.arange(n)
    raw = rng.normal(0.0, 3e4, (n, 3))
    corr = raw - np.array([1.0, -2.0, 3.5])
    labels = np.array(["earth", "sun", "target-α", "earth-pointing"])
    runs = rng.integers(1, 900, n)
    mode = labels[np.repeat(rng.integers(0, 4, n), runs)[:n]]
    parts = [
        (t[a : a + size], raw[a : a + size], corr[a : a + size], mode[a : a + size])
        for a in range(0, n, size)
    ]
    return parts, np.concatenate([t[:, None], raw, corr], axis=1)


def test_rows_round_trip_across_row_groups(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pq_product, "ROW_GROUP_ROWS", 5000)
    parts, ref = _chunks(23_456, 1_777)
    meta = ProductMeta(1, "X", 1, 65000.0, T0_UNIX, T0_UNIX + 3000.0)
    out = tmp_path / "x.parquet"
    assert pq_product.write_parquet(out, parts, meta) == 23_456
    f = pq.ParquetFile(out)
    assert f.metadata.num_row_groups == 5  # 4 of 5,332 rows (3 chunks each) and the rest
    table = f.read()
    mode = np.concatenate([p[3] for p in parts])
    assert table.column("mode").to_pylist() == mode.tolist()
    ns = table.column("time").cast("int64").to_numpy()
    np.testing.assert_array_equal(ns, unix_to_ns(ref[:, 0]))
    names = ["bx_raw", "by_raw", "bz_raw", "bx", "by", "bz"]
    got = np.stack([table.column(c).to_numpy() for c in names], axis=1)
    np.testing.assert_array_equal(got, ref[:, 1:])
    rg = f.metadata.row_group(0)
    by_name = {rg.column(i).path_in_schema: rg.column(i) for i in range(rg.num_columns)}
    assert "PLAIN_DICTIONARY" in by_name["mode"].encodings or (
        "RLE_DICTIONARY" in by_name["mode"].encodings
    )
    for c in names:
        assert not any("DICTIONARY" in e for e in by_name[c].encodings), by_name[c].encodings
        assert "BYTE_STREAM_SPLIT" in by_name[c].encodings
    assert "DELTA_BINARY_PACKED" in by_name["time"].encodings


def test_an_empty_product_has_the_schema(tmp_path: Path) -> None:
    meta = ProductMeta(1, "X", 1, 65000.0, T0_UNIX, T0_UNIX + 1.0)
    out = tmp_path / "e.parquet"
    assert pq_product.write_parquet(out, [], meta) == 0
    table = pq.read_table(out)
    assert table.num_rows == 0 and "mode" in table.column_names
