#!/usr/bin/env python3
"""Opens the outputs of a finished sandpile study with polars AND pandas (pyarrow engine) and
checks columns, dtypes, row counts against job.json, provenance metadata, and that the polygon
vertices round-trip (each polygon's shoelace area and centroid equal the stored area and
centre of mass, corners counter-clockwise, and both libraries read identical lists).

Usage: python ci/check_outputs.py <study output directory>
Exit status 0 when every check passes; otherwise every failure is listed.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import polars as pl
import pyarrow.parquet as pq

PARTICLE_COLUMNS = {
    "id": pl.UInt32,
    "fixed": pl.Boolean,
    **{c: pl.Float64 for c in ["x", "y", "theta", "vx", "vy", "omega", "area", "mass", "inertia"]},
    "vertices_x": pl.List(pl.Float64),
    "vertices_y": pl.List(pl.Float64),
    # particle stress (issue 5), appended by the study's state writer
    **{c: pl.Float64 for c in ["sxx", "sxy", "syx", "syy"]},
}
CONTACT_COLUMNS = {
    "i": pl.UInt32,
    "j": pl.UInt32,
    **{
        c: pl.Float64
        for c in ["sx", "sy", "nx", "ny", "overlap_area", "char_length", "fn", "ft", "fx", "fy", "mu_eff"]
    },
}
BOX_COLUMNS = {
    "state": pl.String,
    "ix": pl.Int32,
    "iy": pl.Int32,
    **{c: pl.Float64 for c in ["x0", "y0", "x1", "y1", "xc", "yc"]},
    "n_particles": pl.UInt32,
    **{c: pl.Float64 for c in ["solid_fraction", "sxx", "sxy", "syx", "syy"]},
}
STRAIN_COLUMNS = {
    "from_state": pl.String,
    "to_state": pl.String,
    "method": pl.String,
    "ix": pl.Int32,
    "iy": pl.Int32,
    **{c: pl.Float64 for c in ["x0", "y0", "x1", "y1", "xc", "yc"]},
    "n_used": pl.UInt32,
    **{
        c: pl.Float64
        for c in ["dux_dx", "dux_dy", "duy_dx", "duy_dy", "uxx", "uyy", "uxy", "rotation"]
    },
    "flag": pl.String,
    "x_at": pl.Float64,
    "y_at": pl.Float64,
}
PANDAS_KINDS = {pl.UInt32: "uint32", pl.Int32: "int32", pl.Boolean: "bool", pl.Float64: "float64"}
METHODS = {"cambou", "cundall", "liao", "derivative", "derivative_box_means"}

failures = []


def check(ok, message):
    if not ok:
        failures.append(message)
    return ok


def check_columns(path, df, expected):
    """polars frame: every expected column with its dtype."""
    for name, dtype in expected.items():
        if check(name in df.columns, f"{path}: missing column {name}"):
            check(df.schema[name] == dtype, f"{path}: {name} is {df.schema[name]}, expected {dtype}")


def check_pandas(path, pdf, expected, rows):
    check(len(pdf) == rows, f"{path}: pandas reads {len(pdf)} rows, polars {rows}")
    for name, dtype in expected.items():
        if not check(name in pdf.columns, f"{path}: pandas misses column {name}"):
            continue
        kind = PANDAS_KINDS.get(dtype)
        if kind is not None:
            check(str(pdf[name].dtype) == kind, f"{path}: pandas {name} is {pdf[name].dtype}, expected {kind}")


def check_provenance(path, job, state=None):
    """Provenance in both places: Arrow schema metadata (pyarrow) and file key-value metadata
    (polars)."""
    arrow_meta = {k.decode(): v.decode() for k, v in (pq.read_schema(path).metadata or {}).items()}
    file_meta = pl.read_parquet_metadata(path)
    for meta, where in [(arrow_meta, "pyarrow schema metadata"), (file_meta, "polars file metadata")]:
        if not check("sandpile.params" in meta, f"{path}: no sandpile.params in the {where}"):
            continue
        check(json.loads(meta["sandpile.params"]) == job["spec"], f"{path}: sandpile.params differs from job.json")
        check(meta.get("sandpile.job_id") == job["job_id"], f"{path}: sandpile.job_id in the {where}")
        check(meta.get("sandpile.code_version", "").startswith("sandpile "), f"{path}: code version")
        if state is not None:
            check(meta.get("sandpile.state") == state["name"], f"{path}: sandpile.state")
            check(float(meta.get("sandpile.time", "nan")) == state["time"], f"{path}: sandpile.time")
            check(float(meta.get("sandpile.gravity", "nan")) == state["gravity"], f"{path}: sandpile.gravity")


def shoelace(xs, ys):
    """Area and centroid of a polygon."""
    x, y = np.asarray(xs), np.asarray(ys)
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    cx = ((x + xn) * cross).sum() / (6 * area)
    cy = ((y + yn) * cross).sum() / (6 * area)
    return area, cx, cy


def check_vertices(path, df, pdf):
    d = df.select(["id", "x", "y", "area", "vertices_x", "vertices_y"]).to_dict(as_series=False)
    scale = math.sqrt(max(d["area"])) if d["area"] else 1.0
    bad = 0
    for k in range(len(d["id"])):
        vx, vy = d["vertices_x"][k], d["vertices_y"][k]
        # pandas (pyarrow) must read the very same numbers.
        if list(pdf["vertices_x"].iloc[k]) != vx or list(pdf["vertices_y"].iloc[k]) != vy:
            failures.append(f"{path}: particle {d['id'][k]}: pandas and polars vertex lists differ")
            bad += 1
        if len(vx) < 3 or len(vx) != len(vy):
            failures.append(f"{path}: particle {d['id'][k]}: {len(vx)}/{len(vy)} vertices")
            bad += 1
            continue
        area, cx, cy = shoelace(vx, vy)
        if not (area > 0 and abs(area - d["area"][k]) <= 1e-9 * d["area"][k]):
            failures.append(f"{path}: particle {d['id'][k]}: shoelace area {area} vs area {d['area'][k]}")
            bad += 1
        if abs(cx - d["x"][k]) > 1e-9 * scale or abs(cy - d["y"][k]) > 1e-9 * scale:
            failures.append(f"{path}: particle {d['id'][k]}: centroid ({cx}, {cy}) vs ({d['x'][k]}, {d['y'][k]})")
            bad += 1
        if bad > 10:
            failures.append(f"{path}: more vertex failures not shown")
            return


def check_state(job_dir, job, state):
    state_dir = job_dir / state["name"]
    ppath, cpath = state_dir / "particles.parquet", state_dir / "contacts.parquet"
    particles = pl.read_parquet(ppath)
    contacts = pl.read_parquet(cpath)
    check_columns(ppath, particles, PARTICLE_COLUMNS)
    check_columns(cpath, contacts, CONTACT_COLUMNS)
    movable = particles.filter(~pl.col("fixed")).height
    check(movable == state["particles"], f"{ppath}: {movable} movable particles, job.json says {state['particles']}")
    check(contacts.height == state["contacts"], f"{cpath}: {contacts.height} rows, job.json says {state['contacts']}")
    check(particles["id"].is_sorted() and particles["id"].n_unique() == particles.height, f"{ppath}: ids not sorted/unique")
    pparticles = pd.read_parquet(ppath, engine="pyarrow")
    pcontacts = pd.read_parquet(cpath, engine="pyarrow")
    check_pandas(ppath, pparticles, PARTICLE_COLUMNS, particles.height)
    check_pandas(cpath, pcontacts, CONTACT_COLUMNS, contacts.height)
    check_vertices(ppath, particles, pparticles)
    check_provenance(ppath, job, state)
    check_provenance(cpath, job, state)
    # Contacts name existing particles.
    ids = set(particles["id"].to_list())
    check(set(contacts["i"].to_list()) <= ids and set(contacts["j"].to_list()) <= ids, f"{cpath}: unknown particle ids")
    return particles.height, contacts.height


def check_analysis(job_dir, job):
    analysis = job.get("analysis")
    if not check(analysis is not None, f"{job_dir}: job.json has no analysis"):
        return
    bpath, spath = job_dir / "analysis" / "boxes.parquet", job_dir / "analysis" / "strain.parquet"
    boxes, strain = pl.read_parquet(bpath), pl.read_parquet(spath)
    check_columns(bpath, boxes, BOX_COLUMNS)
    check_columns(spath, strain, STRAIN_COLUMNS)
    check(boxes.height == analysis["box_rows"], f"{bpath}: {boxes.height} rows, job.json says {analysis['box_rows']}")
    check(strain.height == analysis["strain_rows"], f"{spath}: {strain.height} rows, job.json says {analysis['strain_rows']}")
    check(set(boxes["state"].unique().to_list()) == {s["name"] for s in job["states"]}, f"{bpath}: states")
    check(set(strain["method"].unique().to_list()) == METHODS, f"{spath}: methods {strain['method'].unique().to_list()}")
    ok = strain.filter(pl.col("flag").is_in(["ok", "one_sided"]))
    check(ok.height > 0, f"{spath}: no box has a valid strain")
    check(ok.select(pl.col("uyy").is_nan().any()).item() is False, f"{spath}: NaN strain in a box flagged ok")
    check_pandas(bpath, pd.read_parquet(bpath, engine="pyarrow"), BOX_COLUMNS, boxes.height)
    check_pandas(spath, pd.read_parquet(spath, engine="pyarrow"), STRAIN_COLUMNS, strain.height)
    check_provenance(bpath, job)
    check_provenance(spath, job)


PROFILE_COLUMNS = {
    "group": pl.String,
    "from_state": pl.String,
    "to_state": pl.String,
    "method": pl.String,
    "component": pl.String,
    "ix": pl.Int32,
    "x": pl.Float64,
    "mean": pl.Float64,
    "sem": pl.Float64,
    "n": pl.UInt32,
}


def check_reduced(output):
    """The study-level tables (issue 6): polars and pandas open them with the documented columns."""
    reduced = output / "reduced"
    for name, expected in [("profiles.parquet", PROFILE_COLUMNS), ("fields.parquet", PROFILE_COLUMNS)]:
        path = reduced / name
        if not check(path.exists(), f"{path}: missing"):
            continue
        df = pl.read_parquet(path)
        check(df.height > 0, f"{path}: no rows")
        check_columns(path, df, expected)
        pdf = pd.read_parquet(path)
        check(len(pdf) == df.height, f"{path}: pandas reads {len(pdf)} rows, polars {df.height}")
        if name == "profiles.parquet":
            methods = set(df["method"].unique().to_list())
            check({"cambou", "cundall", "liao", "derivative", "stress"} <= methods, f"{path}: methods {methods}")
    check((reduced / "summary.json").exists(), f"{reduced}/summary.json: missing")
    check((output / "report.md").exists(), f"{output}/report.md: missing")
    # Every figure is a non-empty PNG of its kind's pixel size (IHDR width and height).
    sizes = {"strain_uyy_": (1200, 800), "stress_": (1400, 1500), "pile_": (1800, 1000), "mu_eff_": (1200, 800),
             "fields_": (1400, 1100), "rve_": (1200, 1200)}
    figures = sorted((output / "figures").glob("*.png"))
    check(len(figures) > 0, f"{output}/figures: no PNG")
    for path in figures:
        head = path.read_bytes()[:24]
        check(head[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG")
        width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        kind = next((k for k in sizes if path.name.startswith(k)), None)
        if check(kind is not None, f"{path}: unknown figure kind"):
            check((width, height) == sizes[kind], f"{path}: {width}x{height}, expected {sizes[kind]}")


def main(output):
    study = json.loads((output / "study.json").read_text())
    jobs = study["jobs"]
    check(len(jobs) > 0, f"{output}/study.json lists no jobs")
    for entry in jobs:
        check(entry["status"] == "done", f"job {entry['id']} is {entry['status']}: {entry.get('failure')}")
    totals = {}
    for entry in jobs:
        job_dir = output / "jobs" / entry["id"]
        job = json.loads((job_dir / "job.json").read_text())
        check(job["job_id"] == entry["id"], f"{job_dir}/job.json names {job['job_id']}")
        check(job["seed"] == job["spec"]["seed"], f"{job_dir}/job.json: seed")
        names = [s["name"] for s in job["states"]]
        expected = ["pre"] + [t["name"] for t in job["spec"]["relaxation"]["targets"]]
        check(names == expected, f"{job_dir}: states {names}, expected {expected}")
        for state in job["states"]:
            n, m = check_state(job_dir, job, state)
            totals[state["name"]] = totals.get(state["name"], 0) + n
        check_analysis(job_dir, job)
    # A directory scan sees whole files only (no stray temporaries): every state at once.
    for name, rows in totals.items():
        scanned = pl.scan_parquet(str(output / "jobs" / "*" / name / "particles.parquet")).select(pl.len()).collect().item()
        check(scanned == rows, f"scan of jobs/*/{name}/particles.parquet: {scanned} rows, expected {rows}")
    check_reduced(output)
    if failures:
        print(f"{len(failures)} check(s) failed:")
        for f in failures:
            print("  " + f)
        return 1
    print(
        f"ok: {len(jobs)} jobs in {output} read by polars {pl.__version__} and pandas {pd.__version__} "
        f"(pyarrow); states {', '.join(f'{k} ({v} particle rows)' for k, v in totals.items())}"
    )
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(Path(sys.argv[1])))
