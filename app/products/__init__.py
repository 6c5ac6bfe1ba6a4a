"""Data products written chunk by chunk: Apache Parquet (pyarrow) and CDF with ISTP
attributes (cdflib), from the same raw/corrected stream as ``GET /corrected``."""
