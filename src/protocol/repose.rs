//! Angle of repose from the surface profile (SPEC §5), read two ways: the slope of each flank
//! (a straight-line fit) and the base angles of the pile's triangle (apex height over the
//! horizontal distance from the apex to where that flank meets the floor).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::model::snapshot::ParticleTable;

/// Angles of the two flanks and their means, in degrees, and the triangle they are read from.
/// NaN where a measure is undefined (no pile, a flank too short to fit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AngleOfRepose {
    /// Flank fit: slope of the straight line fitted to each flank.
    pub left_deg: f64,
    pub right_deg: f64,
    pub mean_deg: f64,
    /// Triangle: atan(apex height / distance from the apex to the flank's foot).
    pub triangle_left_deg: f64,
    pub triangle_right_deg: f64,
    pub triangle_mean_deg: f64,
    /// Apex height above the floor top, m.
    pub apex_height: f64,
    /// Base of the triangle (foot to foot), m.
    pub base_width: f64,
}

impl AngleOfRepose {
    /// Every measure undefined.
    pub const UNDEFINED: AngleOfRepose = AngleOfRepose {
        left_deg: f64::NAN,
        right_deg: f64::NAN,
        mean_deg: f64::NAN,
        triangle_left_deg: f64::NAN,
        triangle_right_deg: f64::NAN,
        triangle_mean_deg: f64::NAN,
        apex_height: f64::NAN,
        base_width: f64::NAN,
    };
}

/// Measures the angle of repose of the pile of movable particles in `p` resting on a floor at
/// `floor_top` (m). The surface profile is the highest vertex in each column of width
/// `column` (m; the job passes the mean diameter d).
///
/// Flank fit: straight lines are fitted (least squares) to the left and the right flank, using
/// only surface points between 10 % and 80 % of the pile height (the top 20 % and the bottom
/// 10 % are excluded): each flank runs outwards from the outermost column above 80 % over
/// contiguous columns down to 10 %. NaN for a flank with fewer than three points.
///
/// Triangle: the apex height H is the highest column's surface above the floor top; the apex
/// abscissa is the middle of the top, halfway between the outermost columns within one column
/// width (one particle layer) of H, so that a flat or rounded top does not tilt the triangle.
/// Each flank's foot is where the surface meets the floor: walking outwards from the highest
/// column over contiguous columns, the outer edge of the last column whose surface is at least
/// one column width (one particle layer) above the floor top. The base angle of a flank is
/// atan(H / |x_apex − x_foot|). A runout layer one particle thick and stray particles beside
/// the pile do not extend the base.
///
/// Every measure is NaN when no movable vertex lies above the floor top (no pile).
pub fn angle_of_repose(p: &ParticleTable, floor_top: f64, column: f64) -> AngleOfRepose {
    let mut columns: BTreeMap<i64, f64> = Default::default();
    for k in 0..p.len() {
        if p.fixed[k] {
            continue;
        }
        for v in p.vertices(k) {
            let c = (v.x / column).floor() as i64;
            let h = columns.entry(c).or_insert(f64::MIN);
            *h = h.max(v.y - floor_top);
        }
    }
    // The highest column (the leftmost of equals); no pile unless it is above the floor top.
    let Some((apex, height)) =
        columns.iter().fold(None, |best: Option<(i64, f64)>, (&c, &h)| match best {
            Some((_, b)) if b >= h => best,
            _ => Some((c, h)),
        })
    else {
        return AngleOfRepose::UNDEFINED;
    };
    if height.is_nan() || height <= 0.0 {
        return AngleOfRepose::UNDEFINED;
    }
    let (left, right) = flank_fit(&columns, height, column);
    let (tl, tr, base) = triangle(&columns, apex, height, column);
    AngleOfRepose {
        left_deg: left,
        right_deg: right,
        mean_deg: 0.5 * (left + right),
        triangle_left_deg: tl,
        triangle_right_deg: tr,
        triangle_mean_deg: 0.5 * (tl + tr),
        apex_height: height,
        base_width: base,
    }
}

/// Flank-fit angles (left, right) in degrees of the surface `columns` of a pile `height` high.
fn flank_fit(columns: &BTreeMap<i64, f64>, height: f64, column: f64) -> (f64, f64) {
    let band = |h: f64| h >= 0.1 * height && h <= 0.8 * height;
    let fit = |points: Vec<(f64, f64)>| -> f64 {
        if points.len() < 3 {
            return f64::NAN;
        }
        let n = points.len() as f64;
        let (mx, my) = points.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
        let (sxy, sxx) = points
            .iter()
            .fold((0.0, 0.0), |(a, b), p| (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx).powi(2)));
        crate::math::atan((sxy / sxx).abs()).to_degrees()
    };
    // Each flank starts at the outermost column reaching 80 % of the height (so the top 20 %,
    // including a flat or cratered top, is left out) and runs outwards over contiguous columns
    // until the surface drops below 10 % of the height (stray particles beside the pile and
    // the runout layer are left out too). The highest column always reaches 80 % of a positive
    // height, so `high` is never empty here.
    let mut high = columns.iter().filter(|(_, h)| **h >= 0.8 * height).map(|(c, _)| *c);
    let Some(first_high) = high.next() else { return (f64::NAN, f64::NAN) };
    let last_high = high.next_back().unwrap_or(first_high);
    let flank = |start: i64, step: i64| -> Vec<(f64, f64)> {
        let mut points = Vec::new();
        let mut c = start + step;
        while let Some(&h) = columns.get(&c) {
            if h < 0.1 * height {
                break;
            }
            if band(h) {
                points.push(((c as f64 + 0.5) * column, h));
            }
            c += step;
        }
        points
    };
    (fit(flank(first_high, -1)), fit(flank(last_high, 1)))
}

/// Triangle base angles (left, right) in degrees and the base width in m, for the apex at
/// column `apex`, `height` above the floor top (see [`angle_of_repose`]).
fn triangle(columns: &BTreeMap<i64, f64>, apex: i64, height: f64, column: f64) -> (f64, f64, f64) {
    let layer = column;
    // The last column, going from the apex in direction `step`, still a layer above the floor.
    let foot = |step: i64| -> i64 {
        let mut c = apex;
        while columns.get(&(c + step)).is_some_and(|&h| h >= layer) {
            c += step;
        }
        c
    };
    let (left_end, right_end) = (foot(-1), foot(1));
    let top = columns.range(left_end..=right_end).filter(|(_, h)| **h >= height - layer);
    let (first, last) = top.fold((apex, apex), |(a, b), (&c, _)| (a.min(c), b.max(c)));
    let x_apex = 0.5 * (first + last + 1) as f64 * column;
    let (x_left, x_right) = (left_end as f64 * column, (right_end + 1) as f64 * column);
    let angle = |run: f64| crate::math::atan(height / run).to_degrees();
    (angle(x_apex - x_left), angle(x_right - x_apex), x_right - x_left)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Appends a movable triangle with base [x0, x1] on y = 0 and its top vertex at (xt, h).
    fn push_triangle(p: &mut ParticleTable, x0: f64, x1: f64, xt: f64, h: f64) {
        p.id.push(p.id.len() as u32);
        p.fixed.push(false);
        for (vx, vy) in [(x0, 0.0), (x1, 0.0), (xt, h)] {
            p.vertices_x.push(vx);
            p.vertices_y.push(vy);
        }
        p.vertex_offsets.push(p.vertices_x.len() as u32);
    }

    /// A "pile" of columns of width `w` whose top vertex at the column centre x has height
    /// `profile(x)` (columns with a height ≤ 0 are left empty).
    fn columns_pile(
        w: f64,
        cols: std::ops::Range<i32>,
        profile: impl Fn(f64) -> f64,
    ) -> ParticleTable {
        let mut p = ParticleTable { vertex_offsets: vec![0], ..Default::default() };
        for col in cols {
            let x = (col as f64 + 0.5) * w;
            let h = profile(x);
            if h > 0.0 {
                push_triangle(&mut p, x - w / 2.0, x + w / 2.0, x, h);
            }
        }
        p
    }

    /// Issue 14: a pile whose every movable vertex lies below the floor top has no surface
    /// column reaching 80 % of its (negative) height; that indexed an empty list and panicked.
    #[test]
    fn a_pile_below_the_floor_top_has_an_undefined_angle_instead_of_a_panic() {
        let p = columns_pile(0.01, -5..5, |_| 0.02);
        let a = angle_of_repose(&p, 0.05, 0.01);
        for x in [a.left_deg, a.right_deg, a.mean_deg, a.triangle_mean_deg, a.apex_height] {
            assert!(x.is_nan(), "{a:?}");
        }
        // No movable particle at all: undefined too.
        let empty = ParticleTable { vertex_offsets: vec![0], ..Default::default() };
        assert!(angle_of_repose(&empty, 0.0, 0.01).mean_deg.is_nan());
    }

    /// The triangle of a 30° staircase heap: apex height over the distance to the last column
    /// a layer high, whatever a one-layer runout and a stray particle beside the pile do.
    #[test]
    fn the_triangle_base_angle_runs_from_the_apex_to_the_foot() {
        let (w, slope) = (0.01, crate::math::tan(30f64.to_radians()));
        let mut p = columns_pile(w, -40..40, |x| (0.4 - x.abs()) * slope);
        // A runout layer half a column high out to |x| = 0.5 m on both sides.
        for col in (-50..-40).chain(40..50) {
            let x = (col as f64 + 0.5) * w;
            push_triangle(&mut p, x - w / 2.0, x + w / 2.0, x, 0.5 * w);
        }
        push_triangle(&mut p, 0.6, 0.61, 0.605, 0.05);
        let a = angle_of_repose(&p, 0.0, w);
        // The highest columns (centres ±0.005 m) are 0.395·tan 30° high, and the top (within w
        // of that) is symmetric about x = 0; the last columns at least w high have centres
        // ±0.375 m (0.4 − 0.375 = 0.025 ≥ w/tan 30° > 0.015), so the feet are at ±0.38 m.
        let h = 0.395 * slope;
        assert!((a.apex_height - h).abs() < 1e-12, "{a:?}");
        assert!((a.base_width - 0.76).abs() < 1e-9, "{a:?}");
        let expected = crate::math::atan(h / 0.38).to_degrees();
        assert!((a.triangle_left_deg - expected).abs() < 1e-9, "{a:?}");
        assert!((a.triangle_right_deg - expected).abs() < 1e-9, "{a:?}");
        assert!((a.triangle_mean_deg - 30.0).abs() < 1.5, "{a:?}");
        // The flank fit ignores the runout too.
        assert!((a.mean_deg - 30.0).abs() < 0.5, "{a:?}");
    }

    /// A flat-topped mound (the incomplete line-source heap): 32° flanks, a top 0.2 m wide.
    /// The flank fit sees the flanks, the triangle sees a low, wide pile.
    #[test]
    fn a_flat_topped_mound_has_steep_flanks_and_a_shallow_triangle() {
        let (w, slope) = (0.01, crate::math::tan(32f64.to_radians()));
        let top = 0.1;
        let p = columns_pile(w, -40..40, |x| ((0.3 - x.abs()) * slope).min(0.2 * slope));
        let a = angle_of_repose(&p, 0.0, w);
        assert!((a.mean_deg - 32.0).abs() < 0.5, "{a:?}");
        // Apex: the middle of the flat top, x = 0; feet at ±0.28 m (the last columns at least w
        // high have centres ±0.275 m: 0.025·tan 32° ≥ w > 0.015·tan 32°). The top holds the
        // apex height over more than its flat part, never the whole base.
        let h = top * 2.0 * slope;
        let expected = crate::math::atan(h / 0.28).to_degrees();
        assert!((a.triangle_left_deg - expected).abs() < 1e-9, "{a:?}");
        assert!((a.triangle_right_deg - expected).abs() < 1e-9, "{a:?}");
        assert!(a.triangle_mean_deg < 25.0, "{a:?}");
    }

    /// A pile of unit squares stacked into a staircase with a known slope.
    #[test]
    fn a_staircase_heap_gives_its_slope() {
        let mut p = ParticleTable { vertex_offsets: vec![0], ..Default::default() };
        let slope = crate::math::tan(30f64.to_radians());
        let w = 0.01;
        for col in -40i32..40 {
            let x = (col as f64 + 0.5) * w;
            let h = (0.4 - x.abs()) * slope;
            if h <= 0.0 {
                continue;
            }
            p.id.push(p.id.len() as u32);
            p.fixed.push(false);
            for (vx, vy) in [(x - w / 2.0, 0.0), (x + w / 2.0, 0.0), (x, h)] {
                p.vertices_x.push(vx);
                p.vertices_y.push(vy);
            }
            p.vertex_offsets.push(p.vertices_x.len() as u32);
        }
        // A crater at the apex (columns near x = 0 lowered to 75 %) must not bend the flanks.
        let peak = 0.4 * slope;
        for k in 0..p.len() {
            for v in p.vertex_offsets[k] as usize..p.vertex_offsets[k + 1] as usize {
                if p.vertices_x[v].abs() < 0.03 && p.vertices_y[v] > 0.76 * peak {
                    p.vertices_y[v] = 0.75 * peak;
                }
            }
        }
        // A stray particle lying beside the pile must not flatten the right flank.
        p.id.push(p.id.len() as u32);
        p.fixed.push(false);
        for (vx, vy) in [(0.6, 0.0), (0.61, 0.0), (0.605, 0.05)] {
            p.vertices_x.push(vx);
            p.vertices_y.push(vy);
        }
        p.vertex_offsets.push(p.vertices_x.len() as u32);
        let a = angle_of_repose(&p, 0.0, w);
        assert!((a.left_deg - 30.0).abs() < 0.5, "{a:?}");
        assert!((a.right_deg - 30.0).abs() < 0.5, "{a:?}");
    }
}
