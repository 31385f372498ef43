//! Planar two-link arm: forward kinematics x = f(θ), the Jacobian J(θ), and the
//! Cartesian→joint mapping v = J(θ)⁻¹u of the paper's (19), made safe near singularities.
//!
//! Pure: no GPU, no I/O. Units: mm, rad, s.

use nalgebra::{Matrix2, Vector2};

/// Geometry and limits of the planar 2-link arm whose base sits at the world origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    /// Length of the first link (shoulder → elbow), mm.
    pub l1: f64,
    /// Length of the second link (elbow → wrist, where the disc is), mm.
    pub l2: f64,
    /// Largest joint speed either joint may be commanded, rad/s.
    pub max_joint_speed: f64,
    /// Below this manipulability |det J| / (l₁ l₂) (= |sin θ₂|) the inverse (19) is replaced
    /// by damped least squares.
    pub singular_threshold: f64,
}

impl Default for Arm {
    fn default() -> Self {
        Arm { l1: 300.0, l2: 250.0, max_joint_speed: 2.0, singular_threshold: 0.05 }
    }
}

/// A joint-velocity command and what had to be done to produce it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCommand {
    /// Joint velocities θ̇, rad/s.
    pub v: Vector2<f64>,
    /// The command exceeded the joint-speed limit and was scaled down (direction kept).
    pub saturated: bool,
    /// The arm was near a singularity and damped least squares was used instead of J⁻¹.
    pub damped: bool,
}

impl Arm {
    /// Forward kinematics x = f(θ): the wrist (disc centre) in world mm.
    pub fn forward(&self, theta: Vector2<f64>) -> Vector2<f64> {
        let (t1, t12) = (theta[0], theta[0] + theta[1]);
        Vector2::new(self.l1 * t1.cos() + self.l2 * t12.cos(), self.l1 * t1.sin() + self.l2 * t12.sin())
    }

    /// Position of the elbow joint in world mm (for drawing the arm).
    pub fn elbow(&self, theta: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.l1 * theta[0].cos(), self.l1 * theta[0].sin())
    }

    /// Manipulator Jacobian J(θ) = ∂f/∂θ of (18).
    pub fn jacobian(&self, theta: Vector2<f64>) -> Matrix2<f64> {
        let (t1, t12) = (theta[0], theta[0] + theta[1]);
        let (s1, c1, s12, c12) = (t1.sin(), t1.cos(), t12.sin(), t12.cos());
        Matrix2::new(-self.l1 * s1 - self.l2 * s12, -self.l2 * s12, self.l1 * c1 + self.l2 * c12, self.l2 * c12)
    }

    /// Manipulability |det J| / (l₁ l₂) = |sin θ₂|, in [0, 1]; 0 at the singularities
    /// (arm stretched or folded).
    pub fn manipulability(&self, theta: Vector2<f64>) -> f64 {
        theta[1].sin().abs()
    }

    /// Cartesian velocity u (mm/s) → joint velocities, the paper's (19) v = J(θ)⁻¹u.
    ///
    /// Near a singularity (manipulability below `singular_threshold`) the inverse is replaced by
    /// damped least squares v = Jᵀ(JJᵀ + μ²I)⁻¹u, with μ² growing smoothly as the arm
    /// approaches the singularity, so there is never a division by zero. The result is then
    /// scaled uniformly so that no joint exceeds `max_joint_speed`.
    pub fn cartesian_to_joint(&self, theta: Vector2<f64>, u: Vector2<f64>) -> JointCommand {
        let (t1, t12) = (theta[0], theta[0] + theta[1]);
        let (s1, c1, s12, c12) = (t1.sin(), t1.cos(), t12.sin(), t12.cos());
        // J(θ) as `Arm::jacobian` computes it (the same sin and cos, the same products).
        let j =
            Matrix2::new(-self.l1 * s1 - self.l2 * s12, -self.l2 * s12, self.l1 * c1 + self.l2 * c12, self.l2 * c12);
        // sin θ₂ = sin(θ₁+θ₂) cos θ₁ − cos(θ₁+θ₂) sin θ₁ from the sines at hand, off libm's
        // sin θ₂ by the rounding of θ₁+θ₂ (half an ulp of it) and a few ulps of 1: when that
        // clears the threshold by more, w ≥ threshold is known without libm's sin, whose value
        // only the damped branch uses. (The run's bytes are those of always calling it.)
        let margin = 1e-12 + 4.0 * f64::EPSILON * (t1.abs() + t12.abs());
        let clear = (s12 * c1 - c12 * s1).abs() >= self.singular_threshold + margin;
        let w = if clear { f64::INFINITY } else { self.manipulability(theta) };
        self.command(j, w, u)
    }

    /// The joint command for u at a pose of Jacobian `j` and manipulability `w` (∞: known to
    /// clear the threshold): [`Arm::cartesian_to_joint`]'s inverse or damped least squares,
    /// then the speed limit.
    fn command(&self, j: Matrix2<f64>, w: f64, u: Vector2<f64>) -> JointCommand {
        let (mut v, damped) = match (w >= self.singular_threshold).then(|| j.try_inverse()).flatten() {
            Some(inv) => (inv * u, false),
            None => {
                // μ grows from 0 at the threshold to μ₀ at the singularity; μ₀ is a fraction of
                // the arm's scale so the damping is dimensionally consistent (mm).
                let mu0 = 0.1 * self.l1.min(self.l2);
                let s = 1.0 - (w / self.singular_threshold).min(1.0);
                let mu2 = (mu0 * s).powi(2).max(1e-9 * self.l1 * self.l2);
                let a = j * j.transpose() + Matrix2::identity() * mu2;
                // a is symmetric positive definite (mu2 > 0), so the inverse exists.
                let inv = a.try_inverse().unwrap_or_else(Matrix2::zeros);
                (j.transpose() * inv * u, true)
            }
        };
        let peak = v.amax();
        let saturated = peak > self.max_joint_speed;
        if saturated {
            v *= self.max_joint_speed / peak;
        }
        JointCommand { v, saturated, damped }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The command is the one computed with libm's sin θ₂ every time (the shortcut decides only
    /// when it cannot change the branch): bit for bit, over angles of any size and around the
    /// singular threshold on both sides.
    #[test]
    fn the_manipulability_shortcut_never_changes_the_command() {
        let arm = Arm::default();
        // The command with J from `Arm::jacobian` and libm's sin θ₂, every time.
        let reference = |theta: Vector2<f64>, u| arm.command(arm.jacobian(theta), arm.manipulability(theta), u);
        let mut rng = crate::rng::Rng::new(19, 1);
        let mut near = 0;
        for k in 0..200_000 {
            let scale = [1.0, 10.0, 1e3, 1e6][(k / 4) % 4];
            let t1 = (rng.uniform() - 0.5) * 2.0 * scale;
            // Every fourth θ₂ within 1e-9 of where |sin θ₂| is the threshold.
            let t2 = match k % 4 == 1 {
                true => {
                    let edge = arm.singular_threshold.asin() + std::f64::consts::PI * (rng.uniform() * 8.0).floor();
                    near += 1;
                    edge + (rng.uniform() - 0.5) * 2e-9
                }
                false => (rng.uniform() - 0.5) * 2.0 * scale,
            };
            let (th, u) = (Vector2::new(t1, t2), Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * 200.0);
            let (got, want) = (arm.cartesian_to_joint(th, u), reference(th, u));
            assert!(
                got.v[0].to_bits() == want.v[0].to_bits()
                    && got.v[1].to_bits() == want.v[1].to_bits()
                    && (got.saturated, got.damped) == (want.saturated, want.damped),
                "θ = {th:?}: {got:?} against {want:?}"
            );
        }
        assert!(near > 40_000);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let arm = Arm::default();
        for &(a, b) in &[(0.3, 1.1), (-2.0, 0.4), (1.7, -2.5), (3.0, 3.0), (0.0, 0.01)] {
            let th = Vector2::new(a, b);
            let j = arm.jacobian(th);
            let h = 1e-6;
            for col in 0..2 {
                let mut d = Vector2::zeros();
                d[col] = h;
                let fd = (arm.forward(th + d) - arm.forward(th - d)) / (2.0 * h);
                for row in 0..2 {
                    assert!((fd[row] - j[(row, col)]).abs() < 1e-5, "J[{row},{col}] at {th:?}");
                }
            }
        }
    }

    #[test]
    fn inverse_round_trip_away_from_singularities() {
        let arm = Arm { max_joint_speed: 1e9, ..Arm::default() };
        let th = Vector2::new(0.6, 2.2);
        let u = Vector2::new(12.0, -7.0);
        let cmd = arm.cartesian_to_joint(th, u);
        assert!(!cmd.damped && !cmd.saturated);
        let back = arm.jacobian(th) * cmd.v;
        assert!((back - u).norm() < 1e-9);
    }

    #[test]
    fn singular_configuration_is_damped_and_finite() {
        let arm = Arm::default();
        for &t2 in &[0.0, 1e-12, std::f64::consts::PI, -1e-4] {
            let cmd = arm.cartesian_to_joint(Vector2::new(0.2, t2), Vector2::new(50.0, 50.0));
            assert!(cmd.damped, "θ₂ = {t2} should be damped");
            assert!(cmd.v.iter().all(|x| x.is_finite()));
            assert!(cmd.v.amax() <= arm.max_joint_speed + 1e-12);
        }
    }

    #[test]
    fn joint_speed_limit_keeps_direction() {
        let arm = Arm::default();
        let th = Vector2::new(0.6, 2.2);
        let u = Vector2::new(5000.0, 3000.0);
        let free = Arm { max_joint_speed: 1e9, ..arm }.cartesian_to_joint(th, u).v;
        let cmd = arm.cartesian_to_joint(th, u);
        assert!(cmd.saturated);
        assert!((cmd.v.amax() - arm.max_joint_speed).abs() < 1e-12);
        assert!((cmd.v.normalize() - free.normalize()).norm() < 1e-12);
    }
}
