//! Scaling curves of the reconstruction: the in-memory solve (shared inverses, gather,
//! multiply, flagged texels; no files) against texels per side and against rank, on the
//! CPU (faer) and on the GPU adapter, as JSON and a PNG plot.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use super::{counts, BenchError};
use crate::capture::Kind;
use crate::gpu::{AdapterChoice, GpuContext, Reconstructor};
use crate::solve::{reconstruct_cpu, SampleMap, PAPER_LAMBDA};

/// One point of a curve.
#[derive(Clone, Debug, Serialize)]
pub struct Point {
    /// Texels per side.
    pub side: usize,
    /// Basis rank per channel.
    pub rank: usize,
    /// `faer` or `wgsl`.
    pub path: String,
    /// Seconds (best of the runs).
    pub seconds: f64,
    /// GFLOP/s of the multiplies at that time.
    pub gflops: f64,
}

/// Both sweeps.
#[derive(Clone, Debug, Serialize)]
pub struct Scaling {
    /// Device preset the sample counts come from.
    pub device: String,
    /// The GPU adapter, if one ran.
    pub adapter: Option<String>,
    /// Rank of the texel sweep.
    pub rank_of_texel_sweep: usize,
    /// Texels per side of the rank sweep.
    pub side_of_rank_sweep: usize,
    /// Time against texels.
    pub by_texels: Vec<Point>,
    /// Time against rank.
    pub by_rank: Vec<Point>,
}

/// Settings of the sweeps.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// Texels per side of the texel sweep.
    pub sides: Vec<usize>,
    /// Ranks of the rank sweep.
    pub ranks: Vec<usize>,
    /// Rank held fixed in the texel sweep.
    pub rank: usize,
    /// Side held fixed in the rank sweep.
    pub side: usize,
    /// Device preset or file.
    pub device: String,
    /// Runs per point (best is kept).
    pub runs: usize,
    /// Skip the GPU.
    pub cpu_only: bool,
}

impl Default for Sweep {
    fn default() -> Self {
        Self {
            sides: vec![32, 64, 128, 256, 512],
            ranks: vec![64, 128, 256, 512],
            rank: 128,
            side: 128,
            device: "tac7-30".into(),
            runs: 2,
            cpu_only: false,
        }
    }
}

/// The sweep's sizes against the benchmark's bounds ([`crate::limits::MAX_BENCH_SIDE`],
/// [`crate::limits::MAX_BENCH_RANK`]), before anything is made; [`run`] checks them too.
pub fn check(s: &Sweep) -> Result<(), BenchError> {
    let ranks: Vec<usize> = s.ranks.iter().copied().chain([s.rank]).collect();
    super::check_bounds(&s.sides, &ranks, "bench scaling: rank")
}

/// Runs both sweeps; `progress(message)` before each point.
pub fn run(s: &Sweep, progress: &mut dyn FnMut(&str)) -> Result<Scaling, BenchError> {
    check(s)?;
    let entries = crate::fixtures::device_layout(&s.device)?;
    let ny = entries.len();
    let nc = entries.iter().filter(|e| e.kind == Kind::Rgb).count();
    let ctx = if s.cpu_only {
        None
    } else {
        GpuContext::new(AdapterChoice::Any).ok()
    };
    let mut point = |side: usize, rank: usize| -> Result<Vec<Point>, BenchError> {
        let basis = crate::fixtures::random_basis(rank);
        let sampling = SampleMap::new(&entries, &basis).map_err(BenchError::from)?;
        let stack = super::stages::random_stack(&entries, side * side);
        let flops = counts::reconstruct(side * side, 0, ny, nc, [rank; 3])
            .flops
            .unwrap_or(0.0);
        let mut out = Vec::new();
        let best = |f: &mut dyn FnMut() -> Result<(), BenchError>| -> Result<f64, BenchError> {
            let mut best = f64::INFINITY;
            for _ in 0..s.runs.max(1) {
                let t = Instant::now();
                f()?;
                best = best.min(t.elapsed().as_secs_f64());
            }
            Ok(best)
        };
        progress(&format!(
            "scaling: {side} x {side} texels, rank {rank}, faer"
        ));
        let secs = best(&mut || {
            reconstruct_cpu(
                &basis,
                &stack,
                &sampling,
                PAPER_LAMBDA,
                crate::reconstruct::CPU_CHUNK_TEXELS,
            )
            .map(|_| ())
            .map_err(BenchError::from)
        })?;
        out.push(Point {
            side,
            rank,
            path: "faer".into(),
            seconds: secs,
            gflops: flops / secs / 1e9,
        });
        if let Some(c) = &ctx {
            progress(&format!(
                "scaling: {side} x {side} texels, rank {rank}, WGSL"
            ));
            let rec = Reconstructor::new(&c.device, &c.queue, &basis);
            let secs = best(&mut || {
                rec.reconstruct(&stack, &sampling, PAPER_LAMBDA, &mut |_| {})
                    .map(|_| ())
                    .map_err(BenchError::from)
            })?;
            out.push(Point {
                side,
                rank,
                path: "wgsl".into(),
                seconds: secs,
                gflops: flops / secs / 1e9,
            });
        }
        Ok(out)
    };
    let mut by_texels = Vec::new();
    for &side in &s.sides {
        by_texels.extend(point(side, s.rank)?);
    }
    let mut by_rank = Vec::new();
    for &rank in &s.ranks {
        by_rank.extend(point(s.side, rank)?);
    }
    Ok(Scaling {
        device: s.device.clone(),
        adapter: ctx.as_ref().map(|c| c.describe()),
        rank_of_texel_sweep: s.rank,
        side_of_rank_sweep: s.side,
        by_texels,
        by_rank,
    })
}

/// Writes `scaling.json` into `dir` (atomically), creating the folder; the caller
/// draws the plot (`figure::scaling_plot`), so the harness only measures.
pub fn write(s: &Scaling, dir: &Path) -> Result<(), BenchError> {
    crate::output::work_folder(dir).map_err(BenchError::from)?;
    crate::output::write_json(&dir.join("scaling.json"), s).map_err(BenchError::from)
}
