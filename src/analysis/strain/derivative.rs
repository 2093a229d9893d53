//! The derivative strain (paper §3.4): finite differences of box-mean displacements.
//!
//! Each box's matched movable particles give a mean pre-state position x̄ and a mean
//! displacement ū. With the box's +x neighbour (ix+1, iy) and +y neighbour (ix, iy+1) (at
//! ±stride in index space), the default forward scheme solves the 2×2 system
//!
//! ```text
//! ⎡ (x̄(+x) − x̄)ᵀ ⎤       ⎡ (ū(+x) − ū)ᵀ ⎤
//! ⎣ (x̄(+y) − x̄)ᵀ ⎦ · Gᵀ = ⎣ (ū(+y) − ū)ᵀ ⎦,      Gᵀ_ki = ∂u_i/∂x_k,
//! ```
//!
//! which is exact for an affine field (the mean of an affine field is the field at the mean
//! position) and reduces to the paper's u_xx = (ū_x(x+h) − ū_x(x))/h,
//! u_yy = (ū_y(y+h) − ū_y(y))/h, u_xy = ½(ū_x(y+h) − ū_x(y))/h + ½(ū_y(x+h) − ū_y(x))/h when
//! the box means sit on the box centres. Options: the [`DerivativeScheme::Central`] scheme uses
//! the neighbours ix ± 1 and iy ± 1 instead of the box itself and one neighbour, and
//! [`DerivativeSpacing::BoxCentres`] replaces the mean-position differences by the paper's
//! literal h = stride (2·stride for central differences), which is biased where boxes are only
//! partly filled, i.e. near the free surface.
//!
//! A box with fewer than `min_samples` (at least 1) particles is flagged `too_few`; a box
//! whose stencil needs a neighbour that is absent or itself has fewer than `min_samples`
//! particles is flagged `no_neighbour`; a difference matrix D with rcond(DᵀD) < `rcond_min` is
//! flagged `singular`. `n_used` is the box's own particle count.

use super::cundall::means;
use super::{finite_or_singular, well_conditioned, BoxStrain, Increment, StrainFlag};
use crate::analysis::BoxIndex;
use crate::math::Vec2;
use nalgebra::Matrix2;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Difference scheme of the derivative method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DerivativeScheme {
    /// Box and its +x, +y neighbours (the paper).
    Forward,
    /// The ±x and ±y neighbours.
    Central,
}

/// What the derivative method divides displacement differences by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DerivativeSpacing {
    /// Differences of the boxes' mean particle positions (exact for affine fields).
    BoxMeans,
    /// The nominal distance between box centres (the paper's literal h).
    BoxCentres,
}

/// Derivative gradient of every box, in box order.
pub(crate) fn strain(inc: &Increment<'_>) -> Vec<BoxStrain> {
    let min = inc.params.min_samples.max(1) as usize;
    let boxes = &inc.binning.boxes;
    let stats: Vec<(usize, Vec2, Vec2)> = (0..boxes.len()).map(|slot| means(inc, slot)).collect();
    // Mean position and displacement of box `b`, if it exists and has enough particles.
    let mean_of = |b: BoxIndex| {
        let slot = inc.binning.position(b)?;
        let (n, x, u) = stats[slot];
        (n >= min).then_some((x, u))
    };
    let (scheme, spacing) = (inc.params.derivative_scheme, inc.params.derivative_spacing);
    boxes
        .iter()
        .zip(&stats)
        .map(|(&b, &(n, x, u))| {
            if n < min {
                return BoxStrain::flagged(n, StrainFlag::TooFew);
            }
            let at = |dx: i32, dy: i32| BoxIndex { ix: b.ix + dx, iy: b.iy + dy };
            let own = Some((x, u));
            // Stencil (+x end, −x end, +y end, −y end) and its span in strides.
            let (stencil, span) = match scheme {
                DerivativeScheme::Forward => {
                    ([mean_of(at(1, 0)), own, mean_of(at(0, 1)), own], 1.0)
                }
                DerivativeScheme::Central => {
                    let s = [
                        mean_of(at(1, 0)),
                        mean_of(at(-1, 0)),
                        mean_of(at(0, 1)),
                        mean_of(at(0, -1)),
                    ];
                    (s, 2.0)
                }
            };
            let [Some(ax), Some(bx), Some(ay), Some(by)] = stencil else {
                return BoxStrain::flagged(n, StrainFlag::NoNeighbour);
            };
            let (dx1, dx2) = match spacing {
                DerivativeSpacing::BoxMeans => (ax.0 - bx.0, ay.0 - by.0),
                DerivativeSpacing::BoxCentres => {
                    let h = span * inc.grid.stride;
                    (Vec2::new(h, 0.0), Vec2::new(0.0, h))
                }
            };
            // Row k of D is a position difference, row k of U the matching displacement
            // difference: U = D·Gᵀ.
            let (du1, du2) = (ax.1 - bx.1, ay.1 - by.1);
            let d = Matrix2::new(dx1.x, dx1.y, dx2.x, dx2.y);
            let u = Matrix2::new(du1.x, du1.y, du2.x, du2.y);
            if !well_conditioned(&(d.transpose() * d), inc.params.rcond_min) {
                return BoxStrain::flagged(n, StrainFlag::Singular);
            }
            match d.try_inverse() {
                Some(inv) => finite_or_singular(n, &(inv * u)),
                None => BoxStrain::flagged(n, StrainFlag::Singular),
            }
        })
        .collect()
}
