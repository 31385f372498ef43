//! `smc-servo render`: one frame of a scenario's scene with its ground-truth sidecar.

use std::path::PathBuf;

use nalgebra::Vector2;
use serde_json::json;

use super::check_writable;
use crate::Error;
use crate::error::Param;
use crate::report::output;
use crate::scenario::Scenario;
use crate::vision::gpu::{BackendChoice, Gpu};
use crate::vision::render::Renderer;
use crate::vision::scene::FrameSpec;

/// One frame of a scenario's scene to render.
#[derive(Debug, Clone)]
pub struct RenderRequest {
    /// The scenario (arm, camera, noise, seed).
    pub scenario: Scenario,
    /// Joint angles (default: θ(0)).
    pub theta: Option<Vector2<f64>>,
    /// Camera angle (default: ψ(0)).
    pub psi: Option<f64>,
    /// Image noise σ (default: the scenario's).
    pub noise: Option<f64>,
    /// Noise seed (default: the scenario's).
    pub seed: Option<u64>,
    /// Frame index (selects the noise pattern).
    pub frame: u64,
    /// GPU backend.
    pub backend: BackendChoice,
    /// The PNG; the sidecar goes beside it with the extension `.json`.
    pub out: PathBuf,
}

/// What [`render_frame`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// The PNG.
    pub png: PathBuf,
    /// The JSON sidecar of its ground truth.
    pub sidecar: PathBuf,
    /// The analytic disc centroid, px.
    pub disc_px: Vector2<f64>,
    /// ψ, rad.
    pub psi: f64,
    /// (width, height), px.
    pub size: [u32; 2],
    /// The adapter, in words.
    pub adapter: String,
}

impl std::fmt::Display for Rendered {
    /// What `render` prints.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ([w, h], d) = (self.size, self.disc_px);
        write!(
            f,
            "wrote {} ({w}×{h}, ψ = {:.4}, disc at ({:.3}, {:.3}) px) and {} on {}",
            self.png.display(),
            self.psi,
            d[0],
            d[1],
            self.sidecar.display(),
            self.adapter
        )
    }
}

/// One frame of a scenario's scene, validated: what to render and its ground truth.
#[derive(Debug, Clone)]
pub struct SceneFrame {
    /// The frame as the renderer takes it (pose, camera map, noise, seed, index).
    pub spec: FrameSpec,
    /// Joint angles, rad.
    pub theta: Vector2<f64>,
    /// Camera angle, rad.
    pub psi: f64,
}

impl SceneFrame {
    /// The frame at θ and ψ (defaults: θ(0), ψ(0)) with noise σ (default: the scenario's) for
    /// `seed` (default: the scenario's) and `frame`; an error names the parameter
    /// ([`Param::Theta`], [`Param::Psi`], [`Param::Noise`]).
    pub fn new(
        sc: &Scenario,
        theta: Option<Vector2<f64>>,
        psi: Option<f64>,
        noise: Option<f64>,
        seed: Option<u64>,
        frame: u64,
    ) -> Result<Self, Error> {
        let theta = theta.unwrap_or(sc.theta0());
        let psi = psi.unwrap_or(sc.camera.psi.initial);
        let sigma = noise.unwrap_or(sc.noise.image_sigma);
        for (param, v) in [(Param::Theta, theta[0]), (Param::Theta, theta[1]), (Param::Psi, psi), (Param::Noise, sigma)]
        {
            if !v.is_finite() {
                return Err(Error::param(param, None, format!("must be finite (got {v})")));
            }
        }
        if sigma < 0.0 {
            return Err(Error::param(Param::Noise, None, format!("σ must be ≥ 0 grey levels (got {sigma})")));
        }
        let vs = sc.visual_servo();
        let mut spec = FrameSpec::new(&vs.arm, theta, vs.camera.projection(psi));
        spec.look = sc.scene_look();
        spec.noise_sigma = sigma;
        // The scenario's Poisson–Gaussian sensor, unless a Gaussian σ was asked for.
        spec.photon = if noise.is_none() { sc.photon() } else { None };
        spec.seed = seed.unwrap_or(sc.seed);
        spec.frame = frame;
        Ok(SceneFrame { spec, theta, psi })
    }

    /// The ground truth (the sidecar's keys but the adapter): K_p, y₀, the disc's world position
    /// and analytic centroid, its radius, the pose, noise, seed, frame and size.
    pub fn truth(&self, sc: &Scenario) -> serde_json::Value {
        let (spec, theta) = (&self.spec, self.theta);
        let (kp, y0, d) = (spec.projection.kp, spec.projection.y0, spec.disc_centroid_px());
        let mut truth = json!({
            "kp": [[kp[(0, 0)], kp[(0, 1)]], [kp[(1, 0)], kp[(1, 1)]]],
            "y0": [y0[0], y0[1]],
            "disc_world_mm": [spec.wrist[0], spec.wrist[1]],
            "disc_px_true": [d[0], d[1]],
            "disc_radius_mm": spec.look.disc_radius,
            "psi": self.psi,
            "theta": [theta[0], theta[1]],
            "noise_sigma": spec.noise_sigma,
            "seed": spec.seed,
            "frame": spec.frame,
            "width": sc.camera.width,
            "height": sc.camera.height,
            "scenario": sc.name,
        });
        if let Some(p) = &spec.photon {
            truth["sensor"] = json!({
                "model": "poisson-gaussian",
                "full_well_e": p.full_well,
                "read_noise_e": p.read_noise,
                "gain_e_per_grey": p.gain(),
                "variance_grey2": "c / gain + (read_noise / gain)^2 at clean grey level c",
            });
        }
        if let Some(ph) = &spec.projection.pinhole {
            // What OpenCV needs to project a workspace point (x, y, 0) mm: `cv2.projectPoints`
            // gives its pixel with centres at integers (ours are at i + ½: add ½ to compare).
            let c = spec.disc_px();
            truth["camera_model"] = json!("pinhole");
            truth["opencv"] = json!({
                "camera_matrix": ph.camera_matrix(),
                "dist_coeffs": ph.dist,
                "rvec": ph.rvec(),
                "tvec": [ph.t[0], ph.t[1], ph.t[2]],
                "pixel_centres": "OpenCV's pixel (i, j) is centred at (i, j); these files' at (i + 0.5, j + 0.5)",
            });
            truth["disc"] =
                json!({ "centre_world_mm": [spec.wrist[0], spec.wrist[1], 0.0], "radius_mm": spec.look.disc_radius });
            truth["disc_centre_px"] = json!([c[0], c[1]]);
        }
        truth
    }
}

/// Render one frame to a PNG with a JSON sidecar of its ground truth (K_p, y₀, the disc's
/// analytic centroid, the pose, noise and adapter).
pub fn render_frame(req: &RenderRequest) -> Result<Rendered, Error> {
    let sc = &req.scenario;
    let f = SceneFrame::new(sc, req.theta, req.psi, req.noise, req.seed, req.frame)?;
    let out = &req.out;
    if out.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()) != Some("png".into()) {
        return Err(Error::param(Param::Out, Some(out.display().to_string()), "must end in .png"));
    }
    check_writable(Param::Out, out)?;
    let cam = sc.camera();
    let gpu = Gpu::open(req.backend)?;
    let mut renderer = Renderer::new(&gpu, cam.size[0], cam.size[1])?;
    renderer.render(&gpu, &f.spec, None)?;
    let img = renderer.read_full(&gpu)?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Runtime(format!("PNG encoding: {e}")))?;
    let mut sidecar = f.truth(sc);
    sidecar["adapter"] = json!(gpu.report);
    let json_path = out.with_extension("json");
    output::write_atomic(out, &png)?;
    output::write_json_atomic(&json_path, &sidecar)?;
    Ok(Rendered {
        png: out.clone(),
        sidecar: json_path,
        disc_px: f.spec.disc_centroid_px(),
        psi: f.psi,
        size: cam.size,
        adapter: gpu.report.to_string(),
    })
}
