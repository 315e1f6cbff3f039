//! The built-in example material: a small procedural, spatially varying Ward material on
//! the UBO2014 directions, generated row block by row block straight into the streaming
//! compressor. It lets `btfgpu example` run the whole pipeline (dense BTF -> color model
//! 11 -> truncated SVD -> DFMF -> decoded images) on a machine with no data.

use crate::color;
use crate::compress::RowSource;
use crate::directions::{Direction, DirectionSet};

/// Per-texel parameters of the example material.
#[derive(Clone, Copy, Debug)]
struct Texel {
    diffuse: [f64; 3],
    specular: f64,
    alpha: f64,
    /// Local frame: tangent, bitangent, normal.
    frame: [glam::DVec3; 3],
}

/// A procedural tiled material: diffuse color and gloss vary over bumpy cells.
pub struct ExampleMaterial {
    views: DirectionSet,
    lights: DirectionSet,
    width: usize,
    height: usize,
    texels: Vec<Texel>,
}

impl ExampleMaterial {
    /// A `size` x `size` material on the UBO2014 directions.
    pub fn new(size: usize) -> Self {
        Self::with_directions(size, DirectionSet::ubo2014(), DirectionSet::ubo2014())
    }

    /// A `size` x `size` material on given view and light sets.
    pub fn with_directions(size: usize, views: DirectionSet, lights: DirectionSet) -> Self {
        let mut texels = Vec::with_capacity(size * size);
        let cells = 4.0;
        for y in 0..size {
            for x in 0..size {
                let u = x as f64 / size as f64 * cells;
                let v = y as f64 / size as f64 * cells;
                let (fu, fv) = (u.fract() - 0.5, v.fract() - 0.5);
                let cell = (u.floor() as i64 + 3 * v.floor() as i64).rem_euclid(4);
                // A dome per cell: the normal tilts away from the cell centre.
                let normal = glam::DVec3::new(-1.2 * fu, -1.2 * fv, 1.0).normalize();
                let diffuse = match cell {
                    0 => [0.55, 0.22, 0.10],
                    1 => [0.20, 0.35, 0.55],
                    2 => [0.60, 0.55, 0.45],
                    _ => [0.15, 0.45, 0.20],
                };
                let groove = 1.0 - 0.8 * (-(fu.abs().max(fv.abs()) - 0.5).abs() * 30.0).exp();
                let tangent = glam::DVec3::Y.cross(normal).normalize();
                texels.push(Texel {
                    diffuse: diffuse.map(|c| c * groove),
                    specular: if cell % 2 == 0 { 0.08 } else { 0.02 },
                    alpha: if cell % 2 == 0 { 0.15 } else { 0.35 },
                    frame: [tangent, normal.cross(tangent), normal],
                });
            }
        }
        Self {
            views,
            lights,
            width: size,
            height: size,
            texels,
        }
    }

    /// The view directions.
    pub fn views(&self) -> &DirectionSet {
        &self.views
    }

    /// The light directions.
    pub fn lights(&self) -> &DirectionSet {
        &self.lights
    }

    /// Texels per row.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Texel rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Linear RGB reflectance (times the light cosine) of texel `t` at a view and light.
    pub fn rgb(&self, t: usize, view: Direction, light: Direction) -> [f64; 3] {
        self.rgb_vec(t, view.to_vec(), light.to_vec())
    }

    /// [`ExampleMaterial::rgb`] for unit vectors.
    fn rgb_vec(&self, t: usize, view: glam::DVec3, light: glam::DVec3) -> [f64; 3] {
        let p = &self.texels[t];
        // Rotate into the texel's local frame by the tilt of its normal.
        let [tx, ty, n] = p.frame;
        let local = |d: glam::DVec3| glam::DVec3::new(d.dot(tx), d.dot(ty), d.dot(n));
        let (v, l) = (local(view), local(light));
        if v.z <= 0.0 || l.z <= 0.0 {
            return [1e-4; 3];
        }
        let spec = p.specular * crate::ward::lobe(l, v, glam::DVec3::Z, p.alpha);
        let cos = l.z;
        p.diffuse
            .map(|d| (d / std::f64::consts::PI + spec) * cos + 1e-4)
    }
}

impl RowSource for ExampleMaterial {
    fn rows(&self) -> usize {
        self.views.len() * self.lights.len()
    }

    fn cols(&self) -> usize {
        self.width * self.height
    }

    fn channels(&self) -> usize {
        3
    }

    fn fill(
        &mut self,
        start: usize,
        end: usize,
        out: &mut [faer::MatMut<'_, f64>],
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        use rayon::prelude::*;
        let nl = self.lights.len();
        let cols = self.cols();
        let rows: Vec<Vec<[f64; 3]>> = (start..end)
            .into_par_iter()
            .map(|row| {
                let v = self.views.get(row / nl).to_vec();
                let l = self.lights.get(row % nl).to_vec();
                (0..cols)
                    .map(|t| color::encode(self.rgb_vec(t, v, l)).expect("finite"))
                    .collect()
            })
            .collect();
        crate::compress::scatter_rows(&rows, out);
        Ok(())
    }
}

impl ExampleMaterial {
    /// The linear RGB image at a view and light (3 channels, row 0 at the top).
    pub fn rgb_image(&self, view: Direction, light: Direction) -> crate::formats::image::Image {
        let (v, l) = (view.to_vec(), light.to_vec());
        let data = (0..self.width * self.height)
            .flat_map(|t| self.rgb_vec(t, v, l).map(|x| x as f32))
            .collect();
        crate::formats::image::Image {
            width: self.width,
            height: self.height,
            channels: 3,
            data,
        }
    }
}

/// What [`run`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExampleSummary {
    /// Texels per side.
    pub size: usize,
    /// Views x lights.
    pub directions: [usize; 2],
    /// Components stored per channel.
    pub components: usize,
    /// Components asked for, when more than the data support.
    pub components_requested: Option<usize>,
    /// The `.btf`.
    pub btf: String,
    /// The PNG grid of decoded images.
    pub png: String,
    /// Seconds.
    pub seconds: f64,
}

/// Errors of [`run`].
#[derive(Debug, thiserror::Error)]
pub enum ExampleError {
    /// Bad settings.
    #[error("{0}")]
    Settings(String),
    /// Too large for this machine.
    #[error(transparent)]
    TooLarge(#[from] crate::limits::TooLarge),
    /// Compression failed.
    #[error(transparent)]
    Compress(#[from] crate::compress::CompressError),
    /// Writing the `.btf` failed.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// Decoding failed.
    #[error(transparent)]
    Decode(#[from] crate::formats::decode::DecodeError),
    /// Writing the picture failed.
    #[error(transparent)]
    Image(#[from] crate::formats::image::ImageError),
    /// The output folder is refused.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// The pipeline on the example material: compress a `size` x `size` material at the
/// UBO2014 directions into `components` per channel, write `out/example.btf` and a PNG
/// grid of decoded images `out/example.png` (rows: view zenith 0, 45, 67.5; columns: light
/// azimuth 0, 90, 180, 270 at zenith 45). `progress(rows_done, rows_total)`.
pub fn run(
    out: &std::path::Path,
    size: usize,
    components: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ExampleSummary, ExampleError> {
    use crate::compress::{cap_components, estimate_memory, CompressParams};
    use crate::formats::decode;
    use crate::formats::dfmf::FactorizedBtf;
    if size == 0 || components == 0 {
        return Err(ExampleError::Settings(
            "the size and the components must be at least 1".into(),
        ));
    }
    let start = std::time::Instant::now();
    let views = DirectionSet::ubo2014();
    let rows = views.len() * views.len();
    let texels = size * size;
    let (k, capped) = cap_components(components, rows, texels);
    let params = CompressParams {
        components: k,
        ..CompressParams::default()
    };
    let what = format!("the example at {size} x {size} texels with {k} components");
    // The material's texel table (~ 13 f64 each) and the compressor's working set.
    crate::limits::check_memory(
        &what,
        texels as u64 * 13 * 8 + estimate_memory(&params, rows, texels, 3),
    )?;
    crate::limits::check_disk(
        &what,
        out,
        (texels + rows) as u64 * k as u64 * 3 * params.scalar.size() as u64,
    )?;
    // A new folder is made under a temporary name and renamed at the end, so that an
    // error or Ctrl-C leaves nothing; into an existing folder each file is written
    // atomically.
    let partial = match std::fs::metadata(out) {
        Err(_) => Some(crate::output::PartialDir::create(out)?),
        Ok(meta) if meta.is_dir() => None,
        Ok(meta) => {
            return Err(crate::output::OutputError::NotFolder {
                path: out.display().to_string(),
                what: crate::output::kind_of(&meta),
            }
            .into())
        }
    };
    let dir = partial.as_ref().map_or(out, |p| p.path());
    let mut mat = ExampleMaterial::new(size);
    let (views, lights) = (mat.views().clone(), mat.lights().clone());
    let channels = crate::compress::compress(&mut mat, &params, &mut |d| progress(d, rows))?;
    let mut btf = FactorizedBtf::model11(&views, &lights, size, size, channels);
    // The example's values include the light's cosine.
    btf.header.cosine_flag = true;
    btf.write(&dir.join("example.btf"))?;
    let mut tiles = Vec::new();
    for vt in [0.0, 45.0, 67.5] {
        for lp in [0.0, 90.0, 180.0, 270.0] {
            let (v, l) = decode::nearest_pair(
                &btf,
                Direction::from_degrees(vt, 0.0),
                Direction::from_degrees(45.0, lp),
            );
            tiles.push(decode::decode_rgb(&btf, v, l)?);
        }
    }
    crate::formats::image::write_png(
        &dir.join("example.png"),
        &crate::formats::image::grid(&tiles, 4, 2),
        2.0,
    )?;
    if let Some(p) = partial {
        p.commit()?;
    }
    let (btf_path, png) = (out.join("example.btf"), out.join("example.png"));
    Ok(ExampleSummary {
        size,
        directions: [views.len(), lights.len()],
        components: k,
        components_requested: capped.then_some(components),
        btf: btf_path.display().to_string(),
        png: png.display().to_string(),
        seconds: start.elapsed().as_secs_f64(),
    })
}
