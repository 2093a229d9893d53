//! Static balance of a recorded state (SPEC §5): how far each movable particle is from the
//! balance of its contact forces and its weight, in the spirit of PFC's unbalanced-force ratio.

use serde::{Deserialize, Serialize};

use crate::model::snapshot::StateSnapshot;

/// Percentile of |net force| / weight that [`Balance::p95`] reports.
pub const BALANCE_PERCENTILE: f64 = 95.0;

/// Unbalanced forces of the movable particles of a state: r_k = |F_k + m_k·g| / (m_k·g), with
/// F_k the sum of the contact forces on particle k (the forces the last step applied) and
/// m_k·g its weight (per unit depth). 0 for a particle in exact balance, 1 for one in free
/// fall. NaN fields when there is no movable particle or no gravity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Balance {
    /// The 95th percentile (nearest rank) of r over the movable particles.
    pub p95: f64,
    /// The median of r.
    pub median: f64,
    /// The largest r.
    pub max: f64,
    /// Movable particles with r above 0.1 and above 0.5.
    pub above_10_percent: usize,
    pub above_50_percent: usize,
}

/// The unbalanced-force ratios r_k of every movable particle of `s`, in row order.
pub fn unbalanced_ratios(s: &StateSnapshot) -> Vec<f64> {
    let p = &s.particles;
    let row: std::collections::HashMap<u32, usize> = (0..p.len()).map(|k| (p.id[k], k)).collect();
    let mut force = vec![[0.0f64; 2]; p.len()];
    let c = &s.contacts;
    for n in 0..c.len() {
        // (fx, fy) acts on j; its negative on i.
        if let (Some(&i), Some(&j)) = (row.get(&c.i[n]), row.get(&c.j[n])) {
            force[j][0] += c.fx[n];
            force[j][1] += c.fy[n];
            force[i][0] -= c.fx[n];
            force[i][1] -= c.fy[n];
        }
    }
    (0..p.len())
        .filter(|&k| !p.fixed[k])
        .map(|k| {
            let weight = p.mass[k] * s.gravity;
            crate::math::hypot(force[k][0], force[k][1] - weight) / weight
        })
        .collect()
}

/// The balance of the state `s` (see [`Balance`]).
pub fn balance(s: &StateSnapshot) -> Balance {
    let mut r = unbalanced_ratios(s);
    if r.is_empty() || s.gravity.is_nan() || s.gravity <= 0.0 {
        return Balance {
            p95: f64::NAN,
            median: f64::NAN,
            max: f64::NAN,
            above_10_percent: 0,
            above_50_percent: 0,
        };
    }
    r.sort_unstable_by(f64::total_cmp);
    let rank = |q: f64| r[((q / 100.0 * r.len() as f64).ceil() as usize).clamp(1, r.len()) - 1];
    Balance {
        p95: rank(BALANCE_PERCENTILE),
        median: rank(50.0),
        max: r[r.len() - 1],
        above_10_percent: r.iter().filter(|&&x| x > 0.1).count(),
        above_50_percent: r.iter().filter(|&&x| x > 0.5).count(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::snapshot::{ContactTable, ParticleTable};

    /// Particles 0 (fixed floor), 1 and 2 of mass 1 kg each stacked, g = 10: in balance when
    /// the floor pushes 1 up with 20 N and 1 pushes 2 up with 10 N.
    fn stack(f01: [f64; 2], f12: [f64; 2]) -> StateSnapshot {
        let particles = ParticleTable {
            id: vec![10, 11, 12],
            fixed: vec![true, false, false],
            mass: vec![1.0; 3],
            ..Default::default()
        };
        let mut contacts = ContactTable::default();
        for (i, j, f) in [(10, 11, f01), (11, 12, f12)] {
            contacts.i.push(i);
            contacts.j.push(j);
            contacts.fx.push(f[0]);
            contacts.fy.push(f[1]);
        }
        StateSnapshot { time: 0.0, gravity: 10.0, particles, contacts }
    }

    #[test]
    fn a_balanced_stack_has_zero_ratios_and_a_free_particle_has_one() {
        let b = balance(&stack([0.0, 20.0], [0.0, 10.0]));
        assert_eq!((b.p95, b.max, b.above_10_percent), (0.0, 0.0, 0));
        // Top particle pushed up with 5 N only: r = 0.5 for it; the middle one has 20 N up
        // against 5 + 10 N down: r = 0.5 too.
        let r = unbalanced_ratios(&stack([0.0, 20.0], [0.0, 5.0]));
        assert_eq!(r, vec![0.5, 0.5]);
        let r = unbalanced_ratios(&stack([0.0, 22.0], [0.0, 10.0]));
        assert!((r[0] - 0.2).abs() < 1e-15 && r[1] == 0.0, "{r:?}");
        // A sideways push of 3 N on the top particle (4 N short vertically): r = 5/10.
        let r = unbalanced_ratios(&stack([0.0, 20.0], [3.0, 6.0]));
        assert!((r[1] - 0.5).abs() < 1e-15, "{r:?}");
        // No contact at all: both in free fall.
        let mut s = stack([0.0, 0.0], [0.0, 0.0]);
        s.contacts = ContactTable::default();
        let b = balance(&s);
        assert_eq!((b.p95, b.median, b.above_50_percent), (1.0, 1.0, 2));
    }

    #[test]
    fn the_percentiles_are_nearest_rank() {
        // 20 free particles, one of them loaded to r = 3 (pushed down by 2 extra weights):
        // the 95th percentile of 20 values is the 19th smallest, so 1, and the maximum 3.
        let n = 20u32;
        let mut particles = ParticleTable {
            id: (0..=n).collect(),
            fixed: std::iter::once(true).chain((0..n).map(|_| false)).collect(),
            mass: vec![1.0; n as usize + 1],
            ..Default::default()
        };
        particles.id[0] = 100;
        let mut contacts = ContactTable::default();
        contacts.i.push(100);
        contacts.j.push(5);
        contacts.fx.push(0.0);
        contacts.fy.push(-20.0);
        let b = balance(&StateSnapshot { time: 0.0, gravity: 10.0, particles, contacts });
        assert_eq!((b.p95, b.median, b.max), (1.0, 1.0, 3.0));
    }
}
