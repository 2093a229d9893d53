//! `<output>/report.md`: the summary table against the paper's reported values, one section per
//! group with its numbers and figures, and the definitions behind every number.
//!
//! # Verdicts
//!
//! Each comparison says `agrees`, `disagrees` or `undetermined` (with the reason), by these
//! rules (the tolerances are ours; the paper gives the values without error bars):
//!
//! | item | paper | agrees when |
//! |---|---|---|
//! | angle of repose (flank fit; the triangle is shown beside it) | about 28° (point source), 27° (line source) | \|mean − paper\| ≤ [`ANGLE_TOLERANCE_DEG`] |
//! | dip of −u_yy (Cundall) | point source: dip | dip test: 95 % interval of R below 1 |
//! | | line source: no dip | dip test: interval of R reaches 1 |
//! | point minus line (Cundall) | dip for point sources and none for line sources | 95 % interval of R_point − R_line below 0 |
//! | Cambou vs Cundall | within a few % | rel. RMS ≤ [`CAMBOU_MAX_REL_RMS`] |
//! | Liao vs Cundall | deviates by 30–40 % | rel. RMS in [`LIAO_REL_RMS_RANGE`] |
//! | piles built at different g | all stress components scale with g | max/min over groups of each peak stress / g ≤ 1 + [`SCALING_TOLERANCE`] |
//! | gravity changed after building | σ_yy scales with g, σ_xx does not | \|σ_yy ratio / g ratio − 1\| ≤ tol and \|σ_xx ratio / g ratio − 1\| > tol |
//!
//! Gravity comparisons only use states whose gravity differs by at least a factor
//! [`MIN_GRAVITY_RATIO`] (a 10 % change is too small to tell scaling from noise).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::dip::DipTest;
use super::figures::figure_plan;
use super::summary::{GroupSummary, ReduceSummary, Stat, StateSummary};
use super::{FieldMethod, Result};
use crate::protocol::params::ProtocolKind;
use crate::store::write_atomic;

/// File name of the report in the output directory.
pub const REPORT_FILE: &str = "report.md";

/// Largest accepted difference between our and the paper's angle of repose, degrees.
pub const ANGLE_TOLERANCE_DEG: f64 = 2.0;
/// Largest relative RMS difference of Cambou's bottom-row u_yy to Cundall's that counts as
/// "within a few percent".
pub const CAMBOU_MAX_REL_RMS: f64 = 0.10;
/// Range of Liao's relative RMS difference that counts as "deviating by 30–40 %" (the paper's
/// range widened by 10 points on each side).
pub const LIAO_REL_RMS_RANGE: (f64, f64) = (0.20, 0.50);
/// Relative tolerance for "scales with g".
pub const SCALING_TOLERANCE: f64 = 0.15;
/// Smallest gravity ratio between two states used to judge scaling with g.
pub const MIN_GRAVITY_RATIO: f64 = 1.5;

/// The paper's angles of repose, degrees.
const PAPER_ANGLE_POINT: f64 = 28.0;
const PAPER_ANGLE_LINE: f64 = 27.0;

/// A verdict of one comparison.
enum Verdict {
    Agrees(String),
    Disagrees(String),
    Undetermined(String),
}

impl Verdict {
    fn cell(&self) -> String {
        match self {
            Verdict::Agrees(why) => format!("**agrees** ({why})"),
            Verdict::Disagrees(why) => format!("**disagrees** ({why})"),
            Verdict::Undetermined(why) => format!("undetermined ({why})"),
        }
    }
}

/// One row of the comparison table.
struct Comparison {
    item: String,
    group: String,
    paper: String,
    ours: String,
    verdict: Verdict,
}

fn protocol_name(p: ProtocolKind) -> &'static str {
    match p {
        ProtocolKind::PointSource => "point source",
        ProtocolKind::LineSource => "line source",
    }
}

fn num(x: Option<f64>, digits: usize) -> String {
    x.map_or_else(|| "—".to_owned(), |v| format!("{v:.digits$}"))
}

fn stat(s: &Stat, digits: usize, unit: &str) -> String {
    match (s.mean, s.sd) {
        (None, _) => "—".to_owned(),
        (Some(m), Some(sd)) => format!("{m:.digits$} ± {sd:.digits$}{unit} (n = {})", s.n),
        (Some(m), None) => format!("{m:.digits$}{unit} (n = {})", s.n),
    }
}

fn percent(x: Option<f64>) -> String {
    x.map_or_else(|| "—".to_owned(), |v| format!("{:.1} %", 100.0 * v))
}

/// "R = 0.95 [0.90, 1.01], N piles" of a dip test.
fn test_text(t: &DipTest) -> String {
    match (t.ratio, t.ratio_lo, t.ratio_hi) {
        (None, _, _) => "—".to_owned(),
        (Some(r), Some(lo), Some(hi)) => {
            format!("R = {r:.3} [{lo:.3}, {hi:.3}], {} piles", t.replicas_with_centre)
        }
        (Some(r), _, _) => format!("R = {r:.3} (no interval: {} piles)", t.replicas_with_centre),
    }
}

/// Why a dip test has no verdict.
fn why_no_test(t: Option<&DipTest>) -> String {
    match t {
        None => "no eligible bottom-row box".into(),
        Some(t) if t.flank_x.is_empty() => "no eligible pair of flank boxes".into(),
        Some(t) if t.ratio.is_none() => "no centre box, or profile not positive".into(),
        Some(_) => format!(
            "fewer than {} piles in the centre box",
            crate::report::dip::MIN_VERDICT_REPLICAS
        ),
    }
}

/// The oriented strain profile's name: "−u_yy" or "u_yy".
fn strain_profile_name(sign: i32) -> &'static str {
    if sign < 0 {
        "−u_yy"
    } else {
        "u_yy"
    }
}

/// Cambou/Liao/… rel. RMS against Cundall in the first strain increment `s` of group `g`.
fn rel_rms(g: &GroupSummary, k: usize, m: FieldMethod) -> Option<f64> {
    g.strains[k].vs_cundall.iter().find(|a| a.method == m).and_then(|a| a.rel_rms)
}

fn comparisons(summary: &ReduceSummary) -> Vec<Comparison> {
    let mut out = Vec::new();
    for g in &summary.groups {
        let proto = protocol_name(g.protocol);
        if g.jobs.used == 0 {
            out.push(Comparison {
                item: "all items".into(),
                group: g.group.clone(),
                paper: "—".into(),
                ours: "no job of this group could be used".into(),
                verdict: Verdict::Undetermined("no data".into()),
            });
            continue;
        }
        // Angle of repose of the first (built) state.
        if let Some(s) = g.states.first() {
            let paper = match g.protocol {
                ProtocolKind::PointSource => PAPER_ANGLE_POINT,
                ProtocolKind::LineSource => PAPER_ANGLE_LINE,
            };
            let verdict = match s.angle_mean_deg.mean {
                None => Verdict::Undetermined("no angle measured".into()),
                Some(a) if (a - paper).abs() <= ANGLE_TOLERANCE_DEG => {
                    Verdict::Agrees(format!("within ±{ANGLE_TOLERANCE_DEG}°"))
                }
                Some(a) => {
                    Verdict::Disagrees(format!("off by {:+.1}°", a - paper).replace('-', "−"))
                }
            };
            out.push(Comparison {
                item: format!("angle of repose ({proto}), state {}", s.state),
                group: g.group.clone(),
                paper: format!("about {paper}°"),
                ours: format!(
                    "{} (flank fit; triangle {})",
                    stat(&s.angle_mean_deg, 1, "°"),
                    stat(&s.triangle_mean_deg, 1, "°")
                ),
                verdict,
            });
        }
        for (k, s) in g.strains.iter().enumerate() {
            let pair = format!("{} → {}", s.from_state, s.to_state);
            let cundall = s.dip_uyy.iter().find(|d| d.method == FieldMethod::Cundall);
            let (paper, want_dip) = match g.protocol {
                ProtocolKind::PointSource => ("dip below the apex", true),
                ProtocolKind::LineSource => ("no dip", false),
            };
            let test = cundall.and_then(|d| d.test.as_ref());
            let verdict = match (cundall, test.and_then(|t| t.dip)) {
                (None, _) => Verdict::Undetermined("no Cundall strain".into()),
                (Some(_), None) => Verdict::Undetermined(why_no_test(test)),
                (Some(_), Some(dip)) if dip == want_dip => Verdict::Agrees(
                    if dip { "dip: interval below 1" } else { "no dip: interval reaches 1" }.into(),
                ),
                (Some(_), Some(dip)) => Verdict::Disagrees(
                    if dip { "a dip: interval below 1" } else { "no dip: interval reaches 1" }
                        .into(),
                ),
            };
            out.push(Comparison {
                item: format!("dip of the bottom-row u_yy below the apex (Cundall), {pair}"),
                group: g.group.clone(),
                paper: format!("{paper} ({proto})"),
                ours: match (cundall, test) {
                    (Some(d), Some(t)) => {
                        format!("{} (folded {})", test_text(t), strain_profile_name(d.dip.sign))
                    }
                    _ => "—".into(),
                },
                verdict,
            });
            let cambou = rel_rms(g, k, FieldMethod::Cambou);
            out.push(Comparison {
                item: format!("Cambou vs Cundall, bottom-row u_yy, {pair}"),
                group: g.group.clone(),
                paper: "within a few %".into(),
                ours: format!("rel. RMS difference {}", percent(cambou)),
                verdict: match cambou {
                    None => Verdict::Undetermined("not computed".into()),
                    Some(r) if r <= CAMBOU_MAX_REL_RMS => {
                        Verdict::Agrees(format!("≤ {:.0} %", 100.0 * CAMBOU_MAX_REL_RMS))
                    }
                    Some(_) => Verdict::Disagrees(format!("> {:.0} %", 100.0 * CAMBOU_MAX_REL_RMS)),
                },
            });
            let liao = rel_rms(g, k, FieldMethod::Liao);
            let (lo, hi) = LIAO_REL_RMS_RANGE;
            out.push(Comparison {
                item: format!("Liao vs Cundall, bottom-row u_yy, {pair}"),
                group: g.group.clone(),
                paper: "deviates by 30–40 %".into(),
                ours: format!("rel. RMS difference {}", percent(liao)),
                verdict: match liao {
                    None => Verdict::Undetermined("not computed".into()),
                    Some(r) if (lo..=hi).contains(&r) => {
                        Verdict::Agrees(format!("in {:.0}–{:.0} %", 100.0 * lo, 100.0 * hi))
                    }
                    Some(_) => {
                        Verdict::Disagrees(format!("outside {:.0}–{:.0} %", 100.0 * lo, 100.0 * hi))
                    }
                },
            });
        }
        out.extend(gravity_change(g));
    }
    out.extend(point_minus_line(summary));
    out.extend(built_at_different_gravity(summary));
    out
}

/// The point-minus-line contrast of the Cundall dip ratio, per pair of groups and increment.
fn point_minus_line(summary: &ReduceSummary) -> Vec<Comparison> {
    summary
        .contrasts
        .iter()
        .filter(|c| c.method == FieldMethod::Cundall)
        .map(|c| {
            let k = &c.contrast;
            let ours = match (k.difference, k.lo, k.hi) {
                (Some(d), Some(lo), Some(hi)) => format!("D = {d:+.3} [{lo:+.3}, {hi:+.3}]"),
                (Some(d), _, _) => format!("D = {d:+.3} (no interval)"),
                _ => "—".into(),
            }
            .replace('-', "−");
            let verdict = match k.point_deeper {
                None => Verdict::Undetermined(format!(
                    "fewer than {} piles in a group",
                    crate::report::dip::MIN_VERDICT_REPLICAS
                )),
                Some(true) => Verdict::Agrees("interval below 0".into()),
                Some(false) => Verdict::Disagrees("interval reaches 0".into()),
            };
            Comparison {
                item: format!(
                    "dip ratio R point minus line (Cundall u_yy), {} → {}",
                    c.from_state,
                    c.to_state.as_deref().unwrap_or("")
                ),
                group: format!("{} − {}", c.point_group, c.line_group),
                paper: "dip for point sources, none for line sources".into(),
                ours,
                verdict,
            }
        })
        .collect()
}

/// Peak stress / g of a state: (−σ_xx, −σ_yy, |σ_xy|) / g.
fn peaks_over_g(s: &StateSummary) -> Option<[f64; 3]> {
    let g = s.gravity.mean?;
    Some([s.peaks.neg_sxx? / g, s.peaks.neg_syy? / g, s.peaks.abs_sxy? / g])
}

/// Within a group: states whose gravity was changed by a large factor after building.
fn gravity_change(g: &GroupSummary) -> Vec<Comparison> {
    let Some(pre) = g.states.first() else { return Vec::new() };
    let (Some(g0), Some(p0)) = (pre.gravity.mean, peaks_over_g(pre)) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for s in &g.states[1..] {
        let (Some(g1), Some(p1)) = (s.gravity.mean, peaks_over_g(s)) else { continue };
        let ratio = g1 / g0;
        if ratio.max(1.0 / ratio) < MIN_GRAVITY_RATIO {
            continue;
        }
        // (peak1/g1) / (peak0/g0) = (peak ratio) / (g ratio); 1 when the stress scales with g.
        let rel = |c: usize| p1[c] / p0[c];
        let (xx, yy) = (rel(0), rel(1));
        let yy_scales = (yy - 1.0).abs() <= SCALING_TOLERANCE;
        let xx_scales = (xx - 1.0).abs() <= SCALING_TOLERANCE;
        let verdict = match (yy_scales, xx_scales) {
            (true, false) => Verdict::Agrees("σ_yy scales, σ_xx does not".into()),
            (true, true) => Verdict::Disagrees("σ_xx scales with g too".into()),
            (false, _) => Verdict::Disagrees("σ_yy does not scale with g".into()),
        };
        out.push(Comparison {
            item: format!(
                "stress after changing g from {g0:.2} to {g1:.2} m/s² ({} → {})",
                pre.state, s.state
            ),
            group: g.group.clone(),
            paper: "σ_yy scales with g, σ_xx and σ_xy do not".into(),
            ours: format!(
                "(peak/g) ratio to {}: −σ_xx {xx:.2}, −σ_yy {yy:.2}, |σ_xy| {:.2}",
                pre.state,
                rel(2)
            ),
            verdict,
        });
    }
    out
}

/// Across groups of one protocol built at different gravity: peak stresses / g of the first
/// state.
fn built_at_different_gravity(summary: &ReduceSummary) -> Vec<Comparison> {
    let mut out = Vec::new();
    for protocol in [ProtocolKind::PointSource, ProtocolKind::LineSource] {
        let built: Vec<(&str, f64, [f64; 3])> = summary
            .groups
            .iter()
            .filter(|g| g.protocol == protocol)
            .filter_map(|g| {
                let s = g.states.first()?;
                Some((g.group.as_str(), s.gravity.mean?, peaks_over_g(s)?))
            })
            .collect();
        let (gmin, gmax) = built
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x.1), b.max(x.1)));
        if built.len() < 2 || gmax / gmin < MIN_GRAVITY_RATIO {
            continue;
        }
        let spread = |c: usize| {
            let (lo, hi) = built.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x.2[c]), b.max(x.2[c]))
            });
            hi / lo
        };
        let spreads = [spread(0), spread(1), spread(2)];
        let all = spreads.iter().all(|s| *s <= 1.0 + SCALING_TOLERANCE);
        out.push(Comparison {
            item: format!(
                "piles built at g = {gmin:.2} … {gmax:.2} m/s² ({})",
                protocol_name(protocol)
            ),
            group: built.iter().map(|b| b.0).collect::<Vec<_>>().join(", "),
            paper: "all stress components scale with g".into(),
            ours: format!(
                "max/min of peak/g over groups: −σ_xx {:.2}, −σ_yy {:.2}, |σ_xy| {:.2}",
                spreads[0], spreads[1], spreads[2]
            ),
            verdict: if all {
                Verdict::Agrees(format!("all within {:.0} %", 100.0 * SCALING_TOLERANCE))
            } else {
                Verdict::Disagrees(format!("not all within {:.0} %", 100.0 * SCALING_TOLERANCE))
            },
        });
    }
    out
}

/// Escapes `|` in a table cell.
fn cell(s: &str) -> String {
    s.replace('|', "\\|")
}

/// Writes `<output>/report.md` atomically from the summary and returns its path. Figures are
/// those of [`figure_plan`]; one not (yet) drawn is named with a note instead of an image.
pub fn write_report(output_dir: &Path, summary: &ReduceSummary) -> Result<PathBuf> {
    let mut md = String::new();
    let j = &summary.jobs;
    let _ = writeln!(md, "# Study report\n");
    let _ = writeln!(
        md,
        "Ensemble results of this study next to those of Roul, Schinner & Kassner (2011), \
         *Stress and strain under 2D sand piles*. Means are over the replicas (piles) of each \
         group; ± gives one standard deviation for per-pile quantities (angles, counts) and one \
         standard error of the mean for profiles and dips.\n"
    );
    let _ = writeln!(
        md,
        "Jobs: **{} used** of {} listed; {} missing ({} failed, {} unfinished, {} with \
         unreadable analysis tables). Missing jobs are left out of every mean, never counted as \
         zero.\n",
        j.used, j.listed, j.missing, j.failed, j.unfinished, j.unreadable
    );

    if let Some(a) = &summary.analysis {
        let _ = writeln!(
            md,
            "Analysis: RVE boxes of side {}·d, stride {}·L; floor contacts **{}** in Cambou and \
             Liao (`include_floor_contacts = {}`{}); derivative strain divided by {} \
             (`derivative_spacing = \"{}\"`, {} differences), shown beside the box-means \
             variant.\n",
            a.box_side_diameters,
            a.stride_fraction,
            if a.include_floor_contacts { "included" } else { "left out" },
            a.include_floor_contacts,
            if a.include_floor_contacts {
                ": a floor contact counts in the bottom-row box above its point, with the floor \
                 at rest"
            } else {
                ""
            },
            match a.derivative_spacing {
                crate::analysis::DerivativeSpacing::BoxCentres => "the box spacing h (SPEC §8)",
                crate::analysis::DerivativeSpacing::BoxMeans => "the box-mean position differences",
            },
            match a.derivative_spacing {
                crate::analysis::DerivativeSpacing::BoxCentres => "box_centres",
                crate::analysis::DerivativeSpacing::BoxMeans => "box_means",
            },
            match a.derivative_scheme {
                crate::analysis::DerivativeScheme::Forward => "forward",
                crate::analysis::DerivativeScheme::Central => "central",
            },
        );
    }
    let _ = writeln!(md, "## Comparison with the paper\n");
    let _ = writeln!(md, "| item | group | paper | this run | verdict |");
    let _ = writeln!(md, "|---|---|---|---|---|");
    for c in comparisons(summary) {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            cell(&c.item),
            cell(&c.group),
            cell(&c.paper),
            cell(&c.ours),
            cell(&c.verdict.cell())
        );
    }
    let _ = writeln!(md);

    let plan = figure_plan(summary);
    for g in &summary.groups {
        group_section(&mut md, output_dir, g, &plan);
    }
    rve_section(&mut md, output_dir, summary, &plan);
    notes(&mut md);

    let path = output_dir.join(REPORT_FILE);
    write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

fn group_section(
    md: &mut String,
    output_dir: &Path,
    g: &GroupSummary,
    plan: &[super::figures::Figure],
) {
    let _ = writeln!(md, "## Group `{}` ({})\n", g.group, protocol_name(g.protocol));
    let _ = writeln!(
        md,
        "{} of {} jobs used (eligible boxes rest on at least {} replica{} and have a mean solid \
         fraction of at least {}).",
        g.jobs.used,
        g.jobs.listed,
        g.min_replicas,
        if g.min_replicas == 1 { "" } else { "s" },
        g.min_solid_fraction
    );
    for p in &g.failed_jobs {
        let _ = writeln!(md, "- failed: `{}`: {}", p.job_id, p.reason);
    }
    for id in &g.unfinished_jobs {
        let _ = writeln!(md, "- not finished: `{id}`");
    }
    for p in &g.unreadable_jobs {
        let _ = writeln!(md, "- analysis tables unreadable: `{}`: {}", p.job_id, p.reason);
    }
    let _ = writeln!(md);

    if !g.states.is_empty() {
        let _ = writeln!(
            md,
            "| state | g (m/s²) | particles | angle left | angle right | angle mean | triangle | \
             −σ_yy dip test (bottom row) | peak −σ_xx (N/m) | peak −σ_yy (N/m) | peak \\|σ_xy\\| (N/m) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
        for s in &g.states {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                s.state,
                stat(&s.gravity, 2, ""),
                stat(&s.particles, 0, ""),
                stat(&s.angle_left_deg, 1, "°"),
                stat(&s.angle_right_deg, 1, "°"),
                stat(&s.angle_mean_deg, 1, "°"),
                stat(&s.triangle_mean_deg, 1, "°"),
                s.dip_test_syy.as_ref().map_or_else(|| "—".to_owned(), test_text),
                num(s.peaks.neg_sxx, 1),
                num(s.peaks.neg_syy, 1),
                num(s.peaks.abs_sxy, 1),
            );
        }
        let _ = writeln!(md);
    }
    for s in &g.strains {
        let _ = writeln!(md, "Strain {} → {}, bottom row:\n", s.from_state, s.to_state);
        let _ = writeln!(
            md,
            "| method | profile | at x = 0 | maximum (at x) | dip test R [95 %] | dip | \
             rel. RMS vs Cundall | max rel. vs Cundall | boxes compared |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
        for d in &s.dip_uyy {
            let a = s.vs_cundall.iter().find(|a| a.method == d.method);
            let sci = |x: Option<f64>| x.map_or_else(|| "—".to_owned(), |v| format!("{v:.3e}"));
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} ({} m) | {} | {} | {} | {} | {} |",
                d.method.label(),
                strain_profile_name(d.dip.sign),
                sci(d.dip.centre),
                sci(d.dip.max),
                num(d.dip.x_max, 3),
                d.test.as_ref().map_or_else(|| "—".to_owned(), test_text),
                d.test.as_ref().and_then(|t| t.dip).map_or("—", |b| if b { "yes" } else { "no" }),
                a.map_or("reference".to_owned(), |a| percent(a.rel_rms)),
                a.map_or("—".to_owned(), |a| percent(a.max_rel)),
                a.map_or("—".to_owned(), |a| a.boxes.to_string()),
            );
        }
        let _ = writeln!(md);
    }

    for f in plan.iter().filter(|f| figure_group(f) == g.group) {
        if output_dir.join(&f.file).is_file() {
            let name = f.file.rsplit('/').next().unwrap_or(&f.file);
            let _ = writeln!(md, "![{name}]({})\n", f.file);
            let _ = writeln!(md, "*{}* (`{}`)\n", f.caption, f.file);
        } else {
            let _ = writeln!(md, "Figure `{}` is not drawn yet (run `study reduce`).\n", f.file);
        }
    }
}

/// The RVE-size convergence section: per group, one row per box side.
fn rve_section(
    md: &mut String,
    output_dir: &Path,
    summary: &ReduceSummary,
    plan: &[super::figures::Figure],
) {
    if summary.rve.iter().all(|g| g.sides.is_empty()) {
        return;
    }
    let _ = writeln!(md, "## RVE-size convergence\n");
    let _ = writeln!(
        md,
        "The stored states re-analysed with boxes of side 8, 12 and 16 mean diameters (no \
         re-simulation; otherwise the study's analysis settings). Bottom row only: −σ_yy of the \
         first state and u_yy of the first increment (oriented as above, sign `s`), the dip \
         tests on them, and each method's relative RMS difference to Cundall. A conclusion that \
         changes along a row depends on the box size.\n"
    );
    for g in &summary.rve {
        if g.sides.is_empty() {
            continue;
        }
        let first = &g.sides[0];
        let _ = writeln!(
            md,
            "Group `{}`, state {}{}:\n",
            g.group,
            first.from_state,
            first
                .to_state
                .as_ref()
                .map_or(String::new(), |t| format!(", increment {} → {t}", first.from_state))
        );
        let methods: Vec<FieldMethod> = FieldMethod::STRAINS
            .into_iter()
            .filter(|m| *m != FieldMethod::Cundall)
            .filter(|m| g.sides.iter().any(|s| s.vs_cundall.iter().any(|a| a.method == *m)))
            .collect();
        let mut head =
            "| box side | piles | eligible boxes | −σ_yy at x = 0 (N/m) | σ_yy dip test | \
                        Cundall s·u_yy at x = 0 | Cundall dip test |"
                .to_owned();
        for m in &methods {
            let _ = write!(head, " {} vs Cundall |", m.label());
        }
        let _ = writeln!(md, "{head}");
        let _ = writeln!(md, "|{}", "---|".repeat(7 + methods.len()));
        for s in &g.sides {
            let centre = s.syy.iter().find(|p| p.ix == 0 && p.eligible);
            let cundall = s.uyy.iter().find(|p| p.method == FieldMethod::Cundall);
            let c_centre = cundall.and_then(|c| c.points.iter().find(|p| p.ix == 0 && p.eligible));
            let sign = cundall
                .map(|c| c.points.iter().filter(|p| p.eligible).map(|p| p.mean).sum::<f64>())
                .map_or(1.0, |v| if v >= 0.0 { 1.0 } else { -1.0 });
            let pm = |p: Option<&super::rve::ProfilePoint>, f: f64, sci: bool| {
                p.map_or_else(
                    || "—".to_owned(),
                    |p| {
                        let (v, e) = (f * p.mean, p.sem);
                        match (sci, e) {
                            (false, Some(e)) => format!("{v:.1} ± {e:.1}"),
                            (false, None) => format!("{v:.1}"),
                            (true, Some(e)) => format!("{v:.3e} ± {e:.1e}"),
                            (true, None) => format!("{v:.3e}"),
                        }
                    },
                )
            };
            let mut line = format!(
                "| {}·d | {} | {} | {} | {} | {} | {} |",
                s.side_diameters,
                s.jobs,
                s.syy.iter().filter(|p| p.eligible).count(),
                pm(centre, -1.0, false),
                s.syy_test.as_ref().map_or_else(|| "—".to_owned(), test_text),
                pm(c_centre, sign, true),
                cundall.and_then(|c| c.test.as_ref()).map_or_else(|| "—".to_owned(), test_text),
            );
            for m in &methods {
                let a = s.vs_cundall.iter().find(|a| a.method == *m);
                let _ = write!(line, " {} |", percent(a.and_then(|a| a.rel_rms)));
            }
            let _ = writeln!(md, "{line}");
        }
        let _ = writeln!(md);
        for f in plan.iter().filter(|f| {
            matches!(&f.kind, super::figures::FigureKind::RveProfiles { group } if *group == g.group)
        }) {
            if output_dir.join(&f.file).is_file() {
                let name = f.file.rsplit('/').next().unwrap_or(&f.file);
                let _ = writeln!(md, "![{name}]({})\n", f.file);
                let _ = writeln!(md, "*{}* (`{}`)\n", f.caption, f.file);
            }
        }
    }
}

fn figure_group(f: &super::figures::Figure) -> &str {
    use super::figures::FigureKind as K;
    match &f.kind {
        K::StrainProfile { group, .. }
        | K::StressMaps { group, .. }
        | K::Pile { group, .. }
        | K::MuEff { group }
        | K::FieldMaps { group, .. } => group,
        // Shown in the RVE-size section, not the group's.
        K::RveProfiles { .. } => "",
    }
}

fn notes(md: &mut String) {
    let _ = writeln!(md, "## Definitions\n");
    for line in [
        "Signs: the analysis stores stress with compression negative and strain with extension \
         positive; this report and the figures show −σ (compression positive). The sign of u_yy \
         follows the direction of the gravity change (a reduction unloads the pile, which \
         expands: u_yy > 0); strain profiles are shown oriented so that they are positive on \
         balance, as −u_yy (compression positive) or u_yy (extension positive), and the column \
         or axis says which. The paper plots −u_yy; a dip concerns the magnitude either way.",
        "Ensemble mean of a box: over the replicas with a finite value there (a flagged strain \
         box has no value and does not count); s.e.m. = sd/√n with the sample sd, undefined for n < 2. \
         Eligible boxes rest on at least ⌈N/2⌉ of the N used replicas and have at least the \
         minimum mean solid fraction named in each group section, in the state that defines the \
         box (the state itself for stress, the start state of a strain increment); this leaves \
         out the noisy boxes at the toe and the free surface. Maxima, dips, method comparisons \
         and the figures use \
         eligible boxes only.",
        "Dip test on the oriented bottom-row profile of u_yy or σ_yy: each pile's profile is \
         folded about x = 0 (flank k = mean of the boxes at ±k, over the eligible pairs), and \
         R = mean centre / largest mean folded flank. The 95 % interval is a basic (reflected) \
         bootstrap over the piles, 2000 resamples, the largest flank re-picked in each; a dip \
         when the interval lies below 1. Point minus line: D = R_point − R_line, both groups \
         resampled in each round; the paper's contrast holds when D's interval lies below 0. \
         The \"maximum (at x)\" columns are the ensemble profile's unfolded maximum.",
        "Relative RMS difference to Cundall: √(Σ(u_yy^m − u_yy^Cundall)² / Σ(u_yy^Cundall)²) over \
         the eligible bottom-row boxes both methods have; max rel. = max|difference| / \
         max|u_yy^Cundall|.",
        "Angle of repose: per pile the mean of the left and right flank angles fitted to the \
         surface (between 10 % and 80 % of the height), then mean ± sd over piles; the verdict \
         compares this flank fit with the paper. Triangle: per pile the mean of the apex height \
         over the distance from the apex to each flank's foot (where the surface comes down to \
         one particle layer), the other reading of the paper's \"base angles\".",
    ] {
        let _ = writeln!(md, "- {line}");
    }
    let _ = writeln!(
        md,
        "- Tolerances of the verdicts: angle ±{ANGLE_TOLERANCE_DEG}°; Cambou ≤ {:.0} %; Liao \
         {:.0}–{:.0} %; scaling with g within {:.0} %, judged only between states whose gravity \
         differs by a factor ≥ {MIN_GRAVITY_RATIO}.",
        100.0 * CAMBOU_MAX_REL_RMS,
        100.0 * LIAO_REL_RMS_RANGE.0,
        100.0 * LIAO_REL_RMS_RANGE.1,
        100.0 * SCALING_TOLERANCE
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::summary::{Dip, JobCounts, StressPeaks};

    fn state(name: &str, g: f64, sxx: f64, syy: f64, sxy: f64) -> StateSummary {
        StateSummary {
            state: name.into(),
            gravity: Stat { mean: Some(g), sd: None, n: 1 },
            particles: Stat::default(),
            angle_left_deg: Stat::default(),
            angle_right_deg: Stat::default(),
            angle_mean_deg: Stat::default(),
            triangle_mean_deg: Stat::default(),
            dip_syy: Dip::default(),
            dip_test_syy: None,
            peaks: StressPeaks { neg_sxx: Some(sxx), neg_syy: Some(syy), abs_sxy: Some(sxy) },
        }
    }

    fn group(name: &str, states: Vec<StateSummary>) -> GroupSummary {
        GroupSummary {
            group: name.into(),
            protocol: ProtocolKind::PointSource,
            jobs: JobCounts { listed: 1, used: 1, ..JobCounts::default() },
            used_jobs: vec![format!("{name}-0")],
            failed_jobs: vec![],
            unfinished_jobs: vec![],
            unreadable_jobs: vec![],
            min_replicas: 1,
            min_solid_fraction: 0.3,
            states,
            strains: vec![],
        }
    }

    fn verdicts(summary: &ReduceSummary, what: &str) -> Vec<String> {
        comparisons(summary)
            .into_iter()
            .filter(|c| c.item.contains(what))
            .map(|c| c.verdict.cell())
            .collect()
    }

    #[test]
    fn gravity_scaling_verdicts() {
        // Built at three gravities, every peak ∝ g: agrees.
        let built = |name, g: f64| group(name, vec![state("pre", g, 50.0 * g, 100.0 * g, 9.0 * g)]);
        let summary = ReduceSummary {
            format: 1,
            jobs: JobCounts::default(),
            analysis: None,
            contrasts: vec![],
            rve: vec![],
            groups: vec![
                built("g5", 5.0),
                built("g20", 20.0),
                group(
                    "changed",
                    vec![
                        state("pre", 10.0, 500.0, 1000.0, 90.0),
                        // σ_yy ∝ g, σ_xx barely moves: the paper's observation.
                        state("to_g5", 5.0, 400.0, 500.0, 60.0),
                        state("to_g20", 20.0, 700.0, 2000.0, 120.0),
                        // A 10 % change is not judged.
                        state("post", 9.0, 490.0, 900.0, 85.0),
                    ],
                ),
            ],
        };
        let built = verdicts(&summary, "piles built at g");
        assert_eq!(built.len(), 1);
        // The "changed" group's pre state (g = 10, same peak/g) is among the built ones.
        assert!(built[0].starts_with("**agrees**"), "{built:?}");
        let changed = verdicts(&summary, "after changing g");
        assert_eq!(changed.len(), 2, "{changed:?}");
        assert!(changed.iter().all(|v| v.starts_with("**agrees**")), "{changed:?}");

        // σ_xx scaling as well contradicts the paper.
        let mut s = summary.clone();
        s.groups[2].states[1] = state("to_g5", 5.0, 250.0, 500.0, 45.0);
        let changed = verdicts(&s, "to 5.00");
        assert!(changed[0].starts_with("**disagrees**"), "{changed:?}");
    }
}
