//! A batch's plane points through a lens (`fs_plane` and `fs_arm_lens_planes` in
//! `shaders/scene.wgsl`): per slot, a layer holding the workspace-plane point of each frame
//! pixel of a region around its window — the very f32 bits `lens_unproject` gives — so that the
//! window's arm pass reads them rather than undistorting every pixel every frame. A layer is a
//! slot's window grown by a margin on each side; it is computed again when the slot's camera
//! changes or its window leaves the region.

use super::pipelines::{PLANE_FORMAT, PlanePipelines};
use super::{BackgroundKey, begin_pass, texture_layers};
use crate::Error;
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;
use crate::vision::scene::FrameSpec;

/// The plane points' layers: a view of each to render into, the bind group of all of them for
/// the lens passes that read them, and per slot what its layer holds.
pub(super) struct Planes {
    _texture: wgpu::Texture,
    views: Vec<wgpu::TextureView>,
    group: wgpu::BindGroup,
    /// Per slot: the camera and the region of frame pixels its layer holds the plane points of
    /// (its texel (0, 0) the region's corner).
    held: Vec<Option<(BackgroundKey, Rect)>>,
    size: (u32, u32),
    /// Their pass (`fs_plane`).
    pipeline: wgpu::RenderPipeline,
}

/// A slot's camera for the plane pass: the batch's uniforms, bound at a dynamic offset.
pub(super) struct Camera<'a> {
    pub(super) uniforms: &'a wgpu::Buffer,
    pub(super) group: &'a wgpu::BindGroup,
    pub(super) offset: u64,
}

impl Planes {
    /// `slots` layers of `size` (width, height) px, for the device's plane pipelines.
    pub(super) fn new(device: &wgpu::Device, pipes: &PlanePipelines, size: (u32, u32), slots: usize) -> Self {
        let usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING;
        let (texture, views) = texture_layers(device, "batch plane points", size, slots, PLANE_FORMAT, usage);
        let all = texture.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("batch plane points"),
            layout: &pipes.layout,
            entries: &[wgpu::BindGroupEntry { binding: 2, resource: wgpu::BindingResource::TextureView(&all) }],
        });
        Planes { _texture: texture, views, group, held: vec![None; slots], size, pipeline: pipes.plane.clone() }
    }

    /// The layers, for the lens passes that read them (group 1).
    pub(super) fn group(&self) -> &wgpu::BindGroup {
        &self.group
    }

    /// The region of frame pixels whose plane points `slot`'s layer holds for `spec`'s camera,
    /// holding `need` — encoded into `enc` first (before the passes that read it) when the
    /// layer does not hold them yet: `need` grown by `margin` on each side within the `frame`.
    /// None where that does not fit a layer.
    pub(super) fn encode(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        camera: Camera<'_>,
        (slot, spec): (usize, &FrameSpec),
        need: Rect,
        (margin, frame): (u32, (u32, u32)),
    ) -> Result<Option<Rect>, Error> {
        let key = spec.background_key();
        if let Some((k, r)) = self.held[slot]
            && k == key
            && r.contains(&need)
        {
            return Ok(Some(r));
        }
        let region = need.grown_within(margin, frame.0, frame.1);
        if region.w > self.size.0 || region.h > self.size.1 {
            return Ok(None);
        }
        // The layer's pixel (i, j) is the region's: the frame's (i, j) + its corner.
        let u = spec.uniforms(self.size, (region.x as i32, region.y as i32))?;
        gpu.queue.write_buffer(camera.uniforms, camera.offset, bytemuck::bytes_of(&u));
        let held = Rect { x: 0, y: 0, w: region.w, h: region.h };
        let mut p = begin_pass(enc, &self.views[slot], wgpu::LoadOp::Load, held, camera.group, true);
        p.set_pipeline(&self.pipeline);
        p.set_bind_group(0, camera.group, &[camera.offset as u32]);
        p.draw(0..3, 0..1);
        drop(p);
        self.held[slot] = Some((key, region));
        Ok(Some(region))
    }
}
