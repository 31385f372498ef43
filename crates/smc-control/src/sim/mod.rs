//! The closed loop, one iteration per sample (camera frame): the plant is observed → the
//! [`Sensor`] measures → the [`Controller`] computes u → the plant is integrated to the next
//! sample. Samples are at t_n = n/fps; the command computed from sample n acts from t_n + L
//! until the next command acts; between command changes the plant is integrated with the
//! fixed-step [`Rk4`] at the inner step. One loop for every plant: the visual servo is the
//! [`VisualServo`](crate::plant::VisualServo) plant with a sensor (ideal here, rendered in
//! smc-servo), the normal-form plants the same with the ideal sensor. Deterministic for a seed.
//!
//! Memory does not grow with the duration: the loop keeps the pending commands (at most
//! L·fps + 1), the switches, and the last 10 s of |e| for the residual ([`TailWindow`]).
//!
//! By job: `timing` (when samples are taken, the jitters, the commands on their way to the
//! plant), `record` (what each sample leaves: the records for observers, the run's result, its
//! residuals, chattering and health), and here the sensor interface and the loop itself
//! (`ClosedLoop`, `Stepper`, `run`).

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::DVector;

use crate::Error;
use crate::control::Controller;
use crate::integrate::Rk4;
use crate::plant::{Flags, Observation, Plant, kinematic_rates};
use crate::rng::Rng;
pub use crate::servo::{LossPolicy, Measurement, Servo, ServoStatus, ServoStep, TrackStatus};

mod record;
mod timing;

pub use record::*;
pub use timing::*;

/// The world at one sample, as the sensor may look at it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// Sample (frame) index.
    pub frame: u64,
    /// The plant's state (for the visual servo: θ).
    pub state: DVector<f64>,
    /// The true output and what else the plant shows (the camera's view).
    pub truth: Observation,
    /// The servo found at the previous sample that the measured output stopped answering its
    /// commands ([`crate::servo::ServoStep::unanswered`]): a sensor that tracks a target
    /// should doubt the one it follows (a look-alike where the target vanished) and search
    /// again, taking only a candidate that moves.
    pub unanswered: bool,
    /// While the target is lost, where the servo's dead reckoning puts the image-plane output
    /// at this sample ([`crate::servo::ServoStep::predicted`]): a tracker looks for the target
    /// there rather than where it would have gone on in a straight line.
    pub predicted: Option<[f64; 2]>,
}

/// Produces the measured output y at a sample.
pub trait Sensor {
    /// "ideal", "rendered", … (goes into the summary).
    fn name(&self) -> &str;
    /// Measure y at this sample.
    fn measure(&mut self, sample: &Sample) -> Result<Measurement, Error>;
    /// Whether the sensor can use a look-ahead: the next sample before this one is measured
    /// ([`Sensor::measure_ahead`]). The loop computes it only for sensors that say so.
    fn looks_ahead(&self) -> bool {
        false
    }
    /// Measure y at `sample`, told what the next sample will probably be (`next`, from
    /// [`Stepper::peek_next`]) so that work on it may start now. The measurement must be the
    /// one [`Sensor::measure`] gives: `next` is a hint, to be checked against the real sample.
    fn measure_ahead(&mut self, sample: &Sample, next: Option<&Sample>) -> Result<Measurement, Error> {
        let _ = next;
        self.measure(sample)
    }
}

/// The true output plus independent Gaussian noise of σ per component (px for the visual
/// servo), from the seed's stream 1.
#[derive(Debug, Clone)]
pub struct IdealSensor {
    sigma: f64,
    rng: Rng,
}

impl IdealSensor {
    /// Noise of σ from the stream of `seed`.
    pub fn new(sigma: f64, seed: u64) -> Self {
        IdealSensor { sigma, rng: Rng::new(seed, 1) }
    }
}

impl Sensor for IdealSensor {
    fn name(&self) -> &str {
        "ideal"
    }
    fn measure(&mut self, sample: &Sample) -> Result<Measurement, Error> {
        let mut y = sample.truth.y.clone();
        if self.sigma > 0.0 {
            y.iter_mut().for_each(|v| *v += self.rng.gaussian() * self.sigma);
        }
        Ok(Measurement::new(Some(y), TrackStatus::Ideal))
    }
}

/// The loop's state between samples: the plant's state, the pending commands and the switch
/// times. [`run`] drives it; it is public so that callers who step runs themselves (in lock
/// step, or from an agent's actions) use the same timing and integration.
#[derive(Debug, Clone)]
pub struct ClosedLoop<P: Plant> {
    plant: P,
    timing: Timing,
    x: DVector<f64>,
    commands: CommandQueue,
    n: u64,
    switch_times: Vec<f64>,
    rk4: Rk4,
    /// The last [`ClosedLoop::peek_next`] and the switches it saw: the next [`ClosedLoop::sample`]
    /// is that very sample when it is at the same frame and state with no switch since (what
    /// the plant shows is a function of t, x and the switch times), so a camera's truth —
    /// through a lens a polygon of projections — is not computed twice a frame.
    peeked: Option<(Sample, usize)>,
    /// What that peek's integration left (at frame n: the state, the commands, the flags):
    /// [`ClosedLoop::advance`] at the same frame makes that very integration — the command it
    /// queues acts from t₁ or later — so it takes this rather than integrating twice a frame
    /// (the plant's RK4 was a quarter of the look-ahead loop's main thread).
    integrated: Option<(u64, DVector<f64>, CommandQueue, Flags)>,
    /// The servo's last step said the output stopped answering (the next sample says so).
    unanswered: bool,
    /// The servo's dead-reckoned output for the next sample while lost (the next sample says so).
    predicted: Option<[f64; 2]>,
}

impl std::fmt::Debug for dyn Plant + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Plant(l = {})", self.dim())
    }
}

impl<P: Plant> ClosedLoop<P> {
    /// The plant at its initial state, at sample 0. (`P` is a plant or a reference to one.)
    pub fn new(plant: P, timing: Timing) -> Self {
        let x = plant.initial_state();
        let n = x.len();
        let commands = CommandQueue::new(plant.dim());
        ClosedLoop {
            plant,
            timing,
            x,
            commands,
            n: 0,
            switch_times: Vec::new(),
            rk4: Rk4::new(n),
            peeked: None,
            integrated: None,
            unanswered: false,
            predicted: None,
        }
    }

    /// Index of the current sample.
    pub fn frame(&self) -> u64 {
        self.n
    }

    /// Time of the current sample, s.
    pub fn t(&self) -> f64 {
        self.timing.sample_time(self.n)
    }

    /// Whether every sample of the duration has been taken.
    pub fn done(&self) -> bool {
        self.n >= self.timing.frames()
    }

    /// The world at the current sample.
    pub fn sample(&self) -> Sample {
        if let Some((s, switches)) = &self.peeked
            && s.frame == self.n
            && *switches == self.switch_times.len()
            && s.state == self.x
        {
            return Sample { unanswered: self.unanswered, predicted: self.predicted, ..s.clone() };
        }
        let t = self.t();
        let truth = self.plant.observe(t, &self.x, &self.switch_times);
        Sample {
            t,
            frame: self.n,
            state: self.x.clone(),
            truth,
            unanswered: self.unanswered,
            predicted: self.predicted,
        }
    }

    /// Record a switch of the controller (the plant's schedule may follow it).
    pub fn switched(&mut self, t: f64) {
        self.switch_times.push(t);
    }

    /// Queue the command u computed at the current sample (it acts from t + L) and integrate
    /// the plant to the next sample, holding each command from its activation time. Fails if
    /// the state leaves the finite numbers (a finite escape), so no NaN reaches the outputs.
    pub fn advance(&mut self, u: DVector<f64>) -> Result<Flags, Error> {
        let t0 = self.t();
        let t1 = self.timing.period_end(self.n, t0);
        let ta = self.commands.activation(&self.timing, self.n, t0);
        let flags = match self.integrated.take() {
            // The peek integrated [t0, t1) from this state with these commands; one acting
            // from ta > t1 would not have entered it (`CommandQueue::pieces`).
            Some((n, x, commands, flags)) if n == self.n && ta > t1 + 1e-9 => {
                (self.x, self.commands) = (x, commands);
                self.commands.push_at(ta, u);
                flags
            }
            _ => {
                self.commands.push_at(ta, u);
                let ClosedLoop { plant, timing, x, commands, rk4, .. } = self;
                integrate(&*plant, timing, x, commands, rk4, t0, t1)
            }
        };
        self.n += 1;
        if self.x.iter().any(|v| !v.is_finite()) {
            return Err(Error::Runtime(format!(
                "the plant's state left the finite numbers at t = {t1:.4} s (finite escape)"
            )));
        }
        Ok(flags)
    }

    /// The next sample as it will be whatever command the current sample produces — when that
    /// command cannot act before the next sample (latency L ≥ period T), so that a renderer
    /// may start on the next frame while this one is tracked. The integration is the one
    /// [`ClosedLoop::advance`] will make (a command activated at or after t₁ never enters
    /// it), but what the plant *shows* may still follow a switch made at this sample, so a
    /// user of the look-ahead compares it with the real next sample before trusting it.
    /// None when L < T, at the last sample, or when the state would not be finite.
    pub fn peek_next(&mut self) -> Option<Sample> {
        if self.timing.latency < self.timing.period() || self.n + 1 >= self.timing.frames() {
            return None;
        }
        let t0 = self.t();
        let t1 = self.timing.period_end(self.n, t0);
        let (mut x, mut commands) = (self.x.clone(), self.commands.clone());
        let flags = integrate(&self.plant, &self.timing, &mut x, &mut commands, &mut self.rk4, t0, t1);
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        self.integrated = Some((self.n, x.clone(), commands, flags));
        let t = self.timing.sample_time(self.n + 1);
        let truth = self.plant.observe(t, &x, &self.switch_times);
        let next = Sample { t, frame: self.n + 1, state: x, truth, unanswered: false, predicted: None };
        self.peeked = Some((next.clone(), self.switch_times.len()));
        Some(next)
    }
}

/// The plant from t0 to t1 under the queued commands, each from its activation time (the step
/// size is chosen per piece between activations).
fn integrate<P: Plant + ?Sized>(
    plant: &P,
    timing: &Timing,
    x: &mut DVector<f64>,
    commands: &mut CommandQueue,
    rk4: &mut Rk4,
    t0: f64,
    t1: f64,
) -> Flags {
    const EPS: f64 = 1e-12;
    let mut flags = Flags::default();
    let arm = plant.kinematic_arm();
    let _ = commands.pieces(t0, t1, |t, seg_end, u_now| {
        let steps = ((seg_end - t) / timing.inner_step - EPS).ceil().max(1.0) as usize;
        let h = (seg_end - t) / steps as f64;
        match (arm, u_now.as_slice()) {
            // The kinematic arm: θ in an array, nothing to constrain (the same bits).
            (Some(arm), &[u0, u1]) if x.len() == 2 => {
                let mut theta = [x[0], x[1]];
                for i in 0..steps {
                    Rk4::step_array(t + i as f64 * h, h, &mut theta, |_, th, d| {
                        let (rates, f) = kinematic_rates(arm, *th, [u0, u1]);
                        *d = rates;
                        flags |= f;
                    });
                }
                x.copy_from_slice(&theta);
            }
            _ => {
                for i in 0..steps {
                    rk4.step(t + i as f64 * h, h, x, |ts, xs, d| flags |= plant.derivative(ts, xs, u_now, d));
                    flags.at_limit |= plant.constrain(x);
                }
            }
        }
        Ok::<(), ()>(())
    });
    flags
}

/// One run of the closed loop, taken a sample at a time: [`Stepper::sample`] gives the world at
/// the current sample, the caller measures it however it likes, and [`Stepper::complete`] turns
/// the measurement into a command (through the run's [`Servo`]: the controller and the
/// lost-target policy) and advances the plant. [`run`] is this with one sensor; a batched sweep
/// drives many steppers in lock step (their renders in one GPU submission), and since every run
/// goes through the same two calls, a run's results do not depend on how it was driven.
pub struct Stepper<P: Plant, C: Controller> {
    closed_loop: ClosedLoop<P>,
    servo: Servo<C>,
    result: RunResult,
    failed: bool,
}

impl<P: Plant, C: Controller> Stepper<P, C> {
    /// A run of `plant` under `controller` at sample 0. Either may be owned or borrowed
    /// (`&PlantModel`, `&mut (dyn Controller + Send)` for steppers spread over threads, an
    /// owned pair for a stepper that outlives its caller's frame).
    pub fn new(timing: &Timing, plant: P, controller: C) -> Self {
        Stepper {
            closed_loop: ClosedLoop::new(plant, *timing),
            servo: Servo::new(controller, timing.loss, timing.period()).with_latency(timing.latency),
            result: RunResult::empty(timing),
            failed: false,
        }
    }

    /// Whether the run is over: every sample taken, or a step failed.
    pub fn done(&self) -> bool {
        self.failed || self.closed_loop.done()
    }

    /// The world at the current sample, to be measured (None when the run is over).
    pub fn sample(&self) -> Option<Sample> {
        (!self.done()).then(|| self.closed_loop.sample())
    }

    /// The servo's step on `measurement` of `sample` (the one [`Stepper::sample`] gave), the
    /// plant integrated to the next sample, and the record handed to `observer`. An error (a
    /// finite escape, the observer's) ends the run.
    pub fn complete(
        &mut self,
        sample: Sample,
        measurement: Measurement,
        observer: &mut dyn Observer,
    ) -> Result<(), Error> {
        let r = self.step(sample, measurement, observer);
        self.failed |= r.is_err();
        r
    }

    fn step(&mut self, sample: Sample, measurement: Measurement, observer: &mut dyn Observer) -> Result<(), Error> {
        let step = self.servo.step_measurement(sample.t, &measurement)?;
        if let Some(sw) = step.control.switch {
            self.closed_loop.switched(sw.t);
        }
        self.closed_loop.unanswered = step.unanswered;
        self.closed_loop.predicted = step.predicted;
        let advanced = self.closed_loop.advance(step.control.u.clone());
        let flags = advanced.as_ref().copied().unwrap_or_default();
        let joints = self.closed_loop.plant.joint_rates(&sample.state, &step.control.u);
        self.result.record(sample.t, Some(&sample.truth.y), &measurement, step, flags, joints.as_ref());
        let control = step.control.clone();
        if flags.saturated || flags.damped || flags.at_limit || flags.accel_limited {
            // The output could not answer this command in full.
            self.servo.limited();
        }
        observer.frame(&FrameRecord { sample, measurement, control, flags, joints })?;
        advanced.map(|_| ())
    }

    /// The next sample, if it cannot depend on the command the current one will produce
    /// ([`ClosedLoop::peek_next`]).
    pub fn peek_next(&mut self) -> Option<Sample> {
        if self.done() { None } else { self.closed_loop.peek_next() }
    }

    /// Mark the run as stopped early (the result says `interrupted`).
    pub fn interrupt(&mut self) {
        self.result.interrupted = true;
    }

    /// The servo: the controller and the lost-target policy.
    pub fn servo(&self) -> &Servo<C> {
        &self.servo
    }

    /// The controller.
    pub fn controller(&self) -> &C {
        self.servo.controller()
    }

    /// The controller, to change what it will do (an external policy's next action).
    pub fn controller_mut(&mut self) -> &mut C {
        self.servo.controller_mut()
    }

    /// What the run produced so far.
    pub fn result(&self) -> &RunResult {
        &self.result
    }

    /// What the run produced.
    pub fn finish(self) -> RunResult {
        self.result
    }
}

/// Run the closed loop for the timing's duration. `plant` may be a concrete plant (its
/// derivative then inlines into the integrator) or a `&dyn Plant`. `stop`, when set, ends the run cleanly after
/// the current sample (the result says `interrupted`). The lost-target policy is [`Servo`]'s.
pub fn run<P: Plant + ?Sized>(
    timing: &Timing,
    plant: &P,
    controller: &mut dyn Controller,
    sensor: &mut dyn Sensor,
    observer: &mut dyn Observer,
    stop: Option<&AtomicBool>,
) -> Result<RunResult, Error> {
    let mut st = Stepper::new(timing, plant, controller);
    while let Some(sample) = st.sample() {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            st.interrupt();
            break;
        }
        let next = if sensor.looks_ahead() { st.peek_next() } else { None };
        let measurement = sensor.measure_ahead(&sample, next.as_ref())?;
        st.complete(sample, measurement, observer)?;
    }
    Ok(st.finish())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{ControlStep, Switch};
    use crate::plant::NormalForm;
    use std::sync::Arc;

    /// ẏ = u (l = 1, no η).
    fn integrator() -> NormalForm {
        NormalForm {
            kp: nalgebra::DMatrix::identity(1, 1),
            eta0: DVector::zeros(0),
            y0: DVector::zeros(1),
            phi0: Arc::new(|_, _, _| DVector::zeros(0)),
            phi1: Arc::new(|_, _, _| DVector::zeros(1)),
        }
    }

    /// The kinematic arm integrated as an array (`Plant::kinematic_arm`) is the arm integrated
    /// through `Plant::derivative`, bit for bit, flags included: random poses (near the
    /// singularities too), commands (zero, saturating), pieces of a period cut by commands
    /// that act mid-way, inner steps.
    #[test]
    fn the_kinematic_arm_as_an_array_is_the_arm_as_a_vector() {
        use crate::plant::{Observation as Obs, VisualServo};
        /// The same arm, its kinematic form hidden: the loop takes the vector path.
        struct Opaque<'a>(&'a VisualServo);
        impl Plant for Opaque<'_> {
            fn dim(&self) -> usize {
                self.0.dim()
            }
            fn initial_state(&self) -> DVector<f64> {
                self.0.initial_state()
            }
            fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
                self.0.derivative(t, x, u, dx)
            }
            fn observe(&self, t: f64, x: &DVector<f64>, switch_times: &[f64]) -> Obs {
                self.0.observe(t, x, switch_times)
            }
        }
        let arm = VisualServo {
            arm: crate::kinematics::Arm::default(),
            camera: crate::camera::Camera::default(),
            psi: crate::camera::PsiSchedule::constant(0.0),
            theta0: nalgebra::Vector2::new(0.5, 1.5),
            disc_radius: 20.0,
            joints: crate::plant::Joints::default(),
        };
        assert!(arm.kinematic_arm().is_some() && Opaque(&arm).kinematic_arm().is_none());
        let mut rng = Rng::new(31, 2);
        let (mut damped, mut saturated) = (0, 0);
        for k in 0..3000 {
            let timing = Timing {
                fps: [30.0, 25.0, 60.0][k % 3],
                latency: rng.uniform() * 0.05,
                inner_step: [0.001, 0.0025, 0.004][k % 3],
                duration: 10.0,
                jitter: None,
                frame_jitter: None,
                loss: LossPolicy::default(),
            };
            // θ₂ near 0 or π every fourth time (damped least squares), commands up to 3 m/s.
            let t2 = match k % 4 {
                0 => (rng.uniform() - 0.5) * 0.2 + if k % 8 == 0 { 0.0 } else { std::f64::consts::PI },
                _ => (rng.uniform() - 0.5) * 6.0,
            };
            let x0 = DVector::from_row_slice(&[(rng.uniform() - 0.5) * 6.0, t2]);
            let mut q = CommandQueue::new(2);
            let n = (rng.uniform() * 100.0) as u64;
            let t0 = n as f64 / timing.fps;
            for j in 0..3 {
                let scale = [0.0, 50.0, 3000.0][(k + j) % 3];
                let u = DVector::from_row_slice(&[(rng.uniform() - 0.5) * scale, (rng.uniform() - 0.5) * scale]);
                q.push_at(t0 + j as f64 * 0.012 + rng.uniform() * 0.01, u);
            }
            let t1 = timing.period_end(n, t0);
            let (mut xa, mut xb, mut qa, mut qb) = (x0.clone(), x0.clone(), q.clone(), q);
            let fa = integrate(&arm, &timing, &mut xa, &mut qa, &mut Rk4::default(), t0, t1);
            let fb = integrate(&Opaque(&arm), &timing, &mut xb, &mut qb, &mut Rk4::default(), t0, t1);
            assert_eq!((xa[0].to_bits(), xa[1].to_bits()), (xb[0].to_bits(), xb[1].to_bits()), "case {k}");
            assert_eq!(fa, fb, "case {k}");
            (damped, saturated) = (damped + fa.damped as u32, saturated + fa.saturated as u32);
        }
        assert!(damped > 200 && saturated > 500, "damped {damped}, saturated {saturated} of 3000");
    }

    /// ẏ = u with u = 1 held from t = L: y(t) = max(0, t − L) exactly (the pending commands
    /// take over at their activation times, in the middle of a sample period).
    #[test]
    fn commands_act_after_the_latency() {
        let plant = integrator();
        let timing = Timing {
            fps: 10.0,
            latency: 0.035,
            inner_step: 0.01,
            duration: 1.0,
            jitter: None,
            frame_jitter: None,
            loss: LossPolicy::default(),
        };
        let mut lp = ClosedLoop::new(&plant, timing);
        while !lp.done() {
            let s = lp.sample();
            let want = (s.t - 0.035).max(0.0);
            assert!((s.truth.y[0] - want).abs() < 1e-12, "t = {}: y = {}", s.t, s.truth.y[0]);
            lp.advance(DVector::from_element(1, 1.0)).unwrap();
        }
        assert_eq!(lp.frame(), 11);
    }

    /// A two-output plant with coupled, time-varying internal dynamics (for the look-ahead).
    fn coupled_plant() -> NormalForm {
        NormalForm {
            kp: nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, 0.3, -0.2, 0.8]),
            eta0: DVector::from_element(1, 0.5),
            y0: DVector::from_row_slice(&[1.0, -2.0]),
            phi0: Arc::new(|eta, y, _| DVector::from_element(1, -eta[0] + 0.1 * y[0])),
            phi1: Arc::new(|eta, y, t: f64| DVector::from_row_slice(&[eta[0].sin(), (t * 3.0).cos() * y[1] * 0.1])),
        }
    }

    /// With L ≥ T the look-ahead is the next sample bit for bit, whatever command follows; with
    /// L < T there is none.
    #[test]
    fn peek_next_is_the_next_sample_when_the_latency_covers_a_period() {
        let plant = coupled_plant();
        for (latency, peeks) in [(0.035, true), (1.0 / 30.0, true), (0.1, true), (0.02, false)] {
            let timing = Timing {
                fps: 30.0,
                latency,
                inner_step: 0.004,
                duration: 2.0,
                jitter: None,
                frame_jitter: None,
                loss: LossPolicy::default(),
            };
            let mut lp = ClosedLoop::new(&plant, timing);
            let mut k = 0.0;
            while !lp.done() {
                let peek = lp.peek_next();
                k += 1.0;
                lp.advance(DVector::from_row_slice(&[(k * 0.7_f64).sin() * 5.0, k.cos()])).unwrap();
                match (peek, lp.done()) {
                    (Some(p), false) => {
                        assert!(peeks, "L = {latency}: a look-ahead although the command acts before the next sample");
                        assert_eq!(p, lp.sample(), "L = {latency}, frame {}", lp.frame());
                    }
                    (None, false) => assert!(!peeks, "L = {latency}: no look-ahead at frame {}", lp.frame()),
                    (p, true) => assert!(p.is_none(), "a look-ahead past the last sample"),
                }
            }
        }
    }

    /// A loop that peeks (and so integrates each period once, in the peek) is, state and flags,
    /// bit for bit the loop that does not, whatever the latency, its jitter and the frames'
    /// jitter (a frame longer than L: the peek's integration is not taken, shown to fail
    /// without that check); frames that do not peek integrate as before.
    #[test]
    fn a_loop_that_peeks_integrates_as_one_that_does_not() {
        let plant = coupled_plant();
        let mut peeked_frames = 0;
        for case in 0..24u64 {
            let mut rng = crate::rng::Rng::new(case, 9);
            let latency = [1.0 / 30.0, 0.035, 0.05, 0.1, 0.02][case as usize % 5];
            let timing = Timing {
                fps: 30.0,
                latency,
                inner_step: 0.001 + 0.004 * rng.uniform(),
                duration: 1.5,
                jitter: (case % 2 == 1).then(|| LatencyJitter {
                    sigma: 0.04 * rng.uniform(),
                    t0: 0.0,
                    t1: 1.0,
                    seed: case,
                }),
                frame_jitter: (case % 3 == 2).then_some(FrameJitter { sigma: 0.004, t0: 0.2, t1: 1.2, seed: case }),
                loss: LossPolicy::default(),
            };
            let (mut a, mut b) = (ClosedLoop::new(&plant, timing), ClosedLoop::new(&plant, timing));
            while !a.done() {
                // Some frames peek, some not.
                if rng.uniform() < 0.8 && a.peek_next().is_some() {
                    peeked_frames += 1;
                }
                let u = DVector::from_row_slice(&[(rng.uniform() - 0.5) * 10.0, rng.uniform() - 0.5]);
                let (fa, fb) = (a.advance(u.clone()).unwrap(), b.advance(u).unwrap());
                assert_eq!((fa, &a.x), (fb, &b.x), "case {case}, frame {}", a.frame());
            }
        }
        assert!(peeked_frames > 300, "{peeked_frames} frames peeked");
    }

    /// Jittered commands act later than L: with ẏ = u and u = 1 from the start, y(t) stays at
    /// or below the plain loop's max(0, t − L), and σ = 0 is the plain loop.
    #[test]
    fn latency_jitter_only_delays() {
        let plant = integrator();
        let jitter = |sigma| Some(LatencyJitter { sigma, t0: 0.0, t1: f64::INFINITY, seed: 3 });
        let run = |j: Option<LatencyJitter>| {
            let timing = Timing {
                fps: 10.0,
                latency: 0.035,
                inner_step: 0.01,
                duration: 3.0,
                jitter: j,
                frame_jitter: None,
                loss: LossPolicy::default(),
            };
            let mut lp = ClosedLoop::new(&plant, timing);
            let mut ys = Vec::new();
            while !lp.done() {
                ys.push((lp.sample().t, lp.sample().truth.y[0]));
                lp.advance(DVector::from_element(1, 1.0)).unwrap();
            }
            ys
        };
        assert_eq!(run(None), run(jitter(0.0)));
        let (plain, late) = (run(None), run(jitter(0.05)));
        assert_ne!(plain, late);
        for ((t, y0), (_, y1)) in plain.iter().zip(&late) {
            assert!(*y1 <= y0 + 1e-12, "t = {t}: jittered {y1} ahead of plain {y0}");
        }
    }

    /// ẏ = K u with K the paper's image Jacobian turned by `deg`; the target lost over `lost`.
    struct Blinking {
        lost: (f64, f64),
        status: TrackStatus,
    }

    impl Sensor for Blinking {
        fn name(&self) -> &str {
            "blinking"
        }
        fn measure(&mut self, s: &Sample) -> Result<Measurement, Error> {
            Ok(match s.t >= self.lost.0 && s.t < self.lost.1 {
                true => Measurement::new(None, self.status),
                false => Measurement::new(Some(s.truth.y.clone()), TrackStatus::Ok),
            })
        }
    }

    fn rotated(deg: f64) -> NormalForm {
        let (s, c) = deg.to_radians().sin_cos();
        NormalForm {
            kp: nalgebra::DMatrix::from_row_slice(2, 2, &[0.62 * c, -0.62 * s, 0.6 * s, 0.6 * c]),
            eta0: DVector::zeros(0),
            y0: DVector::from_row_slice(&[330.0, 275.0]),
            phi0: Arc::new(|_, _, _| DVector::zeros(0)),
            phi1: Arc::new(|_, _, _| DVector::zeros(2)),
        }
    }

    fn paper_smc() -> crate::control::SmcMonitor {
        crate::control::paper_smc()
    }

    fn run_plain(plant: &NormalForm, c: &mut dyn Controller, sensor: &mut dyn Sensor) -> RunResult {
        let mut nothing = |_: &FrameRecord| Ok(());
        run(&timing(LossPolicy::default()), plant, c, sensor, &mut nothing, None).unwrap()
    }

    fn timing(loss: LossPolicy) -> Timing {
        Timing { fps: 30.0, latency: 0.035, inner_step: 0.002, duration: 30.0, jitter: None, frame_jitter: None, loss }
    }

    /// A run's true error is judged from the first measurement on: a run that never measures the
    /// target has none (NaN, not a perfect 0), and one first measured late has the RMS of its
    /// samples since then within the last 10 s, not that RMS diluted by zeros for the samples
    /// before (for every first-measured time, at several angles).
    #[test]
    fn the_true_error_starts_with_the_first_measurement() {
        for deg in [-135.0, 0.0, 60.0] {
            let plant = rotated(deg);
            let mut c = paper_smc();
            let never =
                run_plain(&plant, &mut c, &mut Blinking { lost: (0.0, f64::INFINITY), status: TrackStatus::Lost });
            let t = never.true_residual();
            assert!(t.rms.is_nan() && t.max.is_nan(), "{deg}°: never measured, true error {t:?}");
            for first in [5.0, 22.0, 26.5, 29.5] {
                let mut c = paper_smc();
                let mut sensor = Blinking { lost: (0.0, first), status: TrackStatus::Lost };
                let mut errs = Vec::new();
                let mut keep = |r: &FrameRecord| {
                    if r.sample.t >= first - 1e-9 {
                        errs.push((r.sample.t, (&r.sample.truth.y - &r.control.ym).norm()));
                    }
                    Ok(())
                };
                let res = run(&timing(LossPolicy::default()), &plant, &mut c, &mut sensor, &mut keep, None).unwrap();
                let end = errs.last().unwrap().0;
                let tail: Vec<f64> = errs.iter().filter(|(t, _)| *t >= end - RESIDUAL_WINDOW_S).map(|e| e.1).collect();
                let want = (tail.iter().map(|e| e * e).sum::<f64>() / tail.len() as f64).sqrt();
                let got = res.true_residual();
                assert!(
                    (got.rms - want).abs() <= 1e-12 * want.max(1.0),
                    "{deg}°, first at {first} s: {got:?}, want {want}"
                );
                assert!(got.rms.is_finite() && got.max >= got.rms, "{deg}°, first at {first} s: {got:?}");
            }
        }
    }

    /// A loss of 0.6–2 s once the monitor has settled costs no switch, at any angle and for a lost
    /// or a dropped target: the controller resumes at the re-acquisition (its reference goes on
    /// from y, the monitor re-armed), and (16) holds at every measured sample. Without the loss
    /// policy (u = 0 throughout, no resume) the same losses do cost switches.
    #[test]
    fn a_long_loss_costs_no_switch() {
        let old = LossPolicy { coast: 0.0, resume_after: f64::INFINITY, ..LossPolicy::default() };
        let mut switched_without = 0;
        for deg in (-180..180).step_by(45) {
            for (len, status) in [(0.6, TrackStatus::Lost), (1.0, TrackStatus::Dropped), (2.0, TrackStatus::Lost)] {
                let plant = rotated(deg as f64);
                let run = |policy: LossPolicy| {
                    let mut c = paper_smc();
                    let mut sensor = Blinking { lost: (15.0, 15.0 + len), status };
                    let mut worst: f64 = 0.0;
                    let mut check = |r: &FrameRecord| {
                        if r.measurement.y.is_some() {
                            worst = worst.max(r.control.e_norm / r.control.phi_m.unwrap());
                        }
                        Ok(())
                    };
                    let res = run(&timing(policy), &plant, &mut c, &mut sensor, &mut check, None).unwrap();
                    (res, worst)
                };
                let (res, worst) = run(LossPolicy::default());
                let late: Vec<&Switch> = res.switches.iter().filter(|s| s.t >= 15.0).collect();
                assert!(late.is_empty(), "{deg}°, {len} s {status:?}: switches {late:?}");
                assert!(worst < 1.0, "{deg}°, {len} s: |e|/φ_m reached {worst}");
                assert_eq!(res.resumes.len(), 1, "{deg}°, {len} s: resumes {:?}", res.resumes);
                // The tail is the run's without the loss (the loss ends ≥ 13 s before the end).
                let mut c = paper_smc();
                let mut ideal = IdealSensor::new(0.0, 1);
                let clean = run_plain(&plant, &mut c, &mut ideal);
                let (rms, rms0) = (res.true_residual().rms, clean.true_residual().rms);
                assert!(res.coast_frames > 0 && rms <= 1.25 * rms0.max(0.8), "{deg}°, {len} s: rms {rms} vs {rms0}");
                let (before, _) = run(old);
                switched_without += before.switches.iter().any(|s| s.t >= 15.0) as u32;
            }
        }
        assert!(switched_without >= 12, "only {switched_without} of 24 runs switched without the loss policy");
    }

    /// A controller whose estimate is forced non-finite, or absurd, mid-run: the estimate is
    /// reset (counted, with its reason), probed again, and the run recovers; with a reset in the
    /// last 10 s the result says it did not.
    #[test]
    fn a_collapsed_estimate_is_reset_and_the_run_recovers() {
        use crate::control::*;
        struct Corrupt {
            inner: EstimatedJacobian,
            at: f64,
            with: nalgebra::DMatrix<f64>,
        }
        impl Controller for Corrupt {
            fn dim(&self) -> usize {
                2
            }
            fn name(&self) -> &str {
                self.inner.name()
            }
            fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                if (t - self.at).abs() < 1e-9 {
                    self.inner.jacobian = Some(self.with.clone());
                }
                self.inner.step(t, y)
            }
            fn hold(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                self.inner.hold(t, y)
            }
        }
        let nan = nalgebra::DMatrix::from_element(2, 2, f64::NAN);
        let tiny = nalgebra::DMatrix::identity(2, 2) * 1e-6;
        let singular = nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        // (A tiny Ĵ asks for huge commands, or is made ill-conditioned by the update first.)
        let absurd = ["command beyond the arm's reach rate", "ill-conditioned estimate"];
        for (deg, with, why) in [
            (30.0, nan.clone(), &["non-finite estimate"][..]),
            (-120.0, tiny, &absurd[..]),
            (75.0, singular, &["ill-conditioned estimate"][..]),
        ] {
            for (at, recovers) in [(10.0, true), (25.0, false)] {
                let plant = rotated(deg);
                let reference = ReferenceModel::new(
                    DVector::from_element(2, 1.0),
                    ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 },
                );
                let kalman = EstimatedJacobian::new(
                    reference,
                    4.5,
                    JacobianEstimator::Kalman { q: 1e-4, r: 2.0, p0: 0.1 },
                    100.0,
                    4,
                    1.0 / 30.0,
                    1,
                )
                .with_limits(EstimatorLimits { u_max: 2000.0, cond_max: 1e3 });
                let mut c = Corrupt { inner: kalman, at, with: with.clone() };
                let mut sensor = IdealSensor::new(0.0, 1);
                let mut nothing = |_: &FrameRecord| Ok(());
                let res = run(&timing(LossPolicy::default()), &plant, &mut c, &mut sensor, &mut nothing, None).unwrap();
                let resets: Vec<(f64, &str)> = res.estimator_resets.clone();
                assert_eq!(resets.len(), 1, "{deg}° at {at}: {resets:?}");
                assert!(why.contains(&resets[0].1), "{deg}° at {at}: {resets:?}");
                assert!((resets[0].0 - at).abs() < 0.04, "{deg}°: reset at {} for a collapse at {at}", resets[0].0);
                assert_eq!(res.recovered(30.0), Some(recovers), "{deg}° at {at}");
                if recovers {
                    assert!(res.true_residual().rms < 1.0, "{deg}°: tail {:?}", res.true_residual());
                }
            }
        }
    }

    /// A non-finite command is never turned into a silent 0: the run ends with an error that
    /// names the controller and the time.
    #[test]
    fn a_non_finite_command_ends_the_run_with_its_name() {
        struct Broken;
        impl Controller for Broken {
            fn dim(&self) -> usize {
                2
            }
            fn name(&self) -> &str {
                "broken"
            }
            fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                let u = DVector::from_element(2, if t > 1.0 { f64::NAN } else { 1.0 });
                ControlStep::plain(u, y.clone(), DVector::zeros(2))
            }
            fn hold(&mut self, _: f64, y: &DVector<f64>) -> ControlStep {
                ControlStep::plain(DVector::zeros(2), y.clone(), DVector::zeros(2))
            }
        }
        let plant = rotated(0.0);
        let mut sensor = IdealSensor::new(0.0, 1);
        let mut nothing = |_: &FrameRecord| Ok(());
        let e = run(&timing(LossPolicy::default()), &plant, &mut Broken, &mut sensor, &mut nothing, None).unwrap_err();
        assert!(e.to_string().contains("broken") && e.to_string().contains("non-finite"), "{e}");
    }
}
