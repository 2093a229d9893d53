//! Particle stress and RVE box stress (SPEC §7).
//!
//! Particle stress, per unit depth, in N/m:
//!
//! ```text
//! σ^p_ab = (1/A_p) Σ_c r^c_a f^c_b,   r^c = s^c − x_p,
//! ```
//!
//! summed over the contacts c of p, with f^c the force **on p** (for contact (i, j) that is
//! (fx, fy) on j and −(fx, fy) on i) and A_p the particle's area. Tension is positive and
//! **compression negative**; plots that show −σ must say so. σ is not symmetrised: `sxy` is
//! Σ r_x f_y / A and `syx` is Σ r_y f_x / A, so the antisymmetric part (zero in equilibrium,
//! without contact couples) stays visible.
//!
//! Box stress is the area-weighted mean over the movable particles whose centres of mass lie in
//! the box, divided by the **box** area (so voids count as unstressed area):
//!
//! ```text
//! σ_box = (1/A_box) Σ_{p ∈ box, movable} A_p σ^p = (1/L²) Σ_{p ∈ box} Σ_c r^c ⊗ f^c.
//! ```
//!
//! Sum rule (virial): summing A_p σ^p over all particles, each contact (i, j) contributes
//! (s − x_j) ⊗ f + (s − x_i) ⊗ (−f) = −l ⊗ f with the centre-to-centre branch vector
//! l = x_j − x_i, so Σ_p A_p σ^p = −Σ_c l^c ⊗ f^c when both particles of every contact are in the
//! table. (Repulsive forces point along l, so the right side is negative: compression.)
//!
//! The contact sums Σ_c r^c ⊗ f^c are made once per state, by [`particle_stress`]; box stress on
//! any grid ([`box_stress_with`]) sums those same values, so a state's particle stress and its
//! box stresses on several grids cost one pass over its contacts.

use crate::analysis::grid::Binning;
use crate::analysis::{check_columns, AnalysisError, GridSpec, IdIndex, NamedState};
use crate::math::vec2;
use crate::model::snapshot::StateSnapshot;

/// Stress of every particle in N/m, aligned with the particle rows of the state (fixed particles
/// included). Compression negative.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParticleStress {
    /// (1/A_p) Σ_c r_x f_x.
    pub sxx: Vec<f64>,
    /// (1/A_p) Σ_c r_x f_y.
    pub sxy: Vec<f64>,
    /// (1/A_p) Σ_c r_y f_x.
    pub syx: Vec<f64>,
    /// (1/A_p) Σ_c r_y f_y.
    pub syy: Vec<f64>,
    /// Σ_c r^c ⊗ f^c = A_p σ^p per particle row as [xx, xy, yx, yy], unrounded by the division:
    /// what box stress sums.
    moments: Vec<[f64; 4]>,
}

/// Box stresses of one or more states: the in-memory form of `boxes.parquet`, one entry per box
/// in every column, rows ordered by (state, iy, ix).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BoxTable {
    /// Name of the state the row belongs to.
    pub state: Vec<String>,
    /// Box column (0 on the pile axis) and row (0 on the floor).
    pub ix: Vec<i32>,
    pub iy: Vec<i32>,
    /// Box bounds [x0, x1) × [y0, y1) in m.
    pub x0: Vec<f64>,
    pub y0: Vec<f64>,
    pub x1: Vec<f64>,
    pub y1: Vec<f64>,
    /// Box centre in m.
    pub xc: Vec<f64>,
    pub yc: Vec<f64>,
    /// Number of movable particles whose centre of mass lies in the box (≥ 1).
    pub n_particles: Vec<u32>,
    /// Σ A_p / L² over those particles (boxes cut by the free surface have small values).
    pub solid_fraction: Vec<f64>,
    /// Box stress (1/L²) Σ_p A_p σ^p in N/m, compression negative; components as in
    /// [`ParticleStress`].
    pub sxx: Vec<f64>,
    pub sxy: Vec<f64>,
    pub syx: Vec<f64>,
    pub syy: Vec<f64>,
}

impl BoxTable {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.ix.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.ix.is_empty()
    }

    /// Appends the rows of `other` (e.g. to store several states in one file).
    pub fn append(&mut self, other: BoxTable) {
        self.state.extend(other.state);
        self.ix.extend(other.ix);
        self.iy.extend(other.iy);
        self.x0.extend(other.x0);
        self.y0.extend(other.y0);
        self.x1.extend(other.x1);
        self.y1.extend(other.y1);
        self.xc.extend(other.xc);
        self.yc.extend(other.yc);
        self.n_particles.extend(other.n_particles);
        self.solid_fraction.extend(other.solid_fraction);
        self.sxx.extend(other.sxx);
        self.sxy.extend(other.sxy);
        self.syx.extend(other.syx);
        self.syy.extend(other.syy);
    }
}

/// Σ_c r^c ⊗ f^c of every particle row, as [xx, xy, yx, yy] (first index branch, second force),
/// summed in contact-row order. A contact end whose id is not in the table is skipped.
fn contact_moments(state: &StateSnapshot, index: &IdIndex) -> Vec<[f64; 4]> {
    let p = &state.particles;
    let c = &state.contacts;
    let mut m = vec![[0.0; 4]; p.len()];
    for k in 0..c.len() {
        let s = vec2(c.sx[k], c.sy[k]);
        let f = vec2(c.fx[k], c.fy[k]);
        for (id, f) in [(c.i[k], -f), (c.j[k], f)] {
            if let Some(row) = index.row(id) {
                let r = s - p.centre(row);
                let acc = &mut m[row];
                acc[0] += r.x * f.x;
                acc[1] += r.x * f.y;
                acc[2] += r.y * f.x;
                acc[3] += r.y * f.y;
            }
        }
    }
    m
}

/// Stress of every particle of a state (formula in the module documentation).
///
/// Errors: duplicate particle ids, columns of unequal length.
pub fn particle_stress(state: &StateSnapshot) -> Result<ParticleStress, AnalysisError> {
    particle_stress_of(NamedState { name: "", state })
}

/// [`particle_stress`] of a named state (errors name it).
pub fn particle_stress_of(named: NamedState<'_>) -> Result<ParticleStress, AnalysisError> {
    check_columns(named)?;
    let state = named.state;
    let index = IdIndex::new(&state.particles.id, named.name)?;
    let moments = contact_moments(state, &index);
    let mut out = ParticleStress::default();
    for (m, &a) in moments.iter().zip(&state.particles.area) {
        out.sxx.push(m[0] / a);
        out.sxy.push(m[1] / a);
        out.syx.push(m[2] / a);
        out.syy.push(m[3] / a);
    }
    out.moments = moments;
    Ok(out)
}

/// Stress, particle count and solid fraction of every box of `grid` that holds at least one
/// movable particle, rows in (iy, ix) order. Fixed (floor) particles are in no box, but their
/// contacts with movable particles count in those particles' stresses.
///
/// Errors: an invalid grid, duplicate particle ids, columns of unequal length.
pub fn box_stress(named: NamedState<'_>, grid: &GridSpec) -> Result<BoxTable, AnalysisError> {
    grid.validate()?;
    box_stress_with(named, grid, &particle_stress_of(named)?)
}

/// [`box_stress`] from the state's particle stress `stress` ([`particle_stress_of`] of the
/// same state), without going over the contacts again.
///
/// Errors: an invalid grid, columns of unequal length, or `stress` of another state (another
/// particle count).
pub fn box_stress_with(
    named: NamedState<'_>,
    grid: &GridSpec,
    stress: &ParticleStress,
) -> Result<BoxTable, AnalysisError> {
    grid.validate()?;
    check_columns(named)?;
    let state = named.state;
    let moments = &stress.moments;
    if moments.len() != state.particles.len() {
        return Err(AnalysisError::MalformedState {
            state: named.name.to_owned(),
            reason: format!(
                "particle stress of {} particles for {} particles",
                moments.len(),
                state.particles.len()
            ),
        });
    }
    let binning = Binning::particles(grid, &state.particles);
    let inv_area = 1.0 / grid.box_area();
    let mut t = BoxTable::default();
    for (slot, &b) in binning.boxes.iter().enumerate() {
        let members = binning.particles_in(slot);
        let mut sum = [0.0; 4];
        let mut area = 0.0;
        for &row in members {
            for (acc, v) in sum.iter_mut().zip(moments[row]) {
                *acc += v;
            }
            area += state.particles.area[row];
        }
        let bounds = grid.bounds(b);
        let (xc, yc) = bounds.centre();
        t.state.push(named.name.to_owned());
        t.ix.push(b.ix);
        t.iy.push(b.iy);
        t.x0.push(bounds.x0);
        t.y0.push(bounds.y0);
        t.x1.push(bounds.x1);
        t.y1.push(bounds.y1);
        t.xc.push(xc);
        t.yc.push(yc);
        t.n_particles.push(members.len() as u32);
        t.solid_fraction.push(area * inv_area);
        t.sxx.push(sum[0] * inv_area);
        t.sxy.push(sum[1] * inv_area);
        t.syx.push(sum[2] * inv_area);
        t.syy.push(sum[3] * inv_area);
    }
    Ok(t)
}

/// Vertical force per unit depth carried by the bottom row of boxes, in N/m:
/// F = Σ_{boxes with iy = 0} σ_yy · L · (stride/L) = Σ σ_yy · stride (the factor stride/L undoes
/// the multiple counting of overlapping boxes; with stride = L it is Σ σ_yy · L).
///
/// `boxes` must hold the boxes of a single state (as returned by [`box_stress`]) on `grid`.
///
/// **What it should equal.** With stride = L the bottom row covers the strip S of particles
/// whose centres satisfy 0 ≤ y' < L, y' = y − floor_top, and F = (1/L) Σ_{p∈S} A_p σ^p_yy. For a
/// particle in equilibrium under gravity (0, −g), Σ_c f^c_y = m_p g, so
/// A_p σ^p_yy = Σ_c s'^c_y f^c_y − m_p g y'_p. Summed over S, contacts inside S cancel and
///
/// ```text
/// Σ_{p∈S} A_p σ^p_yy = Σ_{c crossing ∂S} s'_y f^{c→S}_y − g Σ_{p∈S} m_p y'_p.
/// ```
///
/// If the contacts with the floor lie at y' ≈ 0 and those with the material above at y' ≈ L, the
/// first term is −L·W(L), W(y) being the weight of the particles above height y', hence
///
/// ```text
/// F ≈ −(1/L) ∫₀ᴸ W(y) dy = −(g/L) Σ_p m_p · clamp(y_p − floor_top, 0, L),
/// ```
///
/// **not** simply −(weight of the pile): particles in the strip count with their height y'/L.
/// The difference is the lever-arm error of the contacts straddling y' = 0 and y' = L (each
/// off by up to half a particle diameter, so a relative error of order d/L in the part carried
/// from above) plus the static force residual. The weight itself is what
/// [`floor_vertical_force`] measures.
pub fn bottom_row_vertical_force(boxes: &BoxTable, grid: &GridSpec) -> f64 {
    assert!(
        boxes.state.windows(2).all(|w| w[0] == w[1]),
        "bottom_row_vertical_force needs the boxes of a single state"
    );
    (0..boxes.len()).filter(|&k| boxes.iy[k] == 0).map(|k| boxes.syy[k] * grid.stride).sum()
}

/// Total vertical force per unit depth in N/m that the fixed (floor) particles exert on the
/// movable ones: Σ over contacts with exactly one fixed particle of the y-force on the movable
/// one (fy if j is movable, −fy if i is). For a static pile it equals the weight g Σ m_p of the
/// movable particles up to the static residual (SPEC §7 sanity rule).
///
/// Errors: duplicate particle ids, columns of unequal length.
pub fn floor_vertical_force(state: &StateSnapshot) -> Result<f64, AnalysisError> {
    let named = NamedState { name: "", state };
    check_columns(named)?;
    let index = IdIndex::new(&state.particles.id, named.name)?;
    let fixed = |id| index.row(id).map(|r| state.particles.fixed[r]);
    let c = &state.contacts;
    let mut total = 0.0;
    for k in 0..c.len() {
        match (fixed(c.i[k]), fixed(c.j[k])) {
            (Some(true), Some(false)) => total += c.fy[k],
            (Some(false), Some(true)) => total -= c.fy[k],
            _ => {}
        }
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::snapshot::{ContactTable, ParticleTable};

    /// Two unit-area particles side by side, pressed together by a horizontal force 2 N/m,
    /// contact point midway.
    fn pair() -> StateSnapshot {
        let mut p = ParticleTable::default();
        for (id, x) in [(4u32, 0.0), (9, 1.0)] {
            p.id.push(id);
            p.fixed.push(false);
            p.x.push(x);
            p.y.push(0.0);
            p.theta.push(0.0);
            p.area.push(1.0);
        }
        let mut c = ContactTable::default();
        c.i.push(4);
        c.j.push(9);
        c.sx.push(0.5);
        c.sy.push(0.0);
        c.fx.push(2.0);
        c.fy.push(0.0);
        StateSnapshot { time: 0.0, gravity: 9.81, particles: p, contacts: c }
    }

    #[test]
    fn compressed_pair_has_negative_stress() {
        let s = particle_stress(&pair()).unwrap();
        // On particle 4: r = (0.5, 0), f = (−2, 0) → σ_xx = −1; on 9: r = (−0.5, 0), f = (2, 0).
        assert_eq!(s.sxx, vec![-1.0, -1.0]);
        assert_eq!(s.sxy, vec![0.0, 0.0]);
        assert_eq!(s.syx, vec![0.0, 0.0]);
        assert_eq!(s.syy, vec![0.0, 0.0]);
    }

    #[test]
    fn box_stress_divides_by_box_area() {
        let grid = GridSpec { side: 4.0, stride: 4.0, floor_top: -1.0 };
        let t = box_stress(NamedState { name: "pre", state: &pair() }, &grid).unwrap();
        assert_eq!(t.len(), 1);
        assert_eq!((t.ix[0], t.iy[0], t.n_particles[0]), (0, 0, 2));
        assert_eq!(t.sxx[0], -2.0 / 16.0);
        assert_eq!(t.solid_fraction[0], 2.0 / 16.0);
        assert_eq!(t.state[0], "pre");
        assert_eq!(bottom_row_vertical_force(&t, &grid), 0.0);
    }

    #[test]
    fn floor_force_counts_only_fixed_movable_contacts() {
        let mut s = pair();
        s.particles.fixed[0] = true;
        s.contacts.fy[0] = 3.0;
        assert_eq!(floor_vertical_force(&s).unwrap(), 3.0);
        s.particles.fixed = vec![false, true];
        assert_eq!(floor_vertical_force(&s).unwrap(), -3.0);
        s.particles.fixed = vec![false, false];
        assert_eq!(floor_vertical_force(&s).unwrap(), 0.0);
    }
}
