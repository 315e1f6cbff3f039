//! Image-space evaluation: a candidate against a reference, rendered to linear RGB at
//! view-light pairs, the way a user looks at a material.
//!
//! Anything that renders is an [`Appearance`]: a factorized BTF (the stored pair nearest
//! to the asked one), a synthetic material's exact model, an SVBRDF fit. Metrics, over all
//! pixels of all pairs asked:
//!
//! - RMSE in linear RGB and the relative RMSE (`RMSE / RMS(reference)`),
//! - PSNR in dB of the tone-mapped images (8-bit sRGB encoding of `[0, 1]`, exposure 1;
//!   `None`, infinite, when the images are identical),
//! - SSIM (mean structural similarity, `image-compare`'s MSSIM on the tone-mapped sRGB
//!   luminance) on a fixed, spread subset of the pairs,
//! - the relative RMSE by view zenith x light zenith (rings of 15 degrees), where
//!   highlights and grazing angles show how the methods differ.

use serde::Serialize;

use super::EvalError;
use crate::directions::{Direction, DirectionSet};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::image::srgb_encode;

/// Something that renders linear RGB images at any view and light.
pub trait Appearance: Sync {
    /// Texels (width, height).
    fn size(&self) -> (usize, usize);
    /// Linear RGB of every texel (row 0 at the top) under each of `lights`, seen from
    /// `view`. Batched per view because some models prepare per view (ray marching).
    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError>;
    /// The stored view and light sets, for models that have them.
    fn directions(&self) -> Option<(&DirectionSet, &DirectionSet)> {
        None
    }
}

impl Appearance for FactorizedBtf {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        lights
            .iter()
            .map(|&l| {
                let (v, li) = crate::formats::decode::nearest_pair(self, view, l);
                let img = crate::formats::decode::decode_rgb(self, v, li)?;
                Ok(img
                    .data
                    .chunks_exact(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .collect())
            })
            .collect()
    }

    fn directions(&self) -> Option<(&DirectionSet, &DirectionSet)> {
        Some((&self.views, &self.lights))
    }
}

impl Appearance for crate::synth::Material {
    fn size(&self) -> (usize, usize) {
        (self.width(), self.height())
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        let vs = self.view_samples(view.to_vec());
        let mut rgb = vec![[0.0f64; 3]; self.width() * self.height()];
        Ok(lights
            .iter()
            .map(|l| {
                self.shade(&vs, l.to_vec(), &mut rgb);
                rgb.iter().map(|p| p.map(|x| x as f32)).collect()
            })
            .collect())
    }
}

impl Appearance for crate::fit::WardFit {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        let v = view.to_vec();
        Ok(lights
            .iter()
            .map(|l| {
                let l = l.to_vec();
                self.texels
                    .iter()
                    .map(|p| p.eval(v, l).map(|x| x as f32))
                    .collect()
            })
            .collect())
    }
}

/// A reference's images at a fixed set of pairs, rendered once and served to many
/// comparisons (a ray-marched synthetic model is the slow part of a comparison). It
/// renders only the pairs it was made for; any other pair is an error.
pub struct Rendered {
    size: (usize, usize),
    images: std::collections::HashMap<[u64; 4], Vec<[f32; 3]>>,
}

fn pair_key(view: Direction, light: Direction) -> [u64; 4] {
    [
        view.theta.to_bits(),
        view.phi.to_bits(),
        light.theta.to_bits(),
        light.phi.to_bits(),
    ]
}

impl Rendered {
    /// Renders `reference` at the pairs of `views` x `lights` that `pairs` selects.
    pub fn new(
        reference: &dyn Appearance,
        views: &DirectionSet,
        lights: &DirectionSet,
        pairs: Pairs,
    ) -> Result<Self, EvalError> {
        use rayon::prelude::*;
        let list = select_pairs(views, lights, pairs);
        let parts = group_by_view(&list)
            .par_iter()
            .map(|(v, ls)| {
                let view = views.get(*v);
                let ldirs: Vec<_> = ls.iter().map(|&(l, _)| lights.get(l)).collect();
                let imgs = reference.render_view(view, &ldirs)?;
                Ok(ldirs
                    .into_iter()
                    .zip(imgs)
                    .map(|(l, img)| (pair_key(view, l), img))
                    .collect::<Vec<_>>())
            })
            .collect::<Result<Vec<_>, EvalError>>()?;
        Ok(Self {
            size: reference.size(),
            images: parts.into_iter().flatten().collect(),
        })
    }
}

impl Appearance for Rendered {
    fn size(&self) -> (usize, usize) {
        self.size
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        lights
            .iter()
            .map(|&l| {
                self.images.get(&pair_key(view, l)).cloned().ok_or_else(|| {
                    EvalError::Shape("a pair the reference was not rendered at".into())
                })
            })
            .collect()
    }
}

/// Which view-light pairs to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pairs {
    /// Every pair of the direction sets.
    All,
    /// This many seeded random pairs of them.
    Random { count: usize, seed: u64 },
}

/// One cell of the zenith table.
#[derive(Clone, Debug, Serialize)]
pub struct ZenithCell {
    /// View zenith range, degrees.
    pub view_zenith: [f64; 2],
    /// Light zenith range, degrees.
    pub light_zenith: [f64; 2],
    /// Pairs in the cell.
    pub pairs: usize,
    /// Relative RMSE of the cell.
    pub rel_rmse: f64,
    /// Mean FLIP of the cell's pairs (`None` when FLIP was not asked for): the pairs'
    /// count-weighted mean over the cells is [`ImageMetrics::flip`].
    pub flip: Option<f64>,
}

/// Image-space metrics of a candidate against a reference.
#[derive(Clone, Debug, Serialize)]
pub struct ImageMetrics {
    /// View-light pairs evaluated.
    pub pairs: usize,
    /// RMSE in linear RGB.
    pub rmse: f64,
    /// `rmse / RMS(reference)`.
    pub rel_rmse: f64,
    /// PSNR of tone-mapped sRGB, dB; `None` (infinite) when identical.
    pub psnr_db: Option<f64>,
    /// Mean SSIM over the fixed pairs.
    pub ssim: f64,
    /// Pairs SSIM was computed on.
    pub ssim_pairs: usize,
    /// Mean FLIP (NVIDIA's perceptual difference, LDR, of the tone-mapped sRGB images at
    /// the default 67 pixels per degree; 0 identical, 1 most different) over every pair;
    /// `None` when not asked for ([`MetricOptions::flip`]).
    pub flip: Option<f64>,
    /// By view zenith x light zenith.
    pub by_zenith: Vec<ZenithCell>,
}

/// Width of the zenith rings of the table, degrees.
pub(crate) const ZENITH_RING: f64 = 15.0;
/// The zenith ring of the table that `theta` (radians) falls in, of `rings`: ring `i` is
/// `[i, i + 1) * ZENITH_RING` degrees. A direction on a ring's edge (UBO2014 has rings at
/// 15, 30, 45, 60 and 75 degrees) belongs to the ring above it whether its zenith is exact
/// or went through `f32` on its way (a `.btf` file stores directions in `f32`, a
/// quarter-ulp error of about 1e-5 degrees), so a table does not depend on where the
/// candidate's directions came from.
pub(crate) fn zenith_ring(theta: f64, rings: usize) -> usize {
    ((theta.to_degrees() / ZENITH_RING + 1e-6).floor().max(0.0) as usize).min(rings - 1)
}

/// Pairs SSIM is computed on.
pub(crate) const SSIM_PAIRS: usize = 8;

/// The pairs of `views` x `lights` asked for, grouped by view (view, light indices).
pub(crate) fn select_pairs(
    views: &DirectionSet,
    lights: &DirectionSet,
    pairs: Pairs,
) -> Vec<(usize, usize)> {
    let all: Vec<(usize, usize)> = (0..views.len())
        .flat_map(|v| (0..lights.len()).map(move |l| (v, l)))
        .collect();
    match pairs {
        Pairs::All => all,
        Pairs::Random { count, seed } => {
            use rand::seq::SliceRandom;
            use rand::SeedableRng;
            let mut r = rand::rngs::StdRng::seed_from_u64(seed);
            let mut v = all;
            v.shuffle(&mut r);
            v.truncate(count.max(1));
            v.sort_unstable();
            v
        }
    }
}

fn tone(x: f32) -> f32 {
    srgb_encode(if x.is_finite() { x } else { 0.0 })
}

/// The mean of FLIP's error map between two linear RGB images, both tone-mapped to 8-bit
/// sRGB as PSNR and SSIM see them (the `nv-flip` bindings of NVIDIA's reference code).
fn flip_mean(reference: &[[f32; 3]], test: &[[f32; 3]], w: usize, h: usize) -> f64 {
    let rgb8 = |img: &[[f32; 3]]| -> Vec<u8> {
        img.iter()
            .flat_map(|p| p.map(|x| (tone(x) * 255.0 + 0.5).clamp(0.0, 255.0) as u8))
            .collect()
    };
    let (a, b) = (rgb8(reference), rgb8(test));
    if a == b {
        return 0.0;
    }
    let (w, h) = (w as u32, h as u32);
    let map = nv_flip::flip(
        nv_flip::FlipImageRgb8::with_data(w, h, &a),
        nv_flip::FlipImageRgb8::with_data(w, h, &b),
        nv_flip::DEFAULT_PIXELS_PER_DEGREE,
    );
    nv_flip::FlipPool::from_image(&map).mean() as f64
}

fn gray(img: &[[f32; 3]], w: usize, h: usize) -> image::GrayImage {
    image::GrayImage::from_fn(w as u32, h as u32, |x, y| {
        let p = img[y as usize * w + x as usize];
        let yv = 0.2126 * tone(p[0]) + 0.7152 * tone(p[1]) + 0.0722 * tone(p[2]);
        image::Luma([(yv * 255.0 + 0.5).clamp(0.0, 255.0) as u8])
    })
}

/// The pairs of [`select_pairs`] grouped by view (they come grouped): per view, its light
/// indices and their positions in `list`.
pub(crate) fn group_by_view(list: &[(usize, usize)]) -> Vec<(usize, Vec<(usize, usize)>)> {
    let mut by_view: Vec<(usize, Vec<(usize, usize)>)> = Vec::new();
    for (i, &(v, l)) in list.iter().enumerate() {
        match by_view.last_mut() {
            Some((vv, ls)) if *vv == v => ls.push((l, i)),
            _ => by_view.push((v, vec![(l, i)])),
        }
    }
    by_view
}

/// What a comparison computes beyond the RMSE, PSNR, SSIM and the zenith table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MetricOptions {
    /// FLIP over every pair (the costliest metric on small images: about 70 us a pair at
    /// 16 x 16 texels, more than rendering both images).
    pub flip: bool,
}

impl Default for MetricOptions {
    fn default() -> Self {
        Self { flip: true }
    }
}

/// Compares `candidate` with `reference` at the pairs of `views` x `lights` asked for,
/// with every metric.
pub fn compare_images(
    reference: &dyn Appearance,
    candidate: &dyn Appearance,
    views: &DirectionSet,
    lights: &DirectionSet,
    pairs: Pairs,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ImageMetrics, EvalError> {
    let all = MetricOptions::default();
    compare_images_with(reference, candidate, views, lights, pairs, all, progress)
}

/// [`compare_images`] with a choice of the metrics computed.
pub fn compare_images_with(
    reference: &dyn Appearance,
    candidate: &dyn Appearance,
    views: &DirectionSet,
    lights: &DirectionSet,
    pairs: Pairs,
    metrics: MetricOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ImageMetrics, EvalError> {
    use rayon::prelude::*;
    let (w, h) = reference.size();
    if candidate.size() != (w, h) {
        let (cw, ch) = candidate.size();
        return Err(EvalError::Shape(format!(
            "texel sizes differ: {w} x {h} (reference) vs {cw} x {ch} (candidate)"
        )));
    }
    let list = select_pairs(views, lights, pairs);
    if list.is_empty() {
        return Err(EvalError::Shape("no view-light pairs to evaluate".into()));
    }
    // SSIM on a fixed spread of the pairs (the last one the most grazing in the order).
    let ssim_at: Vec<usize> = (0..SSIM_PAIRS.min(list.len()))
        .map(|i| i * (list.len() - 1) / (SSIM_PAIRS.min(list.len()) - 1).max(1))
        .collect();
    let rings = (90.0 / ZENITH_RING).ceil() as usize;
    let ring = |d: Direction| zenith_ring(d.theta, rings);
    let by_view = group_by_view(&list);
    #[derive(Default, Clone)]
    struct Acc {
        err: f64,
        refsq: f64,
        tone_err: f64,
        n: usize,
        /// Per zenith cell: squared error, squared reference, pairs, FLIP sum.
        cells: Vec<(f64, f64, usize, f64)>,
        ssim: Vec<f64>,
        flip: f64,
    }
    let mut done = 0;
    let total = list.len();
    let mut acc = Acc {
        cells: vec![(0.0, 0.0, 0, 0.0); rings * rings],
        ..Acc::default()
    };
    // Views in parallel batches, so progress can be reported between them.
    for batch in by_view.chunks(rayon::current_num_threads().max(1) * 2) {
        let parts: Vec<Result<Acc, EvalError>> = batch
            .par_iter()
            .map(|(v, ls)| {
                let view = views.get(*v);
                let ldirs: Vec<Direction> = ls.iter().map(|&(l, _)| lights.get(l)).collect();
                let r = reference.render_view(view, &ldirs)?;
                let c = candidate.render_view(view, &ldirs)?;
                let mut a = Acc {
                    cells: vec![(0.0, 0.0, 0, 0.0); rings * rings],
                    ..Acc::default()
                };
                for (k, &(l, pos)) in ls.iter().enumerate() {
                    let (mut e, mut rs) = (0.0, 0.0);
                    for (p, q) in r[k].iter().zip(&c[k]) {
                        for ch in 0..3 {
                            let d = (q[ch] - p[ch]) as f64;
                            e += d * d;
                            rs += (p[ch] as f64) * (p[ch] as f64);
                            let td = (tone(q[ch]) - tone(p[ch])) as f64;
                            a.tone_err += td * td;
                        }
                    }
                    let flip = if metrics.flip {
                        flip_mean(&r[k], &c[k], w, h)
                    } else {
                        0.0
                    };
                    a.flip += flip;
                    a.err += e;
                    a.refsq += rs;
                    a.n += w * h * 3;
                    let cell = &mut a.cells[ring(view) * rings + ring(lights.get(l))];
                    cell.0 += e;
                    cell.1 += rs;
                    cell.2 += 1;
                    cell.3 += flip;
                    if ssim_at.contains(&pos) {
                        let s = image_compare::gray_similarity_structure(
                            &image_compare::Algorithm::MSSIMSimple,
                            &gray(&r[k], w, h),
                            &gray(&c[k], w, h),
                        )
                        .map_err(|e| EvalError::Shape(format!("SSIM: {e}")))?;
                        a.ssim.push(s.score);
                    }
                }
                Ok(a)
            })
            .collect();
        for p in parts {
            let p = p?;
            acc.err += p.err;
            acc.refsq += p.refsq;
            acc.tone_err += p.tone_err;
            acc.n += p.n;
            acc.ssim.extend(p.ssim);
            acc.flip += p.flip;
            for (x, y) in acc.cells.iter_mut().zip(&p.cells) {
                x.0 += y.0;
                x.1 += y.1;
                x.2 += y.2;
                x.3 += y.3;
            }
        }
        done += batch.iter().map(|(_, ls)| ls.len()).sum::<usize>();
        progress(done, total);
    }
    let n = acc.n.max(1) as f64;
    let rmse = (acc.err / n).sqrt();
    let rms_ref = (acc.refsq / n).sqrt();
    let tone_mse = acc.tone_err / n;
    let by_zenith = (0..rings * rings)
        .filter(|&i| acc.cells[i].2 > 0)
        .map(|i| {
            let (e, r, k, fl) = acc.cells[i];
            let (vr, lr) = (i / rings, i % rings);
            let range = |x: usize| [x as f64 * ZENITH_RING, (x + 1) as f64 * ZENITH_RING];
            ZenithCell {
                view_zenith: range(vr),
                light_zenith: range(lr),
                pairs: k,
                rel_rmse: (e / r.max(1e-300)).sqrt(),
                flip: metrics.flip.then(|| fl / k as f64),
            }
        })
        .collect();
    Ok(ImageMetrics {
        pairs: list.len(),
        rmse,
        rel_rmse: rmse / rms_ref.max(1e-300),
        psnr_db: (tone_mse > 0.0).then(|| 10.0 * (1.0 / tone_mse).log10()),
        ssim: acc.ssim.iter().sum::<f64>() / acc.ssim.len().max(1) as f64,
        ssim_pairs: acc.ssim.len(),
        flip: metrics.flip.then(|| acc.flip / list.len() as f64),
        by_zenith,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every UBO2014 ring falls in the same table ring whether its zenith is exact or
    /// went through `f32` (as in a `.btf` file), including the rings on the table's edges.
    #[test]
    fn zenith_rings_do_not_depend_on_f32_rounding() {
        let rings = (90.0 / ZENITH_RING).ceil() as usize;
        let set = DirectionSet::ubo2014();
        let mut on_edge = 0;
        for i in 0..set.len() {
            let exact = set.get(i).theta;
            let deg = exact.to_degrees();
            let q = deg / ZENITH_RING;
            let expected = if (q - q.round()).abs() < 1e-9 {
                q.round() as usize
            } else {
                q.floor() as usize
            }
            .min(rings - 1);
            let rounded = exact as f32 as f64;
            let below = f64::from_bits(exact.to_bits().saturating_sub(64));
            for theta in [exact, rounded, below] {
                assert_eq!(
                    zenith_ring(theta, rings),
                    expected,
                    "{deg} degrees as {theta}"
                );
            }
            on_edge += usize::from((q - q.round()).abs() < 1e-9 && q.round() > 0.0);
        }
        assert!(
            on_edge > 0,
            "no UBO2014 ring on a table edge: the test tests nothing"
        );
        assert_eq!(zenith_ring(0.0, rings), 0);
        assert_eq!(zenith_ring(90f64.to_radians(), rings), rings - 1);
        assert_eq!(zenith_ring(14.9f64.to_radians(), rings), 0);
    }
}
