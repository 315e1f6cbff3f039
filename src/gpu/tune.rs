//! Which multiply kernel runs on an adapter: the candidates that fit its limits, a
//! default per device type, and a tuner that times the candidates once per adapter and
//! driver and caches the winner in the user's cache folder.
//!
//! CPU drivers (lavapipe) get one kernel, the register-blocked texture kernel (with
//! subgroups where the device has them; the plain register kernel where it has no
//! storage textures): their workgroup barriers are slow (docs/lavapipe.md), so there is
//! nothing to tune. Every other adapter gets the
//! workgroup-memory tiled kernels that fit its limits plus the register kernel, and the
//! first reconstruction on it times them (a few hundred milliseconds on a real GPU) unless
//! the cache already has the answer. A run can pin a kernel instead (`--kernel NAME`,
//! [`super::ReconstructorOptions::kernel`]); tuning changes speed only, never results
//! beyond f32 rounding.
//!
//! The cache is `kernels.json` in `$BTFGPU_CACHE_DIR`, else `$XDG_CACHE_HOME/btfgpu`, else
//! `~/.cache/btfgpu` (`%LOCALAPPDATA%\btfgpu` on Windows), keyed by adapter name, vendor
//! and device ids, backend, driver, driver details and btfgpu version. It is written
//! atomically; a cache that cannot be read or written only costs a re-tune.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::matmul::{
    Kernel, MatmulKernel, Operands, RegisterTile, Target, WorkgroupTile, DEFAULT_REGISTER_TILE,
    TEXTURE_DEFAULT, TEXTURE_SUBGROUP_DEFAULT,
};
use super::GpuError;

/// The multiply kernels worth trying on an adapter of `device_type` with `limits` and no
/// subgroups, best guess first; only kernels that fit the limits (`candidates_for`).
pub fn candidates(device_type: wgpu::DeviceType, limits: &wgpu::Limits) -> Vec<Kernel> {
    candidates_for(&Target::without_subgroups(device_type, limits))
}

/// The multiply kernels worth trying on a target, best guess first; only kernels
/// [`Kernel::usable`] there. A CPU driver gets one: the first usable of [`cpu_kernels`]
/// (a tuning run on a CPU costs more than it could find).
pub(crate) fn candidates_for(target: &Target) -> Vec<Kernel> {
    if target.device_type == wgpu::DeviceType::Cpu {
        return cpu_kernels(target).into_iter().take(1).collect();
    }
    let wg = |wx, wy, tm4, tn, bk| {
        Kernel::Workgroup(WorkgroupTile {
            wx,
            wy,
            tm4,
            tn,
            bk,
        })
    };
    // All within the WebGPU default of 16 KiB of workgroup memory. Outputs per
    // invocation: rows x vec4 columns (4 texels each).
    let list = vec![
        // 64 rows x 256 texels per block, 4 x 4 vec4 per invocation.
        wg(16, 16, 1, 4, 8),
        // 128 x 256, 8 x 4 vec4 (32 vec4 accumulators).
        wg(16, 16, 2, 4, 8),
        // 64 x 128, 4 x 2 vec4, 16 samples per step (fewer registers).
        wg(16, 16, 1, 2, 16),
        // 128 x 128, 8 x 2 vec4, 16 samples per step (exactly 16 KiB).
        wg(16, 16, 2, 2, 16),
        // 64 invocations (for adapters limited to small workgroups), 32 x 256.
        wg(16, 4, 2, 4, 8),
        Kernel::Register(RegisterTile {
            workgroup: 64,
            rows: 8,
            cols: 2,
            unroll: 1,
        }),
        Kernel::Register(DEFAULT_REGISTER_TILE),
    ];
    list.into_iter().filter(|k| k.usable(target)).collect()
}

/// The kernels for a CPU driver, fastest first as measured on lavapipe
/// (docs/lavapipe.md#matmul-measurements), those usable on the target: the texture kernel
/// with subgroups, without, then the plain register kernel (which fits any device).
pub fn cpu_kernels(target: &Target) -> Vec<Kernel> {
    [TEXTURE_SUBGROUP_DEFAULT, TEXTURE_DEFAULT, Kernel::DEFAULT]
        .into_iter()
        .filter(|k| k.usable(target))
        .collect()
}

/// Every kernel `bench` and `bench tune` time on a target: its candidates, and on a CPU
/// driver all of [`cpu_kernels`].
pub(crate) fn kernels_to_time(target: &Target) -> Vec<Kernel> {
    let mut list = candidates_for(target);
    if target.device_type == wgpu::DeviceType::Cpu {
        for k in cpu_kernels(target) {
            if !list.contains(&k) {
                list.push(k);
            }
        }
    }
    list
}

/// The kernel used without tuning on a target: the first candidate (the register kernel when none fits, which needs 8 invocations and no workgroup memory).
pub(crate) fn default_kernel_for(target: &Target) -> Kernel {
    candidates_for(target)
        .first()
        .copied()
        .unwrap_or(Kernel::DEFAULT)
}

/// How a kernel was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// Pinned by the caller.
    Pinned,
    /// The only candidate.
    Only,
    /// From the cache.
    Cached,
    /// Timed just now (and cached).
    Tuned,
    /// The default, after tuning failed.
    Default,
}

/// A chosen kernel.
#[derive(Clone, Debug)]
pub struct Choice {
    /// The kernel.
    pub kernel: Kernel,
    /// How it was chosen.
    pub source: Source,
    /// What the tuner measured (kernel name, GFLOP/s), when it ran or was cached.
    pub measured: Vec<(String, f64)>,
    /// Where a tuned choice was cached, or why it could not be (`None`: not tuned).
    pub cache: Option<Result<PathBuf, String>>,
}

/// The cache key of an adapter and driver.
pub fn adapter_key(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} [{:04x}:{:04x}] {:?} {} {} btfgpu {}",
        info.name,
        info.vendor,
        info.device,
        info.backend,
        info.driver,
        info.driver_info,
        env!("CARGO_PKG_VERSION")
    )
}

pub(crate) use crate::cache::cache_dir;

/// One adapter's entry in the cache.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CacheEntry {
    /// The winner's name.
    pub kernel: String,
    /// Every candidate's GFLOP/s.
    pub measured: Vec<(String, f64)>,
    /// The tuning shape.
    pub shape: String,
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct CacheFile {
    format: String,
    version: u32,
    entries: BTreeMap<String, CacheEntry>,
}

const CACHE_FORMAT: &str = "btfgpu-kernel-cache";

/// The cache's entries (empty when there is none or it cannot be read).
pub fn read_cache() -> BTreeMap<String, CacheEntry> {
    let Some(path) = cache_dir().map(|d| d.join("kernels.json")) else {
        return BTreeMap::new();
    };
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<CacheFile>(&t).ok())
        .filter(|c| c.format == CACHE_FORMAT && c.version == 1)
        .map(|c| c.entries)
        .unwrap_or_default()
}

/// Stores an entry (atomically: a temporary file renamed over the cache). Errors are
/// returned for the caller to report; they never stop a reconstruction.
pub(crate) fn write_cache(key: &str, entry: CacheEntry) -> Result<PathBuf, String> {
    let dir = cache_dir().ok_or("no cache folder (set BTFGPU_CACHE_DIR)")?;
    crate::output::work_folder(&dir).map_err(|e| e.to_string())?;
    let path = dir.join("kernels.json");
    let mut file = CacheFile {
        format: CACHE_FORMAT.into(),
        version: 1,
        entries: read_cache(),
    };
    file.entries.insert(key.to_string(), entry);
    crate::output::write_json(&path, &file).map_err(|e| e.to_string())?;
    Ok(path)
}

/// The multiply the tuner times.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TuneShape {
    /// Rows (rank).
    pub k: usize,
    /// Samples.
    pub n: usize,
    /// Texels (capped by the device's binding limit).
    pub texels: usize,
}

impl Default for TuneShape {
    /// The reconstruction's shape: rank 256, a `tac7-30` capture's 784 Y samples, 65,536
    /// texels.
    fn default() -> Self {
        Self {
            k: 256,
            n: 784,
            texels: 65536,
        }
    }
}

/// Times each kernel on a multiply of `shape`: one warm-up, best of three, wall clock
/// from submit to completion. Returns (kernel, GFLOP/s) in the given order and the shape
/// in words.
pub(crate) fn time_kernels(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    kernels: &[Kernel],
    shape: TuneShape,
) -> Result<(Vec<(Kernel, f64)>, String), GpuError> {
    let (k, n) = (shape.k.max(1), shape.n.max(1));
    let limit = super::binding_limit(device);
    let t4 = ((limit / (16 * n.max(k) as u64)) as usize).clamp(1, shape.texels.div_ceil(4).max(1));
    let shape = format!("k {k} x n {n} x {} texels", 4 * t4);
    super::scoped(device, "timing the multiply kernels", || {
        let ops = Operands::synthetic(device, k, n, t4);
        let mut res = Vec::with_capacity(kernels.len());
        for &kernel in kernels {
            let mk = MatmulKernel::with_kernel(device, kernel);
            let mut best = f64::INFINITY;
            for run in 0..4 {
                let mut enc = device.create_command_encoder(&Default::default());
                mk.encode(device, &mut enc, ops.params, &ops.a, &ops.b, &ops.dst)?;
                let t = Instant::now();
                queue.submit([enc.finish()]);
                device
                    .poll(wgpu::PollType::wait_indefinitely())
                    .map_err(|e| GpuError::Readback(Box::new(e)))?;
                if run > 0 {
                    best = best.min(t.elapsed().as_secs_f64());
                }
            }
            res.push((kernel, 2.0 * (k * n * 4 * t4) as f64 / best / 1e9));
        }
        Ok((res, shape))
    })
}

/// Chooses the multiply kernel for a device: `pin` if given (it must fit the limits), the
/// only candidate, the cached winner, or the winner of `time_kernels` (then cached).
pub fn choose(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    info: &wgpu::AdapterInfo,
    pin: Option<Kernel>,
) -> Result<Choice, GpuError> {
    let target = Target::of(device);
    if let Some(k) = pin {
        if let Some(why) = k.unusable_because(&target) {
            return Err(GpuError::Limits(why));
        }
        return Ok(Choice {
            kernel: k,
            source: Source::Pinned,
            measured: Vec::new(),
            cache: None,
        });
    }
    let cands = candidates_for(&target);
    if cands.len() <= 1 {
        return Ok(Choice {
            kernel: cands.first().copied().unwrap_or(Kernel::DEFAULT),
            source: Source::Only,
            measured: Vec::new(),
            cache: None,
        });
    }
    let key = adapter_key(info);
    if let Some(e) = read_cache().get(&key) {
        if let Some(k) = Kernel::parse(&e.kernel).ok().filter(|k| cands.contains(k)) {
            return Ok(Choice {
                kernel: k,
                source: Source::Cached,
                measured: e.measured.clone(),
                cache: None,
            });
        }
    }
    let (times, shape) = time_kernels(device, queue, &cands, TuneShape::default())?;
    Ok(record(&key, times, shape))
}

/// The fastest of `times`, cached under `key`.
fn record(key: &str, times: Vec<(Kernel, f64)>, shape: String) -> Choice {
    let best = times
        .iter()
        .copied()
        .filter(|(_, g)| g.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(Kernel::DEFAULT, |(k, _)| k);
    let measured: Vec<(String, f64)> = times.iter().map(|(k, g)| (k.name(), *g)).collect();
    // A cache that cannot be written costs a re-tune next time, nothing else; the
    // result is reported (`bench tune` says where, or why not).
    let cache = write_cache(
        key,
        CacheEntry {
            kernel: best.name(),
            measured: measured.clone(),
            shape,
        },
    );
    Choice {
        kernel: best,
        source: Source::Tuned,
        measured,
        cache: Some(cache),
    }
}

/// Times `kernels` on the device and caches the fastest under the adapter's key, whatever
/// the device type (`btfgpu tune`, `scripts/gpu-check.sh`).
pub fn tune(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    info: &wgpu::AdapterInfo,
    kernels: &[Kernel],
    shape: TuneShape,
) -> Result<Choice, GpuError> {
    let target = Target::of(device);
    let fitting: Vec<Kernel> = kernels
        .iter()
        .copied()
        .filter(|k| k.usable(&target))
        .collect();
    if fitting.is_empty() {
        return Err(GpuError::Limits(
            "no candidate kernel fits this device".into(),
        ));
    }
    let (times, shape) = time_kernels(device, queue, &fitting, shape)?;
    Ok(record(&adapter_key(info), times, shape))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_drivers_get_one_kernel_the_texture_kernel_where_it_fits() {
        let l = wgpu::Limits::default();
        let cpu = |subgroup_min, limits: &wgpu::Limits| Target {
            device_type: wgpu::DeviceType::Cpu,
            limits: limits.clone(),
            subgroup_min,
        };
        assert_eq!(candidates(wgpu::DeviceType::Cpu, &l), vec![TEXTURE_DEFAULT]);
        assert_eq!(
            default_kernel_for(&Target::without_subgroups(wgpu::DeviceType::Cpu, &l)),
            TEXTURE_DEFAULT
        );
        // Subgroups of 8 (lavapipe's): the subgroup kernel; narrower ones cannot hold
        // its workgroup of 8.
        assert_eq!(
            candidates_for(&cpu(Some(8), &l)),
            vec![TEXTURE_SUBGROUP_DEFAULT]
        );
        assert_eq!(candidates_for(&cpu(Some(4), &l)), vec![TEXTURE_DEFAULT]);
        assert!(!TEXTURE_SUBGROUP_DEFAULT.usable(&cpu(Some(4), &l)));
        assert!(TEXTURE_SUBGROUP_DEFAULT
            .unusable_because(&cpu(None, &l))
            .unwrap()
            .contains("needs subgroups"));
        // No storage textures (a downlevel device): the plain register kernel.
        let no_tex = wgpu::Limits {
            max_storage_textures_per_shader_stage: 0,
            ..l.clone()
        };
        assert_eq!(
            candidates_for(&cpu(Some(8), &no_tex)),
            vec![Kernel::DEFAULT]
        );
        assert!(TEXTURE_DEFAULT
            .unusable_because(&cpu(None, &no_tex))
            .unwrap()
            .contains("storage textures"));
        // bench times all three on a CPU driver.
        assert_eq!(
            kernels_to_time(&cpu(Some(8), &l)),
            vec![TEXTURE_SUBGROUP_DEFAULT, TEXTURE_DEFAULT, Kernel::DEFAULT]
        );
        // A texture operand is bounded by the texture size.
        assert_eq!(
            TEXTURE_DEFAULT.max_operand_vec4(&l),
            Some(super::super::matmul::TEXTURE_WIDTH as u64 * 8192)
        );
        assert_eq!(Kernel::DEFAULT.max_operand_vec4(&l), None);
    }

    #[test]
    fn gpus_get_tiled_kernels_that_fit_their_limits() {
        let l = wgpu::Limits::default();
        for t in [
            wgpu::DeviceType::DiscreteGpu,
            wgpu::DeviceType::IntegratedGpu,
            wgpu::DeviceType::VirtualGpu,
            wgpu::DeviceType::Other,
        ] {
            let c = candidates(t, &l);
            assert!(c.len() >= 4, "{t:?}: {c:?}");
            assert!(matches!(c[0], Kernel::Workgroup(_)), "{t:?}: {c:?}");
            assert!(c.iter().all(|k| k.fits(&l)));
            assert!(
                c.contains(&Kernel::DEFAULT),
                "the register kernel stays a candidate"
            );
        }
        // A device limited to 64 invocations and 4 KiB of workgroup memory keeps only what
        // fits: no 256-invocation kernel, no tile over 4 KiB.
        let small = wgpu::Limits {
            max_compute_invocations_per_workgroup: 64,
            max_compute_workgroup_size_x: 64,
            max_compute_workgroup_storage_size: 4096,
            ..wgpu::Limits::default()
        };
        let c = candidates(wgpu::DeviceType::DiscreteGpu, &small);
        assert!(!c.is_empty());
        for k in &c {
            assert!(k.invocations() <= 64 && k.workgroup_bytes() <= 4096, "{k}");
        }
        assert!(c
            .iter()
            .all(|k| !matches!(k, Kernel::Workgroup(w) if w.invocations() == 256)));
        // Nothing tiled fits at all: the register kernel (no workgroup memory).
        let tiny = wgpu::Limits {
            max_compute_workgroup_storage_size: 0,
            ..small
        };
        assert!(matches!(
            default_kernel_for(&Target::without_subgroups(
                wgpu::DeviceType::DiscreteGpu,
                &tiny
            )),
            Kernel::Register(_)
        ));
    }

    #[test]
    fn kernel_names_round_trip_and_bad_names_are_errors() {
        let l = wgpu::Limits::default();
        for k in candidates(wgpu::DeviceType::DiscreteGpu, &l)
            .into_iter()
            .chain([
                Kernel::Register(RegisterTile {
                    workgroup: 8,
                    rows: 16,
                    cols: 4,
                    unroll: 2,
                }),
                TEXTURE_DEFAULT,
                TEXTURE_SUBGROUP_DEFAULT,
                Kernel::Texture {
                    tile: RegisterTile {
                        workgroup: 4,
                        rows: 8,
                        cols: 3,
                        unroll: 3,
                    },
                    subgroup: true,
                },
            ])
        {
            assert_eq!(Kernel::parse(&k.name()), Ok(k), "{k}");
        }
        assert_eq!(Kernel::DEFAULT.name(), "reg-8x32x4");
        assert_eq!(TEXTURE_SUBGROUP_DEFAULT.name(), "tex-8x32x2-sg");
        assert_eq!(TEXTURE_DEFAULT.name(), "tex-8x16x4");
        assert_eq!(
            Kernel::Workgroup(super::super::matmul::TILED_DEFAULT).name(),
            "wg-16x16-4x4-k8"
        );
        for bad in [
            "",
            "reg-8x32",
            "reg-8x30x4",
            "wg-16x16-4x4",
            "wg-16x16-6x4-k16",
            "wg-0x16-4x4-k16",
            "tex-8x30x2",
            "tex-wg-16x16-4x4-k8",
            "tex-8x32x2-sgx",
            "gemm",
        ] {
            assert!(Kernel::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn tiled_kernel_memory_and_coverage() {
        let w = WorkgroupTile {
            wx: 16,
            wy: 16,
            tm4: 2,
            tn: 4,
            bk: 8,
        };
        let k = Kernel::Workgroup(w);
        // (8 x 32 A vec4 + 8 x 64 B vec4) x 16 bytes.
        assert_eq!(k.workgroup_bytes(), 16 * 8 * (32 + 64));
        assert_eq!(k.rows_per_workgroup(), 128);
        assert_eq!(k.texels_per_workgroup(), 256);
        assert_eq!(k.invocations(), 256);
    }
}
