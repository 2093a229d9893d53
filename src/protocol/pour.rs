//! Insertion of particles from a point source or a line source (SPEC §5).

use serde::{Deserialize, Serialize};

use super::params::ProtocolKind;
use super::JobSpec;
use crate::engine::{EngineError, Simulation};
use crate::geometry::random_polygon;
use crate::math::{rotate, vec2, Vec2};
use crate::model::rng::SimRng;

/// A particle waiting to be inserted (kept while its spot is occupied).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Body-frame vertices, already turned by the insertion angle, m.
    pub local: Vec<[f64; 2]>,
    /// Insertion abscissa, m.
    pub x: f64,
    /// Bounding radius, m.
    pub radius: f64,
}

/// Progress of pouring, saved in checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct PourState {
    pub pending: Option<Candidate>,
    pub inserted: u64,
    /// Attempts that found the spot occupied.
    pub waits: u64,
}

/// Default floor width in m for a protocol: an estimate B of the base width of a triangular
/// heap of `n` particles at a 27° angle of repose and a solid fraction of 0.82; the point
/// source gets 1.5·B so that nothing falls off (≈2.1 m for 6500 paper particles), the line
/// source gets B itself (≈1.39 m) so that its heap is complete and the excess spills off.
pub fn default_floor_width(spec: &JobSpec) -> f64 {
    let d = spec.shapes.mean_diameter;
    let particle_area = 0.85 * std::f64::consts::FRAC_PI_4 * d * d;
    let base = 2.0
        * (spec.particles as f64 * particle_area / (0.82 * crate::math::tan(27f64.to_radians())))
            .sqrt();
    match spec.protocol {
        ProtocolKind::PointSource => 1.5 * base,
        ProtocolKind::LineSource => base,
    }
}

/// Number of steps between insertion attempts.
pub fn attempt_interval(spec: &JobSpec) -> u64 {
    ((1.0 / (spec.pour.insertion_rate * spec.integrator.dt)).round() as u64).max(1)
}

/// One insertion attempt: draws a candidate (unless one is waiting), places it at the drop
/// height above the local surface, and inserts it if its bounding circle is free.
pub fn attempt_insertion(
    sim: &mut Simulation,
    rng: &mut SimRng,
    spec: &JobSpec,
    floor_width: f64,
    state: &mut PourState,
) -> Result<(), EngineError> {
    let d = spec.shapes.mean_diameter;
    let candidate = match state.pending.take() {
        Some(c) => c,
        None => {
            // Random numbers in a fixed order: polygon, angle, abscissa.
            let poly = random_polygon(rng, &spec.shapes);
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let (s, c) = crate::math::sin_cos(angle);
            let local: Vec<[f64; 2]> = poly
                .iter()
                .map(|v| {
                    let r = rotate(*v, c, s);
                    [r.x, r.y]
                })
                .collect();
            let radius = local.iter().map(|v| crate::math::hypot(v[0], v[1])).fold(0.0, f64::max);
            let x = match spec.protocol {
                ProtocolKind::PointSource => rng.uniform_in(-0.5, 0.5) * spec.pour.source_width * d,
                ProtocolKind::LineSource => {
                    let half = 0.5 * floor_width - radius;
                    rng.uniform_in(-half, half)
                }
            };
            Candidate { local, x, radius }
        }
    };
    let p = &sim.state_view().particles;
    let floor_top = sim.state_view().floor_top;
    // Local surface: the highest bounding-circle top of the particles under the candidate.
    let mut surface = floor_top;
    for k in 0..p.len() {
        let q = p.gear[0][k];
        if (q[0] - candidate.x).abs() < p.radius[k] + candidate.radius {
            surface = surface.max(q[1] + p.radius[k]);
        }
    }
    let centre = vec2(candidate.x, surface + spec.pour.drop_height * d + candidate.radius);
    let occupied = (0..p.len()).any(|k| {
        let q = p.gear[0][k];
        let reach = p.radius[k] + candidate.radius;
        (q[0] - centre.x).powi(2) + (q[1] - centre.y).powi(2) < reach * reach
    });
    if occupied {
        state.waits += 1;
        state.pending = Some(candidate);
        return Ok(());
    }
    let local: Vec<Vec2> = candidate.local.iter().map(|v| vec2(v[0], v[1])).collect();
    sim.add_particle(&local, centre, 0.0, vec2(0.0, -spec.pour.initial_speed), 0.0, false)?;
    state.inserted += 1;
    Ok(())
}
