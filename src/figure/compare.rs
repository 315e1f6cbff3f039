//! The comparison figure of `btfgpu compare` (the paper's Figure 4 layout; the module
//! comment of [`super`] describes it): its options, its layout, the drawing and the
//! report of what it shows.

use super::curve::{draw_choice, CURVE_PANEL};
use super::*;

/// Settings of [`compare`].
#[derive(Clone, Debug)]
pub struct CompareOptions {
    /// The rows' view-light pairs; empty: `default_pairs` of the direction sets. Given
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
pub(crate) fn default_pairs(
    views: &DirectionSet,
    lights: &DirectionSet,
) -> Vec<(Direction, Direction)> {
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
    png_figure(out, (width, height), |root| {
        let names: Vec<&str> = candidates.iter().map(|c| c.0).collect();
        text(
            root,
            &fit(
                root,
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
            root,
            &fit(root, &options.reference_name, tw, 12),
            (col_x(0) as i32, hy),
            12,
        )?;
        for (i, name) in names.iter().enumerate() {
            let i = i as u32;
            text(
                root,
                &fit(root, name, tw, 12),
                (col_x(1 + 2 * i) as i32, hy),
                12,
            )?;
            text(
                root,
                &fit(root, &format!("error: {name}"), tw, 12),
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
                text(root, s, (10, (y + 4 + 18 * j as u32) as i32), 13)?;
            }
            bitmap(
                root,
                (col_x(0), y),
                (tw, th),
                tone_bytes(&row.reference, w, h, k, row.exposure),
            )?;
            for (i, (img, err)) in row.candidates.iter().zip(&row.errors).enumerate() {
                let m = &per_pair[i][p];
                let (cx, ex) = (col_x(1 + 2 * i as u32), col_x(2 + 2 * i as u32));
                bitmap(
                    root,
                    (cx, y),
                    (tw, th),
                    tone_bytes(img, w, h, k, row.exposure),
                )?;
                bitmap(
                    root,
                    (ex, y),
                    (tw, th),
                    upscale(w, h, k, |x, yy| viridis(err[yy * w + x], scale)),
                )?;
                let ty = (y + th + 3) as i32;
                text(
                    root,
                    &format!("rel RMSE {:.4}", m.rel_rmse),
                    (cx as i32, ty),
                    12,
                )?;
                text(
                    root,
                    &format!("PSNR {} dB", psnr_text(m.psnr_db)),
                    (cx as i32, ty + 16),
                    12,
                )?;
                text(
                    root,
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
                root,
                &fit(
                    root,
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
        Ok(())
    })?;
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
