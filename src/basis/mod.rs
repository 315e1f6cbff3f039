//! The class basis: per-material SVDs from stored factors, merged into one truncated SVD
//! of the whole (uncentred) class matrix (paper section 3.3, "Basis Computation").
//!
//! A material stored as `A = U_m SxV^T` (rows x texels, per channel) has
//! `A A^T = U_m (SxV^T SxV) U_m^T = X X^T` for `X = U_m F` with any `F F^T = SxV^T SxV`
//! (the thin QR's `R^T`, or the factor of the small Gram matrix's eigendecomposition that
//! [`BasisLearner`] uses), so its left singular space and singular values are those of the
//! small `X` (rows x C) (`docs/method.md#svd-from-factors`). The class matrix
//! `D = [A_1, ..., A_m]` then has `D D^T = sum_i X_i X_i^T`, the Gram matrix of
//! `[X_1, ..., X_m]`, so the thin SVD of that concatenation (rows x sum C_i) gives the
//! class's left singular vectors `Ubar` and values `Sigmabar` exactly, without forming `D`.
//! [`BasisLearner`] folds materials in one at a time and keeps only the `X_i`, so memory is
//! one material's factors plus the concatenation. f64 throughout.
//!
//! The basis stores `U = Ubar * Sigmabar` (the paper's U) per channel, rows in
//! `view * light_count + light` order, and the class mean in that basis: the training
//! texels' mean column `xbar` (a material's is `U_m` times its texels' mean row of `SxV`,
//! so it too comes from the factors) as coefficients `m = Sigmabar^-1 Ubar^T xbar`, the
//! prior mean of the reconstruction's `--prior mean` (`docs/method.md#class-mean-prior`).

mod file;
mod partial;

pub(crate) use file::{BASIS_FORMAT, BASIS_VERSION};

use faer::{Mat, Par};
use thiserror::Error;

use crate::color::COLOR_MODEL_LOG_YUV;
use crate::directions::DirectionSet;
use crate::formats::dfmf::FactorizedBtf;

/// The values of a little-endian f64 tensor's bytes (the basis and partial files).
pub(crate) fn f64_values(data: &[u8]) -> Vec<f64> {
    data.chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
        .collect()
}

/// Channel names of color model 11, in order.
pub(crate) const CHANNEL_NAMES: [&str; 3] = ["Y", "U", "V"];

/// Default rank per channel (the paper's choice).
pub(crate) const DEFAULT_RANK: usize = 512;

/// Largest angle (radians) by which two materials' directions may differ.
pub(crate) const DIRECTION_TOLERANCE: f64 = 1e-6;

/// Errors learning, reading or writing a basis.
#[derive(Debug, Error)]
pub enum BasisError {
    /// A material's directions differ from the first material's.
    #[error("{name}: its {what} directions differ from those of '{first}' ({detail})")]
    Directions {
        name: String,
        first: String,
        what: &'static str,
        detail: String,
    },
    /// A material is not in color model 11 with three channels.
    #[error("{name}: color model {model} with {channels} channels; the basis needs color model 11 (log Y, U/Y, V/Y) with 3 channels")]
    ColorModel {
        name: String,
        model: u32,
        channels: usize,
    },
    /// No materials to learn from.
    #[error("no materials to learn a basis from")]
    Empty,
    /// The SVD did not converge.
    #[error("the SVD of channel {channel} did not converge")]
    Svd { channel: &'static str },
    /// A channel holds only zeros in every material.
    #[error("channel {channel} is zero in every material ({materials}): no basis can be learned from it")]
    ZeroRank {
        channel: &'static str,
        materials: String,
    },
    /// The merged basis overflows (inputs near f64's range).
    #[error("channel {channel} of the merged basis is not finite in f64 or the file's f32 (values of {materials} are too large to merge): check those inputs")]
    NotFinite {
        /// Y, U or V.
        channel: &'static str,
        /// The inputs.
        materials: String,
    },
    /// The same material is given twice.
    #[error("{path}: the same material as {first} (the same file, or a copy of it); each material may appear once")]
    Duplicate { path: String, first: String },
    /// `--exclude` names no input.
    #[error("--exclude {name}: no input file has that stem (inputs: {stems})")]
    Exclude { name: String, stems: String },
    /// A material file could not be read.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// The basis file could not be read or written.
    #[error("{path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The basis file is not a valid btfgpu basis.
    #[error("{path}: not a btfgpu basis: {message}")]
    Format { path: String, message: String },
    /// The output path is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A residual basis where only a class basis makes sense.
    #[error("{path}: a residual basis (`btfgpu basis --residual`, carrier {carrier}); {purpose} needs a class basis (`btfgpu basis` without --residual)")]
    ResidualBasis {
        path: String,
        carrier: String,
        purpose: &'static str,
    },
}

/// Requested ranks per channel (Y, U, V).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ranks(pub [usize; 3]);

impl Default for Ranks {
    fn default() -> Self {
        Ranks([DEFAULT_RANK; 3])
    }
}

/// One channel of a basis.
#[derive(Clone, Debug, PartialEq)]
pub struct BasisChannel {
    /// `Ubar * Sigmabar`, rows x k.
    pub u: Mat<f64>,
    /// Singular values, k.
    pub sigma: Vec<f64>,
    /// The class mean as coefficients of `u` (k): the mean over every training texel of
    /// its least-squares coefficients. `None` in a basis file written before it was
    /// stored.
    pub mean: Option<Vec<f64>>,
}

impl BasisChannel {
    /// The rank k.
    pub fn rank(&self) -> usize {
        self.sigma.len()
    }
}

/// A class basis.
#[derive(Clone, Debug, PartialEq)]
pub struct Basis {
    /// View directions.
    pub views: DirectionSet,
    /// Light directions.
    pub lights: DirectionSet,
    /// Channels Y, U, V of color model 11.
    pub channels: [BasisChannel; 3],
    /// File stem names of the materials it was learned from.
    pub materials: Vec<String>,
    /// `Some` for a residual basis (`basis --residual`): learned from the training
    /// materials' residuals against their carriers, and reconstructed with one
    /// ([`crate::residual`]); `None` for a class basis.
    pub residual: Option<crate::residual::ResidualSpec>,
}

impl Basis {
    /// Learns a basis from factorized BTFs named `material-1`, ... (see
    /// [`BasisLearner`] for named, streaming use).
    pub fn learn(materials: &[FactorizedBtf], ranks: Ranks) -> Result<Basis, BasisError> {
        let mut learner = BasisLearner::new(Par::rayon(0));
        for (i, m) in materials.iter().enumerate() {
            learner.add(&format!("material-{}", i + 1), m)?;
        }
        learner.finish(ranks).map(|(basis, _)| basis)
    }

    /// Number of view-light pairs (rows).
    pub fn rows(&self) -> usize {
        self.views.len() * self.lights.len()
    }
}

/// A rank that had to be lowered to what the data support.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RankCap {
    /// The channel.
    pub channel: &'static str,
    /// Requested rank.
    pub requested: usize,
    /// Rank the data support (and the basis has).
    pub available: usize,
}

/// The first material's name and directions, which every later one must match.
#[derive(Clone)]
struct Reference {
    name: String,
    views: DirectionSet,
    lights: DirectionSet,
}

/// Folds materials into a class basis one at a time.
pub struct BasisLearner {
    par: Par,
    first: Option<Reference>,
    names: Vec<String>,
    /// Per channel, the `X_i = U_m F_i` blocks.
    blocks: [Vec<Mat<f64>>; 3],
    /// Per material, its texel count and per channel its mean column (rows), for the
    /// class mean; `None` for a material from a partial written without them.
    means: Vec<Option<MaterialMean>>,
}

/// A material's texel count and mean column per channel.
#[derive(Clone, Debug)]
pub(crate) struct MaterialMean {
    pub(crate) texels: usize,
    pub(crate) columns: [Vec<f64>; 3],
}

pub(crate) fn directions_match(a: &DirectionSet, b: &DirectionSet) -> Result<(), String> {
    if a.len() != b.len() {
        return Err(format!("{} vs {} directions", b.len(), a.len()));
    }
    for (i, (dx, dy)) in a.as_slice().iter().zip(b.as_slice()).enumerate() {
        let angle = dx.angle_to(*dy);
        if angle > DIRECTION_TOLERANCE {
            return Err(format!("direction {i} is {angle:.3e} rad apart"));
        }
    }
    Ok(())
}

/// A `C x C` factor `F` with `F F^T = SxV^T SxV` (`docs/method.md#svd-from-factors`):
/// from the eigendecomposition `SxV^T SxV = V L V^T` of the small Gram matrix, `F = V
/// L^1/2` (eigenvalues below zero by rounding taken as zero, so a rank-deficient `SxV`,
/// fewer texels than components say, gives zero columns). One `texels x C^2` product and
/// a `C x C` eigendecomposition, where the thin QR's `R^T` (which also has `R^T R = SxV^T
/// SxV`) costs twice the flops at a fraction of the GEMM speed. The Gram matrix resolves
/// singular values down to about `1e-8` of the largest, far below the `1e-3` relative
/// precision of factors stored in f16.
fn gram_factor(
    sxv: faer::MatRef<'_, f64>,
    par: Par,
) -> Result<Mat<f64>, faer::linalg::evd::EvdError> {
    let c = sxv.ncols();
    let mut g = Mat::<f64>::zeros(c, c);
    faer::linalg::matmul::triangular::matmul(
        g.as_mut(),
        faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
        faer::Accum::Replace,
        sxv.transpose(),
        faer::linalg::matmul::triangular::BlockStructure::Rectangular,
        sxv,
        faer::linalg::matmul::triangular::BlockStructure::Rectangular,
        1.0,
        par,
    );
    let evd = g.self_adjoint_eigen(faer::Side::Lower)?;
    let (v, l) = (evd.U(), evd.S().column_vector());
    Ok(Mat::from_fn(c, c, |i, j| v[(i, j)] * l[j].max(0.0).sqrt()))
}

impl BasisLearner {
    /// An empty learner.
    pub fn new(par: Par) -> Self {
        Self {
            par,
            first: None,
            names: Vec::new(),
            blocks: [Vec::new(), Vec::new(), Vec::new()],
            means: Vec::new(),
        }
    }

    /// Materials added so far.
    pub fn materials(&self) -> &[String] {
        &self.names
    }

    /// Adds a material: checks its color model and directions, then keeps `U_m F` per
    /// channel (`gram_factor`).
    pub fn add(&mut self, name: &str, btf: &FactorizedBtf) -> Result<(), BasisError> {
        if btf.color_model != COLOR_MODEL_LOG_YUV || btf.channels.len() != 3 {
            return Err(BasisError::ColorModel {
                name: name.to_string(),
                model: btf.color_model,
                channels: btf.channels.len(),
            });
        }
        self.check_directions(name, &btf.views, &btf.lights)?;
        if self.first.is_none() {
            self.first = Some(Reference {
                name: name.to_string(),
                views: btf.views.clone(),
                lights: btf.lights.clone(),
            });
        }
        let rows = btf.rows();
        let texels = btf.texels();
        let mut columns: [Vec<f64>; 3] = Default::default();
        for (ci, ch) in btf.channels.iter().enumerate() {
            let c = ch.components;
            let sxv = crate::layout::mat_from_row_major(texels, c, &ch.sxv, |x| x);
            let u = crate::layout::mat_from_row_major(rows, c, &ch.u, |x| x);
            let f = gram_factor(sxv.as_ref(), self.par).map_err(|_| BasisError::Svd {
                channel: CHANNEL_NAMES[ci],
            })?;
            let mut x = Mat::<f64>::zeros(rows, c);
            faer::linalg::matmul::matmul(
                x.as_mut(),
                faer::Accum::Replace,
                u.as_ref(),
                f.as_ref(),
                1.0,
                self.par,
            );
            self.blocks[ci].push(x);
            // The mean column: U_m times the texels' mean row of SxV.
            let mut row = vec![0.0; c];
            for t in 0..texels {
                for (r, &v) in row.iter_mut().zip(&ch.sxv[t * c..(t + 1) * c]) {
                    *r += v;
                }
            }
            let inv = 1.0 / texels.max(1) as f64;
            columns[ci] = (0..rows)
                .map(|i| (0..c).map(|j| u[(i, j)] * row[j] * inv).sum())
                .collect();
        }
        self.names.push(name.to_string());
        self.means.push(Some(MaterialMean { texels, columns }));
        Ok(())
    }

    /// Checks directions against the first material's (any directions for the first).
    fn check_directions(
        &self,
        name: &str,
        views: &DirectionSet,
        lights: &DirectionSet,
    ) -> Result<(), BasisError> {
        if let Some(Reference {
            name: first,
            views: v0,
            lights: l0,
        }) = &self.first
        {
            for (what, ours, theirs) in [("view", v0, views), ("light", l0, lights)] {
                directions_match(ours, theirs).map_err(|detail| BasisError::Directions {
                    name: name.to_string(),
                    first: first.clone(),
                    what,
                    detail,
                })?;
            }
        }
        Ok(())
    }

    /// Names the material added last `name` in the basis (errors named its file).
    pub(crate) fn rename_last(&mut self, name: &str) {
        if let Some(n) = self.names.last_mut() {
            *n = name.to_string();
        }
    }

    /// Merges everything added into the class basis, truncated to `ranks` (capped to the
    /// rank the data support; each cap is returned).
    pub fn finish(self, ranks: Ranks) -> Result<(Basis, Vec<RankCap>), BasisError> {
        let Some(Reference { views, lights, .. }) = self.first.clone() else {
            return Err(BasisError::Empty);
        };
        let mut caps = Vec::new();
        let mut channels = Vec::with_capacity(3);
        for (ci, blocks) in self.blocks.iter().enumerate() {
            let rows = blocks[0].nrows();
            let total: usize = blocks.iter().map(|b| b.ncols()).sum();
            let mut cat = Mat::<f64>::zeros(rows, total);
            let mut at = 0;
            for b in blocks {
                cat.as_mut().subcols_mut(at, b.ncols()).copy_from(b);
                at += b.ncols();
            }
            let svd = cat.thin_svd().map_err(|_| BasisError::Svd {
                channel: CHANNEL_NAMES[ci],
            })?;
            let s = svd.S().column_vector();
            let smax = if s.nrows() > 0 { s[0] } else { 0.0 };
            // Numerically zero directions carry nothing: the available rank stops there.
            let available = (0..s.nrows())
                .take_while(|&i| s[i] > smax * 1e-13 && s[i] > 0.0)
                .count();
            if available == 0 {
                return Err(BasisError::ZeroRank {
                    channel: CHANNEL_NAMES[ci],
                    materials: self.names.join(", "),
                });
            }
            let want = ranks.0[ci];
            let k = want.min(available);
            if k < want {
                caps.push(RankCap {
                    channel: CHANNEL_NAMES[ci],
                    requested: want,
                    available,
                });
            }
            let u_bar = svd.U();
            let u = Mat::<f64>::from_fn(rows, k, |i, j| u_bar[(i, j)] * s[j]);
            // Values far beyond any reflectance (a damaged partial basis) overflow in the
            // merge or in the file's f32 basis vectors; a basis every reader refuses is
            // never made.
            if !(0..k)
                .all(|j| s[j].is_finite() && (0..rows).all(|i| (u[(i, j)] as f32).is_finite()))
            {
                return Err(BasisError::NotFinite {
                    channel: CHANNEL_NAMES[ci],
                    materials: self.names.join(", "),
                });
            }
            let mean = self.class_mean(ci).map(|xbar| {
                // m = Sigmabar^-1 Ubar^T xbar = (U^T xbar) / sigma^2.
                (0..k)
                    .map(|j| (0..rows).map(|i| u[(i, j)] * xbar[i]).sum::<f64>() / (s[j] * s[j]))
                    .collect()
            });
            if mean
                .as_ref()
                .is_some_and(|m: &Vec<f64>| !m.iter().all(|x| x.is_finite()))
            {
                return Err(BasisError::NotFinite {
                    channel: CHANNEL_NAMES[ci],
                    materials: self.names.join(", "),
                });
            }
            channels.push(BasisChannel {
                u,
                sigma: (0..k).map(|j| s[j]).collect(),
                mean,
            });
        }
        let channels: [BasisChannel; 3] = channels.try_into().expect("three channels");
        Ok((
            Basis {
                views,
                lights,
                channels,
                materials: self.names,
                residual: None,
            },
            caps,
        ))
    }
}

impl BasisLearner {
    /// The texel-weighted mean column of channel `c` over every material, when every
    /// material has one.
    fn class_mean(&self, c: usize) -> Option<Vec<f64>> {
        let means: Vec<&MaterialMean> = self
            .means
            .iter()
            .map(|m| m.as_ref())
            .collect::<Option<_>>()?;
        let total: usize = means.iter().map(|m| m.texels).sum();
        let rows = means.first()?.columns[c].len();
        let mut xbar = vec![0.0; rows];
        for m in &means {
            let w = m.texels as f64 / total.max(1) as f64;
            for (x, &v) in xbar.iter_mut().zip(&m.columns[c]) {
                *x += w * v;
            }
        }
        Some(xbar)
    }
}

/// What [`learn_files`] learned, with the rank caps applied.
pub struct Learned {
    /// The basis.
    pub basis: Basis,
    /// Channels whose requested rank the data do not support.
    pub caps: Vec<RankCap>,
}

/// Learns a class basis from `.btf` files: each file once (the same file twice, by path
/// or by content identity, is an error), leaving out the files whose stem is in
/// `exclude`; materials are named by file stem. `progress(name, done, total)`.
pub fn learn_files(
    files: &[std::path::PathBuf],
    exclude: &[String],
    ranks: Ranks,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Learned, BasisError> {
    let learner = fold_files(files, exclude, progress)?;
    let (basis, caps) = learner.finish(ranks)?;
    Ok(Learned { basis, caps })
}

/// Writes the partial basis of `.btf` files (`basis --partial`): their blocks, for a later
/// [`merge_partials`]; the same checks as [`learn_files`].
pub fn partial_files(
    files: &[std::path::PathBuf],
    exclude: &[String],
    out: &std::path::Path,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Vec<String>, BasisError> {
    let learner = fold_files(files, exclude, progress)?;
    learner.save_partial(out)?;
    Ok(learner.names)
}

/// Merges partial bases (`basis --merge`), in the order given, into the class basis: the
/// same basis [`learn_files`] gives for all their materials in that order.
pub fn merge_partials(
    parts: &[std::path::PathBuf],
    ranks: Ranks,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Learned, BasisError> {
    let mut learner = BasisLearner::new(Par::rayon(0));
    for (i, p) in parts.iter().enumerate() {
        progress(&p.display().to_string(), i, parts.len());
        learner.add_partial(p)?;
    }
    progress("", parts.len(), parts.len());
    let (basis, caps) = learner.finish(ranks)?;
    Ok(Learned { basis, caps })
}

/// Reads and folds the chosen files into a learner (each file once).
/// The files a basis is learned from, with their stems: `files` less the stems in
/// `exclude` (each of which must name one), refused when one file comes twice or none is
/// left.
pub(crate) fn chosen_files(
    files: &[std::path::PathBuf],
    exclude: &[String],
) -> Result<Vec<(std::path::PathBuf, String)>, BasisError> {
    let stem = |p: &std::path::Path| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let stems: Vec<String> = files.iter().map(|f| stem(f)).collect();
    for ex in exclude {
        if !stems.contains(ex) {
            return Err(BasisError::Exclude {
                name: ex.clone(),
                stems: stems.join(", "),
            });
        }
    }
    // The same file twice (also through another path or a link) would weigh it double.
    if let Some((i, j)) = crate::output::first_duplicate(files) {
        return Err(BasisError::Duplicate {
            path: files[j].display().to_string(),
            first: files[i].display().to_string(),
        });
    }
    let chosen: Vec<(std::path::PathBuf, String)> = files
        .iter()
        .cloned()
        .zip(stems)
        .filter(|(_, s)| !exclude.contains(s))
        .collect();
    if chosen.is_empty() {
        return Err(BasisError::Empty);
    }
    Ok(chosen)
}

fn fold_files(
    files: &[std::path::PathBuf],
    exclude: &[String],
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<BasisLearner, BasisError> {
    let chosen = chosen_files(files, exclude)?;
    let mut learner = BasisLearner::new(Par::rayon(0));
    for (i, (path, name)) in chosen.iter().enumerate() {
        progress(name, i, chosen.len());
        let btf = FactorizedBtf::read(path)?;
        // Errors name the file; the basis names the material by its stem.
        learner.add(&path.display().to_string(), &btf)?;
        learner.rename_last(name);
    }
    progress("", chosen.len(), chosen.len());
    Ok(learner)
}
