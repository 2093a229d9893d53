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

use std::error::Error;
use std::path::Path;
use std::sync::Once;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use super::colour::{ColourMap, ColourScale};
use super::summary::{Eligibility, GroupSummary, ReduceSummary};
use super::tables::{fields_path, read_fields, FieldRow};
use super::{create_dir, Component, FieldMethod, JobRecord, ReportError, Result, FIGURES_DIR};
use crate::analysis::particle_stress;
use crate::store::{read_state, write_atomic};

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

/// The font family every figure uses (DejaVu Sans, bundled, registered on first use).
const FONT: &str = "sans-serif";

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
    register_font();
    create_dir(&output_dir.join(FIGURES_DIR))?;
    let rows = read_fields(&fields_path(output_dir))?;
    let plan = figure_plan(summary);
    for fig in &plan {
        let group = |name: &str| summary.group(name).expect("planned from the summary");
        let png = match &fig.kind {
            FigureKind::StrainProfile { group: g, from_state, to_state } => {
                strain_profile(fig, group(g), &rows, from_state, to_state)?
            }
            FigureKind::StressMaps { group: g, state } => stress_maps(fig, group(g), &rows, state)?,
            FigureKind::FieldMaps { group: g, state } => field_maps(fig, group(g), &rows, state)?,
            FigureKind::RveProfiles { group: g } => {
                let r = summary.rve.iter().find(|r| r.group == *g).expect("planned from it");
                rve_profiles(fig, r)?
            }
            FigureKind::Pile { group: g, job_id, state } => {
                let dir = job_dir(jobs, job_id)?;
                pile(fig, group(g), &dir.join(state))?
            }
            FigureKind::MuEff { group: g } => {
                let g = group(g);
                let mut dirs = Vec::new();
                for id in &g.used_jobs {
                    dirs.push(job_dir(jobs, id)?);
                }
                mu_eff(fig, g, &dirs)?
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

// ------------------------------------------------------------------------------------------
// Rendering

type DrawResult<T = ()> = std::result::Result<T, Box<dyn Error + Send + Sync>>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

static FONT_ONCE: Once = Once::new();

/// Registers the bundled DejaVu Sans as the `sans-serif` family (once per process).
fn register_font() {
    FONT_ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
        if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_err() {
            panic!("the bundled DejaVu Sans font does not parse");
        }
    });
}

/// Renders with `draw` onto a white canvas of the figure's size and encodes it as PNG (RGB,
/// 8 bits).
fn render(fig: &Figure, draw: impl FnOnce(&Area<'_>) -> DrawResult) -> Result<Vec<u8>> {
    let plot_error = |message: String| ReportError::Plot { file: fig.file.clone(), message };
    let (w, h) = (fig.width, fig.height);
    let mut buffer = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_error(e.to_string()))?;
        draw(&root).map_err(|e| plot_error(e.to_string()))?;
        root.present().map_err(|e| plot_error(e.to_string()))?;
    }
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Balanced);
    let mut writer = encoder.write_header().map_err(|e| plot_error(e.to_string()))?;
    writer.write_image_data(&buffer).map_err(|e| plot_error(e.to_string()))?;
    writer.finish().map_err(|e| plot_error(e.to_string()))?;
    Ok(png)
}

fn font(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

/// A decimal exponent e such that values up to `max_abs` read well as multiples of 10^e
/// (0 for values between 0.01 and 1000).
fn exponent_for(max_abs: f64) -> i32 {
    if !(max_abs.is_finite() && max_abs > 0.0) {
        return 0;
    }
    #[allow(clippy::disallowed_methods)] // a tick label's decade, not physics
    let e = max_abs.log10().floor() as i32;
    if (-2..=3).contains(&e) {
        0
    } else {
        e
    }
}

/// "×10⁻⁴"-style suffix for an exponent (empty for 0).
fn times_ten(e: i32) -> String {
    if e == 0 {
        return String::new();
    }
    const SUP: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let digits: String = e
        .unsigned_abs()
        .to_string()
        .chars()
        .map(|d| SUP[d.to_digit(10).unwrap_or(0) as usize])
        .collect();
    format!(" ×10{}{digits}", if e < 0 { "⁻" } else { "" })
}

/// Tick label: the value with at most six decimals, trailing zeros dropped, a true minus sign.
fn tick(v: f64) -> String {
    let text = if v.abs() >= 1e5 { format!("{v:.0}") } else { format!("{v:.6}") };
    let text =
        if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.') } else { &text };
    match text {
        "-0" => "0".to_owned(),
        t => t.replace('-', "−"),
    }
}

/// Widens [lo, hi] by `f` of its length on both sides (at least a little when degenerate).
fn pad(lo: f64, hi: f64, f: f64) -> (f64, f64) {
    let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
    (lo - f * span, hi + f * span)
}

const METHOD_COLOURS: [RGBColor; 5] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x94, 0x67, 0xbd),
];

fn method_colour(m: FieldMethod) -> RGBColor {
    match m {
        FieldMethod::Cambou => METHOD_COLOURS[0],
        FieldMethod::Cundall => METHOD_COLOURS[1],
        FieldMethod::Liao => METHOD_COLOURS[2],
        FieldMethod::Derivative | FieldMethod::Stress | FieldMethod::Fabric => METHOD_COLOURS[3],
        FieldMethod::DerivativeBoxMeans => METHOD_COLOURS[4],
    }
}

// ------------------------------------------------------------------------------------------
// Strain profiles (Figs. 6, 7)

/// The summary's eligibility rule for group `g`, on the reduced rows.
fn eligibility(g: &GroupSummary, rows: &[FieldRow]) -> Eligibility {
    let mine: Vec<&FieldRow> = rows.iter().filter(|r| r.group == g.group).collect();
    Eligibility::new(g.min_replicas, g.min_solid_fraction, &mine)
}

/// Orientation of a strain increment's profiles: the sign of Cundall's dip measure (or of the
/// first method that has one), −1 (the paper's −u_yy) when none has.
fn strain_sign(g: &GroupSummary, from: &str, to: &str) -> i32 {
    let Some(s) = g.strains.iter().find(|s| s.from_state == from && s.to_state == to) else {
        return -1;
    };
    let sign_of = |m: FieldMethod| s.dip_uyy.iter().find(|d| d.method == m).map(|d| d.dip.sign);
    sign_of(FieldMethod::Cundall)
        .filter(|&v| v != 0)
        .or_else(|| s.dip_uyy.iter().map(|d| d.dip.sign).find(|&v| v != 0))
        .unwrap_or(-1)
}

/// "−u_yy (compression positive)" or "u_yy (extension positive)".
fn strain_label(sign: i32) -> &'static str {
    if sign < 0 {
        "−u_yy (compression positive)"
    } else {
        "u_yy (extension positive)"
    }
}

/// One box of a plotted profile.
#[derive(Debug, Clone, Copy)]
struct ProfilePoint {
    ix: i32,
    /// Box centre, m.
    x: f64,
    /// Oriented mean and its standard error (0 when unknown: no band).
    value: f64,
    band: f64,
}

/// Splits points (sorted by ix) into runs of consecutive box columns.
fn runs(points: &[ProfilePoint]) -> Vec<&[ProfilePoint]> {
    let mut out = Vec::new();
    let mut start = 0;
    for k in 1..=points.len() {
        if k == points.len() || points[k].ix != points[k - 1].ix + 1 {
            out.push(&points[start..k]);
            start = k;
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn strain_profile(
    fig: &Figure,
    g: &GroupSummary,
    rows: &[FieldRow],
    from: &str,
    to: &str,
) -> Result<Vec<u8>> {
    let sign = f64::from(strain_sign(g, from, to));
    let eligible = eligibility(g, rows);
    // (ix, x, sign·mean, sem) of each method, eligible boxes only.
    let series: Vec<(FieldMethod, Vec<ProfilePoint>)> = FieldMethod::STRAINS
        .into_iter()
        .map(|m| {
            let pts = rows
                .iter()
                .filter(|r| {
                    r.group == g.group
                        && r.method == m
                        && r.from_state == from
                        && r.to_state.as_deref() == Some(to)
                        && r.component == Component::Uyy
                        && r.iy == 0
                        && eligible.ok(r)
                })
                .map(|r| ProfilePoint {
                    ix: r.ix,
                    x: r.x,
                    value: sign * r.mean,
                    band: if r.sem.is_finite() { r.sem } else { 0.0 },
                })
                .collect();
            (m, pts)
        })
        .collect();
    let all = series.iter().flat_map(|(_, p)| p.iter());
    let half = rows.iter().find(|r| r.group == g.group).map_or(0.0, |r| 0.5 * (r.x1 - r.x0));
    let (xlo, xhi) =
        all.clone().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.x), b.max(p.x)));
    let (xlo, xhi) = if xlo <= xhi { (xlo - half, xhi + half) } else { (-1.0, 1.0) };
    let (ylo, yhi) =
        all.fold((0.0f64, 0.0f64), |(a, b), p| (a.min(p.value - p.band), b.max(p.value + p.band)));
    let e = exponent_for(ylo.abs().max(yhi.abs()));
    let scale = 10f64.powi(-e);
    let (ylo, yhi) = pad(ylo * scale, yhi * scale, 0.06);
    let label = strain_label(sign as i32);
    let short = label.split(' ').next().unwrap_or(label);
    let title = format!(
        "{short} in the bottom row, {} → {}, group {} ({}), {} piles",
        from,
        to,
        g.group,
        protocol_words(g),
        g.jobs.used
    );
    render(fig, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, font(30))
            .margin(24)
            .x_label_area_size(70)
            .y_label_area_size(110)
            .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
        chart
            .configure_mesh()
            .x_desc("x (m), pile axis at x = 0")
            .y_desc(format!("{label}{}", times_ten(e)))
            .label_style(font(20))
            .axis_desc_style(font(24))
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .light_line_style(RGBColor(238, 238, 238))
            .max_light_lines(2)
            .draw()?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(xlo, 0.0), (xhi, 0.0)],
            BLACK.mix(0.5).stroke_width(1),
        )))?;
        for (m, pts) in &series {
            let colour = method_colour(*m);
            for run in runs(pts) {
                let mut poly: Vec<(f64, f64)> =
                    run.iter().map(|p| (p.x, (p.value + p.band) * scale)).collect();
                poly.extend(run.iter().rev().map(|p| (p.x, (p.value - p.band) * scale)));
                chart
                    .draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.18).filled())))?;
            }
        }
        for (m, pts) in &series {
            let colour = method_colour(*m);
            let style = colour.stroke_width(3);
            if pts.is_empty() {
                // Say so in the legend rather than leave the method out silently.
                chart
                    .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
                    .label(format!("{} (no eligible box)", m.label()))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.mix(0.4).stroke_width(1))
                    });
                continue;
            }
            let mut first = true;
            for run in runs(pts) {
                let line = chart.draw_series(std::iter::once(PathElement::new(
                    run.iter().map(|p| (p.x, p.value * scale)).collect::<Vec<_>>(),
                    style,
                )))?;
                if first {
                    line.label(m.label()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                    });
                    first = false;
                }
                chart.draw_series(
                    run.iter().map(|p| Circle::new((p.x, p.value * scale), 4, colour.filled())),
                )?;
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(22))
            .draw()?;
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// Stress colour maps (Figs. 1–4)

/// Box spacing of a group's grid: x = ix·stride on the grid, so stride = x/ix for any ix ≠ 0;
/// the box side when no such box exists.
fn stride_of(rows: &[&FieldRow]) -> f64 {
    rows.iter()
        .filter(|r| r.ix != 0)
        .map(|r| r.x / f64::from(r.ix))
        .find(|s| s.is_finite() && *s > 0.0)
        .or_else(|| rows.first().map(|r| r.x1 - r.x0))
        .unwrap_or(1.0)
}

/// Data ranges covering [xlo, xhi] × [ylo, yhi] with equal scales on a plot of `px` pixels:
/// the shorter side is extended, x on both sides, y upwards only (the floor stays at the
/// bottom).
fn equal_aspect(xlo: f64, xhi: f64, ylo: f64, yhi: f64, px: (u32, u32)) -> (f64, f64, f64, f64) {
    let (w, h) = (f64::from(px.0.max(1)), f64::from(px.1.max(1)));
    let (dx, dy) = ((xhi - xlo).max(f64::MIN_POSITIVE), (yhi - ylo).max(f64::MIN_POSITIVE));
    if dx / dy > w / h {
        (xlo, xhi, ylo, ylo + dx * h / w)
    } else {
        let extra = dy * w / h - dx;
        (xlo - 0.5 * extra, xhi + 0.5 * extra, ylo, yhi)
    }
}

/// Pixel size of the plotting area a chart with these margins and label areas gets on `area`.
fn plot_pixels(area: &Area<'_>, caption: u32, margin: u32, xl: u32, yl: u32) -> (u32, u32) {
    let (w, h) = area.dim_in_pixel();
    (w.saturating_sub(2 * margin + yl), h.saturating_sub(2 * margin + xl + caption))
}

/// A chart of the region [xlo, xhi] × [ylo, yhi] (m) drawn to scale on `area` under `caption`
/// (font size `caption_size`), with labelled x and y axes and no grid.
fn map_chart<'a, 'b>(
    area: &'a Area<'b>,
    caption: &str,
    caption_size: u32,
    margin: u32,
    (xlo, xhi, ylo, yhi): (f64, f64, f64, f64),
) -> DrawResult<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let (x_labels, y_labels) = (60, 90);
    let px = plot_pixels(area, caption_size + 10, margin, x_labels, y_labels);
    let (x0, x1, y0, y1) = equal_aspect(xlo, xhi, ylo, yhi, px);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, font(caption_size))
        .margin(margin)
        .x_label_area_size(x_labels)
        .y_label_area_size(y_labels)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(font(18))
        .axis_desc_style(font(20))
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .draw()?;
    Ok(chart)
}

/// A vertical colour bar for `scale` on `area`, labelled `desc`.
fn colour_bar(area: &Area<'_>, scale: &ColourScale, desc: &str) -> DrawResult {
    let mut chart = ChartBuilder::on(area)
        .margin_top(40)
        .margin_bottom(60)
        .margin_right(10)
        .y_label_area_size(0)
        .right_y_label_area_size(100)
        .build_cartesian_2d(0.0..1.0, scale.lo..scale.hi)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(desc)
        .y_label_formatter(&|v| tick(*v))
        .label_style(font(18))
        .axis_desc_style(font(20))
        .draw()?;
    const STEPS: usize = 128;
    let step = (scale.hi - scale.lo) / STEPS as f64;
    chart.draw_series((0..STEPS).map(|k| {
        let lo = scale.lo + k as f64 * step;
        Rectangle::new([(0.0, lo), (1.0, lo + step)], scale.colour(lo + 0.5 * step).filled())
    }))?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(0.0, scale.lo), (1.0, scale.hi)],
        BLACK.stroke_width(1),
    )))?;
    Ok(())
}

fn stress_maps(fig: &Figure, g: &GroupSummary, rows: &[FieldRow], state: &str) -> Result<Vec<u8>> {
    let eligible = eligibility(g, rows);
    let of = |c: Component| -> Vec<&FieldRow> {
        rows.iter()
            .filter(|r| {
                r.group == g.group
                    && r.method == FieldMethod::Stress
                    && r.from_state == state
                    && r.component == c
                    && eligible.ok(r)
            })
            .collect()
    };
    let panels: Vec<(&str, ColourMap, Vec<&FieldRow>)> = [
        ("−σ_xx", ColourMap::Sequential, Component::Sxx),
        ("−σ_yy", ColourMap::Sequential, Component::Syy),
        ("−σ_xy", ColourMap::Diverging, Component::Sxy),
    ]
    .into_iter()
    .map(|(name, map, c)| (name, map, of(c)))
    .collect();
    let all: Vec<&FieldRow> = panels.iter().flat_map(|p| p.2.iter().copied()).collect();
    let stride = stride_of(&all);
    let (xlo, xhi, yhi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY, 0.0f64), |a, r| {
        (a.0.min(r.x - 0.5 * stride), a.1.max(r.x + 0.5 * stride), a.2.max(r.y + 0.5 * stride))
    });
    let (xlo, xhi) = if xlo < xhi { (xlo, xhi) } else { (-1.0, 1.0) };
    let ylo = all.iter().map(|r| r.y - 0.5 * stride).fold(f64::INFINITY, f64::min);
    let ylo = if ylo.is_finite() { ylo.min(0.0) } else { 0.0 };
    let yhi = if yhi > ylo { yhi } else { ylo + 1.0 };
    let title = format!(
        "Box stress, state {state}, group {} ({}), mean of {} piles; −σ shown (compression \
         positive)",
        g.group,
        protocol_words(g),
        g.jobs.used
    );
    render(fig, |root| {
        let body = root.margin(14, 0, 0, 0).titled(&title, font(30))?;
        for (area, (name, map, boxes)) in body.split_evenly((3, 1)).iter().zip(&panels) {
            let (map_area, bar_area) = area.split_horizontally(area.dim_in_pixel().0 - 190);
            let scale = ColourScale::fit(*map, boxes.iter().map(|r| -r.mean));
            let caption = format!("{name} (N/m)");
            let mut chart = map_chart(&map_area, &caption, 26, 12, (xlo, xhi, ylo, yhi))?;
            chart.draw_series(boxes.iter().map(|r| {
                let h = 0.5 * stride;
                Rectangle::new(
                    [(r.x - h, r.y - h), (r.x + h, r.y + h)],
                    scale.colour(-r.mean).filled(),
                )
            }))?;
            colour_bar(&bar_area, &scale, &format!("{name} (N/m)"))?;
        }
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// Field maps (issue 13: what explains a dip)

/// A bar of length `len` through `c` along the axis at `angle_deg` from +x.
fn axis_bar(c: (f64, f64), angle_deg: f64, len: f64) -> Vec<(f64, f64)> {
    let (s, co) = crate::math::sin_cos(angle_deg.to_radians());
    let h = 0.5 * len;
    vec![(c.0 - h * co, c.1 - h * s), (c.0 + h * co, c.1 + h * s)]
}

fn field_maps(fig: &Figure, g: &GroupSummary, rows: &[FieldRow], state: &str) -> Result<Vec<u8>> {
    let eligible = eligibility(g, rows);
    // Eligibility by the box's stress rows (the solid fraction test of the state).
    let ok_box = |r: &FieldRow| {
        rows.iter().any(|s| {
            s.group == g.group
                && s.method == FieldMethod::Stress
                && s.from_state == state
                && s.component == Component::Syy
                && s.ix == r.ix
                && s.iy == r.iy
                && eligible.ok(s)
        })
    };
    let of = |m: FieldMethod, c: Component| -> Vec<&FieldRow> {
        rows.iter()
            .filter(|r| {
                r.group == g.group
                    && r.method == m
                    && r.from_state == state
                    && r.component == c
                    && r.mean.is_finite()
                    && ok_box(r)
            })
            .collect()
    };
    let tilt = of(FieldMethod::Stress, Component::MajorTilt);
    let mu = of(FieldMethod::Fabric, Component::MuEff);
    let aniso = of(FieldMethod::Fabric, Component::FabricAnisotropy);
    let angle = of(FieldMethod::Fabric, Component::FabricAngle);
    let all: Vec<&FieldRow> = tilt.iter().chain(&mu).chain(&aniso).copied().collect();
    let stride = stride_of(&all);
    let (xlo, xhi, yhi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY, 0.0f64), |a, r| {
        (a.0.min(r.x - 0.5 * stride), a.1.max(r.x + 0.5 * stride), a.2.max(r.y + 0.5 * stride))
    });
    let (xlo, xhi) = if xlo < xhi { (xlo, xhi) } else { (-1.0, 1.0) };
    let ylo = all.iter().map(|r| r.y - 0.5 * stride).fold(f64::INFINITY, f64::min);
    let ylo = if ylo.is_finite() { ylo.min(0.0) } else { 0.0 };
    let yhi = if yhi > ylo { yhi } else { ylo + 1.0 };
    let a_max = aniso.iter().map(|r| r.mean).fold(0.0f64, f64::max).max(f64::MIN_POSITIVE);
    let title = format!(
        "Fields behind the dip, state {state}, group {} ({}), mean of {} piles",
        g.group,
        protocol_words(g),
        g.jobs.used
    );
    render(fig, |root| {
        let body = root.margin(14, 0, 0, 0).titled(&title, font(30))?;
        let panels = body.split_evenly((2, 1));
        let square = |r: &FieldRow, colour: RGBColor| {
            let h = 0.5 * stride;
            Rectangle::new([(r.x - h, r.y - h), (r.x + h, r.y + h)], colour.filled())
        };
        // Top: μ_eff and the major principal stress axes.
        let (map_area, bar_area) = panels[0].split_horizontally(panels[0].dim_in_pixel().0 - 190);
        let scale = ColourScale::fit(ColourMap::Sequential, mu.iter().map(|r| r.mean));
        let caption = "mean μ_eff (colour), major principal stress axis (bars)";
        let mut chart = map_chart(&map_area, caption, 24, 12, (xlo, xhi, ylo, yhi))?;
        chart.draw_series(mu.iter().map(|r| square(r, scale.colour(r.mean))))?;
        chart.draw_series(tilt.iter().map(|r| {
            PathElement::new(
                axis_bar((r.x, r.y), 90.0 + r.mean, 0.8 * stride),
                BLACK.stroke_width(3),
            )
        }))?;
        colour_bar(&bar_area, &scale, "mean μ_eff")?;
        // Bottom: fabric anisotropy and direction.
        let (map_area, bar_area) = panels[1].split_horizontally(panels[1].dim_in_pixel().0 - 190);
        let scale = ColourScale::fit(ColourMap::Sequential, aniso.iter().map(|r| r.mean));
        let caption = "fabric anisotropy a (colour), fabric direction (bars, length ∝ a)";
        let mut chart = map_chart(&map_area, caption, 24, 12, (xlo, xhi, ylo, yhi))?;
        chart.draw_series(aniso.iter().map(|r| square(r, scale.colour(r.mean))))?;
        chart.draw_series(aniso.iter().filter_map(|r| {
            let th = angle.iter().find(|a| a.ix == r.ix && a.iy == r.iy)?.mean;
            let len = 0.9 * stride * r.mean / a_max;
            Some(PathElement::new(axis_bar((r.x, r.y), th, len), BLACK.stroke_width(3)))
        }))?;
        colour_bar(&bar_area, &scale, "a = 2(F₁ − F₂)")?;
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// RVE-size convergence

fn rve_profiles(fig: &Figure, r: &super::rve::RveGroup) -> Result<Vec<u8>> {
    use super::rve::ProfilePoint as P;
    // Per side: (label, −σ_yy points, oriented Cundall u_yy points), eligible boxes only.
    /// A curve per box size: label, (x, value, error) points of two panels.
    type Series = (String, Vec<(f64, f64, f64)>, Vec<(f64, f64, f64)>);
    let series: Vec<Series> = r
        .sides
        .iter()
        .map(|s| {
            let pts = |v: &[P], f: f64| -> Vec<(f64, f64, f64)> {
                v.iter()
                    .filter(|p| p.eligible)
                    .map(|p| (p.x, f * p.mean, p.sem.unwrap_or(0.0)))
                    .collect()
            };
            let cundall = s.uyy.iter().find(|m| m.method == FieldMethod::Cundall);
            let c = cundall.map_or(Vec::new(), |m| m.points.clone());
            let sum: f64 = c.iter().filter(|p| p.eligible).map(|p| p.mean).sum();
            let sign = if sum >= 0.0 { 1.0 } else { -1.0 };
            (format!("L = {}·d", s.side_diameters), pts(&s.syy, -1.0), pts(&c, sign))
        })
        .collect();
    let title = format!("Group {}: bottom row at three RVE sizes", r.group);
    render(fig, |root| {
        let body = root.margin(10, 0, 0, 0).titled(&title, font(30))?;
        let panels = body.split_evenly((2, 1));
        for (k, (area, desc)) in
            panels.iter().zip(["−σ_yy (N/m)", "Cundall u_yy, oriented"]).enumerate()
        {
            let all: Vec<(f64, f64, f64)> = series
                .iter()
                .flat_map(|s| if k == 0 { s.1.clone() } else { s.2.clone() })
                .collect();
            let (xlo, xhi) = all
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
            let (xlo, xhi) = if xlo < xhi { pad(xlo, xhi, 0.08) } else { (-1.0, 1.0) };
            let (ylo, yhi) =
                all.iter().fold((0.0f64, 0.0f64), |(a, b), p| (a.min(p.1 - p.2), b.max(p.1 + p.2)));
            let e = if k == 0 { 0 } else { exponent_for(ylo.abs().max(yhi.abs())) };
            let scale = 10f64.powi(-e);
            let (ylo, yhi) = pad(ylo * scale, yhi * scale, 0.08);
            let (ylo, yhi) = if ylo < yhi { (ylo, yhi) } else { (-1.0, 1.0) };
            let mut chart = ChartBuilder::on(area)
                .margin(20)
                .x_label_area_size(60)
                .y_label_area_size(110)
                .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
            chart
                .configure_mesh()
                .x_desc("x (m), pile axis at x = 0")
                .y_desc(format!("{desc}{}", times_ten(e)))
                .label_style(font(18))
                .axis_desc_style(font(22))
                .x_label_formatter(&|v| tick(*v))
                .y_label_formatter(&|v| tick(*v))
                .light_line_style(RGBColor(238, 238, 238))
                .max_light_lines(2)
                .draw()?;
            for (j, s) in series.iter().enumerate() {
                let pts = if k == 0 { &s.1 } else { &s.2 };
                let colour = STATE_COLOURS[j % STATE_COLOURS.len()];
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        pts.iter().map(|p| (p.0, p.1 * scale)).collect::<Vec<_>>(),
                        colour.stroke_width(3),
                    )))?
                    .label(s.0.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                    });
                chart.draw_series(pts.iter().map(|p| {
                    PathElement::new(
                        vec![(p.0, (p.1 - p.2) * scale), (p.0, (p.1 + p.2) * scale)],
                        colour.stroke_width(2),
                    )
                }))?;
                chart.draw_series(
                    pts.iter().map(|p| Circle::new((p.0, p.1 * scale), 4, colour.filled())),
                )?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(font(18))
                .draw()?;
        }
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// Pile picture

/// The `q`-quantile (0 ≤ q ≤ 1) of finite values, by sorting (NaN if none).
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn pile(fig: &Figure, g: &GroupSummary, state_dir: &Path) -> Result<Vec<u8>> {
    let (snap, _meta) = read_state(state_dir)?;
    let stress = particle_stress(&snap).map_err(|source| ReportError::Analysis {
        what: format!("particle stress of {}", state_dir.display()),
        source,
    })?;
    let p = &snap.particles;
    let c = &snap.contacts;
    let pressure: Vec<f64> = (0..p.len()).map(|k| -0.5 * (stress.sxx[k] + stress.syy[k])).collect();
    let movable: Vec<usize> = (0..p.len()).filter(|&k| !p.fixed[k]).collect();
    let moving_pressure: Vec<f64> = movable.iter().map(|&k| pressure[k]).collect();
    let hi = quantile(&moving_pressure, PRESSURE_QUANTILE);
    let lo = moving_pressure.iter().copied().filter(|v| v.is_finite()).fold(0.0f64, f64::min);
    let scale =
        ColourScale::fit(ColourMap::Sequential, [lo, if hi.is_finite() { hi } else { 1.0 }]);

    // Extent: the movable particles, plus the floor below them.
    let mean_area = movable.iter().map(|&k| p.area[k]).sum::<f64>() / movable.len().max(1) as f64;
    let diameter = (4.0 * mean_area / std::f64::consts::PI).sqrt().max(f64::MIN_POSITIVE);
    let bounds = |rows: &mut dyn Iterator<Item = usize>| {
        rows.flat_map(|k| p.vertices(k).collect::<Vec<_>>())
            .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |b, v| {
                (b.0.min(v.x), b.1.max(v.x), b.2.min(v.y), b.3.max(v.y))
            })
    };
    let (mut xlo, mut xhi, _, mut yhi) = bounds(&mut movable.iter().copied());
    if xlo > xhi {
        (xlo, xhi, yhi) = (-1.0, 1.0, 1.0);
    }
    let (xlo, xhi) = (xlo - 2.0 * diameter, xhi + 2.0 * diameter);
    let near = |k: usize| p.x[k] >= xlo && p.x[k] <= xhi;
    let floor: Vec<usize> = (0..p.len()).filter(|&k| p.fixed[k] && near(k)).collect();
    let (_, _, floor_lo, _) = bounds(&mut floor.iter().copied());
    let ylo = if floor_lo.is_finite() { floor_lo } else { 0.0 } - diameter;
    let yhi = yhi + diameter;

    let title = format!(
        "Pile {} (group {}, {}), state {}: pressure p = −(σ_xx + σ_yy)/2 and force chains",
        g.used_jobs[0],
        g.group,
        protocol_words(g),
        state_dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    );
    let fn_max = c.fn_total.iter().copied().filter(|f| f.is_finite()).fold(0.0f64, f64::max);
    let centre_of = {
        let mut ids: Vec<(u32, usize)> = p.id.iter().copied().zip(0..).collect();
        ids.sort_unstable();
        move |id: u32| ids.binary_search_by_key(&id, |e| e.0).ok().map(|k| ids[k].1)
    };
    render(fig, |root| {
        let (main, bar) = root.split_horizontally(root.dim_in_pixel().0 - 190);
        let mut chart = map_chart(&main, &title, 28, 16, (xlo, xhi, ylo, yhi))?;
        let grey = RGBColor(150, 150, 150);
        let outline = |k: usize| p.vertices(k).map(|v| (v.x, v.y)).collect::<Vec<_>>();
        let colour = |k: usize| if p.fixed[k] { grey } else { scale.colour(pressure[k]) };
        let shown = || floor.iter().chain(&movable).copied();
        chart.draw_series(shown().map(|k| Polygon::new(outline(k), colour(k).filled())))?;
        // Edges in a darker shade of the fill, so that neighbours of equal pressure stay apart.
        chart.draw_series(shown().map(|k| {
            let RGBColor(r, g, b) = colour(k);
            let dark = RGBColor(r / 2, g / 2, b / 2);
            let mut ring = outline(k);
            ring.extend(ring.first().copied());
            PathElement::new(ring, dark.stroke_width(1))
        }))?;
        // Force chains: a quadrilateral from centre to centre whose width is ∝ F_n.
        let x_span = chart.x_range().end - chart.x_range().start;
        let pixels_per_m = f64::from(chart.plotting_area().dim_in_pixel().0.max(1)) / x_span;
        if fn_max > 0.0 {
            let chains = (0..c.len()).filter_map(|k| {
                let width = MAX_CHAIN_WIDTH * diameter * c.fn_total[k] / fn_max;
                if !width.is_finite() || width * pixels_per_m < MIN_CHAIN_PIXELS {
                    return None;
                }
                let (a, b) = (centre_of(c.i[k])?, centre_of(c.j[k])?);
                let (ax, ay, bx, by) = (p.x[a], p.y[a], p.x[b], p.y[b]);
                #[allow(clippy::disallowed_methods)] // arrow length in pixels, not physics
                let len = (bx - ax).hypot(by - ay);
                if !len.is_finite() || len <= 0.0 {
                    return None;
                }
                let (nx, ny) = (-(by - ay) / len * 0.5 * width, (bx - ax) / len * 0.5 * width);
                Some(Polygon::new(
                    vec![
                        (ax + nx, ay + ny),
                        (bx + nx, by + ny),
                        (bx - nx, by - ny),
                        (ax - nx, ay - ny),
                    ],
                    BLACK.filled(),
                ))
            });
            chart.draw_series(chains)?;
        }
        colour_bar(
            &bar,
            &scale,
            &format!("pressure p (N/m), top {:.0} % clamped", 100.0 * (1.0 - PRESSURE_QUANTILE)),
        )?;
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// μ_eff histograms

/// Friction coefficient μ from a job's resolved parameters (`material.friction` anywhere in
/// the JSON), if present.
fn friction_of(params_json: &str) -> Option<f64> {
    fn find(v: &serde_json::Value) -> Option<f64> {
        let obj = v.as_object()?;
        if let Some(mu) = obj.get("material").and_then(|m| m.get("friction")) {
            return mu.as_f64();
        }
        obj.values().find_map(find)
    }
    find(&serde_json::from_str(params_json).ok()?)
}

const STATE_COLOURS: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x8c, 0x56, 0x4b),
];

fn mu_eff(fig: &Figure, g: &GroupSummary, job_dirs: &[std::path::PathBuf]) -> Result<Vec<u8>> {
    // Pooled μ_eff of every used job, per state.
    let mut pooled: Vec<(String, Option<f64>, Vec<f64>)> = Vec::new();
    let mut mu = None;
    for s in &g.states {
        let mut values = Vec::new();
        for dir in job_dirs {
            let state_dir = dir.join(&s.state);
            if !state_dir.join(crate::store::CONTACTS_FILE).exists() {
                continue;
            }
            let (snap, meta) = read_state(&state_dir)?;
            mu = mu.or_else(|| friction_of(&meta.params_json));
            values.extend(snap.contacts.mu_eff.iter().copied().filter(|v| v.is_finite()));
        }
        pooled.push((s.state.clone(), s.gravity.mean, values));
    }
    let top = pooled.iter().flat_map(|p| p.2.iter().copied()).fold(0.0f64, f64::max);
    let top = mu.unwrap_or(0.0).max(top);
    let hi = ((top * 20.0).ceil() / 20.0).max(0.05);
    let width = hi / MU_EFF_BINS as f64;
    let densities: Vec<Vec<f64>> = pooled
        .iter()
        .map(|(_, _, v)| {
            let mut counts = vec![0usize; MU_EFF_BINS];
            for &x in v {
                counts[((x / width) as usize).min(MU_EFF_BINS - 1)] += 1;
            }
            let n = v.len().max(1) as f64;
            counts.into_iter().map(|c| c as f64 / (n * width)).collect()
        })
        .collect();
    let ymax = densities.iter().flatten().copied().fold(0.0f64, f64::max);
    // Headroom for the legend in the upper right corner.
    let ymax = if ymax > 0.0 { ymax * 1.35 } else { 1.0 };
    let title = format!(
        "Contact mobilisation μ_eff, group {} ({}), {} piles",
        g.group,
        protocol_words(g),
        g.jobs.used
    );
    render(fig, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, font(30))
            .margin(24)
            .x_label_area_size(70)
            .y_label_area_size(100)
            .build_cartesian_2d(0.0..hi, 0.0..ymax)?;
        chart
            .configure_mesh()
            .x_desc("μ_eff = |F_t| / F_n (dimensionless)")
            .y_desc("probability density")
            .label_style(font(20))
            .axis_desc_style(font(24))
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .light_line_style(RGBColor(238, 238, 238))
            .max_light_lines(2)
            .draw()?;
        for (k, ((state, gravity, values), density)) in pooled.iter().zip(&densities).enumerate() {
            let colour = STATE_COLOURS[k % STATE_COLOURS.len()];
            let mut step = vec![(0.0, 0.0)];
            for (b, &d) in density.iter().enumerate() {
                step.push((b as f64 * width, d));
                step.push(((b + 1) as f64 * width, d));
            }
            step.push((hi, 0.0));
            let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
            let label = format!(
                "{state}{}: {} contacts, mean {:.3}",
                gravity.map(|g| format!(" (g = {g:.3} m/s²)")).unwrap_or_default(),
                values.len(),
                mean
            );
            chart
                .draw_series(std::iter::once(PathElement::new(step, colour.stroke_width(3))))?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                });
        }
        if let Some(mu) = mu {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(mu, 0.0), (mu, ymax)],
                    BLACK.mix(0.6).stroke_width(2),
                )))?
                .label(format!("friction coefficient μ = {mu}"))
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.6).stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(20))
            .draw()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers() {
        assert_eq!(file_part("a b/c"), "a_b_c");
        assert_eq!(times_ten(-4), " ×10⁻⁴");
        assert_eq!(times_ten(0), "");
        assert_eq!(exponent_for(3.2e-4), -4);
        assert_eq!(exponent_for(250.0), 0);
        assert_eq!(tick(0.125), "0.125");
        assert_eq!(tick(-0.05000000000000001), "−0.05");
        assert_eq!(tick(-1e-17), "0");
        assert_eq!(tick(200.0), "200");
        assert_eq!(friction_of(r#"{"spec":{"material":{"friction":0.54}}}"#), Some(0.54));
        let at = |ix| ProfilePoint { ix, x: 0.0, value: 0.0, band: 0.0 };
        let pts = [at(0), at(1), at(3)];
        assert_eq!(runs(&pts).iter().map(|r| r.len()).collect::<Vec<_>>(), [2, 1]);
        let (x0, x1, y0, y1) = equal_aspect(0.0, 4.0, 0.0, 1.0, (200, 100));
        assert!(((x1 - x0) / (y1 - y0) - 2.0).abs() < 1e-12);
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 1.0), 3.0);
    }
}
