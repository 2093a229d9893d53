//! The narrow phase: intersection of two convex polygons (SPEC §2).
//!
//! # Algorithm
//!
//! Sutherland–Hodgman clipping of A by the half-planes of B's edges, with three savings that
//! matter because the typical contact in a pile is a small overlap (~1 % of a particle's area)
//! near one corner or edge:
//!
//! 1. Each polygon's *facing edge* is found: the edge whose outward unit normal points most
//!    nearly towards the other polygon's mean vertex. B's vertices are tested against A's
//!    facing edge and A's vertices against B's; if either set lies entirely on or outside the
//!    other's edge line, that line separates the polygons (rejection after 2(n+m) cheap
//!    evaluations). Otherwise A is clipped by B's facing edge first, which usually cuts it down
//!    to a few vertices at once.
//! 2. With H_A the inner half-plane of A's facing edge, A ⊆ H_A gives A ∩ B = A ∩ (B ∩ H_A),
//!    and the convex polygon B ∩ H_A is the intersection of H_A with the half-planes of only
//!    those edges of B that have an end strictly inside H_A. The other edges of B are skipped:
//!    they cannot cut the result (and H_A itself cannot cut A).
//! 3. A clip whose every vertex is inside is skipped; a clip whose every vertex is on or outside
//!    the line returns [`Overlap::Separate`] at once.
//!
//! Cost is O(n + m + k·s) for a result of k vertices cut by s edges, instead of O(n·m).
//! O'Rourke's linear-time algorithm was not chosen: for 6–8-gons it has no asymptotic
//! advantage left, and its degenerate cases (shared edges, corner on edge) are much harder to
//! get right.
//!
//! # Crossing points
//!
//! Every vertex of the clipped polygon remembers whether the edge arriving at it lies on the
//! boundary of A or on a line of B. The overlap boundary then reads as alternating arcs of ∂A
//! and ∂B; a vertex where it switches from one to the other lies on both boundaries, and these
//! switch vertices are the crossing points. Degenerate contacts need no special code: a corner
//! of A that touches ∂B without crossing it is not a switch vertex; an edge shared by A and B
//! counts as part of ∂A; with more than two switch vertices the two farthest apart are taken.
//! A clipping step never emits an intersection point coinciding exactly with an existing vertex
//! (a vertex exactly on the line is classed as inside and kept as it is), so no zero-length
//! edges arise from exact touching.
//!
//! # Numerical safety
//!
//! Intersections are interpolated only between points with strictly opposite signs, so no
//! division by zero occurs. The overlap's area and centroid are summed relative to its first
//! vertex (no cancellation in world coordinates). An area below round-off (see
//! [`Overlap::Separate`]) counts as touching. Buffers are fixed-size stack arrays with bounds
//! that cannot overflow for convex input; for pathological input (non-convex, NaN) the result
//! is wrong but the function neither panics in release builds nor reads out of bounds.

use super::MAX_VERTICES;
use crate::math::{cross, Vec2};

/// Vertex capacity of the clipping buffers. The intersection of two convex polygons has at
/// most n + m ≤ 2·`MAX_VERTICES` corners; the rest is head-room for round-off on nearly
/// collinear vertices.
const CAP: usize = 3 * MAX_VERTICES;

/// Relative round-off threshold on the overlap area: twice the area below
/// `AREA_TOL·L·(L + |o|)` counts as zero, with L the overlap's extent and |o| the magnitude of
/// its coordinates (both max-norm, m). 128 ulps of each coordinate, over the whole extent.
const AREA_TOL: f64 = 128.0 * f64::EPSILON;

/// Shape of the intersection P_A ∩ P_B of two overlapping convex polygons (SPEC §2).
///
/// All quantities are in the world frame of the input polygons.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlapGeometry {
    /// Overlap area A by the shoelace formula, m² (always > 0).
    pub area: f64,
    /// Centroid of the overlap polygon, m (the book code's contact point).
    pub centroid: Vec2,
    /// First boundary crossing point, m: where the boundary of A, traversed counter-clockwise,
    /// enters B (generic case; with more than two crossings, one of the two farthest apart).
    pub c1: Vec2,
    /// Second boundary crossing point, m: where the boundary of A leaves B. In the generic
    /// case the direction from A into B is the right-hand normal of c2 − c1.
    pub c2: Vec2,
}

/// Result of the narrow phase for one pair of convex polygons.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Overlap {
    /// The polygons are disjoint or only touch: the overlap area is zero to round-off (twice
    /// the area ≤ 128·ε·L·(L + |coordinates|), L the overlap's extent; for 7 mm particles at
    /// 1 m from the origin about 2e-16 m², a millionth of a millionth of a particle's area).
    Separate,
    /// The boundaries cross and the overlap has positive area.
    Overlapping(OverlapGeometry),
    /// The overlap has positive area but the boundaries do not cross: one polygon lies inside
    /// the other. In a simulation this means the time step was too large (SPEC §4).
    Contained,
}

/// Intersection of two convex polygons in the world frame: area, centroid and boundary
/// crossing points (SPEC §2), computed without heap allocation.
///
/// `a` and `b` must be convex and counter-clockwise with 3..=[`MAX_VERTICES`] corners each
/// (checked by `debug_assert!` only). The result does not depend on the order of the arguments
/// beyond round-off, except that c1 and c2 are defined relative to A (see [`OverlapGeometry`])
/// and, in degenerate contacts (shared edges), which points count as crossings: a shared edge
/// counts as part of ∂A. The caller is expected to have tested bounding circles already; this
/// function rejects most remaining separated pairs after 2(n+m) edge-line evaluations.
pub fn overlap_polygon_polygon(a: &[Vec2], b: &[Vec2]) -> Overlap {
    let n = a.len();
    let m = b.len();
    debug_assert!((3..=MAX_VERTICES).contains(&n), "polygon A has {n} corners");
    debug_assert!((3..=MAX_VERTICES).contains(&m), "polygon B has {m} corners");
    if n < 3 || m < 3 || n > MAX_VERTICES || m > MAX_VERTICES {
        return Overlap::Separate;
    }

    let ca = mean(a);
    let cb = mean(b);
    let ia = facing_edge(a, cb - ca);
    let jb = facing_edge(b, ca - cb);

    // B's corners against the line of A's facing edge: separation test, and the set of B's
    // edges that can cut the result (those with an end strictly inside).
    let pa = a[ia];
    let ea = a[next(ia, n)] - pa;
    let mut db = [0.0; MAX_VERTICES];
    let mut db_max = f64::NEG_INFINITY;
    for (d, v) in db.iter_mut().zip(b) {
        *d = cross(ea, v - pa);
        db_max = db_max.max(*d);
    }
    if db_max <= 0.0 || db_max.is_nan() {
        return Overlap::Separate;
    }

    // A's corners against the line of B's facing edge: separation test and first clip.
    let pb = b[jb];
    let eb = b[next(jb, m)] - pb;
    let mut d = [0.0; CAP];
    let mut da_max = f64::NEG_INFINITY;
    for (dk, v) in d.iter_mut().zip(a) {
        *dk = cross(eb, v - pb);
        da_max = da_max.max(*dk);
    }
    if da_max <= 0.0 || da_max.is_nan() {
        return Overlap::Separate;
    }

    let mut ring1 = Ring::new();
    let mut ring2 = Ring::new();
    clip(a, &ALL_ON_A[..n], &d[..n], &mut ring1);
    let mut src = &mut ring1;
    let mut dst = &mut ring2;

    let mut j = jb;
    for _ in 1..m {
        j = next(j, m);
        let j1 = next(j, m);
        if !(db[j] > 0.0 || db[j1] > 0.0) {
            continue; // this edge of B lies outside A's facing half-plane: it cannot cut
        }
        let p = b[j];
        let e = b[j1] - p;
        let len = src.len;
        let mut d_min = f64::INFINITY;
        let mut d_max = f64::NEG_INFINITY;
        for (dk, v) in d[..len].iter_mut().zip(&src.pts[..len]) {
            *dk = cross(e, v - p);
            d_min = d_min.min(*dk);
            d_max = d_max.max(*dk);
        }
        if d_min >= 0.0 {
            continue; // nothing outside this edge
        }
        if d_max <= 0.0 || d_max.is_nan() {
            return Overlap::Separate;
        }
        clip(&src.pts[..len], &src.on_a[..len], &d[..len], dst);
        std::mem::swap(&mut src, &mut dst);
    }
    finish(src)
}

/// Provenance of the original edges of A: all on ∂A.
const ALL_ON_A: [bool; MAX_VERTICES] = [true; MAX_VERTICES];

/// A polygon under clipping. `on_a[k]` says whether the edge arriving at vertex k (from vertex
/// k − 1, cyclically) lies on the boundary of A; otherwise it lies on a line of B.
struct Ring {
    pts: [Vec2; CAP],
    on_a: [bool; CAP],
    len: usize,
}

impl Ring {
    #[inline(always)]
    fn new() -> Self {
        Self { pts: [Vec2::zeros(); CAP], on_a: [false; CAP], len: 0 }
    }

    #[inline(always)]
    fn push(&mut self, p: Vec2, on_a: bool) {
        if self.len < CAP {
            self.pts[self.len] = p;
            self.on_a[self.len] = on_a;
            self.len += 1;
        }
    }
}

#[inline(always)]
fn next(i: usize, n: usize) -> usize {
    if i + 1 == n {
        0
    } else {
        i + 1
    }
}

#[inline(always)]
fn mean(v: &[Vec2]) -> Vec2 {
    v.iter().fold(Vec2::zeros(), |s, p| s + p) / v.len() as f64
}

/// Index j of the edge v[j] → v[j+1] whose outward unit normal has the largest component along
/// `dir` (ties and NaN: the first).
#[inline(always)]
fn facing_edge(v: &[Vec2], dir: Vec2) -> usize {
    let n = v.len();
    let mut best = 0;
    let mut best_score = f64::NEG_INFINITY;
    let mut prev = v[n - 1];
    for (k, &w) in v.iter().enumerate() {
        // Edge prev → w is edge k − 1; its outward normal is (e.y, −e.x) for a CCW polygon.
        let e = w - prev;
        let s = cross(dir, e);
        // sign-preserving square of the normalised projection, no square root needed
        let score = s * s.abs() / e.norm_squared();
        if score > best_score {
            best_score = score;
            best = k;
        }
        prev = w;
    }
    if best == 0 {
        n - 1
    } else {
        best - 1
    }
}

/// One Sutherland–Hodgman step: keeps the part of `src` where `d ≥ 0` (inside the clip line),
/// `d[k]` being vertex k's signed distance (scaled) from that line. New edges along the line
/// are marked as not on ∂A.
#[inline(always)]
fn clip(src: &[Vec2], src_on_a: &[bool], d: &[f64], dst: &mut Ring) {
    dst.len = 0;
    let n = src.len();
    let mut u = src[n - 1];
    let mut du = d[n - 1];
    for ((&w, &dw), &on_a) in src.iter().zip(d).zip(src_on_a) {
        if du >= 0.0 {
            if dw >= 0.0 {
                dst.push(w, on_a);
            } else if du > 0.0 {
                // leaving: the edge u → w is cut; the part before the cut keeps its provenance
                dst.push(u + (w - u) * (du / (du - dw)), on_a);
            }
            // du == 0 and dw < 0: leaving exactly at u, which is already kept
        } else if dw > 0.0 {
            // entering: the new edge along the clip line arrives at the cut point
            dst.push(u + (w - u) * (du / (du - dw)), false);
            dst.push(w, on_a);
        } else if dw == 0.0 {
            // entering exactly at w
            dst.push(w, false);
        }
        u = w;
        du = dw;
    }
}

/// Area, centroid and crossing points of the final clipped polygon.
#[inline(always)]
fn finish(r: &Ring) -> Overlap {
    let len = r.len;
    if len < 3 {
        return Overlap::Separate;
    }
    let pts = &r.pts[..len];
    let on_a = &r.on_a[..len];

    // Shoelace as a fan of triangles from the first vertex o.
    let o = pts[0];
    let mut area2 = 0.0;
    let mut moment = Vec2::zeros();
    let mut extent: f64 = 0.0;
    let mut p = pts[1] - o;
    for &w in &pts[2..] {
        let q = w - o;
        let c = cross(p, q);
        area2 += c;
        moment += (p + q) * c;
        extent = extent.max(p.x.abs()).max(p.y.abs());
        p = q;
    }
    extent = extent.max(p.x.abs()).max(p.y.abs());
    let magnitude = o.x.abs().max(o.y.abs());
    // also rejects NaN
    if !(area2 > AREA_TOL * extent * (extent + magnitude)) {
        return Overlap::Separate;
    }
    let area = 0.5 * area2;
    let centroid = o + moment / (3.0 * area2);

    // Switch vertices: the arriving edge and the leaving edge lie on different boundaries.
    let mut count = 0;
    let mut first = [0usize; 2];
    let mut prev_on_a = on_a[len - 1];
    for k in 0..len {
        // vertex k − 1 (cyclic) switches when edge (k−2 → k−1) and edge (k−1 → k) differ
        if on_a[k] != prev_on_a {
            if count < 2 {
                first[count] = if k == 0 { len - 1 } else { k - 1 };
            }
            count += 1;
        }
        prev_on_a = on_a[k];
    }
    if count == 0 {
        return Overlap::Contained;
    }
    let (i1, i2) = if count == 2 { (first[0], first[1]) } else { farthest_switches(pts, on_a) };
    // c1: where ∂A enters B, i.e. the edge arriving at it is on ∂B and the one leaving on ∂A
    let (i1, i2) = if on_a[i1] && !on_a[i2] { (i2, i1) } else { (i1, i2) };
    Overlap::Overlapping(OverlapGeometry { area, centroid, c1: pts[i1], c2: pts[i2] })
}

/// The two switch vertices farthest apart (more than two crossings: rare, degenerate or deep
/// contacts). Called only when there are at least two switch vertices.
#[cold]
fn farthest_switches(pts: &[Vec2], on_a: &[bool]) -> (usize, usize) {
    let len = pts.len();
    let is_switch = |k: usize| on_a[k] != on_a[next(k, len)];
    let mut best = (0, 0);
    let mut best_d2 = -1.0;
    for i in (0..len).filter(|&i| is_switch(i)) {
        for j in (i + 1..len).filter(|&j| is_switch(j)) {
            let d2 = (pts[j] - pts[i]).norm_squared();
            if d2 > best_d2 {
                best_d2 = d2;
                best = (i, j);
            }
        }
    }
    best
}
