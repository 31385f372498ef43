//! Dead reckoning through a loss (beyond the paper): the output's motion per command, ẏ ≈ K̂ u,
//! learned from the run, carries a prediction of y while nothing is measured, and the coasting
//! command makes that prediction follow the reference model instead of repeating the last
//! commands along a straight line.
//!
//! For the visual servo ẏ = K_p u (the paper's (21)): K_p is constant for the affine camera and
//! varies slowly through a lens, so a least-squares fit of the measured steps Δy_j = y_j − y_{j−1}
//! against the commands that moved them (u_{j−1−d} T, d the latency in samples) over the last
//! [`MEMORY_S`] s gives K̂ — nothing of the camera is needed, and the fit says itself whether it
//! can be trusted ([`Reckoner::model`]: enough samples, commands in more than one direction, a
//! good fit). The paper's controller never sees K̂: it is used only while the target is lost.
//!
//! While lost, y_pred advances by K̂ u T per sample with the commands that act then; the coasting
//! command is u = K̂⁻¹ (v_m + [`PULL`] (y_m⁺ − y_pred⁺)), v_m the reference model's velocity and
//! ⁺ the values when the command starts acting (the latency's samples ahead), bounded by
//! [`BOUND`] times the larger of the feed-forward K̂⁻¹ v_m and the recent mean command. Only for
//! l = 2 (the image plane); other dimensions coast on the mean of the recent commands.
//! Allocation-free.

use nalgebra::{DVector, Matrix2, SymmetricEigen, Vector2};

/// The fit's memory: the time constant of its exponential forgetting, s.
pub const MEMORY_S: f64 = 1.5;
/// Samples (their forgetting-weighted count) before K̂ is trusted.
pub const MIN_SAMPLES: f64 = 15.0;
/// The commands' spread: the smaller eigenvalue of Σ w wᵀ over the larger must be at least
/// this (commands along one line do not determine K̂).
pub const MIN_SPREAD: f64 = 0.02;
/// The fit's share of the output's motion (1 − residual / Σ‖Δy‖²) must be at least this.
pub const MIN_FIT: f64 = 0.9;
/// How much of the gap between the prediction and the reference a command closes, 1/s.
pub const PULL: f64 = 3.0;
/// The coasting command's bound, times the larger of the feed-forward and the recent mean.
pub const BOUND: f64 = 1.5;
/// Latencies longer than this many samples are not reckoned through.
const MAX_DELAY: usize = 64;

/// The fit and the prediction (see the module docs), stepped once per sample by the servo.
#[derive(Debug, Clone)]
pub struct Reckoner {
    /// Only the image plane (l = 2) is reckoned.
    active: bool,
    period: f64,
    /// Samples between a command's sample and the interval it acts over.
    delay: usize,
    /// The last `delay + 1` commands, oldest first from `head`, with whether the plant limited
    /// them.
    cmds: Vec<(Vector2<f64>, bool)>,
    head: usize,
    /// Commands pushed so far.
    pushed: usize,
    /// The last sample's measured output (None: it was lost).
    prev_y: Option<Vector2<f64>>,
    /// Σ Δy wᵀ, Σ w wᵀ, Σ ‖Δy‖², Σ 1 (forgetting-weighted).
    a: Matrix2<f64>,
    b: Matrix2<f64>,
    e: f64,
    count: f64,
    forget: f64,
    /// The prediction of y while lost (the last measurement while measured).
    y_pred: Option<Vector2<f64>>,
    /// K̂ for the current loss: nothing is learned while lost, so it is fitted once, at the
    /// loss's first sample (None while measured, or without a trusted fit).
    loss_model: Option<Matrix2<f64>>,
    /// The reference model's output at the last sample.
    ym_prev: Option<Vector2<f64>>,
}

fn pair(v: &[f64]) -> Vector2<f64> {
    Vector2::new(v[0], v[1])
}

impl Reckoner {
    /// A reckoner for an output and input of dimension `l`, sampled every `period` s, whose
    /// commands act `latency` s after their sample.
    pub fn new(l: usize, period: f64, latency: f64) -> Self {
        let delay = if period > 0.0 && latency.is_finite() { (latency / period).round().max(0.0) as usize } else { 0 };
        let active = l == 2 && period > 0.0 && period.is_finite() && delay <= MAX_DELAY;
        let delay = delay.min(MAX_DELAY);
        Reckoner {
            active,
            period,
            delay,
            cmds: vec![(Vector2::zeros(), false); delay + 1],
            head: 0,
            pushed: 0,
            prev_y: None,
            a: Matrix2::zeros(),
            b: Matrix2::zeros(),
            e: 0.0,
            count: 0.0,
            forget: if period > 0.0 { (-period / MEMORY_S).exp() } else { 0.0 },
            y_pred: None,
            loss_model: None,
            ym_prev: None,
        }
    }

    /// The command that acted over the last sample interval (`delay` samples before the last
    /// one), if one was sent.
    fn acting(&self) -> Option<(Vector2<f64>, bool)> {
        (self.pushed > self.delay).then(|| self.cmds[self.head])
    }

    /// The sample's measurement (None: lost): the fit learns from a measured step, the
    /// prediction follows the measurement or, while lost, the model.
    pub fn observe(&mut self, y: Option<&[f64]>) {
        if !self.active {
            return;
        }
        let acting = self.acting();
        match y {
            Some(y) => {
                let y = pair(y);
                if let (Some(prev), Some((u, false))) = (self.prev_y, acting) {
                    let (dy, w) = (y - prev, u * self.period);
                    self.a = self.a * self.forget + dy * w.transpose();
                    self.b = self.b * self.forget + w * w.transpose();
                    self.e = self.e * self.forget + dy.norm_squared();
                    self.count = self.count * self.forget + 1.0;
                }
                self.prev_y = Some(y);
                self.y_pred = Some(y);
                self.loss_model = None;
            }
            None => {
                if self.prev_y.take().is_some() {
                    self.loss_model = self.model();
                }
                // Without a trusted model the prediction stands still (and is not used).
                if let (Some(p), Some((u, _)), Some(k)) = (self.y_pred.as_mut(), acting, self.loss_model) {
                    *p += k * u * self.period;
                }
            }
        }
    }

    /// K̂, when the fit can be trusted: enough samples, commands spread over both directions,
    /// the motion explained, and K̂ invertible.
    pub fn model(&self) -> Option<Matrix2<f64>> {
        if !self.active || self.count < MIN_SAMPLES || self.e <= 0.0 {
            return None;
        }
        let eig = SymmetricEigen::new(self.b).eigenvalues;
        let (lo, hi) = (eig.min(), eig.max());
        if !(hi > 0.0 && lo >= MIN_SPREAD * hi) {
            return None;
        }
        let k = self.a * self.b.try_inverse()?;
        // At the least-squares optimum the residual is Σ‖Δy‖² − tr(K̂ Aᵀ).
        let fit = 1.0 - (self.e - (k * self.a.transpose()).trace()) / self.e;
        let scale = k.norm_squared();
        (fit >= MIN_FIT && k.determinant().abs() > 1e-6 * scale && k.iter().all(|v| v.is_finite())).then_some(k)
    }

    /// The coasting command at a lost sample into `out`, given the reference model's output
    /// now and the recent mean command `steady`; false (`out` untouched): no trusted model for
    /// this loss, or nothing to predict from.
    pub fn command(&self, ym: &DVector<f64>, steady: &DVector<f64>, out: &mut DVector<f64>) -> bool {
        if !self.active || ym.len() != 2 || out.len() != 2 || steady.len() != 2 {
            return false;
        }
        let (Some(k), Some(y), Some(ym_prev)) = (self.loss_model, self.y_pred, self.ym_prev) else { return false };
        let Some(k_inv) = k.try_inverse() else { return false };
        let ym = pair(ym.as_slice());
        let v_m = (ym - ym_prev) / self.period;
        // Where the output will be when this command starts acting: the commands already sent
        // act first.
        let mut ahead = y;
        for i in 1..=self.delay.min(self.pushed) {
            let (u, _) = self.cmds[(self.head + self.cmds.len() - i) % self.cmds.len()];
            ahead += k * u * self.period;
        }
        let ym_ahead = ym + v_m * (self.delay as f64 * self.period);
        let ff = k_inv * v_m;
        let mut u = k_inv * (v_m + (ym_ahead - ahead) * PULL);
        let bound = BOUND * ff.norm().max(pair(steady.as_slice()).norm());
        let n = u.norm();
        if !(n.is_finite() && bound.is_finite()) {
            return false;
        }
        if n > bound {
            u *= bound / n;
        }
        out[0] = u[0];
        out[1] = u[1];
        true
    }

    /// The command sent at this sample and the reference model's output there.
    pub fn push(&mut self, u: &DVector<f64>, ym: &DVector<f64>) {
        if !self.active || u.len() != 2 || ym.len() != 2 {
            return;
        }
        let n = self.cmds.len();
        // The ring's oldest entry (at `head`) is replaced by the newest.
        self.cmds[self.head] = (pair(u.as_slice()), false);
        self.head = (self.head + 1) % n;
        self.pushed += 1;
        self.ym_prev = Some(pair(ym.as_slice()));
    }

    /// While lost (the last sample was), with a trusted model: the output at the next sample —
    /// the prediction advanced by the command that acts until then. Call after [`Reckoner::push`].
    pub fn predicted_next(&self) -> Option<[f64; 2]> {
        let (k, y, (u, _)) = (self.loss_model?, self.y_pred?, self.acting()?);
        let p = y + k * u * self.period;
        Some([p[0], p[1]])
    }

    /// The plant limited the last command pushed: its motion teaches nothing.
    pub fn limited(&mut self) {
        if self.pushed > 0 {
            let n = self.cmds.len();
            self.cmds[(self.head + n - 1) % n].1 = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation2;

    /// A plant ẏ = K u sampled at 30 fps with `delay` samples of latency, driven round a circle
    /// by commands with chatter: the learned K̂ is K within 1 %, for either handedness.
    #[test]
    fn the_fit_learns_the_image_jacobian_from_the_run() {
        for (psi, mirror, delay) in [(0.3, false, 1usize), (2.4, true, 2), (-1.7, false, 0), (-3.0, true, 1)] {
            let t = 1.0 / 30.0;
            let r: Matrix2<f64> = Rotation2::new(psi).into_inner();
            let k: Matrix2<f64> = 0.6 * Matrix2::new(1.1, 0.0, 0.0, if mirror { -1.0 } else { 1.0 }) * r;
            let mut rk = Reckoner::new(2, t, delay as f64 * t);
            let mut y = Vector2::new(320.0, 240.0);
            let mut sent: Vec<Vector2<f64>> = Vec::new();
            let mut rng = crate::rng::Rng::new(5, 0);
            for j in 0..90 {
                rk.observe(Some(y.as_slice()));
                let a = j as f64 * t;
                let u = Vector2::new(a.cos(), a.sin()) * 40.0
                    + Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * 20.0;
                rk.push(&DVector::from_column_slice(u.as_slice()), &DVector::from_column_slice(y.as_slice()));
                sent.push(u);
                // The command acting over the next interval is the one sent `delay` samples ago.
                if sent.len() > delay {
                    y += k * sent[sent.len() - 1 - delay] * t;
                }
            }
            let got = rk.model().expect("a trusted model");
            assert!((got - k).norm() <= 0.01 * k.norm(), "ψ {psi}: K̂ {got} vs {k}");
        }
    }

    /// Commands along one line, too few samples, or an output that does not follow the commands
    /// give no model.
    #[test]
    fn an_undetermined_or_poor_fit_is_not_trusted() {
        let t = 1.0 / 30.0;
        let k = Matrix2::new(0.5, -0.2, 0.2, 0.5);
        for case in ["one line", "few", "noise"] {
            let mut rk = Reckoner::new(2, t, t);
            let mut y = Vector2::new(300.0, 200.0);
            let mut rng = crate::rng::Rng::new(9, 1);
            let n = if case == "few" { 10 } else { 90 };
            let mut last = Vector2::zeros();
            for _ in 0..n {
                rk.observe(Some(y.as_slice()));
                let u = match case {
                    "one line" => Vector2::new(1.0, 2.0) * (30.0 + 5.0 * rng.uniform()),
                    _ => Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * 60.0,
                };
                rk.push(&DVector::from_column_slice(u.as_slice()), &DVector::from_column_slice(y.as_slice()));
                y += match case {
                    "noise" => Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * 3.0,
                    _ => k * last * t,
                };
                last = u;
            }
            assert!(rk.model().is_none(), "{case}: {:?}", rk.model());
        }
    }

    /// Through a loss the prediction follows the plant, and the coasting command brings the
    /// predicted output onto a moving reference.
    #[test]
    fn through_a_loss_the_prediction_follows_the_reference() {
        let t = 1.0 / 30.0;
        let k: Matrix2<f64> = Rotation2::<f64>::new(2.0).into_inner() * 0.55;
        let mut rk = Reckoner::new(2, t, t);
        let (mut y, mut sent) = (Vector2::new(330.0, 275.0), Vec::<Vector2<f64>>::new());
        let mut rng = crate::rng::Rng::new(3, 2);
        let ym_at = |a: f64| Vector2::new(330.0 + 50.0 * a.cos(), 275.0 + 50.0 * a.sin());
        let k_inv = k.try_inverse().unwrap();
        let mut worst: f64 = 0.0;
        for j in 0..240 {
            let a = j as f64 * t;
            let lost = (90..180).contains(&j);
            rk.observe((!lost).then_some(y.as_slice()));
            let ym = ym_at(a);
            let mut u = DVector::zeros(2);
            if lost {
                let steady = DVector::from_column_slice((k_inv * (ym_at(a) - ym_at(a - t)) / t).as_slice());
                assert!(rk.command(&DVector::from_column_slice(ym.as_slice()), &steady, &mut u), "sample {j}");
                worst = worst.max((y - ym).norm());
            } else {
                // A tracking law with chatter: the reference's velocity and a pull onto it.
                let v = (ym_at(a + t) - ym) / t + (ym - y) * 3.0;
                let c = k_inv * v + Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * 15.0;
                u.copy_from_slice(c.as_slice());
            }
            rk.push(&u, &DVector::from_column_slice(ym.as_slice()));
            sent.push(Vector2::new(u[0], u[1]));
            if sent.len() > 1 {
                y += k * sent[sent.len() - 2] * t;
            }
        }
        // 3 s along a 50 px circle with nothing measured: within a few px of the reference.
        assert!(worst < 4.0, "the output left the reference by {worst} px while lost");
    }
}
