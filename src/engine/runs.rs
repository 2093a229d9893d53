//! Parallel loops of the step: one contiguous run of items per worker thread, with the run
//! boundaries moved between steps so that every thread needs about the same time (the narrow
//! phase's; the predictor and the corrector cut their rows where its runs meet).
//!
//! Speed only: every item of a loop writes only its own slots, so no result depends on where
//! the runs are cut (or on which thread runs them). Thread t runs the t-th run, so the rows
//! or pairs it wrote in one step are its own again in the next and stay in its core's cache;
//! a run whose thread has not come for it when another thread is done is taken by that one.
//! Boundaries follow measured time, not item counts: at the bottom of a heap a pair is more
//! often touching (and dearer) than at its top, and a virtual CPU may be slowed by its host;
//! equal item counts left one thread waiting 10–15 % of the narrow phase for the other.

use std::sync::Mutex;
use std::time::Instant;

use super::team::Team;

/// Fraction of the distance to the equal-time boundaries covered per update: damps the jitter
/// of single measurements (an interrupt on one thread) while following a drift within a few
/// steps.
const GAIN: f64 = 0.5;

/// Calls whose times are summed before the boundaries move: one step's times scatter by
/// 10–20 %, and every move hands rows (and their cache lines) from one core to another.
const WINDOW: usize = 64;

/// Imbalances below this share of the slowest run's time are left alone.
const DEADBAND: f64 = 0.02;

/// No run is made smaller than this share of an even split (a stalled thread must not lose
/// its whole run on one measurement).
const MIN_SHARE: f64 = 0.25;

/// Where a loop is cut into one run per thread, as fractions of its items (T + 1 increasing
/// boundaries from 0 to 1).
#[derive(Debug, Clone, PartialEq)]
pub struct RunSplit {
    bounds: Vec<f64>,
    /// Seconds per run summed over the calls of the current window (cuts fixed meanwhile).
    window: Vec<f64>,
    /// The boundaries where the runs ended (as fractions), summed over the window's calls.
    ended: Vec<f64>,
    calls: usize,
}

impl RunSplit {
    /// Equal item counts for `threads` threads.
    pub fn even(threads: usize) -> Self {
        let t = threads.max(1);
        Self {
            bounds: (0..=t).map(|k| k as f64 / t as f64).collect(),
            window: vec![0.0; t],
            ended: vec![0.0; t + 1],
            calls: 0,
        }
    }

    /// Number of runs.
    pub fn runs(&self) -> usize {
        self.bounds.len() - 1
    }

    /// Run boundaries in items for a loop over `len` items: T + 1 non-decreasing indices from
    /// 0 to `len`.
    pub fn cuts(&self, len: usize) -> Vec<usize> {
        let mut cuts: Vec<usize> =
            self.bounds.iter().map(|b| ((b * len as f64).round() as usize).min(len)).collect();
        let last = cuts.len() - 1;
        (cuts[0], cuts[last]) = (0, len);
        for k in 1..cuts.len() {
            cuts[k] = cuts[k].max(cuts[k - 1]);
        }
        cuts
    }

    /// Moves the boundaries towards those at which every run would have taken the same time,
    /// taking each run's cost as spread evenly over its items. `cuts` are the boundaries where
    /// the runs ended (those they were made with, unless runs took items from each other),
    /// `seconds` the time each took. Runs that took the same time (within the dead band) move
    /// the boundaries towards where they ended, on average over the window.
    pub fn update(&mut self, cuts: &[usize], seconds: &[f64]) {
        let len = cuts.last().copied().unwrap_or(0);
        if seconds.len() != self.runs()
            || cuts.len() != self.bounds.len()
            || seconds.iter().any(|s| !s.is_finite())
        {
            return;
        }
        for (w, s) in self.window.iter_mut().zip(seconds) {
            *w += s;
        }
        if len > 0 {
            for (e, &c) in self.ended.iter_mut().zip(cuts) {
                *e += c as f64 / len as f64;
            }
        }
        self.calls += 1;
        if self.calls < WINDOW {
            return;
        }
        let (t, calls) = (self.runs(), std::mem::take(&mut self.calls) as f64);
        let window = std::mem::replace(&mut self.window, vec![0.0; t]);
        let ended = std::mem::replace(&mut self.ended, vec![0.0; t + 1]);
        let (max, min) = window.iter().fold((0.0f64, f64::MAX), |(a, b), &s| (a.max(s), b.min(s)));
        if max - min > DEADBAND * max {
            self.move_bounds(cuts, &window);
        } else if ended[t] > 0.0 {
            let min = MIN_SHARE / t as f64;
            for (k, &sum) in ended.iter().enumerate().take(t).skip(1) {
                let wanted = self.bounds[k] + GAIN * (sum / calls - self.bounds[k]);
                let highest = 1.0 - (t - k) as f64 * min;
                self.bounds[k] = wanted.clamp(self.bounds[k - 1] + min, highest);
            }
        }
    }

    fn move_bounds(&mut self, cuts: &[usize], seconds: &[f64]) {
        let t = self.runs();
        let len = cuts[t] as f64;
        let total: f64 = seconds.iter().sum();
        if seconds.len() != t || t < 2 || len == 0.0 || !(total > 0.0 && total.is_finite()) {
            return;
        }
        let min = MIN_SHARE / t as f64;
        for k in 1..t {
            let target = total * k as f64 / t as f64;
            let (mut before, mut at) = (0.0, len);
            for (r, &s) in seconds.iter().enumerate() {
                if before + s >= target {
                    let inside = if s > 0.0 { (target - before) / s } else { 0.5 };
                    at = cuts[r] as f64 + inside * (cuts[r + 1] - cuts[r]) as f64;
                    break;
                }
                before += s;
            }
            let wanted = self.bounds[k] + GAIN * (at / len - self.bounds[k]);
            let lowest = self.bounds[k - 1] + min;
            let highest = 1.0 - (t - k) as f64 * min;
            self.bounds[k] = wanted.clamp(lowest, highest);
        }
    }
}

/// Runs `body` on every run: run t on thread t of `team` (what a thread wrote in one step is
/// in its core's cache in the next), or the single run on this thread without one (rayon's
/// iterators would otherwise run on its global pool). A thread done with its run takes any run
/// that nobody has begun, so that a thread whose virtual CPU the host has taken away holds the
/// stage up only if it was in the middle of its run. Returns the wall seconds each run took,
/// wherever it ran (empty without a team: nothing to balance).
pub fn for_each_run<P: Send>(
    team: Option<&Team>,
    runs: Vec<P>,
    body: impl Fn(P) + Sync + Send,
) -> Vec<f64> {
    let Some(team) = team else {
        runs.into_iter().for_each(body);
        return Vec::new();
    };
    assert_eq!(runs.len(), team.threads(), "one run per thread");
    let runs: Vec<Mutex<Option<P>>> = runs.into_iter().map(|r| Mutex::new(Some(r))).collect();
    let seconds: Vec<Mutex<f64>> = runs.iter().map(|_| Mutex::new(0.0)).collect();
    let stage = |t: usize| {
        let others = (0..runs.len()).filter(|&k| k != t);
        for k in std::iter::once(t).chain(others) {
            // Taking the run out of its slot is what claims it.
            let Some(run) = runs[k].lock().expect("not poisoned").take() else { continue };
            let start = Instant::now();
            body(run);
            *seconds[k].lock().expect("not poisoned") = start.elapsed().as_secs_f64();
        }
    };
    team.session(|| team.run(&stage));
    seconds.into_iter().map(|s| s.into_inner().expect("not poisoned")).collect()
}

/// `items` cut at `cuts` (scaled by `per_cut`, e.g. 2 slots per pair): one slice per run.
pub fn split_at_cuts<'a, T>(
    mut items: &'a mut [T],
    cuts: &[usize],
    per_cut: usize,
) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(cuts.len().saturating_sub(1));
    for w in cuts.windows(2) {
        let (run, rest) = std::mem::take(&mut items).split_at_mut((w[1] - w[0]) * per_cut);
        out.push(run);
        items = rest;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_pool_the_run_happens_on_the_calling_thread() {
        // One thread must mean one thread: rayon's iterators would quietly use its global pool.
        let me = std::thread::current().id();
        let seen = Mutex::new(Vec::new());
        let secs = for_each_run(None, vec![7usize], |k| {
            seen.lock().unwrap().push((k, std::thread::current().id()));
        });
        assert!(secs.is_empty());
        assert_eq!(seen.into_inner().unwrap(), [(7, me)]);
    }

    #[test]
    fn with_a_team_every_run_runs_once_and_followers_on_time_run_their_own() {
        let team = Team::new(3);
        let mut own = 0;
        for _ in 0..200 {
            let seen = Mutex::new(Vec::new());
            let secs = for_each_run(Some(&team), vec![0usize, 1, 2], |k| {
                // Long enough that a follower that is on time begins its own run.
                std::thread::sleep(std::time::Duration::from_micros(200));
                seen.lock().unwrap().push((k, rayon::current_thread_index().unwrap()));
            });
            let mut seen = seen.into_inner().unwrap();
            seen.sort();
            assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), [0, 1, 2]);
            own += seen.iter().filter(|&&(k, t)| k == t && t != 0).count();
            assert_eq!(secs.len(), 3);
            assert!(secs.iter().all(|&s| s >= 200e-6), "{secs:?}");
        }
        // Followers on time run their own runs (a late one has its run taken by another; how
        // often depends on the machine's load, here tests run side by side).
        assert!(own > 0, "no follower ran its own run in 200 stages");
    }

    #[test]
    fn cuts_cover_every_item_in_order() {
        let split = RunSplit::even(3);
        assert_eq!(split.cuts(10), [0, 3, 7, 10]);
        assert_eq!(split.cuts(0), [0, 0, 0, 0]);
        assert_eq!(split.cuts(1), [0, 0, 1, 1]);
        assert_eq!(RunSplit::even(1).cuts(5), [0, 5]);
    }

    #[test]
    fn boundaries_move_only_at_the_end_of_a_window() {
        let mut split = RunSplit::even(2);
        let cuts = split.cuts(1000);
        for _ in 0..WINDOW - 1 {
            split.update(&cuts, &[2.0, 1.0]);
        }
        assert_eq!(split.cuts(1000), cuts);
        split.update(&cuts, &[2.0, 1.0]);
        // Run 0 took twice as long: equal time would cut at 3/8 of the items, half-way there.
        assert_eq!(split.cuts(1000), [0, 438, 1000]);
    }

    #[test]
    fn boundaries_converge_to_equal_time_for_an_uneven_cost() {
        // Items of the first half cost 3 units, those of the second half 1.
        let len = 100_000;
        let cost = |k: usize| if k < len / 2 { 3.0 } else { 1.0 };
        let mut split = RunSplit::even(2);
        for _ in 0..40 * WINDOW {
            let cuts = split.cuts(len);
            let secs: Vec<f64> =
                cuts.windows(2).map(|w| (w[0]..w[1]).map(cost).sum::<f64>()).collect();
            split.update(&cuts, &secs);
        }
        // Total cost 2·len; half of it, len, is reached at x with 3x = len ⇒ x = len/3.
        let cuts = split.cuts(len);
        assert!((cuts[1] as f64 - len as f64 / 3.0).abs() < 0.005 * len as f64, "{cuts:?}");
        // It stops once the runs are within the dead band of each other.
        let secs: Vec<f64> = cuts.windows(2).map(|w| (w[0]..w[1]).map(cost).sum()).collect();
        assert!((secs[0] - secs[1]).abs() <= DEADBAND * secs[0].max(secs[1]), "{secs:?}");
    }

    #[test]
    fn a_stalled_thread_keeps_a_minimum_share_and_bad_timings_change_nothing() {
        // Thread 0 "takes" a second whatever its run: its run shrinks to the floor, 1/8 of the
        // items for two threads, and stays there.
        let mut split = RunSplit::even(2);
        for _ in 0..20 * WINDOW {
            let cuts = split.cuts(1000);
            split.update(&cuts, &[1.0, 1e-9]);
        }
        assert_eq!(split.cuts(1000), [0, 125, 1000]);
        let mut split = RunSplit::even(2);
        let cuts = split.cuts(1000);
        for _ in 0..4 * WINDOW {
            split.update(&cuts, &[f64::NAN, 1.0]);
            split.update(&cuts, &[0.0, 0.0]);
            // Within the dead band: not worth handing rows between cores.
            split.update(&cuts, &[1.0, 1.0 - 0.5 * DEADBAND]);
        }
        assert_eq!(split.cuts(1000), cuts);
    }

    #[test]
    fn runs_as_fast_as_each_other_move_the_boundaries_to_where_they_ended() {
        // Runs that take items from each other end where they meet, in the same time: the
        // boundaries follow the meeting point (here 600 of 1000), half-way per window.
        let mut split = RunSplit::even(2);
        for _ in 0..WINDOW {
            split.update(&[0, 600, 1000], &[1.0, 1.0]);
        }
        assert_eq!(split.cuts(1000), [0, 550, 1000]);
        for _ in 0..10 * WINDOW {
            split.update(&[0, 600, 1000], &[1.0, 1.0]);
        }
        assert_eq!(split.cuts(1000), [0, 600, 1000]);
    }

    #[test]
    fn split_at_cuts_scales_and_covers() {
        let mut v: Vec<u32> = (0..12).collect();
        let parts = split_at_cuts(&mut v, &[0, 1, 1, 6], 2);
        let lens: Vec<usize> = parts.iter().map(|p| p.len()).collect();
        assert_eq!(lens, [2, 0, 10]);
        assert_eq!(parts[2][0], 2);
    }
}
