//! Study orchestrator: manifest errors (file, JSON path, expected, found), the committed
//! schema, plan determinism, locks, and tiny studies run end to end: layout, skip of done
//! jobs, refusal of changed parameters, and resume after a kill to bit-identical Parquet files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;
use std::time::Duration;

use sandpile::study::ledger::{JobRecord, JobStatus, StudyRecord};
use sandpile::study::lock::{JobLock, LockError, LOCK_FILE};
use sandpile::study::{
    analyze_directory, manifest_schema_json, run_study, JobOutcome, Plan, ProgressMode, RunOptions,
};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

// ---------------------------------------------------------------------------------------------
// Bad manifests

/// A valid manifest to break: every case below edits it.
const GOOD: &str = r#"{
  "name": "t",
  "seed": 1,
  "defaults": { "particles": 50, "integrator": { "dt": 1e-5 } },
  "groups": [
    { "name": "a", "protocol": "point_source", "replicas": 2 },
    { "name": "b", "protocol": "line_source", "replicas": 1, "pour": { "insertion_rate": 300 } }
  ]
}"#;

/// Writes `text` to a file named `name` and loads it; returns the error text.
fn load_error(name: &str, text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join(name);
    std::fs::write(&file, text).unwrap();
    match Plan::load(&file, None) {
        Ok(_) => panic!("{name}: accepted a bad manifest:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn edit(from: &str, to: &str) -> String {
    assert!(GOOD.contains(from), "{from}");
    GOOD.replacen(from, to, 1)
}

#[test]
fn study_good_manifest_is_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("good.json");
    std::fs::write(&file, GOOD).unwrap();
    let plan = Plan::load(&file, None).unwrap();
    assert_eq!(plan.jobs.len(), 3);
    assert_eq!(plan.output, Path::new("runs/t"));
    let b = plan.jobs.iter().find(|j| j.group == "b").unwrap();
    assert_eq!(b.spec.pour.insertion_rate, 300.0);
    // Fields the group does not name keep the defaults.
    assert_eq!(b.spec.pour.drop_height, 2.0);
    assert_eq!(b.spec.integrator.dt, 1e-5);
    assert_eq!(b.spec.particles, 50);
}

#[test]
fn study_bad_manifests_name_file_path_expected_and_found() {
    // (case, manifest text, expected fragments of the message)
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "unknown_top_level_field",
            edit(r#""seed": 1,"#, r#""seed": 1, "sed": 2,"#),
            vec!["at `sed`", "unknown field `sed`", "expected one of `name`"],
        ),
        (
            "unknown_default_field",
            edit(r#""dt": 1e-5"#, r#""dt": 1e-5, "dtt": 1"#),
            vec!["at `defaults.integrator.dtt`", "unknown field `dtt`", "expected one of"],
        ),
        (
            "unknown_group_override_field",
            edit(r#""insertion_rate": 300"#, r#""insertion_rat": 300"#),
            vec!["at `groups[1].pour.insertion_rat`", "unknown field `insertion_rat`"],
        ),
        (
            "wrong_type",
            edit(r#""particles": 50"#, r#""particles": "many""#),
            vec!["`defaults.particles`", "expected u32, found string \"many\"", "line 4"],
        ),
        (
            "wrong_type_in_override",
            edit(r#""insertion_rate": 300"#, r#""insertion_rate": "fast""#),
            vec!["`groups[1].pour.insertion_rate`", "expected f64, found string \"fast\""],
        ),
        (
            "negative_dt_in_group",
            edit(r#""replicas": 1,"#, r#""replicas": 1, "integrator": { "dt": -1e-5 },"#),
            vec!["`groups[1].integrator.dt`", "expected a time step dt > 0 s, found -0.00001"],
        ),
        (
            "negative_friction",
            edit(r#""particles": 50,"#, r#""particles": 50, "material": { "friction": -0.1 },"#),
            vec!["`defaults.material.friction`", "μ ≥ 0", "found -0.1"],
        ),
        (
            "zero_particles",
            edit(r#""replicas": 2 }"#, r#""replicas": 2, "particles": 0 }"#),
            vec!["`groups[0].particles`", "expected at least 1 particle, found 0"],
        ),
        (
            "polydispersity_one",
            edit(r#""particles": 50,"#, r#""particles": 50, "shapes": { "polydispersity": 1.0 },"#),
            vec!["`defaults.shapes.polydispersity`", "0 ≤ p < 1", "found 1"],
        ),
        (
            "two_corners",
            edit(r#""particles": 50,"#, r#""particles": 50, "shapes": { "min_corners": 2 },"#),
            vec!["`defaults.shapes.min_corners`", "expected at least 3 corners, found 2"],
        ),
        (
            "too_many_corners",
            edit(
                r#""particles": 50,"#,
                r#""particles": 50, "shapes": { "min_corners": 6, "max_corners": 17 },"#,
            ),
            vec!["`defaults.shapes.max_corners`", "expected at most 16 corners, found 17"],
        ),
        (
            "min_above_max_corners",
            edit(
                r#""particles": 50,"#,
                r#""particles": 50, "shapes": { "min_corners": 9, "max_corners": 7 },"#,
            ),
            vec![
                "`defaults.shapes.max_corners`",
                "expected max_corners ≥ min_corners = 9, found 7",
            ],
        ),
        (
            "zero_replicas",
            edit(r#""replicas": 2"#, r#""replicas": 0"#),
            vec!["`groups[0].replicas`", "expected at least 1 replica, found 0"],
        ),
        (
            "negative_replicas",
            edit(r#""replicas": 2"#, r#""replicas": -2"#),
            vec!["`groups[0].replicas`", "expected u32, found integer `-2`"],
        ),
        (
            "duplicate_group",
            edit(r#""name": "b""#, r#""name": "a""#),
            vec!["`groups[1].name`", "unique group name", "\"a\""],
        ),
        (
            "group_name_not_a_folder",
            edit(r#""name": "b""#, r#""name": "b/c""#),
            vec!["`groups[1].name`", "usable as a folder name", "\"b/c\""],
        ),
        (
            "unknown_protocol",
            edit(r#""point_source""#, r#""spiral_source""#),
            vec!["`groups[0].protocol`", "`point_source`", "found `spiral_source`"],
        ),
        (
            "missing_seed",
            edit(r#""seed": 1,"#, ""),
            vec!["at the top level", "required field `seed`"],
        ),
        (
            "syntax_error",
            edit(r#""replicas": 1,"#, r#""replicas": 1,,"#),
            vec!["invalid JSON", "line 7"],
        ),
        (
            "no_groups",
            r#"{"name": "t", "seed": 1, "groups": []}"#.into(),
            vec!["`groups`", "at least one group"],
        ),
        (
            "factor_and_gravity",
            edit(
                r#""dt": 1e-5 } }"#,
                r#""dt": 1e-5 }, "relaxation": { "targets": [ { "name": "post", "factor": 0.9, "gravity": 5 } ] } }"#,
            ),
            vec![
                "`defaults.relaxation.targets[0]`",
                "exactly one of `factor` and `gravity`, found both",
            ],
        ),
        (
            "target_named_pre",
            edit(
                r#""dt": 1e-5 } }"#,
                r#""dt": 1e-5 }, "relaxation": { "targets": [ { "name": "pre", "factor": 0.9 } ] } }"#,
            ),
            vec!["`defaults.relaxation.targets[0].name`", "other than \"pre\""],
        ),
        (
            "duplicate_target",
            edit(
                r#""replicas": 1,"#,
                r#""replicas": 1, "relaxation": { "targets": [ { "name": "p", "factor": 0.9 }, { "name": "p", "gravity": 5 } ] },"#,
            ),
            vec!["`groups[1].relaxation.targets[1].name`", "unique target name"],
        ),
        (
            "negative_target_gravity",
            edit(
                r#""dt": 1e-5 } }"#,
                r#""dt": 1e-5 }, "relaxation": { "targets": [ { "name": "low", "gravity": -5 } ] } }"#,
            ),
            vec![
                "`defaults.relaxation.targets[0].gravity`",
                "expected a gravity > 0 m/s², found -5",
            ],
        ),
        (
            "bad_analysis_stride",
            edit(r#""dt": 1e-5 } }"#, r#""dt": 1e-5 }, "analysis": { "stride_fraction": 2 } }"#),
            vec!["`defaults.analysis.stride_fraction`", "[1/64, 1]", "found 2.0"],
        ),
        (
            "trailing_text",
            format!("{GOOD} {{}}"),
            vec!["expected the end of the document", "line 9"],
        ),
    ];
    assert!(cases.len() >= 10);
    let mut wrong = Vec::new();
    for (name, text, fragments) in &cases {
        let file = format!("{name}.json");
        let message = load_error(&file, text);
        let missing: Vec<&str> = fragments
            .iter()
            .copied()
            .chain([file.as_str()])
            .filter(|f| !message.contains(*f))
            .collect();
        if !missing.is_empty() {
            wrong.push(format!("{name}: missing {missing:?} in:\n    {message}"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn study_all_problems_are_reported_at_once() {
    let text = edit(
        r#""particles": 50,"#,
        r#""particles": 0, "material": { "friction": -1, "density": 0 },"#,
    );
    let message = load_error("many.json", &text);
    assert!(message.contains("(3 problems)"), "{message}");
    for path in ["defaults.particles", "defaults.material.friction", "defaults.material.density"] {
        assert!(message.contains(path), "{path} missing:\n{message}");
    }
}

#[test]
fn study_unreadable_manifest_names_the_file() {
    let message = Plan::load(Path::new("/nonexistent/none.json"), None).unwrap_err().to_string();
    assert!(message.contains("/nonexistent/none.json"), "{message}");
}

// ---------------------------------------------------------------------------------------------
// Schema and shipped manifests

#[test]
fn study_committed_schema_is_up_to_date() {
    let path = repo("schemas/study.schema.json");
    let fresh = manifest_schema_json();
    if std::env::var_os("UPDATE_SCHEMA").is_some() {
        std::fs::write(&path, &fresh).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == fresh,
        "{} is out of date: regenerate it with `cargo run --release -- schema > \
         schemas/study.schema.json` (or UPDATE_SCHEMA=1 cargo test --release --test it study)",
        path.display()
    );
    let schema: serde_json::Value = serde_json::from_str(&fresh).unwrap();
    assert_eq!(schema["title"], "sandpile study manifest");
    for field in ["name", "seed", "groups", "defaults", "output"] {
        assert!(schema["properties"].get(field).is_some(), "{field}");
    }
}

#[test]
fn study_shipped_manifests_are_valid() {
    let paper = Plan::load(&repo("studies/paper.json"), None).unwrap();
    let count = |plan: &Plan, group: &str| plan.jobs.iter().filter(|j| j.group == group).count();
    assert_eq!(paper.jobs.len(), 25);
    assert_eq!(count(&paper, "point"), 14);
    assert_eq!(count(&paper, "line"), 11);
    for job in &paper.jobs {
        assert_eq!(job.spec.particles, 6500);
        assert_eq!(job.spec.integrator.dt, 2e-6);
        assert_eq!(job.spec.relaxation.targets.len(), 1);
        assert_eq!(job.spec.relaxation.targets[0].factor, Some(0.9));
        // The rates the insertion-rate study (`studies/rate.json`) found quasi-static.
        let rate = if job.group == "point" { 25.0 } else { 100.0 };
        assert_eq!(job.spec.pour.insertion_rate, rate, "{}", job.id);
    }
    let rates = Plan::load(&repo("studies/rate.json"), None).unwrap();
    assert!(rates.jobs.iter().any(|j| j.spec.pour.insertion_rate == 12.5));
    let gravity = Plan::load(&repo("studies/gravity.json"), None).unwrap();
    let mut built: Vec<f64> = gravity.jobs.iter().map(|j| j.spec.gravity).collect();
    built.dedup();
    for g in [5.0, 9.81, 20.0] {
        assert!(built.contains(&g), "no pile built at g = {g}");
    }
    let changed: Vec<f64> = gravity
        .jobs
        .iter()
        .filter(|j| j.spec.gravity == 9.81)
        .flat_map(|j| j.spec.relaxation.targets.iter().filter_map(|t| t.gravity))
        .collect();
    assert!(changed.contains(&5.0) && changed.contains(&20.0), "{changed:?}");
    let quick = Plan::load(&repo("studies/quick.json"), None).unwrap();
    assert!(quick.jobs.len() <= 6);
    assert!(count(&quick, "point") >= 1 && count(&quick, "line") >= 1);
}

// ---------------------------------------------------------------------------------------------
// Plan determinism

#[test]
fn study_plan_is_deterministic_and_seeds_differ() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.json");
    std::fs::write(&file, GOOD).unwrap();
    let a = Plan::load(&file, None).unwrap();
    let b = Plan::load(&file, None).unwrap();
    assert_eq!(a, b);
    let ids: Vec<&str> = a.jobs.iter().map(|j| j.id.as_str()).collect();
    let mut sorted = ids.clone();
    sorted.sort();
    assert_eq!(ids, sorted, "jobs are ordered by id");
    for job in &a.jobs {
        let (prefix, hash) = job.id.rsplit_once('-').unwrap();
        assert_eq!(prefix, format!("{}-{:03}", job.group, job.replica));
        assert!(hash.len() == 8 && hash.chars().all(|c| c.is_ascii_hexdigit()), "{}", job.id);
    }
    let seeds: std::collections::BTreeSet<u64> = a.jobs.iter().map(|j| j.spec.seed).collect();
    assert_eq!(seeds.len(), a.jobs.len(), "every job has its own seed");

    // Another parameter: other ids in that group, same seeds.
    std::fs::write(&file, GOOD.replace("300", "301")).unwrap();
    let c = Plan::load(&file, None).unwrap();
    for (x, y) in a.jobs.iter().zip(&c.jobs) {
        assert_eq!(x.spec.seed, y.spec.seed);
        assert_eq!(x.id == y.id, x.group == "a", "{} vs {}", x.id, y.id);
    }
    // Another study seed: other seeds and ids.
    std::fs::write(&file, GOOD.replace(r#""seed": 1"#, r#""seed": 2"#)).unwrap();
    let d = Plan::load(&file, None).unwrap();
    for (x, y) in a.jobs.iter().zip(&d.jobs) {
        assert_ne!(x.spec.seed, y.spec.seed);
        assert_ne!(x.id, y.id);
    }
    // --output overrides the manifest.
    let e = Plan::load(&file, Some(Path::new("/tmp/elsewhere"))).unwrap();
    assert_eq!(e.output, Path::new("/tmp/elsewhere"));
}

// ---------------------------------------------------------------------------------------------
// Locks

#[test]
fn study_lock_is_exclusive_and_stale_locks_are_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let lock = JobLock::acquire(dir.path()).unwrap();
    assert!(lock.recovered_from.is_none());
    match JobLock::acquire(dir.path()) {
        Err(LockError::Busy { holder: Some(h), other_host: false, .. }) => {
            assert_eq!(h.pid, std::process::id())
        }
        other => panic!("expected busy, got {other:?}"),
    }
    assert!(JobLock::probe(dir.path()).is_some());
    drop(lock);
    assert!(!dir.path().join(LOCK_FILE).exists(), "released locks are removed");
    assert!(JobLock::probe(dir.path()).is_none());

    // A holder that died (file left, advisory lock gone) is recovered.
    JobLock::acquire(dir.path()).unwrap().abandon();
    assert!(dir.path().join(LOCK_FILE).exists());
    assert!(JobLock::probe(dir.path()).is_none());
    let lock = JobLock::acquire(dir.path()).unwrap();
    assert_eq!(lock.recovered_from.as_ref().map(|h| h.pid), Some(std::process::id()));
    drop(lock);

    // A lock of another host is never taken over.
    let line = r#"{"pid":1,"host":"elsewhere.example","started":"2026-01-01T00:00:00.000Z"}"#;
    std::fs::write(dir.path().join(LOCK_FILE), line).unwrap();
    match JobLock::acquire(dir.path()) {
        Err(e @ LockError::Busy { other_host: true, .. }) => {
            assert!(e.to_string().contains("elsewhere.example"), "{e}")
        }
        other => panic!("expected busy, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Tiny studies end to end

/// One point-source pile of 60 particles at Δt = 1e-5 s, quick to settle. The most energetic
/// particle is left out of the rest criterion: with the portable trigonometry (issue 14) this
/// seed's pile has a lone particle rocking at the toe (README, *Model choices*), which kept it
/// from ever counting as at rest.
fn tiny_manifest(insertion_rate: f64) -> String {
    format!(
        r#"{{
  "name": "tiny",
  "seed": 7,
  "defaults": {{
    "particles": 60,
    "integrator": {{ "dt": 1e-5 }},
    "pour": {{ "insertion_rate": {insertion_rate:?} }},
    "rest": {{ "kinetic_energy_factor": 1e-6, "hold_time": 0.02, "ignore_most_energetic": 1 }},
    "relaxation": {{ "ramp_time": 0.05, "targets": [ {{ "name": "post", "factor": 0.9 }} ] }}
  }},
  "groups": [ {{ "name": "point", "protocol": "point_source", "replicas": 1 }} ]
}}"#
    )
}

fn tiny_plan(dir: &Path, output: &Path, insertion_rate: f64) -> Plan {
    let file = dir.join("tiny.json");
    std::fs::write(&file, tiny_manifest(insertion_rate)).unwrap();
    Plan::load(&file, Some(output)).unwrap()
}

fn quiet(abort_at_step: Option<u64>) -> RunOptions {
    RunOptions {
        workers: Some(1),
        threads_per_job: Some(1),
        checkpoint_interval: Duration::from_millis(50),
        progress: ProgressMode::Quiet,
        abort_at_step,
        ..RunOptions::default()
    }
}

/// The files of a study output that hold the jobs' results: every Parquet file but those of
/// `reduced/`, by relative path (the study-level `reduced/` tables are written only by the binary's
/// `study run`, after the jobs, and are compared separately where needed).
fn parquet_files(output: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                let rel = path.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(output, output, &mut out);
    out.retain(|name, _| !name.starts_with("reduced/"));
    out
}

fn assert_same_files(a: &BTreeMap<String, Vec<u8>>, b: &BTreeMap<String, Vec<u8>>) {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in a {
        assert!(
            *bytes == b[name],
            "{name} differs: blake3 {} vs {}",
            blake3::hash(bytes).to_hex(),
            blake3::hash(&b[name]).to_hex()
        );
    }
}

/// The uninterrupted reference run (shared by the tests below).
struct Reference {
    _dir: tempfile::TempDir,
    work: PathBuf,
    output: PathBuf,
    plan: Plan,
    files: BTreeMap<String, Vec<u8>>,
}

fn reference() -> &'static Reference {
    static REFERENCE: OnceLock<Reference> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let work = dir.path().to_owned();
        let output = work.join("out");
        let plan = tiny_plan(&work, &output, 400.0);
        let cancel = AtomicBool::new(false);
        let summary = run_study(&plan, &quiet(None), &cancel).unwrap();
        assert_eq!(summary.exit_code(), 0, "{:?}", summary.jobs);
        assert!(matches!(summary.jobs[0].1, JobOutcome::Done { resumed_from: None, .. }));
        let files = parquet_files(&output);
        Reference { _dir: dir, work, output, plan, files }
    })
}

#[test]
fn study_tiny_run_writes_the_layout_and_skips_done_jobs() {
    let r = reference();
    let job = &r.plan.jobs[0];
    let job_dir = r.output.join("jobs").join(&job.id);
    for file in [
        "study.json".to_owned(),
        format!("jobs/{}/job.json", job.id),
        format!("jobs/{}/pre/particles.parquet", job.id),
        format!("jobs/{}/pre/contacts.parquet", job.id),
        format!("jobs/{}/post/particles.parquet", job.id),
        format!("jobs/{}/post/contacts.parquet", job.id),
        format!("jobs/{}/analysis/boxes.parquet", job.id),
        format!("jobs/{}/analysis/strain.parquet", job.id),
    ] {
        assert!(r.output.join(&file).is_file(), "{file} missing");
    }
    assert!(!job_dir.join(LOCK_FILE).exists(), "lock released");
    assert!(!job_dir.join("checkpoint.bin").exists(), "checkpoints cleared");
    let hidden: Vec<String> =
        walk_names(&r.output).into_iter().filter(|n| n.contains(".tmp-")).collect();
    assert!(hidden.is_empty(), "temporaries left: {hidden:?}");

    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    assert_eq!(record.status, JobStatus::Done);
    assert_eq!(record.spec, job.spec);
    assert_eq!(record.seed, job.spec.seed);
    assert_eq!(record.states.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["pre", "post"]);
    // Recorded for every state: the triangle's base angles always; the flank fit needs three
    // surface columns on each flank, which a 60-particle heap does not always have.
    assert!(record.states.iter().all(|s| s.angle_of_repose.triangle_mean_deg.is_some()));
    assert_eq!(record.attempts.len(), 1);
    assert_eq!(record.attempts[0].reason, "new job");
    assert!(record.stage_seconds.narrow_phase > 0.0 && record.stage_seconds.output > 0.0);
    assert!(record.stage_seconds.analysis > 0.0);
    // What each phase cost: every step counted once, under the phase it was taken in.
    let names: Vec<&str> = record.phases.iter().map(|c| c.phase.as_str()).collect();
    let targets = &job.spec.relaxation.targets;
    let mut expected = vec!["pouring".to_owned(), "settling".to_owned()];
    for t in targets {
        expected.push(format!("ramping {}", t.name));
        expected.push(format!("relaxing {}", t.name));
    }
    assert_eq!(names, expected);
    assert_eq!(record.phases, record.attempts[0].phases, "one attempt: the job's sums are its");
    assert_eq!(record.attempts[0].threads, Some(1));
    assert_eq!(record.phases.iter().map(|c| c.steps).sum::<u64>(), record.steps);
    let present = record.states[0].particles as u64 + record.states[0].removed;
    for c in &record.phases {
        assert!(c.steps > 0 && c.wall_seconds > 0.0, "{c:?}");
        assert!(c.particle_steps <= c.steps * present, "{c:?}");
        assert!((c.simulated_seconds - c.steps as f64 * job.spec.integrator.dt).abs() < 1e-9);
    }
    // Settling moves every particle present (some still fall off the floor), relaxing those
    // of the pre state; pouring fewer on average.
    let (settling, pre) = (&record.phases[1], record.states[0].particles as u64);
    assert!(settling.particle_steps >= settling.steps * pre, "{settling:?}");
    for relaxing in &record.phases[2..] {
        assert!(relaxing.particle_steps <= relaxing.steps * pre, "{relaxing:?}");
        assert!(relaxing.particle_steps >= relaxing.steps * record.states[1].particles as u64);
    }
    // Pouring at a steady rate: on average about half the particles are present.
    let pouring = &record.phases[0];
    let mean_present = pouring.particle_steps as f64 / pouring.steps as f64;
    assert!((0.4..0.6).contains(&(mean_present / present as f64)), "{pouring:?}, {present}");
    let phase_wall: f64 = record.phases.iter().map(|c| c.wall_seconds).sum();
    assert!(phase_wall <= record.wall_seconds, "{phase_wall} > {}", record.wall_seconds);
    let analysis = record.analysis.as_ref().unwrap();
    assert!(analysis.box_rows > 0 && analysis.strain_rows > 0);
    assert!(record.started.is_some() && record.ended.is_some());

    let study = StudyRecord::read(&r.output).unwrap();
    assert_eq!(study.name, "tiny");
    assert_eq!(study.jobs.len(), 1);
    assert_eq!(study.jobs[0].status, JobStatus::Done);
    assert!(study.runs.iter().all(|run| run.outcome.as_deref() == Some("complete")));

    // Parquet provenance.
    let pre = sandpile::store::read_table(&job_dir.join("pre/particles.parquet")).unwrap();
    assert_eq!(pre.metadata["sandpile.state"], "pre");
    assert_eq!(pre.metadata["sandpile.job_id"], job.id);
    assert_eq!(pre.metadata["sandpile.params"], job.spec_json());
    assert!(pre.metadata["sandpile.code_version"].starts_with("sandpile "));
    // Particle stress columns (issue 5) equal the analysis of the stored state itself.
    let (snap, _) = sandpile::store::read_state(&job_dir.join("pre")).unwrap();
    let stress = sandpile::analysis::particle_stress(&snap).unwrap();
    for (name, expected) in
        [("sxx", &stress.sxx), ("sxy", &stress.sxy), ("syx", &stress.syx), ("syy", &stress.syy)]
    {
        let column = pre.batch.column_by_name(name).unwrap_or_else(|| panic!("no column {name}"));
        let column = column.as_any().downcast_ref::<arrow::array::Float64Array>().unwrap();
        assert_eq!(column.values().to_vec(), *expected, "column {name}");
    }
    assert!(stress.syy.iter().any(|s| *s < 0.0), "no compressed particle in a resting pile");
    let boxes = sandpile::store::read_table(&job_dir.join("analysis/boxes.parquet")).unwrap();
    assert_eq!(boxes.metadata["sandpile.table"], "boxes");
    assert_eq!(boxes.batch.num_rows(), analysis.box_rows);

    let status = sandpile::study::study_status(&r.plan).unwrap();
    assert_eq!(status.count(JobStatus::Done), 1, "{status}");
    assert!(status.to_string().contains(&job.id));
}

fn walk_names(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let entry = entry.unwrap();
        out.push(entry.file_name().to_string_lossy().into_owned());
        if entry.path().is_dir() {
            out.extend(walk_names(&entry.path()));
        }
    }
    out
}

#[test]
fn study_second_run_skips_and_changed_parameters_are_refused() {
    let r = reference();
    // Work on a copy: the reference stays untouched for the other tests.
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    copy_dir(&r.output, &output);
    let cancel = AtomicBool::new(false);

    let same = tiny_plan(dir.path(), &output, 400.0);
    let summary = run_study(&same, &quiet(None), &cancel).unwrap();
    assert_eq!(summary.jobs[0].1, JobOutcome::AlreadyDone);
    assert_same_files(&r.files, &parquet_files(&output));

    let changed = tiny_plan(dir.path(), &output, 500.0);
    let err = run_study(&changed, &quiet(None), &cancel).unwrap_err();
    let message = format!("{err:#}");
    assert!(matches!(err, sandpile::study::Error::Superseded(_)), "{message}");
    for fragment in ["pour.insertion_rate: 400.0 → 500.0", "--output", "--force", &same.jobs[0].id]
    {
        assert!(message.contains(fragment), "{fragment:?} missing in:\n{message}");
    }
    let status = sandpile::study::study_status(&changed).unwrap();
    assert_eq!(status.superseded.len(), 1, "{status}");

    // --force moves the old job aside (the new job is stopped at once by the test hook).
    let opts = RunOptions { force: true, ..quiet(Some(0)) };
    let summary = run_study(&changed, &opts, &cancel).unwrap();
    assert_eq!(summary.superseded.len(), 1);
    assert!(output.join("superseded").join(&same.jobs[0].id).join("job.json").is_file());
    assert!(!output.join("jobs").join(&same.jobs[0].id).exists());
}

/// Analysis settings are not part of a job's identity: changing them re-analyses the stored
/// states of a done job (same id, no new attempt, states untouched), to the same bytes a run
/// from scratch with those settings writes.
#[test]
fn study_changed_analysis_settings_reanalyse_without_simulating() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    copy_dir(&r.output, &output);
    let text = tiny_manifest(400.0).replace(
        r#"    "relaxation""#,
        r#"    "analysis": { "box_side_diameters": 6 },
    "relaxation""#,
    );
    let file = dir.path().join("tiny.json");
    std::fs::write(&file, &text).unwrap();
    let plan = Plan::load(&file, Some(&output)).unwrap();
    assert_eq!(plan.jobs[0].id, r.plan.jobs[0].id, "the analysis changed the job id");
    let cancel = AtomicBool::new(false);
    let summary = run_study(&plan, &quiet(None), &cancel).unwrap();
    assert!(matches!(summary.jobs[0].1, JobOutcome::Reanalysed { .. }), "{:?}", summary.jobs);
    assert_eq!(summary.exit_code(), 0);
    let job_dir = output.join("jobs").join(&plan.jobs[0].id);
    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    let before = JobRecord::read(&r.output.join("jobs").join(&plan.jobs[0].id)).unwrap().unwrap();
    assert_eq!(record.attempts.len(), before.attempts.len(), "the job was simulated again");
    assert_eq!(record.analysis_params.box_side_diameters, 6.0);
    assert_eq!(record.analysis.as_ref().unwrap().params.box_side_diameters, 6.0);
    let files = parquet_files(&output);
    for (name, bytes) in &r.files {
        let is_analysis = name.contains("/analysis/");
        assert_eq!(files[name] == *bytes, !is_analysis, "{name}: changed = {}", is_analysis);
    }
    // The same bytes as a run from scratch with these settings.
    let fresh = dir.path().join("fresh");
    let fresh_plan = Plan::load(&file, Some(&fresh)).unwrap();
    let summary = run_study(&fresh_plan, &quiet(None), &cancel).unwrap();
    assert!(matches!(summary.jobs[0].1, JobOutcome::Done { .. }));
    assert_same_files(&parquet_files(&fresh), &files);
    // And then it is done.
    let summary = run_study(&plan, &quiet(None), &cancel).unwrap();
    assert_eq!(summary.jobs[0].1, JobOutcome::AlreadyDone);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// A step between the pre state and the end of the reference run.
fn step_after_pre(r: &Reference) -> u64 {
    let record = JobRecord::read(&r.output.join("jobs").join(&r.plan.jobs[0].id)).unwrap().unwrap();
    let pre_step = (record.state("pre").unwrap().time / 1e-5).round() as u64;
    (pre_step + record.steps) / 2
}

#[test]
fn study_killed_run_resumes_to_identical_files() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let plan = tiny_plan(dir.path(), &output, 400.0);
    let cancel = AtomicBool::new(false);
    let job_dir = output.join("jobs").join(&plan.jobs[0].id);

    // "Killed" mid-relaxation: no record update, lock file and checkpoints left behind.
    let summary = run_study(&plan, &quiet(Some(step_after_pre(r))), &cancel).unwrap();
    assert_eq!(summary.jobs[0].1, JobOutcome::Aborted);
    assert!(job_dir.join(LOCK_FILE).exists());
    assert!(job_dir.join("checkpoint.bin").exists());
    assert!(job_dir.join("pre/particles.parquet").exists());
    assert!(!job_dir.join("analysis").exists());
    let status = sandpile::study::study_status(&plan).unwrap();
    assert_eq!(status.count(JobStatus::Interrupted), 1, "{status}");

    let summary = run_study(&plan, &quiet(None), &cancel).unwrap();
    assert!(
        matches!(summary.jobs[0].1, JobOutcome::Done { resumed_from: Some(t), .. } if t > 0.0),
        "{:?}",
        summary.jobs
    );
    assert_same_files(&r.files, &parquet_files(&output));
    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    assert_eq!(record.attempts.len(), 2);
    let second = &record.attempts[1];
    assert!(
        second.reason.starts_with("resumed after the previous process died"),
        "{}",
        second.reason
    );
    assert!(second.reason.contains("resumed from checkpoint at t = "), "{}", second.reason);
    assert!(second.warnings.iter().any(|w| w.contains("stale lock")), "{:?}", second.warnings);
}

/// Waits until `dir` holds a checkpoint (or `give_up` says stop); false on time-out.
fn wait_for_checkpoint(dir: &Path, give_up: &dyn Fn() -> bool) -> bool {
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    while !dir.join("checkpoint.bin").exists() {
        if give_up() || std::time::Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    true
}

#[test]
fn study_cancelled_run_checkpoints_and_resumes() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let plan = tiny_plan(dir.path(), &output, 400.0);
    let job_dir = output.join("jobs").join(&plan.jobs[0].id);
    let cancel = AtomicBool::new(false);
    let summary = std::thread::scope(|s| {
        s.spawn(|| {
            // As Ctrl-C would: once the job runs, a while after its first checkpoint.
            if wait_for_checkpoint(&job_dir, &|| false) {
                std::thread::sleep(Duration::from_millis(300));
            }
            cancel.store(true, std::sync::atomic::Ordering::SeqCst);
        });
        run_study(&plan, &quiet(None), &cancel).unwrap()
    });
    assert!(summary.cancelled);
    assert_eq!(summary.exit_code(), 130);
    assert!(matches!(summary.jobs[0].1, JobOutcome::Cancelled { .. }), "{:?}", summary.jobs);
    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    assert_eq!(record.status, JobStatus::Interrupted);
    assert!(!job_dir.join(LOCK_FILE).exists());

    let summary = run_study(&plan, &quiet(None), &AtomicBool::new(false)).unwrap();
    assert!(matches!(summary.jobs[0].1, JobOutcome::Done { resumed_from: Some(_), .. }));
    assert_same_files(&r.files, &parquet_files(&output));
    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    assert!(record.attempts[1].reason.starts_with("resumed after interruption"));
    assert!(record.attempts[0].outcome.as_deref().unwrap().starts_with("cancelled at t = "));
    // The job's phase costs sum both attempts; the resumed one started where the first stopped.
    let total =
        |phases: &[sandpile::protocol::PhaseCost]| phases.iter().map(|c| c.steps).sum::<u64>();
    let (first, second) = (total(&record.attempts[0].phases), total(&record.attempts[1].phases));
    assert!(first > 0 && second > 0, "{first} {second}");
    assert_eq!(total(&record.phases), first + second);
    assert!(first + second >= reference_steps(r), "{first} + {second} < {}", reference_steps(r));
}

/// Steps of the reference run's job.
fn reference_steps(r: &Reference) -> u64 {
    JobRecord::read(&r.output.join("jobs").join(&r.plan.jobs[0].id)).unwrap().unwrap().steps
}

#[test]
fn study_analyze_directory_gives_identical_bytes_and_honours_box_size() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let job = &r.plan.jobs[0];
    let copy = dir.path().join(&job.id);
    copy_dir(&r.output.join("jobs").join(&job.id), &copy);
    std::fs::remove_dir_all(copy.join("analysis")).unwrap();
    let summary = analyze_directory(&copy, None, None).unwrap();
    assert_eq!(summary.states, ["pre", "post"]);
    for file in ["boxes.parquet", "strain.parquet"] {
        let original = &r.files[&format!("jobs/{}/analysis/{file}", job.id)];
        let again = std::fs::read(copy.join("analysis").join(file)).unwrap();
        assert!(*original == again, "{file} differs after reanalysis");
    }
    // Another box size: other boxes.
    let wide = analyze_directory(&copy, Some(48.0), None).unwrap();
    assert!(wide.box_rows < summary.box_rows, "{} vs {}", wide.box_rows, summary.box_rows);
    // A single state directory: box stress only.
    let single = analyze_directory(&copy.join("post"), None, None).unwrap();
    assert_eq!(single.states, ["post"]);
    assert_eq!(single.strain_rows, 0);
    let _ = &r.work;
}

#[test]
fn study_binary_killed_with_sigkill_resumes_to_identical_files() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let plan = tiny_plan(dir.path(), &output, 400.0);
    let job_dir = output.join("jobs").join(&plan.jobs[0].id);
    let study = |extra: &[&str]| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_study"));
        cmd.arg("run")
            .arg(&plan.manifest_path)
            .arg("--output")
            .arg(&output)
            .args(["--workers", "1", "--threads-per-job", "1", "--progress", "lines"])
            .args(["--checkpoint-interval", "0.05"])
            .args(extra)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        cmd
    };
    let reference_wall = JobRecord::read(&r.output.join("jobs").join(&plan.jobs[0].id))
        .unwrap()
        .unwrap()
        .wall_seconds;
    let mut child = study(&[]).spawn().unwrap();
    // Kill a while after the first checkpoint, well before the end.
    let running = std::cell::RefCell::new(&mut child);
    let exited = || running.borrow_mut().try_wait().unwrap().is_some();
    assert!(wait_for_checkpoint(&job_dir, &exited), "no checkpoint before the run ended");
    std::thread::sleep(Duration::from_secs_f64(0.4 * reference_wall));
    assert!(!exited(), "the run ended before it could be killed");
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let status = study(&[]).status().unwrap();
    assert!(status.success(), "{status:?}");
    assert_same_files(&r.files, &parquet_files(&output));
    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    assert!(record.attempts.len() >= 2);
    assert!(record.attempts.last().unwrap().resumed_from.is_some());
}

/// Writes, in `dir`, the tiny pile's manifest plus a group `hasty` whose pouring time limit is
/// hit after a few steps (so its job fails); returns its path.
fn mixed_manifest(dir: &std::path::Path) -> std::path::PathBuf {
    let text = tiny_manifest(400.0).replace(
        r#"{ "name": "point", "protocol": "point_source", "replicas": 1 }"#,
        r#"{ "name": "point", "protocol": "point_source", "replicas": 1 },
    { "name": "hasty", "protocol": "line_source", "replicas": 1, "pour": { "max_time": 0.01 } }"#,
    );
    let file = dir.join("mixed.json");
    std::fs::write(&file, text).unwrap();
    file
}

#[test]
fn study_failed_job_is_recorded_does_not_stop_others_and_is_retried() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let file = mixed_manifest(dir.path());
    let plan = Plan::load(&file, Some(&output)).unwrap();
    assert_eq!(plan.jobs.len(), 2);
    let opts = RunOptions { workers: Some(2), ..quiet(None) };
    let cancel = AtomicBool::new(false);
    let summary = run_study(&plan, &opts, &cancel).unwrap();
    assert_eq!(summary.exit_code(), 1);
    let failed = summary.failed();
    assert_eq!(failed.len(), 1, "{:?}", summary.jobs);
    assert!(failed[0].0.starts_with("hasty-000-"));
    assert!(failed[0].1.contains("pouring did not finish"), "{}", failed[0].1);
    let message = sandpile::study::run::describe_summary(&summary, &file);
    assert!(message.contains(failed[0].0) && message.contains("retries them"), "{message}");
    // The other job is complete, with the same files as alone.
    let point = plan.jobs.iter().find(|j| j.group == "point").unwrap();
    assert_eq!(point.id, r.plan.jobs[0].id);
    assert!(matches!(
        summary.jobs.iter().find(|(id, _)| *id == point.id).unwrap().1,
        JobOutcome::Done { .. }
    ));
    let files = parquet_files(&output.join("jobs").join(&point.id));
    let reference = parquet_files(&r.output.join("jobs").join(&point.id));
    assert_same_files(&reference, &files);

    let hasty_dir = output.join("jobs").join(failed[0].0);
    let record = JobRecord::read(&hasty_dir).unwrap().unwrap();
    assert_eq!(record.status, JobStatus::Failed);
    assert!(record.failure.as_deref().unwrap().contains("pouring did not finish"));
    let study = StudyRecord::read(&output).unwrap();
    assert_eq!(study.runs.last().unwrap().outcome.as_deref(), Some("1 jobs failed"));

    // A rerun retries the failed job only.
    let summary = run_study(&plan, &opts, &cancel).unwrap();
    assert_eq!(summary.jobs.iter().filter(|(_, o)| *o == JobOutcome::AlreadyDone).count(), 1);
    assert_eq!(summary.failed().len(), 1);
    let record = JobRecord::read(&hasty_dir).unwrap().unwrap();
    assert_eq!(record.attempts.len(), 2);
    assert!(record.attempts[1].reason.starts_with("retried after failure (pouring did not"));

    // Bug 3: `study reduce` reduces the done job and says so; its exit status tells an
    // incomplete study (2) from an error (1).
    let report = sandpile::study::reduce::reduce_study(&plan).unwrap();
    let text = report.to_string();
    assert!(report.results.is_some(), "{text}");
    assert_eq!(report.exit_code(), sandpile::study::reduce::EXIT_INCOMPLETE);
    assert!(!text.contains("nothing reduced"), "{text}");
    assert!(text.contains("1 of 2 jobs not done; reduced the 1 done jobs"), "{text}");
    assert!(text.contains(failed[0].0), "{text}");
}

/// What a Slurm array task does: `study run --job-index K` runs the K-th job only; SIGUSR1
/// (Slurm's `--signal=B:USR1@<lead>` before a time limit) makes it checkpoint and exit
/// non-zero; the next `--job-index K` resumes it to the files of an uninterrupted run.
#[test]
fn study_job_index_runs_one_job_and_sigusr1_checkpoints() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    // The tiny pile (plan index 1: `point-…` sorts after `hasty-…`) and a job that fails.
    let file = mixed_manifest(dir.path());
    let plan = Plan::load(&file, Some(&output)).unwrap();
    let k = plan.jobs.iter().position(|j| j.group == "point").unwrap();
    let point_dir = output.join("jobs").join(&plan.jobs[k].id);
    let hasty_dir = output.join("jobs").join(&plan.jobs[1 - k].id);
    let study = |index: usize| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_study"));
        cmd.arg("run")
            .arg(&file)
            .arg("--output")
            .arg(&output)
            .args(["--threads-per-job", "1", "--progress", "lines"])
            .args(["--checkpoint-interval", "0.05", "--job-index", &index.to_string()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        cmd
    };
    // Out of range: an error, nothing run.
    let status = study(2).status().unwrap();
    assert!(!status.success());

    let mut child = study(k).spawn().unwrap();
    let running = std::cell::RefCell::new(&mut child);
    let exited = || running.borrow_mut().try_wait().unwrap().is_some();
    assert!(wait_for_checkpoint(&point_dir, &exited), "no checkpoint before the run ended");
    let pid = child.id().to_string();
    let kill = std::process::Command::new("kill").args(["-USR1", &pid]).status().unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status:?}");
    let record = JobRecord::read(&point_dir).unwrap().unwrap();
    assert_eq!(record.status, JobStatus::Interrupted);
    assert!(!hasty_dir.exists(), "--job-index ran another job");

    let status = study(k).status().unwrap();
    assert!(status.success(), "{status:?}");
    let reference = parquet_files(&r.output.join("jobs").join(&plan.jobs[k].id));
    assert_same_files(&reference, &parquet_files(&point_dir));
    assert!(JobRecord::read(&point_dir).unwrap().unwrap().attempts[1].resumed_from.is_some());
    assert!(!hasty_dir.exists(), "--job-index ran another job");
    // The failing job: exit 1.
    assert_eq!(study(1 - k).status().unwrap().code(), Some(1));
    assert_eq!(JobRecord::read(&hasty_dir).unwrap().unwrap().status, JobStatus::Failed);
}

// ---------------------------------------------------------------------------------------------
// Issue 14

/// `study run` of the tiny study as a separate process on a simulated host.
fn study_process(plan: &Plan, output: &Path, host: &str) -> std::process::Command {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_study"));
    cmd.arg("run")
        .arg(&plan.manifest_path)
        .arg("--output")
        .arg(output)
        .args(["--workers", "1", "--threads-per-job", "1", "--progress", "lines"])
        .args(["--checkpoint-interval", "0.05"])
        .env(sandpile::study::provenance::HOST_NAME_ENV, host)
        .env(sandpile::study::lock::LEASE_PERIOD_ENV, "0.3")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    cmd
}

fn holder_of(job_dir: &Path) -> sandpile::study::lock::Holder {
    let text = std::fs::read_to_string(job_dir.join(LOCK_FILE)).unwrap();
    serde_json::from_str(text.trim()).unwrap()
}

/// Bug 4: a lock left by a process of another host was never recovered. Two hosts simulated
/// by two processes with forged host names: while the holder lives, its lease is refreshed and
/// the other host is refused; once it is killed, the other host takes the job over after the
/// lease expires (4 periods of 0.3 s here), says so, and finishes it to the reference files.
#[test]
fn study_lock_of_a_dead_host_is_taken_over_once_its_lease_expires() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let plan = tiny_plan(dir.path(), &output, 400.0);
    let job_dir = output.join("jobs").join(&plan.jobs[0].id);

    let mut child = study_process(&plan, &output, "node-a.example").spawn().unwrap();
    let running = std::cell::RefCell::new(&mut child);
    let exited = || running.borrow_mut().try_wait().unwrap().is_some();
    assert!(wait_for_checkpoint(&job_dir, &exited), "no checkpoint before the run ended");
    let first = holder_of(&job_dir);
    assert_eq!(first.host, "node-a.example");
    std::thread::sleep(Duration::from_millis(700));
    let later = holder_of(&job_dir);
    assert_eq!((later.pid, &later.started), (first.pid, &first.started));
    assert_ne!(later.refreshed, first.refreshed, "the holder does not refresh its lease");

    // The live holder's lease is current: another host is refused.
    let busy = study_process(&plan, &output, "node-b.example").output().unwrap();
    let text = String::from_utf8_lossy(&busy.stderr);
    assert!(text.contains("being run by another process"), "{text}");
    assert!(!exited(), "the run ended before it could be killed");
    child.kill().unwrap(); // SIGKILL, as a node failure or the OOM killer would
    child.wait().unwrap();

    // Dead, but its lease is not yet expired.
    let busy = study_process(&plan, &output, "node-b.example").output().unwrap();
    let text = String::from_utf8_lossy(&busy.stderr);
    assert!(text.contains("being run by another process"), "{text}");
    std::thread::sleep(Duration::from_millis(1600));
    let done = study_process(&plan, &output, "node-b.example").output().unwrap();
    let text = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{text}");
    assert!(text.contains("warning: took over the lock of pid"), "{text}");
    assert!(text.contains("node-a.example"), "{text}");
    assert_same_files(&r.files, &parquet_files(&output));
    let record = JobRecord::read(&job_dir).unwrap().unwrap();
    let last = record.attempts.last().unwrap();
    assert_eq!(last.host, "node-b.example");
    assert!(last.warnings.iter().any(|w| w.contains("took over the lock")), "{:?}", last.warnings);
    assert!(!job_dir.join(LOCK_FILE).exists());
}

/// Bug 4, in one process: a forged lock line of another host is busy while its file is fresh
/// and is taken over, with a message, once it is older than the lease allows.
#[test]
fn study_lock_of_another_host_is_busy_until_its_lease_expires() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(LOCK_FILE);
    let line = r#"{"pid":1,"host":"gone.example","started":"2026-01-01T00:00:00.000Z"}"#;
    std::fs::write(&path, line).unwrap();
    match JobLock::acquire(dir.path()) {
        Err(e @ LockError::Busy { other_host: true, lease_age: Some(_), .. }) => {
            assert!(e.to_string().contains("taken over once not refreshed for 120 s"), "{e}")
        }
        other => panic!("expected busy, got {other:?}"),
    }
    assert!(JobLock::probe(dir.path()).is_some());
    // Last modified ten minutes ago: the lease (4 × 30 s) has expired.
    let old = std::time::SystemTime::now() - Duration::from_secs(600);
    std::fs::File::options().write(true).open(&path).unwrap().set_modified(old).unwrap();
    assert!(JobLock::probe(dir.path()).is_none(), "an expired lease counts as not held");
    let lock = JobLock::acquire(dir.path()).unwrap();
    assert_eq!(lock.recovered_from.as_ref().map(|h| h.host.as_str()), Some("gone.example"));
    let message = lock.recovery_message().unwrap();
    assert!(message.contains("took over the lock of pid 1 on gone.example"), "{message}");
    drop(lock);
    assert!(!path.exists());
}

/// Bug 6: a time step every job refuses is refused by `study validate` already, naming the
/// field; and a manifest that validates gives jobs whose own check passes.
#[test]
fn study_validate_refuses_a_time_step_every_job_would_refuse() {
    let message = load_error("dt.json", &edit(r#""dt": 1e-5"#, r#""dt": 1e-2"#));
    for fragment in ["dt.json", "defaults.integrator.dt", "T_min/10", "found 1e-2"] {
        assert!(message.contains(fragment), "{fragment:?} missing in:\n{message}");
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("good.json");
    std::fs::write(&file, GOOD).unwrap();
    for job in Plan::load(&file, None).unwrap().jobs {
        sandpile::protocol::check_time_step(&job.spec).unwrap();
        let mut spec = job.spec.clone();
        spec.integrator.dt = 1e-2;
        assert!(sandpile::protocol::check_time_step(&spec).is_err());
    }
}

/// Bug 8: an unreadable `study.json` is kept aside, not silently replaced.
#[test]
fn study_unreadable_study_record_is_kept_aside() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    copy_dir(&r.output, &output);
    std::fs::write(output.join("study.json"), "{ not json").unwrap();
    let plan = tiny_plan(dir.path(), &output, 400.0);
    let summary = run_study(&plan, &quiet(None), &AtomicBool::new(false)).unwrap();
    assert_eq!(summary.jobs[0].1, JobOutcome::AlreadyDone);
    assert_eq!(
        std::fs::read_to_string(output.join("study.json.unreadable")).unwrap(),
        "{ not json"
    );
    assert!(StudyRecord::read(&output).is_some(), "a new study.json is written");
}

/// Bug 8: the record format is checked on read.
#[test]
fn study_records_of_another_format_are_refused_naming_it() {
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let job = &r.plan.jobs[0].id;
    let text = std::fs::read_to_string(r.output.join("jobs").join(job).join("job.json")).unwrap();
    let mut value: serde_json::Value = serde_json::from_str(&text).unwrap();
    value["format"] = 99.into();
    std::fs::write(dir.path().join("job.json"), value.to_string()).unwrap();
    let err = format!("{:#}", JobRecord::read(dir.path()).unwrap_err());
    assert!(
        err.contains("format 99") && err.contains("newer") && err.contains("job.json"),
        "{err}"
    );
    std::fs::write(dir.path().join("study.json"), value.to_string()).unwrap();
    let err = format!("{:#}", StudyRecord::load(dir.path()).unwrap_err());
    assert!(err.contains("format 99") && err.contains("study.json"), "{err}");
}

/// Bug 8: an absurd `--threads-per-job` is an error naming the option, not a panic.
#[test]
fn study_absurd_threads_per_job_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out");
    let plan = tiny_plan(dir.path(), &output, 400.0);
    for threads in [0, 100_000, usize::MAX] {
        let opts = RunOptions { threads_per_job: Some(threads), ..quiet(None) };
        let err = run_study(&plan, &opts, &AtomicBool::new(false)).unwrap_err().to_string();
        assert!(err.contains("--threads-per-job") && err.contains("expected 1 to"), "{err}");
    }
}
