//! The threads of one simulation, kept awake between the stages of a loop of steps.
//!
//! A step hands out three stages (predictor, narrow phase, corrector), each cut into one run
//! per thread. Handed out through rayon, a thread that finished its run soon falls asleep, and
//! on a virtual machine a sleeping virtual CPU can take tens of µs to wake (seen: 50-60 µs per
//! stage on a busy host, against 1-3 µs awake). A [`Team`] occupies its pool's threads for
//! the whole of [`Team::session`]: thread 0 drives (runs the caller's closure), the others
//! spin on a gate word and join each stage as soon as it is published. A follower that sees
//! no stage for [`SPIN_BEFORE_PARK`] parks, so a driver busy elsewhere (writing a checkpoint)
//! does not keep a core spinning.
//!
//! The driver does not wait for a follower that has not come: once its own call of the stage
//! returns it closes the stage, and a follower that comes later (its virtual CPU taken away by
//! the host, seen for 0.3-1 ms at a time in 8-15 % of the stages on a busy host) skips it.
//! A stage must therefore let any of its callers finish the work; `runs::for_each_run` does
//! (each caller runs its own run, then any run that nobody has begun).

use std::any::Any;
use std::cell::UnsafeCell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::thread::Thread;
use std::time::{Duration, Instant};

use crossbeam_utils::CachePadded;

/// How long a waiting thread spins before it yields its core between polls: with more
/// threads than cores (several jobs at once), the thread it waits for may need that core.
const SPIN_BEFORE_YIELD: Duration = Duration::from_micros(10);

/// How long a follower waits (spinning, then yielding) for the next stage before it parks.
const SPIN_BEFORE_PARK: Duration = Duration::from_micros(200);

/// One stage: called with the index of each thread that takes part.
type Stage<'a> = &'a (dyn Fn(usize) + Sync);

/// The gate word: the stage's generation above [`GENERATION`], whether followers may still
/// join it ([`OPEN`]), and how many are inside it (the low bits).
const OPEN: u64 = 1 << 16;
const INSIDE: u64 = OPEN - 1;
const GENERATION: u64 = OPEN << 1;

fn generation_of(gate: u64) -> u64 {
    gate / GENERATION
}

/// A pool whose threads run the stages of [`Team::session`] without going back to sleep.
pub struct Team {
    pool: rayon::ThreadPool,
    /// Generation, open flag and followers inside of the current stage (see [`OPEN`]).
    gate: CachePadded<AtomicU64>,
    /// The published stage; `None` tells the followers to leave the session. Written by the
    /// driver only while no follower can read it (the last stage closed with none inside).
    stage: UnsafeCell<Option<Stage<'static>>>,
    /// Per follower: parked (or about to park) waiting for a generation.
    parked: Vec<CachePadded<AtomicBool>>,
    /// Per follower: its thread, to unpark it.
    threads: Mutex<Vec<Option<Thread>>>,
    /// Whether a session is running (its driver calls [`Team::run`]).
    active: AtomicBool,
    /// The first panic of a follower's call, re-raised on the driver.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    /// Whether waiting threads spin: not when the team has more threads than the machine has
    /// cores (then the thread waited for may need the waiting one's core; measured with 4
    /// threads on 2 cores, spinning cost 4-18 %).
    spin: bool,
    /// Tests: followers that do not join stages while set (a descheduled thread, on demand).
    #[cfg(test)]
    held: AtomicBool,
}

// SAFETY: `stage` is written only by the driver while no follower can read it (see `run`),
// and read by followers only while counted inside an open generation; every other field is
// Sync.
unsafe impl Sync for Team {}

impl Team {
    /// A team of `threads` (≥ 2) threads.
    pub fn new(threads: usize) -> Self {
        assert!(threads >= 2, "a team has two or more threads");
        assert!((threads as u64) < INSIDE, "too many threads for the gate word");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
        Self {
            pool: pool.expect("thread pool"),
            gate: CachePadded::new(AtomicU64::new(0)),
            stage: UnsafeCell::new(None),
            parked: (0..threads).map(|_| CachePadded::new(AtomicBool::new(false))).collect(),
            threads: Mutex::new(vec![None; threads]),
            active: AtomicBool::new(false),
            panic: Mutex::new(None),
            spin: std::thread::available_parallelism().is_ok_and(|cores| threads <= cores.get()),
            #[cfg(test)]
            held: AtomicBool::new(false),
        }
    }

    /// Tests: while `on`, the followers do not join stages, as if the host had taken their
    /// virtual CPUs away.
    #[cfg(test)]
    pub(crate) fn hold_followers(&self, on: bool) {
        self.held.store(on, Ordering::SeqCst);
    }

    pub fn threads(&self) -> usize {
        self.parked.len()
    }

    /// Whether a session is running, so that [`Team::run`] may be called (by its driver).
    pub fn active(&self) -> bool {
        self.active.load(Ordering::Relaxed)
    }

    /// Runs `f` on thread 0 of the pool while the other threads wait for [`Team::run`]'s
    /// stages; returns `f`'s result (a panic in `f` or in a stage is re-raised here). Called
    /// from within a session (by its driver), runs `f` in place.
    pub fn session<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        if self.active() {
            return f();
        }
        *self.panic.lock().expect("not poisoned") = None;
        let start = generation_of(self.gate.load(Ordering::SeqCst));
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
                    // Left open: every follower joins it and leaves the session.
                    self.0.publish(None);
                }
            }
            let _stop = Stop(self);
            let f = f.lock().expect("not poisoned").take().expect("one driver");
            Some(f())
        });
        results.swap_remove(0).expect("thread 0 drives")
    }

    /// Calls `stage(0)` here and `stage(t)` on each follower t that comes for it before that
    /// call has returned (followers come within 1-3 µs unless the host has taken their virtual
    /// CPU away); returns when every call has returned. `stage` must let any of its callers
    /// finish its work. Only the driver of a running session may call it.
    pub fn run(&self, stage: &(dyn Fn(usize) + Sync)) {
        assert!(self.active(), "Team::run outside a session");
        // SAFETY: followers call the stage only while counted inside its open generation, and
        // this function does not return before it has closed the generation and seen none
        // inside (a panic of `stage(0)` is caught and re-raised after), so the borrow outlives
        // every use.
        let stage: Stage<'static> = unsafe { std::mem::transmute(stage) };
        self.publish(Some(stage));
        let mine = catch_unwind(AssertUnwindSafe(|| stage(0)));
        // Close the stage; a follower inside finishes its call first.
        let mut gate = self.gate.fetch_and(!OPEN, Ordering::AcqRel);
        let mut wait = Wait::new(self.spin);
        while gate & INSIDE != 0 {
            wait.pause();
            gate = self.gate.load(Ordering::Acquire);
        }
        if let Err(p) = mine {
            resume_unwind(p);
        }
        let theirs = self.panic.lock().expect("not poisoned").take();
        if let Some(p) = theirs {
            resume_unwind(p);
        }
    }

    /// Publishes `stage` as a new open generation (the last one is closed with no follower
    /// inside, or it is the session's first) and wakes the parked followers.
    fn publish(&self, stage: Option<Stage<'static>>) {
        // SAFETY: no follower reads `stage` now: none is inside the last generation, which is
        // closed, and none can join the next before the store below.
        unsafe { *self.stage.get() = stage };
        let next = generation_of(self.gate.load(Ordering::Relaxed)) + 1;
        self.gate.store((next * GENERATION) | OPEN, Ordering::SeqCst);
        let threads = self.threads.lock().expect("not poisoned");
        for (t, parked) in self.parked.iter().enumerate().skip(1) {
            if parked.load(Ordering::SeqCst) {
                if let Some(thread) = &threads[t] {
                    thread.unpark();
                }
            }
        }
    }

    /// Follower t's loop: join each published stage it is in time for, until told to stop.
    fn follow(&self, t: usize, mut seen: u64) {
        self.threads.lock().expect("not poisoned")[t] = Some(std::thread::current());
        loop {
            seen = self.wait_for_generation(t, seen);
            if !self.enter(seen) {
                continue;
            }
            // SAFETY: the driver wrote the stage before opening this generation (SeqCst), and
            // will not write it again before this follower has left it.
            let stage = unsafe { *self.stage.get() };
            if let Some(stage) = stage {
                if let Err(p) = catch_unwind(AssertUnwindSafe(|| stage(t))) {
                    self.panic.lock().expect("not poisoned").get_or_insert(p);
                }
            }
            self.gate.fetch_sub(1, Ordering::Release);
            if stage.is_none() {
                return;
            }
        }
    }

    /// Counts this follower inside `generation` if it is still the open one.
    fn enter(&self, generation: u64) -> bool {
        let mut gate = self.gate.load(Ordering::Acquire);
        loop {
            if generation_of(gate) != generation || gate & OPEN == 0 {
                return false;
            }
            match self.gate.compare_exchange_weak(
                gate,
                gate + 1,
                Ordering::AcqRel,
                Ordering::Acquire,
            ) {
                Ok(_) => return true,
                Err(now) => gate = now,
            }
        }
    }

    /// The generation a waiting follower may join: the gate's (or none while a test holds
    /// the followers back).
    fn published(&self) -> Option<u64> {
        #[cfg(test)]
        if self.held.load(Ordering::SeqCst) && self.active() {
            return None;
        }
        Some(generation_of(self.gate.load(Ordering::SeqCst)))
    }

    /// Spins, then parks, until the generation moves past `seen`; returns the new one.
    fn wait_for_generation(&self, t: usize, seen: u64) -> u64 {
        let mut wait = Wait::new(self.spin);
        loop {
            if let Some(now) = self.published().filter(|&g| g != seen) {
                return now;
            }
            if self.spin && wait.waited() < SPIN_BEFORE_PARK {
                wait.pause();
                continue;
            }
            // Announce the park, then look again: a driver that opened a generation before
            // seeing the flag is seen here; one that opens it after sees the flag and unparks
            // (an unpark before the park makes the park return at once).
            self.parked[t].store(true, Ordering::SeqCst);
            while self.published().is_none_or(|g| g == seen) {
                // A held follower is released without an unpark.
                #[cfg(test)]
                std::thread::park_timeout(Duration::from_millis(1));
                #[cfg(not(test))]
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
    use std::sync::atomic::AtomicUsize;

    /// Runs a stage whose driver call, after `f(0)`, waits (up to 10 s) until every follower
    /// has joined: a stage that every thread takes part in.
    fn all_join(team: &Team, f: impl Fn(usize) + Sync) {
        let joined = AtomicUsize::new(0);
        team.run(&|t| {
            joined.fetch_add(1, Ordering::SeqCst);
            f(t);
            if t == 0 {
                let start = Instant::now();
                while joined.load(Ordering::SeqCst) < team.threads() {
                    assert!(start.elapsed() < Duration::from_secs(10), "a follower never came");
                    std::thread::yield_now();
                }
            }
        });
    }

    #[test]
    fn each_thread_calls_a_stage_at_most_once_with_its_own_index_and_the_driver_always() {
        let team = Team::new(3);
        let counts: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        let stages = team.session(|| {
            for _ in 0..1000 {
                let once: Vec<AtomicBool> = (0..3).map(|_| AtomicBool::new(false)).collect();
                team.run(&|t| {
                    assert_eq!(rayon::current_thread_index(), Some(t));
                    assert!(!once[t].swap(true, Ordering::Relaxed), "thread {t} called twice");
                    counts[t].fetch_add(1, Ordering::Relaxed);
                });
            }
            for _ in 0..10 {
                all_join(&team, |t| {
                    counts[t].fetch_add(1, Ordering::Relaxed);
                });
            }
            1000
        });
        assert_eq!(stages, 1000);
        assert_eq!(counts[0].load(Ordering::Relaxed), 1010);
        for c in &counts[1..] {
            let c = c.load(Ordering::Relaxed);
            assert!((10..=1010).contains(&c), "{c} calls");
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
                all_join(&team, |t| {
                    sum.fetch_add(t + k, Ordering::Relaxed);
                });
            }
        });
        // Stage k adds k (thread 0) + 1 + k (thread 1).
        assert_eq!(sum.load(Ordering::Relaxed), 1 + 3 + 5);
    }

    #[test]
    fn a_follower_that_does_not_come_is_not_waited_for_and_misses_only_the_closed_stages() {
        // A follower whose virtual CPU the host has taken away: the driver's calls finish the
        // stages without it, and when it is back it joins only the stages still open.
        let team = Team::new(2);
        let calls = Mutex::new(Vec::new());
        team.session(|| {
            team.hold_followers(true);
            for k in 0..100 {
                team.run(&|t| calls.lock().unwrap().push((k, t)));
            }
            team.hold_followers(false);
            all_join(&team, |t| calls.lock().unwrap().push((100, t)));
        });
        let mut calls = calls.into_inner().unwrap();
        calls.sort();
        let mut expected: Vec<(usize, usize)> = (0..100).map(|k| (k, 0)).collect();
        expected.extend([(100, 0), (100, 1)]);
        assert_eq!(calls, expected);
    }

    #[test]
    fn a_panicking_call_is_raised_on_the_caller_and_the_team_stays_usable() {
        let team = Team::new(2);
        for bad in [0, 1] {
            let caught = catch_unwind(AssertUnwindSafe(|| {
                team.session(|| {
                    all_join(&team, |t| assert_ne!(t, bad, "call {t} fails"));
                })
            }));
            assert!(caught.is_err(), "the panic of call {bad} reaches the caller");
            assert!(!team.active());
        }
        let ran = AtomicUsize::new(0);
        team.session(|| {
            all_join(&team, |_| {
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
                all_join(&team, |_| {
                    ran.fetch_add(1, Ordering::Relaxed);
                })
            })
        });
        assert_eq!(ran.load(Ordering::Relaxed), 2);
    }
}
