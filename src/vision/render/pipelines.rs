//! The scene shader's pipelines (`shaders/scene.wgsl`): the shapes through the affine camera
//! and through a lens, the arm through a lens, the noise pass, and their bind-group layouts.

use crate::vision::scene::Shape;

use super::{FORMAT, batch};

/// The scene's two pipelines and their bind-group layouts. `dynamic`: the camera uniforms are
/// bound at a dynamic offset (one buffer of many cameras, for a batch of windows). Made once
/// per device for each ([`Pipelines::of`]); a clone shares the pipeline objects.
#[derive(Clone)]
pub(super) struct Pipelines {
    /// The shapes through the affine camera (made with the shader's `LENS` off).
    pub(super) shape: wgpu::RenderPipeline,
    /// The shapes through a lens (the background's strips).
    pub(super) shape_lens: wgpu::RenderPipeline,
    /// The arm through a lens: one pass over its pixels (`vs_fullscreen`/`fs_arm_lens`), with
    /// all five shapes, and with two ([`super::lens_pass_shapes`]).
    pub(super) arm_lens: wgpu::RenderPipeline,
    pub(super) arm_lens_two: wgpu::RenderPipeline,
    pub(super) noise: wgpu::RenderPipeline,
    /// A batch's: every window's shapes in one draw, pre-clipped (`vs_clipped`/`fs_clipped`);
    /// built only with `dynamic`.
    pub(super) clipped: Option<wgpu::RenderPipeline>,
    /// A batch's plane points through a lens ([`PlanePipelines`]); only with `dynamic`, where
    /// the adapter can render to their format.
    pub(super) planes: Option<PlanePipelines>,
    pub(super) layout: wgpu::BindGroupLayout,
    pub(super) texture_layout: wgpu::BindGroupLayout,
}

/// A batch's plane points (each frame pixel's point on the workspace plane through the lens,
/// [`PLANE_FORMAT`], a layer per slot): their pass (`fs_plane`), and the arm's lens passes that
/// read them (`fs_arm_lens_planes`) with all five shapes and with two, in a layout whose
/// group 1 is the layers (`layout`).
#[derive(Clone)]
pub(super) struct PlanePipelines {
    pub(super) plane: wgpu::RenderPipeline,
    pub(super) arm_lens: wgpu::RenderPipeline,
    pub(super) arm_lens_two: wgpu::RenderPipeline,
    pub(super) layout: wgpu::BindGroupLayout,
}

/// A plane point's texel: (x, y) mm in f32, the very bits `lens_unproject` computed.
pub(super) const PLANE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rg32Float;

/// The device's pipelines for frames and for batches, each made when first asked for.
struct ForFrames(Pipelines);
struct ForBatches(Pipelines);

impl Pipelines {
    /// The device's pipelines (`dynamic`: a batch's), made at the first call for the device —
    /// so that a CPU driver, which compiles a pipeline's shaders at its first draws, compiles
    /// them once per device rather than once per renderer and batch.
    pub(super) fn of(gpu: &crate::vision::gpu::Gpu, dynamic: bool) -> Self {
        match dynamic {
            true => gpu.shared(|| ForBatches(Pipelines::new(&gpu.device, true, planes_renderable(gpu)))).0.clone(),
            false => gpu.shared(|| ForFrames(Pipelines::new(&gpu.device, false, false))).0.clone(),
        }
    }

    /// `planes`: with the plane points' pipelines (a batch's, where the adapter can render to
    /// their format).
    fn new(device: &wgpu::Device, dynamic: bool, planes: bool) -> Self {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/scene.wgsl").into()),
        });
        let (layout, texture_layout) = bind_group_layouts(device, dynamic);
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
        let blend = Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING);
        let shapes = [Some(instance_layout)];
        let stage = |label, layout, vs, fs, buffers, blend, lens| Stage {
            label,
            layout,
            vs,
            fs,
            buffers,
            blend,
            lens,
            shapes: 5,
            format: FORMAT,
        };
        let shape_pipeline =
            stage("shapes", &pipeline_layout, "vs_shape", "fs_shape", &shapes, blend, false).pipeline(device, &shader);
        let shape_lens = stage("shapes through a lens", &pipeline_layout, "vs_shape", "fs_shape", &shapes, blend, true)
            .pipeline(device, &shader);
        let noise_pipeline =
            stage("noise", &noise_layout, "vs_fullscreen", "fs_noise", &[], None, false).pipeline(device, &shader);
        let arm = stage("arm through a lens", &pipeline_layout, "vs_fullscreen", "fs_arm_lens", &[], blend, true);
        let arm_lens = arm.pipeline(device, &shader);
        let arm_lens_two = Stage { shapes: 2, ..arm }.pipeline(device, &shader);
        let clipped = dynamic.then(|| {
            let buffers = [Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<batch::ClippedShape>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &batch::CLIPPED_ATTRIBUTES,
            })];
            let (label, layout, vs, fs, lens) = ("clipped shapes", &empty, "vs_clipped", "fs_clipped", false);
            Stage { label, layout, vs, fs, buffers: &buffers, blend, lens, shapes: 5, format: FORMAT }
                .pipeline(device, &shader)
        });
        let planes = (dynamic && planes).then(|| {
            let planes_layout = plane_layout(device);
            let with_planes = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("arm over plane points"),
                bind_group_layouts: &[Some(&layout), Some(&planes_layout)],
                immediate_size: 0,
            });
            let plane = Stage {
                format: PLANE_FORMAT,
                ..stage("plane points", &pipeline_layout, "vs_fullscreen", "fs_plane", &[], None, true)
            };
            let arm = Stage {
                label: "arm over plane points",
                layout: &with_planes,
                vs: "vs_fullscreen",
                fs: "fs_arm_lens_planes",
                buffers: &[],
                blend,
                lens: true,
                shapes: 5,
                format: FORMAT,
            };
            PlanePipelines {
                plane: plane.pipeline(device, &shader),
                arm_lens: arm.pipeline(device, &shader),
                arm_lens_two: Stage { shapes: 2, ..arm }.pipeline(device, &shader),
                layout: planes_layout,
            }
        });
        Pipelines {
            shape: shape_pipeline,
            shape_lens,
            arm_lens,
            arm_lens_two,
            noise: noise_pipeline,
            clipped,
            planes,
            layout,
            texture_layout,
        }
    }
}

/// The camera uniforms' layout (at a dynamic offset with `dynamic`) and the noise pass's (the
/// clean frame and its noise parameters).
fn bind_group_layouts(device: &wgpu::Device, dynamic: bool) -> (wgpu::BindGroupLayout, wgpu::BindGroupLayout) {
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
    (layout, texture_layout)
}

/// Whether the adapter can render to [`PLANE_FORMAT`] (WebGPU guarantees it; OpenGL ES only
/// with float colour buffers).
fn planes_renderable(gpu: &crate::vision::gpu::Gpu) -> bool {
    gpu.adapter
        .get_texture_format_features(PLANE_FORMAT)
        .allowed_usages
        .contains(wgpu::TextureUsages::RENDER_ATTACHMENT)
}

/// The plane points' layout (`planes` in the shader: group 1, binding 2, a layer per slot).
fn plane_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("plane points"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 2,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Texture {
                sample_type: wgpu::TextureSampleType::Float { filterable: false },
                view_dimension: wgpu::TextureViewDimension::D2Array,
                multisampled: false,
            },
            count: None,
        }],
    })
}

/// What the scene's pipelines differ in: their entry points, vertex input, layout, blending,
/// whether they may draw through a lens (the shader's `LENS`) and the arm's shapes in a lens
/// pass (`ARM_SHAPES`), and the target's format.
#[derive(Clone, Copy)]
struct Stage<'a> {
    label: &'a str,
    layout: &'a wgpu::PipelineLayout,
    vs: &'a str,
    fs: &'a str,
    buffers: &'a [Option<wgpu::VertexBufferLayout<'a>>],
    blend: Option<wgpu::BlendState>,
    lens: bool,
    shapes: u32,
    format: wgpu::TextureFormat,
}

impl Stage<'_> {
    fn pipeline(&self, device: &wgpu::Device, shader: &wgpu::ShaderModule) -> wgpu::RenderPipeline {
        let shapes = [("ARM_SHAPES", self.shapes as f64)];
        let constants: &[(&str, f64)] = match (self.lens, self.shapes) {
            (false, _) => &[("LENS", 0.0)],
            (true, 5) => &[],
            (true, _) => &shapes,
        };
        let options = || wgpu::PipelineCompilationOptions { constants, ..Default::default() };
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(self.label),
            layout: Some(self.layout),
            vertex: wgpu::VertexState {
                module: shader,
                entry_point: Some(self.vs),
                compilation_options: options(),
                buffers: self.buffers,
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: shader,
                entry_point: Some(self.fs),
                compilation_options: options(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: self.format,
                    blend: self.blend,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        })
    }
}
