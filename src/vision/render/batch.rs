//! Many runs' tracking windows in one GPU submission: B slots, each with its own camera and
//! background (a layer of an array texture, rendered only around the windows that need it and
//! again only when that slot's camera changes or a window leaves what was rendered),
//! drawn into one atlas in one instanced draw, read back with one map (the windows' parts packed
//! on shelves, one copy a shelf). Each instance is one
//! shape of one window, drawn over the rectangle where it can show a pixel
//! ([`FrameSpec::px_bounds`]; a link under the disc not where the disc covers it fully:
//! `FrameSpec::px_bounds_past_disc`) cut to the window's wanted pixels (all, or only those the
//! disc can colour: [`WindowJob::only_disc`]), its camera carried with it, so nothing changes between
//! windows (on these drivers a bind-group change or a draw per window cost more than its
//! pixels). The fragment's colour is computed as for a single frame (`shade` in
//! `shaders/scene.wgsl`) from the frame position only, so a window in the atlas has exactly the
//! bytes of the same window of a full render: a pixel of the rectangle outside the shape has
//! coverage 0 and keeps the colour under it, as one under the margin of a frame's quad does.
//!
//! Through a lens the arm is drawn over each window's part in a pass of its own, each pixel's
//! plane point read from the slot's layer of plane points (computed around the window once per
//! camera, and again when the window leaves them: [`WindowBatch::encode_planes`]).
//!
//! Windows come back without noise; the caller adds the frame's noise on the CPU
//! ([`super::add_noise`], the GPU noise pass's very bytes), as the single-run CPU path does.

use image::RgbaImage;

use bytemuck::{Pod, Zeroable};

use super::backgrounds::{BACKGROUND_MARGIN, Backgrounds, extent};
use super::planes::{Camera, Planes};
use super::shelves::Shelves;
use super::{Pipelines, Uniforms, begin_pass, padded_row_bytes};
use crate::Error;
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;
use crate::vision::scene::{FrameSpec, Shape};

/// One window to render: the slot (the run's place in the batch), its frame and its window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowJob {
    /// Slot index, < [`WindowBatch::slots`]; a slot keeps one run's background.
    pub slot: usize,
    /// The frame (its noise is not rendered).
    pub spec: FrameSpec,
    /// The window, inside the frame.
    pub rect: Rect,
    /// Only the pixels the disc can colour are wanted (what a tracker can weigh, when nothing
    /// else is red and the noise cannot make it so): only they are rendered
    /// exactly, with everything under the disc; the others come back grey (the background, or
    /// black). A window larger than a slot (a whole frame, for acquisition) is always whole.
    pub only_disc: bool,
}

impl WindowJob {
    /// A job that wants all of its window.
    pub fn whole(slot: usize, spec: FrameSpec, rect: Rect) -> Self {
        WindowJob { slot, spec, rect, only_disc: false }
    }
}

/// One shape of one window for `vs_clipped`: the rectangle of atlas pixels it is drawn over,
/// and the window's camera.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(super) struct ClippedShape {
    shape: Shape,
    inv_kp: [f32; 4],
    y0_offset: [f32; 4],
    /// x0, y0, x1, y1 (atlas pixels).
    rect: [f32; 4],
    /// The atlas's width and height, unused ×2.
    size: [f32; 4],
}

/// `ClippedShape`'s vertex attributes (`ClippedIn` in the shader).
pub(super) const CLIPPED_ATTRIBUTES: [wgpu::VertexAttribute; 8] = wgpu::vertex_attr_array![
    0 => Float32x2, 1 => Float32x2, 2 => Float32x2, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4, 6 => Float32x4,
    7 => Float32x4
];

/// The batch renderer: pipelines with the camera at a dynamic offset, a background layer per
/// slot, the atlas and its read-back buffer.
pub struct WindowBatch {
    pipelines: Pipelines,
    group: wgpu::BindGroup,
    uniforms: wgpu::Buffer,
    /// Bytes between two slots' uniforms (the device's dynamic-offset alignment).
    stride: u64,
    shapes: wgpu::Buffer,
    /// The windows' clipped shapes, for the one draw.
    instances: wgpu::Buffer,
    /// Each slot's background layer ([`Backgrounds`]).
    backgrounds: Backgrounds,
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
    /// Through a lens, the plane points around each slot's window ([`Planes`]; made at the
    /// first lens window).
    planes: Option<Planes>,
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
    /// In the atlas: the wanted part, read back from a byte offset of the read-back, its rows
    /// `pitch` bytes apart (its shelf's).
    Atlas {
        wanted: Option<Rect>,
        offset: usize,
        pitch: usize,
    },
    Large {
        offset: usize,
    },
}

/// Arm shapes per slot (base, link 1, elbow, link 2, disc).
const ARM: usize = 5;

/// A buffer of `size` bytes for `usage`, not mapped.
fn buffer(device: &wgpu::Device, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage, mapped_at_creation: false })
}

impl WindowBatch {
    /// `slots` slots for frames of `frame` (width, height) px and windows of at most
    /// `window` (width, height) px.
    pub fn new(gpu: &Gpu, frame: (u32, u32), window: (u32, u32), slots: usize) -> Result<Self, Error> {
        let device = &gpu.device;
        let limits = device.limits();
        if slots == 0 || slots as u32 > limits.max_texture_array_layers {
            return Err(Error::input(format!(
                "batch: {slots} runs at a time; this adapter allows 1 to {}",
                limits.max_texture_array_layers
            )));
        }
        let (w, h) = (window.0.min(frame.0).max(1), window.1.min(frame.1).max(1));
        let max = limits.max_texture_dimension_2d;
        let cols = (max / w).clamp(1, slots as u32);
        let rows = (slots as u32).div_ceil(cols);
        if rows * h > max {
            return Err(Error::input(format!("batch: {slots} windows of {w}×{h} px do not fit a {max} px atlas")));
        }
        let pipelines = Pipelines::of(gpu, true);
        let stride = (std::mem::size_of::<Uniforms>() as u64)
            .next_multiple_of(limits.min_uniform_buffer_offset_alignment as u64);
        // Per slot: the window's camera (atlas offset), the plane points' or a large window's
        // (frame itself), then, after all slots', each slot's background's (frame itself) —
        // their own, as a background is drawn in the submission that draws the windows.
        let copy_dst = wgpu::BufferUsages::COPY_DST;
        let uniforms =
            buffer(device, "batch uniforms", stride * 3 * slots as u64, wgpu::BufferUsages::UNIFORM | copy_dst);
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
        // The arms of all slots (the backgrounds' shapes are `Backgrounds`').
        let vertex = wgpu::BufferUsages::VERTEX | copy_dst;
        let shapes_size = (ARM * slots * std::mem::size_of::<Shape>()) as u64;
        let shapes = buffer(device, "batch shapes", shapes_size, vertex);
        let instances_size = (ARM * slots * std::mem::size_of::<ClippedShape>()) as u64;
        let instances = buffer(device, "batch clipped shapes", instances_size, vertex);
        let backgrounds = Backgrounds::new(device, frame, slots);
        let atlas = super::frame_texture(device, "batch atlas", cols * w, rows * h);
        let atlas_view = atlas.create_view(&wgpu::TextureViewDescriptor::default());
        let frame_texture = super::frame_texture(device, "batch frame", frame.0, frame.1);
        let frame_view = frame_texture.create_view(&wgpu::TextureViewDescriptor::default());
        // The atlas's shelves of wanted parts (see `Shelves`): at most `rows` shelves of at
        // most the atlas's width and a slot's height.
        let readback_size = padded_row_bytes(cols * w) as u64 * h as u64 * rows as u64;
        let readback = buffer(device, "batch readback", readback_size, wgpu::BufferUsages::MAP_READ | copy_dst);
        Ok(WindowBatch {
            pipelines,
            group,
            uniforms,
            stride,
            shapes,
            instances,
            backgrounds,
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
            planes: None,
        })
    }

    /// Give `slot` the background `renderer` already holds for `spec`'s camera, if it holds it
    /// and the slot does not: a copy of the whole frame, where rendering it again (through a
    /// lens each pixel undistorted for each shape over it) costs as much as many frames. The
    /// same bytes: a scissored render's pixels are the full render's, and both draw the
    /// background with the same shader and shapes. Returns whether it copied.
    pub fn share_background(
        &mut self,
        gpu: &Gpu,
        slot: usize,
        renderer: &super::Renderer,
        spec: &FrameSpec,
    ) -> Result<bool, Error> {
        if slot >= self.slots() {
            return Err(Error::Runtime(format!("batch: slot {slot} of {}", self.slots())));
        }
        let key = spec.background_key();
        let full = Rect { x: 0, y: 0, w: self.frame.0, h: self.frame.1 };
        if renderer.full_rect() != full || self.backgrounds.holds(slot, key, full) {
            return Ok(false);
        }
        let Some(texture) = renderer.background_of(key) else { return Ok(false) };
        // Not while a submission may still read the layer.
        self.wait(gpu)?;
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("shared bg") });
        self.backgrounds.copy_whole(&mut enc, texture, slot, key);
        gpu.queue.submit([enc.finish()]);
        Ok(true)
    }

    /// The most slots one batch can have on `gpu` (a background layer each).
    pub fn max_slots(gpu: &Gpu) -> usize {
        gpu.device.limits().max_texture_array_layers as usize
    }

    /// Number of slots.
    pub fn slots(&self) -> usize {
        self.backgrounds.slots()
    }

    fn check(&self, job: &WindowJob) -> Result<(), Error> {
        let r = job.rect;
        let (fw, fh) = self.frame;
        if job.slot >= self.slots() {
            return Err(Error::Runtime(format!("batch: slot {} of {}", job.slot, self.slots())));
        }
        if r.w == 0 || r.h == 0 || r.x + r.w > fw || r.y + r.h > fh {
            return Err(Error::input(format!(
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
        // What each job wants rendered (None: nothing), and whether that fits a slot.
        let (fw, fh) = self.frame;
        let parts: Vec<Option<Rect>> = jobs
            .iter()
            .map(|j| match j.only_disc {
                true => j.spec.disc_px_bounds(fw, fh).and_then(|d| d.intersect(&j.rect)),
                false => Some(j.rect),
            })
            .collect();
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("batch") });
        // Backgrounds first (the windows copy from them), each at its own camera uniforms,
        // after every slot's window and plane-point ones (written in this same submission).
        let (uniforms, group, stride, slots) = (&self.uniforms, &self.group, self.stride, self.slots());
        let camera = |slot: usize| Camera { uniforms, group, offset: stride * (2 * slots + slot) as u64 };
        let needs = jobs.iter().zip(&parts).map(|(j, p)| (j.slot, &j.spec, *p));
        self.backgrounds.encode(gpu, &mut enc, &self.pipelines, camera, needs)?;
        let (mut large, mut small): (Vec<&WindowJob>, Vec<(&WindowJob, Option<Rect>)>) = (Vec::new(), Vec::new());
        for (j, &part) in jobs.iter().zip(&parts) {
            match part.is_none_or(|r| r.w <= self.slot_size.0 && r.h <= self.slot_size.1) {
                true => small.push((j, part)),
                false => large.push(j),
            }
        }
        self.placed.iter_mut().for_each(|p| *p = None);
        let large_bytes = self.encode_large(gpu, &mut enc, &large)?;
        let small_bytes = self.encode_small(gpu, &mut enc, &small)?;
        let index = gpu.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        for (buf, bytes) in [(Some(&self.readback), small_bytes), (self.large_readback.as_ref(), large_bytes)] {
            if let (Some(buf), true) = (buf, bytes > 0) {
                let tx = tx.clone();
                buf.slice(..bytes).map_async(wgpu::MapMode::Read, move |r| {
                    let _ = tx.send(r);
                });
            }
        }
        self.pending = Some(Pending { index, rx: std::sync::Mutex::new(rx), small_bytes, large_bytes });
        Ok(())
    }

    /// Windows larger than a slot: each through the frame texture (its background, then its
    /// arm), to its part of the large read-back. The bytes to read back.
    fn encode_large(&mut self, gpu: &Gpu, enc: &mut wgpu::CommandEncoder, large: &[&WindowJob]) -> Result<u64, Error> {
        let (fw, fh) = self.frame;
        // The windows' cameras (the frame itself) and arms, for their own draws.
        for job in large {
            let u = job.spec.uniforms(self.frame, (0, 0))?;
            gpu.queue.write_buffer(&self.uniforms, self.stride * 2 * job.slot as u64, bytemuck::bytes_of(&u));
            let arm = job.spec.arm_shapes();
            let at = (ARM * job.slot * std::mem::size_of::<Shape>()) as u64;
            gpu.queue.write_buffer(&self.shapes, at, bytemuck::cast_slice(&arm));
        }
        let frame_pitch = padded_row_bytes(self.frame.0) as u64;
        let large_bytes = large.iter().map(|j| frame_pitch * j.rect.h as u64).sum::<u64>();
        if large_bytes > self.large_readback.as_ref().map_or(0, |b| b.size()) {
            self.large_readback = Some(gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("batch large readback"),
                size: large_bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        let mut offset = 0u64;
        for job in large {
            let r = job.rect;
            let at = wgpu::TexelCopyTextureInfo {
                texture: &self.frame_texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: r.x, y: r.y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            enc.copy_texture_to_texture(self.backgrounds.layer(job.slot, r), at, extent(r));
            let lens = job.spec.projection.pinhole.is_some();
            // Through a lens, the arm in one pass over the pixels it can colour (as a frame's).
            let scissor = if lens { job.spec.arm_px_bounds(fw, fh).and_then(|a| a.intersect(&r)) } else { Some(r) };
            if let Some(sc) = scissor {
                let mut p = begin_pass(enc, &self.frame_view, wgpu::LoadOp::Load, sc, &self.group, true);
                p.set_bind_group(0, &self.group, &[(self.stride * 2 * job.slot as u64) as u32]);
                if lens {
                    p.set_pipeline(&self.pipelines.arm_lens);
                    p.draw(0..3, 0..1);
                } else {
                    p.set_pipeline(&self.pipelines.shape);
                    p.set_vertex_buffer(0, self.shapes.slice(..));
                    let first = (ARM * job.slot) as u32;
                    p.draw(0..6, first..first + ARM as u32);
                }
            }
            if let Some(buf) = &self.large_readback {
                let layout = wgpu::TexelCopyBufferLayout {
                    offset,
                    bytes_per_row: Some(frame_pitch as u32),
                    rows_per_image: None,
                };
                enc.copy_texture_to_buffer(at, wgpu::TexelCopyBufferInfo { buffer: buf, layout }, extent(r));
            }
            self.placed[job.slot] = Some(Placed::Large { offset: offset as usize });
            offset += frame_pitch * r.h as u64;
        }
        Ok(offset)
    }

    /// Windows that fit a slot: the background under each wanted part into its place on the
    /// atlas's shelves ([`Shelves`]); every window's shapes, each over its rectangle within the
    /// part, in one instanced draw (a window's in painter's order; windows do not overlap);
    /// through a lens the arm in a pass of its own; each shelf copied to the read-back. The
    /// bytes to read back.
    fn encode_small(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        small: &[(&WindowJob, Option<Rect>)],
    ) -> Result<u64, Error> {
        let (fw, fh) = self.frame;
        let atlas_size = (self.cols * self.slot_size.0, self.rows * self.slot_size.1);
        let mut instances = Vec::with_capacity(ARM * small.len());
        let mut parts = Vec::with_capacity(small.len());
        let mut lens_parts = Vec::new();
        let mut shelves = Shelves::new(atlas_size.0);
        for &(job, part) in small {
            let Some(w) = part else {
                self.placed[job.slot] = Some(Placed::Atlas { wanted: None, offset: 0, pitch: 0 });
                continue;
            };
            // The wanted part goes to its place on a shelf.
            let (px, py) = shelves.place(w);
            let at = wgpu::TexelCopyTextureInfo {
                texture: &self.atlas,
                mip_level: 0,
                origin: wgpu::Origin3d { x: px, y: py, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            enc.copy_texture_to_texture(self.backgrounds.layer(job.slot, w), at, extent(w));
            let offset = (w.x as i32 - px as i32, w.y as i32 - py as i32);
            parts.push((job.slot, w, (px, py)));
            if job.spec.projection.pinhole.is_some() {
                // Through a lens the instances' K_p⁻¹ is not the camera: the slot's arm is
                // drawn as a frame's is (`fs_arm_lens`, the lens and the arm in its camera) over
                // the pixels of the part it can colour, after the instanced draw, skipping the
                // shapes that cannot reach them ([`FrameSpec::lens_reach`]).
                // (Only the disc's part: the part itself; a whole window: where the arm is.)
                let arm =
                    if job.only_disc { Some(w) } else { job.spec.arm_px_bounds(fw, fh).and_then(|a| a.intersect(&w)) };
                let (mut u, shapes) = job.spec.uniforms_for_pass(atlas_size, offset, arm)?;
                if let Some(a) = arm {
                    // The slot's plane points (`fs_arm_lens_planes`): its layer, and where.
                    let region = self.encode_planes(gpu, enc, job, a)?;
                    if let Some(r) = region {
                        u.plane = [job.slot as u32, r.x, r.y, 0];
                    }
                    let (ax, ay) = ((a.x as i32 - offset.0) as u32, (a.y as i32 - offset.1) as u32);
                    lens_parts.push((job.slot, Rect { x: ax, y: ay, w: a.w, h: a.h }, shapes, region.is_some()));
                }
                gpu.queue.write_buffer(&self.uniforms, self.stride * 2 * job.slot as u64, bytemuck::bytes_of(&u));
                continue;
            }
            let u = job.spec.uniforms(atlas_size, offset)?;
            // In painter's order: instances are drawn in the order given; a shape under the
            // disc only where the disc does not hide it (the pixels it covers fully are its
            // colour whatever is under them).
            let arm = job.spec.arm_shapes();
            for shape in arm {
                let Some(r) = job.spec.px_bounds_past_disc(&shape, &arm[ARM - 1], fw, fh).and_then(|r| r.intersect(&w))
                else {
                    continue;
                };
                // Frame pixels to atlas pixels (integers: exact in f32).
                let (x0, y0) = ((r.x as i32 - offset.0) as f32, (r.y as i32 - offset.1) as f32);
                instances.push(ClippedShape {
                    shape,
                    inv_kp: u.inv_kp,
                    y0_offset: [u.y0_size[0], u.y0_size[1], u.misc[2], u.misc[3]],
                    rect: [x0, y0, x0 + r.w as f32, y0 + r.h as f32],
                    size: [atlas_size.0 as f32, atlas_size.1 as f32, 0.0, 0.0],
                });
            }
        }
        if parts.is_empty() {
            return Ok(0);
        }
        if !instances.is_empty() {
            gpu.queue.write_buffer(&self.instances, 0, bytemuck::cast_slice(&instances));
            let all = Rect { x: 0, y: 0, w: atlas_size.0, h: atlas_size.1 };
            let mut p = begin_pass(enc, &self.atlas_view, wgpu::LoadOp::Load, all, &self.group, true);
            if let Some(clipped) = &self.pipelines.clipped {
                p.set_pipeline(clipped);
            }
            p.set_vertex_buffer(0, self.instances.slice(..));
            p.draw(0..6, 0..instances.len() as u32);
        }
        for &(slot, r, shapes, with_planes) in &lens_parts {
            let mut p = begin_pass(enc, &self.atlas_view, wgpu::LoadOp::Load, r, &self.group, true);
            match (with_planes, &self.planes, &self.pipelines.planes) {
                (true, Some(planes), Some(pipes)) => {
                    p.set_pipeline(if shapes == 2 { &pipes.arm_lens_two } else { &pipes.arm_lens });
                    p.set_bind_group(1, planes.group(), &[]);
                }
                _ => p.set_pipeline(if shapes == 2 { &self.pipelines.arm_lens_two } else { &self.pipelines.arm_lens }),
            }
            p.set_bind_group(0, &self.group, &[(self.stride * 2 * slot as u64) as u32]);
            p.draw(0..3, 0..1);
        }
        // One copy per shelf (a copy costs the driver more than the bytes it moves): shelf s's
        // rows from byte `starts[s]`, each part at its column.
        let mut starts = Vec::new();
        let mut small_bytes = 0u64;
        for &(y, width, height) in shelves.all() {
            let pitch = padded_row_bytes(width);
            let from = wgpu::TexelCopyTextureInfo {
                texture: &self.atlas,
                mip_level: 0,
                origin: wgpu::Origin3d { x: 0, y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            let layout =
                wgpu::TexelCopyBufferLayout { offset: small_bytes, bytes_per_row: Some(pitch), rows_per_image: None };
            let size = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
            enc.copy_texture_to_buffer(from, wgpu::TexelCopyBufferInfo { buffer: &self.readback, layout }, size);
            starts.push((y, small_bytes as usize, pitch as usize));
            small_bytes += pitch as u64 * height as u64;
        }
        for (slot, w, (px, py)) in parts {
            let Some(&(y, start, pitch)) = starts.iter().rev().find(|(y, _, _)| *y <= py) else {
                return Err(Error::Runtime("batch: a part off its shelves".into()));
            };
            let offset = start + (py - y) as usize * pitch + px as usize * 4;
            self.placed[slot] = Some(Placed::Atlas { wanted: Some(w), offset, pitch });
        }
        Ok(small_bytes)
    }

    /// Through a lens, the region of frame pixels whose plane points `job`'s layer holds,
    /// holding `need` (at most a slot's size; computed first when it does not:
    /// [`Planes::encode`]) — `need` grown by [`BACKGROUND_MARGIN`], as the background, so that
    /// a moving window stays inside it a while. None where the adapter cannot render to their
    /// format: the lens pass undistorts each pixel itself (`fs_arm_lens`).
    fn encode_planes(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        job: &WindowJob,
        need: Rect,
    ) -> Result<Option<Rect>, Error> {
        let Some(pipes) = self.pipelines.planes.as_ref() else { return Ok(None) };
        let m = 2 * BACKGROUND_MARGIN;
        let size = ((self.slot_size.0 + m).min(self.frame.0), (self.slot_size.1 + m).min(self.frame.1));
        let slots = self.slots();
        let planes = self.planes.get_or_insert_with(|| Planes::new(&gpu.device, pipes, size, slots));
        let camera =
            Camera { uniforms: &self.uniforms, group: &self.group, offset: self.stride * (2 * job.slot as u64 + 1) };
        planes.encode(gpu, enc, camera, (job.slot, &job.spec), need, (BACKGROUND_MARGIN, self.frame))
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
                crate::vision::gpu::take_mapped(buf, bytes, out)?;
            }
        }
        Ok(())
    }

    /// [`WindowBatch::submit`] and [`WindowBatch::wait`].
    pub fn render(&mut self, gpu: &Gpu, jobs: &[WindowJob]) -> Result<(), Error> {
        self.submit(gpu, jobs)?;
        self.wait(gpu)
    }

    /// The pixels of `job`'s window from the last [`WindowBatch::render`] (noise-free; black
    /// outside its wanted part).
    pub fn window(&self, job: &WindowJob) -> Result<RgbaImage, Error> {
        let r = job.rect;
        let (data, pitch, part) = self.wanted(job)?;
        if part == Some(r) {
            return copy_rows(data, pitch, r);
        }
        let Some(part) = part else { return Ok(RgbaImage::new(r.w, r.h)) };
        let mut img = RgbaImage::new(r.w, r.h);
        let (row, x0) = ((part.w * 4) as usize, ((part.x - r.x) * 4) as usize);
        for y in 0..part.h as usize {
            let line = data.get(y * pitch..y * pitch + row).ok_or_else(short)?;
            let at = (part.y - r.y) as usize * (r.w * 4) as usize + y * (r.w * 4) as usize + x0;
            img.get_mut(at..at + row).ok_or_else(short)?.copy_from_slice(line);
        }
        Ok(img)
    }

    /// The part of `job`'s window that the last [`WindowBatch::render`] drew (noise-free), and
    /// where it lies in the frame: the whole window unless only the disc's part was wanted
    /// (an empty image at the window's corner when none of it was). The window is black
    /// outside it ([`WindowBatch::window`]).
    pub fn part(&self, job: &WindowJob) -> Result<(RgbaImage, (u32, u32)), Error> {
        match self.wanted(job)? {
            (data, pitch, Some(p)) => Ok((copy_rows(data, pitch, p)?, (p.x, p.y))),
            (_, _, None) => Ok((RgbaImage::new(0, 0), (job.rect.x, job.rect.y))),
        }
    }

    /// The read-back bytes of `job`'s slot from the part's first row and column, their row
    /// pitch, and the part of the window they hold (None: nothing was drawn).
    fn wanted(&self, job: &WindowJob) -> Result<(&[u8], usize, Option<Rect>), Error> {
        Ok(match self.placed.get(job.slot).copied().flatten() {
            Some(Placed::Atlas { wanted: None, .. }) => (&[], 0, None),
            Some(Placed::Atlas { wanted: Some(w), offset, pitch }) => {
                (self.scratch.get(offset..).unwrap_or_default(), pitch, Some(w))
            }
            // The window's part of the large read-back starts at its first row and column.
            Some(Placed::Large { offset }) => (
                self.large_scratch.get(offset..).unwrap_or_default(),
                padded_row_bytes(self.frame.0) as usize,
                Some(job.rect),
            ),
            None => return Err(Error::Runtime(format!("batch: slot {} was not rendered", job.slot))),
        })
    }
}

/// The `r.w × r.h` pixels of rows `pitch` bytes apart from the start of `data`.
fn copy_rows(data: &[u8], pitch: usize, r: Rect) -> Result<RgbaImage, Error> {
    let row = (r.w * 4) as usize;
    let mut px = Vec::with_capacity(row * r.h as usize);
    for y in 0..r.h as usize {
        px.extend_from_slice(data.get(y * pitch..y * pitch + row).ok_or_else(short)?);
    }
    RgbaImage::from_raw(r.w, r.h, px).ok_or_else(|| Error::Runtime("batch read-back size mismatch".into()))
}

fn short() -> Error {
    Error::Runtime("batch read-back too short".into())
}
