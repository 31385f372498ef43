//! Whether the measured output still answers the commands: the check that tells a look-alike
//! standing where the target was from the target itself, which the image alone cannot (same
//! colour, mass and shape, and no jump when the target vanishes where the look-alike is).
//!
//! Over the last [`WINDOW`] measured samples the output moved by Δy = y_j − y_{j−W}; the
//! commands that acted over that span (the latency's samples earlier) add up to Σ u T. For the
//! visual servo ẏ = K_p u (the paper's (21)) and K_p = f₀/(f₀+z₀) diag(α) R(ψ) is a scaled
//! rotation (times a reflection for a mirrored image), so ‖Δy‖ / ‖Σ u T‖ is nearly the same
//! whatever ψ, the pre-compensator in use or the handedness — the camera's image gain g,
//! which is learned from the run itself (the median of the last [`GAINS`] windows in which
//! the output moved). The output stops answering when it stays still while the commands
//! should have moved it by at least [`MIN_EXPECTED_PX`]: ‖Δy‖ < [`STILL_FRACTION`] · g ‖Σ u T‖
//! for [`STRIKES`] windows in a row. Windows over a loss, over a command the plant limited
//! (joint-speed limit, damping near a singularity, a joint at its limit, the servo's limits:
//! [`ResponseCheck::limited`]) or before g is known are not judged.
//!
//! It needs nothing of the camera, so it holds for anyone's rig; it says only that the
//! measurement is doubtful — the sensor decides what to do (the tracker searches again and
//! takes only a candidate that moves: [`crate::sim::Sample::unanswered`]).

use nalgebra::DVector;

/// Samples per judged window (0.2 s at 30 fps).
pub const WINDOW: usize = 6;
/// Windows whose gain is remembered (the median is g).
pub const GAINS: usize = 32;
/// Gains learned before any window is judged.
pub const MIN_GAINS: usize = 8;
/// A window teaches the gain only if the output moved at least this much (px): a still output's
/// centroid noise (~0.02 px) is no gain.
pub const MIN_MOTION: f64 = 1.5;
/// A window is judged only if the commands should have moved the output this much (px).
pub const MIN_EXPECTED_PX: f64 = 5.0;
/// An output that moved less than this fraction of what the commands should have moved it by
/// did not answer them.
pub const STILL_FRACTION: f64 = 0.2;
/// Windows in a row that must not answer before the output is doubted.
pub const STRIKES: u32 = 2;

/// One sample's entry: the output if measured, the command sent, and whether the plant limited
/// the command over the interval after it.
#[derive(Debug, Clone)]
struct Entry {
    y: DVector<f64>,
    measured: bool,
    u: DVector<f64>,
    limited: bool,
}

/// The check (see the module docs), stepped once per sample after the command is known.
/// Allocation-free once its ring is full.
#[derive(Debug, Clone)]
pub struct ResponseCheck {
    period: f64,
    /// Samples between a command and the first output it moves (the latency's, at least 1).
    delay: usize,
    ring: Vec<Entry>,
    /// Samples stepped so far.
    n: usize,
    gains: Vec<f64>,
    next_gain: usize,
    sorted: Vec<f64>,
    strikes: u32,
    /// Samples not to judge (after a doubt, until a whole new window is measured).
    quiet: usize,
    sum: DVector<f64>,
    doubts: u64,
}

impl ResponseCheck {
    /// A check for an output and input of dimension `l`, sampled every `period` s, whose
    /// commands act `latency` s after their sample.
    pub fn new(l: usize, period: f64, latency: f64) -> Self {
        let delay = if period > 0.0 && latency.is_finite() { (latency / period).round().max(0.0) as usize } else { 0 };
        // A command at sample k acts over [t_k + L, t_{k+1} + L): it shows in y from k + d + 1.
        let delay = delay.min(64) + 1;
        let len = WINDOW + delay + 1;
        let entry = Entry { y: DVector::zeros(l), measured: false, u: DVector::zeros(l), limited: false };
        ResponseCheck {
            period,
            delay,
            ring: vec![entry; len],
            n: 0,
            gains: Vec::with_capacity(GAINS),
            next_gain: 0,
            sorted: Vec::with_capacity(GAINS),
            strikes: 0,
            quiet: 0,
            sum: DVector::zeros(l),
            doubts: 0,
        }
    }

    /// The camera's image gain learned so far (output units per input unit·s), if known.
    pub fn gain(&self) -> Option<f64> {
        (self.gains.len() >= MIN_GAINS).then(|| median(&self.gains, &mut self.sorted.clone()))
    }

    /// How many times the output was doubted.
    pub fn doubts(&self) -> u64 {
        self.doubts
    }

    /// Record sample n's output `y` (None: not measured, or not trusted) and command `u`, and
    /// say whether the output has stopped answering the commands (true once per doubt).
    pub fn step(&mut self, y: Option<&[f64]>, u: &DVector<f64>) -> bool {
        let len = self.ring.len();
        let e = &mut self.ring[self.n % len];
        // (The vectors are reused: a loss allocates nothing.)
        e.measured = y.is_some();
        if let Some(y) = y {
            if e.y.len() == y.len() {
                e.y.as_mut_slice().copy_from_slice(y);
            } else {
                e.y = DVector::from_row_slice(y);
            }
        }
        if e.u.len() == u.len() {
            e.u.copy_from(u);
        } else {
            e.u = u.clone();
        }
        e.limited = false;
        let j = self.n;
        self.n += 1;
        if y.is_none() {
            self.strikes = 0;
            return false;
        }
        if j < WINDOW + self.delay {
            return false;
        }
        // Every output of the window measured (a loss between could hide a jump), no command
        // acting over it limited by the plant.
        let at = |k: usize| &self.ring[k % len];
        if (j - WINDOW..=j).any(|k| !at(k).measured) {
            self.strikes = 0;
            return false;
        }
        // Commands acting over (t_{j−W}, t_j]: those of samples j − W − d + 1 ..= j − d.
        let first = j + 1 - WINDOW - self.delay;
        if (first..first + WINDOW).any(|k| at(k).limited) {
            self.strikes = 0;
            return false;
        }
        self.sum.fill(0.0);
        for k in first..first + WINDOW {
            self.sum += &at(k).u;
        }
        let commanded = self.sum.norm() * self.period;
        let (a, b) = (&at(j - WINDOW).y, &at(j).y);
        let moved = a.iter().zip(b.iter()).map(|(p, q)| (q - p) * (q - p)).sum::<f64>().sqrt();
        if moved >= MIN_MOTION && commanded > 0.0 {
            let r = moved / commanded;
            if self.gains.len() < GAINS {
                self.gains.push(r);
            } else {
                self.gains[self.next_gain] = r;
                self.next_gain = (self.next_gain + 1) % GAINS;
            }
        }
        if self.quiet > 0 {
            self.quiet -= 1;
            return false;
        }
        if self.gains.len() < MIN_GAINS {
            return false;
        }
        let g = median(&self.gains, &mut self.sorted);
        let expected = g * commanded;
        if expected >= MIN_EXPECTED_PX && moved < STILL_FRACTION * expected {
            self.strikes += 1;
        } else {
            self.strikes = 0;
        }
        if self.strikes >= STRIKES {
            self.strikes = 0;
            self.quiet = WINDOW;
            self.doubts += 1;
            return true;
        }
        false
    }

    /// The plant limited the last stepped sample's command over the interval after it (so the
    /// output could not answer it in full): the windows it acts in are not judged.
    pub fn limited(&mut self) {
        if self.n > 0 {
            let len = self.ring.len();
            self.ring[(self.n - 1) % len].limited = true;
        }
    }
}

/// The median of `xs` (sorted into `scratch`, whose room is reused).
fn median(xs: &[f64], scratch: &mut Vec<f64>) -> f64 {
    scratch.clear();
    scratch.extend_from_slice(xs);
    scratch.sort_by(f64::total_cmp);
    let n = scratch.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        scratch[n / 2]
    } else {
        0.5 * (scratch[n / 2 - 1] + scratch[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// y = K ∫ u (K a scaled rotation, maybe mirrored) with the commands `d` samples late, u a
    /// chattering unit vector around a drift, like the paper's controller.
    fn answering(seed: u64, scale: f64, psi: f64, mirror: bool, latency: usize) -> u64 {
        let mut rng = Rng::new(seed, 7);
        let period = 1.0 / 30.0;
        let mut check = ResponseCheck::new(2, period, latency as f64 * period);
        let (c, s) = (psi.cos(), psi.sin());
        let m = if mirror { -1.0 } else { 1.0 };
        let mut y = [320.0, 240.0];
        let mut queue: Vec<DVector<f64>> = vec![DVector::zeros(2); latency];
        for n in 0..3000 {
            let drift = (n as f64 * 0.01).sin() * 40.0;
            let a = rng.uniform() * std::f64::consts::TAU;
            let u = DVector::from_vec(vec![drift + 80.0 * a.cos(), 30.0 + 80.0 * a.sin()]);
            let noisy = [y[0] + 0.03 * rng.gaussian(), y[1] + 0.03 * rng.gaussian()];
            assert!(!check.step(Some(&noisy), &u), "doubted an answering output at sample {n}");
            queue.push(u);
            let v = queue.remove(0);
            y[0] += scale * period * (c * v[0] - s * v[1]);
            y[1] += scale * period * m * (s * v[0] + c * v[1]);
        }
        check.doubts()
    }

    #[test]
    fn an_output_that_answers_is_never_doubted() {
        for seed in 0..6 {
            for (k, psi) in [-2.9, -1.2, 0.0, 0.7, 2.2, 3.1].into_iter().enumerate() {
                let scale = [0.3, 0.7, 1.5][k % 3];
                assert_eq!(answering(seed, scale, psi, k % 2 == 1, (seed % 3) as usize), 0);
            }
        }
    }

    #[test]
    fn an_output_that_stops_while_commanded_is_doubted_within_a_window() {
        let period = 1.0 / 30.0;
        for (seed, scale) in [(1, 0.4), (2, 0.7), (3, 1.2)] {
            let mut rng = Rng::new(seed, 3);
            let mut check = ResponseCheck::new(2, period, period);
            let mut y = [300.0, 200.0];
            let mut doubted_at = None;
            for n in 0..400 {
                let u = DVector::from_vec(vec![60.0 + 20.0 * rng.gaussian(), -40.0 + 20.0 * rng.gaussian()]);
                if check.step(Some(&y), &u) {
                    doubted_at.get_or_insert(n);
                }
                // From sample 200 the measured output stands still (a look-alike where the
                // target vanished).
                if n < 200 {
                    y[0] += scale * period * u[0];
                    y[1] += scale * period * u[1];
                }
            }
            let at = doubted_at.expect("never doubted");
            assert!((200..200 + WINDOW + 2 + STRIKES as usize + 1).contains(&at), "doubted at {at}");
        }
    }

    #[test]
    fn a_limited_plant_or_a_small_command_is_not_judged() {
        let period = 1.0 / 30.0;
        let mut check = ResponseCheck::new(2, period, period);
        let mut y = [300.0, 200.0];
        for n in 0..600 {
            // Large commands, then from 200 a blocked arm (limited), from 400 commands too small.
            let speed = if n < 400 { 80.0 } else { 3.0 };
            let u = DVector::from_vec(vec![speed, speed]);
            assert!(!check.step(Some(&y), &u), "doubted at {n}");
            if n < 200 {
                y[0] += 0.7 * period * u[0];
                y[1] += 0.7 * period * u[1];
            } else if n < 400 {
                check.limited();
            }
        }
        assert!(check.gain().is_some_and(|g| (g - 0.7).abs() < 0.01), "gain {:?}", check.gain());
    }
}
