//! Validation: every value checked, each message naming its key.

use super::*;

/// Validation helpers: each returns "key: what is wrong (got X)".
/// The largest disc radius accepted, mm: beyond it the disc covers the links it sits on.
const MAX_DISC_RADIUS: f64 = 150.0;

fn finite(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() { Ok(()) } else { Err(format!("key `{key}`: must be a finite number (got {v})")) }
}
fn positive(key: &str, v: f64) -> Result<(), String> {
    finite(key, v)?;
    if v > 0.0 { Ok(()) } else { Err(format!("key `{key}`: must be > 0 (got {v})")) }
}
fn non_negative(key: &str, v: f64) -> Result<(), String> {
    finite(key, v)?;
    if v >= 0.0 { Ok(()) } else { Err(format!("key `{key}`: must be ≥ 0 (got {v})")) }
}
fn probing(speed: f64, frames: usize) -> Result<(), String> {
    positive("controller.probe_speed", speed)?;
    if frames == 0 {
        return Err("key `controller.probe_frames`: must be ≥ 1".into());
    }
    Ok(())
}
fn all_finite(key: &str, vs: &[f64]) -> Result<(), String> {
    vs.iter().enumerate().try_for_each(|(i, v)| finite(&format!("{key}[{i}]"), *v))
}

impl Scenario {
    /// Check every value; the message names the key and what is wrong. A scenario that passes
    /// converts into the core's types ([`Scenario::model`]) without error.
    pub fn validate(&self) -> Result<(), String> {
        if self.name.trim().is_empty() {
            return Err("key `name`: must not be empty".into());
        }
        positive("duration", self.duration)?;
        if self.duration > 1e6 {
            return Err(format!("key `duration`: at most 1e6 s (got {})", self.duration));
        }
        self.validate_timing()?;
        self.validate_arm_and_camera()?;
        for (i, f) in self.faults.iter().enumerate() {
            f.validate(&format!("faults[{i}]"))?;
        }
        for kind in ["latency-jitter", "frame-jitter"] {
            if self.faults.iter().filter(|f| f.kind() == kind).count() > 1 {
                return Err(format!("key `faults`: at most one `{kind}`"));
            }
        }
        if !self.faults.is_empty() && !self.has_camera() {
            return Err("key `faults`: faults act on the camera's images (plant.kind = \"visual-servo\")".into());
        }
        self.validate_reference()?;
        self.validate_controller()?;
        let m = &self.monitor;
        positive("monitor.lambda_m", m.lambda_m)?;
        positive("monitor.lambda_c", m.lambda_c)?;
        non_negative("monitor.offset", m.offset)?;
        positive("monitor.a0", m.a0)?;
        positive("monitor.a1", m.a1)?;
        non_negative("loss.coast", self.loss.coast)?;
        positive("loss.coast_window", self.loss.coast_window)?;
        non_negative("loss.resume_after", self.loss.resume_after)?;
        non_negative("loss.probe_speed", self.loss.probe_speed)?;
        non_negative("noise.measurement_px", self.noise.measurement_px)?;
        non_negative("noise.image_sigma", self.noise.image_sigma)?;
        if let Some(w) = self.noise.full_well {
            positive("noise.full_well", w)?;
            if !(100.0..=1e7).contains(&w) {
                return Err(format!("key `noise.full_well`: must be 100–10 000 000 e⁻ (got {w})"));
            }
        }
        if let Some(r) = self.noise.read_noise {
            non_negative("noise.read_noise", r)?;
            if r > 1000.0 {
                return Err(format!("key `noise.read_noise`: at most 1000 e⁻ rms (got {r})"));
            }
        }
        if self.noise.model == NoiseModel::Gaussian
            && (self.noise.full_well.is_some() || self.noise.read_noise.is_some())
        {
            return Err("key `noise.model`: `full_well` and `read_noise` need model = \"poisson-gaussian\"".into());
        }
        if let Some(e) = self.noise.exposure {
            positive("noise.exposure", e)?;
            if e > 1.0 {
                return Err(format!("key `noise.exposure`: at most 1 s (got {e})"));
            }
            if self.faults.iter().any(|f| f.kind() == "blur") {
                return Err("key `noise.exposure`: a `blur` fault sets the exposure itself; use one of them".into());
            }
        }
        if let Some(r) = self.noise.exposure_ref {
            positive("noise.exposure_ref", r)?;
            if r > 10.0 {
                return Err(format!("key `noise.exposure_ref`: at most 10 s (got {r})"));
            }
            if self.noise.model != NoiseModel::PoissonGaussian || self.noise.exposure.is_none() {
                return Err("key `noise.exposure_ref`: needs model = \"poisson-gaussian\" and an `exposure`".into());
            }
        }
        if self.noise.model == NoiseModel::PoissonGaussian && self.tracker.path == TrackerPathChoice::Gpu {
            return Err(
                "key `tracker.path`: a Poisson–Gaussian sensor's noise is added on the CPU; use \"cpu\" or \"auto\""
                    .into(),
            );
        }
        if self.noise.image_sigma > 128.0 {
            return Err(format!("key `noise.image_sigma`: at most 128 grey levels (got {})", self.noise.image_sigma));
        }
        crate::vision::tracker::check_window(self.tracker.window, Some((self.camera.width, self.camera.height)))
            .map_err(|m| format!("key `tracker.window`: {m}"))?;
        self.validate_plant()
    }

    fn validate_timing(&self) -> Result<(), String> {
        let t = &self.timing;
        positive("timing.fps", t.fps)?;
        if t.fps > 10_000.0 {
            return Err(format!("key `timing.fps`: at most 10000 (got {})", t.fps));
        }
        non_negative("timing.latency", t.latency)?;
        positive("timing.inner_step", t.inner_step)?;
        if t.inner_step > 1.0 / t.fps {
            return Err(format!("key `timing.inner_step`: must not exceed the frame period 1/fps = {} s", 1.0 / t.fps));
        }
        Ok(())
    }

    /// A perspective camera's tilt and lens: finite, the tilt below 60°, and the lens one-to-one
    /// over the frame (its distorted radius increasing out to past the frame's corners, where
    /// Brown–Conrady folds back for strong coefficients and no pixel has one world point).
    fn validate_lens(&self) -> Result<(), String> {
        let c = &self.camera;
        all_finite("camera.tilt", &c.tilt)?;
        all_finite("camera.distortion", &c.distortion)?;
        if c.model == CameraModel::Affine {
            if c.tilt != [0.0; 2] || c.distortion != [0.0; 5] {
                return Err(
                    "key `camera.model`: `tilt` and `distortion` need model = \"pinhole\" (the affine camera has neither)".into(),
                );
            }
            return Ok(());
        }
        for (i, a) in c.tilt.iter().enumerate() {
            if a.abs() >= 60f64.to_radians() {
                return Err(format!("key `camera.tilt[{i}]`: must be within ±60° (±1.047 rad) (got {a})"));
            }
        }
        let [k1, k2, _, _, k3] = c.distortion;
        let (fx, fy) = (c.f0 * c.alpha[0], c.f0 * c.alpha[1]);
        let (w, h) = (c.width as f64, c.height as f64);
        let [cx, cy] = c.centre.unwrap_or([w / 2.0, h / 2.0]);
        // The farthest corner from the principal point, in distorted normalised coordinates
        // (tilt does not change this: the lens acts in the camera's own coordinates), with 10 %.
        let reach = 1.1
            * [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
                .iter()
                .map(|&(x, y)| (((x - cx) / fx).powi(2) + ((y - cy) / fy).powi(2)).sqrt())
                .fold(0.0, f64::max);
        // Walk the undistorted radius out until its image passes the reach; the lens must keep
        // stretching outward all the way (d r_d / d r > 0).
        let mut r = 0.0;
        while r * (1.0 + r * r * (k1 + r * r * (k2 + r * r * k3))) < reach {
            let r2 = r * r;
            let slope = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2 + 7.0 * k3 * r2 * r2 * r2;
            if slope <= 0.05 || r > 10.0 {
                return Err(format!(
                    "key `camera.distortion`: the lens folds back at normalised radius {r:.3}, inside the frame (which reaches {reach:.3}): no one-to-one image there"
                ));
            }
            r += 1e-3;
        }
        Ok(())
    }

    fn validate_arm_and_camera(&self) -> Result<(), String> {
        self.validate_arm()?;
        self.validate_servo()?;
        self.validate_camera()?;
        self.validate_psi_events()
    }

    fn validate_arm(&self) -> Result<(), String> {
        let a = &self.arm;
        positive("arm.l1", a.l1)?;
        positive("arm.l2", a.l2)?;
        all_finite("arm.theta0", &a.theta0)?;
        positive("arm.max_joint_speed", a.max_joint_speed)?;
        positive("arm.singular_threshold", a.singular_threshold)?;
        positive("arm.disc_radius", a.disc_radius)?;
        if a.disc_radius > MAX_DISC_RADIUS {
            return Err(format!("key `arm.disc_radius`: at most {MAX_DISC_RADIUS} mm (got {})", a.disc_radius));
        }
        if a.singular_threshold >= 1.0 {
            return Err("key `arm.singular_threshold`: must be < 1 (it is a bound on |sin θ₂|)".into());
        }
        if a.servo.kind != ServoKind::Dynamic && a.servo.dynamic_keys_set() {
            return Err("key `arm.servo.kind`: masses, inertias, friction, kp, ki, torque_limit and gravity need kind = \"dynamic\"".into());
        }
        if let Some(lim) = &a.joint_limits {
            for (i, [lo, hi]) in lim.iter().enumerate() {
                let key = format!("arm.joint_limits[{i}]");
                all_finite(&key, &[*lo, *hi])?;
                if lo >= hi {
                    return Err(format!("key `{key}`: lo must be below hi (got [{lo}, {hi}])"));
                }
                if !(*lo..=*hi).contains(&a.theta0[i]) {
                    return Err(format!(
                        "key `{key}`: θ(0) = {} rad (arm.theta0[{i}]) is outside [{lo}, {hi}]",
                        a.theta0[i]
                    ));
                }
            }
        }
        Ok(())
    }

    fn validate_servo(&self) -> Result<(), String> {
        let a = &self.arm;
        match a.servo.kind {
            ServoKind::Ideal | ServoKind::Dynamic => {
                if a.servo.tau.is_some() || a.servo.accel_limit.is_some() {
                    return Err("key `arm.servo.kind`: `tau` and `accel_limit` need kind = \"first-order\"".into());
                }
                let sv = &a.servo;
                for (key, v) in [
                    ("masses", sv.masses),
                    ("inertias", sv.inertias),
                    ("kp", sv.kp),
                    ("ki", sv.ki),
                    ("torque_limit", sv.torque_limit),
                ] {
                    if let Some(v) = v {
                        positive(&format!("arm.servo.{key}[0]"), v[0])?;
                        positive(&format!("arm.servo.{key}[1]"), v[1])?;
                    }
                }
                if let Some(f) = sv.friction {
                    non_negative("arm.servo.friction[0]", f[0])?;
                    non_negative("arm.servo.friction[1]", f[1])?;
                }
                if let Some(g) = sv.gravity {
                    non_negative("arm.servo.gravity", g)?;
                }
            }
            ServoKind::FirstOrder => {
                // (Optional, default 0.05 s: so that `kind` can be set before `tau`, one key at a
                // time, as the Python API does.)
                let tau = a.servo.tau.unwrap_or(DEFAULT_SERVO_TAU);
                positive("arm.servo.tau", tau)?;
                if tau > 10.0 {
                    return Err(format!("key `arm.servo.tau`: at most 10 s (got {tau})"));
                }
                if let Some(m) = a.servo.accel_limit {
                    positive("arm.servo.accel_limit", m)?;
                }
            }
        }
        Ok(())
    }

    fn validate_camera(&self) -> Result<(), String> {
        let c = &self.camera;
        positive("camera.f0", c.f0)?;
        positive("camera.z0", c.z0)?;
        positive("camera.alpha[0]", c.alpha[0])?;
        positive("camera.alpha[1]", c.alpha[1])?;
        for (k, v) in [("camera.width", c.width), ("camera.height", c.height)] {
            if !(16..=8192).contains(&v) {
                return Err(format!("key `{k}`: must be in 16..=8192 px (got {v})"));
            }
        }
        for (k, p) in [
            ("camera.centre", c.centre),
            ("camera.axis_world", c.axis_world),
            ("camera.initial_image", c.initial_image),
        ] {
            if let Some(p) = p {
                all_finite(k, &p)?;
            }
        }
        if c.axis_world.is_some() && c.initial_image.is_some() {
            return Err("camera: give `axis_world` or `initial_image`, not both".into());
        }
        self.validate_lens()?;
        finite("camera.psi.initial", c.psi.initial)
    }

    /// The ψ events: finite, in order (by time; the switch-triggered ones by switch).
    fn validate_psi_events(&self) -> Result<(), String> {
        let c = &self.camera;
        let mut last_t = 0.0f64;
        let mut last_switch = 0usize;
        for (i, ev) in c.psi.events.iter().enumerate() {
            let key = format!("camera.psi.events[{i}]");
            match *ev {
                PsiEvent::Step { t, to } => {
                    non_negative(&format!("{key}.t"), t)?;
                    finite(&format!("{key}.to"), to)?;
                    if t < last_t {
                        return Err(format!("key `{key}.t`: events out of order ({t} < {last_t})"));
                    }
                    last_t = t;
                }
                PsiEvent::Ramp { t0, t1, to } => {
                    non_negative(&format!("{key}.t0"), t0)?;
                    finite(&format!("{key}.t1"), t1)?;
                    finite(&format!("{key}.to"), to)?;
                    if t1 <= t0 {
                        return Err(format!("key `{key}.t1`: must be > t0 ({t1} ≤ {t0})"));
                    }
                    if t0 < last_t {
                        return Err(format!("key `{key}.t0`: events out of order ({t0} < {last_t})"));
                    }
                    last_t = t1;
                }
                PsiEvent::AfterSwitch { switch, delay, to } => {
                    non_negative(&format!("{key}.delay"), delay)?;
                    finite(&format!("{key}.to"), to)?;
                    if switch == 0 {
                        return Err(format!("key `{key}.switch`: switches count from 1"));
                    }
                    if switch < last_switch {
                        return Err(format!("key `{key}.switch`: events out of order ({switch} < {last_switch})"));
                    }
                    last_switch = switch;
                }
            }
        }
        Ok(())
    }

    fn validate_reference(&self) -> Result<(), String> {
        let gamma = self.reference.gamma();
        if gamma.is_empty() {
            return Err("key `reference.gamma`: must not be empty (its length is the output dimension)".into());
        }
        for (i, g) in gamma.iter().enumerate() {
            positive(&format!("reference.gamma[{i}]"), *g)?;
        }
        match &self.reference {
            ReferenceSpec::Circle(c) => {
                non_negative("reference.radius", c.radius)?;
                finite("reference.phase", c.phase)?;
                finite("reference.omega", c.omega)
            }
            ReferenceSpec::Sine(s) => {
                finite("reference.amplitude", s.amplitude)?;
                finite("reference.omega", s.omega)
            }
            ReferenceSpec::Hold(_) => Ok(()),
        }
    }

    fn validate_controller(&self) -> Result<(), String> {
        let k = match &self.controller {
            ControllerSpec::Smc(k) | ControllerSpec::FixedS(k) => k.clone(),
            ControllerSpec::SmcRefined(r) => {
                positive("controller.settle", r.settle)?;
                if r.memory.is_nan() || r.memory <= 0.0 {
                    return Err(format!("key `controller.memory`: must be > 0 s or inf (got {})", r.memory));
                }
                positive("controller.gain", r.gain)?;
                if !(r.fallback > 0.0 && r.fallback < 1.0) {
                    return Err(format!("key `controller.fallback`: must be in (0, 1) (got {})", r.fallback));
                }
                if !(r.max_cond.is_finite() && r.max_cond >= 1.0) {
                    return Err(format!("key `controller.max_cond`: must be ≥ 1 (got {})", r.max_cond));
                }
                non_negative("controller.min_excitation", r.min_excitation)?;
                r.smc()
            }
            ControllerSpec::Calibrated(c) => {
                positive("controller.gain", c.gain)?;
                finite("controller.psi_nominal", c.psi_nominal)?;
                return self.kp_nominal().map(|_| ());
            }
            ControllerSpec::Adaptive(a) => {
                positive("controller.gain", a.gain)?;
                positive("controller.gamma", a.gamma)?;
                finite("controller.psi_nominal", a.psi_nominal)?;
                return self.kp_nominal().map(|_| ());
            }
            ControllerSpec::Broyden(b) => {
                positive("controller.gain", b.gain)?;
                positive("controller.alpha", b.alpha)?;
                non_negative("controller.min_step", b.min_step)?;
                positive("controller.cond_cap", b.cond_cap)?;
                return probing(b.probe_speed, b.probe_frames);
            }
            ControllerSpec::Kalman(k) => {
                positive("controller.gain", k.gain)?;
                non_negative("controller.q", k.q)?;
                positive("controller.r", k.r)?;
                positive("controller.p0", k.p0)?;
                return probing(k.probe_speed, k.probe_frames);
            }
        };
        positive("controller.c", k.c)?;
        positive("controller.c_d", k.c_d)?;
        non_negative("controller.delta", k.delta)?;
        non_negative("controller.epsilon", k.epsilon)?;
        let set = self.precompensators()?;
        if set.dim() != self.dim() {
            return Err(format!(
                "key `controller.precompensators`: matrices are {0}×{0} but the output dimension (length of reference.gamma) is {1}",
                set.dim(),
                self.dim()
            ));
        }
        if k.initial_q >= set.len() {
            return Err(format!("key `controller.initial_q`: {} but the set has {} matrices", k.initial_q, set.len()));
        }
        Ok(())
    }

    fn validate_plant(&self) -> Result<(), String> {
        match &self.plant {
            PlantSpec::VisualServo(_) => {}
            PlantSpec::NonlinearMimo(p) => {
                finite("plant.kp_rotation", p.kp_rotation)?;
                positive("plant.kp_scale[0]", p.kp_scale[0])?;
                positive("plant.kp_scale[1]", p.kp_scale[1])?;
                all_finite("plant.eta0", &p.eta0)?;
                all_finite("plant.y0", &p.y0)?;
            }
            PlantSpec::SisoUnknownSign(p) => {
                finite("plant.kp", p.kp)?;
                if p.kp == 0.0 {
                    return Err("key `plant.kp`: must not be 0 (det K_p ≠ 0, (A1))".into());
                }
                all_finite("plant.eta0", &p.eta0)?;
                all_finite("plant.y0", &p.y0)?;
            }
        }
        let want = self.plant.dim();
        if self.dim() != want {
            return Err(format!(
                "key `reference.gamma`: the {} plant has l = {want} outputs (got {} values)",
                self.plant.kind(),
                self.dim()
            ));
        }
        Ok(())
    }
}
