//! Insertion of particles from a point source or a line source (SPEC §5).

use serde::{Deserialize, Serialize};

use super::params::{PourUntil, ProtocolKind};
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

/// Angle of repose, degrees, that the default floor of a line source raining until its heap
/// is complete is sized for: our line-source piles' flank angle (33.5° at 1500 particles,
/// 34.4 ± 0.9° at 500; README, "Angle of repose"), rounded down, so that the complete heap
/// holds about the target number of particles.
pub const LINE_HEAP_ANGLE_DEG: f64 = 33.0;

/// Base width in m of a triangular heap of `n` particles of mean diameter `d` (m) standing at
/// `angle_deg`, at a solid fraction of 0.82 (a polygon's area ≈ 0.85·π·d²/4).
pub fn heap_base_width(n: u32, d: f64, angle_deg: f64) -> f64 {
    let particle_area = 0.85 * std::f64::consts::FRAC_PI_4 * d * d;
    2.0 * (n as f64 * particle_area / (0.82 * crate::math::tan(angle_deg.to_radians()))).sqrt()
}

/// Default floor width in m for a protocol, from [`heap_base_width`] B of the target count:
/// the point source gets 1.5·B at 27° so that nothing falls off (≈2.1 m for 6500 paper
/// particles); a line source raining until its heap is complete gets B at
/// [`LINE_HEAP_ANGLE_DEG`] (≈1.23 m for 6500), so that the complete heap holds about the
/// target; a line source stopping at the target count gets B at 27° (≈1.39 m), as before.
pub fn default_floor_width(spec: &JobSpec) -> f64 {
    let (n, d) = (spec.particles, spec.shapes.mean_diameter);
    match (spec.protocol, spec.pour_until()) {
        (ProtocolKind::PointSource, _) => 1.5 * heap_base_width(n, d, 27.0),
        (ProtocolKind::LineSource, PourUntil::CompleteHeap) => {
            heap_base_width(n, d, LINE_HEAP_ANGLE_DEG)
        }
        (ProtocolKind::LineSource, PourUntil::TargetCount) => heap_base_width(n, d, 27.0),
    }
}

/// Consecutive complete windows after which a raining heap counts as complete.
pub const COMPLETE_WINDOWS: u32 = 2;

/// Watch over a heap raining until complete ([`PourUntil::CompleteHeap`]), saved in
/// checkpoints. Pouring is cut into windows of [`HeapWatch::window_attempts`] insertion
/// attempts; a window is complete when over it the apex rose by less than one mean diameter
/// (while the heap grows, its top rises by about 3 d per window whatever its width, since every
/// particle landing on a flat top stays), fewer than 10 % of the particles inserted stayed on
/// the floor, and particles spilled off both edges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct HeapWatch {
    /// Attempts (insertions and waits) at the start of the current window.
    pub window_start: u64,
    /// Particles inserted at the start of the current window.
    pub inserted_start: u64,
    /// Movable particles present at the start of the current window.
    pub present_start: u64,
    /// Apex height above the floor top at the start of the current window, m.
    pub apex_start: f64,
    /// Particles that fell off the left and the right floor edge in the current window.
    pub spilled_left: u64,
    pub spilled_right: u64,
    /// Consecutive complete windows so far.
    pub complete_windows: u32,
}

impl HeapWatch {
    /// Attempts per window: 4·W/d, four particles per column of the floor on average.
    pub fn window_attempts(floor_width: f64, d: f64) -> u64 {
        ((4.0 * floor_width / d).ceil() as u64).max(1)
    }

    /// Counts a particle that fell off the floor at abscissa `x` (m; the floor is centred on 0).
    pub fn spilled(&mut self, x: f64) {
        if x < 0.0 {
            self.spilled_left += 1;
        } else {
            self.spilled_right += 1;
        }
    }

    /// Closes the current window at `attempts` attempts, `inserted` insertions, `present`
    /// movable particles and an apex `apex` m above the floor top, for particles of mean
    /// diameter `d` (m), and opens the next. True once the heap is complete.
    pub fn close_window(
        &mut self,
        attempts: u64,
        inserted: u64,
        present: u64,
        apex: f64,
        d: f64,
    ) -> bool {
        let rose = apex - self.apex_start;
        let new = inserted.saturating_sub(self.inserted_start).max(1) as f64;
        let stayed = present as f64 - self.present_start as f64;
        let complete =
            rose < d && stayed < 0.1 * new && self.spilled_left > 0 && self.spilled_right > 0;
        self.complete_windows = if complete { self.complete_windows + 1 } else { 0 };
        self.window_start = attempts;
        self.inserted_start = inserted;
        self.present_start = present;
        self.apex_start = apex;
        self.spilled_left = 0;
        self.spilled_right = 0;
        self.complete_windows >= COMPLETE_WINDOWS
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

#[cfg(test)]
mod tests {
    use super::*;

    /// One window of a heap: the apex rose by `rose` diameters, `stayed` of 100 insertions
    /// stayed, `left`/`right` particles spilled off each edge.
    fn window(w: &mut HeapWatch, rose: f64, stayed: u64, left: u64, right: u64) -> bool {
        let d = 0.01;
        for _ in 0..left {
            w.spilled(-1.0);
        }
        for _ in 0..right {
            w.spilled(1.0);
        }
        let (attempts, inserted) = (w.window_start + 120, w.inserted_start + 100);
        w.close_window(attempts, inserted, w.present_start + stayed, w.apex_start + rose * d, d)
    }

    #[test]
    fn a_heap_is_complete_after_two_windows_without_rise_retention_and_with_spill_on_both_sides() {
        let mut w = HeapWatch::default();
        // Growing: the apex rises by 3 d per window while a flat top keeps what lands on it.
        assert!(!window(&mut w, 3.0, 40, 5, 5));
        assert!(!window(&mut w, 3.0, 20, 8, 9));
        // First quiet window, then an interruption: a rise above one diameter starts again.
        assert!(!window(&mut w, 0.2, 3, 10, 12));
        assert!(!window(&mut w, 1.2, 3, 10, 12));
        // Quiet but only one edge spills (an asymmetric heap still growing on one side).
        assert!(!window(&mut w, 0.2, 3, 20, 0));
        assert!(!window(&mut w, 0.2, 3, 0, 20));
        // Quiet but 10 % of the insertions stay.
        assert!(!window(&mut w, 0.2, 10, 40, 40));
        // Two quiet windows in a row (the apex may even drop): complete.
        assert!(!window(&mut w, 0.5, 2, 40, 45));
        assert!(window(&mut w, -0.3, 0, 50, 45));
        assert_eq!(w.window_start, 9 * 120);
    }

    #[test]
    fn the_default_line_floor_holds_the_target_in_a_heap_at_the_line_angle() {
        let mut spec = JobSpec { protocol: ProtocolKind::LineSource, ..Default::default() };
        let (n, d) = (spec.particles as f64, spec.shapes.mean_diameter);
        let w = default_floor_width(&spec);
        // A triangle of base w at 33° over the solid area of n polygons (0.82 of the heap).
        let heap = 0.25 * w * w * crate::math::tan(LINE_HEAP_ANGLE_DEG.to_radians());
        let solid = n * 0.85 * std::f64::consts::FRAC_PI_4 * d * d;
        assert!((0.82 * heap / solid - 1.0).abs() < 1e-12);
        assert!((w - 1.23).abs() < 0.01, "{w}");
        // Stopping at the target count keeps the old floor, sized for 27°.
        spec.pour.until = Some(PourUntil::TargetCount);
        assert!((default_floor_width(&spec) - 1.39).abs() < 0.01);
    }
}
