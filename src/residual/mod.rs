//! The analytic-plus-data-driven model (`docs/method.md#ward-residual`): each texel's
//! Ward fit carries the appearance everywhere (the *carrier*), and a class basis learned
//! from the training materials' residuals against their own Ward fits carries what the
//! Ward model misses where the capture shows it.
//!
//! In color model 11 (`docs/color-model.md`) the model is
//!
//! `e(t, v, l) = encode(carrier_t(v, l)) + U r_t`
//!
//! with `carrier_t` the texel's Ward value plus a small Lambertian floor
//! ([`CARRIER_FLOOR`], so that its logarithm is finite wherever a light is above the
//! sample plane) and `r_t` the texel's residual coefficients. Where nothing is measured
//! the Tikhonov shrinkage pulls `r_t` toward zero, that is toward the Ward fit, instead of
//! toward the class basis's extrapolation.
//!
//! This module owns:
//!
//! - `carrier`: the carrier value of a fitted texel;
//! - `training_residual`: a training material's residual against its Ward fit, over
//!   every row of its direction sets, truncated to a few components, as a factorized BTF
//!   the [`crate::basis::BasisLearner`] takes like any material;
//! - `residual_capture`: a capture whose values are the residuals of another against
//!   its Ward fit, which [`crate::reconstruct::reconstruct_capture`] solves like any
//!   capture (the residual basis in place of the class basis);
//! - `WardResidual`: the sum, as an [`Appearance`];
//! - the product path: [`ResidualSpec`] (what a residual basis was learned with),
//!   [`learn`] (a residual basis from training BTFs, `basis --residual`), `factors`
//!   (the carrier as DFMF factors) and [`reconstruct`] (`reconstruct --prior carrier`:
//!   carrier fit, residual solve and one `.btf`), with [`NormalBlend`]: the free-normal
//!   carrier mixed in toward the normal;
//! - the view blends `bench fidelity` scores before a mix becomes a product
//!   (`ViewBlend`, `CarrierSwap`).

mod carriers;
pub(crate) mod factors;
pub mod learn;
pub mod reconstruct;

pub use factors::DEFAULT_CARRIER_RANK;
pub use learn::learn_residual_basis;
pub use reconstruct::{reconstruct_carrier, CarrierReconstruction};

use std::path::Path;

use faer::Mat;
use glam::DVec3;
use rayon::prelude::*;

use self::carriers::{Carriers, Luminance};
use crate::capture::MemoryImage;
use crate::capture::{Capture, CaptureError, CaptureWriter, Kind};
use crate::color::{decode, encode, EPS, Y_MIN};
use crate::directions::Direction;
use crate::eval::{Appearance, EvalError};
use crate::fit::{WardFit, WardParams};
use crate::formats::dfmf::{Channel, FactorizedBtf};
use crate::formats::image::Image;
use crate::formats::Scalar;

/// The Lambertian floor of the carrier, as a fraction of the texel's diffuse albedo (or
/// an albedo of [`CARRIER_FLOOR`] for a black texel), lit with the geometric normal: a
/// Ward value is exactly 0 where the light is below a tilted normal's horizon, and the
/// logarithm of 0 would make the residual there as large as the clamp of the color model.
pub const CARRIER_FLOOR: f64 = 0.01;

/// What a residual basis was learned with (stored in the basis file): the carrier of its
/// training residuals and the simulated captures they were fitted on. A capture
/// reconstructed with the basis should come from the same device.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResidualSpec {
    /// The carrier model, one of [`CARRIERS`]: [`LINEAR_NORMALS`] (closed form) or
    /// [`WARD_REFINED`] (closed form, then a few nonlinear steps).
    pub carrier: String,
    /// The normals' window radius in texels (`(2 radius + 1)^2` texels).
    pub radius: usize,
    /// The device the training captures were simulated with (a preset name or a file).
    pub device: String,
    /// Their shot noise, photons per unit of reflectance (0: exact values).
    pub photons: f64,
    /// Their noise seed.
    pub seed: u64,
    /// Components each training residual was truncated to.
    pub components: usize,
}

/// The closed-form carrier: the fit of [`crate::fit::linear`] with photometric-stereo
/// normals averaged over the window.
pub const LINEAR_NORMALS: &str = "linear-normals";

/// The refined carrier: [`LINEAR_NORMALS`] as the start of [`REFINE_ITERATIONS`]
/// Levenberg-Marquardt steps of the Ward fit per texel (normal, lobe and albedo free;
/// `docs/method.md#the-refined-carrier`).
pub const WARD_REFINED: &str = "ward-refined";

/// The lobe-refined carrier: [`WARD_REFINED`] with the normal held at the closed form's
/// (albedo, specular strength and roughness refined; the normals stay smooth).
pub const WARD_LOBE: &str = "ward-lobe";

/// The carrier `basis --residual` learns with by default: [`WARD_LOBE`], the development
/// set's winner, confirmed on the report set (`docs/method.md#the-lobe-refined-carrier`).
pub const DEFAULT_CARRIER: &str = WARD_LOBE;

/// The carrier models a residual basis may name.
pub const CARRIERS: [&str; 3] = [LINEAR_NORMALS, WARD_REFINED, WARD_LOBE];

/// Levenberg-Marquardt steps of [`WARD_REFINED`] (on a development leather the third
/// step gives most of what the full nonlinear fit gives: `docs/method.md`).
pub const REFINE_ITERATIONS: usize = 3;

/// The carrier of `spec` fitted to the listed texels of a capture (row-major indices; all
/// of them, in order, for a fit of the capture's size).
pub(crate) fn fit_carrier(
    capture: &Capture,
    texels: &[usize],
    spec: &ResidualSpec,
) -> Result<WardFit, crate::fit::FitError> {
    let refined = |free_normal| {
        crate::fit::linear::fit_refined(
            capture,
            texels,
            spec.radius,
            REFINE_ITERATIONS,
            free_normal,
        )
    };
    match spec.carrier.as_str() {
        WARD_REFINED => refined(true),
        WARD_LOBE => refined(false),
        _ => crate::fit::linear::fit_linear_normals(capture, texels, spec.radius),
    }
}

/// The automatic lambda's tolerance, in standard errors, for the residual solve of a
/// carrier reconstruction when none is asked for
/// ([`crate::solve::AutoLambda::standard_errors`]): half the class basis's one standard
/// error, so the residual keeps more of the texture the samples show
/// (`docs/method.md#the-residuals-lambda`, chosen on two development seeds).
pub const RESIDUAL_STANDARD_ERRORS: f64 = 0.5;

/// The product's [`NormalBlend`]: half the free-normal carrier at view zeniths below 56
/// degrees (UBO2014's view rings up to 52.5), none above, its normals refined one step
/// from the held fit (`docs/method.md#free-normals-toward-the-normal`, chosen on two
/// development seeds; the step within the cost bound).
pub const DEFAULT_NORMAL_BLEND: NormalBlend = NormalBlend {
    weight: 0.5,
    ramp: [56.0, 56.0],
    start: FreeStart::Held(1),
};

/// The normals' window radius of the product's carrier (5 x 5 texels: `docs/method.md`,
/// chosen on the development set).
pub const DEFAULT_RADIUS: usize = 2;

/// Most window radius accepted.
pub const MAX_RADIUS: usize = 16;

impl std::fmt::Display for ResidualSpec {
    /// One line, as `info` and `basis` print it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let side = 2 * self.radius + 1;
        write!(
            f,
            "carrier {} (normals over {side} x {side} texels), training captures by {} ({} photons, seed {}), residuals of {} components",
            self.carrier, self.device, self.photons, self.seed, self.components
        )
    }
}

impl ResidualSpec {
    /// Checks the values a file could hold.
    pub fn check(&self) -> Result<(), String> {
        if !CARRIERS.contains(&self.carrier.as_str()) {
            return Err(format!(
                "carrier {:?} is not known ({} are)",
                self.carrier,
                CARRIERS.map(|c| format!("{c:?}")).join(", ")
            ));
        }
        if self.radius > MAX_RADIUS {
            return Err(format!("radius {} is over {MAX_RADIUS}", self.radius));
        }
        if !(self.photons.is_finite() && self.photons >= 0.0) {
            return Err(format!("photons {} must be finite and >= 0", self.photons));
        }
        if self.components == 0 {
            return Err("components must be at least 1".into());
        }
        Ok(())
    }
}

/// Errors of the residual model.
#[derive(Debug, thiserror::Error)]
pub enum ResidualError {
    /// The BTF, fit and texel list do not belong together.
    #[error("residual model: {0}")]
    Shape(String),
    /// A capture could not be read or written.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The carrier could not be fitted.
    #[error(transparent)]
    Fit(Box<crate::fit::FitError>),
    /// The eigendecomposition of a residual's Gram matrix failed.
    #[error("residual model: the eigendecomposition of channel {0}'s residual failed")]
    Eigen(&'static str),
}

/// The carrier of a fitted texel at unit view `v` and light `l` (sample frame): linear
/// RGB, the light's cosine included, as captured.
pub(crate) fn carrier(p: &WardParams, v: DVec3, l: DVec3) -> [f64; 3] {
    let w = p.eval(v, l);
    let mean = p.diffuse.iter().map(|&d| d as f64).sum::<f64>() / 3.0;
    let albedo = if mean > 0.0 { mean } else { 1.0 };
    let floor = CARRIER_FLOOR * albedo / std::f64::consts::PI * l.z.max(0.0);
    w.map(|x| x + floor)
}

/// The carrier in color model 11 (below every light's horizon: the color model's
/// clamp, as for a black measurement): what a carrier reconstruction's file holds for the
/// texel, beside its residual.
pub fn carrier_encoded(p: &WardParams, v: DVec3, l: DVec3) -> [f64; 3] {
    encode(carrier(p, v, l)).unwrap_or([(Y_MIN + EPS).ln(), 0.0, 0.0])
}

/// The residual of a training material against a Ward fit of some of its texels:
/// `encode(btf) - encode(carrier)` at every row of the BTF's direction sets for texels
/// `texels` (the fit's texels, in order: [`crate::fit::fit_capture_texels`]), truncated
/// per channel to its `components` leading singular directions. The result is a
/// factorized BTF of `texels.len()` x 1 texels (its values are residuals, not colors;
/// only [`crate::basis::BasisLearner::add`] should take it).
pub(crate) fn training_residual(
    btf: &FactorizedBtf,
    fit: &WardFit,
    texels: &[usize],
    components: usize,
) -> Result<FactorizedBtf, ResidualError> {
    let n = texels.len();
    if fit.texels.len() != n || n == 0 {
        return Err(ResidualError::Shape(format!(
            "a fit of {} texels for {n} listed texels",
            fit.texels.len()
        )));
    }
    if let Some(bad) = texels.iter().find(|&&t| t >= btf.texels()) {
        return Err(ResidualError::Shape(format!(
            "texel {bad} is outside the BTF's {} texels",
            btf.texels()
        )));
    }
    if btf.color_model != crate::color::COLOR_MODEL_LOG_YUV || btf.channels.len() != 3 {
        return Err(ResidualError::Shape(
            "the training BTF is not in color model 11 with 3 channels".into(),
        ));
    }
    let (nv, nl) = (btf.views.len(), btf.lights.len());
    let rows = nv * nl;
    // Row-major rows x n per channel, filled a view at a time in parallel.
    let mut r: [Vec<f64>; 3] = [0, 1, 2].map(|_| vec![0.0; rows * n]);
    {
        let [r0, r1, r2] = &mut r;
        r0.par_chunks_mut(nl * n)
            .zip(r1.par_chunks_mut(nl * n))
            .zip(r2.par_chunks_mut(nl * n))
            .enumerate()
            .for_each(|(v, ((a, b), c))| {
                let vd = btf.views.get(v).to_vec();
                for l in 0..nl {
                    let ld = btf.lights.get(l).to_vec();
                    let row = v * nl + l;
                    for (i, &t) in texels.iter().enumerate() {
                        let e = carrier_encoded(&fit.texels[i], vd, ld);
                        let at = l * n + i;
                        a[at] = btf.channels[0].value(row, t) - e[0];
                        b[at] = btf.channels[1].value(row, t) - e[1];
                        c[at] = btf.channels[2].value(row, t) - e[2];
                    }
                }
            });
    }
    let mut channels = Vec::with_capacity(3);
    for (c, values) in r.iter().enumerate() {
        let m = crate::layout::mat_from_row_major(rows, n, values, |x| x);
        channels.push(truncate(m.as_ref(), components, c)?);
    }
    Ok(FactorizedBtf::model11(
        &btf.views,
        &btf.lights,
        n,
        1,
        channels,
    ))
}

/// The rank-`k` truncation `R V_k V_k^T` of a rows x n matrix from the eigenvectors of
/// its Gram matrix, as factors `U = R V_k` and `SxV = V_k` (so the learner's Gram factor
/// of `SxV` is the identity and it merges `R V_k` itself).
fn truncate(r: faer::MatRef<'_, f64>, k: usize, channel: usize) -> Result<Channel, ResidualError> {
    let n = r.ncols();
    let k = k.clamp(1, n);
    let evd = crate::solve::gram(r, r)
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| ResidualError::Eigen(crate::basis::CHANNEL_NAMES[channel]))?;
    let s = evd.S().column_vector();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
    let mut vk = Mat::<f64>::zeros(n, k);
    for (j, &i) in order.iter().take(k).enumerate() {
        for row in 0..n {
            vk[(row, j)] = evd.U()[(row, i)];
        }
    }
    let u = r * &vk;
    let sigma = order
        .iter()
        .take(k)
        .map(|&i| s[i].max(0.0).sqrt())
        .collect();
    Ok(Channel {
        scalar: Scalar::F32,
        components: k,
        sigma,
        u: crate::layout::row_major_of(u.as_ref(), |x| x),
        sxv: crate::layout::row_major_of(vk.as_ref(), |x| x),
    })
}

/// Writes to `out` a capture with the images of `capture`, each value replaced by its
/// residual against the fit's carrier at that image's view and light: an image whose
/// color model 11 encoding is `encode(value) - encode(carrier)` (mono images: the
/// luminance channel alone). The fit must be of the whole capture. Masked captures are
/// refused (their masks would have to travel too).
pub(crate) fn residual_capture(
    capture: &Capture,
    fit: &WardFit,
    out: &Path,
) -> Result<Capture, ResidualError> {
    let (w, h) = fit_size(capture, fit)?;
    let carriers = Carriers::new(fit.texels.iter());
    if let Some(e) = capture.manifest.images.iter().find(|e| e.mask.is_some()) {
        return Err(ResidualError::Shape(format!(
            "{}: image {} has a mask; the residual model takes unmasked captures",
            capture.dir.display(),
            e.file
        )));
    }
    let mut writer = CaptureWriter::new(out, w, h, Scalar::F32)?;
    let names: Vec<String> = (0..capture.len())
        .map(|i| format!("img-{i:05}.exr"))
        .collect();
    (0..capture.len())
        .into_par_iter()
        .try_for_each(|i| -> Result<(), ResidualError> {
            let img = capture.load(i)?;
            let (v, l) = (img.entry.view.to_vec(), img.entry.light.to_vec());
            let data = residual_values(&img.image, img.entry.kind, &carriers, v, l);
            let res = Image {
                width: w,
                height: h,
                channels: img.image.channels,
                data,
            };
            writer.write_file(&names[i], img.entry.kind, &res)?;
            Ok(())
        })?;
    for (i, e) in capture.manifest.images.iter().enumerate() {
        writer.push_entry(&names[i], e.kind, e.view, e.light);
    }
    let dir = writer.finish()?;
    Ok(Capture::open(&dir)?)
}

/// The capture's size, refused unless the fit is of the whole capture.
fn fit_size(capture: &Capture, fit: &WardFit) -> Result<(usize, usize), ResidualError> {
    let (w, h) = (capture.manifest.width, capture.manifest.height);
    if (fit.width, fit.height) != (w, h) {
        return Err(ResidualError::Shape(format!(
            "a fit of {} x {} texels for a capture of {w} x {h}",
            fit.width, fit.height
        )));
    }
    Ok((w, h))
}

/// [`residual_capture`] held in memory ([`Capture::from_memory`]): the same images,
/// masks kept, nothing written.
pub(crate) fn residual_in_memory(
    capture: &Capture,
    fit: &WardFit,
) -> Result<Capture, ResidualError> {
    let (w, h) = fit_size(capture, fit)?;
    let carriers = Carriers::new(fit.texels.iter());
    let images = (0..capture.len())
        .into_par_iter()
        .map(|i| -> Result<MemoryImage, ResidualError> {
            let img = capture.load(i)?;
            let (v, l) = (img.entry.view.to_vec(), img.entry.light.to_vec());
            let data = residual_values(&img.image, img.entry.kind, &carriers, v, l);
            Ok(MemoryImage {
                kind: img.entry.kind,
                view: img.entry.view,
                light: img.entry.light,
                image: Image {
                    width: w,
                    height: h,
                    channels: img.image.channels,
                    data,
                },
                mask: img.mask,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Capture::from_memory(&capture.dir, w, h, images)?)
}

/// The residual image's values for one image (see `residual_capture`):
/// `decode(encode(y) - encode(carrier))`, the carriers of a chunk of texels at a time
/// ([`carriers::Carriers`]). Its luminance is the ratio of the two clamped luminances
/// (`exp(ln a - ln b) = a / b`), so neither logarithm is taken; a non-finite sample gives
/// the carrier's own value, a residual of 0.
fn residual_values(img: &Image, kind: Kind, carriers: &Carriers, v: DVec3, l: DVec3) -> Vec<f32> {
    const CHUNK: usize = 256;
    let ch = img.channels;
    let mut out = vec![0f32; img.data.len()];
    let mut c = [[0.0f64; CHUNK]; 3];
    for (block, (ob, pb)) in out
        .chunks_mut(ch * CHUNK)
        .zip(img.data.chunks(ch * CHUNK))
        .enumerate()
    {
        let nt = pb.len() / ch;
        let [c0, c1, c2] = &mut c;
        let cs = [&mut c0[..nt], &mut c1[..nt], &mut c2[..nt]];
        carriers.at(block * CHUNK, v, l, Luminance::Linear, cs);
        for (t, (o, p)) in ob.chunks_exact_mut(ch).zip(pb.chunks_exact(ch)).enumerate() {
            // The carrier's clamped luminance plus EPS, and its encoded chroma.
            let (ye, e1, e2) = (c[0][t], c[1][t], c[2][t]);
            match kind {
                Kind::Mono => {
                    let y = p[0] as f64;
                    let ratio = if y.is_finite() {
                        (y.max(Y_MIN) + EPS) / ye
                    } else {
                        1.0
                    };
                    o[0] = (ratio - EPS) as f32;
                }
                Kind::Rgb => {
                    let rgb = [p[0], p[1], p[2]].map(f64::from);
                    let (ratio, m1, m2) = if rgb.iter().all(|x| x.is_finite()) {
                        let [y, u, v] = crate::color::rgb_to_yuv(rgb);
                        if y <= Y_MIN {
                            ((Y_MIN + EPS) / ye, 0.0, 0.0)
                        } else {
                            ((y + EPS) / ye, (u - EPS) / y, (v - EPS) / y)
                        }
                    } else {
                        (1.0, e1, e2)
                    };
                    let y = ratio - EPS;
                    let yuv = [y, (m1 - e1) * y + EPS, (m2 - e2) * y + EPS];
                    let rgb = crate::color::yuv_to_rgb(yuv);
                    for c in 0..3 {
                        o[c] = rgb[c] as f32;
                    }
                }
            }
        }
    }
    out
}

/// The model: a Ward fit's carrier plus a reconstructed residual BTF (of the same
/// texels), evaluated at the residual's nearest stored view and light.
pub(crate) struct WardResidual<'a> {
    /// The per-texel fit (the carrier).
    pub fit: &'a WardFit,
    /// The residual's coefficients on the residual basis, as a BTF.
    pub residual: &'a FactorizedBtf,
}

impl WardResidual<'_> {
    /// Linear RGB of every texel at one view and light.
    fn values(&self, view: Direction, light: Direction) -> Vec<[f32; 3]> {
        let (vi, li) = crate::formats::decode::nearest_pair(self.residual, view, light);
        let r = self.residual.channel_values(vi, li);
        let (v, l) = (view.to_vec(), light.to_vec());
        self.fit
            .texels
            .par_iter()
            .zip(r.par_iter())
            .map(|(p, r)| {
                let e = carrier_encoded(p, v, l);
                decode([e[0] + r[0], e[1] + r[1], e[2] + r[2]]).map(|x| x as f32)
            })
            .collect()
    }
}

impl Appearance for WardResidual<'_> {
    fn size(&self) -> (usize, usize) {
        (self.fit.width, self.fit.height)
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        if self.residual.texels() != self.fit.texels.len() {
            return Err(EvalError::Shape(format!(
                "a residual of {} texels on a fit of {}",
                self.residual.texels(),
                self.fit.texels.len()
            )));
        }
        Ok(lights.iter().map(|&l| self.values(view, l)).collect())
    }
}

/// One model inside the directions a capture covers and another outside them: a view-light
/// pair is covered when its view zenith is at most `max_view` and its light zenith at most
/// `max_light` (radians; a capture's largest, [`coverage`]).
pub(crate) struct CoverageBlend<'a> {
    /// The model where the capture measures (the reconstruction).
    pub inside: &'a dyn Appearance,
    /// The model where it does not (the Ward fit and its residual).
    pub outside: &'a dyn Appearance,
    /// Largest view zenith covered, radians.
    pub max_view: f64,
    /// Largest light zenith covered, radians.
    pub max_light: f64,
}

/// The largest view and light zenith of a capture's images, radians.
pub fn coverage(capture: &Capture) -> (f64, f64) {
    capture
        .manifest
        .images
        .iter()
        .fold((0.0f64, 0.0f64), |(v, l), e| {
            (v.max(e.view.theta), l.max(e.light.theta))
        })
}

impl Appearance for CoverageBlend<'_> {
    fn size(&self) -> (usize, usize) {
        self.inside.size()
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        if self.inside.size() != self.outside.size() {
            return Err(EvalError::Shape("the blended models differ in size".into()));
        }
        let covered =
            |l: &Direction| view.theta <= self.max_view + 1e-9 && l.theta <= self.max_light + 1e-9;
        let (ins, outs): (Vec<Direction>, Vec<Direction>) = lights.iter().partition(|l| covered(l));
        let mut a = self.inside.render_view(view, &ins)?.into_iter();
        let mut b = self.outside.render_view(view, &outs)?.into_iter();
        lights
            .iter()
            .map(|l| {
                if covered(l) { a.next() } else { b.next() }
                    .ok_or_else(|| EvalError::Shape("a model rendered too few images".into()))
            })
            .collect()
    }
}

/// How much of the free-normal carrier a carrier reconstruction mixes into the held-normal
/// one, by view zenith (`docs/method.md#free-normals-toward-the-normal`): the share is
/// `weight` up to `ramp[0]` degrees of view zenith, 0 from `ramp[1]`, linear between. The
/// mix is in the color model, so the written file holds it exactly
/// (`factors::blended_carrier_factors`, the residual's rows scaled by the rest).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalBlend {
    /// The free-normal carrier's largest share, in `[0, 1]` (0: the held normals alone).
    pub weight: f64,
    /// View zenith in degrees where the share starts to fall and where it is gone.
    pub ramp: [f64; 2],
    /// Where the free-normal refinement starts, and how many steps it takes.
    pub start: FreeStart,
}

/// Where the free-normal refinement of a [`NormalBlend`] starts
/// (`docs/method.md#free-normals-toward-the-normal`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FreeStart {
    /// From the closed-form fit, [`REFINE_ITERATIONS`] steps: the held refinement's start
    /// and steps, with the normals free.
    ClosedForm,
    /// From the held-normal refinement's result, this many steps (at least 1).
    Held(usize),
}

impl FreeStart {
    /// The name the sidecar records: `closed-form` or `held+K`.
    pub fn name(&self) -> String {
        match self {
            FreeStart::ClosedForm => "closed-form".into(),
            FreeStart::Held(k) => format!("held+{k}"),
        }
    }
}

impl NormalBlend {
    /// No free normals: the lobe-refined carrier alone (the product until stop 33).
    pub const OFF: NormalBlend = NormalBlend {
        weight: 0.0,
        ramp: [90.0, 90.0],
        start: FreeStart::ClosedForm,
    };

    /// The free-normal carrier's share at view zenith `theta` (radians).
    pub fn at(&self, theta: f64) -> f64 {
        let [a, b] = self.ramp.map(f64::to_radians);
        let w = if theta <= a + 1e-9 {
            1.0
        } else if theta >= b - 1e-9 {
            0.0
        } else {
            (b - theta) / (b - a)
        };
        w * self.weight
    }

    /// Checks the values an option could hold.
    pub fn check(&self) -> Result<(), String> {
        let [a, b] = self.ramp;
        if !(0.0..=1.0).contains(&self.weight) {
            return Err(format!(
                "the free normals' share {} is not in [0, 1]",
                self.weight
            ));
        }
        if !(a.is_finite() && b.is_finite() && 0.0 <= a && a <= b) {
            return Err(format!(
                "the free normals' view-zenith ramp [{a}, {b}] is not 0 <= start <= end"
            ));
        }
        if self.start == FreeStart::Held(0) {
            return Err("the free normals' refinement from the held fit takes no step".into());
        }
        Ok(())
    }
}

/// Two models mixed by the view's zenith in the color model (`encode`'s log luminance and
/// chroma ratios, as a DFMF file holds a [`NormalBlend`]): `low` with the blend's share,
/// `high` with the rest (`bench fidelity`'s view blends).
pub(crate) struct ViewBlend<'a> {
    /// The model toward the normal.
    pub low: &'a dyn Appearance,
    /// The model toward grazing views.
    pub high: &'a dyn Appearance,
    /// `low`'s share by view zenith.
    pub blend: NormalBlend,
}

impl Appearance for ViewBlend<'_> {
    fn size(&self) -> (usize, usize) {
        self.high.size()
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        if self.low.size() != self.high.size() {
            return Err(EvalError::Shape("the blended models differ in size".into()));
        }
        let w = self.blend.at(view.theta);
        if w <= 0.0 {
            return self.high.render_view(view, lights);
        }
        if w >= 1.0 {
            return self.low.render_view(view, lights);
        }
        let a = self.low.render_view(view, lights)?;
        let b = self.high.render_view(view, lights)?;
        Ok(a.into_iter()
            .zip(b)
            .map(|(ia, ib)| {
                ia.into_iter()
                    .zip(ib)
                    .map(|(pa, pb)| {
                        let e = |p: [f32; 3]| encode(p.map(f64::from));
                        match (e(pa), e(pb)) {
                            (Some(ea), Some(eb)) => {
                                let m = [0, 1, 2].map(|c| w * ea[c] + (1.0 - w) * eb[c]);
                                decode(m).map(|x| x as f32)
                            }
                            _ => pb,
                        }
                    })
                    .collect()
            })
            .collect())
    }
}

/// A carrier reconstruction with part of its carrier swapped for another fit's by view
/// zenith, in the color model: `encode(btf) + w (c_free - c_held)` (`bench fidelity`'s
/// `btf-vb-swap-*`: the free-normal carrier toward the normal under the same residual).
pub(crate) struct CarrierSwap<'a> {
    /// The carrier reconstruction (residual and `held`'s carrier).
    pub btf: &'a dyn Appearance,
    /// Its carrier's fit.
    pub held: &'a WardFit,
    /// The fit swapped in.
    pub free: &'a WardFit,
    /// The swapped share by view zenith.
    pub blend: NormalBlend,
}

impl Appearance for CarrierSwap<'_> {
    fn size(&self) -> (usize, usize) {
        self.btf.size()
    }

    fn render_view(
        &self,
        view: Direction,
        lights: &[Direction],
    ) -> Result<Vec<Vec<[f32; 3]>>, EvalError> {
        let n = self.btf.size().0 * self.btf.size().1;
        if self.held.texels.len() != n || self.free.texels.len() != n {
            return Err(EvalError::Shape(
                "the swapped carriers differ in size".into(),
            ));
        }
        let w = self.blend.at(view.theta);
        let images = self.btf.render_view(view, lights)?;
        if w <= 0.0 {
            return Ok(images);
        }
        let v = view.to_vec();
        Ok(images
            .into_iter()
            .zip(lights)
            .map(|(img, l)| {
                let l = l.to_vec();
                img.into_iter()
                    .enumerate()
                    .map(|(t, p)| match encode(p.map(f64::from)) {
                        Some(e) => {
                            let a = carrier_encoded(&self.held.texels[t], v, l);
                            let b = carrier_encoded(&self.free.texels[t], v, l);
                            decode([0, 1, 2].map(|c| e[c] + w * (b[c] - a[c]))).map(|x| x as f32)
                        }
                        None => p,
                    })
                    .collect()
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::encode_luminance;

    fn params() -> WardParams {
        WardParams {
            diffuse: [0.3, 0.2, 0.1],
            specular: 0.2,
            alpha: 0.2,
            normal: [0.3, 0.0, (1.0f32 - 0.09).sqrt()],
        }
    }

    /// The share by view zenith: full up to the ramp's start, none from its end, linear
    /// between; a step at one angle; off is 0 everywhere; bad values are refused.
    #[test]
    fn normal_blend_share_follows_its_ramp() {
        let b = NormalBlend {
            weight: 0.5,
            ramp: [30.0, 60.0],
            start: FreeStart::ClosedForm,
        };
        let at = |deg: f64| b.at(deg.to_radians());
        assert_eq!(at(0.0), 0.5);
        assert_eq!(at(30.0), 0.5);
        assert!((at(45.0) - 0.25).abs() < 1e-12);
        assert_eq!(at(60.0), 0.0);
        assert_eq!(at(80.0), 0.0);
        let d = DEFAULT_NORMAL_BLEND;
        assert_eq!(d.at(52.5f64.to_radians()), d.weight);
        assert_eq!(d.at(60.0f64.to_radians()), 0.0);
        assert!(d.weight > 0.0 && d.check().is_ok());
        assert!((0..90).all(|deg| NormalBlend::OFF.at((deg as f64).to_radians()) == 0.0));
        for bad in [
            NormalBlend { weight: 1.5, ..d },
            NormalBlend { weight: -0.1, ..d },
            NormalBlend {
                weight: f64::NAN,
                ..d
            },
            NormalBlend {
                ramp: [60.0, 30.0],
                ..d
            },
            NormalBlend {
                ramp: [f64::NAN, 30.0],
                ..d
            },
            NormalBlend {
                start: FreeStart::Held(0),
                ..d
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn carrier_is_the_ward_value_plus_a_positive_floor() {
        let p = params();
        let v = Direction::new(0.3, 0.0).to_vec();
        // A light below the tilted normal's horizon: Ward gives 0, the carrier the floor.
        let low = Direction::new(80f64.to_radians(), std::f64::consts::PI).to_vec();
        assert_eq!(p.eval(v, low), [0.0; 3]);
        let c = carrier(&p, v, low);
        assert!(c.iter().all(|&x| x > 0.0), "{c:?}");
        let l = Direction::new(0.4, 0.5).to_vec();
        let w = p.eval(v, l);
        let c = carrier(&p, v, l);
        for k in 0..3 {
            assert!(c[k] > w[k] && c[k] < w[k] * 1.02, "{c:?} {w:?}");
        }
    }

    #[test]
    fn a_residual_image_encodes_to_the_difference_of_encodings() {
        // More texels than a chunk of carriers (and a tail), of three kinds; samples
        // bright, dark, negative and missing.
        let kinds = [
            params(),
            WardParams::EMPTY,
            WardParams {
                diffuse: [0.1, 0.3, 0.2],
                specular: 0.4,
                alpha: 0.1,
                normal: [0.2, 0.1, 0.974_679_4],
            },
        ];
        let n = 600;
        let texels: Vec<WardParams> = (0..n).map(|t| kinds[t % 3]).collect();
        let fit = WardFit {
            width: n,
            height: 1,
            model: crate::fit::FitModel::Ward,
            texels,
            rms: vec![0.0; n],
            empty_texels: n / 3,
            alpha_min: 0.05,
            selected: [0, 0, 1],
            capture: "x".into(),
        };
        let carriers = Carriers::new(fit.texels.iter());
        let (v, l) = (
            Direction::new(0.3, 0.0).to_vec(),
            Direction::new(0.5, 2.0).to_vec(),
        );
        let value = |t: usize, c: usize| match (t * 7 + c) % 11 {
            0 => -0.01,
            1 => 0.0,
            2 if t % 5 == 0 => f32::NAN,
            k => 0.002 + 0.05 * k as f32 + 0.01 * c as f32,
        };
        let img = Image {
            width: n,
            height: 1,
            channels: 3,
            data: (0..3 * n).map(|i| value(i / 3, i % 3)).collect(),
        };
        let out = residual_values(&img, Kind::Rgb, &carriers, v, l);
        for t in 0..n {
            let e = carrier_encoded(&fit.texels[t], v, l);
            let m = encode([0, 1, 2].map(|c| img.data[t * 3 + c] as f64)).unwrap_or(e);
            let r = encode([0, 1, 2].map(|c| out[t * 3 + c] as f64)).unwrap();
            for c in 0..3 {
                assert!((r[c] - (m[c] - e[c])).abs() < 1e-4, "{t} {c}: {r:?}");
            }
        }
        let mono = Image {
            width: n,
            height: 1,
            channels: 1,
            data: (0..n).map(|t| value(t, 0)).collect(),
        };
        let out = residual_values(&mono, Kind::Mono, &carriers, v, l);
        for (t, (&y, &o)) in mono.data.iter().zip(&out).enumerate() {
            let e = carrier_encoded(&fit.texels[t], v, l);
            let m = encode_luminance(y as f64).unwrap_or(e[0]);
            let r = encode_luminance(o as f64).unwrap();
            assert!((r - (m - e[0])).abs() < 1e-4, "{t}: {r} {m} {e:?}");
        }
    }
}
