//! The rough floor: a row of fixed polygons from the particle shape distribution (SPEC §5).

use crate::geometry::random_polygon;
use crate::math::{vec2, Vec2};
use crate::model::params::ShapeParams;
use crate::model::rng::SimRng;

use super::{EngineError, Simulation};

/// Adds a row of fixed polygons covering x ∈ [−width/2, width/2], each placed so that its
/// highest corner touches y = 0 and its neighbours' sides touch (their tops form a rough base
/// whose peaks sit at y = 0, with valleys in between). Sets `floor_top` = 0. Returns the
/// number of floor polygons.
pub fn add_floor(
    sim: &mut Simulation,
    rng: &mut SimRng,
    shape: &ShapeParams,
    width: f64,
) -> Result<usize, EngineError> {
    let mut x_left = -0.5 * width;
    let mut count = 0;
    while x_left < 0.5 * width {
        let local = random_polygon(rng, shape);
        let (min_x, max_x, max_y) =
            local.iter().fold((f64::MAX, f64::MIN, f64::MIN), |(a, b, c), v| {
                (a.min(v.x), b.max(v.x), c.max(v.y))
            });
        let centre = vec2(x_left - min_x, -max_y);
        sim.add_particle(&local, centre, 0.0, Vec2::zeros(), 0.0, true)?;
        x_left += max_x - min_x;
        count += 1;
    }
    sim.state.floor_top = 0.0;
    Ok(count)
}
