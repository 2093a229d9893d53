//! How the figures are drawn: plotters on a bitmap, fonts, ticks, colours, charts, and one
//! drawing function per kind of figure over what [`super::data`] prepared.

use std::error::Error;
use std::sync::Once;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::data::{runs, FieldMaps, MuEff, Pile, RveSeries, StrainProfile, StressMaps};
use super::{protocol_words, strain_label, Figure};
use super::{MAX_CHAIN_WIDTH, MIN_CHAIN_PIXELS, PRESSURE_QUANTILE};
use crate::report::colour::{ColourMap, ColourScale};
use crate::report::rve::RveGroup;
use crate::report::summary::GroupSummary;
use crate::report::tables::FieldRow;
use crate::report::{FieldMethod, ReportError, Result};

/// The font family every figure uses (DejaVu Sans, bundled, registered on first use).
const FONT: &str = "sans-serif";

type DrawResult<T = ()> = std::result::Result<T, Box<dyn Error + Send + Sync>>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

static FONT_ONCE: Once = Once::new();

/// Registers the bundled DejaVu Sans as the `sans-serif` family (once per process).
pub(super) fn register_font() {
    FONT_ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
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

/// The chart of a bottom-row profile on `area`: x across the pile, `y_desc` up, light grid
/// lines; `sizes` are the margin, the x label area's height and the font sizes of the tick
/// labels and axis descriptions.
fn profile_chart<'a, 'b>(
    area: &'a Area<'b>,
    caption: Option<&str>,
    (margin, x_labels, label_size, desc_size): (u32, u32, u32, u32),
    (xlo, xhi, ylo, yhi): (f64, f64, f64, f64),
    y_desc: &str,
) -> DrawResult<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let mut builder = ChartBuilder::on(area);
    if let Some(caption) = caption {
        builder.caption(caption, font(30));
    }
    let mut chart = builder
        .margin(margin)
        .x_label_area_size(x_labels)
        .y_label_area_size(110)
        .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
    chart
        .configure_mesh()
        .x_desc("x (m), pile axis at x = 0")
        .y_desc(y_desc)
        .label_style(font(label_size))
        .axis_desc_style(font(desc_size))
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .light_line_style(RGBColor(238, 238, 238))
        .max_light_lines(2)
        .draw()?;
    Ok(chart)
}

pub(super) fn strain_profile(
    fig: &Figure,
    g: &GroupSummary,
    from: &str,
    to: &str,
    d: &StrainProfile,
) -> Result<Vec<u8>> {
    let (sign, series, half) = (d.sign, &d.series, d.half);
    let all = series.iter().flat_map(|(_, p)| p.iter());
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
        let y_desc = format!("{label}{}", times_ten(e));
        let area = (xlo, xhi, ylo, yhi);
        let mut chart = profile_chart(root, Some(&title), (24, 70, 20, 24), area, &y_desc)?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(xlo, 0.0), (xhi, 0.0)],
            BLACK.mix(0.5).stroke_width(1),
        )))?;
        for (m, pts) in series {
            let colour = method_colour(*m);
            for run in runs(pts) {
                let mut poly: Vec<(f64, f64)> =
                    run.iter().map(|p| (p.x, (p.value + p.band) * scale)).collect();
                poly.extend(run.iter().rev().map(|p| (p.x, (p.value - p.band) * scale)));
                chart
                    .draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.18).filled())))?;
            }
        }
        for (m, pts) in series {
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

pub(super) fn stress_maps(
    fig: &Figure,
    g: &GroupSummary,
    state: &str,
    d: &StressMaps<'_>,
) -> Result<Vec<u8>> {
    let (panels, stride, (xlo, xhi, ylo, yhi)) = (&d.panels, d.stride, d.region);
    let title = format!(
        "Box stress, state {state}, group {} ({}), mean of {} piles; −σ shown (compression \
         positive)",
        g.group,
        protocol_words(g),
        g.jobs.used
    );
    render(fig, |root| {
        let body = root.margin(14, 0, 0, 0).titled(&title, font(30))?;
        for (area, (name, map, boxes)) in body.split_evenly((3, 1)).iter().zip(panels) {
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

pub(super) fn field_maps(
    fig: &Figure,
    g: &GroupSummary,
    state: &str,
    d: &FieldMaps<'_>,
) -> Result<Vec<u8>> {
    let (tilt, mu, aniso, angle) = (&d.tilt, &d.mu, &d.aniso, &d.angle);
    let (stride, (xlo, xhi, ylo, yhi), a_max) = (d.stride, d.region, d.a_max);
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

pub(super) fn rve_profiles(fig: &Figure, r: &RveGroup, series: &[RveSeries]) -> Result<Vec<u8>> {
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
            let y_desc = format!("{desc}{}", times_ten(e));
            let sizes = (20, 60, 18, 22);
            let mut chart = profile_chart(area, None, sizes, (xlo, xhi, ylo, yhi), &y_desc)?;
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

pub(super) fn pile(fig: &Figure, g: &GroupSummary, d: &Pile) -> Result<Vec<u8>> {
    let (p, c) = (&d.snap.particles, &d.snap.contacts);
    let (pressure, movable, floor, scale) = (&d.pressure, &d.movable, &d.floor, &d.scale);
    let (diameter, fn_max, (xlo, xhi, ylo, yhi)) = (d.diameter, d.fn_max, d.region);
    let centre_of = |id: u32| d.centre_of(id);
    let title = format!(
        "Pile {} (group {}, {}), state {}: pressure p = −(σ_xx + σ_yy)/2 and force chains",
        g.used_jobs[0],
        g.group,
        protocol_words(g),
        d.state
    );
    render(fig, |root| {
        let (main, bar) = root.split_horizontally(root.dim_in_pixel().0 - 190);
        let mut chart = map_chart(&main, &title, 28, 16, (xlo, xhi, ylo, yhi))?;
        let grey = RGBColor(150, 150, 150);
        let outline = |k: usize| p.vertices(k).map(|v| (v.x, v.y)).collect::<Vec<_>>();
        let colour = |k: usize| if p.fixed[k] { grey } else { scale.colour(pressure[k]) };
        let shown = || floor.iter().chain(movable).copied();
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
            scale,
            &format!("pressure p (N/m), top {:.0} % clamped", 100.0 * (1.0 - PRESSURE_QUANTILE)),
        )?;
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// μ_eff histograms

const STATE_COLOURS: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x8c, 0x56, 0x4b),
];

pub(super) fn mu_eff(fig: &Figure, g: &GroupSummary, d: &MuEff) -> Result<Vec<u8>> {
    let (pooled, densities) = (&d.pooled, &d.densities);
    let (mu, hi, width, ymax) = (d.mu, d.hi, d.width, d.ymax);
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
        for (k, ((state, gravity, values), density)) in pooled.iter().zip(densities).enumerate() {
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
        assert_eq!(times_ten(-4), " ×10⁻⁴");
        assert_eq!(times_ten(0), "");
        assert_eq!(exponent_for(3.2e-4), -4);
        assert_eq!(exponent_for(250.0), 0);
        assert_eq!(tick(0.125), "0.125");
        assert_eq!(tick(-0.05000000000000001), "−0.05");
        assert_eq!(tick(-1e-17), "0");
        assert_eq!(tick(200.0), "200");
        let (x0, x1, y0, y1) = equal_aspect(0.0, 4.0, 0.0, 1.0, (200, 100));
        assert!(((x1 - x0) / (y1 - y0) - 2.0).abs() < 1e-12);
    }
}
