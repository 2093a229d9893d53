//! Liao's best-fit strain (Liao, Chang, Young, Chang 1997; paper §3.3).
//!
//! As Cambou's fit, but with the relative displacement of the two contact points instead of the
//! two centres. For contact c = (p, q) with pre-state contact point s:
//!
//! ```text
//! du^{pc} = du^p + dθ^p ẑ × (s − x^p),   du^{qc} = du^q + dθ^q ẑ × (s − x^q),
//! de^c = du^{qc} − du^{pc},
//! ```
//!
//! and G minimises Σ_c |de^c − G·l^c|² with l^c = x_q − x_p. (ẑ × r = (−r_y, r_x) is the
//! velocity of a point r off the centre under a unit counter-clockwise spin; the paper's
//! eqs. 18–19 print the product as r × dθ, which has the opposite sign.)
//!
//! Consequences, exact up to round-off: for an affine field du = G x + c with every particle
//! turning by the field's spin w = ½(G_yx − G_xy), W = [[0, −w], [w, 0]], one has
//! du^{pc} = G x^p + c + W (s − x^p), so de = (G − W) l and the fit returns G − W: the
//! symmetric strain sym(G) and zero rotation. For a linearised rigid rotation du = w ẑ×x with
//! dθ = w, de = 0 and the gradient vanishes, spin included. With dθ = 0 Liao equals Cambou.

use super::{BoxStrain, Increment, NormalEquations};
use crate::math::perp;

/// Liao gradient of every box, in box order.
pub(crate) fn strain(inc: &Increment<'_>) -> Vec<BoxStrain> {
    (0..inc.binning.boxes.len())
        .map(|slot| {
            let mut ne = NormalEquations::new();
            for &k in inc.binning.contacts_in(slot) {
                let (p, q) = inc.pairs[k].expect("only eligible contacts are binned");
                let s = inc.s(k);
                let (xp, xq) = (inc.x(p), inc.x(q));
                let du_pc = inc.du_of(p) + perp(s - xp) * inc.dtheta[p];
                let du_qc = inc.du_of(q) + perp(s - xq) * inc.dtheta[q];
                ne.add(xq - xp, du_qc - du_pc);
            }
            ne.solve(inc.params.min_samples, inc.params.rcond_min)
        })
        .collect()
}
