//! The automatic lambda's cross-validation curve: one panel per weight (held-out error
//! against lambda on log axes, the rule's bound, the chosen value marked),
//! drawn alone (`reconstruct --lambda-plot`, the demo's `lambda.png`) or as the
//! comparison figure's curve panels.

use super::*;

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
        .build_cartesian_2d(
            (x0..x1).log_scale().with_key_points(log_ticks(x0, x1, 8)),
            (y0..y1).log_scale().with_key_points(log_ticks(y0, y1, 6)),
        )
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("lambda (log)")
        .y_desc("held-out mean squared error (log)")
        .x_label_formatter(&|x| tick_label(*x))
        .y_label_formatter(&|y| tick_label(*y))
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
        // The bound the choice was made with (the rule's standard errors above the
        // minimum).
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
pub(super) fn draw_choice(
    area: &Area<'_>,
    name: &str,
    choice: &LambdaChoice,
) -> Result<(), String> {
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

/// Size of a lambda-curve panel (both weights side by side).
pub(super) const CURVE_PANEL: (u32, u32) = (760, 300);

/// Writes the plot of a cross-validation curve (held-out error against lambda per weight,
/// log axes, the chosen value marked, the rule's bound dashed) as a PNG,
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
