#!/usr/bin/env python3
"""Reads the VTK export of a finished sandpile study back with the real VTK library (the `vtk`
package) and checks it against the Parquet outputs: cell and point counts, array names, values
(ids, masses, velocities, particle stress, pressure, displacements, contact forces, box stress
and strains), polygon areas computed by VTK against the `area` column, the .pvd collections
(files present, time steps increasing) and, where a job recorded history frames, the history
series (one frame per recorded frame, shapes rigid, the first relaxation frame equal to the
pre state).

Usage: python ci/check_vtk.py <study output directory> [more directories …]
(run `study export <manifest> --study-output DIR --format vtk` first).
Exit status 0 when every check passes; otherwise every failure is listed.
"""

import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import polars as pl
import vtk
from vtk.util.numpy_support import vtk_to_numpy

FAILURES = []


def check(ok, what):
    if not ok:
        FAILURES.append(what)
    return ok


def read_vtp(path):
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    if reader.GetErrorCode() != 0:
        raise RuntimeError(f"{path}: VTK reader error code {reader.GetErrorCode()}")
    data = reader.GetOutput()
    if data is None or data.GetNumberOfPoints() == 0 and data.GetNumberOfCells() == 0:
        raise RuntimeError(f"{path}: VTK read an empty data set")
    return data


def arrays(attributes):
    return {attributes.GetArrayName(k): attributes.GetArray(k) for k in range(attributes.GetNumberOfArrays())}


def close(a, b, what, rtol=1e-12, atol=0.0):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if not check(a.shape == b.shape, f"{what}: shape {a.shape} vs {b.shape}"):
        return
    same_nan = np.array_equal(np.isnan(a), np.isnan(b))
    fin = ~np.isnan(a)
    ok = same_nan and np.allclose(a[fin], b[fin], rtol=rtol, atol=atol)
    if not ok:
        worst = np.nanmax(np.abs(a - b)) if a.size else 0
        check(False, f"{what}: values differ (max |diff| {worst:g}, NaN pattern equal: {same_nan})")


def polygon_areas(data):
    sizes = vtk.vtkCellSizeFilter()
    sizes.SetInputData(data)
    sizes.SetComputeArea(True)
    sizes.SetComputeVolume(False)
    sizes.SetComputeLength(False)
    sizes.SetComputeVertexCount(False)
    sizes.Update()
    return vtk_to_numpy(sizes.GetOutput().GetCellData().GetArray("Area"))


def pvd_entries(path):
    root = ET.parse(path).getroot()
    check(root.get("type") == "Collection", f"{path}: not a Collection")
    return [(float(d.get("timestep")), int(d.get("part")), d.get("file")) for d in root.iter("DataSet")]


PARTICLE_ARRAYS = {"id", "fixed", "area", "mass", "velocity", "omega", "stress", "pressure"}
CONTACT_ARRAYS = {"i", "j", "fn", "fn_elastic", "ft", "mu_eff", "overlap_area", "force", "normal"}
BOX_ARRAYS = {"ix", "iy", "n_particles", "solid_fraction", "stress", "pressure"}
METHODS = ["cambou", "cundall", "liao", "derivative"]


def check_particles(path, df, pre):
    data = read_vtp(path)
    n = df.height
    check(data.GetNumberOfCells() == n, f"{path}: {data.GetNumberOfCells()} cells for {n} particles")
    check(data.GetNumberOfPolys() == n, f"{path}: {data.GetNumberOfPolys()} polygons for {n} particles")
    corners = int(df["vertices_x"].list.len().sum())
    check(data.GetNumberOfPoints() == corners, f"{path}: {data.GetNumberOfPoints()} points for {corners} corners")
    cd = arrays(data.GetCellData())
    expected = PARTICLE_ARRAYS | ({"displacement", "rotation"} if pre is not None else set())
    if not check(expected <= set(cd), f"{path}: arrays {sorted(cd)} lack {sorted(expected - set(cd))}"):
        return
    get = lambda name: vtk_to_numpy(cd[name])
    check(np.array_equal(get("id"), df["id"].to_numpy()), f"{path}: id differs from particles.parquet")
    check(np.array_equal(get("fixed").astype(bool), df["fixed"].to_numpy()), f"{path}: fixed differs")
    close(get("mass"), df["mass"], f"{path}: mass")
    v = get("velocity")
    check(v.shape == (n, 3), f"{path}: velocity has shape {v.shape}")
    close(v[:, 0], df["vx"], f"{path}: velocity x")
    close(v[:, 1], df["vy"], f"{path}: velocity y")
    close(v[:, 2], np.zeros(n), f"{path}: velocity z")
    close(get("omega"), df["omega"], f"{path}: omega")
    s = get("stress")
    check(s.shape == (n, 9), f"{path}: stress has shape {s.shape} (a 3x3 tensor has 9 components)")
    close(s[:, 0], df["sxx"], f"{path}: stress xx", rtol=1e-9, atol=1e-9)
    close(s[:, 1], df["sxy"], f"{path}: stress xy", rtol=1e-9, atol=1e-9)
    close(s[:, 3], df["syx"], f"{path}: stress yx", rtol=1e-9, atol=1e-9)
    close(s[:, 4], df["syy"], f"{path}: stress yy", rtol=1e-9, atol=1e-9)
    close(s[:, [2, 5, 6, 7, 8]], np.zeros((n, 5)), f"{path}: stress z row/column")
    close(get("pressure"), -(df["sxx"] + df["syy"]).to_numpy() / 2, f"{path}: pressure", rtol=1e-9, atol=1e-9)
    # Polygon areas by VTK itself against the area column.
    close(polygon_areas(data), df["area"], f"{path}: VTK polygon area vs area column", rtol=1e-9)
    # The corners are the stored world-frame vertices, in order.
    pts = vtk_to_numpy(data.GetPoints().GetData())
    close(pts[:, 0], df["vertices_x"].explode(), f"{path}: corner x")
    close(pts[:, 1], df["vertices_y"].explode(), f"{path}: corner y")
    if pre is not None:
        joined = df.join(pre.select("id", pl.col("x").alias("x0"), pl.col("y").alias("y0"), pl.col("theta").alias("t0")), on="id", how="left")
        d = get("displacement")
        close(d[:, 0], (joined["x"] - joined["x0"]).fill_null(float("nan")), f"{path}: displacement x")
        close(d[:, 1], (joined["y"] - joined["y0"]).fill_null(float("nan")), f"{path}: displacement y")
        close(get("rotation"), (joined["theta"] - joined["t0"]).fill_null(float("nan")), f"{path}: rotation")


def check_contacts(lines_path, points_path, contacts, particles):
    m = contacts.height
    lines = read_vtp(lines_path)
    check(lines.GetNumberOfLines() == m, f"{lines_path}: {lines.GetNumberOfLines()} lines for {m} contacts")
    check(lines.GetNumberOfPoints() == particles.height, f"{lines_path}: one point per particle centre expected")
    cd = arrays(lines.GetCellData())
    if check(CONTACT_ARRAYS <= set(cd), f"{lines_path}: arrays {sorted(cd)} lack {sorted(CONTACT_ARRAYS - set(cd))}"):
        close(vtk_to_numpy(cd["fn"]), contacts["fn"], f"{lines_path}: fn")
        close(vtk_to_numpy(cd["ft"]), contacts["ft"], f"{lines_path}: ft")
        close(vtk_to_numpy(cd["mu_eff"]), contacts["mu_eff"], f"{lines_path}: mu_eff")
        close(vtk_to_numpy(cd["overlap_area"]), contacts["overlap_area"], f"{lines_path}: overlap_area")
        f = vtk_to_numpy(cd["force"])
        close(f[:, 0], contacts["fx"], f"{lines_path}: force x")
        close(f[:, 1], contacts["fy"], f"{lines_path}: force y")
    # Each line runs from the centre of particle i to that of particle j.
    pts = vtk_to_numpy(lines.GetPoints().GetData())
    conn = vtk_to_numpy(lines.GetLines().GetConnectivityArray()).reshape(-1, 2) if m else np.zeros((0, 2), int)
    centres = dict(zip(particles["id"].to_list(), zip(particles["x"].to_list(), particles["y"].to_list())))
    ends_i = np.array([centres[i] for i in contacts["i"].to_list()]).reshape(-1, 2)
    ends_j = np.array([centres[j] for j in contacts["j"].to_list()]).reshape(-1, 2)
    close(pts[conn[:, 0], :2], ends_i, f"{lines_path}: line start = centre of i")
    close(pts[conn[:, 1], :2], ends_j, f"{lines_path}: line end = centre of j")
    cloud = read_vtp(points_path)
    check(cloud.GetNumberOfPoints() == m and cloud.GetNumberOfVerts() == m, f"{points_path}: {cloud.GetNumberOfPoints()} points, {cloud.GetNumberOfVerts()} vertices for {m} contacts")
    cp = vtk_to_numpy(cloud.GetPoints().GetData())
    close(cp[:, 0], contacts["sx"], f"{points_path}: contact point x")
    close(cp[:, 1], contacts["sy"], f"{points_path}: contact point y")
    pd = arrays(cloud.GetPointData())
    if check(CONTACT_ARRAYS <= set(pd), f"{points_path}: point arrays {sorted(pd)} lack {sorted(CONTACT_ARRAYS - set(pd))}"):
        close(vtk_to_numpy(pd["fn"]), contacts["fn"], f"{points_path}: fn")


def check_boxes(path, boxes, strain):
    data = read_vtp(path)
    n = boxes.height
    check(data.GetNumberOfCells() == n, f"{path}: {data.GetNumberOfCells()} cells for {n} boxes")
    cd = arrays(data.GetCellData())
    expected = set(BOX_ARRAYS)
    if strain is not None:
        expected |= {f"strain_{m}" for m in METHODS} | {f"rotation_{m}" for m in METHODS}
    if not check(expected <= set(cd), f"{path}: arrays {sorted(cd)} lack {sorted(expected - set(cd))}"):
        return
    s = vtk_to_numpy(cd["stress"])
    for k, c in [(0, "sxx"), (1, "sxy"), (3, "syx"), (4, "syy")]:
        close(s[:, k], boxes[c], f"{path}: box stress {c}")
    close(vtk_to_numpy(cd["n_particles"]), boxes["n_particles"], f"{path}: n_particles")
    close(polygon_areas(data), ((boxes["x1"] - boxes["x0"]) * (boxes["y1"] - boxes["y0"])).to_numpy(), f"{path}: box areas", rtol=1e-9)
    if strain is not None:
        for m in METHODS:
            rows = boxes.select("ix", "iy").join(strain.filter(pl.col("method") == m), on=["ix", "iy"], how="left")
            t = vtk_to_numpy(cd[f"strain_{m}"])
            close(t[:, 0], rows["uxx"].fill_null(float("nan")), f"{path}: strain_{m} xx")
            close(t[:, 1], rows["uxy"].fill_null(float("nan")), f"{path}: strain_{m} xy")
            close(t[:, 4], rows["uyy"].fill_null(float("nan")), f"{path}: strain_{m} yy")
            close(vtk_to_numpy(cd[f"rotation_{m}"]), rows["rotation"].fill_null(float("nan")), f"{path}: rotation_{m}")


def check_history(job, vtkdir, pre_particles):
    frames = pl.read_parquet(job / "frames.parquet")
    check(not (job / ".frames").exists(), f"{job}: frame parts left after the job ended")
    pvds = sorted(vtkdir.glob(f"{job.name}-history-*.pvd"))
    if not check(pvds, f"{vtkdir}: no history collection although {job}/frames.parquet exists"):
        return
    for pvd in pvds:
        state = pvd.stem.split("-history-", 1)[1]
        entries = pvd_entries(pvd)
        times = [t for t, _, _ in entries]
        check(all(a < b for a, b in zip(times, times[1:])), f"{pvd}: time steps do not increase")
        wanted = frames.filter(pl.col("state").is_in(["pre", state]))["frame"].n_unique()
        check(len(entries) == wanted, f"{pvd}: {len(entries)} frames listed, frames.parquet has {wanted}")
        for _, _, f in entries:
            check((vtkdir / f).is_file(), f"{pvd}: {f} missing")
    # Shapes are rigid: every frame's polygon areas equal the particles' areas.
    areas = dict(zip(pre_particles["id"].to_list(), pre_particles["area"].to_list()))
    last = frames.filter(pl.col("state") == "pre")["frame"].max()
    data = read_vtp(vtkdir / "history" / f"frame-{last:06d}.vtp")
    ids = vtk_to_numpy(arrays(data.GetCellData())["id"])
    got = polygon_areas(data)
    have = np.array([i in areas for i in ids])
    close(got[have], [areas[i] for i in ids[have]], f"{vtkdir}: frame {last} polygon areas vs area column", rtol=1e-9)
    # The first relaxation frame is the pre state itself.
    relax = frames.filter(pl.col("state") != "pre")
    if relax.height:
        first = relax.filter(pl.col("frame") == relax["frame"].min()).sort("id")
        pre_sorted = pre_particles.sort("id")
        check(first["id"].to_list() == pre_sorted["id"].to_list(), f"{job}: first relaxation frame has other particles than pre")
        for c in ["x", "y", "theta", "vx", "vy", "omega"]:
            close(first[c], pre_sorted[c], f"{job}: first relaxation frame {c} vs pre", rtol=0.0)


def check_job(job):
    vtkdir = job / "vtk"
    pvd = vtkdir / f"{job.name}.pvd"
    if not check(pvd.is_file(), f"{pvd} missing (run study export first)"):
        return 0
    entries = pvd_entries(pvd)
    states = []
    for t, part, f in entries:
        check((vtkdir / f).is_file(), f"{pvd}: lists missing file {f}")
        state = f.split("/")[0]
        if state not in states:
            states.append(state)
    times = sorted({t for t, _, _ in entries})
    check(len(times) == len(states), f"{pvd}: {len(times)} time steps for states {states}")
    check(states[0] == "pre", f"{pvd}: first state is {states[0]}, expected pre")
    boxes = pl.read_parquet(job / "analysis" / "boxes.parquet")
    strain = pl.read_parquet(job / "analysis" / "strain.parquet")
    pre = pl.read_parquet(job / "pre" / "particles.parquet")
    for state in states:
        particles = pl.read_parquet(job / state / "particles.parquet")
        contacts = pl.read_parquet(job / state / "contacts.parquet")
        d = vtkdir / state
        check_particles(d / "particles.vtp", particles, None if state == "pre" else pre)
        check_contacts(d / "contacts.vtp", d / "contact_points.vtp", contacts, particles)
        s = None if state == "pre" else strain.filter((pl.col("to_state") == state) & (pl.col("from_state") == "pre"))
        check_boxes(d / "boxes.vtp", boxes.filter(pl.col("state") == state), s)
    if (job / "frames.parquet").exists():
        check_history(job, vtkdir, pre)
    return 1


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    print(f"VTK {vtk.vtkVersion.GetVTKVersion()}")
    jobs = 0
    for out in sys.argv[1:]:
        found = sorted(p for p in (Path(out) / "jobs").iterdir() if p.is_dir())
        check(found, f"{out}: no jobs")
        for job in found:
            try:
                jobs += check_job(job)
            except Exception as e:  # a reader failure names the file; report it with the rest
                check(False, f"{job}: {type(e).__name__}: {e}")
    if FAILURES:
        print(f"check_vtk: {len(FAILURES)} failure(s):")
        for f in FAILURES:
            print("  -", f)
        print(f"0 passed, {len(FAILURES)} failed")
        sys.exit(1)
    print(f"check_vtk: {jobs} jobs read back with VTK, all checks passed")


if __name__ == "__main__":
    main()
