//! `<output>/reduced/summary.json`: per group, the job counts, angle of repose, particle
//! counts, the dip measures and the agreement between strain methods.
//!
//! # Eligible boxes
//!
//! Boxes near the toe and the free surface of a pile are present in only some replicas, hold
//! few particles and are noisy. Maxima, dips and method comparisons use only the **eligible**
//! boxes: those whose ensemble mean rests on at least `min_replicas` = max(1, ⌈N/2⌉) replicas
//! (N the number of jobs of the group that were used) **and** whose mean solid fraction in the
//! state that defines the box (the state itself for stress, the start state of a strain
//! increment) is at least [`MIN_SOLID_FRACTION`]. The figures draw the same boxes.
//!
//! # Dip measure
//!
//! The bottom-row ensemble profile of q = u_yy (per strain method) or q = σ_yy (per state) is
//! first **oriented**: f = sign·q with sign = ±1 chosen so that Σ f over the eligible boxes is
//! positive. For stress that is −σ_yy (compression positive). For strain it depends on the
//! direction of the gravity change: a reduction unloads the pile, which expands (u_yy > 0, so
//! f = u_yy); an increase compresses it (f = −u_yy, the paper's plotted quantity). A dip is a
//! property of the magnitude, so both are measured the same way.
//!
//! On f: c = f at the centre box (ix = 0, on the pile axis), M = f at the eligible box where f is
//! largest (at x_max), and the ratio R = c/M. A pile without a dip has its maximum at the
//! centre, R = 1; a dip gives R < 1.
//!
//! The uncertainty is first-order error propagation from the standard errors s_c, s_M of the
//! two box means, treated as independent (they are different boxes):
//!
//! ```text
//! δR = √(s_c² + R² s_M²) / |M|.
//! ```
//!
//! When the maximum is the centre box itself, R = 1 by construction and δR = 0. The maximum of
//! a noisy profile is biased upwards, so R is biased slightly low; the dip is called
//! significant (`dip = true`) only when R + 2δR < 1, and `dip` is null when δR is unknown
//! (fewer than two replicas in the centre or the maximum box, or no centre box).
//!
//! This first measure, R = c/M with M the largest of several noisy boxes, is kept for
//! compatibility; it fires too often on profiles without a dip and ignores which side the
//! maximum is on. The **dip test** ([`super::dip`]: folded profiles, replica bootstrap,
//! point-minus-line contrast) is the one the report's verdicts use; it is stored beside it
//! (`dip_test_syy`, `dip_uyy[].test`, `contrasts`).
//!
//! # Method agreement
//!
//! For each strain increment and method m, over the eligible bottom-row boxes where both m and
//! Cundall have a value:
//!
//! ```text
//! rel_rms = √(Σ_x (u_yy^m − u_yy^Cundall)²  /  Σ_x (u_yy^Cundall)²),
//! max_rel = max_x |u_yy^m − u_yy^Cundall|  /  max_x |u_yy^Cundall|.
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::dip::{self, DipTest, Folded, Profile};
use super::tables::{mean_sem, FieldRow, ProfileKey, ReplicaProfiles, REDUCED_DIR, REDUCED_FORMAT};
use super::{Component, FieldMethod, JobRecord, ReportError, Result};
use crate::analysis::AnalysisParams;
use crate::protocol::params::ProtocolKind;
use crate::store::write_atomic;

pub(crate) use super::eligibility::{agreement, finite};
pub use super::eligibility::{Eligibility, MethodAgreement, MIN_SOLID_FRACTION};

/// Folded profiles, the job seeds they came from and the (column, value) points behind them.
type FoldedProfiles = (Folded, Vec<u64>, Vec<(i32, f64)>);

/// File name of the summary in `<output>/reduced/`.
pub const SUMMARY_FILE: &str = "summary.json";

/// The whole summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReduceSummary {
    /// Layout version of this file.
    pub format: u32,
    /// Jobs over all groups.
    pub jobs: JobCounts,
    /// Groups by name.
    pub groups: Vec<GroupSummary>,
    /// The analysis settings of the jobs (of the first job that records them).
    #[serde(default)]
    pub analysis: Option<AnalysisParams>,
    /// Point-minus-line contrasts of the dip ratio, per pair of point- and line-source groups.
    #[serde(default)]
    pub contrasts: Vec<DipContrast>,
    /// RVE-size convergence per group ([`super::rve`]).
    #[serde(default)]
    pub rve: Vec<super::rve::RveGroup>,
}

/// D = R_point − R_line for one quantity (module documentation of [`super::dip`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DipContrast {
    pub point_group: String,
    pub line_group: String,
    /// `stress` (σ_yy of `from_state`) or a strain method (u_yy of the increment).
    pub method: FieldMethod,
    pub from_state: String,
    pub to_state: Option<String>,
    pub contrast: dip::Contrast,
}

/// How many jobs were listed and what became of them. `missing` = `listed` − `used`
/// = `failed` + `unfinished` + `unreadable`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobCounts {
    pub listed: usize,
    /// Done, with readable analysis tables: the jobs averaged.
    pub used: usize,
    pub missing: usize,
    /// Recorded as failed.
    pub failed: usize,
    /// Not finished (pending, running, interrupted).
    pub unfinished: usize,
    /// Done, but the analysis tables are missing or unreadable.
    pub unreadable: usize,
}

/// A job left out, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobProblem {
    pub job_id: String,
    pub reason: String,
}

/// Mean ± sample standard deviation over replicas (`sd` null for n < 2, both null for n = 0).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stat {
    pub mean: Option<f64>,
    pub sd: Option<f64>,
    pub n: u32,
}

impl Stat {
    /// Of the finite values among `values`.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let v: Vec<f64> = values.into_iter().collect();
        let (mean, sem, n) = mean_sem(&v);
        Stat { mean: finite(mean), sd: finite(sem * f64::from(n).sqrt()), n }
    }
}

/// The dip measure of one bottom-row profile (module documentation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dip {
    /// Orientation: the profile measured is f = sign·q (q = u_yy or σ_yy); 0 when there is no
    /// eligible box.
    pub sign: i32,
    /// c and its standard error (of f).
    pub centre: Option<f64>,
    pub centre_sem: Option<f64>,
    /// M, its standard error and the box centre x_max in m.
    pub max: Option<f64>,
    pub max_sem: Option<f64>,
    pub x_max: Option<f64>,
    /// R = c/M and δR.
    pub ratio: Option<f64>,
    pub ratio_sem: Option<f64>,
    /// R + 2δR < 1; null when δR is unknown.
    pub dip: Option<bool>,
}

/// Largest compressive stresses of a state over the eligible boxes of the ensemble-mean field,
/// N/m: max(−σ_xx), max(−σ_yy), max|σ_xy|.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StressPeaks {
    pub neg_sxx: Option<f64>,
    pub neg_syy: Option<f64>,
    pub abs_sxy: Option<f64>,
}

/// One recorded state of a group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSummary {
    pub state: String,
    /// Gravity in m/s².
    pub gravity: Stat,
    /// Movable particles.
    pub particles: Stat,
    /// Angle of repose in degrees: left flank, right flank, their mean.
    pub angle_left_deg: Stat,
    pub angle_right_deg: Stat,
    pub angle_mean_deg: Stat,
    /// Triangle base angle in degrees (mean of left and right per pile).
    #[serde(default)]
    pub triangle_mean_deg: Stat,
    /// Dip of the bottom-row σ_yy profile (oriented: −σ_yy).
    pub dip_syy: Dip,
    /// The dip test of the same profile.
    #[serde(default)]
    pub dip_test_syy: Option<DipTest>,
    pub peaks: StressPeaks,
}

/// Dip of the bottom-row u_yy profile of one method (oriented, see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodDip {
    pub method: FieldMethod,
    pub dip: Dip,
    /// The dip test of the same profile.
    #[serde(default)]
    pub test: Option<DipTest>,
}

/// One strain increment of a group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StrainSummary {
    pub from_state: String,
    pub to_state: String,
    /// Per method, in method order.
    pub dip_uyy: Vec<MethodDip>,
    /// Per method other than Cundall.
    pub vs_cundall: Vec<MethodAgreement>,
}

/// One manifest group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSummary {
    pub group: String,
    pub protocol: ProtocolKind,
    pub jobs: JobCounts,
    /// The jobs averaged, in replica order.
    pub used_jobs: Vec<String>,
    pub failed_jobs: Vec<JobProblem>,
    pub unfinished_jobs: Vec<String>,
    pub unreadable_jobs: Vec<JobProblem>,
    /// Fewest replicas an eligible box rests on.
    pub min_replicas: u32,
    /// Smallest mean solid fraction of an eligible box.
    pub min_solid_fraction: f64,
    /// "pre" first, then by name.
    pub states: Vec<StateSummary>,
    pub strains: Vec<StrainSummary>,
}

impl ReduceSummary {
    /// The group called `name`.
    pub fn group(&self, name: &str) -> Option<&GroupSummary> {
        self.groups.iter().find(|g| g.group == name)
    }
}

/// Builds the summary. `jobs` are sorted by (group, replica, job id); `used` is the subset
/// that was averaged, `unreadable` the done jobs whose tables could not be read; `rows` are the
/// reduced fields.
pub(crate) fn summarise(
    jobs: &[&JobRecord],
    used: &[&JobRecord],
    unreadable: &[JobProblem],
    rows: &[FieldRow],
    replicas: &ReplicaProfiles,
    rve: Vec<super::rve::RveGroup>,
) -> Result<ReduceSummary> {
    let mut names: Vec<&str> = jobs.iter().map(|j| j.group.as_str()).collect();
    names.dedup();
    let mut groups = Vec::new();
    let mut total = JobCounts::default();
    for name in names {
        let in_group = |j: &&&JobRecord| j.group == name;
        let listed: Vec<&JobRecord> = jobs.iter().filter(in_group).copied().collect();
        let protocol = listed[0].protocol;
        if let Some(j) = listed.iter().find(|j| j.protocol != protocol) {
            return Err(ReportError::Inconsistent(format!(
                "group {name}: job {} has protocol {:?}, job {} has {:?}",
                listed[0].job_id, protocol, j.job_id, j.protocol
            )));
        }
        let used: Vec<&JobRecord> = used.iter().filter(in_group).copied().collect();
        let failed: Vec<JobProblem> = listed
            .iter()
            .filter(|j| !j.done && j.failure.is_some())
            .map(|j| JobProblem {
                job_id: j.job_id.clone(),
                reason: j.failure.clone().unwrap_or_default(),
            })
            .collect();
        let unfinished: Vec<String> = listed
            .iter()
            .filter(|j| !j.done && j.failure.is_none())
            .map(|j| j.job_id.clone())
            .collect();
        let unreadable: Vec<JobProblem> = unreadable
            .iter()
            .filter(|p| listed.iter().any(|j| j.job_id == p.job_id))
            .cloned()
            .collect();
        let counts = JobCounts {
            listed: listed.len(),
            used: used.len(),
            missing: listed.len() - used.len(),
            failed: failed.len(),
            unfinished: unfinished.len(),
            unreadable: unreadable.len(),
        };
        total.listed += counts.listed;
        total.used += counts.used;
        total.missing += counts.missing;
        total.failed += counts.failed;
        total.unfinished += counts.unfinished;
        total.unreadable += counts.unreadable;

        let min_replicas = (used.len() as u32).div_ceil(2).max(1);
        let rows: Vec<&FieldRow> = rows.iter().filter(|r| r.group == name).collect();
        let eligible = Eligibility::new(min_replicas, MIN_SOLID_FRACTION, &rows);
        let tests = Tests { group: name, replicas, eligible: &eligible };
        groups.push(GroupSummary {
            group: name.to_owned(),
            protocol,
            jobs: counts,
            used_jobs: used.iter().map(|j| j.job_id.clone()).collect(),
            failed_jobs: failed,
            unfinished_jobs: unfinished,
            unreadable_jobs: unreadable,
            min_replicas,
            min_solid_fraction: eligible.min_solid_fraction,
            states: state_summaries(&used, &rows, &eligible, &tests),
            strains: strain_summaries(&rows, &eligible, &tests),
        });
    }
    let contrasts = contrasts(&groups, rows, replicas);
    let analysis = jobs.iter().find_map(|j| j.analysis.clone());
    Ok(ReduceSummary { format: REDUCED_FORMAT, jobs: total, groups, analysis, contrasts, rve })
}

/// What the dip tests of one group read.
struct Tests<'a> {
    group: &'a str,
    replicas: &'a ReplicaProfiles,
    eligible: &'a Eligibility,
}

impl Tests<'_> {
    /// The folded replica profiles of a bottom-row quantity whose ensemble rows are `rows`,
    /// with the job seeds and the box x of each column.
    fn folded(&self, key: &ProfileKey, rows: &[&FieldRow]) -> Option<FoldedProfiles> {
        let reps = self.replicas.get(key)?;
        let ok: Vec<&FieldRow> = rows.iter().filter(|r| self.eligible.ok(r)).copied().collect();
        if ok.is_empty() {
            return None;
        }
        let sign = if ok.iter().map(|r| r.mean).sum::<f64>() >= 0.0 { 1.0 } else { -1.0 };
        let columns: Vec<i32> = ok.iter().map(|r| r.ix).collect();
        let profiles: Vec<Profile> = reps.iter().map(|(_, p)| p.clone()).collect();
        let seeds = reps.iter().map(|(s, _)| *s).collect();
        let xs = ok.iter().map(|r| (r.ix, r.x)).collect();
        Some((Folded::new(&profiles, &columns, sign), seeds, xs))
    }

    /// The dip test of a bottom-row quantity.
    fn test(&self, key: &ProfileKey, rows: &[&FieldRow]) -> Option<DipTest> {
        let (folded, seeds, xs) = self.folded(key, rows)?;
        let x_of = |k: i32| xs.iter().find(|(c, _)| *c == k).map_or(f64::NAN, |(_, x)| x.abs());
        let seed = dip::bootstrap_seed(&label(key), &seeds);
        Some(dip::dip_test(&folded, x_of, seed, dip::RESAMPLES))
    }
}

/// Text naming a profile key (the bootstrap seed's label).
fn label(key: &ProfileKey) -> String {
    format!("{}/{}/{}/{}", key.0, key.1.as_str(), key.2, key.3.as_deref().unwrap_or(""))
}

/// Point-minus-line contrasts for every pair of point- and line-source groups and every
/// bottom-row quantity both have.
fn contrasts(
    groups: &[GroupSummary],
    rows: &[FieldRow],
    replicas: &ReplicaProfiles,
) -> Vec<DipContrast> {
    let of = |p: ProtocolKind| groups.iter().filter(move |g| g.protocol == p);
    let mut out = Vec::new();
    for point in of(ProtocolKind::PointSource) {
        for line in of(ProtocolKind::LineSource) {
            let quantities: Vec<&ProfileKey> =
                replicas.keys().filter(|k| k.0 == point.group).collect();
            for key in quantities {
                let other = (line.group.clone(), key.1, key.2.clone(), key.3.clone());
                if !replicas.contains_key(&other) {
                    continue;
                }
                let fold = |g: &GroupSummary, k: &ProfileKey| {
                    let group_rows: Vec<&FieldRow> =
                        rows.iter().filter(|r| r.group == g.group).collect();
                    let eligible =
                        Eligibility::new(g.min_replicas, g.min_solid_fraction, &group_rows);
                    let component =
                        if k.1 == FieldMethod::Stress { Component::Syy } else { Component::Uyy };
                    let bottom: Vec<&FieldRow> = group_rows
                        .iter()
                        .filter(|r| {
                            r.method == k.1
                                && r.from_state == k.2
                                && r.to_state == k.3
                                && r.component == component
                                && r.iy == 0
                        })
                        .copied()
                        .collect();
                    Tests { group: &g.group, replicas, eligible: &eligible }.folded(k, &bottom)
                };
                let (Some((fp, sp, _)), Some((fl, sl, _))) = (fold(point, key), fold(line, &other))
                else {
                    continue;
                };
                let seeds: Vec<u64> = sp.into_iter().chain(sl).collect();
                let seed =
                    dip::bootstrap_seed(&format!("{} - {}", label(key), label(&other)), &seeds);
                out.push(DipContrast {
                    point_group: point.group.clone(),
                    line_group: line.group.clone(),
                    method: key.1,
                    from_state: key.2.clone(),
                    to_state: key.3.clone(),
                    contrast: dip::contrast(&fp, &fl, seed, dip::RESAMPLES),
                });
            }
        }
    }
    out
}

/// "pre" first, then by name.
fn state_order(a: &str, b: &str) -> std::cmp::Ordering {
    (a != "pre", a).cmp(&(b != "pre", b))
}

fn state_summaries(
    used: &[&JobRecord],
    rows: &[&FieldRow],
    min: &Eligibility,
    tests: &Tests<'_>,
) -> Vec<StateSummary> {
    let mut names: Vec<&str> = rows
        .iter()
        .filter(|r| r.method == FieldMethod::Stress)
        .map(|r| r.from_state.as_str())
        .chain(used.iter().flat_map(|j| j.states.iter().map(|s| s.name.as_str())))
        .collect();
    names.sort_by(|a, b| state_order(a, b));
    names.dedup();
    names
        .into_iter()
        .map(|state| {
            let records: Vec<_> =
                used.iter().filter_map(|j| j.states.iter().find(|s| s.name == state)).collect();
            let stat = |f: &dyn Fn(&super::JobStateRecord) -> Option<f64>| {
                Stat::of(records.iter().filter_map(|s| f(s)))
            };
            let stress = |c: Component| -> Vec<&FieldRow> {
                rows.iter()
                    .filter(|r| {
                        r.method == FieldMethod::Stress && r.from_state == state && r.component == c
                    })
                    .copied()
                    .collect()
            };
            let (sxx, syy, sxy) =
                (stress(Component::Sxx), stress(Component::Syy), stress(Component::Sxy));
            let bottom_syy: Vec<&FieldRow> = syy.iter().filter(|r| r.iy == 0).copied().collect();
            let peak = |rows: &[&FieldRow], f: fn(f64) -> f64| {
                finite(
                    rows.iter()
                        .filter(|r| min.ok(r))
                        .map(|r| f(r.mean))
                        .fold(f64::NEG_INFINITY, f64::max),
                )
            };
            StateSummary {
                state: state.to_owned(),
                gravity: stat(&|s| s.gravity),
                particles: stat(&|s| s.particles.map(|p| p as f64)),
                angle_left_deg: stat(&|s| s.left_deg),
                angle_right_deg: stat(&|s| s.right_deg),
                angle_mean_deg: stat(&|s| s.mean_deg),
                triangle_mean_deg: stat(&|s| s.triangle_mean_deg),
                dip_syy: dip(&bottom_syy, min),
                dip_test_syy: tests.test(
                    &(tests.group.to_owned(), FieldMethod::Stress, state.to_owned(), None),
                    &bottom_syy,
                ),
                peaks: StressPeaks {
                    neg_sxx: peak(&sxx, |v| -v),
                    neg_syy: peak(&syy, |v| -v),
                    abs_sxy: peak(&sxy, f64::abs),
                },
            }
        })
        .collect()
}

fn strain_summaries(
    rows: &[&FieldRow],
    min: &Eligibility,
    tests: &Tests<'_>,
) -> Vec<StrainSummary> {
    let mut pairs: Vec<(&str, &str)> = rows
        .iter()
        .filter_map(|r| r.to_state.as_deref().map(|to| (r.from_state.as_str(), to)))
        .collect();
    pairs.sort_by(|a, b| state_order(a.0, b.0).then(state_order(a.1, b.1)));
    pairs.dedup();
    pairs
        .into_iter()
        .map(|(from, to)| {
            let bottom_uyy = |m: FieldMethod| -> Vec<&FieldRow> {
                rows.iter()
                    .filter(|r| {
                        r.method == m
                            && r.from_state == from
                            && r.to_state.as_deref() == Some(to)
                            && r.component == Component::Uyy
                            && r.iy == 0
                    })
                    .copied()
                    .collect()
            };
            let present: Vec<FieldMethod> =
                FieldMethod::STRAINS.into_iter().filter(|m| !bottom_uyy(*m).is_empty()).collect();
            let cundall = bottom_uyy(FieldMethod::Cundall);
            StrainSummary {
                from_state: from.to_owned(),
                to_state: to.to_owned(),
                dip_uyy: present
                    .iter()
                    .map(|&m| {
                        let key = (tests.group.to_owned(), m, from.to_owned(), Some(to.to_owned()));
                        MethodDip {
                            method: m,
                            dip: dip(&bottom_uyy(m), min),
                            test: tests.test(&key, &bottom_uyy(m)),
                        }
                    })
                    .collect(),
                vs_cundall: present
                    .iter()
                    .filter(|&&m| m != FieldMethod::Cundall)
                    .map(|&m| agreement(m, &bottom_uyy(m), &cundall, min))
                    .collect(),
            }
        })
        .collect()
}

/// The dip measure of a bottom-row profile (rows of one quantity with iy = 0), oriented so that
/// it is positive on balance (module documentation).
pub(crate) fn dip(rows: &[&FieldRow], min: &Eligibility) -> Dip {
    let eligible: Vec<&FieldRow> = rows.iter().filter(|r| min.ok(r)).copied().collect();
    if eligible.is_empty() {
        return Dip::default();
    }
    let sign = if eligible.iter().map(|r| r.mean).sum::<f64>() >= 0.0 { 1 } else { -1 };
    let f = |r: &FieldRow| f64::from(sign) * r.mean;
    let centre = eligible.iter().copied().find(|r| r.ix == 0);
    let top = eligible.iter().copied().fold(None::<&FieldRow>, |best, r| match best {
        Some(b) if f(b) >= f(r) => Some(b),
        _ => Some(r),
    });
    let mut d = Dip {
        sign,
        centre: centre.map(f),
        centre_sem: centre.and_then(|r| finite(r.sem)),
        max: top.map(f),
        max_sem: top.and_then(|r| finite(r.sem)),
        x_max: top.map(|r| r.x),
        ..Dip::default()
    };
    let (Some(c), Some(t)) = (centre, top) else { return d };
    let (cv, mv) = (f(c), f(t));
    if mv <= 0.0 {
        return d;
    }
    let ratio = cv / mv;
    d.ratio = Some(ratio);
    if t.ix == 0 {
        d.ratio_sem = Some(0.0);
        d.dip = Some(false);
    } else if c.sem.is_finite() && t.sem.is_finite() {
        let sem = (c.sem * c.sem + ratio * ratio * t.sem * t.sem).sqrt() / mv;
        d.ratio_sem = Some(sem);
        d.dip = Some(ratio + 2.0 * sem < 1.0);
    }
    d
}

/// Writes `<output>/reduced/summary.json` atomically (pretty JSON, trailing newline).
pub(crate) fn write_summary(output_dir: &Path, summary: &ReduceSummary) -> Result<()> {
    let mut text = serde_json::to_vec_pretty(summary).expect("the summary serialises");
    text.push(b'\n');
    write_atomic(&output_dir.join(REDUCED_DIR).join(SUMMARY_FILE), &text)?;
    Ok(())
}

/// Reads `<output>/reduced/summary.json` (for `study report` without reducing again).
pub fn read_summary(output_dir: &Path) -> Result<ReduceSummary> {
    let path = output_dir.join(REDUCED_DIR).join(SUMMARY_FILE);
    let text = std::fs::read(&path).map_err(|e| ReportError::Store(io_error(&path, e)))?;
    let summary: ReduceSummary = serde_json::from_slice(&text)
        .map_err(|e| ReportError::Malformed { path: path.clone(), problem: e.to_string() })?;
    if summary.format > REDUCED_FORMAT {
        return Err(ReportError::Malformed {
            path,
            problem: format!(
                "format {} is newer than this build's {REDUCED_FORMAT}",
                summary.format
            ),
        });
    }
    Ok(summary)
}

fn io_error(path: &Path, source: std::io::Error) -> crate::store::StoreError {
    crate::store::StoreError::Io { op: "reading", path: path.to_path_buf(), source }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(ix: i32, mean: f64, sem: f64, n: u32) -> FieldRow {
        FieldRow {
            group: "g".into(),
            method: FieldMethod::Cundall,
            from_state: "pre".into(),
            to_state: Some("post".into()),
            component: Component::Uyy,
            ix,
            iy: 0,
            x: f64::from(ix),
            y: 0.5,
            x0: f64::from(ix) - 0.5,
            y0: 0.0,
            x1: f64::from(ix) + 0.5,
            y1: 1.0,
            mean,
            sem,
            n,
        }
    }

    #[test]
    fn dip_of_an_expanding_profile_is_oriented() {
        // u_yy > 0 (gravity reduced): the profile is u_yy itself, with a dip at the centre.
        let rows = [row(-1, 2.0, 0.1, 3), row(0, 1.0, 0.1, 3), row(1, 1.8, 0.1, 3)];
        let refs: Vec<&FieldRow> = rows.iter().collect();
        let d = dip(&refs, &Eligibility::replicas_only(2));
        assert_eq!(d.sign, 1);
        assert_eq!((d.centre, d.max, d.x_max), (Some(1.0), Some(2.0), Some(-1.0)));
        assert_eq!(d.ratio, Some(0.5));
        let sem = (0.01f64 + 0.25 * 0.01).sqrt() / 2.0;
        assert!((d.ratio_sem.unwrap() - sem).abs() < 1e-15);
        assert_eq!(d.dip, Some(true));
        // The same profile compressing (u_yy < 0) gives the same measure with sign −1.
        let neg: Vec<FieldRow> =
            rows.iter().map(|r| FieldRow { mean: -r.mean, ..r.clone() }).collect();
        let refs: Vec<&FieldRow> = neg.iter().collect();
        let e = dip(&refs, &Eligibility::replicas_only(2));
        assert_eq!(e.sign, -1);
        assert_eq!((e.ratio, e.ratio_sem, e.dip), (d.ratio, d.ratio_sem, d.dip));
    }

    #[test]
    fn dip_ignores_boxes_on_too_few_replicas_and_needs_errors() {
        // The box at ix = 1 rests on one replica only: not eligible with min = 2.
        let rows = [row(-1, 1.5, 0.1, 2), row(0, 1.0, f64::NAN, 2), row(1, 9.0, 0.1, 1)];
        let refs: Vec<&FieldRow> = rows.iter().collect();
        let d = dip(&refs, &Eligibility::replicas_only(2));
        assert_eq!(d.x_max, Some(-1.0));
        assert_eq!(d.ratio_sem, None);
        assert_eq!(d.dip, None, "no error estimate, no verdict");
        // No centre box.
        let refs: Vec<&FieldRow> = rows[..1].iter().collect();
        let d = dip(&refs, &Eligibility::replicas_only(2));
        assert_eq!((d.centre, d.ratio, d.sign), (None, None, 1));
        assert_eq!(dip(&[], &Eligibility::replicas_only(1)), Dip::default());
    }

    #[test]
    fn eligibility_needs_a_full_enough_box_of_the_start_state() {
        let sf = |ix, mean| FieldRow {
            method: FieldMethod::Stress,
            to_state: None,
            component: Component::SolidFraction,
            ..row(ix, mean, 0.0, 2)
        };
        let rows = [sf(0, 0.8), sf(1, 0.1)];
        let refs: Vec<&FieldRow> = rows.iter().collect();
        let e = Eligibility::new(2, 0.3, &refs);
        assert!(e.ok(&row(0, 1.0, 0.1, 2)));
        assert!(!e.ok(&row(1, 1.0, 0.1, 2)), "nearly empty box");
        assert!(!e.ok(&row(2, 1.0, 0.1, 2)), "no stress box");
        assert!(!e.ok(&row(0, 1.0, 0.1, 1)), "too few replicas");
        assert!(!e.ok(&row(0, f64::NAN, 0.1, 2)));
    }

    #[test]
    fn agreement_is_relative_rms_and_max() {
        let c = [row(0, 2.0, 0.0, 2), row(1, 1.0, 0.0, 2), row(2, 5.0, 0.0, 1)];
        let m: Vec<FieldRow> =
            c.iter().map(|r| FieldRow { mean: 1.1 * r.mean, ..r.clone() }).collect();
        let (c, m): (Vec<&FieldRow>, Vec<&FieldRow>) = (c.iter().collect(), m.iter().collect());
        let a = agreement(FieldMethod::Liao, &m, &c, &Eligibility::replicas_only(2));
        assert_eq!(a.boxes, 2, "box 2 rests on one replica");
        assert!((a.rel_rms.unwrap() - 0.1).abs() < 1e-12);
        assert!((a.max_rel.unwrap() - 0.1).abs() < 1e-12);
    }
}
