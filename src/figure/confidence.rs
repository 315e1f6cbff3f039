//! The confidence map's heat map (`reconstruct --confidence OUT.png`): per channel, the
//! predicted standard deviation of every reconstructed view-light row
//! ([`crate::solve::confidence`]) on a view x light grid, log-scaled through viridis, with a
//! colorbar. Rows and columns are the basis's view and light indices, which run ring by
//! ring from the pole outwards (UBO2014: `docs/directions.md#ubo2014-rings`), so grazing
//! directions are at the bottom and the right.

use std::path::Path;

use plotters::prelude::*;

use super::{draw_err, png_figure, text, two_digits, FigureError, FAMILY};
use crate::solve::Confidence;

/// Side of one panel's plotting area, pixels.
const PANEL: u32 = 420;

/// What a channel's panel shows: the predicted sd when the noise level is known, else the
/// fraction of the prior's uncertainty left.
fn values(c: &crate::solve::ChannelConfidence) -> (&[f64], &'static str) {
    if c.sd.is_empty() {
        (&c.prior_fraction, "fraction of the prior's sd left")
    } else {
        (&c.sd, "predicted sd (encoded units)")
    }
}

/// Draws the heat map of `conf` into `out` (PNG, atomically).
pub fn confidence_map(conf: &Confidence, out: &Path) -> Result<(), FigureError> {
    let n = conf.channels.len() as u32;
    let (w, h) = (n * (PANEL + 130) + 20, PANEL + 150);
    png_figure(out, (w, h), |root| {
        text(
            root,
            "confidence map: predicted error of every reconstructed view-light row (Tikhonov posterior)",
            (10, 10),
            15,
        )?;
        for (i, c) in conf.channels.iter().enumerate() {
            let x0 = 10 + i as i32 * (PANEL + 130) as i32;
            let area = root
                .clone()
                .shrink((x0 as u32, 34), (PANEL + 120, PANEL + 110));
            panel(&area, conf, c)?;
        }
        Ok(())
    })
}

/// A value with two significant digits, in plain decimals (0.40, 0.032, 12).
fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    conf: &Confidence,
    c: &crate::solve::ChannelConfidence,
) -> Result<(), String> {
    let (vals, what) = values(c);
    let finite: Vec<f64> = vals
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(0.0f64, f64::max);
    let (llo, lhi) = if finite.is_empty() {
        (0.0, 1.0)
    } else {
        let (a, b) = (lo.log10(), hi.log10());
        (a, if b > a { b } else { a + 1.0 })
    };
    let color = |v: f64| -> RGBColor {
        if !(v.is_finite() && v > 0.0) {
            return RGBColor(200, 200, 200);
        }
        let t = ((v.log10() - llo) / (lhi - llo)).clamp(0.0, 1.0);
        ViridisRGB.get_color(t as f32)
    };
    let sigma = c
        .sigma
        .map_or_else(|| "unknown".to_string(), |s| format!("{s:.3e}"));
    let caption = format!(
        "{}: lambda {:.3e}, {} samples, noise {}",
        c.channel, c.lambda, c.samples, sigma
    );
    let (views, lights) = (conf.views, conf.lights);
    let (top, bottom) = area.split_vertically(PANEL + 86);
    let (plot, bar) = top.split_horizontally(PANEL + 20);
    let mut chart = ChartBuilder::on(&plot)
        .caption(caption, (FAMILY, 13))
        .margin(4)
        .x_label_area_size(30)
        .y_label_area_size(36)
        .build_cartesian_2d(0..lights, views..0)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("light index (by zenith ring)")
        .y_desc("view index")
        .label_style((FAMILY, 11))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series((0..views).flat_map(|v| {
            (0..lights).map(move |l| {
                let x = vals.get(v * lights + l).copied().unwrap_or(f64::NAN);
                Rectangle::new([(l, v), (l + 1, v + 1)], color(x).filled())
            })
        }))
        .map_err(draw_err)?;
    // The colorbar: log10 of the value.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(30)
        .margin_bottom(34)
        .y_label_area_size(52)
        .build_cartesian_2d(0..1, llo..lhi)
        .map_err(draw_err)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_label_formatter(&|y| two_digits(10f64.powf(*y)))
        .label_style((FAMILY, 10))
        .draw()
        .map_err(draw_err)?;
    let steps = 64;
    cb.draw_series((0..steps).map(|i| {
        let a = llo + (lhi - llo) * i as f64 / steps as f64;
        let b = llo + (lhi - llo) * (i + 1) as f64 / steps as f64;
        let t = (i as f32 + 0.5) / steps as f32;
        Rectangle::new([(0, a), (1, b)], ViridisRGB.get_color(t).filled())
    }))
    .map_err(draw_err)?;
    text(&bottom, &format!("color: {what}, log scale"), (40, 4), 12)?;
    Ok(())
}
