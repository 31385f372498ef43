//! The paper's controller, dimension-generic (any output dimension l): the reference model (4),
//! the unit vector control (12), the modulation function (8)/(10), the ordered set of
//! pre-compensators S_q and the monitoring function (13)–(15) that switches among them.
//!
//! Pure: no GPU, no I/O, no globals. Signals are `nalgebra::DVector<f64>` of length l.
//! Other controllers (baselines) implement [`Controller`] beside [`SmcMonitor`].

mod adaptive;
mod bounds;
mod calibrated;
mod estimated;
mod modulation;
mod monitor;
mod precomp;
mod reference;
mod refined;
mod smc;
mod unit_vector;

pub use adaptive::Adaptive;
pub use bounds::{Bounds, NormObserver, OutputFn, PlantBounds};
pub use calibrated::Calibrated;
pub use estimated::{EstimatedJacobian, JacobianEstimator};
pub use modulation::Modulation;
pub use monitor::{MonitorStep, MonitoringFunction};
pub use precomp::{PreCompensators, is_hurwitz};
pub use reference::{ReferenceModel, ReferenceSignal};
pub use refined::{RefinedMode, Refinement, SmcRefined};
pub use smc::{REALIGN_AFTER_S, REALIGN_BELOW, REALIGN_EVERY_S, REALIGN_MARGIN, SmcMonitor, SwitchOrder};
pub use unit_vector::UnitVectorControl;

use nalgebra::{DMatrix, DVector};

/// The output's learned response to the input, ẏ ≈ K̂ u, as the servo fits it from the run's own
/// measured steps ([`crate::servo::Reckoner::model`]; None while the fit cannot be trusted, or
/// for l ≠ 2): computed only when called, so a controller asks for it only when it needs it.
pub type Response<'a> = &'a dyn Fn() -> Option<DMatrix<f64>>;

/// One switch of the pre-compensator: at time `t` the monitor's counter became `k` and the
/// index moved from `from` to `to`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Switch {
    /// Time of the switch, s.
    pub t: f64,
    /// The monitor's counter after the switch (1 for the first).
    pub k: usize,
    /// Index of the pre-compensator before.
    pub from: usize,
    /// Index of the pre-compensator after.
    pub to: usize,
}

/// What a controller computed from one measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlStep {
    /// The control u (for the visual servo: Cartesian velocity, mm/s).
    pub u: DVector<f64>,
    /// Reference model output y_m(t) (4).
    pub ym: DVector<f64>,
    /// Tracking error e = y − y_m (3).
    pub e: DVector<f64>,
    /// |e|.
    pub e_norm: f64,
    /// Monitoring function φ_m(t) (14), after any switch at this sample (None for a
    /// controller without one).
    pub phi_m: Option<f64>,
    /// Index q of the pre-compensator in use.
    pub q: usize,
    /// Number of switches so far (the k of (13)).
    pub k: usize,
    /// Modulation ρ (10) used for u.
    pub rho: f64,
    /// Norm observer output η̄ (5) (0 when the plant has no inverse system).
    pub eta_bar: f64,
    /// The switch that happened at this sample, if any.
    pub switch: Option<Switch>,
    /// The controller's internal estimate was found non-finite or absurd at this sample and
    /// reset (why), so the command is that of a fresh start ([`EstimatorLimits`]).
    pub reset: Option<&'static str>,
}

impl ControlStep {
    /// A step of a controller with no monitoring function, modulation or switching (the
    /// baselines): φ_m is None, ρ and η̄ are 0.
    pub fn plain(u: DVector<f64>, ym: DVector<f64>, e: DVector<f64>) -> Self {
        ControlStep {
            u,
            e_norm: e.norm(),
            ym,
            e,
            phi_m: None,
            q: 0,
            k: 0,
            rho: 0.0,
            eta_bar: 0.0,
            switch: None,
            reset: None,
        }
    }
}

/// `Controller::hold` of a baseline that follows a reference model: start the model at the
/// first sample if needed, advance it, command nothing.
fn hold_reference(reference: &mut ReferenceModel, t: f64, last_y: &DVector<f64>) -> ControlStep {
    reference.ensure_started(t, last_y);
    let ym = reference.advance_to(t).clone();
    let e = last_y - &ym;
    ControlStep::plain(DVector::zeros(reference.dim()), ym, e)
}

/// An output-feedback controller: sees the measured output y at sample times, returns u.
///
/// The closed loop ([`crate::sim`]) only knows this trait, so baselines plug in beside the
/// paper's [`SmcMonitor`].
pub trait Controller {
    /// Output (and input) dimension l.
    fn dim(&self) -> usize;
    /// Short name for logs and summaries.
    fn name(&self) -> &str;
    /// Compute u from the measurement y at time t (t non-decreasing between calls). The first
    /// call initialises the reference model with y_m(0) = y(0).
    fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep;
    /// No measurement at time t (target lost): advance the internal state, command u = 0 and
    /// make no switching decision. `last_y` is the last good measurement, for the log.
    fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep;
    /// [`Controller::step`] written into `out` (the same values, bit for bit), reusing its
    /// vectors where the controller can: what [`crate::servo::Servo`] calls, so that a
    /// controller that overrides it steps without allocating.
    fn step_into(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep) {
        *out = self.step(t, y);
    }
    /// [`Controller::step_into`] with the output's learned [`Response`] at hand: what
    /// [`crate::servo::Servo`] calls. A controller that chooses its next pre-compensator by it
    /// ([`SwitchOrder::BestAligned`]) overrides it; the others ignore it.
    fn step_into_with_response(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep, response: Response) {
        let _ = response;
        self.step_into(t, y, out)
    }
    /// [`Controller::hold`] written into `out` (see [`Controller::step_into`]).
    fn hold_into(&mut self, t: f64, last_y: &DVector<f64>, out: &mut ControlStep) {
        *out = self.hold(t, last_y);
    }
    /// The number of pre-compensators its monitoring function cycles through (None: it has
    /// none), for [`crate::servo::ServoStep::unsettled_cycles`].
    fn candidates(&self) -> Option<usize> {
        None
    }
    /// The next measurement follows a loss of the target long enough to count
    /// ([`crate::servo::LossPolicy::resume_after`]): start the reference model again at it (y_m = y,
    /// as at the first measurement) and re-arm the monitoring function there
    /// ([`MonitoringFunction::rearm`]); q, k and estimates are kept. The error that grew while
    /// nothing was measured is then not the controller's to answer for. A controller that
    /// leaves this to its policy (an agent) ignores it.
    fn resume(&mut self) {}
    /// Whether the loop may coast on this controller's recent commands while the target is
    /// lost ([`crate::servo::LossPolicy`]); false for a controller that decides itself what to
    /// do without a measurement (an agent).
    fn coasts(&self) -> bool {
        true
    }
    /// The loop coasts at the lost sample t: `u` acts instead of the zero [`Controller::hold`]
    /// returned (a controller that integrates its commands must count this one).
    fn coasting(&mut self, t: f64, u: &DVector<f64>) {
        let _ = (t, u);
    }
}

/// What a controller with an internal estimate accepts of it before resetting it (and
/// re-probing or falling back): a finite estimate and command, |u| at most `u_max` (for the
/// visual servo the arm's reach rate, the fastest its tip can move: the joint-speed limit times
/// the arm's length, mm/s) and an estimated Jacobian's condition number at most `cond_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorLimits {
    /// Largest |u| accepted.
    pub u_max: f64,
    /// Largest condition number of an estimated l×l gain accepted.
    pub cond_max: f64,
}

impl Default for EstimatorLimits {
    /// No bound on |u| (a plant without a known reach rate), cond ≤ 10³.
    fn default() -> Self {
        EstimatorLimits { u_max: f64::INFINITY, cond_max: 1e3 }
    }
}

impl EstimatorLimits {
    /// Why a command is not acceptable, if it is not.
    pub fn check_command(&self, u: &DVector<f64>) -> Option<&'static str> {
        if u.iter().any(|v| !v.is_finite()) {
            Some("non-finite command")
        } else if u.norm() > self.u_max {
            Some("command beyond the arm's reach rate")
        } else {
            None
        }
    }

    /// Why an estimated gain is not acceptable, if it is not.
    pub fn check_gain(&self, g: &nalgebra::DMatrix<f64>) -> Option<&'static str> {
        if g.iter().any(|v| !v.is_finite()) {
            return Some("non-finite estimate");
        }
        let sv = g.clone().singular_values();
        let (hi, lo) = (sv.max(), sv.min());
        (!(lo > 0.0 && hi / lo <= self.cond_max)).then_some("ill-conditioned estimate")
    }
}

/// A controller behind a pointer is a controller. Every method forwards, the defaulted ones
/// too: a controller's own `resume` must not fall back to the default through a pointer.
macro_rules! forward_controller {
    ($($ptr:ty),*) => {$(
        impl<C: Controller + ?Sized> Controller for $ptr {
            fn dim(&self) -> usize {
                (**self).dim()
            }
            fn name(&self) -> &str {
                (**self).name()
            }
            fn step(&mut self, t: f64, y: &DVector<f64>) -> ControlStep {
                (**self).step(t, y)
            }
            fn hold(&mut self, t: f64, last_y: &DVector<f64>) -> ControlStep {
                (**self).hold(t, last_y)
            }
            fn step_into(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep) {
                (**self).step_into(t, y, out)
            }
            fn step_into_with_response(&mut self, t: f64, y: &DVector<f64>, out: &mut ControlStep, response: Response) {
                (**self).step_into_with_response(t, y, out, response)
            }
            fn hold_into(&mut self, t: f64, last_y: &DVector<f64>, out: &mut ControlStep) {
                (**self).hold_into(t, last_y, out)
            }
            fn candidates(&self) -> Option<usize> {
                (**self).candidates()
            }
            fn resume(&mut self) {
                (**self).resume()
            }
            fn coasts(&self) -> bool {
                (**self).coasts()
            }
            fn coasting(&mut self, t: f64, u: &DVector<f64>) {
                (**self).coasting(t, u)
            }
        }
    )*};
}

// Borrowed (a loop may own its controller or borrow it) and boxed (`Box<dyn Controller +
// Send>` goes where `&mut dyn Controller` is asked).
forward_controller!(&mut C, Box<C>);

/// The paper's controller (circle of 40 px at π/5 rad/s, the image-plane 𝒬, the paper's
/// monitoring function): the unit tests' one fixture.
#[cfg(test)]
pub(crate) fn paper_smc() -> SmcMonitor {
    let reference = ReferenceModel::new(
        nalgebra::DVector::from_element(2, 1.0),
        ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 },
    );
    SmcMonitor::new(
        reference,
        Modulation::default(),
        UnitVectorControl::default(),
        PreCompensators::image_plane(),
        MonitoringFunction::paper(),
        0,
    )
}
