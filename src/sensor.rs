//! The rendered measurement: per frame, render the scene at the arm's state and the camera's
//! ψ, track the disc, report the centroid. When nobody needs the whole frame only the tracking
//! window is rendered (scissor) and only the window (CPU path) or the moments (GPU path) come
//! back; full frames are rendered for acquisition and when asked for (dumps, animation). The
//! centroids do not depend on which: a scissored render equals the same window of a full one
//! and both paths give the same integer moments.

use std::sync::{Arc, Mutex};

use image::RgbaImage;
use nalgebra::DVector;
use serde_json::{Map, Value, json};

use crate::Error;
use crate::gpu::Gpu;
use crate::kinematics::Arm;
use crate::render::{FrameSpec, Renderer, SceneLook};
use crate::scenario::TrackerPathChoice;
use crate::sim::{Measurement, Sample, Sensor, TrackStatus};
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
    /// The path for a choice on this adapter. `auto`: the CPU path on CPU (software) adapters,
    /// where a compute dispatch with a small read-back costs more than reading back the 40 KB
    /// window (measured: `smc-servo bench`, `tracker_gpu_window_us` vs
    /// `tracker_cpu_readback_us`); the GPU path on hardware.
    pub fn choose(choice: TrackerPathChoice, gpu: &Gpu) -> Self {
        match choice {
            TrackerPathChoice::Cpu => TrackerPath::Cpu,
            TrackerPathChoice::Gpu => TrackerPath::Gpu,
            TrackerPathChoice::Auto if gpu.report.is_cpu() => TrackerPath::Cpu,
            TrackerPathChoice::Auto => TrackerPath::Gpu,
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

/// Where the rendered sensor leaves each whole frame that was asked for ([`FullFrames`]), with
/// its index, for whoever writes frames (dumps, animation). Holds at most one frame: the
/// observer of the same sample takes it.
pub type FrameSlot = Arc<Mutex<Option<(u64, Arc<RgbaImage>)>>>;

/// What the rendered sensor is made of, besides the GPU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderedConfig {
    /// Frame size (width, height), px.
    pub size: [u32; 2],
    /// The arm to draw.
    pub arm: Arm,
    /// Image noise σ, grey levels.
    pub noise_sigma: f64,
    /// Seed of the image noise.
    pub seed: u64,
    /// The tracker's settings.
    pub tracker: TrackerConfig,
    /// CPU or GPU moments.
    pub path: TrackerPath,
    /// Which frames to render whole.
    pub full: FullFrames,
}

impl RenderedConfig {
    /// The scenario's camera size, arm, image noise, seed and tracker, on this adapter.
    pub fn from_scenario(sc: &crate::scenario::Scenario, gpu: &Gpu, full: FullFrames) -> Self {
        RenderedConfig {
            size: [sc.camera.width, sc.camera.height],
            arm: sc.arm(),
            noise_sigma: sc.noise.image_sigma,
            seed: sc.seed,
            tracker: sc.tracker_config(),
            path: TrackerPath::choose(sc.tracker.path, gpu),
            full,
        }
    }
}

/// Render + track as a [`Sensor`].
pub struct RenderedSensor<'g> {
    gpu: &'g Gpu,
    cfg: RenderedConfig,
    renderer: Renderer,
    gpu_moments: Option<GpuMoments>,
    tracker: Tracker,
    look: SceneLook,
    frames: Option<FrameSlot>,
}

impl<'g> RenderedSensor<'g> {
    /// A renderer and tracker for `cfg`.
    pub fn new(gpu: &'g Gpu, cfg: RenderedConfig) -> Result<Self, Error> {
        let renderer = Renderer::new(gpu, cfg.size[0], cfg.size[1])?;
        let gpu_moments = match cfg.path {
            TrackerPath::Gpu => Some(GpuMoments::new(gpu, renderer.texture())?),
            TrackerPath::Cpu => None,
        };
        let tracker = Tracker::new(cfg.tracker, cfg.size[0], cfg.size[1])?;
        Ok(RenderedSensor { gpu, cfg, renderer, gpu_moments, tracker, look: SceneLook::default(), frames: None })
    }

    /// Leave the whole frames in `slot` (see [`FullFrames`]).
    pub fn with_frame_slot(mut self, slot: FrameSlot) -> Self {
        self.frames = Some(slot);
        self
    }

    /// The tracker path in use.
    pub fn path(&self) -> TrackerPath {
        self.cfg.path
    }

    /// Facts for the summary: adapter, tracker path and settings, image noise.
    pub fn report(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("adapter".into(), json!(self.gpu.report));
        m.insert("tracker_path".into(), json!(self.cfg.path.as_str()));
        m.insert("tracker_window".into(), json!(self.cfg.tracker.window));
        m.insert("tracker_threshold".into(), json!(self.cfg.tracker.threshold));
        m.insert("image_noise_sigma".into(), json!(self.cfg.noise_sigma));
        // Mesa's thread-pool setting in force (set by `run`/`sweep` or by the user).
        m.insert("lp_num_threads".into(), json!(std::env::var("LP_NUM_THREADS").ok()));
        m
    }
}

impl Sensor for RenderedSensor<'_> {
    fn name(&self) -> &str {
        "rendered"
    }

    fn measure(&mut self, sample: &Sample) -> Result<Measurement, Error> {
        let Some(view) = sample.truth.camera else {
            return Err(Error::Input("rendered measurement needs a plant seen by a camera (the visual servo)".into()));
        };
        let mut spec = FrameSpec::new(&self.cfg.arm, view.theta, view.projection);
        spec.look = self.look;
        spec.noise_sigma = self.cfg.noise_sigma;
        spec.seed = self.cfg.seed;
        spec.frame = sample.frame;
        let want_full = match self.cfg.full {
            FullFrames::Never => false,
            FullFrames::Every(k) => sample.frame.is_multiple_of(k.max(1)),
        };
        let tau = self.tracker.config().threshold;
        let track = match self.tracker.next_window() {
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
                self.tracker.accept_window(&m)
            }
            _ => {
                let full = self.renderer.full_rect();
                let img = self.renderer.render_read(self.gpu, &spec, full)?;
                let track = self.tracker.track_cpu(&img)?;
                if let (true, Some(slot)) = (want_full, &self.frames) {
                    let mut s = slot.lock().map_err(|_| Error::Runtime("frame slot poisoned".into()))?;
                    *s = Some((sample.frame, Arc::new(img)));
                }
                track
            }
        };
        let status = match track.status {
            Status::Acquired => TrackStatus::Acquired,
            Status::Ok => TrackStatus::Ok,
            Status::Lost => TrackStatus::Lost,
        };
        let y = track.centroid.map(|(x, y)| DVector::from_row_slice(&[x, y]));
        Ok(Measurement { y, status })
    }
}
