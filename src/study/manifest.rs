//! The study manifest exactly as written: JSON ⇄ these types, one to one.
//!
//! No `#[serde(flatten)]` and no internally tagged enums anywhere below [`Manifest`], so that
//! `serde_path_to_error` can name the JSON path of every bad field; unknown fields are errors.
//! The JSON Schema in `schemas/study.schema.json` is generated from these types
//! ([`manifest_schema_json`]); nothing else describes the format.
//!
//! # Overrides
//!
//! `defaults` holds the study-wide parameters (every field optional; what is left out takes the
//! paper's value). A group may override `particles` and `gravity`, and any field of the
//! sections `material`, `shapes`, `integrator`, `pour`, `rest`, `relaxation` and `output`: a field given
//! in the group's section replaces the same field of the default section, fields it does not
//! name keep the default section's value. The replacement is per field, not deep: a group's
//! `relaxation.targets` replaces the whole list. `analysis` is study-wide only.
//!
//! This module only parses; [`crate::study::plan`] resolves overrides and checks values.

use std::fmt;
use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::analysis::AnalysisParams;
use crate::model::params::{IntegratorParams, Material, ShapeParams};
use crate::protocol::params::{
    OutputParams, PourParams, ProtocolKind, RelaxationParams, RestParams,
};
use crate::protocol::JobSpec;

/// A group's override of one parameter section: the fields it names, as written. Its schema is
/// the section's own; its values are checked when the plan merges it over the defaults.
pub type SectionOverride = serde_json::Map<String, serde_json::Value>;

/// A study: a set of groups of replicated jobs sharing default parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "sandpile study manifest")]
pub struct Manifest {
    /// Name of the study: letters, digits, `_`, `-`, `.` (at most 64, not starting with `.` or
    /// `-`). The default output directory is `runs/<name>`.
    pub name: String,
    /// Output directory (relative paths are relative to the current directory). Every command
    /// takes `--output` to override it. Default: `runs/<name>`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
    /// Study seed. Each job's seed is derived from it, the group name and the replica index.
    pub seed: u64,
    /// Parameters shared by all groups; anything left out takes the paper's value.
    #[serde(default)]
    pub defaults: Defaults,
    /// The groups of jobs, at least one.
    pub groups: Vec<Group>,
}

/// Study-wide parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Defaults {
    /// Target number of particles resting on the floor (paper: 6500).
    pub particles: u32,
    /// Construction gravity in m/s² (default 9.81).
    pub gravity: f64,
    pub material: Material,
    pub shapes: ShapeParams,
    pub integrator: IntegratorParams,
    pub pour: PourParams,
    pub rest: RestParams,
    pub relaxation: RelaxationParams,
    /// Settings of the analysis run at the end of every job (study-wide only).
    pub analysis: AnalysisParams,
    /// What jobs write besides their states: `frames_every` (s) records history frames.
    /// (The study's output directory is the top-level `output`.)
    #[serde(skip_serializing_if = "OutputParams::is_default")]
    pub output: OutputParams,
}

impl Default for Defaults {
    fn default() -> Self {
        let spec = JobSpec::default();
        Defaults {
            particles: spec.particles,
            gravity: spec.gravity,
            material: spec.material,
            shapes: spec.shapes,
            integrator: spec.integrator,
            pour: spec.pour,
            rest: spec.rest,
            relaxation: spec.relaxation,
            analysis: AnalysisParams::default(),
            output: spec.output,
        }
    }
}

/// A group: `replicas` jobs of one protocol, differing only in their seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Group {
    /// Name of the group (same rules as target names: letters, digits, `_`, `-`); unique in the
    /// study. Job ids are `<group>-<replica:03>-<hash>`.
    pub name: String,
    /// Pouring protocol.
    pub protocol: ProtocolKind,
    /// Number of replicas, at least 1.
    pub replicas: u32,
    /// Overrides `defaults.particles`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub particles: Option<u32>,
    /// Overrides `defaults.gravity` (m/s²).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity: Option<f64>,
    /// Fields replacing those of `defaults.material`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<Material>")]
    pub material: Option<SectionOverride>,
    /// Fields replacing those of `defaults.shapes`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<ShapeParams>")]
    pub shapes: Option<SectionOverride>,
    /// Fields replacing those of `defaults.integrator`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<IntegratorParams>")]
    pub integrator: Option<SectionOverride>,
    /// Fields replacing those of `defaults.pour`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<PourParams>")]
    pub pour: Option<SectionOverride>,
    /// Fields replacing those of `defaults.rest`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<RestParams>")]
    pub rest: Option<SectionOverride>,
    /// Fields replacing those of `defaults.relaxation` (`targets` replaces the whole list).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<RelaxationParams>")]
    pub relaxation: Option<SectionOverride>,
    /// Fields replacing those of `defaults.output`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<OutputParams>")]
    pub output: Option<SectionOverride>,
}

/// The overridable sections, by name (as in JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    Material,
    Shapes,
    Integrator,
    Pour,
    Rest,
    Relaxation,
    Output,
}

impl Section {
    /// The JSON key of the section.
    pub fn key(self) -> &'static str {
        match self {
            Section::Material => "material",
            Section::Shapes => "shapes",
            Section::Integrator => "integrator",
            Section::Pour => "pour",
            Section::Rest => "rest",
            Section::Relaxation => "relaxation",
            Section::Output => "output",
        }
    }
}

impl Group {
    /// The group's override of `section`, if it has one.
    pub fn section(&self, section: Section) -> Option<&SectionOverride> {
        match section {
            Section::Material => self.material.as_ref(),
            Section::Shapes => self.shapes.as_ref(),
            Section::Integrator => self.integrator.as_ref(),
            Section::Pour => self.pour.as_ref(),
            Section::Rest => self.rest.as_ref(),
            Section::Relaxation => self.relaxation.as_ref(),
            Section::Output => self.output.as_ref(),
        }
    }
}

/// One thing wrong with a manifest: where (JSON path, and the line/column when known) and what
/// (what was expected, what was found).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// JSON path of the bad value, e.g. `groups[1].integrator.dt`; empty for the document root.
    pub path: String,
    /// Line and column in the file (1-based), for problems found while parsing the text.
    pub position: Option<(usize, usize)>,
    /// "expected …, found …", or a reason.
    pub message: String,
}

impl Problem {
    /// A problem at `path`.
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Problem { path: path.into(), position: None, message: message.into() }
    }

    /// A problem reported by serde at `path` (below `prefix`, a path of the manifest, or the
    /// root if empty).
    pub(crate) fn from_serde(
        prefix: &str,
        path: &serde_path_to_error::Path,
        err: &serde_json::Error,
    ) -> Self {
        let inner = path.to_string();
        let path = match (prefix.is_empty(), inner == ".") {
            (true, true) => String::new(),
            (true, false) => inner,
            (false, true) => prefix.to_owned(),
            (false, false) => format!("{prefix}.{inner}"),
        };
        let position = (err.line() > 0).then(|| (err.line(), err.column()));
        Problem { path, position, message: rephrase_serde(err) }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.path.is_empty() {
            f.write_str("at the top level")?;
        } else {
            write!(f, "at `{}`", self.path)?;
        }
        if let Some((line, column)) = self.position {
            write!(f, " (line {line}, column {column})")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Serde's message without the trailing position, in the "expected …, found …" form.
fn rephrase_serde(err: &serde_json::Error) -> String {
    let text = err.to_string();
    let suffix = format!(" at line {} column {}", err.line(), err.column());
    let text = text.strip_suffix(&suffix).unwrap_or(&text).to_owned();
    // "invalid type: string \"x\", expected f64" → "expected f64, found string \"x\"".
    for head in ["invalid type: ", "invalid value: ", "invalid length "] {
        if let Some(rest) = text.strip_prefix(head) {
            if let Some((found, expected)) = rest.rsplit_once(", expected ") {
                return format!("expected {expected}, found {found}");
            }
        }
    }
    if let Some(field) = text.strip_prefix("missing field ") {
        return format!("expected the required field {field}, found none");
    }
    if let Some(rest) = text.strip_prefix("unknown field ") {
        if let Some((found, expected)) = rest.split_once(", expected ") {
            return format!("unknown field {found} (expected {expected})");
        }
        return format!("unknown field {rest} (this object takes no fields)");
    }
    if let Some(rest) = text.strip_prefix("unknown variant ") {
        if let Some((found, expected)) = rest.split_once(", expected ") {
            return format!("expected {expected}, found {found}");
        }
    }
    if err.is_syntax() || err.is_eof() {
        return format!("invalid JSON: {text}");
    }
    text
}

/// A manifest that could not be read or is invalid.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The file cannot be read.
    #[error("cannot read manifest {}: {source}", file.display())]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The manifest is malformed or holds impossible values.
    #[error("{}", Self::describe(file, problems))]
    Invalid { file: PathBuf, problems: Vec<Problem> },
}

impl ManifestError {
    fn describe(file: &Path, problems: &[Problem]) -> String {
        match problems {
            [one] => format!("invalid manifest {}: {one}", file.display()),
            many => {
                let mut text =
                    format!("invalid manifest {} ({} problems):", file.display(), many.len());
                for p in many {
                    text.push_str("\n  ");
                    text.push_str(&p.to_string());
                }
                text
            }
        }
    }

    /// The problems found (empty for a read error).
    pub fn problems(&self) -> &[Problem] {
        match self {
            ManifestError::Read { .. } => &[],
            ManifestError::Invalid { problems, .. } => problems,
        }
    }
}

/// Parses manifest text (`file` names it in errors). Checks syntax, types and unknown fields,
/// not values: see [`crate::study::plan::Plan::from_manifest`].
pub fn parse_manifest(file: &Path, text: &str) -> Result<Manifest, ManifestError> {
    let mut de = serde_json::Deserializer::from_str(text);
    let manifest: Manifest =
        serde_path_to_error::deserialize(&mut de).map_err(|e| ManifestError::Invalid {
            file: file.to_owned(),
            problems: vec![Problem::from_serde("", e.path(), e.inner())],
        })?;
    de.end().map_err(|e| ManifestError::Invalid {
        file: file.to_owned(),
        problems: vec![Problem {
            path: String::new(),
            position: Some((e.line(), e.column())),
            message: "expected the end of the document after the manifest object, found more \
                      text"
                .into(),
        }],
    })?;
    Ok(manifest)
}

/// Reads and parses a manifest file.
pub fn read_manifest(file: &Path) -> Result<Manifest, ManifestError> {
    let text = std::fs::read_to_string(file)
        .map_err(|source| ManifestError::Read { file: file.to_owned(), source })?;
    parse_manifest(file, &text)
}

/// The JSON Schema of a manifest, pretty-printed with a trailing newline: the content of
/// `schemas/study.schema.json` (`study schema` prints it).
pub fn manifest_schema_json() -> String {
    let schema = schemars::schema_for!(Manifest);
    let mut text = serde_json::to_string_pretty(&schema).expect("a schema serialises");
    text.push('\n');
    text
}
