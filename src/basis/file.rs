//! The basis file: safetensors, readable from Python with `safetensors.numpy`.
//!
//! | tensor | dtype | shape | content |
//! |---|---|---|---|
//! | `Y`, `U`, `V` | f32 | (rows, k) | `Ubar * Sigmabar`, rows in `view * light_count + light` order |
//! | `sigma_Y`, `sigma_U`, `sigma_V` | f64 | (k,) | singular values |
//! | `mean_Y`, `mean_U`, `mean_V` | f64 | (k,) | the class mean as coefficients (optional: absent in bases written before it) |
//!
//! Metadata: `format = "btfgpu-basis"`, `version = "1"`, `color_model = "11"`, `views` and
//! `lights` (JSON lists of `[theta, phi]` radians), `materials` (JSON list of file stems),
//! and for a residual basis `residual` (JSON: [`crate::residual::ResidualSpec`], the
//! carrier and capture simulation its training residuals were taken with).

use std::collections::HashMap;
use std::path::Path;

use crate::directions::DirectionSet;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::{Basis, BasisChannel, BasisError, CHANNEL_NAMES};

/// The `format` metadata value.
pub(crate) const BASIS_FORMAT: &str = "btfgpu-basis";
/// The `version` metadata value.
pub(crate) const BASIS_VERSION: &str = "1";

impl Basis {
    /// Serialises into safetensors bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, ch) in CHANNEL_NAMES.iter().zip(&self.channels) {
            let (rows, k) = (ch.u.nrows(), ch.u.ncols());
            let mut data = Vec::with_capacity(rows * k * 4);
            for i in 0..rows {
                for j in 0..k {
                    data.extend_from_slice(&(ch.u[(i, j)] as f32).to_le_bytes());
                }
            }
            owned.push((name.to_string(), Dtype::F32, vec![rows, k], data));
            let sigma: Vec<u8> = ch.sigma.iter().flat_map(|s| s.to_le_bytes()).collect();
            owned.push((format!("sigma_{name}"), Dtype::F64, vec![ch.rank()], sigma));
            if let Some(mean) = &ch.mean {
                let bytes: Vec<u8> = mean.iter().flat_map(|s| s.to_le_bytes()).collect();
                owned.push((format!("mean_{name}"), Dtype::F64, vec![mean.len()], bytes));
            }
        }
        let views: Vec<TensorView<'_>> = owned
            .iter()
            .map(|(_, d, s, b)| TensorView::new(*d, s.clone(), b).expect("consistent tensor"))
            .collect();
        let dirs = |v: &[[f64; 2]]| serde_json::to_string(v).expect("directions serialise");
        let meta: HashMap<String, String> = [
            ("format", BASIS_FORMAT.to_string()),
            ("version", BASIS_VERSION.to_string()),
            ("color_model", "11".to_string()),
            ("views", dirs(&self.views.to_pairs())),
            ("lights", dirs(&self.lights.to_pairs())),
            (
                "materials",
                serde_json::to_string(&self.materials).expect("names serialise"),
            ),
        ]
        .into_iter()
        .chain(self.residual.as_ref().map(|r| {
            (
                "residual",
                serde_json::to_string(r).expect("residual spec serialises"),
            )
        }))
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        safetensors::tensor::serialize(owned.iter().map(|(n, ..)| n.clone()).zip(views), Some(meta))
            .expect("tensors serialise")
    }

    /// Writes the basis atomically.
    pub fn save(&self, path: &Path) -> Result<(), BasisError> {
        let bytes = self.to_bytes();
        crate::output::write_atomically(path, |w| {
            use std::io::Write;
            w.write_all(&bytes).map_err(|source| BasisError::Io {
                path: path.display().to_string(),
                source,
            })
        })
    }

    /// The residual spec of a basis file (`None`: a class basis), from its header alone
    /// (the file is not read whole nor checked beyond its metadata).
    pub fn residual_of_file(
        path: &Path,
    ) -> Result<Option<crate::residual::ResidualSpec>, BasisError> {
        use std::io::Read;
        let p = path.display().to_string();
        let io = |source| BasisError::Io {
            path: p.clone(),
            source,
        };
        let bad = |message: String| BasisError::Format {
            path: p.clone(),
            message,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let short = |e: std::io::Error| match e.kind() {
            std::io::ErrorKind::UnexpectedEof => {
                bad("safetensors: the file ends inside its header".into())
            }
            _ => io(e),
        };
        let mut len = [0u8; 8];
        f.read_exact(&mut len).map_err(short)?;
        let n = u64::from_le_bytes(len);
        // safetensors caps its header at 100 MB.
        if n > 100_000_000 {
            return Err(bad(format!("safetensors header of {n} bytes")));
        }
        let mut header = vec![0u8; n as usize];
        f.read_exact(&mut header).map_err(short)?;
        let json: serde_json::Value =
            serde_json::from_slice(&header).map_err(|e| bad(format!("safetensors header: {e}")))?;
        let meta = json.get("__metadata__");
        if meta.and_then(|m| m.get("format")).and_then(|f| f.as_str()) != Some(BASIS_FORMAT) {
            return Err(bad(format!("metadata format is not {BASIS_FORMAT:?}")));
        }
        match meta
            .and_then(|m| m.get("residual"))
            .and_then(|r| r.as_str())
        {
            None => Ok(None),
            Some(r) => {
                let spec: crate::residual::ResidualSpec = serde_json::from_str(r)
                    .map_err(|e| bad(format!("metadata 'residual': {e}")))?;
                spec.check()
                    .map_err(|e| bad(format!("metadata 'residual': {e}")))?;
                Ok(Some(spec))
            }
        }
    }

    /// Reads a basis file.
    pub fn load(path: &Path) -> Result<Basis, BasisError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| BasisError::Io {
            path: p.clone(),
            source,
        })?;
        Self::from_bytes(&bytes, &p)
    }

    /// [`Basis::load`], refusing a residual basis ([`Basis::residual`]): for what needs a
    /// class basis (`purpose`, named in the error: a design, a projection).
    pub fn load_class(path: &Path, purpose: &'static str) -> Result<Basis, BasisError> {
        let basis = Self::load(path)?;
        match &basis.residual {
            Some(r) => Err(BasisError::ResidualBasis {
                path: path.display().to_string(),
                carrier: r.carrier.clone(),
                purpose,
            }),
            None => Ok(basis),
        }
    }

    /// Parses safetensors bytes; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Basis, BasisError> {
        let bad = |message: String| BasisError::Format {
            path: name.to_string(),
            message,
        };
        let (st, meta) = open_safetensors(bytes, name)?;
        let get = |k: &str| metadata_value(&meta, k, name);
        if get("format")? != BASIS_FORMAT {
            return Err(bad(format!("metadata format is not {BASIS_FORMAT:?}")));
        }
        let version = get("version")?;
        if version != BASIS_VERSION {
            return Err(bad(format!(
                "version {version} is not supported ({BASIS_VERSION} is)"
            )));
        }
        let model = get("color_model")?;
        if model != "11" {
            return Err(bad(format!("color model {model}, expected 11")));
        }
        let dirs = |k: &str| -> Result<Vec<[f64; 2]>, BasisError> {
            serde_json::from_str(&get(k)?).map_err(|e| bad(format!("metadata '{k}': {e}")))
        };
        let views = dirs("views")?;
        let lights = dirs("lights")?;
        for (what, list) in [("views", &views), ("lights", &lights)] {
            if list.is_empty() {
                return Err(bad(format!("metadata '{what}' is empty")));
            }
            if let Some(i) = list
                .iter()
                .position(|d| !d[0].is_finite() || !d[1].is_finite())
            {
                return Err(bad(format!(
                    "metadata '{what}': direction {i} is not finite"
                )));
            }
        }
        let materials: Vec<String> = serde_json::from_str(&get("materials")?)
            .map_err(|e| bad(format!("metadata 'materials': {e}")))?;
        let residual = meta
            .get("residual")
            .map(|r| {
                let spec: crate::residual::ResidualSpec = serde_json::from_str(r)
                    .map_err(|e| bad(format!("metadata 'residual': {e}")))?;
                spec.check()
                    .map_err(|e| bad(format!("metadata 'residual': {e}")))?;
                Ok::<_, BasisError>(spec)
            })
            .transpose()?;
        let rows = views.len() * lights.len();
        let mut channels = Vec::with_capacity(3);
        for cname in CHANNEL_NAMES {
            let t = st
                .tensor(cname)
                .map_err(|_| bad(format!("tensor '{cname}' is missing")))?;
            let s = st
                .tensor(&format!("sigma_{cname}"))
                .map_err(|_| bad(format!("tensor 'sigma_{cname}' is missing")))?;
            if t.dtype() != Dtype::F32 || s.dtype() != Dtype::F64 {
                return Err(bad(format!(
                    "tensor '{cname}' must be f32 and 'sigma_{cname}' f64"
                )));
            }
            let [r, k] = t.shape() else {
                return Err(bad(format!("tensor '{cname}' is not 2-dimensional")));
            };
            let (r, k) = (*r, *k);
            if r != rows || s.shape() != [k] {
                return Err(bad(format!(
                    "tensor '{cname}' is {r} x {k} and 'sigma_{cname}' {:?}; expected {rows} rows (views x lights) and k singular values",
                    s.shape()
                )));
            }
            let vals: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                .collect();
            if let Some(i) = vals.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!(
                    "tensor '{cname}' row {} column {} is {}; basis vectors must be finite",
                    i / k.max(1),
                    i % k.max(1),
                    vals[i]
                )));
            }
            let u = crate::layout::mat_from_row_major(r, k, &vals, |x| x as f64);
            let sigma: Vec<f64> = super::f64_values(s.data());
            if let Some(i) = sigma.iter().position(|x| !x.is_finite() || *x < 0.0) {
                return Err(bad(format!(
                    "tensor 'sigma_{cname}' entry {i} is {}; singular values must be finite and >= 0",
                    sigma[i]
                )));
            }
            let mean = match st.tensor(&format!("mean_{cname}")) {
                Err(_) => None,
                Ok(t) => {
                    if t.dtype() != Dtype::F64 || t.shape() != [k] {
                        return Err(bad(format!(
                            "tensor 'mean_{cname}' is {:?} {:?}; expected f64 ({k},)",
                            t.dtype(),
                            t.shape()
                        )));
                    }
                    let mean: Vec<f64> = super::f64_values(t.data());
                    if let Some(i) = mean.iter().position(|x| !x.is_finite()) {
                        return Err(bad(format!(
                            "tensor 'mean_{cname}' entry {i} is {}; the class mean must be finite",
                            mean[i]
                        )));
                    }
                    Some(mean)
                }
            };
            channels.push(BasisChannel { u, sigma, mean });
        }
        Ok(Basis {
            views: DirectionSet::from_pairs(&views),
            lights: DirectionSet::from_pairs(&lights),
            channels: channels.try_into().expect("three channels"),
            materials,
            residual,
        })
    }
}

/// Opens safetensors bytes (a basis or a partial-basis file) with their string metadata;
/// `name` names the file in errors. The one reader of both files' headers.
pub(super) fn open_safetensors<'a>(
    bytes: &'a [u8],
    name: &str,
) -> Result<(SafeTensors<'a>, HashMap<String, String>), BasisError> {
    let bad = |message: String| BasisError::Format {
        path: name.to_string(),
        message,
    };
    let (_, metadata) =
        SafeTensors::read_metadata(bytes).map_err(|e| bad(format!("safetensors: {e}")))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(format!("safetensors: {e}")))?;
    let meta = metadata
        .metadata()
        .clone()
        .ok_or_else(|| bad("no metadata".into()))?;
    Ok((st, meta))
}

/// The metadata value under `k`, or an error naming the file and the key.
pub(super) fn metadata_value(
    meta: &HashMap<String, String>,
    k: &str,
    name: &str,
) -> Result<String, BasisError> {
    meta.get(k).cloned().ok_or_else(|| BasisError::Format {
        path: name.to_string(),
        message: format!("metadata '{k}' is missing"),
    })
}
