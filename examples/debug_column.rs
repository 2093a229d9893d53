use sandpile::engine::floor::add_floor;
use sandpile::engine::{EngineParams, Simulation};
use sandpile::geometry::random_polygon;
use sandpile::math::{vec2, Vec2};
use sandpile::model::params::ShapeParams;
use sandpile::model::rng::SimRng;
use sandpile::model::state::SimState;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dt: f64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(1e-5);
    let ct: f64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(1.0);
    let mut p = EngineParams::default();
    p.integrator.dt = dt;
    p.material.tangential_damping = ct;
    let state = SimState { gravity: 9.81, gear_dt: dt, ..Default::default() };
    let mut sim = Simulation::new(state, p, 1);
    let shape = ShapeParams::default();
    let mut rng = SimRng::from_seed_u64(2024);
    add_floor(&mut sim, &mut rng, &shape, 0.3).unwrap();
    let d = shape.mean_diameter;
    for k in 0..50 {
        let poly = random_polygon(&mut rng, &shape);
        let (col, row) = ((k % 5) as f64, (k / 5) as f64);
        let pos = vec2((col - 2.0) * 1.35 * d + rng.uniform_in(-0.05, 0.05) * d, (row + 0.8) * 1.35 * d);
        sim.add_particle(&poly, pos, rng.uniform_in(0.0, 6.28), Vec2::zeros(), 0.0, false).unwrap();
    }
    let steps = (1.5 / dt) as usize;
    for k in 0..steps {
        sim.step().unwrap();
        if k % 1000 == 0 { sim.remove_below(-0.05); }
        if k % ((0.2 / dt) as usize) == 0 {
            let snap = sim.snapshot();
            let p = &snap.particles;
            let mut best = (0.0, 0);
            for i in 0..p.len() { if !p.fixed[i] { let v = p.vx[i].hypot(p.vy[i]); if v > best.0 { best = (v, i); } } }
            let i = best.1;
            let mu_max = snap.contacts.mu_eff.iter().cloned().fold(0.0, f64::max);
            for c in 0..snap.contacts.len() {
                if snap.contacts.i[c] == p.id[i] || snap.contacts.j[c] == p.id[i] {
                    let k = &snap.contacts;
                    eprintln!("   contact {}-{} A {:.3e} l {:.3e} fn {:.3e} fel {:.3e} ft {:.3e} mu {:.3} n ({:.3},{:.3}) s ({:.5},{:.5})", k.i[c], k.j[c], k.overlap_area[c], k.char_length[c], k.fn_total[c], k.fn_elastic[c], k.ft[c], k.mu_eff[c], k.nx[c], k.ny[c], k.sx[c], k.sy[c]);
                }
            }
            eprintln!("   particle x {:.5} y {:.5} theta {:.4} mass {:.3e} verts {}", p.x[i], p.y[i], p.theta[i], p.mass[i], p.vertex_offsets[i+1]-p.vertex_offsets[i]);
            eprintln!("t {:.2} KE/n {:.3e} vmax {:.3e} (id {} omega {:.3e} y {:.4}) contacts {} mu_max {:.3}", sim.state_view().time, sim.kinetic_energy()/50.0, best.0, p.id[i], p.omega[i], p.y[i], snap.contacts.len(), mu_max);
        }
    }
}
