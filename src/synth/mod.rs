//! Synthetic material classes: measured-like BTFs with mesoscale effects (parallax,
//! self-shadowing and masking, inter-reflection between grains) on top of spatially
//! varying diffuse color, specular strength and roughness. See [`material`] for the model.
//!
//! [`synthesize`] renders a material at every view-light pair of two direction sets, a view
//! at a time, straight into the streaming compressor ([`crate::compress`]), so the dense
//! matrix (18 GB for 256 x 256 texels) is never held.

pub mod material;
mod shade;
pub mod simulate;

pub use material::{Class, Material, MaterialSpec, Params};

use faer::MatMut;

use crate::compress::{compress, CompressError, CompressParams, RowSource};
use crate::directions::DirectionSet;
use crate::formats::dfmf::FactorizedBtf;

/// Texels rendered together by one task.
const TEXEL_CHUNK: usize = 1024;

/// A material as a row source: rows `view * lights + light`, color model 11.
pub(crate) struct SynthSource<'a> {
    material: &'a Material,
    views: &'a DirectionSet,
    lights: &'a DirectionSet,
    cached: Option<(usize, material::ViewSamples)>,
}

impl<'a> SynthSource<'a> {
    /// A source over `material` at the given directions.
    pub fn new(material: &'a Material, views: &'a DirectionSet, lights: &'a DirectionSet) -> Self {
        Self {
            material,
            views,
            lights,
            cached: None,
        }
    }
}

impl RowSource for SynthSource<'_> {
    fn rows(&self) -> usize {
        self.views.len() * self.lights.len()
    }

    fn cols(&self) -> usize {
        self.material.width() * self.material.height()
    }

    fn channels(&self) -> usize {
        3
    }

    fn fill(
        &mut self,
        start: usize,
        end: usize,
        out: &mut [MatMut<'_, f64>],
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        use rayon::prelude::*;
        let nl = self.lights.len();
        let mut row = start;
        while row < end {
            // The rows of one view: its ray march once, then its lights in parallel.
            let v = row / nl;
            let group_end = end.min((v + 1) * nl);
            if self.cached.as_ref().is_none_or(|(cv, _)| *cv != v) {
                let vs = self.material.view_samples(self.views.get(v).to_vec());
                self.cached = Some((v, vs));
            }
            let (_, vs) = self.cached.as_ref().expect("cached view");
            let (material, lights) = (self.material, self.lights);
            // Parallel over texel ranges; each range renders all lights of the view and
            // writes its own columns of the three blocks (stored row by row).
            let [o0, o1, o2] = out else {
                return Err("the synthetic source has three channels".into());
            };
            o0.as_mut()
                .par_col_chunks_mut(TEXEL_CHUNK)
                .zip(o1.as_mut().par_col_chunks_mut(TEXEL_CHUNK))
                .zip(o2.as_mut().par_col_chunks_mut(TEXEL_CHUNK))
                .enumerate()
                .for_each(|(ci, ((mut c0, mut c1), mut c2))| {
                    let t0 = ci * TEXEL_CHUNK;
                    let n = c0.ncols();
                    let mut scratch: Option<[Vec<f64>; 3]> = None;
                    for r in row..group_end {
                        let light = lights.get(r % nl).to_vec();
                        let i = r - start;
                        // Straight into the rows where they are contiguous (the
                        // compressor's buffers), else through a scratch row.
                        let rows = (
                            c0.as_mut().row_mut(i).try_as_row_major_mut(),
                            c1.as_mut().row_mut(i).try_as_row_major_mut(),
                            c2.as_mut().row_mut(i).try_as_row_major_mut(),
                        );
                        if let (Some(a), Some(b), Some(c)) = rows {
                            material.shade_encoded(
                                vs,
                                t0,
                                light,
                                [a.as_slice_mut(), b.as_slice_mut(), c.as_slice_mut()],
                            );
                            continue;
                        }
                        let enc = scratch
                            .get_or_insert_with(|| [vec![0.0; n], vec![0.0; n], vec![0.0; n]]);
                        let [e0, e1, e2] = enc;
                        material.shade_encoded(vs, t0, light, [e0, e1, e2]);
                        for (mut dst, src) in [c0.as_mut(), c1.as_mut(), c2.as_mut()]
                            .into_iter()
                            .zip(enc.iter())
                        {
                            let mut d = dst.as_mut().row_mut(i);
                            for (j, x) in src.iter().enumerate() {
                                d[j] = *x;
                            }
                        }
                    }
                });
            row = group_end;
        }
        Ok(())
    }
}

/// Renders a material at every pair of `views` x `lights` into a compressed color model 11
/// BTF with the cosine flag set; `progress(rows_done)`.
pub fn synthesize(
    material: &Material,
    views: &DirectionSet,
    lights: &DirectionSet,
    params: &CompressParams,
    progress: &mut dyn FnMut(usize),
) -> Result<FactorizedBtf, CompressError> {
    let mut src = SynthSource::new(material, views, lights);
    // Blocks of whole views, so each view's ray march runs once.
    let params = CompressParams {
        block_rows: if params.block_rows == 0 {
            lights.len()
        } else {
            params.block_rows
        },
        ..params.clone()
    };
    let channels = compress(&mut src, &params, progress)?;
    let mut btf =
        FactorizedBtf::model11(views, lights, material.width(), material.height(), channels);
    btf.header.cosine_flag = true;
    btf.header.measurement_setup = crate::formats::dfmf::text80(&format!(
        "btfgpu synth {} seed {}",
        material.spec.class.name(),
        material.spec.seed
    ));
    Ok(btf)
}

/// Errors of writing a synthetic class.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Bad settings (counts, sizes).
    #[error("{0}")]
    Settings(String),
    /// The job is too large for this machine.
    #[error(transparent)]
    TooLarge(#[from] crate::limits::TooLarge),
    /// Compression failed.
    #[error(transparent)]
    Compress(#[from] CompressError),
    /// A `.btf` could not be written.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// The preview could not be written.
    #[error(transparent)]
    Image(#[from] crate::formats::image::ImageError),
    /// The output folder is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A material JSON could not be read.
    #[error("{path}: {message}")]
    Material { path: String, message: String },
}

/// A synthetic class to write: `count` materials of `class`, material `i` drawn with seed
/// `seed + i` and named `<class>-<i+1, two digits>`.
#[derive(Clone, Debug)]
pub struct ClassJob {
    /// The class.
    pub class: Class,
    /// Number of materials.
    pub count: usize,
    /// Texels.
    pub width: usize,
    /// Texels.
    pub height: usize,
    /// Views and lights (the same set).
    pub directions: DirectionSet,
    /// Components per channel of the stored SVD (capped by the data's rank).
    pub components: usize,
    /// Seed of the first material.
    pub seed: u64,
    /// Stored scalar type.
    pub scalar: crate::formats::Scalar,
    /// Also write a PNG grid of the materials (rows) under a few lights (columns),
    /// rendered exactly from their parameters.
    pub grid: Option<std::path::PathBuf>,
}

/// What [`write_class`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ClassSummary {
    /// The folder.
    pub folder: String,
    /// Material names (`<name>.btf` and `<name>.json` in the folder).
    pub materials: Vec<String>,
    /// Components stored per channel.
    pub components: usize,
    /// Components asked for, when more than the data support.
    pub components_requested: Option<usize>,
    /// The preview grid, if written.
    pub grid: Option<String>,
    /// Seconds.
    pub seconds: f64,
}

/// Lights of the preview grid: (zenith, azimuth) degrees, seen from above.
pub(crate) const GRID_LIGHTS: [(f64, f64); 4] =
    [(0.0, 0.0), (60.0, 0.0), (60.0, 120.0), (75.0, 240.0)];

/// Writes a class into `out` (which must not exist or be an empty folder): everything
/// goes into a temporary folder renamed into place at the end, so an error or an
/// interrupt leaves nothing. `progress(rows_done, rows_total)`.
pub fn write_class(
    job: &ClassJob,
    out: &std::path::Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ClassSummary, SynthError> {
    use crate::directions::Direction;
    if job.count == 0 || job.components == 0 {
        return Err(SynthError::Settings(
            "the count and the components must be at least 1".into(),
        ));
    }
    let start = std::time::Instant::now();
    let rows = job.directions.len() * job.directions.len();
    let texels = job.width * job.height;
    let (components, capped) = crate::compress::cap_components(job.components, rows, texels);
    let params = CompressParams {
        components,
        scalar: job.scalar,
        ..CompressParams::default()
    };
    let what = format!(
        "synthesizing {} x {} texels at {} x {} directions with {components} components",
        job.width,
        job.height,
        job.directions.len(),
        job.directions.len()
    );
    // The material's own tables (height field, 32 horizon maps, parameters) and the
    // compressor's working set.
    let material_bytes = material_bytes(texels);
    let view_block = (texels * job.directions.len() * 3 * 8) as u64;
    crate::limits::check_memory(
        &what,
        material_bytes + view_block + crate::compress::estimate_memory(&params, rows, texels, 3),
    )?;
    let per_material = (texels + rows) as u64 * components as u64 * 3 * job.scalar.size() as u64;
    crate::limits::check_disk(
        &format!("{} materials (--count), each {what}", job.count),
        out,
        per_material.saturating_mul(job.count as u64),
    )?;
    if let Some(g) = &job.grid {
        crate::output::check_target(g)?;
        crate::inputs::check_not_input(g, &[out])?;
    }
    let partial = crate::output::PartialDir::create(out)?;
    let mut tiles = Vec::new();
    let mut names = Vec::new();
    for i in 0..job.count {
        let name = format!("{}-{:02}", job.class.name(), i + 1);
        let spec = MaterialSpec::draw(job.class, job.width, job.height, job.seed + i as u64);
        let material = Material::new(spec.clone());
        let btf = synthesize(
            &material,
            &job.directions,
            &job.directions,
            &params,
            &mut |d| progress(i * rows + d, job.count * rows),
        )?;
        if job.grid.is_some() {
            let vs = material.view_samples(glam::DVec3::Z);
            for (zenith, azimuth) in GRID_LIGHTS {
                let mut rgb = vec![[0.0; 3]; texels];
                material.shade(
                    &vs,
                    Direction::from_degrees(zenith, azimuth).to_vec(),
                    &mut rgb,
                );
                tiles.push(crate::formats::image::Image {
                    width: material.width(),
                    height: material.height(),
                    channels: 3,
                    data: rgb.iter().flat_map(|c| c.map(|x| x as f32)).collect(),
                });
            }
        }
        btf.write(&partial.path().join(format!("{name}.btf")))?;
        let json = partial.path().join(format!("{name}.json"));
        crate::output::write_json(&json, &spec)?;
        names.push(name);
    }
    if let Some(g) = &job.grid {
        crate::formats::image::write_png(g, &crate::formats::image::grid(&tiles, 4, 2), 3.0)?;
    }
    let folder = partial.commit()?;
    Ok(ClassSummary {
        folder: folder.display().to_string(),
        materials: names,
        components,
        components_requested: capped.then_some(job.components),
        grid: job.grid.as_ref().map(|g| g.display().to_string()),
        seconds: start.elapsed().as_secs_f64(),
    })
}

impl MaterialSpec {
    /// Reads and checks a material JSON written by [`write_class`].
    pub fn load(path: &std::path::Path) -> Result<Self, SynthError> {
        let bad = |message: String| SynthError::Material {
            path: path.display().to_string(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| bad(crate::output::io_message(&e)))?;
        let spec: MaterialSpec = serde_json::from_slice(&bytes)
            .map_err(|e| bad(format!("not a btfgpu material JSON: {e}")))?;
        spec.validate().map_err(bad)?;
        // Building it allocates its tables: refuse what cannot fit before anyone does.
        crate::limits::check_memory(
            &format!(
                "the material {} ({} x {} texels)",
                path.display(),
                spec.width,
                spec.height
            ),
            material_bytes(spec.width * spec.height),
        )?;
        Ok(spec)
    }
}

/// Bytes a [`Material`] of `texels` holds (its height field, 32 horizon maps and
/// parameters per texel).
fn material_bytes(texels: usize) -> u64 {
    texels as u64 * (32 * 4 + 16 * 8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// The source's rows, into row-major views (the compressor's) and into column-major
    /// ones (the scratch path), across a view boundary, equal `color::encode` of the plain
    /// shading everywhere (poisoned first, so an unwritten entry fails).
    #[test]
    fn fill_writes_every_entry_in_both_layouts() {
        let set = DirectionSet::ubo2003();
        let m = Material::new(MaterialSpec::draw(Class::Fabric, 37, 29, 3));
        let (nl, texels) = (set.len(), 37 * 29);
        let (start, end) = (nl - 5, nl + 7);
        let b = end - start;
        let mut row_major: Vec<Mat<f64>> = (0..3).map(|_| Mat::full(texels, b, f64::NAN)).collect();
        let mut col_major: Vec<Mat<f64>> = (0..3).map(|_| Mat::full(b, texels, f64::NAN)).collect();
        let mut src = SynthSource::new(&m, &set, &set);
        let mut views: Vec<MatMut<'_, f64>> = row_major
            .iter_mut()
            .map(|x| x.as_mut().transpose_mut())
            .collect();
        src.fill(start, end, &mut views).unwrap();
        let mut views: Vec<MatMut<'_, f64>> = col_major.iter_mut().map(|x| x.as_mut()).collect();
        src.fill(start, end, &mut views).unwrap();
        for i in 0..b {
            let r = start + i;
            let vs = m.view_samples(set.get(r / nl).to_vec());
            let mut rgb = vec![[0.0; 3]; texels];
            m.shade(&vs, set.get(r % nl).to_vec(), &mut rgb);
            for (t, c) in rgb.iter().enumerate() {
                let e = crate::color::encode(*c).unwrap();
                for ch in 0..3 {
                    let (a, bb) = (row_major[ch][(t, i)], col_major[ch][(i, t)]);
                    assert_eq!(a, bb, "row {r} texel {t} channel {ch}");
                    assert!(
                        (a - e[ch]).abs() <= 1e-11 * e[ch].abs().max(1.0),
                        "{a} vs {}",
                        e[ch]
                    );
                }
            }
        }
    }
}
