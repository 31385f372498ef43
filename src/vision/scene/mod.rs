//! The scene as pure geometry, no GPU: what a frame shows ([`FrameSpec`]: the arm's pose seen
//! through the camera's affine map, its noise and seed), the shapes it is drawn from, where each
//! shape can colour a pixel (`px_bounds`, `disc_px_bounds`), the disc's analytic centroid, and
//! [`WholeFrame`], a frame handed to whoever writes frames; [`noise`], the sensor's noise on the
//! CPU. The renderer (`render`) draws this;
//! the sensor, the faults and the output read it without knowing wgpu.

pub mod noise;

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use image::RgbaImage;
use nalgebra::Vector2;

use crate::Error;
use crate::camera::Projection;
use crate::kinematics::Arm;
use crate::vision::rect::Rect;
use noise::add_noise;

/// Sizes of the scene's shapes, mm (world). The disc radius is the paper's feature: 20 mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneLook {
    /// Radius of the red disc, mm.
    pub disc_radius: f64,
    /// Half width of link 1, mm.
    pub link1_half_width: f64,
    /// Half width of link 2, mm.
    pub link2_half_width: f64,
    /// Radius of the elbow joint, mm.
    pub joint_radius: f64,
    /// Radius of the base, mm.
    pub base_radius: f64,
    /// Spacing of the plate's grid lines, mm.
    pub grid_spacing: f64,
    /// Half width of a grid line, mm.
    pub grid_half_width: f64,
    /// Workspace plate (xmin, ymin, xmax, ymax), mm.
    pub plate: [f64; 4],
}

impl Default for SceneLook {
    fn default() -> Self {
        SceneLook {
            disc_radius: 20.0,
            link1_half_width: 18.0,
            link2_half_width: 13.0,
            joint_radius: 24.0,
            base_radius: 40.0,
            grid_spacing: 50.0,
            grid_half_width: 0.7,
            plate: [-1100.0, -700.0, 1300.0, 1500.0],
        }
    }
}

/// Everything one frame depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSpec {
    /// The camera map at this frame's ψ.
    pub projection: Projection,
    /// ScenarioTree position, world mm.
    pub base: Vector2<f64>,
    /// Elbow position, world mm.
    pub elbow: Vector2<f64>,
    /// Wrist = disc centre, world mm.
    pub wrist: Vector2<f64>,
    /// Sizes of the shapes.
    pub look: SceneLook,
    /// σ of per-pixel, per-channel Gaussian noise, grey levels (0: none).
    pub noise_sigma: f64,
    /// A Poisson–Gaussian sensor instead ([`Photon`]; `noise_sigma` is then unused).
    pub photon: Option<Photon>,
    /// Noise seed.
    pub seed: u64,
    /// Frame index (selects the noise pattern).
    pub frame: u64,
}

/// A Poisson–Gaussian image sensor (`noise.model = "poisson-gaussian"`), in a datasheet's
/// units: a pixel at grey level c (of 255) collected S = c·g electrons, g = full well / 255
/// e⁻ per grey level (so grey 255 is the full well: 8-bit quantisation of the whole range);
/// photon shot noise has variance S e⁻², the read noise σ_r e⁻. In grey levels, per pixel and
/// channel: mean c, variance c / g + (σ_r / g)² — drawn as a normal deviate of that σ (the
/// Gaussian limit of the Poisson count, exact in mean and variance; its skew, ≈ 1/√S, is left
/// out), then rounded to an integer grey level and clipped to 0–255.
///
/// With an exposure other than the scene's reference (`noise.exposure`, `noise.exposure_ref`)
/// the light collected scales by k = exposure / exposure_ref: a pixel the scene draws at grey c
/// collects S = k·c·g e⁻, read as the level ℓ = min(round(k c), 255) (the well full at 255),
/// mean ℓ and variance ℓ/g + (σ_r/g)². k = 1 is the rendered image's own levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Photon {
    /// Full-well capacity, e⁻ (at grey level 255).
    pub full_well: f64,
    /// Read noise, e⁻ rms.
    pub read_noise: f64,
    /// k: the exposure over the scene's reference exposure (1: the levels as rendered).
    pub scale: f64,
}

impl Photon {
    /// The level ℓ a pixel the scene draws at grey `c` reads on average: min(round(k c), 255).
    pub fn level(&self, c: u8) -> u8 {
        (c as f64 * self.scale).round().clamp(0.0, 255.0) as u8
    }

    /// [`Photon::level`] for every grey level.
    pub fn level_table(&self) -> [u8; 256] {
        std::array::from_fn(|c| self.level(c as u8))
    }

    /// g, e⁻ per grey level.
    pub fn gain(&self) -> f64 {
        self.full_well / 255.0
    }

    /// σ in grey levels at clean grey level `c`: √(ℓ/g + (σ_r/g)²), ℓ = [`Photon::level`] of c.
    pub fn sigma_at(&self, c: u8) -> f32 {
        let g = self.gain();
        (self.level(c) as f64 / g + (self.read_noise / g).powi(2)).sqrt() as f32
    }

    /// [`Photon::sigma_at`] for every grey level.
    pub fn sigma_table(&self) -> [f32; 256] {
        std::array::from_fn(|c| self.sigma_at(c as u8))
    }
}

/// Grey levels (linear, 0–1) of the scene. Everything but the disc is neutral (R = G = B).
pub(crate) const BACKGROUND: f32 = 0.10;
pub(crate) const PLATE: f32 = 0.80;
pub(crate) const GRID: f32 = 0.66;
pub(crate) const BASE: f32 = 0.22;
pub(crate) const LINK1: f32 = 0.45;
pub(crate) const JOINT: f32 = 0.30;
pub(crate) const LINK2: f32 = 0.56;
pub(crate) const DISC: [f32; 3] = [0.86, 0.12, 0.12];

/// Through a lens, the quads along a background shape that `vs_shape` draws it on (its
/// `LENS_PIECES` in `shaders/scene.wgsl`): a long grid line bows by tens of px, a sixteenth of
/// it by a fraction of one.
pub const LENS_PIECES: usize = 16;

/// One capsule (segment a→b, radius r, world mm); a circle has a = b. Instance data of the
/// shape pass.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct Shape {
    /// Segment start, world mm.
    pub a: [f32; 2],
    /// Segment end, world mm.
    pub b: [f32; 2],
    /// Radius, mm; then, through a lens, the largest bow of its strip's pieces in px
    /// ([`FrameSpec::with_lens_bows`]; −1: drawn over the whole target; else 0).
    pub radius: [f32; 2],
    /// Linear RGBA, 0–1.
    pub colour: [f32; 4],
}

pub(crate) fn grey(g: f32) -> [f32; 4] {
    [g, g, g, 1.0]
}

pub(crate) fn shape(a: Vector2<f64>, b: Vector2<f64>, r: f64, colour: [f32; 4]) -> Shape {
    Shape { a: [a[0] as f32, a[1] as f32], b: [b[0] as f32, b[1] as f32], radius: [r as f32, 0.0], colour }
}

impl FrameSpec {
    /// The frame of `arm` at joint angles `theta` seen through `projection`.
    pub fn new(arm: &Arm, theta: Vector2<f64>, projection: Projection) -> Self {
        FrameSpec {
            projection,
            base: Vector2::zeros(),
            elbow: arm.elbow(theta),
            wrist: arm.forward(theta),
            look: SceneLook::default(),
            noise_sigma: 0.0,
            photon: None,
            seed: 0,
            frame: 0,
        }
    }

    /// The image of the disc centre: K_p x + y₀, its area centroid under the affine camera (21);
    /// under a perspective camera the centroid is [`FrameSpec::disc_centroid_px`].
    pub fn disc_px(&self) -> Vector2<f64> {
        self.projection.project(self.wrist)
    }

    /// The static part of the picture for a `w`×`h` frame: what lies outside the plate and the
    /// grid lines, in painter's order (drawn over the plate colour). Depends only on the camera
    /// and the look, so the renderer caches it while ψ does not change.
    pub fn background_shapes(&self, w: u32, h: u32) -> Result<Vec<Shape>, Error> {
        let inv = self.projection.kp.try_inverse().ok_or_else(|| Error::input("camera: K_p is singular"))?;
        let l = &self.look;
        let [px0, py0, px1, py1] = l.plate;
        // The part of the plane in view: the screen's corners mapped back (through a lens, its
        // whole border, which the lens bends).
        let (w_, h_) = (w as f64, h as f64);
        let border: Vec<(f64, f64)> = match self.projection.pinhole {
            None => vec![(0.0, 0.0), (w_, 0.0), (0.0, h_), (w_, h_)],
            Some(_) => (0..=16)
                .flat_map(|k| {
                    let f = k as f64 / 16.0;
                    [(f * w_, 0.0), (f * w_, h_), (0.0, f * h_), (w_, f * h_)]
                })
                .collect(),
        };
        let corners: Vec<Vector2<f64>> = border
            .iter()
            .map(|&(x, y)| match self.projection.pinhole {
                None => inv * (Vector2::new(x, y) - self.projection.y0),
                Some(_) => self.projection.unproject(Vector2::new(x, y)).unwrap_or(Vector2::new(f64::NAN, f64::NAN)),
            })
            .collect();
        if corners.iter().any(|c| !c.iter().all(|v| v.is_finite())) {
            return Err(Error::input("camera: part of the frame sees no point of the workspace plane"));
        }
        let (mut vx0, mut vy0, mut vx1, mut vy1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for c in &corners {
            vx0 = vx0.min(c[0]);
            vy0 = vy0.min(c[1]);
            vx1 = vx1.max(c[0]);
            vy1 = vy1.max(c[1]);
        }
        let mut out = Vec::with_capacity(96);
        let margin = 4.0 * inv.norm();
        let plate_fills_view = corners
            .iter()
            .all(|c| c[0] > px0 + margin && c[0] < px1 - margin && c[1] > py0 + margin && c[1] < py1 - margin);
        if !plate_fills_view {
            // Outside the plate: four huge capsules whose inner edges are the plate's edges.
            let r = 1e4;
            let bg = grey(BACKGROUND);
            let v = Vector2::new;
            out.push(shape(v(px0 - r, py0 - r), v(px1 + r, py0 - r), r, bg));
            out.push(shape(v(px0 - r, py1 + r), v(px1 + r, py1 + r), r, bg));
            out.push(shape(v(px0 - r, py0 - r), v(px0 - r, py1 + r), r, bg));
            out.push(shape(v(px1 + r, py0 - r), v(px1 + r, py1 + r), r, bg));
        }
        // Grid lines inside the plate and the view.
        let (gx0, gy0, gx1, gy1) = (vx0.max(px0), vy0.max(py0), vx1.min(px1), vy1.min(py1));
        let s = l.grid_spacing;
        let hw = l.grid_half_width;
        if s > 0.0 && hw > 0.0 && gx0 < gx1 && gy0 < gy1 && (gx1 - gx0) / s < 2000.0 && (gy1 - gy0) / s < 2000.0 {
            let (ya, yb) = (py0.max(gy0 - s) + hw, py1.min(gy1 + s) - hw);
            let (xa, xb) = (px0.max(gx0 - s) + hw, px1.min(gx1 + s) - hw);
            let mut k = (gx0 / s).ceil();
            while k * s <= gx1 {
                out.push(shape(Vector2::new(k * s, ya), Vector2::new(k * s, yb), hw, grey(GRID)));
                k += 1.0;
            }
            let mut k = (gy0 / s).ceil();
            while k * s <= gy1 {
                out.push(shape(Vector2::new(xa, k * s), Vector2::new(xb, k * s), hw, grey(GRID)));
                k += 1.0;
            }
        }
        self.with_lens_bows(&mut out);
        Ok(out)
    }

    /// The arm in painter's order: base, link 1, elbow, link 2, and the disc last, on top.
    pub fn arm_shapes(&self) -> [Shape; 5] {
        let l = &self.look;
        [
            shape(self.base, self.base, l.base_radius, grey(BASE)),
            shape(self.base, self.elbow, l.link1_half_width, grey(LINK1)),
            shape(self.elbow, self.elbow, l.joint_radius, grey(JOINT)),
            shape(self.elbow, self.wrist, l.link2_half_width, grey(LINK2)),
            shape(self.wrist, self.wrist, l.disc_radius, [DISC[0], DISC[1], DISC[2], 1.0]),
        ]
    }

    /// Through a lens, each shape's bow in `radius[1]` (px), for `vs_shape`: the shape is drawn
    /// on a strip of [`LENS_PIECES`] quads between its world rectangle's projected sides at
    /// equal steps along it, each outer edge (a side's piece, or an end) pushed out by the
    /// largest distance of any such edge's projected points (8 per edge) from its chord —
    /// computed here once per shape (in f64) rather than by each of its vertices (the
    /// background's shapes; the arm through a lens is drawn by `fs_arm_lens`). −1: a point of
    /// the rectangle is behind the camera (the shape is drawn over the whole target). The
    /// affine camera leaves the shapes as they are.
    pub fn with_lens_bows(&self, shapes: &mut [Shape]) {
        let Some(ph) = &self.projection.pinhole else { return };
        // The margin `uniforms` gives the shader (misc.x), in f32 as it sees it.
        let margin = self.projection.kp.try_inverse().map_or(0.0, |inv| (2.0 * inv.norm()) as f32 as f64);
        // The largest distance of the projected points of world edge p → q from their chord.
        let edge_bow = |p: Vector2<f64>, q: Vector2<f64>| -> Option<f64> {
            let (pp, pq) = (ph.try_project(p)?, ph.try_project(q)?);
            let chord = pq - pp;
            let nrm = Vector2::new(-chord[1], chord[0]) / chord.norm().max(1e-6);
            let mut bow: f64 = 0.0;
            for i in 1..8 {
                let r = ph.try_project(p + (q - p) * (i as f64 / 8.0))?;
                bow = bow.max((r - pp).dot(&nrm).abs());
            }
            Some(bow)
        };
        for s in shapes.iter_mut() {
            let (a, b) = (Vector2::new(s.a[0] as f64, s.a[1] as f64), Vector2::new(s.b[0] as f64, s.b[1] as f64));
            let ab = b - a;
            let len = ab.norm();
            let d = if len > 1e-6 { ab / len } else { Vector2::new(1.0, 0.0) };
            let n = Vector2::new(-d[1], d[0]);
            let ext = s.radius[0] as f64 + margin;
            let c0 = a - d * ext - n * ext;
            let (eu, ev) = (ab + d * (2.0 * ext), n * (2.0 * ext));
            let at = |k: usize, side: f64| c0 + eu * (k as f64 / LENS_PIECES as f64) + ev * side;
            let mut bow = Some(0.0f64);
            for side in [0.0, 1.0] {
                for k in 0..LENS_PIECES {
                    bow = bow.and_then(|b| Some(b.max(edge_bow(at(k, side), at(k + 1, side))?)));
                }
            }
            for k in [0, LENS_PIECES] {
                bow = bow.and_then(|b| Some(b.max(edge_bow(at(k, 0.0), at(k, 1.0))?)));
            }
            s.radius[1] = bow.map_or(-1.0, |b| b as f32);
        }
    }

    /// The pixels the arm's quads can touch in a `w`×`h` frame (None: none in the frame).
    pub fn arm_px_bounds(&self, w: u32, h: u32) -> Option<Rect> {
        self.px_bounds(&self.arm_shapes(), w, h)
    }

    /// The pixels the disc's quad can touch in a `w`×`h` frame (None: none in the frame). Every
    /// other shape is neutral grey, so outside these a pixel's redness R − max(G, B) is 0.
    pub fn disc_px_bounds(&self, w: u32, h: u32) -> Option<Rect> {
        self.px_bounds(&self.arm_shapes()[4..], w, h)
    }

    /// Where `shapes` can colour a pixel: coverage > 0 reaches less than ½ |K_p⁻¹ᵀ n| mm past a
    /// shape's radius (the ramp's half pixel), at most ½ |K_p⁻¹| mm (Frobenius). A world point
    /// within ρ of a segment's end e projects within ρ·|row i of K_p| of K_p e + y₀ along image
    /// axis i, so each end is grown by that (the capsule's box is its two ends' boxes), and
    /// one more pixel for rounding.
    pub(crate) fn px_bounds(&self, shapes: &[Shape], w: u32, h: u32) -> Option<Rect> {
        if self.projection.pinhole.is_some() {
            return self.lens_px_bounds(shapes, w, h);
        }
        let ramp = 0.5 * self.projection.kp.try_inverse().map_or(f64::INFINITY, |inv| inv.norm());
        let v = |p: [f32; 2]| Vector2::new(p[0] as f64, p[1] as f64);
        self.reach_px_bounds(
            shapes.iter().flat_map(|s| [(v(s.a), s.radius[0] as f64 + ramp), (v(s.b), s.radius[0] as f64 + ramp)]),
            w,
            h,
        )
    }

    /// The affine camera's box of the pixels within reach of points (world point, reach mm):
    /// each point's image grown by reach · |row i of K_p| along image axis i, and one more
    /// pixel for rounding ([`FrameSpec::px_bounds`]).
    fn reach_px_bounds(&self, points: impl Iterator<Item = (Vector2<f64>, f64)>, w: u32, h: u32) -> Option<Rect> {
        let kp = self.projection.kp;
        let (rx, ry) = (kp.row(0).norm(), kp.row(1).norm());
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for (p, reach) in points {
            let (ex, ey) = (rx * reach + 1.0, ry * reach + 1.0);
            let q = self.projection.project(p);
            (x0, y0, x1, y1) = (x0.min(q[0] - ex), y0.min(q[1] - ey), x1.max(q[0] + ex), y1.max(q[1] + ey));
        }
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return Some(Rect { x: 0, y: 0, w, h });
        }
        let (fx0, fy0) = (x0.floor().clamp(0.0, w as f64) as u32, y0.floor().clamp(0.0, h as f64) as u32);
        let (fx1, fy1) = (x1.ceil().clamp(0.0, w as f64) as u32, y1.ceil().clamp(0.0, h as f64) as u32);
        (fx1 > fx0 && fy1 > fy0).then(|| Rect { x: fx0, y: fy0, w: fx1 - fx0, h: fy1 - fy0 })
    }

    /// Where arm shape `s`, drawn before `disc` (the arm's last shape, [`FrameSpec::arm_shapes`]),
    /// can still show once the disc is drawn over it: within [`FrameSpec::px_bounds`] of `s`,
    /// less where the disc hides it. The disc (opaque) covers every pixel centre within
    /// B = r − ½ |K_p⁻¹| mm of its centre fully (coverage 1: the pixel is the disc's colour
    /// whatever was under it), and `s` colours only within A = ρ + ½ |K_p⁻¹| of its segment
    /// (`px_bounds`' reach), each with a quarter of |K_p⁻¹| more for f32 and rounding. A capsule
    /// ending at the disc's centre is then hidden within c = √(B² − A²) of it along its segment
    /// (a cross-section of its band there lies within B of the centre, and so does its round end
    /// when A < B): what shows lies in the rectangle of half-width A along the segment from A
    /// behind `a` to c short of `b` (at most to `a`). Any other shape, a lens, or a look where
    /// A ≥ B: `px_bounds` of `s`.
    pub(crate) fn px_bounds_past_disc(&self, s: &Shape, disc: &Shape, w: u32, h: u32) -> Option<Rect> {
        let all = self.px_bounds(std::slice::from_ref(s), w, h);
        // (The cheap tests first: this runs for each shape of each window of a batch's step.)
        if self.projection.pinhole.is_some() || s.b != disc.a || disc.a != disc.b || disc.colour[3] != 1.0 {
            return all;
        }
        let Some(inv) = self.projection.kp.try_inverse() else { return all };
        let (ramp, slack) = (0.5 * inv.norm(), 0.25 * inv.norm());
        let (reach, inner) = (s.radius[0] as f64 + ramp + slack, disc.radius[0] as f64 - ramp - slack);
        if reach.partial_cmp(&inner) != Some(std::cmp::Ordering::Less) {
            return all;
        }
        let (a, b) = (Vector2::new(s.a[0] as f64, s.a[1] as f64), Vector2::new(s.b[0] as f64, s.b[1] as f64));
        let len = (b - a).norm();
        if len == 0.0 {
            // A circle about the disc's centre, smaller than what the disc covers fully.
            return None;
        }
        let (d, cut) = ((b - a) / len, (inner * inner - reach * reach).sqrt());
        let (start, end, n) = (a - d * reach, b - d * cut.min(len), Vector2::new(-d[1], d[0]) * reach);
        let corners = [start + n, start - n, end + n, end - n].map(|p| (p, 0.0));
        all?.intersect(&self.reach_px_bounds(corners.into_iter(), w, h)?)
    }

    /// Through a lens, the plane step per pixel step at the middle of `s`: the inverse of the
    /// projection's Jacobian there by forward differences over 0.5 mm — what `fs_arm_lens`
    /// scales an arm shape's ramp by (`vs_shape` computes the background's the same way in
    /// the shader). None for the affine camera or where a point does not project.
    pub fn lens_inv_jacobian(&self, s: &Shape) -> Option<nalgebra::Matrix2<f64>> {
        let ph = self.projection.pinhole.as_ref()?;
        let m = (Vector2::new(s.a[0] as f64, s.a[1] as f64) + Vector2::new(s.b[0] as f64, s.b[1] as f64)) / 2.0;
        let p = |dx: f64, dy: f64| ph.try_project(m + Vector2::new(dx, dy));
        let (q0, qx, qy) = (p(0.0, 0.0)?, p(0.5, 0.0)?, p(0.0, 0.5)?);
        nalgebra::Matrix2::from_columns(&[(qx - q0) / 0.5, (qy - q0) / 0.5]).try_inverse()
    }

    /// [`FrameSpec::px_bounds`] through a perspective camera. Coverage reaches ½ |J⁻ᵀ n| ≤
    /// ½ ‖J⁻¹‖ mm (Frobenius) past a shape's radius, J⁻¹ the shape's own
    /// ([`FrameSpec::lens_inv_jacobian`], what the shader scales its ramp by), so the capsule
    /// grown by ‖J⁻¹‖ (twice that, for f32 and the lens's variation over a pixel) holds
    /// every pixel centre it can colour: its two end circles (as circumscribed 32-gons, which
    /// hold them) and its two sides (17 points each, which the lens bows) are projected, and
    /// their box grown by 2 px — for the bow of the projected chords between points (far below
    /// a pixel) and for rounding. A rectangle's box instead of the circles' would be up to
    /// √2 wider at 45°: the pixels a lens window's part draws and reads.
    fn lens_px_bounds(&self, shapes: &[Shape], w: u32, h: u32) -> Option<Rect> {
        const SIDES: usize = 32;
        let whole = Some(Rect { x: 0, y: 0, w, h });
        let Some(ph) = self.projection.pinhole.as_ref() else { return whole };
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let circumscribed = 1.0 / (std::f64::consts::PI / SIDES as f64).cos();
        for s in shapes {
            let (a, b) = (Vector2::new(s.a[0] as f64, s.a[1] as f64), Vector2::new(s.b[0] as f64, s.b[1] as f64));
            let ext = s.radius[0] as f64 + self.lens_inv_jacobian(s).map_or(f64::INFINITY, |inv| inv.norm());
            let ab = b - a;
            let n = if ab.norm() > 1e-9 { Vector2::new(-ab[1], ab[0]) / ab.norm() } else { Vector2::zeros() };
            // A disc or a joint (a = b): each of these points but its 32-gon's is a itself, and
            // a point met twice moves no bound, so each is projected once.
            let round = a == b;
            let circle = (0..SIDES).flat_map(|k| {
                let t = k as f64 * std::f64::consts::TAU / SIDES as f64;
                let u = Vector2::new(t.cos(), t.sin()) * (ext * circumscribed);
                [Some(a + u), (!round).then_some(b + u)]
            });
            let sides = (0..=16).flat_map(|k| {
                let m = a + ab * (k as f64 / 16.0);
                [(!round || k == 0).then_some(m + n * ext), (!round).then_some(m - n * ext)]
            });
            for p in circle.chain(sides).flatten() {
                let Some(q) = ph.try_project(p) else { return whole };
                (x0, y0, x1, y1) = (x0.min(q[0] - 2.0), y0.min(q[1] - 2.0), x1.max(q[0] + 2.0), y1.max(q[1] + 2.0));
            }
        }
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return whole;
        }
        let (fx0, fy0) = (x0.floor().clamp(0.0, w as f64) as u32, y0.floor().clamp(0.0, h as f64) as u32);
        let (fx1, fy1) = (x1.ceil().clamp(0.0, w as f64) as u32, y1.ceil().clamp(0.0, h as f64) as u32);
        (fx1 > fx0 && fy1 > fy0).then(|| Rect { x: fx0, y: fy0, w: fx1 - fx0, h: fy1 - fy0 })
    }

    /// Through a lens, whether each of the arm's shapes ([`FrameSpec::arm_shapes`]) can colour
    /// a pixel centre of `region` (all true for the affine camera, or when a ray there misses
    /// the plane). The region's preimage on the plane is held by the box of its boundary
    /// unprojected every 16 px, grown by the longest step between those points (the boundary
    /// between two of them stays within it); a shape reaches the region only if its capsule
    /// grown by ‖J⁻¹‖ (as in `FrameSpec::px_bounds`: twice the anti-aliasing ramp's reach)
    /// meets that box. Cheaper and tighter than the shapes' pixel boxes, which for a long
    /// link hold most of the frame.
    pub fn lens_reach(&self, region: Rect) -> [bool; 5] {
        self.lens_reach_with(region, &self.arm_inv_jacobians())
    }

    /// [`FrameSpec::lens_inv_jacobian`] of each of the arm's shapes (None through the affine
    /// camera, or where it has none).
    pub fn arm_inv_jacobians(&self) -> [Option<nalgebra::Matrix2<f64>>; 5] {
        self.arm_shapes().map(|s| self.lens_inv_jacobian(&s))
    }

    /// [`FrameSpec::lens_reach`] with the shapes' Jacobians already at hand.
    pub fn lens_reach_with(&self, region: Rect, inv: &[Option<nalgebra::Matrix2<f64>>; 5]) -> [bool; 5] {
        const STEP: f64 = 16.0;
        let all = [true; 5];
        let Some(ph) = self.projection.pinhole.as_ref() else { return all };
        let (x0, y0) = (region.x as f64, region.y as f64);
        let (x1, y1) = (x0 + region.w as f64, y0 + region.h as f64);
        let (nx, ny) = (((x1 - x0) / STEP).ceil().max(1.0) as usize, ((y1 - y0) / STEP).ceil().max(1.0) as usize);
        let lerp = |a: f64, b: f64, k: usize, n: usize| a + (b - a) * k as f64 / n as f64;
        // Around the boundary, corner to corner.
        let top = (0..nx).map(|k| Vector2::new(lerp(x0, x1, k, nx), y0));
        let right = (0..ny).map(|k| Vector2::new(x1, lerp(y0, y1, k, ny)));
        let bottom = (0..nx).map(|k| Vector2::new(lerp(x1, x0, k, nx), y1));
        let left = (0..=ny).map(|k| Vector2::new(x0, lerp(y1, y0, k, ny)));
        let (mut lo, mut hi) = (Vector2::repeat(f64::MAX), Vector2::repeat(f64::MIN));
        let (mut last, mut step) = (None::<Vector2<f64>>, 0.0f64);
        for p in top.chain(right).chain(bottom).chain(left) {
            let Some(q) = ph.unproject(p) else { return all };
            step = last.map_or(step, |l| step.max((q - l).norm()));
            (lo, hi, last) = (lo.inf(&q), hi.sup(&q), Some(q));
        }
        if !(lo.iter().chain(hi.iter()).all(|v| v.is_finite()) && step.is_finite()) {
            return all;
        }
        let shapes = self.arm_shapes();
        std::array::from_fn(|n| {
            let s = &shapes[n];
            let grow = s.radius[0] as f64 + inv[n].map_or(f64::INFINITY, |j| j.norm()) + step;
            let (a, b) = (Vector2::new(s.a[0] as f64, s.a[1] as f64), Vector2::new(s.b[0] as f64, s.b[1] as f64));
            segment_meets_box(a, b, lo.add_scalar(-grow), hi.add_scalar(grow))
        })
    }

    /// The centroid of the disc's image: what a perfect moment tracker measures (affine: the
    /// centre's image K_p x + y₀; perspective: [`crate::camera::Projection::disc_centroid`]).
    pub fn disc_centroid_px(&self) -> Vector2<f64> {
        self.projection.disc_centroid(self.wrist, self.look.disc_radius)
    }

    /// Whether the frame has sensor noise (Gaussian σ > 0, or a Poisson–Gaussian sensor).
    pub fn noisy(&self) -> bool {
        self.noise_sigma > 0.0 || self.photon.is_some()
    }

    /// The same frame without sensor noise.
    pub fn clean(&self) -> FrameSpec {
        FrameSpec { noise_sigma: 0.0, photon: None, ..*self }
    }

    /// The per-frame noise key the shader mixes each pixel into.
    pub(crate) fn noise_key(&self) -> u32 {
        smc_control::rng::mix(self.seed ^ smc_control::rng::mix(self.frame.wrapping_add(0x5EED))) as u32
    }
}

/// A whole frame that was asked for (`sensor::FullFrames`). When the tracker had a window, the frame
/// is rendered clean and its sensor noise is left to whoever wants it noisy ([`WholeFrame::noisy`],
/// the GPU pass's very bytes): the frame writers add it on their own threads, off the loop's,
/// and the animation shows the clean frame.
#[derive(Debug, Clone)]
pub struct WholeFrame {
    /// Frame index.
    pub index: u64,
    /// The pixels as rendered.
    pub image: Arc<RgbaImage>,
    /// The noise still to be added (None: `image` is the camera's frame already).
    pub noise: Option<FrameSpec>,
}

impl WholeFrame {
    /// `f` of the camera's frame, noise included: [`WholeFrame::noisy`] made in `buf` (its
    /// bytes replaced), so that whoever writes frame after frame takes no frame's memory anew.
    pub fn with_noisy<R>(&self, buf: &mut Vec<u8>, f: impl FnOnce(&RgbaImage) -> R) -> R {
        let Some(spec) = self.noise.as_ref().filter(|s| s.noisy()) else { return f(&self.image) };
        buf.clear();
        buf.extend_from_slice(self.image.as_raw());
        let (w, h) = self.image.dimensions();
        match RgbaImage::from_raw(w, h, std::mem::take(buf)) {
            Some(mut img) => {
                add_noise(&mut img, (0, 0), spec);
                let r = f(&img);
                *buf = img.into_raw();
                r
            }
            // (Not reached: the bytes are the image's own.)
            None => f(&self.noisy()),
        }
    }

    /// The camera's frame, noise included.
    pub fn noisy(&self) -> Arc<RgbaImage> {
        match &self.noise {
            Some(spec) if spec.noisy() => {
                let mut img = (*self.image).clone();
                add_noise(&mut img, (0, 0), spec);
                Arc::new(img)
            }
            _ => self.image.clone(),
        }
    }
}

/// Whether the segment ab meets the box [lo, hi] (slabs; a point segment too). Not finite: yes.
fn segment_meets_box(a: Vector2<f64>, b: Vector2<f64>, lo: Vector2<f64>, hi: Vector2<f64>) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for i in 0..2 {
        let d = b[i] - a[i];
        if d == 0.0 {
            if a[i] < lo[i] || a[i] > hi[i] {
                return false;
            }
            continue;
        }
        let (u, v) = ((lo[i] - a[i]) / d, (hi[i] - a[i]) / d);
        let (u, v) = (u.min(v), u.max(v));
        (t0, t1) = (t0.max(u), t1.min(v));
        if t0 > t1 {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame made noisy in a buffer kept from frame to frame (of other sizes, noise, or none)
    /// is [`WholeFrame::noisy`]'s, byte for byte, and leaves the buffer for the next.
    #[test]
    fn a_frame_made_noisy_in_a_kept_buffer_is_the_noisy_frame() {
        let arm = Arm::default();
        let cam = smc_control::camera::Camera::default();
        let mut buf = Vec::new();
        for (k, (w, h, sigma)) in
            [(640, 480, 4.0), (640, 480, 9.0), (320, 200, 2.5), (640, 480, 0.0), (64, 48, 6.0)].into_iter().enumerate()
        {
            let mut spec = FrameSpec::new(&arm, Vector2::new(0.5, 1.5), cam.projection(0.3));
            (spec.noise_sigma, spec.seed, spec.frame) = (sigma, 11, k as u64);
            let image =
                Arc::new(RgbaImage::from_fn(w, h, |x, y| image::Rgba([(x % 251) as u8, (y % 241) as u8, 90, 255])));
            let frame = WholeFrame { index: k as u64, image, noise: Some(spec) };
            let want = frame.noisy();
            let got = frame.with_noisy(&mut buf, |img| img.clone());
            assert!(got == *want, "frame {k}: not the noisy frame");
            assert!(sigma == 0.0 || got != *frame.image, "frame {k}: no noise added");
        }
        assert!(buf.capacity() >= 640 * 480 * 4, "the buffer was not kept");
    }

    /// The coverage `cover` in `shaders/scene.wgsl` gives capsule `s` at pixel centre `p` of
    /// the affine camera (in f64).
    fn coverage(spec: &FrameSpec, s: &Shape, p: Vector2<f64>) -> f64 {
        let inv = spec.projection.kp.try_inverse().unwrap();
        let x = inv * (p - spec.projection.y0);
        let (a, b) = (Vector2::new(s.a[0] as f64, s.a[1] as f64), Vector2::new(s.b[0] as f64, s.b[1] as f64));
        let ab = b - a;
        let h = ((x - a).dot(&ab) / ab.dot(&ab).max(1e-12)).clamp(0.0, 1.0);
        let q = x - (a + ab * h);
        let l = q.norm();
        let n = if l > 0.0 { q / l } else { Vector2::new(1.0, 0.0) };
        let g = (inv.transpose() * n).norm();
        (0.5 - (l - s.radius[0] as f64) / g.max(1e-9)).clamp(0.0, 1.0) * s.colour[3] as f64
    }

    /// A shape under the disc is left out only where it cannot show: at every pixel centre
    /// of its box outside `px_bounds_past_disc` it colours nothing or the disc covers it fully
    /// (with a margin: coverage 1 a fifth of a pixel further in, nothing a fifth further out),
    /// over random poses, cameras (scales of 0.15–3 px/mm, mirrored, sheared) and looks (the
    /// link wider than the disc included); and in the paper's scene less than 60 % of the
    /// link's pixels in the disc's part are left to draw.
    #[test]
    fn a_shape_under_the_disc_is_left_out_only_where_the_disc_hides_it() {
        let (arm, (w, h)) = (Arm::default(), (640u32, 480u32));
        let mut rng = crate::rng::Rng::new(23, 4);
        let (mut left, mut whole, mut checked) = (0, 0, 0u64);
        for k in 0..400 {
            let theta = Vector2::new(rng.uniform() * 6.3, 0.2 + rng.uniform() * 2.8);
            let mut spec =
                FrameSpec::new(&arm, theta, smc_control::camera::Camera::default().projection(rng.uniform() * 6.3));
            if k % 4 != 0 {
                // Any invertible K_p: scales, a rotation, a shear, a mirror.
                let (sx, sy) = (0.15 + rng.uniform() * 2.85, 0.15 + rng.uniform() * 2.85);
                let (c, sn) = ((rng.uniform() * 6.3).cos(), (rng.uniform() * 6.3).sin());
                let shear = (rng.uniform() - 0.5) * 0.6;
                let mirror = if k % 7 == 3 { -1.0 } else { 1.0 };
                let kp =
                    nalgebra::Matrix2::new(sx, shear * sx, 0.0, sy * mirror) * nalgebra::Matrix2::new(c, -sn, sn, c);
                let y0 = Vector2::new(rng.uniform() * 640.0, rng.uniform() * 480.0) - kp * spec.wrist;
                spec.projection = Projection::affine(kp, y0);
                spec.look.disc_radius = 4.0 + rng.uniform() * 40.0;
                spec.look.link2_half_width = 2.0 + rng.uniform() * 40.0;
            }
            let arm = spec.arm_shapes();
            let disc = arm[4];
            for s in arm {
                let Some(all) = spec.px_bounds(&[s], w, h) else { continue };
                let past = spec.px_bounds_past_disc(&s, &disc, w, h);
                assert!(past.is_none_or(|p| all.contains(&p)), "frame {k}: {past:?} outside {all:?}");
                if let (0, true, Some(part)) = (k % 4, s.b == disc.a && s.a != s.b, spec.disc_px_bounds(w, h)) {
                    // Of the link's pixels in the disc's part, what is left to draw.
                    let area = |r: Option<Rect>| r.and_then(|r| r.intersect(&part)).map_or(0, |r| r.w * r.h);
                    (left, whole) = (left + area(past), whole + area(Some(all)));
                }
                let g = spec.projection.kp.try_inverse().unwrap().norm();
                for y in all.y..all.y + all.h {
                    for x in all.x..all.x + all.w {
                        if past.is_some_and(|p| p.contains(&Rect { x, y, w: 1, h: 1 })) {
                            continue;
                        }
                        checked += 1;
                        let p = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
                        let mut inward = disc;
                        inward.radius[0] -= (0.2 * g) as f32;
                        let mut outward = s;
                        outward.radius[0] += (0.2 * g) as f32;
                        assert!(
                            coverage(&spec, &outward, p) == 0.0 || coverage(&spec, &inward, p) == 1.0,
                            "frame {k}: pixel ({x}, {y}) of {s:?} shows past the disc"
                        );
                    }
                }
            }
        }
        assert!(whole > 20_000 && left * 5 < whole * 3, "{left} of the link's {whole} px in the disc's parts left");
        assert!(checked > 100_000, "{checked} pixels checked");
    }
}
