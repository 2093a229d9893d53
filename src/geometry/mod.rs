//! Pure functions on convex polygons: random particle shapes, mass properties, the
//! polygon–polygon overlap (the narrow phase) and the contact frame built from it.
//!
//! Conventions shared by every function here:
//!
//! - A polygon is a slice of vertices `&[Vec2]` in metres, **counter-clockwise**, without the
//!   closing vertex repeated, with 3 to [`MAX_VERTICES`] corners.
//! - Shapes live in a local body frame whose origin is the centroid (SPEC §1); the narrow phase
//!   works on world-frame vertices (body frame rotated and translated by the caller).
//! - Nothing in this module allocates except the shape generators, which return a `Vec`.
//!
//! Files: [`shape`] (random polygons, bounding radius), [`mass`] (area, centroid, polar moment),
//! [`overlap`] (convex clipping, crossing points), [`contact`] (contact point, normal, tangent,
//! branch vectors, characteristic length).

pub mod contact;
pub mod mass;
pub mod overlap;
pub mod shape;

pub use contact::{contact_frame, ContactFrame};
pub use mass::{mass_properties_polygon, MassProperties};
pub use overlap::{
    overlap_polygon_polygon, overlap_with_hint, Overlap, OverlapGeometry, SupportHint, Topology,
};
pub use shape::{
    bounding_radius, random_ellipse_polygon, random_polygon, validate_shape_params, EllipsePolygon,
};

/// Largest number of corners a polygon may have anywhere in the engine.
///
/// The narrow phase works in fixed-size stack buffers sized from this constant; it checks the
/// bound with `debug_assert!`. The paper's particles have 6–8 corners.
pub const MAX_VERTICES: usize = 16;
