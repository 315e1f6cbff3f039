//! `btfgpu reconstruct`: its arguments and the command, a capture and a class basis to a
//! `.btf` ([`btfgpu::reconstruct`]), with the optional confidence map, lambda curve and
//! calibration file checked and written around the one library call.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};

use super::commands::check_output;
use super::progress::{bar, report_resources};
use super::*;
use btfgpu::capture::Capture;
use btfgpu::inputs::check_not_input;

#[derive(Debug, Args)]
pub struct ReconstructArgs {
    /// The class basis (from `btfgpu basis`).
    #[arg(long)]
    pub basis: PathBuf,
    /// The capture folder.
    #[arg(long)]
    pub capture: PathBuf,
    /// Output .btf file.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub lambda: LambdaArg,
    #[command(flatten)]
    pub sampling: SamplingArg,
    /// Reconstruct only texel tile I of N (0-based; blocks of whole texel rows). Tiles of
    /// one capture get the same lambda (given, or chosen from rows spread over the whole
    /// capture); `btfgpu merge` joins them.
    #[arg(long, value_name = "I/N", value_parser = btfgpu::reconstruct::Tile::parse)]
    pub tile: Option<btfgpu::reconstruct::Tile>,
    /// Pin the GPU multiply kernel by name (e.g. `tex-8x32x2-sg`, `reg-8x32x4`, `wg-16x16-4x4-k8`;
    /// default: the adapter's choice, tuned on first use and cached, see `btfgpu bench
    /// tune`). Tiles of one job on different machines should pin the same kernel.
    #[arg(long, value_name = "NAME", value_parser = btfgpu::gpu::matmul::Kernel::parse)]
    pub kernel: Option<btfgpu::gpu::matmul::Kernel>,
    /// MiB of images read and solved at a time: the capture is streamed in blocks of
    /// texel rows, so peak memory is about two blocks whatever the capture's size.
    #[arg(long, value_name = "MIB", default_value_t = 256, value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    pub block_mib: u64,
    /// How the samples weigh in the fit: `uniform` (the paper), `luminance` (each image by
    /// its mean luminance over the median image's: inverse shot-noise variance in log Y)
    /// or `luminance2` (its square: the linear-domain error).
    #[arg(long, value_name = "RULE", default_value = "uniform", value_parser = parse_weighting)]
    pub weights: btfgpu::solve::Weighting,
    /// Take `--lambda` and `--weights` from a calibration file (`btfgpu calibrate --out`):
    /// the rule it chose for this capture's scanner.
    #[arg(long, value_name = "CAL.json", conflicts_with_all = ["lambda", "weights"])]
    pub calibration: Option<PathBuf>,
    /// With `--calibration`: the scanner (the `--device` value it was calibrated for) whose
    /// rule to take, when the file holds several.
    #[arg(long, value_name = "NAME", requires = "calibration")]
    pub scanner: Option<String>,
    /// What the fit shrinks the result toward where the data say little: `carrier` (the
    /// capture's own per-texel carrier fit, with the class's residuals on top: needs a
    /// residual basis, `basis --residual`), `zero` (the paper's Tikhonov fit), `mean` (the
    /// class mean the basis stores: the MAP fit under a prior centred on the training
    /// materials), or `auto`: `carrier` for a residual basis, `zero` for a class basis.
    #[arg(long, value_name = "PRIOR", default_value = "auto", value_parser = parse_prior_arg)]
    pub prior: PriorArg,
    /// With the carrier prior: the carrier's components per channel in the written BTF
    /// (appended to the residual basis's).
    #[arg(long, value_name = "K", default_value_t = btfgpu::residual::DEFAULT_CARRIER_RANK, value_parser = clap::builder::TypedValueParser::map(clap::value_parser!(u64).range(1..=1024), |k| k as usize))]
    pub carrier_rank: usize,
    /// With the carrier prior and the lobe-refined carrier: the share of the capture's
    /// free-normal carrier (its per-texel normals) mixed into the held-normal one at view
    /// zeniths below 56 degrees, where per-texel normals show in the highlights
    /// (`docs/method.md#free-normals-toward-the-normal`); 0 turns it off.
    #[arg(long, value_name = "W", default_value_t = btfgpu::residual::DEFAULT_NORMAL_BLEND.weight, value_parser = parse_share, allow_hyphen_values = true)]
    pub free_normals: f64,
    /// Tap anchors' weight in [0, 1): under interpolated sampling each basis row a
    /// sample blends is also pulled toward the sample's value, so the fit cannot split a
    /// blend between an outer row that overshoots and an inner one that undershoots
    /// (`docs/method.md#tap-anchors`); 0 turns them off.
    #[arg(long, value_name = "K", default_value_t = 0.0, value_parser = parse_anchor, allow_hyphen_values = true)]
    pub anchor: f64,
    /// Also write the confidence map: the predicted error of every view-light row, from
    /// the Tikhonov posterior, as JSON (`.json`) or a view x light heat map (`.png`).
    #[arg(long, value_name = "OUT.png|OUT.json")]
    pub confidence: Option<PathBuf>,
    /// Where the per-texel work runs.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    #[command(flatten)]
    pub precision: PrecisionArg,
    /// Also write the automatic lambda's cross-validation curve as JSON (needs `--lambda
    /// auto`).
    #[arg(long)]
    pub lambda_curve: Option<PathBuf>,
    /// Also plot the automatic lambda's curve as a PNG: error against lambda per weight,
    /// log axes, the chosen value marked (needs `--lambda auto`).
    #[arg(long)]
    pub lambda_plot: Option<PathBuf>,
    #[command(flatten)]
    pub verbose: VerboseArg,
}

/// The confidence map's format, from its extension.
fn confidence_format(path: &Path) -> Result<&'static str> {
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("json") => Ok("json"),
        Some(e) if e.eq_ignore_ascii_case("png") => Ok("png"),
        _ => bail!(
            "--confidence {}: the file name must end in .json or .png",
            path.display()
        ),
    }
}

/// Refuses two outputs of one command that name the same file (one would overwrite the
/// other): `outputs` are (flag, path) pairs.
fn distinct_outputs(outputs: &[(&str, &Path)]) -> Result<()> {
    // The same file through another spelling: an absolute path with its folder resolved.
    let key = |p: &Path| -> PathBuf {
        let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        match (abs.parent(), abs.file_name()) {
            (Some(dir), Some(name)) => dir
                .canonicalize()
                .map(|d| d.join(name))
                .unwrap_or_else(|_| abs.clone()),
            _ => abs,
        }
    };
    for (i, (fa, pa)) in outputs.iter().enumerate() {
        for (fb, pb) in &outputs[..i] {
            if key(pa) == key(pb) {
                bail!(
                    "{fb} {} and {fa} {} name the same file: give each output its own path",
                    pb.display(),
                    pa.display()
                );
            }
        }
    }
    Ok(())
}

pub(super) fn reconstruct_cmd(a: &ReconstructArgs) -> Result<()> {
    use super::figures::reconstruct_files_with_curves;
    use btfgpu::reconstruct::sidecar_path;
    let start = Instant::now();
    let backend = a.backend;
    let sidecar = sidecar_path(&a.out);
    let mut outputs: Vec<(&str, &Path)> = vec![("--out", &a.out), ("its sidecar", &sidecar)];
    for (flag, p) in [
        ("--confidence", &a.confidence),
        ("--lambda-curve", &a.lambda_curve),
        ("--lambda-plot", &a.lambda_plot),
    ] {
        if let Some(p) = p {
            outputs.push((flag, p));
        }
    }
    distinct_outputs(&outputs)?;
    if let Some(c) = &a.confidence {
        confidence_format(c)?;
        check_output(c, &[&a.basis, &a.capture, &a.out, &sidecar_path(&a.out)])?;
    }
    let (lambda, weighting) = match &a.calibration {
        None => (a.lambda.lambda, a.weights),
        Some(cal) => {
            for (_, p) in &outputs {
                check_not_input(p, &[cal])?;
            }
            use btfgpu::calibrate::file;
            let chosen = file::open(cal)?;
            let c = file::rule_for(cal, &chosen, a.scanner.as_deref())?;
            eprintln!(
                "calibration {} ({}): {}",
                cal.display(),
                c.scanner,
                c.rule.flags()
            );
            (c.rule.lambda(), c.rule.weighting)
        }
    };
    // `auto`: the basis's header decides; an unreadable basis is reported by the
    // reconstruction itself, in its usual order (outputs, then the basis, then the
    // capture).
    let prior = match a.prior.0 {
        Some(p) => p,
        None => match btfgpu::basis::Basis::residual_of_file(&a.basis) {
            Ok(Some(_)) => btfgpu::solve::Prior::Carrier,
            _ => btfgpu::solve::Prior::Zero,
        },
    };
    let pb = bar(prov_texels(&a.capture), "reconstruct");
    let curves = super::figures::CurveOutputs {
        json: a.lambda_curve.clone(),
        plot: a.lambda_plot.clone(),
    };
    let (rec, prov, curve_files) = reconstruct_files_with_curves(
        &a.basis,
        &a.capture,
        &a.out,
        &btfgpu::reconstruct::Options {
            lambda,
            sampling: a.sampling.rule(),
            backend,
            scalar: a.precision.precision,
            confidence: a.confidence.is_some(),
            tile: a.tile,
            kernel: a.kernel,
            block_bytes: (a.block_mib as usize) << 20,
            weighting,
            prior,
            anchor: a.anchor,
            carrier_rank: a.carrier_rank,
            normal_blend: btfgpu::residual::NormalBlend {
                weight: a.free_normals,
                ..btfgpu::residual::DEFAULT_NORMAL_BLEND
            },
        },
        &curves,
        &mut |d| pb.set_position(d as u64),
    )
    .with_context(|| {
        format!(
            "reconstructing {} with {}",
            a.capture.display(),
            a.basis.display()
        )
    })?;
    pb.finish_and_clear();
    if let Some(n) = &rec.notice {
        eprintln!("notice: {n}");
    }
    for w in &rec.warnings {
        eprintln!("warning: {w}");
    }
    match &rec.lambda_choice {
        Some(choice) => {
            eprintln!(
                "lambda (auto: cross-validation over {} view-zenith rings, {} rule, {} texels): luminance {:.4e}, color {:.4e}",
                choice.folds, choice.rule, choice.texels, rec.lambda.luminance, rec.lambda.color
            );
            if a.verbose.verbose {
                for c in &choice.curves {
                    eprintln!(
                        "  {} curve (lambda: held-out mean squared error):",
                        c.weight
                    );
                    for p in &c.points {
                        let mark = if p.lambda == c.chosen {
                            "  <- chosen"
                        } else {
                            ""
                        };
                        eprintln!("    {:>12.4e}: {:.6e}{mark}", p.lambda, p.error);
                    }
                }
            }
        }
        None => eprintln!(
            "lambda (given): luminance {}, color {}",
            rec.lambda.luminance, rec.lambda.color
        ),
    }
    let s = &rec.sampling;
    eprintln!(
        "{}: {} images ({} Y samples, {} color samples), {} sampling, every direction within {:.2} degrees of a basis direction; backend: {}",
        a.capture.display(),
        prov.capture.images,
        s.len(0),
        s.len(1),
        s.rule.name(),
        s.max_distance_deg,
        rec.backend
    );
    if let Some(t) = &rec.tile {
        eprintln!(
            "tile {}/{}: texel rows {}..{} of {}",
            t.index, t.count, t.rows[0], t.rows[1], t.height
        );
    }
    let f = &rec.flagged;
    if f.iter().any(|c| c.partial + c.empty > 0) {
        eprintln!(
            "warning: texels with missing samples, solved on their own: Y {}, color {}; with no valid sample (zero coefficients): Y {}, color {}",
            f[0].partial, f[1].partial, f[0].empty, f[1].empty
        );
    }
    if let (Some(path), Some(conf)) = (&a.confidence, &rec.confidence) {
        match confidence_format(path)? {
            "png" => btfgpu::figure::confidence_map(conf, path)?,
            _ => conf.write_json(path)?,
        }
        eprintln!("wrote the confidence map {}", path.display());
    }
    eprintln!(
        "wrote {} and {} in {:.2} s",
        a.out.display(),
        sidecar_path(&a.out).display(),
        start.elapsed().as_secs_f64()
    );
    for f in &curve_files {
        eprintln!("wrote {}", f.display());
    }
    if a.verbose.verbose {
        let stages: Vec<String> = rec
            .seconds
            .iter()
            .map(|(k, v)| format!("{k} {v:.2} s"))
            .collect();
        eprintln!(
            "where the time went ({} row blocks; load and write overlap the solve): {}",
            rec.blocks,
            stages.join(", ")
        );
        report_resources(start);
    }
    Ok(())
}
/// Texels of a capture for the progress bar (0 when unreadable: the run reports why).
fn prov_texels(capture: &Path) -> u64 {
    Capture::open(capture)
        .map(|c| (c.manifest.width * c.manifest.height) as u64)
        .unwrap_or(0)
}
