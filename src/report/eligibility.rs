//! Which boxes of a group's reduced fields are eligible for maxima, dips and method
//! comparisons (see [`super::summary`]'s "Eligible boxes"), and the agreement of a strain
//! method with Cundall's over them. Shared by the summary and the RVE-size study, so that
//! neither depends on the other for it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::tables::FieldRow;
use super::{Component, FieldMethod};

/// Smallest mean solid fraction of an eligible box (a box at least this full of grains).
pub const MIN_SOLID_FRACTION: f64 = 0.3;

/// Which boxes of a group are eligible (module documentation).
#[derive(Debug, Clone)]
pub struct Eligibility {
    pub min_replicas: u32,
    pub min_solid_fraction: f64,
    /// Mean solid fraction per (state, ix, iy); `None` skips the solid-fraction test.
    solid: Option<BTreeMap<(String, i32, i32), f64>>,
}

impl Eligibility {
    /// For a group: its thresholds and its reduced rows (any order).
    pub fn new(min_replicas: u32, min_solid_fraction: f64, rows: &[&FieldRow]) -> Self {
        let solid = rows
            .iter()
            .filter(|r| r.method == FieldMethod::Stress && r.component == Component::SolidFraction)
            .map(|r| ((r.from_state.clone(), r.ix, r.iy), r.mean))
            .collect();
        Eligibility { min_replicas, min_solid_fraction, solid: Some(solid) }
    }

    /// Only the replica threshold (tests, tables without solid fractions).
    pub fn replicas_only(min_replicas: u32) -> Self {
        Eligibility { min_replicas, min_solid_fraction: 0.0, solid: None }
    }

    /// True when `r` is eligible: enough replicas, a finite mean, a full enough box.
    pub fn ok(&self, r: &FieldRow) -> bool {
        r.n >= self.min_replicas
            && r.mean.is_finite()
            && self.solid.as_ref().is_none_or(|solid| {
                solid
                    .get(&(r.from_state.clone(), r.ix, r.iy))
                    .is_some_and(|&f| f >= self.min_solid_fraction)
            })
    }
}

/// Bottom-row u_yy of one method against Cundall's (module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodAgreement {
    pub method: FieldMethod,
    pub rel_rms: Option<f64>,
    pub max_rel: Option<f64>,
    /// Boxes compared.
    pub boxes: u32,
}

/// Method `m`'s bottom-row u_yy against Cundall's.
pub(crate) fn agreement(
    m: FieldMethod,
    rows: &[&FieldRow],
    cundall: &[&FieldRow],
    min: &Eligibility,
) -> MethodAgreement {
    let ok = |r: &FieldRow| min.ok(r);
    let pairs: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| ok(r))
        .filter_map(|r| cundall.iter().find(|c| c.ix == r.ix && ok(c)).map(|c| (r.mean, c.mean)))
        .collect();
    let diff2: f64 = pairs.iter().map(|(a, c)| (a - c) * (a - c)).sum();
    let ref2: f64 = pairs.iter().map(|(_, c)| c * c).sum();
    let max_diff = pairs.iter().map(|(a, c)| (a - c).abs()).fold(0.0, f64::max);
    let max_ref = pairs.iter().map(|(_, c)| c.abs()).fold(0.0, f64::max);
    let any = !pairs.is_empty();
    MethodAgreement {
        method: m,
        rel_rms: if any { finite((diff2 / ref2).sqrt()) } else { None },
        max_rel: if any { finite(max_diff / max_ref) } else { None },
        boxes: pairs.len() as u32,
    }
}

/// `x` if it is finite.
pub(crate) fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}
