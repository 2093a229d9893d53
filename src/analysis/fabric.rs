//! Per-box contact fabric and mobilisation, and the principal axes of symmetric 2×2 tensors:
//! the fields that explain a dip under a pile (issue 13).
//!
//! # Fabric tensor (Satake 1982; Rothenburg & Bathurst 1989)
//!
//! Over the contacts c of a box (those with at least one movable particle whose contact point
//! lies in the box; a floor contact, whose point lies on or below the floor top, counts in the
//! bottom-row box above its point, as in the strain methods):
//!
//! ```text
//! F = (1/N_c) Σ_c n^c ⊗ n^c,    tr F = 1,
//! ```
//!
//! with n^c the unit contact normal (its sign drops out). With eigenvalues F₁ ≥ F₂ the
//! **anisotropy** is a = 2(F₁ − F₂): the coefficient of the Rothenburg–Bathurst contact-normal
//! density E(θ) = (1/2π)[1 + a cos 2(θ − θ_a)], whose second moment is F₁ − F₂ = a/2. An
//! isotropic fabric gives a = 0; all normals along one direction give a = 2 (the largest
//! value). θ_a, the direction of F₁, is the **fabric direction**.
//!
//! # Mobilisation
//!
//! The box mean of the contacts' μ_eff = |F_t| / F_n,elastic (the state's `mu_eff` column;
//! contacts with a non-finite value are skipped).
//!
//! # Principal axes
//!
//! For a symmetric tensor [[a, b], [b, d]] the eigenvalues are (a + d)/2 ± √(((a − d)/2)² + b²)
//! and the eigenvector of the larger one makes the angle φ = ½ atan2(2b, a − d) with the +x
//! axis. Angles are given in degrees in (−90°, 90°]. The box stress is first symmetrised,
//! b = (σ_xy + σ_yx)/2. With compression negative the **major principal stress** (the most
//! compressive) is the smaller eigenvalue, at φ + 90°; its **tilt from the vertical** is that
//! angle minus 90°, wrapped into (−90°, 90°]: 0 for a vertical major axis, positive when the
//! axis is turned counter-clockwise (its top leaning to −x).

use crate::analysis::grid::Binning;
use crate::analysis::{check_columns, AnalysisError, GridSpec, IdIndex, NamedState};
use crate::math::{vec2, Vec2};

/// Eigenvalues (λ₁ ≥ λ₂) of [[a, b], [b, d]] and the angle of λ₁'s axis in degrees,
/// (−90°, 90°] from +x; the angle is 0 for an isotropic tensor.
pub fn principal(a: f64, b: f64, d: f64) -> (f64, f64, f64) {
    let mean = 0.5 * (a + d);
    let radius = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let phi = if radius == 0.0 { 0.0 } else { 0.5 * crate::math::atan2(2.0 * b, a - d) };
    (mean + radius, mean - radius, wrap_deg(phi.to_degrees()))
}

/// An axis angle in degrees wrapped into (−90°, 90°].
pub fn wrap_deg(angle: f64) -> f64 {
    let mut t = angle % 180.0;
    if t > 90.0 {
        t -= 180.0;
    } else if t <= -90.0 {
        t += 180.0;
    }
    t
}

/// Tilt from the vertical, degrees in (−90°, 90°], of the major (most compressive) principal
/// axis of a box stress (compression negative; σ_xy, σ_yx averaged).
pub fn major_stress_tilt(sxx: f64, sxy: f64, syx: f64, syy: f64) -> f64 {
    let (_, _, phi) = principal(sxx, 0.5 * (sxy + syx), syy);
    // The major axis is the smaller eigenvalue's: φ + 90°; its tilt from the vertical is φ.
    wrap_deg(phi)
}

/// (a, θ_a in degrees) of a fabric tensor: a = 2(F₁ − F₂), θ_a the direction of F₁.
pub fn fabric_anisotropy(fxx: f64, fxy: f64, fyy: f64) -> (f64, f64) {
    let (f1, f2, phi) = principal(fxx, fxy, fyy);
    (2.0 * (f1 - f2), phi)
}

/// Fabric and mobilisation of every box that holds a movable particle, in box order (iy, ix).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FabricTable {
    pub ix: Vec<i32>,
    pub iy: Vec<i32>,
    /// Contacts in the box.
    pub n_contacts: Vec<u32>,
    /// F_xx, F_xy, F_yy (dimensionless); NaN without contacts.
    pub fxx: Vec<f64>,
    pub fxy: Vec<f64>,
    pub fyy: Vec<f64>,
    /// Mean μ_eff of the box's contacts; NaN without a finite value.
    pub mu_eff: Vec<f64>,
}

/// The fabric table of one state on `grid` (module documentation).
pub fn box_fabric(named: NamedState<'_>, grid: &GridSpec) -> Result<FabricTable, AnalysisError> {
    grid.validate()?;
    check_columns(named)?;
    let s = named.state;
    let (p, c) = (&s.particles, &s.contacts);
    let index = IdIndex::new(&p.id, named.name)?;
    if c.nx.len() != c.len() || c.ny.len() != c.len() || c.mu_eff.len() != c.len() {
        return Err(AnalysisError::MalformedState {
            state: named.name.to_owned(),
            reason: "contact normal or mu_eff column of unequal length".to_owned(),
        });
    }
    let points: Vec<Option<Vec2>> = (0..c.len())
        .map(|k| {
            let (i, j) = (index.row(c.i[k])?, index.row(c.j[k])?);
            if p.fixed[i] && p.fixed[j] {
                return None;
            }
            let floor = p.fixed[i] || p.fixed[j];
            let y = if floor { c.sy[k].max(grid.floor_top) } else { c.sy[k] };
            Some(vec2(c.sx[k], y))
        })
        .collect();
    let binning = Binning::particles(grid, p).with_contacts(grid, &points);
    let mut t = FabricTable::default();
    for (slot, &b) in binning.boxes.iter().enumerate() {
        let members = binning.contacts_in(slot);
        let mut f = [0.0; 3];
        let (mut mu, mut n_mu) = (0.0, 0usize);
        for &k in members {
            let n = vec2(c.nx[k], c.ny[k]);
            let n = n / n.norm();
            f[0] += n.x * n.x;
            f[1] += n.x * n.y;
            f[2] += n.y * n.y;
            if c.mu_eff[k].is_finite() {
                mu += c.mu_eff[k];
                n_mu += 1;
            }
        }
        let inv = if members.is_empty() { f64::NAN } else { 1.0 / members.len() as f64 };
        t.ix.push(b.ix);
        t.iy.push(b.iy);
        t.n_contacts.push(members.len() as u32);
        t.fxx.push(f[0] * inv);
        t.fxy.push(f[1] * inv);
        t.fyy.push(f[2] * inv);
        t.mu_eff.push(if n_mu == 0 { f64::NAN } else { mu / n_mu as f64 });
    }
    Ok(t)
}

#[cfg(test)]
#[allow(clippy::disallowed_methods)] // test geometry only
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn principal_axes_of_a_tensor_with_known_eigenvectors() {
        // R(30°) diag(3, 1) R(30°)ᵀ: eigenvalues 3, 1, λ₁ along 30°.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let (a, b, d) = (3.0 * c * c + s * s, 2.0 * c * s, 3.0 * s * s + c * c);
        let (l1, l2, phi) = principal(a, b, d);
        assert!(close(l1, 3.0) && close(l2, 1.0) && close(phi, 30.0), "{l1} {l2} {phi}");
        // Along −60° (= 120°): wrapped into (−90°, 90°].
        let (c, s) = ((-60f64).to_radians().cos(), (-60f64).to_radians().sin());
        let (_, _, phi) = principal(2.0 * c * c, 2.0 * c * s, 2.0 * s * s);
        assert!(close(phi, -60.0), "{phi}");
        assert_eq!(principal(1.0, 0.0, 1.0), (1.0, 1.0, 0.0));
        assert!(close(principal(0.0, 0.0, 1.0).2, 90.0));
        assert_eq!(wrap_deg(-90.0), 90.0);
        assert_eq!(wrap_deg(135.0), -45.0);
    }

    #[test]
    fn major_stress_of_a_pile_interior_is_vertical_and_tilts_with_shear() {
        // Compression negative, vertical stress the larger in magnitude: tilt 0.
        assert!(close(major_stress_tilt(-1.0, 0.0, 0.0, -3.0), 0.0));
        // Pure shear-rotated: σ = R(θ) diag(−1, −3) R(θ)ᵀ has its major (−3) axis at 90° + θ,
        // a tilt of θ.
        let t = 20f64.to_radians();
        let (c, s) = (t.cos(), t.sin());
        let sxx = -c * c - 3.0 * s * s;
        let syy = -s * s - 3.0 * c * c;
        let sxy = (-1.0 + 3.0) * c * s;
        assert!(close(major_stress_tilt(sxx, sxy, sxy, syy), 20.0));
        // The antisymmetric part does not matter.
        assert!(close(major_stress_tilt(sxx, sxy + 0.5, sxy - 0.5, syy), 20.0));
    }

    #[test]
    fn fabric_anisotropy_extremes() {
        // All normals along 45°: F = [[½, ½], [½, ½]], a = 2, θ_a = 45°.
        let (a, th) = fabric_anisotropy(0.5, 0.5, 0.5);
        assert!(close(a, 2.0) && close(th, 45.0));
        // Four normals at 0°, 45°, 90°, 135°: isotropic, a = 0.
        let ns = [0.0f64, 45.0, 90.0, 135.0].map(|d| (d.to_radians().cos(), d.to_radians().sin()));
        let f = ns.iter().fold([0.0; 3], |f, (x, y)| [f[0] + x * x, f[1] + x * y, f[2] + y * y]);
        let (a, _) = fabric_anisotropy(f[0] / 4.0, f[1] / 4.0, f[2] / 4.0);
        assert!(a.abs() < 1e-12);
        // Rothenburg–Bathurst density 1 + a₀ cos 2θ sampled finely: a recovered.
        let a0 = 0.4;
        let m = 3600;
        let (mut fxx, mut fxy, mut fyy, mut w) = (0.0, 0.0, 0.0, 0.0);
        for k in 0..m {
            let th = std::f64::consts::TAU * (k as f64 + 0.5) / m as f64;
            let e = 1.0 + a0 * (2.0 * th).cos();
            fxx += e * th.cos() * th.cos();
            fxy += e * th.cos() * th.sin();
            fyy += e * th.sin() * th.sin();
            w += e;
        }
        let (a, th) = fabric_anisotropy(fxx / w, fxy / w, fyy / w);
        assert!((a - a0).abs() < 1e-9 && th.abs() < 1e-9, "{a} {th}");
    }
}
