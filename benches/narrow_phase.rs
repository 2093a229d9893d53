//! Narrow-phase benchmark: nanoseconds per polygon pair, for the two cases that dominate a
//! dense pile.
//!
//! - `overlap`: pairs overlapping by about 1 % (and 10 %) of a particle's area (resting
//!   contacts), random orientations and directions, at world positions up to 1 m from the
//!   origin.
//! - `reject`: pairs whose bounding circles overlap but whose polygons do not (what the broad
//!   phase passes on without a contact).
//!
//! Paper shapes (6–8 corners) and, for scale, 16-gons. Each benchmark cycles through 1024
//! different pairs so that branch prediction sees realistic variety; the reported time is per
//! pair. Run with `cargo bench --bench narrow_phase`.

// Test inputs and oracles may use the platform's transcendental functions (clippy.toml keeps
// them out of the simulation path only).
#![allow(clippy::disallowed_methods)]

use std::f64::consts::TAU;
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use sandpile::geometry::{
    bounding_radius, contact_frame, mass_properties_polygon, overlap_polygon_polygon,
    random_polygon, Overlap,
};
use sandpile::math::{rotate, vec2, Vec2};
use sandpile::model::params::{ContactPointRule, ShapeParams};
use sandpile::model::rng::SimRng;

const PAIRS: usize = 1024;

/// Two world-frame polygons and their centres of mass.
struct Pair {
    a: Vec<Vec2>,
    b: Vec<Vec2>,
    xa: Vec2,
    xb: Vec2,
}

fn place(v: &[Vec2], angle: f64, x: Vec2) -> Vec<Vec2> {
    let (s, c) = angle.sin_cos();
    v.iter().map(|p| x + rotate(*p, c, s)).collect()
}

fn area_of(p: &Pair) -> f64 {
    match overlap_polygon_polygon(&p.a, &p.b) {
        Overlap::Overlapping(g) => g.area,
        _ => 0.0,
    }
}

/// Two random body-frame shapes, orientations, a world position and a direction.
struct Setup {
    a: Vec<Vec2>,
    b: Vec<Vec2>,
    angle_a: f64,
    angle_b: f64,
    x: Vec2,
    u: Vec2,
    reach: f64,
}

impl Setup {
    fn draw(rng: &mut SimRng, shape: &ShapeParams) -> Self {
        let a = random_polygon(rng, shape);
        let b = random_polygon(rng, shape);
        let direction = rng.uniform_in(0.0, TAU);
        let reach = bounding_radius(&a) + bounding_radius(&b);
        Self {
            angle_a: rng.uniform_in(0.0, TAU),
            angle_b: rng.uniform_in(0.0, TAU),
            x: vec2(rng.uniform_in(-1.0, 1.0), rng.uniform_in(0.0, 0.5)),
            u: vec2(direction.cos(), direction.sin()),
            a,
            b,
            reach,
        }
    }

    /// The pair with B's centre at `distance` from A's along the direction.
    fn at(&self, distance: f64) -> Pair {
        let xb = self.x + self.u * distance;
        Pair {
            a: place(&self.a, self.angle_a, self.x),
            b: place(&self.b, self.angle_b, xb),
            xa: self.x,
            xb,
        }
    }
}

/// Pairs overlapping by `fraction` of the mean particle area, found by bisection on the
/// distance between the centres.
fn overlapping_pairs(shape: &ShapeParams, fraction: f64) -> Vec<Pair> {
    let mut rng = SimRng::from_seed_u64(1);
    let mut out = Vec::with_capacity(PAIRS);
    while out.len() < PAIRS {
        let s = Setup::draw(&mut rng, shape);
        let mean_area =
            0.5 * (mass_properties_polygon(&s.a).area + mass_properties_polygon(&s.b).area);
        let target = fraction * mean_area;
        let (mut near, mut far) = (0.0, s.reach);
        if area_of(&s.at(near)) < target {
            continue;
        }
        for _ in 0..60 {
            let mid = 0.5 * (near + far);
            if area_of(&s.at(mid)) > target {
                near = mid;
            } else {
                far = mid;
            }
        }
        out.push(s.at(near));
    }
    out
}

/// Pairs whose bounding circles overlap but whose polygons are separate.
fn rejected_pairs(shape: &ShapeParams) -> Vec<Pair> {
    let mut rng = SimRng::from_seed_u64(2);
    let mut out = Vec::with_capacity(PAIRS);
    while out.len() < PAIRS {
        let s = Setup::draw(&mut rng, shape);
        let p = s.at(s.reach * rng.uniform_in(0.6, 1.0));
        if overlap_polygon_polygon(&p.a, &p.b) == Overlap::Separate {
            out.push(p);
        }
    }
    out
}

fn bench_pairs(c: &mut Criterion, name: &str, pairs: &[Pair]) {
    let mut k = 0;
    c.bench_function(name, |bench| {
        bench.iter(|| {
            k = (k + 1) % PAIRS;
            let p = &pairs[k];
            overlap_polygon_polygon(black_box(&p.a), black_box(&p.b))
        })
    });
}

fn narrow_phase(c: &mut Criterion) {
    let paper = ShapeParams::default();
    let contacts = overlapping_pairs(&paper, 0.01);
    bench_pairs(c, "overlap/6-8 corners, 1% overlap", &contacts);
    bench_pairs(c, "reject/6-8 corners, bounding circles overlap", &rejected_pairs(&paper));
    bench_pairs(c, "overlap/6-8 corners, 10% overlap", &overlapping_pairs(&paper, 0.1));

    let many = ShapeParams { min_corners: 16, max_corners: 16, ..paper };
    bench_pairs(c, "overlap/16 corners, 1% overlap", &overlapping_pairs(&many, 0.01));
    bench_pairs(c, "reject/16 corners, bounding circles overlap", &rejected_pairs(&many));

    // the whole per-contact geometry: overlap plus contact frame
    let mut k = 0;
    c.bench_function("overlap+frame/6-8 corners, 1% overlap", |bench| {
        bench.iter(|| {
            k = (k + 1) % PAIRS;
            let p = &contacts[k];
            match overlap_polygon_polygon(black_box(&p.a), black_box(&p.b)) {
                Overlap::Overlapping(g) => {
                    Some(contact_frame(&g, p.xa, p.xb, ContactPointRule::Midpoint))
                }
                _ => None,
            }
        })
    });
}

criterion_group!(benches, narrow_phase);
criterion_main!(benches);
