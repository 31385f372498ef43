//! The GPU path of the tracker: a compute shader (`shaders/moments.wgsl`) over the rendered
//! frame texture at the window's offset, reading back only per-tile sums (a few hundred bytes).
//! The CPU combines them into exactly the integers of [`moments_cpu`](super::moments_cpu).

use bytemuck::{Pod, Zeroable};

use super::Moments;
use crate::Error;
use crate::vision::gpu::Gpu;
use crate::vision::rect::Rect;

const TILE: u32 = 16;
/// Words per tile: m00, Σw·x, Σw·y, border weight.
const WORDS: u32 = 4;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    rect: [u32; 4],
    tiles: [u32; 4],
}

/// Compute pipeline and buffers for any window of one texture.
pub struct GpuMoments {
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    params: wgpu::Buffer,
    out: wgpu::Buffer,
    readback: wgpu::Buffer,
    max_tiles: u32,
    scratch: Vec<u8>,
}

impl GpuMoments {
    /// A moments pass over `texture` (RGBA8 with TEXTURE_BINDING); windows may be as large as
    /// the texture.
    pub fn new(gpu: &Gpu, texture: &wgpu::Texture) -> Result<Self, Error> {
        let device = &gpu.device;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("moments.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/moments.wgsl").into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("moments"),
            layout: None,
            module: &shader,
            entry_point: Some("moments"),
            compilation_options: Default::default(),
            cache: None,
        });
        let max_tiles = texture.width().div_ceil(TILE) * texture.height().div_ceil(TILE);
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moments params"),
            size: std::mem::size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let size = max_tiles as u64 * WORDS as u64 * 4;
        let out = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moments out"),
            size,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moments readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("moments"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&view) },
                wgpu::BindGroupEntry { binding: 2, resource: out.as_entire_binding() },
            ],
        });
        Ok(GpuMoments { pipeline, bind_group, params, out, readback, max_tiles, scratch: Vec::new() })
    }

    /// Moments of `rect` of the texture (after the render that filled it was submitted).
    pub fn moments(&mut self, gpu: &Gpu, rect: Rect, tau: u8) -> Result<Moments, Error> {
        let (tx, ty) = (rect.w.div_ceil(TILE), rect.h.div_ceil(TILE));
        if tx * ty > self.max_tiles || rect.w == 0 || rect.h == 0 {
            return Err(Error::input(format!("window {}×{} does not fit the frame texture", rect.w, rect.h)));
        }
        let p = Params { rect: [rect.x, rect.y, rect.w, rect.h], tiles: [tx, ty, tau as u32, 0] };
        gpu.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&p));
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("moments") });
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("moments"), timestamp_writes: None });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.dispatch_workgroups(tx, ty, 1);
        }
        let bytes = (tx * ty * WORDS * 4) as u64;
        enc.copy_buffer_to_buffer(&self.out, 0, &self.readback, 0, bytes);
        gpu.queue.submit([enc.finish()]);
        gpu.read_buffer(&self.readback, bytes, &mut self.scratch)?;
        let words: &[u32] = bytemuck::cast_slice(&self.scratch);
        Ok(combine(words, tx, rect))
    }
}

/// Shift each tile's local sums by its offset and add them up (exact, u64).
fn combine(words: &[u32], tiles_x: u32, rect: Rect) -> Moments {
    let (mut m00, mut lx1, mut ly1, mut border) = (0u64, 0u64, 0u64, 0u64);
    for (t, s) in words.chunks_exact(WORDS as usize).enumerate() {
        let t = t as u32;
        let ox = ((t % tiles_x) * TILE) as u64;
        let oy = ((t / tiles_x) * TILE) as u64;
        let [a, sx, sy, b] = [s[0], s[1], s[2], s[3]].map(u64::from);
        m00 += a;
        lx1 += sx + 2 * ox * a;
        ly1 += sy + 2 * oy * a;
        border += b;
    }
    Moments { m00, m10: lx1 + 2 * rect.x as u64 * m00, m01: ly1 + 2 * rect.y as u64 * m00, border }
}
