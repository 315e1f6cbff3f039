//! Times `btfgpu::fit::fit_capture` on a capture folder for the three models and prints
//! each fit's relative RMS error against the capture's own samples (and, with
//! `--holdout`, against another capture of the same material at other directions).
//!
//! ```sh
//! cargo run --release --example fit_ward_bench -- CAPDIR [--holdout CAPDIR2] [--alpha-min A] [ward|ward-no-normal|lambert ...]
//! ```

use std::time::Instant;

use btfgpu::capture::Capture;
use btfgpu::fit::{fit_capture_with, FitModel, FitOptions, SampleError};

fn line(e: &SampleError) -> String {
    format!(
        "all {:.4}, rgb {:.4}, mono {:.4}, median texel {:.4}",
        e.relative_rms, e.relative_rms_rgb, e.relative_rms_mono, e.median_texel
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = args
        .next()
        .ok_or("usage: fit_ward_bench CAPDIR [--holdout CAPDIR2] [MODEL...]")?;
    let (mut models, mut holdout) = (Vec::new(), None);
    let mut options = FitOptions::default();
    while let Some(a) = args.next() {
        if a == "--holdout" {
            holdout = Some(args.next().ok_or("--holdout needs a folder")?);
        } else if a == "--alpha-min" {
            options.alpha_min = args.next().ok_or("--alpha-min needs a value")?.parse()?;
        } else {
            models.push(FitModel::from_name(&a).ok_or(format!("unknown model {a:?}"))?);
        }
    }
    if models.is_empty() {
        models = vec![FitModel::Ward, FitModel::WardNoNormal, FitModel::Lambert];
    }
    let capture = Capture::open(dir.as_ref())?;
    let holdout = holdout.map(|h| Capture::open(h.as_ref())).transpose()?;
    let m = &capture.manifest;
    println!(
        "{dir}: {}x{} texels, {} images, {} rayon threads, alpha_min {}",
        m.width,
        m.height,
        capture.len(),
        rayon::current_num_threads(),
        options.alpha_min
    );
    for model in models {
        let start = Instant::now();
        let fit = fit_capture_with(&capture, model, &options, &mut |_, _| {})?;
        let secs = start.elapsed().as_secs_f64();
        let e = fit.sample_error(&capture)?;
        print!(
            "{model:>15}: {secs:6.2} s; median per-texel residual {:.4}; relative RMS vs its samples: {}",
            fit.median_rms(),
            line(&e)
        );
        if let Some(h) = &holdout {
            print!("; vs the holdout: {}", line(&fit.sample_error(h)?));
        }
        println!();
    }
    Ok(())
}
