//! report tests: the reducer on synthetic analysis tables with known ensemble statistics,
//! missing and failed jobs, determinism, the figures (PNG size) and the report.
//!
//! The per-job tables are written here with the column names and types of issue 5 spelled out
//! independently of the code that writes them in a study, so that a change of that layout
//! which the reducer does not follow fails a test.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array,
};
use arrow::datatypes::{DataType, Field, Float64Type, Int32Type, Schema, UInt32Type};
use sandpile::analysis::{BoxTable, StrainFlag, StrainMethod, StrainTable};
use sandpile::model::snapshot::{ContactTable, ParticleTable, StateSnapshot};
use sandpile::protocol::params::ProtocolKind;
use sandpile::report::{
    self, figure_plan, read_fields, read_summary, reduce, write_figures, write_report, Component,
    FieldMethod, JobRecord, JobStateRecord,
};
use sandpile::store::{read_table, write_batches_atomic, write_state, StateMeta};

// ------------------------------------------------------------------------------------------
// Synthetic per-job analysis tables

/// Box side L in m; boxes ix ∈ −2..=2, iy ∈ 0..=1, non-overlapping, floor top at y = 0.
const L: f64 = 0.1;
const IX: std::ops::RangeInclusive<i32> = -2..=2;
const IY: std::ops::RangeInclusive<i32> = 0..=1;

/// Replica offsets: mean 1, sd √7, sem √(7/3) over three replicas.
const DELTA: [f64; 3] = [-1.0, 0.0, 4.0];

fn bounds(ix: i32, iy: i32) -> [f64; 6] {
    let (x0, y0) = ((f64::from(ix) - 0.5) * L, f64::from(iy) * L);
    let (x1, y1) = ((f64::from(ix) + 0.5) * L, f64::from(iy + 1) * L);
    [x0, y0, x1, y1, 0.5 * (x0 + x1), 0.5 * (y0 + y1)]
}

/// σ_yy of box (ix, iy) before the replica offset, N/m (compressive, largest at the centre).
fn base_syy(ix: i32, iy: i32) -> f64 {
    -(1000.0 - 100.0 * f64::from(ix.abs()) - 300.0 * f64::from(iy))
}

/// −u_yy of a bottom-row box for Cundall, before the replica offset: a dip at the centre for
/// the point source, a maximum there for the line source.
fn base_neg_uyy(protocol: ProtocolKind, ix: i32) -> f64 {
    let shape = match protocol {
        ProtocolKind::PointSource => [0.8, 1.5, 1.0, 1.5, 0.8],
        ProtocolKind::LineSource => [0.8, 1.2, 1.6, 1.2, 0.8],
    };
    1e-4 * shape[(ix + 2) as usize]
}

/// Method factors relative to Cundall: Cambou +2 %, Liao +35 %, derivative −10 %.
fn method_factor(m: &str) -> f64 {
    match m {
        "cambou" => 1.02,
        "cundall" => 1.0,
        "liao" => 1.35,
        "derivative" => 0.9,
        "derivative_box_means" => 0.95,
        _ => unreachable!(),
    }
}

fn field(name: &str, t: DataType) -> Field {
    Field::new(name, t, false)
}

fn f64s(v: &[f64]) -> ArrayRef {
    Arc::new(Float64Array::from(v.to_vec()))
}

fn i32s(v: &[i32]) -> ArrayRef {
    Arc::new(Int32Array::from(v.to_vec()))
}

fn strs<S: AsRef<str>>(v: impl IntoIterator<Item = S>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v))
}

const BOUNDS: [&str; 6] = ["x0", "y0", "x1", "y1", "xc", "yc"];

/// Writes `boxes.parquet` with the columns of issue 5: `state`, `ix`, `iy`, bounds, centre,
/// `n_particles`, `solid_fraction`, `sxx`, `sxy`, `syx`, `syy`.
fn write_box_table(path: &Path, t: &BoxTable) {
    let mut fields = vec![
        field("state", DataType::Utf8),
        field("ix", DataType::Int32),
        field("iy", DataType::Int32),
    ];
    fields.extend(BOUNDS.iter().map(|n| field(n, DataType::Float64)));
    fields.push(field("n_particles", DataType::UInt32));
    for n in ["solid_fraction", "sxx", "sxy", "syx", "syy"] {
        fields.push(field(n, DataType::Float64));
    }
    let schema = Arc::new(Schema::new(fields));
    let mut columns = vec![strs(&t.state), i32s(&t.ix), i32s(&t.iy)];
    for v in [&t.x0, &t.y0, &t.x1, &t.y1, &t.xc, &t.yc] {
        columns.push(f64s(v));
    }
    columns.push(Arc::new(UInt32Array::from(t.n_particles.clone())));
    for v in [&t.solid_fraction, &t.sxx, &t.sxy, &t.syx, &t.syy] {
        columns.push(f64s(v));
    }
    let batch = RecordBatch::try_new(schema.clone(), columns).unwrap();
    write_batches_atomic(path, &schema, &[batch], &BTreeMap::new()).unwrap();
}

/// Writes `strain.parquet` with the columns of issue 5: `from_state`, `to_state`, `method`,
/// `ix`, `iy`, bounds, centre, `n_used`, the gradient, the strain, `rotation`, `flag`.
fn write_strain_table(path: &Path, t: &StrainTable) {
    let mut fields = vec![
        field("from_state", DataType::Utf8),
        field("to_state", DataType::Utf8),
        field("method", DataType::Utf8),
        field("ix", DataType::Int32),
        field("iy", DataType::Int32),
    ];
    fields.extend(BOUNDS.iter().map(|n| field(n, DataType::Float64)));
    fields.push(field("n_used", DataType::UInt32));
    for n in ["dux_dx", "dux_dy", "duy_dx", "duy_dy", "uxx", "uyy", "uxy", "rotation"] {
        fields.push(field(n, DataType::Float64));
    }
    fields.push(field("flag", DataType::Utf8));
    let schema = Arc::new(Schema::new(fields));
    let mut columns = vec![
        strs(&t.from_state),
        strs(&t.to_state),
        strs(t.method.iter().map(|m| m.as_str())),
        i32s(&t.ix),
        i32s(&t.iy),
    ];
    for v in [&t.x0, &t.y0, &t.x1, &t.y1, &t.xc, &t.yc] {
        columns.push(f64s(v));
    }
    columns.push(Arc::new(UInt32Array::from(t.n_used.clone())));
    for v in [&t.dux_dx, &t.dux_dy, &t.duy_dx, &t.duy_dy, &t.uxx, &t.uyy, &t.uxy, &t.rotation] {
        columns.push(f64s(v));
    }
    columns.push(strs(t.flag.iter().map(|f| f.as_str())));
    let batch = RecordBatch::try_new(schema.clone(), columns).unwrap();
    write_batches_atomic(path, &schema, &[batch], &BTreeMap::new()).unwrap();
}

/// Box stresses of replica `r` for states "pre" and "post"; box `skip_box` is absent.
fn synthetic_boxes(r: usize, skip_box: Option<(i32, i32)>) -> BoxTable {
    let mut t = BoxTable::default();
    for (s, factor) in [("pre", 1.0), ("post", 0.9)] {
        for y in IY {
            for x in IX {
                if skip_box == Some((x, y)) {
                    continue;
                }
                t.state.push(s.to_owned());
                t.ix.push(x);
                t.iy.push(y);
                let b = bounds(x, y);
                for (col, v) in [&mut t.x0, &mut t.y0, &mut t.x1, &mut t.y1, &mut t.xc, &mut t.yc]
                    .into_iter()
                    .zip(b)
                {
                    col.push(v);
                }
                t.n_particles.push(150);
                t.solid_fraction.push(0.8);
                t.syy.push(factor * base_syy(x, y) + DELTA[r]);
                t.sxx.push(0.5 * base_syy(x, y) + DELTA[r]);
                t.sxy.push(10.0 * f64::from(x) + DELTA[r]);
                t.syx.push(10.0 * f64::from(x));
            }
        }
    }
    t
}

/// Strains of replica `r`, pre → post; box `flagged` carries NaN and flag "singular".
fn synthetic_strain(protocol: ProtocolKind, r: usize, flagged: Option<(i32, i32)>) -> StrainTable {
    let mut t = StrainTable::default();
    for m in StrainMethod::ALL {
        for y in IY {
            for x in IX {
                t.from_state.push("pre".to_owned());
                t.to_state.push("post".to_owned());
                t.method.push(m);
                t.ix.push(x);
                t.iy.push(y);
                let b = bounds(x, y);
                for (col, v) in [&mut t.x0, &mut t.y0, &mut t.x1, &mut t.y1, &mut t.xc, &mut t.yc]
                    .into_iter()
                    .zip(b)
                {
                    col.push(v);
                }
                t.n_used.push(120);
                let bad = flagged == Some((x, y));
                let uyy = -(method_factor(m.as_str()) * base_neg_uyy(protocol, x)
                    + 1e-6 * DELTA[r])
                    / f64::from(y + 1);
                let uxx = 2e-5 * f64::from(x) + 1e-6 * DELTA[r];
                let nan_if_bad = |v: f64| if bad { f64::NAN } else { v };
                t.dux_dx.push(nan_if_bad(uxx));
                t.dux_dy.push(nan_if_bad(0.0));
                t.duy_dx.push(nan_if_bad(0.0));
                t.duy_dy.push(nan_if_bad(uyy));
                t.uxx.push(nan_if_bad(uxx));
                t.uyy.push(nan_if_bad(uyy));
                t.uxy.push(nan_if_bad(0.0));
                t.rotation.push(nan_if_bad(0.0));
                t.flag.push(if bad { StrainFlag::Singular } else { StrainFlag::Ok });
            }
        }
    }
    t
}

// ------------------------------------------------------------------------------------------
// Synthetic recorded states (for the pile picture and the μ_eff histograms)

/// A triangular heap of square particles of side d on a row of fixed squares, with vertical
/// contacts carrying the weight above and weak horizontal contacts.
fn heap(rows: usize, gravity: f64, mobilisation: f64) -> StateSnapshot {
    let d = 0.01;
    let mut p = ParticleTable { vertex_offsets: vec![0], ..Default::default() };
    let add = |p: &mut ParticleTable, x: f64, y: f64, fixed: bool| {
        let id = p.id.len() as u32;
        p.id.push(id);
        p.fixed.push(fixed);
        p.x.push(x);
        p.y.push(y);
        for col in [&mut p.theta, &mut p.vx, &mut p.vy, &mut p.omega] {
            col.push(0.0);
        }
        p.area.push(d * d);
        p.mass.push(5000.0 * d * d);
        p.inertia.push(5000.0 * d * d * d * d / 6.0);
        for (cx, cy) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
            p.vertices_x.push(x + cx * d);
            p.vertices_y.push(y + cy * d);
        }
        p.vertex_offsets.push(p.vertices_x.len() as u32);
        id
    };
    // Row k (0 = floor) holds rows + 1 − k squares, centred on x = 0.
    let mut grid: Vec<Vec<u32>> = Vec::new();
    for k in 0..=rows {
        let count = rows + 1 - k;
        let ids = (0..count)
            .map(|i| {
                let x = (i as f64 - 0.5 * (count as f64 - 1.0)) * d;
                add(&mut p, x, (k as f64 - 0.5) * d, k == 0)
            })
            .collect();
        grid.push(ids);
    }
    let mut c = ContactTable::default();
    let weight = 5000.0 * d * d * gravity;
    let contact = |c: &mut ContactTable, i: u32, j: u32, n: (f64, f64), fnorm: f64| {
        let (a, b) = (i as usize, j as usize);
        c.i.push(i);
        c.j.push(j);
        c.sx.push(0.5 * (p.x[a] + p.x[b]));
        c.sy.push(0.5 * (p.y[a] + p.y[b]));
        c.nx.push(n.0);
        c.ny.push(n.1);
        c.overlap_area.push(1e-8);
        c.char_length.push(0.25 * d);
        c.fn_total.push(fnorm);
        c.fn_elastic.push(fnorm);
        c.ft.push(0.0);
        c.fx.push(fnorm * n.0);
        c.fy.push(fnorm * n.1);
        c.mu_eff.push((mobilisation * (c.i.len() as f64 * 0.618).fract()).min(0.54));
    };
    for k in 1..=rows {
        for (i, &upper) in grid[k].iter().enumerate() {
            // Each square rests on the two below it; each carries half the column above.
            let above = (rows - k + 1) as f64;
            for &lower in &grid[k - 1][i..i + 2] {
                contact(&mut c, lower, upper, (0.0, 1.0), 0.5 * above * weight);
            }
        }
        for w in grid[k].windows(2) {
            contact(&mut c, w[0], w[1], (1.0, 0.0), 0.05 * weight);
        }
    }
    StateSnapshot { time: 1.0, gravity, particles: p, contacts: c }
}

fn write_heap(dir: &Path, state: &str, snap: &StateSnapshot) {
    fs::create_dir_all(dir).unwrap();
    let params = r#"{"material":{"friction":0.54}}"#;
    let meta = StateMeta::for_snapshot(state, snap, params, "test");
    write_state(dir, snap, &meta).unwrap();
}

// ------------------------------------------------------------------------------------------
// A synthetic study

struct Study {
    _tmp: tempfile::TempDir,
    out: PathBuf,
    jobs: Vec<JobRecord>,
}

/// Three used point-source replicas (one with a flagged box, one lacking a box), two used
/// line-source replicas, one failed and one unfinished point-source job, and one done
/// line-source job whose analysis tables are missing.
fn study(with_states: bool) -> Study {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let mut jobs = Vec::new();
    let mut job = |group: &str, protocol, replica: u32, done: bool, failure: Option<&str>| {
        let id = format!("{group}-{replica:03}-abcd");
        let dir = out.join("jobs").join(&id);
        fs::create_dir_all(&dir).unwrap();
        let angle = [27.0, 28.0, 29.0][replica as usize % 3];
        jobs.push(JobRecord {
            job_id: id,
            group: group.to_owned(),
            protocol,
            replica,
            dir: dir.clone(),
            done,
            failure: failure.map(str::to_owned),
            states: ["pre", "post"]
                .iter()
                .map(|s| JobStateRecord {
                    name: (*s).to_owned(),
                    gravity: Some(if *s == "pre" { 9.81 } else { 0.9 * 9.81 }),
                    particles: Some(6500 + u64::from(replica)),
                    left_deg: Some(angle - 0.5),
                    right_deg: Some(angle + 0.5),
                    mean_deg: Some(angle),
                    triangle_mean_deg: Some(angle - 2.0),
                })
                .collect(),
            seed: 1000 + u64::from(replica),
            analysis: Some(sandpile::analysis::AnalysisParams::default()),
        });
        dir
    };
    for r in 0..3u32 {
        let dir = job("point", ProtocolKind::PointSource, r, true, None);
        fs::create_dir_all(dir.join("analysis")).unwrap();
        let skip = (r == 2).then_some((2, 1));
        write_box_table(&dir.join("analysis/boxes.parquet"), &synthetic_boxes(r as usize, skip));
        let flagged = (r == 1).then_some((-1, 0));
        let strain = synthetic_strain(ProtocolKind::PointSource, r as usize, flagged);
        write_strain_table(&dir.join("analysis/strain.parquet"), &strain);
        if with_states {
            write_heap(&dir.join("pre"), "pre", &heap(8, 9.81, 0.3));
            write_heap(&dir.join("post"), "post", &heap(8, 0.9 * 9.81, 0.45));
        }
    }
    // Failed and unfinished jobs have (stale, wrong) tables that must not be read.
    for (r, failure) in [(3u32, Some("diverged at t = 0.3 s")), (4, None)] {
        let dir = job("point", ProtocolKind::PointSource, r, false, failure);
        fs::create_dir_all(dir.join("analysis")).unwrap();
        write_box_table(&dir.join("analysis/boxes.parquet"), &synthetic_boxes(2, None));
    }
    for r in 0..2u32 {
        let dir = job("line", ProtocolKind::LineSource, r, true, None);
        fs::create_dir_all(dir.join("analysis")).unwrap();
        write_box_table(&dir.join("analysis/boxes.parquet"), &synthetic_boxes(r as usize, None));
        let strain = synthetic_strain(ProtocolKind::LineSource, r as usize, None);
        write_strain_table(&dir.join("analysis/strain.parquet"), &strain);
        if with_states {
            write_heap(&dir.join("pre"), "pre", &heap(6, 9.81, 0.3));
            write_heap(&dir.join("post"), "post", &heap(6, 0.9 * 9.81, 0.4));
        }
    }
    job("line", ProtocolKind::LineSource, 2, true, None);
    Study { _tmp: tmp, out, jobs }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1e-300)
}

// ------------------------------------------------------------------------------------------
// Tests

#[test]
fn report_reduce_gives_known_means_and_standard_errors() {
    let s = study(false);
    let summary = reduce(&s.out, &s.jobs).unwrap();
    let rows = read_fields(&s.out.join("reduced/fields.parquet")).unwrap();
    let find = |group: &str, m: FieldMethod, state: &str, c: Component, ix: i32, iy: i32| {
        rows.iter()
            .find(|r| {
                r.group == group
                    && r.method == m
                    && r.from_state == state
                    && r.component == c
                    && r.ix == ix
                    && r.iy == iy
            })
            .unwrap_or_else(|| panic!("no row {group} {m:?} {state} {c:?} {ix} {iy}"))
    };
    let sem3 = (7.0f64 / 3.0).sqrt();

    // Stress over three replicas: base + mean(DELTA) = base + 1, sem √(7/3).
    let r = find("point", FieldMethod::Stress, "pre", Component::Syy, 1, 0);
    assert_eq!(r.n, 3);
    assert!(close(r.mean, base_syy(1, 0) + 1.0, 1e-14), "{r:?}");
    assert!(close(r.sem, sem3, 1e-12), "{r:?}");
    assert_eq!(r.to_state, None);
    for (got, want) in [(r.x, 0.1), (r.y, 0.05), (r.x0, 0.05), (r.x1, 0.15)] {
        assert!(close(got, want, 1e-12), "{r:?}");
    }
    let r = find("point", FieldMethod::Stress, "post", Component::Syy, 0, 1);
    assert!(close(r.mean, 0.9 * base_syy(0, 1) + 1.0, 1e-14), "{r:?}");
    // The box replica 2 lacks: two replicas, offsets −1 and 0.
    let r = find("point", FieldMethod::Stress, "pre", Component::Sxx, 2, 1);
    assert_eq!(r.n, 2);
    assert!(close(r.mean, 0.5 * base_syy(2, 1) - 0.5, 1e-14), "{r:?}");
    assert!(close(r.sem, 0.5, 1e-12), "{r:?}"); // sd = √0.5, sem = √0.5/√2
                                                // Two line-source replicas: offsets −1, 0.
    let r = find("line", FieldMethod::Stress, "pre", Component::Syy, 0, 0);
    assert_eq!(r.n, 2);
    assert!(close(r.mean, base_syy(0, 0) - 0.5, 1e-14), "{r:?}");

    // Strain: −u_yy = factor·base + 1e-6·DELTA, divided by (iy + 1).
    let r = find("point", FieldMethod::Liao, "pre", Component::Uyy, 1, 0);
    assert_eq!((r.n, r.to_state.as_deref()), (3, Some("post")));
    let want = -(1.35 * base_neg_uyy(ProtocolKind::PointSource, 1) + 1e-6);
    assert!(close(r.mean, want, 1e-12), "{r:?} vs {want}");
    assert!(close(r.sem, 1e-6 * sem3, 1e-9), "{r:?}");
    // The box flagged in replica 1 (NaN): averaged over replicas 0 and 2 only.
    let r = find("point", FieldMethod::Cundall, "pre", Component::Uyy, -1, 0);
    assert_eq!(r.n, 2);
    let want = -(base_neg_uyy(ProtocolKind::PointSource, -1) + 1e-6 * 1.5);
    assert!(close(r.mean, want, 1e-12), "{r:?} vs {want}");

    // Profiles: exactly the issue's columns, bottom row and the six components only.
    let t = read_table(&s.out.join("reduced/profiles.parquet")).unwrap();
    let schema = t.batch.schema();
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    assert_eq!(
        names,
        ["group", "from_state", "to_state", "method", "component", "ix", "x", "mean", "sem", "n"]
    );
    let types: Vec<&DataType> = schema.fields().iter().map(|f| f.data_type()).collect();
    assert_eq!(
        types,
        [
            &DataType::Utf8,
            &DataType::Utf8,
            &DataType::Utf8,
            &DataType::Utf8,
            &DataType::Utf8,
            &DataType::Int32,
            &DataType::Float64,
            &DataType::Float64,
            &DataType::Float64,
            &DataType::UInt32
        ]
    );
    let b = &t.batch;
    let comps: Vec<&str> = b.column(4).as_string::<i32>().iter().map(|s| s.unwrap()).collect();
    let mut distinct = comps.clone();
    distinct.sort();
    distinct.dedup();
    assert_eq!(distinct, ["sxx", "sxy", "syy", "uxx", "uxy", "uyy"]);
    let methods = b.column(3).as_string::<i32>();
    let to = b.column(2).as_string::<i32>();
    for k in 0..b.num_rows() {
        assert_eq!(methods.value(k) == "stress", to.is_null(k), "row {k}");
    }
    // Two groups × (stress: 2 states × 3 components + strain: 5 methods × 3) × 5 boxes.
    assert_eq!(b.num_rows(), 2 * (2 * 3 + 5 * 3) * 5);
    let x = b.column(6).as_primitive::<Float64Type>();
    let ix = b.column(5).as_primitive::<Int32Type>();
    let n = b.column(9).as_primitive::<UInt32Type>();
    let mean = b.column(7).as_primitive::<Float64Type>();
    for k in 0..b.num_rows() {
        assert!(close(x.value(k), f64::from(ix.value(k)) * L, 1e-12));
        assert!(n.value(k) >= 1 && mean.value(k).is_finite());
    }

    // Summary: angles, counts, dips, agreement.
    let point = summary.group("point").unwrap();
    let pre = &point.states[0];
    assert_eq!(pre.state, "pre");
    assert_eq!(pre.angle_mean_deg.n, 3);
    assert!(close(pre.angle_mean_deg.mean.unwrap(), 28.0, 1e-14));
    assert!(close(pre.angle_mean_deg.sd.unwrap(), 1.0, 1e-14));
    assert!(close(pre.angle_left_deg.mean.unwrap(), 27.5, 1e-14));
    assert!(close(pre.triangle_mean_deg.mean.unwrap(), 26.0, 1e-14));
    assert!(close(pre.particles.mean.unwrap(), 6501.0, 1e-14));
    let strain = &point.strains[0];
    assert_eq!((strain.from_state.as_str(), strain.to_state.as_str()), ("pre", "post"));
    let agree = |m| strain.vs_cundall.iter().find(|a| a.method == m).unwrap();
    // The replica offsets make the relative differences slightly differ from the factors.
    assert!(close(agree(FieldMethod::Cambou).rel_rms.unwrap(), 0.02, 0.02));
    assert!(close(agree(FieldMethod::Liao).rel_rms.unwrap(), 0.35, 0.02));
    assert!(close(agree(FieldMethod::Derivative).rel_rms.unwrap(), 0.10, 0.02));
    assert_eq!(agree(FieldMethod::Cambou).boxes, 5);
    let cundall = strain.dip_uyy.iter().find(|d| d.method == FieldMethod::Cundall).unwrap();
    let centre = 1.0e-4 + 1e-6;
    assert!(close(cundall.dip.centre.unwrap(), centre, 1e-12));
    // Box −1 lost replica 1 (offset 0): the mean of offsets −1 and 4 makes it the maximum.
    assert!(close(cundall.dip.x_max.unwrap(), -0.1, 1e-12), "{cundall:?}");
    let max = 1.5e-4 + 1.5e-6;
    assert!(close(cundall.dip.max.unwrap(), max, 1e-12), "{cundall:?}");
    assert!(close(cundall.dip.ratio.unwrap(), centre / max, 1e-12));
    assert_eq!(cundall.dip.dip, Some(true));
    assert_eq!(cundall.dip.sign, -1, "u_yy < 0: shown as −u_yy");
    let line = summary.group("line").unwrap();
    let d = &line.strains[0].dip_uyy[1];
    assert_eq!(d.method, FieldMethod::Cundall);
    assert_eq!((d.dip.ratio, d.dip.ratio_sem, d.dip.dip), (Some(1.0), Some(0.0), Some(false)));
    // −σ_yy peaks at the centre in both groups: no dip.
    assert_eq!((pre.dip_syy.ratio, pre.dip_syy.sign), (Some(1.0), -1));
    assert!(close(pre.peaks.neg_syy.unwrap(), 1000.0 - 1.0, 1e-14));

    // The summary on disk is the one returned.
    assert_eq!(read_summary(&s.out).unwrap(), summary);
}

#[test]
fn report_missing_and_failed_jobs_are_reported_not_averaged() {
    let s = study(false);
    let summary = reduce(&s.out, &s.jobs).unwrap();
    let point = summary.group("point").unwrap();
    assert_eq!(point.jobs.listed, 5);
    assert_eq!(point.jobs.used, 3);
    assert_eq!(point.jobs.missing, 2);
    assert_eq!(point.jobs.failed, 1);
    assert_eq!(point.jobs.unfinished, 1);
    assert_eq!(point.failed_jobs[0].job_id, "point-003-abcd");
    assert_eq!(point.failed_jobs[0].reason, "diverged at t = 0.3 s");
    assert_eq!(point.unfinished_jobs, ["point-004-abcd"]);
    let line = summary.group("line").unwrap();
    assert_eq!((line.jobs.used, line.jobs.unreadable, line.jobs.missing), (2, 1, 1));
    assert_eq!(line.unreadable_jobs[0].job_id, "line-002-abcd");
    assert!(line.unreadable_jobs[0].reason.contains("boxes.parquet"), "{:?}", line.unreadable_jobs);
    assert_eq!(summary.jobs.listed, 8);
    assert_eq!(summary.jobs.used, 5);
    assert_eq!(summary.jobs.missing, 3);

    // The means are those of the used replicas alone: no zero of a missing job pulls them down,
    // and the failed job's stale table is not read.
    let rows = read_fields(&s.out.join("reduced/fields.parquet")).unwrap();
    let r = rows
        .iter()
        .find(|r| {
            r.group == "point"
                && r.method == FieldMethod::Stress
                && r.from_state == "pre"
                && r.component == Component::Syy
                && (r.ix, r.iy) == (0, 0)
        })
        .unwrap();
    assert_eq!(r.n, 3);
    assert!(close(r.mean, base_syy(0, 0) + 1.0, 1e-14));

    // The same summary when only the used jobs are listed, but with nothing missing.
    let used: Vec<JobRecord> = s.jobs.iter().filter(|j| j.done).cloned().collect();
    let only = reduce(&s.out, &used).unwrap();
    assert_eq!(only.group("point").unwrap().jobs.missing, 0);
    let again = read_fields(&s.out.join("reduced/fields.parquet")).unwrap();
    assert_eq!(again.len(), rows.len());
    for (a, b) in again.iter().zip(&rows) {
        assert_eq!(a.mean.to_bits(), b.mean.to_bits());
    }

    // The report says how many are missing and why.
    let path = write_report(&s.out, &summary).unwrap();
    let md = fs::read_to_string(path).unwrap();
    assert!(md.contains("3 missing (1 failed, 1 unfinished, 1 with unreadable"), "{md}");
    assert!(md.contains("diverged at t = 0.3 s"));
    assert!(md.contains("`point-004-abcd`"));
}

/// Rewrites a Parquet table with its columns in reverse order, keeping those `keep` accepts.
fn reverse_columns(path: &Path, keep: &dyn Fn(&str) -> bool) {
    let b = read_table(path).unwrap().batch;
    let schema = b.schema();
    let kept = (0..schema.fields().len()).rev().filter(|&k| keep(schema.field(k).name()));
    let b = b.project(&kept.collect::<Vec<_>>()).unwrap();
    write_batches_atomic(path, &b.schema(), std::slice::from_ref(&b), &BTreeMap::new()).unwrap();
}

#[test]
fn report_reads_columns_by_name_and_names_a_missing_one() {
    let s = study(false);
    let reduced = |name: &str| fs::read(s.out.join("reduced").join(name)).unwrap();
    reduce(&s.out, &s.jobs).unwrap();
    let before: Vec<Vec<u8>> =
        ["fields.parquet", "profiles.parquet", "summary.json"].map(reduced).into();
    // The jobs' tables and the reduced table with their columns in another order: same output.
    for job in s.jobs.iter().filter(|j| j.done && j.group == "point") {
        reverse_columns(&job.dir.join("analysis/boxes.parquet"), &|_| true);
        reverse_columns(&job.dir.join("analysis/strain.parquet"), &|_| true);
    }
    reduce(&s.out, &s.jobs).unwrap();
    let after: Vec<Vec<u8>> =
        ["fields.parquet", "profiles.parquet", "summary.json"].map(reduced).into();
    assert!(before == after, "reordered columns changed the reduced output");
    let fields = s.out.join("reduced/fields.parquet");
    let rows = read_fields(&fields).unwrap();
    reverse_columns(&fields, &|_| true);
    assert_eq!(read_fields(&fields).unwrap().len(), rows.len());
    // A missing column: the job is unreadable, and the reason names the file and the column.
    let strain = s.jobs[0].dir.join("analysis/strain.parquet");
    reverse_columns(&strain, &|name| name != "uyy");
    let summary = reduce(&s.out, &s.jobs).unwrap();
    let problem = &summary.group("point").unwrap().unreadable_jobs[0];
    assert_eq!(problem.job_id, s.jobs[0].job_id);
    let reason = &problem.reason;
    assert!(reason.contains(&strain.display().to_string()), "{reason}");
    assert!(reason.contains("missing column `uyy`"), "{reason}");
    reverse_columns(&fields, &|name| name != "mean");
    let err = read_fields(&fields).unwrap_err().to_string();
    assert!(err.contains(&fields.display().to_string()) && err.contains("`mean`"), "{err}");
}

#[test]
fn report_reduce_is_deterministic_and_independent_of_job_order() {
    let s = study(false);
    let files = ["reduced/fields.parquet", "reduced/profiles.parquet", "reduced/summary.json"];
    reduce(&s.out, &s.jobs).unwrap();
    let first: Vec<Vec<u8>> = files.iter().map(|f| fs::read(s.out.join(f)).unwrap()).collect();
    let mut reversed = s.jobs.clone();
    reversed.reverse();
    reduce(&s.out, &reversed).unwrap();
    for (f, bytes) in files.iter().zip(&first) {
        assert_eq!(&fs::read(s.out.join(f)).unwrap(), bytes, "{f} differs");
    }
    // No temporaries left behind.
    for entry in fs::read_dir(s.out.join("reduced")).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(!name.starts_with('.'), "stray temporary {name}");
    }
}

#[test]
fn report_reduce_of_no_jobs_writes_empty_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let summary = reduce(tmp.path(), &[]).unwrap();
    assert_eq!((summary.jobs.listed, summary.groups.len()), (0, 0));
    assert!(read_fields(&tmp.path().join("reduced/fields.parquet")).unwrap().is_empty());
    assert_eq!(
        read_table(&tmp.path().join("reduced/profiles.parquet")).unwrap().batch.num_rows(),
        0
    );
    assert!(figure_plan(&summary).is_empty());
    let md = fs::read_to_string(write_report(tmp.path(), &summary).unwrap()).unwrap();
    assert!(md.contains("**0 used** of 0 listed"), "{md}");
}

#[test]
fn report_rejects_a_group_with_two_protocols() {
    let s = study(false);
    let mut jobs = s.jobs.clone();
    jobs[1].protocol = ProtocolKind::LineSource;
    let err = reduce(&s.out, &jobs).unwrap_err().to_string();
    assert!(err.contains("group point"), "{err}");
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |k: usize| u32::from_be_bytes(bytes[k..k + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn report_figures_and_report_are_written() {
    let s = study(true);
    let keep = std::env::var_os("SANDPILE_KEEP_FIGURES").map(PathBuf::from);
    let out = report::run(&s.out, &s.jobs).unwrap();
    let plan = figure_plan(&out.summary);
    assert_eq!(out.figures, plan);
    // Per group: 1 strain profile, 2 stress maps, 2 field maps, 1 pile, 1 μ_eff.
    assert_eq!(plan.len(), 14, "{plan:#?}");
    let md = fs::read_to_string(&out.report).unwrap();
    for f in &plan {
        let bytes = fs::read(s.out.join(&f.file)).unwrap();
        assert!(bytes.len() > 5_000, "{} has only {} bytes", f.file, bytes.len());
        assert_eq!(png_size(&bytes), (f.width, f.height), "{}", f.file);
        assert!(md.contains(&format!("]({})", f.file)), "report lacks {}", f.file);
    }
    for name in [
        "figures/strain_uyy_point_pre-post.png",
        "figures/stress_point_pre.png",
        "figures/stress_line_post.png",
        "figures/pile_point.png",
        "figures/mu_eff_line.png",
    ] {
        assert!(plan.iter().any(|f| f.file == name), "{name} not planned");
    }
    // The comparison table, plainly.
    assert!(md.contains("| angle of repose (point source), state pre | point | about 28° |"));
    assert!(md.contains("**agrees** (within ±2°)"));
    assert!(md.contains("Cambou vs Cundall"));
    assert!(md.contains("Liao vs Cundall"));
    assert!(!md.contains("NaN"), "{md}");
    // The point-source group (3 piles) gets a verdict; the line-source group has 2 piles, an
    // interval but no verdict.
    let dips: Vec<&str> =
        md.lines().filter(|l| l.contains("| dip of the bottom-row u_yy")).collect();
    assert_eq!(dips.len(), 2);
    assert!(dips[1].contains("| point |") && dips[1].contains("**agrees**"), "{dips:?}");
    assert!(dips[0].contains("fewer than 3 piles"), "{dips:?}");

    if let Some(dir) = keep {
        // For looking at the figures: SANDPILE_KEEP_FIGURES=/some/dir cargo test … report::
        fs::create_dir_all(&dir).unwrap();
        for f in &plan {
            fs::copy(s.out.join(&f.file), dir.join(f.file.trim_start_matches("figures/"))).unwrap();
        }
        fs::copy(&out.report, dir.join("report.md")).unwrap();
    }
    // Figures are identical on rerun.
    let before: Vec<Vec<u8>> =
        plan.iter().map(|f| fs::read(s.out.join(&f.file)).unwrap()).collect();
    write_figures(&s.out, &s.jobs, &out.summary).unwrap();
    for (f, bytes) in plan.iter().zip(&before) {
        assert_eq!(&fs::read(s.out.join(&f.file)).unwrap(), bytes, "{} differs", f.file);
    }
}

#[test]
fn report_fabric_and_mobilisation_fields_of_the_stored_states() {
    // The synthetic heaps' contacts all lie in box (0, 0): vertical normals, two per square
    // (rows + 1 − k squares in row k), and horizontal ones between neighbours. For 8 rows:
    // 72 vertical and 28 horizontal, F_yy = 0.72, a = 2(0.72 − 0.28) = 0.88 along 90°.
    let s = study(true);
    reduce(&s.out, &s.jobs).unwrap();
    let rows = read_fields(&s.out.join("reduced/fields.parquet")).unwrap();
    let find = |group: &str, m: FieldMethod, state: &str, c: Component| {
        rows.iter()
            .find(|r| {
                r.group == group
                    && r.method == m
                    && r.from_state == state
                    && r.component == c
                    && (r.ix, r.iy) == (0, 0)
            })
            .unwrap_or_else(|| panic!("no {group} {m:?} {state} {c:?} row"))
    };
    let f = FieldMethod::Fabric;
    for state in ["pre", "post"] {
        let yy = find("point", f, state, Component::FabricYy);
        assert_eq!(yy.n, 3);
        assert!(close(yy.mean, 0.72, 1e-14), "{yy:?}");
        assert!(find("point", f, state, Component::FabricXy).mean.abs() < 1e-15);
        let a = find("point", f, state, Component::FabricAnisotropy);
        assert!(close(a.mean, 0.88, 1e-12) && a.sem.is_nan(), "{a:?}");
        assert!(close(find("point", f, state, Component::FabricAngle).mean, 90.0, 1e-12));
        // Line heaps of 6 rows: 42 vertical, 15 horizontal.
        let yy = find("line", f, state, Component::FabricYy);
        assert!(close(yy.mean, 42.0 / 57.0, 1e-14), "{yy:?}");
    }
    // Mobilisation: the mean of the heap's contact μ_eff, independently of the binning.
    for (state, g, mobilisation) in [("pre", 9.81, 0.3), ("post", 0.9 * 9.81, 0.45)] {
        let heap = heap(8, g, mobilisation);
        let want = heap.contacts.mu_eff.iter().sum::<f64>() / heap.contacts.len() as f64;
        let got = find("point", f, state, Component::MuEff);
        assert!(close(got.mean, want, 1e-12), "{state}: {got:?} vs {want}");
    }
    // The major principal stress of a box carrying the weight vertically: no tilt. (The
    // synthetic box table's own stresses decide it; only its presence and range are checked.)
    let tilt = rows.iter().filter(|r| r.component == Component::MajorTilt);
    assert!(tilt.clone().count() > 0);
    assert!(tilt.clone().all(|r| r.mean > -90.0 && r.mean <= 90.0 && r.sem.is_nan()));
}

#[test]
fn report_dip_tests_and_settings_are_in_the_summary_and_report() {
    let s = study(true);
    let out = report::run(&s.out, &s.jobs).unwrap();
    let summary = read_summary(&s.out).unwrap();
    assert_eq!(summary, out.summary);
    assert_eq!(summary.analysis, Some(sandpile::analysis::AnalysisParams::default()));
    for g in &summary.groups {
        for st in &g.strains {
            let cundall = st.dip_uyy.iter().find(|d| d.method == FieldMethod::Cundall).unwrap();
            let t = cundall.test.as_ref().expect("a dip test");
            assert_eq!(t.resamples, 2000);
            assert_eq!(t.replicas as usize, g.jobs.used);
            let (lo, r, hi) = (t.ratio_lo.unwrap(), t.ratio.unwrap(), t.ratio_hi.unwrap());
            assert!(lo <= r && r <= hi, "{t:?}");
            assert_eq!(t.dip, (t.replicas_with_centre >= 3).then_some(hi < 1.0));
        }
        assert!(g.states.iter().all(|st| st.dip_test_syy.is_some()));
    }
    let c = summary
        .contrasts
        .iter()
        .find(|c| c.method == FieldMethod::Cundall)
        .expect("a point-minus-line contrast");
    assert_eq!((c.point_group.as_str(), c.line_group.as_str()), ("point", "line"));
    let (d, lo, hi) =
        (c.contrast.difference.unwrap(), c.contrast.lo.unwrap(), c.contrast.hi.unwrap());
    assert!(lo <= d && d <= hi);
    let md = fs::read_to_string(&out.report).unwrap();
    assert!(md.contains("floor contacts **left out**"), "{md}");
    assert!(md.contains("`derivative_spacing = \"box_centres\"`"));
    assert!(
        md.contains("| dip ratio R point minus line (Cundall u_yy), pre → post | point − line |")
    );
    // Rerun: the bootstrap is seeded, the summary identical.
    assert_eq!(reduce(&s.out, &s.jobs).unwrap(), summary);
}

#[test]
fn report_names_figures_not_yet_drawn() {
    let s = study(false);
    let summary = reduce(&s.out, &s.jobs).unwrap();
    let md = fs::read_to_string(write_report(&s.out, &summary).unwrap()).unwrap();
    for f in figure_plan(&summary) {
        assert!(md.contains(&format!("Figure `{}` is not drawn yet", f.file)), "{}", f.file);
    }
}

#[test]
fn report_fields_parquet_columns() {
    let s = study(false);
    reduce(&s.out, &s.jobs).unwrap();
    let t = read_table(&s.out.join("reduced/fields.parquet")).unwrap();
    let schema = t.batch.schema();
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    assert_eq!(
        names,
        [
            "group",
            "from_state",
            "to_state",
            "method",
            "component",
            "ix",
            "iy",
            "x",
            "y",
            "x0",
            "y0",
            "x1",
            "y1",
            "mean",
            "sem",
            "n"
        ]
    );
    assert!(schema.field_with_name("to_state").unwrap().is_nullable());
    assert!(!schema.field_with_name("mean").unwrap().is_nullable());
    assert_eq!(t.metadata.get("sandpile.table").map(String::as_str), Some("fields"));
    let used: Vec<String> = serde_json::from_str(&t.metadata["sandpile.jobs_used"]).unwrap();
    assert_eq!(used.len(), 5);
    // Rows sorted: group, method (stress first), states, component, iy, ix.
    let rows = read_fields(&s.out.join("reduced/fields.parquet")).unwrap();
    assert_eq!(rows[0].group, "line");
    assert_eq!(rows[0].method, FieldMethod::Stress);
    assert_eq!((rows[0].ix, rows[0].iy), (-2, 0));
    let key = |r: &report::FieldRow| {
        (
            r.group.clone(),
            r.method,
            r.from_state.clone(),
            r.to_state.clone(),
            r.component,
            r.iy,
            r.ix,
        )
    };
    assert!(rows.windows(2).all(|w| key(&w[0]) < key(&w[1])));
    // A flagged-only box would be absent; every stored n is ≥ 1.
    assert!(rows.iter().all(|r| r.n >= 1));
}

/// End to end on real small piles: pour two point-source and two line-source piles of 300
/// particles, relax gravity by 10 %, analyse, reduce, draw and report. Slow (minutes), so
/// ignored by default: `cargo test --release --test it report_real -- --ignored`; set
/// SANDPILE_KEEP_FIGURES=DIR to keep the output.
#[test]
#[ignore]
fn report_real_small_piles_end_to_end() {
    use sandpile::analysis::{box_stress, strain, AnalysisParams, NamedState};

    let tmp = tempfile::tempdir().unwrap();
    let out = std::env::var_os("SANDPILE_KEEP_FIGURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| tmp.path().join("out"));
    let params = AnalysisParams { box_side_diameters: 6.0, ..AnalysisParams::default() };
    let mut jobs = Vec::new();
    for (group, protocol) in
        [("point", ProtocolKind::PointSource), ("line", ProtocolKind::LineSource)]
    {
        for replica in 0..2u32 {
            let mut spec = super::protocol::small_spec(protocol, 300);
            spec.seed = 100 + u64::from(replica);
            let job_id = format!("{group}-{replica}");
            let dir = out.join("jobs").join(&job_id);
            fs::create_dir_all(dir.join("analysis")).unwrap();
            let states = match super::protocol::run(&spec, None, None) {
                Ok(states) => states,
                Err(e) => {
                    // A pile that does not come to rest is a failed job: reported, not averaged.
                    jobs.push(JobRecord {
                        job_id,
                        group: group.into(),
                        protocol,
                        replica,
                        dir,
                        done: false,
                        failure: Some(e.to_string()),
                        states: vec![],
                        seed: spec.seed,
                        analysis: Some(params.clone()),
                    });
                    continue;
                }
            };
            let grid = params.grid(spec.shapes.mean_diameter, states[0].floor_top);
            let mut boxes = BoxTable::default();
            let mut records = Vec::new();
            for s in &states {
                write_heap(&dir.join(&s.name), &s.name, &s.snapshot);
                let named = NamedState { name: &s.name, state: &s.snapshot };
                boxes.append(box_stress(named, &grid).unwrap());
                let finite = |x: f64| x.is_finite().then_some(x);
                records.push(JobStateRecord {
                    name: s.name.clone(),
                    gravity: Some(s.snapshot.gravity),
                    particles: Some(
                        s.snapshot.particles.fixed.iter().filter(|f| !**f).count() as u64
                    ),
                    left_deg: finite(s.angle.left_deg),
                    right_deg: finite(s.angle.right_deg),
                    mean_deg: finite(s.angle.mean_deg),
                    triangle_mean_deg: finite(s.angle.triangle_mean_deg),
                });
            }
            let pre = NamedState { name: &states[0].name, state: &states[0].snapshot };
            let mut strains = StrainTable::default();
            for s in &states[1..] {
                let post = NamedState { name: &s.name, state: &s.snapshot };
                strains.append(strain(pre, post, &grid, &params).unwrap().table);
            }
            write_box_table(&dir.join("analysis/boxes.parquet"), &boxes);
            write_strain_table(&dir.join("analysis/strain.parquet"), &strains);
            jobs.push(JobRecord {
                job_id,
                group: group.into(),
                protocol,
                replica,
                dir,
                done: true,
                failure: None,
                states: records,
                seed: spec.seed,
                analysis: Some(params.clone()),
            });
        }
    }
    let outcome = report::run(&out, &jobs).unwrap();
    let failed = jobs.iter().filter(|j| !j.done).count();
    assert_eq!(outcome.summary.jobs.used, 4 - failed);
    assert_eq!(outcome.summary.jobs.failed, failed);
    for f in &outcome.figures {
        let bytes = fs::read(out.join(&f.file)).unwrap();
        assert_eq!(png_size(&bytes), (f.width, f.height), "{}", f.file);
    }
    let md = fs::read_to_string(&outcome.report).unwrap();
    assert!(md.contains("| angle of repose (point source)"));
}

/// `studies/quick.json` end to end through the library, as `study run` does it: run the study,
/// build the job list from `job.json`, reduce, draw, report. Slow (minutes on 2 cores), so
/// ignored by default: `cargo test --release --test it report_quick -- --ignored`; set
/// SANDPILE_KEEP_FIGURES=DIR to keep the output there.
#[test]
#[ignore]
fn report_quick_study_end_to_end() {
    use sandpile::study::{run_study, Plan, ProgressMode, RunOptions};

    let tmp = tempfile::tempdir().unwrap();
    let out = std::env::var_os("SANDPILE_KEEP_FIGURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| tmp.path().join("out"));
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("studies/quick.json");
    let plan = Plan::load(&manifest, Some(&out)).unwrap();
    let opts = RunOptions { progress: ProgressMode::Quiet, ..RunOptions::default() };
    let cancel = std::sync::atomic::AtomicBool::new(false);
    run_study(&plan, &opts, &cancel).unwrap();

    let jobs = sandpile::study::reduce::job_records(&plan);
    assert_eq!(jobs.len(), plan.jobs.len());
    // A job that failed (e.g. a pile that did not come to rest in time) is reported, not
    // averaged; the study is reduced over the others.
    let failed = jobs.iter().filter(|j| j.failure.is_some()).count();
    assert!(jobs.iter().all(|j| j.done || j.failure.is_some()), "{jobs:#?}");
    let outcome = sandpile::study::reduce::report_plan(&plan).unwrap();
    assert_eq!(outcome.summary.jobs.used, plan.jobs.len() - failed);
    assert_eq!(outcome.summary.jobs.failed, failed);
    let groups_with_data = outcome.summary.groups.iter().filter(|g| g.jobs.used > 0).count();
    // Per group: strain profile, 2 stress maps, 2 field maps, pile, μ_eff; plus one RVE figure.
    assert_eq!(outcome.figures.len(), 8 * groups_with_data);
    let md = fs::read_to_string(&outcome.report).unwrap();
    for f in &outcome.figures {
        let bytes = fs::read(out.join(&f.file)).unwrap();
        assert_eq!(png_size(&bytes), (f.width, f.height), "{}", f.file);
        assert!(md.contains(&format!("]({})", f.file)), "report lacks {}", f.file);
    }
    // Every group with data has all four methods and both states.
    let mut with_derivative = Vec::new();
    for g in outcome.summary.groups.iter().filter(|g| g.jobs.used > 0) {
        assert_eq!(g.states.len(), 2, "{}", g.group);
        assert_eq!(g.strains[0].dip_uyy.len(), 5, "{}", g.group);
        // The derivative method (h and box means) has values in the bottom row.
        let derivative = g.strains[0].dip_uyy.iter().filter(|d| {
            matches!(d.method, FieldMethod::Derivative | FieldMethod::DerivativeBoxMeans)
        });
        if derivative.clone().all(|d| d.dip.sign != 0) {
            with_derivative.push(g.group.clone());
        }
    }
    // In the point-source heaps at least: the line sources' flat 250-particle mounds are about
    // two box rows high, and the forward difference needs eligible boxes beside and above (they
    // had one such bottom-row box, or none, depending on round-off).
    assert!(
        with_derivative.iter().any(|g| g == "point"),
        "derivative values in {with_derivative:?}"
    );
    assert!(md.contains("## RVE-size convergence"));
}
