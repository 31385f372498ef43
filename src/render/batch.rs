//! Many runs' tracking windows in one GPU submission: B slots, each with its own camera and
//! background (a layer of an array texture, re-rendered only when that slot's camera changes),
//! drawn into one atlas in one render pass (a scissor per slot), copied back with one copy and
//! one map. The same shader as a single frame (`shaders/scene.wgsl`), with the slot's pixel
//! offset in the uniforms: every pixel is computed from its frame position only, so a window
//! in the atlas has exactly the bytes of the same window of a full render.
//!
//! Windows come back without noise; the caller adds the frame's noise on the CPU
//! ([`super::add_noise`], the GPU noise pass's very bytes), as the single-run CPU path does.

use image::RgbaImage;

use super::{
    BackgroundKey, FrameSpec, MAX_SHAPES, Pipelines, Shape, Uniforms, background_pass, begin_pass, padded_row_bytes,
};
use crate::Error;
use crate::gpu::Gpu;
use crate::rect::Rect;

/// One window to render: the slot (the run's place in the batch), its frame and its window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowJob {
    /// Slot index, < [`WindowBatch::slots`]; a slot keeps one run's background.
    pub slot: usize,
    /// The frame (its noise is not rendered).
    pub spec: FrameSpec,
    /// The window, inside the frame.
    pub rect: Rect,
}

/// The batch renderer: pipelines with the camera at a dynamic offset, a background layer per
/// slot, the atlas and its read-back buffer.
pub struct WindowBatch {
    pipelines: Pipelines,
    group: wgpu::BindGroup,
    uniforms: wgpu::Buffer,
    /// Bytes between two slots' uniforms (the device's dynamic-offset alignment).
    stride: u64,
    shapes: wgpu::Buffer,
    backgrounds: wgpu::Texture,
    background_views: Vec<wgpu::TextureView>,
    background_for: Vec<Option<BackgroundKey>>,
    atlas: wgpu::Texture,
    atlas_view: wgpu::TextureView,
    readback: wgpu::Buffer,
    frame: (u32, u32),
    slot_size: (u32, u32),
    cols: u32,
    rows: u32,
    scratch: Vec<u8>,
    /// The submission whose read-back is under way.
    pending: Option<Pending>,
    /// Windows larger than a slot (whole frames, for acquisition): rendered one after another
    /// through one frame texture, each copied to its own part of `large_readback`.
    frame_texture: wgpu::Texture,
    frame_view: wgpu::TextureView,
    large_readback: Option<wgpu::Buffer>,
    large_scratch: Vec<u8>,
    /// Where each slot's window of the last render is: None (not rendered), in the atlas, or
    /// at a byte offset of the large read-back.
    placed: Vec<Option<Placed>>,
}

struct Pending {
    index: wgpu::SubmissionIndex,
    // (In a Mutex so that the batch can be shared with the CPU threads while it waits.)
    rx: std::sync::Mutex<std::sync::mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>>,
    small_bytes: u64,
    large_bytes: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Placed {
    Atlas,
    Large { offset: usize },
}

/// Arm shapes per slot (base, link 1, elbow, link 2, disc).
const ARM: usize = 5;

impl WindowBatch {
    /// `slots` slots for frames of `frame` (width, height) px and windows of at most
    /// `window` (width, height) px.
    pub fn new(gpu: &Gpu, frame: (u32, u32), window: (u32, u32), slots: usize) -> Result<Self, Error> {
        let device = &gpu.device;
        let limits = device.limits();
        if slots == 0 || slots as u32 > limits.max_texture_array_layers {
            return Err(Error::Input(format!(
                "batch: {slots} runs at a time; this adapter allows 1 to {}",
                limits.max_texture_array_layers
            )));
        }
        let (w, h) = (window.0.min(frame.0).max(1), window.1.min(frame.1).max(1));
        let max = limits.max_texture_dimension_2d;
        let cols = (max / w).clamp(1, slots as u32);
        let rows = (slots as u32).div_ceil(cols);
        if rows * h > max {
            return Err(Error::Input(format!("batch: {slots} windows of {w}×{h} px do not fit a {max} px atlas")));
        }
        let pipelines = Pipelines::new(device, true);
        let stride = (std::mem::size_of::<Uniforms>() as u64)
            .next_multiple_of(limits.min_uniform_buffer_offset_alignment as u64);
        // Per slot: the window's camera (atlas offset) and the background's (frame itself).
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("batch uniforms"),
            size: stride * 2 * slots as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("batch camera"),
            layout: &pipelines.layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &uniforms,
                    offset: 0,
                    size: wgpu::BufferSize::new(std::mem::size_of::<Uniforms>() as u64),
                }),
            }],
        });
        // The arms of all slots, then room for one background's shapes.
        let shapes = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("batch shapes"),
            size: ((ARM * slots + MAX_SHAPES) * std::mem::size_of::<Shape>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let usage = wgpu::TextureUsages::RENDER_ATTACHMENT
            | wgpu::TextureUsages::COPY_SRC
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::TEXTURE_BINDING;
        let backgrounds = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("batch backgrounds"),
            size: wgpu::Extent3d { width: frame.0, height: frame.1, depth_or_array_layers: slots as u32 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: super::FORMAT,
            usage,
            view_formats: &[],
        });
        let background_views = (0..slots as u32)
            .map(|layer| {
                backgrounds.create_view(&wgpu::TextureViewDescriptor {
                    dimension: Some(wgpu::TextureViewDimension::D2),
                    base_array_layer: layer,
                    array_layer_count: Some(1),
                    ..Default::default()
                })
            })
            .collect();
        let atlas = super::frame_texture(device, "batch atlas", cols * w, rows * h);
        let atlas_view = atlas.create_view(&wgpu::TextureViewDescriptor::default());
        let frame_texture = super::frame_texture(device, "batch frame", frame.0, frame.1);
        let frame_view = frame_texture.create_view(&wgpu::TextureViewDescriptor::default());
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("batch readback"),
            size: padded_row_bytes(cols * w) as u64 * (rows * h) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(WindowBatch {
            pipelines,
            group,
            uniforms,
            stride,
            shapes,
            backgrounds,
            background_views,
            background_for: vec![None; slots],
            atlas,
            atlas_view,
            readback,
            frame,
            slot_size: (w, h),
            cols,
            rows,
            scratch: Vec::new(),
            pending: None,
            frame_texture,
            frame_view,
            large_readback: None,
            large_scratch: Vec::new(),
            placed: vec![None; slots],
        })
    }

    /// Number of slots.
    pub fn slots(&self) -> usize {
        self.background_for.len()
    }

    /// Top-left pixel of a slot in the atlas.
    fn origin(&self, slot: usize) -> (u32, u32) {
        let s = slot as u32;
        ((s % self.cols) * self.slot_size.0, (s / self.cols) * self.slot_size.1)
    }

    fn check(&self, job: &WindowJob) -> Result<(), Error> {
        let r = job.rect;
        let (fw, fh) = self.frame;
        if job.slot >= self.slots() {
            return Err(Error::Runtime(format!("batch: slot {} of {}", job.slot, self.slots())));
        }
        if r.w == 0 || r.h == 0 || r.x + r.w > fw || r.y + r.h > fh {
            return Err(Error::Input(format!(
                "batch: window {}×{} at ({}, {}) is not inside the {fw}×{fh} frame",
                r.w, r.h, r.x, r.y
            )));
        }
        Ok(())
    }

    /// Render every job's window (without noise) into the atlas in one submission and start
    /// its read-back; after [`WindowBatch::wait`], [`WindowBatch::window`] gives each job's
    /// pixels. At most one job per slot.
    pub fn submit(&mut self, gpu: &Gpu, jobs: &[WindowJob]) -> Result<(), Error> {
        self.wait(gpu)?;
        if jobs.is_empty() {
            return Ok(());
        }
        let mut seen = vec![false; self.slots()];
        for job in jobs {
            self.check(job)?;
            if std::mem::replace(&mut seen[job.slot], true) {
                return Err(Error::Runtime(format!("batch: two windows for slot {}", job.slot)));
            }
        }
        // Backgrounds first, each in its own submission (they share one shape region; the
        // writes before a submission land before its commands).
        for job in jobs {
            let key = job.spec.background_key();
            if self.background_for[job.slot] == Some(key) {
                continue;
            }
            let mut bg = job.spec.background_shapes(self.frame.0, self.frame.1)?;
            bg.truncate(MAX_SHAPES);
            let bg_at = (ARM * self.slots() * std::mem::size_of::<Shape>()) as u64;
            gpu.queue.write_buffer(&self.shapes, bg_at, bytemuck::cast_slice(&bg));
            let u_at = self.stride * (2 * job.slot as u64 + 1);
            gpu.queue.write_buffer(&self.uniforms, u_at, bytemuck::bytes_of(&job.spec.uniforms(self.frame, (0, 0))?));
            let mut enc =
                gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("batch bg") });
            {
                let full = Rect { x: 0, y: 0, w: self.frame.0, h: self.frame.1 };
                let view = &self.background_views[job.slot];
                let mut p = background_pass(&mut enc, view, full, &self.group, Some(u_at as u32));
                p.set_pipeline(&self.pipelines.shape);
                p.set_vertex_buffer(0, self.shapes.slice(bg_at..));
                p.draw(0..6, 0..bg.len() as u32);
            }
            gpu.queue.submit([enc.finish()]);
            self.background_for[job.slot] = Some(key);
        }
        // Each slot's camera (shifted into its atlas place, or the frame itself) and arm.
        let atlas_size = (self.cols * self.slot_size.0, self.rows * self.slot_size.1);
        let fits = |r: Rect| r.w <= self.slot_size.0 && r.h <= self.slot_size.1;
        for job in jobs {
            let u = if fits(job.rect) {
                let (ox, oy) = self.origin(job.slot);
                job.spec.uniforms(atlas_size, (job.rect.x as i32 - ox as i32, job.rect.y as i32 - oy as i32))?
            } else {
                job.spec.uniforms(self.frame, (0, 0))?
            };
            gpu.queue.write_buffer(&self.uniforms, self.stride * 2 * job.slot as u64, bytemuck::bytes_of(&u));
            let arm = job.spec.arm_shapes();
            let at = (ARM * job.slot * std::mem::size_of::<Shape>()) as u64;
            gpu.queue.write_buffer(&self.shapes, at, bytemuck::cast_slice(&arm));
        }
        // Large windows: each through the frame texture, to its part of the large read-back.
        let frame_pitch = padded_row_bytes(self.frame.0) as u64;
        let large: Vec<&WindowJob> = jobs.iter().filter(|j| !fits(j.rect)).collect();
        let large_bytes = large.iter().map(|j| frame_pitch * j.rect.h as u64).sum::<u64>();
        if large_bytes > self.large_readback.as_ref().map_or(0, |b| b.size()) {
            self.large_readback = Some(gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("batch large readback"),
                size: large_bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        self.placed.iter_mut().for_each(|p| *p = None);
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("batch") });
        let layer = |job: &WindowJob| wgpu::TexelCopyTextureInfo {
            texture: &self.backgrounds,
            mip_level: 0,
            origin: wgpu::Origin3d { x: job.rect.x, y: job.rect.y, z: job.slot as u32 },
            aspect: wgpu::TextureAspect::All,
        };
        let extent = |r: Rect| wgpu::Extent3d { width: r.w, height: r.h, depth_or_array_layers: 1 };
        let mut offset = 0u64;
        for job in &large {
            let r = job.rect;
            let at = wgpu::TexelCopyTextureInfo {
                texture: &self.frame_texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: r.x, y: r.y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            enc.copy_texture_to_texture(layer(job), at, extent(r));
            {
                let mut p = begin_pass(&mut enc, &self.frame_view, wgpu::LoadOp::Load, r, &self.group, true);
                p.set_pipeline(&self.pipelines.shape);
                p.set_vertex_buffer(0, self.shapes.slice(..));
                p.set_bind_group(0, &self.group, &[(self.stride * 2 * job.slot as u64) as u32]);
                let first = (ARM * job.slot) as u32;
                p.draw(0..6, first..first + ARM as u32);
            }
            if let Some(buf) = &self.large_readback {
                enc.copy_texture_to_buffer(
                    at,
                    wgpu::TexelCopyBufferInfo {
                        buffer: buf,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset,
                            bytes_per_row: Some(frame_pitch as u32),
                            rows_per_image: None,
                        },
                    },
                    extent(r),
                );
            }
            self.placed[job.slot] = Some(Placed::Large { offset: offset as usize });
            offset += frame_pitch * r.h as u64;
        }
        // Small windows: the background under each into its atlas place, then one pass.
        let small: Vec<&WindowJob> = jobs.iter().filter(|j| fits(j.rect)).collect();
        for job in &small {
            let (ox, oy) = self.origin(job.slot);
            let at = wgpu::TexelCopyTextureInfo {
                texture: &self.atlas,
                mip_level: 0,
                origin: wgpu::Origin3d { x: ox, y: oy, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            enc.copy_texture_to_texture(layer(job), at, extent(job.rect));
            self.placed[job.slot] = Some(Placed::Atlas);
        }
        let width = self.cols * self.slot_size.0;
        let rows_px = small.iter().map(|j| j.slot as u32 / self.cols + 1).max().unwrap_or(0) * self.slot_size.1;
        if !small.is_empty() {
            let first = Rect { x: 0, y: 0, w: 1, h: 1 };
            let mut p = begin_pass(&mut enc, &self.atlas_view, wgpu::LoadOp::Load, first, &self.group, true);
            p.set_pipeline(&self.pipelines.shape);
            p.set_vertex_buffer(0, self.shapes.slice(..));
            for job in &small {
                let (ox, oy) = self.origin(job.slot);
                p.set_scissor_rect(ox, oy, job.rect.w, job.rect.h);
                p.set_bind_group(0, &self.group, &[(self.stride * 2 * job.slot as u64) as u32]);
                let first = (ARM * job.slot) as u32;
                p.draw(0..6, first..first + ARM as u32);
            }
            drop(p);
            // Only the atlas rows that hold a window.
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &self.atlas,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(padded_row_bytes(width)),
                        rows_per_image: None,
                    },
                },
                wgpu::Extent3d { width, height: rows_px, depth_or_array_layers: 1 },
            );
        }
        let index = gpu.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        let small_bytes = if small.is_empty() { 0 } else { padded_row_bytes(width) as u64 * rows_px as u64 };
        for (buf, bytes) in [(Some(&self.readback), small_bytes), (self.large_readback.as_ref(), offset)] {
            if let (Some(buf), true) = (buf, bytes > 0) {
                let tx = tx.clone();
                buf.slice(..bytes).map_async(wgpu::MapMode::Read, move |r| {
                    let _ = tx.send(r);
                });
            }
        }
        self.pending = Some(Pending { index, rx: std::sync::Mutex::new(rx), small_bytes, large_bytes: offset });
        Ok(())
    }

    /// Wait for the last [`WindowBatch::submit`] (only it: a batch submitted after it may
    /// still be rendering) and take its pixels off the GPU.
    pub fn wait(&mut self, gpu: &Gpu) -> Result<(), Error> {
        let Some(p) = self.pending.take() else { return Ok(()) };
        gpu.device
            .poll(wgpu::PollType::Wait { submission_index: Some(p.index), timeout: None })
            .map_err(|e| Error::Runtime(format!("GPU wait failed: {e}")))?;
        let maps = (p.small_bytes > 0) as usize + (p.large_bytes > 0) as usize;
        let rx = p.rx.lock().map_err(|_| Error::Runtime("GPU read-back poisoned".into()))?;
        for _ in 0..maps {
            match rx.recv() {
                Ok(Ok(())) => {}
                _ => return Err(Error::Runtime("GPU buffer mapping failed".into())),
            }
        }
        for (buf, bytes, out) in [
            (Some(&self.readback), p.small_bytes, &mut self.scratch),
            (self.large_readback.as_ref(), p.large_bytes, &mut self.large_scratch),
        ] {
            if let (Some(buf), true) = (buf, bytes > 0) {
                crate::gpu::take_mapped(buf, bytes, out)?;
            }
        }
        Ok(())
    }

    /// [`WindowBatch::submit`] and [`WindowBatch::wait`].
    pub fn render(&mut self, gpu: &Gpu, jobs: &[WindowJob]) -> Result<(), Error> {
        self.submit(gpu, jobs)?;
        self.wait(gpu)
    }

    /// The pixels of `job`'s window from the last [`WindowBatch::render`] (noise-free).
    pub fn window(&self, job: &WindowJob) -> Result<RgbaImage, Error> {
        let r = job.rect;
        let (data, pitch, x0, y0) = match self.placed.get(job.slot).copied().flatten() {
            Some(Placed::Atlas) => {
                let (ox, oy) = self.origin(job.slot);
                (&self.scratch[..], padded_row_bytes(self.cols * self.slot_size.0) as usize, ox as usize, oy as usize)
            }
            // The window's part of the large read-back starts at its first row and column.
            Some(Placed::Large { offset }) => {
                (self.large_scratch.get(offset..).unwrap_or_default(), padded_row_bytes(self.frame.0) as usize, 0, 0)
            }
            None => return Err(Error::Runtime(format!("batch: slot {} was not rendered", job.slot))),
        };
        let row = (r.w * 4) as usize;
        let mut px = Vec::with_capacity(row * r.h as usize);
        for y in y0..y0 + r.h as usize {
            let at = y * pitch + x0 * 4;
            let line = data.get(at..at + row).ok_or_else(|| Error::Runtime("batch read-back too short".into()))?;
            px.extend_from_slice(line);
        }
        RgbaImage::from_raw(r.w, r.h, px).ok_or_else(|| Error::Runtime("batch read-back size mismatch".into()))
    }
}
