//! Angle of repose from the surface profile (SPEC §5).

use serde::{Deserialize, Serialize};

use crate::model::snapshot::ParticleTable;

/// Base angles of the two flanks and their mean, in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AngleOfRepose {
    pub left_deg: f64,
    pub right_deg: f64,
    pub mean_deg: f64,
}

/// Measures the angle of repose of the pile of movable particles in `p` resting on a floor at
/// `floor_top` (m). The surface profile is the highest vertex in each column of width
/// `column` (m); straight lines are fitted (least squares) to the left and the right flank,
/// using only surface points between 10 % and 80 % of the pile height (the top 20 % and the
/// bottom 10 % are excluded): each flank runs outwards from the outermost column above 80 %
/// over contiguous columns down to 10 %. NaN for a flank with fewer than three points.
pub fn angle_of_repose(p: &ParticleTable, floor_top: f64, column: f64) -> AngleOfRepose {
    let mut columns: std::collections::BTreeMap<i64, f64> = Default::default();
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
    let Some((_, &height)) =
        columns.iter().max_by(|a, b| a.1.partial_cmp(b.1).unwrap_or(std::cmp::Ordering::Equal))
    else {
        return AngleOfRepose { left_deg: f64::NAN, right_deg: f64::NAN, mean_deg: f64::NAN };
    };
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
    // the runout layer are left out too).
    let high: Vec<i64> =
        columns.iter().filter(|(_, h)| **h >= 0.8 * height).map(|(c, _)| *c).collect();
    let (first_high, last_high) = (high[0], high[high.len() - 1]);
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
    let (left, right) = (flank(first_high, -1), flank(last_high, 1));
    let (l, r) = (fit(left), fit(right));
    AngleOfRepose { left_deg: l, right_deg: r, mean_deg: 0.5 * (l + r) }
}

#[cfg(test)]
mod tests {
    use super::*;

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
