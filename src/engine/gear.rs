//! Fifth-order Gear predictor–corrector for second-order equations (SPEC §4).
//!
//! Each coordinate keeps six scaled derivatives r_k = Δt^k/k! · d^k q/dt^k. The predictor is
//! the Taylor (Pascal-triangle) step; the corrector adds α_k·Δr2 with
//! Δr2 = Δt²/2 · a(predicted) − r2(predicted). α0 = 3/16 (not 3/20) because the forces depend on
//! velocities (damping, friction).

use crate::model::particles::{Coords, GEAR_ORDER};

/// Corrector coefficients α0…α5 for velocity-dependent forces.
pub const GEAR_ALPHA: [f64; GEAR_ORDER] =
    [3.0 / 16.0, 251.0 / 360.0, 1.0, 11.0 / 18.0, 1.0 / 6.0, 1.0 / 60.0];

/// The predictor on any number of coordinates at once: `r[k]` holds the k-th scaled
/// derivative of each (all slices of one length). One loop over plain numbers, so that it
/// vectorises; each number's arithmetic depends on that number's derivatives only.
#[inline(always)]
pub fn predict_flat(r: [&mut [f64]; GEAR_ORDER]) {
    let [r0, r1, r2, r3, r4, r5] = r;
    let n = r0.len();
    let (r1, r2, r3, r4, r5) = (&mut r1[..n], &mut r2[..n], &mut r3[..n], &mut r4[..n], &r5[..n]);
    for c in 0..n {
        r0[c] += r1[c] + r2[c] + r3[c] + r4[c] + r5[c];
        r1[c] += 2.0 * r2[c] + 3.0 * r3[c] + 4.0 * r4[c] + 5.0 * r5[c];
        r2[c] += 3.0 * r3[c] + 6.0 * r4[c] + 10.0 * r5[c];
        r3[c] += 4.0 * r4[c] + 10.0 * r5[c];
        r4[c] += 5.0 * r5[c];
    }
}

/// The corrector on any number of coordinates at once (see [`predict_flat`]), with `accel[c]`
/// the acceleration of coordinate c at the predicted state. A coordinate with zero
/// acceleration and zero derivatives (a fixed particle) keeps its bits.
#[inline(always)]
pub fn correct_flat(r: [&mut [f64]; GEAR_ORDER], accel: &[f64], half_dt2: f64) {
    let [r0, r1, r2, r3, r4, r5] = r;
    let n = r0.len();
    let (r1, r2, r3, r4, r5) =
        (&mut r1[..n], &mut r2[..n], &mut r3[..n], &mut r4[..n], &mut r5[..n]);
    let accel = &accel[..n];
    for c in 0..n {
        let delta = half_dt2 * accel[c] - r2[c];
        r0[c] += GEAR_ALPHA[0] * delta;
        r1[c] += GEAR_ALPHA[1] * delta;
        r2[c] += delta;
        r3[c] += GEAR_ALPHA[3] * delta;
        r4[c] += GEAR_ALPHA[4] * delta;
        r5[c] += GEAR_ALPHA[5] * delta;
    }
}

/// Rescales derivatives scaled with `old_dt` to `new_dt` (r_k ∝ Δt^k).
pub fn rescale(gear: &mut [Vec<Coords>; GEAR_ORDER], old_dt: f64, new_dt: f64) {
    let ratio = new_dt / old_dt;
    let mut factor = 1.0;
    for g in gear.iter_mut() {
        for q in g.iter_mut() {
            for c in q.iter_mut() {
                *c *= factor;
            }
        }
        factor *= ratio;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates a unit harmonic oscillator ẍ = −x (x(0) = 1, v(0) = 0) to t = T and
    /// returns |x(T) − cos T|.
    fn oscillator_error(dt: f64, t_end: f64) -> f64 {
        let mut r: [Coords; GEAR_ORDER] = [[0.0; 3]; GEAR_ORDER];
        // Exact initial derivatives: x^(k)(0) = cos^(k)(0) → 1, 0, −1, 0, 1, 0, scaled.
        let exact = [1.0, 0.0, -1.0, 0.0, 1.0, 0.0];
        let mut fact = 1.0;
        for k in 0..GEAR_ORDER {
            if k > 0 {
                fact *= k as f64;
            }
            r[k][0] = exact[k] * dt.powi(k as i32) / fact;
        }
        let steps = (t_end / dt).round() as usize;
        for _ in 0..steps {
            predict_flat(r.each_mut().map(|k| k.as_mut_slice()));
            let accel = [-r[0][0], 0.0, 0.0];
            correct_flat(r.each_mut().map(|k| k.as_mut_slice()), &accel, 0.5 * dt * dt);
        }
        (r[0][0] - crate::math::cos(steps as f64 * dt)).abs()
    }

    #[test]
    fn oscillator_error_shrinks_at_the_expected_order() {
        // The fifth-order Gear method's global position error on ẍ = −x falls as Δt^5
        // (measured: orders 5.04 and 5.00 for these step pairs); a wrong coefficient or a
        // missing Pascal term drops it to 2 or less.
        let t = 10.0;
        let e1 = oscillator_error(0.02, t);
        let e2 = oscillator_error(0.01, t);
        let e3 = oscillator_error(0.005, t);
        let p1 = crate::math::log2(e1 / e2);
        let p2 = crate::math::log2(e2 / e3);
        assert!(e1 < 1e-5, "error at dt=0.02 too large: {e1:e}");
        assert!(
            p1 > 4.5 && p2 > 4.5,
            "observed orders {p1:.2}, {p2:.2} (errors {e1:e} {e2:e} {e3:e})"
        );
    }

    #[test]
    fn rescale_keeps_physical_derivatives() {
        let mut g: [Vec<Coords>; GEAR_ORDER] = Default::default();
        for (k, v) in g.iter_mut().enumerate() {
            v.push([k as f64 + 1.0; 3]);
        }
        let before = g.clone();
        rescale(&mut g, 1e-5, 2e-6);
        rescale(&mut g, 2e-6, 1e-5);
        for k in 0..GEAR_ORDER {
            assert!((g[k][0][0] - before[k][0][0]).abs() < 1e-12 * before[k][0][0]);
        }
    }
}
