//! When samples are taken and when commands act: the sample rate, the latency and its jitter,
//! frame-time jitter, and the commands on their way to the plant ([`CommandQueue`]).

use std::collections::VecDeque;

use nalgebra::DVector;

use crate::rng::Rng;
use crate::servo::LossPolicy;

/// When samples are taken and commands act.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Sample (frame) rate, 1/s.
    pub fps: f64,
    /// Command latency L, s: the command computed from sample n acts from t_n + L.
    pub latency: f64,
    /// Fixed integration step between command changes, s (at most 1/fps).
    pub inner_step: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// Commands acting late by a random amount (None: always exactly L).
    pub jitter: Option<LatencyJitter>,
    /// Frames taken at uneven times (None: exactly n/fps).
    pub frame_jitter: Option<FrameJitter>,
    /// What the loop does while the target is lost.
    pub loss: LossPolicy,
}

/// Frame-time jitter: sample n, nominally at nT in [t0, t1), is taken at nT + δ, δ Gaussian of
/// σ cut to ±0.45 T (so samples keep their order), drawn from (seed, n).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameJitter {
    /// σ of δ, s.
    pub sigma: f64,
    /// Start, s.
    pub t0: f64,
    /// End, s.
    pub t1: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl FrameJitter {
    /// The time of sample `n` at period `period`, s.
    pub fn time(&self, n: u64, period: f64) -> f64 {
        let t = n as f64 * period;
        if t < self.t0 || t >= self.t1 || self.sigma <= 0.0 || n == 0 {
            return t;
        }
        let d = Rng::new(self.seed ^ crate::rng::mix(n), 0xf7a3).gaussian() * self.sigma;
        t + d.clamp(-0.45 * period, 0.45 * period)
    }
}

/// Extra command latency: a command computed at a sample t in [t0, t1) acts |δ| later, δ
/// Gaussian of σ, drawn from (seed, sample) so any driver draws the same. A command never acts
/// before the one computed before it (commands keep their order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyJitter {
    /// σ of δ, s.
    pub sigma: f64,
    /// Start, s.
    pub t0: f64,
    /// End, s.
    pub t1: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl LatencyJitter {
    /// The extra delay of the command computed at sample `n` (time t), s.
    pub fn delay(&self, n: u64, t: f64) -> f64 {
        if t < self.t0 || t >= self.t1 || self.sigma <= 0.0 {
            return 0.0;
        }
        (Rng::new(self.seed ^ crate::rng::mix(n), 0x1a7e).gaussian() * self.sigma).abs()
    }
}

impl Timing {
    /// The sample period T = 1/fps, s.
    pub fn period(&self) -> f64 {
        1.0 / self.fps
    }

    /// Samples at t = 0, T, … ≤ duration.
    pub fn frames(&self) -> u64 {
        (self.duration * self.fps + 1e-9).floor() as u64 + 1
    }

    /// When sample `n` is taken: n T, or with frame jitter its jittered time.
    pub fn sample_time(&self, n: u64) -> f64 {
        match self.frame_jitter {
            Some(j) => j.time(n, self.period()),
            None => n as f64 * self.period(),
        }
    }

    /// Where the period from sample `n` at `t` (its [`Timing::sample_time`]) ends: t + T
    /// exactly without frame jitter, else the next sample's jittered time.
    pub fn period_end(&self, n: u64, t: f64) -> f64 {
        match self.frame_jitter {
            Some(_) => self.sample_time(n + 1),
            None => t + self.period(),
        }
    }
}

/// The commands on their way to the plant: each acts from its activation time (the sample's
/// time + the latency L, + a jitter's delay, never before the one queued before it) until the
/// next one does. The latency's bookkeeping of [`super::ClosedLoop`] and of [`crate::rig::run_rig`]:
/// the same pieces of constant command for a plant integrated here and for a rig's own.
#[derive(Debug, Clone)]
pub struct CommandQueue {
    pending: VecDeque<(f64, DVector<f64>)>,
    u_now: DVector<f64>,
}

impl CommandQueue {
    /// No command yet: u = 0 (of dimension l) until the first acts.
    pub fn new(l: usize) -> Self {
        CommandQueue { pending: VecDeque::new(), u_now: DVector::zeros(l) }
    }

    /// Queue `u`, computed at sample `n` (time `t0`), to act after `timing`'s latency.
    pub fn push(&mut self, timing: &Timing, n: u64, t0: f64, u: DVector<f64>) {
        let ta = self.activation(timing, n, t0);
        self.push_at(ta, u);
    }

    /// When a command computed at sample `n` (time `t0`) would act: after the latency (and its
    /// jitter), never before the command queued before it.
    pub fn activation(&self, timing: &Timing, n: u64, t0: f64) -> f64 {
        let jitter = timing.jitter.map_or(0.0, |j| j.delay(n, t0));
        self.pending.back().map_or(t0 + timing.latency + jitter, |(tb, _)| tb.max(t0 + timing.latency + jitter))
    }

    /// Queue `u` to act from `ta` (from [`CommandQueue::activation`]).
    pub fn push_at(&mut self, ta: f64, u: DVector<f64>) {
        self.pending.push_back((ta, u));
    }

    /// The command acting now.
    pub fn acting(&self) -> &DVector<f64> {
        &self.u_now
    }

    /// Hand each piece of [t0, t1) over which one command acts to `f(start, end, u)`, in order,
    /// taking in the commands that activate on the way.
    pub fn pieces<E>(
        &mut self,
        t0: f64,
        t1: f64,
        mut f: impl FnMut(f64, f64, &DVector<f64>) -> Result<(), E>,
    ) -> Result<(), E> {
        const EPS: f64 = 1e-12;
        let mut t = t0;
        while t < t1 - EPS {
            while self.pending.front().is_some_and(|(ta, _)| *ta <= t + EPS) {
                if let Some((_, u)) = self.pending.pop_front() {
                    self.u_now = u;
                }
            }
            let seg_end = self.pending.front().map_or(t1, |(ta, _)| ta.min(t1));
            f(t, seg_end, &self.u_now)?;
            t = seg_end;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Jittered frame times keep their order and stay within ±0.45 T of n T; σ = 0 is n T.
    #[test]
    fn frame_jitter_keeps_frames_in_order() {
        let j = FrameJitter { sigma: 0.02, t0: 0.0, t1: f64::INFINITY, seed: 5 };
        let period = 1.0 / 30.0;
        let mut last = -1.0;
        let mut moved = 0;
        for n in 0..3000u64 {
            let t = j.time(n, period);
            assert!(t > last && (t - n as f64 * period).abs() <= 0.45 * period + 1e-15, "n = {n}: {t}");
            moved += (t != n as f64 * period) as u32;
            last = t;
        }
        assert!(moved > 2900);
        assert_eq!(FrameJitter { sigma: 0.0, ..j }.time(7, period), 7.0 * period);
    }
}
