//! A batch's background layers: per slot, a layer of an array texture holding the scene's
//! background (the plate and what stands on it) for the slot's camera — only the rectangle its
//! windows need, grown by a margin so that a moving window stays inside it a while, drawn
//! again when the slot's camera changes or a window leaves it. The windows' passes copy from
//! these layers under each window ([`Backgrounds::layer`]).

use super::planes::Camera;
use super::{BackgroundKey, MAX_SHAPES, Pipelines, background_pass, begin_pass, texture_layers};
use crate::Error;
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;
use crate::vision::scene::{FrameSpec, Shape};

/// Pixels a slot's background is rendered beyond the window that needs it, on each side.
pub(super) const BACKGROUND_MARGIN: u32 = 64;

/// The layers, what each holds, and what their redraws need.
pub(super) struct Backgrounds {
    texture: wgpu::Texture,
    views: Vec<wgpu::TextureView>,
    /// Per slot: the camera its layer was rendered for, and the rectangle rendered (the rest
    /// of the layer is not kept: only what windows need is drawn).
    held: Vec<Option<(BackgroundKey, Rect)>>,
    /// The shapes of the backgrounds a submission draws, one after another (grown as needed).
    shapes: wgpu::Buffer,
    /// A frame of the plate's flat grey (cleared at the first background drawn): copied under
    /// a background before its shapes are drawn, where clearing the layer would clear all of
    /// it.
    plate: wgpu::Texture,
    plate_view: wgpu::TextureView,
    plate_ready: bool,
    frame: (u32, u32),
}

/// A background's draw, encoded after its shapes are written.
struct Draw {
    slot: usize,
    rect: Rect,
    lens: bool,
    camera: u64,
    first: usize,
    count: usize,
    vertices: u32,
}

const SHAPE: usize = std::mem::size_of::<Shape>();

fn shapes_buffer(device: &wgpu::Device, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("batch background shapes"),
        size: bytes,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

impl Backgrounds {
    /// `slots` layers of a `frame` (width, height) px.
    pub(super) fn new(device: &wgpu::Device, frame: (u32, u32), slots: usize) -> Self {
        let usage = wgpu::TextureUsages::RENDER_ATTACHMENT
            | wgpu::TextureUsages::COPY_SRC
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::TEXTURE_BINDING;
        let (texture, views) = texture_layers(device, "batch backgrounds", frame, slots, super::FORMAT, usage);
        let plate = super::frame_texture(device, "batch plate", frame.0, frame.1);
        let plate_view = plate.create_view(&wgpu::TextureViewDescriptor::default());
        let shapes = shapes_buffer(device, (MAX_SHAPES * SHAPE) as u64);
        Backgrounds { texture, views, held: vec![None; slots], shapes, plate, plate_view, plate_ready: false, frame }
    }

    /// Number of layers (the batch's slots).
    pub(super) fn slots(&self) -> usize {
        self.held.len()
    }

    /// `slot`'s layer at `rect`, as a copy source.
    pub(super) fn layer(&self, slot: usize, rect: Rect) -> wgpu::TexelCopyTextureInfo<'_> {
        wgpu::TexelCopyTextureInfo {
            texture: &self.texture,
            mip_level: 0,
            origin: wgpu::Origin3d { x: rect.x, y: rect.y, z: slot as u32 },
            aspect: wgpu::TextureAspect::All,
        }
    }

    /// Whether `slot`'s layer holds the background of camera `key` over `rect`.
    pub(super) fn holds(&self, slot: usize, key: BackgroundKey, rect: Rect) -> bool {
        self.held[slot].is_some_and(|(k, r)| k == key && r.contains(&rect))
    }

    /// `slot`'s layer made a copy of `from`, a whole frame's background of camera `key`.
    pub(super) fn copy_whole(
        &mut self,
        enc: &mut wgpu::CommandEncoder,
        from: &wgpu::Texture,
        slot: usize,
        key: BackgroundKey,
    ) {
        let full = Rect { x: 0, y: 0, w: self.frame.0, h: self.frame.1 };
        let src = wgpu::TexelCopyTextureInfo {
            texture: from,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        };
        enc.copy_texture_to_texture(src, self.layer(slot, full), extent(full));
        self.held[slot] = Some((key, full));
    }

    /// The backgrounds the windows need into their slots' layers, where a layer does not hold
    /// its window's yet, encoded into `enc` (before the windows that copy from them): each
    /// with its shapes at its own place in one buffer and its camera at `camera(slot)` of the
    /// batch's uniforms (the writes before a submission land before its commands). `needs`:
    /// per window its slot, its frame and what it wants rendered (None: nothing).
    pub(super) fn encode<'a>(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        pipelines: &Pipelines,
        camera: impl Fn(usize) -> Camera<'a>,
        needs: impl Iterator<Item = (usize, &'a FrameSpec, Option<Rect>)>,
    ) -> Result<(), Error> {
        let (fw, fh) = self.frame;
        let mut shapes: Vec<Shape> = Vec::new();
        let mut draws = Vec::new();
        let mut group = None;
        for (slot, spec, part) in needs {
            let key = spec.background_key();
            // The background the job needs: its window's; when only the disc can weigh, only
            // under the disc's part (its edge pixels blend with it), since elsewhere the
            // plate's flat grey weighs nothing either — so a whole-frame acquisition under a
            // new camera (an episode's reset, a ψ step) draws no more of it.
            let Some(need) = part else { continue };
            let have = self.held[slot].filter(|(k, _)| *k == key).map(|(_, r)| r);
            if have.is_some_and(|r| r.contains(&need)) {
                continue;
            }
            // Only the part windows need, grown so that a moving window stays inside it a
            // while (with what was there, for the same camera): a scissored render's pixels
            // are the full render's, and through a lens a whole frame's background costs as
            // much as many frames.
            let want = need.grown_within(BACKGROUND_MARGIN, fw, fh);
            let rect = have.map_or(want, |r| r.union(&want));
            let mut bg = spec.background_shapes(fw, fh)?;
            bg.truncate(MAX_SHAPES);
            let cam = camera(slot);
            gpu.queue.write_buffer(cam.uniforms, cam.offset, bytemuck::bytes_of(&spec.uniforms(self.frame, (0, 0))?));
            group = Some(cam.group);
            let (lens, vertices) = (spec.projection.pinhole.is_some(), super::background_vertices(spec));
            draws.push(Draw { slot, rect, lens, camera: cam.offset, first: shapes.len(), count: bg.len(), vertices });
            shapes.extend(bg);
            self.held[slot] = Some((key, rect));
        }
        let Some(group) = group else { return Ok(()) };
        let bytes = (shapes.len() * SHAPE) as u64;
        if bytes > self.shapes.size() {
            self.shapes = shapes_buffer(&gpu.device, bytes.next_power_of_two());
        }
        gpu.queue.write_buffer(&self.shapes, 0, bytemuck::cast_slice(&shapes));
        if !self.plate_ready {
            let full = Rect { x: 0, y: 0, w: fw, h: fh };
            drop(background_pass(enc, &self.plate_view, full, group, Some(0)));
            self.plate_ready = true;
        }
        for d in draws {
            // The plate under the rectangle (the pass's clear would clear the whole layer).
            let from = wgpu::TexelCopyTextureInfo {
                texture: &self.plate,
                mip_level: 0,
                origin: wgpu::Origin3d { x: d.rect.x, y: d.rect.y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            };
            enc.copy_texture_to_texture(from, self.layer(d.slot, d.rect), extent(d.rect));
            let mut p = begin_pass(enc, &self.views[d.slot], wgpu::LoadOp::Load, d.rect, group, true);
            p.set_bind_group(0, group, &[d.camera as u32]);
            p.set_pipeline(if d.lens { &pipelines.shape_lens } else { &pipelines.shape });
            let at = (d.first * SHAPE) as u64;
            p.set_vertex_buffer(0, self.shapes.slice(at..at + (d.count * SHAPE) as u64));
            p.draw(0..d.vertices, 0..d.count as u32);
        }
        Ok(())
    }
}

/// A rectangle's size as a copy extent.
pub(super) fn extent(r: Rect) -> wgpu::Extent3d {
    wgpu::Extent3d { width: r.w, height: r.h, depth_or_array_layers: 1 }
}
