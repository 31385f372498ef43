//! The rendered measurement: per frame, render the scene at the arm's state and the camera's
//! ψ, track the disc, report the centroid. When nobody needs the whole frame only the tracking
//! window is rendered (scissor) and only the window (CPU path) or the moments (GPU path) come
//! back; full frames are rendered for acquisition and when asked for (dumps, animation). The
//! centroids do not depend on which: a scissored render equals the same window of a full one
//! and both paths give the same integer moments.

use std::sync::{Arc, Mutex};

use image::RgbaImage;
use nalgebra::DVector;

use crate::Error;
use crate::kinematics::Arm;
use crate::scenario::TrackerPathChoice;
use crate::scenario::faults::{DiscImage, Fault};
use crate::sim::{Measurement, Sample, Sensor, TrackStatus};
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;
use crate::vision::render::{Renderer, WindowBatch, WindowJob};
use crate::vision::scene::{FrameSpec, SceneLook, WholeFrame};
use crate::vision::tracker::{GpuMoments, Moments, SearchFrame, Status, Track, Tracker, TrackerConfig};

/// Where the window's moments are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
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

/// Where the rendered sensor leaves each whole frame that was asked for ([`FullFrames`]), for
/// whoever writes frames (dumps, animation). Holds at most one frame: the observer of the same
/// sample takes it.
pub type FrameSlot = Arc<Mutex<Option<WholeFrame>>>;

/// Where a rendered sensor leaves the camera's pixels of the frame's tracking window (noise
/// and faults included, the very bytes of the frame), with the window's rectangle: what an
/// observer of the window (the Python environment's `obs="window"`) takes.
pub type WindowSlot = Arc<Mutex<Option<(Rect, RgbaImage)>>>;

/// What the rendered sensor is made of, besides the GPU.
#[derive(Debug, Clone, PartialEq)]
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
    /// The scenario's faults ([`crate::scenario::faults`]).
    pub faults: Arc<[Fault]>,
    /// A Poisson–Gaussian sensor (`noise.model = "poisson-gaussian"`; `noise_sigma` unused).
    pub photon: Option<crate::vision::scene::Photon>,
    /// The scene's shapes (the disc's radius is the scenario's `arm.disc_radius`).
    pub look: SceneLook,
}

impl RenderedConfig {
    /// The scenario's camera size, arm, image noise, seed and tracker, on this adapter.
    pub fn from_scenario(sc: &crate::scenario::Scenario, gpu: &Gpu, full: FullFrames) -> Self {
        let faults = sc.sensor_faults();
        RenderedConfig {
            size: [sc.camera.width, sc.camera.height],
            arm: sc.arm(),
            noise_sigma: sc.noise.image_sigma,
            seed: sc.seed,
            tracker: sc.tracker_config(),
            // Faults are painted on the CPU, so their frames are tracked there; so is a
            // Poisson–Gaussian sensor's noise (the GPU noise pass is Gaussian only).
            path: match faults.iter().any(Fault::paints) || sc.photon().is_some() {
                true => TrackerPath::Cpu,
                false => TrackerPath::choose(sc.tracker.path, gpu),
            },
            full,
            faults: faults.into(),
            photon: sc.photon(),
            look: sc.scene_look(),
        }
    }
}

/// What the next frame must be for the tracker, decided before anything is rendered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FramePlan {
    /// Only the tracking window `rect` (the frame's noise included in `spec`).
    Window {
        /// The frame, noise included.
        spec: FrameSpec,
        /// The tracking window.
        rect: Rect,
    },
    /// Nothing: the frame never arrives (a `drop` fault).
    Dropped,
    /// The whole frame: for acquisition, or because it is wanted (`keep`: hand it on).
    Full {
        /// The frame, noise included.
        spec: FrameSpec,
        /// Whether the frame goes on to the [`FrameSlot`].
        keep: bool,
        /// The tracker's window, if it has one (then the frame is only wanted, not needed).
        window: Option<Rect>,
    },
}

/// The pixels of a planned frame ([`FramePlan`]) as they came back from the renderer, for
/// [`Tracking::measure`]. Frames and windows come without noise (the frame's noise is in
/// `spec`, added on the CPU: the GPU pass's very bytes).
pub enum Pixels<'a> {
    /// The tracking window `rect` of the frame `spec` at t.
    Window {
        /// The frame, noise included.
        spec: &'a FrameSpec,
        /// The sample's time (faults and the blur's velocity depend on it).
        t: f64,
        /// Where the window is in the frame.
        rect: Rect,
        /// Its pixels.
        px: &'a mut RgbaImage,
    },
    /// The whole frame `spec` at t: the faults are painted on it; tracked in the tracker's
    /// `window` when it has one (the frame only wanted, not needed: the noise is added to the
    /// window's copy, the frame's travels with it), else whole — `kept`: the frame goes on to
    /// whoever keeps it (its noise added everywhere), else only where it can weigh.
    Frame {
        /// The frame, noise included.
        spec: &'a FrameSpec,
        /// The sample's time.
        t: f64,
        /// Its pixels.
        px: &'a mut RgbaImage,
        /// The tracker's window in it, if it has one.
        window: Option<Rect>,
        /// Whether a frame tracked whole is kept (then its pixels must all be right).
        kept: bool,
    },
    /// The whole frame `spec` at t when only the disc can weigh
    /// ([`Tracking::only_the_disc_weighs`]) and only its part was rendered: `px` from `origin`,
    /// the frame black elsewhere; tracked whole, as [`Pixels::Frame`] of that frame (not kept)
    /// would be, without the frame.
    FramePart {
        /// The frame, noise included.
        spec: &'a FrameSpec,
        /// The part's pixels.
        px: &'a mut RgbaImage,
        /// Where they are in the frame.
        origin: (u32, u32),
    },
    /// A whole frame with its noise (nothing left to add).
    NoisyFrame(&'a RgbaImage),
    /// The window's moments, computed on the GPU.
    Moments(&'a Moments),
    /// Nothing: the frame never came (a `drop` fault).
    Dropped,
}

/// The GPU-free half of the rendered sensor: the tracker, and what it asks the renderer for at
/// each sample. [`RenderedSensor`] pairs it with one renderer; a batch of runs pairs many with
/// one atlas ([`crate::vision::render::WindowBatch`]). Either way the same calls turn the same pixels
/// into the same measurement.
#[derive(Debug, Clone)]
pub struct Tracking {
    cfg: RenderedConfig,
    tracker: Tracker,
    /// [`crate::vision::scene::noise::noise_bound`] of the image noise.
    noise_bound: i32,
    /// The disc's image at the last frame painted on, and its time (the next frame's velocity,
    /// for the blur, comes from it; a frame painted twice — its window kept for an observer,
    /// then tracked — gets the same image).
    painted: Option<(f64, DiscImage)>,
    /// The exposure's lag of the frame painted last ([`crate::scenario::faults::exposure_lag`]).
    lag: Option<[f64; 2]>,
}

impl Tracking {
    /// A tracker for `cfg`.
    pub fn new(cfg: RenderedConfig) -> Result<Self, Error> {
        let tracker = Tracker::new(cfg.tracker, cfg.size[0], cfg.size[1])?;
        let noise_bound = match &cfg.photon {
            Some(p) => crate::vision::scene::noise::noise_bound(p.sigma_at(255) as f64),
            None => crate::vision::scene::noise::noise_bound(cfg.noise_sigma),
        };
        Ok(Tracking { cfg, tracker, noise_bound, painted: None, lag: None })
    }

    /// The configuration.
    pub fn config(&self) -> &RenderedConfig {
        &self.cfg
    }

    /// The frame to render for `sample`, noise included.
    pub fn spec(&self, sample: &Sample) -> Result<FrameSpec, Error> {
        let Some((view, projection)) = sample.truth.camera.and_then(|v| Some((v, v.projection?))) else {
            return Err(Error::input("rendered measurement needs a plant seen by a camera (the visual servo)"));
        };
        let mut spec = FrameSpec::new(&self.cfg.arm, view.theta, projection);
        spec.look = self.cfg.look;
        spec.noise_sigma = self.cfg.noise_sigma;
        spec.photon = self.cfg.photon;
        spec.seed = self.cfg.seed;
        spec.frame = sample.frame;
        Ok(spec)
    }

    /// What to render for `sample`: the window when the tracker has one and nobody wants the
    /// whole frame, else the whole frame.
    pub fn plan(&mut self, sample: &Sample) -> Result<FramePlan, Error> {
        if sample.unanswered {
            self.tracker.doubt();
        }
        self.tracker.expect(sample.predicted.map(|p| (p[0], p[1])));
        let spec = self.spec(sample)?;
        if crate::scenario::faults::dropped(&self.cfg.faults, self.cfg.seed, sample.frame, sample.t) {
            return Ok(FramePlan::Dropped);
        }
        let want_full = match self.cfg.full {
            FullFrames::Never => false,
            FullFrames::Every(k) => sample.frame.is_multiple_of(k.max(1)),
        };
        Ok(match self.tracker.next_window() {
            Some(rect) if !want_full => FramePlan::Window { spec, rect },
            window => FramePlan::Full { spec, keep: want_full, window },
        })
    }

    /// The measurement of a planned frame from its pixels as they came back from the renderer:
    /// the one entry point of the tracker's half (what each kind of pixels needs — the faults
    /// painted, the noise added where it can weigh — is done here).
    pub fn measure(&mut self, pixels: Pixels<'_>) -> Result<Measurement, Error> {
        self.lag = None;
        let mut m = match pixels {
            Pixels::Window { spec, t, rect, px } => Ok(self.clean_window(spec, t, rect, px)),
            Pixels::Frame { spec, t, px, window: Some(rect), .. } => Ok(self.clean_frame_window(spec, t, px, rect)),
            Pixels::Frame { spec, t, px, window: None, kept: true } => self.clean_full(spec, t, px),
            Pixels::Frame { spec, t, px, window: None, kept: false } => self.clean_full_for_tracking(spec, t, px),
            Pixels::FramePart { spec, px, origin } => self.part_for_tracking(spec, px, origin),
            Pixels::NoisyFrame(img) => self.full(img),
            Pixels::Moments(m) => Ok(measurement(self.tracker.accept_window(m))),
            Pixels::Dropped => Ok(Measurement::new(None, TrackStatus::Dropped)),
        }?;
        // (What the blur painted moved the disc's truth: the identity check judges against it.)
        m.truth_lag = self.lag;
        Ok(m)
    }

    /// Whether only the pixels the disc colours can weigh in a measurement, so that a window may
    /// be rendered only there ([`crate::vision::render::WindowJob::only_disc`]). Every other shape is
    /// neutral grey (R = G = B), so elsewhere a pixel's redness is 0, and with the noise bounded
    /// so that 0 stays at most τ − 2·max|noise| it weighs 0 whatever its grey. Not with faults
    /// that paint, nor with noise that can lift grey over τ.
    pub fn only_the_disc_weighs(&self) -> bool {
        let floor = self.tracker.threshold() as i32 - 2 * self.noise_bound;
        !self.paints() && floor >= 0
    }

    /// When only the disc weighs, the frame pixels it can colour (empty: none in the frame).
    fn disc_part(&self, spec: &FrameSpec) -> Option<Rect> {
        let [w, h] = self.cfg.size;
        self.only_the_disc_weighs().then(|| spec.disc_px_bounds(w, h).unwrap_or(Rect { x: 0, y: 0, w: 0, h: 0 }))
    }

    /// The measurement from the window of a [`FramePlan::Window`] rendered without noise:
    /// the frame's noise is added here (the GPU pass's very bytes) wherever it can change a
    /// redness weight ([`crate::vision::scene::noise::add_noise_for_tracking`]), then the moments — exactly
    /// those of the noisy frame's window.
    fn clean_window(&mut self, spec: &FrameSpec, t: f64, rect: Rect, win: &mut RgbaImage) -> Measurement {
        let painted = self.paint_faults(spec, t, win, (rect.x, rect.y));
        self.track_clean_window(spec, rect, win, painted)
    }

    /// [`Tracking::clean_window`] for the window `rect` of a whole noise-free frame, the faults
    /// painted on the frame itself (so that whoever keeps the frame sees them too).
    fn clean_frame_window(&mut self, spec: &FrameSpec, t: f64, img: &mut RgbaImage, rect: Rect) -> Measurement {
        let painted = self.paint_faults(spec, t, img, (0, 0));
        let mut win = rect.crop(img);
        self.track_clean_window(spec, rect, &mut win, painted)
    }

    fn track_clean_window(&mut self, spec: &FrameSpec, rect: Rect, win: &mut RgbaImage, painted: bool) -> Measurement {
        let tau = self.tracker.threshold();
        if painted {
            // Painted pixels may weigh anywhere: the noise goes everywhere.
            crate::vision::scene::noise::add_noise(win, (rect.x, rect.y), spec);
            return measurement(self.tracker.window_track(win, (rect.x, rect.y)));
        }
        // When only the disc can weigh, its pixels are looked for only where it can be.
        let only = self.disc_part(spec);
        crate::vision::scene::noise::add_noise_for_tracking(win, (rect.x, rect.y), spec, tau, self.noise_bound, only);
        // (And its moments summed only there: elsewhere every pixel weighs 0.)
        measurement(self.tracker.window_track_within(win, (rect.x, rect.y), only))
    }

    /// The measurement from a whole frame (noise included).
    fn full(&mut self, img: &RgbaImage) -> Result<Measurement, Error> {
        Ok(measurement(self.tracker.update(img)?))
    }

    /// The measurement from a whole frame rendered without noise: the faults painted at t,
    /// the frame's noise added (the GPU pass's bytes), then tracked.
    fn clean_full(&mut self, spec: &FrameSpec, t: f64, img: &mut RgbaImage) -> Result<Measurement, Error> {
        self.paint_faults(spec, t, img, (0, 0));
        crate::vision::scene::noise::add_noise(img, (0, 0), spec);
        self.full(img)
    }

    /// [`Tracking::clean_full`] for a frame nobody keeps: when only the disc weighs, the noise
    /// only where it can change a weight ([`crate::vision::scene::noise::add_noise_for_tracking`]), the
    /// measurement exactly that of the noisy frame; its other pixels need not be right.
    fn clean_full_for_tracking(&mut self, spec: &FrameSpec, t: f64, img: &mut RgbaImage) -> Result<Measurement, Error> {
        let Some(only) = self.disc_part(spec) else { return self.clean_full(spec, t, img) };
        let tau = self.tracker.threshold();
        crate::vision::scene::noise::add_noise_for_tracking(img, (0, 0), spec, tau, self.noise_bound, Some(only));
        self.full(img)
    }

    /// [`Tracking::clean_full_for_tracking`] of the frame that is `px` from `origin` and black
    /// elsewhere: the noise where it can change a weight (in the disc's part), then the
    /// tracker's verdict on that frame ([`Tracker::update_search_frame`]).
    fn part_for_tracking(
        &mut self,
        spec: &FrameSpec,
        px: &mut RgbaImage,
        origin: (u32, u32),
    ) -> Result<Measurement, Error> {
        let Some(only) = self.disc_part(spec) else {
            return Err(Error::runtime("a frame's part tracked whole where more than the disc can weigh"));
        };
        let tau = self.tracker.threshold();
        crate::vision::scene::noise::add_noise_for_tracking(px, origin, spec, tau, self.noise_bound, Some(only));
        let frame = SearchFrame::black_outside(px, origin, (self.cfg.size[0], self.cfg.size[1]))
            .ok_or_else(|| Error::runtime("a frame's part outside the frame"))?;
        Ok(measurement(self.tracker.update_search_frame(&frame)?))
    }

    /// Paint the faults active at t on `img` (the frame from `origin`); whether anything was.
    /// Without painting faults, nothing is done (the per-frame path of a plain run).
    pub fn paint_faults(&mut self, spec: &FrameSpec, t: f64, img: &mut RgbaImage, origin: (u32, u32)) -> bool {
        if !self.paints() {
            return false;
        }
        let disc = self.disc_at(spec, t);
        self.lag = crate::scenario::faults::exposure_lag(&self.cfg.faults, t, &disc);
        crate::scenario::faults::paint(&self.cfg.faults, img, origin, t, disc)
    }

    /// The disc's image at t (velocity from the last frame painted on), remembered for the next.
    fn disc_at(&mut self, spec: &FrameSpec, t: f64) -> DiscImage {
        let mut d = disc_image(spec);
        match self.painted {
            Some((t0, same)) if t0 == t => return same,
            Some((t0, before)) if t > t0 => {
                let c0 = before.centre;
                d.velocity = [(d.centre[0] - c0[0]) / (t - t0), (d.centre[1] - c0[1]) / (t - t0)];
            }
            _ => {}
        }
        self.painted = Some((t, d));
        d
    }

    /// Whether any fault paints pixels.
    pub fn paints(&self) -> bool {
        self.cfg.faults.iter().any(Fault::paints)
    }
}

/// Where the disc is in `spec`'s image and how large (its largest image radius).
fn disc_image(spec: &FrameSpec) -> DiscImage {
    let kp = spec.projection.local_kp(spec.wrist);
    let scale = kp.column(0).norm().max(kp.column(1).norm());
    let c = spec.disc_px();
    DiscImage { centre: [c[0], c[1]], radius: spec.look.disc_radius * scale, velocity: [0.0; 2] }
}

fn measurement(track: Track) -> Measurement {
    let status = match track.status {
        Status::Acquired => TrackStatus::Acquired,
        Status::Ok => TrackStatus::Ok,
        Status::Lost => TrackStatus::Lost,
    };
    let y = track.centroid.map(|(x, y)| DVector::from_row_slice(&[x, y]));
    Measurement { y, status, ambiguous: track.ambiguous, reason: track.reason, truth_lag: None }
}

/// Render + track as a [`Sensor`].
pub struct RenderedSensor<'g> {
    gpu: &'g Gpu,
    tracking: Tracking,
    renderer: Renderer,
    gpu_moments: Option<GpuMoments>,
    frames: Option<FrameSlot>,
    windows: Option<WindowSlot>,
    ahead: Option<LookAhead>,
}

/// Pixels the look-ahead window extends past this frame's window on each side: the next
/// window (centred on this frame's centroid) must fall inside it, so this bounds the disc's
/// image motion per frame that the look-ahead covers (the paper's runs move ≤ 3 px a frame).
pub const LOOK_AHEAD_MARGIN: u32 = 16;

/// The next frame's window, rendered while this frame is tracked and controlled: two one-slot
/// batches taking turns, so that one renders while the other's pixels are read.
struct LookAhead {
    batches: [WindowBatch; 2],
    /// What the batch `turn` is rendering: its job (the frame, noise-free, and the grown window).
    in_flight: Option<(usize, WindowJob)>,
    turn: usize,
    /// Frames measured from a look-ahead render, and frames it missed (rendered anew).
    hits: u64,
    misses: u64,
}

impl<'g> RenderedSensor<'g> {
    /// A renderer and tracker for `cfg`.
    pub fn new(gpu: &'g Gpu, cfg: RenderedConfig) -> Result<Self, Error> {
        let renderer = Renderer::new(gpu, cfg.size[0], cfg.size[1])?;
        let gpu_moments = match cfg.path {
            TrackerPath::Gpu => Some(GpuMoments::new(gpu, renderer.texture())?),
            TrackerPath::Cpu => None,
        };
        Ok(RenderedSensor {
            gpu,
            tracking: Tracking::new(cfg)?,
            renderer,
            gpu_moments,
            frames: None,
            windows: None,
            ahead: None,
        })
    }

    /// Render the next frame's window while this one is tracked ([`Sensor::measure_ahead`]),
    /// when the loop can say what the next sample is (latency ≥ one period), the CPU moments
    /// are in use and no whole frames are wanted. The measurements are those without it: a
    /// look-ahead render is used only if its frame is the real next frame and its window
    /// holds the real next window; otherwise that frame is rendered as usual.
    pub fn with_look_ahead(mut self, on: bool) -> Result<Self, Error> {
        let cfg = &self.tracking.cfg;
        // (Through a lens too, since its arm is drawn in one pass over the disc's part: 4 800–
        // 6 200 fps with it, 2 600–3 400 without, logs byte-identical.)
        self.ahead = if on && cfg.path == TrackerPath::Cpu && cfg.full == FullFrames::Never {
            let frame = (cfg.size[0], cfg.size[1]);
            let n = cfg.tracker.window + 2 * LOOK_AHEAD_MARGIN;
            let slot = (n.min(frame.0), n.min(frame.1));
            let batch = || WindowBatch::new(self.gpu, frame, slot, 1);
            Some(LookAhead { batches: [batch()?, batch()?], in_flight: None, turn: 0, hits: 0, misses: 0 })
        } else {
            None
        };
        Ok(self)
    }

    /// Frames measured from a look-ahead render and frames it missed, if it is on.
    pub fn look_ahead_counts(&self) -> Option<(u64, u64)> {
        self.ahead.as_ref().map(|a| (a.hits, a.misses))
    }

    /// Start rendering `next`'s frame, noise-free, over `around` grown by the margin.
    fn start_ahead(&mut self, next: &Sample, around: Rect) -> Result<(), Error> {
        let Some(a) = self.ahead.as_mut() else { return Ok(()) };
        let spec = self.tracking.spec(next)?;

        let [w, h] = self.tracking.cfg.size;
        let mut job = WindowJob::whole(0, spec.clean(), around.grown_within(LOOK_AHEAD_MARGIN, w, h));
        // Only what the disc colours, when nothing else can weigh (the batch's sweeps do the
        // same): the moments are those of the whole window (no window slot is kept with the
        // look-ahead, so no one sees the rest).
        job.only_disc = self.tracking.only_the_disc_weighs();
        a.turn = 1 - a.turn;
        // The background this frame's camera already has in the renderer (an acquisition's
        // whole frame draws it), rather than the batch rendering its own part of it again.
        a.batches[a.turn].share_background(self.gpu, 0, &self.renderer, &job.spec)?;
        a.batches[a.turn].submit(self.gpu, std::slice::from_ref(&job))?;
        a.in_flight = Some((a.turn, job));
        Ok(())
    }

    /// Leave each frame's tracking window in `slot` (a window render's rectangle; on a whole
    /// frame, the window's size centred on the measured centroid). Needs the CPU moments (the
    /// GPU path reads no pixels back) and turns the look-ahead off.
    pub fn with_window_slot(mut self, slot: WindowSlot) -> Result<Self, Error> {
        if self.gpu_moments.is_some() {
            return Err(Error::input("the tracking window's pixels need tracker.path = \"cpu\""));
        }
        self.windows = Some(slot);
        self.ahead = None;
        Ok(self)
    }

    /// The noise-free window `clean` at `rect` as the camera sees it: the faults painted, the
    /// frame's noise added (the same bytes as the noisy frame's there).
    fn keep_window(&mut self, spec: &FrameSpec, t: f64, rect: Rect, clean: &RgbaImage) -> Result<(), Error> {
        let Some(slot) = self.windows.clone() else { return Ok(()) };
        let mut win = clean.clone();
        self.tracking.paint_faults(spec, t, &mut win, (rect.x, rect.y));
        crate::vision::scene::noise::add_noise(&mut win, (rect.x, rect.y), spec);
        *slot.lock().map_err(|_| Error::Runtime("window slot poisoned".into()))? = Some((rect, win));
        Ok(())
    }

    /// Leave the whole frames in `slot` (see [`FullFrames`]).
    pub fn with_frame_slot(mut self, slot: FrameSlot) -> Self {
        self.frames = Some(slot);
        self
    }

    /// The tracker path in use.
    pub fn path(&self) -> TrackerPath {
        self.tracking.cfg.path
    }

    /// Facts for the summary: adapter, tracker path and settings, image noise.
    pub fn report(&self) -> SensorReport {
        SensorReport::new(self.gpu, &self.tracking.cfg)
    }
}

/// What the summary says of a rendered sensor.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SensorReport {
    /// The adapter in use.
    pub adapter: crate::vision::gpu::AdapterReport,
    /// `cpu` or `gpu` moments.
    pub tracker_path: TrackerPath,
    /// The window's side, px.
    pub tracker_window: u32,
    /// The redness threshold τ, grey levels.
    pub tracker_threshold: u8,
    /// Image noise σ, grey levels.
    pub image_noise_sigma: f64,
    /// Mesa's thread-pool setting in force (set by `run`/`sweep` or by the user).
    pub lp_num_threads: Option<String>,
}

impl SensorReport {
    /// The facts of `cfg` on `gpu`.
    pub fn new(gpu: &Gpu, cfg: &RenderedConfig) -> Self {
        SensorReport {
            adapter: gpu.report.clone(),
            tracker_path: cfg.path,
            tracker_window: cfg.tracker.window,
            tracker_threshold: cfg.tracker.threshold,
            image_noise_sigma: cfg.noise_sigma,
            lp_num_threads: std::env::var("LP_NUM_THREADS").ok(),
        }
    }
}

impl Sensor for RenderedSensor<'_> {
    fn name(&self) -> &str {
        "rendered"
    }

    fn measure(&mut self, sample: &Sample) -> Result<Measurement, smc_control::Error> {
        let plan = self.tracking.plan(sample)?;
        Ok(self.measure_planned(sample, plan)?)
    }

    fn looks_ahead(&self) -> bool {
        self.ahead.is_some()
    }

    fn measure_ahead(&mut self, sample: &Sample, next: Option<&Sample>) -> Result<Measurement, smc_control::Error> {
        Ok(self.measure_with_look_ahead(sample, next)?)
    }
}

impl RenderedSensor<'_> {
    /// [`Sensor::measure_ahead`]: this frame from the look-ahead render when it holds it, the
    /// next frame's render started before this one is waited for.
    fn measure_with_look_ahead(&mut self, sample: &Sample, next: Option<&Sample>) -> Result<Measurement, Error> {
        let plan = self.tracking.plan(sample)?;
        let Some(a) = self.ahead.as_mut() else { return self.measure_planned(sample, plan) };
        // The look-ahead render is this frame's if it drew this very frame over a window that
        // holds this frame's window.
        let hit = match (a.in_flight.take(), &plan) {
            (Some((b, job)), FramePlan::Window { spec, rect })
                if job.spec == spec.clean() && job.rect.contains(rect) =>
            {
                Some((b, job, *spec, *rect))
            }
            _ => None,
        };
        match hit {
            Some((b, job, spec, rect)) => {
                a.hits += 1;
                // The next frame goes in before this one is waited for, so that it renders
                // while this one is read back, tracked and controlled.
                if let Some(n) = next {
                    self.start_ahead(n, rect)?;
                }
                let a = self.ahead.as_mut().ok_or_else(|| Error::Runtime("look-ahead dropped".into()))?;
                a.batches[b].wait(self.gpu)?;
                let grown = a.batches[b].window(&job)?;
                let mut win = Rect { x: rect.x - job.rect.x, y: rect.y - job.rect.y, ..rect }.crop(&grown);
                self.tracking.measure(Pixels::Window { spec: &spec, t: sample.t, rect, px: &mut win })
            }
            None => {
                a.misses += 1;
                let m = self.measure_planned(sample, plan)?;
                // The next window is now known exactly.
                if let (Some(n), Some(rect)) = (next, self.tracking.tracker.next_window()) {
                    self.start_ahead(n, rect)?;
                }
                Ok(m)
            }
        }
    }

    /// Measure `sample` as `plan` says, synchronously.
    fn measure_planned(&mut self, sample: &Sample, plan: FramePlan) -> Result<Measurement, Error> {
        match plan {
            FramePlan::Window { spec, rect } => match self.gpu_moments.as_mut() {
                Some(g) => {
                    self.renderer.render(self.gpu, &spec, Some(rect))?;
                    let m = g.moments(self.gpu, rect, self.tracking.tracker.threshold())?;
                    self.tracking.measure(Pixels::Moments(&m))
                }
                None => {
                    // Clean window from the GPU, the same noise added on the CPU (bit-identical).
                    // When only the disc weighs and nobody keeps the window, the arm is drawn
                    // only where the disc can be (its pixels exact, the rest background grey,
                    // weighing 0 either way): the measurement is the whole window's.
                    let clean = spec.clean();
                    let part = if self.windows.is_none() { self.tracking.disc_part(&spec) } else { None };
                    let mut win = self.renderer.render_read_part(self.gpu, &clean, rect, part)?;
                    self.keep_window(&spec, sample.t, rect, &win)?;
                    self.tracking.measure(Pixels::Window { spec: &spec, t: sample.t, rect, px: &mut win })
                }
            },
            FramePlan::Dropped => self.tracking.measure(Pixels::Dropped),
            FramePlan::Full { spec, keep, window } => {
                let full = self.renderer.full_rect();
                // Wanted, not needed (CPU path): clean, tracked in its window as a window render
                // would be, the frame's noise travelling with it. With painting faults: clean,
                // the faults painted before the noise.
                let window = window.filter(|_| self.gpu_moments.is_none());
                let (m, frame) = if window.is_some() || self.tracking.paints() {
                    let clean = spec.clean();
                    let mut img = self.renderer.render_read(self.gpu, &clean, full)?;
                    let (t, px) = (sample.t, &mut img);
                    let m = self.tracking.measure(Pixels::Frame { spec: &spec, t, px, window, kept: true })?;
                    (m, WholeFrame { index: sample.frame, image: Arc::new(img), noise: window.map(|_| spec) })
                } else {
                    let img = self.renderer.render_read(self.gpu, &spec, full)?;
                    let m = self.tracking.measure(Pixels::NoisyFrame(&img))?;
                    (m, WholeFrame { index: sample.frame, image: Arc::new(img), noise: None })
                };
                if self.windows.is_some() {
                    // The window's size around the centroid just measured (or the frame's centre).
                    let (w, h) = (full.w, full.h);
                    let n = self.tracking.config().tracker.window.min(w).min(h);
                    let (cx, cy) = m.y.as_ref().map_or((w as f64 / 2.0, h as f64 / 2.0), |y| (y[0], y[1]));
                    let at = |c: f64, size: u32| ((c - n as f64 / 2.0).round().max(0.0) as u32).min(size - n);
                    let rect = Rect { x: at(cx, w), y: at(cy, h), w: n, h: n };
                    let mut win = rect.crop(&frame.image);
                    if let Some(noise) = &frame.noise {
                        crate::vision::scene::noise::add_noise(&mut win, (rect.x, rect.y), noise);
                    }
                    if let Some(slot) = &self.windows {
                        *slot.lock().map_err(|_| Error::Runtime("window slot poisoned".into()))? = Some((rect, win));
                    }
                }
                if let (true, Some(slot)) = (keep, &self.frames) {
                    let mut s = slot.lock().map_err(|_| Error::Runtime("frame slot poisoned".into()))?;
                    *s = Some(frame);
                }
                Ok(m)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(sc: &str, sigma: f64) -> RenderedConfig {
        let sc = crate::scenario::builtin(sc).unwrap();
        RenderedConfig {
            size: [sc.camera.width, sc.camera.height],
            arm: sc.arm(),
            noise_sigma: sigma,
            seed: 1,
            tracker: sc.tracker_config(),
            path: TrackerPath::Cpu,
            full: FullFrames::Never,
            faults: sc.faults.clone().into(),
            photon: None,
            look: SceneLook::default(),
        }
    }

    /// Only the disc weighs when nothing else can: not when noise can lift grey over τ (τ = 40:
    /// σ = 4 bounds the noise by 15, σ = 8 by 29) or when faults paint.
    #[test]
    fn only_the_disc_weighs_when_nothing_else_can() {
        assert!(Tracking::new(config("paper", 4.0)).unwrap().only_the_disc_weighs());
        assert!(!Tracking::new(config("paper", 8.0)).unwrap().only_the_disc_weighs());
        assert!(!Tracking::new(config("faults", 4.0)).unwrap().only_the_disc_weighs());
    }
}
