//! The benchmark harness behind `btfgpu bench` and `cargo bench`: every stage of the
//! pipeline (basis, gather, matmul, reconstruct, decode, synth) on seeded inputs it makes
//! itself, timed over several runs after a warm-up (median and spread), each beside the
//! same stage through the faer CPU path in the same run, and each against the machine's
//! roofline (measured f32 GEMM peak and memory copy bandwidth; [`counts`] gives every
//! stage's operations and minimum bytes from its shapes). [`scaling`] sweeps the
//! reconstruction over texels and rank.
//!
//! GPU kernel times come from timestamp queries where the adapter has them
//! (`TIMESTAMP_QUERY` and `TIMESTAMP_QUERY_INSIDE_ENCODERS`), else from the wall clock of
//! submit to completion; the report says which.

pub mod counts;
mod data;
pub mod fidelity;
pub mod scaling;
pub(crate) mod stages;

use crate::limits::{at_most, MAX_BENCH_RANK, MAX_BENCH_RUNS, MAX_BENCH_SIDE};
use std::fmt;
use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

pub(crate) use counts::Work;
pub(crate) use data::{end_to_end, prepare};
pub(crate) use data::{Method, ReconstructBench};
pub use stages::tune;

/// A benchmarked stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Learning a class basis (per-material QR, merge SVD), CPU.
    Basis,
    /// The GPU gather of a capture's samples into measurement rows, and the CPU gather.
    Gather,
    /// The WGSL batched multiply and faer's f32 GEMM on the same shapes.
    Matmul,
    /// A capture to a `.btf` end to end (read, solve, write), CPU and GPU backends.
    Reconstruct,
    /// One image decoded from factors, GPU kernel and CPU reference.
    Decode,
    /// A synthetic material rendered and compressed, CPU.
    Synth,
}

impl Stage {
    /// Every stage, in pipeline order (what `bench all` runs).
    pub const ALL: [Stage; 6] = [
        Stage::Synth,
        Stage::Basis,
        Stage::Gather,
        Stage::Matmul,
        Stage::Reconstruct,
        Stage::Decode,
    ];

    /// What the stage measures, in a line (`btfgpu bench --help`).
    pub fn describe(self) -> &'static str {
        match self {
            Stage::Basis => "Learning a class basis from random materials (CPU)",
            Stage::Gather => "The gather of a capture's samples (GPU kernel and CPU)",
            Stage::Matmul => "The batched multiply (WGSL and faer f32 GEMM)",
            Stage::Reconstruct => "A capture to a .btf end to end, files included: the paper's method (nearest, lambda given) and the defaults (automatic lambda, interpolated), side by side (CPU and GPU)",
            Stage::Decode => "One image decoded from factors (GPU kernel and CPU)",
            Stage::Synth => "A synthetic leather rendered and compressed (CPU)",
        }
    }

    /// The stage's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Basis => "basis",
            Stage::Gather => "gather",
            Stage::Matmul => "matmul",
            Stage::Reconstruct => "reconstruct",
            Stage::Decode => "decode",
            Stage::Synth => "synth",
        }
    }
}

/// What to run and at which sizes. `None` sizes take each stage's default (chosen so
/// `bench all` fits in a few minutes on 2 cores; the paper's sizes can be asked for).
#[derive(Clone, Debug)]
pub struct Config {
    /// Stages, in order.
    pub stages: Vec<Stage>,
    /// Texels per side, one or more (each stage runs at each).
    pub texels: Option<Vec<usize>>,
    /// Basis rank per channel.
    pub rank: Option<usize>,
    /// Device preset or file (its configurations give the sample counts).
    pub device: String,
    /// Timed runs per measurement (after one warm-up run where the stage has one).
    pub runs: usize,
    /// Materials of the basis stage.
    pub materials: usize,
    /// Components per material (basis, synth).
    pub components: usize,
    /// Folder for generated files (the reconstruct stage's capture and basis; reused).
    pub work: PathBuf,
    /// Skip the GPU measurements.
    pub cpu_only: bool,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            stages: Stage::ALL.to_vec(),
            texels: None,
            rank: None,
            device: "tac7-30".into(),
            runs: 3,
            materials: 11,
            components: 32,
            work: PathBuf::from("btfgpu-bench"),
            cpu_only: false,
        }
    }
}

/// Times of one measurement over its runs.
#[derive(Clone, Debug, Serialize)]
pub struct Timing {
    /// Median of the runs, seconds.
    pub median_s: f64,
    /// Fastest run.
    pub min_s: f64,
    /// Slowest run.
    pub max_s: f64,
    /// Every run.
    pub runs_s: Vec<f64>,
    /// `timestamp` (GPU timestamp queries), `wall` (submit to completion, or CPU wall
    /// clock).
    pub clock: &'static str,
}

impl Timing {
    /// The spread: (max - min) / 2, seconds.
    pub(crate) fn spread_s(&self) -> f64 {
        (self.max_s - self.min_s) / 2.0
    }

    fn from_runs(mut runs: Vec<f64>, clock: &'static str) -> Self {
        let mut sorted = runs.clone();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n == 0 {
            f64::NAN
        } else if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        runs.shrink_to_fit();
        Self {
            median_s: median,
            min_s: sorted.first().copied().unwrap_or(f64::NAN),
            max_s: sorted.last().copied().unwrap_or(f64::NAN),
            runs_s: runs,
            clock,
        }
    }
}

/// Runs `f` `warmup` times untimed, then `runs` times; `f` returns the seconds of its own
/// measured part.
pub(crate) fn measure(
    warmup: usize,
    runs: usize,
    clock: &'static str,
    mut f: impl FnMut() -> Result<f64, BenchError>,
) -> Result<Timing, BenchError> {
    for _ in 0..warmup {
        f()?;
    }
    let mut times = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        times.push(f()?);
    }
    Ok(Timing::from_runs(times, clock))
}

/// Wall-clock seconds of `f`.
pub(crate) fn wall(f: impl FnOnce() -> Result<(), BenchError>) -> Result<f64, BenchError> {
    let t = Instant::now();
    f()?;
    Ok(t.elapsed().as_secs_f64())
}

/// One row of the table: a stage on one path at one shape.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The stage.
    pub stage: Stage,
    /// `wgsl` (the GPU path on the adapter in the header), `faer` or `cpu`.
    pub path: String,
    /// The shape, in words (texels, rank, samples, ...).
    pub shape: String,
    /// Operations and minimum bytes.
    pub work: Work,
    /// The times.
    pub timing: Timing,
    /// GFLOP/s at the median (where the stage counts flops).
    pub gflops: Option<f64>,
    /// GB/s of minimum traffic at the median.
    pub gbps: f64,
    /// Fraction of the roofline bound reached: bound time / median time.
    pub of_limit: Option<f64>,
    /// The CPU path's median time over this row's (GPU rows with a CPU twin).
    pub vs_cpu: Option<f64>,
    /// The multiply kernel (matmul and reconstruct GPU rows).
    pub kernel: Option<String>,
    /// Reconstruct rows of the default method: their median over the paper's method's on
    /// the same path and size (the cost of the defaults; `Method`).
    pub vs_paper: Option<f64>,
}

impl Row {
    pub(crate) fn new(stage: Stage, path: &str, shape: String, work: Work, timing: Timing) -> Self {
        let t = timing.median_s;
        Self {
            stage,
            path: path.into(),
            shape,
            work,
            gflops: work.flops.map(|f| f / t / 1e9),
            gbps: work.bytes / t / 1e9,
            timing,
            of_limit: None,
            vs_cpu: None,
            kernel: None,
            vs_paper: None,
        }
    }
}

/// The machine's limits, measured.
#[derive(Clone, Debug, Serialize)]
pub struct Roofline {
    /// faer f32 GEMM, best of several runs, GFLOP/s.
    pub gemm_gflops: f64,
    /// Its shape.
    pub gemm_shape: String,
    /// Memory copy bandwidth (bytes read + written per second), GB/s.
    pub copy_gbps: f64,
    /// Bytes per copy.
    pub copy_bytes: usize,
    /// Threads faer and rayon use.
    pub threads: usize,
    /// GPU buffer-to-buffer copy bandwidth on the adapter (read + write), GB/s.
    pub gpu_copy_gbps: Option<f64>,
}

/// The adapter the GPU rows ran on.
#[derive(Clone, Debug, Serialize)]
pub struct AdapterReport {
    /// Name.
    pub name: String,
    /// Driver.
    pub driver: String,
    /// Driver details.
    pub driver_info: String,
    /// Backend (Vulkan, Metal, ...).
    pub backend: String,
    /// Discrete, integrated, CPU, ...
    pub device_type: String,
    /// Whether GPU times come from timestamp queries.
    pub timestamps: bool,
    /// The limits that size chunks and dispatches.
    pub max_storage_buffer_binding_size: u64,
    /// Largest buffer.
    pub max_buffer_size: u64,
    /// Workgroups per dispatch dimension.
    pub max_compute_workgroups_per_dimension: u32,
    /// Invocations per workgroup.
    pub max_compute_invocations_per_workgroup: u32,
    /// Workgroup memory, bytes.
    pub max_compute_workgroup_storage_size: u32,
    /// The multiply kernel the reconstruction uses here.
    pub kernel: String,
    /// How it was chosen (only candidate, cached, tuned now, ...).
    pub kernel_source: String,
    /// The tuner's measurements (kernel, GFLOP/s), when it ran or was cached.
    pub kernel_measured: Vec<(String, f64)>,
}

/// Everything one `bench` run measured.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// btfgpu's version.
    pub version: &'static str,
    /// The adapter (absent without a GPU or with `cpu_only`).
    pub adapter: Option<AdapterReport>,
    /// Why there is no adapter, if there is none.
    pub no_adapter: Option<String>,
    /// The roofline.
    pub roofline: Roofline,
    /// The rows, in the order run.
    pub rows: Vec<Row>,
    /// Seconds the whole run took.
    pub seconds: f64,
}

/// Errors of the harness.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A setting that cannot work.
    #[error("bench: {0}")]
    Settings(String),
    /// The GPU path.
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
    /// A device preset or file, or a capture.
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    /// A work folder, a JSON file or an output.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A basis could not be learned, read or written.
    #[error(transparent)]
    Basis(#[from] crate::basis::BasisError),
    /// A reconstruction problem (sampling, solve).
    #[error(transparent)]
    Solve(#[from] crate::solve::SolveError),
    /// A whole reconstruction.
    #[error(transparent)]
    Reconstruct(#[from] crate::reconstruct::ReconstructError),
    /// A synthetic material.
    #[error(transparent)]
    Synth(#[from] crate::synth::SynthError),
    /// A streaming compression (synthesis writes through it).
    #[error(transparent)]
    Compress(#[from] crate::compress::CompressError),
    /// A decode of a `.btf`.
    #[error(transparent)]
    Decode(#[from] crate::formats::decode::DecodeError),
    /// A `.btf` file.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// Waiting for the GPU failed.
    #[error("GPU poll")]
    Poll(#[from] wgpu::PollError),
}

/// Texels per side and ranks against [`MAX_BENCH_SIDE`] and [`MAX_BENCH_RANK`] (every stage, and
/// the `scaling` sweep).
pub(crate) fn check_bounds(
    sides: &[usize],
    ranks: &[usize],
    rank_flag: &str,
) -> Result<(), BenchError> {
    let settings = |e: crate::limits::OverBound| BenchError::Settings(e.to_string());
    for &side in sides {
        at_most("--texels", side, MAX_BENCH_SIDE, "texels per side").map_err(settings)?;
    }
    for &k in ranks {
        at_most(rank_flag, k, MAX_BENCH_RANK, "").map_err(settings)?;
    }
    Ok(())
}

/// The sizes of `cfg` against fixed bounds and the machine's memory, before anything is
/// allocated: the largest shape's coefficients (side^2 x rank x 3 channels, f32) must fit
/// in the available memory.
fn check_sizes(cfg: &Config) -> Result<(), BenchError> {
    let sides = cfg.texels.clone().unwrap_or_default();
    check_bounds(&sides, cfg.rank.as_slice(), "--rank")?;
    for (flag, n, max) in [
        ("--runs", cfg.runs, MAX_BENCH_RUNS),
        ("--materials", cfg.materials, MAX_BENCH_RANK),
        ("--components", cfg.components, MAX_BENCH_RANK),
    ] {
        at_most(flag, n, max, "").map_err(|e| BenchError::Settings(e.to_string()))?;
    }
    let side = sides.iter().copied().max().unwrap_or(256) as u64;
    let k = cfg.rank.unwrap_or(512) as u64;
    // The solve's coefficients, and the basis stage's random materials (f64 factors).
    let (m, c) = (cfg.materials as u64, cfg.components as u64);
    let bytes = (side * side * k * 3 * 4).max(m * (side * side + 151 * 151) * c * 3 * 8);
    crate::limits::check_memory(
        "the benchmark's largest shape (coefficients, or the basis stage's materials)",
        bytes,
    )
    .map_err(|e| BenchError::Settings(e.to_string()))
}

/// Runs the stages of `cfg`; `progress(message)` before each measurement.
pub fn run(cfg: &Config, progress: &mut dyn FnMut(&str)) -> Result<Report, BenchError> {
    if cfg.runs == 0 {
        return Err(BenchError::Settings("--runs must be at least 1".into()));
    }
    if let Some(t) = &cfg.texels {
        if t.is_empty() || t.contains(&0) {
            return Err(BenchError::Settings(
                "--texels takes positive texels per side, e.g. 64,256".into(),
            ));
        }
    }
    if cfg.rank == Some(0) {
        return Err(BenchError::Settings("--rank must be positive".into()));
    }
    check_sizes(cfg)?;
    let start = Instant::now();
    progress("roofline: faer f32 GEMM peak and memory copy bandwidth");
    let mut roofline = stages::roofline()?;
    let (gpu, no_adapter) = if cfg.cpu_only {
        (None, Some("--cpu-only".to_string()))
    } else {
        match stages::GpuBench::new() {
            Ok(g) => (Some(g), None),
            Err(e) => (None, Some(e.to_string())),
        }
    };
    if let Some(g) = &gpu {
        roofline.gpu_copy_gbps = g.copy_gbps().ok();
    }
    let mut rows = Vec::new();
    for &stage in &cfg.stages {
        let mut new = stages::run_stage(stage, cfg, gpu.as_ref(), progress)?;
        rows.append(&mut new);
    }
    let cpu_adapter = gpu.as_ref().is_some_and(|g| g.is_cpu());
    for r in &mut rows {
        // GPU rows on a CPU driver share the CPU's roofline; on a hardware GPU only its
        // copy bandwidth is known (its compute peak is not measured).
        let bound = if r.path == "wgsl" && !cpu_adapter {
            roofline.gpu_copy_gbps.map(|bw| r.work.bytes / (bw * 1e9))
        } else {
            Some(counts::bound_seconds(
                r.work,
                roofline.gemm_gflops,
                roofline.copy_gbps,
            ))
        };
        r.of_limit = bound.map(|b| b / r.timing.median_s);
    }
    // Each GPU row against the CPU row of the same stage and shape.
    let cpu: Vec<(Stage, String, f64)> = rows
        .iter()
        .filter(|r| r.path != "wgsl")
        .map(|r| (r.stage, r.shape.clone(), r.timing.median_s))
        .collect();
    for r in rows.iter_mut().filter(|r| r.path == "wgsl") {
        if let Some((_, _, t)) = cpu
            .iter()
            .find(|(s, sh, _)| *s == r.stage && *sh == r.shape)
        {
            r.vs_cpu = Some(t / r.timing.median_s);
        }
    }
    Ok(Report {
        version: env!("CARGO_PKG_VERSION"),
        adapter: gpu.as_ref().map(|g| g.report()),
        no_adapter,
        roofline,
        rows,
        seconds: start.elapsed().as_secs_f64(),
    })
}

fn si_time(s: f64) -> String {
    if s >= 1.0 {
        format!("{s:.2} s")
    } else if s >= 1e-3 {
        format!("{:.1} ms", s * 1e3)
    } else {
        format!("{:.0} us", s * 1e6)
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "btfgpu {} bench", self.version)?;
        match (&self.adapter, &self.no_adapter) {
            (Some(a), _) => {
                writeln!(
                    f,
                    "adapter: {} ({}, {}), driver {} {}",
                    a.name, a.device_type, a.backend, a.driver, a.driver_info
                )?;
                writeln!(
                    f,
                    "  limits: binding {} MiB, buffer {} MiB, {} workgroups/dim, {} invocations/workgroup, {} KiB workgroup memory",
                    a.max_storage_buffer_binding_size >> 20,
                    a.max_buffer_size >> 20,
                    a.max_compute_workgroups_per_dimension,
                    a.max_compute_invocations_per_workgroup,
                    a.max_compute_workgroup_storage_size >> 10
                )?;
                writeln!(
                    f,
                    "  multiply kernel: {} ({}){}",
                    a.kernel,
                    a.kernel_source,
                    if a.kernel_measured.is_empty() {
                        String::new()
                    } else {
                        format!(
                            "; tuner: {}",
                            a.kernel_measured
                                .iter()
                                .map(|(k, g)| format!("{k} {g:.1} GFLOP/s"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        )
                    }
                )?;
                writeln!(
                    f,
                    "  GPU times: {}",
                    if a.timestamps {
                        "timestamp queries around the kernels"
                    } else {
                        "wall clock from submit to completion (no timestamp queries on this adapter)"
                    }
                )?;
            }
            (None, Some(why)) => writeln!(f, "adapter: none ({why}); CPU rows only")?,
            (None, None) => writeln!(f, "adapter: none")?,
        }
        let r = &self.roofline;
        writeln!(
            f,
            "roofline ({} threads): faer f32 GEMM {:.1} GFLOP/s ({}), memory copy {:.1} GB/s ({} MiB){}",
            r.threads,
            r.gemm_gflops,
            r.gemm_shape,
            r.copy_gbps,
            r.copy_bytes >> 20,
            r.gpu_copy_gbps
                .map(|g| format!(", GPU buffer copy {g:.1} GB/s"))
                .unwrap_or_default()
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "{:<12} {:<5} {:<64} {:>10} {:>9} {:>9} {:>8} {:>7} {:>7}",
            "stage", "path", "shape", "median", "spread", "GFLOP/s", "GB/s", "limit", "vs cpu"
        )?;
        for row in &self.rows {
            let shape = match &row.kernel {
                Some(k) => format!("{} [{k}]", row.shape),
                None => row.shape.clone(),
            };
            writeln!(
                f,
                "{:<12} {:<5} {:<64} {:>10} {:>9} {:>9} {:>8.2} {:>7} {:>7}",
                row.stage.name(),
                row.path,
                shape,
                si_time(row.timing.median_s),
                format!("±{}", si_time(row.timing.spread_s())),
                row.gflops.map_or("-".into(), |g| format!("{g:.1}")),
                row.gbps,
                row.of_limit
                    .map_or("-".into(), |x| format!("{:.0}%", 100.0 * x)),
                row.vs_cpu.map_or("-".into(), |x| format!("{x:.3}")),
            )?;
        }
        writeln!(f)?;
        for row in self.rows.iter().filter(|r| r.vs_paper.is_some()) {
            let which = if row.shape.contains("lobe-refined carrier") {
                "the lobe-refined carrier reconstruction"
            } else if row.shape.contains("carrier") {
                "the carrier reconstruction"
            } else {
                "the default"
            };
            writeln!(
                f,
                "reconstruct, {}: {which} costs {:.2}x the paper's method ({} against {}, {})",
                row.path,
                row.vs_paper.unwrap_or(f64::NAN),
                si_time(row.timing.median_s),
                si_time(row.timing.median_s / row.vs_paper.unwrap_or(f64::NAN)),
                row.shape.split(", files").next().unwrap_or(&row.shape),
            )?;
        }
        writeln!(
            f,
            "median of the runs after a warm-up, spread = (max - min) / 2; limit = the roofline's time bound (flops at the GEMM peak or bytes at the copy bandwidth, the larger) over the median; vs cpu = the CPU path's median over this row's (> 1: faster than the CPU). {:.1} s in all.",
            self.seconds
        )
    }
}
