//! The figures of a study, as PNG files in `<output>/figures/` (plotters' bitmap backend, the
//! bundled DejaVu Sans font, our own PNG encoding so that every file is written atomically and
//! is identical on rerun).
//!
//! | file | what | paper |
//! |---|---|---|
//! | `strain_uyy_<group>_<from>-<to>.png` | bottom-row −u_yy vs x, four methods, mean ± s.e.m. band | Figs. 6, 7 |
//! | `stress_<group>_<state>.png` | colour maps of box −σ_xx, −σ_yy, −σ_xy (compression positive) | Figs. 1–4 |
//! | `pile_<group>.png` | one pile to scale, particles coloured by pressure, force chains | — |
//! | `mu_eff_<group>.png` | distribution of contact mobilisation μ_eff per state | §3 |
//!
//! Only eligible boxes (enough replicas and a full enough box, see [`super::summary`]) are
//! drawn in the profiles and colour maps.
//!
//! This module is the plan ([`figure_plan`]: which figures exist, their files, sizes and
//! captions) and [`write_figures`]; `data` prepares what each figure shows, `draw` draws it.

mod data;
mod draw;

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::summary::{GroupSummary, ReduceSummary};
use super::tables::{fields_path, read_fields};
use super::{create_dir, JobRecord, ReportError, Result, FIGURES_DIR};
use crate::store::write_atomic;
use data::strain_sign;

/// Pixel size of a strain-profile figure.
pub const PROFILE_SIZE: (u32, u32) = (1200, 800);
/// Pixel size of a stress colour-map figure (three panels stacked).
pub const STRESS_MAP_SIZE: (u32, u32) = (1400, 1500);
/// Pixel size of a pile picture.
pub const PILE_SIZE: (u32, u32) = (1800, 1000);
/// Pixel height of an RVE-size figure (two profile panels stacked, `PROFILE_SIZE` wide).
pub const RVE_HEIGHT: u32 = 1200;
/// Pixel size of a field-map figure (two panels stacked).
pub const FIELD_MAP_SIZE: (u32, u32) = (1400, 1100);
/// Pixel size of a μ_eff histogram figure.
pub const MU_EFF_SIZE: (u32, u32) = (1200, 800);

/// Bins of the μ_eff histograms.
pub const MU_EFF_BINS: usize = 40;
/// Pile picture: the widest force-chain line, in mean particle diameters.
pub const MAX_CHAIN_WIDTH: f64 = 0.35;
/// Pile picture: contacts whose line would be thinner than this (pixels) are not drawn.
pub const MIN_CHAIN_PIXELS: f64 = 0.6;
/// Pile picture: pressures above this quantile are drawn in the top colour.
pub const PRESSURE_QUANTILE: f64 = 0.98;

/// What a figure shows.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum FigureKind {
    /// Bottom-row u_yy of the four methods for one strain increment (oriented as in the
    /// summary: −u_yy for a compressing increment, u_yy for an expanding one).
    StrainProfile { group: String, from_state: String, to_state: String },
    /// Box stress colour maps of one state.
    StressMaps { group: String, state: String },
    /// One pile: polygons, pressure, force chains.
    Pile { group: String, job_id: String, state: String },
    /// μ_eff distributions of every state of a group.
    MuEff { group: String },
    /// The fields that explain a dip, one state: major principal stress axes over the box
    /// mobilisation, fabric directions over the fabric anisotropy.
    FieldMaps { group: String, state: String },
    /// Bottom-row −σ_yy and Cundall u_yy at the RVE sides of [`super::rve::RVE_SIDES`].
    RveProfiles { group: String },
}

/// A planned or drawn figure.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Figure {
    /// Path relative to the output directory, with `/` separators (`figures/….png`).
    pub file: String,
    pub kind: FigureKind,
    /// One sentence for the report.
    pub caption: String,
    pub width: u32,
    pub height: u32,
}

/// A name safe in a file name: letters, digits, `_`, `-`, `.`; anything else becomes `_`.
fn file_part(name: &str) -> String {
    name.chars()
        .map(|c| if c.is_ascii_alphanumeric() || "_-.".contains(c) { c } else { '_' })
        .collect()
}

fn protocol_words(g: &GroupSummary) -> &'static str {
    match g.protocol {
        crate::protocol::params::ProtocolKind::PointSource => "point source",
        crate::protocol::params::ProtocolKind::LineSource => "line source",
    }
}

/// "−u_yy (compression positive)" or "u_yy (extension positive)".
fn strain_label(sign: i32) -> &'static str {
    if sign < 0 {
        "−u_yy (compression positive)"
    } else {
        "u_yy (extension positive)"
    }
}

/// Every figure the summary calls for, in report order (per group: strain profiles, stress
/// maps, pile, μ_eff). A pure function of the summary, so that the report can name the figures
/// without drawing them.
pub fn figure_plan(summary: &ReduceSummary) -> Vec<Figure> {
    let mut out = Vec::new();
    for r in summary.rve.iter().filter(|r| !r.sides.is_empty()) {
        out.push(Figure {
            file: format!("{FIGURES_DIR}/rve_{}.png", file_part(&r.group)),
            kind: FigureKind::RveProfiles { group: r.group.clone() },
            caption: format!(
                "Group {}: bottom-row −σ_yy (compression positive, top) and Cundall u_yy of the \
                 first increment (oriented, bottom) with boxes of side 8, 12 and 16 mean \
                 diameters, mean ± one standard error over the piles, eligible boxes only.",
                r.group
            ),
            width: PROFILE_SIZE.0,
            height: RVE_HEIGHT,
        });
    }
    for g in &summary.groups {
        if g.used_jobs.is_empty() {
            continue;
        }
        let group = file_part(&g.group);
        let piles = format!("{} pile{}", g.jobs.used, if g.jobs.used == 1 { "" } else { "s" });
        for s in &g.strains {
            out.push(Figure {
                file: format!(
                    "{FIGURES_DIR}/strain_uyy_{group}_{}-{}.png",
                    file_part(&s.from_state),
                    file_part(&s.to_state)
                ),
                kind: FigureKind::StrainProfile {
                    group: g.group.clone(),
                    from_state: s.from_state.clone(),
                    to_state: s.to_state.clone(),
                },
                caption: format!(
                    "Bottom-row vertical strain {} vs x, {} → {}, group {} ({}), by the four \
                     methods; lines are the mean of {piles}, bands ± one standard error \
                     (the paper's Figs. 6–7).",
                    strain_label(strain_sign(g, &s.from_state, &s.to_state)),
                    s.from_state,
                    s.to_state,
                    g.group,
                    protocol_words(g)
                ),
                width: PROFILE_SIZE.0,
                height: PROFILE_SIZE.1,
            });
        }
        for s in &g.states {
            out.push(Figure {
                file: format!("{FIGURES_DIR}/stress_{group}_{}.png", file_part(&s.state)),
                kind: FigureKind::StressMaps { group: g.group.clone(), state: s.state.clone() },
                caption: format!(
                    "Box stress −σ_xx, −σ_yy, −σ_xy (sign flipped: compression positive), N/m, \
                     state {}, group {} ({}), mean of {piles} (the paper's Figs. 1–4).",
                    s.state,
                    g.group,
                    protocol_words(g)
                ),
                width: STRESS_MAP_SIZE.0,
                height: STRESS_MAP_SIZE.1,
            });
        }
        for s in &g.states {
            out.push(Figure {
                file: format!("{FIGURES_DIR}/fields_{group}_{}.png", file_part(&s.state)),
                kind: FigureKind::FieldMaps { group: g.group.clone(), state: s.state.clone() },
                caption: format!(
                    "State {}, group {} ({}), mean of {piles}. Top: mean contact mobilisation \
                     μ_eff per box (colour) and the major (most compressive) principal stress \
                     axis of the mean box stress (black bars; vertical = no tilt; arching under \
                     an apex shows as axes tilting away from the vertical). Bottom: contact \
                     fabric anisotropy a = 2(F₁ − F₂) of F = ⟨n⊗n⟩ (colour) and the fabric's \
                     principal direction (black bars, length ∝ a).",
                    s.state,
                    g.group,
                    protocol_words(g)
                ),
                width: FIELD_MAP_SIZE.0,
                height: FIELD_MAP_SIZE.1,
            });
        }
        let job = &g.used_jobs[0];
        let state = g.states.first().map_or("pre", |s| s.state.as_str());
        out.push(Figure {
            file: format!("{FIGURES_DIR}/pile_{group}.png"),
            kind: FigureKind::Pile {
                group: g.group.clone(),
                job_id: job.clone(),
                state: state.to_owned(),
            },
            caption: format!(
                "Pile {job} (group {}, {}), state {state}, polygons to scale coloured by \
                 particle pressure p = −(σ_xx + σ_yy)/2; black lines join the centres of touching \
                 particles, width proportional to the normal force.",
                g.group,
                protocol_words(g)
            ),
            width: PILE_SIZE.0,
            height: PILE_SIZE.1,
        });
        out.push(Figure {
            file: format!("{FIGURES_DIR}/mu_eff_{group}.png"),
            kind: FigureKind::MuEff { group: g.group.clone() },
            caption: format!(
                "Distribution of the contact mobilisation μ_eff = |F_t|/F_n of all contacts of \
                 {piles} of group {}, in each state (before and after each gravity change).",
                g.group
            ),
            width: MU_EFF_SIZE.0,
            height: MU_EFF_SIZE.1,
        });
    }
    out
}

/// Draws every figure of [`figure_plan`] into `<output>/figures/`, reading the reduced fields
/// and, for the pile picture and the μ_eff histograms, the recorded states of the used jobs
/// (found in `jobs` by id). Returns the figures drawn.
pub fn write_figures(
    output_dir: &Path,
    jobs: &[JobRecord],
    summary: &ReduceSummary,
) -> Result<Vec<Figure>> {
    draw::register_font();
    create_dir(&output_dir.join(FIGURES_DIR))?;
    let rows = read_fields(&fields_path(output_dir))?;
    let plan = figure_plan(summary);
    for fig in &plan {
        let group = |name: &str| summary.group(name).expect("planned from the summary");
        let png = match &fig.kind {
            FigureKind::StrainProfile { group: g, from_state, to_state } => {
                let g = group(g);
                let d = data::strain_profile(g, &rows, from_state, to_state);
                draw::strain_profile(fig, g, from_state, to_state, &d)?
            }
            FigureKind::StressMaps { group: g, state } => {
                let g = group(g);
                draw::stress_maps(fig, g, state, &data::stress_maps(g, &rows, state))?
            }
            FigureKind::FieldMaps { group: g, state } => {
                let g = group(g);
                draw::field_maps(fig, g, state, &data::field_maps(g, &rows, state))?
            }
            FigureKind::RveProfiles { group: g } => {
                let r = summary.rve.iter().find(|r| r.group == *g).expect("planned from it");
                draw::rve_profiles(fig, r, &data::rve_series(r))?
            }
            FigureKind::Pile { group: g, job_id, state } => {
                let dir = job_dir(jobs, job_id)?;
                draw::pile(fig, group(g), &data::pile(&dir.join(state))?)?
            }
            FigureKind::MuEff { group: g } => {
                let g = group(g);
                let mut dirs = Vec::new();
                for id in &g.used_jobs {
                    dirs.push(job_dir(jobs, id)?);
                }
                draw::mu_eff(fig, g, &data::mu_eff(g, &dirs)?)?
            }
        };
        write_atomic(&output_dir.join(&fig.file), &png)?;
    }
    Ok(plan)
}

fn job_dir(jobs: &[JobRecord], id: &str) -> Result<std::path::PathBuf> {
    jobs.iter().find(|j| j.job_id == id).map(|j| j.dir.clone()).ok_or_else(|| {
        ReportError::Inconsistent(format!("job {id} is in the summary but not in the job list"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers() {
        assert_eq!(file_part("a b/c"), "a_b_c");
    }
}
