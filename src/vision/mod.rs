//! The pictures: what the camera sees and where the disc is in it — the scene's shapes and
//! noise ([`scene`]), the GPU ([`gpu`]), the renderer ([`render`]), the tracker ([`tracker`])
//! and the pixel rectangle they share ([`rect`]). The only layer that knows wgpu; it knows
//! nothing of scenarios, runs or files.

pub mod gpu;
pub mod rect;
pub mod render;
pub mod scene;
pub mod tracker;
