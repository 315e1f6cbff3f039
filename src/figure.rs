//! Figures, drawn with plotters: the comparison figure of `btfgpu compare` (the paper's
//! Figure 4 layout: reference | candidates, with false-color error images and metrics)
//! and the plot of the automatic lambda's cross-validation curve (`btfgpu reconstruct
//! --lambda-plot`, the demo's `lambda.png`).
//!
//! Everything is drawn by plotters into an in-memory RGB buffer (`BitMapBackend`), images
//! as `BitMapElement`s, text with DejaVu Sans compiled into the library (`assets/fonts/`,
//! registered through plotters' `ab_glyph` support: no system font libraries), then
//! encoded as PNG and written atomically through [`crate::output`].
//!
//! # The comparison figure
//!
//! One row per view-light pair (chosen by [`default_pairs`] from the direction sets, or
//! given), columns: the reference, then per candidate its image and its error image.
//!
//! - **Tone mapping**: linear RGB times the row's exposure, clamped to `[0, 1]`,
//!   sRGB-encoded ([`crate::formats::image::srgb_encode`], as `btfgpu render` writes PNGs).
//!   The exposure is one per row, for the reference and all candidates alike:
//!   `0.85 / (99th percentile of the reference's luminance)` unless given.
//! - **Error images**: per texel `|Y_cand - Y_ref| / mean(Y_ref)`, the luminance error
//!   relative to the row's mean reference luminance (linear, `Y = 0.2126 R + 0.7152 G +
//!   0.0722 B`), mapped through the **viridis** colormap (plotters' `ViridisRGB`) from 0
//!   (dark purple, [`zero_error_rgb`]) to the figure's error scale (yellow; larger errors
//!   are clipped to it). The scale is given, or the 99th percentile of all error texels of
//!   the figure rounded up to 1, 2 or 5 times a power of ten; a colorbar shows it.
//! - **Metrics under each image**: relative RMSE in linear RGB and PSNR of the tone-mapped
//!   sRGB image at exposure 1, as [`crate::eval::compare_images`] defines them; below the
//!   grid, each candidate's metrics over many pairs from `compare_images` itself.
//! - **Lambda curves**: for each curve given (a reconstruction's automatic choice, from
//!   its provenance sidecar), a panel with the cross-validation error against lambda per
//!   weight, as [`lambda_curve`] draws it.

mod confidence;
mod fidelity;
mod scaling;

/// An axis label of a positive value: two decimals at the value's magnitude (0.043, 0.5,
/// 12), "-" for anything not positive and finite.
pub(crate) fn two_digits(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return "-".into();
    }
    let decimals = (1.0 - v.log10().floor()).max(0.0) as usize;
    format!("{v:.decimals$}")
}
pub use fidelity::{fidelity_plot, prior_curve_plot};
pub use scaling::scaling_plot;

pub use confidence::confidence_map;

use crate::limits::{MAX_CURVE_POINTS, MAX_CURVE_VALUE, MAX_FIGURE_PIXELS};
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use thiserror::Error;

use crate::directions::{Direction, DirectionSet};
use crate::eval::{compare_images, Appearance, EvalError, ImageMetrics, Pairs};
use crate::formats::image::srgb_encode;
use crate::solve::{Curve, CurvePoint, Lambda, LambdaChoice, LambdaSetting};

/// The font compiled into the library (DejaVu Sans, `assets/fonts/LICENSE`).
const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
/// The family the figures use (and plotters' charts default to).
const FAMILY: &str = "sans-serif";

/// Errors of the figures.
#[derive(Debug, Error)]
pub enum FigureError {
    /// An input could not be read or rendered.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The output path is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// Inputs that cannot be compared (sizes, direction sets).
    #[error("{0}")]
    Mismatch(String),
    /// Settings that cannot be used.
    #[error("{0}")]
    Settings(String),
    /// Drawing failed.
    #[error("{path}: cannot draw the figure: {message}")]
    Draw { path: String, message: String },
    /// A provenance sidecar or curve file could not be read.
    #[error("{path}: {message}")]
    Sidecar { path: String, message: String },
    /// The reconstruction failed.
    #[error(transparent)]
    Reconstruct(#[from] crate::reconstruct::ReconstructError),
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse (tested).
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// Settings of [`compare`].
#[derive(Clone, Debug)]
pub struct CompareOptions {
    /// The rows' view-light pairs; empty: [`default_pairs`] of the direction sets. Given
    /// pairs are moved to the nearest stored directions when a set is known.
    pub pairs: Vec<(Direction, Direction)>,
    /// The pairs of each candidate's overall metrics ([`compare_images`]).
    pub overall: Pairs,
    /// Pixels of the longer side of each image (texels are repeated, at least once).
    pub cell: u32,
    /// Exposure of every row; `None`: per row from the reference (module docs).
    pub exposure: Option<f32>,
    /// The error value shown as the colormap's top; `None`: automatic (module docs).
    pub error_scale: Option<f32>,
    /// Name of the reference in the figure.
    pub reference_name: String,
}

impl Default for CompareOptions {
    fn default() -> Self {
        Self {
            pairs: Vec::new(),
            overall: Pairs::Random {
                count: 500,
                seed: 1,
            },
            cell: 160,
            exposure: None,
            error_scale: None,
            reference_name: "reference".into(),
        }
    }
}

/// Where one image of the figure lies, in pixels.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Panel {
    /// Row (index into [`CompareReport::pairs`]).
    pub pair: usize,
    /// `reference`, `candidate` or `error`.
    pub kind: &'static str,
    /// Candidate index, for `candidate` and `error`.
    pub candidate: Option<usize>,
    /// Left edge.
    pub x: u32,
    /// Top edge.
    pub y: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

/// One row of the figure.
#[derive(Clone, Debug, Serialize)]
pub struct PairReport {
    /// View (theta, phi), degrees.
    pub view: [f64; 2],
    /// Light (theta, phi), degrees.
    pub light: [f64; 2],
    /// The row's exposure.
    pub exposure: f32,
}

/// A candidate's metrics at one pair.
#[derive(Clone, Debug, Serialize)]
pub struct PairMetrics {
    /// Relative RMSE, linear RGB.
    pub rel_rmse: f64,
    /// PSNR of the tone-mapped image (exposure 1), dB; `None` when identical.
    pub psnr_db: Option<f64>,
    /// Largest value of the error image (before clipping to the scale).
    pub max_error: f64,
}

/// A candidate of the figure.
#[derive(Clone, Debug, Serialize)]
pub struct CandidateReport {
    /// Its name.
    pub name: String,
    /// Per row.
    pub per_pair: Vec<PairMetrics>,
    /// Over [`CompareOptions::overall`].
    pub overall: ImageMetrics,
}

/// What [`compare`] drew.
#[derive(Clone, Debug, Serialize)]
pub struct CompareReport {
    /// The PNG written.
    pub out: String,
    /// Its width in pixels.
    pub width: u32,
    /// Its height in pixels.
    pub height: u32,
    /// The rows.
    pub pairs: Vec<PairReport>,
    /// The candidates.
    pub candidates: Vec<CandidateReport>,
    /// The error value at the colormap's top.
    pub error_scale: f32,
    /// `viridis`.
    pub error_colormap: &'static str,
    /// The color of zero error.
    pub zero_error_rgb: [u8; 3],
    /// Where each image lies.
    pub panels: Vec<Panel>,
    /// Lambda-curve panels drawn (their names).
    pub lambda_curves: Vec<String>,
    /// Remarks for the user (e.g. why a candidate has no lambda-curve panel).
    pub notes: Vec<String>,
}

impl std::fmt::Display for CompareReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} x {} pixels, {} view-light pairs, error scale {} (viridis)",
            self.out,
            self.width,
            self.height,
            self.pairs.len(),
            self.error_scale
        )?;
        for c in &self.candidates {
            write!(f, "\n  {}: {}", c.name, overall_text(&c.overall))?;
        }
        Ok(())
    }
}

fn psnr_text(p: Option<f64>) -> String {
    p.map_or_else(|| "inf".to_string(), |p| format!("{p:.2}"))
}

fn overall_text(m: &ImageMetrics) -> String {
    format!(
        "relative RMSE {:.4}, PSNR {} dB, SSIM {:.4} over {} view-light pairs",
        m.rel_rmse,
        psnr_text(m.psnr_db),
        m.ssim,
        m.pairs
    )
}

/// The color of zero error in the error images (viridis at 0).
pub fn zero_error_rgb() -> [u8; 3] {
    let c = ColorMap::<RGBColor>::get_color(&ViridisRGB, 0.0f32);
    [c.0, c.1, c.2]
}

fn snap(set: &DirectionSet, d: Direction) -> Direction {
    set.nearest(d).map_or(d, |(i, _)| set.get(i))
}

/// The figure's default rows from a direction set: a near-normal view with the light in
/// its specular (mirror) direction, a 45 degree view lit from the side (light zenith 45,
/// azimuth 90 degrees from the view's), and a grazing view (zenith 75, or the set's
/// nearest) with the light in its specular direction; each snapped to the nearest stored
/// direction, duplicates dropped.
pub fn default_pairs(views: &DirectionSet, lights: &DirectionSet) -> Vec<(Direction, Direction)> {
    let mirror = |v: Direction| Direction::new(v.theta, v.phi + std::f64::consts::PI);
    let mut out: Vec<(Direction, Direction)> = Vec::new();
    for (vt, side) in [(0.0, false), (45.0, true), (75.0, false)] {
        let v = snap(views, Direction::from_degrees(vt, 0.0));
        let l = if side {
            Direction::new(45f64.to_radians(), v.phi + std::f64::consts::FRAC_PI_2)
        } else {
            mirror(v)
        };
        let pair = (v, snap(lights, l));
        if !out.contains(&pair) {
            out.push(pair);
        }
    }
    out
}

fn luminance(p: [f32; 3]) -> f64 {
    let y = 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64;
    if y.is_finite() {
        y
    } else {
        0.0
    }
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Rounds up to 1, 2 or 5 times a power of ten.
fn nice_up(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&v| v >= x * (1.0 - 1e-9))
        .unwrap_or(10.0 * p)
}

/// The tone-mapped 8-bit sRGB bytes of an image, each texel repeated `k` x `k` times.
fn tone_bytes(img: &[[f32; 3]], w: usize, h: usize, k: usize, exposure: f32) -> Vec<u8> {
    let texel = |p: [f32; 3]| {
        p.map(|v| {
            let v = if v.is_finite() { v * exposure } else { 0.0 };
            (srgb_encode(v) * 255.0 + 0.5) as u8
        })
    };
    upscale(w, h, k, |x, y| texel(img[y * w + x]))
}

fn upscale(w: usize, h: usize, k: usize, px: impl Fn(usize, usize) -> [u8; 3]) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h * k * k * 3);
    for y in 0..h * k {
        for x in 0..w * k {
            out.extend_from_slice(&px(x / k, y / k));
        }
    }
    out
}

fn viridis(v: f64, scale: f64) -> [u8; 3] {
    let t = if v.is_finite() { v / scale } else { 1.0 };
    let c = ColorMap::<RGBColor>::get_color(&ViridisRGB, t.clamp(0.0, 1.0) as f32);
    [c.0, c.1, c.2]
}

fn draw_err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn text(area: &Area<'_>, s: &str, (x, y): (i32, i32), size: u32) -> Result<(), String> {
    area.draw(&Text::new(
        s.to_string(),
        (x, y),
        (FAMILY, size).into_font().color(&BLACK),
    ))
    .map_err(draw_err)
}

fn bitmap(
    area: &Area<'_>,
    (x, y): (u32, u32),
    (w, h): (u32, u32),
    bytes: Vec<u8>,
) -> Result<(), String> {
    let el = BitMapElement::<(i32, i32)>::with_owned_buffer((x as i32, y as i32), (w, h), bytes)
        .ok_or("image buffer of the wrong size")?;
    area.draw(&el).map_err(draw_err)
}

/// `s`, cut at the end (with an ellipsis) to fit `px` pixels in text of `size`.
fn fit(area: &Area<'_>, s: &str, px: u32, size: u32) -> String {
    let style: TextStyle = (FAMILY, size).into_font().color(&BLACK);
    let fits = |t: &str| {
        area.estimate_text_size(t, &style)
            .map_or(true, |(w, _)| w <= px)
    };
    if fits(s) {
        return s.to_string();
    }
    let chars: Vec<char> = s.chars().collect();
    for n in (1..chars.len()).rev() {
        let t: String = chars[..n].iter().chain(std::iter::once(&'…')).collect();
        if fits(&t) {
            return t;
        }
    }
    "…".into()
}

/// A comparison figure's layout: gaps, the label column, the grid's top and row height,
/// and the canvas size.
struct Layout {
    gap: u32,
    label_w: u32,
    title_h: u32,
    grid_top: u32,
    row_h: u32,
    grid_h: u32,
    metrics_h: u32,
    bar_h: u32,
    width: u32,
    height: u32,
}

/// The layout of `pairs` rows of a reference and `candidates` candidate and error panels
/// of `tw x th` pixels, then the metrics, the color bar and `curves` lambda-curve panels;
/// an error naming the size when it exceeds [`MAX_FIGURE_PIXELS`].
fn layout(
    tw: u32,
    th: u32,
    candidates: usize,
    pairs: usize,
    curves: usize,
) -> Result<Layout, FigureError> {
    let (gap, label_w, title_h, head_h, under_h, bar_h) =
        (10u64, 150u64, 34u64, 22u64, 36u64, 70u64);
    let cols = 1 + 2 * candidates as u64;
    let grid_w = label_w + cols * (tw as u64 + gap) + gap;
    let row_h = th as u64 + under_h + gap;
    let grid_top = title_h + head_h;
    let grid_h = pairs as u64 * row_h;
    let metrics_h = 20 * candidates as u64 + 10;
    let curves_h = curves as u64 * (CURVE_PANEL.1 as u64 + gap);
    let width = grid_w.max(CURVE_PANEL.0 as u64 + 2 * gap).max(640);
    let height = grid_top + grid_h + metrics_h + bar_h + curves_h + gap;
    let pixels = width.saturating_mul(height);
    if pixels > MAX_FIGURE_PIXELS {
        return Err(FigureError::Settings(format!(
            "the figure would be {width} x {height} pixels ({:.1} GB of RGB; at most {MAX_FIGURE_PIXELS} pixels): lower --cell or compare fewer pairs and candidates",
            pixels as f64 * 3.0 / 1e9
        )));
    }
    let u = |x: u64| x as u32;
    Ok(Layout {
        gap: u(gap),
        label_w: u(label_w),
        title_h: u(title_h),
        grid_top: u(grid_top),
        row_h: u(row_h),
        grid_h: u(grid_h),
        metrics_h: u(metrics_h),
        bar_h: u(bar_h),
        width: u(width),
        height: u(height),
    })
}

fn draw_curve(area: &Area<'_>, c: &Curve, title: &str) -> Result<(), String> {
    let pts: Vec<(f64, f64)> = c
        .points
        .iter()
        .filter(|p| p.lambda > 0.0 && p.error.is_finite() && p.error > 0.0)
        .map(|p| (p.lambda, p.error))
        .collect();
    if pts.is_empty() {
        text(area, title, (10, 10), 15)?;
        return text(area, "no curve (no samples of this weight)", (10, 40), 13);
    }
    let (mut x0, mut x1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (mut y0, mut y1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    x0 /= 1.5;
    x1 *= 1.5;
    if y1 <= y0 * 1.01 {
        y0 /= 1.1;
        y1 *= 1.1;
    }
    y0 /= 1.15;
    y1 *= 1.15;
    // A log axis of at most 60 decades (a real curve spans about 6): the tick layout's
    // work grows with the span.
    x0 = x0.max(x1 * 1e-60);
    y0 = y0.max(y1 * 1e-60);
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 15))
        .margin(8)
        .x_label_area_size(38)
        .y_label_area_size(66)
        .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("lambda (log)")
        .y_desc("held-out mean squared error (log)")
        .x_label_formatter(&|x| format!("{x:.0e}"))
        .y_label_formatter(&|y| format!("{y:.1e}"))
        .label_style((FAMILY, 11))
        .axis_desc_style((FAMILY, 12))
        .draw()
        .map_err(draw_err)?;
    let line = RGBColor(31, 90, 180);
    chart
        .draw_series(LineSeries::new(pts.clone(), line.stroke_width(2)))
        .map_err(draw_err)?;
    chart
        .draw_series(pts.iter().map(|&p| Circle::new(p, 2, line.filled())))
        .map_err(draw_err)?;
    if c.bound.is_finite() && c.bound > y0 && c.bound < y1 {
        // The one-standard-error bound the choice was made with.
        chart
            .draw_series(DashedLineSeries::new(
                vec![(x0, c.bound), (x1, c.bound)],
                6,
                4,
                RGBColor(90, 90, 90).stroke_width(1),
            ))
            .map_err(draw_err)?;
    }
    let chosen = RGBColor(200, 30, 30);
    let at = (
        c.chosen,
        if c.error.is_finite() && c.error > 0.0 {
            c.error
        } else {
            y0
        },
    );
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(c.chosen, y0), (c.chosen, y1)],
            chosen.mix(0.5).stroke_width(1),
        )))
        .map_err(draw_err)?;
    chart
        .draw_series(std::iter::once(Circle::new(at, 5, chosen.filled())))
        .map_err(draw_err)?;
    Ok(())
}

/// The panel of one [`LambdaChoice`]: its curves side by side.
fn draw_choice(area: &Area<'_>, name: &str, choice: &LambdaChoice) -> Result<(), String> {
    let n = choice.curves.len().max(1);
    let parts = area.split_evenly((1, n));
    for (part, c) in parts.iter().zip(&choice.curves) {
        let symbol = if c.weight == "luminance" { "LY" } else { "LC" };
        let title = if name.is_empty() {
            format!("{} weight {symbol}: chosen {:.3e}", c.weight, c.chosen)
        } else {
            format!("{name}: {symbol} chosen {:.3e}", c.chosen)
        };
        draw_curve(part, c, &title)?;
    }
    Ok(())
}

/// Draws a `w` x `h` figure on a white canvas with `draw` and writes it to `out` (PNG,
/// atomically); a drawing error names `out`. Every figure here starts this way.
fn png_figure(
    out: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<(), FigureError> {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(draw_err)
            .and_then(|()| draw(&root))
            .and_then(|()| root.present().map_err(draw_err))
            .map_err(|message| FigureError::Draw {
                path: out.display().to_string(),
                message,
            })?;
    }
    encode_png(out, (w, h), buf)
}

fn encode_png(out: &Path, (w, h): (u32, u32), buf: Vec<u8>) -> Result<(), FigureError> {
    let p = out.display().to_string();
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| FigureError::Draw {
        path: p.clone(),
        message: "buffer of the wrong size".into(),
    })?;
    crate::output::write_atomically(out, |wr| {
        img.write_to(wr, image::ImageFormat::Png)
            .map_err(|e| FigureError::Draw {
                path: p.clone(),
                message: e.to_string(),
            })
    })
}

/// Size of a lambda-curve panel (both weights side by side).
const CURVE_PANEL: (u32, u32) = (760, 300);

/// Writes the plot of a cross-validation curve (held-out error against lambda per weight,
/// log axes, the chosen value marked, the one-standard-error bound dashed) as a PNG,
/// atomically.
pub fn lambda_curve(choice: &LambdaChoice, out: &Path) -> Result<(), FigureError> {
    let (w, h) = (CURVE_PANEL.0 + 20, CURVE_PANEL.1 + 50);
    png_figure(out, (w, h), |root| {
        text(
            root,
            &format!(
                "automatic lambda: LY {:.3e}, LC {:.3e} (cross-validation over {} view-zenith folds, {} texels, one-standard-error rule)",
                choice.lambda.luminance, choice.lambda.color, choice.folds, choice.texels
            ),
            (10, 12),
            13,
        )?;
        let panel = root.clone().shrink((10, 40), CURVE_PANEL);
        draw_choice(&panel, "", choice)?;
        Ok(())
    })
}

/// Draws the comparison figure of `candidates` (name, appearance) against `reference`
/// into `out` (PNG, atomically; the target is checked first), with a lambda-curve panel
/// per entry of `lambda_curves`. Every candidate must have the reference's texel size, and
/// every direction set known (a `.btf`'s) must equal the others. `progress(done, total)`
/// follows the overall metrics.
pub fn compare(
    reference: &dyn Appearance,
    candidates: &[(&str, &dyn Appearance)],
    options: &CompareOptions,
    lambda_curves: &[(&str, &LambdaChoice)],
    out: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CompareReport, FigureError> {
    crate::output::check_target(out)?;
    if candidates.is_empty() {
        return Err(FigureError::Settings("no candidates to compare".into()));
    }
    if options.cell == 0 || options.cell > 4096 {
        return Err(FigureError::Settings(format!(
            "cell size {} is not in 1..=4096 pixels",
            options.cell
        )));
    }
    let (w, h) = reference.size();
    if w == 0 || h == 0 {
        return Err(FigureError::Mismatch(format!(
            "{}: has no texels",
            options.reference_name
        )));
    }
    // One direction set for all: every one known must be the same.
    let mut sets: Option<(String, DirectionSet, DirectionSet)> = reference
        .directions()
        .map(|(v, l)| (options.reference_name.clone(), v.clone(), l.clone()));
    for (name, c) in candidates {
        if c.size() != (w, h) {
            let (cw, ch) = c.size();
            return Err(FigureError::Mismatch(format!(
                "{name} and {} cannot be compared: texel sizes differ: {cw} x {ch} vs {w} x {h}",
                options.reference_name
            )));
        }
        if let Some((v, l)) = c.directions() {
            match &sets {
                Some((other, sv, sl)) => {
                    crate::eval::same_directions((v, l), (sv, sl)).map_err(|e| {
                        FigureError::Mismatch(format!("{name} and {other} cannot be compared: {e}"))
                    })?
                }
                None => sets = Some((name.to_string(), v.clone(), l.clone())),
            }
        }
    }
    let (views, lights) = sets
        .map(|(_, v, l)| (v, l))
        .unwrap_or_else(|| (DirectionSet::ubo2014(), DirectionSet::ubo2014()));
    let pairs: Vec<(Direction, Direction)> = if options.pairs.is_empty() {
        default_pairs(&views, &lights)
    } else {
        options
            .pairs
            .iter()
            .map(|&(v, l)| (snap(&views, v), snap(&lights, l)))
            .collect()
    };
    // Render every row.
    let k = ((options.cell as usize) / w.max(h)).max(1);
    let (tw, th) = (
        u32::try_from(w * k).unwrap_or(u32::MAX),
        u32::try_from(h * k).unwrap_or(u32::MAX),
    );
    // The figure's size before any rendering: a cell that large times many pairs is an
    // error with the numbers, not an overflow.
    layout(tw, th, candidates.len(), pairs.len(), lambda_curves.len())?;
    struct Row {
        exposure: f32,
        reference: Vec<[f32; 3]>,
        candidates: Vec<Vec<[f32; 3]>>,
        errors: Vec<Vec<f64>>,
    }
    let mut rows = Vec::with_capacity(pairs.len());
    let mut per_pair: Vec<Vec<PairMetrics>> = vec![Vec::new(); candidates.len()];
    for &(v, l) in &pairs {
        let r = reference
            .render_view(v, &[l])?
            .pop()
            .ok_or_else(|| FigureError::Settings("nothing rendered".into()))?;
        let ry: Vec<f64> = r.iter().map(|&p| luminance(p)).collect();
        let exposure = options.exposure.unwrap_or_else(|| {
            let p99 = percentile(ry.clone(), 0.99);
            if p99 > 0.0 {
                (0.85 / p99).clamp(1e-4, 1e4) as f32
            } else {
                1.0
            }
        });
        let mean = ry.iter().sum::<f64>() / ry.len() as f64;
        let norm = if mean > 0.0 { mean } else { 1.0 };
        let mut cands = Vec::with_capacity(candidates.len());
        let mut errors = Vec::with_capacity(candidates.len());
        for (i, (name, c)) in candidates.iter().enumerate() {
            let img = c
                .render_view(v, &[l])?
                .pop()
                .ok_or_else(|| FigureError::Settings(format!("{name}: nothing rendered")))?;
            let err: Vec<f64> = img
                .iter()
                .zip(&ry)
                .map(|(&p, &y)| (luminance(p) - y).abs() / norm)
                .collect();
            let (mut e2, mut r2, mut t2) = (0.0, 0.0, 0.0);
            for (p, q) in r.iter().zip(&img) {
                for ch in 0..3 {
                    let d = (q[ch] - p[ch]) as f64;
                    e2 += if d.is_finite() { d * d } else { f64::INFINITY };
                    r2 += (p[ch] as f64) * (p[ch] as f64);
                    let tone = |x: f32| srgb_encode(if x.is_finite() { x } else { 0.0 });
                    let td = (tone(q[ch]) - tone(p[ch])) as f64;
                    t2 += td * td;
                }
            }
            let n = (w * h * 3) as f64;
            per_pair[i].push(PairMetrics {
                rel_rmse: (e2 / r2.max(1e-300)).sqrt(),
                psnr_db: (t2 > 0.0).then(|| 10.0 * (n / t2).log10()),
                max_error: err.iter().copied().fold(0.0, f64::max),
            });
            cands.push(img);
            errors.push(err);
        }
        rows.push(Row {
            exposure,
            reference: r,
            candidates: cands,
            errors,
        });
    }
    let scale = match options.error_scale {
        Some(s) if s.is_finite() && s > 0.0 => s as f64,
        Some(s) => {
            return Err(FigureError::Settings(format!(
                "error scale {s} is not a positive number"
            )))
        }
        None => {
            let all: Vec<f64> = rows
                .iter()
                .flat_map(|r| r.errors.iter().flatten().copied())
                .collect();
            let max = all
                .iter()
                .copied()
                .filter(|x| x.is_finite())
                .fold(0.0, f64::max);
            let p = percentile(all, 0.99);
            nice_up(if p > 0.0 { p } else { max })
        }
    };
    // Overall metrics.
    let mut overall = Vec::with_capacity(candidates.len());
    let total_pairs = crate::eval::image::select_pairs(&views, &lights, options.overall).len();
    for (i, (name, c)) in candidates.iter().enumerate() {
        let m = compare_images(
            reference,
            *c,
            &views,
            &lights,
            options.overall,
            &mut |d, _| progress(i * total_pairs + d, candidates.len() * total_pairs),
        )
        .map_err(|e| match e {
            EvalError::Shape(m) => FigureError::Mismatch(format!(
                "{name} and {} cannot be compared: {m}",
                options.reference_name
            )),
            e => e.into(),
        })?;
        overall.push(m);
    }
    // Layout.
    register_font();
    let Layout {
        gap,
        label_w,
        title_h,
        grid_top,
        row_h,
        grid_h,
        metrics_h,
        bar_h,
        width,
        height,
    } = layout(tw, th, candidates.len(), pairs.len(), lambda_curves.len())?;
    let mut panels = Vec::new();
    let col_x = |c: u32| label_w + gap + c * (tw + gap);
    for (p, _) in pairs.iter().enumerate() {
        let y = grid_top + p as u32 * row_h;
        panels.push(Panel {
            pair: p,
            kind: "reference",
            candidate: None,
            x: col_x(0),
            y,
            width: tw,
            height: th,
        });
        for i in 0..candidates.len() {
            for (kind, c) in [("candidate", 1 + 2 * i as u32), ("error", 2 + 2 * i as u32)] {
                panels.push(Panel {
                    pair: p,
                    kind,
                    candidate: Some(i),
                    x: col_x(c),
                    y,
                    width: tw,
                    height: th,
                });
            }
        }
    }
    let pair_reports: Vec<PairReport> = pairs
        .iter()
        .zip(&rows)
        .map(|(&(v, l), r)| {
            let (vt, vp) = v.to_degrees();
            let (lt, lp) = l.to_degrees();
            PairReport {
                view: [vt, vp.rem_euclid(360.0)],
                light: [lt, lp.rem_euclid(360.0)],
                exposure: r.exposure,
            }
        })
        .collect();
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let mut draw = || -> Result<(), String> {
            let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
            root.fill(&WHITE).map_err(draw_err)?;
            let names: Vec<&str> = candidates.iter().map(|c| c.0).collect();
            text(
                &root,
                &fit(
                    &root,
                    &format!(
                        "{} vs {} ({} x {} texels)",
                        options.reference_name,
                        names.join(", "),
                        w,
                        h
                    ),
                    width - 20,
                    15,
                ),
                (10, 10),
                15,
            )?;
            // Column headers.
            let hy = (title_h + 2) as i32;
            text(
                &root,
                &fit(&root, &options.reference_name, tw, 12),
                (col_x(0) as i32, hy),
                12,
            )?;
            for (i, name) in names.iter().enumerate() {
                let i = i as u32;
                text(
                    &root,
                    &fit(&root, name, tw, 12),
                    (col_x(1 + 2 * i) as i32, hy),
                    12,
                )?;
                text(
                    &root,
                    &fit(&root, &format!("error: {name}"), tw, 12),
                    (col_x(2 + 2 * i) as i32, hy),
                    12,
                )?;
            }
            for (p, row) in rows.iter().enumerate() {
                let y = grid_top + p as u32 * row_h;
                let pr = &pair_reports[p];
                let label = [
                    format!("view {:.1}°, {:.1}°", pr.view[0], pr.view[1]),
                    format!("light {:.1}°, {:.1}°", pr.light[0], pr.light[1]),
                    format!("exposure {:.3}", pr.exposure),
                ];
                for (j, s) in label.iter().enumerate() {
                    text(&root, s, (10, (y + 4 + 18 * j as u32) as i32), 13)?;
                }
                bitmap(
                    &root,
                    (col_x(0), y),
                    (tw, th),
                    tone_bytes(&row.reference, w, h, k, row.exposure),
                )?;
                for (i, (img, err)) in row.candidates.iter().zip(&row.errors).enumerate() {
                    let m = &per_pair[i][p];
                    let (cx, ex) = (col_x(1 + 2 * i as u32), col_x(2 + 2 * i as u32));
                    bitmap(
                        &root,
                        (cx, y),
                        (tw, th),
                        tone_bytes(img, w, h, k, row.exposure),
                    )?;
                    bitmap(
                        &root,
                        (ex, y),
                        (tw, th),
                        upscale(w, h, k, |x, yy| viridis(err[yy * w + x], scale)),
                    )?;
                    let ty = (y + th + 3) as i32;
                    text(
                        &root,
                        &format!("rel RMSE {:.4}", m.rel_rmse),
                        (cx as i32, ty),
                        12,
                    )?;
                    text(
                        &root,
                        &format!("PSNR {} dB", psnr_text(m.psnr_db)),
                        (cx as i32, ty + 16),
                        12,
                    )?;
                    text(
                        &root,
                        &format!("max error {:.3}", m.max_error),
                        (ex as i32, ty),
                        12,
                    )?;
                }
            }
            // Overall metrics.
            let my = grid_top + grid_h;
            for (i, (name, m)) in names.iter().zip(&overall).enumerate() {
                text(
                    &root,
                    &fit(
                        &root,
                        &format!("{name}: {}", overall_text(m)),
                        width - 20,
                        13,
                    ),
                    (10, (my + 20 * i as u32) as i32),
                    13,
                )?;
            }
            // The colorbar.
            let by = my + metrics_h;
            let bar = root.clone().shrink((10, by), (width.min(700) - 20, bar_h));
            let mut chart = ChartBuilder::on(&bar)
                .margin_left(10)
                .margin_right(30)
                .x_label_area_size(36)
                .build_cartesian_2d(0.0..scale, 0.0..1.0)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .disable_y_axis()
                .x_labels(6)
                .label_style((FAMILY, 11))
                .x_desc("|Y cand - Y ref| / mean Y ref of the row (viridis; clipped at the top)")
                .axis_desc_style((FAMILY, 12))
                .draw()
                .map_err(draw_err)?;
            let steps = 128;
            chart
                .draw_series((0..steps).map(|s| {
                    let a = scale * s as f64 / steps as f64;
                    let b = scale * (s + 1) as f64 / steps as f64;
                    let c = viridis((a + b) / 2.0, scale);
                    Rectangle::new([(a, 0.0), (b, 1.0)], RGBColor(c[0], c[1], c[2]).filled())
                }))
                .map_err(draw_err)?;
            // Lambda curves.
            for (j, (name, choice)) in lambda_curves.iter().enumerate() {
                let y = by + bar_h + gap + j as u32 * (CURVE_PANEL.1 + gap);
                let area = root.clone().shrink((gap, y), CURVE_PANEL);
                draw_choice(&area, name, choice)?;
            }
            root.present().map_err(draw_err)
        };
        draw().map_err(|message| FigureError::Draw {
            path: out.display().to_string(),
            message,
        })?;
    }
    encode_png(out, (width, height), buf)?;
    Ok(CompareReport {
        out: out.display().to_string(),
        width,
        height,
        pairs: pair_reports,
        candidates: candidates
            .iter()
            .zip(per_pair)
            .zip(overall)
            .map(|((c, per_pair), overall)| CandidateReport {
                name: c.0.to_string(),
                per_pair,
                overall,
            })
            .collect(),
        error_scale: scale as f32,
        error_colormap: "viridis",
        zero_error_rgb: zero_error_rgb(),
        panels,
        lambda_curves: lambda_curves.iter().map(|c| c.0.to_string()).collect(),
        notes: Vec::new(),
    })
}

fn json_f64(v: &serde_json::Value) -> f64 {
    // serde_json writes NaN (a weight without samples) as null.
    v.as_f64().unwrap_or(f64::NAN)
}

/// A [`LambdaChoice`] from its JSON (as `--lambda-curve` and the provenance sidecar's
/// `lambda.choice` write it); values outside `0..=MAX_CURVE_VALUE` are an error.
pub fn choice_from_json(v: &serde_json::Value) -> Result<LambdaChoice, String> {
    let lambda = v["lambda"]
        .as_array()
        .filter(|a| a.len() == 2)
        .ok_or("`lambda` is not [LY, LC]")?;
    let curves = v["curves"]
        .as_array()
        .ok_or("`curves` is not a list")?
        .iter()
        .map(|c| {
            Ok(Curve {
                weight: c["weight"]
                    .as_str()
                    .ok_or("a curve has no `weight`")?
                    .into(),
                points: c["points"]
                    .as_array()
                    .ok_or("a curve has no `points`")?
                    .iter()
                    .map(|p| CurvePoint {
                        lambda: json_f64(&p["lambda"]),
                        error: json_f64(&p["error"]),
                    })
                    .collect(),
                chosen: json_f64(&c["chosen"]),
                error: json_f64(&c["error"]),
                bound: json_f64(&c["bound"]),
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    // Values a reconstruction can write: a lambda or an error far outside them is a
    // damaged file (and would make a log axis span hundreds of decades).
    let plausible = |x: f64| x.is_nan() || (x.is_finite() && (0.0..=MAX_CURVE_VALUE).contains(&x));
    for c in &curves {
        for (what, x) in c
            .points
            .iter()
            .flat_map(|p| [("a point's lambda", p.lambda), ("a point's error", p.error)])
            .chain([
                ("`chosen`", c.chosen),
                ("`error`", c.error),
                ("`bound`", c.bound),
            ])
        {
            if !plausible(x) {
                return Err(format!(
                    "curve '{}': {what} is {x:e}, outside 0..={MAX_CURVE_VALUE:e}",
                    c.weight
                ));
            }
        }
    }
    if curves.iter().map(|c| c.points.len()).sum::<usize>() > MAX_CURVE_POINTS {
        return Err(format!("more than {MAX_CURVE_POINTS} curve points"));
    }
    Ok(LambdaChoice {
        lambda: Lambda {
            luminance: json_f64(&lambda[0]),
            color: json_f64(&lambda[1]),
        },
        curves,
        folds: v["folds"].as_u64().unwrap_or(0) as usize,
        texels: v["texels"].as_u64().unwrap_or(0) as usize,
        seed: v["seed"].as_u64().unwrap_or(0),
        rule: if v["rule"].as_str() == Some("minimum") {
            "minimum"
        } else {
            "one-standard-error"
        },
    })
}

/// The automatic lambda's curve recorded in a reconstruction's provenance sidecar
/// (`OUT.btf.json`): `Ok(Ok(choice))`, or `Ok(Err(reason))` when there is none (no
/// sidecar, a given lambda); an unreadable or malformed sidecar is an error.
pub fn sidecar_curve(btf: &Path) -> Result<Result<LambdaChoice, String>, FigureError> {
    let side = crate::reconstruct::sidecar_path(btf);
    let bytes = match std::fs::read(&side) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(Err(format!(
                "{} has no provenance sidecar {}",
                btf.display(),
                side.display()
            )))
        }
        Err(e) => {
            return Err(FigureError::Sidecar {
                path: side.display().to_string(),
                message: crate::output::io_message(&e),
            })
        }
    };
    curve_from_sidecar(&bytes, &side)
}

/// [`sidecar_curve`] on a sidecar's bytes (`side` names it): the recorded lambda choice,
/// `Ok(Err(why))` when lambda was given, an error for a damaged sidecar. The fuzzing and
/// mutation tests' entry point.
pub fn curve_from_sidecar(
    bytes: &[u8],
    side: &Path,
) -> Result<Result<LambdaChoice, String>, FigureError> {
    let bad = |message: String| FigureError::Sidecar {
        path: side.display().to_string(),
        message,
    };
    let v: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| bad(format!("not JSON: {e}")))?;
    if v["format"] != "btfgpu-provenance" {
        return Err(bad("not a btfgpu provenance sidecar".into()));
    }
    match &v["lambda"]["choice"] {
        serde_json::Value::Null => Ok(Err(format!(
            "{}: lambda was {}, not chosen automatically",
            side.display(),
            v["lambda"]["mode"].as_str().unwrap_or("given")
        ))),
        c => choice_from_json(c).map(Ok).map_err(bad),
    }
}

/// The candidates' display name: the file name.
fn display_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// The whole `compare` command: refuses an unsafe `out` (not `.png`, an input, not a
/// regular file) before reading anything, loads the reference (a `.btf` or a material
/// JSON) and the candidates (each a `.btf` or a Ward fit folder) with
/// [`crate::eval::Subject::load`], takes the lambda curve of each candidate `.btf` that has
/// a provenance sidecar recording one (the report's notes say which have none), and draws
/// [`compare`].
pub fn compare_files(
    reference: &Path,
    candidates: &[PathBuf],
    options: &CompareOptions,
    out: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CompareReport, FigureError> {
    use crate::eval::Subject;
    let sidecars: Vec<PathBuf> = candidates
        .iter()
        .map(|c| crate::reconstruct::sidecar_path(c))
        .collect();
    let mut inputs: Vec<&Path> = vec![reference];
    inputs.extend(candidates.iter().map(|p| p.as_path()));
    inputs.extend(sidecars.iter().map(|p| p.as_path()));
    crate::output::check_target(out)?;
    crate::output::check_not_input(out, &inputs)?;
    if !out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        return Err(FigureError::Settings(format!(
            "{}: the figure is a PNG; name it .png",
            out.display()
        )));
    }
    // The candidates first: a material reference of another size is refused before it is
    // built.
    let mut subjects = Vec::with_capacity(candidates.len());
    for c in candidates {
        let s = Subject::load(c)?;
        if matches!(s, Subject::Material(_)) {
            return Err(FigureError::Settings(format!(
                "{}: a material JSON is ground truth; give it as --reference (candidates are .btf files or Ward fit folders)",
                c.display()
            )));
        }
        subjects.push(s);
    }
    let r = Subject::load_sized(reference, subjects.first().map(|s| s.appearance().size()))?;
    if matches!(r, Subject::Ward(_)) {
        return Err(FigureError::Settings(format!(
            "{}: a Ward fit cannot be the reference (give a .btf or a material JSON)",
            reference.display()
        )));
    }
    let mut notes = Vec::new();
    let mut curves: Vec<(String, LambdaChoice)> = Vec::new();
    let names: Vec<String> = candidates.iter().map(|c| display_name(c)).collect();
    for ((path, s), name) in candidates.iter().zip(&subjects).zip(&names) {
        if let Subject::Btf(_) = s {
            match sidecar_curve(path)? {
                Ok(choice) => curves.push((name.clone(), choice)),
                Err(why) => notes.push(format!("no lambda-curve panel for {name}: {why}")),
            }
        }
    }
    let cands: Vec<(&str, &dyn Appearance)> = names
        .iter()
        .zip(&subjects)
        .map(|(n, s)| (n.as_str(), s.appearance()))
        .collect();
    let curve_refs: Vec<(&str, &LambdaChoice)> =
        curves.iter().map(|(n, c)| (n.as_str(), c)).collect();
    let mut opts = options.clone();
    if opts.reference_name == CompareOptions::default().reference_name {
        opts.reference_name = format!("{} ({})", display_name(reference), r.kind());
    }
    let mut report = compare(r.appearance(), &cands, &opts, &curve_refs, out, progress)?;
    report.notes = notes;
    Ok(report)
}

/// The curve outputs of a reconstruction (`--lambda-curve`, `--lambda-plot`).
#[derive(Clone, Debug, Default)]
pub struct CurveOutputs {
    /// The [`LambdaChoice`] as JSON.
    pub json: Option<PathBuf>,
    /// Its plot ([`lambda_curve`]), PNG.
    pub plot: Option<PathBuf>,
}

impl CurveOutputs {
    fn paths(&self) -> Vec<&Path> {
        self.json
            .iter()
            .chain(&self.plot)
            .map(|p| p.as_path())
            .collect()
    }

    /// Refuses the outputs before any work: with a given lambda (there is no curve), a
    /// plot not named `.png`, a target that is not a regular file, one of `inputs`, or one
    /// of `others` (the command's other outputs) or each other.
    pub fn check(
        &self,
        setting: &LambdaSetting,
        inputs: &[&Path],
        others: &[&Path],
    ) -> Result<(), FigureError> {
        let paths = self.paths();
        if paths.is_empty() {
            return Ok(());
        }
        if let LambdaSetting::Given(l) = setting {
            return Err(FigureError::Settings(format!(
                "{}: a lambda curve exists only for the automatic lambda (--lambda auto); lambda was given ({},{})",
                paths[0].display(),
                l.luminance,
                l.color
            )));
        }
        if let Some(p) = &self.plot {
            if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                return Err(FigureError::Settings(format!(
                    "{}: the lambda plot is a PNG; name it .png",
                    p.display()
                )));
            }
        }
        let mut all_inputs: Vec<&Path> = inputs.to_vec();
        all_inputs.extend(others);
        for (i, p) in paths.iter().enumerate() {
            crate::output::check_target(p)?;
            crate::output::check_not_input(p, &all_inputs)?;
            if paths[..i]
                .iter()
                .any(|q| crate::output::check_not_input(p, &[q]).is_err())
            {
                return Err(FigureError::Settings(format!(
                    "{}: given as both the lambda curve and the lambda plot",
                    p.display()
                )));
            }
        }
        Ok(())
    }

    /// Writes the outputs asked for (atomically). Returns the paths written.
    pub fn write(&self, choice: &LambdaChoice) -> Result<Vec<PathBuf>, FigureError> {
        let mut done = Vec::new();
        if let Some(p) = &self.json {
            let text = serde_json::to_string_pretty(choice).expect("a choice serialises");
            crate::output::write_atomically(p, |w| {
                use std::io::Write;
                w.write_all(text.as_bytes())
                    .map_err(|e| crate::output::OutputError::Io {
                        path: p.display().to_string(),
                        message: crate::output::io_message(&e),
                    })
            })?;
            done.push(p.clone());
        }
        if let Some(p) = &self.plot {
            lambda_curve(choice, p)?;
            done.push(p.clone());
        }
        Ok(done)
    }
}

/// [`crate::reconstruct::reconstruct_files`] with the curve outputs: checks them with the
/// `.btf` and its sidecar before the work, reconstructs, then writes them. Returns the
/// reconstruction, its provenance and the curve files written.
pub fn reconstruct_files_with_curves(
    basis: &Path,
    capture: &Path,
    out: &Path,
    options: &crate::reconstruct::Options,
    curves: &CurveOutputs,
    progress: &mut dyn FnMut(usize),
) -> Result<
    (
        crate::reconstruct::StreamedReconstruction,
        crate::reconstruct::Provenance,
        Vec<PathBuf>,
    ),
    FigureError,
> {
    let sidecar = crate::reconstruct::sidecar_path(out);
    curves.check(&options.lambda, &[basis, capture], &[out, &sidecar])?;
    let (rec, prov) =
        crate::reconstruct::reconstruct_files(basis, capture, out, options, progress)?;
    let written = match &rec.lambda_choice {
        Some(choice) => curves.write(choice)?,
        None => Vec::new(),
    };
    Ok((rec, prov, written))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figure_font_parses_and_scales_are_nice() {
        assert!(ab_glyph_parses());
        assert_eq!(nice_up(0.13), 0.2);
        assert_eq!(nice_up(0.5), 0.5);
        assert_eq!(nice_up(0.51), 1.0);
        assert_eq!(nice_up(0.0), 1.0);
        assert_eq!(zero_error_rgb(), viridis(0.0, 1.0));
        assert_ne!(zero_error_rgb(), viridis(1.0, 1.0));
    }

    fn ab_glyph_parses() -> bool {
        plotters::style::register_font("figure-test", FontStyle::Normal, FONT).is_ok()
    }

    #[test]
    fn figure_default_pairs_are_near_normal_side_and_grazing() {
        let set = DirectionSet::ubo2014();
        let p = default_pairs(&set, &set);
        assert_eq!(p.len(), 3);
        assert!(p[0].0.theta.to_degrees() < 1.0);
        assert!((p[1].0.theta.to_degrees() - 45.0).abs() < 8.0);
        assert!(p[2].0.theta.to_degrees() > 60.0);
        // The first light is the view's mirror: near the zenith.
        assert!(p[0].1.theta.to_degrees() < 1.0);
    }

    #[test]
    fn figure_choice_round_trips_through_json() {
        let choice = LambdaChoice {
            lambda: Lambda {
                luminance: 2.0,
                color: 3.0,
            },
            curves: vec![
                Curve {
                    weight: "luminance".into(),
                    points: vec![
                        CurvePoint {
                            lambda: 1.0,
                            error: 0.5,
                        },
                        CurvePoint {
                            lambda: 2.0,
                            error: 0.25,
                        },
                    ],
                    chosen: 2.0,
                    error: 0.25,
                    bound: 0.3,
                },
                Curve {
                    weight: "color".into(),
                    points: vec![],
                    chosen: 1.0,
                    error: f64::NAN,
                    bound: f64::NAN,
                },
            ],
            folds: 4,
            texels: 64,
            seed: 9,
            rule: "minimum",
        };
        let v = serde_json::to_value(&choice).unwrap();
        let back = choice_from_json(&v).unwrap();
        assert_eq!(back.curves[0], choice.curves[0]);
        assert_eq!(back.rule, "minimum");
        assert!(back.curves[1].error.is_nan());
        assert_eq!(back.lambda, choice.lambda);
        assert_eq!((back.folds, back.texels, back.seed), (4, 64, 9));
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("curve.png");
        lambda_curve(&back, &out).unwrap();
        let img = image::open(&out).unwrap().to_rgb8();
        assert!(img.pixels().any(|p| p.0 != [255, 255, 255]));
    }
}
