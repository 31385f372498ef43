// The robot scene seen by the camera, owned by `src/render/` (`mod.rs`: one frame; `batch.rs`: many windows in one atlas).
//
// Pass 1 (`vs_shape`/`fs_shape`): every shape is a capsule in the workspace plane (segment a→b,
// radius r; a circle has a = b), drawn as one instanced quad that just covers it, in painter's
// order, blended over the plate colour that the pass cleared to. The fragment maps its pixel
// centre p back to the plane, x = K_p^{-1} (p - y0) (pixel (i, j) has centre (i + 1/2, j + 1/2),
// the convention of the whole project), and turns the signed distance d (mm) into pixels along
// its gradient, d_px = d / |K_p^{-T} n|, through a one-pixel linear ramp: sub-pixel accurate,
// anti-aliased edges, and the disc's coverage is point-symmetric about its centre, so its
// weighted centroid is K_p x_disc + y0. Every colour but the disc's is neutral grey (R = G = B),
// so the disc's redness R - max(G, B) is coverage x (disc redness) whatever lies under its edge.
//
// Through a perspective camera (`pinhole()`) the background's shapes are drawn the same way on
// strips of quads along them grown by the lens's bow (`strip_node`), each pixel mapped back to
// the plane exactly (`lens_unproject`),
// and the arm in one pass over its pixels (`fs_arm_lens`): each pixel undistorted once, the five
// shapes composited in f32.
//
// Pass 2 (`vs_fullscreen`/`fs_noise`, only when sigma > 0): adds Gaussian sensor noise per pixel
// and channel, from a hash of (seed, frame, pixel) so it is reproducible and independent
// between pixels and frames (deviates from a table of normal quantiles, see `normal`).

struct Camera {
    kp: vec4<f32>,        // K_p row-major (k00, k01, k10, k11), px/mm
    inv_kp: vec4<f32>,    // K_p^{-1} row-major
    y0_size: vec4<f32>,   // y0 (px) in xy, the render target's width and height in zw
    misc: vec4<f32>,      // quad margin (mm), noise sigma (grey levels), pixel offset (x, y)
    noise: vec4<u32>,     // hash of (seed, frame), pinhole (1) or affine (0), unused x2
    // The perspective camera (`camera::Pinhole`), when noise.y = 1: world → camera rotation
    // rows (r0, r1, r2), t (X_c = R X_w + t) in lens_t.xyz, the optical centre in world mm in
    // lens_c.xyz, (f_x, f_y, c_x, c_y) px in our pixel convention, (k1, k2, p1, p2), (k3, ...).
    lens_r0: vec4<f32>,
    lens_r1: vec4<f32>,
    lens_r2: vec4<f32>,
    lens_t: vec4<f32>,
    lens_c: vec4<f32>,
    lens_f: vec4<f32>,
    lens_k: vec4<f32>,
    lens_k3: vec4<f32>,
    // Through a lens, the arm's five shapes for `fs_arm_lens`, four vec4 each: (a, b), (radius,
    // unused x3), colour, the pixel → plane Jacobian at its middle (row-major).
    arm: array<vec4<f32>, 20>,
    // A batch's plane points for this pass (`fs_arm_lens_planes`): the slot's layer of
    // `planes` in x, the frame pixel its texel (0, 0) holds in (y, z), unused w.
    plane: vec4<u32>,
};

@group(0) @binding(0) var<uniform> cam: Camera;
@group(1) @binding(0) var clean: texture_2d<f32>;

struct ShapeIn {
    @location(0) a: vec2<f32>,
    @location(1) b: vec2<f32>,
    @location(2) radius: vec2<f32>, // radius (mm); through a lens the quad's bow (px, < 0: whole)
    @location(3) colour: vec4<f32>,
};

struct ShapeOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) @interpolate(flat) a: vec2<f32>,
    @location(1) @interpolate(flat) b: vec2<f32>,
    @location(2) @interpolate(flat) radius: f32,
    @location(3) @interpolate(flat) colour: vec4<f32>,
    // Pinhole: the pixel → plane Jacobian at the shape's middle, row-major (its ramp's scale).
    @location(4) @interpolate(flat) inv: vec4<f32>,
};

fn kp() -> mat2x2<f32> {
    // mat2x2 is column-major: columns (k00, k10) and (k01, k11).
    return mat2x2<f32>(vec2<f32>(cam.kp.x, cam.kp.z), vec2<f32>(cam.kp.y, cam.kp.w));
}

fn inv_kp() -> mat2x2<f32> {
    return mat2x2<f32>(vec2<f32>(cam.inv_kp.x, cam.inv_kp.z), vec2<f32>(cam.inv_kp.y, cam.inv_kp.w));
}

// Whether this pipeline may draw through a lens: the affine camera's pipelines are made with
// LENS = false, so the lens code below is constant-folded out of them (llvmpipe compiles and
// runs none of it for the paper's camera); the lens pipelines keep the per-frame flag.
override LENS: bool = true;
// The arm's shapes in `fs_arm_lens`'s pass: 5, or 2 for a window's (see there).
override ARM_SHAPES: u32 = 5u;

fn pinhole() -> bool {
    return LENS && cam.noise.y == 1u;
}

// R^T (camera → world directions): its columns are R's rows.
fn lens_rot_t() -> mat3x3<f32> {
    return mat3x3<f32>(cam.lens_r0.xyz, cam.lens_r1.xyz, cam.lens_r2.xyz);
}

// Brown–Conrady on normalised coordinates (OpenCV's model), as `Pinhole::distort`.
fn distort(n: vec2<f32>) -> vec2<f32> {
    let k = cam.lens_k;
    let r2 = dot(n, n);
    let radial = 1.0 + r2 * (k.x + r2 * (k.y + r2 * cam.lens_k3.x));
    return vec2<f32>(
        n.x * radial + 2.0 * k.z * n.x * n.y + k.w * (r2 + 2.0 * n.x * n.x),
        n.y * radial + k.z * (r2 + 2.0 * n.y * n.y) + 2.0 * k.w * n.x * n.y,
    );
}

// World (x, y, 0) → frame px; w < 0 when behind the camera.
fn lens_project(x: vec2<f32>) -> vec3<f32> {
    let xc = transpose(lens_rot_t()) * vec3<f32>(x, 0.0) + cam.lens_t.xyz;
    if (xc.z <= 1e-3) {
        return vec3<f32>(0.0, 0.0, -1.0);
    }
    let d = distort(xc.xy / xc.z);
    return vec3<f32>(cam.lens_f.xy * d + cam.lens_f.zw, 1.0);
}

// Frame px → world (x, y) on the plane: undistorted by fixed-point iteration (as OpenCV's
// undistortPoints), the ray through the optical centre met with z = 0.
fn lens_unproject(p: vec2<f32>) -> vec2<f32> {
    let d = (p - cam.lens_f.zw) / cam.lens_f.xy;
    let k = cam.lens_k;
    // Start from the series inverse of the radial term, r_u ≈ r_d (1 − k1 r_d² + (3k1² − k2) r_d⁴)
    // (off by O(k1³ r⁷)), then 4 steps: the fixed point contracts by about |2 k1 r²| ≤ 0.25 per
    // step in the frames the scenario check admits, to below 10⁻³ px.
    let r2d = dot(d, d);
    var n = d * (1.0 - r2d * (k.x - r2d * (3.0 * k.x * k.x - k.y)));
    for (var i = 0; i < 4; i = i + 1) {
        let r2 = dot(n, n);
        let radial = 1.0 + r2 * (k.x + r2 * (k.y + r2 * cam.lens_k3.x));
        let t = vec2<f32>(2.0 * k.z * n.x * n.y + k.w * (r2 + 2.0 * n.x * n.x), k.z * (r2 + 2.0 * n.y * n.y) + 2.0 * k.w * n.x * n.y);
        n = (d - t) / radial;
    }
    let ray = lens_rot_t() * vec3<f32>(n, 1.0);
    let l = -cam.lens_c.z / ray.z;
    return cam.lens_c.xy + l * ray.xy;
}

// Pieces of the strip a shape is drawn on through a lens (`vs_shape`; the CPU draws
// 6 · LENS_PIECES vertices per shape then: `render::LENS_PIECES`).
const LENS_PIECES: u32 = 16u;

// Node k (0..=LENS_PIECES) of a strip on `side` (0 or 1) of the rectangle c0 + eu·t + ev·s:
// its projection pushed out by m px — away from the other side and, at the two ends, away
// from the strip — by the miter of its two outer edges (the side's chords on each side of
// it, or the side's chord and the end's).
fn strip_node(c0: vec2<f32>, eu: vec2<f32>, ev: vec2<f32>, k: u32, side: f32, m: f32) -> vec2<f32> {
    let step = 1.0 / f32(LENS_PIECES);
    let t = f32(k) * step;
    let here = lens_project(c0 + eu * t + ev * side).xy;
    let across = lens_project(c0 + eu * t + ev * (1.0 - side)).xy;
    // The strip's two outer edges at this node: the side's chords to the previous and the
    // next node, or at an end, the end's (to the other side's node).
    var prev = across;
    var next = across;
    if (k > 0u) {
        prev = lens_project(c0 + eu * (t - step) + ev * side).xy;
    }
    if (k < LENS_PIECES) {
        next = lens_project(c0 + eu * (t + step) + ev * side).xy;
    }
    // A side's chord points out away from the other side; an end's, away from the strip.
    let along = select(prev, next, k == 0u);
    var push = vec2<f32>(0.0);
    for (var i = 0; i < 2; i = i + 1) {
        let other = select(next, prev, i == 0);
        let end = (i == 0 && k == 0u) || (i == 1 && k == LENS_PIECES);
        let inside = select(across, along, end);
        let edge = other - here;
        var nrm = normalize(vec2<f32>(-edge.y, edge.x) + vec2<f32>(1e-9, 0.0));
        if (dot(nrm, inside - here) > 0.0) {
            nrm = -nrm;
        }
        push = push + nrm;
    }
    // Miter: each of the two edges moves out by m (1 + n1·n2 > 0 but at a hairpin).
    let n1n2 = dot(push, push) * 0.5 - 1.0;
    return here + push * (m / max(1.0 + n1n2, 0.05));
}

@vertex
fn vs_shape(@builtin(vertex_index) vi: u32, s: ShapeIn) -> ShapeOut {
    // A world-space rectangle around the capsule, grown by a margin of a couple of pixels so the
    // anti-aliasing ramp is inside it; the affine camera maps it to a parallelogram.
    let ab = s.b - s.a;
    let len = length(ab);
    var d = vec2<f32>(1.0, 0.0);
    if (len > 1e-6) {
        d = ab / len;
    }
    let n = vec2<f32>(-d.y, d.x);
    let ext = s.radius.x + cam.misc.x;
    // Two triangles: corners (u, v) in {-1, 1}^2, u along the segment.
    var u = array<f32, 6>(-1.0, 1.0, 1.0, -1.0, 1.0, -1.0);
    var v = array<f32, 6>(-1.0, -1.0, 1.0, -1.0, 1.0, 1.0);
    var x = s.a - d * ext;
    // (A lens draws several quads per shape, each six vertices.)
    let corner = vi % 6u;
    if (u[corner] > 0.0) {
        x = s.b + d * ext;
    }
    x = x + n * (ext * v[corner]);
    // Frame pixels → target pixels: the target is the frame itself (offset 0) or an atlas slot
    // whose pixel (i, j) is the frame's (i, j) + offset (integers: exact in f32).
    var p = kp() * x + cam.y0_size.xy - cam.misc.zw;
    if (pinhole()) {
        // Perspective maps the rectangle's edges to straight lines and the lens bends them: the
        // rectangle is drawn as a strip of LENS_PIECES quads along the segment (six vertices
        // each: vertex vi is piece vi / 6), between the projections of its sides' points at
        // t = k / LENS_PIECES, each outer edge pushed out by the largest bow of any piece's
        // edge (`radius.y`, from the CPU: `FrameSpec::with_lens_bows`) plus 3 px for the ramp —
        // a long grid line's single quad would be pushed out by its whole bow (tens of px).
        // A node's position is a function of (shape, k, side) alone, so neighbouring pieces
        // share their cut edge bit for bit and no pixel is drawn twice or missed. The whole
        // target (piece 0; the others empty) when a point is behind the camera (bow < 0) or
        // for the huge capsules outside the plate.
        let piece = vi / 6u;
        let k = piece + select(0u, 1u, u[corner] > 0.0);
        let side = select(0.0, 1.0, v[corner] > 0.0);
        let c0 = s.a - d * ext - n * ext;
        let eu = ab + d * (2.0 * ext);
        let ev = n * (2.0 * ext);
        p = strip_node(c0, eu, ev, k, side, max(s.radius.y, 0.0) + 3.0) - cam.misc.zw;
        let whole = s.radius.x > 1000.0 || s.radius.y < 0.0;
        if (whole) {
            let size = cam.y0_size.zw;
            p = vec2<f32>(select(0.0, size.x, u[corner] > 0.0), select(0.0, size.y, v[corner] > 0.0));
            if (piece > 0u) {
                p = vec2<f32>(0.0);
            }
        }
    }
    // The ramp's scale through the lens: the inverse of the forward Jacobian at the middle
    // (differences over 0.5 mm), else the linearisation's K_p^{-1}.
    var inv = cam.inv_kp;
    if (pinhole()) {
        let m = 0.5 * (s.a + s.b);
        let q0 = lens_project(m);
        let qx = lens_project(m + vec2<f32>(0.5, 0.0));
        let qy = lens_project(m + vec2<f32>(0.0, 0.5));
        if (q0.z > 0.0 && qx.z > 0.0 && qy.z > 0.0 && s.radius.x <= 1000.0) {
            let j = mat2x2<f32>((qx.xy - q0.xy) / 0.5, (qy.xy - q0.xy) / 0.5);
            let det = determinant(j);
            if (abs(det) > 1e-12) {
                // inverse of [[a, b], [c, d]] (columns j[0] = (a, c), j[1] = (b, d)), row-major.
                inv = vec4<f32>(j[1].y, -j[1].x, -j[0].y, j[0].x) / det;
            }
        }
    }
    let clip = vec2<f32>(p.x / cam.y0_size.z * 2.0 - 1.0, 1.0 - p.y / cam.y0_size.w * 2.0);
    var out: ShapeOut;
    out.pos = vec4<f32>(clip, 0.0, 1.0);
    out.a = s.a;
    out.b = s.b;
    out.radius = s.radius.x;
    out.colour = s.colour;
    out.inv = inv;
    return out;
}

// The colour of a shape at a frame pixel centre, premultiplied: one function for both the
// frame's pass and the batch's (`fs_shape`, `fs_clipped`), so both compute the same bytes.
fn shade(frame_px: vec2<f32>, inv: mat2x2<f32>, y0: vec2<f32>, a: vec2<f32>, b: vec2<f32>, radius: f32, colour: vec4<f32>) -> vec4<f32> {
    return cover(inv * (frame_px - y0), inv, a, b, radius, colour);
}

// The same through the perspective camera: the plane point of the pixel centre (exact), the
// ramp scaled by the shape's Jacobian `inv` (row-major; it varies by a few % over a disc, which
// moves where the ramp's half-way point falls by far less than that of a pixel).
fn shade_lens(frame_px: vec2<f32>, inv: vec4<f32>, a: vec2<f32>, b: vec2<f32>, radius: f32, colour: vec4<f32>) -> vec4<f32> {
    let x = lens_unproject(frame_px);
    let j = mat2x2<f32>(vec2<f32>(inv.x, inv.z), vec2<f32>(inv.y, inv.w));
    return cover(x, j, a, b, radius, colour);
}

// Coverage of the capsule (a, b, radius) at plane point x, where `inv` maps a pixel step to a
// plane step (K_p^{-1} for the affine camera).
fn cover(x: vec2<f32>, inv: mat2x2<f32>, a: vec2<f32>, b: vec2<f32>, radius: f32, colour: vec4<f32>) -> vec4<f32> {
    let ab = b - a;
    let h = clamp(dot(x - a, ab) / max(dot(ab, ab), 1e-12), 0.0, 1.0);
    let q = x - (a + h * ab);
    let l = length(q);
    var n = vec2<f32>(1.0, 0.0);
    if (l > 0.0) {
        n = q / l;
    }
    // Gradient of d with respect to the pixel position: (dx/dp)^T n = K_p^{-T} n.
    let g = length(transpose(inv) * n);
    let cov = clamp(0.5 - (l - radius) / max(g, 1e-9), 0.0, 1.0) * colour.a;
    // Premultiplied: blended as cov * colour + (1 - cov) * under.
    return vec4<f32>(colour.rgb * cov, cov);
}

// The arm through a lens, in one pass over the pixels it can colour (`vs_fullscreen`, the
// scissor): each pixel centre is taken to the plane once, then the arm's shapes are
// composited over one another in painter's order (premultiplied, in f32) and the result
// blended over the background — rather than one quad per shape, each pixel undistorted again
// for each shape.
@fragment
fn fs_arm_lens(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    return arm_lens_at(lens_unproject(pos.xy + cam.misc.zw));
}

// A batch's plane points (`src/render/batch.rs`): per slot a layer of the plane points of a
// region of frame pixels around its window (the camera is fixed over many frames, so a
// window's pixels are undistorted once rather than every frame). `fs_plane` writes a region's
// (its target's pixel (i, j) is the frame's (i, j) + the pixel offset `cam.misc.zw`).
@group(1) @binding(2) var planes: texture_2d_array<f32>;

@fragment
fn fs_plane(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    return vec4<f32>(lens_unproject(pos.xy + cam.misc.zw), 0.0, 0.0);
}

// `fs_arm_lens` with each pixel's plane point read from its slot's layer (what `fs_plane`
// wrote there: the same f32 bits, so the same bytes).
@fragment
fn fs_arm_lens_planes(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let px = vec2<i32>(pos.xy + cam.misc.zw) - vec2<i32>(cam.plane.yz);
    return arm_lens_at(textureLoad(planes, px, i32(cam.plane.x), 0).xy);
}

// The arm's shapes composited at plane point x (`fs_arm_lens`).
fn arm_lens_at(x: vec2<f32>) -> vec4<f32> {
    var out = vec4<f32>(0.0);
    // ARM_SHAPES shapes, in painter's order: all five, or (a window's pass) the two or fewer
    // that can reach its pixels, padded with empty ones — the CPU leaves out the others, which
    // would add exactly 0 here. A constant per pipeline, so the loop is unrolled: a loop to a
    // uniform's bound, or a test on one per shape, costs as much as the five shapes.
    for (var i = 0u; i < ARM_SHAPES; i = i + 1u) {
        let ab = cam.arm[4u * i];
        let inv = cam.arm[4u * i + 3u];
        let j = mat2x2<f32>(vec2<f32>(inv.x, inv.z), vec2<f32>(inv.y, inv.w));
        let c = cover(x, j, ab.xy, ab.zw, cam.arm[4u * i + 1u].x, cam.arm[4u * i + 2u]);
        out = c + (1.0 - c.a) * out;
    }
    return out;
}

@fragment
fn fs_shape(in: ShapeOut) -> @location(0) vec4<f32> {
    // The frame pixel's centre (pos + 0 in the frame; exact integer shifts in an atlas), so a
    // window rendered into an atlas has the very bytes of the same window of the frame.
    if (pinhole()) {
        return shade_lens(in.pos.xy + cam.misc.zw, in.inv, in.a, in.b, in.radius, in.colour);
    }
    return shade(in.pos.xy + cam.misc.zw, inv_kp(), cam.y0_size.xy, in.a, in.b, in.radius, in.colour);
}

// Batches (`src/render/batch.rs`): every shape of every window in one instanced draw, no state
// changed between windows. An instance is one shape of one window, drawn over the rectangle of
// atlas pixels where it can show (two triangles; a link under the disc not where the disc covers
// it fully), with the window's camera. A pixel of the rectangle outside the shape has coverage
// 0 and keeps the colour under it, as one under the margin of `vs_shape`'s quad does: the same
// bytes (`fs_clipped` discards it, which leaves the same colour without the blend's cost).
struct ClippedIn {
    @location(0) a: vec2<f32>,
    @location(1) b: vec2<f32>,
    @location(2) radius: vec2<f32>,
    @location(3) colour: vec4<f32>,
    @location(4) inv_kp: vec4<f32>,     // K_p^{-1} row-major, as `Camera.inv_kp`
    @location(5) y0_offset: vec4<f32>,  // y0 (px) in xy, the window's pixel offset in zw
    @location(6) rect: vec4<f32>,       // x0, y0, x1, y1 (atlas px)
    @location(7) size: vec4<f32>,       // the atlas's width and height, unused x2
};

struct ClippedOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) @interpolate(flat) a: vec2<f32>,
    @location(1) @interpolate(flat) b: vec2<f32>,
    @location(2) @interpolate(flat) radius: f32,
    @location(3) @interpolate(flat) colour: vec4<f32>,
    @location(4) @interpolate(flat) inv_kp: vec4<f32>,
    @location(5) @interpolate(flat) y0_offset: vec4<f32>,
};

@vertex
fn vs_clipped(@builtin(vertex_index) vi: u32, s: ClippedIn) -> ClippedOut {
    // Two triangles: corners (u, v) in {0, 1}^2.
    var u = array<f32, 6>(0.0, 1.0, 1.0, 0.0, 1.0, 0.0);
    var v = array<f32, 6>(0.0, 0.0, 1.0, 0.0, 1.0, 1.0);
    let p = mix(s.rect.xy, s.rect.zw, vec2<f32>(u[vi], v[vi]));
    var out: ClippedOut;
    out.pos = vec4<f32>(p.x / s.size.x * 2.0 - 1.0, 1.0 - p.y / s.size.y * 2.0, 0.0, 1.0);
    out.a = s.a;
    out.b = s.b;
    out.radius = s.radius.x;
    out.colour = s.colour;
    out.inv_kp = s.inv_kp;
    out.y0_offset = s.y0_offset;
    return out;
}

@fragment
fn fs_clipped(in: ClippedOut) -> @location(0) vec4<f32> {
    let inv = mat2x2<f32>(vec2<f32>(in.inv_kp.x, in.inv_kp.z), vec2<f32>(in.inv_kp.y, in.inv_kp.w));
    let c = shade(in.pos.xy + in.y0_offset.zw, inv, in.y0_offset.xy, in.a, in.b, in.radius, in.colour);
    // Coverage 0 blends to the colour under it exactly; discarded, a block of such pixels
    // (the corners of a disc's square, a link's rectangle beside its band) skips the blend.
    if (c.a == 0.0) {
        discard;
    }
    return c;
}

@vertex
fn vs_fullscreen(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let uv = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    return vec4<f32>(uv * 2.0 - 1.0, 0.0, 1.0);
}

// PCG hash (O'Neill), on u32 only so every backend computes the same bits.
fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// 4096 quantiles of N(0, 1) at (k + 1/2)/4096: a uniform 12-bit index gives a normal deviate
// (to 1/4096 in probability; tails cut at 3.49 sigma) for the price of a table read, where
// Box–Muller's log and cos cost more than the rest of the frame on CPU drivers.
@group(1) @binding(1) var<uniform> normal_table: array<vec4<f32>, 1024>;

fn normal(k: u32) -> f32 {
    return normal_table[k >> 2u][k & 3u];
}

@fragment
fn fs_noise(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let px = vec2<u32>(pos.xy);
    let c = textureLoad(clean, vec2<i32>(px), 0).rgb;
    // cam.noise.x is a hash of (seed, frame) made on the CPU; the pixel is mixed in here.
    let h1 = pcg(cam.noise.x ^ pcg(px.x ^ (px.y << 16u)));
    let h2 = pcg(h1 ^ 0x9e3779b9u);
    let z = vec3<f32>(normal(h1 & 4095u), normal((h1 >> 12u) & 4095u), normal(h2 & 4095u));
    // Integer grey levels throughout (as a sensor's ADC would give), so the CPU can add the
    // very same noise to a window it read back clean (`render::add_noise`): round() is
    // round-half-to-even in WGSL and in Rust's round_ties_even, and k/255 converts back to k.
    let c8 = vec3<i32>(round(c * 255.0));
    let v = clamp(c8 + vec3<i32>(round(z * cam.misc.y)), vec3<i32>(0), vec3<i32>(255));
    return vec4<f32>(vec3<f32>(v) / 255.0, 1.0);
}
