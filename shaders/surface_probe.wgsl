// Surface probe: the surface library's per-pixel function (shaders/surface.wgsl, prefix
// `btf`, group 1) at a list of queries, for tests and for callers that want values on
// the CPU (src/gpu/surface.rs, SurfaceProbe).
//
// Each query is 12 f32: u, v, view x, y, z, light x, y, z (local frame), then the output
// R, G, B and a pad, written in place.

@group(0) @binding(0) var<storage, read_write> probe: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&probe) / 12u) {
        return;
    }
    let o = 12u * i;
    let uv = vec2<f32>(probe[o], probe[o + 1u]);
    let view = vec3<f32>(probe[o + 2u], probe[o + 3u], probe[o + 4u]);
    let light = vec3<f32>(probe[o + 5u], probe[o + 6u], probe[o + 7u]);
    let rgb = btf_rgb(uv, view, light);
    probe[o + 8u] = rgb.x;
    probe[o + 9u] = rgb.y;
    probe[o + 10u] = rgb.z;
}
