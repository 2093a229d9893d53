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

/// (sin x, cos x), x in rad, within an ulp or two of the correctly rounded values for
/// |x| < 10⁶ (every particle's angle), deterministic beyond: how the engine turns bodies
/// (predictor, snapshots, history frames). Written here rather than wrapped from `libm`
/// because the predictor takes one per particle and step: it has no branches, so that a loop
/// over many angles vectorises ([`sin_cos_fast_many`]; 7 ns against libm's 7–20 ns, growing
/// with |x|, in the baseline build), and it is made of IEEE additions and multiplications
/// only, so the same bits everywhere and in every lane.
///
/// x = k·π/2 + r with k the nearest integer to x·2/π and r from a three-part π/2 (Cody–Waite:
/// the first two parts have 33 significant bits, so k·part is exact for |k| < 2²⁰); then the
/// Taylor series of sin and cos on |r| ≤ π/4 to the terms r¹⁵ and r¹⁶ (the next terms are
/// below 10⁻¹⁶·|result|), and the quadrant k mod 4 picks and signs them.
#[inline(always)]
pub fn sin_cos_fast(x: f64) -> (f64, f64) {
    // π/2 = P1 + P2 + P3 to about 10⁻³⁷.
    const P1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
    const P2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000);
    const P3: f64 = f64::from_bits(0x3BA3_198A_2E03_7073);
    // Adding 1.5·2⁵² rounds to an integer (ties to even), whose low bits are then those of
    // the sum's significand.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    const S: [f64; 7] = [
        -1.0 / 6.0,
        1.0 / 120.0,
        -1.0 / 5_040.0,
        1.0 / 362_880.0,
        -1.0 / 39_916_800.0,
        1.0 / 6_227_020_800.0,
        -1.0 / 1_307_674_368_000.0,
    ];
    const C: [f64; 8] = [
        -0.5,
        1.0 / 24.0,
        -1.0 / 720.0,
        1.0 / 40_320.0,
        -1.0 / 3_628_800.0,
        1.0 / 479_001_600.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 20_922_789_888_000.0,
    ];
    let shifted = x * std::f64::consts::FRAC_2_PI + SHIFTER;
    let quadrant = shifted.to_bits();
    let k = shifted - SHIFTER;
    let r = ((x - k * P1) - k * P2) - k * P3;
    let z = r * r;
    let sin_tail = S[0] + z * (S[1] + z * (S[2] + z * (S[3] + z * (S[4] + z * (S[5] + z * S[6])))));
    let sin_r = r + r * z * sin_tail;
    let cos_tail = C[1] + z * (C[2] + z * (C[3] + z * (C[4] + z * (C[5] + z * (C[6] + z * C[7])))));
    let cos_r = 1.0 + z * (C[0] + z * cos_tail);
    // Quadrant k mod 4 = 0: (sin r, cos r); 1: (cos r, −sin r); 2: (−sin r, −cos r);
    // 3: (−cos r, sin r).
    let swap = quadrant & 1 != 0;
    let (s, c) = if swap { (cos_r, sin_r) } else { (sin_r, cos_r) };
    let sin_sign = (quadrant & 2) << 62;
    let cos_sign = (quadrant.wrapping_add(1) & 2) << 62;
    (f64::from_bits(s.to_bits() ^ sin_sign), f64::from_bits(c.to_bits() ^ cos_sign))
}

/// [`sin_cos_fast`] of every angle of `x` into `sin` and `cos` (the same bits, one loop
/// that the compiler can vectorise).
#[inline(always)]
pub fn sin_cos_fast_many(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    let n = x.len();
    let (sin, cos) = (&mut sin[..n], &mut cos[..n]);
    for k in 0..n {
        (sin[k], cos[k]) = sin_cos_fast(x[k]);
    }
}

/// (sin x, cos x), x in rad (`libm`; for shapes and insertion, whose bits pin every pile
/// built from a seed; the engine turns bodies with [`sin_cos_fast`]).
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
    fn sin_cos_fast_is_within_an_ulp_or_two_for_every_angle_a_particle_reaches() {
        // Up to 10⁶ rad (160 000 turns), near multiples of π/2 (where the reduction cancels),
        // tiny and negative angles; and the many-angle loop gives the same bits.
        let mut xs: Vec<f64> = (0..200_000).map(|k| -1e6 + 1e6 * (k as f64 / 100_000.0)).collect();
        for k in -4000i64..4000 {
            let near = k as f64 * std::f64::consts::FRAC_PI_2;
            xs.extend([near, near + 1e-9, near - 1e-12, f64::from_bits(near.to_bits() + 1)]);
        }
        xs.extend([1e-300, -1e-300, 1e-8, 0.5, 0.785, 0.786, -0.0, 3.0, 1e5 + 0.25]);
        let (mut s, mut c) = (vec![0.0; xs.len()], vec![0.0; xs.len()]);
        sin_cos_fast_many(&xs, &mut s, &mut c);
        let mut worst = (0u64, 0.0f64);
        for (k, &x) in xs.iter().enumerate() {
            assert_eq!((s[k].to_bits(), c[k].to_bits()), {
                let (a, b) = sin_cos_fast(x);
                (a.to_bits(), b.to_bits())
            });
            // Absolute error against the platform, in ulps of 1 (a vertex offset turned by
            // the angle cares about the absolute error), and relative ulps away from zeros.
            for (got, want) in [(s[k], x.sin()), (c[k], x.cos())] {
                let abs = (got - want).abs() / f64::EPSILON;
                worst.1 = worst.1.max(abs);
                if want.abs() > 1e-3 && x.abs() < 1e5 {
                    worst.0 = worst.0.max(ulps(got, want));
                }
            }
        }
        eprintln!("sin_cos_fast: worst {} ulp, {} ulp of 1", worst.0, worst.1);
        assert!(worst.0 <= 2 && worst.1 <= 2.0, "worst: {} ulp, {} ulp of 1", worst.0, worst.1);
        assert!(sin_cos_fast(std::f64::consts::FRAC_PI_2).1.abs() < 1e-16);
        assert_eq!(sin_cos_fast(-0.0), (0.0, 1.0));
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
