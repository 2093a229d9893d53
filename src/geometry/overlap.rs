//! The narrow phase: intersection of two convex polygons (SPEC §2).
//!
//! # Algorithm
//!
//! Sutherland–Hodgman clipping of A by the half-planes of B's edges, with three savings that
//! matter because the typical contact in a pile is a small overlap (~1 % of a particle's area)
//! near one corner or edge:
//!
//! 1. Cheap separating-axis tests first. With u the direction between the polygons' mean
//!    vertices, each polygon's support vertex along ±u gives its extent along the line of
//!    centres (the first candidate axis) and its *facing edge*: of the two edges at the support
//!    vertex, the one whose outward unit normal is closer to ±u. B's corners are tested against
//!    A's facing edge line and A's corners against B's (two more candidate axes). A pair whose
//!    bounding circles overlap but whose polygons do not is almost always rejected here, after
//!    about 3(n + m) dot or cross products. Otherwise A is clipped by B's facing edge first,
//!    which usually cuts it down to a few vertices at once.
//! 2. With H_A the inner half-plane of A's facing edge, A ⊆ H_A gives A ∩ B = A ∩ (B ∩ H_A),
//!    and the convex polygon B ∩ H_A is the intersection of H_A with the half-planes of only
//!    those edges of B that have an end strictly inside H_A. The other edges of B are skipped:
//!    they cannot cut the result (and H_A itself cannot cut A).
//! 3. A clip whose every vertex is inside is skipped; a clip whose every vertex is on or outside
//!    the line returns [`Overlap::Separate`] at once.
//!
//! Cost is O(n + m + k·s) for a result of k vertices cut by s edges, instead of O(n·m); for
//! the paper's 6–8-gons at 1 % overlap, k ≈ 3.4 and s ≈ 0.8 on average. O'Rourke's
//! linear-time algorithm was not chosen: it has no asymptotic advantage over this, and its
//! degenerate cases (shared edges, corner on edge) are much harder to get right. Scratch
//! memory is two uninitialised stack buffers of [`MAX_VERTICES`]-derived capacity, and the
//! edge provenance below is a bit mask.
//!
//! # Temporal coherence
//!
//! A contact in a resting pile keeps the same bounding edges for thousands of steps. Every
//! generic overlap (two proper crossings) is therefore computed by one routine from its
//! [`Topology`], the four edges that cross, which the caller keeps in the pair's
//! [`SupportHint`]: next step the routine first verifies the remembered topology with robust
//! sign tests (two crossing edge pairs and the corners between them, about 15 cross
//! products) and only on failure does the search below run. The search ends in the same
//! routine, so the two paths give the same bits (see [`Topology`] for why at most one
//! topology can pass); degenerate contacts, which no topology passes, keep the clip's own
//! answer. On the bench heap 99.97 % of touching pair-steps take the short path.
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

use std::mem::MaybeUninit;

use super::MAX_VERTICES;
use crate::math::{cross, Vec2};

/// Vertex capacity of the clipping buffers. The intersection of two convex polygons has at
/// most n + m ≤ 2·`MAX_VERTICES` corners; the rest is head-room for round-off on nearly
/// collinear vertices. At most 64: provenance is kept in a `u64` bit mask.
const CAP: usize = 3 * MAX_VERTICES;
const _: () = assert!(CAP <= 64 && MAX_VERTICES <= 32);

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
    /// 1 m from the origin about 2e-16 m², or 5e-12 of a particle's area).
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
/// (checked by `debug_assert!` only; in release builds a corner count out of range gives
/// [`Overlap::Separate`]). The result does not depend on the order of the arguments beyond
/// round-off, except that c1 and c2 are defined relative to A (see [`OverlapGeometry`]) and,
/// in exactly degenerate contacts, which points count as crossings: an edge shared by both
/// polygons counts as part of ∂A, so a polygon inside the other and sharing edges with it is
/// [`Overlap::Contained`] as A but overlapping (crossings at the ends of its free edges) as B.
/// The caller is expected to have tested bounding circles already; this function rejects most
/// remaining separated pairs with three cheap separating-axis tests (see the module docs).
pub fn overlap_polygon_polygon(a: &[Vec2], b: &[Vec2]) -> Overlap {
    if a.is_empty() || b.is_empty() {
        return Overlap::Separate;
    }
    overlap_with_hint(a, b, mean(a), mean(b), &mut SupportHint::default())
}

/// What the narrow phase of one pair found last time: where its support searches ended (the
/// support vertex of A along x_B − x_A and of B along the opposite direction) and, for a pair
/// found apart, the edge that separated it. Any value gives the same result (the searches climb
/// from it to the same vertex a full scan finds; a remembered edge is trusted only where it
/// still separates the polygons by a clear margin, and then every path answers `Separate`), so
/// a hint is pure speed: it need not be stored with the state, and a stale or reset one costs
/// only a longer search.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SupportHint {
    pub a: u8,
    pub b: u8,
    /// 0: none; 1 + k: edge k of A (corner k → k + 1); 1 + MAX_VERTICES + k: edge k of B.
    pub separating: u8,
    /// For a pair found touching: the edges that bounded its overlap (see [`Topology`]).
    pub topology: Option<Topology>,
}

/// The combinatorial shape of a generic overlap of two convex polygons: ∂A enters B where
/// edge `enter_a` of A (corner k → k + 1) crosses edge `enter_b` of B, and leaves B where edge
/// `leave_a` of A crosses edge `leave_b` of B. The overlap polygon is then
/// c1, A's corners enter_a + 1 ..= leave_a, c2, B's corners leave_b + 1 ..= enter_b (cyclic;
/// a chain is empty when its two edge indices are equal).
///
/// The narrow phase computes every generic overlap from its topology by one routine
/// ([`overlap_by_topology`]), whether the topology was found by clipping or remembered from the
/// step before, so remembering it skips the search and never changes a bit of the result.
/// The routine accepts a topology only when all the sign tests that define it hold by more
/// than [`ROBUST_MARGIN`], far above their round-off: at most one topology can pass (in
/// exact arithmetic the boundaries then cross exactly twice, properly, at edges the topology
/// names), so the search finds the same one whenever a remembered one passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topology {
    pub enter_a: u8,
    pub enter_b: u8,
    pub leave_a: u8,
    pub leave_b: u8,
}

/// Distance, m, by which every sign test that decides an answer without the full search must
/// hold: a remembered separating edge, the robust separating-axis tests and every test of
/// [`Topology`]. Far above the round-off of the tests (cross products of coordinate
/// differences: ≈ 1e-17 m for 7 mm polygons, independent of where they are; a projection of
/// world coordinates: ≈ 1e-15 m within a few metres of the origin), far below any overlap the
/// contact law resolves. A pair closer than this to a decision goes the slow, exact way.
const ROBUST_MARGIN: f64 = 1e-12;

/// The margin of [`ROBUST_MARGIN`] for a cross product with edge vector `e` (which is |e|
/// times a signed distance): |e.x| + |e.y| ≥ |e|.
#[inline(always)]
fn robust(e: Vec2) -> f64 {
    ROBUST_MARGIN * (e.x.abs() + e.y.abs())
}

/// True when every corner of `other` lies beyond the line of edge `k` of `poly` by more than
/// [`ROBUST_MARGIN`]: the polygons are then disjoint.
#[inline(always)]
fn edge_separates(poly: &[Vec2], k: usize, other: &[Vec2]) -> bool {
    if k >= poly.len() {
        return false;
    }
    let p = poly[k];
    let e = poly[next(k, poly.len())] - p;
    let limit = -robust(e);
    other.iter().all(|v| cross(e, v - p) < limit)
}

/// True when `v` lies inside every edge line of `poly` by more than [`ROBUST_MARGIN`].
#[inline(always)]
fn strictly_inside(poly: &[Vec2], v: Vec2) -> bool {
    let n = poly.len();
    let mut p = poly[n - 1];
    // False on NaN too: the comparison fails.
    poly.iter().all(|&q| {
        let e = q - p;
        let inside = cross(e, v - p) > robust(e);
        p = q;
        inside
    })
}

/// True when `v` lies inside the triangle of edge `k` of `poly` (corner k → k + 1) and the
/// point `centre` strictly inside `poly`, by more than [`ROBUST_MARGIN`] from each of its three
/// lines: a sufficient test for `v` strictly inside `poly` (the open triangle lies in the
/// interior of a convex polygon), of three cross products instead of one per edge. A contact's
/// corner usually lies in the triangle of the edge it crosses.
#[inline(always)]
fn inside_wedge(poly: &[Vec2], centre: Vec2, k: usize, v: Vec2) -> bool {
    let (r, s) = (poly[k], poly[next(k, poly.len())]);
    let e = s - r;
    let (dr, ds, w) = (r - centre, s - centre, v - centre);
    cross(e, v - r) > robust(e) && cross(dr, w) > robust(dr) && cross(ds, w) < -robust(ds)
}

/// [`overlap_polygon_polygon`] with the direction between the polygons taken from two points
/// inside them (`inside_a`, `inside_b`, e.g. their centres of mass, m) and the support searches
/// started from `hint` (updated). The result is a pure function of `a`, `b`, `inside_a` and
/// `inside_b`; the hint changes only the time it takes.
#[inline(always)]
pub fn overlap_with_hint(
    a: &[Vec2],
    b: &[Vec2],
    inside_a: Vec2,
    inside_b: Vec2,
    hint: &mut SupportHint,
) -> Overlap {
    let n = a.len();
    let m = b.len();
    debug_assert!((3..=MAX_VERTICES).contains(&n), "polygon A has {n} corners");
    debug_assert!((3..=MAX_VERTICES).contains(&m), "polygon B has {m} corners");
    if n < 3 || m < 3 || n > MAX_VERTICES || m > MAX_VERTICES {
        return Overlap::Separate;
    }

    // A pair that touched is most often still touching across the same edges.
    if let Some(t) = hint.topology {
        if let Some(result) = overlap_by_topology(a, b, inside_a, inside_b, t) {
            return result;
        }
        hint.topology = None;
    }
    // A pair that was apart is most often still apart, behind the same edge.
    let sep = usize::from(hint.separating);
    if sep > 0 {
        let separated = if sep <= MAX_VERTICES {
            edge_separates(a, sep - 1, b)
        } else {
            edge_separates(b, sep - 1 - MAX_VERTICES, a)
        };
        if separated {
            return Overlap::Separate;
        }
        hint.separating = 0;
    }
    search(a, b, inside_a, inside_b, hint)
}

/// The full narrow phase (module docs), for a pair whose hint did not decide it. Every answer
/// it gives without [`overlap_by_topology`] is either robust (a separation by more than
/// [`ROBUST_MARGIN`], which no topology can coexist with) or given by [`settle`] after it
/// has tried every topology.
#[inline(never)]
fn search(
    a: &[Vec2],
    b: &[Vec2],
    inside_a: Vec2,
    inside_b: Vec2,
    hint: &mut SupportHint,
) -> Overlap {
    let n = a.len();
    let m = b.len();
    let u = inside_b - inside_a;
    let (ka, reach_a) = support(a, u, usize::from(hint.a));
    let (kb, reach_b) = support(b, -u, usize::from(hint.b));
    // Both below MAX_VERTICES ≤ 32.
    (hint.a, hint.b) = (ka as u8, kb as u8);
    // The line of centres is a candidate separating axis too, and it comes for free: the
    // polygons' extents along it are the support values just found.
    let ia = facing_edge(a, u, ka);
    let jb = facing_edge(b, -u, kb);
    if reach_a + reach_b < 0.0 {
        if reach_a + reach_b < -robust(u) {
            // Remember a facing edge that separates too, if one does: next step's test of
            // it is cheaper than this search.
            if edge_separates(a, ia, b) {
                hint.separating = (1 + ia) as u8;
            } else if edge_separates(b, jb, a) {
                hint.separating = (1 + MAX_VERTICES + jb) as u8;
            }
            return Overlap::Separate;
        }
        return settle(a, b, inside_a, inside_b, hint, Overlap::Separate);
    }

    // B's corners against the line of A's facing edge: separation test, and the set of B's
    // edges that can cut the result (those with an end strictly inside).
    let pa = a[ia];
    let ea = a[next(ia, n)] - pa;
    let mut b_inside: u32 = 0; // bit k: corner k of B strictly inside
    for (k, v) in b.iter().enumerate() {
        b_inside |= u32::from(cross(ea, v - pa) > 0.0) << k;
    }
    if b_inside == 0 {
        if edge_separates(a, ia, b) {
            hint.separating = (1 + ia) as u8;
            return Overlap::Separate;
        }
        return settle(a, b, inside_a, inside_b, hint, Overlap::Separate);
    }
    // bit j: edge j (corner j → corner j+1) has an end strictly inside
    let mut cutting = b_inside | (b_inside >> 1) | ((b_inside & 1) << (m - 1));

    // A's corners against the line of B's facing edge: separation test and first clip, from
    // the same signed distances.
    let pb = b[jb];
    let eb = b[next(jb, m)] - pb;
    let mut side = Distances::new();
    let mut any_inside = false;
    for (d, v) in side.slots().iter_mut().zip(a) {
        let dv = cross(eb, v - pb);
        d.write(dv);
        any_inside |= dv > 0.0;
    }
    if !any_inside {
        if edge_separates(b, jb, a) {
            hint.separating = (1 + MAX_VERTICES + jb) as u8;
            return Overlap::Separate;
        }
        return settle(a, b, inside_a, inside_b, hint, Overlap::Separate);
    }
    let mut ring1 = Buffer::new();
    let mut ring2 = Buffer::new();
    clip::<true>(a, side.filled(n), 0, &[], jb as u8, &mut ring1);
    let mut src = &mut ring1;
    let mut dst = &mut ring2;

    cutting &= !(1 << jb);
    while cutting != 0 {
        let j = cutting.trailing_zeros() as usize;
        cutting &= cutting - 1;
        let p = b[j];
        let e = b[next(j, m)] - p;
        let len = src.len;
        let mut d_min = f64::INFINITY;
        let mut d_max = f64::NEG_INFINITY;
        for (d, v) in side.slots().iter_mut().zip(src.as_slice()) {
            let dv = cross(e, v - p);
            d.write(dv);
            d_min = d_min.min(dv);
            d_max = d_max.max(dv);
        }
        if d_min >= 0.0 {
            continue; // nothing outside this edge
        }
        if d_max <= 0.0 || d_max.is_nan() {
            return separated(a, b, inside_a, inside_b, hint);
        }
        clip::<false>(src.as_slice(), side.filled(len), src.on_a, &src.edge[..len], j as u8, dst);
        std::mem::swap(&mut src, &mut dst);
    }
    if let Some(t) = src.topology() {
        if let Some(result) = overlap_by_topology(a, b, inside_a, inside_b, t) {
            hint.topology = Some(t);
            return result;
        }
    }
    match finish(src.as_slice(), src.on_a) {
        Overlap::Separate => separated(a, b, inside_a, inside_b, hint),
        other => settle(a, b, inside_a, inside_b, hint, other),
    }
}

/// A pair the search found apart: remembers an edge that separates it by more than
/// [`ROBUST_MARGIN`] (the polygons are convex, so one of their edges separates them if they
/// are disjoint) and answers `Separate`; without one, [`settle`] decides.
#[cold]
#[inline(never)]
fn separated(
    a: &[Vec2],
    b: &[Vec2],
    inside_a: Vec2,
    inside_b: Vec2,
    hint: &mut SupportHint,
) -> Overlap {
    if let Some(k) = (0..a.len()).find(|&k| edge_separates(a, k, b)) {
        hint.separating = (1 + k) as u8;
        return Overlap::Separate;
    }
    if let Some(k) = (0..b.len()).find(|&k| edge_separates(b, k, a)) {
        hint.separating = (1 + MAX_VERTICES + k) as u8;
        return Overlap::Separate;
    }
    settle(a, b, inside_a, inside_b, hint, Overlap::Separate)
}

/// The answer for a pair that is neither robustly apart nor generic on the clip's evidence
/// (degenerate or nearly degenerate contacts, more than two crossings, containment): every
/// topology whose crossings pass the robust sign tests is tried, so that one that passes is
/// found whatever the clip did; without one, the clip's own answer `fallback` stands.
#[cold]
#[inline(never)]
fn settle(
    a: &[Vec2],
    b: &[Vec2],
    inside_a: Vec2,
    inside_b: Vec2,
    hint: &mut SupportHint,
    fallback: Overlap,
) -> Overlap {
    let (n, m) = (a.len(), b.len());
    const MAX_CROSSINGS: usize = 2 * MAX_VERTICES;
    let mut enter = [(0u8, 0u8); MAX_CROSSINGS];
    let mut leave = [(0u8, 0u8); MAX_CROSSINGS];
    let (mut n_enter, mut n_leave) = (0, 0);
    for i in 0..n {
        let (p, q) = (a[i], a[next(i, n)]);
        let ea = q - p;
        let ma = robust(ea);
        for j in 0..m {
            let (r, s) = (b[j], b[next(j, m)]);
            let eb = s - r;
            let mb = robust(eb);
            let (dp, dq) = (cross(eb, p - r), cross(eb, q - r));
            let (dr, ds) = (cross(ea, r - p), cross(ea, s - p));
            if dp < -mb && dq > mb && dr > ma && ds < -ma && n_enter < MAX_CROSSINGS {
                enter[n_enter] = (i as u8, j as u8);
                n_enter += 1;
            }
            if dp > mb && dq < -mb && dr < -ma && ds > ma && n_leave < MAX_CROSSINGS {
                leave[n_leave] = (i as u8, j as u8);
                n_leave += 1;
            }
        }
    }
    for &(enter_a, enter_b) in &enter[..n_enter] {
        for &(leave_a, leave_b) in &leave[..n_leave] {
            let t = Topology { enter_a, enter_b, leave_a, leave_b };
            if let Some(result) = overlap_by_topology(a, b, inside_a, inside_b, t) {
                hint.topology = Some(t);
                return result;
            }
        }
    }
    fallback
}

/// The overlap of `a` and `b` if its topology is `t` (see [`Topology`]); `None` unless every
/// sign test of `t` holds by more than [`ROBUST_MARGIN`]: both crossings proper, with their
/// four edge ends on the stated sides, and every corner of either chain strictly inside the
/// other polygon. The answer is then exact to round-off (in exact arithmetic those arcs of ∂A
/// inside B and of ∂B inside A close a curve on the boundary of A ∩ B, which is therefore
/// that curve). Its answer depends on `a`, `b`, `t` and the points `inside_a`, `inside_b`
/// strictly inside A and B (which only make the chains' corner tests cheaper) only.
#[inline(always)]
pub fn overlap_by_topology(
    a: &[Vec2],
    b: &[Vec2],
    inside_a: Vec2,
    inside_b: Vec2,
    t: Topology,
) -> Option<Overlap> {
    let (n, m) = (a.len(), b.len());
    let (i1, j1) = (usize::from(t.enter_a), usize::from(t.enter_b));
    let (i2, j2) = (usize::from(t.leave_a), usize::from(t.leave_b));
    if i1 >= n || i2 >= n || j1 >= m || j2 >= m || n > MAX_VERTICES || m > MAX_VERTICES {
        return None;
    }
    // The two usual shapes (97 % of the contacts of a settled heap), with the tests and
    // values the general code below would compute for them, each once.
    if j1 == j2 && i2 == next(i1, n) {
        return corner_of_a_in_edge_of_b(a, b, inside_b, i1, j1);
    }
    if i1 == i2 && j1 == next(j2, m) {
        return corner_of_b_in_edge_of_a(a, b, inside_a, i1, j2);
    }
    // c1: edge p1 → q1 of A enters B across edge r1 → s1 of B, which leaves A there.
    let (p1, q1, r1, s1) = (a[i1], a[next(i1, n)], b[j1], b[next(j1, m)]);
    let (ea1, eb1) = (q1 - p1, s1 - r1);
    let (ma1, mb1) = (robust(ea1), robust(eb1));
    let (out1, in1) = (cross(eb1, p1 - r1), cross(eb1, q1 - r1));
    if !(out1 < -mb1 && in1 > mb1 && cross(ea1, r1 - p1) > ma1 && cross(ea1, s1 - p1) < -ma1) {
        return None;
    }
    // c2: edge p2 → q2 of A leaves B across edge r2 → s2 of B, which enters A there.
    let (p2, q2, r2, s2) = (a[i2], a[next(i2, n)], b[j2], b[next(j2, m)]);
    let (ea2, eb2) = (q2 - p2, s2 - r2);
    let (ma2, mb2) = (robust(ea2), robust(eb2));
    let (in2, out2) = (cross(eb2, p2 - r2), cross(eb2, q2 - r2));
    if !(in2 > mb2 && out2 < -mb2 && cross(ea2, r2 - p2) < -ma2 && cross(ea2, s2 - p2) > ma2) {
        return None;
    }
    // The same interpolation as a clip of A's edge by B's edge line.
    let c1 = p1 + ea1 * (out1 / (out1 - in1));
    let mut fan = Fan::new(c1);
    if i1 != i2 {
        let mut k = next(i1, n);
        loop {
            let v = a[k];
            let inside = inside_wedge(b, inside_b, j1, v)
                || (j2 != j1 && inside_wedge(b, inside_b, j2, v))
                || strictly_inside(b, v);
            if !inside {
                return None;
            }
            fan.add(v);
            if k == i2 {
                break;
            }
            k = next(k, n);
        }
    }
    let c2 = p2 + ea2 * (in2 / (in2 - out2));
    fan.add(c2);
    if j1 != j2 {
        let mut l = next(j2, m);
        loop {
            let v = b[l];
            let inside = inside_wedge(a, inside_a, i1, v)
                || (i2 != i1 && inside_wedge(a, inside_a, i2, v))
                || strictly_inside(a, v);
            if !inside {
                return None;
            }
            fan.add(v);
            if l == j1 {
                break;
            }
            l = next(l, m);
        }
    }
    Some(fan.overlap(c1, c2))
}

/// [`overlap_by_topology`] for the topology (i, j, next(i), j): corner k = next(i) of A inside
/// B, both crossings on edge j of B. The same arithmetic, term by term, as the general code
/// (whose second crossing repeats the first's edge of B and A's corner k), so the same bits.
#[inline(always)]
fn corner_of_a_in_edge_of_b(
    a: &[Vec2],
    b: &[Vec2],
    inside_b: Vec2,
    i: usize,
    j: usize,
) -> Option<Overlap> {
    let k = next(i, a.len());
    let (p, v, q) = (a[i], a[k], a[next(k, a.len())]);
    let (r, s) = (b[j], b[next(j, b.len())]);
    let eb = s - r;
    let mb = robust(eb);
    let (d_p, d_v, d_q) = (cross(eb, p - r), cross(eb, v - r), cross(eb, q - r));
    let (e1, e2) = (v - p, q - v);
    let (m1, m2) = (robust(e1), robust(e2));
    let crossings = d_p < -mb
        && d_v > mb
        && cross(e1, r - p) > m1
        && cross(e1, s - p) < -m1
        && d_q < -mb
        && cross(e2, r - v) < -m2
        && cross(e2, s - v) > m2;
    if !(crossings && (inside_wedge(b, inside_b, j, v) || strictly_inside(b, v))) {
        return None;
    }
    let c1 = p + e1 * (d_p / (d_p - d_v));
    let c2 = v + e2 * (d_v / (d_v - d_q));
    Some(triangle([c1, v, c2], c1, c2))
}

/// [`overlap_by_topology`] for the topology (i, next(l), i, l): corner w = next(l) of B inside
/// A, both crossings on edge i of A; the same arithmetic as the general code, as
/// [`corner_of_a_in_edge_of_b`].
#[inline(always)]
fn corner_of_b_in_edge_of_a(
    a: &[Vec2],
    b: &[Vec2],
    inside_a: Vec2,
    i: usize,
    l: usize,
) -> Option<Overlap> {
    let j = next(l, b.len());
    let (p, q) = (a[i], a[next(i, a.len())]);
    let (r2, w, s1) = (b[l], b[j], b[next(j, b.len())]);
    let ea = q - p;
    let ma = robust(ea);
    let (eb1, eb2) = (s1 - w, w - r2);
    let (mb1, mb2) = (robust(eb1), robust(eb2));
    let (out1, in1) = (cross(eb1, p - w), cross(eb1, q - w));
    let (in2, out2) = (cross(eb2, p - r2), cross(eb2, q - r2));
    let w_side = cross(ea, w - p);
    let crossings = out1 < -mb1
        && in1 > mb1
        && w_side > ma
        && cross(ea, s1 - p) < -ma
        && in2 > mb2
        && out2 < -mb2
        && cross(ea, r2 - p) < -ma;
    if !(crossings && (inside_wedge(a, inside_a, i, w) || strictly_inside(a, w))) {
        return None;
    }
    let c1 = p + ea * (out1 / (out1 - in1));
    let c2 = p + ea * (in2 / (in2 - out2));
    Some(triangle([c1, c2, w], c1, c2))
}

/// The overlap whose polygon is the triangle `corners` (counter-clockwise, summed by [`Fan`]
/// as the general code sums it) with crossing points `c1` and `c2`.
#[inline(always)]
fn triangle(corners: [Vec2; 3], c1: Vec2, c2: Vec2) -> Overlap {
    let mut fan = Fan::new(corners[0]);
    fan.add(corners[1]);
    fan.add(corners[2]);
    fan.overlap(c1, c2)
}

/// A polygon under clipping: a fixed-capacity stack buffer whose unused tail is never
/// initialised (zeroing two full buffers cost about a tenth of an overlap test). Bit k of
/// `on_a` says whether the edge arriving at vertex k (from vertex k − 1, cyclically) lies on
/// the boundary of A; otherwise it lies on a line of B. `edge[k]` is that edge's index in A
/// or in B.
struct Buffer {
    pts: [MaybeUninit<Vec2>; CAP],
    edge: [MaybeUninit<u8>; CAP],
    on_a: u64,
    len: usize,
}

impl Buffer {
    #[inline(always)]
    fn new() -> Self {
        Self {
            pts: [const { MaybeUninit::uninit() }; CAP],
            edge: [const { MaybeUninit::uninit() }; CAP],
            on_a: 0,
            len: 0,
        }
    }

    /// Appends a vertex and the provenance of the edge arriving at it; beyond the capacity
    /// (impossible for convex input) the vertex is dropped.
    #[inline(always)]
    fn push(&mut self, v: Vec2, edge_on_a: bool, edge: u8) {
        if self.len < CAP {
            self.pts[self.len].write(v);
            self.edge[self.len].write(edge);
            self.on_a |= u64::from(edge_on_a) << self.len;
            self.len += 1;
        }
    }

    /// The topology of the clipped polygon when its boundary switches between ∂A and lines of
    /// B exactly twice (a candidate for [`overlap_by_topology`], which checks it).
    #[inline(always)]
    fn topology(&self) -> Option<Topology> {
        let len = self.len;
        if !(3..=CAP).contains(&len) {
            return None;
        }
        let full = u64::MAX >> (64 - len);
        let on_a = self.on_a & full;
        let leaving = ((on_a >> 1) | (on_a << (len - 1))) & full;
        let enters = leaving & !on_a; // arriving on a line of B, leaving along ∂A
        let leaves = on_a & !leaving;
        if enters.count_ones() != 1 || leaves.count_ones() != 1 {
            return None;
        }
        let (k1, k2) = (enters.trailing_zeros() as usize, leaves.trailing_zeros() as usize);
        // SAFETY: k1, k2 < len, and the first `len` ids were written by `push`.
        let id = |k: usize| unsafe { self.edge[k].assume_init() };
        Some(Topology {
            enter_a: id(next(k1, len)),
            enter_b: id(k1),
            leave_a: id(k2),
            leave_b: id(next(k2, len)),
        })
    }

    #[inline(always)]
    fn as_slice(&self) -> &[Vec2] {
        // SAFETY: `len ≤ CAP`, and the first `len` elements were written by `push` (`len` only
        // grows there, and `clip` resets it to 0); `MaybeUninit<Vec2>` has Vec2's layout.
        unsafe { std::slice::from_raw_parts(self.pts.as_ptr().cast::<Vec2>(), self.len) }
    }
}

/// Signed distances of a polygon's vertices to a clip line, in an uninitialised stack buffer
/// (zeroing it cost more than filling it).
struct Distances([MaybeUninit<f64>; CAP]);

impl Distances {
    #[inline(always)]
    fn new() -> Self {
        Self([const { MaybeUninit::uninit() }; CAP])
    }

    #[inline(always)]
    fn slots(&mut self) -> &mut [MaybeUninit<f64>; CAP] {
        &mut self.0
    }

    /// The first `len` distances; the caller has just written them through [`Self::slots`].
    #[inline(always)]
    fn filled(&self, len: usize) -> &[f64] {
        assert!(len <= CAP);
        // SAFETY: `len ≤ CAP`; both callers zip the slots with a polygon of `len` vertices
        // (≤ CAP: a Buffer or a checked input polygon) and write each of those slots first.
        unsafe { std::slice::from_raw_parts(self.0.as_ptr().cast::<f64>(), len) }
    }
}

const ORIGIN: Vec2 = Vec2::new(0.0, 0.0);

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
    v.iter().fold(ORIGIN, |s, p| s + p) / v.len() as f64
}

#[inline(always)]
fn prev(i: usize, n: usize) -> usize {
    if i == 0 {
        n - 1
    } else {
        i - 1
    }
}

/// Support vertex of `v` along `dir` and the support value max v·dir, found by climbing from
/// corner `start` (any index; out of range means 0). The result is exactly a full scan's: the
/// first index, in 0..n order, whose projection is the maximum. For a strictly convex polygon
/// the projections rise and fall once around the boundary, so a corner strictly higher than
/// both neighbours is the maximum; any exact tie with a neighbour falls back to the scan.
#[inline(always)]
fn support(v: &[Vec2], dir: Vec2, start: usize) -> (usize, f64) {
    let n = v.len();
    let mut k = if start < n { start } else { 0 };
    let mut best = v[k].dot(&dir);
    // Climb forward while strictly rising, then backward (at most n steps each: strictly
    // rising values cannot cycle, even for input that is not convex). The projections of k's
    // neighbours are kept for the tie test below.
    let mut s_next = best;
    for _ in 0..n {
        let f = next(k, n);
        s_next = v[f].dot(&dir);
        if s_next <= best {
            break;
        }
        (k, best) = (f, s_next);
    }
    let mut s_prev = best;
    for _ in 0..n {
        let b = prev(k, n);
        s_prev = v[b].dot(&dir);
        if s_prev <= best {
            break;
        }
        (s_next, k, best) = (best, b, s_prev);
    }
    if s_prev != best && s_next != best {
        return (k, best); // the usual case: a single support corner
    }
    // An exact tie with a neighbour (an edge exactly perpendicular to `dir`, or collinear
    // corners, where the climb can even stall at a minimum): a full scan decides.
    let mut k = 0;
    let mut best = v[0].dot(&dir);
    for (i, w) in v.iter().enumerate().skip(1) {
        let s = w.dot(&dir);
        if s > best {
            (k, best) = (i, s);
        }
    }
    (k, best)
}

/// Index j of the edge v[j] → v[j+1] whose outward unit normal has the largest component along
/// `dir`, of the two edges at the support vertex `k` in direction `dir`.
#[inline(always)]
fn facing_edge(v: &[Vec2], dir: Vec2, k: usize) -> usize {
    let n = v.len();
    let before = prev(k, n);
    let after = next(k, n);
    // Outward normal of a counter-clockwise edge e is (e.y, −e.x); its component along dir is
    // dir × e. Compare s0/|e0| with s1/|e1| without a square root or a division.
    let e0 = v[k] - v[before];
    let e1 = v[after] - v[k];
    let s0 = cross(dir, e0);
    let s1 = cross(dir, e1);
    if s0 * s0.abs() * e1.norm_squared() > s1 * s1.abs() * e0.norm_squared() {
        before
    } else {
        k
    }
}

/// One Sutherland–Hodgman step: replaces `dst` by the part of `src` on the inner side of
/// line `line` of B, given each vertex's signed distance `side[k]` to it (times the line's
/// length; ≥ 0 is inside, so a vertex exactly on the line counts as inside). Bit k of
/// `src_on_a` says whether the edge arriving at src[k] lies on ∂A and `src_edge[k]` is its
/// index in A or B (`SRC_IS_A`: `src` is A itself, all its edges are on ∂A and the one
/// arriving at corner k is edge k − 1); new edges along the line are not on ∂A.
#[inline(always)]
fn clip<const SRC_IS_A: bool>(
    src: &[Vec2],
    side: &[f64],
    src_on_a: u64,
    src_edge: &[MaybeUninit<u8>],
    line: u8,
    dst: &mut Buffer,
) {
    dst.len = 0;
    dst.on_a = 0;
    let n = src.len();
    let mut u = src[n - 1];
    let mut du = side[n - 1];
    for (k, (&w, &dw)) in src.iter().zip(side).enumerate() {
        let edge_on_a = SRC_IS_A || (src_on_a >> k) & 1 == 1;
        let id = if SRC_IS_A {
            prev(k, n) as u8
        } else {
            // SAFETY: `src_edge` holds the ids of a buffer's `n` written vertices.
            unsafe { src_edge[k].assume_init() }
        };
        if du >= 0.0 {
            if dw >= 0.0 {
                dst.push(w, edge_on_a, id);
            } else if du > 0.0 {
                // leaving: the edge u → w is cut; the part before the cut keeps its provenance
                dst.push(u + (w - u) * (du / (du - dw)), edge_on_a, id);
            }
            // du == 0 and dw < 0: leaving exactly at u, which is already kept
        } else if dw > 0.0 {
            // entering: the new edge along the clip line arrives at the cut point
            dst.push(u + (w - u) * (du / (du - dw)), false, line);
            dst.push(w, edge_on_a, id);
        } else if dw == 0.0 {
            // entering exactly at w
            dst.push(w, false, line);
        }
        u = w;
        du = dw;
    }
}

/// Twice-area test, area and centroid of a convex polygon, summed as a fan of triangles from
/// its first vertex; `None` when the area is zero to round-off (see [`Overlap::Separate`]).
#[inline(always)]
fn area_centroid(pts: &[Vec2]) -> Option<(f64, Vec2)> {
    let (&first, rest) = pts.split_first()?;
    let mut fan = Fan::new(first);
    rest.iter().for_each(|&w| fan.add(w));
    fan.area_centroid()
}

/// Area and first moment of a convex polygon summed vertex by vertex as a fan of triangles from
/// its first vertex, without storing the polygon: one arithmetic for the clipped polygon and
/// for the remembered-topology path, so that both give the same bits.
struct Fan {
    /// The first vertex, m.
    origin: Vec2,
    /// The last vertex added, relative to `origin`.
    last: Vec2,
    /// Vertices added so far, the first included (saturating at 3: only "fewer than 3" matters).
    count: u8,
    /// Twice the area so far, m².
    area2: f64,
    /// Σ (p + q)·(p × q) over the triangles so far, m³ (three times twice the first moment).
    moment: Vec2,
    /// Max-norm extent of the vertices before `last`, relative to `origin`, m.
    extent: f64,
}

impl Fan {
    #[inline(always)]
    fn new(origin: Vec2) -> Self {
        Self { origin, last: ORIGIN, count: 1, area2: 0.0, moment: ORIGIN, extent: 0.0 }
    }

    /// Adds the next vertex (counter-clockwise).
    #[inline(always)]
    fn add(&mut self, w: Vec2) {
        let q = w - self.origin;
        if self.count >= 2 {
            let p = self.last;
            let c = cross(p, q);
            self.area2 += c;
            self.moment += (p + q) * c;
            self.extent = self.extent.max(p.x.abs()).max(p.y.abs());
        }
        self.last = q;
        self.count = (self.count + 1).min(3);
    }

    /// Area (m²) and centroid (m) of the polygon added; `None` when it has fewer than three
    /// vertices or its area is zero to round-off (see [`Overlap::Separate`]).
    #[inline(always)]
    fn area_centroid(&self) -> Option<(f64, Vec2)> {
        if self.count < 3 {
            return None;
        }
        let (o, p, area2) = (self.origin, self.last, self.area2);
        let extent = self.extent.max(p.x.abs()).max(p.y.abs());
        let magnitude = o.x.abs().max(o.y.abs());
        if area2 <= AREA_TOL * extent * (extent + magnitude) || area2.is_nan() {
            return None;
        }
        Some((0.5 * area2, o + self.moment / (3.0 * area2)))
    }

    /// The overlap whose polygon was added, with crossing points `c1` and `c2`.
    #[inline(always)]
    fn overlap(&self, c1: Vec2, c2: Vec2) -> Overlap {
        match self.area_centroid() {
            Some((area, centroid)) => {
                Overlap::Overlapping(OverlapGeometry { area, centroid, c1, c2 })
            }
            None => Overlap::Separate,
        }
    }
}

/// Area, centroid and crossing points of the final clipped polygon; bit k of `on_a` says
/// whether the edge arriving at pts[k] lies on ∂A. Used only where no topology passes
/// [`overlap_by_topology`] (degenerate contacts, more than two crossings, containment).
fn finish(pts: &[Vec2], on_a: u64) -> Overlap {
    let len = pts.len();
    let Some((area, centroid)) = area_centroid(pts) else {
        return Overlap::Separate;
    };

    // Bit k of `switches`: the edges arriving at and leaving vertex k lie on different
    // boundaries (bit k and bit k+1 of `on_a` differ, cyclically).
    let full = u64::MAX >> (64 - len);
    let leaving = ((on_a >> 1) | (on_a << (len - 1))) & full;
    let switches = on_a ^ leaving;
    if switches == 0 {
        return Overlap::Contained;
    }
    let (i1, i2) = if switches.count_ones() == 2 {
        let i1 = switches.trailing_zeros() as usize;
        (i1, (switches & (switches - 1)).trailing_zeros() as usize)
    } else {
        farthest_switches(pts, switches)
    };
    // c1: where ∂A enters B, i.e. the edge leaving it is on ∂A
    let enters = |i: usize| (leaving >> i) & 1 == 1;
    let (i1, i2) = if enters(i2) && !enters(i1) { (i2, i1) } else { (i1, i2) };
    Overlap::Overlapping(OverlapGeometry { area, centroid, c1: pts[i1], c2: pts[i2] })
}

/// The two switch vertices farthest apart (more than two crossings: rare, degenerate or deep
/// contacts). Called only when there are at least two switch vertices.
#[cold]
fn farthest_switches(pts: &[Vec2], switches: u64) -> (usize, usize) {
    let mut best = (0, 0);
    let mut best_d2 = -1.0;
    let mut outer = switches;
    while outer != 0 {
        let i = outer.trailing_zeros() as usize;
        outer &= outer - 1;
        let mut inner = outer;
        while inner != 0 {
            let j = inner.trailing_zeros() as usize;
            inner &= inner - 1;
            let d2 = (pts[j] - pts[i]).norm_squared();
            if d2 > best_d2 {
                best_d2 = d2;
                best = (i, j);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::random_polygon;
    use crate::math::vec2;
    use crate::model::params::ShapeParams;
    use crate::model::rng::SimRng;

    /// The reference: first index of the maximal projection, by a full scan.
    fn scan(v: &[Vec2], dir: Vec2) -> (usize, f64) {
        let mut k = 0;
        for i in 1..v.len() {
            if v[i].dot(&dir) > v[k].dot(&dir) {
                k = i;
            }
        }
        (k, v[k].dot(&dir))
    }

    #[test]
    fn support_climbs_to_the_full_scan_answer_from_every_start() {
        let mut rng = SimRng::from_seed_u64(3);
        let shape = ShapeParams::default();
        for _ in 0..300 {
            let poly = random_polygon(&mut rng, &shape);
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let dir = vec2(crate::math::cos(angle), crate::math::sin(angle));
            for start in 0..poly.len() + 2 {
                assert_eq!(support(&poly, dir, start), scan(&poly, dir), "start {start}");
            }
        }
    }

    #[test]
    fn support_breaks_exact_ties_like_a_scan() {
        // Axis-aligned square and a rectangle with a collinear extra corner: edges exactly
        // perpendicular to the direction, including a run that wraps past the last corner.
        let square = [vec2(0.0, 0.0), vec2(1.0, 0.0), vec2(1.0, 1.0), vec2(0.0, 1.0)];
        let strip = [
            vec2(0.0, 0.0),
            vec2(2.0, 0.0),
            vec2(2.0, 1.0),
            vec2(1.0, 1.0),
            vec2(0.0, 1.0),
            vec2(0.0, 0.5),
        ];
        for poly in [&square[..], &strip[..]] {
            for dir in [vec2(1.0, 0.0), vec2(0.0, 1.0), vec2(-1.0, 0.0), vec2(0.0, -1.0)] {
                for start in 0..poly.len() {
                    assert_eq!(support(poly, dir, start), scan(poly, dir), "{dir:?} from {start}");
                }
            }
        }
    }

    #[test]
    fn the_result_does_not_depend_on_the_hint() {
        let mut rng = SimRng::from_seed_u64(5);
        let shape = ShapeParams::default();
        let mut touching = 0;
        for _ in 0..400 {
            let a = random_polygon(&mut rng, &shape);
            let b0 = random_polygon(&mut rng, &shape);
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let shift = vec2(crate::math::cos(angle), crate::math::sin(angle))
                * rng.uniform_in(0.5, 1.0)
                * 6.8e-3;
            let b: Vec<Vec2> = b0.iter().map(|v| v + shift).collect();
            let reference =
                overlap_with_hint(&a, &b, vec2(0.0, 0.0), shift, &mut SupportHint::default());
            touching += usize::from(matches!(reference, Overlap::Overlapping(_)));
            for ha in 0..a.len() as u8 {
                for hb in 0..b.len() as u8 {
                    // Every remembered separating edge too, of either polygon, right or wrong.
                    let edges = (0..a.len()).chain(MAX_VERTICES..MAX_VERTICES + b.len());
                    for separating in std::iter::once(0).chain(edges.map(|e| e as u8 + 1)) {
                        let mut hint = SupportHint { a: ha, b: hb, separating, topology: None };
                        let got = overlap_with_hint(&a, &b, vec2(0.0, 0.0), shift, &mut hint);
                        // Bit for bit: same variant, same area, centroid and crossings.
                        assert_eq!(format!("{got:?}"), format!("{reference:?}"));
                    }
                }
            }
        }
        assert!(touching > 50, "only {touching} of 400 pairs overlap: the test sees too few");
    }

    #[test]
    fn the_direction_between_the_polygons_changes_the_overlap_only_by_round_off() {
        // The engine takes the direction from the centres of mass, the plain function from the
        // vertex means: the facing edges, and so the clipping order, may differ, the geometry
        // may not.
        let mut rng = SimRng::from_seed_u64(9);
        let shape = ShapeParams::default();
        let (mut compared, mut worst) = (0, 0.0_f64);
        for _ in 0..4000 {
            let a = random_polygon(&mut rng, &shape); // centroid at the origin
            let b0 = random_polygon(&mut rng, &shape);
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let shift =
                vec2(0.3, 0.1) + vec2(crate::math::cos(angle), crate::math::sin(angle)) * 6.0e-3;
            let a: Vec<Vec2> = a.iter().map(|v| v + vec2(0.3, 0.1)).collect();
            let b: Vec<Vec2> = b0.iter().map(|v| v + shift).collect();
            let by_means = overlap_polygon_polygon(&a, &b);
            let by_centres =
                overlap_with_hint(&a, &b, vec2(0.3, 0.1), shift, &mut SupportHint::default());
            match (by_means, by_centres) {
                (Overlap::Overlapping(g), Overlap::Overlapping(h)) => {
                    compared += 1;
                    let scale = 6.8e-3;
                    worst = worst
                        .max((g.area - h.area).abs() / g.area)
                        .max((g.c1 - h.c1).norm() / scale)
                        .max((g.c2 - h.c2).norm() / scale)
                        .max((g.centroid - h.centroid).norm() / scale);
                }
                (g, h) => assert_eq!(g, h),
            }
        }
        assert!(compared > 1000, "only {compared} overlapping pairs");
        eprintln!("{compared} overlapping pairs, largest relative difference {worst:e}");
        assert!(worst < 1e-9, "largest relative difference {worst:e}");
    }

    /// Bit-exact rendering of an overlap result.
    fn bits(o: &Overlap) -> Vec<u64> {
        match o {
            Overlap::Separate => vec![0],
            Overlap::Contained => vec![1],
            Overlap::Overlapping(g) => [g.area, g.centroid.x, g.centroid.y, g.c1.x, g.c1.y]
                .into_iter()
                .chain([g.c2.x, g.c2.y])
                .map(f64::to_bits)
                .collect(),
        }
    }

    fn placed(poly: &[Vec2], angle: f64, at: Vec2) -> Vec<Vec2> {
        let (s, c) = crate::math::sin_cos(angle);
        poly.iter().map(|v| at + vec2(c * v.x - s * v.y, s * v.x + c * v.y)).collect()
    }

    /// Every topology (and no topology) as the remembered one, with every support start:
    /// the answer must be the fresh search's, bit for bit.
    fn assert_every_hint_agrees(a: &[Vec2], b: &[Vec2], xa: Vec2, xb: Vec2) -> Overlap {
        let reference = overlap_with_hint(a, b, xa, xb, &mut SupportHint::default());
        let (n, m) = (a.len() as u8, b.len() as u8);
        let mut passing = 0;
        for enter_a in 0..n {
            for enter_b in 0..m {
                for leave_a in 0..n {
                    for leave_b in 0..m {
                        let t = Topology { enter_a, enter_b, leave_a, leave_b };
                        passing += usize::from(overlap_by_topology(a, b, xa, xb, t).is_some());
                        let mut hint = SupportHint { topology: Some(t), ..Default::default() };
                        let got = overlap_with_hint(a, b, xa, xb, &mut hint);
                        assert_eq!(bits(&got), bits(&reference), "{t:?}: {got:?} {reference:?}");
                    }
                }
            }
        }
        assert!(passing <= 1, "{passing} topologies pass");
        reference
    }

    #[test]
    fn a_remembered_topology_never_changes_the_answer() {
        let mut rng = SimRng::from_seed_u64(17);
        let shape = ShapeParams::default();
        let mut touching = 0;
        for _ in 0..60 {
            let a = placed(&random_polygon(&mut rng, &shape), 0.3, vec2(0.4, 0.2));
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let dir = vec2(crate::math::cos(angle), crate::math::sin(angle));
            let xb = vec2(0.4, 0.2) + dir * rng.uniform_in(0.4, 0.9) * 6.8e-3;
            let b = placed(&random_polygon(&mut rng, &shape), angle, xb);
            let r = assert_every_hint_agrees(&a, &b, vec2(0.4, 0.2), xb);
            touching += usize::from(matches!(r, Overlap::Overlapping(_)));
        }
        assert!(touching > 20, "only {touching} of 60 pairs overlap");
    }

    #[test]
    fn degenerate_contacts_give_the_same_answer_with_any_remembered_topology() {
        let rect = |x0: f64, y0: f64, x1: f64, y1: f64| {
            vec![vec2(x0, y0), vec2(x1, y0), vec2(x1, y1), vec2(x0, y1)]
        };
        let square = rect(0.0, 0.0, 2.0, 2.0);
        let c = vec2(1.0, 1.0);
        let cases: Vec<(Vec<Vec2>, Vec<Vec2>)> = vec![
            // generic: rectangles crossing at two corners
            (rect(0.0, 0.0, 3.0, 2.0), rect(2.0, 1.0, 5.0, 4.0)),
            // collinear edges, overlapping
            (square.clone(), rect(1.0, 0.0, 3.0, 2.0)),
            // a shared edge, no overlap
            (square.clone(), rect(2.0, 0.0, 3.0, 2.0)),
            // a corner exactly on an edge, from inside and from outside
            (square.clone(), vec![vec2(1.0, 0.0), vec2(3.0, 1.0), vec2(1.0, 3.0)]),
            (square.clone(), vec![vec2(2.0, 1.0), vec2(3.0, 0.0), vec2(4.0, 1.0), vec2(3.0, 2.0)]),
            // a corner exactly on a corner
            (square.clone(), vec![vec2(2.0, 2.0), vec2(3.0, 2.0), vec2(2.0, 3.0)]),
            // polygon inside polygon, with and without shared edges; identical polygons
            (square.clone(), rect(0.5, 0.5, 1.5, 1.5)),
            (rect(0.5, 0.5, 1.5, 1.5), square.clone()),
            (square.clone(), rect(0.0, 0.0, 1.0, 2.0)),
            (rect(0.0, 0.0, 1.0, 2.0), square.clone()),
            (square.clone(), square.clone()),
            // corners on all four edges; a hexagram (six crossings)
            (square.clone(), vec![vec2(1.0, 0.0), vec2(2.0, 1.0), vec2(1.0, 2.0), vec2(0.0, 1.0)]),
            (
                vec![vec2(0.0, 1.0), vec2(-0.866, -0.5), vec2(0.866, -0.5)],
                vec![vec2(0.0, -1.0), vec2(0.866, 0.5), vec2(-0.866, 0.5)],
            ),
            // parallel edges a hair apart, on either side
            (square.clone(), rect(2.0 - 1e-13, 0.5, 3.0, 1.5)),
            (square.clone(), rect(2.0 + 1e-13, 0.5, 3.0, 1.5)),
            (square.clone(), rect(2.0 - 1e-9, 0.5, 3.0, 1.5)),
        ];
        for (a, b) in &cases {
            for (p, q) in [(a, b), (b, a)] {
                assert_every_hint_agrees(p, q, c, c + vec2(0.5, 0.25));
            }
        }
    }

    #[test]
    fn the_remembered_topology_follows_a_moving_pair_bit_for_bit() {
        // A pair moved in small steps (most keep the topology, some change it) and now and
        // then by a jump: carrying the hint along gives exactly the fresh answers.
        let mut rng = SimRng::from_seed_u64(23);
        let shape = ShapeParams::default();
        let (mut hits, mut evaluations, mut touching) = (0, 0, 0);
        for _ in 0..200 {
            let pa = random_polygon(&mut rng, &shape);
            let pb = random_polygon(&mut rng, &shape);
            let (mut xa, mut ta) = (vec2(0.3, 0.1), rng.uniform_in(0.0, 6.3));
            let dir = rng.uniform_in(0.0, 6.3);
            let mut xb = xa + vec2(crate::math::cos(dir), crate::math::sin(dir)) * 6.0e-3;
            let mut tb = rng.uniform_in(0.0, 6.3);
            let mut hint = SupportHint::default();
            for step in 0..100 {
                let jump = if step % 37 == 36 { 1e-3 } else { 2e-6 };
                xa += vec2(rng.uniform_in(-1.0, 1.0), rng.uniform_in(-1.0, 1.0)) * jump;
                xb += vec2(rng.uniform_in(-1.0, 1.0), rng.uniform_in(-1.0, 1.0)) * jump;
                ta += rng.uniform_in(-1.0, 1.0) * jump * 100.0;
                tb += rng.uniform_in(-1.0, 1.0) * jump * 100.0;
                let (a, b) = (placed(&pa, ta, xa), placed(&pb, tb, xb));
                let hit =
                    hint.topology.is_some_and(|t| overlap_by_topology(&a, &b, xa, xb, t).is_some());
                let carried = overlap_with_hint(&a, &b, xa, xb, &mut hint);
                let fresh = overlap_with_hint(&a, &b, xa, xb, &mut SupportHint::default());
                assert_eq!(bits(&carried), bits(&fresh), "{carried:?} {fresh:?}");
                evaluations += 1;
                hits += usize::from(hit);
                touching += usize::from(matches!(fresh, Overlap::Overlapping(_)));
            }
        }
        eprintln!("{evaluations} evaluations, {touching} touching, {hits} from the topology");
        assert!(hits > touching / 2, "{hits} hits of {touching} touching");
    }
}
