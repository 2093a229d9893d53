//! Engine verification against closed-form physics: free fall, contact conservation laws,
//! restitution, a block on an incline, a settled column's floor reaction, and thread-count
//! determinism.

// Test inputs and oracles may use the platform's transcendental functions (clippy.toml keeps
// them out of the simulation path only).
#![allow(clippy::disallowed_methods)]

use sandpile::engine::contact_law::{ContactBodies, ContactLaw};
use sandpile::engine::floor::add_floor;
use sandpile::engine::{EngineError, EngineParams, Simulation};
use sandpile::geometry::{self, contact_frame, random_polygon, Overlap};
use sandpile::math::{cross, rotate, vec2, Vec2};
use sandpile::model::params::{ContactPointRule, Material, ShapeParams};
use sandpile::model::rng::SimRng;
use sandpile::model::state::SimState;

fn params(dt: f64) -> EngineParams {
    let mut p = EngineParams::default();
    p.integrator.dt = dt;
    p
}

fn sim_with_gravity(g: f64, params: EngineParams, threads: usize) -> Simulation {
    let state = SimState { gravity: g, gear_dt: params.integrator.dt, ..Default::default() };
    Simulation::new(state, params, threads)
}

fn rectangle(w: f64, h: f64) -> Vec<Vec2> {
    vec![
        vec2(-w / 2.0, -h / 2.0),
        vec2(w / 2.0, -h / 2.0),
        vec2(w / 2.0, h / 2.0),
        vec2(-w / 2.0, h / 2.0),
    ]
}

fn rotated(poly: &[Vec2], angle: f64) -> Vec<Vec2> {
    poly.iter().map(|v| rotate(*v, angle.cos(), angle.sin())).collect()
}

#[test]
fn free_fall_matches_half_g_t_squared() {
    let dt = 1e-5;
    let mut sim = sim_with_gravity(9.81, params(dt), 1);
    let shape = ShapeParams::default();
    let poly = random_polygon(&mut SimRng::from_seed_u64(3), &shape);
    sim.add_particle(&poly, vec2(0.1, 2.0), 0.3, vec2(0.5, 0.0), 1.5, false).unwrap();
    let steps = 20_000;
    for _ in 0..steps {
        sim.step().unwrap();
    }
    let st = sim.state();
    let t = st.time;
    let q = st.particles.gear[0][0];
    let y_exact = 2.0 - 0.5 * 9.81 * t * t;
    let x_exact = 0.1 + 0.5 * t;
    let phi_exact = 0.3 + 1.5 * t;
    assert!((t - steps as f64 * dt).abs() < 1e-15);
    assert!((q[1] - y_exact).abs() < 1e-12, "y {} vs {}", q[1], y_exact);
    assert!((q[0] - x_exact).abs() < 1e-12, "x {} vs {}", q[0], x_exact);
    assert!((q[2] - phi_exact).abs() < 1e-12, "phi {} vs {}", q[2], phi_exact);
    let vy = st.particles.gear[1][0][1] / dt;
    assert!((vy + 9.81 * t).abs() < 1e-9, "vy {vy}");
}

/// Two random polygons overlapping a little, with arbitrary velocities.
fn overlapping_pair(seed: u64) -> (Vec<Vec2>, Vec<Vec2>, Vec2, Vec2) {
    let mut rng = SimRng::from_seed_u64(seed);
    let shape = ShapeParams::default();
    let a = random_polygon(&mut rng, &shape);
    let b = random_polygon(&mut rng, &shape);
    // Move b along a random direction until the overlap is small but positive.
    let dir = {
        let t = rng.uniform_in(0.0, std::f64::consts::TAU);
        vec2(t.cos(), t.sin())
    };
    let xa = vec2(0.01, 0.02);
    let mut dist = 0.0;
    loop {
        dist += 1e-5;
        let xb = xa + dir * dist;
        let wa: Vec<Vec2> = a.iter().map(|v| v + xa).collect();
        let wb: Vec<Vec2> = b.iter().map(|v| v + xb).collect();
        if let Overlap::Separate = geometry::overlap_polygon_polygon(&wa, &wb) {
            let xb = xa + dir * (dist - 5e-4);
            return (a, b, xa, xb);
        }
    }
}

#[test]
fn a_contact_obeys_newtons_third_law_and_conserves_angular_momentum() {
    let material = Material::default();
    let law = ContactLaw::new(&material, 2e-6);
    for seed in 0..50 {
        let (a, b, xa, xb) = overlapping_pair(seed);
        let wa: Vec<Vec2> = a.iter().map(|v| v + xa).collect();
        let wb: Vec<Vec2> = b.iter().map(|v| v + xb).collect();
        let Overlap::Overlapping(g) = geometry::overlap_polygon_polygon(&wa, &wb) else {
            panic!("seed {seed}: expected overlap");
        };
        let frame = contact_frame(&g, xa, xb, ContactPointRule::Midpoint);
        let bodies = ContactBodies {
            v_i: vec2(0.3, -0.1),
            omega_i: 4.0,
            v_j: vec2(-0.2, 0.05),
            omega_j: -2.0,
            inv_mass_i: 1.0 / 0.2,
            inv_mass_j: 1.0 / 0.25,
            inv_inertia_i: 1.0 / 2e-6,
            inv_inertia_j: 1.0 / 3e-6,
        };
        let f = law.evaluate(g.area, 0.5 * g.area, 1e-3, &frame, &bodies);
        let on_j = f.force_on_j;
        let on_i = -on_j;
        // Third law: the forces are exactly opposite (by construction) and both act at s.
        assert_eq!((on_i + on_j).norm(), 0.0);
        // Angular momentum about the origin: r×F + T summed over both bodies vanishes.
        let l_rate = f.torque_i + cross(xa, on_i) + f.torque_j + cross(xb, on_j);
        let scale = on_j.norm() * (xa.norm() + xb.norm() + frame.r_i.norm());
        assert!(l_rate.abs() <= 1e-14 * scale, "seed {seed}: dL/dt = {l_rate:e}");
        // Repulsive normal part and Coulomb cap.
        assert!(f.fn_total >= 0.0 && f.fn_elastic > 0.0);
        assert!(f.ft.abs() <= material.friction * f.fn_elastic * (1.0 + 1e-12));
        assert!(on_j.dot(&frame.normal) >= 0.0);
    }
}

#[test]
fn a_collision_conserves_linear_momentum_and_angular_momentum() {
    let dt = 2e-6;
    let mut sim = sim_with_gravity(0.0, params(dt), 1);
    let shape = ShapeParams::default();
    let mut rng = SimRng::from_seed_u64(11);
    let a = random_polygon(&mut rng, &shape);
    let b = random_polygon(&mut rng, &shape);
    sim.add_particle(&a, vec2(-0.006, 0.0), 0.0, vec2(0.5, 0.02), 3.0, false).unwrap();
    sim.add_particle(&b, vec2(0.006, 0.001), 0.7, vec2(-0.4, 0.0), -1.0, false).unwrap();
    let momenta = |sim: &mut Simulation| {
        let p = &sim.state().particles;
        let (mut px, mut py, mut l) = (0.0, 0.0, 0.0);
        for k in 0..2 {
            let (q, v) = (p.gear[0][k], p.gear[1][k]);
            let (vx, vy, w) = (v[0] / dt, v[1] / dt, v[2] / dt);
            px += p.mass[k] * vx;
            py += p.mass[k] * vy;
            l += p.mass[k] * (q[0] * vy - q[1] * vx) + p.inertia[k] * w;
        }
        (px, py, l)
    };
    let before = momenta(&mut sim);
    let mut touched = false;
    for _ in 0..20_000 {
        sim.step().unwrap();
        touched |= sim.touching_pairs() > 0;
    }
    assert!(touched, "the particles never collided");
    let after = momenta(&mut sim);
    let p_scale = before.0.abs() + before.1.abs() + 1e-3;
    assert!((after.0 - before.0).abs() < 1e-12 * p_scale, "px {} -> {}", before.0, after.0);
    assert!((after.1 - before.1).abs() < 1e-12 * p_scale, "py {} -> {}", before.1, after.1);
    // Gear's corrector conserves linear momentum exactly (the correction is linear in the
    // force); angular momentum only to the integration error, which is tiny at this Δt.
    assert!(
        (after.2 - before.2).abs() < 1e-6 * before.2.abs().max(1e-6),
        "L {} -> {}",
        before.2,
        after.2
    );
}

/// Drops a square block flat onto a wide flat fixed slab from `height` (gap, m) and returns
/// (the largest gap after the first bounce, the final kinetic energy).
fn drop_block(gamma: f64, height: f64) -> (f64, f64) {
    let dt = 1e-5;
    let mut p = params(dt);
    p.material.normal_damping = gamma;
    let mut sim = sim_with_gravity(9.81, p, 1);
    let side = 0.01;
    sim.add_particle(&rectangle(0.2, 0.02), vec2(0.0, -0.01), 0.0, Vec2::zeros(), 0.0, true)
        .unwrap();
    sim.add_particle(
        &rectangle(side, side),
        vec2(0.0, side / 2.0 + height),
        0.0,
        Vec2::zeros(),
        0.0,
        false,
    )
    .unwrap();
    let mut bounced = false;
    let mut max_gap = 0.0f64;
    for _ in 0..100_000 {
        sim.step().unwrap();
        let st = sim.state_view();
        let gap = st.particles.gear[0][1][1] - side / 2.0;
        let vy = st.particles.gear[1][1][1] / dt;
        if sim.touching_pairs() > 0 && vy > 0.0 {
            bounced = true;
        }
        if bounced && sim.touching_pairs() == 0 {
            max_gap = max_gap.max(gap);
        }
    }
    (max_gap, sim.kinetic_energy())
}

#[test]
fn a_dropped_block_comes_to_rest_and_rebounds_less_with_more_damping() {
    let h = 0.005;
    let (gap_low, ke_low) = drop_block(0.05, h);
    let (gap_mid, _) = drop_block(0.3, h);
    let (gap_high, ke_high) = drop_block(0.75, h);
    assert!(
        gap_low > gap_mid && gap_mid > gap_high,
        "rebounds {gap_low:e} {gap_mid:e} {gap_high:e}"
    );
    assert!(gap_low < h, "rebound higher than the drop: {gap_low} vs {h}");
    assert!(gap_low > 0.2 * h, "weak damping should bounce high: {gap_low}");
    // At rest after 1 s: kinetic energy far below the potential energy of the drop.
    let e_drop = 0.5 * 0.0001 * 5000.0 * 9.81 * h;
    assert!(ke_high < 1e-9 * e_drop && ke_low < 1e-6 * e_drop, "KE {ke_low:e} {ke_high:e}");
}

/// A square block resting on a fixed slab inclined by `angle_deg`; returns the block's
/// velocity along the slope (down-slope positive) at times t1 and t2.
fn block_on_incline(angle_deg: f64, t1: f64, t2: f64) -> (f64, f64) {
    let dt = 1e-5;
    let mut sim = sim_with_gravity(9.81, params(dt), 1);
    let a = angle_deg.to_radians();
    let (down, normal) = (vec2(-a.cos(), -a.sin()), vec2(-a.sin(), a.cos()));
    let side = 0.01;
    let slab = rotated(&rectangle(0.6, 0.02), a);
    sim.add_particle(&slab, -normal * 0.01, 0.0, Vec2::zeros(), 0.0, true).unwrap();
    // Start touching with the static overlap depth m g cosα · l /(Y·side) approximately.
    let depth = 0.5 * 9.81 * a.cos() * 0.005 / (1e7 * side);
    let centre = normal * (side / 2.0 - depth);
    sim.add_particle(&rotated(&rectangle(side, side), a), centre, 0.0, Vec2::zeros(), 0.0, false)
        .unwrap();
    let mut out = (f64::NAN, f64::NAN);
    let steps = (t2 / dt).round() as usize;
    for k in 1..=steps {
        sim.step().unwrap();
        let v = sim.state_view().particles.gear[1][1];
        let along = (v[0] * down.x + v[1] * down.y) / dt;
        if k == (t1 / dt).round() as usize {
            out.0 = along;
        }
        if k == steps {
            out.1 = along;
        }
    }
    out
}

#[test]
fn a_block_on_a_gentle_incline_sticks() {
    // tan 20° = 0.36 < μ = 0.54.
    let (v1, v2) = block_on_incline(20.0, 0.2, 0.5);
    assert!(v1.abs() < 1e-4 && v2.abs() < 1e-4, "block creeps: {v1:e} {v2:e} m/s");
}

#[test]
fn a_block_on_a_steep_incline_slides_with_coulomb_acceleration() {
    // tan 35° = 0.70 > μ: a = g (sin α − μ cos α).
    let a = 35f64.to_radians();
    let expected = 9.81 * (a.sin() - 0.54 * a.cos());
    let (t1, t2) = (0.1, 0.3);
    let (v1, v2) = block_on_incline(35.0, t1, t2);
    let measured = (v2 - v1) / (t2 - t1);
    assert!((measured - expected).abs() < 0.03 * expected, "a = {measured} vs {expected} m/s²");
}

/// A column of polygons dropped onto a rough floor, settled with the paper's damping.
fn settled_column(n: usize, threads: usize, steps: usize) -> Simulation {
    let dt = 1e-5;
    let mut sim = sim_with_gravity(9.81, params(dt), threads);
    let shape = ShapeParams::default();
    let mut rng = SimRng::from_seed_u64(2024);
    add_floor(&mut sim, &mut rng, &shape, 0.3).unwrap();
    let d = shape.mean_diameter;
    let per_row = 5;
    for k in 0..n {
        let poly = random_polygon(&mut rng, &shape);
        let (col, row) = ((k % per_row) as f64, (k / per_row) as f64);
        let pos =
            vec2((col - 2.0) * 1.35 * d + rng.uniform_in(-0.05, 0.05) * d, (row + 0.8) * 1.35 * d);
        sim.add_particle(
            &poly,
            pos,
            rng.uniform_in(0.0, std::f64::consts::TAU),
            Vec2::zeros(),
            0.0,
            false,
        )
        .unwrap();
    }
    for k in 0..steps {
        sim.step().unwrap();
        if k % 1000 == 0 {
            sim.remove_below(-0.05);
        }
    }
    sim
}

#[test]
fn a_settled_column_rests_and_the_floor_carries_its_weight() {
    let mut sim = settled_column(50, 1, 150_000);
    let p = sim.snapshot().particles;
    let n_movable = p.fixed.iter().filter(|f| !**f).count();
    assert!(n_movable >= 48, "{} particles fell off the floor", 50 - n_movable);
    let n = n_movable as f64;
    let mass_mean: f64 = (0..p.len()).filter(|&k| !p.fixed[k]).map(|k| p.mass[k]).sum::<f64>() / n;
    // At rest: over the last 0.1 s no centre but the two strays below moves by more than 1e-5 m (0.15 % of d), and the kinetic energy
    // per particle is within a few times SPEC's rest threshold 1e-7·m̄·g·d. (At this test's
    // Δt = 1e-5 s, five times the paper's, weakly damped rocking of single polygons leaves a
    // residual at about the threshold; see the engine notes.)
    for _ in 0..10_000 {
        sim.step().unwrap();
    }
    let snap = sim.snapshot();
    let q = &snap.particles;
    // The two that moved most are left out, as SPEC's rest criterion leaves out the most
    // energetic (`ignore_most_energetic`): the column spreads into a low heap 0.2 m wide, and a
    // polygon that rolled off it may still be tipping slowly over a corner of the rough floor
    // (seeds 2024–2029 at 1.5 s, with the engine's sines of 751be2b: at most two particles
    // moved by more than 1e-5 m per 0.1 s in five of six, strays far out on the floor at
    // 1e-5–8e-4 m; in the sixth, 2027, the heap itself was still settling. With the sines
    // before, the largest displacement exceeded 1e-5 m for four of the six seeds too.)
    let mut moved: Vec<f64> =
        (0..q.len()).map(|k| (q.x[k] - p.x[k]).hypot(q.y[k] - p.y[k])).collect();
    moved.sort_by(f64::total_cmp);
    let strays = &moved[moved.len() - 2..];
    let moved = moved[moved.len() - 3];
    assert!(moved < 1e-5, "a particle moved {moved:e} m in 0.1 s (the two strays: {strays:?})");
    let ke = sim.kinetic_energy() / n;
    assert!(ke < 5e-7 * mass_mean * 9.81 * 6.8e-3, "not at rest: {ke:e} J/m per particle");
    let p = q;
    let weight: f64 = (0..p.len()).filter(|&k| !p.fixed[k]).map(|k| p.mass[k] * 9.81).sum();
    let fixed_ids: std::collections::BTreeSet<u32> =
        (0..p.len()).filter(|&k| p.fixed[k]).map(|k| p.id[k]).collect();
    // The floor reaction, averaged over 0.02 s to filter the contacts' residual vibration.
    let samples = 2_000;
    let mut reaction = 0.0;
    for _ in 0..samples {
        sim.step().unwrap();
        let c = sim.snapshot().contacts;
        for k in 0..c.len() {
            if fixed_ids.contains(&c.i[k]) {
                reaction += c.fy[k];
            } else if fixed_ids.contains(&c.j[k]) {
                reaction -= c.fy[k];
            }
        }
    }
    reaction /= samples as f64;
    assert!(
        (reaction - weight).abs() < 1e-3 * weight,
        "floor reaction {reaction} vs weight {weight}"
    );
}

#[test]
fn one_two_and_three_threads_give_bit_identical_states() {
    // Three threads: the middle run has a contested part on both sides.
    let mut sims: Vec<Simulation> = (1..=3).map(|t| settled_column(120, t, 6_000)).collect();
    // The narrow phase's running count of touching pairs is the contact table's length.
    for sim in &mut sims {
        assert_eq!(sim.touching_pairs(), sim.snapshot().contacts.i.len());
    }
    let states: Vec<SimState> = sims.into_iter().map(Simulation::into_state).collect();
    let bits = |s: &SimState| -> Vec<u64> {
        s.particles.gear.iter().flatten().flatten().map(|x| x.to_bits()).collect()
    };
    for (t, other) in states.iter().enumerate().skip(1) {
        assert_eq!(bits(&states[0]), bits(other), "{} threads", t + 1);
        assert_eq!(states[0].contacts, other.contacts, "{} threads", t + 1);
    }
    assert!(!states[0].contacts.is_empty());
}

#[test]
fn an_unstable_time_step_is_refused_with_the_limit_named() {
    let mut sim = sim_with_gravity(9.81, params(5e-4), 1);
    let poly = random_polygon(&mut SimRng::from_seed_u64(1), &ShapeParams::default());
    let err = sim.add_particle(&poly, vec2(0.0, 0.1), 0.0, Vec2::zeros(), 0.0, false).unwrap_err();
    assert!(matches!(err, EngineError::UnstableTimeStep { .. }));
    let msg = err.to_string();
    assert!(msg.contains("dt = 5e-4") && msg.contains("limit"), "{msg}");
}

#[test]
fn particles_below_the_floor_are_removed_and_counted() {
    let mut sim = sim_with_gravity(9.81, params(1e-5), 1);
    let poly = random_polygon(&mut SimRng::from_seed_u64(1), &ShapeParams::default());
    sim.add_particle(&poly, vec2(0.0, 0.1), 0.0, Vec2::zeros(), 0.0, false).unwrap();
    sim.add_particle(&poly, vec2(0.05, -0.2), 0.0, Vec2::zeros(), 0.0, false).unwrap();
    assert_eq!(sim.remove_below(-0.1), 1);
    let st = sim.state();
    assert_eq!(st.removed, 1);
    assert_eq!(st.particles.id, vec![0]);
    sim.step().unwrap();
}

#[test]
fn a_particle_leaving_the_domain_upwards_fails_the_job() {
    let mut p = params(1e-5);
    p.integrator.ceiling = 0.2;
    let mut sim = sim_with_gravity(9.81, p, 1);
    let poly = random_polygon(&mut SimRng::from_seed_u64(1), &ShapeParams::default());
    sim.add_particle(&poly, vec2(0.0, 0.1), 0.0, vec2(0.0, 50.0), 0.0, false).unwrap();
    let err = (0..10_000).find_map(|_| sim.step().err()).expect("the escape was not caught");
    assert!(matches!(err, EngineError::Escaped { id: 0, .. }), "{err}");
}

/// Regression guard: inserting or removing a far-away particle must not disturb the contact
/// history (springs and previous areas) of the others — losing it would kick the pile at every
/// insertion.
#[test]
fn contact_history_survives_insertion_and_removal_elsewhere() {
    let mut a = settled_column(30, 1, 20_000);
    let mut b = settled_column(30, 1, 20_000);
    let poly = random_polygon(&mut SimRng::from_seed_u64(99), &ShapeParams::default());
    b.add_particle(&poly, vec2(0.0, 1.0), 0.0, Vec2::zeros(), 0.0, false).unwrap();
    for _ in 0..500 {
        a.step().unwrap();
        b.step().unwrap();
    }
    b.remove_below(0.5 - 1e9); // nothing
    let far = b.state_view().particles.len() - 1;
    assert!(b.state_view().particles.gear[0][far][1] > 0.5);
    let (sa, sb) = (a.state().clone(), b.state().clone());
    assert!(!sa.contacts.is_empty());
    assert_eq!(sa.contacts, sb.contacts, "history changed by a far-away insertion");
    let n = sa.particles.len();
    assert_eq!(sa.particles.gear[0][..n], sb.particles.gear[0][..n]);
}

#[test]
fn a_heap_with_its_rows_shuffled_moves_as_the_original() {
    // `study bench --shuffle` only moves particles in memory: ids are renumbered and the
    // contact history follows its pairs.
    let heap = sandpile::bench::build_settled_heap(150, 3, 1, &mut |_| {}).unwrap();
    assert!(!heap.contacts.is_empty());
    let shuffled = sandpile::bench::shuffled(heap.clone(), 9);
    let (p, q) = (&heap.particles, &shuffled.particles);
    // The same particle in both: matched by its (unique) body-frame vertices.
    let row_in_q = |k: usize| {
        (0..q.len()).find(|&r| q.local_vertices_of(r) == p.local_vertices_of(k)).unwrap()
    };
    let map: Vec<usize> = (0..p.len()).map(row_in_q).collect();
    assert!(map.iter().enumerate().any(|(k, &r)| k != r), "the order did not change");

    let params = EngineParams::default();
    let dt = params.integrator.dt;
    let (mut a, mut b) =
        (Simulation::new(heap, params.clone(), 1), Simulation::new(shuffled, params, 1));
    a.set_dt(dt);
    b.set_dt(dt);
    for _ in 0..200 {
        a.step().unwrap();
        b.step().unwrap();
    }
    assert_eq!(a.touching_pairs(), b.touching_pairs());
    let (sa, sb) = (a.state_view(), b.state_view());
    // A spring of the wrong sign (or lost history) changed velocities by up to 0.8 m/s or rad/s
    // within these steps; other orders of summation and of the two ends of a pair differ by
    // round-off only, amplified to about 1e-11 by the heap's residual motion.
    let mut worst = 0.0f64;
    for (k, &r) in map.iter().enumerate() {
        let (va, vb) = (sa.particles.gear[1][k], sb.particles.gear[1][r]);
        for c in 0..3 {
            worst = worst.max((va[c] - vb[c]).abs() / dt);
        }
    }
    assert!(worst < 1e-9, "largest velocity difference {worst:e} (m/s or rad/s)");
}

#[test]
fn bench_versus_threads_times_both_simulations_in_blocks_to_the_same_bits() {
    // `study bench --versus-threads`: a second simulation of the same heap on other threads,
    // in alternating blocks; both must take every step and end with the same bits.
    let cfg = sandpile::bench::BenchConfig {
        particles: 120,
        steps: 30,
        threads: 2,
        seed: 5,
        cache_dir: None,
        shuffle: Some(3),
        sort_every: Some(8),
        state_dir: None,
        checkpoint: None,
        baseline_isa: false,
        versus_threads: Some(1),
        versus_single_steps: false,
        block_steps: 7,
        // Both simulations warm up alike, or they would end apart.
        warmup_steps: 4,
    };
    let report = sandpile::bench::run(&cfg, &mut |_| {}).unwrap();
    assert_eq!(report.warmup_steps, 4);
    let versus = report.versus.expect("a versus report");
    assert_eq!((versus.threads, versus.blocks, versus.block_steps), (1, 5, 7));
    assert!(versus.same_state, "the two simulations ended apart");
    assert!(versus.speedup.is_finite() && versus.speedup > 0.0);
    assert!(versus.speedup_min <= versus.speedup_median);
    assert!(versus.speedup_median <= versus.speedup_max);
    let rates = versus.particle_steps_per_second / report.particle_steps_per_second;
    assert!((rates * versus.speedup - 1.0).abs() < 1e-9, "rates and speed-up disagree");
    // Without it the JSON line has no `versus` key (users' scripts read the line).
    let plain = sandpile::bench::BenchConfig { versus_threads: None, ..cfg };
    let line = serde_json::to_string(&sandpile::bench::run(&plain, &mut |_| {}).unwrap()).unwrap();
    assert!(!line.contains("versus"), "{line}");
}

#[test]
fn bench_warms_up_before_the_timed_steps_but_not_without_any() {
    // The stored state comes after the untimed first step, the warm-up and the timed steps;
    // with no timed steps (the round-off comparison of two builds) after the first step only.
    let dir = tempfile::tempdir().unwrap();
    let cfg = |steps: u64, state: &str| sandpile::bench::BenchConfig {
        particles: 60,
        steps,
        threads: 2,
        seed: 4,
        cache_dir: None,
        shuffle: None,
        sort_every: None,
        state_dir: Some(dir.path().join(state)),
        checkpoint: None,
        baseline_isa: false,
        versus_threads: None,
        versus_single_steps: false,
        block_steps: 250,
        warmup_steps: 9,
    };
    let timed = sandpile::bench::run(&cfg(6, "timed"), &mut |_| {}).unwrap();
    let (snap, _) = sandpile::store::read_state(&dir.path().join("timed")).unwrap();
    assert_eq!((timed.warmup_steps, timed.steps), (9, 6));
    assert!((snap.time / timed.dt - 16.0).abs() < 1e-6, "{} steps", snap.time / timed.dt);
    let untimed = sandpile::bench::run(&cfg(0, "untimed"), &mut |_| {}).unwrap();
    let (snap, _) = sandpile::store::read_state(&dir.path().join("untimed")).unwrap();
    assert_eq!(untimed.warmup_steps, 0);
    assert!((snap.time / untimed.dt - 1.0).abs() < 1e-6, "{} steps", snap.time / untimed.dt);
}

/// A small settled heap for the row-order tests.
fn small_heap() -> SimState {
    sandpile::bench::build_settled_heap(150, 3, 1, &mut |_| {}).unwrap()
}

fn run_sorted(state: SimState, threads: usize, sort: Option<u64>, steps: u64) -> Simulation {
    let params = EngineParams::default();
    let dt = params.integrator.dt;
    let mut sim = Simulation::new(state, params, threads);
    sim.set_dt(dt);
    sim.set_row_sort(sort);
    for _ in 0..steps {
        sim.step().unwrap();
    }
    sim
}

#[test]
fn rows_in_spatial_order_move_as_in_id_order_and_are_handed_out_in_id_order() {
    // Shuffled first, so that sorting has something to do.
    let heap = sandpile::bench::shuffled(small_heap(), 4);
    let mut plain = run_sorted(heap.clone(), 1, None, 200);
    let mut sorted = run_sorted(heap, 1, Some(50), 200);
    assert!(!sorted.state_view().particles.in_id_order(), "the rows were never reordered");
    assert!(plain.state_view().particles.in_id_order());
    let (a, b) = (plain.snapshot(), sorted.snapshot());
    // Snapshots in id order with the lower id as i, whatever the rows' order.
    assert_eq!(a.particles.id, b.particles.id);
    assert!(b.particles.id.windows(2).all(|w| w[0] < w[1]));
    let pairs = |s: &sandpile::model::snapshot::StateSnapshot| {
        s.contacts.i.iter().zip(&s.contacts.j).map(|(&i, &j)| (i, j)).collect::<Vec<_>>()
    };
    assert_eq!(pairs(&a), pairs(&b));
    assert!(pairs(&b).windows(2).all(|w| w[0] < w[1]) && pairs(&b).iter().all(|p| p.0 < p.1));
    // The same motion to round-off (another order of summation, pairs evaluated the other way
    // round); a lost history or a sign error would show at 1e-2 or more.
    let worst =
        |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
    assert!(worst(&a.particles.vx, &b.particles.vx) < 1e-9);
    assert!(worst(&a.particles.omega, &b.particles.omega) < 1e-9);
    assert!(worst(&a.contacts.nx, &b.contacts.nx) < 1e-9);
    let scale = a.contacts.fn_total.iter().cloned().fold(0.0, f64::max);
    assert!(worst(&a.contacts.fx, &b.contacts.fx) < 1e-9 * scale);
    assert!(worst(&a.contacts.ft, &b.contacts.ft) < 1e-9 * scale);
    // The history handed out is sorted by key and holds the same contacts.
    let (ca, cb) = (plain.into_state().contacts, sorted.state().contacts.clone());
    assert!(cb.windows(2).all(|w| w[0].key < w[1].key));
    assert_eq!(
        ca.iter().map(|c| c.key).collect::<Vec<_>>(),
        cb.iter().map(|c| c.key).collect::<Vec<_>>()
    );
}

#[test]
fn rows_in_spatial_order_give_the_same_bits_on_two_threads_and_after_a_resume() {
    let heap = sandpile::bench::shuffled(small_heap(), 4);
    let bits = |s: &SimState| -> Vec<u64> {
        s.particles.gear.iter().flatten().flatten().map(|x| x.to_bits()).collect()
    };
    let one = run_sorted(heap.clone(), 1, Some(40), 200).into_state();
    let two = run_sorted(heap.clone(), 2, Some(40), 200).into_state();
    assert_eq!(bits(&one), bits(&two));
    assert_eq!(one.contacts, two.contacts);
    // Interrupted after 130 steps (between two sorts) and resumed from the saved state.
    let first = run_sorted(heap, 1, Some(40), 130).into_state();
    assert!(!first.particles.in_id_order());
    let resumed = run_sorted(first, 1, Some(40), 70).into_state();
    assert_eq!(resumed.particles.id, one.particles.id);
    assert_eq!(bits(&resumed), bits(&one));
    assert_eq!(resumed.contacts, one.contacts);
}

#[test]
fn batched_steps_give_the_bits_of_single_steps() {
    // `Simulation::steps` predicts each step in the pass of the corrector before it. With the
    // gravity changed before every step, the rows sorted every 40 steps (a sorting step is
    // predicted after its sort) and the neighbour list made stale by the motion, it gives the
    // bits of one `step` at a time: on one thread and two, in batches ending anywhere.
    let mut heap = sandpile::bench::shuffled(small_heap(), 4);
    // Lifted at 3 m/s: the list goes stale every 80 or so steps (half the 1 mm skin).
    for k in 0..heap.particles.len() {
        if !heap.particles.fixed[k] {
            heap.particles.gear[1][k][1] = 3.0 * heap.gear_dt;
        }
    }
    let gravity = |k: u64| 9.81 * (1.0 - 1e-3 * k as f64);
    let start = |threads: usize, sort: Option<u64>| {
        let params = EngineParams::default();
        let dt = params.integrator.dt;
        let mut sim = Simulation::new(heap.clone(), params, threads);
        sim.set_dt(dt);
        sim.set_row_sort(sort);
        sim
    };
    let bits = |s: &SimState| -> Vec<u64> {
        s.particles.gear.iter().flatten().flatten().map(|x| x.to_bits()).collect()
    };
    for sort in [None, Some(40)] {
        let mut single = start(1, sort);
        for k in 0..200 {
            single.set_gravity(gravity(k));
            single.step().unwrap();
        }
        let rebuilds = single.neighbour_rebuilds();
        // The first step's, and those the motion made.
        assert!(rebuilds >= 3, "{rebuilds} rebuilds");
        let single = single.into_state();
        assert_eq!(single.steps, heap.steps + 200);
        for (threads, batches) in [(1, vec![200]), (2, vec![200]), (2, vec![13, 40, 1, 99, 47])] {
            let mut sim = start(threads, sort);
            let mut done = 0;
            for count in batches {
                sim.steps(count, |k| Some(gravity(done + k))).unwrap();
                done += count;
            }
            assert_eq!(sim.neighbour_rebuilds(), rebuilds);
            assert_eq!(sim.state_view().gravity, gravity(199));
            let state = sim.into_state();
            assert_eq!(state.steps, single.steps);
            assert_eq!(bits(&state), bits(&single), "{threads} thread(s), sorted {sort:?}");
            assert_eq!(state.contacts, single.contacts);
        }
    }
}

#[test]
fn bench_versus_single_steps_times_batched_and_single_steps_in_blocks() {
    let cfg = sandpile::bench::BenchConfig {
        particles: 120,
        steps: 30,
        threads: 2,
        seed: 5,
        cache_dir: None,
        shuffle: None,
        sort_every: None,
        state_dir: None,
        checkpoint: None,
        baseline_isa: false,
        versus_threads: None,
        versus_single_steps: true,
        block_steps: 7,
        warmup_steps: 4,
    };
    let report = sandpile::bench::run(&cfg, &mut |_| {}).unwrap();
    let single = report.single_steps.expect("a single-steps report");
    assert_eq!((single.blocks, single.block_steps), (5, 7));
    assert!(single.speedup.is_finite() && single.speedup > 0.0);
    assert!(single.speedup_min <= single.speedup_median);
    assert!(single.speedup_median <= single.speedup_max);
    let rates = single.particle_steps_per_second / report.particle_steps_per_second;
    assert!((rates * single.speedup - 1.0).abs() < 1e-9, "rates and speed-up disagree");
    assert!(report.versus.is_none());
}

/// The hot loops compiled for the processor's best instruction set (AVX2 on most x86-64) give
/// the bits of the baseline build, on one thread and two, with the rows sorted too. On a
/// processor without AVX2 both runs are the baseline and the test checks only that.
#[test]
fn the_hot_loops_give_the_same_bits_on_every_instruction_set() {
    use sandpile::engine::Isa;
    let heap = sandpile::bench::shuffled(small_heap(), 9);
    let run = |isa: Isa, threads: usize| {
        let params = EngineParams::default();
        let dt = params.integrator.dt;
        let mut sim = Simulation::new(heap.clone(), params, threads);
        sim.set_dt(dt);
        sim.set_row_sort(Some(60));
        sim.set_isa(isa);
        assert_eq!(sim.isa(), isa);
        for _ in 0..150 {
            sim.step().unwrap();
        }
        sim.into_state()
    };
    let bits = |s: &SimState| -> Vec<u64> {
        s.particles.gear.iter().flatten().flatten().map(|x| x.to_bits()).collect()
    };
    eprintln!("best instruction set here: {}", Isa::detect().name());
    let base = run(Isa::BASELINE, 1);
    assert!(!base.contacts.is_empty());
    for (isa, threads) in [(Isa::detect(), 1), (Isa::detect(), 2), (Isa::BASELINE, 2)] {
        let other = run(isa, threads);
        assert_eq!(bits(&base), bits(&other), "{} on {threads} thread(s)", isa.name());
        assert_eq!(base.contacts, other.contacts, "{} on {threads} thread(s)", isa.name());
    }
}
