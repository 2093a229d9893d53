#!/usr/bin/env python3
"""Compares the stored states of two sandpile study outputs column by column, bit for bit.

Usage: python ci/compare_states.py <reference output> <other output>

Every jobs/<id>/<state>/particles.parquet and contacts.parquet of the reference must exist in
the other output with the same column names, types and values: floats compared by their bit
patterns (so -0.0 vs 0.0 or two NaN payloads count as different), lists by offsets and values.
File metadata (host, times, ...) is not compared. Exit 0 when all match, 1 otherwise.
"""

import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def bits(arr):
    """A comparable, bit-exact representation of an Arrow array."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks() if arr.num_chunks else pa.array([], type=arr.type)
    nulls = arr.is_null().to_pylist()
    t = arr.type
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        lengths = arr.value_lengths().to_pylist()
        return ("list", nulls, lengths, bits(arr.flatten()))
    if pa.types.is_floating(t):
        values = arr.fill_null(0).to_numpy(zero_copy_only=False)
        width = {2: np.uint16, 4: np.uint32, 8: np.uint64}[values.dtype.itemsize]
        return ("float", nulls, values.view(width).tobytes())
    return ("plain", nulls, arr.to_pylist())


def main(ref, other):
    ref, other = Path(ref), Path(other)
    files = sorted(
        p.relative_to(ref)
        for name in ("particles.parquet", "contacts.parquet")
        for p in ref.glob(f"jobs/*/*/{name}")
    )
    if not files:
        print(f"compare: no stored states under {ref}/jobs")
        return 1
    failures = []
    for rel in files:
        b_path = other / rel
        if not b_path.exists():
            failures.append(f"{rel}: missing in {other}")
            continue
        a, b = pq.read_table(ref / rel), pq.read_table(b_path)
        if a.schema.remove_metadata() != b.schema.remove_metadata():
            failures.append(f"{rel}: schemas differ:\n{a.schema}\nvs\n{b.schema}")
            continue
        if a.num_rows != b.num_rows:
            failures.append(f"{rel}: {a.num_rows} vs {b.num_rows} rows")
            continue
        for name in a.column_names:
            if bits(a.column(name)) != bits(b.column(name)):
                failures.append(f"{rel}: column {name} differs")
    for f in failures:
        print(f"compare: FAIL {f}")
    states = len({rel.parent for rel in files})
    print(f"compare: {len(files)} files of {states} states, {len(failures)} differences")
    return 1 if failures else 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
