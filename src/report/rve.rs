//! RVE-size convergence (issue 13): the stored states re-analysed with boxes of side 8, 12 and
//! 16 mean diameters, so that a reader sees which conclusions depend on the box size. No
//! re-simulation: each used job's recorded states are read back once, and analysed again on
//! each grid from one particle stress per state.
//!
//! Per group and box side: the bottom-row σ_yy profile of the first recorded state ("pre"),
//! the bottom-row u_yy profile of every strain method for the first increment (pre → the
//! next recorded state), each as ensemble mean ± standard error over the jobs (as in
//! [`super::reduce`]); the method agreements against Cundall and the dip tests on them, with
//! the eligibility rule of [`super::summary`] (at least ⌈N/2⌉ replicas, mean solid fraction of
//! the pre state at least [`super::eligibility::MIN_SOLID_FRACTION`]).
//!
//! The analysis settings are the job's own (the study's `analysis` block) with only
//! `box_side_diameters` replaced; the grid is built as the study builds it, from the job's mean
//! particle diameter (its parameters, stored with the state) and the state's floor top.
//! A job whose states cannot be read or analysed is left out of this section only.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::dip::{self, DipTest, Folded, Profile};
use super::eligibility::{agreement, Eligibility, MethodAgreement, MIN_SOLID_FRACTION};
use super::tables::{mean_sem, FieldRow};
use super::{Component, FieldMethod, JobRecord};
use crate::analysis::{
    box_stress_with, particle_stress_of, strain, AnalysisParams, NamedState, ParticleStress,
};
use crate::model::snapshot::StateSnapshot;
use crate::protocol::JobSpec;
use crate::store::read_state;

/// Box sides compared, in mean particle diameters.
pub const RVE_SIDES: [f64; 3] = [8.0, 12.0, 16.0];

/// Key of the state metadata holding the floor top (the study writes it with every state).
const FLOOR_TOP_KEY: &str = "sandpile.floor_top";

/// One bottom-row box of an ensemble profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfilePoint {
    pub ix: i32,
    /// Box centre, m.
    pub x: f64,
    pub mean: f64,
    /// NaN (null in JSON) for n < 2.
    pub sem: Option<f64>,
    pub n: u32,
    /// Used by the agreements and dip tests.
    pub eligible: bool,
}

/// The u_yy profile of one method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodProfile {
    pub method: FieldMethod,
    pub points: Vec<ProfilePoint>,
    pub test: Option<DipTest>,
}

/// One box side of one group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RveSide {
    pub side_diameters: f64,
    /// Jobs analysed.
    pub jobs: u32,
    /// State of the stress profile and the increment of the strain profiles.
    pub from_state: String,
    pub to_state: Option<String>,
    /// Bottom-row σ_yy (N/m, compression negative) and its dip test.
    pub syy: Vec<ProfilePoint>,
    pub syy_test: Option<DipTest>,
    /// Bottom-row u_yy per method.
    pub uyy: Vec<MethodProfile>,
    pub vs_cundall: Vec<MethodAgreement>,
}

/// All box sides of one group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RveGroup {
    pub group: String,
    pub sides: Vec<RveSide>,
}

/// Per job: seed, bottom-row σ_yy and solid fraction of the first state, u_yy per method of
/// the first increment.
struct JobProfiles {
    seed: u64,
    syy: Profile,
    solid: Profile,
    uyy: BTreeMap<FieldMethod, Profile>,
    x: BTreeMap<i32, f64>,
}

/// The names of the first state and the next one of a job.
fn first_states(job: &JobRecord) -> Option<(String, Option<String>)> {
    let first = job.states.first()?.name.clone();
    Some((first, job.states.get(1).map(|s| s.name.clone())))
}

/// What the re-analysis of one job needs, read once for every box side: its first two states,
/// the particle stress of the first, its mean diameter and floor top.
struct JobStates<'a> {
    job: &'a JobRecord,
    from: String,
    pre: StateSnapshot,
    stress: ParticleStress,
    post: Option<(String, StateSnapshot)>,
    mean_diameter: f64,
    floor_top: f64,
}

/// Reads the states of one job; `None` when one cannot be read or analysed.
fn read_job_states(job: &JobRecord) -> Option<JobStates<'_>> {
    let (from, to) = first_states(job)?;
    let (pre, meta) = read_state(&job.dir.join(&from)).ok()?;
    let spec: JobSpec = serde_json::from_str(&meta.params_json).ok()?;
    let floor_top: f64 = meta.extra.get(FLOOR_TOP_KEY)?.parse().ok()?;
    let stress = particle_stress_of(NamedState { name: &from, state: &pre }).ok()?;
    let post = match to {
        Some(to) => Some((to.clone(), read_state(&job.dir.join(&to)).ok()?.0)),
        None => None,
    };
    let mean_diameter = spec.shapes.mean_diameter;
    Some(JobStates { job, from, pre, stress, post, mean_diameter, floor_top })
}

/// Re-analyses one job at box side `side` (in diameters); `None` when it cannot be analysed.
fn analyse_job(states: &JobStates<'_>, side: f64) -> Option<JobProfiles> {
    let job = states.job;
    let params =
        AnalysisParams { box_side_diameters: side, ..job.analysis.clone().unwrap_or_default() };
    let grid = params.grid(states.mean_diameter, states.floor_top);
    let named_pre = NamedState { name: &states.from, state: &states.pre };
    let boxes = box_stress_with(named_pre, &grid, &states.stress).ok()?;
    let mut out = JobProfiles {
        seed: job.seed,
        syy: Profile::new(),
        solid: Profile::new(),
        uyy: BTreeMap::new(),
        x: BTreeMap::new(),
    };
    for k in (0..boxes.ix.len()).filter(|&k| boxes.iy[k] == 0) {
        out.syy.insert(boxes.ix[k], boxes.syy[k]);
        out.solid.insert(boxes.ix[k], boxes.solid_fraction[k]);
        out.x.insert(boxes.ix[k], boxes.xc[k]);
    }
    if let Some((to, post)) = &states.post {
        let named_post = NamedState { name: to, state: post };
        let t = strain(named_pre, named_post, &grid, &params).ok()?.table;
        for k in (0..t.len()).filter(|&k| t.iy[k] == 0 && t.flag[k].has_value()) {
            out.uyy.entry(t.method[k].into()).or_default().insert(t.ix[k], t.uyy[k]);
        }
    }
    Some(out)
}

/// Ensemble rows (as [`FieldRow`]s, so that the summary's rules apply) of one quantity.
fn rows_of(
    group: &str,
    method: FieldMethod,
    component: Component,
    states: (&str, Option<&str>),
    per_job: &[&Profile],
    x: &BTreeMap<i32, f64>,
) -> Vec<FieldRow> {
    let mut columns: BTreeMap<i32, Vec<f64>> = BTreeMap::new();
    for p in per_job {
        for (&ix, &v) in p.iter() {
            columns.entry(ix).or_default().push(v);
        }
    }
    columns
        .into_iter()
        .filter_map(|(ix, values)| {
            let (mean, sem, n) = mean_sem(&values);
            (n > 0).then(|| FieldRow {
                group: group.to_owned(),
                method,
                from_state: states.0.to_owned(),
                to_state: states.1.map(str::to_owned),
                component,
                ix,
                iy: 0,
                x: x.get(&ix).copied().unwrap_or(f64::NAN),
                y: f64::NAN,
                x0: f64::NAN,
                y0: f64::NAN,
                x1: f64::NAN,
                y1: f64::NAN,
                mean,
                sem,
                n,
            })
        })
        .collect()
}

fn points(rows: &[FieldRow], eligible: &Eligibility) -> Vec<ProfilePoint> {
    rows.iter()
        .map(|r| ProfilePoint {
            ix: r.ix,
            x: r.x,
            mean: r.mean,
            sem: r.sem.is_finite().then_some(r.sem),
            n: r.n,
            eligible: eligible.ok(r),
        })
        .collect()
}

/// The dip test of one quantity from its per-job profiles.
fn test_of(
    rows: &[FieldRow],
    eligible: &Eligibility,
    per_job: &[&Profile],
    seeds: &[u64],
    label: &str,
) -> Option<DipTest> {
    let ok: Vec<&FieldRow> = rows.iter().filter(|r| eligible.ok(r)).collect();
    if ok.is_empty() {
        return None;
    }
    let sign = if ok.iter().map(|r| r.mean).sum::<f64>() >= 0.0 { 1.0 } else { -1.0 };
    let columns: Vec<i32> = ok.iter().map(|r| r.ix).collect();
    let profiles: Vec<Profile> = per_job.iter().map(|p| (*p).clone()).collect();
    let folded = Folded::new(&profiles, &columns, sign);
    let x_of = |k: i32| ok.iter().find(|r| r.ix == k).map_or(f64::NAN, |r| r.x.abs());
    Some(dip::dip_test(&folded, x_of, dip::bootstrap_seed(label, seeds), dip::RESAMPLES))
}

/// RVE-size convergence of every group with used jobs (`used` in (group, replica, id) order).
pub fn rve_convergence(used: &[&JobRecord]) -> Vec<RveGroup> {
    let mut names: Vec<&str> = used.iter().map(|j| j.group.as_str()).collect();
    names.dedup();
    let mut out = Vec::new();
    for name in names {
        let jobs: Vec<&JobRecord> = used.iter().filter(|j| j.group == name).copied().collect();
        let Some((from, to)) = jobs.first().and_then(|j| first_states(j)) else { continue };
        let read: Vec<JobStates<'_>> = jobs.iter().filter_map(|j| read_job_states(j)).collect();
        let mut sides = Vec::new();
        for side in RVE_SIDES {
            let analysed: Vec<JobProfiles> =
                read.iter().filter_map(|j| analyse_job(j, side)).collect();
            if analysed.is_empty() {
                continue;
            }
            let seeds: Vec<u64> = analysed.iter().map(|a| a.seed).collect();
            let mut x = BTreeMap::new();
            for a in &analysed {
                x.extend(a.x.iter().map(|(k, v)| (*k, *v)));
            }
            let states = (from.as_str(), None);
            let syy_jobs: Vec<&Profile> = analysed.iter().map(|a| &a.syy).collect();
            let solid_jobs: Vec<&Profile> = analysed.iter().map(|a| &a.solid).collect();
            let syy = rows_of(name, FieldMethod::Stress, Component::Syy, states, &syy_jobs, &x);
            let solid = rows_of(
                name,
                FieldMethod::Stress,
                Component::SolidFraction,
                states,
                &solid_jobs,
                &x,
            );
            let min_replicas = (analysed.len() as u32).div_ceil(2).max(1);
            let solid_refs: Vec<&FieldRow> = solid.iter().collect();
            let eligible = Eligibility::new(min_replicas, MIN_SOLID_FRACTION, &solid_refs);
            let label = |what: &str| format!("rve/{name}/{side}/{what}");
            let syy_test = test_of(&syy, &eligible, &syy_jobs, &seeds, &label("syy"));
            let increment = (from.as_str(), to.as_deref());
            let mut uyy = Vec::new();
            let mut uyy_rows = BTreeMap::new();
            for m in FieldMethod::STRAINS {
                let per_job: Vec<&Profile> =
                    analysed.iter().filter_map(|a| a.uyy.get(&m)).collect();
                if per_job.is_empty() {
                    continue;
                }
                let rows = rows_of(name, m, Component::Uyy, increment, &per_job, &x);
                let test = test_of(&rows, &eligible, &per_job, &seeds, &label(m.as_str()));
                uyy.push(MethodProfile { method: m, points: points(&rows, &eligible), test });
                uyy_rows.insert(m, rows);
            }
            let vs_cundall = match uyy_rows.get(&FieldMethod::Cundall) {
                Some(c) => {
                    let c: Vec<&FieldRow> = c.iter().collect();
                    uyy_rows
                        .iter()
                        .filter(|(m, _)| **m != FieldMethod::Cundall)
                        .map(|(m, rows)| {
                            let rows: Vec<&FieldRow> = rows.iter().collect();
                            agreement(*m, &rows, &c, &eligible)
                        })
                        .collect()
                }
                None => Vec::new(),
            };
            sides.push(RveSide {
                side_diameters: side,
                jobs: analysed.len() as u32,
                from_state: from.clone(),
                to_state: to.clone(),
                syy: points(&syy, &eligible),
                syy_test,
                uyy,
                vs_cundall,
            });
        }
        out.push(RveGroup { group: name.to_owned(), sides });
    }
    out
}
