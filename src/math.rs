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

// ---------------------------------------------------------------------------------------------
// Portable transcendental functions
//
// The platform's `f64::sin`, `cos`, `tan`, `atan`, `hypot`, … call the C library, whose last
// bit differs between implementations (glibc versions, musl, macOS), so two machines would
// give two piles for one seed. Every such function on the simulation path goes through these
// wrappers of the `libm` crate (a pure-Rust port of musl's libm, written with IEEE additions
// and multiplications only), which give the same bits everywhere. `clippy.toml` forbids the
// platform's versions outside report and test code. `sqrt` is exact in IEEE 754 and needs no
// wrapper.

/// (sin x, cos x), x in rad.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// sin x, x in rad.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

/// cos x, x in rad.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// tan x, x in rad.
#[inline]
pub fn tan(x: f64) -> f64 {
    libm::tan(x)
}

/// atan x in rad, in [−π/2, π/2].
#[inline]
pub fn atan(x: f64) -> f64 {
    libm::atan(x)
}

/// The angle of the point (x, y) in rad, in [−π, π].
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

/// eˣ.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// Base-2 logarithm.
#[inline]
pub fn log2(x: f64) -> f64 {
    libm::log2(x)
}

/// xʸ.
#[inline]
pub fn powf(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}

/// √(x² + y²) without undue overflow or underflow.
#[inline]
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
}

#[cfg(test)]
#[allow(clippy::disallowed_methods)] // the platform's functions are the oracle here
mod tests {
    use super::*;

    /// Distance in units in the last place.
    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        let key = |x: f64| {
            let bits = x.to_bits() as i64;
            if bits < 0 {
                i64::MIN - bits
            } else {
                bits
            }
        };
        key(a).abs_diff(key(b))
    }

    #[test]
    fn portable_functions_agree_with_the_platform_to_an_ulp() {
        let mut worst = [0u64; 11];
        for k in 0..20_000 {
            let x = -7.0 * std::f64::consts::PI
                + 14.0 * std::f64::consts::PI * k as f64 / 20_000.0
                + 1e-7 * (k % 7) as f64;
            let y = 0.3 - 0.7 * (k % 13) as f64;
            let (s, c) = sin_cos(x);
            let z = x.abs() + 0.01;
            let got = [
                s,
                c,
                sin(x),
                cos(x),
                atan(x),
                atan2(y, x),
                hypot(x, y),
                exp(x),
                ln(z),
                log2(z),
                powf(z, y),
            ];
            let want = [
                x.sin(),
                x.cos(),
                x.sin(),
                x.cos(),
                x.atan(),
                y.atan2(x),
                x.hypot(y),
                x.exp(),
                z.ln(),
                z.log2(),
                z.powf(y),
            ];
            for i in 0..got.len() {
                worst[i] = worst[i].max(ulps(got[i], want[i]));
            }
            // tan is steep near its poles: compare away from them.
            if (x.cos()).abs() > 0.1 {
                assert!(ulps(tan(x), x.tan()) <= 2, "tan({x})");
            }
        }
        assert!(worst.iter().all(|&w| w <= 1), "worst deviations in ulp {worst:?}");
    }

    #[test]
    fn portable_functions_give_exact_values_where_they_are_known() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert_eq!(atan2(0.0, 1.0), 0.0);
        assert_eq!(atan2(1.0, 0.0), std::f64::consts::FRAC_PI_2);
        assert_eq!(atan2(0.0, -1.0), std::f64::consts::PI);
        assert_eq!(hypot(3.0, 4.0), 5.0);
        assert_eq!(atan(1.0), std::f64::consts::FRAC_PI_4);
        let (s, c) = sin_cos(std::f64::consts::FRAC_PI_6);
        assert!((s - 0.5).abs() <= f64::EPSILON && (c - 0.75f64.sqrt()).abs() <= f64::EPSILON);
    }
}
