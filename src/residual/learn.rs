//! A residual basis from training BTFs (`btfgpu basis --residual`,
//! `docs/method.md#ward-residual`): each training material is photographed in simulation
//! by the device the captures will come from (its nearest stored views and lights, the
//! spec's shot noise), its carrier is fitted to that capture exactly as
//! [`super::reconstruct_carrier`] fits a real one, and its residual against the carrier at
//! every stored row enters an ordinary [`BasisLearner`].

use std::path::Path;

use faer::Par;

use super::{training_residual, ResidualError, ResidualSpec};
use crate::basis::{Basis, BasisError, BasisLearner, RankCap, Ranks};
use crate::capture::device::Configuration;
use crate::capture::{Capture, CaptureError};
use crate::formats::dfmf::FactorizedBtf;
use crate::synth::simulate::{simulate, Noise, Subject};

/// Most texels of a training material whose residual enters the basis (an even stride
/// over the image): the residual's leading directions settle long before every texel is
/// in, every row of each is evaluated, and the benchmark's per-texel Ward carrier
/// (`btf-residual`, about 9 ms a texel) is fitted at these alone.
pub const TRAINING_TEXELS: usize = 512;

/// Components each training residual is truncated to by default (the benchmark's
/// materials store 32; `docs/method.md#ward-residual`).
pub const TRAINING_COMPONENTS: usize = 64;

/// Errors of [`ResidualLearner`].
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// The spec is not usable.
    #[error("residual basis: {0}")]
    Spec(String),
    /// A training material's simulated capture could not be made.
    #[error("{name}: its simulated capture: {source}")]
    Capture {
        name: String,
        #[source]
        source: CaptureError,
    },
    /// A training material's carrier could not be fitted.
    #[error("{name}: its carrier fit: {source}")]
    Fit {
        name: String,
        #[source]
        source: crate::fit::FitError,
    },
    /// A training material's residual could not be taken.
    #[error("{name}: its residual: {source}")]
    Residual {
        name: String,
        #[source]
        source: ResidualError,
    },
    /// The learner refused a residual or could not merge them.
    #[error(transparent)]
    Basis(#[from] BasisError),
    /// The scratch folder could not be made.
    #[error("scratch folder: {0}")]
    Scratch(std::io::Error),
}

/// Folds training materials' residuals into a residual basis, one material at a time.
pub struct ResidualLearner {
    spec: ResidualSpec,
    configs: Vec<Configuration>,
    learner: BasisLearner,
    scratch: Scratch,
    added: u64,
}

impl ResidualLearner {
    /// A learner for captures of `configs` (the device named in `spec`), simulated in a
    /// scratch folder under `scratch` (the system's temporary folder when `None`).
    pub fn new(
        spec: ResidualSpec,
        configs: Vec<Configuration>,
        scratch: Option<&Path>,
    ) -> Result<Self, LearnError> {
        spec.check().map_err(LearnError::Spec)?;
        if configs.is_empty() {
            return Err(LearnError::Spec("the device has no configurations".into()));
        }
        // A partial output's prefix: an interrupt removes it like any partial output.
        let prefix = crate::output::PARTIAL_PREFIX;
        let scratch = match scratch {
            Some(dir) => tempfile::Builder::new().prefix(prefix).tempdir_in(dir),
            None => tempfile::Builder::new().prefix(prefix).tempdir(),
        }
        .map_err(LearnError::Scratch)?;
        crate::output::register(scratch.path());
        Ok(Self {
            spec,
            configs,
            learner: BasisLearner::new(Par::rayon(0)),
            scratch: Scratch(scratch),
            added: 0,
        })
    }

    /// Adds one training material: simulates its capture, fits its carrier at
    /// [`TRAINING_TEXELS`] texels and folds in its residual.
    pub fn add(&mut self, name: &str, btf: &FactorizedBtf) -> Result<(), LearnError> {
        let index = self.added;
        self.added += 1;
        let r = self.residual_of(name, btf, index)?;
        self.add_residual(name, &r)
    }

    /// Folds in a residual made by [`ResidualLearner::residual_of`] of a learner with
    /// the same spec and device (a cache of residuals shared by several bases).
    pub fn add_residual(&mut self, name: &str, residual: &FactorizedBtf) -> Result<(), LearnError> {
        self.learner.add(name, residual)?;
        Ok(())
    }

    /// Adds every `.btf` of `files` but those whose stem is in `exclude` (the checks of
    /// [`crate::basis::learn_files`]), one at a time; `progress(stem, done, total)`.
    pub fn add_files(
        &mut self,
        files: &[std::path::PathBuf],
        exclude: &[String],
        progress: &mut dyn FnMut(&str, usize, usize),
    ) -> Result<(), LearnError> {
        let chosen = crate::basis::chosen_files(files, exclude)?;
        for (i, (path, stem)) in chosen.iter().enumerate() {
            progress(stem, i, chosen.len());
            let btf = FactorizedBtf::read(path).map_err(BasisError::from)?;
            self.add(&path.display().to_string(), &btf)?;
            self.learner.rename_last(stem);
        }
        progress("", chosen.len(), chosen.len());
        Ok(())
    }

    /// One training material's residual (what [`ResidualLearner::add`] folds in): its
    /// capture's noise is seeded with the spec's seed plus `index` (`add` counts the
    /// materials).
    pub fn residual_of(
        &self,
        name: &str,
        btf: &FactorizedBtf,
        index: u64,
    ) -> Result<FactorizedBtf, LearnError> {
        let dir = self.scratch.path().join(format!("capture-{index}"));
        let seed = self.spec.seed.wrapping_add(index);
        let noise = if self.spec.photons > 0.0 {
            Noise::shot(self.spec.photons, seed).map_err(LearnError::Spec)?
        } else {
            Noise::None
        };
        let capture_err = |source| LearnError::Capture {
            name: name.to_string(),
            source,
        };
        simulate(&Subject::Btf(btf), &self.configs, noise, &dir, &mut |_| {})
            .map_err(capture_err)?;
        let capture = Capture::open(&dir).map_err(capture_err)?;
        let texels = training_texels(btf.texels());
        let fit = super::fit_carrier(&capture, &texels, &self.spec).map_err(|source| {
            LearnError::Fit {
                name: name.to_string(),
                source,
            }
        })?;
        drop(capture);
        std::fs::remove_dir_all(&dir).map_err(LearnError::Scratch)?;
        training_residual(btf, &fit, &texels, self.spec.components).map_err(|source| {
            LearnError::Residual {
                name: name.to_string(),
                source,
            }
        })
    }

    /// The residual basis of everything added, truncated to `ranks`.
    pub fn finish(self, ranks: Ranks) -> Result<(Basis, Vec<RankCap>), LearnError> {
        let (mut basis, caps) = self.learner.finish(ranks)?;
        basis.residual = Some(self.spec);
        Ok((basis, caps))
    }
}

/// The learner's scratch folder, registered as a partial output while it lives.
struct Scratch(tempfile::TempDir);

impl Scratch {
    fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        crate::output::unregister(self.0.path());
    }
}

/// Texels of a training material of `texels` texels whose residual enters the basis:
/// every one up to [`TRAINING_TEXELS`], else an even stride over the image.
pub(crate) fn training_texels(texels: usize) -> Vec<usize> {
    let stride = texels.div_ceil(TRAINING_TEXELS).max(1);
    (0..texels).step_by(stride).collect()
}

/// A residual basis of `.btf` files (what `btfgpu basis --residual` learns): every file
/// but those whose stem is in `exclude`, captured by the device `spec` names (a preset or
/// a device file), with scratch captures under `scratch` (the system's temporary folder
/// when `None`); `progress(stem, done, total)`.
pub fn learn_residual_files(
    files: &[std::path::PathBuf],
    exclude: &[String],
    spec: ResidualSpec,
    ranks: Ranks,
    scratch: Option<&Path>,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<crate::basis::Learned, LearnError> {
    let device = crate::capture::device::Device::by_name_or_file(&spec.device)
        .map_err(|e| LearnError::Spec(format!("device {}: {e}", spec.device)))?;
    let mut learner = ResidualLearner::new(spec, device.configurations(), scratch)?;
    learner.add_files(files, exclude, progress)?;
    let (basis, caps) = learner.finish(ranks)?;
    Ok(crate::basis::Learned { basis, caps })
}

/// A residual basis of named training BTFs ([`ResidualLearner`]).
pub fn learn_residual_basis(
    materials: &[(&str, &FactorizedBtf)],
    spec: ResidualSpec,
    configs: Vec<Configuration>,
    ranks: Ranks,
) -> Result<Basis, LearnError> {
    let mut learner = ResidualLearner::new(spec, configs, None)?;
    for (name, btf) in materials {
        learner.add(name, btf)?;
    }
    learner.finish(ranks).map(|(b, _)| b)
}
