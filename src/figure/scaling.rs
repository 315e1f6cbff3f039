//! The benchmark's scaling plot: reconstruction time against texels and against rank,
//! log-log, one line per path (faer, WGSL).

use std::path::Path;

use plotters::prelude::*;

use super::{draw_err, png_figure, FigureError, FAMILY};
use crate::bench::scaling::{Point, Scaling};

/// Draws `s` into `out` (PNG, atomically).
pub fn scaling_plot(s: &Scaling, out: &Path) -> Result<(), FigureError> {
    let (w, h) = (1100u32, 440u32);
    png_figure(out, (w, h), |root| {
        let title = format!(
            "reconstruction (in memory, {}) on {}",
            s.device,
            s.adapter.as_deref().unwrap_or("the CPU only")
        );
        root.draw_text(&title, &(FAMILY, 14).into_font().color(&BLACK), (10, 8))
            .map_err(draw_err)?;
        let panels = root.margin(30, 5, 5, 5).split_evenly((1, 2));
        panel(
            &panels[0],
            &s.by_texels,
            |p| (p.side * p.side) as f64,
            "texels",
            &format!("time against texels (rank {})", s.rank_of_texel_sweep),
        )?;
        panel(
            &panels[1],
            &s.by_rank,
            |p| p.rank as f64,
            "rank per channel",
            &format!("time against rank ({0} x {0} texels)", s.side_of_rank_sweep),
        )?;
        Ok(())
    })
}

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    points: &[Point],
    x: impl Fn(&Point) -> f64,
    xlabel: &str,
    title: &str,
) -> Result<(), String> {
    let xs: Vec<f64> = points.iter().map(&x).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.seconds).collect();
    let lo = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    if xs.is_empty() {
        return Ok(());
    }
    let (x0, x1) = (lo(&xs) / 1.3, hi(&xs) * 1.3);
    let (y0, y1) = (lo(&ys).max(1e-6) / 1.5, hi(&ys) * 1.5);
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 13))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(
            (x0..x1)
                .log_scale()
                .with_key_points(super::log_ticks(x0, x1, 6)),
            (y0..y1)
                .log_scale()
                .with_key_points(super::log_ticks(y0, y1, 6)),
        )
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc("seconds")
        .x_label_formatter(&|x| super::tick_label(*x))
        .y_label_formatter(&|y| super::two_digits(*y))
        .max_light_lines(1)
        .label_style((FAMILY, 11))
        .draw()
        .map_err(draw_err)?;
    for (path, color) in [("faer", BLUE), ("wgsl", RED)] {
        let line: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| p.path == path)
            .map(|p| (x(p), p.seconds))
            .collect();
        if line.is_empty() {
            continue;
        }
        let name = if path == "faer" {
            "CPU (faer)"
        } else {
            "GPU (WGSL)"
        };
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(draw_err)?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        chart
            .draw_series(line.iter().map(|&p| Circle::new(p, 3, color.filled())))
            .map_err(draw_err)?;
    }
    super::legend(&mut chart, SeriesLabelPosition::UpperLeft)
}
