#!/usr/bin/env python3
"""Largest differences of the contacts of two stored states of the same heap (e.g. two builds'
`study bench --steps 0 --state DIR` on the cached packing: the same input, so any difference
is the narrow phase's and the contact law's own).

Usage: python ci/compare_contacts.py <reference state dir> <other state dir>

Pairs are matched by particle ids (i, j). Prints, per column, the largest absolute difference,
the largest difference relative to the column's largest magnitude, and how many values differ
at all; pairs touching in one state only are counted and listed. Exit 0 always (a report).
"""

import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

COLUMNS = ["overlap_area", "sx", "sy", "nx", "ny", "char_length", "fn", "fn_elastic", "ft", "fx", "fy"]


def load(d):
    t = pq.read_table(Path(d) / "contacts.parquet").to_pydict()
    keys = list(zip(t["i"], t["j"]))
    return {k: n for n, k in enumerate(keys)}, {c: np.asarray(t[c], dtype=float) for c in COLUMNS}


def main(ref, other):
    ka, a = load(ref)
    kb, b = load(other)
    both = sorted(set(ka) & set(kb))
    only_a, only_b = sorted(set(ka) - set(kb)), sorted(set(kb) - set(ka))
    ia = np.array([ka[k] for k in both], dtype=int)
    ib = np.array([kb[k] for k in both], dtype=int)
    print(f"{len(both)} pairs in both, {len(only_a)} only in the reference, {len(only_b)} only in the other")
    for k in only_a[:5]:
        print(f"  only in the reference: {k}, area {a['overlap_area'][ka[k]]:.3e} m²")
    for k in only_b[:5]:
        print(f"  only in the other: {k}, area {b['overlap_area'][kb[k]]:.3e} m²")
    print(f"{'column':>13} {'max |diff|':>12} {'max |diff|/max|ref|':>20} {'largest rel. per pair':>22} {'differ':>7}")
    for c in COLUMNS:
        x, y = a[c][ia], b[c][ib]
        d = np.abs(x - y)
        scale = np.max(np.abs(x)) if len(x) else 0.0
        per_pair = d / np.maximum(np.abs(x), 1e-300)
        print(f"{c:>13} {d.max(initial=0):12.3e} {d.max(initial=0) / scale if scale else 0:20.3e} "
              f"{per_pair.max(initial=0):22.3e} {int(np.count_nonzero(d)):7d}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
