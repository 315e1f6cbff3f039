//! Launchers of the batched multiply `C = A B` (A: k x n, the shared inverse; B: n x
//! texels, the measurements; C: k x texels, the coefficients), in three kernels:
//! `shaders/matmul.wgsl`, register blocked with vec4 accumulators and no workgroup memory;
//! `shaders/matmul_texture.wgsl`, the same blocks reading both operands from read-only
//! storage textures, with A optionally spread over the subgroup (the fast one on CPU
//! drivers such as lavapipe, see [`Kernel::Texture`]); and `shaders/matmul_tiled.wgsl`,
//! workgroup-memory tiles of 256 invocations with 4 x 2 to 8 x 4 vec4 outputs each (the
//! layout real GPUs want). [`Kernel`] names any of them; the choice per adapter (and the
//! tuner that measures the candidates) is in [`super::tune`].
//!
//! Buffer layouts: `a` is A transposed, n x k4 vec4 (k4 = ceil(k / 4), zero padded); `b`
//! is n x t4 vec4; `dst` is k x t4 vec4. Uniform layout (`Params`, 16 bytes):
//! `n, k, k4, t4` (u32 each).

use crate::limits::{MAX_KERNEL_ACCUMULATORS, MAX_KERNEL_UNROLL};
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
    /// `shaders/matmul_texture.wgsl`: a register tile whose operands the launcher copies
    /// into read-only `rgba32float` storage textures ([`TEXTURE_WIDTH`] texels a row,
    /// row-major), so every load is a texel fetch. On llvmpipe a storage-buffer load at
    /// an address that differs between invocations compiles to a loop over the SIMD
    /// lanes, each lane stored to the stack and the vector reloaded, while an image load
    /// is one vectorised fetch: 4 to 7 times faster on the same tile
    /// (docs/lavapipe.md#matmul-measurements). With `subgroup`, each invocation fetches a
    /// different vec4 of A's rows and `subgroupBroadcast` hands them round, one fetch of
    /// A per sample for up to `4 x workgroup` rows; it needs subgroups at least as wide as
    /// the workgroup ([`Kernel::usable`]).
    Texture {
        /// The register tile (its `unroll` as in [`Kernel::Register`]).
        tile: Tile,
        /// A's rows shared through subgroup broadcasts.
        subgroup: bool,
    },
}

/// Texels per row of the textures of [`Kernel::Texture`] (a multiple of 16, so a row is
/// a multiple of the 256-byte copy alignment; within WebGPU's default 8192).
pub const TEXTURE_WIDTH: u32 = 4096;

/// The texture kernel with subgroups: the fastest measured on lavapipe (8 invocations,
/// one 256-bit SIMD batch and one subgroup there; 32 rows x 2 vec4 columns each, A's 32
/// rows one fetch per sample).
pub const TEXTURE_SUBGROUP_DEFAULT: Kernel = Kernel::Texture {
    tile: Tile {
        workgroup: 8,
        rows: 32,
        cols: 2,
        unroll: 1,
    },
    subgroup: true,
};

/// The texture kernel without subgroups, the fastest measured on lavapipe.
pub const TEXTURE_DEFAULT: Kernel = Kernel::Texture {
    tile: Tile {
        workgroup: 8,
        rows: 16,
        cols: 4,
        unroll: 1,
    },
    subgroup: false,
};

/// What the kernel choice needs to know of a device: its type, limits and, where the
/// device has subgroups enabled, the smallest subgroup size its adapter reports.
#[derive(Clone, Debug)]
pub struct Target {
    /// The adapter's type.
    pub device_type: wgpu::DeviceType,
    /// The device's limits.
    pub limits: wgpu::Limits,
    /// The smallest subgroup size, `None` when the device lacks [`wgpu::Features::SUBGROUP`].
    pub subgroup_min: Option<u32>,
}

impl Target {
    /// A device's target.
    pub fn of(device: &wgpu::Device) -> Self {
        let info = device.adapter_info();
        Self {
            device_type: info.device_type,
            limits: device.limits(),
            subgroup_min: device
                .features()
                .contains(wgpu::Features::SUBGROUP)
                .then_some(info.subgroup_min_size),
        }
    }

    /// A target without subgroups.
    pub fn without_subgroups(device_type: wgpu::DeviceType, limits: &wgpu::Limits) -> Self {
        Self {
            device_type,
            limits: limits.clone(),
            subgroup_min: None,
        }
    }
}

impl Kernel {
    /// The default register kernel.
    pub const DEFAULT: Kernel = Kernel::Register(DEFAULT_TILE);

    /// Output rows one workgroup covers (a multiple of 4).
    pub fn rows_per_workgroup(&self) -> u32 {
        match self {
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => t.rows,
            Kernel::Workgroup(w) => 4 * w.wy * w.tm4,
        }
    }

    /// vec4 columns (4 texels each) one workgroup covers.
    pub fn vec4_cols_per_workgroup(&self) -> u32 {
        match self {
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => t.workgroup * t.cols,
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
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => t.workgroup,
            Kernel::Workgroup(w) => w.invocations(),
        }
    }

    /// Workgroup memory in bytes.
    pub fn workgroup_bytes(&self) -> u32 {
        match self {
            Kernel::Register(_) | Kernel::Texture { .. } => 0,
            Kernel::Workgroup(w) => w.workgroup_bytes(),
        }
    }

    /// Whether the kernel fits a device's limits (invocations, workgroup size, workgroup
    /// memory; for the texture kernel two storage textures of [`TEXTURE_WIDTH`] texels a
    /// row).
    pub fn fits(&self, l: &wgpu::Limits) -> bool {
        let x = self.invocations();
        let textures = !matches!(self, Kernel::Texture { .. })
            || (l.max_storage_textures_per_shader_stage >= 2
                && l.max_texture_dimension_2d >= TEXTURE_WIDTH);
        x <= l.max_compute_invocations_per_workgroup
            && x <= l.max_compute_workgroup_size_x
            && self.workgroup_bytes() <= l.max_compute_workgroup_storage_size
            && textures
    }

    /// Whether the kernel fits the target: [`Kernel::fits`] its limits and, for a
    /// subgroup kernel, subgroups enabled and at least as wide as the workgroup (so the
    /// whole workgroup is one subgroup).
    pub fn usable(&self, t: &Target) -> bool {
        let subgroups = match self {
            Kernel::Texture {
                subgroup: true,
                tile,
            } => t.subgroup_min.is_some_and(|m| m >= tile.workgroup),
            _ => true,
        };
        self.fits(&t.limits) && subgroups
    }

    /// Why the kernel is not [`Kernel::usable`] on the target, in words (`None`: usable).
    pub fn unusable_because(&self, t: &Target) -> Option<String> {
        if self.usable(t) {
            return None;
        }
        let l = &t.limits;
        Some(match self {
            Kernel::Texture {
                subgroup: true,
                tile,
            } if self.fits(l) => match t.subgroup_min {
                None => format!("kernel {self} needs subgroups, which this device lacks"),
                Some(m) => format!(
                    "kernel {self} needs subgroups of at least {} invocations; this device's can be {m}",
                    tile.workgroup
                ),
            },
            Kernel::Texture { .. }
                if self.invocations() <= l.max_compute_invocations_per_workgroup =>
            {
                format!(
                    "kernel {self} needs 2 storage textures per stage {TEXTURE_WIDTH} texels wide; this device allows {} up to {}",
                    l.max_storage_textures_per_shader_stage, l.max_texture_dimension_2d
                )
            }
            _ => format!(
                "kernel {self} needs {} invocations and {} bytes of workgroup memory, over this device's {} and {}",
                self.invocations(),
                self.workgroup_bytes(),
                l.max_compute_invocations_per_workgroup,
                l.max_compute_workgroup_storage_size
            ),
        })
    }

    /// The most vec4 elements one operand of the kernel may hold (`None`: only the
    /// binding limit): the texture kernel's operands are textures of [`TEXTURE_WIDTH`]
    /// texels a row and at most `max_texture_dimension_2d` rows.
    pub fn max_operand_vec4(&self, l: &wgpu::Limits) -> Option<u64> {
        match self {
            Kernel::Texture { .. } => {
                Some(TEXTURE_WIDTH as u64 * l.max_texture_dimension_2d as u64)
            }
            _ => None,
        }
    }

    /// A stable name: `reg-WGxRxC` (`-uU` when unrolled), `tex-WGxRxC` (the same, then
    /// `-sg` with subgroups) or `wg-WXxWY-RxC-kBK` (R rows and C vec4 columns per
    /// invocation).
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
            Kernel::Texture { tile, subgroup } => {
                let reg = Kernel::Register(*tile).name();
                let sg = if *subgroup { "-sg" } else { "" };
                format!("tex-{}{sg}", &reg["reg-".len()..])
            }
        }
    }

    /// Parses [`Kernel::name`]'s form, within the sizes btfgpu generates
    /// ([`MAX_KERNEL_ACCUMULATORS`], [`MAX_KERNEL_UNROLL`], 1024 invocations).
    pub fn parse(s: &str) -> Result<Kernel, String> {
        let k = Self::parse_shape(s)?;
        // Sizes the generated shader unrolls: beyond these a driver spends minutes (or
        // forever) compiling a kernel no device could keep in registers.
        let (accumulators, steps, invocations) = match k {
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => (
                t.rows as u64 * t.cols as u64,
                t.unroll as u64,
                t.workgroup as u64,
            ),
            Kernel::Workgroup(w) => (
                4 * w.tm4 as u64 * w.tn as u64,
                w.bk as u64,
                w.wx as u64 * w.wy as u64,
            ),
        };
        if accumulators > MAX_KERNEL_ACCUMULATORS || steps > MAX_KERNEL_UNROLL || invocations > 1024
        {
            return Err(format!(
                "kernel {s:?} is outside what btfgpu generates: at most {MAX_KERNEL_ACCUMULATORS} vec4 accumulators (rows x vec4 columns; {accumulators} asked), {MAX_KERNEL_UNROLL} unrolled or staged samples ({steps} asked) and 1024 invocations per workgroup ({invocations} asked)"
            ));
        }
        Ok(k)
    }

    /// [`Kernel::parse`] without the size bounds.
    fn parse_shape(s: &str) -> Result<Kernel, String> {
        let bad = || {
            format!(
                "not a kernel name: {s:?} (expected e.g. {}, {} or {})",
                Kernel::DEFAULT.name(),
                TEXTURE_SUBGROUP_DEFAULT.name(),
                Kernel::Workgroup(TILED_DEFAULT).name()
            )
        };
        let nums = |p: &str| -> Result<Vec<u32>, String> {
            p.split('x')
                .map(|x| x.parse::<u32>().map_err(|_| bad()))
                .collect()
        };
        let k = if let Some(rest) = s.strip_prefix("tex-") {
            let (rest, subgroup) = match rest.strip_suffix("-sg") {
                Some(r) => (r, true),
                None => (rest, false),
            };
            match Kernel::parse_shape(&format!("reg-{rest}")).map_err(|_| bad())? {
                Kernel::Register(tile) => Kernel::Texture { tile, subgroup },
                _ => return Err(bad()),
            }
        } else if let Some(rest) = s.strip_prefix("reg-") {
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
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => {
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
        Kernel::Texture { tile, subgroup } => texture_source(tile, subgroup),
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
    register_blocks(
        include_str!("../../shaders/matmul.wgsl"),
        tile,
        &|o, ci| format!("b[bb + {o}u * params.t4 + col_{ci}]"),
        &|o, q| RowLoad::Own(format!("a[ab + {o}u * params.k4 + min(g0 + {q}u, last_g)]")),
    )
}

/// The WGSL source of the texture kernel for a tile, A shared through the subgroup or not.
pub fn texture_source(tile: Tile, subgroup: bool) -> String {
    let wg = tile.workgroup;
    let fetch_a = move |o: u32, q: u32| {
        if subgroup {
            // Invocation i fetches row group g0 + h * WG + i; group q is then broadcast
            // from invocation q % WG of fetch h = q / WG.
            RowLoad::Shared {
                fetch: (q % wg == 0).then(|| {
                    format!(
                        "fetch_a(ab + {o}u * params.k4 + min(g0 + {}u + sid, last_g))",
                        q
                    )
                }),
                name: format!("aw_{}_{o}", q / wg),
                lane: q % wg,
            }
        } else {
            RowLoad::Own(format!(
                "fetch_a(ab + {o}u * params.k4 + min(g0 + {q}u, last_g))"
            ))
        }
    };
    register_blocks(
        include_str!("../../shaders/matmul_texture.wgsl"),
        tile,
        &|o, ci| format!("fetch_b(bb + {o}u * params.t4 + col_{ci})"),
        &fetch_a,
    )
    .replace("{{TEXTURE_WIDTH}}", &TEXTURE_WIDTH.to_string())
    .replace(
        "{{SUBGROUP_ID}}",
        if subgroup {
            ",\n    @builtin(subgroup_invocation_id) sid: u32"
        } else {
            ""
        },
    )
}

/// How one vec4 of A's rows (row group `q`) reaches an invocation.
enum RowLoad {
    /// Each invocation loads it itself (the expression).
    Own(String),
    /// One invocation of the subgroup holds it in `name` (fetched by `fetch`, given at
    /// the first group of each fetch) and broadcasts it from `lane`.
    Shared {
        fetch: Option<String>,
        name: String,
        lane: u32,
    },
}

/// A register-blocked kernel from `template` (`{{DECLS}}`, `{{BODY}}`, `{{STORES}}`,
/// `{{WG}}`, `{{R}}`, `{{C}}` substituted): `load_b(o, ci)` loads vec4 column `ci` of B at
/// sample offset `o`, `load_a(o, q)` row group `q` of A.
fn register_blocks(
    template: &str,
    tile: Tile,
    load_b: &dyn Fn(u32, u32) -> String,
    load_a: &dyn Fn(u32, u32) -> RowLoad,
) -> String {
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
        for ci in 0..c {
            body += &format!("        let b_{ci}_{o} = {};\n", load_b(o, ci));
        }
        for q in 0..r / 4 {
            match load_a(o, q) {
                RowLoad::Own(e) => body += &format!("        let a_{q}_{o} = {e};\n"),
                RowLoad::Shared { fetch, name, lane } => {
                    if let Some(f) = fetch {
                        body += &format!("        let {name} = {f};\n");
                    }
                    body +=
                        &format!("        let a_{q}_{o} = subgroupBroadcast({name}, {lane}u);\n");
                }
            }
            for (e, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                let ri = 4 * q + e as u32;
                for ci in 0..c {
                    body += &format!(
                        "        acc_{ri}_{ci} = fma(vec4<f32>(a_{q}_{o}.{comp}), b_{ci}_{o}, acc_{ri}_{ci});\n"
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
    template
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
    /// bounds. The texture kernel copies `a_t` and `b` into textures first (in `encoder`),
    /// so they need [`wgpu::BufferUsages::COPY_SRC`].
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
        let bg = if let Kernel::Texture { .. } = self.kernel {
            let l = device.limits();
            let max = self.kernel.max_operand_vec4(&l).unwrap_or(u64::MAX);
            if n * k4 > max || n * t4 > max {
                return bad(format!(
                    "operands of {} and {} vec4 exceed the texture kernel's {max} (textures of {TEXTURE_WIDTH} x {})",
                    n * k4,
                    n * t4,
                    l.max_texture_dimension_2d
                ));
            }
            if !(a_t.usage() & b.usage()).contains(wgpu::BufferUsages::COPY_SRC) {
                return bad(format!(
                    "kernel {} copies a and b into textures: both buffers need COPY_SRC usage",
                    self.kernel
                ));
            }
            let ta = linear_texture(device, encoder, a_t, n * k4, "btfgpu matmul a");
            let tb = linear_texture(device, encoder, b, n * t4, "btfgpu matmul b");
            let (va, vb) = (
                ta.create_view(&Default::default()),
                tb.create_view(&Default::default()),
            );
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("btfgpu matmul"),
                layout: &self.pipeline.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&va),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: wgpu::BindingResource::TextureView(&vb),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: dst.as_entire_binding(),
                    },
                ],
            })
        } else {
            super::bind_group(
                device,
                &self.pipeline,
                "btfgpu matmul",
                &[&uniform, a_t, b, dst],
            )
        };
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

/// A read-only storage texture holding the first `len` vec4 of `buf` as a linear array,
/// [`TEXTURE_WIDTH`] texels a row (the last row partly filled), copied in `encoder`. The
/// caller checked that `buf` holds `len` vec4 and that the rows fit the device.
fn linear_texture(
    device: &wgpu::Device,
    encoder: &mut wgpu::CommandEncoder,
    buf: &wgpu::Buffer,
    len: u64,
    label: &str,
) -> wgpu::Texture {
    let w = TEXTURE_WIDTH as u64;
    let (full, rest) = (len / w, len % w);
    let rows = (full + (rest > 0) as u64).max(1) as u32;
    let texture = device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: TEXTURE_WIDTH,
            height: rows,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let row_bytes = (w * 16) as u32;
    let mut copy = |offset: u64, y: u32, width: u32, height: u32| {
        encoder.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: buf,
                layout: wgpu::TexelCopyBufferLayout {
                    offset,
                    bytes_per_row: Some(row_bytes),
                    rows_per_image: Some(height),
                },
            },
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: 0, y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
    };
    if full > 0 {
        copy(0, 0, TEXTURE_WIDTH, full as u32);
    }
    if rest > 0 {
        copy(full * w * 16, full as u32, rest as u32, 1);
    }
    texture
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
