#!/usr/bin/env python3
"""Angles of repose of a study's piles, per group: flank fit and triangle base angle.

For every group of a study output directory it prints, for the chosen state (default "pre"),
the flank-fit mean angle and the triangle base angle (job.json `angle_of_repose`: `mean_deg`,
`triangle_mean_deg`), the particles that remain and the apex height: the mean over the done
replicas with a 95 % Student-t interval (half-width; "n/a" with one replica), and the
per-replica values.

    python ci/angles.py /var/tmp/runs/repose [state]

Reads only `jobs/*/job.json`; needs nothing beyond the standard library.
"""

import json
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path

# Two-sided 95 % Student-t quantiles by degrees of freedom (1..30).
T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
       2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
       2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def interval(values):
    """Mean and 95 % t half-width (None with fewer than two values)."""
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, None
    t = T95[min(len(values) - 1, len(T95)) - 1]
    return mean, t * statistics.stdev(values) / math.sqrt(len(values))


def fmt(values, digits=1):
    if not values:
        return "—"
    mean, half = interval(values)
    each = ", ".join(f"{v:.{digits}f}" for v in values)
    spread = "n/a" if half is None else f"{half:.{digits}f}"
    return f"{mean:.{digits}f} ± {spread} ({each})"


def main(argv):
    if len(argv) < 2:
        raise SystemExit(__doc__)
    out = Path(argv[1])
    state = argv[2] if len(argv) > 2 else "pre"
    rows = defaultdict(lambda: defaultdict(list))
    for path in sorted(out.glob("jobs/*/job.json")):
        record = json.loads(path.read_text())
        if record.get("status") != "done":
            continue
        for s in record["states"]:
            if s["name"] != state:
                continue
            a = s["angle_of_repose"]
            g = rows[record["group"]]
            for key, value in [("flank", a.get("mean_deg")),
                               ("triangle", a.get("triangle_mean_deg")),
                               ("particles", s.get("particles")),
                               ("apex_mm", None if a.get("apex_height") is None
                                else 1000 * a["apex_height"])]:
                if value is not None:
                    g[key].append(float(value))
    if not rows:
        raise SystemExit(f"no done job with a state {state!r} under {out}/jobs")
    print(f"| group | replicas | flank fit, ° | triangle base angle, ° | particles | apex, mm |")
    print("|---|---|---|---|---|---|")
    for group in sorted(rows):
        g = rows[group]
        n = len(g["particles"])
        print(f"| {group} | {n} | {fmt(g['flank'])} | {fmt(g['triangle'])} | "
              f"{fmt(g['particles'], 0)} | {fmt(g['apex_mm'], 0)} |")


if __name__ == "__main__":
    main(sys.argv)
