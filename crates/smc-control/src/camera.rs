//! The fixed, uncalibrated camera of the paper's (21): y = K_p x + y₀ with
//! K_p = f₀/(f₀+z₀) · diag(α₁, α₂) · R(ψ), and the schedule ψ(t) of its rotation about the
//! optical axis. Beyond the paper, a perspective camera ([`Lens`]): tilted off the workspace
//! normal, with Brown–Conrady lens distortion in OpenCV's convention ([`Pinhole`]).
//!
//! Pure: no GPU, no I/O. Units: world mm, image px, rad. Pixel (i, j) has its centre at
//! (i + ½, j + ½) — OpenCV's is at (i, j), so an OpenCV pixel coordinate is ours − ½.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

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
    /// None: the paper's affine camera (21). Some: a perspective camera ([`Lens`]).
    pub lens: Option<Lens>,
    /// The image is mirrored (its rows read out bottom up about the principal point): a camera
    /// whose world's z axis points *toward* it, a mirror in the path, a flipped sensor.
    /// K_p = f₀/(f₀+z₀) · diag(α₁, −α₂) · R(ψ), det K_p < 0 — beyond the paper's (21), which no
    /// rotation S_q of the paper's 𝒬 handles ([`crate::control::PreCompensators::with_reflections`]).
    pub mirror: bool,
}

/// A perspective camera's pose and lens (`camera.model = "pinhole"`). Its optical centre is at
/// height f₀ + z₀ above the workspace plane — the depth the affine model's scale f₀/(f₀+z₀)
/// stands for — and its optical axis meets the plane at x_c, as the affine camera's does. The
/// focal lengths are f₀α₁ and f₀α₂ px, the principal point `Camera::centre`: untilted and
/// undistorted it is the affine camera exactly (to rounding).
///
/// Orientation, world to camera: R = R_z(ψ) · R_y(b) · R_x(a) for `tilt = [a, b]` — tilted
/// about the camera's x axis by a, then about its y axis by b, then turned by ψ about its own
/// optical axis (so ψ keeps its meaning and the point x_c stays put). The world frame is the
/// workspace's (x, y) with z pointing away from the camera (so R is a rotation and the image is
/// not mirrored, as in (21)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    /// Tilt [a, b] of the optical axis from the workspace normal, rad (about the camera's x,
    /// then its y axis).
    pub tilt: [f64; 2],
    /// Brown–Conrady [k1, k2, p1, p2, k3] on normalised coordinates, OpenCV's order.
    pub distortion: [f64; 5],
}

/// The perspective map world mm → image px at one camera angle (see [`Lens`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// World → camera rotation R (OpenCV's rvec is its Rodrigues vector).
    pub rot: Matrix3<f64>,
    /// Camera coordinates of the world origin: X_c = R X_w + t (OpenCV's tvec).
    pub t: Vector3<f64>,
    /// Focal lengths (f_x, f_y), px.
    pub f: [f64; 2],
    /// Principal point (c_x, c_y) in our pixel convention (OpenCV's is this − ½).
    pub c: [f64; 2],
    /// [k1, k2, p1, p2, k3].
    pub dist: [f64; 5],
}

/// Rotation about x by a.
fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about y by b.
fn rot_y(b: f64) -> Matrix3<f64> {
    let (s, c) = b.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about z by ψ.
fn rot_z(p: f64) -> Matrix3<f64> {
    let (s, c) = p.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl Pinhole {
    /// Brown–Conrady: normalised undistorted (x', y') → distorted (x'', y'') (OpenCV's model).
    pub fn distort(&self, n: Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.dist;
        let (x, y) = (n[0], n[1]);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The inverse of [`Pinhole::distort`] by fixed-point iteration (as OpenCV's
    /// `undistortPoints`), to 1e-12 or 200 steps.
    pub fn undistort(&self, d: Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.dist;
        let mut n = d;
        for _ in 0..200 {
            let (x, y) = (n[0], n[1]);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let tx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let ty = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let next = Vector2::new((d[0] - tx) / radial, (d[1] - ty) / radial);
            let step = (next - n).norm();
            n = next;
            if step < 1e-12 {
                break;
            }
        }
        n
    }

    /// The pixel of world point (x, y, 0), or None behind the camera.
    pub fn try_project(&self, x: Vector2<f64>) -> Option<Vector2<f64>> {
        let xc = self.rot * Vector3::new(x[0], x[1], 0.0) + self.t;
        if xc[2] <= 1e-9 {
            return None;
        }
        let d = self.distort(Vector2::new(xc[0] / xc[2], xc[1] / xc[2]));
        Some(Vector2::new(self.f[0] * d[0] + self.c[0], self.f[1] * d[1] + self.c[1]))
    }

    /// The world point (x, y, 0) seen at pixel `p` (the ray through it met with the plane), or
    /// None when the ray misses the plane in front of the camera.
    pub fn unproject(&self, p: Vector2<f64>) -> Option<Vector2<f64>> {
        let d = Vector2::new((p[0] - self.c[0]) / self.f[0], (p[1] - self.c[1]) / self.f[1]);
        let n = self.undistort(d);
        let rt = self.rot.transpose();
        let centre = -(rt * self.t);
        let ray = rt * Vector3::new(n[0], n[1], 1.0);
        if ray[2].abs() < 1e-12 {
            return None;
        }
        let l = -centre[2] / ray[2];
        (l > 0.0).then(|| Vector2::new(centre[0] + l * ray[0], centre[1] + l * ray[1]))
    }

    /// OpenCV's `rvec`: the Rodrigues vector of R.
    pub fn rvec(&self) -> [f64; 3] {
        let r = nalgebra::Rotation3::from_matrix_unchecked(self.rot);
        let v = r.scaled_axis();
        [v[0], v[1], v[2]]
    }

    /// OpenCV's camera matrix (its pixel convention: centres at integers).
    pub fn camera_matrix(&self) -> [[f64; 3]; 3] {
        [[self.f[0], 0.0, self.c[0] - 0.5], [0.0, self.f[1], self.c[1] - 0.5], [0.0, 0.0, 1.0]]
    }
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
            lens: None,
            mirror: false,
        }
    }
}

/// The camera map world mm → image px at one camera angle: the affine (21), or a perspective
/// camera ([`Pinhole`]), whose `kp`, `y0` are then its linearisation at the optical axis (a
/// scale for whoever needs one; [`Projection::project`] is the map).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// K_p of (21), px/mm.
    pub kp: Matrix2<f64>,
    /// y₀ of (21), px.
    pub y0: Vector2<f64>,
    /// The perspective camera, if it is one.
    pub pinhole: Option<Pinhole>,
}

/// Points on a disc's rim for its image's centroid. The inscribed polygon's moments converge
/// as h², h⁴, … in the angle step h (the chord rule is odd in h, so only even powers remain);
/// one Richardson step over these points and every second one leaves O(h⁴): for discs of
/// 5–60 mm under tilts to 29° and k₁ from −0.3 to 0.2, at most 8·10⁻⁷ px from the curve's
/// centroid (the plain 512-point polygon: up to 2·10⁻⁵ px), at a quarter of its projections.
const RIM_POINTS: usize = 128;

impl Projection {
    /// The affine projection y = K_p x + y₀ (21).
    pub fn affine(kp: Matrix2<f64>, y0: Vector2<f64>) -> Self {
        Projection { kp, y0, pinhole: None }
    }

    /// y = K_p x + y₀ (21), or the perspective camera's pixel (far behind the camera: the
    /// linearisation's, so that a caller always gets a finite point).
    pub fn project(&self, x: Vector2<f64>) -> Vector2<f64> {
        match &self.pinhole {
            None => self.kp * x + self.y0,
            Some(p) => p.try_project(x).unwrap_or_else(|| self.kp * x + self.y0),
        }
    }

    /// The world point seen at pixel `p` (None: its ray misses the plane).
    pub fn unproject(&self, p: Vector2<f64>) -> Option<Vector2<f64>> {
        match &self.pinhole {
            None => self.kp.try_inverse().map(|inv| inv * (p - self.y0)),
            Some(c) => c.unproject(p),
        }
    }

    /// ∂y/∂x at world point x: K_p, or the perspective camera's local one.
    pub fn local_kp(&self, x: Vector2<f64>) -> Matrix2<f64> {
        match &self.pinhole {
            None => self.kp,
            Some(_) => {
                let h = 1e-3;
                let dx = (self.project(x + Vector2::new(h, 0.0)) - self.project(x - Vector2::new(h, 0.0))) / (2.0 * h);
                let dy = (self.project(x + Vector2::new(0.0, h)) - self.project(x - Vector2::new(0.0, h))) / (2.0 * h);
                Matrix2::from_columns(&[dx, dy])
            }
        }
    }

    /// The centroid of the image of the disc of `radius` (mm) centred at `centre`: what a
    /// perfect moment tracker measures. Affine: K_p centre + y₀ exactly; perspective: the
    /// area centroid of its projected rim (Green's theorem on polygons of 128 and 64 of its
    /// points, extrapolated: `RIM_POINTS`), which under tilt is not the projected centre
    /// (Heikkilä 2000).
    pub fn disc_centroid(&self, centre: Vector2<f64>, radius: f64) -> Vector2<f64> {
        if self.pinhole.is_none() || radius <= 0.0 {
            return self.project(centre);
        }
        // (The unit circle's points once: a sample's rim costs projections, not sines.)
        static RIM: std::sync::OnceLock<Vec<Vector2<f64>>> = std::sync::OnceLock::new();
        let rim = RIM.get_or_init(|| {
            (0..RIM_POINTS)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / RIM_POINTS as f64;
                    Vector2::new(a.cos(), a.sin())
                })
                .collect()
        });
        extrapolated_centroid(rim.iter().map(|u| self.project(centre + radius * u)))
            .unwrap_or_else(|| self.project(centre))
    }
}

/// The area centroid of a smooth closed curve from an even number of points at equal steps of
/// its parameter: the polygon's moments through them (h) and through every second one (2h)
/// extrapolated to h → 0, (4 M_h − M_2h)/3 ([`RIM_POINTS`]); None if it has no area.
fn extrapolated_centroid(mut pts: impl Iterator<Item = Vector2<f64>>) -> Option<Vector2<f64>> {
    // [area, x moment, y moment] ×2, relative to the first point (whose edges add nothing).
    let (mut fine, mut coarse) = ([0.0f64; 3], [0.0f64; 3]);
    let add = |m: &mut [f64; 3], p: Vector2<f64>, q: Vector2<f64>| {
        let w = p[0] * q[1] - q[0] * p[1];
        m[0] += w;
        m[1] += (p[0] + q[0]) * w;
        m[2] += (p[1] + q[1]) * w;
    };
    let o = pts.next()?;
    let (mut prev, mut prev_even) = (Vector2::zeros(), Vector2::zeros());
    for (k, p) in pts.enumerate() {
        let p = p - o;
        add(&mut fine, prev, p);
        prev = p;
        // Points 2, 4, … (k + 1 even).
        if k % 2 == 1 {
            add(&mut coarse, prev_even, p);
            prev_even = p;
        }
    }
    add(&mut fine, prev, Vector2::zeros());
    add(&mut coarse, prev_even, Vector2::zeros());
    let m = [0, 1, 2].map(|i| (4.0 * fine[i] - coarse[i]) / 3.0);
    (m[0].abs() > 1e-300).then(|| o + Vector2::new(m[1] / (3.0 * m[0]), m[2] / (3.0 * m[0])))
}

/// The area centroid of a simple polygon (either orientation); None if it has no area.
pub fn polygon_centroid(pts: &[Vector2<f64>]) -> Option<Vector2<f64>> {
    centroid_of(pts.iter().copied())
}

/// [`polygon_centroid`] of the vertices as they come (no allocation: the per-sample truth).
fn centroid_of(mut pts: impl Iterator<Item = Vector2<f64>>) -> Option<Vector2<f64>> {
    let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
    let o = pts.next()?;
    let mut add = |p: Vector2<f64>, q: Vector2<f64>| {
        let w = p[0] * q[1] - q[0] * p[1];
        a += w;
        cx += (p[0] + q[0]) * w;
        cy += (p[1] + q[1]) * w;
    };
    // Relative to the first vertex, whose edges contribute nothing (p or q = 0).
    let mut prev = Vector2::zeros();
    for p in pts {
        let p = p - o;
        add(prev, p);
        prev = p;
    }
    add(prev, Vector2::zeros());
    (a.abs() > 1e-300).then(|| o + Vector2::new(cx / (3.0 * a), cy / (3.0 * a)))
}

impl Camera {
    /// The scalar f₀/(f₀+z₀).
    pub fn scale(&self) -> f64 {
        self.f0 / (self.f0 + self.z0)
    }

    /// K_p = f₀/(f₀+z₀) · diag(α₁, α₂) · R(ψ) (21); mirrored, diag(α₁, −α₂).
    pub fn kp(&self, psi: f64) -> Matrix2<f64> {
        let d = Matrix2::new(self.alpha[0], 0.0, 0.0, self.alpha[1] * self.flip());
        d * rotation(psi) * self.scale()
    }

    /// −1 for a mirrored image's rows, else 1.
    fn flip(&self) -> f64 {
        if self.mirror { -1.0 } else { 1.0 }
    }

    /// The projection at angle ψ: K_p(ψ) and y₀ = c − K_p x_c, and with a lens its
    /// perspective camera ([`Lens`]).
    pub fn projection(&self, psi: f64) -> Projection {
        let kp = self.kp(psi);
        let affine = Projection::affine(kp, self.centre - kp * self.axis_world);
        let Some(lens) = self.lens else { return affine };
        let rot = rot_z(psi) * rot_y(lens.tilt[1]) * rot_x(lens.tilt[0]);
        // The optical axis in the world, and the centre at height f₀ + z₀ on it above x_c.
        let axis = rot.transpose() * Vector3::z();
        let height = self.f0 + self.z0;
        let x_c = Vector3::new(self.axis_world[0], self.axis_world[1], 0.0);
        let centre = x_c - axis * (height / axis[2]);
        let pinhole = Pinhole {
            rot,
            t: -(rot * centre),
            f: [self.f0 * self.alpha[0], self.f0 * self.alpha[1] * self.flip()],
            c: [self.centre[0], self.centre[1]],
            dist: lens.distortion,
        };
        let mut p = Projection { pinhole: Some(pinhole), ..affine };
        // The linearisation at the optical axis (the scale other code reads).
        p.kp = p.local_kp(self.axis_world);
        p.y0 = p.project(self.axis_world) - p.kp * self.axis_world;
        p
    }

    /// |K_p⁻¹| (spectral norm), the tightest c admissible in (A1)(ii); independent of ψ.
    pub fn kp_inverse_norm(&self) -> f64 {
        1.0 / (self.scale() * self.alpha[0].min(self.alpha[1]))
    }

    /// The axis point x_c that puts the world point `x` at image point `y` at angle ψ.
    pub fn axis_for(&self, psi: f64, x: Vector2<f64>, y: Vector2<f64>) -> Vector2<f64> {
        // y = K_p (x − x_c) + c  ⇒  x_c = x − K_p⁻¹ (y − c); K_p is invertible (α, f₀ > 0).
        let inv = self.kp(psi).try_inverse().unwrap_or_else(Matrix2::identity);
        let mut axis = x - inv * (y - self.centre);
        if self.lens.is_some() {
            // Perspective: Newton on x_c (moving x_c moves the image of x by about −∂y/∂x).
            for _ in 0..50 {
                let p = Camera { axis_world: axis, ..*self }.projection(psi);
                let miss = p.project(x) - y;
                if miss.norm() < 1e-10 {
                    break;
                }
                let j = p.local_kp(x).try_inverse().unwrap_or(inv);
                axis += j * miss;
            }
        }
        axis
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

    fn lens(tilt: [f64; 2], k1: f64) -> Camera {
        let lens = Lens { tilt, distortion: [k1, 0.05, 0.001, -0.002, 0.01] };
        Camera { lens: Some(lens), axis_world: Vector2::new(30.0, 420.0), ..Camera::default() }
    }

    #[test]
    fn an_untilted_undistorted_pinhole_is_the_affine_camera() {
        let affine = Camera { axis_world: Vector2::new(30.0, 420.0), ..Camera::default() };
        let pin = Camera { lens: Some(Lens { tilt: [0.0; 2], distortion: [0.0; 5] }), ..affine };
        for psi in [0.0, 0.7, -2.9] {
            let (a, p) = (affine.projection(psi), pin.projection(psi));
            for x in [Vector2::new(30.0, 420.0), Vector2::new(-200.0, 100.0), Vector2::new(250.0, 600.0)] {
                assert!((a.project(x) - p.project(x)).norm() < 1e-9, "ψ {psi}, x {x:?}");
            }
            assert!((a.kp - p.kp).norm() < 1e-9);
        }
    }

    #[test]
    fn distortion_inverts_and_pixels_map_back_to_the_plane() {
        for (tilt, k1) in [([0.35, -0.2], -0.25), ([0.0, 0.4], 0.2), ([-0.3, 0.1], -0.3)] {
            let cam = lens(tilt, k1);
            for psi in [0.0, 1.3, -2.2] {
                let p = cam.projection(psi);
                let ph = p.pinhole.unwrap();
                // The optical axis meets the plane at x_c, imaged at the principal point.
                assert!((p.project(cam.axis_world) - cam.centre).norm() < 1e-9);
                for (i, j) in [(0.0, 0.0), (639.5, 10.0), (320.0, 240.0), (5.0, 470.0)] {
                    let px = Vector2::new(i, j);
                    let d = Vector2::new((i - ph.c[0]) / ph.f[0], (j - ph.c[1]) / ph.f[1]);
                    assert!((ph.distort(ph.undistort(d)) - d).norm() < 1e-12);
                    let x = p.unproject(px).unwrap();
                    assert!((p.project(x) - px).norm() < 1e-7, "{tilt:?} {k1} ψ {psi} {px:?}");
                }
            }
        }
    }

    /// OpenCV's `projectPoints` from the camera matrix, distortion, rvec and tvec — an
    /// independent implementation (Rodrigues' formula, OpenCV's documented model) — gives our
    /// pixel minus ½.
    #[test]
    fn the_opencv_parameters_reproduce_the_projection() {
        fn project_points(
            k: [[f64; 3]; 3],
            dist: [f64; 5],
            rvec: [f64; 3],
            tvec: Vector3<f64>,
            x: Vector3<f64>,
        ) -> Vector2<f64> {
            let r = Vector3::from(rvec);
            let th = r.norm();
            let u = r / th;
            let ux = Matrix3::new(0.0, -u[2], u[1], u[2], 0.0, -u[0], -u[1], u[0], 0.0);
            let rot = Matrix3::identity() * th.cos() + (1.0 - th.cos()) * u * u.transpose() + th.sin() * ux;
            let c = rot * x + tvec;
            let (xp, yp) = (c[0] / c[2], c[1] / c[2]);
            let [k1, k2, p1, p2, k3] = dist;
            let r2 = xp * xp + yp * yp;
            let rad = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
            let xpp = xp * rad + 2.0 * p1 * xp * yp + p2 * (r2 + 2.0 * xp * xp);
            let ypp = yp * rad + p1 * (r2 + 2.0 * yp * yp) + 2.0 * p2 * xp * yp;
            Vector2::new(k[0][0] * xpp + k[0][2], k[1][1] * ypp + k[1][2])
        }
        let cam = lens([0.35, -0.2], -0.25);
        for psi in [0.0, 0.9, -2.6] {
            let p = cam.projection(psi);
            let ph = p.pinhole.unwrap();
            for x in [Vector2::new(30.0, 420.0), Vector2::new(-150.0, 300.0), Vector2::new(200.0, 560.0)] {
                let cv = project_points(ph.camera_matrix(), ph.dist, ph.rvec(), ph.t, Vector3::new(x[0], x[1], 0.0));
                assert!((cv + Vector2::new(0.5, 0.5) - p.project(x)).norm() < 1e-9, "ψ {psi} {x:?}");
            }
        }
    }

    #[test]
    fn the_extrapolated_rim_centroid_is_the_curves() {
        // Against a polygon of 2¹⁷ rim points (its own error ~10⁻¹⁰ px), over tilts,
        // distortions (radial and tangential), angles, positions and radii.
        let mut rng = crate::rng::Rng::new(11, 0);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
        for _ in 0..24 {
            let lens = Lens {
                tilt: [u(-0.45, 0.45), u(-0.45, 0.45)],
                distortion: [u(-0.3, 0.2), u(-0.05, 0.05), u(-2e-3, 2e-3), u(-2e-3, 2e-3), u(-0.02, 0.02)],
            };
            let p = Camera { lens: Some(lens), ..Camera::default() }.projection(u(-3.0, 3.0));
            let (c, r) = (Vector2::new(u(-150.0, 150.0), u(250.0, 550.0)), u(2.0, 60.0));
            let n = 1 << 17;
            let pts: Vec<_> = (0..n)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / n as f64;
                    p.project(c + r * Vector2::new(a.cos(), a.sin()))
                })
                .collect();
            let want = polygon_centroid(&pts).unwrap();
            let got = p.disc_centroid(c, r);
            assert!((got - want).norm() < 1e-5, "{lens:?} c {c:?} r {r}: {got:?} against {want:?}");
        }
    }

    #[test]
    fn under_tilt_the_discs_centroid_is_not_its_centres_image() {
        // Affine: exactly the centre's image. Tilted: off by about (R²/2f)·sin 2ω.
        let affine = Camera::default().projection(0.4);
        let x = Vector2::new(5.0, 3.0);
        assert_eq!(affine.disc_centroid(x, 20.0), affine.project(x));
        let tilted = Camera { lens: Some(Lens { tilt: [0.4, 0.0], distortion: [0.0; 5] }), ..Camera::default() };
        let p = tilted.projection(0.0);
        let bias = (p.disc_centroid(x, 20.0) - p.project(x)).norm();
        assert!(bias > 1e-3 && bias < 1.0, "bias {bias}");
        let untilted = Camera { lens: Some(Lens { tilt: [0.0; 2], distortion: [0.0; 5] }), ..Camera::default() };
        let q = untilted.projection(0.0);
        assert!((q.disc_centroid(x, 20.0) - q.project(x)).norm() < 1e-9);
    }

    #[test]
    fn axis_for_puts_the_point_where_asked_through_a_lens() {
        let cam = lens([0.3, 0.2], -0.2);
        let (x, want) = (Vector2::new(12.0, 253.0), Vector2::new(330.0, 275.0));
        for psi in [0.0, 2.3] {
            let axis = cam.axis_for(psi, x, want);
            let p = Camera { axis_world: axis, ..cam }.projection(psi);
            assert!((p.project(x) - want).norm() < 1e-8);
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
