//! The grid of representative volume elements (RVEs, SPEC §7) and the binning of particles and
//! contacts into its boxes.
//!
//! Box (ix, iy), ix ∈ ℤ, iy ≥ 0, is the half-open square [x0, x1) × [y0, y1) with
//!
//! ```text
//! x0 = ix·stride − L/2,   x1 = x0 + L,
//! y0 = floor_top + iy·stride,   y1 = y0 + L,
//! ```
//!
//! so box ix = 0 is centred on the pile axis x = 0, the bottom row sits on the floor top, and a
//! box is the same region of space in every replica. With stride = L the boxes tile the plane;
//! with stride < L they overlap and a point belongs to about (L/stride)² boxes.
//!
//! In floating point the bounds are evaluated as x0 = (ix − r/2)·stride, x1 = (ix + r/2)·stride,
//! y0 = floor_top + iy·stride, y1 = floor_top + (iy + r)·stride with r = L/stride: the same
//! numbers up to rounding, but whenever r is an integer (in particular stride = L) the upper
//! bound of one box is bit for bit the lower bound of its neighbour, so tiling boxes have no
//! gaps and no double counting. Membership is decided by comparing with exactly the bounds this
//! module reports: a point is in a box if and only if the stored `x0 ≤ x < x1` and
//! `y0 ≤ y < y1`. Box areas are the nominal L².

use crate::analysis::AnalysisError;
use crate::math::Vec2;
use crate::model::snapshot::ParticleTable;

/// Largest number of boxes along one axis that may hold the same point (L / stride). A finer
/// stride multiplies memory and time by its square and is refused.
pub const MAX_OVERLAP: f64 = 64.0;

/// Geometry of the RVE grid. Lengths in m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    /// Box side L in m (SPEC default 12 mean diameters; choosing it is the caller's job).
    pub side: f64,
    /// Distance between neighbouring boxes in m, 0 < stride ≤ L; stride = L gives
    /// non-overlapping boxes.
    pub stride: f64,
    /// Height of the floor top in m: the bottom of box row iy = 0.
    pub floor_top: f64,
}

/// Index of a box: column `ix` (0 on the pile axis, negative to the left) and row `iy`
/// (0 on the floor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct BoxIndex {
    pub ix: i32,
    pub iy: i32,
}

impl BoxIndex {
    /// Sort key: rows first, then columns (the order of every output table).
    #[inline]
    fn key(self) -> (i32, i32) {
        (self.iy, self.ix)
    }
}

/// Bounds of one box in m: [x0, x1) × [y0, y1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxBounds {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl BoxBounds {
    /// Box centre ((x0 + x1)/2, (y0 + y1)/2) in m.
    pub fn centre(&self) -> (f64, f64) {
        (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }

    /// True when (x, y) lies in the half-open box.
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        self.x0 <= x && x < self.x1 && self.y0 <= y && y < self.y1
    }
}

impl GridSpec {
    /// Checks 0 < L, 0 < stride ≤ L, L/stride ≤ [`MAX_OVERLAP`], all finite.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let ok = self.side.is_finite()
            && self.stride.is_finite()
            && self.floor_top.is_finite()
            && self.side > 0.0
            && self.stride > 0.0
            && self.stride <= self.side
            && self.side / self.stride <= MAX_OVERLAP;
        if ok {
            Ok(())
        } else {
            Err(AnalysisError::InvalidGrid(*self))
        }
    }

    /// Nominal box area L² in m².
    pub fn box_area(&self) -> f64 {
        self.side * self.side
    }

    /// Bounds of box `b` (the formulas in the module documentation).
    #[inline]
    pub fn bounds(&self, b: BoxIndex) -> BoxBounds {
        let r = self.side / self.stride;
        let (ix, iy) = (f64::from(b.ix), f64::from(b.iy));
        BoxBounds {
            x0: (ix - 0.5 * r) * self.stride,
            y0: self.floor_top + iy * self.stride,
            x1: (ix + 0.5 * r) * self.stride,
            y1: self.floor_top + (iy + r) * self.stride,
        }
    }

    /// Every box that holds the point p, in (iy, ix) order. Points below the floor top, far
    /// outside the i32 index range, or with non-finite coordinates belong to no box.
    pub fn boxes_containing(&self, p: Vec2) -> impl Iterator<Item = BoxIndex> + '_ {
        let reach = self.side / self.stride;
        let tx = p.x / self.stride;
        let ty = (p.y - self.floor_top) / self.stride;
        let xr = candidate_range(tx - 0.5 * reach, tx + 0.5 * reach);
        let (iy_lo, iy_hi) = match candidate_range(ty - reach, ty) {
            Some((lo, hi)) => (lo.max(0), hi),
            None => (1, 0),
        };
        let (ix_lo, ix_hi) = xr.unwrap_or((1, 0));
        (iy_lo..=iy_hi)
            .flat_map(move |iy| (ix_lo..=ix_hi).map(move |ix| BoxIndex { ix, iy }))
            .filter(move |&b| self.bounds(b).contains(p.x, p.y))
    }
}

/// Integer range covering (lo, hi], widened by one index on either side to absorb rounding
/// (the exact test is [`BoxBounds::contains`]); `None` outside the usable i32 range. Along x,
/// box k holds offset t (in strides from index 0's centre) when t − L/(2·stride) < k ≤
/// t + L/(2·stride); along y, when t − L/stride < k ≤ t.
fn candidate_range(lo: f64, hi: f64) -> Option<(i32, i32)> {
    let lo = lo.floor() - 1.0;
    let hi = hi.floor() + 1.0;
    let limit = f64::from(i32::MAX) - 1.0;
    if lo.is_finite() && hi.is_finite() && lo >= -limit && hi <= limit {
        Some((lo as i32, hi as i32))
    } else {
        None
    }
}

/// Boxes that hold at least one movable particle of a state, with their members.
///
/// `boxes` is sorted by (iy, ix). Member lists are in compressed-row form and sorted by
/// particle row (particles) or contact row (contacts), so every sum over a box runs in a fixed
/// order and results are reproducible bit for bit.
#[derive(Debug, Clone, Default)]
pub(crate) struct Binning {
    pub boxes: Vec<BoxIndex>,
    particle_offsets: Vec<usize>,
    particle_rows: Vec<usize>,
    contact_offsets: Vec<usize>,
    contact_rows: Vec<usize>,
}

impl Binning {
    /// Bins the movable particles by centre of mass; the boxes they reach are the emitted ones.
    pub fn particles(grid: &GridSpec, particles: &ParticleTable) -> Self {
        let mut pairs: Vec<(BoxIndex, usize)> = Vec::with_capacity(particles.len());
        for row in 0..particles.len() {
            if particles.fixed[row] {
                continue;
            }
            pairs.extend(grid.boxes_containing(particles.centre(row)).map(|b| (b, row)));
        }
        pairs.sort_unstable_by_key(|&(b, row)| (b.key(), row));
        let mut boxes: Vec<BoxIndex> = Vec::new();
        let mut particle_offsets = Vec::new();
        let mut particle_rows = Vec::with_capacity(pairs.len());
        for (b, row) in pairs {
            if boxes.last() != Some(&b) {
                boxes.push(b);
                particle_offsets.push(particle_rows.len());
            }
            particle_rows.push(row);
        }
        particle_offsets.push(particle_rows.len());
        let contact_offsets = vec![0; boxes.len() + 1];
        Self { boxes, particle_offsets, particle_rows, contact_offsets, contact_rows: Vec::new() }
    }

    /// Assigns points (contact points, row k = `points[k]`, `None` = skip) to the already
    /// emitted boxes that hold them; points in no emitted box are dropped.
    pub fn with_contacts(mut self, grid: &GridSpec, points: &[Option<Vec2>]) -> Self {
        let mut pairs: Vec<(usize, usize)> = Vec::with_capacity(points.len());
        for (row, p) in points.iter().enumerate() {
            let Some(p) = *p else { continue };
            for b in grid.boxes_containing(p) {
                if let Some(slot) = self.position(b) {
                    pairs.push((slot, row));
                }
            }
        }
        pairs.sort_unstable();
        let mut offsets = vec![0; self.boxes.len() + 1];
        for &(slot, _) in &pairs {
            offsets[slot + 1] += 1;
        }
        for k in 0..self.boxes.len() {
            offsets[k + 1] += offsets[k];
        }
        self.contact_offsets = offsets;
        self.contact_rows = pairs.into_iter().map(|(_, row)| row).collect();
        self
    }

    /// Position of box `b` in `boxes`, if it was emitted.
    pub fn position(&self, b: BoxIndex) -> Option<usize> {
        self.boxes.binary_search_by_key(&b.key(), |c| c.key()).ok()
    }

    /// Particle rows in the box at position `slot`, increasing.
    pub fn particles_in(&self, slot: usize) -> &[usize] {
        &self.particle_rows[self.particle_offsets[slot]..self.particle_offsets[slot + 1]]
    }

    /// Contact rows in the box at position `slot`, increasing.
    pub fn contacts_in(&self, slot: usize) -> &[usize] {
        &self.contact_rows[self.contact_offsets[slot]..self.contact_offsets[slot + 1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::vec2;

    fn grid(stride: f64) -> GridSpec {
        GridSpec { side: 0.1, stride, floor_top: 0.02 }
    }

    #[test]
    fn box_zero_is_centred_on_the_axis_and_sits_on_the_floor() {
        let g = grid(0.1);
        let b = g.bounds(BoxIndex { ix: 0, iy: 0 });
        assert_eq!(b.centre().0, 0.0);
        assert_eq!(b.y0, 0.02);
        assert!((b.x1 - b.x0 - 0.1).abs() < 1e-15 && (b.y1 - b.y0 - 0.1).abs() < 1e-15);
        let b = g.bounds(BoxIndex { ix: -2, iy: 3 });
        assert!((b.x0 - (-0.25)).abs() < 1e-15 && (b.y0 - 0.32).abs() < 1e-15);
    }

    #[test]
    fn tiling_boxes_give_each_point_exactly_one_box() {
        let g = grid(0.1);
        for k in 0..2000 {
            let p = vec2(-0.7 + 0.0007 * k as f64, 0.02 + 0.00041 * k as f64);
            let found: Vec<_> = g.boxes_containing(p).collect();
            assert_eq!(found.len(), 1, "{p:?}");
            assert!(g.bounds(found[0]).contains(p.x, p.y));
        }
        // Points exactly on box edges and corners: still exactly one box.
        for ix in -30..30 {
            for iy in 0..30 {
                let b = g.bounds(BoxIndex { ix, iy });
                for p in [vec2(b.x0, b.y0), vec2(b.x1, b.y0), vec2(b.x0, b.y1), vec2(b.x1, b.y1)] {
                    assert_eq!(g.boxes_containing(p).count(), 1, "{p:?}");
                }
            }
        }
    }

    #[test]
    fn half_open_edges_and_the_floor() {
        let g = grid(0.1);
        // Left edge of box 0 belongs to box 0, not to box −1.
        let found: Vec<_> = g.boxes_containing(vec2(-0.05, 0.03)).collect();
        assert_eq!(found, vec![BoxIndex { ix: 0, iy: 0 }]);
        // On the floor top: row 0. Below it: nothing.
        assert_eq!(g.boxes_containing(vec2(0.0, 0.02)).count(), 1);
        assert_eq!(g.boxes_containing(vec2(0.0, 0.0199)).count(), 0);
        assert_eq!(g.boxes_containing(vec2(f64::NAN, 0.1)).count(), 0);
        assert_eq!(g.boxes_containing(vec2(1e300, 0.1)).count(), 0);
    }

    #[test]
    fn overlapping_boxes_hold_a_point_about_side_over_stride_squared_times() {
        let g = grid(0.025);
        let found: Vec<_> = g.boxes_containing(vec2(0.0123, 0.2345)).collect();
        assert_eq!(found.len(), 16);
        assert!(found.windows(2).all(|w| w[0].key() < w[1].key()));
        for b in found {
            assert!(g.bounds(b).contains(0.0123, 0.2345));
        }
    }

    #[test]
    fn validation_rejects_bad_grids() {
        assert!(grid(0.1).validate().is_ok());
        assert!(grid(0.2).validate().is_err());
        assert!(grid(0.0).validate().is_err());
        assert!(grid(0.1 / 100.0).validate().is_err());
        assert!(GridSpec { side: f64::NAN, stride: 0.1, floor_top: 0.0 }.validate().is_err());
    }
}
