//! Incremental strain between a "pre" and a "post" state, per RVE box, by four methods
//! (SPEC §8; Roul, Schinner, Kassner 2011 §3).
//!
//! Particles are matched by id; a particle present in only one state is skipped and counted.
//! For a matched particle du = x_post − x_pre and dθ = θ_post − θ_pre (θ is unwrapped). Boxes,
//! positions, contacts, contact points and branch vectors are those of the **pre** state; a
//! particle belongs to a box by its pre centre of mass, a contact by its pre contact point.
//!
//! Each method yields the full displacement gradient G_ik = ∂u_i/∂x_k ([`Gradient`]); from it
//! the symmetric strain u = ½(G + Gᵀ) and the counter-clockwise rotation ½(G_yx − G_xy).
//!
//! - [`cambou`]: contacts in the box, l = x_q − x_p, Δu = du_q − du_p; least squares of
//!   Δu ≈ G·l.
//! - [`cundall`]: movable particles in the box, centred positions and displacements; least
//!   squares of dU ≈ G·X.
//! - [`liao`]: as Cambou, with the contact-point displacements du^{pc} = du^p + dθ^p ẑ×(s − x^p).
//! - [`derivative`]: finite differences of box-mean displacements between neighbouring boxes,
//!   divided by `derivative_spacing` (default: h = stride, SPEC §8); the
//!   `derivative_box_means` method is the same with the mean-position spacing.
//!
//! Contacts (i, j) count with p = i, q = j. Contacts with a fixed floor particle are left out of
//! Cambou and Liao unless [`AnalysisParams::include_floor_contacts`] is set, in which case the
//! floor particle has du = 0 and dθ = 0; contacts between two fixed particles never count, nor do
//! contacts one of whose movable particles is unmatched.
//!
//! A floor contact's point lies on or below the floor top (the floor polygons' highest corners
//! are at the floor top), where no box is. When floor contacts are included, such a contact
//! belongs to the bottom-row boxes above its contact point's x: it is binned at
//! (s_x, max(s_y, floor_top)). Its branch vector and Liao's r^{pc} keep the true s.
//!
//! Every row carries `x_at`, `y_at`: the x to which its x-derivatives (∂u_x/∂x, ∂u_y/∂x) refer
//! and the y to which its y-derivatives refer. For the best fits that is the box centre; for
//! the derivative method the midpoint of the stencil's two boxes ([`derivative`]).
//!
//! A box whose fit has fewer than [`AnalysisParams::min_samples`] samples is flagged
//! [`StrainFlag::TooFew`]; a normal matrix whose reciprocal condition number λ_min/λ_max is
//! below [`AnalysisParams::rcond_min`] (fewer than two non-parallel vectors, or nearly so), or a
//! non-finite result, is flagged [`StrainFlag::Singular`]. Flagged boxes carry NaN in every
//! gradient and strain column, never a made-up number.

pub mod cambou;
pub mod cundall;
pub mod derivative;
pub mod liao;

use crate::analysis::grid::Binning;
use crate::analysis::{
    check_columns, AnalysisError, AnalysisParams, GridSpec, IdIndex, NamedState,
};
use crate::math::{vec2, Vec2};
use crate::model::snapshot::StateSnapshot;
use nalgebra::Matrix2;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A strain method of SPEC §8; one module and one match arm each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StrainMethod {
    /// Cambou et al. 2000: best fit of centre-to-centre relative translations over contacts.
    Cambou,
    /// Cundall & Strack 1979: best fit of particle-centre translations in the box.
    Cundall,
    /// Liao et al. 1997: best fit of contact-point relative displacements, rotations included.
    Liao,
    /// Finite differences of box-mean displacements, divided by `derivative_spacing`
    /// (default: the box spacing h, SPEC §8).
    Derivative,
    /// The derivative method with differences of the boxes' mean positions as spacing
    /// (`derivative_spacing = "box_means"`), shown beside the paper's.
    DerivativeBoxMeans,
}

impl StrainMethod {
    /// All methods, in the default output order.
    pub const ALL: [StrainMethod; 5] = [
        StrainMethod::Cambou,
        StrainMethod::Cundall,
        StrainMethod::Liao,
        StrainMethod::Derivative,
        StrainMethod::DerivativeBoxMeans,
    ];

    /// Name as stored in the `method` column (same as its serde name).
    pub fn as_str(self) -> &'static str {
        match self {
            StrainMethod::Cambou => "cambou",
            StrainMethod::Cundall => "cundall",
            StrainMethod::Liao => "liao",
            StrainMethod::Derivative => "derivative",
            StrainMethod::DerivativeBoxMeans => "derivative_box_means",
        }
    }
}

/// Quality of a box's strain, stored in the `flag` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StrainFlag {
    /// A valid estimate.
    Ok,
    /// Fewer samples than `min_samples`; values NaN.
    TooFew,
    /// Normal matrix singular or ill-conditioned (rcond < `rcond_min`); values NaN.
    Singular,
    /// Derivative method: along one axis neither neighbour the stencil could use is present
    /// with `min_samples` particles; values NaN.
    NoNeighbour,
    /// Derivative method: a neighbour of the requested stencil was missing and the one-sided
    /// difference with the opposite neighbour was used; a valid estimate.
    OneSided,
}

impl StrainFlag {
    /// Name as stored in the `flag` column (same as its serde name).
    pub fn as_str(self) -> &'static str {
        match self {
            StrainFlag::Ok => "ok",
            StrainFlag::TooFew => "too_few",
            StrainFlag::Singular => "singular",
            StrainFlag::NoNeighbour => "no_neighbour",
            StrainFlag::OneSided => "one_sided",
        }
    }

    /// True when the row holds a valid estimate (`ok` or `one_sided`).
    pub fn has_value(self) -> bool {
        matches!(self, StrainFlag::Ok | StrainFlag::OneSided)
    }
}

/// Displacement gradient G_ik = ∂u_i/∂x_k of a box (dimensionless).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gradient {
    pub dux_dx: f64,
    pub dux_dy: f64,
    pub duy_dx: f64,
    pub duy_dy: f64,
}

impl Gradient {
    /// All components NaN: the value of a flagged box.
    pub const NAN: Gradient =
        Gradient { dux_dx: f64::NAN, dux_dy: f64::NAN, duy_dx: f64::NAN, duy_dy: f64::NAN };

    /// From M = Gᵀ, M_ki = ∂u_i/∂x_k: the solution of the normal equations (Σ l lᵀ) M = Σ l duᵀ.
    pub(crate) fn from_transposed(m: &Matrix2<f64>) -> Self {
        Gradient { dux_dx: m[(0, 0)], dux_dy: m[(1, 0)], duy_dx: m[(0, 1)], duy_dy: m[(1, 1)] }
    }

    /// Normal strain u_xx = ∂u_x/∂x.
    pub fn uxx(&self) -> f64 {
        self.dux_dx
    }

    /// Normal strain u_yy = ∂u_y/∂y.
    pub fn uyy(&self) -> f64 {
        self.duy_dy
    }

    /// Shear strain u_xy = ½(∂u_x/∂y + ∂u_y/∂x).
    pub fn uxy(&self) -> f64 {
        0.5 * (self.dux_dy + self.duy_dx)
    }

    /// Counter-clockwise rotation ½(∂u_y/∂x − ∂u_x/∂y) in rad.
    pub fn rotation(&self) -> f64 {
        0.5 * (self.duy_dx - self.dux_dy)
    }
}

/// Result of one method in one box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BoxStrain {
    /// Samples used: contacts (Cambou, Liao) or particles (Cundall; the box's own particles for
    /// the derivative method).
    pub n_used: usize,
    pub gradient: Gradient,
    pub flag: StrainFlag,
    /// (x, y) to which the x- and y-derivatives refer; `None`: the box centre.
    pub at: Option<Vec2>,
}

impl BoxStrain {
    /// A flagged box: NaN values.
    pub fn flagged(n_used: usize, flag: StrainFlag) -> Self {
        Self { n_used, gradient: Gradient::NAN, flag, at: None }
    }
}

/// Strains of all boxes and methods between two states: the in-memory form of `strain.parquet`,
/// one entry per (method, box) in every column, rows ordered by (method in the order of
/// [`AnalysisParams::methods`], iy, ix).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StrainTable {
    /// Names of the pre and post states.
    pub from_state: Vec<String>,
    pub to_state: Vec<String>,
    /// Method of the row (`method` column: "cambou" | "cundall" | "liao" | "derivative" |
    /// "derivative_box_means").
    pub method: Vec<StrainMethod>,
    /// Box column and row, bounds and centre in m, as in [`crate::analysis::BoxTable`].
    pub ix: Vec<i32>,
    pub iy: Vec<i32>,
    pub x0: Vec<f64>,
    pub y0: Vec<f64>,
    pub x1: Vec<f64>,
    pub y1: Vec<f64>,
    pub xc: Vec<f64>,
    pub yc: Vec<f64>,
    /// Samples the estimate rests on: contacts (Cambou, Liao), particles (Cundall), the box's
    /// own particles (derivative).
    pub n_used: Vec<u32>,
    /// Displacement gradient G_ik = ∂u_i/∂x_k; NaN unless `flag` is ok.
    pub dux_dx: Vec<f64>,
    pub dux_dy: Vec<f64>,
    pub duy_dx: Vec<f64>,
    pub duy_dy: Vec<f64>,
    /// Symmetric strain: ∂u_x/∂x, ∂u_y/∂y, ½(∂u_x/∂y + ∂u_y/∂x); positive in extension.
    pub uxx: Vec<f64>,
    pub uyy: Vec<f64>,
    pub uxy: Vec<f64>,
    /// ½(∂u_y/∂x − ∂u_x/∂y), counter-clockwise, in rad.
    pub rotation: Vec<f64>,
    /// Quality flag (`flag` column: "ok" | "too_few" | "singular" | "no_neighbour" |
    /// "one_sided"); values are NaN unless ok or one_sided.
    pub flag: Vec<StrainFlag>,
    /// x in m to which the x-derivatives (∂u_x/∂x, ∂u_y/∂x) refer, and y in m to which the
    /// y-derivatives refer: the box centre for the best fits, the midpoint of the stencil's
    /// boxes for the derivative methods (module documentation of [`derivative`]).
    pub x_at: Vec<f64>,
    pub y_at: Vec<f64>,
}

impl StrainTable {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.ix.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.ix.is_empty()
    }

    /// The gradient of row k.
    pub fn gradient(&self, k: usize) -> Gradient {
        Gradient {
            dux_dx: self.dux_dx[k],
            dux_dy: self.dux_dy[k],
            duy_dx: self.duy_dx[k],
            duy_dy: self.duy_dy[k],
        }
    }

    /// Appends the rows of `other`.
    pub fn append(&mut self, other: StrainTable) {
        self.from_state.extend(other.from_state);
        self.to_state.extend(other.to_state);
        self.method.extend(other.method);
        self.ix.extend(other.ix);
        self.iy.extend(other.iy);
        self.x0.extend(other.x0);
        self.y0.extend(other.y0);
        self.x1.extend(other.x1);
        self.y1.extend(other.y1);
        self.xc.extend(other.xc);
        self.yc.extend(other.yc);
        self.n_used.extend(other.n_used);
        self.dux_dx.extend(other.dux_dx);
        self.dux_dy.extend(other.dux_dy);
        self.duy_dx.extend(other.duy_dx);
        self.duy_dy.extend(other.duy_dy);
        self.uxx.extend(other.uxx);
        self.uyy.extend(other.uyy);
        self.uxy.extend(other.uxy);
        self.rotation.extend(other.rotation);
        self.flag.extend(other.flag);
        self.x_at.extend(other.x_at);
        self.y_at.extend(other.y_at);
    }
}

/// The strain table together with how the two states' particles matched.
#[derive(Debug, Clone, PartialEq)]
pub struct StrainAnalysis {
    pub table: StrainTable,
    /// Particles present in both states.
    pub matched: usize,
    /// Particles of the pre state missing from the post state (skipped).
    pub missing_in_post: usize,
    /// Particles of the post state missing from the pre state (skipped).
    pub missing_in_pre: usize,
}

/// Everything the methods read: the pre state, the matched increments, and the pre state's
/// boxes with their particles and eligible contacts.
pub(crate) struct Increment<'a> {
    pub pre: &'a StateSnapshot,
    pub grid: &'a GridSpec,
    pub params: &'a AnalysisParams,
    /// Per pre row: du, or `None` for an unmatched movable particle. Fixed particles: zero.
    pub du: Vec<Option<Vec2>>,
    /// Per pre row: dθ (0 for fixed particles, NaN when unmatched).
    pub dtheta: Vec<f64>,
    /// Per contact row of the pre state: (p row, q row) when the contact takes part in the
    /// contact-based fits.
    pub pairs: Vec<Option<(usize, usize)>>,
    pub binning: Binning,
}

impl Increment<'_> {
    /// Pre-state centre of mass of particle row k.
    #[inline]
    pub fn x(&self, row: usize) -> Vec2 {
        self.pre.particles.centre(row)
    }

    /// Pre-state contact point of contact row k.
    #[inline]
    pub fn s(&self, k: usize) -> Vec2 {
        vec2(self.pre.contacts.sx[k], self.pre.contacts.sy[k])
    }

    /// Matched movable particles of the box at `slot`, in row order.
    pub fn matched_particles(&self, slot: usize) -> impl Iterator<Item = usize> + '_ {
        self.binning.particles_in(slot).iter().copied().filter(|&r| self.du[r].is_some())
    }

    /// du of a row known to be matched (or fixed).
    #[inline]
    pub fn du_of(&self, row: usize) -> Vec2 {
        self.du[row].expect("row was checked to be matched")
    }
}

/// Accumulates the normal equations (Σ l lᵀ) M = Σ l dᵀ of a least-squares fit d ≈ Mᵀ l.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NormalEquations {
    lhs: Matrix2<f64>,
    rhs: Matrix2<f64>,
    count: usize,
}

impl NormalEquations {
    pub fn new() -> Self {
        Self { lhs: Matrix2::zeros(), rhs: Matrix2::zeros(), count: 0 }
    }

    /// Adds one sample: vector l (a branch vector or a centred position) and the displacement
    /// difference d observed along it.
    #[inline]
    pub fn add(&mut self, l: Vec2, d: Vec2) {
        self.lhs += l * l.transpose();
        self.rhs += l * d.transpose();
        self.count += 1;
    }

    /// Solves for the gradient; `too_few` below `min_samples`, `singular` when the normal
    /// matrix's rcond is below `rcond_min` or the result is not finite.
    pub fn solve(&self, min_samples: u32, rcond_min: f64) -> BoxStrain {
        if self.count < min_samples as usize {
            return BoxStrain::flagged(self.count, StrainFlag::TooFew);
        }
        if !well_conditioned(&self.lhs, rcond_min) {
            return BoxStrain::flagged(self.count, StrainFlag::Singular);
        }
        match self.lhs.try_inverse() {
            Some(inv) => finite_or_singular(self.count, &(inv * self.rhs)),
            None => BoxStrain::flagged(self.count, StrainFlag::Singular),
        }
    }
}

/// Wraps M = Gᵀ as an ok result, or flags `singular` if any entry is not finite.
pub(crate) fn finite_or_singular(n_used: usize, m: &Matrix2<f64>) -> BoxStrain {
    if m.iter().all(|v| v.is_finite()) {
        BoxStrain { n_used, gradient: Gradient::from_transposed(m), flag: StrainFlag::Ok, at: None }
    } else {
        BoxStrain::flagged(n_used, StrainFlag::Singular)
    }
}

/// True when rcond(m) ≥ `rcond_min` (false for non-finite m).
pub(crate) fn well_conditioned(m: &Matrix2<f64>, rcond_min: f64) -> bool {
    rcond_symmetric(m) >= rcond_min
}

/// Reciprocal condition number λ_min/λ_max of a symmetric positive semi-definite 2×2 matrix;
/// 0 for the zero matrix, NaN for non-finite input.
pub(crate) fn rcond_symmetric(m: &Matrix2<f64>) -> f64 {
    let (a, b, d) = (m[(0, 0)], m[(0, 1)], m[(1, 1)]);
    let half_trace = 0.5 * (a + d);
    let radius = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let lambda_max = half_trace + radius;
    if lambda_max.is_nan() {
        return f64::NAN;
    }
    if lambda_max <= 0.0 {
        return 0.0;
    }
    // λ_min = det/λ_max avoids the cancellation in half_trace − radius.
    let lambda_min = (a * d - b * b) / lambda_max;
    (lambda_min / lambda_max).max(0.0)
}

/// Incremental strain of every box of `grid` that holds a movable particle of the pre state,
/// for every method in `params.methods` (see the module documentation).
///
/// Errors: invalid grid or parameters, duplicate particle ids, columns of unequal length.
pub fn strain(
    pre: NamedState<'_>,
    post: NamedState<'_>,
    grid: &GridSpec,
    params: &AnalysisParams,
) -> Result<StrainAnalysis, AnalysisError> {
    grid.validate()?;
    params.validate()?;
    check_columns(pre)?;
    check_columns(post)?;
    let pre_index = IdIndex::new(&pre.state.particles.id, pre.name)?;
    let post_index = IdIndex::new(&post.state.particles.id, post.name)?;
    let (a, b) = (&pre.state.particles, &post.state.particles);

    let mut du = Vec::with_capacity(a.len());
    let mut dtheta = Vec::with_capacity(a.len());
    let mut matched = 0;
    for row in 0..a.len() {
        let other = post_index.row(a.id[row]);
        matched += usize::from(other.is_some());
        match other {
            _ if a.fixed[row] => {
                du.push(Some(Vec2::zeros()));
                dtheta.push(0.0);
            }
            Some(k) => {
                du.push(Some(b.centre(k) - a.centre(row)));
                dtheta.push(b.theta[k] - a.theta[row]);
            }
            None => {
                du.push(None);
                dtheta.push(f64::NAN);
            }
        }
    }
    let missing_in_post = a.len() - matched;
    let missing_in_pre = b.len() - matched;

    let c = &pre.state.contacts;
    let pairs: Vec<Option<(usize, usize)>> = (0..c.len())
        .map(|k| {
            let (p, q) = (pre_index.row(c.i[k])?, pre_index.row(c.j[k])?);
            let floor = a.fixed[p] || a.fixed[q];
            let usable = !(a.fixed[p] && a.fixed[q])
                && (params.include_floor_contacts || !floor)
                && du[p].is_some()
                && du[q].is_some();
            usable.then_some((p, q))
        })
        .collect();
    // A floor contact belongs to the bottom-row boxes above its point (module documentation).
    let points: Vec<Option<Vec2>> = pairs
        .iter()
        .enumerate()
        .map(|(k, pq)| {
            pq.map(|(p, q)| {
                let floor = a.fixed[p] || a.fixed[q];
                let y = if floor { c.sy[k].max(grid.floor_top) } else { c.sy[k] };
                vec2(c.sx[k], y)
            })
        })
        .collect();
    let binning = Binning::particles(grid, a).with_contacts(grid, &points);
    let inc = Increment { pre: pre.state, grid, params, du, dtheta, pairs, binning };

    let mut table = StrainTable::default();
    for &method in &params.methods {
        let results: Vec<BoxStrain> = match method {
            StrainMethod::Cambou => cambou::strain(&inc),
            StrainMethod::Cundall => cundall::strain(&inc),
            StrainMethod::Liao => liao::strain(&inc),
            StrainMethod::Derivative => derivative::strain(&inc),
            StrainMethod::DerivativeBoxMeans => {
                derivative::strain_with(&inc, derivative::DerivativeSpacing::BoxMeans)
            }
        };
        push_rows(&mut table, &inc, (pre.name, post.name), method, &results);
    }
    Ok(StrainAnalysis { table, matched, missing_in_post, missing_in_pre })
}

/// Appends one method's per-box results (in box order) to the table.
fn push_rows(
    t: &mut StrainTable,
    inc: &Increment<'_>,
    (from, to): (&str, &str),
    method: StrainMethod,
    results: &[BoxStrain],
) {
    debug_assert_eq!(results.len(), inc.binning.boxes.len());
    for (&b, r) in inc.binning.boxes.iter().zip(results) {
        let bounds = inc.grid.bounds(b);
        let (xc, yc) = bounds.centre();
        let g = &r.gradient;
        t.from_state.push(from.to_owned());
        t.to_state.push(to.to_owned());
        t.method.push(method);
        t.ix.push(b.ix);
        t.iy.push(b.iy);
        t.x0.push(bounds.x0);
        t.y0.push(bounds.y0);
        t.x1.push(bounds.x1);
        t.y1.push(bounds.y1);
        t.xc.push(xc);
        t.yc.push(yc);
        t.n_used.push(r.n_used as u32);
        t.dux_dx.push(g.dux_dx);
        t.dux_dy.push(g.dux_dy);
        t.duy_dx.push(g.duy_dx);
        t.duy_dy.push(g.duy_dy);
        t.uxx.push(g.uxx());
        t.uyy.push(g.uyy());
        t.uxy.push(g.uxy());
        t.rotation.push(g.rotation());
        t.flag.push(r.flag);
        let at = r.at.unwrap_or(vec2(xc, yc));
        t.x_at.push(at.x);
        t.y_at.push(at.y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_names_follow_the_index_convention() {
        // Samples from du = G x with G = [[1, 2], [3, 4]] (rows: u_x, u_y; columns: x, y).
        let mut ne = NormalEquations::new();
        for l in [vec2(1.0, 0.0), vec2(0.0, 1.0), vec2(1.0, 1.0)] {
            ne.add(l, vec2(l.x + 2.0 * l.y, 3.0 * l.x + 4.0 * l.y));
        }
        let r = ne.solve(3, 1e-8);
        assert_eq!(r.flag, StrainFlag::Ok);
        let g = r.gradient;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-14;
        assert!(close(g.dux_dx, 1.0) && close(g.dux_dy, 2.0), "{g:?}");
        assert!(close(g.duy_dx, 3.0) && close(g.duy_dy, 4.0), "{g:?}");
        assert!(close(g.uxy(), 2.5) && close(g.rotation(), 0.5));
    }

    #[test]
    fn too_few_and_singular_give_nan() {
        let mut ne = NormalEquations::new();
        ne.add(vec2(1.0, 0.0), vec2(0.1, 0.0));
        ne.add(vec2(2.0, 0.0), vec2(0.2, 0.0));
        let r = ne.solve(3, 1e-8);
        assert_eq!((r.flag, r.n_used), (StrainFlag::TooFew, 2));
        assert!(r.gradient.dux_dx.is_nan() && r.gradient.duy_dy.is_nan());
        ne.add(vec2(-1.0, 1e-9), vec2(0.1, 0.0));
        let r = ne.solve(3, 1e-8);
        assert_eq!(r.flag, StrainFlag::Singular);
        assert!(r.gradient.dux_dy.is_nan() && r.gradient.rotation().is_nan());
        assert_eq!(NormalEquations::new().solve(0, 1e-8).flag, StrainFlag::Singular);
    }

    #[test]
    fn rcond_of_symmetric_matrices() {
        assert_eq!(rcond_symmetric(&Matrix2::new(2.0, 0.0, 0.0, 8.0)), 0.25);
        assert_eq!(rcond_symmetric(&Matrix2::zeros()), 0.0);
        assert!(rcond_symmetric(&Matrix2::new(1.0, 1.0, 1.0, 1.0)) < 1e-15);
        assert!(rcond_symmetric(&Matrix2::new(f64::NAN, 0.0, 0.0, 1.0)).is_nan());
        let r = rcond_symmetric(&Matrix2::new(2.0, 1.0, 1.0, 2.0));
        assert!((r - 1.0 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn names_are_the_serde_names() {
        for m in StrainMethod::ALL {
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{}\"", m.as_str()));
        }
        for f in [
            StrainFlag::Ok,
            StrainFlag::TooFew,
            StrainFlag::Singular,
            StrainFlag::NoNeighbour,
            StrainFlag::OneSided,
        ] {
            assert_eq!(serde_json::to_string(&f).unwrap(), format!("\"{}\"", f.as_str()));
        }
    }
}
