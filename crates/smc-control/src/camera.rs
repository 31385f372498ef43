//! The fixed, uncalibrated camera of the paper's (21): y = K_p x + y₀ with
//! K_p = f₀/(f₀+z₀) · diag(α₁, α₂) · R(ψ), and the schedule ψ(t) of its rotation about the
//! optical axis.
//!
//! Pure: no GPU, no I/O. Units: world mm, image px, rad.

use nalgebra::{Matrix2, Vector2};

/// Rotation matrix R(a) = [cos a, −sin a; sin a, cos a].
pub fn rotation(a: f64) -> Matrix2<f64> {
    let (s, c) = a.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// Intrinsics and placement of the camera. The optical axis meets the workspace at the world
/// point `axis_world` and the image at `centre` (the principal point); ψ rotates the image
/// about that point, so y₀ = centre − K_p · axis_world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length f₀, mm.
    pub f0: f64,
    /// Depth z₀ from the camera to the workspace plane, mm.
    pub z0: f64,
    /// Scaling factors (α₁, α₂), px/mm.
    pub alpha: [f64; 2],
    /// Image size in pixels (width, height).
    pub size: [u32; 2],
    /// Principal point c in px (where the optical axis meets the image).
    pub centre: Vector2<f64>,
    /// World point x_c (mm) on the optical axis.
    pub axis_world: Vector2<f64>,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            f0: 6.0,
            z0: 1000.0,
            alpha: [119.0, 102.0],
            size: [640, 480],
            centre: Vector2::new(320.0, 240.0),
            axis_world: Vector2::zeros(),
        }
    }
}

/// The affine camera map world mm → image px at one camera angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// K_p of (21), px/mm.
    pub kp: Matrix2<f64>,
    /// y₀ of (21), px.
    pub y0: Vector2<f64>,
}

impl Projection {
    /// y = K_p x + y₀ (21).
    pub fn project(&self, x: Vector2<f64>) -> Vector2<f64> {
        self.kp * x + self.y0
    }
}

impl Camera {
    /// The scalar f₀/(f₀+z₀).
    pub fn scale(&self) -> f64 {
        self.f0 / (self.f0 + self.z0)
    }

    /// K_p = f₀/(f₀+z₀) · diag(α₁, α₂) · R(ψ) (21).
    pub fn kp(&self, psi: f64) -> Matrix2<f64> {
        let d = Matrix2::new(self.alpha[0], 0.0, 0.0, self.alpha[1]);
        d * rotation(psi) * self.scale()
    }

    /// The projection at angle ψ: K_p(ψ) and y₀ = c − K_p x_c.
    pub fn projection(&self, psi: f64) -> Projection {
        let kp = self.kp(psi);
        Projection { kp, y0: self.centre - kp * self.axis_world }
    }

    /// |K_p⁻¹| (spectral norm), the tightest c admissible in (A1)(ii); independent of ψ.
    pub fn kp_inverse_norm(&self) -> f64 {
        1.0 / (self.scale() * self.alpha[0].min(self.alpha[1]))
    }

    /// The axis point x_c that puts the world point `x` at image point `y` at angle ψ.
    pub fn axis_for(&self, psi: f64, x: Vector2<f64>, y: Vector2<f64>) -> Vector2<f64> {
        // y = K_p (x − x_c) + c  ⇒  x_c = x − K_p⁻¹ (y − c); K_p is invertible (α, f₀ > 0).
        let inv = self.kp(psi).try_inverse().unwrap_or_else(Matrix2::identity);
        x - inv * (y - self.centre)
    }
}

/// One change of the camera angle (in a scenario file: one `[[camera.psi.events]]` entry,
/// `kind = "step" | "ramp" | "after-switch"`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PsiEvent {
    /// ψ jumps to `to` at time `t`.
    Step {
        /// When, s.
        t: f64,
        /// The new angle, rad.
        to: f64,
    },
    /// ψ moves linearly from its value at `t0` to `to` at `t1`.
    Ramp {
        /// Start of the ramp, s.
        t0: f64,
        /// End of the ramp, s.
        t1: f64,
        /// The angle reached at `t1`, rad.
        to: f64,
    },
    /// ψ jumps to `to` a time `delay` after the monitor's `switch`-th switch (1 = first).
    AfterSwitch {
        /// Which switch (1 = the first).
        switch: usize,
        /// Time after that switch, s.
        delay: f64,
        /// The new angle, rad.
        to: f64,
    },
}

/// ψ(t): an initial angle followed by events in time order. Switch-triggered events are
/// placed on the time line once the switch has happened.
#[derive(Debug, Clone, PartialEq)]
pub struct PsiSchedule {
    /// ψ(0), rad.
    pub initial: f64,
    /// Changes of ψ, in time order.
    pub events: Vec<PsiEvent>,
}

impl PsiSchedule {
    /// A camera that never moves.
    pub fn constant(psi: f64) -> Self {
        PsiSchedule { initial: psi, events: Vec::new() }
    }

    /// ψ at time `t`, given the times of the monitor's switches so far (`switch_times[0]` is
    /// the first switch). Events apply in the order listed; a switch-triggered event whose
    /// switch has not happened yet (or whose time is still ahead) is skipped, as are the
    /// events after it, since they are listed as coming later.
    pub fn at(&self, t: f64, switch_times: &[f64]) -> f64 {
        let mut psi = self.initial;
        for ev in &self.events {
            match *ev {
                PsiEvent::Step { t: ts, to } => {
                    if t < ts {
                        break;
                    }
                    psi = to;
                }
                PsiEvent::Ramp { t0, t1, to } => {
                    if t < t0 {
                        break;
                    }
                    if t >= t1 {
                        psi = to;
                    } else {
                        let s = (t - t0) / (t1 - t0);
                        return psi + s * (to - psi);
                    }
                }
                PsiEvent::AfterSwitch { switch, delay, to } => {
                    let Some(&ts) = switch.checked_sub(1).and_then(|i| switch_times.get(i)) else {
                        break;
                    };
                    if t < ts + delay {
                        break;
                    }
                    psi = to;
                }
            }
        }
        psi
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn paper_numbers() {
        let cam = Camera::default();
        assert!((cam.kp_inverse_norm() - 1.644).abs() < 1e-3);
        let kp = cam.kp(0.0);
        assert!((kp[(0, 0)] - 6.0 / 1006.0 * 119.0).abs() < 1e-12);
        assert!((kp[(1, 1)] - 6.0 / 1006.0 * 102.0).abs() < 1e-12);
    }

    #[test]
    fn axis_point_maps_to_centre_and_target_to_target() {
        let cam = Camera::default();
        let x = Vector2::new(12.0, 253.0);
        let want = Vector2::new(330.0, 275.0);
        for &psi in &[0.0, FRAC_PI_2, PI, 2.3, -1.0] {
            let axis = cam.axis_for(psi, x, want);
            let p = Camera { axis_world: axis, ..cam }.projection(psi);
            assert!((p.project(x) - want).norm() < 1e-9);
            assert!((p.project(axis) - cam.centre).norm() < 1e-9);
        }
    }

    #[test]
    fn schedule_steps_ramps_and_switch_triggers() {
        let s = PsiSchedule {
            initial: 1.0,
            events: vec![
                PsiEvent::Step { t: 2.0, to: 2.0 },
                PsiEvent::Ramp { t0: 4.0, t1: 6.0, to: 4.0 },
                PsiEvent::AfterSwitch { switch: 2, delay: 0.5, to: 0.0 },
            ],
        };
        assert_eq!(s.at(1.9, &[]), 1.0);
        assert_eq!(s.at(2.0, &[]), 2.0);
        assert!((s.at(5.0, &[]) - 3.0).abs() < 1e-12);
        assert_eq!(s.at(7.0, &[1.0]), 4.0);
        assert_eq!(s.at(7.0, &[1.0, 6.8]), 4.0);
        assert_eq!(s.at(7.3, &[1.0, 6.8]), 0.0);
    }
}
