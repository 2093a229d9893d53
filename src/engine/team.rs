//! The threads of one simulation, kept awake between the stages of a loop of steps.
//!
//! A step hands out three stages (predictor, narrow phase, corrector), each cut into one run
//! per thread. Handed out through rayon, a thread that finished its run soon falls asleep, and
//! on a virtual machine a sleeping virtual CPU can take tens of µs to wake (seen: 50-60 µs per
//! stage on a busy host, against 1-3 µs awake). A [`Team`] occupies its pool's threads for
//! the whole of [`Team::session`]: thread 0 drives (runs the caller's closure), the others
//! spin on a generation counter and run each stage's run as soon as it is published. A
//! follower that sees no stage for [`SPIN_BEFORE_PARK`] parks, so a driver busy elsewhere
//! (writing a checkpoint) does not keep a core spinning.

use std::any::Any;
use std::cell::UnsafeCell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::thread::Thread;
use std::time::{Duration, Instant};

use crossbeam_utils::CachePadded;

/// How long a waiting thread spins before it yields its core between polls: with more
/// threads than cores (several jobs at once), the thread it waits for may need that core.
const SPIN_BEFORE_YIELD: Duration = Duration::from_micros(10);

/// How long a follower waits (spinning, then yielding) for the next stage before it parks.
const SPIN_BEFORE_PARK: Duration = Duration::from_micros(200);

/// One stage: called once with each thread index.
type Stage<'a> = &'a (dyn Fn(usize) + Sync);

/// A pool whose threads run the stages of [`Team::session`] without going back to sleep.
pub struct Team {
    pool: rayon::ThreadPool,
    /// Bumped by the driver for each stage it publishes (and once to stop the followers).
    generation: CachePadded<AtomicU64>,
    /// Followers done with the stage of the current generation.
    done: CachePadded<AtomicUsize>,
    /// The published stage; `None` tells the followers to leave the session. Written by the
    /// driver only while no follower reads it (all done, or not yet told of a new generation).
    stage: UnsafeCell<Option<Stage<'static>>>,
    /// Per follower: parked (or about to park) waiting for a generation.
    parked: Vec<CachePadded<AtomicBool>>,
    /// Per follower: its thread, to unpark it.
    threads: Mutex<Vec<Option<Thread>>>,
    /// Whether a session is running (its driver calls [`Team::run`]).
    active: AtomicBool,
    /// The first panic of a follower's run, re-raised on the driver.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    /// Whether waiting threads spin: not when the team has more threads than the machine has
    /// cores (then the thread waited for may need the waiting one's core; measured with 4
    /// threads on 2 cores, spinning cost 4-18 %).
    spin: bool,
}

// SAFETY: `stage` is written only by the driver while no follower can read it (see `run`),
// and read by followers only between seeing a new generation and reporting done; every other
// field is Sync.
unsafe impl Sync for Team {}

impl Team {
    /// A team of `threads` (≥ 2) threads.
    pub fn new(threads: usize) -> Self {
        assert!(threads >= 2, "a team has two or more threads");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
        Self {
            pool: pool.expect("thread pool"),
            generation: CachePadded::new(AtomicU64::new(0)),
            done: CachePadded::new(AtomicUsize::new(0)),
            stage: UnsafeCell::new(None),
            parked: (0..threads).map(|_| CachePadded::new(AtomicBool::new(false))).collect(),
            threads: Mutex::new(vec![None; threads]),
            active: AtomicBool::new(false),
            panic: Mutex::new(None),
            spin: std::thread::available_parallelism().is_ok_and(|cores| threads <= cores.get()),
        }
    }

    pub fn threads(&self) -> usize {
        self.parked.len()
    }

    /// Whether a session is running, so that [`Team::run`] may be called (by its driver).
    pub fn active(&self) -> bool {
        self.active.load(Ordering::Relaxed)
    }

    /// Runs `f` on thread 0 of the pool while the other threads wait for [`Team::run`]'s
    /// stages; returns `f`'s result (a panic in `f` or in a run is re-raised here). Called from
    /// within a session (by its driver), runs `f` in place.
    pub fn session<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        if self.active() {
            return f();
        }
        *self.panic.lock().expect("not poisoned") = None;
        let start = self.generation.load(Ordering::SeqCst);
        let f = Mutex::new(Some(f));
        let mut results = self.pool.broadcast(|ctx| {
            let t = ctx.index();
            if t != 0 {
                self.follow(t, start);
                return None;
            }
            self.active.store(true, Ordering::Relaxed);
            // Ends the followers' loop however `f` returns, panics included.
            struct Stop<'a>(&'a Team);
            impl Drop for Stop<'_> {
                fn drop(&mut self) {
                    self.0.active.store(false, Ordering::Relaxed);
                    self.0.publish(None);
                }
            }
            let _stop = Stop(self);
            let f = f.lock().expect("not poisoned").take().expect("one driver");
            Some(f())
        });
        results.swap_remove(0).expect("thread 0 drives")
    }

    /// Calls `stage(t)` once for each thread index t, on thread t, and returns when all are
    /// done. Only the driver of a running session may call it.
    pub fn run(&self, stage: &(dyn Fn(usize) + Sync)) {
        assert!(self.active(), "Team::run outside a session");
        // SAFETY: the followers only call the stage before they count themselves done, and
        // this function does not return before all of them have (a panic of `stage(0)` is
        // caught and re-raised after the wait), so the borrow outlives every use.
        let stage: Stage<'static> = unsafe { std::mem::transmute(stage) };
        self.done.store(0, Ordering::Relaxed);
        self.publish(Some(stage));
        let mine = catch_unwind(AssertUnwindSafe(|| stage(0)));
        let followers = self.threads() - 1;
        let mut wait = Wait::new(self.spin);
        while self.done.load(Ordering::Acquire) < followers {
            wait.pause();
        }
        if let Err(p) = mine {
            resume_unwind(p);
        }
        let theirs = self.panic.lock().expect("not poisoned").take();
        if let Some(p) = theirs {
            resume_unwind(p);
        }
    }

    /// Publishes `stage` (the followers are all done with the last one, or none has begun)
    /// and wakes the parked followers.
    fn publish(&self, stage: Option<Stage<'static>>) {
        // SAFETY: no follower reads `stage` now: each has reported the last generation done
        // (`run` waited for it) or has not been told of a generation it has not seen.
        unsafe { *self.stage.get() = stage };
        self.generation.fetch_add(1, Ordering::SeqCst);
        let threads = self.threads.lock().expect("not poisoned");
        for (t, parked) in self.parked.iter().enumerate().skip(1) {
            if parked.load(Ordering::SeqCst) {
                if let Some(thread) = &threads[t] {
                    thread.unpark();
                }
            }
        }
    }

    /// Follower t's loop: run each published stage until told to stop.
    fn follow(&self, t: usize, mut seen: u64) {
        self.threads.lock().expect("not poisoned")[t] = Some(std::thread::current());
        loop {
            seen = self.wait_for_generation(t, seen);
            // SAFETY: the driver wrote the stage before bumping the generation (SeqCst), and
            // will not write it again before this follower reports done.
            let Some(stage) = (unsafe { *self.stage.get() }) else { return };
            if let Err(p) = catch_unwind(AssertUnwindSafe(|| stage(t))) {
                self.panic.lock().expect("not poisoned").get_or_insert(p);
            }
            self.done.fetch_add(1, Ordering::Release);
        }
    }

    /// Spins, then parks, until the generation moves past `seen`; returns the new one.
    fn wait_for_generation(&self, t: usize, seen: u64) -> u64 {
        let mut wait = Wait::new(self.spin);
        loop {
            let now = self.generation.load(Ordering::SeqCst);
            if now != seen {
                return now;
            }
            if self.spin && wait.waited() < SPIN_BEFORE_PARK {
                wait.pause();
                continue;
            }
            // Announce the park, then look again: a driver that bumped the generation before
            // seeing the flag is seen here; one that bumps it after sees the flag and unparks
            // (an unpark before the park makes the park return at once).
            self.parked[t].store(true, Ordering::SeqCst);
            while self.generation.load(Ordering::SeqCst) == seen {
                std::thread::park();
            }
            self.parked[t].store(false, Ordering::SeqCst);
        }
    }
}

/// A poll loop's pause: a spin hint for the first [`SPIN_BEFORE_YIELD`] (the clock read every 64
/// polls), then a yield.
struct Wait {
    began: Instant,
    polls: u32,
    yielding: bool,
}

impl Wait {
    /// A wait that spins first, or yields from the start (`spin` false).
    fn new(spin: bool) -> Self {
        Self { began: Instant::now(), polls: 0, yielding: !spin }
    }

    /// Time since the wait began.
    fn waited(&self) -> Duration {
        self.began.elapsed()
    }

    fn pause(&mut self) {
        if self.yielding {
            std::thread::yield_now();
            return;
        }
        self.polls = self.polls.wrapping_add(1);
        if self.polls % 64 == 0 && self.waited() > SPIN_BEFORE_YIELD {
            self.yielding = true;
        }
        std::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_run_of_every_stage_runs_once_on_its_thread() {
        let team = Team::new(3);
        let counts: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        let stages = team.session(|| {
            for _ in 0..1000 {
                team.run(&|t| {
                    assert_eq!(rayon::current_thread_index(), Some(t));
                    counts[t].fetch_add(1, Ordering::Relaxed);
                });
            }
            1000
        });
        assert_eq!(stages, 1000);
        for c in &counts {
            assert_eq!(c.load(Ordering::Relaxed), 1000);
        }
    }

    #[test]
    fn parked_followers_wake_for_the_next_stage() {
        let team = Team::new(2);
        let sum = AtomicUsize::new(0);
        team.session(|| {
            for k in 0..3 {
                // Long enough between stages for the follower to park.
                std::thread::sleep(SPIN_BEFORE_PARK * 5);
                team.run(&|t| {
                    sum.fetch_add(t + k, Ordering::Relaxed);
                });
            }
        });
        // Stage k adds k (thread 0) + 1 + k (thread 1).
        assert_eq!(sum.load(Ordering::Relaxed), 1 + 3 + 5);
    }

    #[test]
    fn a_panicking_run_is_raised_on_the_caller_and_the_team_stays_usable() {
        let team = Team::new(2);
        for bad in [0, 1] {
            let caught = catch_unwind(AssertUnwindSafe(|| {
                team.session(|| {
                    team.run(&|t| assert_ne!(t, bad, "run {t} fails"));
                })
            }));
            assert!(caught.is_err(), "the panic of run {bad} reaches the caller");
            assert!(!team.active());
        }
        let ran = AtomicUsize::new(0);
        team.session(|| {
            team.run(&|_| {
                ran.fetch_add(1, Ordering::Relaxed);
            })
        });
        assert_eq!(ran.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn a_session_within_a_session_runs_in_place() {
        let team = Team::new(2);
        let ran = AtomicUsize::new(0);
        team.session(|| {
            team.session(|| {
                team.run(&|_| {
                    ran.fetch_add(1, Ordering::Relaxed);
                })
            })
        });
        assert_eq!(ran.load(Ordering::Relaxed), 2);
    }
}
