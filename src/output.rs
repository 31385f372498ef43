//! Files at the edge: the run folder, the streamed `log.csv`, the atomically written
//! `summary.json`. Nothing here knows how frames are produced.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::Error;
use crate::control::Switch;
use crate::sim::{FrameRecord, Observer};

/// The fixed leading columns of `log.csv`; later columns may be added after these.
pub const LOG_HEADER: &[&str] = &[
    "t",
    "frame",
    "y1",
    "y2",
    "ym1",
    "ym2",
    "e1",
    "e2",
    "e_norm",
    "phi_m",
    "q",
    "k",
    "u1",
    "u2",
    "theta1",
    "theta2",
    "psi",
    "track_status",
    "cx_true",
    "cy_true",
    "rho",
    "saturated",
    "damped",
];

/// Prepare the output folder: `dir` if given (refusing a non-empty one without `force`), else a
/// new `runs/<scenario>-NNNN`. Fails before anything is written if the folder is unusable.
pub fn prepare_dir(dir: Option<&Path>, scenario: &str, force: bool) -> Result<PathBuf, Error> {
    let dir = match dir {
        Some(d) => d.to_path_buf(),
        None => {
            let base = Path::new("runs");
            let safe: String = scenario
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
                .collect();
            (1..10_000)
                .map(|i| base.join(format!("{safe}-{i:04}")))
                .find(|p| !p.exists())
                .ok_or_else(|| Error::Input("runs/: no free run folder name left".into()))?
        }
    };
    let show = dir.display();
    if dir.exists() {
        if !dir.is_dir() {
            return Err(Error::Input(format!("output {show}: exists and is not a folder")));
        }
        let non_empty = fs::read_dir(&dir)
            .map_err(|e| Error::Input(format!("output {show}: {}", crate::io_reason(&e))))?
            .next()
            .is_some();
        if non_empty && !force {
            return Err(Error::Input(format!("output {show}: folder is not empty (use --force to overwrite)")));
        }
    }
    fs::create_dir_all(&dir).map_err(|e| Error::Input(format!("output {show}: {}", crate::io_reason(&e))))?;
    // Probe writability now, so a read-only folder is an input error and not a half-run.
    probe_writable(&dir).map_err(|why| Error::Input(format!("output {show}: not writable: {why}")))?;
    Ok(dir)
}

/// Whether a file can be created in `dir` (creates one and removes it); the reason if not.
pub fn probe_writable(dir: &Path) -> Result<(), String> {
    let probe = dir.join(format!(".smc-servo-probe-{}", std::process::id()));
    File::create(&probe).map_err(|e| crate::io_reason(&e))?;
    let _ = fs::remove_file(&probe);
    Ok(())
}

/// A text file written one whole line at a time and flushed per line, so it is valid up to its
/// last line even if the process dies.
struct LineWriter {
    out: BufWriter<File>,
    path: PathBuf,
    line: String,
}

impl LineWriter {
    fn create(path: &Path, first_line: String) -> Result<Self, Error> {
        let f =
            File::create(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
        let mut w = LineWriter { out: BufWriter::new(f), path: path.to_path_buf(), line: first_line };
        w.flush_line()?;
        Ok(w)
    }

    /// Write the line built in `self.line` and start a new one.
    fn flush_line(&mut self) -> Result<(), Error> {
        self.line.push('\n');
        let r = self.out.write_all(self.line.as_bytes()).and_then(|_| self.out.flush());
        self.line.clear();
        r.map_err(|e| Error::Runtime(format!("{}: {}", self.path.display(), crate::io_reason(&e))))
    }
}

/// Streams one CSV row per frame of the visual servo (see [`LOG_HEADER`]), flushed per row so
/// the file is valid up to the last frame even if the process dies.
pub struct CsvLog {
    w: LineWriter,
}

impl CsvLog {
    /// Create the file and write the header.
    pub fn create(path: &Path) -> Result<Self, Error> {
        Ok(CsvLog { w: LineWriter::create(path, LOG_HEADER.join(","))? })
    }
}

impl Observer for CsvLog {
    fn frame(&mut self, r: &FrameRecord) -> Result<(), Error> {
        use std::fmt::Write as _;
        let c = &r.control;
        let s = &r.scene;
        let l = &mut self.w.line;
        let _ = write!(l, "{:.6},{}", s.t, s.frame);
        match r.measurement.y {
            Some(y) => {
                let _ = write!(l, ",{:.4},{:.4}", y[0], y[1]);
            }
            None => l.push_str(",,"),
        }
        for v in [c.ym[0], c.ym[1], c.e[0], c.e[1], c.e_norm, c.phi_m] {
            let _ = write!(l, ",{v:.4}");
        }
        let _ = write!(l, ",{},{}", c.q, c.k);
        for v in [c.u[0], c.u[1], s.theta[0], s.theta[1], s.psi] {
            let _ = write!(l, ",{v:.6}");
        }
        let _ = write!(
            l,
            ",{},{:.4},{:.4},{:.4},{},{}",
            r.measurement.status.as_str(),
            s.disc_px[0],
            s.disc_px[1],
            c.rho,
            r.saturated as u8,
            r.damped as u8
        );
        self.w.flush_line()
    }
}

/// `log.csv` of a normal-form plant run (any l):
/// `t,frame,y1..yl,ym1..yl,e1..el,e_norm,phi_m,q,k,u1..ul,rho,eta_norm,eta_bar`, streamed and
/// flushed per row like [`CsvLog`].
pub struct PlantLog {
    w: LineWriter,
}

impl PlantLog {
    /// Create the file and write the header.
    pub fn create(path: &Path, l: usize) -> Result<Self, Error> {
        let mut cols = vec!["t".to_string(), "frame".to_string()];
        for p in ["y", "ym", "e"] {
            cols.extend((1..=l).map(|i| format!("{p}{i}")));
        }
        cols.extend(["e_norm", "phi_m", "q", "k"].map(String::from));
        cols.extend((1..=l).map(|i| format!("u{i}")));
        cols.extend(["rho", "eta_norm", "eta_bar"].map(String::from));
        Ok(PlantLog { w: LineWriter::create(path, cols.join(","))? })
    }

    /// Write one sample's row.
    pub fn row(&mut self, r: &crate::sim::PlantRecord) -> Result<(), Error> {
        use std::fmt::Write as _;
        let c = &r.control;
        let l = &mut self.w.line;
        let _ = write!(l, "{:.6},{}", r.t, r.frame);
        for v in r.y.iter().chain(c.ym.iter()).chain(c.e.iter()) {
            let _ = write!(l, ",{v:.6}");
        }
        let _ = write!(l, ",{:.6},{:.6},{},{}", c.e_norm, c.phi_m, c.q, c.k);
        for v in c.u.iter() {
            let _ = write!(l, ",{v:.6}");
        }
        let _ = write!(l, ",{:.6},{:.6},{:.6}", c.rho, r.eta_norm, c.eta_bar);
        self.w.flush_line()
    }
}

/// Residual figures of |e| over the last 10 s, px.
#[derive(Debug, Clone, Serialize)]
pub struct Residual {
    /// RMS of |e| over the last 10 s.
    pub rms_last_10s: f64,
    /// Largest |e| over the last 10 s.
    pub max_last_10s: f64,
}

/// Contents of `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Seed of the noise streams.
    pub seed: u64,
    /// `rendered` or `ideal`.
    pub measurement: String,
    /// The controller's name.
    pub controller: String,
    /// Frames (samples) run.
    pub frames: u64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Wall-clock time of the loop, s.
    pub wall_s: f64,
    /// Frames per wall-clock second.
    pub fps: f64,
    /// Every switch of the pre-compensator.
    pub switches: Vec<Switch>,
    /// Index of the pre-compensator at the end.
    pub final_q: usize,
    /// Residual |e| over the last 10 s.
    pub residual: Residual,
    /// Stopped early (Ctrl-C).
    pub interrupted: bool,
    /// Frames in which the joint-speed limit was hit.
    pub saturated_frames: u64,
    /// Frames in which damped least squares replaced J⁻¹.
    pub damped_frames: u64,
    /// Frames without a centroid.
    pub lost_frames: u64,
    /// Extra keys from later stages (adapter, tracker, …).
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Summary {
    /// The summary of a finished (or interrupted) run: `period` is the frame period, `wall_s`
    /// the loop's wall time, `extra` the stage-specific keys.
    pub fn from_run(
        sc: &crate::scenario::Scenario,
        measurement: &str,
        res: &crate::sim::RunResult,
        period: f64,
        wall_s: f64,
        extra: serde_json::Map<String, serde_json::Value>,
    ) -> Self {
        let (rms, max) = res.residual(10.0);
        Summary {
            scenario: sc.name.clone(),
            seed: sc.seed,
            measurement: measurement.into(),
            controller: "smc".into(),
            frames: res.frames,
            duration_s: res.frames.saturating_sub(1) as f64 * period,
            wall_s,
            fps: res.frames as f64 / wall_s.max(1e-9),
            switches: res.switches.clone(),
            final_q: res.final_q,
            residual: Residual { rms_last_10s: rms, max_last_10s: max },
            interrupted: res.interrupted,
            saturated_frames: res.saturated_frames,
            damped_frames: res.damped_frames,
            lost_frames: res.lost_frames,
            extra,
        }
    }
}

/// Write `value` as pretty JSON to `path` atomically (temp file + rename).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), Error> {
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Write bytes through a temporary file and a rename, so a reader never sees half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("out");
    let tmp = path.with_extension(format!("{ext}.tmp"));
    fs::write(&tmp, bytes)
        .and_then(|_| fs::rename(&tmp, path))
        .map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))
}

/// Writes `frames/NNNNNN.png` off the loop's thread: a bounded queue (so memory stays bounded
/// when encoding is slower than the loop, which then waits) feeding one encoder thread per core.
pub struct FrameDumper {
    tx: Option<std::sync::mpsc::SyncSender<(u64, std::sync::Arc<image::RgbaImage>)>>,
    workers: Vec<std::thread::JoinHandle<Result<u64, Error>>>,
}

impl FrameDumper {
    /// Start the encoder threads writing into `dir/frames/`.
    pub fn new(dir: &Path) -> Result<Self, Error> {
        let frames = dir.join("frames");
        fs::create_dir_all(&frames)
            .map_err(|e| Error::Runtime(format!("{}: {}", frames.display(), crate::io_reason(&e))))?;
        let n = std::thread::available_parallelism().map_or(2, |n| n.get()).clamp(1, 8);
        let (tx, rx) = std::sync::mpsc::sync_channel::<(u64, std::sync::Arc<image::RgbaImage>)>(2 * n);
        let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
        let workers = (0..n)
            .map(|_| {
                let rx = rx.clone();
                let frames = frames.clone();
                std::thread::spawn(move || {
                    let mut written = 0u64;
                    loop {
                        let job = rx.lock().map_err(|_| Error::Runtime("frame writer: queue poisoned".into()))?.recv();
                        let Ok((index, img)) = job else { return Ok(written) };
                        let path = frames.join(format!("{index:06}.png"));
                        write_png_fast(&path, &img)?;
                        written += 1;
                    }
                })
            })
            .collect();
        Ok(FrameDumper { tx: Some(tx), workers })
    }

    /// Queue a frame (blocks while the queue is full).
    pub fn push(&self, index: u64, img: std::sync::Arc<image::RgbaImage>) -> Result<(), Error> {
        match &self.tx {
            Some(tx) => tx.send((index, img)).map_err(|_| Error::Runtime("frame writer stopped".into())),
            None => Ok(()),
        }
    }

    /// Wait for every queued frame to be written; returns how many were.
    pub fn finish(mut self) -> Result<u64, Error> {
        self.tx = None;
        let mut total = 0;
        for w in self.workers.drain(..) {
            total += w.join().map_err(|_| Error::Runtime("frame writer panicked".into()))??;
        }
        Ok(total)
    }
}

/// PNG with fast compression (frame dumps favour speed; files are ~2× a default PNG).
pub fn write_png_fast(path: &Path, img: &image::RgbaImage) -> Result<(), Error> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let f = File::create(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
    let enc = PngEncoder::new_with_quality(BufWriter::new(f), CompressionType::Fast, FilterType::Sub);
    enc.write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgba8)
        .map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))
}

/// An animated GIF of the run, encoded on its own thread: downscaled frames with the reference
/// (y_m, blue) and the measured trajectory (y, yellow) drawn over them.
pub struct Animation {
    tx: Option<std::sync::mpsc::SyncSender<AnimFrame>>,
    worker: Option<std::thread::JoinHandle<Result<u64, Error>>>,
    reference: Vec<(f32, f32)>,
    measured: Vec<(f32, f32)>,
}

/// One animation frame and the trajectory points added since the previous one (the encoder
/// thread keeps the whole trajectories, so nothing is copied twice).
struct AnimFrame {
    img: std::sync::Arc<image::RgbaImage>,
    reference: Vec<(f32, f32)>,
    measured: Vec<(f32, f32)>,
}

impl Animation {
    /// `delay_ms` between animation frames; frames are scaled to at most `max_width` px wide.
    pub fn new(path: &Path, delay_ms: u32, frame_width: u32, max_width: u32) -> Result<Self, Error> {
        let f =
            File::create(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
        let scale = (max_width as f32 / frame_width as f32).min(1.0);
        let (tx, rx) = std::sync::mpsc::sync_channel::<AnimFrame>(4);
        let path = path.to_path_buf();
        let worker = std::thread::spawn(move || {
            let err = |e: gif::EncodingError| Error::Runtime(format!("{}: {e}", path.display()));
            let mut enc: Option<gif::Encoder<BufWriter<File>>> = None;
            let mut file = Some(f);
            let palette = gif_palette();
            let mut n = 0;
            let (mut reference, mut measured) = (Vec::new(), Vec::new());
            for job in rx {
                reference.extend(job.reference);
                measured.extend(job.measured);
                let (w, h) = job.img.dimensions();
                let (sw, sh) =
                    (((w as f32) * scale).round().max(1.0) as u32, ((h as f32) * scale).round().max(1.0) as u32);
                let mut small = image::imageops::resize(&*job.img, sw, sh, image::imageops::FilterType::Triangle);
                let s = |p: &(f32, f32)| (p.0 * scale, p.1 * scale);
                draw_polyline(&mut small, reference.iter().map(s), image::Rgba([40, 90, 255, 255]));
                draw_polyline(&mut small, measured.iter().map(s), image::Rgba([255, 210, 0, 255]));
                if enc.is_none() {
                    let f = file.take().ok_or_else(|| Error::Runtime("animation file".into()))?;
                    let mut e = gif::Encoder::new(BufWriter::new(f), sw as u16, sh as u16, &palette).map_err(err)?;
                    e.set_repeat(gif::Repeat::Infinite).map_err(err)?;
                    enc = Some(e);
                }
                let indices: Vec<u8> = small.pixels().map(|p| palette_index(p[0], p[1], p[2])).collect();
                let mut frame = gif::Frame::from_indexed_pixels(sw as u16, sh as u16, indices, None);
                frame.delay = (delay_ms / 10).max(1) as u16;
                if let Some(e) = enc.as_mut() {
                    e.write_frame(&frame).map_err(err)?;
                }
                n += 1;
            }
            Ok(n)
        });
        Ok(Animation { tx: Some(tx), worker: Some(worker), reference: Vec::new(), measured: Vec::new() })
    }

    /// Add a trajectory point (every frame of the run).
    pub fn track(&mut self, reference: (f64, f64), measured: Option<(f64, f64)>) {
        self.reference.push((reference.0 as f32, reference.1 as f32));
        if let Some(m) = measured {
            self.measured.push((m.0 as f32, m.1 as f32));
        }
    }

    /// Add an animation frame showing the trajectories so far (the points tracked since the
    /// last frame travel with it).
    pub fn push(&mut self, img: std::sync::Arc<image::RgbaImage>) -> Result<(), Error> {
        let job = AnimFrame {
            img,
            reference: std::mem::take(&mut self.reference),
            measured: std::mem::take(&mut self.measured),
        };
        match &self.tx {
            Some(tx) => tx.send(job).map_err(|_| Error::Runtime("animation writer stopped".into())),
            None => Ok(()),
        }
    }

    /// Finish the file; returns the number of animation frames.
    pub fn finish(mut self) -> Result<u64, Error> {
        self.tx = None;
        match self.worker.take() {
            Some(w) => w.join().map_err(|_| Error::Runtime("animation writer panicked".into()))?,
            None => Ok(0),
        }
    }
}

/// A fixed 256-colour palette for the animation: 128 greys (the scene is mostly grey) and a
/// 5×5×5 colour cube (the disc and the overlays), so frames need no per-frame quantisation.
fn gif_palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(768);
    for k in 0..128u32 {
        let g = (k * 255 / 127) as u8;
        p.extend_from_slice(&[g, g, g]);
    }
    for r in 0..5u32 {
        for g in 0..5u32 {
            for b in 0..5u32 {
                p.extend_from_slice(&[(r * 255 / 4) as u8, (g * 255 / 4) as u8, (b * 255 / 4) as u8]);
            }
        }
    }
    p.resize(768, 0);
    p
}

fn palette_index(r: u8, g: u8, b: u8) -> u8 {
    let (lo, hi) = (r.min(g).min(b), r.max(g).max(b));
    if hi - lo < 24 {
        // Near-grey: the nearest of the 128 greys.
        let avg = (r as u32 + g as u32 + b as u32) / 3;
        ((avg * 127 + 127) / 255) as u8
    } else {
        let q = |v: u8| ((v as u32 * 4 + 127) / 255) as u8;
        128 + q(r) * 25 + q(g) * 5 + q(b)
    }
}

fn draw_polyline(img: &mut image::RgbaImage, pts: impl Iterator<Item = (f32, f32)>, colour: image::Rgba<u8>) {
    let mut last: Option<(f32, f32)> = None;
    for p in pts {
        if let Some(q) = last {
            imageproc::drawing::draw_line_segment_mut(img, q, p, colour);
        }
        last = Some(p);
    }
}
