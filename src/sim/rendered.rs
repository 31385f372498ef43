//! The rendered measurement: per frame, render the scene at the arm's state and the camera's
//! ψ, track the disc, report the centroid. When nobody needs the whole frame only the tracking
//! window is rendered (scissor) and only the window (CPU path) or the moments (GPU path) come
//! back; full frames are rendered for acquisition and when asked for (dumps, animation). The
//! centroids do not depend on which: a scissored render equals the same window of a full one
//! and both paths give the same integer moments.

use std::sync::Arc;

use super::{Measurement, SceneState, Sensor, TrackStatus};
use crate::Error;
use crate::gpu::Gpu;
use crate::kinematics::Arm;
use crate::render::{FrameSpec, Renderer, SceneLook};
use crate::tracker::{GpuMoments, Status, Tracker, TrackerConfig, moments_cpu};

/// Where the window's moments are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackerPath {
    /// Read the window back and sum on the CPU.
    Cpu,
    /// Compute shader on the frame texture; read back the sums.
    Gpu,
}

impl TrackerPath {
    /// `auto`: the CPU path on CPU (software) adapters, where a compute dispatch with a small
    /// read-back costs more than reading back the 40 KB window (measured: `smc-servo bench`,
    /// `tracker_gpu_window_us` vs `tracker_cpu_readback_us`); the GPU path on hardware.
    pub fn auto(gpu: &Gpu) -> Self {
        if gpu.report.is_cpu() { TrackerPath::Cpu } else { TrackerPath::Gpu }
    }

    /// `cpu`, `gpu` or `auto` (decided for this adapter).
    pub fn parse(s: &str, gpu: &Gpu) -> Result<Self, Error> {
        match s {
            "cpu" => Ok(TrackerPath::Cpu),
            "gpu" => Ok(TrackerPath::Gpu),
            "auto" => Ok(Self::auto(gpu)),
            other => Err(Error::Input(format!("--tracker {other}: expected cpu, gpu or auto"))),
        }
    }

    /// As written in `summary.json`.
    pub fn as_str(&self) -> &'static str {
        match self {
            TrackerPath::Cpu => "cpu",
            TrackerPath::Gpu => "gpu",
        }
    }
}

/// Which frames are rendered whole even when tracking needs only the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FullFrames {
    /// Only for acquisition.
    Never,
    /// Every k-th frame (k ≥ 1; 1 = every frame).
    Every(u64),
}

/// Render + track as a [`Sensor`].
pub struct RenderedSensor<'g> {
    gpu: &'g Gpu,
    renderer: Renderer,
    gpu_moments: Option<GpuMoments>,
    tracker: Tracker,
    arm: Arm,
    look: SceneLook,
    noise_sigma: f64,
    seed: u64,
    path: TrackerPath,
    full: FullFrames,
}

impl<'g> RenderedSensor<'g> {
    #[allow(clippy::too_many_arguments)]
    /// A renderer and tracker for frames of `size` showing `arm`, with image noise σ, the noise seed, the tracker's settings and path, and which frames to render whole.
    pub fn new(
        gpu: &'g Gpu,
        size: [u32; 2],
        arm: Arm,
        noise_sigma: f64,
        seed: u64,
        tracker: TrackerConfig,
        path: TrackerPath,
        full: FullFrames,
    ) -> Result<Self, Error> {
        let renderer = Renderer::new(gpu, size[0], size[1])?;
        let gpu_moments = match path {
            TrackerPath::Gpu => Some(GpuMoments::new(gpu, renderer.texture())?),
            TrackerPath::Cpu => None,
        };
        let tracker = Tracker::new(tracker, size[0], size[1])?;
        Ok(RenderedSensor {
            gpu,
            renderer,
            gpu_moments,
            tracker,
            arm,
            look: SceneLook::default(),
            noise_sigma,
            seed,
            path,
            full,
        })
    }

    /// The tracker path in use.
    pub fn path(&self) -> TrackerPath {
        self.path
    }
}

impl Sensor for RenderedSensor<'_> {
    fn name(&self) -> &str {
        "rendered"
    }

    fn measure(&mut self, scene: &SceneState) -> Result<Measurement, Error> {
        let mut spec = FrameSpec::new(&self.arm, scene.theta, scene.projection);
        spec.look = self.look;
        spec.noise_sigma = self.noise_sigma;
        spec.seed = self.seed;
        spec.frame = scene.frame;
        let want_full = match self.full {
            FullFrames::Never => false,
            FullFrames::Every(k) => scene.frame.is_multiple_of(k.max(1)),
        };
        let tau = self.tracker.config().threshold;
        let (track, frame) = match self.tracker.next_window() {
            Some(rect) if !want_full => {
                let m = match self.gpu_moments.as_mut() {
                    Some(g) => {
                        self.renderer.render(self.gpu, &spec, Some(rect))?;
                        g.moments(self.gpu, rect, tau)?
                    }
                    None => {
                        // Clean window from the GPU, the same noise added here (bit-identical).
                        let clean = FrameSpec { noise_sigma: 0.0, ..spec };
                        let mut win = self.renderer.render_read(self.gpu, &clean, rect)?;
                        crate::render::add_noise(&mut win, (rect.x, rect.y), &spec);
                        moments_cpu(&win, (rect.x, rect.y), rect, tau)
                    }
                };
                (self.tracker.accept_window(rect, &m), None)
            }
            _ => {
                let full = self.renderer.full_rect();
                let img = self.renderer.render_read(self.gpu, &spec, full)?;
                (self.tracker.track_cpu(&img)?, Some(Arc::new(img)))
            }
        };
        let status = match track.status {
            Status::Acquired => TrackStatus::Acquired,
            Status::Ok => TrackStatus::Ok,
            Status::Lost => TrackStatus::Lost,
        };
        let y = track.centroid.map(|(x, y)| nalgebra::Vector2::new(x, y));
        Ok(Measurement { y, status, frame: if want_full { frame } else { None } })
    }

    fn report(&self) -> serde_json::Map<String, serde_json::Value> {
        let mut m = serde_json::Map::new();
        m.insert("adapter".into(), serde_json::json!(self.gpu.report));
        m.insert("tracker_path".into(), serde_json::json!(self.path.as_str()));
        m.insert("tracker_window".into(), serde_json::json!(self.tracker.config().window));
        m.insert("tracker_threshold".into(), serde_json::json!(self.tracker.config().threshold));
        m.insert("image_noise_sigma".into(), serde_json::json!(self.noise_sigma));
        m
    }
}
