//! Analysis tests: stress sum rules and the strain methods' invariants (SPEC §7–8) on synthetic
//! packings built without simulation.
//!
//! A "heap" is a jittered triangular lattice of randomly rotated hexagons on a row of fixed floor
//! hexagons, shaped like a pile; contacts are the pairs whose centres are closer than 1.2
//! lattice spacings, with a contact point between the two centres and a random force. A
//! deformation is imposed by moving every movable particle by a prescribed field.

// Test inputs and oracles may use the platform's transcendental functions (clippy.toml keeps
// them out of the simulation path only).
#![allow(clippy::disallowed_methods)]

use sandpile::analysis::{
    bottom_row_vertical_force, box_stress, box_stress_with, floor_vertical_force, particle_stress,
    particle_stress_of, strain, AnalysisParams, BoxIndex, BoxTable, DerivativeScheme,
    DerivativeSpacing, Gradient, GridSpec, NamedState, StrainAnalysis, StrainFlag, StrainMethod,
    StrainTable,
};
use sandpile::math::{perp, vec2, Vec2};
use sandpile::model::rng::SimRng;
use sandpile::model::snapshot::{ContactTable, ParticleTable, StateSnapshot};
use std::collections::BTreeSet;
use std::time::Instant;

/// Mean particle diameter (= lattice spacing) of the synthetic heaps, in m.
const D: f64 = 6.8e-3;
/// Areal density in kg/m².
const RHO: f64 = 5000.0;

/// A non-symmetric displacement gradient G_ik = ∂u_i/∂x_k.
const G: Gradient = Gradient { dux_dx: 0.031, dux_dy: -0.017, duy_dx: 0.023, duy_dy: -0.042 };

/// Appends one hexagonal particle to the table.
fn push_particle(p: &mut ParticleTable, id: u32, fixed: bool, c: Vec2, radius: f64, theta: f64) {
    p.id.push(id);
    p.fixed.push(fixed);
    p.x.push(c.x);
    p.y.push(c.y);
    p.theta.push(theta);
    p.vx.push(0.0);
    p.vy.push(0.0);
    p.omega.push(0.0);
    let area = 1.5 * 3f64.sqrt() * radius * radius;
    p.area.push(area);
    p.mass.push(RHO * area);
    p.inertia.push(RHO * area * radius * radius * 5.0 / 12.0);
    if p.vertex_offsets.is_empty() {
        p.vertex_offsets.push(0);
    }
    for k in 0..6 {
        let phi = theta + std::f64::consts::PI * k as f64 / 3.0;
        p.vertices_x.push(c.x + radius * phi.cos());
        p.vertices_y.push(c.y + radius * phi.sin());
    }
    p.vertex_offsets.push(p.vertices_x.len() as u32);
}

/// Appends a contact between rows a < b of `p` with contact point s and force f on b.
fn push_contact(c: &mut ContactTable, p: &ParticleTable, (a, b): (usize, usize), s: Vec2, f: Vec2) {
    let l = p.centre(b) - p.centre(a);
    let n = l / l.norm();
    let t = perp(n);
    c.i.push(p.id[a]);
    c.j.push(p.id[b]);
    c.sx.push(s.x);
    c.sy.push(s.y);
    c.nx.push(n.x);
    c.ny.push(n.y);
    c.overlap_area.push(1e-7);
    c.char_length.push(0.25 * l.norm());
    c.fn_total.push(f.dot(&n));
    c.fn_elastic.push(f.dot(&n));
    c.ft.push(f.dot(&t));
    c.fx.push(f.x);
    c.fy.push(f.y);
    c.mu_eff.push((f.dot(&t) / f.dot(&n)).abs());
}

/// A pile-shaped jittered lattice of about `base²·0.45` movable hexagons, `base` lattice
/// spacings wide at the bottom, on a floor of fixed hexagons whose tops are at y = 0.
fn heap(seed: u64, base: usize) -> StateSnapshot {
    let mut rng = SimRng::from_seed_u64(seed);
    let mut p = ParticleTable::default();
    let mut next_id = 5u32;
    let mut id = || {
        next_id += 3; // increasing, not contiguous
        next_id
    };
    let half = 0.5 * base as f64 * D;
    let n_floor = base as i32 / 2 + 3;
    for k in -n_floor..=n_floor {
        let c = vec2(k as f64 * D, -0.45 * D);
        push_particle(&mut p, id(), true, c, 0.5 * D, rng.uniform_in(0.0, 1.0));
    }
    let row_height = 0.5 * 3f64.sqrt() * D;
    for r in 0.. {
        let hw = half - r as f64 * 0.9 * D;
        if hw < D {
            break;
        }
        let shift = if r % 2 == 1 { 0.5 * D } else { 0.0 };
        let kmax = (hw / D).ceil() as i32 + 1;
        for k in -kmax..=kmax {
            let x = k as f64 * D + shift;
            if x.abs() > hw {
                continue;
            }
            let jitter = vec2(rng.uniform_in(-0.08, 0.08), rng.uniform_in(-0.08, 0.08)) * D;
            let c = vec2(x, 0.5 * D + r as f64 * row_height) + jitter;
            let radius = 0.5 * D * rng.uniform_in(0.85, 1.0);
            push_particle(&mut p, id(), false, c, radius, rng.uniform_in(0.0, 6.3));
        }
    }
    // Contacts: a simple cell list over the centres.
    let cell = 1.2 * D;
    let key = |v: Vec2| ((v.x / cell).floor() as i64, (v.y / cell).floor() as i64);
    let mut cells: std::collections::BTreeMap<(i64, i64), Vec<usize>> = Default::default();
    for row in 0..p.len() {
        cells.entry(key(p.centre(row))).or_default().push(row);
    }
    let mut pairs = Vec::new();
    for a in 0..p.len() {
        let (cx, cy) = key(p.centre(a));
        for dx in -1..=1 {
            for dy in -1..=1 {
                for &b in cells.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                    let close = (p.centre(b) - p.centre(a)).norm() < cell;
                    if b > a && close && !(p.fixed[a] && p.fixed[b]) {
                        pairs.push((a, b));
                    }
                }
            }
        }
    }
    pairs.sort_unstable();
    let mut c = ContactTable::default();
    for (a, b) in pairs {
        let l = p.centre(b) - p.centre(a);
        let s = p.centre(a) + l * rng.uniform_in(0.35, 0.65) + perp(l) * rng.uniform_in(-0.1, 0.1);
        let n = l / l.norm();
        let f = n * rng.uniform_in(0.5, 2.0) + perp(n) * rng.uniform_in(-0.3, 0.3);
        push_contact(&mut c, &p, (a, b), s, f);
    }
    StateSnapshot { time: 1.0, gravity: 9.81, particles: p, contacts: c }
}

/// The state after moving every movable particle by du(x) and turning it by dθ(x), x being its
/// pre-state centre. Vertices and contacts are left as they were (the analysis reads only the
/// post state's centres and angles).
fn displaced(
    pre: &StateSnapshot,
    du: impl Fn(Vec2) -> Vec2,
    dtheta: impl Fn(Vec2) -> f64,
) -> StateSnapshot {
    let mut post = pre.clone();
    post.time += 0.5;
    let p = &mut post.particles;
    for row in 0..p.len() {
        if p.fixed[row] {
            continue;
        }
        let x = vec2(p.x[row], p.y[row]);
        let d = du(x);
        p.x[row] += d.x;
        p.y[row] += d.y;
        p.theta[row] += dtheta(x);
    }
    post
}

fn affine(g: Gradient, c: Vec2) -> impl Fn(Vec2) -> Vec2 {
    move |x| vec2(g.dux_dx * x.x + g.dux_dy * x.y, g.duy_dx * x.x + g.duy_dy * x.y) + c
}

fn grid() -> GridSpec {
    GridSpec { side: 6.0 * D, stride: 6.0 * D, floor_top: 0.0 }
}

fn run(pre: &StateSnapshot, post: &StateSnapshot, params: &AnalysisParams) -> StrainAnalysis {
    let pre = NamedState { name: "pre", state: pre };
    let post = NamedState { name: "post", state: post };
    strain(pre, post, &grid(), params).unwrap()
}

/// Rows of `t` for `method`.
fn rows(t: &StrainTable, method: StrainMethod) -> Vec<usize> {
    (0..t.len()).filter(|&k| t.method[k] == method).collect()
}

/// Rows of `method` with a valid value (flag ok, or one_sided for the derivative methods),
/// asserting that there are at least `at_least`.
fn ok_rows(t: &StrainTable, method: StrainMethod, at_least: usize) -> Vec<usize> {
    let ok: Vec<usize> = rows(t, method).into_iter().filter(|&k| t.flag[k].has_value()).collect();
    assert!(ok.len() >= at_least, "{method:?}: only {} ok boxes", ok.len());
    ok
}

fn max_gradient_error(a: Gradient, b: Gradient) -> f64 {
    [a.dux_dx - b.dux_dx, a.dux_dy - b.dux_dy, a.duy_dx - b.duy_dx, a.duy_dy - b.duy_dy]
        .iter()
        .map(|e| e.abs())
        .fold(0.0, f64::max)
}

/// G − W: the gradient with its antisymmetric (spin) part removed, i.e. sym(G).
fn symmetric_part(g: Gradient) -> Gradient {
    let s = 0.5 * (g.dux_dy + g.duy_dx);
    Gradient { dux_dx: g.dux_dx, dux_dy: s, duy_dx: s, duy_dy: g.duy_dy }
}

fn spin(g: Gradient) -> f64 {
    0.5 * (g.duy_dx - g.dux_dy)
}

#[test]
fn affine_field_is_recovered_by_cambou_cundall_and_derivative_with_box_means() {
    let pre = heap(1, 60);
    let post = displaced(&pre, affine(G, vec2(1e-3, -2e-3)), |_| 0.0);
    let central =
        AnalysisParams { derivative_scheme: DerivativeScheme::Central, ..Default::default() };
    for params in [AnalysisParams::default(), central] {
        let t = run(&pre, &post, &params).table;
        for method in
            [StrainMethod::Cambou, StrainMethod::Cundall, StrainMethod::DerivativeBoxMeans]
        {
            for k in ok_rows(&t, method, 4) {
                let err = max_gradient_error(t.gradient(k), G);
                assert!(err < 1e-12, "{method:?} box ({}, {}): error {err:e}", t.ix[k], t.iy[k]);
                assert_eq!(t.uxy[k], 0.5 * (t.dux_dy[k] + t.duy_dx[k]));
                assert_eq!(t.rotation[k], 0.5 * (t.duy_dx[k] - t.dux_dy[k]));
                assert_eq!((t.uxx[k], t.uyy[k]), (t.dux_dx[k], t.duy_dy[k]));
            }
        }
    }
}

#[test]
fn liao_with_particles_turning_by_the_spin_recovers_the_symmetric_strain() {
    let pre = heap(2, 60);
    let w = spin(G);
    let post = displaced(&pre, affine(G, vec2(-1e-3, 5e-4)), |_| w);
    let t = run(&pre, &post, &AnalysisParams::default()).table;
    let e = symmetric_part(G);
    for k in ok_rows(&t, StrainMethod::Liao, 8) {
        let err = max_gradient_error(t.gradient(k), e);
        assert!(err < 1e-12, "Liao box ({}, {}): error {err:e}", t.ix[k], t.iy[k]);
        assert!((t.uxy[k] - e.dux_dy).abs() < 1e-12);
        assert!(t.rotation[k].abs() < 1e-12);
    }
    // Cambou, blind to rotations, still sees the full gradient.
    for k in ok_rows(&t, StrainMethod::Cambou, 8) {
        assert!(max_gradient_error(t.gradient(k), G) < 1e-12);
    }
}

#[test]
fn liao_equals_cambou_bit_for_bit_without_rotations() {
    let pre = heap(3, 50);
    let sym = symmetric_part(G);
    let post = displaced(&pre, affine(sym, vec2(0.0, 1e-3)), |_| 0.0);
    let t = run(&pre, &post, &AnalysisParams::default()).table;
    let (cambou, liao) = (rows(&t, StrainMethod::Cambou), rows(&t, StrainMethod::Liao));
    assert_eq!(cambou.len(), liao.len());
    assert!(!cambou.is_empty());
    for (&a, &b) in cambou.iter().zip(&liao) {
        assert_eq!(
            (t.ix[a], t.iy[a], t.n_used[a], t.flag[a]),
            (t.ix[b], t.iy[b], t.n_used[b], t.flag[b])
        );
        let (ga, gb) = (t.gradient(a), t.gradient(b));
        for (x, y) in [
            (ga.dux_dx, gb.dux_dx),
            (ga.dux_dy, gb.dux_dy),
            (ga.duy_dx, gb.duy_dx),
            (ga.duy_dy, gb.duy_dy),
        ] {
            assert_eq!(x.to_bits(), y.to_bits());
        }
    }
}

#[test]
fn rigid_rotation_gives_zero_strain_and_a_zero_liao_gradient() {
    let pre = heap(4, 60);
    let w = 0.2;
    let post = displaced(&pre, |x| perp(x) * w + vec2(2e-3, 1e-3), |_| w);
    let t = run(&pre, &post, &AnalysisParams::default()).table;
    for method in [StrainMethod::Cambou, StrainMethod::Cundall, StrainMethod::DerivativeBoxMeans] {
        for k in ok_rows(&t, method, 4) {
            let worst = t.uxx[k].abs().max(t.uyy[k].abs()).max(t.uxy[k].abs());
            assert!(worst < 1e-12, "{method:?} box ({}, {}): strain {worst:e}", t.ix[k], t.iy[k]);
            assert!((t.rotation[k] - w).abs() < 1e-12, "{method:?}: rotation {}", t.rotation[k]);
        }
    }
    // With dθ = w every contact point of the pair moves alike, de = 0: the whole Liao gradient
    // vanishes, spin included. (The paper's r × dθ sign would give a rotation of 2w.)
    for k in ok_rows(&t, StrainMethod::Liao, 8) {
        let err = max_gradient_error(
            t.gradient(k),
            Gradient { dux_dx: 0.0, dux_dy: 0.0, duy_dx: 0.0, duy_dy: 0.0 },
        );
        assert!(err < 1e-12, "Liao box ({}, {}): gradient {err:e}", t.ix[k], t.iy[k]);
    }
}

#[test]
fn particle_stress_obeys_the_virial_sum_rule() {
    let state = heap(5, 50);
    let stress = particle_stress(&state).unwrap();
    let p = &state.particles;
    assert_eq!(stress.sxx.len(), p.len());
    let mut lhs = [0.0; 4];
    for k in 0..p.len() {
        let a = p.area[k];
        for (acc, s) in
            lhs.iter_mut().zip([stress.sxx[k], stress.sxy[k], stress.syx[k], stress.syy[k]])
        {
            *acc += a * s;
        }
    }
    // Each contact contributes (s − x_j) ⊗ f + (s − x_i) ⊗ (−f) = −l ⊗ f, l = x_j − x_i.
    let row = |id: u32| p.id.iter().position(|&i| i == id).unwrap();
    let c = &state.contacts;
    let (mut rhs, mut scale) = ([0.0; 4], 0.0);
    for k in 0..c.len() {
        let l = p.centre(row(c.j[k])) - p.centre(row(c.i[k]));
        let f = vec2(c.fx[k], c.fy[k]);
        for (acc, v) in rhs.iter_mut().zip([l.x * f.x, l.x * f.y, l.y * f.x, l.y * f.y]) {
            *acc -= v;
        }
        scale += l.norm() * f.norm();
    }
    for (a, b) in lhs.iter().zip(rhs) {
        assert!((a - b).abs() < 1e-12 * scale, "{lhs:?} vs {rhs:?}");
    }
    // Repulsive contacts: compression is negative.
    assert!(lhs[0] < 0.0 && lhs[3] < 0.0);
}

#[test]
fn box_stress_sums_the_particle_stresses_of_its_members() {
    let state = heap(6, 60);
    let named = NamedState { name: "pre", state: &state };
    let stress = particle_stress(&state).unwrap();
    for g in [grid(), GridSpec { stride: 0.5 * grid().side, ..grid() }] {
        let boxes = box_stress(named, &g).unwrap();
        let p = &state.particles;
        for k in 0..boxes.len() {
            let b = g.bounds(BoxIndex { ix: boxes.ix[k], iy: boxes.iy[k] });
            assert_eq!(
                (b.x0, b.y0, b.x1, b.y1),
                (boxes.x0[k], boxes.y0[k], boxes.x1[k], boxes.y1[k])
            );
            let members: Vec<usize> =
                (0..p.len()).filter(|&r| !p.fixed[r] && b.contains(p.x[r], p.y[r])).collect();
            assert_eq!(members.len(), boxes.n_particles[k] as usize);
            let area: f64 = members.iter().map(|&r| p.area[r]).sum();
            let syy: f64 =
                members.iter().map(|&r| p.area[r] * stress.syy[r]).sum::<f64>() / (g.side * g.side);
            assert!((boxes.solid_fraction[k] - area / (g.side * g.side)).abs() < 1e-12);
            assert!(
                (boxes.syy[k] - syy).abs() < 1e-9 * (1.0 + syy.abs()),
                "{} vs {syy}",
                boxes.syy[k]
            );
        }
        // Tiling boxes: every movable particle above the floor top is in exactly one box.
        if g.stride == g.side {
            let above = (0..p.len()).filter(|&r| !p.fixed[r] && p.y[r] >= 0.0).count();
            assert_eq!(boxes.n_particles.iter().map(|&n| n as usize).sum::<usize>(), above);
        }
    }
}

/// Columns of particles resting on the floor, each carrying exactly the weight above it, with
/// contact points on the lines y = k·h; L = 4h, so the contacts between the bottom row of boxes
/// and the material above lie exactly on y = L.
fn columns(heights: &[usize], h: f64) -> StateSnapshot {
    let mut p = ParticleTable::default();
    let mut c = ContactTable::default();
    let g = 9.81;
    let mut id = 0;
    for (col, &n) in heights.iter().enumerate() {
        let x = (col as f64 - 2.3) * 1.7 * h;
        let floor_row = p.len();
        push_particle(&mut p, id, true, vec2(x, -0.5 * h), 0.5 * h, 0.0);
        id += 1;
        for k in 0..n {
            let radius = 0.5 * h * (0.8 + 0.05 * k as f64);
            push_particle(&mut p, id, false, vec2(x, (k as f64 + 0.5) * h), radius, 0.1 * k as f64);
            id += 1;
        }
        let rows: Vec<usize> = (floor_row..p.len()).collect();
        for k in 0..n {
            let weight_above: f64 = rows[k + 1..].iter().map(|&r| p.mass[r] * g).sum();
            let s = vec2(x + 0.1 * h * (k as f64 - 1.0), k as f64 * h);
            push_contact(&mut c, &p, (rows[k], rows[k + 1]), s, vec2(0.0, weight_above));
        }
    }
    StateSnapshot { time: 0.0, gravity: g, particles: p, contacts: c }
}

#[test]
fn bottom_row_vertical_force_is_the_height_weighted_weight() {
    let h = 0.02;
    let state = columns(&[7, 2, 4, 5, 9], h);
    let g = GridSpec { side: 4.0 * h, stride: 4.0 * h, floor_top: 0.0 };
    let p = &state.particles;
    let expected: f64 = -(0..p.len())
        .filter(|&r| !p.fixed[r])
        .map(|r| state.gravity * p.mass[r] * p.y[r].clamp(0.0, g.side) / g.side)
        .sum::<f64>();
    let weight: f64 =
        (0..p.len()).filter(|&r| !p.fixed[r]).map(|r| state.gravity * p.mass[r]).sum();
    let named = NamedState { name: "pre", state: &state };
    let force = bottom_row_vertical_force(&box_stress(named, &g).unwrap(), &g);
    assert!((force - expected).abs() < 1e-12 * weight, "{force} vs {expected}");
    // It is not the weight: particles inside the bottom row count with their height y'/L.
    assert!((force + weight).abs() > 0.05 * weight);
    // Overlapping boxes give the same force.
    let g2 = GridSpec { stride: h, ..g };
    let force2 = bottom_row_vertical_force(&box_stress(named, &g2).unwrap(), &g2);
    assert!((force2 - expected).abs() < 1e-12 * weight, "{force2} vs {expected}");
    // What the floor carries is the weight.
    assert!((floor_vertical_force(&state).unwrap() - weight).abs() < 1e-12 * weight);
}

/// A hand-made state on the grid L = 1: particles at the given centres, contacts between the
/// given row pairs at their midpoints.
fn tiny(centres: &[(f64, f64)], contacts: &[(usize, usize)]) -> StateSnapshot {
    let mut p = ParticleTable::default();
    for (k, &(x, y)) in centres.iter().enumerate() {
        push_particle(&mut p, 10 + 2 * k as u32, false, vec2(x, y), 0.05, 0.0);
    }
    let mut c = ContactTable::default();
    for &(a, b) in contacts {
        let s = 0.5 * (p.centre(a) + p.centre(b));
        push_contact(&mut c, &p, (a, b), s, vec2(0.0, 1.0));
    }
    StateSnapshot { time: 0.0, gravity: 9.81, particles: p, contacts: c }
}

fn flags_of(t: &StrainTable, ix: i32) -> Vec<(StrainMethod, StrainFlag, u32)> {
    (0..t.len()).filter(|&k| t.ix[k] == ix).map(|k| (t.method[k], t.flag[k], t.n_used[k])).collect()
}

#[test]
fn degenerate_boxes_are_flagged_with_nan() {
    use StrainFlag::*;
    use StrainMethod::*;
    // Box ix = 0: two particles, one contact. Box ix = 3: four collinear particles on a slanted
    // line with three contacts. Box ix = 6: a well-spread box of five particles, alone.
    let centres = [
        (0.1, 0.4),
        (0.2, 0.45),
        (2.6, 0.1),
        (2.8, 0.3),
        (3.0, 0.5),
        (3.2, 0.7),
        (5.7, 0.2),
        (6.3, 0.25),
        (6.0, 0.8),
        (5.8, 0.6),
        (6.2, 0.5),
    ];
    let contacts = [(0, 1), (2, 3), (3, 4), (4, 5), (6, 9), (7, 10), (8, 9), (8, 10)];
    let pre = tiny(&centres, &contacts);
    let post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0);
    let g = GridSpec { side: 1.0, stride: 1.0, floor_top: 0.0 };
    let analyse = |params: &AnalysisParams| {
        let named = |name, state| NamedState { name, state };
        strain(named("a", &pre), named("b", &post), &g, params).unwrap().table
    };
    let t = analyse(&AnalysisParams::default());
    assert_eq!(
        flags_of(&t, 0),
        vec![
            (Cambou, TooFew, 1),
            (Cundall, TooFew, 2),
            (Liao, TooFew, 1),
            (Derivative, TooFew, 2),
            (DerivativeBoxMeans, TooFew, 2)
        ]
    );
    assert_eq!(
        flags_of(&t, 3),
        vec![
            (Cambou, Singular, 3),
            (Cundall, Singular, 4),
            (Liao, Singular, 3),
            (Derivative, NoNeighbour, 4),
            (DerivativeBoxMeans, NoNeighbour, 4)
        ]
    );
    assert_eq!(
        flags_of(&t, 6),
        vec![
            (Cambou, Ok, 4),
            (Cundall, Ok, 5),
            (Liao, Ok, 4),
            (Derivative, NoNeighbour, 5),
            (DerivativeBoxMeans, NoNeighbour, 5)
        ]
    );
    // With min_samples = 1 the single contact and the particle pair are singular instead.
    let t1 = analyse(&AnalysisParams { min_samples: 1, ..Default::default() });
    assert_eq!(
        flags_of(&t1, 0),
        vec![
            (Cambou, Singular, 1),
            (Cundall, Singular, 2),
            (Liao, Singular, 1),
            (Derivative, NoNeighbour, 2),
            (DerivativeBoxMeans, NoNeighbour, 2)
        ]
    );
    for t in [&t, &t1] {
        for k in 0..t.len() {
            let values = [
                t.dux_dx[k],
                t.dux_dy[k],
                t.duy_dx[k],
                t.duy_dy[k],
                t.uxx[k],
                t.uyy[k],
                t.uxy[k],
                t.rotation[k],
            ];
            if t.flag[k] == Ok {
                assert!(values.iter().all(|v| v.is_finite()));
                assert!(max_gradient_error(t.gradient(k), G) < 1e-12);
            } else {
                assert!(values.iter().all(|v| v.is_nan()), "row {k}: {values:?}");
            }
        }
    }
}

#[test]
fn derivative_falls_back_to_one_sided_differences_at_the_edges() {
    let pre = heap(7, 60);
    let post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0);
    for scheme in [DerivativeScheme::Forward, DerivativeScheme::Central] {
        let params = AnalysisParams {
            methods: vec![StrainMethod::Derivative],
            derivative_scheme: scheme,
            ..Default::default()
        };
        let t = run(&pre, &post, &params).table;
        let present: BTreeSet<(i32, i32)> = (0..t.len())
            .filter(|&k| t.n_used[k] >= params.min_samples)
            .map(|k| (t.ix[k], t.iy[k]))
            .collect();
        // The neighbours the requested stencil wants, per axis, and the fallback.
        type Offsets = [[(i32, i32); 2]; 2];
        let (wanted, fallback): (&[(i32, i32)], Offsets) = match scheme {
            DerivativeScheme::Forward => (&[(1, 0), (0, 1)], [[(-1, 0), (0, -1)]; 2]),
            DerivativeScheme::Central => {
                (&[(1, 0), (-1, 0), (0, 1), (0, -1)], [[(1, 0), (-1, 0)], [(0, 1), (0, -1)]])
            }
        };
        let (mut one_sided, mut none) = (0, 0);
        for k in 0..t.len() {
            if t.n_used[k] < params.min_samples {
                assert_eq!(t.flag[k], StrainFlag::TooFew);
                continue;
            }
            let has = |&(dx, dy): &(i32, i32)| present.contains(&(t.ix[k] + dx, t.iy[k] + dy));
            let axis_ok = |axis: usize| match scheme {
                DerivativeScheme::Forward => has(&wanted[axis]) || has(&fallback[axis][axis]),
                DerivativeScheme::Central => fallback[axis].iter().any(has),
            };
            let label = format!("{scheme:?} box ({}, {})", t.ix[k], t.iy[k]);
            if wanted.iter().all(has) {
                assert_eq!(t.flag[k], StrainFlag::Ok, "{label}");
            } else if axis_ok(0) && axis_ok(1) {
                assert_eq!(t.flag[k], StrainFlag::OneSided, "{label}");
                assert!(t.uyy[k].is_finite() && t.uxx[k].is_finite(), "{label}");
                one_sided += 1;
            } else {
                assert_eq!(t.flag[k], StrainFlag::NoNeighbour, "{label}");
                assert!(t.uyy[k].is_nan());
                none += 1;
            }
        }
        assert!(one_sided > 0 && none > 0, "{scheme:?}: {one_sided} one-sided, {none} none");
        if scheme == DerivativeScheme::Central {
            // The bottom row has no −y neighbour: at best one-sided there.
            assert!((0..t.len()).filter(|&k| t.iy[k] == 0).all(|k| t.flag[k] != StrainFlag::Ok));
        }
    }
}

#[test]
fn derivative_with_box_centre_spacing_is_the_papers_formula() {
    let pre = heap(8, 60);
    let post = displaced(&pre, |x| vec2(0.02 * x.y * x.y + 0.01 * x.x, -0.03 * x.x * x.y), |_| 0.0);
    let g = grid();
    // Box means computed here independently: (iy, ix) → (count, Σ du).
    let mut sums: std::collections::BTreeMap<(i32, i32), (usize, Vec2)> = Default::default();
    let (a, b) = (&pre.particles, &post.particles);
    for r in (0..a.len()).filter(|&r| !a.fixed[r]) {
        for bx in g.boxes_containing(a.centre(r)) {
            let e = sums.entry((bx.ix, bx.iy)).or_insert((0, Vec2::zeros()));
            e.0 += 1;
            e.1 += b.centre(r) - a.centre(r);
        }
    }
    let mean = |ix, iy| sums.get(&(ix, iy)).filter(|e| e.0 >= 3).map(|e| e.1 / e.0 as f64);
    for scheme in [DerivativeScheme::Forward, DerivativeScheme::Central] {
        // The default spacing is the paper's h: no parameter needed beyond the scheme.
        let params = AnalysisParams {
            methods: vec![StrainMethod::Derivative],
            derivative_scheme: scheme,
            ..Default::default()
        };
        assert_eq!(params.derivative_spacing, DerivativeSpacing::BoxCentres);
        let t = run(&pre, &post, &params).table;
        let h = g.stride;
        let mut seen = [0usize; 2];
        for k in ok_rows(&t, StrainMethod::Derivative, 3) {
            let (ix, iy) = (t.ix[k], t.iy[k]);
            let own = mean(ix, iy).unwrap();
            // Per axis: (+ end, − end, distance, midpoint offset) as SPEC §8 describes it.
            let axis = |plus: Option<Vec2>, minus: Option<Vec2>| match (scheme, plus, minus) {
                (DerivativeScheme::Central, Some(p), Some(m)) => (p, m, 2.0 * h, 0.0),
                (_, Some(p), _) => (p, own, h, 0.5 * h),
                (_, None, Some(m)) => (own, m, h, -0.5 * h),
                _ => unreachable!("box ({ix}, {iy}) has a value"),
            };
            let (xp, xm, hx, ox) = axis(mean(ix + 1, iy), mean(ix - 1, iy));
            let (yp, ym, hy, oy) = axis(mean(ix, iy + 1), mean(ix, iy - 1));
            let uxx = (xp.x - xm.x) / hx;
            let uyy = (yp.y - ym.y) / hy;
            let uxy = 0.5 * (yp.x - ym.x) / hy + 0.5 * (xp.y - xm.y) / hx;
            for (got, want) in [(t.uxx[k], uxx), (t.uyy[k], uyy), (t.uxy[k], uxy)] {
                assert!((got - want).abs() < 1e-12 * (1e-3 + want.abs()), "{got} vs {want}");
            }
            // Placed at the midpoint of each axis' pair of box centres.
            assert!((t.x_at[k] - (t.xc[k] + ox)).abs() < 1e-15, "x_at of ({ix}, {iy})");
            assert!((t.y_at[k] - (t.yc[k] + oy)).abs() < 1e-15, "y_at of ({ix}, {iy})");
            seen[usize::from(t.flag[k] == StrainFlag::OneSided)] += 1;
        }
        assert!(seen[0] > 0 && seen[1] > 0, "{scheme:?}: ok and one-sided boxes {seen:?}");
    }
}

/// A square lattice with 4 × 4 particles in every box of [`grid`], symmetric about each box
/// centre, so that the box means sit on the box centres, h apart; a rectangle of `nx` × `ny`
/// boxes (ix from −nx/2).
fn lattice(nx: i32, ny: i32) -> StateSnapshot {
    let g = grid();
    let mut p = ParticleTable::default();
    let mut id = 1;
    for iy in 0..ny {
        for ix in -nx / 2..nx - nx / 2 {
            let b = g.bounds(BoxIndex { ix, iy });
            for (i, j) in (0..4).flat_map(|i| (0..4).map(move |j| (i, j))) {
                let q = g.side / 4.0;
                let c = vec2(b.x0 + (f64::from(i) + 0.5) * q, b.y0 + (f64::from(j) + 0.5) * q);
                push_particle(&mut p, id, false, c, 0.3 * q, 0.0);
                id += 1;
            }
        }
    }
    StateSnapshot { time: 0.0, gravity: 9.81, particles: p, contacts: ContactTable::default() }
}

#[test]
fn derivative_with_h_recovers_an_affine_field_where_box_means_are_h_apart() {
    let pre = lattice(6, 4);
    let post = displaced(&pre, affine(G, vec2(1e-3, 2e-3)), |_| 0.0);
    for scheme in [DerivativeScheme::Forward, DerivativeScheme::Central] {
        let params = AnalysisParams {
            methods: vec![StrainMethod::Derivative, StrainMethod::DerivativeBoxMeans],
            derivative_scheme: scheme,
            ..Default::default()
        };
        let t = run(&pre, &post, &params).table;
        for method in params.methods.clone() {
            // Every box has a value: one-sided differences cover the rectangle's edges.
            let ok = ok_rows(&t, method, 24);
            assert_eq!(ok.len(), 24, "{scheme:?} {method:?}");
            for k in ok {
                let err = max_gradient_error(t.gradient(k), G);
                assert!(err < 1e-12, "{scheme:?} {method:?} ({}, {}): {err:e}", t.ix[k], t.iy[k]);
            }
        }
    }
}

#[test]
fn derivative_with_h_departs_from_box_means_where_boxes_are_partly_filled() {
    // An affine field on a heap: the box-means spacing recovers it everywhere, the paper's h
    // does not where a box's particles sit off its centre (the free surface, the toe).
    let pre = heap(13, 60);
    let post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0);
    let t = run(&pre, &post, &AnalysisParams::default()).table;
    let worst = ok_rows(&t, StrainMethod::Derivative, 4)
        .into_iter()
        .map(|k| max_gradient_error(t.gradient(k), G))
        .fold(0.0, f64::max);
    assert!(worst > 1e-3, "h spacing: worst error {worst:e}");
    for k in ok_rows(&t, StrainMethod::DerivativeBoxMeans, 4) {
        assert!(max_gradient_error(t.gradient(k), G) < 1e-12);
    }
}

#[test]
fn unmatched_particles_are_skipped_and_counted() {
    let pre = heap(9, 50);
    let mut post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0);
    // Drop two movable particles from the post state and add a new one.
    let drop: Vec<usize> =
        (0..post.particles.len()).filter(|&r| !post.particles.fixed[r]).take(2).collect();
    let old = std::mem::take(&mut post.particles);
    let p = &mut post.particles;
    for r in (0..old.len()).filter(|r| !drop.contains(r)) {
        let radius = (old.area[r] / (1.5 * 3f64.sqrt())).sqrt();
        push_particle(p, old.id[r], old.fixed[r], old.centre(r), radius, old.theta[r]);
    }
    push_particle(p, 1_000_000, false, vec2(0.0, 0.05), 0.5 * D, 0.0);
    let full =
        run(&pre, &displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0), &AnalysisParams::default());
    let a = run(&pre, &post, &AnalysisParams::default());
    assert_eq!((a.missing_in_post, a.missing_in_pre), (2, 1));
    assert_eq!(a.matched, pre.particles.len() - 2);
    assert_eq!(a.table.len(), full.table.len());
    let used = |t: &StrainTable, m| rows(t, m).iter().map(|&k| t.n_used[k]).sum::<u32>();
    assert_eq!(used(&a.table, StrainMethod::Cundall), used(&full.table, StrainMethod::Cundall) - 2);
    assert!(used(&a.table, StrainMethod::Cambou) < used(&full.table, StrainMethod::Cambou));
    for m in [StrainMethod::Cambou, StrainMethod::Cundall, StrainMethod::DerivativeBoxMeans] {
        for k in ok_rows(&a.table, m, 4) {
            assert!(max_gradient_error(a.table.gradient(k), G) < 1e-12);
        }
    }
}

#[test]
fn floor_contacts_count_only_when_asked() {
    let pre = heap(10, 50);
    let post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0);
    let without = run(&pre, &post, &AnalysisParams::default()).table;
    let with =
        run(&pre, &post, &AnalysisParams { include_floor_contacts: true, ..Default::default() })
            .table;
    let mut more = 0;
    for k in rows(&without, StrainMethod::Cambou) {
        assert!(with.n_used[k] >= without.n_used[k]);
        if with.n_used[k] > without.n_used[k] {
            more += 1;
            assert_eq!(with.iy[k], 0, "floor contacts lie in the bottom row");
            // The floor does not follow the field, so the fit is no longer exact.
            assert!(max_gradient_error(with.gradient(k), G) > 1e-6);
        }
    }
    assert!(more > 0);
}

#[test]
fn floor_contacts_of_a_poured_pile_count_in_the_bottom_row_only() {
    // A real pile: the floor polygons' tops are at the floor top, so every floor contact point
    // lies on or below it, in no box; included, it belongs to the bottom-row box above it.
    let states = crate::protocol::point_pile();
    let (pre, post) = (&states[0], &states[1]);
    let spec =
        crate::protocol::small_spec(sandpile::protocol::params::ProtocolKind::PointSource, 300);
    let without = AnalysisParams::default();
    let with = AnalysisParams { include_floor_contacts: true, ..Default::default() };
    let g = without.grid(spec.shapes.mean_diameter, pre.floor_top);
    let analyse = |params: &AnalysisParams| {
        let pre = NamedState { name: "pre", state: &pre.snapshot };
        let post = NamedState { name: "post", state: &post.snapshot };
        strain(pre, post, &g, params).unwrap().table
    };
    let (a, b) = (analyse(&without), analyse(&with));
    assert_eq!(a.len(), b.len());
    // Floor contacts, and the bottom-row boxes above their points (independent binning).
    let p = &pre.snapshot.particles;
    let fixed: BTreeSet<u32> = (0..p.len()).filter(|&k| p.fixed[k]).map(|k| p.id[k]).collect();
    let c = &pre.snapshot.contacts;
    let mut expected: std::collections::BTreeMap<i32, u32> = Default::default();
    let mut floor = 0;
    for k in 0..c.len() {
        if fixed.contains(&c.i[k]) != fixed.contains(&c.j[k]) {
            floor += 1;
            assert!(c.sy[k] <= pre.floor_top, "floor contact above the floor top");
            for bx in g.boxes_containing(vec2(c.sx[k], pre.floor_top)) {
                assert_eq!(bx.iy, 0);
                *expected.entry(bx.ix).or_default() += 1;
            }
        }
    }
    assert!(floor > 10, "{floor} floor contacts");
    let mut changed = 0;
    for k in 0..a.len() {
        let (m, ix, iy) = (a.method[k], a.ix[k], a.iy[k]);
        assert_eq!((m, ix, iy), (b.method[k], b.ix[k], b.iy[k]));
        let contact_based = matches!(m, StrainMethod::Cambou | StrainMethod::Liao);
        let same = a.gradient(k).dux_dx.to_bits() == b.gradient(k).dux_dx.to_bits()
            && a.uyy[k].to_bits() == b.uyy[k].to_bits()
            && a.uxy[k].to_bits() == b.uxy[k].to_bits();
        if contact_based && iy == 0 {
            let extra = expected.get(&ix).copied().unwrap_or(0);
            assert_eq!(b.n_used[k], a.n_used[k] + extra, "{m:?} box ({ix}, 0)");
            if extra == 0 {
                assert!(same, "{m:?} box ({ix}, 0) changed without floor contacts");
            } else if a.flag[k].has_value() {
                assert!(!same, "{m:?} box ({ix}, 0) did not change");
                changed += 1;
            }
        } else {
            assert_eq!(a.n_used[k], b.n_used[k], "{m:?} box ({ix}, {iy})");
            assert!(same, "{m:?} box ({ix}, {iy}) changed");
        }
    }
    assert!(changed >= 4, "{changed} bottom-row Cambou/Liao boxes changed");
}

fn bits_of_boxes(t: &BoxTable) -> Vec<u64> {
    let mut v: Vec<u64> = t.ix.iter().chain(&t.iy).map(|&i| i as u64).collect();
    v.extend(t.n_particles.iter().map(|&n| n as u64));
    for col in [
        &t.x0,
        &t.y0,
        &t.x1,
        &t.y1,
        &t.xc,
        &t.yc,
        &t.solid_fraction,
        &t.sxx,
        &t.sxy,
        &t.syx,
        &t.syy,
    ] {
        v.extend(col.iter().map(|x| x.to_bits()));
    }
    v
}

fn bits_of_strain(t: &StrainTable) -> Vec<u64> {
    let mut v: Vec<u64> = t.ix.iter().chain(&t.iy).map(|&i| i as u64).collect();
    v.extend(t.n_used.iter().map(|&n| n as u64));
    v.extend(t.method.iter().map(|&m| m as u64));
    v.extend(t.flag.iter().map(|&f| f as u64));
    for col in [
        &t.dux_dx,
        &t.dux_dy,
        &t.duy_dx,
        &t.duy_dy,
        &t.uxx,
        &t.uyy,
        &t.uxy,
        &t.rotation,
        &t.x0,
        &t.yc,
    ] {
        v.extend(col.iter().map(|x| x.to_bits()));
    }
    v
}

#[test]
fn analysis_is_deterministic_and_rows_are_ordered() {
    let pre = heap(11, 60);
    let mut rng = SimRng::from_seed_u64(99);
    let noise: Vec<(f64, f64, f64)> = (0..pre.particles.len())
        .map(|_| {
            (rng.uniform_in(-1e-5, 1e-5), rng.uniform_in(-1e-5, 1e-5), rng.uniform_in(-1e-3, 1e-3))
        })
        .collect();
    let mut post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| 0.0);
    for (r, n) in noise.iter().enumerate() {
        post.particles.x[r] += n.0;
        post.particles.y[r] += n.1;
        post.particles.theta[r] += n.2;
    }
    let once = run(&pre, &post, &AnalysisParams::default());
    let twice = run(&pre.clone(), &post.clone(), &AnalysisParams::default());
    assert_eq!(bits_of_strain(&once.table), bits_of_strain(&twice.table));
    assert_eq!(once.table.from_state, twice.table.from_state);
    let named = NamedState { name: "pre", state: &pre };
    let boxes = box_stress(named, &grid()).unwrap();
    assert_eq!(bits_of_boxes(&boxes), bits_of_boxes(&box_stress(named, &grid()).unwrap()));
    // Box stress from the particle stress computed once gives the same bits, on every grid.
    let stress = particle_stress_of(named).unwrap();
    assert_eq!(
        bits_of_boxes(&boxes),
        bits_of_boxes(&box_stress_with(named, &grid(), &stress).unwrap())
    );
    let coarse = GridSpec { side: 2.0 * grid().side, stride: 2.0 * grid().stride, ..grid() };
    assert_eq!(
        bits_of_boxes(&box_stress(named, &coarse).unwrap()),
        bits_of_boxes(&box_stress_with(named, &coarse, &stress).unwrap())
    );
    // A particle stress of another state (another particle count) is refused.
    let mut fewer = pre.clone();
    fewer.contacts = ContactTable::default();
    let rows = fewer.particles.len() - 1;
    let keep = |v: &mut Vec<f64>| v.truncate(rows);
    let p = &mut fewer.particles;
    p.id.truncate(rows);
    p.fixed.truncate(rows);
    for v in [&mut p.x, &mut p.y, &mut p.theta, &mut p.vx, &mut p.vy, &mut p.omega] {
        keep(v);
    }
    for v in [&mut p.area, &mut p.mass, &mut p.inertia] {
        keep(v);
    }
    let end = p.vertex_offsets[rows] as usize;
    p.vertex_offsets.truncate(rows + 1);
    p.vertices_x.truncate(end);
    p.vertices_y.truncate(end);
    let fewer = NamedState { name: "fewer", state: &fewer };
    assert!(box_stress_with(fewer, &grid(), &particle_stress_of(fewer).unwrap()).is_ok());
    assert!(box_stress_with(fewer, &grid(), &stress).is_err());

    // Boxes: strictly increasing (iy, ix). Strain: the same boxes for each method, methods in
    // the order of the parameters.
    let keys: Vec<(i32, i32)> = (0..boxes.len()).map(|k| (boxes.iy[k], boxes.ix[k])).collect();
    assert!(keys.windows(2).all(|w| w[0] < w[1]));
    let t = &once.table;
    assert_eq!(t.len(), StrainMethod::ALL.len() * keys.len());
    for (m, method) in StrainMethod::ALL.iter().enumerate() {
        for (k, key) in keys.iter().enumerate() {
            let row = m * keys.len() + k;
            assert_eq!((t.method[row], (t.iy[row], t.ix[row])), (*method, *key));
            assert_eq!((t.from_state[row].as_str(), t.to_state[row].as_str()), ("pre", "post"));
        }
    }
    // The noisy field still gives finite strains near G in well-filled boxes.
    let cundall = ok_rows(t, StrainMethod::Cundall, 4);
    assert!(cundall.iter().all(|&k| max_gradient_error(t.gradient(k), G) < 0.05));
}

#[test]
fn a_pile_of_6500_particles_analyses_well_under_a_second() {
    let pre = heap(12, 152);
    let movable = pre.particles.fixed.iter().filter(|&&f| !f).count();
    assert!((6000..7500).contains(&movable), "{movable} particles");
    let post = displaced(&pre, affine(G, vec2(0.0, 0.0)), |_| spin(G));
    let g = GridSpec { side: 12.0 * D, stride: 12.0 * D, floor_top: 0.0 };
    let start = Instant::now();
    let boxes = box_stress(NamedState { name: "pre", state: &pre }, &g).unwrap();
    let strains = strain(
        NamedState { name: "pre", state: &pre },
        NamedState { name: "post", state: &post },
        &g,
        &AnalysisParams::default(),
    )
    .unwrap();
    let elapsed = start.elapsed().as_secs_f64();
    eprintln!(
        "{movable} particles, {} contacts, {} boxes, {} strain rows: {:.1} ms",
        pre.contacts.len(),
        boxes.len(),
        strains.table.len(),
        1e3 * elapsed
    );
    assert!(elapsed < 1.0, "took {elapsed} s");
}
