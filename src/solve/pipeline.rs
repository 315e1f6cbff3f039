//! A capture folder and a basis to a reconstructed BTF in one call, on the backend asked
//! for.

use rayon::prelude::*;

use super::{reconstruct_cpu, to_btf, FlaggedCounts, Lambda, Sampling, SolveError, Stack};
use crate::basis::Basis;
use crate::capture::Capture;
use crate::formats::dfmf::{FactorizedBtf, Scalar};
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

/// Reconstructs a capture with a basis: maps the images to the basis directions, loads
/// them, solves every texel, and returns the BTF.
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
    let (mut notice, mut ctx) = (None, None);
    match backend {
        Backend::Cpu => {}
        Backend::Gpu => ctx = Some(GpuContext::new(AdapterChoice::Any)?),
        Backend::Auto => match GpuContext::new(AdapterChoice::Hardware) {
            Ok(c) => ctx = Some(c),
            Err(e) => notice = Some(format!("{e}; using the CPU (faer) path")),
        },
    }
    let (coef, flagged, name) = match &ctx {
        Some(c) => {
            let rec = Reconstructor::new(&c.device, &c.queue, basis);
            let (coef, flagged) = rec.reconstruct(&stack, &sampling, lambda, progress)?;
            (coef, flagged, c.describe())
        }
        None => {
            let (coef, flagged) =
                reconstruct_cpu(basis, &stack, &sampling, lambda, CPU_CHUNK_TEXELS)?;
            progress(stack.texels);
            (coef, flagged, "cpu (faer)".to_string())
        }
    };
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
