//! Frames out of a run: `frames/NNNNNN.png` written by encoder threads, and the animated GIF
//! with the trajectories drawn over it. Both run off the loop's thread with bounded queues.

use std::fs::{self, File};
use std::io::BufWriter;
use std::path::Path;

use crate::Error;
use crate::vision::scene::WholeFrame;

/// Writes `frames/NNNNNN.png` off the loop's thread: a bounded queue (so memory stays bounded
/// when encoding is slower than the loop, which then waits) feeding one encoder thread per core.
pub struct FrameDumper {
    tx: Option<std::sync::mpsc::SyncSender<WholeFrame>>,
    workers: Vec<std::thread::JoinHandle<Result<u64, Error>>>,
}

impl FrameDumper {
    /// Start the encoder threads writing into `dir/frames/`.
    pub fn new(dir: &Path) -> Result<Self, Error> {
        let frames = dir.join("frames");
        fs::create_dir_all(&frames)
            .map_err(|e| Error::Runtime(format!("{}: {}", frames.display(), crate::io_reason(&e))))?;
        let n = std::thread::available_parallelism().map_or(2, |n| n.get()).clamp(1, 8);
        let (tx, rx) = std::sync::mpsc::sync_channel::<WholeFrame>(2 * n);
        let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
        let workers = (0..n)
            .map(|_| {
                let rx = rx.clone();
                let frames = frames.clone();
                std::thread::spawn(move || {
                    let mut written = 0u64;
                    // The noisy frame's and its RGB bytes' buffers, the thread's own for every
                    // frame: a frame's worth freed and taken again each frame, glibc hands the
                    // thread's heap top back to the kernel and takes it again page by page.
                    let (mut noisy, mut rgb) = (Vec::new(), Vec::new());
                    loop {
                        let job = rx.lock().map_err(|_| Error::Runtime("frame writer: queue poisoned".into()))?.recv();
                        let Ok(frame) = job else { return Ok(written) };
                        let path = frames.join(format!("{:06}.png", frame.index));
                        // The sensor noise is added here, on the encoder's thread.
                        frame.with_noisy(&mut noisy, |img| write_png_with(&path, img, &mut rgb))?;
                        written += 1;
                    }
                })
            })
            .collect();
        Ok(FrameDumper { tx: Some(tx), workers })
    }

    /// Queue a frame (blocks while the queue is full).
    pub fn push(&self, frame: WholeFrame) -> Result<(), Error> {
        match &self.tx {
            Some(tx) => tx.send(frame).map_err(|_| Error::Runtime("frame writer stopped".into())),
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

/// PNG, RGB8 (the frames are opaque: alpha is always 255), fast compression with the Sub
/// filter: measured on a noisy 640×480 frame, 1.9 ms and 627 KB against 2.4 ms and 702 KB as
/// RGBA, and 16 ms for zlib level 1 (frame dumps favour speed).
pub fn write_png_fast(path: &Path, img: &image::RgbaImage) -> Result<(), Error> {
    write_png_with(path, img, &mut Vec::new())
}

/// [`write_png_fast`] with the RGB bytes in `rgb` (a buffer the caller keeps for the next).
fn write_png_with(path: &Path, img: &image::RgbaImage, rgb: &mut Vec<u8>) -> Result<(), Error> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    // (Filled three bytes a pixel: collecting a flat_map pushes a byte at a time, 5 % of a dump.)
    rgb.resize(img.as_raw().len() / 4 * 3, 0);
    for (o, p) in rgb.chunks_exact_mut(3).zip(img.as_raw().chunks_exact(4)) {
        o.copy_from_slice(&p[..3]);
    }
    let f = File::create(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
    let enc = PngEncoder::new_with_quality(BufWriter::new(f), CompressionType::Fast, FilterType::Sub);
    enc.write_image(rgb, img.width(), img.height(), image::ExtendedColorType::Rgb8)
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
            let mut previous: Option<Vec<u8>> = None;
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
                // Only the rectangle that changed since the previous frame (the rest is kept on
                // screen): with the static background, most of a frame.
                let (x0, y0, fw, fh) = match &previous {
                    Some(prev) => changed_rect(prev, &indices, sw as usize),
                    None => (0, 0, sw as usize, sh as usize),
                };
                let sub: Vec<u8> =
                    (y0..y0 + fh).flat_map(|y| indices[y * sw as usize + x0..][..fw].iter().copied()).collect();
                let mut frame = gif::Frame::from_indexed_pixels(fw as u16, fh as u16, sub, None);
                (frame.left, frame.top) = (x0 as u16, y0 as u16);
                frame.dispose = gif::DisposalMethod::Keep;
                frame.delay = (delay_ms / 10).max(1) as u16;
                previous = Some(indices);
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

/// The bounding rectangle (x, y, w, h) of the pixels where two indexed frames of width `w`
/// differ; a single pixel when none do (a GIF frame cannot be empty).
fn changed_rect(a: &[u8], b: &[u8], w: usize) -> (usize, usize, usize, usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (y, (ra, rb)) in a.chunks_exact(w).zip(b.chunks_exact(w)).enumerate() {
        if ra == rb {
            continue;
        }
        let first = ra.iter().zip(rb).position(|(p, q)| p != q).unwrap_or(0);
        let last = ra.iter().zip(rb).rposition(|(p, q)| p != q).unwrap_or(first);
        (x0, x1, y0, y1) = (x0.min(first), x1.max(last), y0.min(y), y);
    }
    if x0 == usize::MAX { (0, 0, 1, 1) } else { (x0, y0, x1 - x0 + 1, y1 - y0 + 1) }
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

#[cfg(test)]
mod tests {
    use super::changed_rect;

    #[test]
    fn changed_rect_bounds_exactly_the_differences() {
        let w = 7;
        let a = vec![1u8; w * 5];
        assert_eq!(changed_rect(&a, &a, w), (0, 0, 1, 1));
        let mut b = a.clone();
        b[w + 2] = 9; // (2, 1)
        b[3 * w + 5] = 9; // (5, 3)
        assert_eq!(changed_rect(&a, &b, w), (2, 1, 4, 3));
        b[4 * w] = 0; // (0, 4)
        assert_eq!(changed_rect(&a, &b, w), (0, 1, 6, 4));
    }
}
