//! geometry tests: closed-form mass properties, random shapes, hand-made overlaps (exact to
//! round-off), the contact frame, and property tests of the narrow phase against the `geo`
//! crate, against brute-force edge crossings and against plain Sutherland–Hodgman clipping.

// Test inputs and oracles may use the platform's transcendental functions (clippy.toml keeps
// them out of the simulation path only).
#![allow(clippy::disallowed_methods)]

use std::f64::consts::{PI, TAU};

use geo::{Area, BooleanOps, LineString, Polygon};
use proptest::prelude::*;
use sandpile::geometry::{
    bounding_radius, contact_frame, mass_properties_polygon, overlap_polygon_polygon,
    random_ellipse_polygon, random_polygon, validate_shape_params, Overlap, OverlapGeometry,
    MAX_VERTICES,
};
use sandpile::math::{cross, perp, rotate, vec2, Vec2};
use sandpile::model::params::{ContactPointRule, ShapeParams};
use sandpile::model::rng::SimRng;

// ---------------------------------------------------------------------------------------------
// helpers

fn poly(pts: &[(f64, f64)]) -> Vec<Vec2> {
    pts.iter().map(|&(x, y)| vec2(x, y)).collect()
}

fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<Vec2> {
    poly(&[(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
}

fn regular(n: usize, r: f64, phase: f64, centre: Vec2) -> Vec<Vec2> {
    (0..n)
        .map(|k| {
            let t = phase + TAU * k as f64 / n as f64;
            centre + vec2(r * t.cos(), r * t.sin())
        })
        .collect()
}

/// Rotates body-frame vertices by `angle` and moves them to `x`.
fn place(v: &[Vec2], angle: f64, x: Vec2) -> Vec<Vec2> {
    let (s, c) = angle.sin_cos();
    v.iter().map(|p| x + rotate(*p, c, s)).collect()
}

fn mean_vertex(v: &[Vec2]) -> Vec2 {
    v.iter().sum::<Vec2>() / v.len() as f64
}

fn overlapping(a: &[Vec2], b: &[Vec2]) -> OverlapGeometry {
    match overlap_polygon_polygon(a, b) {
        Overlap::Overlapping(g) => g,
        other => panic!("expected an overlap, got {other:?}"),
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn close_v(a: Vec2, b: Vec2, tol: f64) -> bool {
    (a - b).amax() <= tol
}

/// Distance from p to the segment u–w.
fn segment_distance(p: Vec2, u: Vec2, w: Vec2) -> f64 {
    let e = w - u;
    let t = ((p - u).dot(&e) / e.norm_squared()).clamp(0.0, 1.0);
    (p - (u + e * t)).norm()
}

fn boundary_distance(p: Vec2, v: &[Vec2]) -> f64 {
    (0..v.len()).map(|k| segment_distance(p, v[k], v[(k + 1) % v.len()])).fold(f64::MAX, f64::min)
}

/// Signed-distance-like test: p inside convex CCW v up to `tol` (metres).
fn inside(p: Vec2, v: &[Vec2], tol: f64) -> bool {
    (0..v.len()).all(|k| {
        let (u, w) = (v[k], v[(k + 1) % v.len()]);
        cross(w - u, p - u) / (w - u).norm() >= -tol
    })
}

fn is_strictly_convex_ccw(v: &[Vec2]) -> bool {
    let n = v.len();
    let turns_left =
        (0..n).all(|k| cross(v[(k + 1) % n] - v[k], v[(k + 2) % n] - v[(k + 1) % n]) > 0.0);
    // the total turning is one full turn (no winding twice)
    let winding: f64 = (0..n)
        .map(|k| {
            let (e1, e2) = (v[(k + 1) % n] - v[k], v[(k + 2) % n] - v[(k + 1) % n]);
            cross(e1, e2).atan2(e1.dot(&e2))
        })
        .sum();
    turns_left && close(winding, TAU, 1e-9)
}

fn geo_polygon(v: &[Vec2]) -> Polygon<f64> {
    Polygon::new(LineString::from(v.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>()), vec![])
}

fn geo_intersection_area(a: &[Vec2], b: &[Vec2]) -> f64 {
    geo_polygon(a).intersection(&geo_polygon(b)).unsigned_area()
}

/// Proper crossings of the two boundaries, by testing every pair of edges (no tolerance).
fn brute_force_crossings(a: &[Vec2], b: &[Vec2]) -> Vec<Vec2> {
    let mut out = Vec::new();
    for i in 0..a.len() {
        let (p, r) = (a[i], a[(i + 1) % a.len()] - a[i]);
        for j in 0..b.len() {
            let (q, s) = (b[j], b[(j + 1) % b.len()] - b[j]);
            let den = cross(r, s);
            if den == 0.0 {
                continue;
            }
            let t = cross(q - p, s) / den;
            let u = cross(q - p, r) / den;
            if t > 0.0 && t < 1.0 && u > 0.0 && u < 1.0 {
                out.push(p + r * t);
            }
        }
    }
    out
}

/// Plain Sutherland–Hodgman: A clipped by every edge of B in order, no shortcuts. Returns the
/// overlap area (0 if empty).
fn reference_clip_area(a: &[Vec2], b: &[Vec2]) -> f64 {
    // Clip about A's first corner: far from the origin (0.6 m) the plain clip's round-off
    // (~1e-16 m of position, ~1e-15 m² of area) would exceed the slivers it is compared with.
    let origin = a[0];
    let a: Vec<Vec2> = a.iter().map(|v| v - origin).collect();
    let b: Vec<Vec2> = b.iter().map(|v| v - origin).collect();
    let mut cur: Vec<Vec2> = a;
    for j in 0..b.len() {
        let (p, e) = (b[j], b[(j + 1) % b.len()] - b[j]);
        let d = |v: Vec2| cross(e, v - p);
        let mut next = Vec::new();
        for k in 0..cur.len() {
            let (u, w) = (cur[(k + cur.len() - 1) % cur.len()], cur[k]);
            let (du, dw) = (d(u), d(w));
            if (du >= 0.0) != (dw >= 0.0) {
                next.push(u + (w - u) * (du / (du - dw)));
            }
            if dw >= 0.0 {
                next.push(w);
            }
        }
        cur = next;
        if cur.is_empty() {
            return 0.0;
        }
    }
    mass_properties_polygon(&cur).area
}

fn paper_shapes() -> ShapeParams {
    ShapeParams::default()
}

fn wide_shapes() -> ShapeParams {
    ShapeParams {
        min_corners: 3,
        max_corners: MAX_VERTICES as u32,
        polydispersity: 0.5,
        corner_jitter: 0.9,
        ..ShapeParams::default()
    }
}

// ---------------------------------------------------------------------------------------------
// mass properties

#[test]
fn regular_polygons_match_closed_forms() {
    for n in 3..=MAX_VERTICES {
        for &(r, phase, cx, cy) in &[(1.0, 0.0, 0.0, 0.0), (3.4e-3, 0.7, 0.31, -0.12)] {
            let v = regular(n, r, phase, vec2(cx, cy));
            let mp = mass_properties_polygon(&v);
            let s = (TAU / n as f64).sin();
            let area = 0.5 * n as f64 * r * r * s;
            let polar = n as f64 * r.powi(4) / 12.0 * s * (2.0 + (TAU / n as f64).cos());
            assert!(close(mp.area, area, 1e-13 * area), "n={n} area {} vs {area}", mp.area);
            assert!(close(mp.polar_moment, polar, 1e-12 * polar), "n={n} J {}", mp.polar_moment);
            assert!(close_v(mp.centroid, vec2(cx, cy), 1e-14 * (1.0 + cx.abs())), "n={n}");
        }
    }
}

#[test]
fn rectangles_match_closed_forms_even_far_from_the_origin() {
    for &(a, b, x0, y0) in &[(2.0, 1.0, 0.0, 0.0), (6.8e-3, 4.1e-3, 1.0e3, -2.0e3)] {
        let v = rect(x0, y0, x0 + a, y0 + b);
        let mp = mass_properties_polygon(&v);
        let polar = a * b * (a * a + b * b) / 12.0;
        assert!(close(mp.area, a * b, 1e-9 * a * b), "area {} vs {}", mp.area, a * b);
        assert!(close(mp.polar_moment, polar, 1e-8 * polar), "J {} vs {polar}", mp.polar_moment);
        assert!(close_v(mp.centroid, vec2(x0 + a / 2.0, y0 + b / 2.0), 1e-12 * (1.0 + x0.abs())));
    }
}

/// Extra corners along one edge move the mean vertex away from the centroid but change neither
/// the shape nor its mass properties (catches a missing parallel-axis shift).
#[test]
fn collinear_extra_corners_leave_mass_properties_unchanged() {
    let (a, b) = (2.0, 1.0);
    let v =
        poly(&[(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0), (2.0, 0.0), (2.0, 1.0), (0.0, 1.0)]);
    let mp = mass_properties_polygon(&v);
    assert!(close(mp.area, a * b, 1e-15));
    assert!(close_v(mp.centroid, vec2(1.0, 0.5), 1e-15));
    assert!(close(mp.polar_moment, a * b * (a * a + b * b) / 12.0, 1e-15));
}

#[test]
fn moving_a_polygon_moves_its_centroid_and_keeps_area_and_moment() {
    let mut rng = SimRng::from_seed_u64(7);
    let v = random_polygon(&mut rng, &paper_shapes());
    let base = mass_properties_polygon(&v);
    let x = vec2(0.73, -1.21);
    let moved = mass_properties_polygon(&place(&v, 2.1, x));
    assert!(close(moved.area, base.area, 1e-12 * base.area));
    assert!(close(moved.polar_moment, base.polar_moment, 1e-10 * base.polar_moment));
    assert!(close_v(moved.centroid, x, 1e-15));
    // clockwise order gives negative area and moment, the same centroid
    let cw: Vec<Vec2> = v.iter().rev().copied().collect();
    let back = mass_properties_polygon(&cw);
    assert!(close(back.area, -base.area, 1e-15 * base.area));
    assert!(close(back.polar_moment, -base.polar_moment, 1e-13 * base.polar_moment));
}

#[test]
fn degenerate_polygons_have_zero_mass_properties_and_no_nan() {
    for v in [vec![], vec![vec2(1.0, 2.0)], poly(&[(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)])] {
        let mp = mass_properties_polygon(&v);
        assert_eq!((mp.area, mp.polar_moment), (0.0, 0.0));
        assert!(mp.centroid.iter().all(|c| c.is_finite()));
    }
}

// ---------------------------------------------------------------------------------------------
// random shapes

#[test]
fn random_polygons_are_convex_ccw_centred_and_within_bounds() {
    for shape in [paper_shapes(), wide_shapes()] {
        let mut rng = SimRng::from_seed_u64(2011);
        let (lo, hi) = (
            (1.0 - shape.polydispersity) * shape.mean_diameter,
            (1.0 + shape.polydispersity) * shape.mean_diameter,
        );
        let mut seen = [false; MAX_VERTICES + 1];
        for _ in 0..2000 {
            let snapshot = rng.clone();
            let raw = random_ellipse_polygon(&mut rng, &shape);
            let n = raw.vertices.len();
            seen[n] = true;
            assert!((shape.min_corners as usize..=shape.max_corners as usize).contains(&n));
            let (a, b) = (raw.axes.x, raw.axes.y);
            assert!(lo <= a && a < hi && lo <= b && b < hi, "axes {a} {b}");
            for p in &raw.vertices {
                let on = (p.x / (a / 2.0)).powi(2) + (p.y / (b / 2.0)).powi(2);
                assert!(close(on, 1.0, 1e-14), "corner off the ellipse by {}", on - 1.0);
            }
            assert!(is_strictly_convex_ccw(&raw.vertices));

            // the centred polygon is the raw one shifted by its centroid
            let centred = random_polygon(&mut snapshot.clone(), &shape);
            let c = mass_properties_polygon(&raw.vertices).centroid;
            for (p, q) in centred.iter().zip(&raw.vertices) {
                assert_eq!(*p, q - c);
            }
            let mp = mass_properties_polygon(&centred);
            // a few ulps of the coordinates
            assert!(mp.centroid.norm() <= 1e-15 * shape.mean_diameter, "{:?}", mp.centroid);
            assert!(is_strictly_convex_ccw(&centred));
            assert!(bounding_radius(&centred) <= 0.5 * a.max(b) + c.norm() + 1e-15);
        }
        let range = shape.min_corners as usize..=shape.max_corners as usize;
        assert!(range.clone().all(|n| seen[n]), "not every corner count in {range:?} appeared");
    }
}

#[test]
fn random_polygons_are_reproducible_from_the_seed() {
    let shape = paper_shapes();
    let draw = |seed| {
        let mut rng = SimRng::from_seed_u64(seed);
        (0..50).flat_map(|_| random_polygon(&mut rng, &shape)).collect::<Vec<_>>()
    };
    let bits =
        |v: &[Vec2]| v.iter().flat_map(|p| [p.x.to_bits(), p.y.to_bits()]).collect::<Vec<_>>();
    assert_eq!(bits(&draw(1)), bits(&draw(1)));
    assert_ne!(bits(&draw(1)), bits(&draw(2)));
}

/// Recorded reference: the first polygon of seed 42 with the paper's shape parameters. Fails
/// if the order of random draws, the trigonometry or the centring ever changes (which would
/// silently change every pile built from a seed). Re-recorded for issue 14, when the shapes'
/// hand-written sin/cos gave way to the `libm` crate's (last-bit differences).
#[test]
fn random_polygon_draw_order_is_frozen() {
    let mut rng = SimRng::from_seed_u64(42);
    let v = random_polygon(&mut rng, &paper_shapes());
    let digest = v
        .iter()
        .fold(0u64, |h, p| (h.rotate_left(7) ^ p.x.to_bits()).rotate_left(11) ^ p.y.to_bits());
    assert_eq!((v.len(), digest), (RECORDED_LEN, RECORDED_DIGEST), "vertices {v:?}");
}
const RECORDED_LEN: usize = 6;
const RECORDED_DIGEST: u64 = 3992597489717948221;

#[test]
fn bounding_radius_is_the_farthest_vertex() {
    let v = poly(&[(1.0, 0.0), (0.0, 2.0), (-3.0, -4.0)]);
    assert_eq!(bounding_radius(&v), 5.0);
    assert_eq!(bounding_radius(&[]), 0.0);
}

#[test]
fn invalid_shape_parameters_are_rejected() {
    let bad = [
        ShapeParams { min_corners: 2, ..paper_shapes() },
        ShapeParams { min_corners: 9, ..paper_shapes() },
        ShapeParams { max_corners: MAX_VERTICES as u32 + 1, ..paper_shapes() },
        ShapeParams { polydispersity: 1.0, ..paper_shapes() },
        ShapeParams { corner_jitter: 1.0, ..paper_shapes() },
        ShapeParams { mean_diameter: 0.0, ..paper_shapes() },
        ShapeParams { mean_diameter: f64::NAN, ..paper_shapes() },
    ];
    for s in &bad {
        assert!(validate_shape_params(s).is_err(), "{s:?} accepted");
    }
    assert!(validate_shape_params(&paper_shapes()).is_ok());
    let result = std::panic::catch_unwind(|| {
        random_polygon(&mut SimRng::from_seed_u64(1), &bad[0]);
    });
    assert!(result.is_err());
}

// ---------------------------------------------------------------------------------------------
// overlap: hand cases, exact to round-off

#[test]
fn overlapping_rectangles_give_exact_area_centroid_and_crossings() {
    let a = rect(0.0, 0.0, 3.0, 2.0);
    let b = rect(2.0, 1.0, 5.0, 4.0);
    let g = overlapping(&a, &b);
    assert_eq!(g.area, 1.0);
    assert_eq!(g.centroid, vec2(2.5, 1.5));
    // ∂A (counter-clockwise) enters B at c1 on its right edge, leaves at c2 on its top edge
    assert_eq!((g.c1, g.c2), (vec2(3.0, 1.0), vec2(2.0, 2.0)));
    let h = overlapping(&b, &a);
    assert_eq!((h.area, h.centroid), (1.0, vec2(2.5, 1.5)));
    assert_eq!((h.c1, h.c2), (vec2(2.0, 2.0), vec2(3.0, 1.0)));
}

#[test]
fn corner_cutting_an_edge_gives_the_triangle() {
    let square = rect(0.0, 0.0, 2.0, 2.0);
    let diamond = poly(&[(4.5, 1.0), (3.0, 2.5), (1.5, 1.0), (3.0, -0.5)]);
    let g = overlapping(&square, &diamond);
    assert_eq!(g.area, 0.25);
    assert!(close_v(g.centroid, vec2(5.5 / 3.0, 1.0), 1e-15));
    assert_eq!((g.c1, g.c2), (vec2(2.0, 0.5), vec2(2.0, 1.5)));
    let h = overlapping(&diamond, &square);
    assert_eq!(h.area, 0.25);
    assert_eq!((h.c1, h.c2), (vec2(2.0, 1.5), vec2(2.0, 0.5)));
}

#[test]
fn corner_exactly_on_an_edge_is_not_a_crossing() {
    // The triangle's corner (1, 0) touches the square's bottom edge from inside, and its
    // hypotenuse x + y = 4 touches the square's corner (2, 2): neither is a crossing.
    let triangle = poly(&[(1.0, 0.0), (3.0, 1.0), (1.0, 3.0)]);
    let square = rect(0.0, 0.0, 2.0, 2.0);
    for (a, b) in [(&triangle, &square), (&square, &triangle)] {
        let g = overlapping(a, b);
        assert_eq!(g.area, 1.75);
        let mut c = [g.c1, g.c2];
        c.sort_by(|p, q| p.x.total_cmp(&q.x));
        assert_eq!(c, [vec2(1.0, 2.0), vec2(2.0, 0.5)]);
    }
    // A diamond standing on its corner on the bottom edge, poking out through the top.
    let diamond = poly(&[(1.0, 0.0), (1.5, 1.5), (1.0, 3.0), (0.5, 1.5)]);
    for (a, b) in [(&diamond, &square), (&square, &diamond)] {
        let g = overlapping(a, b);
        assert!(close(g.area, 7.0 / 6.0, 1e-15));
        let mut c = [g.c1, g.c2];
        c.sort_by(|p, q| p.x.total_cmp(&q.x));
        assert!(close_v(c[0], vec2(2.0 / 3.0, 2.0), 1e-15), "{c:?}");
        assert!(close_v(c[1], vec2(4.0 / 3.0, 2.0), 1e-15), "{c:?}");
    }
    // A corner resting exactly on an edge from outside: touching, zero area.
    let outside = poly(&[(2.0, 1.0), (3.0, 0.0), (4.0, 1.0), (3.0, 2.0)]);
    assert_eq!(overlap_polygon_polygon(&square, &outside), Overlap::Separate);
    assert_eq!(overlap_polygon_polygon(&outside, &square), Overlap::Separate);
}

#[test]
fn collinear_edges_give_the_ends_of_the_contact() {
    // Overlapping squares whose bottom and top edges are collinear: the crossings are where
    // the vertical edges meet, not the corners lying on the shared lines.
    let a = rect(0.0, 0.0, 2.0, 2.0);
    let b = rect(1.0, 0.0, 3.0, 2.0);
    let g = overlapping(&a, &b);
    assert_eq!((g.area, g.centroid), (2.0, vec2(1.5, 1.0)));
    assert_eq!((g.c1, g.c2), (vec2(1.0, 0.0), vec2(1.0, 2.0)));
    let h = overlapping(&b, &a);
    assert_eq!((h.area, h.centroid), (2.0, vec2(1.5, 1.0)));
    assert_eq!((h.c1, h.c2), (vec2(2.0, 2.0), vec2(2.0, 0.0)));
    // Either way the contact normal is horizontal, as it must be.
    for g in [g, h] {
        let f = contact_frame(&g, vec2(1.0, 1.0), vec2(2.0, 1.0), ContactPointRule::Midpoint);
        assert_eq!(f.normal, vec2(1.0, 0.0));
    }
    // A rectangle inside a square sharing three of its edges. Exactly shared edges count as
    // the first argument's boundary: as the second argument its free edge meets ∂A at both
    // ends; as the first argument its whole boundary is its own, so it is contained.
    let inner = rect(0.0, 0.0, 1.0, 2.0);
    let g = overlapping(&a, &inner);
    assert_eq!(g.area, 2.0);
    assert_eq!((g.c1, g.c2), (vec2(1.0, 2.0), vec2(1.0, 0.0)));
    assert_eq!(overlap_polygon_polygon(&inner, &a), Overlap::Contained);
}

#[test]
fn touching_polygons_are_separate() {
    let a = rect(0.0, 0.0, 1.0, 1.0);
    let cases = [
        rect(1.0, 0.0, 2.0, 1.0),   // shared edge
        rect(1.0, 0.5, 2.0, 1.5),   // part of an edge shared
        rect(1.0, 1.0, 2.0, 2.0),   // shared corner
        rect(0.0, -1.0, 1.0, 0.0),  // shared edge below
        rect(3.0, 3.0, 4.0, 4.0),   // far apart
        rect(-0.5, 1.0, 0.5, 1.25), // shared part of the top edge
    ];
    for b in &cases {
        assert_eq!(overlap_polygon_polygon(&a, b), Overlap::Separate, "{b:?}");
        assert_eq!(overlap_polygon_polygon(b, &a), Overlap::Separate, "{b:?}");
    }
    // Rotated squares sharing an edge up to round-off, far from the origin.
    for k in 0..100 {
        let angle = 0.013 * k as f64;
        let x = vec2(0.4, 0.9);
        let base = rect(-0.5e-3, -0.5e-3, 0.5e-3, 0.5e-3);
        let p = place(&base, angle, x);
        let q = place(&base, angle, x + rotate(vec2(1e-3, 0.0), angle.cos(), angle.sin()));
        assert_eq!(overlap_polygon_polygon(&p, &q), Overlap::Separate, "angle {angle}");
        assert_eq!(overlap_polygon_polygon(&q, &p), Overlap::Separate, "angle {angle}");
    }
}

#[test]
fn a_polygon_inside_another_is_contained() {
    let big = regular(8, 2.0, 0.1, vec2(0.5, 0.5));
    let small = regular(6, 0.5, 0.3, vec2(0.7, 0.4));
    assert_eq!(overlap_polygon_polygon(&big, &small), Overlap::Contained);
    assert_eq!(overlap_polygon_polygon(&small, &big), Overlap::Contained);
    // identical polygons: no boundary switch anywhere
    assert_eq!(overlap_polygon_polygon(&big, &big), Overlap::Contained);
}

#[test]
fn more_than_two_crossings_take_the_farthest_pair() {
    // A hexagram: two triangles cross six times; the overlap is a regular hexagon.
    let r = 1.0;
    let up = regular(3, r, PI / 2.0, vec2(0.2, 0.1));
    let down = regular(3, r, -PI / 2.0, vec2(0.2, 0.1));
    let g = overlapping(&up, &down);
    assert!(close(g.area, 3f64.sqrt() / 2.0 * r * r, 1e-15));
    assert!(close_v(g.centroid, vec2(0.2, 0.1), 1e-15));
    assert!(close((g.c2 - g.c1).norm(), 2.0 * r / 3f64.sqrt(), 1e-15));
    for c in [g.c1, g.c2] {
        assert!(boundary_distance(c, &up) < 1e-15 && boundary_distance(c, &down) < 1e-15);
    }
}

#[test]
fn swapping_the_polygons_gives_the_same_area_and_crossings() {
    let mut rng = SimRng::from_seed_u64(99);
    let shape = paper_shapes();
    let mut overlaps = 0;
    for _ in 0..500 {
        let a = place(&random_polygon(&mut rng, &shape), rng.uniform_in(0.0, TAU), vec2(0.3, 0.2));
        let x = vec2(0.3, 0.2) + vec2(rng.uniform_in(-6e-3, 6e-3), rng.uniform_in(-6e-3, 6e-3));
        let b = place(&random_polygon(&mut rng, &shape), rng.uniform_in(0.0, TAU), x);
        match (overlap_polygon_polygon(&a, &b), overlap_polygon_polygon(&b, &a)) {
            (Overlap::Overlapping(g), Overlap::Overlapping(h)) => {
                overlaps += 1;
                // round-off of world coordinates (~1e-16 m) over the chord: relative to the
                // particle's area, not to a possibly tiny overlap
                let smaller =
                    mass_properties_polygon(&a).area.min(mass_properties_polygon(&b).area);
                assert!(close(g.area, h.area, 1e-12 * smaller), "{g:?} {h:?}");
                assert!(close_v(g.centroid, h.centroid, 1e-15));
                // c1 is where ∂A enters B, so swapping the roles swaps c1 and c2 (generic case
                // of two crossings; with more, the farthest pair has no such order)
                if brute_force_crossings(&a, &b).len() == 2 {
                    assert!(close_v(g.c1, h.c2, 1e-15) && close_v(g.c2, h.c1, 1e-15));
                } else {
                    assert!(
                        (close_v(g.c1, h.c2, 1e-15) && close_v(g.c2, h.c1, 1e-15))
                            || (close_v(g.c1, h.c1, 1e-15) && close_v(g.c2, h.c2, 1e-15))
                    );
                }
            }
            (p, q) => assert_eq!(p, q),
        }
    }
    assert!(overlaps > 100);
}

#[test]
fn degenerate_inputs_never_give_nan() {
    let square = rect(0.0, 0.0, 1.0, 1.0);
    let cases = [
        poly(&[(0.5, 0.5), (1.5, 0.5), (1.0, 1.5)]), // edge through a corner of the square
        poly(&[(1.0, 1.0), (2.0, 1.0), (1.0, 2.0)]), // corner on corner, outside
        poly(&[(0.0, 0.0), (1.0, 0.0), (0.5, -1.0)]), // shared edge, outside
        poly(&[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]), // half of the square: shares 2 edges
        poly(&[(0.5, 0.0), (1.0, 0.5), (0.5, 1.0), (0.0, 0.5)]), // corners on all 4 edges
        poly(&[(-1.0, 0.5), (2.0, 0.5), (0.5, 2.0)]), // edge along the square's mid-line
        rect(0.0, 0.0, 1.0, 1.0 + 1e-300),           // the same square up to 1e-300
        rect(1.0 - 1e-17, 0.0, 2.0, 1.0),            // a sliver below round-off
    ];
    for b in &cases {
        for (p, q) in [(&square, b), (b, &square)] {
            if let Overlap::Overlapping(g) = overlap_polygon_polygon(p, q) {
                let finite = [g.area, g.centroid.x, g.centroid.y, g.c1.x, g.c1.y, g.c2.x, g.c2.y];
                assert!(finite.iter().all(|v| v.is_finite()), "{g:?}");
                assert!(g.area > 0.0);
                let f =
                    contact_frame(&g, vec2(0.5, 0.5), vec2(0.7, 0.6), ContactPointRule::Midpoint);
                assert!(close(f.normal.norm(), 1.0, 1e-15), "{f:?}");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// contact frame

#[test]
fn contact_frame_orients_the_normal_from_i_to_j() {
    let g = overlapping(&rect(0.0, 0.0, 3.0, 2.0), &rect(2.0, 1.0, 5.0, 4.0));
    let (xi, xj) = (vec2(1.5, 1.0), vec2(3.5, 2.5));
    let f = contact_frame(&g, xi, xj, ContactPointRule::Midpoint);
    let s = 0.5f64.sqrt();
    assert!(close_v(f.normal, vec2(s, s), 2e-16));
    assert_eq!(f.tangent, perp(f.normal));
    assert_eq!(f.point, vec2(2.5, 1.5));
    assert_eq!((f.r_i, f.r_j), (vec2(1.0, 0.5), vec2(-1.0, -1.0)));
    let (li, lj) = (1.25f64.sqrt(), 2f64.sqrt());
    assert!(close(f.char_length, li * lj / (li + lj), 1e-16));

    // i and j exchanged: the normal flips, so does the tangent
    let back = contact_frame(&g, xj, xi, ContactPointRule::Midpoint);
    assert_eq!((back.normal, back.tangent), (-f.normal, -f.tangent));
    // c1 and c2 exchanged: nothing changes (the tangent does not follow c2 − c1)
    let swapped = OverlapGeometry { c1: g.c2, c2: g.c1, ..g };
    assert_eq!(contact_frame(&swapped, xi, xj, ContactPointRule::Midpoint), f);
    // the centroid rule moves only the point and the branch vectors
    let c = contact_frame(&g, xi, xj, ContactPointRule::Centroid);
    assert_eq!((c.point, c.normal, c.tangent), (g.centroid, f.normal, f.tangent));
    assert_eq!((c.r_i, c.r_j), (g.centroid - xi, g.centroid - xj));
}

#[test]
fn contact_frame_falls_back_to_the_line_of_centres() {
    let p = vec2(1.0, 1.0);
    let g = OverlapGeometry { area: 1e-20, centroid: p, c1: p, c2: p + vec2(1e-12, 0.0) };
    let f = contact_frame(&g, vec2(0.0, 0.0), vec2(3.0, 4.0), ContactPointRule::Midpoint);
    assert_eq!(f.normal, vec2(0.6, 0.8));
    assert_eq!(f.tangent, vec2(-0.8, 0.6));
    // no chord and coincident centres: +x, and a zero characteristic length, still no NaN
    let point = OverlapGeometry { c2: p, ..g };
    let same = contact_frame(&point, p, p, ContactPointRule::Centroid);
    assert_eq!(
        (same.normal, same.tangent, same.char_length),
        (vec2(1.0, 0.0), vec2(0.0, 1.0), 0.0)
    );
}

// ---------------------------------------------------------------------------------------------
// property tests of the narrow phase

/// A random pair: shapes from seeds, random orientations, B's centre at `reach`·(R_A + R_B)
/// from A's in a random direction, both near a world position far from the origin.
fn random_pair(
    seeds: (u64, u64),
    angles: (f64, f64),
    reach: f64,
    direction: f64,
    wide: bool,
) -> (Vec<Vec2>, Vec<Vec2>) {
    let shape = if wide { wide_shapes() } else { paper_shapes() };
    let a = random_polygon(&mut SimRng::from_seed_u64(seeds.0), &shape);
    let b = random_polygon(&mut SimRng::from_seed_u64(seeds.1), &shape);
    let dist = reach * (bounding_radius(&a) + bounding_radius(&b));
    let xa = vec2(0.61, 0.27);
    let xb = xa + vec2(direction.cos(), direction.sin()) * dist;
    (place(&a, angles.0, xa), place(&b, angles.1, xb))
}

proptest! {
    // No regression file: failures found here become named tests above.
    #![proptest_config(ProptestConfig {
        cases: 4000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn overlap_agrees_with_geo_brute_force_and_plain_clipping(
        seeds in (any::<u64>(), any::<u64>()),
        angles in (0.0..TAU, 0.0..TAU),
        // half the cases anywhere up to touching bounding circles, half in the band of the
        // small overlaps of a resting pile
        reach in prop_oneof![0.0..1.02f64, 0.7..1.0f64],
        direction in 0.0..TAU,
        wide in proptest::bool::weighted(0.3),
    ) {
        let (a, b) = random_pair(seeds, angles, reach, direction, wide);
        let (area_a, area_b) = (mass_properties_polygon(&a).area, mass_properties_polygon(&b).area);
        let smaller = area_a.min(area_b);
        let expected = geo_intersection_area(&a, &b);
        // geo snaps to a grid (~1e-7 relative), so allow 1e-6 relative plus a small floor
        let tol = 1e-6 * expected + 1e-9 * smaller;
        match overlap_polygon_polygon(&a, &b) {
            Overlap::Separate => prop_assert!(expected <= tol, "separate, geo area {expected:e}"),
            Overlap::Contained => {
                prop_assert!(close(expected, smaller, 1e-6 * smaller), "contained: {expected:e}");
                prop_assert!(brute_force_crossings(&a, &b).is_empty());
            }
            Overlap::Overlapping(g) => {
                prop_assert!(close(g.area, expected, tol), "area {:e} vs geo {expected:e}", g.area);
                prop_assert!(g.area <= smaller * (1.0 + 1e-12));
                let reference = reference_clip_area(&a, &b);
                prop_assert!(close(g.area, reference, 1e-11 * smaller), "vs plain clipping");
                // crossing points lie on both boundaries; the centroid inside both polygons
                let on = 1e-12; // metres; particles are ~7e-3 m at ~1 m from the origin
                for c in [g.c1, g.c2] {
                    prop_assert!(boundary_distance(c, &a) < on, "c off ∂A");
                    prop_assert!(boundary_distance(c, &b) < on, "c off ∂B");
                }
                prop_assert!(inside(g.centroid, &a, on) && inside(g.centroid, &b, on));
                // generic case: exactly the two proper crossings found edge by edge
                let brute = brute_force_crossings(&a, &b);
                if brute.len() == 2 {
                    let same = (close_v(g.c1, brute[0], on) && close_v(g.c2, brute[1], on))
                        || (close_v(g.c1, brute[1], on) && close_v(g.c2, brute[0], on));
                    prop_assert!(same, "{:?} vs {brute:?}", (g.c1, g.c2));
                }
                // generic case: the corners of A inside B lie right of c1 → c2 (A pokes into B
                // across the chord), the corners of B inside A left of it
                if brute.len() == 2 {
                    let chord = g.c2 - g.c1;
                    let side = |v: &Vec2| cross(chord, v - g.c1) / chord.norm();
                    for v in a.iter().filter(|v| inside(**v, &b, -on)) {
                        prop_assert!(side(v) <= on, "corner of A left of the chord");
                    }
                    for v in b.iter().filter(|v| inside(**v, &a, -on)) {
                        prop_assert!(side(v) >= -on, "corner of B right of the chord");
                    }
                }
                // swapping the arguments gives the same area
                match overlap_polygon_polygon(&b, &a) {
                    Overlap::Overlapping(h) => prop_assert!(close(h.area, g.area, 1e-12 * smaller)),
                    other => prop_assert!(false, "swapped: {other:?}"),
                }
            }
        }
    }
}

/// A near-degenerate pair: B touches A along a shared edge (B is A turned by 180° about the
/// edge's midpoint) or with one corner on an edge of A, then moves by a tiny or zero offset.
fn degenerate_pair(
    seed: u64,
    edge: usize,
    mode: u8,
    scale: i32,
    direction: f64,
) -> (Vec<Vec2>, Vec<Vec2>) {
    let mut rng = SimRng::from_seed_u64(seed);
    let x = vec2(0.61, 0.27);
    let a = place(&random_polygon(&mut rng, &wide_shapes()), rng.uniform_in(0.0, TAU), x);
    let (p, q) = (a[edge % a.len()], a[(edge + 1) % a.len()]);
    let b: Vec<Vec2> = if mode == 0 {
        a.iter().map(|v| p + q - v).collect()
    } else {
        // B's corner 0 on the edge p–q, B turned so that it lies mostly outside A
        let shape = random_polygon(&mut rng, &wide_shapes());
        let on_edge = p + (q - p) * rng.uniform_in(0.1, 0.9);
        let outward = -perp(q - p).normalize();
        let angle = outward.y.atan2(outward.x) - shape[0].y.atan2(shape[0].x) + PI;
        let turned = place(&shape, angle, Vec2::zeros());
        turned.iter().map(|v| v - turned[0] + on_edge).collect()
    };
    let offset = if scale == 0 { 0.0 } else { 6.8e-3 * 10f64.powi(-scale) };
    let shift = vec2(direction.cos(), direction.sin()) * offset;
    (a, b.iter().map(|v| v + shift).collect())
}

/// The area below which the narrow phase calls an overlap zero (its documented round-off
/// threshold, `overlap.rs`: twice the area below 128 ulps · L · (L + |o|)), bounded above with
/// L the smaller polygon's max-norm extent and |o| the largest coordinate magnitude, m².
fn round_off_area(a: &[Vec2], b: &[Vec2]) -> f64 {
    let extent = |p: &[Vec2]| {
        let (x0, x1) = p.iter().fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v.x), h.max(v.x)));
        let (y0, y1) = p.iter().fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v.y), h.max(v.y)));
        (x1 - x0).max(y1 - y0)
    };
    let l = extent(a).min(extent(b));
    let o = a.iter().chain(b).map(|v| v.x.abs().max(v.y.abs())).fold(0.0, f64::max);
    0.5 * 128.0 * f64::EPSILON * l * (l + o)
}

/// A case the proptest below once found: B is A mirrored about a shared edge and pushed
/// 6.8e-15 m into A, an overlap of 4.1e-17 m² (1e-11 of the smaller polygon) 0.6 m from the
/// origin, where the narrow phase's round-off threshold is about that size: it calls the pair
/// separate. Every oracle must agree within that threshold (the plain clip, run far from the
/// origin, used to find 10 times more).
#[test]
fn a_mirrored_pair_pushed_together_by_round_off_is_separate_for_every_oracle() {
    let (a, b) = degenerate_pair(13817231100545202049, 0, 0, 12, 4.481027408526874);
    let smaller = mass_properties_polygon(&a).area.min(mass_properties_polygon(&b).area);
    for (p, q) in [(&a, &b), (&b, &a)] {
        let clipped = reference_clip_area(p, q);
        match overlap_polygon_polygon(p, q) {
            Overlap::Separate => {
                let zero = round_off_area(p, q).max(1e-11 * smaller);
                assert!(clipped <= zero, "plain clip {clipped:e} above {zero:e}");
            }
            Overlap::Overlapping(g) => assert!(close(g.area, clipped, 1e-11 * smaller)),
            Overlap::Contained => panic!("contained"),
        }
    }
}

/// How far geo's area may be off on a near-degenerate sliver, as a fraction of the smaller
/// polygon's area. geo snaps: on the pair of triangles below it finds no overlap where the
/// narrow phase and plain clipping agree on 6.09e-14 m² (1.05e-8 of the smaller triangle, to
/// 8e-6 relative of each other).
const GEO_FLOOR: f64 = 1e-7;

/// The case the proptest below found in a CI run with a floor of 1e-8: two triangles, B pushed
/// 6.8e-12 m into A across a shared edge, 0.6 m from the origin.
#[test]
fn a_sliver_that_geo_misses_agrees_with_plain_clipping() {
    let (a, b) = degenerate_pair(18379737500599129177, 10, 0, 9, 0.39158191074107307);
    let smaller = mass_properties_polygon(&a).area.min(mass_properties_polygon(&b).area);
    let expected = geo_intersection_area(&a, &b);
    for (p, q) in [(&a, &b), (&b, &a)] {
        let Overlap::Overlapping(g) = overlap_polygon_polygon(p, q) else {
            panic!("a 6e-14 m² overlap is not separate");
        };
        assert!(close(g.area, reference_clip_area(p, q), 1e-11 * smaller), "{g:?}");
        assert!(close(g.area, expected, GEO_FLOOR * smaller), "geo {expected:e}, {g:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 3000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn near_degenerate_contacts_are_finite_and_agree_with_geo(
        seed in any::<u64>(),
        edge in 0..MAX_VERTICES,
        mode in 0..2u8,
        scale in prop_oneof![Just(0), 6..17i32],
        direction in 0.0..TAU,
    ) {
        let (a, b) = degenerate_pair(seed, edge, mode, scale, direction);
        let smaller = mass_properties_polygon(&a).area.min(mass_properties_polygon(&b).area);
        let expected = geo_intersection_area(&a, &b);
        let geo_floor = GEO_FLOOR * smaller;
        for (p, q) in [(&a, &b), (&b, &a)] {
            match overlap_polygon_polygon(p, q) {
                Overlap::Separate => {
                    prop_assert!(expected <= geo_floor, "geo {expected:e}");
                    let zero = round_off_area(p, q).max(1e-11 * smaller);
                    prop_assert!(reference_clip_area(p, q) <= zero);
                }
                Overlap::Contained => prop_assert!(false, "contained"),
                Overlap::Overlapping(g) => {
                    let all = [g.area, g.centroid.x, g.centroid.y, g.c1.x, g.c1.y, g.c2.x, g.c2.y];
                    prop_assert!(all.iter().all(|v| v.is_finite()));
                    // geo's snapping errs on slivers 2 mm long (see GEO_FLOOR): compare
                    // loosely with geo, tightly with plain clipping
                    prop_assert!(close(g.area, expected, 1e-6 * expected + geo_floor));
                    prop_assert!(close(g.area, reference_clip_area(p, q), 1e-11 * smaller));
                    for c in [g.c1, g.c2] {
                        prop_assert!(boundary_distance(c, p) < 1e-12);
                        prop_assert!(boundary_distance(c, q) < 1e-12);
                    }
                    let f = contact_frame(&g, mean_vertex(p), mean_vertex(q), ContactPointRule::Midpoint);
                    prop_assert!(close(f.normal.norm(), 1.0, 1e-15) && f.char_length.is_finite());
                }
            }
        }
    }
}
