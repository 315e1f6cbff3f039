//! A capture folder and a basis to a reconstructed BTF in one call, on the backend asked
//! for.

use rayon::prelude::*;

use super::{
    reconstruct_cpu_chunks, to_btf, ChunkSink, Coefficients, FlaggedCounts, Lambda, Sampling,
    SolveError, Stack,
};
use crate::basis::Basis;
use crate::capture::Capture;
use crate::formats::dfmf::{FactorizedBtf, Scalar, StreamWriter};
use crate::gpu::{AdapterChoice, GpuContext, Reconstructor};

/// Texels gathered at a time by the CPU path.
pub const CPU_CHUNK_TEXELS: usize = 16384;

/// Where the per-texel work runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// A hardware GPU when one is present, else the faer CPU path (a CPU Vulkan driver is
    /// slower than faer, so it is not picked).
    Auto,
    /// The WGSL kernels on any adapter, lavapipe included.
    Gpu,
    /// The faer reference.
    Cpu,
}

/// The result of [`reconstruct_capture`].
pub struct Reconstruction {
    /// The reconstructed BTF (basis as `U`, coefficients as `SxV`).
    pub btf: FactorizedBtf,
    /// Texels solved on their own (some sample invalid), per channel.
    pub flagged: [FlaggedCounts; 3],
    /// What ran: "cpu (faer)" or the adapter's description.
    pub backend: String,
    /// Why `Auto` fell back to the CPU, if it did.
    pub notice: Option<String>,
    /// The sample mapping.
    pub sampling: Sampling,
}

/// Loads every image of a capture (in parallel) into a [`Stack`].
pub fn load_stack(capture: &Capture) -> Result<Stack, SolveError> {
    let images = (0..capture.len())
        .into_par_iter()
        .map(|i| capture.load(i))
        .collect::<Result<Vec<_>, _>>()?;
    Stack::new(images)
}

/// What a streamed reconstruction reports.
pub struct StreamedReconstruction {
    /// Texels solved on their own (some sample invalid), per channel.
    pub flagged: [FlaggedCounts; 3],
    /// What ran: "cpu (faer)" or the adapter's description.
    pub backend: String,
    /// Why `Auto` fell back to the CPU, if it did.
    pub notice: Option<String>,
    /// The sample mapping.
    pub sampling: Sampling,
}

/// Runs the per-texel work on the chosen backend, chunk by chunk into `sink`.
fn run(
    basis: &Basis,
    stack: &Stack,
    sampling: &Sampling,
    lambda: Lambda,
    backend: Backend,
    progress: &mut dyn FnMut(usize),
    sink: &mut ChunkSink<'_>,
) -> Result<([FlaggedCounts; 3], String, Option<String>), SolveError> {
    let (mut notice, mut ctx) = (None, None);
    match backend {
        Backend::Cpu => {}
        Backend::Gpu => ctx = Some(GpuContext::new(AdapterChoice::Any)?),
        Backend::Auto => match GpuContext::new(AdapterChoice::Hardware) {
            Ok(c) => ctx = Some(c),
            Err(e) => notice = Some(format!("{e}; using the CPU (faer) path")),
        },
    }
    match &ctx {
        Some(c) => {
            let rec = Reconstructor::new(&c.device, &c.queue, basis);
            let counts = rec.reconstruct_chunks(stack, sampling, lambda, progress, sink)?;
            Ok((counts, c.describe(), notice))
        }
        None => {
            let mut done = 0;
            let counts = reconstruct_cpu_chunks(
                basis,
                stack,
                sampling,
                lambda,
                CPU_CHUNK_TEXELS,
                &mut |t0, chunk| {
                    done = t0 + chunk[0].ncols();
                    sink(t0, chunk)?;
                    progress(done);
                    Ok(())
                },
            )?;
            Ok((counts, "cpu (faer)".to_string(), notice))
        }
    }
}

/// Reconstructs a capture straight into a `.btf` file: coefficients stream to the DFMF
/// writer chunk by chunk, so host memory holds the images and one chunk, not the result.
/// The file appears only when complete.
pub fn reconstruct_capture_to_file(
    basis: &Basis,
    capture: &Capture,
    lambda: Lambda,
    backend: Backend,
    scalar: Scalar,
    out: &std::path::Path,
    progress: &mut dyn FnMut(usize),
) -> Result<StreamedReconstruction, SolveError> {
    lambda.check()?;
    let sampling = Sampling::new(&capture.manifest.images, basis)?;
    let stack = load_stack(capture)?;
    let m = &capture.manifest;
    let empty: [Coefficients; 3] =
        [0, 1, 2].map(|c| faer::Mat::<f32>::zeros(basis.channels[c].rank(), 0));
    let skeleton = to_btf(basis, m.width, m.height, &empty, scalar);
    let mut writer = StreamWriter::create(out, &skeleton)?;
    let (flagged, backend, notice) = run(
        basis,
        &stack,
        &sampling,
        lambda,
        backend,
        progress,
        &mut |t0, chunk| {
            for (c, coef) in chunk.iter().enumerate() {
                let (k, n) = (coef.nrows(), coef.ncols());
                let mut values = Vec::with_capacity(k * n);
                for i in 0..n {
                    values.extend(coef.col(i).iter().copied());
                }
                writer.write_texels(c, t0, &values)?;
            }
            Ok(())
        },
    )?;
    writer.finish()?;
    Ok(StreamedReconstruction {
        flagged,
        backend,
        notice,
        sampling,
    })
}

/// Reconstructs a capture with a basis: maps the images to the basis directions, loads
/// them, solves every texel, and returns the BTF in memory.
pub fn reconstruct_capture(
    basis: &Basis,
    capture: &Capture,
    lambda: Lambda,
    backend: Backend,
    scalar: Scalar,
    progress: &mut dyn FnMut(usize),
) -> Result<Reconstruction, SolveError> {
    lambda.check()?;
    let sampling = Sampling::new(&capture.manifest.images, basis)?;
    let stack = load_stack(capture)?;
    let ranks = [0, 1, 2].map(|c| basis.channels[c].rank());
    let mut name = String::new();
    let mut notice = None;
    let (coef, flagged) = super::assemble(ranks, stack.texels, |sink| {
        let (counts, n, no) = run(basis, &stack, &sampling, lambda, backend, progress, sink)?;
        name = n;
        notice = no;
        Ok(counts)
    })?;
    drop(stack);
    let m = &capture.manifest;
    let btf = to_btf(basis, m.width, m.height, &coef, scalar);
    Ok(Reconstruction {
        btf,
        flagged,
        backend: name,
        notice,
        sampling,
    })
}
