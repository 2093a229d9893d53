//! A pool of worker threads with cooperative stopping.
//!
//! Each worker is a dedicated, named `std` thread that takes the next task and runs it to the
//! end (a long simulation never sits on an async runtime's blocking pool). The calling thread
//! observes: it receives every event of every task in arrival order, plus a tick when nothing
//! happened for a while, and is the only thread that prints. Once the stop flag is set, workers
//! take no new task; the running ones are expected to watch the same flag and return early.
//! Results come back indexed like the tasks, never in completion order; a panicking task is
//! caught and reported as such, and does not disturb the others.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::job::panic_message;

/// How a task ended.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskResult<R> {
    /// Not started: the stop flag was set first.
    NotStarted,
    /// The task panicked; the panic message.
    Panicked(String),
    /// The task's result.
    Finished(R),
}

/// What the observer sees.
#[derive(Debug)]
pub enum PoolEvent<'a, E, R> {
    /// Task `i` was taken by a worker.
    Started(usize),
    /// Task `i` reported something.
    Event(usize, E),
    /// Task `i` ended.
    Finished(usize, &'a TaskResult<R>),
    /// Time passed (at least every `tick`).
    Tick,
}

enum Message<E, R> {
    Started(usize),
    Event(usize, E),
    Finished(usize, TaskResult<R>),
}

/// Size of a worker thread's stack: deep enough for any job, small next to a job's heap.
const WORKER_STACK: usize = 16 << 20;

/// Runs `work(i, &tasks[i], report)` for every task on `workers` threads (at most one per task)
/// and calls `observe` on the calling thread for every event, and with [`PoolEvent::Tick`] at
/// least every `tick`. Returns the results in task order.
pub fn run_pool<T, E, R, W, O>(
    tasks: &[T],
    workers: usize,
    stop: &AtomicBool,
    tick: Duration,
    work: W,
    mut observe: O,
) -> Vec<TaskResult<R>>
where
    T: Sync,
    E: Send,
    R: Send,
    W: Fn(usize, &T, &dyn Fn(E)) -> R + Sync,
    O: FnMut(PoolEvent<'_, E, R>),
{
    let mut results: Vec<TaskResult<R>> = tasks.iter().map(|_| TaskResult::NotStarted).collect();
    if tasks.is_empty() {
        return results;
    }
    let next = AtomicUsize::new(0);
    let workers = workers.clamp(1, tasks.len());
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::channel::<Message<E, R>>();
        for w in 0..workers {
            let tx = tx.clone();
            let (next, work) = (&next, &work);
            std::thread::Builder::new()
                .name(format!("study-worker-{w}"))
                .stack_size(WORKER_STACK)
                .spawn_scoped(scope, move || loop {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= tasks.len() {
                        break;
                    }
                    // A closed channel only means the observer is gone; keep going quietly.
                    let _ = tx.send(Message::Started(i));
                    let report = |e: E| {
                        let _ = tx.send(Message::Event(i, e));
                    };
                    let result =
                        match catch_unwind(AssertUnwindSafe(|| work(i, &tasks[i], &report))) {
                            Ok(r) => TaskResult::Finished(r),
                            Err(payload) => TaskResult::Panicked(panic_message(payload.as_ref())),
                        };
                    let _ = tx.send(Message::Finished(i, result));
                })
                .expect("spawning a worker thread");
        }
        drop(tx);
        let mut last_tick = Instant::now();
        loop {
            let wait = tick.saturating_sub(last_tick.elapsed());
            match rx.recv_timeout(wait) {
                Ok(Message::Started(i)) => observe(PoolEvent::Started(i)),
                Ok(Message::Event(i, e)) => observe(PoolEvent::Event(i, e)),
                Ok(Message::Finished(i, r)) => {
                    results[i] = r;
                    observe(PoolEvent::Finished(i, &results[i]));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if last_tick.elapsed() >= tick {
                observe(PoolEvent::Tick);
                last_tick = Instant::now();
            }
        }
    });
    results
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pool_orders_results_and_survives_panics() {
        let tasks: Vec<u64> = (0..20).collect();
        let stop = AtomicBool::new(false);
        let mut events = 0;
        let results = run_pool(
            &tasks,
            3,
            &stop,
            Duration::from_millis(10),
            |i, t, report: &dyn Fn(u64)| {
                report(*t);
                std::thread::sleep(Duration::from_millis((20 - i as u64) % 7));
                assert!(*t != 13, "unlucky");
                t * 2
            },
            |e| {
                if let PoolEvent::Event(i, t) = e {
                    assert_eq!(i as u64, t);
                    events += 1;
                }
            },
        );
        assert_eq!(events, 20);
        for (i, r) in results.iter().enumerate() {
            if i == 13 {
                assert!(matches!(r, TaskResult::Panicked(m) if m.contains("unlucky")));
            } else {
                assert_eq!(*r, TaskResult::Finished(2 * i as u64));
            }
        }
    }

    #[test]
    fn pool_stop_flag_leaves_tasks_unstarted() {
        let tasks: Vec<u32> = (0..10).collect();
        let stop = AtomicBool::new(false);
        let results = run_pool(
            &tasks,
            1,
            &stop,
            Duration::from_millis(10),
            |i, _, _: &dyn Fn(())| {
                if i == 2 {
                    stop.store(true, Ordering::SeqCst);
                }
                i
            },
            |_| {},
        );
        assert_eq!(results[2], TaskResult::Finished(2));
        assert!(results[3..].iter().all(|r| *r == TaskResult::NotStarted));
    }
}
