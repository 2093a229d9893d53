//! `study export` and history frames: the VTK files of a tiny job (counts and values read back
//! with `vtkio`'s parser, the collections), bad input, the frames of `output.frames_every`
//! (spacing, rigid shapes, the first relaxation frame equal to the stored pre state), their
//! resume to identical bytes after a kill, and job ids unchanged where the field is absent.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;
use std::time::Duration;

use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float64Type, UInt32Type};
use sandpile::export::{export_job_dir, ExportError, ExportOptions};
use sandpile::store::{read_state, FRAMES_FILE, FRAME_PARTS_DIR};
use sandpile::study::{run_study, JobOutcome, Plan, ProgressMode, RunOptions};
use vtkio::model::{Attribute, DataSet, Piece, VertexNumbers};

/// One point-source pile of 60 particles recording a frame every 0.01 s.
fn manifest(frames: &str) -> String {
    format!(
        r#"{{
  "name": "tinyframes",
  "seed": 5,
  "defaults": {{
    "particles": 60,
    "integrator": {{ "dt": 1e-5 }},
    "pour": {{ "insertion_rate": 400.0 }},
    "rest": {{ "kinetic_energy_factor": 1e-6, "hold_time": 0.02 }},
    "relaxation": {{ "ramp_time": 0.05, "targets": [ {{ "name": "post", "factor": 0.9 }} ] }}{frames}
  }},
  "groups": [ {{ "name": "point", "protocol": "point_source", "replicas": 1 }} ]
}}"#
    )
}

const FRAMES: &str = r#", "output": { "frames_every": 0.01 }"#;

fn plan(dir: &Path, output: &Path, frames: &str) -> Plan {
    let file = dir.join("m.json");
    std::fs::write(&file, manifest(frames)).unwrap();
    Plan::load(&file, Some(output)).unwrap()
}

fn quiet(abort_at_step: Option<u64>) -> RunOptions {
    RunOptions {
        workers: Some(1),
        threads_per_job: Some(1),
        checkpoint_interval: Duration::from_millis(30),
        progress: ProgressMode::Quiet,
        abort_at_step,
        ..RunOptions::default()
    }
}

struct Reference {
    _dir: tempfile::TempDir,
    job_dir: PathBuf,
    plan: Plan,
}

fn reference() -> &'static Reference {
    static REFERENCE: OnceLock<Reference> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let output = dir.path().join("out");
        let plan = plan(dir.path(), &output, FRAMES);
        let summary = run_study(&plan, &quiet(None), &AtomicBool::new(false)).unwrap();
        assert_eq!(summary.exit_code(), 0, "{:?}", summary.jobs);
        let job_dir = plan.job_dir(&plan.jobs[0].id);
        Reference { _dir: dir, job_dir, plan }
    })
}

fn cell_count(cells: &Option<VertexNumbers>) -> usize {
    match cells {
        Some(VertexNumbers::XML { offsets, .. }) => offsets.len(),
        Some(VertexNumbers::Legacy { num_cells, .. }) => *num_cells as usize,
        None => 0,
    }
}

/// The single piece of a `.vtp` file, parsed by `vtkio`.
fn read_piece(path: &Path) -> vtkio::model::PolyDataPiece {
    let vtk = vtkio::Vtk::import(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let DataSet::PolyData { pieces, .. } = vtk.data else {
        panic!("{}: not PolyData", path.display())
    };
    assert_eq!(pieces.len(), 1);
    match pieces.into_iter().next().unwrap() {
        Piece::Inline(p) => *p,
        _ => panic!("{}: piece not inline", path.display()),
    }
}

fn array<'a>(attrs: &'a [Attribute], name: &str) -> &'a vtkio::IOBuffer {
    attrs
        .iter()
        .find_map(|a| match a {
            Attribute::DataArray(d) if d.name == name => Some(&d.data),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no array {name}"))
}

fn f64s(buffer: &vtkio::IOBuffer) -> Vec<f64> {
    buffer.clone().cast_into::<f64>().expect("a Float64 array")
}

#[test]
fn export_state_files_hold_the_stored_state() {
    let r = reference();
    let out = tempfile::tempdir().unwrap();
    let summary = export_job_dir(&r.job_dir, out.path(), &ExportOptions::default()).unwrap();
    assert_eq!(summary.states, ["pre", "post"]);
    assert!(summary.boxes);
    let id = &r.plan.jobs[0].id;
    let pvd = std::fs::read_to_string(out.path().join(format!("{id}.pvd"))).unwrap();
    for part in ["particles", "contacts", "contact_points", "boxes"] {
        for state in ["pre", "post"] {
            assert!(pvd.contains(&format!("file=\"{state}/{part}.vtp\"")), "{part} {state}: {pvd}");
        }
    }

    let (pre, _) = read_state(&r.job_dir.join("pre")).unwrap();
    let (post, _) = read_state(&r.job_dir.join("post")).unwrap();
    let particles = read_piece(&out.path().join("post/particles.vtp"));
    assert_eq!(cell_count(&particles.polys), post.particles.len());
    assert_eq!(particles.num_points(), post.particles.vertices_x.len());
    let cells = &particles.data.cell;
    assert_eq!(f64s(array(cells, "mass")), post.particles.mass);
    let velocity = f64s(array(cells, "velocity"));
    assert_eq!(velocity.len(), 3 * post.particles.len());
    assert_eq!(velocity.iter().step_by(3).copied().collect::<Vec<_>>(), post.particles.vx);
    // Displacement since pre, matched by id (no particle is lost in the relaxation here).
    assert_eq!(pre.particles.id, post.particles.id);
    let displacement = f64s(array(cells, "displacement"));
    for k in 0..post.particles.len() {
        assert_eq!(displacement[3 * k], post.particles.x[k] - pre.particles.x[k]);
        assert_eq!(displacement[3 * k + 1], post.particles.y[k] - pre.particles.y[k]);
    }
    // Stress tensor: 9 components, zero z row and column, pressure = -(sxx + syy)/2.
    let stress = f64s(array(cells, "stress"));
    let pressure = f64s(array(cells, "pressure"));
    let direct = sandpile::analysis::particle_stress(&post).unwrap();
    for k in 0..post.particles.len() {
        let t = &stress[9 * k..9 * k + 9];
        assert_eq!(
            [t[0], t[1], t[3], t[4]],
            [direct.sxx[k], direct.sxy[k], direct.syx[k], direct.syy[k]]
        );
        assert_eq!([t[2], t[5], t[6], t[7], t[8]], [0.0; 5]);
        assert_eq!(pressure[k], -0.5 * (direct.sxx[k] + direct.syy[k]));
    }
    let contacts = read_piece(&out.path().join("post/contacts.vtp"));
    assert_eq!(cell_count(&contacts.lines), post.contacts.len());
    assert_eq!(f64s(array(&contacts.data.cell, "fn")), post.contacts.fn_total);
    let cloud = read_piece(&out.path().join("post/contact_points.vtp"));
    assert_eq!(cell_count(&cloud.verts), post.contacts.len());
    let points = f64s(&cloud.points);
    assert_eq!(points.iter().step_by(3).copied().collect::<Vec<_>>(), post.contacts.sx);
    let boxes = read_piece(&out.path().join("post/boxes.vtp"));
    assert!(cell_count(&boxes.polys) > 0);
    for m in ["cambou", "cundall", "liao", "derivative"] {
        let strain = f64s(array(&boxes.data.cell, &format!("strain_{m}")));
        assert_eq!(strain.len(), 9 * cell_count(&boxes.polys));
    }
    let pre_boxes = read_piece(&out.path().join("pre/boxes.vtp"));
    assert!(pre_boxes.data.cell.iter().all(|a| !a.name().starts_with("strain_")));
}

#[test]
fn export_bad_input_is_a_clear_error() {
    let r = reference();
    let out = tempfile::tempdir().unwrap();
    let opts =
        ExportOptions { states: Some(vec!["pre".into(), "posst".into()]), ..Default::default() };
    let err = export_job_dir(&r.job_dir, out.path(), &opts).unwrap_err();
    assert!(matches!(err, ExportError::UnknownState { .. }), "{err}");
    let text = err.to_string();
    assert!(text.contains("\"posst\"") && text.contains("pre, post"), "{text}");

    let empty = tempfile::tempdir().unwrap();
    let err = export_job_dir(empty.path(), out.path(), &ExportOptions::default()).unwrap_err();
    assert!(matches!(err, ExportError::NoStates { .. }), "{err}");
    assert!(err.to_string().contains("holds no state"), "{err}");
}

fn u32_column(batch: &arrow::array::RecordBatch, name: &str) -> Vec<u32> {
    batch.column_by_name(name).unwrap().as_primitive::<UInt32Type>().values().to_vec()
}

fn f64_column(batch: &arrow::array::RecordBatch, name: &str) -> Vec<f64> {
    batch.column_by_name(name).unwrap().as_primitive::<Float64Type>().values().to_vec()
}

#[test]
fn export_frames_are_spaced_rigid_and_meet_the_pre_state() {
    let r = reference();
    assert!(!r.job_dir.join(FRAME_PARTS_DIR).exists(), "parts left after the job ended");
    let (batch, _) = sandpile::store::frames::read_frames(&r.job_dir.join(FRAMES_FILE)).unwrap();
    let frame = u32_column(&batch, "frame");
    let id = u32_column(&batch, "id");
    let time = f64_column(&batch, "time");
    let state = batch.column_by_name("state").unwrap().as_string::<i32>().clone();
    assert!(frame.windows(2).all(|w| w[0] <= w[1] && w[1] - w[0] <= 1), "frames in order");
    // Frames of one segment are frames_every apart (1000 steps of 1e-5 s).
    let mut starts: Vec<usize> =
        (0..frame.len()).filter(|&k| k == 0 || frame[k] != frame[k - 1]).collect();
    starts.retain(|&k| state.value(k) == "pre");
    assert!(starts.len() > 3, "only {} pouring frames", starts.len());
    for w in starts.windows(2) {
        assert!((time[w[1]] - time[w[0]] - 0.01).abs() < 1e-9, "{} → {}", time[w[0]], time[w[1]]);
    }
    // Corners are given once per particle: as many non-empty lists as distinct ids.
    let corners = batch.column_by_name("corners_x").unwrap().as_list::<i32>().clone();
    let given = (0..corners.len()).filter(|&k| !corners.value(k).is_empty()).count();
    let mut ids = id.clone();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(given, ids.len());

    // The first relaxation frame is the stored pre state, bit for bit.
    let (pre, _) = read_state(&r.job_dir.join("pre")).unwrap();
    let first = (0..frame.len()).find(|&k| state.value(k) == "post").expect("relaxation frames");
    let rows: Vec<usize> = (first..frame.len()).take_while(|&k| frame[k] == frame[first]).collect();
    assert_eq!(rows.iter().map(|&k| id[k]).collect::<Vec<_>>(), pre.particles.id);
    let x = f64_column(&batch, "x");
    let theta = f64_column(&batch, "theta");
    let vy = f64_column(&batch, "vy");
    for (n, &k) in rows.iter().enumerate() {
        assert_eq!(x[k].to_bits(), pre.particles.x[n].to_bits());
        assert_eq!(theta[k].to_bits(), pre.particles.theta[n].to_bits());
        assert_eq!(vy[k].to_bits(), pre.particles.vy[n].to_bits());
    }
    assert_eq!(time[first], pre.time);

    // The history export: one frame file per frame, polygons of the stored areas.
    let out = tempfile::tempdir().unwrap();
    let summary = export_job_dir(&r.job_dir, out.path(), &ExportOptions::default()).unwrap();
    let distinct = frame.last().map_or(0, |f| *f as usize + 1);
    assert_eq!(summary.frames, distinct);
    assert_eq!(summary.history.len(), 2, "{:?}", summary.history);
    let last_pre = frame[starts[starts.len() - 1]];
    let piece = read_piece(&out.path().join(format!("history/frame-{last_pre:06}.vtp")));
    let points = f64s(&piece.points);
    let VertexNumbers::XML { connectivity, offsets } = piece.polys.clone().unwrap() else {
        panic!()
    };
    let cell_ids = array(&piece.data.cell, "id").clone().cast_into::<u32>().unwrap();
    let mut start = 0usize;
    for (c, &end) in offsets.iter().enumerate() {
        let corners: Vec<(f64, f64)> = connectivity[start..end as usize]
            .iter()
            .map(|&p| (points[3 * p as usize], points[3 * p as usize + 1]))
            .collect();
        let area = 0.5
            * (0..corners.len())
                .map(|i| {
                    let (a, b) = (corners[i], corners[(i + 1) % corners.len()]);
                    a.0 * b.1 - b.0 * a.1
                })
                .sum::<f64>();
        if let Some(row) = pre.particles.id.iter().position(|&i| i == cell_ids[c]) {
            let want = pre.particles.area[row];
            assert!(
                (area - want).abs() < 1e-9 * want,
                "particle {}: {area} vs {want}",
                cell_ids[c]
            );
        }
        start = end as usize;
    }
}

#[test]
fn export_frames_resume_after_a_kill_to_identical_bytes() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let plan = plan(dir.path(), &output, FRAMES);
    let job_dir = plan.job_dir(&plan.jobs[0].id);
    let record = sandpile::study::ledger::JobRecord::read(&r.job_dir).unwrap().unwrap();
    let cancel = AtomicBool::new(false);
    // Killed twice: while pouring, then mid-relaxation (as a SIGKILL would leave it).
    for step in [record.steps / 4, record.steps * 3 / 4] {
        let summary = run_study(&plan, &quiet(Some(step)), &cancel).unwrap();
        assert_eq!(summary.jobs[0].1, JobOutcome::Aborted);
        assert!(!job_dir.join(FRAMES_FILE).exists(), "no frames.parquet before the end");
    }
    let summary = run_study(&plan, &quiet(None), &cancel).unwrap();
    assert!(matches!(summary.jobs[0].1, JobOutcome::Done { resumed_from: Some(_), .. }));
    for file in [FRAMES_FILE, "pre/particles.parquet", "post/particles.parquet"] {
        let a = std::fs::read(r.job_dir.join(file)).unwrap();
        let b = std::fs::read(job_dir.join(file)).unwrap();
        assert!(a == b, "{file} differs after kill and resume");
    }
}

#[test]
fn export_frames_field_absent_keeps_job_ids() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let without = plan(dir.path(), &out, "");
    let empty = plan(dir.path(), &out, r#", "output": {}"#);
    let null = plan(dir.path(), &out, r#", "output": { "frames_every": null }"#);
    let with = plan(dir.path(), &out, FRAMES);
    assert_eq!(without.jobs[0].id, empty.jobs[0].id);
    assert_eq!(without.jobs[0].id, null.jobs[0].id);
    assert_ne!(without.jobs[0].id, with.jobs[0].id);
    // Absent from the hashed and stored parameters unless switched on.
    assert!(!without.jobs[0].spec_json().contains("output"));
    assert!(with.jobs[0].spec_json().contains("\"output\":{\"frames_every\":0.01}"));
    let file = dir.path().join("bad.json");
    std::fs::write(&file, manifest(r#", "output": { "frames_every": -1 }"#)).unwrap();
    let err = Plan::load(&file, None).unwrap_err().to_string();
    assert!(err.contains("defaults.output.frames_every") && err.contains("found -1"), "{err}");
}
