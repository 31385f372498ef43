//! The one conversion of a validated scenario into the core's plain types ([`Scenario::model`])
//! and the views of its parts (arm, camera, timing, reference, tracker).

use super::*;

impl Scenario {
    /// Output dimension l (length of `reference.gamma`).
    pub fn dim(&self) -> usize {
        self.reference.gamma().len()
    }

    /// Whole frames of command latency, floor(L · fps): what a model-free estimator assumes to
    /// pair each Δy with the command that moved it (the controller knows its own delay).
    pub fn delay_frames(&self) -> usize {
        (self.timing.latency * self.timing.fps + 1e-9).floor() as usize
    }

    /// The nominal K̂_p of the `calibrated` controller, checked.
    pub fn kp_nominal(&self) -> Result<DMatrix<f64>, String> {
        let key = "key `controller.kp_nominal`";
        let (kp_nominal, psi_nominal) = match &self.controller {
            ControllerSpec::Calibrated(c) => (&c.kp_nominal, c.psi_nominal),
            ControllerSpec::Adaptive(a) => (&a.kp_nominal, a.psi_nominal),
            _ => return Err("key `controller.kind`: only `calibrated` and `adaptive` have a nominal K̂_p".into()),
        };
        let m = match (kp_nominal, &self.plant) {
            (Some(rows), _) => {
                let n = rows.len();
                if n == 0 || rows.iter().any(|r| r.len() != n) {
                    return Err(format!("{key}: not a square matrix"));
                }
                DMatrix::from_fn(n, n, |r, k| rows[r][k])
            }
            (None, PlantSpec::VisualServo(_)) => {
                let kp = self.camera().kp(psi_nominal);
                DMatrix::from_iterator(2, 2, kp.iter().copied())
            }
            (None, p) => return Err(format!("{key}: the {} plant has no camera model: give K̂_p", p.kind())),
        };
        if m.iter().any(|v| !v.is_finite()) {
            return Err(format!("{key}: must be finite"));
        }
        if m.nrows() != self.dim() {
            return Err(format!("{key}: {0}×{0} but the output dimension is {1}", m.nrows(), self.dim()));
        }
        if m.determinant().abs() < 1e-12 {
            return Err(format!("{key}: singular"));
        }
        Ok(m)
    }

    /// The pre-compensator set, checked.
    pub fn precompensators(&self) -> Result<PreCompensators, String> {
        let key = "key `controller.precompensators`";
        let spec = match &self.controller {
            ControllerSpec::Smc(k) | ControllerSpec::FixedS(k) => &k.precompensators,
            ControllerSpec::SmcRefined(r) => &r.precompensators,
            _ => {
                return Err(
                    "key `controller.kind`: only `smc`, `fixed-s` and `smc-refined` have pre-compensators".into()
                );
            }
        };
        match spec {
            PreCompSpec::Named(PreCompSet::ImagePlane) => Ok(PreCompensators::image_plane()),
            PreCompSpec::Named(PreCompSet::Sign) => Ok(PreCompensators::sign()),
            PreCompSpec::Named(PreCompSet::ImagePlaneWithReflections) => Ok(PreCompensators::with_reflections()),
            PreCompSpec::Explicit(list) => {
                let mut mats = Vec::new();
                for (i, rows) in list.iter().enumerate() {
                    let n = rows.len();
                    if n == 0 || rows.iter().any(|r| r.len() != n) {
                        return Err(format!("{key}: S_{i} is not a square matrix"));
                    }
                    mats.push(DMatrix::from_fn(n, n, |r, c| rows[r][c]));
                }
                PreCompensators::new(mats).map_err(|m| format!("{key}: {m}"))
            }
        }
    }

    // ---- the one conversion into the core's types ---------------------------------------

    /// The arm.
    pub fn arm(&self) -> Arm {
        let a = &self.arm;
        Arm { l1: a.l1, l2: a.l2, max_joint_speed: a.max_joint_speed, singular_threshold: a.singular_threshold }
    }

    /// How the scene is drawn: the paper's shapes with the scenario's disc (`arm.disc_radius`).
    pub fn scene_look(&self) -> crate::vision::scene::SceneLook {
        crate::vision::scene::SceneLook { disc_radius: self.arm.disc_radius, ..Default::default() }
    }

    /// θ(0), rad.
    pub fn theta0(&self) -> Vector2<f64> {
        Vector2::from(self.arm.theta0)
    }

    /// The Poisson–Gaussian image sensor, if `noise.model` asks for one.
    pub fn photon(&self) -> Option<crate::vision::scene::Photon> {
        let n = &self.noise;
        (n.model == NoiseModel::PoissonGaussian).then(|| crate::vision::scene::Photon {
            full_well: n.full_well.unwrap_or(10_000.0),
            read_noise: n.read_noise.unwrap_or(10.0),
            scale: match (n.exposure, n.exposure_ref) {
                (Some(e), Some(r)) => e / r,
                _ => 1.0,
            },
        })
    }

    /// The faults the rendered sensor paints: the scenario's, and a `blur` over the whole run
    /// when `noise.exposure` is set (the shutter's own motion blur).
    pub fn sensor_faults(&self) -> Vec<Fault> {
        let mut f = self.faults.clone();
        if let Some(exposure) = self.noise.exposure {
            f.push(Fault::Blur { t0: 0.0, t1: None, exposure });
        }
        f
    }

    /// The camera, with x_c derived from `initial_image` when that is given.
    pub fn camera(&self) -> Camera {
        let c = &self.camera;
        let mut cam = Camera {
            f0: c.f0,
            z0: c.z0,
            alpha: c.alpha,
            size: [c.width, c.height],
            centre: c.centre.map(Vector2::from).unwrap_or(Vector2::new(c.width as f64 / 2.0, c.height as f64 / 2.0)),
            axis_world: Vector2::zeros(),
            lens: match c.model {
                CameraModel::Affine => None,
                CameraModel::Pinhole => Some(Lens { tilt: c.tilt, distortion: c.distortion }),
            },
            mirror: c.mirror,
        };
        let disc0 = self.arm().forward(self.theta0());
        cam.axis_world = match (c.axis_world, c.initial_image) {
            (Some(a), _) => Vector2::from(a),
            (None, Some(y)) => cam.axis_for(c.psi.initial, disc0, Vector2::from(y)),
            // Neither given: the optical axis passes through the disc at t = 0.
            (None, None) => disc0,
        };
        cam
    }

    /// The visual servo: arm, camera and ψ schedule (whatever `plant.kind` says; the rendered
    /// sensor and `render` use it to draw the scene).
    pub fn visual_servo(&self) -> VisualServo {
        VisualServo {
            arm: self.arm(),
            camera: self.camera(),
            psi: PsiSchedule { initial: self.camera.psi.initial, events: self.camera.psi.events.clone() },
            theta0: self.theta0(),
            disc_radius: self.arm.disc_radius,
            joints: self.joints(),
        }
    }

    /// The arm's joints: servos and limits.
    pub fn joints(&self) -> smc_control::plant::Joints {
        use smc_control::plant::{JointServo, Joints};
        let s = &self.arm.servo;
        let servo = match s.kind {
            ServoKind::Ideal => JointServo::Ideal,
            ServoKind::FirstOrder => {
                JointServo::FirstOrder { tau: s.tau.unwrap_or(DEFAULT_SERVO_TAU), accel_limit: s.accel_limit }
            }
            ServoKind::Dynamic => {
                let d = smc_control::plant::RigidArm::small(self.arm.l1, self.arm.l2);
                let masses = s.masses.unwrap_or(d.masses);
                let rods = smc_control::plant::RigidArm::rod_inertias([self.arm.l1, self.arm.l2], masses);
                JointServo::Dynamic(smc_control::plant::RigidArm {
                    masses,
                    inertias: s.inertias.unwrap_or(rods),
                    friction: s.friction.unwrap_or(d.friction),
                    kp: s.kp.unwrap_or(d.kp),
                    ki: s.ki.unwrap_or(d.ki),
                    torque_limit: s.torque_limit.unwrap_or(d.torque_limit),
                    gravity: s.gravity.unwrap_or(d.gravity),
                })
            }
        };
        Joints { servo, limits: self.arm.joint_limits }
    }

    /// The loop's timing.
    pub fn timing(&self) -> Timing {
        Timing {
            fps: self.timing.fps,
            latency: self.timing.latency,
            inner_step: self.timing.inner_step,
            duration: self.duration,
            jitter: self.faults.iter().find_map(|f| match *f {
                Fault::LatencyJitter { t0, t1, sigma } => {
                    Some(LatencyJitter { sigma, t0, t1: t1.unwrap_or(f64::INFINITY), seed: self.seed })
                }
                _ => None,
            }),
            frame_jitter: self.faults.iter().find_map(|f| match *f {
                Fault::FrameJitter { t0, t1, sigma } => {
                    Some(FrameJitter { sigma, t0, t1: t1.unwrap_or(f64::INFINITY), seed: self.seed })
                }
                _ => None,
            }),
            loss: LossPolicy {
                coast: self.loss.coast,
                coast_window: self.loss.coast_window,
                resume_after: self.loss.resume_after,
                probe_speed: self.loss.probe_speed,
                reckon: self.loss.reckon,
            },
        }
    }

    /// What an estimating controller accepts of its estimate ([`EstimatorLimits`]): for the
    /// visual servo |u| up to the arm's reach rate (the joint-speed limit times l₁ + l₂, the
    /// fastest the tip can move), else unbounded; cond ≤ 10³.
    pub fn estimator_limits(&self) -> EstimatorLimits {
        let u_max = match self.has_camera() {
            true => self.arm.max_joint_speed * (self.arm.l1 + self.arm.l2),
            false => f64::INFINITY,
        };
        EstimatorLimits { u_max, ..EstimatorLimits::default() }
    }

    /// The tracker's settings.
    pub fn tracker_config(&self) -> TrackerConfig {
        TrackerConfig {
            window: self.tracker.window,
            threshold: self.tracker.threshold,
            follow_size: self.camera.model == CameraModel::Pinhole,
            camera_fixed: self.tracker.camera_fixed.unwrap_or(self.camera.psi.events.is_empty()),
            ..Default::default()
        }
    }

    /// The reference model (4) of `[reference]`, not started (what every controller, and an
    /// agent's observation of y_m, begins from).
    pub fn reference_model(&self) -> ReferenceModel {
        let r = &self.reference;
        let signal = match r {
            ReferenceSpec::Circle(c) => ReferenceSignal::Circle { radius: c.radius, omega: c.omega, phase: c.phase },
            ReferenceSpec::Sine(s) => ReferenceSignal::Sine { amplitude: s.amplitude, omega: s.omega },
            ReferenceSpec::Hold(_) => ReferenceSignal::Hold,
        };
        ReferenceModel::new(DVector::from_row_slice(r.gamma()), signal)
    }

    /// Everything a run needs, as the core's plain types. The one conversion from a scenario:
    /// it validates first, so nothing is defaulted silently.
    pub fn model(&self) -> Result<Model, Error> {
        self.validate().map_err(|m| super::load::invalid(&format!("scenario {}", self.name), &m))?;
        let reference = self.reference_model();
        let (plant, bounds) = match &self.plant {
            PlantSpec::VisualServo(_) => (PlantModel::VisualServo(self.visual_servo()), None),
            PlantSpec::NonlinearMimo(p) => {
                let (plant, bounds) = crate::plant::nonlinear_mimo(p.kp_rotation, p.kp_scale, p.eta0, p.y0);
                (PlantModel::NormalForm(plant), Some(bounds))
            }
            PlantSpec::SisoUnknownSign(p) => {
                let (plant, bounds) = crate::plant::siso(p.kp, p.eta0[0], p.y0[0]);
                (PlantModel::NormalForm(plant), Some(bounds))
            }
        };
        let controller: Box<dyn Controller + Send> = match &self.controller {
            ControllerSpec::SmcRefined(r) => {
                let smc = self.smc_monitor(&r.smc(), reference, bounds)?;
                let t = &self.timing;
                Box::new(
                    SmcRefined::new(smc, r.refinement(), 1.0 / t.fps, t.latency).with_limits(self.estimator_limits()),
                )
            }
            ControllerSpec::Smc(k) | ControllerSpec::FixedS(k) => {
                let c = self.smc_monitor(k, reference, bounds)?;
                match self.controller {
                    ControllerSpec::FixedS(_) => Box::new(c.without_switching()),
                    _ => Box::new(c),
                }
            }
            ControllerSpec::Adaptive(a) => {
                let kp = self.kp_nominal().map_err(Error::input)?;
                Box::new(
                    Adaptive::new(reference, a.gain, a.gamma, &kp)
                        .ok_or_else(|| Error::input("key `controller.kp_nominal`: singular or of the wrong size"))?
                        .with_limits(self.estimator_limits()),
                )
            }
            ControllerSpec::Broyden(b) => Box::new(
                EstimatedJacobian::new(
                    reference,
                    b.gain,
                    JacobianEstimator::Broyden { alpha: b.alpha, min_step: b.min_step, cond_cap: b.cond_cap },
                    b.probe_speed,
                    b.probe_frames,
                    1.0 / self.timing.fps,
                    self.delay_frames(),
                )
                .with_limits(self.estimator_limits()),
            ),
            ControllerSpec::Kalman(k) => Box::new(
                EstimatedJacobian::new(
                    reference,
                    k.gain,
                    JacobianEstimator::Kalman { q: k.q, r: k.r, p0: k.p0 },
                    k.probe_speed,
                    k.probe_frames,
                    1.0 / self.timing.fps,
                    self.delay_frames(),
                )
                .with_limits(self.estimator_limits()),
            ),
            ControllerSpec::Calibrated(k) => {
                let kp = self.kp_nominal().map_err(Error::input)?;
                Box::new(
                    Calibrated::new(reference, k.gain, &kp)
                        .ok_or_else(|| Error::input("key `controller.kp_nominal`: singular or of the wrong size"))?,
                )
            }
        };
        Ok(Model {
            timing: self.timing(),
            plant,
            controller,
            measurement_sigma: self.noise.measurement_px,
            seed: self.seed,
        })
    }

    /// The paper's controller from `smc`'s keys and `[monitor]`.
    fn smc_monitor(
        &self,
        k: &SmcSpec,
        reference: ReferenceModel,
        bounds: Option<crate::control::Bounds>,
    ) -> Result<SmcMonitor, Error> {
        let m = &self.monitor;
        let mut c = SmcMonitor::new(
            reference,
            Modulation { c: k.c, c_d: k.c_d, delta: k.delta },
            UnitVectorControl { epsilon: k.epsilon },
            self.precompensators().map_err(Error::input)?,
            MonitoringFunction::new(m.lambda_m, m.lambda_c, m.offset, m.a0, m.a1),
            k.initial_q,
        )
        .with_order(match m.next {
            MonitorNext::Cycle => crate::control::SwitchOrder::Cycle,
            MonitorNext::BestAligned => crate::control::SwitchOrder::BestAligned,
        });
        if let Some(b) = bounds {
            c = c.with_bounds(Arc::new(b));
        }
        Ok(c)
    }

    /// This scenario with `KEY=VALUE` overrides applied (TOML values, as `--set` takes them),
    /// validated: what the command line's `--set` does, for library users.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Scenario, Error> {
        let table = toml::Table::try_from(self).map_err(|e| Error::input(format!("scenario {}: {e}", self.name)))?;
        from_table(&format!("scenario {}", self.name), table, overrides)
    }

    /// The complete TOML of this scenario (what `scenario show` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Whether the plant is seen by a camera (the visual servo): what rendered measurement needs.
    pub fn has_camera(&self) -> bool {
        matches!(self.plant, PlantSpec::VisualServo(_))
    }

    /// This scenario with a run's own settings (`--seed`, `--duration`, `--tracker`, set after
    /// the overrides), validated.
    pub fn with_run_settings(mut self, s: &RunSettings) -> Result<Scenario, Error> {
        use crate::error::Param;
        if let Some(d) = s.duration {
            if !d.is_finite() || d <= 0.0 {
                return Err(Error::param(Param::Duration, Some(d.to_string()), "must be a positive number of seconds"));
            }
            self.duration = d;
        }
        if let Some(seed) = s.seed {
            self.seed = seed;
        }
        if let Some(t) = s.tracker {
            self.tracker.path = t;
        }
        self.validate().map_err(|m| super::load::invalid(&format!("scenario {}", self.name), &m))?;
        Ok(self)
    }

    /// This scenario with one episode's settings (what an environment draws per episode): set
    /// on the typed scenario, validated once — no TOML round trip.
    pub fn with_episode(&self, s: &EpisodeSettings) -> Result<Scenario, Error> {
        let mut sc = self.clone();
        let bad = |key: &str, v: f64, what: &str| Error::input(format!("episode {key} = {v}: {what}"));
        if let Some(psi) = s.psi {
            if !psi.is_finite() {
                return Err(bad("psi", psi, "must be a finite angle (rad)"));
            }
            sc.camera.psi = PsiSpec { initial: psi, events: Vec::new() };
        }
        if s.radius.is_some() || s.phase.is_some() {
            let ReferenceSpec::Circle(c) = &mut sc.reference else {
                return Err(Error::input(format!(
                    "episode radius/phase: the scenario {}'s reference is not a circle",
                    self.name
                )));
            };
            if let Some(r) = s.radius {
                if !(r.is_finite() && r > 0.0) {
                    return Err(bad("radius", r, "must be a positive number of pixels"));
                }
                c.radius = r;
            }
            if let Some(ph) = s.phase {
                if !ph.is_finite() {
                    return Err(bad("phase", ph, "must be a finite angle (rad)"));
                }
                c.phase = ph;
            }
        }
        if let Some(t0) = s.theta0 {
            if let Some(v) = t0.iter().find(|v| !v.is_finite()) {
                return Err(bad("theta0", *v, "must be finite angles (rad)"));
            }
            sc.arm.theta0 = t0;
        }
        sc.with_run_settings(&s.run)
    }
}

/// One episode's settings of a scenario ([`Scenario::with_episode`]; the environments' draw):
/// the run's own settings and the task's variety. `None` keeps the scenario's value.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpisodeSettings {
    /// The noise seed, the duration and the tracker's path.
    pub run: RunSettings,
    /// A fixed camera angle ψ, rad (the scenario's ψ events dropped).
    pub psi: Option<f64>,
    /// The reference circle's radius R, px.
    pub radius: Option<f64>,
    /// The reference circle's phase, rad.
    pub phase: Option<f64>,
    /// The arm's first pose θ(0), rad.
    pub theta0: Option<[f64; 2]>,
}

/// A run's own settings of a scenario's keys (the command line's `--seed`, `--duration`,
/// `--tracker`; Python's keywords), applied after the overrides.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunSettings {
    /// The noise seed.
    pub seed: Option<u64>,
    /// Simulated time, s.
    pub duration: Option<f64>,
    /// The tracker's path.
    pub tracker: Option<TrackerPathChoice>,
}

/// The plant of a run.
// (One per run, matched on every derivative call: the arm stays inline rather than boxed.)
#[allow(clippy::large_enum_variant)]
#[derive(Clone)]
pub enum PlantModel {
    /// The arm seen by the camera.
    VisualServo(VisualServo),
    /// A plant in the normal form (1)–(2).
    NormalForm(NormalForm),
}

impl PlantModel {
    /// As a trait object.
    pub fn as_plant(&self) -> &dyn Plant {
        match self {
            PlantModel::VisualServo(p) => p,
            PlantModel::NormalForm(p) => p,
        }
    }
}

/// The loop takes the model's plant directly: a `match` per call instead of a virtual one, so
/// the arm's kinematics inline into the integrator.
impl Plant for PlantModel {
    fn dim(&self) -> usize {
        self.as_plant().dim()
    }
    fn initial_state(&self) -> DVector<f64> {
        self.as_plant().initial_state()
    }
    #[inline]
    fn derivative(&self, t: f64, x: &DVector<f64>, u: &DVector<f64>, dx: &mut DVector<f64>) -> Flags {
        match self {
            PlantModel::VisualServo(p) => p.derivative(t, x, u, dx),
            PlantModel::NormalForm(p) => p.derivative(t, x, u, dx),
        }
    }
    fn observe(&self, t: f64, x: &DVector<f64>, switch_times: &[f64]) -> Observation {
        self.as_plant().observe(t, x, switch_times)
    }
    fn constrain(&self, x: &mut DVector<f64>) -> bool {
        self.as_plant().constrain(x)
    }
    fn kinematic_arm(&self) -> Option<&smc_control::kinematics::Arm> {
        self.as_plant().kinematic_arm()
    }
    fn joint_rates(&self, x: &DVector<f64>, u: &DVector<f64>) -> Option<smc_control::plant::JointRates> {
        self.as_plant().joint_rates(x, u)
    }
}

/// One run's configuration as the core's plain types, from [`Scenario::model`]. Holds the
/// controller's state: build a new one for each run.
pub struct Model {
    /// Samples, latency, integration step, duration.
    pub timing: Timing,
    /// The plant.
    pub plant: PlantModel,
    /// The controller (`smc` and `fixed-s` with the plant author's bounds for normal-form
    /// plants).
    pub controller: Box<dyn Controller + Send>,
    /// σ of the ideal sensor's noise.
    pub measurement_sigma: f64,
    /// Seed of every noise stream.
    pub seed: u64,
}
