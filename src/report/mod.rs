//! Ensemble results of a study: the reducer, the figures and the report (issue 6). Reads stored
//! outputs only (per-job analysis tables and recorded states), never live simulation state.
//!
//! # Pipeline
//!
//! ```text
//! jobs (JobRecord, built by the caller from job.json)
//!   → reduce        <output>/reduced/fields.parquet, profiles.parquet, summary.json
//!   → write_figures <output>/figures/*.png          (reads reduced/*.parquet and states)
//!   → write_report  <output>/report.md              (reads the summary; names the figures)
//! ```
//!
//! [`run`] does all three. This module knows nothing of the orchestrator: the study layer
//! builds the job list from the jobs' `job.json` (`study::reduce::job_records`) and
//! calls [`run`] at the end of `study run` and in `study reduce`, also when some jobs failed or
//! are unfinished (the reduction uses the jobs that are done and reports the others).
//!
//! # Ensemble statistics
//!
//! A *group* is the set of replicas of one manifest group. For every group, quantity and RVE box
//! the reducer collects the value of each job that is done and whose analysis tables could be
//! read, keeps the **finite** ones (a flagged strain box is NaN, a box a replica does not have
//! is absent: neither counts), and stores
//!
//! ```text
//! n = number of finite values,  mean = Σ v / n,
//! sd = √(Σ (v − mean)² / (n − 1)),  sem = sd / √n   (NaN when n < 2).
//! ```
//!
//! Jobs are taken in (group, replica, job id) order and sums run in that order, so the output is
//! bit-identical on rerun whatever order the caller lists the jobs in. A job that failed, is not
//! finished, or whose tables are missing or unreadable never contributes (it is not a zero); the
//! summary counts and names it.
//!
//! # Sign conventions
//!
//! Stored means keep the analysis conventions (stress compression negative, strain extension
//! positive). Figures and the dip measures show −u_yy and −σ (compression positive) and say so.

pub mod colour;
pub mod dip;
pub mod eligibility;
pub mod figures;
pub mod reduce;
#[allow(clippy::module_inception)]
pub mod report;
pub mod rve;
pub mod summary;
pub mod tables;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::analysis::{AnalysisError, StrainMethod};
use crate::protocol::params::ProtocolKind;
use crate::store::StoreError;

pub use figures::{figure_plan, write_figures, Figure, FigureKind};
pub use report::{write_report, REPORT_FILE};
pub use summary::{read_summary, ReduceSummary, SUMMARY_FILE};
pub use tables::{read_fields, FieldRow, FIELDS_FILE, PROFILES_FILE, REDUCED_DIR};

/// Folder of the figures in an output directory.
pub const FIGURES_DIR: &str = "figures";

/// What the reducer needs to know about one job; the caller builds it from `job.json`, so that
/// this module does not depend on that file's layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// Job id (the name of its directory).
    pub job_id: String,
    /// Name of the manifest group the job belongs to.
    pub group: String,
    /// Pouring protocol of the group.
    pub protocol: ProtocolKind,
    /// Replica index within the group.
    pub replica: u32,
    /// The job directory (`<output>/jobs/<job_id>`), holding `analysis/` and one folder per
    /// recorded state.
    pub dir: PathBuf,
    /// True when all states and the analysis tables are stored.
    pub done: bool,
    /// Why the job failed; `None` for a job that is done or simply not finished (pending,
    /// running, interrupted).
    pub failure: Option<String>,
    /// What was measured on each recorded state, in recording order ("pre" first).
    pub states: Vec<JobStateRecord>,
    /// The job's simulation seed (seeds the dip bootstrap; 0 when unknown).
    #[serde(default)]
    pub seed: u64,
    /// The analysis settings the job's tables were made with, when known.
    #[serde(default)]
    pub analysis: Option<crate::analysis::AnalysisParams>,
}

/// Measurements of one recorded state of a job, as stored in `job.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobStateRecord {
    /// State name ("pre", "post", …), the folder name.
    pub name: String,
    /// Gravity of the state in m/s², when known.
    pub gravity: Option<f64>,
    /// Movable particles in the state, when known.
    pub particles: Option<u64>,
    /// Angle of repose of the state, degrees (`None` for a flank too short to fit).
    pub left_deg: Option<f64>,
    pub right_deg: Option<f64>,
    pub mean_deg: Option<f64>,
    /// Triangle base angle of the state (mean of left and right), degrees; `None` when
    /// undefined or not recorded.
    #[serde(default)]
    pub triangle_mean_deg: Option<f64>,
}

/// What produced a reduced quantity: the `method` column of the reduced tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FieldMethod {
    /// Box stress of one state.
    Stress,
    /// Strain between two states by one of the four methods.
    Cambou,
    Cundall,
    Liao,
    Derivative,
    /// The derivative method with the boxes' mean positions as spacing.
    DerivativeBoxMeans,
    /// Contact fabric and mobilisation of one state (components `fabric_*`, `mu_eff`).
    Fabric,
}

impl FieldMethod {
    /// The strain methods, in output order.
    pub const STRAINS: [FieldMethod; 5] = [
        FieldMethod::Cambou,
        FieldMethod::Cundall,
        FieldMethod::Liao,
        FieldMethod::Derivative,
        FieldMethod::DerivativeBoxMeans,
    ];

    /// Name as stored in the `method` column.
    pub fn as_str(self) -> &'static str {
        match self {
            FieldMethod::Stress => "stress",
            FieldMethod::Cambou => "cambou",
            FieldMethod::Cundall => "cundall",
            FieldMethod::Liao => "liao",
            FieldMethod::Derivative => "derivative",
            FieldMethod::DerivativeBoxMeans => "derivative_box_means",
            FieldMethod::Fabric => "fabric",
        }
    }

    /// Parses a `method` column value.
    pub fn parse(s: &str) -> Option<Self> {
        [Self::Stress, Self::Fabric].into_iter().chain(Self::STRAINS).find(|m| m.as_str() == s)
    }

    /// Name for figure legends and the report.
    pub fn label(self) -> &'static str {
        match self {
            FieldMethod::Stress => "stress",
            FieldMethod::Cambou => "Cambou",
            FieldMethod::Cundall => "Cundall",
            FieldMethod::Liao => "Liao",
            FieldMethod::Derivative => "derivative",
            FieldMethod::DerivativeBoxMeans => "derivative (box means)",
            FieldMethod::Fabric => "fabric",
        }
    }
}

impl From<StrainMethod> for FieldMethod {
    fn from(m: StrainMethod) -> Self {
        match m {
            StrainMethod::Cambou => FieldMethod::Cambou,
            StrainMethod::Cundall => FieldMethod::Cundall,
            StrainMethod::Liao => FieldMethod::Liao,
            StrainMethod::Derivative => FieldMethod::Derivative,
            StrainMethod::DerivativeBoxMeans => FieldMethod::DerivativeBoxMeans,
        }
    }
}

/// A reduced component: the `component` column of the reduced tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Component {
    /// Strain ∂u_x/∂x, ∂u_y/∂y, ½(∂u_x/∂y + ∂u_y/∂x) (extension positive), dimensionless.
    Uxx,
    Uyy,
    Uxy,
    /// Rotation ½(∂u_y/∂x − ∂u_x/∂y), counter-clockwise, rad (fields only).
    Rotation,
    /// Box stress in N/m, compression negative; `sxy` = branch x, force y.
    Sxx,
    Syy,
    Sxy,
    /// Box stress branch y, force x, N/m (fields only).
    Syx,
    /// Σ A_p / L² of the box (fields only).
    SolidFraction,
    /// Tilt from the vertical of the major (most compressive) principal axis of the
    /// ensemble-mean box stress, degrees in (−90, 90], counter-clockwise positive (fields
    /// only; method `stress`; derived from the means, sem NaN).
    MajorTilt,
    /// Fabric tensor F = ⟨n ⊗ n⟩ over the box's contacts (method `fabric`, fields only).
    FabricXx,
    FabricXy,
    FabricYy,
    /// Anisotropy a = 2(F₁ − F₂) and direction of F₁ (degrees in (−90, 90] from +x) of the
    /// ensemble-mean fabric tensor (derived from the means, sem NaN).
    FabricAnisotropy,
    FabricAngle,
    /// Mean contact mobilisation μ_eff = |F_t|/F_n of the box (method `fabric`).
    MuEff,
}

impl Component {
    /// Strain components, in output order.
    pub const STRAIN: [Component; 4] =
        [Component::Uxx, Component::Uyy, Component::Uxy, Component::Rotation];
    /// Stress-table components, in output order.
    pub const STRESS: [Component; 5] =
        [Component::Sxx, Component::Syy, Component::Sxy, Component::Syx, Component::SolidFraction];
    /// Per-replica fabric components (method `fabric`), in output order.
    pub const FABRIC: [Component; 4] =
        [Component::FabricXx, Component::FabricXy, Component::FabricYy, Component::MuEff];
    /// The components of the explanatory fields (issue 13), fields only.
    pub const FIELDS: [Component; 7] = [
        Component::MajorTilt,
        Component::FabricXx,
        Component::FabricXy,
        Component::FabricYy,
        Component::FabricAnisotropy,
        Component::FabricAngle,
        Component::MuEff,
    ];

    /// Name as stored in the `component` column.
    pub fn as_str(self) -> &'static str {
        match self {
            Component::Uxx => "uxx",
            Component::Uyy => "uyy",
            Component::Uxy => "uxy",
            Component::Rotation => "rotation",
            Component::Sxx => "sxx",
            Component::Syy => "syy",
            Component::Sxy => "sxy",
            Component::Syx => "syx",
            Component::SolidFraction => "solid_fraction",
            Component::MajorTilt => "major_tilt",
            Component::FabricXx => "fabric_xx",
            Component::FabricXy => "fabric_xy",
            Component::FabricYy => "fabric_yy",
            Component::FabricAnisotropy => "fabric_anisotropy",
            Component::FabricAngle => "fabric_angle",
            Component::MuEff => "mu_eff",
        }
    }

    /// Parses a `component` column value.
    pub fn parse(s: &str) -> Option<Self> {
        Self::STRAIN.into_iter().chain(Self::STRESS).chain(Self::FIELDS).find(|c| c.as_str() == s)
    }

    /// True for the six components of `profiles.parquet`.
    pub fn in_profiles(self) -> bool {
        matches!(
            self,
            Component::Uxx
                | Component::Uyy
                | Component::Uxy
                | Component::Sxx
                | Component::Syy
                | Component::Sxy
        )
    }

    /// Unit of the stored value.
    pub fn unit(self) -> &'static str {
        match self {
            Component::Uxx
            | Component::Uyy
            | Component::Uxy
            | Component::SolidFraction
            | Component::FabricXx
            | Component::FabricXy
            | Component::FabricYy
            | Component::FabricAnisotropy
            | Component::MuEff => "1",
            Component::MajorTilt | Component::FabricAngle => "deg",
            Component::Rotation => "rad",
            Component::Sxx | Component::Syy | Component::Sxy | Component::Syx => "N/m",
        }
    }
}

/// Why the reducer, a figure or the report could not be produced. Problems of single jobs
/// (failed, unfinished, unreadable tables) are not errors: the summary reports them.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Reading or writing a file failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Analysing a recorded state (particle stress for the pile picture) failed.
    #[error("{what}: {source}")]
    Analysis {
        what: String,
        #[source]
        source: AnalysisError,
    },
    /// The jobs contradict each other (e.g. one group with two protocols or two RVE grids).
    #[error("inconsistent study: {0}")]
    Inconsistent(String),
    /// A stored reduced table or summary is not what this code writes.
    #[error("{}: {problem}", path.display())]
    Malformed { path: PathBuf, problem: String },
    /// Drawing a figure failed.
    #[error("figure {file}: {message}")]
    Plot { file: String, message: String },
    /// Creating a directory failed.
    #[error("creating {}: {source}", path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Result of the report module.
pub type Result<T, E = ReportError> = std::result::Result<T, E>;

/// Creates `dir` and its parents.
pub(crate) fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|source| ReportError::CreateDir { path: dir.to_path_buf(), source })
}

/// What [`run`] produced.
#[derive(Debug, Clone)]
pub struct ReportOutcome {
    pub summary: ReduceSummary,
    pub figures: Vec<Figure>,
    pub report: PathBuf,
}

/// Reduces the analysis tables of every job that is done (see the module documentation for
/// the statistics), writes `<output>/reduced/fields.parquet`, `profiles.parquet` and
/// `summary.json` atomically, and returns the summary: [`reduce::reduce_jobs`] makes and writes
/// the tables, [`summary`] summarises their rows.
///
/// Jobs that failed, are unfinished, or whose tables are missing or unreadable are counted and
/// named in the summary, never averaged. Errors: writing fails, or the jobs contradict each
/// other (one group with two protocols, or replicas of one group on different RVE grids).
pub fn reduce(output_dir: &Path, jobs: &[JobRecord]) -> Result<ReduceSummary> {
    let reduced = reduce::reduce_jobs(output_dir, jobs)?;
    let problems: Vec<summary::JobProblem> = reduced
        .unreadable
        .iter()
        .map(|(j, reason)| summary::JobProblem { job_id: j.job_id.clone(), reason: reason.clone() })
        .collect();
    let rve = rve::rve_convergence(&reduced.used);
    let summary = summary::summarise(
        &reduced.jobs,
        &reduced.used,
        &problems,
        &reduced.rows,
        &reduced.replicas,
        rve,
    )?;
    summary::write_summary(output_dir, &summary)?;
    Ok(summary)
}

/// Reduces, draws every figure and writes the report.
pub fn run(output_dir: &Path, jobs: &[JobRecord]) -> Result<ReportOutcome> {
    let summary = reduce(output_dir, jobs)?;
    let figures = write_figures(output_dir, jobs, &summary)?;
    let report = write_report(output_dir, &summary)?;
    Ok(ReportOutcome { summary, figures, report })
}
