// Image moments of the redness weight over a window of the frame texture, owned by
// `src/tracker/gpu.rs`.
//
// One 16×16 workgroup per tile of the window. Each tile sums, in exact u32 arithmetic and in
// tile-local doubled coordinates (x = 2·lx + 1 ∈ [1, 31]), the four values
// (m00, Σw·x, Σw·y, border weight); the CPU shifts each tile by its offset and adds them in
// u64, which gives exactly the integers of the CPU path.
// Bounds per tile: m00 ≤ 256·255 and Σw·x ≤ 256·255·31 < 2^32.

struct Params {
    rect: vec4<u32>,      // window x, y, w, h (full-frame px)
    tiles: vec4<u32>,     // tiles across, tiles down, threshold tau, unused
};

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var frame: texture_2d<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<u32>;

var<workgroup> sums: array<atomic<u32>, 4>;

@compute @workgroup_size(16, 16, 1)
fn moments(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    if (li < 4u) {
        atomicStore(&sums[li], 0u);
    }
    workgroupBarrier();
    let local = wid.xy * 16u + lid.xy; // window-local pixel
    let r = params.rect;
    if (local.x < r.z && local.y < r.w) {
        let c = textureLoad(frame, vec2<i32>(r.xy + local), 0);
        // Back to the stored 8-bit values exactly.
        let red = i32(round(c.r * 255.0));
        let other = i32(round(max(c.g, c.b) * 255.0));
        let w = u32(max(red - other - i32(params.tiles.z), 0));
        if (w > 0u) {
            let x = 2u * lid.x + 1u;
            let y = 2u * lid.y + 1u;
            atomicAdd(&sums[0], w);
            atomicAdd(&sums[1], w * x);
            atomicAdd(&sums[2], w * y);
            if (local.x == 0u || local.y == 0u || local.x + 1u == r.z || local.y + 1u == r.w) {
                atomicAdd(&sums[3], w);
            }
        }
    }
    workgroupBarrier();
    if (li < 4u) {
        out[(wid.y * params.tiles.x + wid.x) * 4u + li] = atomicLoad(&sums[li]);
    }
}
