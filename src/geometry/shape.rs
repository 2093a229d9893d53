//! Random particle shapes (SPEC §1) and their bounding radius.
//!
//! A particle is a convex polygon with n corners on an ellipse whose full axes a (along x) and
//! b (along y) are drawn independently. Corner k sits at the ellipse's parametric angle
//! φ_k = φ0 + 2πk/n + ξ_k, i.e. at (a/2·cos φ_k, b/2·sin φ_k). Because the jitter obeys
//! |ξ_k| < π/n, consecutive angles strictly increase and span less than 2π, so the corners are
//! in counter-clockwise order on a strictly convex curve: the polygon is convex, counter-clockwise
//! and has no two coincident corners.
//!
//! Determinism: the random numbers are drawn in one fixed order (see [`random_ellipse_polygon`]),
//! and the trigonometric functions are evaluated by `sin_cos` below, written with plain IEEE
//! additions and multiplications, so the same seed gives the same bits on every machine and
//! with every C library.

use std::f64::consts::{PI, TAU};

use super::mass::mass_properties_polygon;
use super::MAX_VERTICES;
use crate::math::{vec2, Vec2};
use crate::model::params::ShapeParams;
use crate::model::rng::SimRng;

/// A random polygon as constructed on its ellipse, before it is moved to its centroid.
#[derive(Debug, Clone, PartialEq)]
pub struct EllipsePolygon {
    /// Full axis lengths (a along x, b along y) of the circumscribing ellipse, m.
    pub axes: Vec2,
    /// Counter-clockwise corners, each on the ellipse (x/(a/2))² + (y/(b/2))² = 1 centred at the
    /// origin, m. The polygon's centroid is near, but not at, the origin.
    pub vertices: Vec<Vec2>,
}

/// Checks that shape parameters describe convex, non-degenerate polygons the engine can hold.
///
/// Requirements: 3 ≤ `min_corners` ≤ `max_corners` ≤ [`MAX_VERTICES`]; `mean_diameter` > 0 and
/// finite; 0 ≤ `polydispersity` < 1 (so every axis is positive); 0 ≤ `corner_jitter` < 1 (so
/// corner angles strictly increase, which keeps the polygon convex and its corners distinct).
pub fn validate_shape_params(shape: &ShapeParams) -> Result<(), String> {
    let ShapeParams { mean_diameter, polydispersity, min_corners, max_corners, corner_jitter } =
        *shape;
    if !(3 <= min_corners && min_corners <= max_corners && max_corners as usize <= MAX_VERTICES) {
        return Err(format!(
            "corner counts {min_corners}..={max_corners} must satisfy 3 ≤ min ≤ max ≤ {MAX_VERTICES}"
        ));
    }
    if !(mean_diameter > 0.0 && mean_diameter.is_finite()) {
        return Err(format!("mean diameter {mean_diameter} m must be positive and finite"));
    }
    if !(0.0..1.0).contains(&polydispersity) {
        return Err(format!("polydispersity {polydispersity} must lie in [0, 1)"));
    }
    if !(0.0..1.0).contains(&corner_jitter) {
        return Err(format!("corner jitter {corner_jitter} must lie in [0, 1)"));
    }
    Ok(())
}

/// Draws one random convex polygon on its ellipse (SPEC §1), not yet centred.
///
/// Random numbers are drawn in this order, and this order is part of the reproducibility
/// contract (changing it changes every pile):
///
/// 1. n = `rng.integer_in(min_corners, max_corners)`;
/// 2. full axis a (along x) = `rng.uniform_in((1−p)·d, (1+p)·d)`;
/// 3. full axis b (along y), drawn the same way;
/// 4. φ0 = `rng.uniform_in(0, 2π)`;
/// 5. for k = 0, 1, …, n−1 in turn: ξ_k = `rng.uniform_in(−j·π/n, j·π/n)`,
///
/// with d = `mean_diameter`, p = `polydispersity`, j = `corner_jitter`. This consumes n + 4
/// 64-bit words of the generator (the unbiased corner-count draw needs a second word with
/// probability below 1e-18). Corner k is (a/2·cos φ_k, b/2·sin φ_k) with
/// φ_k = φ0 + 2πk/n + ξ_k; a and b are full axis lengths, so a/2 and b/2 are semi-axes.
///
/// # Panics
/// If [`validate_shape_params`] rejects `shape`.
pub fn random_ellipse_polygon(rng: &mut SimRng, shape: &ShapeParams) -> EllipsePolygon {
    if let Err(e) = validate_shape_params(shape) {
        panic!("invalid shape parameters: {e}");
    }
    let n = rng.integer_in(shape.min_corners, shape.max_corners) as usize;
    let lo = (1.0 - shape.polydispersity) * shape.mean_diameter;
    let hi = (1.0 + shape.polydispersity) * shape.mean_diameter;
    let a = rng.uniform_in(lo, hi);
    let b = rng.uniform_in(lo, hi);
    let phi0 = rng.uniform_in(0.0, TAU);
    let step = TAU / n as f64;
    let jitter = shape.corner_jitter * PI / n as f64;
    let vertices = (0..n)
        .map(|k| {
            let xi = rng.uniform_in(-jitter, jitter);
            let (sin, cos) = sin_cos(phi0 + step * k as f64 + xi);
            vec2(0.5 * a * cos, 0.5 * b * sin)
        })
        .collect();
    EllipsePolygon { axes: vec2(a, b), vertices }
}

/// Draws one random particle shape (SPEC §1) in its local body frame.
///
/// Returns counter-clockwise convex vertices (m) translated so that the polygon's centroid is
/// the origin; the ellipse's axes are along x and y. This is [`random_ellipse_polygon`] (which
/// documents the order of random draws) followed by a shift by the centroid.
///
/// # Panics
/// If [`validate_shape_params`] rejects `shape`.
pub fn random_polygon(rng: &mut SimRng, shape: &ShapeParams) -> Vec<Vec2> {
    let raw = random_ellipse_polygon(rng, shape);
    let c = mass_properties_polygon(&raw.vertices).centroid;
    raw.vertices.iter().map(|v| v - c).collect()
}

/// Largest distance of a vertex from the origin of the polygon's frame, m.
///
/// For body-frame vertices (origin at the centroid) this is the radius of the bounding circle
/// about the centre of mass used by the broad phase. Returns 0 for an empty slice.
pub fn bounding_radius(v: &[Vec2]) -> f64 {
    v.iter().map(|p| p.norm_squared()).fold(0.0, f64::max).sqrt()
}

/// (sin x, cos x) from additions and multiplications only, so that the result is bit-identical
/// on every IEEE-754 machine (the platform `sin`/`cos` may differ in the last bit between C
/// libraries). Accurate to about one unit in the last place for |x| up to a few hundred; used
/// here for angles in [0, 5π).
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    // π/2 split into a 33-bit head (so q·head is exact for |q| < 2²⁰) and a tail (fdlibm's
    // pio2_1 and pio2_1t).
    const PIO2_HI: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
    const PIO2_LO: f64 = f64::from_bits(0x3DD0_B461_1A62_6331);
    const TWO_OVER_PI: f64 = 2.0 / PI;

    let q = (x * TWO_OVER_PI).round();
    let r = (x - q * PIO2_HI) - q * PIO2_LO; // |r| ≤ π/4 (plus a rounding)
    let (s, c) = sin_cos_reduced(r);
    // x = r + q·π/2: rotate (sin r, cos r) by q quarter turns.
    match (q as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// Taylor series of sin and cos on |r| ≤ π/4, truncated where the next term is below 1e-19.
fn sin_cos_reduced(r: f64) -> (f64, f64) {
    // 1/k! for k = 2..=18; every k! up to 18! is exact in f64, so each constant is rounded once.
    const F2: f64 = 2.0;
    const F3: f64 = F2 * 3.0;
    const F4: f64 = F3 * 4.0;
    const F5: f64 = F4 * 5.0;
    const F6: f64 = F5 * 6.0;
    const F7: f64 = F6 * 7.0;
    const F8: f64 = F7 * 8.0;
    const F9: f64 = F8 * 9.0;
    const F10: f64 = F9 * 10.0;
    const F11: f64 = F10 * 11.0;
    const F12: f64 = F11 * 12.0;
    const F13: f64 = F12 * 13.0;
    const F14: f64 = F13 * 14.0;
    const F15: f64 = F14 * 15.0;
    const F16: f64 = F15 * 16.0;
    const F17: f64 = F16 * 17.0;
    const F18: f64 = F17 * 18.0;

    let z = r * r;
    let sin_tail = -1.0 / F3
        + z * (1.0 / F5
            + z * (-1.0 / F7
                + z * (1.0 / F9
                    + z * (-1.0 / F11 + z * (1.0 / F13 + z * (-1.0 / F15 + z * (1.0 / F17)))))));
    let cos_tail = -1.0 / F2
        + z * (1.0 / F4
            + z * (-1.0 / F6
                + z * (1.0 / F8
                    + z * (-1.0 / F10
                        + z * (1.0 / F12
                            + z * (-1.0 / F14 + z * (1.0 / F16 + z * (-1.0 / F18))))))));
    (r + r * z * sin_tail, 1.0 + z * cos_tail)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn portable_sin_cos_matches_the_platform_to_a_few_ulp() {
        let mut worst: f64 = 0.0;
        for k in 0..20_000 {
            let x = 5.0 * PI * k as f64 / 20_000.0 + 1e-7 * (k % 7) as f64;
            let (s, c) = sin_cos(x);
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
        }
        assert!(worst < 4.0 * f64::EPSILON, "worst deviation {worst:e}");
    }
}
