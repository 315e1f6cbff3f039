//! The reconstruct stage's data: a random basis and a random capture written once to the
//! work folder and reused, and one end-to-end run over them.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::basis::Basis;
use crate::capture::device::Device;
use crate::capture::{Capture, CaptureWriter};
use crate::formats::image::Image;
use crate::formats::Scalar;
use crate::reconstruct::{reconstruct_capture_to_file, Backend};

/// Settings of the reconstruction benchmark.
#[derive(Clone, Debug)]
pub(crate) struct ReconstructBench {
    /// Texels per side.
    pub size: usize,
    /// Basis rank per channel.
    pub rank: usize,
    /// Device preset or file.
    pub device: String,
    /// Folder for the generated basis and capture (reused when present).
    pub work: PathBuf,
}

/// Writes a random basis on the UBO2014 directions and a random capture of `device`,
/// unless they exist.
pub fn prepare(b: &ReconstructBench) -> Result<(PathBuf, PathBuf), super::BenchError> {
    crate::output::work_folder(&b.work)?;
    let basis_path = b.work.join(format!("random-k{}.basis", b.rank));
    if !basis_path.is_file() {
        crate::fixtures::random_basis(b.rank).save(&basis_path)?;
    }
    // The same basis marked as a residual basis, for the carrier reconstruction (its cost
    // does not depend on what the basis holds).
    for (path, carrier) in [
        (
            residual_basis_path(&basis_path),
            crate::residual::LINEAR_NORMALS,
        ),
        (lobe_basis_path(&basis_path), crate::residual::WARD_LOBE),
    ] {
        if !path.is_file() {
            let mut basis = crate::fixtures::random_basis(b.rank);
            basis.residual = Some(crate::residual::ResidualSpec {
                carrier: carrier.into(),
                radius: crate::residual::DEFAULT_RADIUS,
                device: b.device.clone(),
                photons: 2000.0,
                seed: 1,
                components: crate::residual::learn::TRAINING_COMPONENTS,
            });
            basis.save(&path)?;
        }
    }
    let cap = b.work.join(format!("{}-{}", b.device, b.size));
    if !cap.join(crate::capture::MANIFEST).is_file() {
        let _ = std::fs::remove_dir_all(&cap);
        let device = Device::by_name_or_file(&b.device)?;
        let configs = device.configurations();
        let mut w = CaptureWriter::new(&cap, b.size, b.size, Scalar::F16)?;
        let n = b.size * b.size;
        configs.par_iter().enumerate().try_for_each(|(i, c)| {
            let mut r = rand::rngs::StdRng::seed_from_u64(i as u64);
            let ch = c.kind.channel_names().len();
            let img = Image {
                width: b.size,
                height: b.size,
                channels: ch,
                data: (0..n * ch).map(|_| 0.05 + r.random::<f32>()).collect(),
            };
            w.write_file(&format!("img-{i:05}.exr"), c.kind, &img)
        })?;
        for (i, c) in configs.iter().enumerate() {
            w.push_entry(&format!("img-{i:05}.exr"), c.kind, c.view, c.light);
        }
        w.finish()?;
    }
    Ok((basis_path, cap))
}

/// The residual twin of the random basis at `basis` ([`prepare`] writes both).
pub(crate) fn residual_basis_path(basis: &Path) -> PathBuf {
    basis.with_extension("residual.basis")
}

/// The lobe-refined-carrier twin of the random basis at `basis` ([`prepare`] writes it).
pub(crate) fn lobe_basis_path(basis: &Path) -> PathBuf {
    basis.with_extension("lobe.basis")
}

/// The reconstruction methods `bench reconstruct` times side by side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Method {
    /// The paper's: nearest basis directions, the paper's lambda given, zero prior.
    Paper,
    /// `reconstruct`'s defaults with a class basis: automatic lambda, interpolated
    /// sampling.
    Default,
    /// `reconstruct`'s defaults with a residual basis: the carrier reconstruction
    /// ([`crate::residual::reconstruct_carrier`]), the residual basis of the same rank.
    Carrier,
    /// The same with the lobe-refined carrier ([`crate::residual::WARD_LOBE`]).
    Lobe,
}

impl Method {
    /// All, paper first.
    pub const ALL: [Method; 4] = [
        Method::Paper,
        Method::Default,
        Method::Carrier,
        Method::Lobe,
    ];

    /// In words, for the table.
    pub fn describe(self) -> &'static str {
        match self {
            Method::Paper => "paper's method (nearest, lambda given)",
            Method::Default => "default (automatic lambda, interpolated)",
            Method::Carrier => "carrier (residual basis; carrier fit, automatic lambda, interpolated, 64 carrier components)",
            Method::Lobe => "lobe-refined carrier (residual basis; closed-form fit and 3 nonlinear steps with the normals held, automatic lambda, interpolated, 64 carrier components)",
        }
    }

    /// The options (f16 factors, as `reconstruct` writes by default).
    pub fn options(self, backend: Backend) -> crate::reconstruct::Options {
        let base = crate::reconstruct::Options {
            backend,
            scalar: Scalar::F16,
            ..Default::default()
        };
        match self {
            Method::Paper => crate::reconstruct::Options {
                lambda: crate::solve::PAPER_LAMBDA.into(),
                sampling: crate::directions::SamplingRule::Nearest,
                ..base
            },
            Method::Default => base,
            Method::Carrier | Method::Lobe => crate::reconstruct::Options {
                prior: crate::solve::Prior::Carrier,
                ..base
            },
        }
    }
}

/// One reconstruction end to end, files included: loads the basis and capture, solves
/// with `method` on `backend`, writes `out`; (seconds, backend description).
pub(crate) fn end_to_end(
    basis: &Path,
    capture: &Path,
    out: &Path,
    backend: Backend,
    method: Method,
) -> Result<(f64, String), super::BenchError> {
    let t = Instant::now();
    let basis = match method {
        Method::Carrier => Basis::load(&residual_basis_path(basis))?,
        Method::Lobe => Basis::load(&lobe_basis_path(basis))?,
        _ => Basis::load(basis)?,
    };
    let cap = Capture::open(capture)?;
    let options = method.options(backend);
    let rec = reconstruct_capture_to_file(&basis, &cap, &options, out, &mut |_| {})?;
    Ok((t.elapsed().as_secs_f64(), rec.backend))
}
