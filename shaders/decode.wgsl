// Decode: the linear RGB image of one (view, light) from factors on the GPU.
//
// Per texel t and channel c: value_c = rows_c . SxV_c[t] (rows_c: the channel's basis row
// at the pair, or the interpolation-weighted sum of neighbouring rows, combined on the
// host), then the inverse color model: model 11 (log Y, U/Y, V/Y; docs/color-model.md)
// or model 0 (RGB as stored). Constants are substituted from src/color.rs.
//
// Texel index t = gid.y * params.pitch + gid.x (a 2-D dispatch keeps every dimension
// under the device's per-dimension workgroup limit).

struct Params {
    texels: u32,
    pitch: u32,
    k_y: u32,
    k_u: u32,
    k_v: u32,
    model: u32,
    _pad0: u32,
    _pad1: u32,
};

@group(0) @binding(0) var<uniform> params: Params;
// k_y + k_u + k_v values: the rows of Y, then U, then V.
@group(0) @binding(1) var<storage, read> rows: array<f32>;
@group(0) @binding(2) var<storage, read> sxv_y: array<f32>;
@group(0) @binding(3) var<storage, read> sxv_u: array<f32>;
@group(0) @binding(4) var<storage, read> sxv_v: array<f32>;
// texels x 3 (R, G, B).
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

const EPS: f32 = {{EPS}};
const KR_V: f32 = {{KR_V}};
const KG_U: f32 = {{KG_U}};
const KG_V: f32 = {{KG_V}};
const KB_U: f32 = {{KB_U}};

@compute @workgroup_size({{WG}})
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = gid.y * params.pitch + gid.x;
    if (gid.x >= params.pitch || t >= params.texels) {
        return;
    }
    var c = vec3<f32>(0.0, 0.0, 0.0);
    for (var j = 0u; j < params.k_y; j = j + 1u) {
        c.x = c.x + rows[j] * sxv_y[t * params.k_y + j];
    }
    for (var j = 0u; j < params.k_u; j = j + 1u) {
        c.y = c.y + rows[params.k_y + j] * sxv_u[t * params.k_u + j];
    }
    for (var j = 0u; j < params.k_v; j = j + 1u) {
        c.z = c.z + rows[params.k_y + params.k_u + j] * sxv_v[t * params.k_v + j];
    }
    var rgb = c;
    if (params.model == 11u) {
        let y = exp(c.x) - EPS;
        let u = c.y * y + EPS;
        let v = c.z * y + EPS;
        rgb = vec3<f32>(y + KR_V * v, y - KG_U * u - KG_V * v, y + KB_U * u);
    }
    out[3u * t] = rgb.x;
    out[3u * t + 1u] = rgb.y;
    out[3u * t + 2u] = rgb.z;
}
