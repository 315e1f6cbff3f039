//! Launchers of the batched multiply `C = A B` (A: k x n, the shared inverse; B: n x
//! texels, the measurements; C: k x texels, the coefficients), in two kernels:
//! `shaders/matmul.wgsl`, register blocked with vec4 accumulators and no workgroup memory
//! (fast on CPU drivers such as lavapipe, whose barriers are slow), and
//! `shaders/matmul_tiled.wgsl`, workgroup-memory tiles of 256 invocations with 4 x 2 to
//! 8 x 4 vec4 outputs each (the layout real GPUs want). [`Kernel`] names either; the choice
//! per adapter (and the tuner that measures the candidates) is in [`super::tune`].
//!
//! Buffer layouts: `a` is A transposed, n x k4 vec4 (k4 = ceil(k / 4), zero padded); `b`
//! is n x t4 vec4; `dst` is k x t4 vec4. Uniform layout (`Params`, 16 bytes):
//! `n, k, k4, t4` (u32 each).

use bytemuck::{Pod, Zeroable};

/// The register tile of one invocation: `rows` rows of A (a multiple of 4) by `cols` vec4
/// columns of B, `workgroup` invocations per workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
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

impl Tile {
    /// Texels covered by one workgroup along x.
    pub fn texels_per_workgroup(&self) -> u32 {
        self.workgroup * self.cols * 4
    }
}

/// The workgroup-memory tile of `shaders/matmul_tiled.wgsl`: `wx x wy` invocations, each
/// computing `4 * tm4` rows by `tn` vec4 columns; `bk` samples staged per step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct WgTile {
    /// Invocations along the columns.
    pub wx: u32,
    /// Invocations along the rows.
    pub wy: u32,
    /// vec4 row groups per invocation (rows = 4 * tm4).
    pub tm4: u32,
    /// vec4 columns per invocation.
    pub tn: u32,
    /// Samples per staged step.
    pub bk: u32,
}

impl WgTile {
    /// Invocations per workgroup.
    pub fn invocations(&self) -> u32 {
        self.wx * self.wy
    }

    /// Workgroup memory in bytes (both staged tiles).
    pub fn workgroup_bytes(&self) -> u32 {
        16 * self.bk * (self.wy * self.tm4 + self.wx * self.tn)
    }
}

/// A multiply kernel: which shader and which tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// `shaders/matmul.wgsl` with a register tile.
    Register(Tile),
    /// `shaders/matmul_tiled.wgsl` with a workgroup-memory tile.
    Workgroup(WgTile),
}

impl Kernel {
    /// The default register kernel.
    pub const DEFAULT: Kernel = Kernel::Register(DEFAULT_TILE);

    /// Output rows one workgroup covers (a multiple of 4).
    pub fn rows_per_workgroup(&self) -> u32 {
        match self {
            Kernel::Register(t) => t.rows,
            Kernel::Workgroup(w) => 4 * w.wy * w.tm4,
        }
    }

    /// vec4 columns (4 texels each) one workgroup covers.
    pub fn vec4_cols_per_workgroup(&self) -> u32 {
        match self {
            Kernel::Register(t) => t.workgroup * t.cols,
            Kernel::Workgroup(w) => w.wx * w.tn,
        }
    }

    /// Texels one workgroup covers.
    pub fn texels_per_workgroup(&self) -> u32 {
        4 * self.vec4_cols_per_workgroup()
    }

    /// Invocations per workgroup.
    pub fn invocations(&self) -> u32 {
        match self {
            Kernel::Register(t) => t.workgroup,
            Kernel::Workgroup(w) => w.invocations(),
        }
    }

    /// Workgroup memory in bytes.
    pub fn workgroup_bytes(&self) -> u32 {
        match self {
            Kernel::Register(_) => 0,
            Kernel::Workgroup(w) => w.workgroup_bytes(),
        }
    }

    /// Whether the kernel fits a device's limits (invocations, workgroup size, workgroup
    /// memory).
    pub fn fits(&self, l: &wgpu::Limits) -> bool {
        let x = self.invocations();
        x <= l.max_compute_invocations_per_workgroup
            && x <= l.max_compute_workgroup_size_x
            && self.workgroup_bytes() <= l.max_compute_workgroup_storage_size
    }

    /// A stable name: `reg-WGxRxC` (`-uU` when unrolled) or `wg-WXxWY-RxC-kBK` (R rows and C
    /// vec4 columns per invocation).
    pub fn name(&self) -> String {
        match self {
            Kernel::Register(t) => {
                let u = if t.unroll > 1 {
                    format!("-u{}", t.unroll)
                } else {
                    String::new()
                };
                format!("reg-{}x{}x{}{u}", t.workgroup, t.rows, t.cols)
            }
            Kernel::Workgroup(w) => {
                format!("wg-{}x{}-{}x{}-k{}", w.wx, w.wy, 4 * w.tm4, w.tn, w.bk)
            }
        }
    }

    /// Parses [`Kernel::name`]'s form.
    pub fn parse(s: &str) -> Result<Kernel, String> {
        let bad = || {
            format!(
                "not a kernel name: {s:?} (expected e.g. {} or {})",
                Kernel::DEFAULT.name(),
                Kernel::Workgroup(TILED_DEFAULT).name()
            )
        };
        let nums = |p: &str| -> Result<Vec<u32>, String> {
            p.split('x')
                .map(|x| x.parse::<u32>().map_err(|_| bad()))
                .collect()
        };
        let k = if let Some(rest) = s.strip_prefix("reg-") {
            let (dims, unroll) = match rest.split_once("-u") {
                Some((d, u)) => (d, u.parse::<u32>().map_err(|_| bad())?),
                None => (rest, 1),
            };
            match nums(dims)?[..] {
                [workgroup, rows, cols] => Kernel::Register(Tile {
                    workgroup,
                    rows,
                    cols,
                    unroll,
                }),
                _ => return Err(bad()),
            }
        } else if let Some(rest) = s.strip_prefix("wg-") {
            let parts: Vec<&str> = rest.split('-').collect();
            let [w, t, k] = parts[..] else {
                return Err(bad());
            };
            let bk = k
                .strip_prefix('k')
                .and_then(|x| x.parse::<u32>().ok())
                .ok_or_else(bad)?;
            match (&nums(w)?[..], &nums(t)?[..]) {
                (&[wx, wy], &[rows, tn]) if rows % 4 == 0 => Kernel::Workgroup(WgTile {
                    wx,
                    wy,
                    tm4: rows / 4,
                    tn,
                    bk,
                }),
                _ => return Err(bad()),
            }
        } else {
            return Err(bad());
        };
        let ok = match k {
            Kernel::Register(t) => {
                t.workgroup > 0 && t.rows > 0 && t.rows % 4 == 0 && t.cols > 0 && t.unroll > 0
            }
            Kernel::Workgroup(w) => w.wx > 0 && w.wy > 0 && w.tm4 > 0 && w.tn > 0 && w.bk > 0,
        };
        if ok {
            Ok(k)
        } else {
            Err(bad())
        }
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

/// The tiled kernel's default: 16 x 16 invocations of 4 rows x 4 vec4 columns each (a
/// block of 64 rows x 256 texels), 8 samples per step (10 KiB of workgroup memory, within
/// the WebGPU default of 16 KiB).
pub const TILED_DEFAULT: WgTile = WgTile {
    wx: 16,
    wy: 16,
    tm4: 1,
    tn: 4,
    bk: 8,
};

/// The WGSL source of the tiled kernel: constants substituted, the accumulators and the
/// inner step generated as named variables.
pub fn tiled_source(t: WgTile) -> String {
    assert!(t.wx > 0 && t.wy > 0 && t.tm4 > 0 && t.tn > 0 && t.bk > 0);
    let mut decls = String::new();
    for q in 0..t.tm4 {
        for e in 0..4 {
            for c in 0..t.tn {
                decls += &format!("    var acc_{}_{c} = vec4<f32>(0.0);\n", 4 * q + e);
            }
        }
    }
    let mut inner = String::new();
    for c in 0..t.tn {
        inner += &format!(
            "            let b_{c} = b_tile[s * BN4 + tx + {}u];\n",
            c * t.wx
        );
    }
    for q in 0..t.tm4 {
        inner += &format!(
            "            let a_{q} = a_tile[s * BM4 + ty + {}u];\n",
            q * t.wy
        );
        for (e, comp) in ["x", "y", "z", "w"].iter().enumerate() {
            let r = 4 * q + e as u32;
            for c in 0..t.tn {
                inner += &format!(
                    "            acc_{r}_{c} = fma(vec4<f32>(a_{q}.{comp}), b_{c}, acc_{r}_{c});\n"
                );
            }
        }
    }
    let mut stores = String::new();
    for q in 0..t.tm4 {
        for e in 0..4 {
            let r = 4 * q + e;
            stores += &format!(
                "    {{\n        let row = (g0 + ty + {}u) * 4u + {e}u;\n        if (row < params.k) {{\n",
                q * t.wy
            );
            for c in 0..t.tn {
                stores += &format!(
                    "            if (c0 + tx + {0}u < params.t4) {{ dst[row * params.t4 + c0 + tx + {0}u] = acc_{r}_{c}; }}\n",
                    c * t.wx
                );
            }
            stores += "        }\n    }\n";
        }
    }
    include_str!("../../shaders/matmul_tiled.wgsl")
        .replace("{{DECLS}}", decls.trim_end())
        .replace("{{INNER}}", inner.trim_end())
        .replace("{{STORES}}", stores.trim_end())
        .replace("{{WX}}", &t.wx.to_string())
        .replace("{{WY}}", &t.wy.to_string())
        .replace("{{TM4}}", &t.tm4.to_string())
        .replace("{{TN}}", &t.tn.to_string())
        .replace("{{BK}}", &t.bk.to_string())
        .replace("{{A_TILE}}", &(t.bk * t.wy * t.tm4).to_string())
        .replace("{{B_TILE}}", &(t.bk * t.wx * t.tn).to_string())
        .replace("{{INVOCATIONS}}", &t.invocations().to_string())
}

/// The WGSL source of a kernel.
pub fn kernel_source(k: Kernel) -> String {
    match k {
        Kernel::Register(t) => source(t),
        Kernel::Workgroup(w) => tiled_source(w),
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

/// The matmul pipeline for one kernel.
pub struct MatmulKernel {
    pipeline: wgpu::ComputePipeline,
    kernel: Kernel,
}

impl MatmulKernel {
    /// Compiles the register kernel for a tile.
    pub fn new(device: &wgpu::Device, tile: Tile) -> Self {
        Self::with_kernel(device, Kernel::Register(tile))
    }

    /// Compiles any kernel (the caller checks [`Kernel::fits`] first; the tuner's
    /// candidates all do).
    pub fn with_kernel(device: &wgpu::Device, kernel: Kernel) -> Self {
        Self {
            pipeline: super::pipeline(device, "btfgpu matmul", &kernel_source(kernel), CHECKED),
            kernel,
        }
    }

    /// The kernel.
    pub fn kernel(&self) -> Kernel {
        self.kernel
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
        let x = params.k.div_ceil(self.kernel.rows_per_workgroup());
        let y = params.t4.div_ceil(self.kernel.vec4_cols_per_workgroup());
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

/// Deterministic operands of a `k x n` times `n x 4 t4` multiply on a device (the
/// benchmarks' and the tuner's input; the values only keep the arithmetic finite).
pub struct Operands {
    /// A^T, packed ([`pack_a`]).
    pub a: wgpu::Buffer,
    /// B, n x t4 vec4.
    pub b: wgpu::Buffer,
    /// C, k x t4 vec4 (uninitialised).
    pub dst: wgpu::Buffer,
    /// The shape.
    pub params: MatmulParams,
}

impl Operands {
    /// Uploads the operands of `k x n` times `n x 4 t4`.
    pub fn synthetic(device: &wgpu::Device, k: usize, n: usize, t4: usize) -> Self {
        let a =
            faer::Mat::<f64>::from_fn(k, n, |i, j| ((i * 31 + j * 17) % 97) as f64 / 97.0 - 0.5);
        let (packed, k4) = pack_a(a.as_ref());
        let b: Vec<f32> = (0..n * t4 * 4)
            .map(|i| (i % 89) as f32 / 89.0 - 0.5)
            .collect();
        Self {
            a: super::storage_buffer(device, "btfgpu synthetic a", &packed),
            b: super::storage_buffer(device, "btfgpu synthetic b", &b),
            dst: super::output_buffer(device, "btfgpu synthetic c", (k * t4 * 16) as u64),
            params: MatmulParams {
                n: n as u32,
                k: k as u32,
                k4,
                t4: t4 as u32,
            },
        }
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
