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

mod launch;
mod wgsl;

pub(crate) use launch::Operands;
pub use launch::{pack_a, MatmulKernel};
pub(crate) use wgsl::kernel_source;
pub use wgsl::{source, texture_source, tiled_source, TILED_DEFAULT};

/// The register tile of one invocation: `rows` rows of A (a multiple of 4) by `cols` vec4
/// columns of B, `workgroup` invocations per workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RegisterTile {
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
pub const DEFAULT_REGISTER_TILE: RegisterTile = RegisterTile {
    workgroup: 8,
    rows: 32,
    cols: 4,
    unroll: 1,
};

impl RegisterTile {}

/// The workgroup-memory tile of `shaders/matmul_tiled.wgsl`: `wx x wy` invocations, each
/// computing `4 * tm4` rows by `tn` vec4 columns; `bk` samples staged per step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct WorkgroupTile {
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

impl WorkgroupTile {
    /// Invocations per workgroup.
    pub fn invocations(&self) -> u32 {
        self.wx * self.wy
    }

    /// Workgroup memory in bytes (both staged tiles).
    pub(crate) fn workgroup_bytes(&self) -> u32 {
        16 * self.bk * (self.wy * self.tm4 + self.wx * self.tn)
    }
}

/// A multiply kernel: which shader and which tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// `shaders/matmul.wgsl` with a register tile.
    Register(RegisterTile),
    /// `shaders/matmul_tiled.wgsl` with a workgroup-memory tile.
    Workgroup(WorkgroupTile),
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
        tile: RegisterTile,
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
    tile: RegisterTile {
        workgroup: 8,
        rows: 32,
        cols: 2,
        unroll: 1,
    },
    subgroup: true,
};

/// The texture kernel without subgroups, the fastest measured on lavapipe.
pub const TEXTURE_DEFAULT: Kernel = Kernel::Texture {
    tile: RegisterTile {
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
    pub(crate) fn without_subgroups(device_type: wgpu::DeviceType, limits: &wgpu::Limits) -> Self {
        Self {
            device_type,
            limits: limits.clone(),
            subgroup_min: None,
        }
    }
}

impl Kernel {
    /// The default register kernel.
    pub const DEFAULT: Kernel = Kernel::Register(DEFAULT_REGISTER_TILE);

    /// Output rows one workgroup covers (a multiple of 4).
    pub(crate) fn rows_per_workgroup(&self) -> u32 {
        match self {
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => t.rows,
            Kernel::Workgroup(w) => 4 * w.wy * w.tm4,
        }
    }

    /// vec4 columns (4 texels each) one workgroup covers.
    pub(crate) fn vec4_cols_per_workgroup(&self) -> u32 {
        match self {
            Kernel::Register(t) | Kernel::Texture { tile: t, .. } => t.workgroup * t.cols,
            Kernel::Workgroup(w) => w.wx * w.tn,
        }
    }

    /// Texels one workgroup covers.
    pub(crate) fn texels_per_workgroup(&self) -> u32 {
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
    pub(crate) fn workgroup_bytes(&self) -> u32 {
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
    pub(crate) fn max_operand_vec4(&self, l: &wgpu::Limits) -> Option<u64> {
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
                [workgroup, rows, cols] => Kernel::Register(RegisterTile {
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
                (&[wx, wy], &[rows, tn]) if rows % 4 == 0 => Kernel::Workgroup(WorkgroupTile {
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
