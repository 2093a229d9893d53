//! The contact frame of an overlap (SPEC §2): contact point, normal, tangent, branch vectors
//! and characteristic length.

use super::overlap::OverlapGeometry;
use crate::math::{perp, vec2, Vec2};
use crate::model::params::ContactPointRule;

/// A chord |c2 − c1| shorter than this fraction of the centre distance |x_j − x_i| is too short
/// to define a direction; the normal then falls back to the line of centres. Such a contact has
/// an overlap area of order (1e-6·d)², i.e. a force about 1e-12 of a typical contact force, so
/// the switch of definition is invisible in the dynamics.
pub const MIN_RELATIVE_CHORD: f64 = 1e-6;

/// Local frame of one contact between particle i and particle j (SPEC §2).
///
/// Sign convention: `normal` points from i towards j, so the repulsive normal force acts on j
/// along +`normal` and on i along −`normal`; `tangent` = ẑ × `normal` (the normal turned +90°).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactFrame {
    /// Contact point s where the contact forces act, world frame, m.
    pub point: Vec2,
    /// Unit normal n⊥, oriented so that (x_j − x_i)·n⊥ ≥ 0.
    pub normal: Vec2,
    /// Unit tangent ẑ × n⊥. It is parallel to the chord c2 − c1 (SPEC's n∥ up to sign) but its
    /// sign depends only on the normal, never on which crossing point is called c1, so that a
    /// scalar tangential spring stored per contact keeps its meaning from step to step.
    pub tangent: Vec2,
    /// Branch vector r_i = s − x_i from i's centre of mass to the contact point, m.
    pub r_i: Vec2,
    /// Branch vector r_j = s − x_j from j's centre of mass to the contact point, m.
    pub r_j: Vec2,
    /// Characteristic length l = |r_i|·|r_j| / (|r_i| + |r_j|), m (0 if both branch vectors
    /// vanish); the effective penetration is A / l.
    pub char_length: f64,
}

/// Builds the contact frame of overlap `g` between particle i (centre of mass `x_i`) and
/// particle j (centre of mass `x_j`), world frame, metres.
///
/// - Contact point: (c1 + c2)/2 for [`ContactPointRule::Midpoint`] (the paper), the overlap
///   centroid for [`ContactPointRule::Centroid`] (the Matuttis–Chen book code).
/// - Normal: the unit vector ⟂ (c2 − c1), oriented so that (x_j − x_i)·normal ≥ 0 (when the
///   chord is exactly parallel to the line of centres, the orientation is ẑ × (c2 − c1)).
///   If |c2 − c1| ≤ [`MIN_RELATIVE_CHORD`]·|x_j − x_i| (degenerate contact, e.g. a corner
///   barely touching), the normal is the unit vector along x_j − x_i instead; if the centres
///   coincide too, it is +x. The result is always a finite unit vector.
/// - Tangent: ẑ × normal.
/// - Branch vectors and characteristic length as in [`ContactFrame`].
pub fn contact_frame(
    g: &OverlapGeometry,
    x_i: Vec2,
    x_j: Vec2,
    rule: ContactPointRule,
) -> ContactFrame {
    let point = match rule {
        ContactPointRule::Midpoint => (g.c1 + g.c2) * 0.5,
        ContactPointRule::Centroid => g.centroid,
    };
    let chord = g.c2 - g.c1;
    let centres = x_j - x_i;
    let chord2 = chord.norm_squared();
    let centres2 = centres.norm_squared();
    // |chord| > MIN·|centres|, compared squared (no square root for the centre distance).
    let normal = if chord2 > MIN_RELATIVE_CHORD * MIN_RELATIVE_CHORD * centres2 && chord2 > 0.0 {
        let n = perp(chord) / chord2.sqrt();
        if n.dot(&centres) < 0.0 {
            -n
        } else {
            n
        }
    } else if centres2 > 0.0 {
        centres / centres2.sqrt()
    } else {
        vec2(1.0, 0.0)
    };
    let r_i = point - x_i;
    let r_j = point - x_j;
    let (li, lj) = (r_i.norm(), r_j.norm());
    let char_length = if li + lj > 0.0 { li * lj / (li + lj) } else { 0.0 };
    ContactFrame { point, normal, tangent: perp(normal), r_i, r_j, char_length }
}
