//! Manifest → plan: overrides merged over the defaults, values checked, seeds derived, job ids
//! hashed. The plan is the only thing the rest of the orchestrator looks at.
//!
//! # Job seeds and ids
//!
//! - seed = the first 8 bytes (little-endian) of BLAKE3 in key-derivation mode (context
//!   [`SEED_CONTEXT`]) over the study seed (u64 LE), the group name's length (u64 LE) and bytes,
//!   and the replica index (u32 LE). Same manifest ⇒ same seeds; another group or replica ⇒ an
//!   unrelated seed.
//! - id = `<group>-<replica:03>-<h>`, h = the first 8 hex digits of BLAKE3 over the compact JSON
//!   of `{"spec": <JobSpec>, "analysis": <AnalysisParams>}`: any change of a resolved
//!   parameter (including a default that changed in the code) gives another id.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;

use super::manifest::{read_manifest, Group, Manifest, ManifestError, Problem, Section};
use crate::analysis::{AnalysisError, AnalysisParams};
use crate::engine::EngineError;
use crate::protocol::params::GravityTarget;
use crate::protocol::{check_time_step, JobSpec};

/// BLAKE3 key-derivation context of job seeds (changing it changes every seed).
pub const SEED_CONTEXT: &str = "sandpile study job seed v1";

/// Largest number of polygon corners the engine supports.
pub const MAX_CORNERS: u32 = 16;

/// Longest group, target or study name.
pub const MAX_NAME_LEN: usize = 64;

/// State names a relaxation target may not take (folders of a job directory).
pub const RESERVED_STATE_NAMES: [&str; 2] = ["pre", "analysis"];

/// A validated, fully resolved study.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The manifest file.
    pub manifest_path: PathBuf,
    /// The manifest as parsed (defaults filled in): what `study.json` records.
    pub manifest: Manifest,
    /// Output directory (the manifest's, or the command line's).
    pub output: PathBuf,
    /// All jobs, sorted by id.
    pub jobs: Vec<PlannedJob>,
}

/// One job: one replica of one group, with everything resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedJob {
    /// `<group>-<replica:03>-<8 hex>`.
    pub id: String,
    pub group: String,
    pub replica: u32,
    /// Resolved simulation parameters (seed included).
    pub spec: JobSpec,
    /// Analysis settings.
    pub analysis: AnalysisParams,
}

/// What the job id hashes: the simulation's parameters only. Analysis settings are not part
/// of a job's identity, so changing them re-analyses the stored states of a done job instead
/// of simulating it again (a paper-size pile costs days).
#[derive(Serialize)]
struct Identity<'a> {
    spec: &'a JobSpec,
}

impl PlannedJob {
    /// The compact JSON of the spec, as stored in Parquet metadata and hashed into the id.
    pub fn spec_json(&self) -> String {
        serde_json::to_string(&self.spec).expect("a job spec serialises")
    }
}

/// The id of a job with these parameters.
pub fn job_id(group: &str, replica: u32, spec: &JobSpec) -> String {
    let identity = serde_json::to_vec(&Identity { spec }).expect("serialises");
    let hash = blake3::hash(&identity).to_hex();
    format!("{group}-{replica:03}-{}", &hash[..8])
}

/// The seed of replica `replica` of group `group` in a study seeded with `study_seed`.
pub fn job_seed(study_seed: u64, group: &str, replica: u32) -> u64 {
    let mut hasher = blake3::Hasher::new_derive_key(SEED_CONTEXT);
    hasher.update(&study_seed.to_le_bytes());
    hasher.update(&(group.len() as u64).to_le_bytes());
    hasher.update(group.as_bytes());
    hasher.update(&replica.to_le_bytes());
    let bytes = hasher.finalize();
    u64::from_le_bytes(bytes.as_bytes()[..8].try_into().expect("8 bytes"))
}

impl Plan {
    /// Reads, checks and resolves a manifest file; `output` overrides the manifest's output.
    pub fn load(manifest_path: &Path, output: Option<&Path>) -> Result<Plan, ManifestError> {
        let manifest = read_manifest(manifest_path)?;
        Plan::from_manifest(manifest_path, manifest, output)
    }

    /// Checks and resolves a parsed manifest (`manifest_path` names it in errors). Every problem
    /// found is reported, each with its JSON path.
    pub fn from_manifest(
        manifest_path: &Path,
        manifest: Manifest,
        output: Option<&Path>,
    ) -> Result<Plan, ManifestError> {
        let mut problems = Problems::default();
        check_study(&manifest, &mut problems);
        let mut jobs = Vec::new();
        for (index, group) in manifest.groups.iter().enumerate() {
            let Some(template) = resolve_group(&manifest, index, group, &mut problems) else {
                continue;
            };
            for replica in 0..group.replicas {
                let mut spec = template.clone();
                spec.seed = job_seed(manifest.seed, &group.name, replica);
                let analysis = manifest.defaults.analysis.clone();
                jobs.push(PlannedJob {
                    id: job_id(&group.name, replica, &spec),
                    group: group.name.clone(),
                    replica,
                    spec,
                    analysis,
                });
            }
        }
        if !problems.0.is_empty() {
            return Err(ManifestError::Invalid {
                file: manifest_path.to_owned(),
                problems: problems.0,
            });
        }
        jobs.sort_by(|a, b| a.id.cmp(&b.id));
        let output = match (output, &manifest.output) {
            (Some(dir), _) => dir.to_owned(),
            (None, Some(dir)) => PathBuf::from(dir),
            (None, None) => Path::new("runs").join(&manifest.name),
        };
        Ok(Plan { manifest_path: manifest_path.to_owned(), manifest, output, jobs })
    }

    /// The study's name.
    pub fn name(&self) -> &str {
        &self.manifest.name
    }

    /// Directory of the job with id `id`.
    pub fn job_dir(&self, id: &str) -> PathBuf {
        self.output.join(super::JOBS_DIR).join(id)
    }
}

/// Problems found so far, without duplicates (a bad default is found once per group).
#[derive(Default)]
struct Problems(Vec<Problem>);

impl Problems {
    fn push(&mut self, problem: Problem) {
        if !self.0.contains(&problem) {
            self.0.push(problem);
        }
    }

    fn at(&mut self, path: impl Into<String>, message: impl Into<String>) {
        self.push(Problem::new(path, message));
    }
}

/// Why `name` cannot be a folder name, if it cannot: ASCII letters, digits, `_`, `-` (and `.`
/// if `dots`), not starting with `-` or `.`, at most [`MAX_NAME_LEN`] characters.
fn folder_name_problem(name: &str, dots: bool) -> Option<String> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-' || (dots && c == '.');
    if name.is_empty() {
        Some("expected a non-empty name, found \"\"".into())
    } else if name.len() > MAX_NAME_LEN {
        Some(format!("expected a name of at most {MAX_NAME_LEN} characters, found {}", name.len()))
    } else if !name.chars().all(ok_char) || name.starts_with(['-', '.']) {
        let allowed = if dots {
            "ASCII letters, digits, `_`, `-`, `.`"
        } else {
            "ASCII letters, digits, `_`, `-`"
        };
        Some(format!(
            "expected a name usable as a folder name ({allowed}, not starting with `-` or `.`), \
             found {name:?}"
        ))
    } else {
        None
    }
}

fn check_study(manifest: &Manifest, problems: &mut Problems) {
    if let Some(why) = folder_name_problem(&manifest.name, true) {
        problems.at("name", why);
    }
    if manifest.output.as_deref() == Some("") {
        problems.at("output", "expected a directory, found \"\"");
    }
    if manifest.groups.is_empty() {
        problems.at("groups", "expected at least one group, found an empty list");
    }
    let mut seen = BTreeSet::new();
    for (i, group) in manifest.groups.iter().enumerate() {
        if let Some(why) = folder_name_problem(&group.name, false) {
            problems.at(format!("groups[{i}].name"), why);
        } else if !seen.insert(group.name.as_str()) {
            problems.at(
                format!("groups[{i}].name"),
                format!("expected a unique group name, found {:?} a second time", group.name),
            );
        }
        if group.replicas == 0 {
            problems.at(format!("groups[{i}].replicas"), "expected at least 1 replica, found 0");
        }
    }
    if let Err(e) = manifest.defaults.analysis.validate() {
        let (path, message) = match e {
            AnalysisError::InvalidParams { field, reason } => {
                (format!("defaults.analysis.{field}"), reason)
            }
            other => ("defaults.analysis".to_owned(), other.to_string()),
        };
        let found = analysis_value(&manifest.defaults.analysis, path.rsplit('.').next());
        problems.at(path, format!("expected a value that {message}, found {found}"));
    }
}

/// The JSON of one analysis field, for messages.
fn analysis_value(params: &AnalysisParams, field: Option<&str>) -> String {
    let value = serde_json::to_value(params).unwrap_or_default();
    field.and_then(|f| value.get(f)).map_or_else(|| "an invalid value".into(), |v| v.to_string())
}

/// Where the value of a field of a resolved group came from.
struct Origin<'a> {
    index: usize,
    group: &'a Group,
}

impl Origin<'_> {
    /// The path of `section.field` in the manifest: the group's if it overrides the field, the
    /// default section's otherwise.
    fn path(&self, section: Section, field: &str) -> String {
        let overridden = self.group.section(section).is_some_and(|m| m.contains_key(field));
        if overridden {
            format!("groups[{}].{}.{field}", self.index, section.key())
        } else {
            format!("defaults.{}.{field}", section.key())
        }
    }

    /// The path of a top-level scalar (`particles`, `gravity`).
    fn scalar_path(&self, field: &str, overridden: bool) -> String {
        if overridden {
            format!("groups[{}].{field}", self.index)
        } else {
            format!("defaults.{field}")
        }
    }
}

/// Merges `over` field by field onto `default` and deserialises the result.
fn merge_section<T: Serialize + DeserializeOwned + Clone>(
    default: &T,
    over: Option<&super::manifest::SectionOverride>,
    path: &str,
    problems: &mut Problems,
) -> Option<T> {
    let Some(over) = over else { return Some(default.clone()) };
    let serde_json::Value::Object(mut merged) =
        serde_json::to_value(default).expect("a parameter section serialises")
    else {
        unreachable!("parameter sections are JSON objects")
    };
    for (key, value) in over {
        merged.insert(key.clone(), value.clone());
    }
    match serde_path_to_error::deserialize(serde_json::Value::Object(merged)) {
        Ok(value) => Some(value),
        Err(e) => {
            problems.push(Problem::from_serde(path, e.path(), e.inner()));
            None
        }
    }
}

/// The spec shared by all replicas of a group (seed 0), if the group is valid.
fn resolve_group(
    manifest: &Manifest,
    index: usize,
    group: &Group,
    problems: &mut Problems,
) -> Option<JobSpec> {
    let d = &manifest.defaults;
    let before = problems.0.len();
    let path = |s: Section| format!("groups[{index}].{}", s.key());
    let material =
        merge_section(&d.material, group.material.as_ref(), &path(Section::Material), problems);
    let shapes = merge_section(&d.shapes, group.shapes.as_ref(), &path(Section::Shapes), problems);
    let integrator = merge_section(
        &d.integrator,
        group.integrator.as_ref(),
        &path(Section::Integrator),
        problems,
    );
    let pour = merge_section(&d.pour, group.pour.as_ref(), &path(Section::Pour), problems);
    let rest = merge_section(&d.rest, group.rest.as_ref(), &path(Section::Rest), problems);
    let relaxation = merge_section(
        &d.relaxation,
        group.relaxation.as_ref(),
        &path(Section::Relaxation),
        problems,
    );
    let output = merge_section(&d.output, group.output.as_ref(), &path(Section::Output), problems);
    let mut spec = JobSpec {
        protocol: group.protocol,
        particles: group.particles.unwrap_or(d.particles),
        gravity: group.gravity.unwrap_or(d.gravity),
        seed: 0,
        material: material?,
        shapes: shapes?,
        integrator: integrator?,
        pour: pour?,
        rest: rest?,
        relaxation: relaxation?,
        output: output?,
    };
    spec.resolve_protocol_defaults();
    check_spec(&spec, &Origin { index, group }, problems);
    (problems.0.len() == before).then_some(spec)
}

/// A check of one number: "expected <what>, found <value>" unless `ok`.
fn expect(
    problems: &mut Problems,
    path: String,
    ok: bool,
    what: &str,
    value: impl std::fmt::Display,
) {
    if !ok {
        problems.at(path, format!("expected {what}, found {value}"));
    }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn non_negative(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

/// Physical and numerical sanity of a resolved spec.
fn check_spec(spec: &JobSpec, origin: &Origin<'_>, problems: &mut Problems) {
    use Section::*;
    let p = |s, f: &str| origin.path(s, f);
    expect(
        problems,
        origin.scalar_path("particles", origin.group.particles.is_some()),
        spec.particles > 0,
        "at least 1 particle",
        spec.particles,
    );
    expect(
        problems,
        origin.scalar_path("gravity", origin.group.gravity.is_some()),
        positive(spec.gravity),
        "a gravity > 0 m/s²",
        spec.gravity,
    );

    let m = &spec.material;
    expect(problems, p(Material, "density"), positive(m.density), "a density > 0 kg/m²", m.density);
    expect(
        problems,
        p(Material, "youngs_modulus"),
        positive(m.youngs_modulus),
        "a Young's modulus > 0 N/m",
        m.youngs_modulus,
    );
    expect(
        problems,
        p(Material, "normal_damping"),
        non_negative(m.normal_damping),
        "a normal damping coefficient ≥ 0",
        m.normal_damping,
    );
    expect(
        problems,
        p(Material, "friction"),
        non_negative(m.friction),
        "a friction coefficient μ ≥ 0",
        m.friction,
    );
    expect(
        problems,
        p(Material, "tangential_damping"),
        non_negative(m.tangential_damping),
        "a tangential damping coefficient ≥ 0",
        m.tangential_damping,
    );

    let s = &spec.shapes;
    expect(
        problems,
        p(Shapes, "mean_diameter"),
        positive(s.mean_diameter),
        "a mean diameter > 0 m",
        s.mean_diameter,
    );
    expect(
        problems,
        p(Shapes, "polydispersity"),
        s.polydispersity.is_finite() && (0.0..1.0).contains(&s.polydispersity),
        "a polydispersity p with 0 ≤ p < 1",
        s.polydispersity,
    );
    expect(
        problems,
        p(Shapes, "min_corners"),
        s.min_corners >= 3,
        "at least 3 corners",
        s.min_corners,
    );
    expect(
        problems,
        p(Shapes, "max_corners"),
        s.max_corners <= MAX_CORNERS,
        &format!("at most {MAX_CORNERS} corners"),
        s.max_corners,
    );
    if s.min_corners > s.max_corners {
        problems.at(
            p(Shapes, "max_corners"),
            format!(
                "expected max_corners ≥ min_corners = {}, found {}",
                s.min_corners, s.max_corners
            ),
        );
    }
    expect(
        problems,
        p(Shapes, "corner_jitter"),
        s.corner_jitter.is_finite() && (0.0..1.0).contains(&s.corner_jitter),
        "a corner jitter j with 0 ≤ j < 1",
        s.corner_jitter,
    );

    let i = &spec.integrator;
    expect(problems, p(Integrator, "dt"), positive(i.dt), "a time step dt > 0 s", i.dt);
    expect(
        problems,
        p(Integrator, "verlet_skin"),
        positive(i.verlet_skin),
        "a Verlet skin > 0 m",
        i.verlet_skin,
    );
    expect(problems, p(Integrator, "ceiling"), positive(i.ceiling), "a ceiling > 0 m", i.ceiling);
    // The check every job makes before it simulates, made here so that a study cannot fail
    // later in a queue: Δt against the smallest particle the shape distribution can make.
    let shapes_ok = positive(s.mean_diameter)
        && (0.0..1.0).contains(&s.polydispersity)
        && (3..=MAX_CORNERS).contains(&s.min_corners);
    if positive(i.dt) && positive(m.density) && positive(m.youngs_modulus) && shapes_ok {
        if let Err(EngineError::UnstableTimeStep { dt, limit, warn, mass }) = check_time_step(spec)
        {
            problems.at(
                p(Integrator, "dt"),
                format!(
                    "expected a time step dt ≤ T_min/10 = {limit:e} s, the stability limit of the \
                     smallest particle the shapes can make (mass {mass:e} kg, T_min = \
                     2π·√(m/(2Y)); dt ≤ {warn:e} s recommended), found {dt:e}"
                ),
            );
        }
    }

    let pour = &spec.pour;
    if let Some(w) = pour.floor_width {
        expect(problems, p(Pour, "floor_width"), positive(w), "a floor width > 0 m (or null)", w);
    }
    expect(
        problems,
        p(Pour, "insertion_rate"),
        positive(pour.insertion_rate),
        "an insertion rate > 0 per s",
        pour.insertion_rate,
    );
    if positive(pour.insertion_rate) && positive(i.dt) && pour.insertion_rate * i.dt > 1.0 {
        problems.at(
            p(Pour, "insertion_rate"),
            format!(
                "expected at most one insertion attempt per time step (insertion_rate ≤ 1/dt = \
                 {:e} per s), found {}",
                1.0 / i.dt,
                pour.insertion_rate
            ),
        );
    }
    expect(
        problems,
        p(Pour, "drop_height"),
        positive(pour.drop_height),
        "a drop height > 0 mean diameters",
        pour.drop_height,
    );
    expect(
        problems,
        p(Pour, "initial_speed"),
        non_negative(pour.initial_speed),
        "an initial speed ≥ 0 m/s",
        pour.initial_speed,
    );
    expect(
        problems,
        p(Pour, "source_width"),
        positive(pour.source_width),
        "a source width > 0 mean diameters",
        pour.source_width,
    );
    expect(
        problems,
        p(Pour, "removal_depth"),
        positive(pour.removal_depth),
        "a removal depth > 0 mean diameters",
        pour.removal_depth,
    );
    expect(
        problems,
        p(Pour, "max_time"),
        positive(pour.max_time),
        "a time limit > 0 s",
        pour.max_time,
    );

    let r = &spec.rest;
    expect(
        problems,
        p(Rest, "kinetic_energy_factor"),
        positive(r.kinetic_energy_factor),
        "a kinetic energy factor > 0",
        r.kinetic_energy_factor,
    );
    expect(problems, p(Rest, "hold_time"), positive(r.hold_time), "a hold time > 0 s", r.hold_time);
    expect(problems, p(Rest, "max_time"), positive(r.max_time), "a time limit > 0 s", r.max_time);
    if let Some(tol) = r.balance_tolerance {
        expect(
            problems,
            p(Rest, "balance_tolerance"),
            positive(tol),
            "a balance tolerance > 0 (a fraction of the weight, e.g. 0.1) or null",
            tol,
        );
    }

    let x = &spec.relaxation;
    expect(
        problems,
        p(Relaxation, "ramp_time"),
        positive(x.ramp_time),
        "a ramp time > 0 s",
        x.ramp_time,
    );
    if let Some(every) = spec.output.frames_every {
        expect(
            problems,
            p(Output, "frames_every"),
            positive(every),
            "a frame interval > 0 s (or null for no frames)",
            every,
        );
    }
    let targets = p(Relaxation, "targets");
    if x.targets.is_empty() {
        problems.at(&*targets, "expected at least one relaxation target, found an empty list");
    }
    let mut names = BTreeSet::new();
    for (k, t) in x.targets.iter().enumerate() {
        check_target(t, &format!("{targets}[{k}]"), &mut names, problems);
    }
}

fn check_target<'a>(
    t: &'a GravityTarget,
    path: &str,
    names: &mut BTreeSet<&'a str>,
    problems: &mut Problems,
) {
    if let Some(why) = folder_name_problem(&t.name, false) {
        problems.at(format!("{path}.name"), why);
    } else if RESERVED_STATE_NAMES.contains(&t.name.as_str()) {
        problems.at(
            format!("{path}.name"),
            format!(
                "expected a state name other than {}, found {:?}",
                RESERVED_STATE_NAMES.map(|n| format!("{n:?}")).join(" and "),
                t.name
            ),
        );
    } else if !names.insert(&t.name) {
        problems.at(
            format!("{path}.name"),
            format!("expected a unique target name, found {:?} a second time", t.name),
        );
    }
    match (t.factor, t.gravity) {
        (Some(_), Some(_)) => problems
            .at(path, "expected exactly one of `factor` and `gravity`, found both".to_owned()),
        (None, None) => {
            problems.at(path, "expected exactly one of `factor` and `gravity`, found neither")
        }
        (Some(f), None) => {
            expect(problems, format!("{path}.factor"), positive(f), "a gravity factor > 0", f)
        }
        (None, Some(g)) => {
            expect(problems, format!("{path}.gravity"), positive(g), "a gravity > 0 m/s²", g)
        }
    }
}
