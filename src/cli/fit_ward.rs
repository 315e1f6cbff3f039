//! `btfgpu fit-ward`: the vendor-style SVBRDF baseline, a per-texel Ward (+ normal) fit
//! of a capture ([`btfgpu::fit`]), written as a folder of EXR parameter maps.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};

use btfgpu::capture::Capture;
use btfgpu::fit::{fit_capture_with, FitModel, FitOptions, WardFit, ALPHA_MIN, DEFAULT_ALPHA_MIN};

use super::progress::{bar, report_resources};

#[derive(Debug, clap::Args)]
pub struct FitWardArgs {
    /// The capture folder.
    #[arg(long, value_name = "CAPDIR")]
    pub capture: PathBuf,
    /// Output folder (EXR parameter maps and ward.json); must not exist or be empty.
    #[arg(long, value_name = "FIT")]
    pub out: PathBuf,
    /// The model fitted (`auto`: per texel whichever of lambert, ward-no-normal and ward
    /// predicts held-out images best).
    #[arg(long, value_enum, default_value_t = FitModel::Auto)]
    pub model: FitModel,
    /// Smallest roughness fitted (0.01 to 1). The scanner's directions are tens of
    /// degrees apart; 0.05 keeps texels from fitting lobes that spike between them.
    #[arg(long, default_value_t = DEFAULT_ALPHA_MIN, value_name = "ALPHA")]
    pub alpha_min: f64,
    /// Print time and peak memory at the end.
    #[arg(long, short = 'v')]
    pub verbose: bool,
}

/// Fits the capture, writes the folder, prints a one-line summary.
pub fn fit_ward_cmd(a: &FitWardArgs) -> Result<()> {
    let start = Instant::now();
    let options = FitOptions {
        alpha_min: a.alpha_min,
    };
    if !(ALPHA_MIN..=btfgpu::fit::ALPHA_MAX).contains(&options.alpha_min) {
        anyhow::bail!(
            "--alpha-min {} is not in [{ALPHA_MIN}, {}]",
            options.alpha_min,
            btfgpu::fit::ALPHA_MAX
        );
    }
    btfgpu::inputs::check_not_input(&a.out, &[&a.capture])?;
    btfgpu::fit::file::check_output(&a.out)?;
    let cap = Capture::open(&a.capture)?;
    for w in cap.repeated_file_warnings() {
        eprintln!("warning: {w}");
    }
    let model = a.model;
    let pb = bar(
        (cap.manifest.width * cap.manifest.height) as u64,
        "fit-ward",
    );
    let fit: WardFit = fit_capture_with(&cap, model, &options, &mut |done, _| {
        pb.set_position(done as u64)
    })
    .with_context(|| format!("fitting {}", a.capture.display()))?;
    pb.finish_and_clear();
    if fit.empty_texels > 0 {
        eprintln!(
            "warning: {} texels have no valid sample in any image; they are stored black with normal z",
            fit.empty_texels
        );
    }
    fit.save(&a.out)?;
    if model == FitModel::Auto {
        let [l, n, w] = fit.selected;
        eprintln!("model per texel: lambert {l}, ward-no-normal {n}, ward {w}");
    }
    eprintln!(
        "wrote {}: {model} fit of {}x{} texels from {} images, median relative residual {:.4}, in {:.2} s",
        a.out.display(),
        fit.width,
        fit.height,
        cap.len(),
        fit.median_rms(),
        start.elapsed().as_secs_f64()
    );
    if a.verbose {
        report_resources(start);
    }
    Ok(())
}
