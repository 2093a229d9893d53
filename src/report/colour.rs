//! Colour maps for the figures: piecewise-linear interpolation between anchor colours.
//!
//! - [`ColourMap::Sequential`]: the ten anchors of matplotlib's perceptually uniform *viridis*
//!   (dark blue → green → yellow), for quantities of one sign (compressive stress, pressure).
//! - [`ColourMap::Diverging`]: ColorBrewer's seven-class *RdBu* reversed (blue → white → red),
//!   for signed quantities on a range symmetric about zero (shear stress).

use plotters::style::RGBColor;

const VIRIDIS: [(u8, u8, u8); 10] = [
    (0x44, 0x01, 0x54),
    (0x48, 0x28, 0x78),
    (0x3e, 0x49, 0x89),
    (0x31, 0x68, 0x8e),
    (0x26, 0x82, 0x8e),
    (0x1f, 0x9e, 0x89),
    (0x35, 0xb7, 0x79),
    (0x6e, 0xce, 0x58),
    (0xb5, 0xde, 0x2b),
    (0xfd, 0xe7, 0x25),
];

const BLUE_WHITE_RED: [(u8, u8, u8); 7] = [
    (0x21, 0x66, 0xac),
    (0x67, 0xa9, 0xcf),
    (0xd1, 0xe5, 0xf0),
    (0xf7, 0xf7, 0xf7),
    (0xfd, 0xdb, 0xc7),
    (0xef, 0x8a, 0x62),
    (0xb2, 0x18, 0x2b),
];

/// A colour map over [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColourMap {
    Sequential,
    Diverging,
}

impl ColourMap {
    fn anchors(self) -> &'static [(u8, u8, u8)] {
        match self {
            ColourMap::Sequential => &VIRIDIS,
            ColourMap::Diverging => &BLUE_WHITE_RED,
        }
    }

    /// Colour at t ∈ [0, 1] (clamped; NaN gives the low end).
    pub fn at(self, t: f64) -> RGBColor {
        let a = self.anchors();
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        let s = t * (a.len() - 1) as f64;
        let k = (s.floor() as usize).min(a.len() - 2);
        let f = s - k as f64;
        let mix = |p: u8, q: u8| (f64::from(p) + f * (f64::from(q) - f64::from(p))).round() as u8;
        let (p, q) = (a[k], a[k + 1]);
        RGBColor(mix(p.0, q.0), mix(p.1, q.1), mix(p.2, q.2))
    }
}

/// A value range mapped onto a colour map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourScale {
    pub map: ColourMap,
    pub lo: f64,
    pub hi: f64,
}

impl ColourScale {
    /// The range of the finite `values` (sequential), or ±max|v| (diverging); a degenerate
    /// range is widened so that the scale is always usable.
    pub fn fit(map: ColourMap, values: impl IntoIterator<Item = f64>) -> Self {
        let (mut lo, mut hi) = values
            .into_iter()
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        if lo > hi {
            (lo, hi) = (0.0, 1.0);
        }
        if map == ColourMap::Diverging {
            hi = lo.abs().max(hi.abs());
            lo = -hi;
        }
        if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()).max(f64::MIN_POSITIVE) {
            let pad = if hi == 0.0 { 1.0 } else { 0.5 * hi.abs() };
            (lo, hi) = (lo - pad, hi + pad);
        }
        ColourScale { map, lo, hi }
    }

    /// Colour of value v.
    pub fn colour(&self, v: f64) -> RGBColor {
        self.map.at((v - self.lo) / (self.hi - self.lo))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_and_middle() {
        assert_eq!(ColourMap::Sequential.at(0.0), RGBColor(0x44, 0x01, 0x54));
        assert_eq!(ColourMap::Sequential.at(1.0), RGBColor(0xfd, 0xe7, 0x25));
        assert_eq!(ColourMap::Diverging.at(0.5), RGBColor(0xf7, 0xf7, 0xf7));
        assert_eq!(ColourMap::Sequential.at(2.0), ColourMap::Sequential.at(1.0));
    }

    #[test]
    fn scales() {
        let s = ColourScale::fit(ColourMap::Diverging, [-1.0, 3.0, f64::NAN]);
        assert_eq!((s.lo, s.hi), (-3.0, 3.0));
        let s = ColourScale::fit(ColourMap::Sequential, [2.0, 2.0]);
        assert!(s.lo < 2.0 && s.hi > 2.0);
        let s = ColourScale::fit(ColourMap::Sequential, []);
        assert_eq!((s.lo, s.hi), (0.0, 1.0));
    }
}
