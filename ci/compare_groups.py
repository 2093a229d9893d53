#!/usr/bin/env python3
"""Compares pairs of groups of a reduced study: bottom-row stress profiles and angles of repose.

For the insertion-rate study (`studies/rate.json`): does pouring at rate R change the pre state
beyond the replica scatter compared with R/2? For every pair "a:b" it prints, per stress
component of the bottom row, the largest |z| over the boxes both groups fill, where
z = (mean_a - mean_b) / sqrt(sem_a^2 + sem_b^2), and chi^2/dof over those boxes; and the angle
of repose of both groups (mean ± standard error over replicas) with its z.

    python ci/compare_groups.py runs/rate line-200:line-100 line-100:line-50

Reads `<output>/reduced/profiles.parquet` and `reduced/summary.json` (written by `study run`
or `study reduce`); needs polars.
"""

import json
import math
import sys
from pathlib import Path

import polars as pl


def angle(summary, group, state):
    for g in summary["groups"]:
        if g["group"] != group:
            continue
        for s in g["states"]:
            if s["state"] == state:
                a = s["angle_mean_deg"]
                sem = a["sd"] / math.sqrt(a["n"]) if a["sd"] is not None else float("nan")
                return a["mean"], sem, a["n"]
    raise SystemExit(f"group {group!r} has no state {state!r} in summary.json")


def main(argv):
    if len(argv) < 3:
        raise SystemExit(__doc__)
    out = Path(argv[1])
    state = "pre"
    profiles = pl.read_parquet(out / "reduced" / "profiles.parquet").filter(
        (pl.col("method") == "stress") & (pl.col("from_state") == state)
    )
    summary = json.loads((out / "reduced" / "summary.json").read_text())
    print(f"| pair ({state} state) | component | boxes | max abs z | chi2/dof "
          "| angle a (deg) | angle b (deg) | z angle |")
    print("|---|---|---|---|---|---|---|---|")
    for pair in argv[2:]:
        a, b = pair.split(":")
        pa = profiles.filter(pl.col("group") == a)
        pb = profiles.filter(pl.col("group") == b)
        if pa.is_empty() or pb.is_empty():
            raise SystemExit(f"no bottom-row profile for {a if pa.is_empty() else b!r} in {out}")
        (ma, sa, na), (mb, sb, nb) = angle(summary, a, state), angle(summary, b, state)
        z_angle = (ma - mb) / math.hypot(sa, sb)
        for comp in ["sxx", "syy", "sxy"]:
            j = pa.filter(pl.col("component") == comp).join(
                pb.filter(pl.col("component") == comp), on="ix", suffix="_b"
            )
            j = j.filter(pl.col("sem").is_finite() & pl.col("sem_b").is_finite())
            j = j.with_columns(
                ((pl.col("mean") - pl.col("mean_b"))
                 / (pl.col("sem") ** 2 + pl.col("sem_b") ** 2).sqrt()).alias("z")
            ).filter(pl.col("z").is_finite())
            if j.is_empty():
                continue
            zmax = j["z"].abs().max()
            chi2 = (j["z"] ** 2).sum() / j.height
            print(f"| {a} vs {b} | {comp} | {j.height} | {zmax:.2f} | {chi2:.2f} "
                  f"| {ma:.1f} ± {sa:.1f} (n={na}) | {mb:.1f} ± {sb:.1f} (n={nb}) "
                  f"| {z_angle:+.2f} |")


if __name__ == "__main__":
    main(sys.argv)
