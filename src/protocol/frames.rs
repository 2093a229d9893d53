//! History frames: light snapshots a job hands to its sink every `output.frames_every`
//! simulated seconds while it pours, settles, ramps and relaxes.
//!
//! A frame is identified by its [`FramePosition`]: the segment of the job (0 = pouring and
//! settling to `pre`, t + 1 = ramping and relaxing to relaxation target t, which restarts from
//! the pre state, so time and steps go back) and the step within it. Positions order frames
//! the way the job takes them. A frame is taken between steps, after the checkpoint hook of
//! that step: a job resumed from a checkpoint at position P takes every frame from P on again,
//! so a sink that keeps what it stored before P and drops the rest neither loses nor
//! duplicates a frame.

use super::job::Phase;
use crate::model::particles::Particles;

/// Where a frame lies in the job: ordered as the job takes frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FramePosition {
    /// 0 for pouring and settling, t + 1 for relaxation target t.
    pub segment: u32,
    /// Steps of the simulation at the frame (since the job began; a relaxation segment starts
    /// at the pre state's step count).
    pub step: u64,
}

impl FramePosition {
    /// The position after every frame of a job (a finished job resumes here).
    pub const END: FramePosition = FramePosition { segment: u32::MAX, step: 0 };
}

/// One history frame, borrowed from the running simulation.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub position: FramePosition,
    /// The state this segment leads to: "pre", or the relaxation target's name.
    pub state: &'a str,
    pub phase: Phase,
    /// Simulated time, s.
    pub time: f64,
    /// Gravity magnitude, m/s² (acting along −y).
    pub gravity: f64,
    /// Every particle (floor included): ids, body-frame corners and Gear derivatives.
    pub particles: &'a Particles,
    /// The step the Gear derivatives are scaled with, s (velocity = `gear[1]` / `gear_dt`).
    pub gear_dt: f64,
}
