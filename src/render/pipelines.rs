//! The scene shader's pipelines (`shaders/scene.wgsl`): the shapes through the affine camera
//! and through a lens, the arm through a lens, the noise pass, and their bind-group layouts.

use crate::scene::Shape;

use super::{FORMAT, batch};

/// The scene's two pipelines and their bind-group layouts. `dynamic`: the camera uniforms are
/// bound at a dynamic offset (one buffer of many cameras, for a batch of windows).
pub(super) struct Pipelines {
    /// The shapes through the affine camera (made with the shader's `LENS` off).
    pub(super) shape: wgpu::RenderPipeline,
    /// The shapes through a lens (the background's strips).
    pub(super) shape_lens: wgpu::RenderPipeline,
    /// The arm through a lens: one pass over its pixels (`vs_fullscreen`/`fs_arm_lens`).
    pub(super) arm_lens: wgpu::RenderPipeline,
    pub(super) noise: wgpu::RenderPipeline,
    /// A batch's: every window's shapes in one draw, pre-clipped (`vs_clipped`/`fs_clipped`);
    /// built only with `dynamic`.
    pub(super) clipped: Option<wgpu::RenderPipeline>,
    pub(super) layout: wgpu::BindGroupLayout,
    pub(super) texture_layout: wgpu::BindGroupLayout,
}

impl Pipelines {
    pub(super) fn new(device: &wgpu::Device, dynamic: bool) -> Self {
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
        // The pipelines differ in their entry points, vertex input, layout, blending and whether
        // they may draw through a lens (the shader's `LENS`).
        let pipeline_for = |label, layout, vs, fs, buffers: &[Option<wgpu::VertexBufferLayout>], blend, lens: bool| {
            let constants: &[(&str, f64)] = if lens { &[] } else { &[("LENS", 0.0)] };
            let options = || wgpu::PipelineCompilationOptions { constants, ..Default::default() };
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(vs),
                    compilation_options: options(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(fs),
                    compilation_options: options(),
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
        let pipeline = |label, layout, vs, fs, buffers: &[Option<wgpu::VertexBufferLayout>], blend| {
            pipeline_for(label, layout, vs, fs, buffers, blend, false)
        };
        let shape_pipeline = pipeline(
            "shapes",
            &pipeline_layout,
            "vs_shape",
            "fs_shape",
            &[Some(instance_layout.clone())],
            Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
        );
        let shape_lens = pipeline_for(
            "shapes through a lens",
            &pipeline_layout,
            "vs_shape",
            "fs_shape",
            &[Some(instance_layout)],
            Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
            true,
        );
        let noise_pipeline = pipeline("noise", &noise_layout, "vs_fullscreen", "fs_noise", &[], None);
        let arm_lens = pipeline_for(
            "arm through a lens",
            &pipeline_layout,
            "vs_fullscreen",
            "fs_arm_lens",
            &[],
            Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
            true,
        );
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
        Pipelines {
            shape: shape_pipeline,
            shape_lens,
            arm_lens,
            noise: noise_pipeline,
            clipped,
            layout,
            texture_layout,
        }
    }
}
