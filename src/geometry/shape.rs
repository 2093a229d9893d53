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
//! and the trigonometric functions are the portable ones of [`crate::math`], so the same seed
//! gives the same bits on every machine and with every C library.

use std::f64::consts::{PI, TAU};

use super::mass::mass_properties_polygon;
use super::MAX_VERTICES;
use crate::math::{sin_cos, vec2, Vec2};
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
