//! Partial bases, for learning one class basis on many machines: a partial holds the
//! per-material blocks `X_i = U_m F_i` ([`super`]) of one or more materials, and merging
//! partials folds those very blocks into a learner, so the merged basis is the one-shot
//! basis exactly (same blocks, same order, same SVD).
//!
//! File (safetensors, like the basis): per channel `Y`, `U`, `V` and material `i`, an f64
//! tensor `Y.i` of shape (rows, C_i); metadata `format = "btfgpu-basis-partial"`,
//! `version = "1"`, `views`, `lights` (JSON `[theta, phi]` radians) and `materials` (the
//! names, in block order). With each material's mean (for the class mean, [`super`]):
//! an f64 tensor `mean_Y.i` (and `U`, `V`) of shape (rows,) and metadata `texels`, the
//! materials' texel counts; a partial without them merges into a basis without a mean.

use std::collections::HashMap;
use std::path::Path;

use faer::Mat;
use safetensors::tensor::{Dtype, TensorView};

use super::{BasisError, BasisLearner, MaterialMean, Reference, CHANNEL_NAMES};
use crate::directions::DirectionSet;

/// A partial's factor and mean values: finite and at most 1e100 in magnitude, so the
/// merge's Gram products (squares) cannot overflow.
fn plausible(x: f64) -> bool {
    x.is_finite() && x.abs() <= 1e100
}

/// What [`plausible`] refuses, for the messages.
const IMPLAUSIBLE: &str = "a non-finite value or one beyond 1e100 (a damaged file)";

/// The `format` metadata of a partial.
pub(crate) const PARTIAL_FORMAT: &str = "btfgpu-basis-partial";

impl BasisLearner {
    /// The materials added so far as a partial basis (safetensors bytes).
    pub(crate) fn to_partial_bytes(&self) -> Result<Vec<u8>, BasisError> {
        let Some(first) = &self.first else {
            return Err(BasisError::Empty);
        };
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, blocks) in CHANNEL_NAMES.iter().zip(&self.blocks) {
            for (i, b) in blocks.iter().enumerate() {
                let mut data = Vec::with_capacity(b.nrows() * b.ncols() * 8);
                for r in 0..b.nrows() {
                    for c in 0..b.ncols() {
                        data.extend_from_slice(&b[(r, c)].to_le_bytes());
                    }
                }
                owned.push((format!("{name}.{i}"), vec![b.nrows(), b.ncols()], data));
            }
        }
        let all_means: Option<Vec<&MaterialMean>> = self.means.iter().map(|m| m.as_ref()).collect();
        if let Some(means) = &all_means {
            for (ci, name) in CHANNEL_NAMES.iter().enumerate() {
                for (i, m) in means.iter().enumerate() {
                    let col = &m.columns[ci];
                    let data: Vec<u8> = col.iter().flat_map(|x| x.to_le_bytes()).collect();
                    owned.push((format!("mean_{name}.{i}"), vec![col.len()], data));
                }
            }
        }
        let views: Vec<TensorView<'_>> = owned
            .iter()
            .map(|(_, s, d)| TensorView::new(Dtype::F64, s.clone(), d).expect("consistent"))
            .collect();
        let dirs = |d: &DirectionSet| serde_json::to_string(&d.to_pairs()).expect("serialise");
        let meta: HashMap<String, String> = [
            ("format", PARTIAL_FORMAT.to_string()),
            ("version", "1".to_string()),
            ("views", dirs(&first.views)),
            ("lights", dirs(&first.lights)),
            (
                "materials",
                serde_json::to_string(&self.names).expect("serialise"),
            ),
        ]
        .into_iter()
        .chain(all_means.map(|means| {
            let texels: Vec<usize> = means.iter().map(|m| m.texels).collect();
            ("texels", serde_json::to_string(&texels).expect("serialise"))
        }))
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        Ok(safetensors::tensor::serialize(
            owned.iter().map(|(n, ..)| n.clone()).zip(views),
            Some(meta),
        )
        .expect("tensors serialise"))
    }

    /// Writes the materials added so far as a partial basis, atomically.
    pub(crate) fn save_partial(&self, path: &Path) -> Result<(), BasisError> {
        let bytes = self.to_partial_bytes()?;
        crate::output::write_atomically(path, |w| {
            use std::io::Write;
            w.write_all(&bytes).map_err(|source| BasisError::Io {
                path: path.display().to_string(),
                source,
            })
        })
    }

    /// Folds in a partial basis file: its materials' blocks, after the same checks as
    /// [`BasisLearner::add`] (directions), and no material twice.
    pub(crate) fn add_partial(&mut self, path: &Path) -> Result<(), BasisError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| BasisError::Io {
            path: p.clone(),
            source,
        })?;
        self.add_partial_bytes(&bytes, &p)
    }

    /// [`BasisLearner::add_partial`] from bytes; `name` is used in errors.
    pub(crate) fn add_partial_bytes(&mut self, bytes: &[u8], name: &str) -> Result<(), BasisError> {
        let bad = |message: String| BasisError::Format {
            path: name.to_string(),
            message,
        };
        let (st, meta) = super::file::open_safetensors(bytes, name)?;
        let get = |k: &str| super::file::metadata_value(&meta, k, name);
        if get("format")? != PARTIAL_FORMAT {
            return Err(bad(format!(
                "not a partial basis (metadata format is not {PARTIAL_FORMAT:?}; a full basis cannot be merged, its materials' blocks are gone)"
            )));
        }
        if get("version")? != "1" {
            return Err(bad("version is not 1".into()));
        }
        let dirs = |k: &str| -> Result<DirectionSet, BasisError> {
            let v: Vec<[f64; 2]> =
                serde_json::from_str(&get(k)?).map_err(|e| bad(format!("metadata '{k}': {e}")))?;
            if v.is_empty() || v.iter().any(|d| !d[0].is_finite() || !d[1].is_finite()) {
                return Err(bad(format!("metadata '{k}' is empty or not finite")));
            }
            Ok(DirectionSet::from_pairs(&v))
        };
        let (views, lights) = (dirs("views")?, dirs("lights")?);
        let materials: Vec<String> = serde_json::from_str(&get("materials")?)
            .map_err(|e| bad(format!("metadata 'materials': {e}")))?;
        if materials.is_empty() {
            return Err(bad("no materials".into()));
        }
        let rows = views.len() * lights.len();
        let mut blocks: [Vec<Mat<f64>>; 3] = [vec![], vec![], vec![]];
        for (ci, cname) in CHANNEL_NAMES.iter().enumerate() {
            for i in 0..materials.len() {
                let key = format!("{cname}.{i}");
                let t = st
                    .tensor(&key)
                    .map_err(|_| bad(format!("tensor '{key}' is missing")))?;
                let shape = t.shape();
                if t.dtype() != Dtype::F64 || shape.len() != 2 || shape[0] != rows {
                    return Err(bad(format!(
                        "tensor '{key}' is {:?} {:?}, expected f64 ({rows}, C)",
                        t.dtype(),
                        shape
                    )));
                }
                let cols = shape[1];
                let data = t.data();
                let m = Mat::<f64>::from_fn(rows, cols, |r, c| {
                    let at = (r * cols + c) * 8;
                    f64::from_le_bytes(data[at..at + 8].try_into().expect("8 bytes"))
                });
                if m.col_iter().any(|c| c.iter().any(|&x| !plausible(x))) {
                    return Err(bad(format!("tensor '{key}' holds {IMPLAUSIBLE}")));
                }
                blocks[ci].push(m);
            }
        }
        // The materials' means, when the partial has them (all or none).
        let means: Vec<Option<MaterialMean>> = match meta.get("texels") {
            None => vec![None; materials.len()],
            Some(t) => {
                let texels: Vec<usize> =
                    serde_json::from_str(t).map_err(|e| bad(format!("metadata 'texels': {e}")))?;
                if texels.len() != materials.len() || texels.contains(&0) {
                    return Err(bad(format!(
                        "metadata 'texels' has {} counts for {} materials (each at least 1)",
                        texels.len(),
                        materials.len()
                    )));
                }
                let mut out = Vec::with_capacity(materials.len());
                for (i, &n) in texels.iter().enumerate() {
                    let mut columns: [Vec<f64>; 3] = Default::default();
                    for (ci, cname) in CHANNEL_NAMES.iter().enumerate() {
                        let key = format!("mean_{cname}.{i}");
                        let t = st
                            .tensor(&key)
                            .map_err(|_| bad(format!("tensor '{key}' is missing")))?;
                        if t.dtype() != Dtype::F64 || t.shape() != [rows] {
                            return Err(bad(format!(
                                "tensor '{key}' is {:?} {:?}, expected f64 ({rows},)",
                                t.dtype(),
                                t.shape()
                            )));
                        }
                        let col: Vec<f64> = super::f64_values(t.data());
                        if col.iter().any(|&x| !plausible(x)) {
                            return Err(bad(format!("tensor '{key}' holds {IMPLAUSIBLE}")));
                        }
                        columns[ci] = col;
                    }
                    out.push(Some(MaterialMean { texels: n, columns }));
                }
                out
            }
        };
        for m in &materials {
            if self.names.contains(m) {
                return Err(bad(format!(
                    "material '{m}' is already in the basis (from another partial or file): each material must be merged once"
                )));
            }
        }
        self.check_directions(name, &views, &lights)?;
        if self.first.is_none() {
            self.first = Some(Reference {
                name: name.to_string(),
                views,
                lights,
            });
        }
        for (ci, b) in blocks.into_iter().enumerate() {
            self.blocks[ci].extend(b);
        }
        self.names.extend(materials);
        self.means.extend(means);
        Ok(())
    }
}
