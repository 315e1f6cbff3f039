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
//! One row per view-light pair (chosen by `default_pairs` from the direction sets, or
//! given), columns: the reference, then per candidate its image and its error image.
//!
//! - **Tone mapping**: linear RGB times the row's exposure, clamped to `[0, 1]`,
//!   sRGB-encoded (`crate::formats::image::srgb_encode`, as `btfgpu render` writes PNGs).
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
//!
//! The figures take plain data (appearances, [`LambdaChoice`]s, benchmark results) and
//! read no files but the ones they write: loading the inputs, reading sidecars
//! (`reconstruct::sidecar_curve`) and checking the command's outputs belong to the
//! caller (the CLI's `compare` and `reconstruct`).

mod compare;
mod confidence;
mod curve;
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
/// A tick label with up to three significant digits and no trailing zeros: plain for
/// magnitudes from 0.001 to 99999, else in e-notation (`2.5e-7`), so that the round
/// values of [`log_ticks`] each read differently.
pub(crate) fn tick_label(v: f64) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let trim = |t: String| {
        if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            t
        }
    };
    let e = v.abs().log10().floor() as i32;
    if (-3..5).contains(&e) {
        let decimals = (2 - e).max(0) as usize;
        trim(format!("{v:.decimals$}"))
    } else {
        let t = format!("{v:.2e}");
        let (m, x) = t.split_once('e').unwrap_or((&t, "0"));
        format!("{}e{x}", trim(m.to_string()))
    }
}

/// Round tick values for a log axis over `[lo, hi]` (both positive, `lo < hi`): the powers
/// of ten inside it, thinned to at most `max` (every second, third, ... decade); where it
/// holds fewer than three of them, the 1-2-5 values of each decade; and where even those
/// are fewer than three (a span under a factor of about 5), evenly spaced round values
/// (multiples of 1, 2 or 5 times a power of ten). A log axis labelled this way never piles
/// its labels on top of each other, however narrow its span.
pub(crate) fn log_ticks(lo: f64, hi: f64, max: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo) {
        return Vec::new();
    }
    let max = max.max(2);
    let thin = |v: Vec<f64>| {
        let step = v.len().div_ceil(max).max(1);
        v.into_iter().step_by(step).collect::<Vec<f64>>()
    };
    let (d0, d1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let inside = |mults: &[f64]| -> Vec<f64> {
        let mut v = Vec::new();
        for d in d0..=d1 {
            for &m in mults {
                let x = m * 10f64.powi(d);
                if x >= lo * (1.0 - 1e-12) && x <= hi * (1.0 + 1e-12) {
                    v.push(x);
                }
            }
        }
        v
    };
    for mults in [&[1.0][..], &[1.0, 2.0, 5.0][..]] {
        let v = inside(mults);
        if v.len() >= 3 {
            return thin(v);
        }
    }
    let unit = 10f64.powf((hi - lo).log10().floor());
    for step in [unit, unit / 2.0, unit / 5.0, unit / 10.0] {
        let (k0, k1) = (
            (lo / step * (1.0 - 1e-12)).ceil() as i64,
            (hi / step * (1.0 + 1e-12)).floor() as i64,
        );
        if k1 - k0 + 1 >= 3 {
            return thin((k0..=k1).map(|k| k as f64 * step).collect());
        }
    }
    vec![lo, hi]
}

pub use fidelity::{fidelity_plot, prior_curve_plot};
pub use scaling::scaling_plot;

pub use compare::{
    compare, zero_error_rgb, CandidateReport, CompareOptions, CompareReport, PairMetrics,
    PairReport, Panel,
};
pub use confidence::confidence_map;
pub use curve::lambda_curve;

use crate::limits::MAX_FIGURE_PIXELS;
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use thiserror::Error;

use crate::directions::{Direction, DirectionSet};
use crate::eval::{compare_images, Appearance, EvalError, ImageMetrics, Pairs};
use crate::formats::image::srgb_encode;
use crate::solve::{Curve, LambdaChoice};

/// The font compiled into the library (DejaVu Sans, `assets/fonts/LICENSE`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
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
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse (tested).
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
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

/// Draws a `w` x `h` figure on a white canvas with `draw` and writes it to `out` (PNG,
/// atomically); a drawing error names `out`. Every figure here starts this way.
/// The legend of a chart's labelled series, in the figures' one style (white box at 80%,
/// black border, 11 px text) at `position`.
fn legend<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FAMILY, 11))
        .draw()
        .map_err(draw_err)
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::{CurvePoint, Lambda};

    #[test]
    fn log_ticks_are_few_round_values_on_any_span() {
        let close = |t: &[f64], want: &[f64]| {
            t.len() == want.len() && t.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9 * b)
        };
        // Wide: powers of ten only, thinned to the maximum.
        let t = log_ticks(1e-9, 1e3, 6);
        assert!((3..=6).contains(&t.len()), "{t:?}");
        assert!(t
            .iter()
            .all(|x| (x.log10() - x.log10().round()).abs() < 1e-9));
        // Under two decades: the 1-2-5 values inside.
        let t = log_ticks(0.03, 0.9, 8);
        assert!(close(&t, &[0.05, 0.1, 0.2, 0.5]), "{t:?}");
        // A factor of 1.6 (the demo's color lambda panel): evenly spaced round values.
        let t = log_ticks(0.21, 0.34, 8);
        assert!(
            close(&t, &[0.22, 0.24, 0.26, 0.28, 0.3, 0.32, 0.34]),
            "{t:?}"
        );
        let t = log_ticks(150.0, 1000.0, 8);
        assert!(close(&t, &[200.0, 500.0, 1000.0]), "{t:?}");
        // Never more than the maximum, always increasing and inside.
        for (lo, hi) in [(1.0, 1.0001), (3e-7, 4e-7), (0.5, 7.0), (1e-60, 1.0)] {
            let t = log_ticks(lo, hi, 5);
            assert!((2..=5).contains(&t.len()), "{lo} {hi}: {t:?}");
            assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
            assert!(t
                .iter()
                .all(|&x| x >= lo * (1.0 - 1e-9) && x <= hi * (1.0 + 1e-9)));
        }
        // Nonsense spans give no ticks rather than a panic.
        assert!(log_ticks(0.0, 1.0, 5).is_empty());
        // Labels: each round value reads differently.
        assert_eq!(tick_label(0.22), "0.22");
        assert_eq!(tick_label(0.24), "0.24");
        assert_eq!(tick_label(1000.0), "1000");
        assert_eq!(tick_label(2.5e-7), "2.5e-7");
        assert_eq!(tick_label(1e12), "1e12");
        assert!(log_ticks(2.0, 1.0, 5).is_empty());
        assert!(log_ticks(f64::NAN, 1.0, 5).is_empty());
    }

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
        let p = compare::default_pairs(&set, &set);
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
            standard_errors: 0.0,
        };
        let v = serde_json::to_value(&choice).unwrap();
        let back = LambdaChoice::from_json(&v).unwrap();
        assert_eq!(back.curves[0], choice.curves[0]);
        assert_eq!(back.rule, "minimum");
        assert_eq!(back.standard_errors, 0.0);
        // A tolerance between the two rules reads back as written; a file of before the
        // tolerance was written reads as its rule's.
        let mut half = v.clone();
        half["standard_errors"] = serde_json::json!(0.5);
        half["rule"] = serde_json::json!("standard-errors");
        let back = LambdaChoice::from_json(&half).unwrap();
        assert_eq!((back.rule, back.standard_errors), ("standard-errors", 0.5));
        let mut old = v.clone();
        old.as_object_mut().unwrap().remove("standard_errors");
        old["rule"] = serde_json::json!("one-standard-error");
        let back = LambdaChoice::from_json(&old).unwrap();
        assert_eq!(
            (back.rule, back.standard_errors),
            ("one-standard-error", 1.0)
        );
        let mut bad = v.clone();
        bad["standard_errors"] = serde_json::json!(-1.0);
        assert!(LambdaChoice::from_json(&bad).is_err());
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
