// Batched multiply C = A * B for all texels of a chunk, register blocked:
//   a: A transposed, n x k4 vec4 (A is k x n, rows padded to k4 * 4 with zeros),
//   b: n x t4 vec4 (texels padded to t4 * 4),
//   dst: k x t4 vec4 (C).
// Each invocation accumulates an R x C block of vec4 outputs: R rows of A (uniform across
// the workgroup, so the loads of `a` are broadcasts) by C vec4 columns spaced WG apart (so
// consecutive invocations load consecutive vec4s of `b`). No workgroup memory, no
// barriers: lavapipe runs those slowly (FACTS.md). WG, R, C and the unrolled body are
// substituted by the launcher (src/gpu/matmul.rs).

struct Params {
    n: u32,
    k: u32,
    k4: u32,
    t4: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> dst: array<vec4<f32>>;

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col0 = wg.x * ({{WG}}u * {{C}}u) + lid.x;
    let row0 = wg.y * {{R}}u;
    let g0 = row0 / 4u;
    let last_col = params.t4 - 1u;
    let last_g = params.k4 - 1u;
{{DECLS}}
    for (var s = 0u; s < params.n; s = s + 1u) {
        let ab = s * params.k4;
        let bb = s * params.t4;
{{BODY}}
    }
{{STORES}}
}
