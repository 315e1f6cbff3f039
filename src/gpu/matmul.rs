//! Launcher of `shaders/matmul.wgsl`: the batched multiply `C = A B` (A: k x n, the shared
//! inverse; B: n x texels, the measurements; C: k x texels, the coefficients), register
//! blocked with vec4 accumulators.
//!
//! Buffer layouts: `a` is A transposed, n x k4 vec4 (k4 = ceil(k / 4), zero padded); `b`
//! is n x t4 vec4; `dst` is k x t4 vec4. Uniform layout (`Params`, 16 bytes):
//! `n, k, k4, t4` (u32 each).

use bytemuck::{Pod, Zeroable};

/// The register tile of one invocation: `rows` rows of A (a multiple of 4) by `cols` vec4
/// columns of B, `workgroup` invocations per workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tile {
    /// Invocations per workgroup.
    pub workgroup: u32,
    /// Output rows per invocation (multiple of 4).
    pub rows: u32,
    /// vec4 output columns per invocation.
    pub cols: u32,
    /// Samples per iteration of the inner loop (1: no unrolling).
    pub unroll: u32,
}

/// The tile used by default, chosen by measurement on lavapipe (`cargo bench --bench
/// reconstruct`, README): a workgroup of 8 is one 256-bit SIMD batch there; 32 x 4 vec4
/// accumulators amortise the per-sample loads; larger tiles gain nothing, unrolling the
/// sample loop gains nothing.
pub const DEFAULT_TILE: Tile = Tile {
    workgroup: 8,
    rows: 32,
    cols: 4,
    unroll: 1,
};

/// Tiles measured by the benchmarks.
pub const BENCH_TILES: [Tile; 5] = [
    DEFAULT_TILE,
    Tile {
        workgroup: 8,
        rows: 16,
        cols: 4,
        unroll: 1,
    },
    Tile {
        workgroup: 8,
        rows: 64,
        cols: 4,
        unroll: 1,
    },
    Tile {
        workgroup: 8,
        rows: 8,
        cols: 2,
        unroll: 1,
    },
    Tile {
        workgroup: 64,
        rows: 8,
        cols: 2,
        unroll: 1,
    },
];

impl Tile {
    /// Texels covered by one workgroup along x.
    pub fn texels_per_workgroup(&self) -> u32 {
        self.workgroup * self.cols * 4
    }
}

/// The shader's uniform block.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct MatmulParams {
    /// Inner dimension (samples).
    pub n: u32,
    /// Output rows (basis rank).
    pub k: u32,
    /// vec4 groups of rows of A^T.
    pub k4: u32,
    /// vec4 columns of B and C.
    pub t4: u32,
}

/// The WGSL source for a tile: constants substituted and the R x C block unrolled into
/// named accumulators (WGSL has no register arrays; a private array would live in memory).
pub fn source(tile: Tile) -> String {
    assert!(tile.rows % 4 == 0 && tile.rows > 0 && tile.cols > 0 && tile.workgroup > 0);
    let (r, c, wg) = (tile.rows, tile.cols, tile.workgroup);
    let mut decls = String::new();
    for ci in 0..c {
        decls += &format!("    let col_{ci} = min(col0 + {}u, last_col);\n", ci * wg);
    }
    for ri in 0..r {
        for ci in 0..c {
            decls += &format!("    var acc_{ri}_{ci} = vec4<f32>(0.0);\n");
        }
    }
    // One step of the inner loop for sample offset `o` (0 for the plain loop).
    let step = |o: u32| {
        let mut body = String::new();
        let sfx = format!("{o}");
        for ci in 0..c {
            body += &format!("        let b_{ci}_{sfx} = b[bb + {o}u * params.t4 + col_{ci}];\n");
        }
        for q in 0..r / 4 {
            body += &format!(
                "        let a_{q}_{sfx} = a[ab + {o}u * params.k4 + min(g0 + {q}u, last_g)];\n"
            );
            for (e, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                let ri = 4 * q + e as u32;
                for ci in 0..c {
                    body += &format!(
                        "        acc_{ri}_{ci} = fma(vec4<f32>(a_{q}_{sfx}.{comp}), b_{ci}_{sfx}, acc_{ri}_{ci});\n"
                    );
                }
            }
        }
        body
    };
    let u = tile.unroll.max(1);
    let mut body = String::new();
    if u > 1 {
        // Main loop u samples at a time, then the remainder one by one.
        let mut inner = String::new();
        for o in 0..u {
            inner += &step(o);
        }
        body += &format!(
            "    var s = 0u;\n    for (; s + {u}u <= params.n; s = s + {u}u) {{\n        let ab = s * params.k4;\n        let bb = s * params.t4;\n{inner}    }}\n    for (; s < params.n; s = s + 1u) {{\n        let ab = s * params.k4;\n        let bb = s * params.t4;\n{}    }}\n",
            step(0)
        );
    } else {
        body += &format!(
            "    for (var s = 0u; s < params.n; s = s + 1u) {{\n        let ab = s * params.k4;\n        let bb = s * params.t4;\n{}    }}\n",
            step(0)
        );
    }
    let mut stores = String::new();
    for ri in 0..r {
        stores += &format!("    if (row0 + {ri}u < params.k) {{\n");
        for ci in 0..c {
            stores += &format!(
                "        if (col0 + {}u < params.t4) {{ dst[(row0 + {ri}u) * params.t4 + col0 + {}u] = acc_{ri}_{ci}; }}\n",
                ci * wg,
                ci * wg
            );
        }
        stores += "    }\n";
    }
    include_str!("../../shaders/matmul.wgsl")
        .replace("{{DECLS}}", decls.trim_end())
        .replace("{{BODY}}", body.trim_end())
        .replace("{{STORES}}", stores.trim_end())
        .replace("{{WG}}", &wg.to_string())
        .replace("{{R}}", &r.to_string())
        .replace("{{C}}", &c.to_string())
}

/// Whether wgpu's injected bounds checks stay on. Every index in the generated shader is
/// clamped (`min`) or guarded before use, so they are redundant.
const CHECKED: bool = false;

/// The matmul pipeline for one tile.
pub struct MatmulKernel {
    pipeline: wgpu::ComputePipeline,
    tile: Tile,
}

impl MatmulKernel {
    /// Compiles the kernel for a tile.
    pub fn new(device: &wgpu::Device, tile: Tile) -> Self {
        Self {
            pipeline: super::pipeline(device, "btfgpu matmul", &source(tile), CHECKED),
            tile,
        }
    }

    /// The tile.
    pub fn tile(&self) -> Tile {
        self.tile
    }

    /// Records `dst = A b` into `encoder` (layouts in the module docs). The shader runs
    /// without wgpu's injected bounds checks, so this checks first that `params` agree
    /// with each other and that every buffer holds what they say it must, and that the
    /// dispatch fits the device's limits: a mismatch is an error, never an access out of
    /// bounds.
    #[allow(clippy::too_many_arguments)] // device, encoder, shape and the three operands
    pub fn encode(
        &self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        params: MatmulParams,
        a_t: &wgpu::Buffer,
        b: &wgpu::Buffer,
        dst: &wgpu::Buffer,
    ) -> Result<(), super::GpuError> {
        if params.k == 0 || params.t4 == 0 {
            return Ok(());
        }
        let bad = |m: String| Err(super::GpuError::Limits(format!("matmul: {m}")));
        if params.k4 != params.k.div_ceil(4) {
            return bad(format!(
                "k4 = {} but k = {} needs {}",
                params.k4,
                params.k,
                params.k.div_ceil(4)
            ));
        }
        let vec4 = 16u64;
        let (n, k, k4, t4) = (
            params.n as u64,
            params.k as u64,
            params.k4 as u64,
            params.t4 as u64,
        );
        for (what, buf, need) in [
            ("a (n x k4 vec4)", a_t, n * k4 * vec4),
            ("b (n x t4 vec4)", b, n * t4 * vec4),
            ("dst (k x t4 vec4)", dst, k * t4 * vec4),
        ] {
            if buf.size() < need {
                return bad(format!(
                    "buffer {what} holds {} bytes, needs {need}",
                    buf.size()
                ));
            }
        }
        let x = params.k.div_ceil(self.tile.rows);
        let y = params.t4.div_ceil(self.tile.workgroup * self.tile.cols);
        let max = device.limits().max_compute_workgroups_per_dimension;
        if x > max || y > max {
            return bad(format!(
                "dispatch {x} x {y} workgroups exceeds the device's {max} per dimension"
            ));
        }
        let uniform = super::uniform_buffer(device, "btfgpu matmul params", &params);
        let bg = super::bind_group(
            device,
            &self.pipeline,
            "btfgpu matmul",
            &[&uniform, a_t, b, dst],
        );
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("btfgpu matmul"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(x, y, 1);
        Ok(())
    }
}

/// A (k x n, row-major f64) as the kernel's `a` buffer content: transposed, rows padded
/// to a multiple of 4, f32.
pub fn pack_a(a: faer::MatRef<'_, f64>) -> (Vec<f32>, u32) {
    let (k, n) = (a.nrows(), a.ncols());
    let k4 = k.div_ceil(4);
    let mut out = vec![0f32; n * k4 * 4];
    for s in 0..n {
        for j in 0..k {
            out[s * k4 * 4 + j] = a[(j, s)] as f32;
        }
    }
    (out, k4 as u32)
}
