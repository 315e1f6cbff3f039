//! Reconstruction end to end, above both backends: a capture folder and a class basis to
//! a reconstructed BTF, in memory or streamed into a `.btf` file.
//!
//! [`crate::solve`] states the problem (sampling, shared inverse, CPU reference, flagged
//! texels) and [`crate::gpu`] runs it as WGSL kernels; this module picks the backend
//! ([`Backend`]) and drives either through one interface, `ChunkSolver`, which the faer
//! path (`CpuSolver`) and [`crate::gpu::Reconstructor`] implement.

use rayon::prelude::*;
use thiserror::Error;

use crate::basis::Basis;
use crate::capture::Capture;
use crate::directions::SamplingRule;

mod provenance;
mod sidecar;
mod solver;
pub mod tile;

use crate::formats::dfmf::{FactorizedBtf, StreamWriter};
use crate::formats::Scalar;
use crate::gpu::{AdapterChoice, GpuContext, GpuError, Reconstructor};
use crate::solve::{
    choose_lambda, to_btf, ChunkSink, Coefficients, FlaggedCounts, Lambda, LambdaChoice,
    LambdaSetting, SampleMap, SolveError, Stack,
};
pub use provenance::{
    reconstruct_files, sidecar_path, BasisProvenance, CaptureProvenance, LambdaProvenance,
    Provenance, SamplingProvenance,
};
pub use sidecar::{curve_from_sidecar, sidecar_curve};
use solver::*;
pub(crate) use solver::{Block, ChunkSolver, CpuSolver};
pub use tile::{merge_tiles, MergeReport, Tile, TileProvenance};

/// Errors of a reconstruction run.
#[derive(Debug, Error)]
pub enum ReconstructError {
    /// The problem (directions, lambda, singular normal equations, image sizes).
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// The output would not fit the disk.
    #[error(transparent)]
    TooLarge(#[from] crate::limits::TooLarge),
    /// A GPU failure.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The capture could not be read.
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    /// The output could not be written.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// The basis could not be read.
    #[error(transparent)]
    Basis(#[from] crate::basis::BasisError),
    /// An output path is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A tile that cannot be made or merged.
    #[error("{path}: {message}")]
    Tile { path: String, message: String },
    /// A provenance sidecar that cannot be read back.
    #[error("{path}: {message}")]
    Sidecar { path: String, message: String },
    /// The carrier model ([`crate::residual`]) failed.
    #[error(transparent)]
    Residual(#[from] crate::residual::ResidualError),
}

/// Texels gathered at a time by the CPU path.
pub(crate) const CPU_CHUNK_TEXELS: usize = 4096;

/// Where the per-texel work runs (also the command line's `--backend`, whose values are
/// these names in lowercase).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Backend {
    /// A hardware GPU when one is present, else the faer CPU path (a CPU Vulkan driver is
    /// slower than faer, so it is not picked).
    Auto,
    /// The WGSL kernels on any adapter, lavapipe included.
    Gpu,
    /// The faer reference.
    Cpu,
}

impl Backend {
    /// The one place a backend becomes a device: `Cpu` none, `Gpu` any adapter (an
    /// error when there is none), `Auto` a hardware GPU or none, with the notice saying
    /// why the CPU (faer) path is taken. Reconstruction prints the notice, `render`
    /// reports the device it decoded on.
    pub fn context(self) -> Result<(Option<GpuContext>, Option<String>), GpuError> {
        Ok(match self {
            Backend::Cpu => (None, None),
            Backend::Gpu => (Some(GpuContext::new(AdapterChoice::Any)?), None),
            Backend::Auto => match GpuContext::new(AdapterChoice::Hardware) {
                Ok(c) => (Some(c), None),
                Err(e) => (None, Some(format!("{e}; using the CPU (faer) path"))),
            },
        })
    }
}

/// How a capture is reconstructed: the weights, the sampling, where the work runs and
/// the precision of the written factors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Options {
    /// Given weights or the automatic choice (the default).
    pub lambda: LambdaSetting,
    /// How capture directions map onto the basis directions (default: barycentric
    /// interpolation, `docs/method.md#interpolated-sampling`).
    pub sampling: SamplingRule,
    /// Where the per-texel work runs.
    pub backend: Backend,
    /// Scalar type of the written factors.
    pub scalar: Scalar,
    /// Also compute the confidence map ([`crate::solve::confidence`](mod@crate::solve::confidence)) into the report.
    pub confidence: bool,
    /// Reconstruct only this texel tile (a block of whole rows); the weights and the
    /// confidence map still come from the whole capture.
    pub tile: Option<Tile>,
    /// Pin the GPU multiply kernel (`None`: the adapter's choice, tuned once and cached,
    /// [`crate::gpu::tune`]). Recorded in the sidecar's backend.
    pub kernel: Option<crate::gpu::matmul::Kernel>,
    /// Bytes of image planes read and solved at a time ([`BLOCK_BYTES`] by default): the
    /// peak host memory is about two blocks, whatever the capture's size.
    pub block_bytes: usize,
    /// How the samples are weighted in the fit (set from the sample rows, the same for
    /// every tile).
    pub weighting: crate::solve::Weighting,
    /// What the fit shrinks toward ([`crate::solve::Prior`]).
    pub prior: crate::solve::Prior,
    /// The tap anchors' weight `kappa` in `[0, 1)` ([`SampleMap::spread_gram`]; 0: none).
    pub anchor: f64,
    /// Under [`crate::solve::Prior::Carrier`]: the carrier's components per channel in the
    /// written BTF ([`crate::residual`]'s factors).
    pub carrier_rank: usize,
    /// Under [`crate::solve::Prior::Carrier`] with the lobe-refined carrier: how much of the
    /// free-normal carrier is mixed in by view zenith ([`crate::residual::NormalBlend`];
    /// [`crate::residual::NormalBlend::OFF`]: none).
    pub normal_blend: crate::residual::NormalBlend,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            lambda: LambdaSetting::Auto(crate::solve::AutoLambda::default()),
            sampling: SamplingRule::default(),
            backend: Backend::Auto,
            scalar: Scalar::F16,
            confidence: false,
            tile: None,
            kernel: None,
            block_bytes: BLOCK_BYTES,
            weighting: crate::solve::Weighting::default(),
            prior: crate::solve::Prior::default(),
            anchor: 0.0,
            carrier_rank: crate::residual::DEFAULT_CARRIER_RANK,
            normal_blend: crate::residual::DEFAULT_NORMAL_BLEND,
        }
    }
}

/// The result of [`reconstruct_capture`]: the BTF in memory and the same report a
/// streamed reconstruction gives.
pub struct Reconstruction {
    /// The reconstructed BTF (basis as `U`, coefficients as `SxV`).
    pub btf: FactorizedBtf,
    /// What ran and how (flagged texels, backend, sampling, lambda, warnings).
    pub report: StreamedReconstruction,
}

/// Loads every image of a capture (in parallel) into a [`Stack`].
pub fn load_stack(capture: &Capture) -> Result<Stack, ReconstructError> {
    let rows: Vec<usize> = (0..capture.manifest.height).collect();
    load_rows(capture, &rows)
}

/// Loads the listed texel rows (strictly increasing) of every image, in parallel, into a
/// [`Stack`] of `width * rows.len()` texels; only the file blocks holding those rows are
/// read.
pub fn load_rows(capture: &Capture, rows: &[usize]) -> Result<Stack, ReconstructError> {
    let images = (0..capture.len())
        .into_par_iter()
        .map(|i| capture.load_rows(i, rows))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Stack {
        texels: capture.manifest.width * rows.len(),
        images,
    })
}

/// Bytes of image planes one row block holds at most, by default: the images are read,
/// solved and written a block at a time, so host memory is bounded by a few blocks
/// whatever the capture's size.
pub const BLOCK_BYTES: usize = 256 << 20;

/// Texel rows per block so that one block's image planes (f32) take at most `bytes`
/// (at least one row).
pub fn block_rows(capture: &Capture, bytes: usize) -> usize {
    let m = &capture.manifest;
    let planes: usize = m.images.iter().map(|e| e.kind.channel_names().len()).sum();
    let per_row = (m.width * planes * std::mem::size_of::<f32>()).max(1);
    (bytes / per_row).clamp(1, m.height.max(1))
}

/// The texel rows the automatic weights and the confidence map are computed from: rows
/// spread evenly over the capture, enough for 8 candidates per texel of the larger of the
/// two samples. The same rows for every tile of a capture, so tiles share the weights, and
/// the only rows read before the solve, so a capture larger than memory is never held.
pub fn sample_rows(width: usize, height: usize, texels: usize) -> Vec<usize> {
    let want = 8 * texels.max(1);
    let n = want.div_ceil(width.max(1)).clamp(1, height.max(1));
    (0..n).map(|i| ((2 * i + 1) * height) / (2 * n)).collect()
}

/// What a reconstruction reports (streamed into a file, or in memory through
/// [`Reconstruction::report`]).
pub struct StreamedReconstruction {
    /// Texels solved on their own (some sample invalid), per channel.
    pub flagged: [FlaggedCounts; 3],
    /// Row blocks the capture was read in ([`Options::block_bytes`]).
    pub blocks: usize,
    /// What ran: "cpu (faer)" or the adapter's description.
    pub backend: String,
    /// Why `Auto` fell back to the CPU, if it did.
    pub notice: Option<String>,
    /// The sample mapping.
    pub sampling: SampleMap,
    /// What the user should know about the result (e.g. no color samples).
    pub warnings: Vec<String>,
    /// The weights used.
    pub lambda: Lambda,
    /// How they were chosen, when automatically.
    pub lambda_choice: Option<LambdaChoice>,
    /// The confidence map, when [`Options::confidence`] asked for it.
    pub confidence: Option<crate::solve::Confidence>,
    /// The tile reconstructed, when [`Options::tile`] asked for one.
    pub tile: Option<TileProvenance>,
    /// Where the time went: sampling, load, lambda, confidence (when asked), device setup,
    /// solve (shared inverse, gather, multiply, flagged texels) and write (seconds).
    pub seconds: Vec<(String, f64)>,
}

/// Warnings about a capture and its sampling: no rgb images (no color), and images listed
/// twice (their samples count twice).
pub fn warnings(capture: &Capture, sampling: &SampleMap) -> Vec<String> {
    let mut w = capture.repeated_file_warnings();
    if sampling.len(1) == 0 {
        w.push(
            "the capture has no rgb images: the color channels U and V have no samples and are reconstructed as zero (a gray BTF)"
                .to_string(),
        );
    }
    w
}

/// The weights of a setting: given ones checked, automatic ones chosen from the whole
/// capture.
pub fn resolve_lambda(
    setting: LambdaSetting,
    basis: &Basis,
    stack: &Stack,
    sampling: &SampleMap,
) -> Result<(Lambda, Option<LambdaChoice>), ReconstructError> {
    match setting {
        LambdaSetting::Given(l) => {
            l.check()?;
            Ok((l, None))
        }
        LambdaSetting::Auto(opts) => {
            let choice = choose_lambda(basis, stack, sampling, &opts)?;
            Ok((choice.lambda, Some(choice)))
        }
    }
}

/// Makes the solver of a backend: the GPU reconstructor (its kernel tuned or pinned) or
/// the faer path; `Auto` falls back to the CPU with a notice.
fn make_solver<'a>(
    basis: &'a Basis,
    ctx: &'a Option<GpuContext>,
    kernel: Option<crate::gpu::matmul::Kernel>,
) -> Result<Box<dyn ChunkSolver + 'a>, ReconstructError> {
    Ok(match ctx {
        Some(c) => {
            let rec = Reconstructor::try_with_options(
                &c.device,
                &c.queue,
                basis,
                crate::gpu::ReconstructorOptions {
                    kernel,
                    ..Default::default()
                },
            )?;
            let choice = rec.kernel_choice();
            let adapter = format!(
                "{}, kernel {} ({:?})",
                c.describe(),
                choice.kernel,
                choice.source
            );
            Box::new(GpuSolver { rec, adapter })
        }
        None => Box::new(CpuSolver {
            basis,
            chunk_texels: CPU_CHUNK_TEXELS,
        }),
    })
}

/// Reads rows `rows` of the capture a block at a time on a loader thread, while the chosen
/// backend solves the block before and `sink` takes its chunks: at most two blocks of
/// images are held. Output texel indices count from the first of `rows`.
#[allow(clippy::too_many_arguments)] // the problem, the rows, the backend, the outputs
fn run(
    basis: &Basis,
    capture: &Capture,
    sampling: &SampleMap,
    lambda: Lambda,
    rows: std::ops::Range<usize>,
    options: &Options,
    progress: &mut dyn FnMut(usize),
    sink: &mut ChunkSink<'_, ReconstructError>,
) -> Result<Ran, ReconstructError> {
    let start = std::time::Instant::now();
    let (ctx, notice) = options.backend.context()?;
    let solver = make_solver(basis, &ctx, options.kernel)?;
    let device_s = start.elapsed().as_secs_f64();
    let width = capture.manifest.width;
    let per = block_rows(capture, options.block_bytes);
    let (first, end) = (rows.start, rows.end);
    let blocks: Vec<Vec<usize>> = rows
        .step_by(per)
        .map(|y| (y..(y + per).min(end)).collect())
        .collect();
    // The sink's own time (writing or collecting the coefficients), apart from the solve.
    let (mut sink_s, mut wait_s) = (0.0, 0.0);
    let mut timed = |t0: usize, chunk: [Coefficients; 3]| {
        let t = std::time::Instant::now();
        let r = sink(t0, chunk);
        sink_s += t.elapsed().as_secs_f64();
        r
    };
    let t = std::time::Instant::now();
    let block_count = blocks.len();
    let (counts, load_s) = std::thread::scope(|scope| {
        // A rendezvous channel: the loader reads block i + 1 while block i is solved.
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Block, ReconstructError>>(0);
        let loader = scope.spawn(move || {
            let mut busy = 0.0;
            for rows in blocks {
                let t = std::time::Instant::now();
                let block = load_rows(capture, &rows).map(|stack| Block {
                    t0: (rows[0] - first) * width,
                    stack,
                });
                busy += t.elapsed().as_secs_f64();
                let failed = block.is_err();
                if tx.send(block).is_err() || failed {
                    break;
                }
            }
            busy
        });
        let mut iter = std::iter::from_fn(|| {
            let t = std::time::Instant::now();
            let block = rx.recv().ok();
            wait_s += t.elapsed().as_secs_f64();
            block
        });
        let counts = solver.solve_blocks(sampling, lambda, &mut iter, progress, &mut timed);
        // Dropping the receiver stops a loader still reading after an error.
        drop(rx);
        let load_s = loader
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p));
        (counts, load_s)
    });
    let solved = counts?;
    let solve_s = t.elapsed().as_secs_f64() - sink_s - wait_s;
    let mut seconds = vec![
        ("device".into(), device_s),
        ("load".into(), load_s),
        ("load wait".into(), wait_s),
        ("solve".into(), solve_s),
    ];
    seconds.extend(
        solved
            .seconds
            .into_iter()
            .map(|(k, v)| (format!("solve: {k}"), v)),
    );
    seconds.push(("write".into(), sink_s));
    Ok(Ran {
        counts: solved.counts,
        blocks: block_count,
        backend: solver.describe(),
        notice,
        seconds,
    })
}

/// What [`run`] did.
struct Ran {
    counts: [FlaggedCounts; 3],
    /// Row blocks read.
    blocks: usize,
    backend: String,
    notice: Option<String>,
    /// Seconds: device setup, loading the blocks (overlapped with the solve) and the time
    /// the solve waited for them, the solve (inverse, gather, multiply, flagged texels),
    /// and the sink (writing the coefficients).
    seconds: Vec<(String, f64)>,
}

/// A problem ready to solve: the sampling, the rows and the resolved weights.
struct Prepared {
    /// Width and height of the output (a tile's rows only).
    size: (usize, usize),
    /// The rows reconstructed.
    rows: std::ops::Range<usize>,
    /// The tile, when one was asked for.
    tile: Option<Tile>,
    sampling: SampleMap,
    lambda: Lambda,
    lambda_choice: Option<LambdaChoice>,
    confidence: Option<crate::solve::Confidence>,
    /// Seconds per preparation stage.
    seconds: Vec<(String, f64)>,
}

/// Maps the capture, checks the tile and resolves the weights (and the confidence map)
/// from the sample rows ([`sample_rows`]); given weights are checked before any image is
/// read.
fn prepare(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
) -> Result<Prepared, ReconstructError> {
    if let LambdaSetting::Given(l) = options.lambda {
        l.check()?;
    }
    let mut seconds = Vec::new();
    let mut t = std::time::Instant::now();
    let mut lap = |name: &str, t: &mut std::time::Instant| {
        seconds.push((name.to_string(), t.elapsed().as_secs_f64()));
        *t = std::time::Instant::now();
    };
    let mut sampling = SampleMap::with_rule(&capture.manifest.images, basis, options.sampling)?;
    sampling.set_prior(basis, options.prior)?;
    sampling.anchor = options.anchor;
    lap("sampling", &mut t);
    let weighted = options.weighting != crate::solve::Weighting::Uniform;
    let (w, h) = (capture.manifest.width, capture.manifest.height);
    let (mut rows, mut tile) = (0..h, None);
    if let Some(t) = options.tile {
        let (y0, y1) = t.rows(h);
        if y1 <= y0 || t.count > h {
            return Err(ReconstructError::Tile {
                path: capture.dir.display().to_string(),
                message: format!(
                    "tile {}/{}: a capture {h} texel rows high splits into at most {h} tiles",
                    t.index, t.count
                ),
            });
        }
        rows = y0..y1;
        tile = Some(t);
    }
    let (mut lambda, mut lambda_choice, mut confidence) = (None, None, None);
    if let LambdaSetting::Given(l) = options.lambda {
        lambda = Some(l);
    }
    if lambda.is_none() || options.confidence || weighted {
        let want = match options.lambda {
            LambdaSetting::Auto(o) => o.texels,
            LambdaSetting::Given(_) => 0,
        }
        .max(crate::solve::confidence::NOISE_TEXELS);
        let sample = load_rows(capture, &sample_rows(w, h, want))?;
        lap("sample rows", &mut t);
        sampling.weigh(&sample, options.weighting);
        let (l, choice) = resolve_lambda(options.lambda, basis, &sample, &sampling)?;
        if choice.is_some() {
            lap("lambda", &mut t);
        }
        (lambda, lambda_choice) = (Some(l), choice);
        if options.confidence {
            confidence = Some(crate::solve::confidence(basis, &sample, &sampling, l)?);
            lap("confidence", &mut t);
        }
    }
    let lambda = lambda.expect("given or chosen");
    Ok(Prepared {
        seconds,
        size: (w, rows.len()),
        rows,
        tile,
        sampling,
        lambda,
        lambda_choice,
        confidence,
    })
}

impl Prepared {
    /// The report of the solved problem.
    fn report(self, capture: &Capture, ran: Ran) -> StreamedReconstruction {
        let mut seconds = self.seconds;
        seconds.extend(ran.seconds);
        let rows = self.rows.clone();
        StreamedReconstruction {
            flagged: ran.counts,
            blocks: ran.blocks,
            backend: ran.backend,
            notice: ran.notice,
            seconds,
            warnings: warnings(capture, &self.sampling),
            sampling: self.sampling,
            lambda: self.lambda,
            lambda_choice: self.lambda_choice,
            confidence: self.confidence,
            tile: self.tile.map(|t| TileProvenance {
                index: t.index,
                count: t.count,
                rows: [rows.start, rows.end],
                height: capture.manifest.height,
                sha256: String::new(),
            }),
        }
    }
}

/// Reconstructs a capture straight into a `.btf` file: the images are read a row block at
/// a time on one thread, solved on the chosen backend, and the coefficients written on a
/// third, so host memory holds two blocks of images and a few chunks, whatever the
/// capture's size, and reading, solving and writing overlap. The file appears only when
/// complete.
pub(crate) fn reconstruct_capture_to_file(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
    out: &std::path::Path,
    progress: &mut dyn FnMut(usize),
) -> Result<StreamedReconstruction, ReconstructError> {
    check_basis_kind(basis, options.prior)?;
    if options.prior == crate::solve::Prior::Carrier {
        // The file's size at most (the carrier may keep fewer components), checked first.
        let k: u64 = basis
            .channels
            .iter()
            .map(|c| (c.rank() + options.carrier_rank) as u64)
            .sum();
        let texels = (capture.manifest.width * capture.manifest.height) as u64;
        let bytes = (basis.rows() as u64 + texels) * k * options.scalar.size() as u64;
        crate::limits::check_disk("the reconstruction's .btf", out, bytes)?;
        let r = carrier(basis, capture, options, progress)?;
        let t = std::time::Instant::now();
        r.btf.write(out)?;
        let mut report = r.report;
        report
            .seconds
            .push(("write".into(), t.elapsed().as_secs_f64()));
        return Ok(report);
    }
    let p = prepare(basis, capture, options)?;
    // The file's factors: U (rows x k) and the coefficients (texels x k), per channel.
    let k: u64 = basis.channels.iter().map(|c| c.rank() as u64).sum();
    let texels = (p.size.0 * p.size.1) as u64;
    let bytes = (basis.rows() as u64 + texels) * k * options.scalar.size() as u64;
    crate::limits::check_disk("the reconstruction's .btf", out, bytes)?;
    let (ran, written) = std::thread::scope(|scope| {
        // One chunk waits while the writer writes the one before (or creates the file,
        // header and basis, while the first chunk is solved).
        let (tx, rx) = std::sync::mpsc::sync_channel::<(usize, [Coefficients; 3])>(1);
        let size = p.size;
        let handle = scope.spawn(move || -> Result<(StreamWriter, f64), ReconstructError> {
            let t = std::time::Instant::now();
            let skeleton = crate::solve::btf_skeleton(basis, size.0, size.1, options.scalar);
            let u = [0, 1, 2].map(|c| basis.channels[c].u.as_ref());
            let writer = StreamWriter::create_with_u(out, &skeleton, &u)?;
            let (mut writer, mut busy, mut values) =
                (writer, t.elapsed().as_secs_f64(), Vec::new());
            for (t0, chunk) in rx {
                let t = std::time::Instant::now();
                for (c, coef) in chunk.iter().enumerate() {
                    values.clear();
                    for i in 0..coef.ncols() {
                        values.extend(coef.col(i).iter().copied());
                    }
                    writer.write_texels(c, t0, &values)?;
                }
                busy += t.elapsed().as_secs_f64();
            }
            Ok((writer, busy))
        });
        let ran = run(
            basis,
            capture,
            &p.sampling,
            p.lambda,
            p.rows.clone(),
            options,
            progress,
            // A send fails only when the writer stopped on an error, reported below.
            &mut |t0, chunk| {
                tx.send((t0, chunk)).map_err(|_| {
                    crate::output::OutputError::Io {
                        path: out.display().to_string(),
                        message: "the writer stopped".into(),
                    }
                    .into()
                })
            },
        );
        drop(tx);
        let written = handle
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p));
        (ran, written)
    });
    // The writer's error is the cause when both failed.
    let (writer, write_s) = written?;
    let mut ran = ran?;
    let t = std::time::Instant::now();
    writer.finish()?;
    // The solve's time handing chunks over is the wait for the writer.
    if let Some(w) = ran.seconds.iter_mut().find(|(k, _)| k == "write") {
        w.0 = "write wait".into();
    }
    ran.seconds
        .push(("write".into(), write_s + t.elapsed().as_secs_f64()));
    Ok(p.report(capture, ran))
}

/// Reconstructs a capture with a basis: maps the images to the basis directions, reads
/// them a row block at a time, solves every texel, and returns the BTF in memory.
///
/// Under [`crate::solve::Prior::Carrier`] (with a residual basis, `basis --residual`) this
/// is the carrier model ([`crate::residual::reconstruct_carrier`]): the BTF holds the
/// residual basis and the carrier's factors side by side, and the report's stages start
/// with the carrier's.
pub fn reconstruct_capture(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
    progress: &mut dyn FnMut(usize),
) -> Result<Reconstruction, ReconstructError> {
    check_basis_kind(basis, options.prior)?;
    if options.prior == crate::solve::Prior::Carrier {
        return carrier(basis, capture, options, progress);
    }
    solve_capture(basis, capture, options, progress)
}

/// The carrier model's reconstruction as a [`Reconstruction`]: its stages before the
/// residual solve's, the prior reported as the carrier.
fn carrier(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
    progress: &mut dyn FnMut(usize),
) -> Result<Reconstruction, ReconstructError> {
    let texels = capture.manifest.width * capture.manifest.height;
    let r = crate::residual::reconstruct_carrier(
        basis,
        capture,
        options,
        crate::residual::reconstruct::CarrierRank(options.carrier_rank),
        &mut |stage| {
            if stage == "carrier factors" {
                progress(texels)
            }
        },
    )?;
    let mut report = r.report;
    let solve = std::mem::take(&mut report.seconds);
    report.seconds = r
        .seconds
        .into_iter()
        .flat_map(|(name, s)| {
            if name == "residual solve" {
                solve.clone()
            } else {
                vec![(name, s)]
            }
        })
        .collect();
    report.sampling.prior = crate::solve::Prior::Carrier;
    Ok(Reconstruction { btf: r.btf, report })
}

/// Refuses a basis that does not go with the prior: a residual basis reconstructs only
/// under [`crate::solve::Prior::Carrier`], a class basis never does.
fn check_basis_kind(basis: &Basis, prior: crate::solve::Prior) -> Result<(), ReconstructError> {
    use crate::solve::Prior;
    match (&basis.residual, prior) {
        (Some(_), Prior::Zero | Prior::Mean) => Err(SolveError::BasisKind(format!(
            "the basis is a residual basis (`basis --residual`): it reconstructs only with the carrier prior (--prior carrier or auto), not --prior {}",
            prior.name()
        ))
        .into()),
        (None, Prior::Carrier) => Err(SolveError::BasisKind(
            "--prior carrier needs a residual basis: learn one with `btfgpu basis --residual --device DEVICE`, or reconstruct this class basis with --prior zero".into(),
        )
        .into()),
        _ => Ok(()),
    }
}

/// [`reconstruct_capture`] on the shared-inverse solver alone (no check of the basis's
/// kind: the carrier model solves its residual capture here).
pub(crate) fn solve_capture(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
    progress: &mut dyn FnMut(usize),
) -> Result<Reconstruction, ReconstructError> {
    let p = prepare(basis, capture, options)?;
    let ranks = [0, 1, 2].map(|c| basis.channels[c].rank());
    let mut ran = None;
    let (coef, flagged) = crate::solve::assemble(ranks, p.size.0 * p.size.1, |sink| {
        let r = run(
            basis,
            capture,
            &p.sampling,
            p.lambda,
            p.rows.clone(),
            options,
            progress,
            sink,
        )?;
        let counts = r.counts;
        ran = Some(r);
        Ok(counts)
    })?;
    let btf = to_btf(basis, p.size.0, p.size.1, &coef, options.scalar);
    let mut ran = ran.expect("run returned");
    ran.counts = flagged;
    Ok(Reconstruction {
        btf,
        report: p.report(capture, ran),
    })
}
