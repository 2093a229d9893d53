//! `study export` and history frames: the VTK files of a tiny job (counts and array names from
//! their headers, the collections; values are read back with VTK by ci/check_vtk.py), bad input, the frames of `output.frames_every`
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

    // Counts and array names from the files' headers (the values are read back with the VTK
    // library itself by ci/check_vtk.py; vtkio 0.6's own parser mis-sizes polygon offsets).
    let (post, _) = read_state(&r.job_dir.join("post")).unwrap();
    let text = std::fs::read_to_string(out.path().join("post/particles.vtp")).unwrap();
    assert_eq!(attr(&text, "NumberOfPolys"), post.particles.len());
    assert_eq!(attr(&text, "NumberOfPoints"), post.particles.vertices_x.len());
    for name in [
        "id",
        "fixed",
        "area",
        "mass",
        "velocity",
        "omega",
        "stress",
        "pressure",
        "displacement",
        "rotation",
    ] {
        assert!(text.contains(&format!("Name=\"{name}\"")), "particles.vtp lacks {name}");
    }
    assert!(text.contains("Tensors=\"stress\""), "stress is not marked as the tensor array");
    let text = std::fs::read_to_string(out.path().join("post/contacts.vtp")).unwrap();
    assert_eq!(attr(&text, "NumberOfLines"), post.contacts.len());
    assert_eq!(attr(&text, "NumberOfPoints"), post.particles.len());
    let text = std::fs::read_to_string(out.path().join("post/contact_points.vtp")).unwrap();
    assert_eq!(attr(&text, "NumberOfVerts"), post.contacts.len());
    let text = std::fs::read_to_string(out.path().join("post/boxes.vtp")).unwrap();
    assert!(attr(&text, "NumberOfPolys") > 0);
    for m in ["cambou", "cundall", "liao", "derivative"] {
        assert!(text.contains(&format!("Name=\"strain_{m}\"")), "boxes.vtp lacks strain_{m}");
    }
    let text = std::fs::read_to_string(out.path().join("pre/boxes.vtp")).unwrap();
    assert!(!text.contains("strain_"), "pre boxes carry strains");
    let text = std::fs::read_to_string(out.path().join("pre/particles.vtp")).unwrap();
    assert!(!text.contains("Name=\"displacement\""), "pre particles carry displacements");
}

/// The integer value of the first `name="…"` attribute in a VTK XML text.
fn attr(text: &str, name: &str) -> usize {
    let key = format!("{name}=\"");
    let start = text.find(&key).unwrap_or_else(|| panic!("no {name}")) + key.len();
    let end = start + text[start..].find('"').unwrap();
    text[start..end].parse().unwrap()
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
    let text = std::fs::read_to_string(out.path().join(format!("history/frame-{last_pre:06}.vtp")))
        .unwrap();
    let rows = frame.iter().filter(|&&f| f == last_pre).count();
    assert_eq!(attr(&text, "NumberOfPolys"), rows);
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
