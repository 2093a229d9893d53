//! Read-only analysis of stored states: particle stress, RVE box stress (SPEC §7) and the
//! incremental strain between two states by four methods (SPEC §8).
//!
//! Everything here depends only on [`StateSnapshot`]; nothing reads live simulation state.
//!
//! # Conventions
//!
//! - **Contacts.** Ids i < j; the normal n points from i to j; (fx, fy) is the force on j by i,
//!   the force on i is −(fx, fy); both act at the contact point s = (sx, sy). Contacts name
//!   particles by id; rows are found through an id → row index (ids need not be contiguous).
//! - **Stress** is a 2D (force per length) stress in N/m, averaged over areas in m²; tension
//!   positive, **compression negative**. σ_ab has branch component a and force component b.
//! - **Displacement gradient.** G_ik = ∂u_i/∂x_k, stored with explicit names `dux_dx`,
//!   `dux_dy`, `duy_dx`, `duy_dy` (the paper's ε_ki = G_ik). Symmetric strain `uxx` = ∂u_x/∂x,
//!   `uyy` = ∂u_y/∂y, `uxy` = ½(∂u_x/∂y + ∂u_y/∂x); `rotation` = ½(∂u_y/∂x − ∂u_x/∂y), the
//!   counter-clockwise spin in rad. Strains are dimensionless, positive in extension.
//! - **Boxes** are those of [`GridSpec`]; only boxes holding at least one movable particle
//!   appear; output rows are ordered by state or method, then iy, then ix.

pub mod fabric;
pub mod grid;
pub mod strain;
pub mod stress;

pub use grid::{BoxBounds, BoxIndex, GridSpec};
pub use strain::derivative::{DerivativeScheme, DerivativeSpacing};
pub use strain::{strain, Gradient, StrainAnalysis, StrainFlag, StrainMethod, StrainTable};
pub use stress::{
    bottom_row_vertical_force, box_stress, box_stress_with, floor_vertical_force, particle_stress,
    particle_stress_of, BoxTable, ParticleStress,
};

use crate::model::snapshot::StateSnapshot;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A state together with the name it is stored under ("pre", "post", "post_g5", …), which the
/// output tables carry in their `state`, `from_state` and `to_state` columns.
#[derive(Debug, Clone, Copy)]
pub struct NamedState<'a> {
    pub name: &'a str,
    pub state: &'a StateSnapshot,
}

/// Why an analysis could not run. Bad data inside a box is never an error: it gives NaN and a
/// [`StrainFlag`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    #[error("invalid RVE grid {0:?}: need finite 0 < stride ≤ side ≤ 64·stride")]
    InvalidGrid(GridSpec),
    #[error("invalid analysis parameter {field}: {reason}")]
    InvalidParams { field: &'static str, reason: String },
    #[error("particle id {id} appears more than once in state {state:?}")]
    DuplicateId { id: u32, state: String },
    #[error("state {state:?} is malformed: {reason}")]
    MalformedState { state: String, reason: String },
}

/// Analysis settings as they appear in a study manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisParams {
    /// RVE box side L in mean particle diameters (SPEC default 12: 100–200 particles per box).
    pub box_side_diameters: f64,
    /// Box stride as a fraction of L, in [1/64, 1]; 1 gives non-overlapping boxes.
    pub stride_fraction: f64,
    /// Strain methods to evaluate, in output order (default: all four).
    pub methods: Vec<StrainMethod>,
    /// Difference scheme of the derivative method.
    pub derivative_scheme: DerivativeScheme,
    /// What the `derivative` method divides by (default `box_centres`: h = stride, SPEC §8;
    /// the `derivative_box_means` method always uses `box_means`).
    pub derivative_spacing: DerivativeSpacing,
    /// Fewest samples a box needs, else flag `too_few`: contacts for Cambou and Liao, particles
    /// for Cundall and for each box mean of the derivative method (default 3).
    pub min_samples: u32,
    /// Include contacts with fixed floor particles in Cambou and Liao, the floor particle
    /// counting with zero displacement and rotation (default false, so that contact- and
    /// particle-based fits see the same material).
    pub include_floor_contacts: bool,
    /// Smallest accepted reciprocal condition number λ_min/λ_max of a fit's normal matrix
    /// (Σ l lᵀ, Σ X Xᵀ, or DᵀD for the derivative's difference matrix D); below it the box is
    /// flagged `singular` (default 1e-8, i.e. a spread ratio of 1e-4 between directions).
    pub rcond_min: f64,
}

impl Default for AnalysisParams {
    fn default() -> Self {
        Self {
            box_side_diameters: 12.0,
            stride_fraction: 1.0,
            methods: StrainMethod::ALL.to_vec(),
            derivative_scheme: DerivativeScheme::Forward,
            derivative_spacing: DerivativeSpacing::BoxCentres,
            min_samples: 3,
            include_floor_contacts: false,
            rcond_min: 1e-8,
        }
    }
}

impl AnalysisParams {
    /// Checks ranges and that no method is listed twice.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let bad = |field, reason: &str| {
            Err(AnalysisError::InvalidParams { field, reason: reason.to_owned() })
        };
        if !(self.box_side_diameters.is_finite() && self.box_side_diameters > 0.0) {
            return bad("box_side_diameters", "must be finite and positive");
        }
        if !(self.stride_fraction >= 1.0 / grid::MAX_OVERLAP && self.stride_fraction <= 1.0) {
            return bad("stride_fraction", "must lie in [1/64, 1]");
        }
        if !(self.rcond_min >= 0.0 && self.rcond_min < 1.0) {
            return bad("rcond_min", "must lie in [0, 1)");
        }
        for (k, m) in self.methods.iter().enumerate() {
            if self.methods[..k].contains(m) {
                return bad("methods", &format!("{} is listed twice", m.as_str()));
            }
        }
        Ok(())
    }

    /// The RVE grid for particles of the given mean diameter (m) on a floor whose top is at
    /// `floor_top` (m): L = `box_side_diameters`·d, stride = `stride_fraction`·L.
    pub fn grid(&self, mean_diameter: f64, floor_top: f64) -> GridSpec {
        let side = self.box_side_diameters * mean_diameter;
        GridSpec { side, stride: self.stride_fraction * side, floor_top }
    }
}

/// Particle id → row of one state's particle table.
#[derive(Debug, Clone)]
pub(crate) struct IdIndex {
    sorted: Vec<(u32, usize)>,
}

impl IdIndex {
    /// Builds the index; duplicate ids are an error.
    pub fn new(ids: &[u32], state: &str) -> Result<Self, AnalysisError> {
        let mut sorted: Vec<(u32, usize)> = ids.iter().copied().zip(0..).collect();
        if !ids.windows(2).all(|w| w[0] < w[1]) {
            sorted.sort_unstable();
        }
        if let Some(w) = sorted.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(AnalysisError::DuplicateId { id: w[0].0, state: state.to_owned() });
        }
        Ok(Self { sorted })
    }

    /// Row of particle `id`, if present.
    #[inline]
    pub fn row(&self, id: u32) -> Option<usize> {
        self.sorted.binary_search_by_key(&id, |&(i, _)| i).ok().map(|k| self.sorted[k].1)
    }
}

/// Checks that every column of a state has the length of its table.
pub(crate) fn check_columns(named: NamedState<'_>) -> Result<(), AnalysisError> {
    let p = &named.state.particles;
    let c = &named.state.contacts;
    let n = p.len();
    let particle_ok =
        [p.fixed.len(), p.x.len(), p.y.len(), p.theta.len(), p.area.len()].iter().all(|&l| l == n);
    let m = c.len();
    let contact_ok =
        [c.j.len(), c.sx.len(), c.sy.len(), c.fx.len(), c.fy.len()].iter().all(|&l| l == m);
    if particle_ok && contact_ok {
        Ok(())
    } else {
        Err(AnalysisError::MalformedState {
            state: named.name.to_owned(),
            reason: "columns of unequal length".to_owned(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_defaults_round_trip_and_reject_unknown_fields() {
        let p: AnalysisParams = serde_json::from_str("{}").unwrap();
        assert_eq!(p, AnalysisParams::default());
        assert!(p.validate().is_ok());
        let text = serde_json::to_string(&p).unwrap();
        assert_eq!(serde_json::from_str::<AnalysisParams>(&text).unwrap(), p);
        assert!(serde_json::from_str::<AnalysisParams>(r#"{"box_side":3}"#).is_err());
        let p: AnalysisParams =
            serde_json::from_str(r#"{"methods":["liao","cambou"],"derivative_scheme":"central"}"#)
                .unwrap();
        assert_eq!(p.methods, vec![StrainMethod::Liao, StrainMethod::Cambou]);
        assert_eq!(p.derivative_scheme, DerivativeScheme::Central);
    }

    #[test]
    fn params_have_a_json_schema() {
        let schema = serde_json::to_string(&schemars::schema_for!(AnalysisParams)).unwrap();
        for name in ["box_side_diameters", "include_floor_contacts", "box_centres", "derivative"] {
            assert!(schema.contains(name), "{name} missing from {schema}");
        }
    }

    #[test]
    fn params_validation() {
        let ok = AnalysisParams::default();
        let g = ok.grid(0.01, 0.002);
        assert!((g.side - 0.12).abs() < 1e-15 && g.stride == g.side && g.floor_top == 0.002);
        for bad in [
            AnalysisParams { stride_fraction: 0.0, ..ok.clone() },
            AnalysisParams { stride_fraction: 1.5, ..ok.clone() },
            AnalysisParams { box_side_diameters: -1.0, ..ok.clone() },
            AnalysisParams { rcond_min: f64::NAN, ..ok.clone() },
            AnalysisParams { methods: vec![StrainMethod::Cundall, StrainMethod::Cundall], ..ok },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn id_index_handles_gaps_disorder_and_duplicates() {
        let idx = IdIndex::new(&[3, 7, 8, 20], "s").unwrap();
        assert_eq!(idx.row(7), Some(1));
        assert_eq!(idx.row(20), Some(3));
        assert_eq!(idx.row(4), None);
        let idx = IdIndex::new(&[9, 2, 5], "s").unwrap();
        assert_eq!((idx.row(9), idx.row(2), idx.row(5)), (Some(0), Some(1), Some(2)));
        assert!(matches!(
            IdIndex::new(&[1, 5, 1], "s"),
            Err(AnalysisError::DuplicateId { id: 1, .. })
        ));
    }
}
