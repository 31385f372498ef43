//! Offscreen wgpu renderer of the robot scene through the rotated, noisy camera
//! (`shaders/scene.wgsl`). 640×480 (or the camera's size) RGBA8, non-sRGB.
//!
//! The scene is a list of capsules in the workspace plane (grid lines, base, links, joints, the
//! disc), each drawn as one instanced quad that just covers it, over a cleared plate: on CPU
//! drivers a per-pixel evaluation of the whole scene costs several milliseconds, while this
//! touches each pixel about once. Noise, when asked for, is a second full-screen pass.
//!
//! The frame stays on the GPU ([`Renderer::texture`], for the tracker); reading it back is a
//! separate, explicit step ([`Renderer::read_full`], [`Renderer::read_rect`]). A render may be
//! limited to a sub-rectangle (scissor): the pixels inside are identical to a full render,
//! since every pixel is computed from its own position only.

use bytemuck::{Pod, Zeroable};

use image::RgbaImage;

use crate::Error;
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;
use crate::vision::scene::{FrameSpec, PLATE, Shape};

mod backgrounds;
mod batch;
mod pipelines;
mod planes;
mod shelves;

pub use batch::{WindowBatch, WindowJob};
use pipelines::Pipelines;

/// Texture format of frames: 8 bits per channel, linear (no sRGB curve), so grey levels are
/// what the shader computed.
pub const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// wgpu requires texture→buffer copies to have rows a multiple of this many bytes.
const ROW_ALIGN: u32 = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;

impl FrameSpec {
    /// What the cached background depends on.
    fn background_key(&self) -> BackgroundKey {
        let p = &self.projection;
        let l = &self.look;
        let mut k = [0u64; 14];
        let vals = [
            p.kp[(0, 0)],
            p.kp[(0, 1)],
            p.kp[(1, 0)],
            p.kp[(1, 1)],
            p.y0[0],
            p.y0[1],
            l.grid_spacing,
            l.grid_half_width,
            l.plate[0],
            l.plate[1],
            l.plate[2],
            l.plate[3],
        ];
        for (k, v) in k.iter_mut().zip(vals) {
            *k = v.to_bits();
        }
        // A perspective camera: everything it is made of (its linearisation alone is not).
        if let Some(ph) = &p.pinhole {
            let mut h: u64 = 0xcbf2_9ce4_8422_2325;
            for v in ph.rot.iter().chain(ph.t.iter()).chain(ph.f.iter()).chain(ph.c.iter()).chain(ph.dist.iter()) {
                h = (h ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
            }
            k[12] = h;
            k[13] = 1;
        }
        BackgroundKey(k)
    }

    /// The shader's uniforms for a render target of `target` (width, height) px whose pixel
    /// (i, j) is the frame's (i, j) + `offset` (the frame itself: offset 0).
    fn uniforms(&self, target: (u32, u32), offset: (i32, i32)) -> Result<Uniforms, Error> {
        Ok(self.uniforms_for_pass(target, offset, None)?.0)
    }

    /// [`FrameSpec::uniforms`] for a lens pass over `region` (frame pixels; None: wherever the
    /// arm is, all five shapes) and the shapes that pass draws (its pipeline's `ARM_SHAPES`):
    /// where at most two of the arm's shapes can reach the region ([`FrameSpec::lens_reach`]),
    /// only they, on a pass of two — the others' coverage there is exactly 0.
    fn uniforms_for_pass(
        &self,
        target: (u32, u32),
        offset: (i32, i32),
        region: Option<Rect>,
    ) -> Result<(Uniforms, u32), Error> {
        let kp = self.projection.kp;
        let inv = kp.try_inverse().ok_or_else(|| Error::input("camera: K_p is singular"))?;
        let f = |v: f64| v as f32;
        let lens = self.projection.pinhole.is_some();
        let jacobians = if lens { self.arm_inv_jacobians() } else { [None; 5] };
        let reach = match (lens, region) {
            (true, Some(r)) => self.lens_reach_with(r, &jacobians),
            _ => [true; 5],
        };
        let shapes = lens_pass_shapes(reach);
        let arm = self.lens_arm(reach, shapes, &jacobians);
        Ok((
            Uniforms {
                kp: [f(kp[(0, 0)]), f(kp[(0, 1)]), f(kp[(1, 0)]), f(kp[(1, 1)])],
                inv_kp: [f(inv[(0, 0)]), f(inv[(0, 1)]), f(inv[(1, 0)]), f(inv[(1, 1)])],
                y0_size: [f(self.projection.y0[0]), f(self.projection.y0[1]), target.0 as f32, target.1 as f32],
                // Quads are grown by 2 px (in mm: 2 |K_p⁻¹|) to hold the anti-aliasing ramp.
                misc: [f(2.0 * inv.norm()), f(self.noise_sigma), offset.0 as f32, offset.1 as f32],
                // One key per (seed, frame); the shader mixes in the pixel.
                noise: [self.noise_key(), self.projection.pinhole.is_some() as u32, 0, 0],
                lens: lens_uniforms(self.projection.pinhole.as_ref()),
                arm,
                plane: [0; 4],
            },
            shapes,
        ))
    }

    /// `Camera.arm`: through a lens, the arm's shapes for `fs_arm_lens` (a, b; radius; colour;
    /// the pixel → plane Jacobian at each shape's middle, row-major:
    /// [`FrameSpec::lens_inv_jacobian`]) in painter's order — all five, or, for a pass of two
    /// (`shapes` = 2), those that reach it (`reach`), then empty ones (zeros: coverage 0).
    /// Zeros for the affine camera. `jacobians`: [`FrameSpec::arm_inv_jacobians`].
    fn lens_arm(
        &self,
        reach: [bool; 5],
        shapes: u32,
        jacobians: &[Option<nalgebra::Matrix2<f64>>; 5],
    ) -> [[f32; 4]; 20] {
        let mut out = [[0.0; 4]; 20];
        if self.projection.pinhole.is_none() {
            return out;
        }
        let inv_kp = self.projection.kp.try_inverse().unwrap_or_else(nalgebra::Matrix2::zeros);
        let arm = self.arm_shapes();
        let drawn = arm.iter().zip(jacobians).zip(reach).filter(|(_, r)| *r || shapes == 5).map(|(s, _)| s);
        for (n, (s, j)) in drawn.enumerate() {
            let inv = j.unwrap_or(inv_kp);
            out[4 * n] = [s.a[0], s.a[1], s.b[0], s.b[1]];
            out[4 * n + 1] = [s.radius[0], 0.0, 0.0, 0.0];
            out[4 * n + 2] = s.colour;
            out[4 * n + 3] = [inv[(0, 0)] as f32, inv[(0, 1)] as f32, inv[(1, 0)] as f32, inv[(1, 1)] as f32];
        }
        out
    }
}

/// The shapes a lens pass draws (its pipeline's `ARM_SHAPES`): 2 where at most two of the
/// arm's shapes reach its pixels (a tracking window: the second link and the disc), else 5.
fn lens_pass_shapes(reach: [bool; 5]) -> u32 {
    match reach.iter().filter(|r| **r).count() {
        0..=2 => 2,
        _ => 5,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct BackgroundKey([u64; 14]);

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Uniforms {
    kp: [f32; 4],
    inv_kp: [f32; 4],
    y0_size: [f32; 4],
    misc: [f32; 4],
    noise: [u32; 4],
    /// The perspective camera (zeros for the affine one): `Camera.lens_*` of the shader.
    lens: [[f32; 4]; 8],
    /// Through a lens, the arm's five shapes (`Camera.arm`; zeros for the affine camera).
    arm: [[f32; 4]; 20],
    /// A batch's plane points for this pass (`Camera.plane`): the slot's layer and the frame
    /// pixel its texel (0, 0) holds (zeros elsewhere).
    plane: [u32; 4],
}

/// `Camera.lens_*`: R's rows, t, the optical centre, (f, c), (k1, k2, p1, p2), (k3).
fn lens_uniforms(p: Option<&smc_control::camera::Pinhole>) -> [[f32; 4]; 8] {
    let Some(p) = p else { return [[0.0; 4]; 8] };
    let f = |v: f64| v as f32;
    let r = &p.rot;
    let centre = -(r.transpose() * p.t);
    let [k1, k2, p1, p2, k3] = p.dist;
    [
        [f(r[(0, 0)]), f(r[(0, 1)]), f(r[(0, 2)]), 0.0],
        [f(r[(1, 0)]), f(r[(1, 1)]), f(r[(1, 2)]), 0.0],
        [f(r[(2, 0)]), f(r[(2, 1)]), f(r[(2, 2)]), 0.0],
        [f(p.t[0]), f(p.t[1]), f(p.t[2]), 0.0],
        [f(centre[0]), f(centre[1]), f(centre[2]), 0.0],
        [f(p.f[0]), f(p.f[1]), f(p.c[0]), f(p.c[1])],
        [f(k1), f(k2), f(p1), f(p2)],
        [f(k3), 0.0, 0.0, 0.0],
    ]
}

/// Most shapes a frame may have (grid lines included); more are dropped, never overflowed.
const MAX_SHAPES: usize = 4096;

/// The scene renderer: pipelines, the frame texture and read-back buffers.
pub struct Renderer {
    shape_pipeline: wgpu::RenderPipeline,
    shape_lens_pipeline: wgpu::RenderPipeline,
    arm_lens_pipeline: wgpu::RenderPipeline,
    arm_lens_two_pipeline: wgpu::RenderPipeline,
    noise_pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    /// The noise pass's input: the clean frame.
    clean_group: wgpu::BindGroup,
    uniforms: wgpu::Buffer,
    shapes: wgpu::Buffer,
    /// The noise-free scene (only used as the noise pass's input).
    clean: wgpu::Texture,
    clean_view: wgpu::TextureView,
    /// Plate, grid and outside, cached for `background_for`.
    background: wgpu::Texture,
    background_view: wgpu::TextureView,
    background_for: Option<BackgroundKey>,
    /// Where `texture` and `clean` may differ from the background (None: nowhere): only that
    /// part of a frame's rectangle is restored from the background before the arm is drawn,
    /// rather than the whole rectangle (a whole frame's copy costs as much as its read-back).
    dirty: [Option<Rect>; 2],
    /// The frame: what the tracker and read-backs see.
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    readback: wgpu::Buffer,
    width: u32,
    height: u32,
    scratch: Vec<u8>,
    /// The last frame's Poisson–Gaussian noise, added to what is read back.
    cpu_noise: Option<FrameSpec>,
}

fn begin_pass<'a>(
    enc: &'a mut wgpu::CommandEncoder,
    view: &'a wgpu::TextureView,
    load: wgpu::LoadOp<wgpu::Color>,
    rect: Rect,
    bind_group: &'a wgpu::BindGroup,
    dynamic: bool,
) -> wgpu::RenderPass<'a> {
    let mut p = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some("scene"),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view,
            depth_slice: None,
            resolve_target: None,
            ops: wgpu::Operations { load, store: wgpu::StoreOp::Store },
        })],
        depth_stencil_attachment: None,
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    });
    p.set_scissor_rect(rect.x, rect.y, rect.w, rect.h);
    // A dynamic camera is bound per draw, at its offset.
    if !dynamic {
        p.set_bind_group(0, bind_group, &[]);
    }
    p
}

/// A pass that clears `view` (inside `rect`) to the plate's grey, for the background's shapes;
/// `dynamic`: the camera's offset in a dynamic uniform buffer.
fn background_pass<'a>(
    enc: &'a mut wgpu::CommandEncoder,
    view: &'a wgpu::TextureView,
    rect: Rect,
    bind_group: &'a wgpu::BindGroup,
    dynamic: Option<u32>,
) -> wgpu::RenderPass<'a> {
    let plate = PLATE as f64;
    let clear = wgpu::LoadOp::Clear(wgpu::Color { r: plate, g: plate, b: plate, a: 1.0 });
    let mut p = begin_pass(enc, view, clear, rect, bind_group, dynamic.is_some());
    if let Some(offset) = dynamic {
        p.set_bind_group(0, bind_group, &[offset]);
    }
    p
}

/// Vertices per background shape: one quad (six) for the affine camera, a strip of
/// [`crate::vision::scene::LENS_PIECES`] quads through a lens (`vs_shape`).
fn background_vertices(spec: &FrameSpec) -> u32 {
    match spec.projection.pinhole {
        None => 6,
        Some(_) => 6 * crate::vision::scene::LENS_PIECES as u32,
    }
}

/// Bytes per row of a `width`-pixel RGBA8 copy, padded to wgpu's 256-byte alignment.
pub fn padded_row_bytes(width: u32) -> u32 {
    (width * 4).div_ceil(ROW_ALIGN) * ROW_ALIGN
}

/// `slots` layers of `size` (width, height) px of `format` for `usage` (a 2-D array texture), and
/// a view of each: a batch's backgrounds and plane points.
fn texture_layers(
    device: &wgpu::Device,
    label: &str,
    size: (u32, u32),
    slots: usize,
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> (wgpu::Texture, Vec<wgpu::TextureView>) {
    let texture = device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d { width: size.0, height: size.1, depth_or_array_layers: slots as u32 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    });
    let views = (0..slots as u32)
        .map(|layer| {
            texture.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2),
                base_array_layer: layer,
                array_layer_count: Some(1),
                ..Default::default()
            })
        })
        .collect();
    (texture, views)
}

fn frame_texture(device: &wgpu::Device, label: &str, width: u32, height: u32) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: FORMAT,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT
            | wgpu::TextureUsages::COPY_SRC
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::TEXTURE_BINDING,
        view_formats: &[],
    })
}

impl Renderer {
    /// Pipelines and textures for `width`×`height` frames.
    pub fn new(gpu: &Gpu, width: u32, height: u32) -> Result<Self, Error> {
        let device = &gpu.device;
        let Pipelines {
            shape: shape_pipeline,
            shape_lens: shape_lens_pipeline,
            arm_lens: arm_lens_pipeline,
            arm_lens_two: arm_lens_two_pipeline,
            noise: noise_pipeline,
            layout,
            texture_layout,
            ..
        } = Pipelines::of(gpu, false);
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("scene uniforms"),
            size: std::mem::size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let shapes = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("shapes"),
            size: (MAX_SHAPES * std::mem::size_of::<Shape>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        // Quantiles of N(0, 1) for the noise pass (see `normal` in scene.wgsl).
        let table = crate::vision::scene::noise::normal_table();
        let normal_table = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("normal quantiles"),
            size: (table.len() * 4) as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        gpu.queue.write_buffer(&normal_table, 0, bytemuck::cast_slice(table.as_slice()));
        let clean = frame_texture(device, "clean frame", width, height);
        let clean_view = clean.create_view(&wgpu::TextureViewDescriptor::default());
        let background = frame_texture(device, "background", width, height);
        let background_view = background.create_view(&wgpu::TextureViewDescriptor::default());
        let texture = frame_texture(device, "frame", width, height);
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: uniforms.as_entire_binding() }],
        });
        let clean_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("clean frame"),
            layout: &texture_layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&clean_view) },
                wgpu::BindGroupEntry { binding: 1, resource: normal_table.as_entire_binding() },
            ],
        });
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame readback"),
            size: padded_row_bytes(width) as u64 * height as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Renderer {
            shape_pipeline,
            shape_lens_pipeline,
            arm_lens_pipeline,
            arm_lens_two_pipeline,
            noise_pipeline,
            bind_group,
            clean_group,
            uniforms,
            shapes,
            clean,
            clean_view,
            background,
            background_view,
            background_for: None,
            dirty: [Some(Rect { x: 0, y: 0, w: width, h: height }); 2],
            texture,
            view,
            readback,
            width,
            height,
            scratch: Vec::new(),
            cpu_noise: None,
        })
    }

    /// Frame size (width, height), px.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The frame texture (RGBA8, TEXTURE_BINDING | COPY_SRC), for the GPU tracker.
    pub fn texture(&self) -> &wgpu::Texture {
        &self.texture
    }

    /// The cached whole-frame background, if it is for the camera of `key` (for a batch to
    /// copy rather than render again: [`WindowBatch::share_background`]).
    fn background_of(&self, key: BackgroundKey) -> Option<&wgpu::Texture> {
        (self.background_for == Some(key)).then_some(&self.background)
    }

    /// The whole frame as a rectangle.
    pub fn full_rect(&self) -> Rect {
        Rect { x: 0, y: 0, w: self.width, h: self.height }
    }

    fn check_rect(&self, r: Rect) -> Result<(), Error> {
        if r.w == 0 || r.h == 0 || r.x + r.w > self.width || r.y + r.h > self.height {
            return Err(Error::input(format!(
                "rectangle {}×{} at ({}, {}) is not inside the {}×{} frame",
                r.w, r.h, r.x, r.y, self.width, self.height
            )));
        }
        Ok(())
    }

    /// Render `spec` into the frame texture, only inside `rect` if given (pixels outside keep
    /// their previous contents). Submits the work; does not wait for it.
    ///
    /// The background (plate, grid, outside) is re-rendered only when the camera changed; each
    /// frame copies it (inside `rect`) and draws the arm over it, then adds noise if σ > 0.
    pub fn render(&mut self, gpu: &Gpu, spec: &FrameSpec, rect: Option<Rect>) -> Result<(), Error> {
        let rect = rect.unwrap_or(self.full_rect());
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("render") });
        self.encode(gpu, spec, rect, None, &mut enc)?;
        gpu.queue.submit([enc.finish()]);
        Ok(())
    }

    /// Render `spec` inside `rect` and read that rectangle back, in one submission (what the
    /// loop does every frame).
    pub fn render_read(&mut self, gpu: &Gpu, spec: &FrameSpec, rect: Rect) -> Result<RgbaImage, Error> {
        self.render_read_part(gpu, spec, rect, None)
    }

    /// [`Renderer::render_read`] with the arm drawn only inside `part` (None: all of `rect`):
    /// the pixels there are exactly those of the whole render, the rest of `rect` is the
    /// background (what a tracker that can weigh only the disc's pixels needs:
    /// [`FrameSpec::disc_px_bounds`]; an empty `part`, the disc out of the frame, draws none).
    pub fn render_read_part(
        &mut self,
        gpu: &Gpu,
        spec: &FrameSpec,
        rect: Rect,
        part: Option<Rect>,
    ) -> Result<RgbaImage, Error> {
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("render+read") });
        self.encode(gpu, spec, rect, part, &mut enc)?;
        self.encode_copy(rect, &mut enc);
        gpu.queue.submit([enc.finish()]);
        self.map_rect(gpu, rect)
    }

    fn encode(
        &mut self,
        gpu: &Gpu,
        spec: &FrameSpec,
        rect: Rect,
        part: Option<Rect>,
        enc: &mut wgpu::CommandEncoder,
    ) -> Result<(), Error> {
        self.check_rect(rect)?;
        // The arm is drawn inside `draw`: the rectangle, or its part that is wanted; it can
        // colour only `drawn` of it.
        let draw = match part {
            None => Some(rect),
            Some(p) => p.intersect(&rect),
        };
        let drawn = self.arm_drawn(spec, draw, part.is_some());
        // A window's pass only the shapes that reach it; a whole frame's arm reaches it all.
        let window = drawn.filter(|_| draw != Some(self.full_rect()));
        let (u, shapes) = spec.uniforms_for_pass((self.width, self.height), (0, 0), window)?;
        gpu.queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&u));
        let key = spec.background_key();
        let arm = spec.arm_shapes();
        // Instance buffer: the arm first (offset 0), then the background's shapes if needed.
        let arm_bytes: &[u8] = bytemuck::cast_slice(&arm);
        gpu.queue.write_buffer(&self.shapes, 0, arm_bytes);
        if self.background_for != Some(key) {
            let mut bg = spec.background_shapes(self.width, self.height)?;
            bg.truncate(MAX_SHAPES - arm.len());
            gpu.queue.write_buffer(&self.shapes, arm_bytes.len() as u64, bytemuck::cast_slice(&bg));
            let shapes = self.shapes.slice(arm_bytes.len() as u64..);
            let mut p = background_pass(enc, &self.background_view, self.full_rect(), &self.bind_group, None);
            p.set_pipeline(match spec.projection.pinhole.is_some() {
                true => &self.shape_lens_pipeline,
                false => &self.shape_pipeline,
            });
            p.set_vertex_buffer(0, shapes);
            p.draw(0..background_vertices(spec), 0..bg.len() as u32);
            drop(p);
            self.background_for = Some(key);
            self.dirty = [Some(self.full_rect()); 2];
        }
        // The GPU noise pass is Gaussian; a Poisson–Gaussian sensor's noise is added on the CPU
        // to what is read back (`map_rect`), the same bytes `scene::noise::add_noise` gives.
        let noisy = spec.noise_sigma > 0.0 && spec.photon.is_none();
        self.cpu_noise = spec.photon.map(|_| *spec);
        let t = noisy as usize; // 0: the frame itself, 1: the clean frame under the noise pass
        let (target, target_view) = if noisy { (&self.clean, &self.clean_view) } else { (&self.texture, &self.view) };
        // Restore the background where the target may differ from it, inside the rectangle.
        if let Some(r) = self.dirty[t].and_then(|d| d.intersect(&rect)) {
            let at = |texture| wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: r.x, y: r.y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            enc.copy_texture_to_texture(
                at(&self.background),
                at(target),
                wgpu::Extent3d { width: r.w, height: r.h, depth_or_array_layers: 1 },
            );
        }
        // Now the target is the background in `rect` except where this arm is drawn; outside
        // `rect` it is what it was (a superset is kept when the rectangle does not cover it all).
        let before = self.dirty[t].filter(|d| !rect.contains(d));
        self.dirty[t] = match (before, drawn) {
            (Some(a), Some(b)) => Some(a.union(&b)),
            (a, b) => a.or(b),
        };
        if noisy {
            // The noise pass overwrites the frame inside `rect`.
            self.dirty[0] = Some(self.dirty[0].map_or(rect, |d| d.union(&rect)));
        }
        match (spec.projection.pinhole.is_some(), draw) {
            // Through a lens: one pass over the pixels the arm can colour.
            (true, _) => {
                if let Some(d) = drawn {
                    let mut p = begin_pass(enc, target_view, wgpu::LoadOp::Load, d, &self.bind_group, false);
                    p.set_pipeline(match shapes {
                        2 => &self.arm_lens_two_pipeline,
                        _ => &self.arm_lens_pipeline,
                    });
                    p.draw(0..3, 0..1);
                }
            }
            (false, Some(d)) => {
                let mut p = begin_pass(enc, target_view, wgpu::LoadOp::Load, d, &self.bind_group, false);
                p.set_pipeline(&self.shape_pipeline);
                p.set_vertex_buffer(0, self.shapes.slice(..arm_bytes.len() as u64));
                p.draw(0..6, 0..arm.len() as u32);
            }
            (false, None) => {}
        }
        if noisy {
            let mut p = begin_pass(enc, &self.view, wgpu::LoadOp::Load, rect, &self.bind_group, false);
            p.set_pipeline(&self.noise_pipeline);
            p.set_bind_group(1, &self.clean_group, &[]);
            p.draw(0..3, 0..1);
        }
        Ok(())
    }

    /// Where the arm can colour pixels of `draw` (None: nowhere). Through a lens with only the
    /// disc's part wanted (`part`): all of it, which the arm (the disc among its shapes) covers
    /// anyway — a pass over more pixels than the arm reaches leaves them as they are.
    fn arm_drawn(&self, spec: &FrameSpec, draw: Option<Rect>, part: bool) -> Option<Rect> {
        match spec.projection.pinhole.is_some() && part {
            true => draw,
            false => spec.arm_px_bounds(self.width, self.height).and_then(|a| draw.and_then(|d| a.intersect(&d))),
        }
    }

    /// Forget the cached background (for benchmarks of the cold path).
    pub fn invalidate_background(&mut self) {
        self.background_for = None;
        self.dirty = [Some(self.full_rect()); 2];
    }

    /// Copy `rect` of the frame texture back to the CPU (rows padded to 256 bytes on the GPU
    /// side, stripped here).
    pub fn read_rect(&mut self, gpu: &Gpu, rect: Rect) -> Result<RgbaImage, Error> {
        self.check_rect(rect)?;
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
        self.encode_copy(rect, &mut enc);
        gpu.queue.submit([enc.finish()]);
        self.map_rect(gpu, rect)
    }

    fn encode_copy(&self, rect: Rect, enc: &mut wgpu::CommandEncoder) {
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: rect.x, y: rect.y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded_row_bytes(rect.w)),
                    rows_per_image: None,
                },
            },
            wgpu::Extent3d { width: rect.w, height: rect.h, depth_or_array_layers: 1 },
        );
    }

    /// Map the read-back buffer after a copy of `rect` and strip the row padding.
    fn map_rect(&mut self, gpu: &Gpu, rect: Rect) -> Result<RgbaImage, Error> {
        let padded = padded_row_bytes(rect.w);
        let size = padded as u64 * rect.h as u64;
        gpu.read_buffer(&self.readback, size, &mut self.scratch)?;
        let row = (rect.w * 4) as usize;
        let mut px = Vec::with_capacity(row * rect.h as usize);
        for r in self.scratch.chunks_exact(padded as usize).take(rect.h as usize) {
            px.extend_from_slice(&r[..row]);
        }
        let mut img =
            RgbaImage::from_raw(rect.w, rect.h, px).ok_or_else(|| Error::Runtime("read-back size mismatch".into()))?;
        if let Some(spec) = &self.cpu_noise {
            crate::vision::scene::noise::add_noise(&mut img, (rect.x, rect.y), spec);
        }
        Ok(img)
    }

    /// Copy the whole frame back to the CPU.
    pub fn read_full(&mut self, gpu: &Gpu) -> Result<RgbaImage, Error> {
        self.read_rect(gpu, self.full_rect())
    }

    /// Render a bare clear of the whole texture (no scene) and read it back: the yardstick round
    /// trip for benchmarks.
    pub fn bare_roundtrip(&mut self, gpu: &Gpu) -> Result<RgbaImage, Error> {
        self.dirty[0] = Some(self.full_rect());
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("clear") });
        {
            let _pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("clear"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
        }
        // The clear and the copy in one submission, as `render_read` does.
        let full = self.full_rect();
        self.encode_copy(full, &mut enc);
        gpu.queue.submit([enc.finish()]);
        self.map_rect(gpu, full)
    }
}

#[cfg(test)]
mod tests {
    /// The strip `vs_shape` draws a shape on through a lens has the pieces the CPU draws
    /// vertices for and computes bows over.
    #[test]
    fn the_shader_and_the_cpu_agree_on_the_lens_pieces() {
        let src = include_str!("../../../shaders/scene.wgsl");
        let want = format!("const LENS_PIECES: u32 = {}u;", crate::vision::scene::LENS_PIECES);
        assert!(src.contains(&want), "shaders/scene.wgsl lacks `{want}`");
    }
}
