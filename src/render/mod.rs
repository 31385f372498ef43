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
use std::sync::Arc;

use image::RgbaImage;
use nalgebra::Vector2;

use crate::Error;
use crate::camera::Projection;
use crate::gpu::Gpu;
use crate::kinematics::Arm;
use crate::rect::Rect;

mod batch;
pub use batch::{WindowBatch, WindowJob};

/// Texture format of frames: 8 bits per channel, linear (no sRGB curve), so grey levels are
/// what the shader computed.
pub const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// wgpu requires texture→buffer copies to have rows a multiple of this many bytes.
const ROW_ALIGN: u32 = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;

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
    /// Base position, world mm.
    pub base: Vector2<f64>,
    /// Elbow position, world mm.
    pub elbow: Vector2<f64>,
    /// Wrist = disc centre, world mm.
    pub wrist: Vector2<f64>,
    /// Sizes of the shapes.
    pub look: SceneLook,
    /// σ of per-pixel, per-channel Gaussian noise, grey levels (0: none).
    pub noise_sigma: f64,
    /// Noise seed.
    pub seed: u64,
    /// Frame index (selects the noise pattern).
    pub frame: u64,
}

/// Grey levels (linear, 0–1) of the scene. Everything but the disc is neutral (R = G = B).
const BACKGROUND: f32 = 0.10;
const PLATE: f32 = 0.80;
const GRID: f32 = 0.66;
const BASE: f32 = 0.22;
const LINK1: f32 = 0.45;
const JOINT: f32 = 0.30;
const LINK2: f32 = 0.56;
const DISC: [f32; 3] = [0.86, 0.12, 0.12];

/// One capsule (segment a→b, radius r, world mm); a circle has a = b. Instance data of the
/// shape pass.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct Shape {
    /// Segment start, world mm.
    pub a: [f32; 2],
    /// Segment end, world mm.
    pub b: [f32; 2],
    /// Radius, mm (second value unused, for alignment).
    pub radius: [f32; 2],
    /// Linear RGBA, 0–1.
    pub colour: [f32; 4],
}

fn grey(g: f32) -> [f32; 4] {
    [g, g, g, 1.0]
}

fn shape(a: Vector2<f64>, b: Vector2<f64>, r: f64, colour: [f32; 4]) -> Shape {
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
            seed: 0,
            frame: 0,
        }
    }

    /// The analytic image of the disc centre K_p x + y₀ (its area centroid, the ground truth).
    pub fn disc_px(&self) -> Vector2<f64> {
        self.projection.project(self.wrist)
    }

    /// The static part of the picture for a `w`×`h` frame: what lies outside the plate and the
    /// grid lines, in painter's order (drawn over the plate colour). Depends only on the camera
    /// and the look, so the renderer caches it while ψ does not change.
    pub fn background_shapes(&self, w: u32, h: u32) -> Result<Vec<Shape>, Error> {
        let inv = self.projection.kp.try_inverse().ok_or_else(|| Error::Input("camera: K_p is singular".into()))?;
        let l = &self.look;
        let [px0, py0, px1, py1] = l.plate;
        // The part of the plane in view: the screen's corners mapped back.
        let corners: Vec<Vector2<f64>> = [(0.0, 0.0), (w as f64, 0.0), (0.0, h as f64), (w as f64, h as f64)]
            .iter()
            .map(|&(x, y)| inv * (Vector2::new(x, y) - self.projection.y0))
            .collect();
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
    fn px_bounds(&self, shapes: &[Shape], w: u32, h: u32) -> Option<Rect> {
        let kp = self.projection.kp;
        let ramp = 0.5 * kp.try_inverse().map_or(f64::INFINITY, |inv| inv.norm());
        let (rx, ry) = (kp.row(0).norm(), kp.row(1).norm());
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for s in shapes {
            let reach = s.radius[0] as f64 + ramp;
            let (ex, ey) = (rx * reach + 1.0, ry * reach + 1.0);
            for p in [s.a, s.b] {
                let q = self.projection.project(Vector2::new(p[0] as f64, p[1] as f64));
                (x0, y0, x1, y1) = (x0.min(q[0] - ex), y0.min(q[1] - ey), x1.max(q[0] + ex), y1.max(q[1] + ey));
            }
        }
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return Some(Rect { x: 0, y: 0, w, h });
        }
        let (fx0, fy0) = (x0.floor().clamp(0.0, w as f64) as u32, y0.floor().clamp(0.0, h as f64) as u32);
        let (fx1, fy1) = (x1.ceil().clamp(0.0, w as f64) as u32, y1.ceil().clamp(0.0, h as f64) as u32);
        (fx1 > fx0 && fy1 > fy0).then(|| Rect { x: fx0, y: fy0, w: fx1 - fx0, h: fy1 - fy0 })
    }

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
        BackgroundKey(k)
    }

    /// The per-frame noise key the shader mixes each pixel into.
    fn noise_key(&self) -> u32 {
        smc_control::rng::mix(self.seed ^ smc_control::rng::mix(self.frame.wrapping_add(0x5EED))) as u32
    }

    /// The shader's uniforms for a render target of `target` (width, height) px whose pixel
    /// (i, j) is the frame's (i, j) + `offset` (the frame itself: offset 0).
    fn uniforms(&self, target: (u32, u32), offset: (i32, i32)) -> Result<Uniforms, Error> {
        let kp = self.projection.kp;
        let inv = kp.try_inverse().ok_or_else(|| Error::Input("camera: K_p is singular".into()))?;
        let f = |v: f64| v as f32;
        Ok(Uniforms {
            kp: [f(kp[(0, 0)]), f(kp[(0, 1)]), f(kp[(1, 0)]), f(kp[(1, 1)])],
            inv_kp: [f(inv[(0, 0)]), f(inv[(0, 1)]), f(inv[(1, 0)]), f(inv[(1, 1)])],
            y0_size: [f(self.projection.y0[0]), f(self.projection.y0[1]), target.0 as f32, target.1 as f32],
            // Quads are grown by 2 px (in mm: 2 |K_p⁻¹|) to hold the anti-aliasing ramp.
            misc: [f(2.0 * inv.norm()), f(self.noise_sigma), offset.0 as f32, offset.1 as f32],
            // One key per (seed, frame); the shader mixes in the pixel.
            noise: [self.noise_key(), 0, 0, 0],
        })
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
}

/// Most shapes a frame may have (grid lines included); more are dropped, never overflowed.
const MAX_SHAPES: usize = 4096;

/// The scene renderer: pipelines, the frame texture and read-back buffers.
pub struct Renderer {
    shape_pipeline: wgpu::RenderPipeline,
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

/// Bytes per row of a `width`-pixel RGBA8 copy, padded to wgpu's 256-byte alignment.
pub fn padded_row_bytes(width: u32) -> u32 {
    (width * 4).div_ceil(ROW_ALIGN) * ROW_ALIGN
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

/// The scene's two pipelines and their bind-group layouts. `dynamic`: the camera uniforms are
/// bound at a dynamic offset (one buffer of many cameras, for a batch of windows).
struct Pipelines {
    shape: wgpu::RenderPipeline,
    noise: wgpu::RenderPipeline,
    /// A batch's: every window's shapes in one draw, pre-clipped (`vs_clipped`/`fs_clipped`);
    /// built only with `dynamic`.
    clipped: Option<wgpu::RenderPipeline>,
    layout: wgpu::BindGroupLayout,
    texture_layout: wgpu::BindGroupLayout,
}

impl Pipelines {
    fn new(device: &wgpu::Device, dynamic: bool) -> Self {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../shaders/scene.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: dynamic,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let texture_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("clean frame"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let noise_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("noise"),
            bind_group_layouts: &[Some(&layout), Some(&texture_layout)],
            immediate_size: 0,
        });
        // (The clipped shapes carry their camera: no bind group.)
        let empty = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("clipped"),
            bind_group_layouts: &[],
            immediate_size: 0,
        });
        let attributes = wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x2, 2 => Float32x2, 3 => Float32x4];
        let instance_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Shape>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &attributes,
        };
        // The two pipelines differ in their entry points, vertex input, layout and blending.
        let pipeline = |label, layout, vs, fs, buffers: &[Option<wgpu::VertexBufferLayout>], blend| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: FORMAT,
                        blend,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let shape_pipeline = pipeline(
            "shapes",
            &pipeline_layout,
            "vs_shape",
            "fs_shape",
            &[Some(instance_layout)],
            Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
        );
        let noise_pipeline = pipeline("noise", &noise_layout, "vs_fullscreen", "fs_noise", &[], None);
        let clipped = dynamic.then(|| {
            let attributes = batch::CLIPPED_ATTRIBUTES;
            let layout = wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<batch::ClippedShape>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &attributes,
            };
            pipeline(
                "clipped shapes",
                &empty,
                "vs_clipped",
                "fs_clipped",
                &[Some(layout)],
                Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
            )
        });
        Pipelines { shape: shape_pipeline, noise: noise_pipeline, clipped, layout, texture_layout }
    }
}

impl Renderer {
    /// Pipelines and textures for `width`×`height` frames.
    pub fn new(gpu: &Gpu, width: u32, height: u32) -> Result<Self, Error> {
        let device = &gpu.device;
        let Pipelines { shape: shape_pipeline, noise: noise_pipeline, layout, texture_layout, .. } =
            Pipelines::new(device, false);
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
        let table = normal_table();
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

    /// The whole frame as a rectangle.
    pub fn full_rect(&self) -> Rect {
        Rect { x: 0, y: 0, w: self.width, h: self.height }
    }

    fn check_rect(&self, r: Rect) -> Result<(), Error> {
        if r.w == 0 || r.h == 0 || r.x + r.w > self.width || r.y + r.h > self.height {
            return Err(Error::Input(format!(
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
        self.encode(gpu, spec, rect, &mut enc)?;
        gpu.queue.submit([enc.finish()]);
        Ok(())
    }

    /// Render `spec` inside `rect` and read that rectangle back, in one submission (what the
    /// loop does every frame).
    pub fn render_read(&mut self, gpu: &Gpu, spec: &FrameSpec, rect: Rect) -> Result<RgbaImage, Error> {
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("render+read") });
        self.encode(gpu, spec, rect, &mut enc)?;
        self.encode_copy(rect, &mut enc);
        gpu.queue.submit([enc.finish()]);
        self.map_rect(gpu, rect)
    }

    fn encode(&mut self, gpu: &Gpu, spec: &FrameSpec, rect: Rect, enc: &mut wgpu::CommandEncoder) -> Result<(), Error> {
        self.check_rect(rect)?;
        gpu.queue.write_buffer(
            &self.uniforms,
            0,
            bytemuck::bytes_of(&spec.uniforms((self.width, self.height), (0, 0))?),
        );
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
            p.set_pipeline(&self.shape_pipeline);
            p.set_vertex_buffer(0, shapes);
            p.draw(0..6, 0..bg.len() as u32);
            drop(p);
            self.background_for = Some(key);
            self.dirty = [Some(self.full_rect()); 2];
        }
        let noisy = spec.noise_sigma > 0.0;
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
        // `rect` it is as before (a superset is kept when the rectangle does not cover it all).
        let drawn = spec.arm_px_bounds(self.width, self.height).and_then(|a| a.intersect(&rect));
        let before = self.dirty[t].filter(|d| !rect.contains(d));
        self.dirty[t] = match (before, drawn) {
            (Some(a), Some(b)) => Some(a.union(&b)),
            (a, b) => a.or(b),
        };
        if noisy {
            // The noise pass overwrites the frame inside `rect`.
            self.dirty[0] = Some(self.dirty[0].map_or(rect, |d| d.union(&rect)));
        }
        {
            let mut p = begin_pass(enc, target_view, wgpu::LoadOp::Load, rect, &self.bind_group, false);
            p.set_pipeline(&self.shape_pipeline);
            p.set_vertex_buffer(0, self.shapes.slice(..arm_bytes.len() as u64));
            p.draw(0..6, 0..arm.len() as u32);
        }
        if noisy {
            let mut p = begin_pass(enc, &self.view, wgpu::LoadOp::Load, rect, &self.bind_group, false);
            p.set_pipeline(&self.noise_pipeline);
            p.set_bind_group(1, &self.clean_group, &[]);
            p.draw(0..3, 0..1);
        }
        Ok(())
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
        RgbaImage::from_raw(rect.w, rect.h, px).ok_or_else(|| Error::Runtime("read-back size mismatch".into()))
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
    /// The camera's frame, noise included.
    pub fn noisy(&self) -> Arc<RgbaImage> {
        match &self.noise {
            Some(spec) if spec.noise_sigma > 0.0 => {
                let mut img = (*self.image).clone();
                add_noise(&mut img, (0, 0), spec);
                Arc::new(img)
            }
            _ => self.image.clone(),
        }
    }
}

/// The 4096 quantiles of N(0, 1) at (k + ½)/4096 that the noise pass draws from.
pub fn normal_table() -> &'static [f32; 4096] {
    static TABLE: std::sync::OnceLock<[f32; 4096]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|k| smc_control::rng::normal_quantile((k as f64 + 0.5) / 4096.0) as f32))
}

fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

/// Add `spec`'s sensor noise to `img`, a noise-free part of the frame whose top-left pixel is
/// `origin`: exactly the bytes the GPU noise pass gives (`fs_noise` in scene.wgsl), so a window
/// can be rendered clean, read back and made noisy on the CPU (cheaper than a GPU pass over a
/// small window on CPU drivers).
pub fn add_noise(img: &mut RgbaImage, origin: (u32, u32), spec: &FrameSpec) {
    add_noise_rows(img, origin, spec, |_, row| Some((0, row.len() / 4)));
}

/// The largest |noise| in grey levels that σ can give a channel: max over the quantile table
/// of |round(z·σ)| (15 at σ = 4). Noise moves R − max(G, B) by at most twice this.
pub fn noise_bound(sigma: f64) -> i32 {
    if sigma <= 0.0 {
        return 0;
    }
    let s = sigma as f32;
    normal_table().iter().map(|z| (((z * s) + MAGIC) - MAGIC).abs() as i32).max().unwrap_or(0)
}

/// [`add_noise`] only where it can matter to a tracker with threshold τ: a pixel whose clean
/// redness R − max(G, B) is at most τ − 2·[`noise_bound`] has weight 0 with any noise (clamping
/// to 0–255 can only shrink differences), so it is left clean. The redness weights — and so the
/// moments — are exactly those of the fully noisy window; the other pixels' bytes are not.
/// Noise is added over each row's span from its first to its last pixel that may count, looked
/// for only inside `only` (frame pixels; None: everywhere) when the caller knows that no pixel
/// outside it may (e.g. only the disc is red: [`FrameSpec::disc_px_bounds`]).
pub fn add_noise_for_tracking(
    img: &mut RgbaImage,
    origin: (u32, u32),
    spec: &FrameSpec,
    tau: u8,
    bound: i32,
    only: Option<Rect>,
) {
    let floor = tau as i32 - 2 * bound;
    let may_count = |p: &[u8]| p[0] as i32 - (p[1].max(p[2]) as i32) > floor;
    // The columns and rows of `img` to look in.
    let (w, h) = img.dimensions();
    let (c0, c1, r0, r1) = match only {
        None => (0, w as usize, 0, h as usize),
        Some(o) => {
            let (x0, y0) = (o.x.saturating_sub(origin.0).min(w), o.y.saturating_sub(origin.1).min(h));
            let (x1, y1) = ((o.x + o.w).saturating_sub(origin.0).min(w), (o.y + o.h).saturating_sub(origin.1).min(h));
            (x0 as usize, x1.max(x0) as usize, y0 as usize, y1.max(y0) as usize)
        }
    };
    add_noise_rows(img, origin, spec, |r, row| {
        if !(r0..r1).contains(&r) {
            return None;
        }
        let cols = row.get(c0 * 4..c1 * 4)?;
        let first = cols.chunks_exact(4).position(may_count)?;
        Some((c0 + first, c0 + cols.chunks_exact(4).rposition(may_count).unwrap_or(first) + 1))
    });
}

/// The noise of `spec` on each row's pixel span `span(row)` (start, end; None: none), AVX2
/// where the CPU has it, the scalar kernel for the rest.
fn add_noise_rows(
    img: &mut RgbaImage,
    origin: (u32, u32),
    spec: &FrameSpec,
    span: impl Fn(usize, &[u8]) -> Option<(usize, usize)>,
) {
    if spec.noise_sigma <= 0.0 {
        return;
    }
    let table = normal_table();
    let key = spec.noise_key();
    let sigma = spec.noise_sigma as f32;
    let w = img.width() as usize;
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    for (r, row) in img.chunks_exact_mut(w * 4).enumerate() {
        let Some((first, end)) = span(r, row) else { continue };
        let part = &mut row[first * 4..end * 4];
        let (x0, y) = (origin.0 + first as u32, origin.1 + r as u32);
        #[allow(unused_mut)]
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: AVX2 was detected.
            done = unsafe { noise_row_avx2(part, x0, y, key, sigma, table) };
        }
        noise_row_scalar(&mut part[done * 4..], x0 + done as u32, y, key, sigma, table);
    }
}

/// Round half to even in f32, like WGSL's round(): adding and subtracting 1.5·2²³ leaves the
/// nearest integer (ties to even) for |v| < 2²² (here |v| ≤ 3.5·σ); exact IEEE arithmetic,
/// and much faster than `round_ties_even` without SSE4.1.
const MAGIC: f32 = 12_582_912.0;

/// The noise of one row of pixels starting at column `x0` (the reference the AVX2 kernel is
/// tested against).
fn noise_row_scalar(row: &mut [u8], x0: u32, y: u32, key: u32, sigma: f32, table: &[f32; 4096]) {
    let round = |v: f32| ((v + MAGIC) - MAGIC) as i32;
    for (i, p) in row.chunks_exact_mut(4).enumerate() {
        let x = x0 + i as u32;
        let h1 = pcg(key ^ pcg(x ^ (y << 16)));
        let h2 = pcg(h1 ^ 0x9e37_79b9);
        let z = [table[(h1 & 4095) as usize], table[((h1 >> 12) & 4095) as usize], table[(h2 & 4095) as usize]];
        for c in 0..3 {
            p[c] = (p[c] as i32 + round(z[c] * sigma)).clamp(0, 255) as u8;
        }
    }
}

/// The scalar kernel's steps on 8 pixels at a time (u32 lanes: the same wrapping multiplies
/// and per-lane shifts of the hash, gathers from the table, the same f32 rounding), so the
/// bytes are the same; returns how many pixels it did (a multiple of 8).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn noise_row_avx2(row: &mut [u8], x0: u32, y: u32, key: u32, sigma: f32, table: &[f32; 4096]) -> usize {
    use std::arch::x86_64::*;
    let n = row.len() / 4 / 8 * 8;
    let pcg8 = |v: __m256i| {
        let state = _mm256_add_epi32(
            _mm256_mullo_epi32(v, _mm256_set1_epi32(747796405)),
            _mm256_set1_epi32(2891336453u32 as i32),
        );
        let shift = _mm256_add_epi32(_mm256_srli_epi32(state, 28), _mm256_set1_epi32(4));
        let word =
            _mm256_mullo_epi32(_mm256_xor_si256(_mm256_srlv_epi32(state, shift), state), _mm256_set1_epi32(277803737));
        _mm256_xor_si256(_mm256_srli_epi32(word, 22), word)
    };
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let (keyv, golden, mask) =
        (_mm256_set1_epi32(key as i32), _mm256_set1_epi32(0x9e37_79b9u32 as i32), _mm256_set1_epi32(4095));
    let (sig, magic) = (_mm256_set1_ps(sigma), _mm256_set1_ps(MAGIC));
    let (zero, max, byte) = (_mm256_setzero_si256(), _mm256_set1_epi32(255), _mm256_set1_epi32(0xFF));
    let yv = _mm256_set1_epi32((y << 16) as i32);
    let tp = table.as_ptr();
    for b in (0..n).step_by(8) {
        let xs = _mm256_add_epi32(_mm256_set1_epi32((x0 + b as u32) as i32), lanes);
        let h1 = pcg8(_mm256_xor_si256(keyv, pcg8(_mm256_xor_si256(xs, yv))));
        let h2 = pcg8(_mm256_xor_si256(h1, golden));
        let idx =
            [_mm256_and_si256(h1, mask), _mm256_and_si256(_mm256_srli_epi32(h1, 12), mask), _mm256_and_si256(h2, mask)];
        // SAFETY: b·4 + 32 ≤ n·4 ≤ row.len(); the indices are < 4096, the table's length.
        let ptr = unsafe { row.as_mut_ptr().add(b * 4) } as *mut __m256i;
        let px = unsafe { _mm256_loadu_si256(ptr) };
        let mut out = _mm256_andnot_si256(_mm256_set1_epi32(0x00FF_FFFF), px);
        for (c, ix) in idx.into_iter().enumerate() {
            let z = unsafe { _mm256_i32gather_ps::<4>(tp, ix) };
            let v = _mm256_sub_ps(_mm256_add_ps(_mm256_mul_ps(z, sig), magic), magic);
            let ch = _mm256_and_si256(_mm256_srlv_epi32(px, _mm256_set1_epi32(8 * c as i32)), byte);
            let sum = _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(ch, _mm256_cvttps_epi32(v)), zero), max);
            out = _mm256_or_si256(out, _mm256_sllv_epi32(sum, _mm256_set1_epi32(8 * c as i32)));
        }
        unsafe { _mm256_storeu_si256(ptr, out) };
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use smc_control::rng::Rng;

    /// The AVX2 noise kernel gives the scalar kernel's bytes: random rows (saturated channels
    /// included, so the clamp is exercised), widths, origins, keys and σ up to the 128 allowed.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_noise_equals_scalar_noise() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let table = normal_table();
        let mut rng = Rng::new(5, 5);
        for case in 0..400 {
            let n = 1 + (rng.next_u64() % 140) as usize;
            let row: Vec<u8> = (0..n * 4)
                .map(|_| match rng.next_u64() % 8 {
                    0 => 0,
                    1 => 255,
                    _ => (rng.next_u64() & 0xff) as u8,
                })
                .collect();
            let (x0, y) = ((rng.next_u64() % 8000) as u32, (rng.next_u64() % 8000) as u32);
            let key = rng.next_u64() as u32;
            let sigma = [0.5f32, 4.0, 8.0, 30.0, 128.0][case % 5];
            let mut a = row.clone();
            noise_row_scalar(&mut a, x0, y, key, sigma, table);
            let mut b = row.clone();
            // SAFETY: AVX2 was detected.
            let done = unsafe { noise_row_avx2(&mut b, x0, y, key, sigma, table) };
            noise_row_scalar(&mut b[done * 4..], x0 + done as u32, y, key, sigma, table);
            assert_eq!(a, b, "case {case}: n = {n}, x0 = {x0}, y = {y}, σ = {sigma}");
        }
    }

    /// Noise added only where it can count gives every pixel the redness weight the fully noisy
    /// image gives it (so the moments are the same): random windows whose pixels are grey, red,
    /// saturated or near the threshold, random σ, τ, origins and frames.
    #[test]
    fn noise_for_tracking_keeps_every_weight() {
        use crate::camera::Camera;
        let mut rng = Rng::new(9, 1);
        let arm = crate::kinematics::Arm { l1: 600.0, l2: 500.0, max_joint_speed: 1.0, singular_threshold: 0.05 };
        let cam = Camera::default();
        for case in 0..300 {
            let (w, h) = (1 + (rng.next_u64() % 120) as u32, 1 + (rng.next_u64() % 60) as u32);
            let tau = [0u8, 10, 28, 40, 60, 90][case % 6];
            let mut spec = FrameSpec::new(&arm, nalgebra::Vector2::new(0.5, 1.5), cam.projection(0.3));
            spec.noise_sigma = [0.5, 2.0, 4.0, 8.0, 30.0][case % 5];
            spec.seed = rng.next_u64();
            spec.frame = rng.next_u64() % 5000;
            let img = RgbaImage::from_fn(w, h, |_, _| {
                let g = (rng.next_u64() % 256) as u8;
                let red = (rng.next_u64() % 120) as u8;
                match rng.next_u64() % 4 {
                    0 => image::Rgba([g, g, g, 255]),
                    1 => image::Rgba([g.saturating_add(red), g, g.saturating_sub(3), 255]),
                    2 => image::Rgba([255, 255 - red, 0, 255]),
                    _ => image::Rgba([g, g.saturating_add(red), g, 255]),
                }
            });
            let origin = ((rng.next_u64() % 500) as u32, (rng.next_u64() % 400) as u32);
            let (mut full, mut part) = (img.clone(), img);
            add_noise(&mut full, origin, &spec);
            add_noise_for_tracking(&mut part, origin, &spec, tau, noise_bound(spec.noise_sigma), None);
            for (i, (a, b)) in full.pixels().zip(part.pixels()).enumerate() {
                // The tracker's weight (tracker::weight; render does not import the tracker).
                let weight = |p: &[u8; 4]| (p[0] as i32 - p[1].max(p[2]) as i32 - tau as i32).max(0);
                let (wa, wb) = (weight(&a.0), weight(&b.0));
                assert_eq!(wa, wb, "case {case}: pixel {i}, σ = {}, τ = {tau}", spec.noise_sigma);
            }
        }
        assert_eq!(noise_bound(4.0), 15); // round(3.67·4): the table reaches 3.67σ
        assert_eq!(noise_bound(0.0), 0);
    }

    /// Told where the only pixels that may count are (red only inside a rectangle), it gives the
    /// very bytes of looking everywhere; a rectangle cut by the window or outside it too.
    #[test]
    fn noise_looked_for_only_where_pixels_may_count_is_the_same() {
        let (arm, cam) = (crate::kinematics::Arm::default(), crate::camera::Camera::default());
        let mut rng = crate::rng::Rng::new(5, 2);
        for case in 0..60 {
            let (w, h) = (100, 100);
            let mut spec = FrameSpec::new(&arm, nalgebra::Vector2::new(0.5, 1.5), cam.projection(0.3));
            spec.noise_sigma = 4.0;
            spec.seed = rng.next_u64();
            let origin = (200 + (rng.next_u64() % 50) as u32, 150 + (rng.next_u64() % 50) as u32);
            let red = Rect {
                x: origin.0 + (rng.next_u64() % 120) as u32 - 10,
                y: origin.1 + (rng.next_u64() % 120) as u32 - 10,
                w: 1 + (rng.next_u64() % 40) as u32,
                h: 1 + (rng.next_u64() % 40) as u32,
            };
            let img = RgbaImage::from_fn(w, h, |i, j| {
                let g = (rng.next_u64() % 256) as u8;
                let at = Rect { x: origin.0 + i, y: origin.1 + j, w: 1, h: 1 };
                match red.contains(&at) {
                    true => image::Rgba([g.saturating_add((rng.next_u64() % 200) as u8), g, g, 255]),
                    false => image::Rgba([g, g, g, 255]),
                }
            });
            let (mut all, mut only) = (img.clone(), img);
            let b = noise_bound(spec.noise_sigma);
            add_noise_for_tracking(&mut all, origin, &spec, 40, b, None);
            add_noise_for_tracking(&mut only, origin, &spec, 40, b, Some(red));
            assert!(all == only, "case {case}: {red:?} from {origin:?}");
        }
    }
}
