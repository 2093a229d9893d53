//! What a run shows while it works: indicatif bars on a terminal (one per running job and an
//! overall bar), plain lines elsewhere (CI, Slurm logs: indicatif hides itself when stderr is
//! not a terminal) — one line per job event and a periodic summary. Everything goes to stderr.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::cost::JobPlan;
use super::job::{JobEvent, JobOutcome};
use crate::protocol::{Phase, Progress};

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ProgressMode {
    /// Bars on a terminal, lines otherwise.
    #[default]
    Auto,
    Bars,
    Lines,
    /// Nothing (library use, tests).
    Quiet,
}

/// The last thing known about a running job.
struct Running {
    id: String,
    progress: Option<Progress>,
    bar: Option<ProgressBar>,
    /// The job's planned cost, and when this process started it with how much done already.
    plan: JobPlan,
    since: Instant,
    done_at_start: Option<f64>,
}

impl Running {
    /// "how far: x % of the planned particle-steps, ETA …" from the planned cost and the wall
    /// time this process has spent on the job.
    fn how_far(&mut self, p: &Progress) -> String {
        let f = self.plan.fraction_done(p);
        let f0 = *self.done_at_start.get_or_insert(f);
        let elapsed = self.since.elapsed().as_secs_f64();
        let eta = if f > f0 && elapsed > 0.0 {
            format!(", ETA {}", wall_text((1.0 - f) * elapsed / (f - f0)))
        } else {
            String::new()
        };
        format!("{:.0} % of planned particle-steps{eta}", 100.0 * f)
    }
}

/// A duration in s as "42 s", "17 min", "3.2 h".
fn wall_text(s: f64) -> String {
    if s < 90.0 {
        format!("{s:.0} s")
    } else if s < 5400.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// Progress display of one `study run`.
pub struct Ui {
    mode: ProgressMode,
    start: Instant,
    multi: Option<MultiProgress>,
    overall: Option<ProgressBar>,
    running: BTreeMap<usize, Running>,
    total: usize,
    finished: usize,
    failed: usize,
    summary_interval: Duration,
    last_summary: Instant,
}

fn fmt_progress(p: &Progress) -> String {
    match (p.phase, &p.target_name) {
        (Phase::Pouring, _) => {
            format!("pouring t = {:.3} s, {}/{} particles", p.time, p.particles, p.target_particles)
        }
        (phase, Some(target)) => format!("{phase} to {target} t = {:.3} s", p.time),
        (phase, None) => format!("{phase} t = {:.3} s, {} particles", p.time, p.particles),
    }
}

/// Style of a job's bar; the ETA only means something while pouring (the bar counts particles).
fn job_style(with_eta: bool) -> ProgressStyle {
    let template = if with_eta {
        "{prefix:>28} [{bar:30}] {msg} (ETA {eta})"
    } else {
        "{prefix:>28} [{bar:30}] {msg}"
    };
    ProgressStyle::with_template(template).expect("valid template").progress_chars("=> ")
}

impl Ui {
    /// A display for `total` jobs to run.
    pub fn new(mode: ProgressMode, total: usize, summary_interval: Duration) -> Self {
        let mode = match mode {
            ProgressMode::Auto if std::io::stderr().is_terminal() => ProgressMode::Bars,
            ProgressMode::Auto => ProgressMode::Lines,
            m => m,
        };
        let (multi, overall) = if mode == ProgressMode::Bars {
            let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
            let overall = multi.add(ProgressBar::new(total as u64));
            overall.set_style(
                ProgressStyle::with_template(
                    "{prefix:>28} [{bar:30}] {pos}/{len} jobs {msg} ({elapsed}, ETA {eta})",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            overall.set_prefix("study");
            overall.enable_steady_tick(Duration::from_millis(500));
            (Some(multi), Some(overall))
        } else {
            (None, None)
        };
        Ui {
            mode,
            start: Instant::now(),
            multi,
            overall,
            running: BTreeMap::new(),
            total,
            finished: 0,
            failed: 0,
            summary_interval,
            last_summary: Instant::now(),
        }
    }

    /// Prints a line (above the bars, if any).
    pub fn line(&self, text: &str) {
        match (&self.mode, &self.multi) {
            (ProgressMode::Quiet, _) => {}
            (_, Some(multi)) => {
                let _ = multi.println(text);
            }
            _ => eprintln!("[{:>8.1} s] {text}", self.start.elapsed().as_secs_f64()),
        }
    }

    /// A job was taken by a worker.
    pub fn started(&mut self, index: usize, id: &str, plan: JobPlan) {
        let bar = self.multi.as_ref().map(|multi| {
            let bar = multi.insert_before(
                self.overall.as_ref().expect("bars have an overall bar"),
                ProgressBar::new(1),
            );
            bar.set_style(job_style(false));
            bar.set_prefix(id.to_owned());
            bar.set_message("starting");
            bar
        });
        self.running.insert(
            index,
            Running {
                id: id.to_owned(),
                progress: None,
                bar,
                plan,
                since: Instant::now(),
                done_at_start: None,
            },
        );
    }

    /// A running job reported something.
    pub fn event(&mut self, index: usize, event: &JobEvent) {
        let Some(job) = self.running.get_mut(&index) else { return };
        let id = job.id.clone();
        match event {
            JobEvent::Started { reason } => {
                if let Some(bar) = &job.bar {
                    bar.set_message(reason.clone());
                }
                self.line(&format!("{id} started ({reason})"));
            }
            JobEvent::Progress(p) => {
                let phase_changed = job
                    .progress
                    .as_ref()
                    .is_none_or(|old| old.phase != p.phase || old.target_name != p.target_name);
                if let Some(bar) = &job.bar {
                    if phase_changed {
                        bar.set_style(job_style(p.phase == Phase::Pouring));
                    }
                    if p.phase == Phase::Pouring {
                        bar.set_length(u64::from(p.target_particles.max(1)));
                        bar.set_position(p.particles as u64);
                    } else {
                        bar.set_length(1);
                        bar.set_position(1);
                    }
                }
                let how_far = job.how_far(p);
                if let Some(bar) = &job.bar {
                    bar.set_message(format!("{}; {how_far}", fmt_progress(p)));
                }
                job.progress = Some(p.clone());
                if phase_changed && self.multi.is_none() && p.phase != Phase::Done {
                    self.line(&format!("{id} {}; {how_far}", fmt_progress(p)));
                }
            }
            JobEvent::Recorded { name, time } => {
                self.line(&format!("{id} recorded state {name} at t = {time:.4} s"));
            }
            JobEvent::Analyzing => {
                if let Some(bar) = &job.bar {
                    bar.set_message("analysing");
                }
            }
            JobEvent::Warning(text) => self.line(&format!("{id} warning: {text}")),
        }
    }

    /// A job ended.
    pub fn finished(&mut self, index: usize, id: &str, outcome: &JobOutcome) {
        if let Some(job) = self.running.remove(&index) {
            if let Some(bar) = job.bar {
                bar.finish_and_clear();
                if let Some(multi) = &self.multi {
                    multi.remove(&bar);
                }
            }
        }
        self.finished += 1;
        if matches!(outcome, JobOutcome::Failed(_)) {
            self.failed += 1;
        }
        if let Some(overall) = &self.overall {
            overall.inc(1);
            if self.failed > 0 {
                overall.set_message(format!("({} failed)", self.failed));
            }
        }
        self.line(&format!("{id} {}", outcome.describe()));
    }

    /// Called regularly: the periodic summary in line mode.
    pub fn tick(&mut self) {
        if self.mode != ProgressMode::Lines || self.last_summary.elapsed() < self.summary_interval {
            return;
        }
        self.last_summary = Instant::now();
        let mut text = format!(
            "summary: {}/{} jobs finished ({} failed), {} running",
            self.finished,
            self.total,
            self.failed,
            self.running.len()
        );
        for job in self.running.values_mut() {
            let what = match job.progress.clone() {
                Some(p) => format!("{}; {}", fmt_progress(&p), job.how_far(&p)),
                None => "starting".to_owned(),
            };
            text.push_str(&format!("\n    {}: {what}", job.id));
        }
        self.line(&text);
    }

    /// Removes the bars.
    pub fn finish(self) {
        if let Some(overall) = &self.overall {
            overall.finish_and_clear();
        }
        if let Some(multi) = &self.multi {
            let _ = multi.clear();
        }
    }
}
