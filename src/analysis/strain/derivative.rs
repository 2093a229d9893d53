//! The derivative strain (paper §3.4, SPEC §8): finite differences of box-mean displacements.
//!
//! Each box's matched movable particles give a mean pre-state position x̄ and a mean
//! displacement ū. Along each axis the stencil is a pair of boxes (a, b), a the one further
//! along +x (+y): the default forward scheme takes the +x neighbour (ix+1, iy) and the box
//! itself, and the +y neighbour (ix, iy+1) and the box itself. With the default
//! [`DerivativeSpacing::BoxCentres`] the differences are divided by the nominal distance of the
//! two box centres, h = stride (the paper's formula):
//!
//! ```text
//! u_xx = (ū_x(x+h) − ū_x(x))/h,   u_yy = (ū_y(y+h) − ū_y(y))/h,
//! u_xy = ½(ū_x(y+h) − ū_x(y))/h + ½(ū_y(x+h) − ū_y(x))/h,
//! ```
//!
//! and in general ∂ū/∂x = (ū(a_x) − ū(b_x))/h_x, ∂ū/∂y = (ū(a_y) − ū(b_y))/h_y. With
//! [`DerivativeSpacing::BoxMeans`] the 2×2 system
//!
//! ```text
//! ⎡ (x̄(a_x) − x̄(b_x))ᵀ ⎤       ⎡ (ū(a_x) − ū(b_x))ᵀ ⎤
//! ⎣ (x̄(a_y) − x̄(b_y))ᵀ ⎦ · Gᵀ = ⎣ (ū(a_y) − ū(b_y))ᵀ ⎦,      Gᵀ_ki = ∂u_i/∂x_k,
//! ```
//!
//! is solved instead, which is exact for an affine field (the mean of an affine field is the
//! field at the mean position). Both agree where the box means are h apart; they differ where
//! boxes are only partly filled, i.e. near the free surface, which is where the paper finds the
//! derivative strain departing from the best-fit strains.
//!
//! **Placement.** A difference is a value at the midpoint of its two boxes: the x-derivatives
//! (∂u_x/∂x, ∂u_y/∂x, so u_xx) refer to x = the midpoint of the x pair, the y-derivatives (so
//! u_yy) to y = the midpoint of the y pair (of the box centres with `box_centres`, of the mean
//! positions with `box_means`). For the forward scheme that is x_c + h/2 and y_c + h/2; u_yy
//! of box (ix, iy) is the value at (x_c, y_c + h/2). The strain table stores these as `x_at`
//! and `y_at`.
//!
//! **Edges.** Where the stencil's neighbour on one side is missing (absent, or fewer than
//! `min_samples` particles) but the other side's exists, that axis uses the one-sided
//! difference with it instead (forward scheme: the box and its −x or −y neighbour; central
//! scheme: the box and whichever ±1 neighbour exists, h = stride), and the box is flagged
//! `one_sided` (its values are valid estimates). With neither neighbour along an axis the box
//! is flagged `no_neighbour`. The central scheme uses ix ± 1 (iy ± 1), h = 2·stride.
//!
//! A box with fewer than `min_samples` (at least 1) particles is flagged `too_few`; a
//! difference matrix D with rcond(DᵀD) < `rcond_min` is flagged `singular`. `n_used` is the
//! box's own particle count.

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
    /// Differences of the boxes' mean particle positions (exact for affine fields; the
    /// `derivative_box_means` method).
    BoxMeans,
    /// The nominal distance between box centres, h = stride (the paper's formula, SPEC §8;
    /// the default).
    BoxCentres,
}

/// One axis of a stencil: the two boxes' (mean position, mean displacement), the + end first,
/// the nominal distance of their centres in strides, the offset of their midpoint from the
/// box centre in strides, and whether it is the one-sided fallback.
struct Pair {
    a: (Vec2, Vec2),
    b: (Vec2, Vec2),
    span: f64,
    offset: f64,
    fallback: bool,
}

/// The pair along one axis: `plus` and `minus` are the neighbours at +1 and −1, `own` the box.
fn pair(
    scheme: DerivativeScheme,
    own: (Vec2, Vec2),
    plus: Option<(Vec2, Vec2)>,
    minus: Option<(Vec2, Vec2)>,
) -> Option<Pair> {
    let p = |a, b, span, offset, fallback| Some(Pair { a, b, span, offset, fallback });
    match (scheme, plus, minus) {
        (DerivativeScheme::Central, Some(a), Some(b)) => p(a, b, 2.0, 0.0, false),
        (DerivativeScheme::Forward, Some(a), _) => p(a, own, 1.0, 0.5, false),
        (DerivativeScheme::Central, Some(a), None) => p(a, own, 1.0, 0.5, true),
        (_, None, Some(b)) => p(own, b, 1.0, -0.5, true),
        (_, None, None) => None,
    }
}

/// Derivative gradient of every box, in box order, with the point it refers to (`at`).
pub(crate) fn strain(inc: &Increment<'_>) -> Vec<BoxStrain> {
    strain_with(inc, inc.params.derivative_spacing)
}

/// As [`strain`] with the given spacing (the `derivative_box_means` method uses `BoxMeans`).
pub(crate) fn strain_with(inc: &Increment<'_>, spacing: DerivativeSpacing) -> Vec<BoxStrain> {
    let min = inc.params.min_samples.max(1) as usize;
    let boxes = &inc.binning.boxes;
    let stats: Vec<(usize, Vec2, Vec2)> = (0..boxes.len()).map(|slot| means(inc, slot)).collect();
    // Mean position and displacement of box `b`, if it exists and has enough particles.
    let mean_of = |b: BoxIndex| {
        let slot = inc.binning.position(b)?;
        let (n, x, u) = stats[slot];
        (n >= min).then_some((x, u))
    };
    let scheme = inc.params.derivative_scheme;
    let stride = inc.grid.stride;
    boxes
        .iter()
        .zip(&stats)
        .map(|(&b, &(n, x, u))| {
            if n < min {
                return BoxStrain::flagged(n, StrainFlag::TooFew);
            }
            let at = |dx: i32, dy: i32| mean_of(BoxIndex { ix: b.ix + dx, iy: b.iy + dy });
            let (Some(px), Some(py)) = (
                pair(scheme, (x, u), at(1, 0), at(-1, 0)),
                pair(scheme, (x, u), at(0, 1), at(0, -1)),
            ) else {
                return BoxStrain::flagged(n, StrainFlag::NoNeighbour);
            };
            let (xc, yc) = inc.grid.bounds(b).centre();
            let (dx1, dx2, place) = match spacing {
                DerivativeSpacing::BoxMeans => (
                    px.a.0 - px.b.0,
                    py.a.0 - py.b.0,
                    Vec2::new(0.5 * (px.a.0.x + px.b.0.x), 0.5 * (py.a.0.y + py.b.0.y)),
                ),
                DerivativeSpacing::BoxCentres => (
                    Vec2::new(px.span * stride, 0.0),
                    Vec2::new(0.0, py.span * stride),
                    Vec2::new(xc + px.offset * stride, yc + py.offset * stride),
                ),
            };
            // Row k of D is a position difference, row k of U the matching displacement
            // difference: U = D·Gᵀ.
            let (du1, du2) = (px.a.1 - px.b.1, py.a.1 - py.b.1);
            let d = Matrix2::new(dx1.x, dx1.y, dx2.x, dx2.y);
            let u = Matrix2::new(du1.x, du1.y, du2.x, du2.y);
            if !well_conditioned(&(d.transpose() * d), inc.params.rcond_min) {
                return BoxStrain::flagged(n, StrainFlag::Singular);
            }
            let mut r = match d.try_inverse() {
                Some(inv) => finite_or_singular(n, &(inv * u)),
                None => return BoxStrain::flagged(n, StrainFlag::Singular),
            };
            if r.flag == StrainFlag::Ok {
                r.at = Some(place);
                if px.fallback || py.fallback {
                    r.flag = StrainFlag::OneSided;
                }
            }
            r
        })
        .collect()
}
