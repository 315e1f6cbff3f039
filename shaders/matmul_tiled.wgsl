// Batched multiply C = A B with workgroup-memory tiles, the layout of the best WGSL GEMMs
// for discrete and integrated GPUs: a workgroup of WX x WY invocations computes a block
// of BM = 4 * WY * TM4 rows by BN4 = WX * TN vec4 columns (4 * BN4 texels). Per step of
// BK samples, the workgroup stages the block's slice of A^T (BK x BM4 vec4) and of B
// (BK x BN4 vec4) in workgroup memory with coalesced loads, then each invocation
// accumulates 4 * TM4 rows x TN vec4 columns from there. Rows of an invocation are the
// row groups ty + g * WY, its columns tx + c * WX, so neighbouring invocations touch
// neighbouring addresses on load and store.
//
// Layouts (src/gpu/matmul.rs): a = A^T, n x k4 vec4 (rows zero padded to k4 * 4);
// b = n x t4 vec4; dst = k x t4 vec4. Every global access is guarded, so the launcher
// may drop wgpu's bounds checks. The launcher substitutes the double-braced names and
// generates the accumulators (named variables: registers, not a private array).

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

const WX: u32 = {{WX}}u;
const WY: u32 = {{WY}}u;
const TM4: u32 = {{TM4}}u;
const TN: u32 = {{TN}}u;
const BK: u32 = {{BK}}u;
const BM4: u32 = WY * TM4;
const BN4: u32 = WX * TN;
const INVOCATIONS: u32 = WX * WY;

var<workgroup> a_tile: array<vec4<f32>, {{A_TILE}}>;
var<workgroup> b_tile: array<vec4<f32>, {{B_TILE}}>;

@compute @workgroup_size({{INVOCATIONS}})
fn main(
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wg: vec3<u32>,
) {
    let tx = li % WX;
    let ty = li / WX;
    let g0 = wg.x * BM4;
    let c0 = wg.y * BN4;
{{DECLS}}
    for (var s0 = 0u; s0 < params.n; s0 = s0 + BK) {
        for (var i = li; i < BK * BM4; i = i + INVOCATIONS) {
            let s = s0 + i / BM4;
            let g = g0 + i % BM4;
            var v = vec4<f32>(0.0);
            if (s < params.n && g < params.k4) {
                v = a[s * params.k4 + g];
            }
            a_tile[i] = v;
        }
        for (var i = li; i < BK * BN4; i = i + INVOCATIONS) {
            let s = s0 + i / BN4;
            let c = c0 + i % BN4;
            var v = vec4<f32>(0.0);
            if (s < params.n && c < params.t4) {
                v = b[s * params.t4 + c];
            }
            b_tile[i] = v;
        }
        workgroupBarrier();
        for (var s = 0u; s < BK; s = s + 1u) {
{{INNER}}
        }
        workgroupBarrier();
    }
{{STORES}}
}
