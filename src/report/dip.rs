//! The dip test (issue 13): is a bottom-row profile lower at the pile axis than on its flanks,
//! with a replica bootstrap for the uncertainty, and is that dip deeper for point sources than
//! for line sources?
//!
//! # The statistic
//!
//! Input: per replica, the bottom-row values q(ix) of one quantity (−u_yy or u_yy, or σ_yy,
//! oriented as in [`super::summary`] so that the profile is positive on balance: f = sign·q),
//! and the set of eligible box columns of the ensemble.
//!
//! 1. **Fold** each replica's profile about x = 0: for every k ≥ 1 with both columns k and −k
//!    eligible, the flank value is the mean of f(k) and f(−k) (of the one present when a
//!    replica lacks the other). Folding averages out a one-sided maximum: a profile that is
//!    high on one side and low on the other is not a dip.
//! 2. For a set S of replicas: C(S) = mean over S of f(0), F_k(S) = mean over S of the folded
//!    flank k, and **R(S) = C(S) / max_k F_k(S)**. R = 1 means the axis is as high as the
//!    highest flank; R < 1 is a dip; R > 1 a peak at the axis. R is undefined when the largest
//!    flank is not positive.
//! 3. **Bootstrap over replicas**: B resamples of the N replicas with replacement, each giving
//!    R*_b (the maximum re-picked in each resample, so the uncertainty of *which* flank is the
//!    largest is part of the interval). The 95 % interval is the basic (reflected) bootstrap
//!    interval [2R̂ − q*_{0.975}, 2R̂ − q*_{0.025}]: the maximum of noisy means is biased
//!    upwards, so R̂ is biased low, and the reflection corrects R̂'s interval by the bias the
//!    resamples show (the percentile interval would double it; the unit tests measure both).
//! 4. **Verdict**: a dip when the interval's upper end is below 1 (`dip = true`), none when it
//!    reaches 1 (`dip = false`), no verdict (`null`) with fewer than [`MIN_VERDICT_REPLICAS`]
//!    replicas holding the centre box (two piles have three distinct resamples: the
//!    simulation below finds a false-positive rate of about 30 % with two), or no eligible
//!    flank pair. The interval itself is given from two replicas on.
//!
//! The per-replica ratios R_r = f_r(0) / max_k folded_r(k) are reported too, for the reader.
//!
//! The **point-minus-line contrast** D = R_point − R_line is bootstrapped by resampling both
//! groups independently in each of the B rounds, with the same reflected interval; the paper's
//! claim (a dip for point sources and none for line sources) is supported when the interval
//! of D lies below 0.
//!
//! Resampling draws replica indices from [`SimRng`] seeded with a BLAKE3 hash of the replicas'
//! job seeds and the quantity's label, so a report is reproducible bit for bit.
//!
//! The unit tests measure the false-positive rate (flat profiles) and the power (5 % and 10 %
//! dips) of the verdict by simulation; see their documentation for the rates.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::model::rng::SimRng;

/// Bootstrap resamples per interval.
pub const RESAMPLES: u32 = 2000;

/// Fewest replicas (holding the centre box) for a verdict.
pub const MIN_VERDICT_REPLICAS: u32 = 3;

/// One replica's bottom-row profile: box column → value (finite values only).
pub type Profile = BTreeMap<i32, f64>;

/// The folded profiles of one group and quantity, ready to resample.
#[derive(Debug, Clone)]
pub struct Folded {
    /// Flank columns k ≥ 1 compared (both k and −k eligible), increasing.
    pub flanks: Vec<i32>,
    /// Per replica: f(0), or NaN when the replica lacks the centre box.
    centre: Vec<f64>,
    /// Per replica, per flank: the folded value, or NaN when the replica has neither side.
    flank: Vec<Vec<f64>>,
}

impl Folded {
    /// Folds the replicas' profiles (oriented by `sign`) over the eligible columns.
    pub fn new(profiles: &[Profile], eligible: &[i32], sign: f64) -> Self {
        let flanks: Vec<i32> =
            eligible.iter().copied().filter(|&k| k >= 1 && eligible.contains(&-k)).collect();
        let centre = profiles
            .iter()
            .map(|p| {
                if eligible.contains(&0) {
                    p.get(&0).map_or(f64::NAN, |v| sign * v)
                } else {
                    f64::NAN
                }
            })
            .collect();
        let flank = profiles
            .iter()
            .map(|p| {
                flanks
                    .iter()
                    .map(|k| {
                        let sides: Vec<f64> =
                            [*k, -*k].iter().filter_map(|c| p.get(c)).map(|v| sign * v).collect();
                        if sides.is_empty() {
                            f64::NAN
                        } else {
                            sides.iter().sum::<f64>() / sides.len() as f64
                        }
                    })
                    .collect()
            })
            .collect();
        Folded { flanks, centre, flank }
    }

    /// Number of replicas.
    pub fn replicas(&self) -> usize {
        self.centre.len()
    }

    /// (R, index of the largest flank) of the replicas `picks` (indices, repeats allowed).
    fn ratio_of(&self, picks: impl Iterator<Item = usize> + Clone) -> Option<(f64, usize)> {
        let c = mean_finite(picks.clone().map(|r| self.centre[r]))?;
        let mut best: Option<(f64, usize)> = None;
        for k in 0..self.flanks.len() {
            if let Some(f) = mean_finite(picks.clone().map(|r| self.flank[r][k])) {
                if best.is_none_or(|(b, _)| f > b) {
                    best = Some((f, k));
                }
            }
        }
        let (m, k) = best?;
        (m > 0.0).then_some((c / m, k))
    }

    /// R of all replicas.
    pub fn ratio(&self) -> Option<f64> {
        self.ratio_of(0..self.replicas()).map(|(r, _)| r)
    }

    /// R of each replica alone.
    pub fn replica_ratios(&self) -> Vec<Option<f64>> {
        (0..self.replicas()).map(|r| self.ratio_of(std::iter::once(r)).map(|(v, _)| v)).collect()
    }

    /// Replicas holding the centre box.
    fn with_centre(&self) -> usize {
        self.centre.iter().filter(|v| v.is_finite()).count()
    }

    /// R of one bootstrap resample drawn from `rng`.
    fn resample(&self, rng: &mut SimRng) -> Option<f64> {
        let n = self.replicas() as u32;
        let picks: Vec<usize> = (0..n).map(|_| rng.integer_in(0, n - 1) as usize).collect();
        self.ratio_of(picks.iter().copied()).map(|(r, _)| r)
    }
}

/// Mean of the finite values; `None` when there are none.
fn mean_finite(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values.filter(|v| v.is_finite()) {
        sum += v;
        n += 1;
    }
    (n > 0).then(|| sum / n as f64)
}

/// Which bootstrap interval (the reflected one is the report's; the percentile one is kept for
/// the simulation tests that justify the choice).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interval {
    /// [2R̂ − q_{0.975}, 2R̂ − q_{0.025}].
    Basic,
    /// [q_{0.025}, q_{0.975}].
    Percentile,
}

/// The 95 % interval of `estimate` from its bootstrap replicates (NaNs dropped); `None` when
/// fewer than half of the resamples gave a value.
pub fn interval(estimate: f64, mut reps: Vec<f64>, kind: Interval) -> Option<(f64, f64)> {
    let total = reps.len();
    reps.retain(|v| v.is_finite());
    if reps.is_empty() || 2 * reps.len() < total {
        return None;
    }
    reps.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let pos = p * (reps.len() - 1) as f64;
        let (lo, frac) = (pos.floor() as usize, pos - pos.floor());
        let hi = (lo + 1).min(reps.len() - 1);
        reps[lo] + frac * (reps[hi] - reps[lo])
    };
    let (a, b) = (q(0.025), q(0.975));
    Some(match kind {
        Interval::Basic => (2.0 * estimate - b, 2.0 * estimate - a),
        Interval::Percentile => (a, b),
    })
}

/// The seed of a bootstrap: BLAKE3 (key derivation) over the label and the job seeds.
pub fn bootstrap_seed(label: &str, job_seeds: &[u64]) -> u64 {
    let mut h = blake3::Hasher::new_derive_key("sandpile dip bootstrap v1");
    h.update(&(label.len() as u64).to_le_bytes());
    h.update(label.as_bytes());
    for s in job_seeds {
        h.update(&s.to_le_bytes());
    }
    let bytes = h.finalize();
    u64::from_le_bytes(bytes.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// The dip test of one group and quantity (module documentation).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DipTest {
    /// Replicas, and replicas holding the centre box.
    pub replicas: u32,
    pub replicas_with_centre: u32,
    /// |x| of the folded flank boxes compared, m.
    pub flank_x: Vec<f64>,
    /// |x| of the largest folded flank of the ensemble, m.
    pub x_max: Option<f64>,
    /// R of the ensemble and its 95 % bootstrap interval.
    pub ratio: Option<f64>,
    pub ratio_lo: Option<f64>,
    pub ratio_hi: Option<f64>,
    /// R of each replica alone, in replica order.
    pub replica_ratios: Vec<Option<f64>>,
    pub resamples: u32,
    /// A dip: the interval's upper end below 1; null without a verdict.
    pub dip: Option<bool>,
}

/// Runs the test on folded profiles; `x_of` gives a flank column's |x| in m.
pub fn dip_test(folded: &Folded, x_of: impl Fn(i32) -> f64, seed: u64, resamples: u32) -> DipTest {
    let best = folded.ratio_of(0..folded.replicas());
    let mut t = DipTest {
        replicas: folded.replicas() as u32,
        replicas_with_centre: folded.with_centre() as u32,
        flank_x: folded.flanks.iter().map(|&k| x_of(k)).collect(),
        x_max: best.map(|(_, k)| x_of(folded.flanks[k])),
        ratio: best.map(|(r, _)| r),
        replica_ratios: folded.replica_ratios(),
        resamples,
        ..DipTest::default()
    };
    let Some((r, _)) = best else { return t };
    if t.replicas_with_centre < 2 {
        return t;
    }
    let mut rng = SimRng::from_seed_u64(seed);
    let reps: Vec<f64> =
        (0..resamples).map(|_| folded.resample(&mut rng).unwrap_or(f64::NAN)).collect();
    if let Some((lo, hi)) = interval(r, reps, Interval::Basic) {
        t.ratio_lo = Some(lo);
        t.ratio_hi = Some(hi);
        t.dip = (t.replicas_with_centre >= MIN_VERDICT_REPLICAS).then_some(hi < 1.0);
    }
    t
}

/// D = R_point − R_line with its 95 % bootstrap interval (module documentation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contrast {
    pub difference: Option<f64>,
    pub lo: Option<f64>,
    pub hi: Option<f64>,
    /// The point source's dip is deeper: the interval's upper end below 0.
    pub point_deeper: Option<bool>,
}

/// The contrast of two groups' folded profiles.
pub fn contrast(point: &Folded, line: &Folded, seed: u64, resamples: u32) -> Contrast {
    let (Some(rp), Some(rl)) = (point.ratio(), line.ratio()) else {
        return Contrast::default();
    };
    let d = rp - rl;
    let mut c = Contrast { difference: Some(d), ..Contrast::default() };
    if point.with_centre() < 2 || line.with_centre() < 2 {
        return c;
    }
    let mut rng = SimRng::from_seed_u64(seed);
    let reps: Vec<f64> = (0..resamples)
        .map(|_| {
            let a = point.resample(&mut rng);
            let b = line.resample(&mut rng);
            match (a, b) {
                (Some(a), Some(b)) => a - b,
                _ => f64::NAN,
            }
        })
        .collect();
    if let Some((lo, hi)) = interval(d, reps, Interval::Basic) {
        c.lo = Some(lo);
        c.hi = Some(hi);
        let enough = point.with_centre().min(line.with_centre()) >= MIN_VERDICT_REPLICAS as usize;
        c.point_deeper = enough.then_some(hi < 0.0);
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn profile(values: &[(i32, f64)]) -> Profile {
        values.iter().copied().collect()
    }

    #[test]
    fn folding_averages_the_two_flanks_and_ignores_one_sided_columns() {
        // High on the right only: folded flank 1 = (0.8 + 1.2)/2 = 1.0 = centre → R = 1, no
        // dip although the right box is 20 % above the centre.
        let p = profile(&[(-2, 0.5), (-1, 0.8), (0, 1.0), (1, 1.2), (3, 9.0)]);
        let f = Folded::new(&[p.clone(), p], &[-2, -1, 0, 1, 3], 1.0);
        assert_eq!(f.flanks, vec![1], "column 2 lacks −2's partner, 3 lacks −3");
        assert_eq!(f.ratio(), Some(1.0));
        // A replica missing one side uses the other.
        let q = profile(&[(0, 1.0), (1, 2.0)]);
        let f = Folded::new(&[q], &[-1, 0, 1], -1.0);
        assert_eq!(f.flank[0][0], -2.0);
        assert_eq!(f.centre[0], -1.0);
        assert_eq!(f.ratio(), None, "largest flank not positive");
    }

    #[test]
    fn ratio_of_a_known_dip_and_its_replica_ratios() {
        let a = profile(&[(-2, 1.0), (-1, 2.0), (0, 1.5), (1, 2.0), (2, 1.0)]);
        let b = profile(&[(-2, 1.0), (-1, 1.0), (0, 0.5), (1, 1.0), (2, 3.0)]);
        let f = Folded::new(&[a, b], &[-2, -1, 0, 1, 2], 1.0);
        // Mean centre 1.0; folded flanks: k=1: (2 + 1)/2 = 1.5, k=2: (1 + 2)/2 = 1.5.
        assert_eq!(f.ratio(), Some(1.0 / 1.5));
        assert_eq!(f.replica_ratios(), vec![Some(0.75), Some(0.25)]);
        let t = dip_test(&f, |k| 0.1 * f64::from(k), 5, 500);
        assert_eq!(t.flank_x, vec![0.1, 0.2]);
        assert!(t.ratio_lo.unwrap() <= t.ratio.unwrap() && t.ratio.unwrap() <= t.ratio_hi.unwrap());
        // Same seed, same interval.
        assert_eq!(t, dip_test(&f, |k| 0.1 * f64::from(k), 5, 500));
    }

    #[test]
    fn interval_kinds() {
        let reps: Vec<f64> = (0..=1000).map(|k| f64::from(k) / 1000.0).collect();
        let (a, b) = interval(0.5, reps.clone(), Interval::Percentile).unwrap();
        assert!((a - 0.025).abs() < 1e-12 && (b - 0.975).abs() < 1e-12);
        let (a, b) = interval(0.6, reps.clone(), Interval::Basic).unwrap();
        assert!((a - 0.225).abs() < 1e-12 && (b - 1.175).abs() < 1e-12);
        let mut half = reps;
        half.extend(std::iter::repeat_n(f64::NAN, 1200));
        assert_eq!(interval(0.5, half, Interval::Basic), None);
    }

    /// Synthetic replicas of a bottom row of 2·`half` + 1 boxes: a flat top of value 1 on the
    /// inner flanks, falling towards the toe, with the centre at 1 − `depth`; Gaussian noise
    /// of relative standard deviation `noise` per box and replica.
    fn synthetic(rng: &mut SimRng, replicas: usize, depth: f64, noise: f64) -> Vec<Profile> {
        let shape = |k: i32| match k.abs() {
            0 => 1.0 - depth,
            1 | 2 => 1.0,
            3 => 0.8,
            _ => 0.5,
        };
        (0..replicas)
            .map(|_| {
                (-4..=4)
                    .map(|k| {
                        // Box–Muller from the portable uniforms.
                        let (u1, u2) = (1.0 - rng.uniform(), rng.uniform());
                        let z = (-2.0 * crate::math::ln(u1)).sqrt()
                            * crate::math::cos(std::f64::consts::TAU * u2);
                        (k, shape(k) * (1.0 + noise * z))
                    })
                    .collect()
            })
            .collect()
    }

    /// Fraction of `trials` synthetic studies whose verdict is "dip".
    fn rate(depth: f64, replicas: usize, noise: f64, trials: u32, kind: Interval) -> f64 {
        let mut rng = SimRng::from_seed_u64(2024 + replicas as u64 + (depth * 1e3) as u64);
        let eligible: Vec<i32> = (-4..=4).collect();
        let mut hits = 0;
        for t in 0..trials {
            let f = Folded::new(&synthetic(&mut rng, replicas, depth, noise), &eligible, 1.0);
            let r = f.ratio().unwrap();
            let mut boot = SimRng::from_seed_u64(u64::from(t));
            let reps = (0..400).map(|_| f.resample(&mut boot).unwrap_or(f64::NAN)).collect();
            if interval(r, reps, kind).is_some_and(|(_, hi)| hi < 1.0) {
                hits += 1;
            }
        }
        f64::from(hits) / f64::from(trials)
    }

    /// False-positive rate and power by simulation: a flat-topped bottom row (the two inner
    /// flank boxes equal, the worst case for the maximum's bias), Gaussian noise of 5 % per box
    /// and replica, 300 trials per case, 400 resamples each. Measured (seeds as below):
    /// flat profile, 7 replicas: 7.7 % with the basic interval (12.3 % with the percentile
    /// interval; nominal 2.5 %), 2 replicas: 32 % (hence no verdict below three); power with 7
    /// replicas: 79 % for a 5 % dip, 100 % for a 10 % dip.
    #[test]
    fn dip_verdict_false_positive_rate_and_power() {
        let noise = 0.05;
        let trials = 300;
        let flat7 = rate(0.0, 7, noise, trials, Interval::Basic);
        let flat2 = rate(0.0, 2, noise, trials, Interval::Basic);
        let flat7_pct = rate(0.0, 7, noise, trials, Interval::Percentile);
        let dip5 = rate(0.05, 7, noise, trials, Interval::Basic);
        let dip10 = rate(0.10, 7, noise, trials, Interval::Basic);
        eprintln!(
            "dip verdict rates: flat 7 replicas {flat7:.3} (percentile {flat7_pct:.3}), flat 2 \
             replicas {flat2:.3}, 5 % dip {dip5:.3}, 10 % dip {dip10:.3}"
        );
        assert!(flat7 <= 0.10, "false-positive rate {flat7} with 7 replicas");
        assert!(flat7 <= flat7_pct, "the reflected interval is the more conservative");
        assert!(flat2 > flat7, "two replicas are not enough for a verdict");
        assert!(dip5 >= 0.6, "power {dip5} for a 5 % dip with 7 replicas");
        assert!(dip10 >= 0.95, "power {dip10} for a 10 % dip with 7 replicas");
        // Two replicas give an interval but no verdict.
        let mut rng = SimRng::from_seed_u64(1);
        let f =
            Folded::new(&synthetic(&mut rng, 2, 0.3, noise), &(-4..=4).collect::<Vec<_>>(), 1.0);
        let t = dip_test(&f, f64::from, 3, 400);
        assert!(t.ratio_hi.is_some() && t.dip.is_none(), "{t:?}");
    }
}
