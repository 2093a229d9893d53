//! Area, centroid and polar moment of a polygon by closed-form (Green's theorem) formulas.

use crate::math::{cross, Vec2};

/// Geometric mass properties of a polygon, per unit areal density.
///
/// Multiply by the areal density ρ (kg/m²) to get mass m = ρ·`area` and moment of inertia
/// I = ρ·`polar_moment`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProperties {
    /// Signed area in m² (positive for counter-clockwise vertices).
    pub area: f64,
    /// Centroid (centre of mass of a uniform lamina) in the polygon's own frame, m.
    pub centroid: Vec2,
    /// Polar second moment of area ∫ r² dA about the centroid, m⁴ (positive for
    /// counter-clockwise vertices).
    pub polar_moment: f64,
}

/// Area, centroid and polar moment ∫ r² dA (about the centroid) of a simple polygon.
///
/// Formulas (edges pᵢ → pᵢ₊₁, cᵢ = pᵢ × pᵢ₊₁): A = ½ Σ cᵢ, centroid = Σ (pᵢ + pᵢ₊₁) cᵢ / (6A),
/// J_O = (1/12) Σ cᵢ (|pᵢ|² + pᵢ·pᵢ₊₁ + |pᵢ₊₁|²), and J = J_O − A |centroid|² (parallel axis).
/// All sums are taken relative to the mean vertex, so that a small polygon far from the origin
/// (a particle in world coordinates) loses no digits to cancellation, and the parallel-axis
/// shift is small.
///
/// Vertices must be in order (counter-clockwise gives positive area and moment; clockwise gives
/// both negative and the same centroid). A degenerate polygon (fewer than three vertices or
/// zero area) returns area 0, polar moment 0 and the mean vertex as centroid, never NaN.
pub fn mass_properties_polygon(v: &[Vec2]) -> MassProperties {
    let n = v.len();
    if n == 0 {
        return MassProperties { area: 0.0, centroid: Vec2::zeros(), polar_moment: 0.0 };
    }
    let mean = v.iter().fold(Vec2::zeros(), |s, p| s + p) / n as f64;

    let mut area2 = 0.0; // twice the signed area
    let mut first = Vec2::zeros(); // Σ (p + q) c
    let mut second = 0.0; // Σ c (|p|² + p·q + |q|²)
    let mut p = v[n - 1] - mean;
    for w in v {
        let q = w - mean;
        let c = cross(p, q);
        area2 += c;
        first += (p + q) * c;
        second += c * (p.norm_squared() + p.dot(&q) + q.norm_squared());
        p = q;
    }
    if area2 == 0.0 || !area2.is_finite() {
        return MassProperties { area: 0.0, centroid: mean, polar_moment: 0.0 };
    }
    let area = 0.5 * area2;
    let offset = first / (3.0 * area2);
    let polar_moment = second / 12.0 - area * offset.norm_squared();
    MassProperties { area, centroid: mean + offset, polar_moment }
}
