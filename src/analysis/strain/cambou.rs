//! Cambou's best-fit strain (Cambou, Chaze, Dedecker 2000; paper §3.1).
//!
//! For every eligible contact c = (p, q) whose pre-state contact point lies in the box:
//! l^c = x_q − x_p (pre-state centres; Cambou's "branch vector" joins the centres) and
//! Δu^c = du_q − du_p. The gradient G minimises Σ_c |Δu^c − G·l^c|², i.e.
//! Gᵀ = (Σ l lᵀ)⁻¹ Σ l Δuᵀ. Particle rotations play no part. A uniform translation drops out;
//! an affine field du = G x + c is recovered exactly.

use super::{BoxStrain, Increment, NormalEquations};

/// Cambou gradient of every box, in box order.
pub(crate) fn strain(inc: &Increment<'_>) -> Vec<BoxStrain> {
    (0..inc.binning.boxes.len())
        .map(|slot| {
            let mut ne = NormalEquations::new();
            for &k in inc.binning.contacts_in(slot) {
                let (p, q) = inc.pairs[k].expect("only eligible contacts are binned");
                ne.add(inc.x(q) - inc.x(p), inc.du_of(q) - inc.du_of(p));
            }
            ne.solve(inc.params.min_samples, inc.params.rcond_min)
        })
        .collect()
}
