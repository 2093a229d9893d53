//! Small 2D vector helpers: the one place that names nalgebra types.

/// A 2D vector in metres (positions) or SI units of whatever it holds.
pub type Vec2 = nalgebra::Vector2<f64>;

/// Builds a vector from its components.
#[inline(always)]
pub fn vec2(x: f64, y: f64) -> Vec2 {
    Vec2::new(x, y)
}

/// z-component of the 2D cross product a × b.
#[inline(always)]
pub fn cross(a: Vec2, b: Vec2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// ẑ × v: v turned by +90° (counter-clockwise).
#[inline(always)]
pub fn perp(v: Vec2) -> Vec2 {
    Vec2::new(-v.y, v.x)
}

/// v turned counter-clockwise by the angle whose cosine and sine are given.
#[inline(always)]
pub fn rotate(v: Vec2, cos: f64, sin: f64) -> Vec2 {
    Vec2::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y)
}
