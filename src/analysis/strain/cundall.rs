//! Cundall's best-fit strain (Cundall & Strack 1979; paper §3.2).
//!
//! Over the matched movable particles p of the box (pre-state centres in the box):
//! X^p = x^p − mean(x), dU^p = du^p − mean(du); G minimises Σ_p |dU^p − G·X^p|², i.e.
//! Gᵀ = (Σ X Xᵀ)⁻¹ Σ X dUᵀ. Rotations play no part; an affine field is recovered exactly.

use super::{BoxStrain, Increment, NormalEquations};
use crate::math::Vec2;

/// Cundall gradient of every box, in box order.
pub(crate) fn strain(inc: &Increment<'_>) -> Vec<BoxStrain> {
    (0..inc.binning.boxes.len())
        .map(|slot| {
            let (n, x_mean, du_mean) = means(inc, slot);
            let mut ne = NormalEquations::new();
            if n > 0 {
                for row in inc.matched_particles(slot) {
                    ne.add(inc.x(row) - x_mean, inc.du_of(row) - du_mean);
                }
            }
            ne.solve(inc.params.min_samples, inc.params.rcond_min)
        })
        .collect()
}

/// Number, mean pre-state position and mean displacement of the matched movable particles of
/// the box at `slot` (means are zero for an empty box). Shared with the derivative method.
pub(crate) fn means(inc: &Increment<'_>, slot: usize) -> (usize, Vec2, Vec2) {
    let mut n = 0usize;
    let mut x = Vec2::zeros();
    let mut du = Vec2::zeros();
    for row in inc.matched_particles(slot) {
        n += 1;
        x += inc.x(row);
        du += inc.du_of(row);
    }
    if n == 0 {
        return (0, x, du);
    }
    let inv = 1.0 / n as f64;
    (n, x * inv, du * inv)
}
