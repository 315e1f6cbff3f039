// Gather: per texel, its n_s measurements from the image stack into the measurement
// matrices SB, color-transformed in the same pass (color model 11):
//   Y rows: log(Y + EPS) for mono (Y = the pixel) and rgb images (Y from the YUV matrix);
//   U, V rows (rgb images only): (U - EPS) / Y and (V - EPS) / Y.
// Dark pixels follow the color model's one policy (docs/color-model.md#dark-pixels):
// Y <= Y_MIN encodes as log(Y_MIN + EPS) with zero chroma. A sample is invalid only when
// non-finite (masked pixels arrive as NaN): its entry is 0 and the texel's flag gets
// FLAG_Y or FLAG_C; the host solves flagged texels exactly. One invocation per texel:
// consecutive invocations touch consecutive addresses. The launcher substitutes WG and
// every constant in double braces from the Rust definitions (src/color.rs,
// src/gpu/gather.rs), so shader and CPU reference share one copy.

struct Params {
    texels: u32,   // texels in this chunk
    stride: u32,   // row stride of sb_y and sb_c (texels padded to a multiple of 4)
    n_y: u32,      // Y samples
    n_c: u32,      // U (and V) samples
}

@group(0) @binding(0) var<uniform> params: Params;
// planes x texels: each mono image one plane, each rgb image three (R, G, B).
@group(0) @binding(1) var<storage, read> stack: array<f32>;
// Per Y sample: plane index | (1 << 31) for an rgb image (then planes p, p+1, p+2).
@group(0) @binding(2) var<storage, read> samples_y: array<u32>;
// Per U/V sample: the plane index of the image's R plane.
@group(0) @binding(3) var<storage, read> samples_c: array<u32>;
@group(0) @binding(4) var<storage, read_write> sb_y: array<f32>;  // n_y x stride
@group(0) @binding(5) var<storage, read_write> sb_c: array<f32>;  // 2 n_c x stride: U rows, then V rows
@group(0) @binding(6) var<storage, read_write> flags: array<u32>; // texels

const EPS: f32 = {{EPS}};
const Y_MIN: f32 = {{Y_MIN}};
const KR_V: f32 = {{KR_V}};
const KG_U: f32 = {{KG_U}};
const KG_V: f32 = {{KG_V}};
const KB_U: f32 = {{KB_U}};
const FLAG_Y: u32 = {{FLAG_Y}}u;
const FLAG_C: u32 = {{FLAG_C}}u;
const F32_MAX: f32 = 3.4028235e38;

fn luminance(r: f32, g: f32, b: f32) -> f32 {
    let a = KG_U / KB_U;
    let c = KG_V / KR_V;
    return (g + a * b + c * r) / (1.0 + a + c);
}

// True for finite y (NaN fails the comparison).
fn finite(y: f32) -> bool {
    return abs(y) <= F32_MAX;
}

@compute @workgroup_size({{WG}})
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = gid.x;
    if (t >= params.texels) {
        return;
    }
    let n = params.texels;
    var flag = 0u;
    for (var s = 0u; s < params.n_y; s = s + 1u) {
        let e = samples_y[s];
        let p = e & 0x7fffffffu;
        var y: f32;
        if ((e >> 31u) == 1u) {
            y = luminance(stack[p * n + t], stack[(p + 1u) * n + t], stack[(p + 2u) * n + t]);
        } else {
            y = stack[p * n + t];
        }
        var v = 0.0;
        if (finite(y)) {
            v = log(max(y, Y_MIN) + EPS);
        } else {
            flag = flag | FLAG_Y;
        }
        sb_y[s * params.stride + t] = v;
    }
    for (var s = 0u; s < params.n_c; s = s + 1u) {
        let p = samples_c[s];
        let r = stack[p * n + t];
        let g = stack[(p + 1u) * n + t];
        let b = stack[(p + 2u) * n + t];
        let y = luminance(r, g, b);
        var cu = 0.0;
        var cv = 0.0;
        if (!finite(y)) {
            flag = flag | FLAG_C;
        } else if (y > Y_MIN) {
            cu = ((b - y) / KB_U - EPS) / y;
            cv = ((r - y) / KR_V - EPS) / y;
        }
        sb_c[s * params.stride + t] = cu;
        sb_c[(params.n_c + s) * params.stride + t] = cv;
    }
    flags[t] = flag;
}
