//! The fidelity benchmark's figure: per metric (relative RMSE, PSNR, SSIM, FLIP) the mean
//! of every method over the held-out materials, one marker per class and preset, methods
//! down the side; and the prior curve's figure (errors against training texels, one line
//! per component count).

use std::path::Path;

use plotters::prelude::*;

use super::{draw_err, png_figure, FigureError, FAMILY};
use crate::bench::fidelity::{CurvePoint, FidelityReport, Summary};

/// The four metrics: name, value of a summary, lower is better.
type Metric = (&'static str, fn(&Summary) -> f64, bool);

const METRICS: [Metric; 4] = [
    ("relative RMSE (lower is better)", |s| s.rel_rmse, true),
    ("PSNR, dB (higher is better)", |s| s.psnr_db, false),
    ("SSIM (higher is better)", |s| s.ssim, false),
    ("FLIP (lower is better)", |s| s.flip, true),
];

const SERIES: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];

/// Draws the report's means into `out` (PNG, atomically).
pub fn fidelity_plot(r: &FidelityReport, out: &Path) -> Result<(), FigureError> {
    let methods = &r.config.methods;
    let mut groups: Vec<(String, String)> = Vec::new();
    for s in &r.summary {
        let g = (s.class.name().to_string(), s.preset.clone());
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    let rows = methods.len().max(1);
    let (w, h) = (1500u32, 90 + 22 * rows as u32);
    png_figure(out, (w, h), |root| {
        let title = format!(
            "fidelity on held-out materials: means over {} per class and preset ({} x {} texels, basis rank {}, seed {})",
            r.config.held_out, r.config.size, r.config.size, r.config.rank, r.config.seed
        );
        root.draw_text(&title, &(FAMILY, 14).into_font().color(&BLACK), (10, 8))
            .map_err(draw_err)?;
        let (legend, body) = root.margin(28, 0, 0, 0).split_vertically(22);
        for (i, (class, preset)) in groups.iter().enumerate() {
            let x = 180 + 220 * i as i32;
            let c = SERIES[i % SERIES.len()];
            legend
                .draw(&Circle::new((x, 10), 5, c.filled()))
                .map_err(draw_err)?;
            legend
                .draw_text(
                    &format!("{class}, {preset}"),
                    &(FAMILY, 12).into_font().color(&BLACK),
                    (x + 10, 3),
                )
                .map_err(draw_err)?;
        }
        let (labels, panels) = body.split_horizontally(170);
        let panels = panels.split_evenly((1, METRICS.len()));
        let row_y = |area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>, i: usize| {
            let (_, ah) = area.dim_in_pixel();
            // The chart below leaves a caption of 24 and an axis of 30 pixels.
            let inner = ah as f64 - 24.0 - 30.0 - 16.0;
            24.0 + 8.0 + inner * (i as f64 + 0.5) / rows as f64
        };
        for (i, m) in methods.iter().enumerate() {
            labels
                .draw_text(
                    m,
                    &(FAMILY, 12).into_font().color(&BLACK),
                    (6, row_y(&labels, i) as i32 - 6),
                )
                .map_err(draw_err)?;
        }
        for (panel, (name, value, _lower)) in panels.iter().zip(METRICS) {
            let values: Vec<f64> = r
                .summary
                .iter()
                .map(value)
                .filter(|v| v.is_finite())
                .collect();
            let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let (lo, hi) = if lo.is_finite() && hi > lo {
                let pad = 0.06 * (hi - lo);
                (lo - pad, hi + pad)
            } else {
                (0.0, 1.0)
            };
            let mut chart = ChartBuilder::on(panel)
                .caption(name, (FAMILY, 13))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(0)
                .build_cartesian_2d(lo..hi, (rows as f64 - 0.5)..-0.5)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .disable_y_mesh()
                .x_labels(5)
                .x_label_formatter(&|x| super::two_digits(*x))
                .label_style((FAMILY, 11))
                .draw()
                .map_err(draw_err)?;
            for (g, (class, preset)) in groups.iter().enumerate() {
                let c = SERIES[g % SERIES.len()];
                let pts: Vec<(f64, f64)> = methods
                    .iter()
                    .enumerate()
                    .filter_map(|(i, m)| {
                        r.summary
                            .iter()
                            .find(|s| {
                                s.class.name() == class && &s.preset == preset && &s.method == m
                            })
                            .map(|s| (value(s), i as f64 + (g as f64 - 1.5) * 0.12))
                    })
                    .filter(|p| p.0.is_finite())
                    .collect();
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))
                    .map_err(draw_err)?;
            }
        }
        Ok(())
    })
}

/// Draws the prior curve into `out` (PNG, atomically): relative RMSE of the default
/// reconstruction and of the oracle against the training texels per material, one line
/// per component count and class.
pub fn prior_curve_plot(points: &[CurvePoint], out: &Path) -> Result<(), FigureError> {
    let (w, h) = (1100u32, 460u32);
    png_figure(out, (w, h), |root| {
        root.draw_text(
            "prior size: held-out relative RMSE against the training texels per material (means over the held-out materials)",
            &(FAMILY, 14).into_font().color(&BLACK),
            (10, 8),
        )
        .map_err(draw_err)?;
        let mut classes: Vec<&str> = points.iter().map(|p| p.class.name()).collect();
        classes.dedup();
        let panels = root
            .margin(30, 5, 5, 5)
            .split_evenly((1, classes.len().max(1)));
        for (panel, class) in panels.iter().zip(&classes) {
            let mine: Vec<&CurvePoint> =
                points.iter().filter(|p| p.class.name() == *class).collect();
            let ys: Vec<f64> = mine
                .iter()
                .flat_map(|p| [p.rel_rmse, p.oracle_rel_rmse])
                .filter(|v| v.is_finite() && *v > 0.0)
                .collect();
            let xs: Vec<f64> = mine.iter().map(|p| p.texels as f64).collect();
            if ys.is_empty() || xs.is_empty() {
                continue;
            }
            let (x0, x1) = (
                xs.iter().copied().fold(f64::INFINITY, f64::min) / 1.5,
                xs.iter().copied().fold(0.0, f64::max) * 1.25,
            );
            let (ylo, yhi) = (
                ys.iter().copied().fold(f64::INFINITY, f64::min),
                ys.iter().copied().fold(0.0, f64::max),
            );
            let pad = 0.08 * (yhi - ylo).max(1e-3 * yhi);
            let (y0, y1) = ((ylo - pad).max(0.0), yhi + pad);
            let mut chart = ChartBuilder::on(panel)
                .caption(*class, (FAMILY, 13))
                .margin(8)
                .x_label_area_size(36)
                .y_label_area_size(56)
                .build_cartesian_2d(
                    (x0..x1)
                        .log_scale()
                        .with_key_points(super::log_ticks(x0, x1, 5)),
                    y0..y1,
                )
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .x_desc("training texels per material")
                .x_labels(4)
                .y_desc("relative RMSE")
                .x_label_formatter(&|x| super::tick_label(*x))
                .y_label_formatter(&|y| super::two_digits(*y))
                .max_light_lines(1)
                .label_style((FAMILY, 11))
                .draw()
                .map_err(draw_err)?;
            let mut comps: Vec<usize> = mine.iter().map(|p| p.components).collect();
            comps.sort_unstable();
            comps.dedup();
            for (i, &k) in comps.iter().enumerate() {
                let c = SERIES[i % SERIES.len()];
                let mut line: Vec<&&CurvePoint> =
                    mine.iter().filter(|p| p.components == k).collect();
                line.sort_by_key(|p| p.texels);
                for (oracle, style) in [(false, c.stroke_width(2)), (true, c.stroke_width(1))] {
                    let pts: Vec<(f64, f64)> = line
                        .iter()
                        .map(|p| {
                            let y = if oracle {
                                p.oracle_rel_rmse
                            } else {
                                p.rel_rmse
                            };
                            (p.texels as f64, y)
                        })
                        .collect();
                    let name = if oracle {
                        format!("oracle, {k} components")
                    } else {
                        format!("reconstruction, {k} components")
                    };
                    chart
                        .draw_series(LineSeries::new(pts.clone(), style))
                        .map_err(draw_err)?
                        .label(name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                        .map_err(draw_err)?;
                }
            }
            // Between the reconstruction's lines (above) and the oracle's.
            super::legend(&mut chart, SeriesLabelPosition::MiddleRight)?;
        }
        Ok(())
    })
}
