//! One function per command: checked settings -> one library call -> printed summary.
//! No format, math or file policy lives here; that is the library's.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use super::progress::{bar, follow, report_resources, StagedBar};
use super::*;
use btfgpu::capture::{Capture, DenseLayout, Kind};
use btfgpu::compress::{cap_components, CompressParams};
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::inputs::check_not_input;
use btfgpu::output::check_target;

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info(a) => info(&a),
        Command::Render(a) => super::render::render_cmd(&a),
        Command::Compress(a) => compress_cmd(&a),
        Command::Basis(a) => basis_cmd(&a),
        Command::Reconstruct(a) => super::reconstruct::reconstruct_cmd(&a),
        Command::Synth(a) => synth_cmd(&a),
        Command::Eval(a) => eval_cmd(&a),
        Command::Compare(a) => compare_cmd(&a),
        Command::Capture(a) => capture_cmd(&a),
        Command::FitWard(a) => super::fit_ward::fit_ward_cmd(&a),
        Command::Bench(a) => super::bench::bench_cmd(&a),
        Command::Example(a) => example_cmd(&a),
        Command::Demo(a) => demo_cmd(&a),
        Command::Design(a) => design_cmd(&a),
        Command::Merge(a) => merge_cmd(&a),
        Command::Calibrate(a) => super::calibrate::calibrate_cmd(&a),
    }
}

/// Prints a summary as text or as one JSON object.
pub(super) fn print_summary<T: serde::Serialize + std::fmt::Display>(
    s: &T,
    json: bool,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(s)?);
    } else {
        println!("{s}");
    }
    Ok(())
}

/// Refuses an output that is an input or not a regular file, before any work.
pub(super) fn check_output(out: &Path, inputs: &[&Path]) -> Result<()> {
    check_target(out)?;
    check_not_input(out, inputs)?;
    Ok(())
}

fn warn_cap(requested: Option<usize>, used: usize, what: &str) {
    if let Some(r) = requested {
        eprintln!(
            "warning: {r} components requested, {what} support at most {used}; storing {used}"
        );
    }
}

fn info(a: &InfoArgs) -> Result<()> {
    let s = btfgpu::info::describe(&a.file)?;
    print_summary(&s, a.json)
}

fn basis_cmd(a: &BasisArgs) -> Result<()> {
    let start = Instant::now();
    let inputs: Vec<&Path> = a
        .files
        .iter()
        .chain(&a.merge)
        .map(|p| p.as_path())
        .collect();
    check_output(&a.out, &inputs)?;
    let pb = bar(inputs.len() as u64, "basis");
    let mut follow = |name: &str, done: usize, _: usize| {
        pb.set_message(name.to_string());
        pb.set_position(done as u64);
    };
    if a.partial {
        let names = btfgpu::basis::partial_files(&a.files, &a.exclude, &a.out, &mut follow)?;
        pb.finish_and_clear();
        eprintln!(
            "wrote the partial basis {}: {} materials ({}); merge partials with `btfgpu basis --out CLASS.basis --merge P.part...`",
            a.out.display(),
            names.len(),
            names.join(", ")
        );
        return Ok(());
    }
    let learned = if a.residual {
        residual_basis(a, &mut follow)?
    } else if a.merge.is_empty() {
        btfgpu::basis::learn_files(&a.files, &a.exclude, a.rank, &mut follow)?
    } else {
        if !a.exclude.is_empty() {
            bail!(
                "--exclude applies to .btf files, not to --merge (leave the partial out instead)"
            );
        }
        btfgpu::basis::merge_partials(&a.merge, a.rank, &mut follow)?
    };
    pb.finish_and_clear();
    for c in &learned.caps {
        eprintln!(
            "warning: channel {}: rank {} requested, the data support {}; the basis has rank {}",
            c.channel, c.requested, c.available, c.available
        );
    }
    let basis = &learned.basis;
    basis.save(&a.out)?;
    let ranks: Vec<String> = basis
        .channels
        .iter()
        .map(|c| c.rank().to_string())
        .collect();
    let kind = match &basis.residual {
        Some(r) => format!("residual basis: {r}"),
        None => "class basis".into(),
    };
    eprintln!(
        "wrote {} ({kind}): {} materials, {} rows, ranks Y,U,V = {}",
        a.out.display(),
        basis.materials.len(),
        basis.rows(),
        ranks.join(",")
    );
    if a.verbose.verbose {
        report_resources(start);
    }
    Ok(())
}

/// `basis --residual`: the residual basis of the files ([`btfgpu::residual::learn`]).
fn residual_basis(
    a: &BasisArgs,
    follow: &mut dyn FnMut(&str, usize, usize),
) -> Result<btfgpu::basis::Learned> {
    use btfgpu::residual::ResidualSpec;
    let spec = ResidualSpec {
        carrier: a
            .carrier
            .clone()
            .unwrap_or_else(|| btfgpu::residual::DEFAULT_CARRIER.into()),
        radius: a.radius.unwrap_or(btfgpu::residual::DEFAULT_RADIUS),
        device: a.device.clone().unwrap_or_else(|| "tac7-30".into()),
        photons: a.photons.unwrap_or(2000.0),
        seed: a.seed.unwrap_or(1),
        components: btfgpu::residual::learn::TRAINING_COMPONENTS,
    };
    let scratch = a.out.parent().filter(|p| !p.as_os_str().is_empty());
    Ok(btfgpu::residual::learn::learn_residual_files(
        &a.files, &a.exclude, spec, a.rank, scratch, follow,
    )?)
}

fn eval_cmd(a: &EvalArgs) -> Result<()> {
    use btfgpu::eval::{evaluate, EvalOptions, Pairs};
    let candidate = a
        .candidate
        .as_ref()
        .or(a.test.as_ref())
        .expect("clap requires a candidate");
    let opts = EvalOptions {
        pairs: match a.pairs {
            PairsArg::All => Pairs::All,
            PairsArg::Count(count) => Pairs::Random {
                count,
                seed: a.seed,
            },
        },
        basis: a.basis.clone(),
        training: a.training.clone(),
    };
    let pb = bar(0, "eval");
    let report = evaluate(&a.reference, candidate, &opts, &mut follow(&pb))?;
    pb.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!("{report}");
    Ok(())
}

fn synth_cmd(a: &SynthArgs) -> Result<()> {
    use btfgpu::synth::{write_class, ClassJob};
    let job = ClassJob {
        class: a.class,
        count: a.count,
        width: a.size.0,
        height: a.size.1,
        directions: btfgpu::directions::DirectionSet::by_name_or_file(&a.directions)?,
        components: a.components,
        seed: a.seed,
        scalar: a.precision.precision,
        grid: a.grid.clone(),
    };
    let pb = bar(0, "synth");
    let s = write_class(&job, &a.out, &mut follow(&pb))?;
    pb.finish_and_clear();
    warn_cap(
        s.components_requested,
        s.components,
        "the data's rows and texels",
    );
    if let Some(g) = &s.grid {
        eprintln!("wrote {g}");
    }
    eprintln!(
        "wrote {} {} materials ({} x {} texels, {} x {} directions, {} components) to {} in {:.1} s",
        s.materials.len(),
        job.class.name(),
        job.width,
        job.height,
        job.directions.len(),
        job.directions.len(),
        s.components,
        s.folder,
        s.seconds
    );
    Ok(())
}

fn capture_cmd(a: &CaptureArgs) -> Result<()> {
    use btfgpu::synth::simulate::{configurations, simulate_file, Noise};
    let configs = match (&a.plan, &a.device) {
        (Some(plan), _) => {
            check_not_input(&a.out, &[plan.as_path()])?;
            btfgpu::design::Design::load(plan)?.configurations()
        }
        (None, Some(device)) => configurations(device)?,
        (None, None) => bail!("give --device or --plan"),
    };
    let noise = match a.noise {
        NoiseArg::None => Noise::None,
        NoiseArg::Shot => {
            Noise::shot(a.photons, a.seed).map_err(|e| anyhow::anyhow!("--photons: {e}"))?
        }
    };
    let pb = bar(configs.len() as u64, "capture");
    let out = simulate_file(&a.material, &configs, noise, &a.out, &mut |d| {
        pb.set_position(d as u64)
    })?;
    pb.finish_and_clear();
    let mono = configs.iter().filter(|c| c.kind == Kind::Mono).count();
    eprintln!(
        "wrote {}: {} images ({} mono, {} rgb)",
        out.display(),
        configs.len(),
        mono,
        configs.len() - mono
    );
    Ok(())
}

fn merge_cmd(a: &MergeArgs) -> Result<()> {
    let r = btfgpu::reconstruct::merge_tiles(&a.out, &a.tiles)?;
    if r.backends.len() > 1 {
        eprintln!(
            "btfgpu: warning: the tiles ran on different backends or kernels ({}): the merged file agrees with a one-run reconstruction only to f32 rounding, not bitwise; give every tile of a job the same --backend and --kernel",
            r.backends.join("; ")
        );
    }
    eprintln!(
        "wrote {} ({} x {} texels) from {} tiles, and its sidecar",
        r.out,
        r.width,
        r.height,
        r.tiles.len()
    );
    Ok(())
}

fn design_cmd(a: &DesignArgs) -> Result<()> {
    use btfgpu::capture::device::Device;
    use btfgpu::design::{design_with, DesignOptions};
    let device_path = Path::new(&a.device);
    let mut inputs = vec![a.basis.as_path()];
    if Device::preset(&a.device).is_none() {
        inputs.push(device_path);
    }
    inputs.extend(a.training.iter().map(|p| p.as_path()));
    check_output(&a.out, &inputs)?;
    let device = Device::by_name_or_file(&a.device)?;
    let basis = btfgpu::basis::Basis::load_class(&a.basis, "a capture design")?;
    if let Some((i, j)) = btfgpu::output::first_duplicate(&a.training) {
        bail!(
            "--training {} is the same file as {} (or a copy of it): each material must be left out against the others, not against a copy of itself",
            a.training[j].display(),
            a.training[i].display()
        );
    }
    if a.training.len() == 1 {
        bail!(
            "--training {}: a cross-validated design leaves each material out against the others, so it needs at least 2",
            a.training[0].display()
        );
    }
    let training = a
        .training
        .iter()
        .map(|p| {
            let name = p.file_stem().map_or_else(
                || p.display().to_string(),
                |s| s.to_string_lossy().into_owned(),
            );
            Ok((name, FactorizedBtf::read(p)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let opts = DesignOptions {
        budget: a.budget,
        lambda: a.lambda,
        sampling: a.sampling.rule(),
        turntable_step_deg: a.turntable_step,
        rgb_cost: a.rgb_cost,
    };
    let pb = bar(a.budget.max(0.0) as u64, "design");
    let d = design_with(&basis, &device, &opts, &training, &mut |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    })?;
    pb.finish_and_clear();
    d.save(&a.out)?;
    let rgb = d.images.iter().filter(|i| i.kind == Kind::Rgb).count();
    if a.json {
        let summary = serde_json::json!({
            "out": a.out.display().to_string(),
            "candidates": d.candidates,
            "images": d.images.len(),
            "rgb": rgb,
            "expected": d.expected,
            "baselines": d.baselines,
            "criterion": d.criterion,
            "cross_validated": d.cross_validated,
        });
        println!("{summary}");
    }
    let b = &d.baselines;
    eprintln!(
        "wrote {}: {} of {} candidates ({} rgb, {} mono); expected error (root mean predicted variance per row, units of the noise): {:.4e} (Y {:.3e}, U {:.3e}, V {:.3e})",
        a.out.display(),
        d.images.len(),
        d.candidates,
        rgb,
        d.images.len() - rgb,
        d.expected.total,
        d.expected.channels[0],
        d.expected.channels[1],
        d.expected.channels[2]
    );
    if let (Some(t), Some(r)) = (&b.preset_thinned, &b.preset_random_median) {
        eprintln!(
            "  {} of the device's own {} configurations: evenly thinned {:.4e}, at random (median of {} seeds) {:.4e}; all {}: {:.4e}",
            d.images.len(),
            b.preset_count,
            t.total,
            btfgpu::design::RANDOM_SEEDS.len(),
            r.total,
            b.preset_count,
            b.preset_all.total
        );
    } else {
        eprintln!(
            "  all {} of the device's own configurations: {:.4e}",
            b.preset_count, b.preset_all.total
        );
    }
    if let Some(cv) = &d.cross_validated {
        let or_dash = |e: &Option<btfgpu::design::ExpectedError>| {
            e.map_or_else(|| "-".to_string(), |e| format!("{:.4}", e.total))
        };
        eprintln!(
            "  cross-validated on {} training materials (relative error of each left out): design {:.4}; the device's own: thinned {}, at random (median) {}, all {} {:.4}",
            cv.training.len(),
            cv.design.total,
            or_dash(&cv.preset_thinned),
            or_dash(&cv.preset_random_median),
            b.preset_count,
            cv.preset_all.total
        );
    }
    Ok(())
}

fn compare_cmd(a: &CompareArgs) -> Result<()> {
    use super::figures::compare_files;
    use btfgpu::eval::Pairs;
    use btfgpu::figure::CompareOptions;
    let options = CompareOptions {
        pairs: a.pairs.clone(),
        overall: match a.overall {
            PairsArg::All => Pairs::All,
            PairsArg::Count(count) => Pairs::Random {
                count,
                seed: a.seed,
            },
        },
        cell: a.cell,
        exposure: a.exposure,
        error_scale: a.error_scale,
        ..CompareOptions::default()
    };
    let pb = bar(0, "compare");
    let report = compare_files(
        &a.reference,
        &a.candidates,
        &options,
        &a.out,
        &mut follow(&pb),
    )?;
    pb.finish_and_clear();
    for n in &report.notes {
        eprintln!("note: {n}");
    }
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}

fn compress_cmd(a: &CompressArgs) -> Result<()> {
    if a.components == 0 {
        bail!("--components must be at least 1");
    }
    check_output(&a.out, &[&a.capture])?;
    let cap = Capture::open(&a.capture)?;
    let layout = DenseLayout::of(&cap)?;
    let rows = layout.image_of_row.len();
    let texels = cap.manifest.width * cap.manifest.height;
    let (components, capped) = cap_components(a.components, rows, texels);
    warn_cap(
        capped.then_some(a.components),
        components,
        &format!("{rows} rows and {texels} texels"),
    );
    eprintln!(
        "{}: {} views x {} lights, {} x {} texels -> {} components per channel",
        a.capture.display(),
        layout.views.len(),
        layout.lights.len(),
        cap.manifest.width,
        cap.manifest.height,
        components
    );
    let params = CompressParams {
        components,
        oversample: a.oversample,
        block_rows: a.block_rows,
        scalar: a.precision.precision,
        ..CompressParams::default()
    };
    let pb = bar(rows as u64, "compress");
    let start = Instant::now();
    let mut btf = btfgpu::compress::compress_dense(&cap, &layout, &params, &mut |done| {
        pb.set_position(done as u64)
    })
    .with_context(|| format!("compressing {}", a.capture.display()))?;
    pb.finish_and_clear();
    btf.header.cosine_flag = a.cosine_flag;
    btf.write(&a.out)?;
    eprintln!(
        "wrote {} in {:.1} s",
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    if a.verbose.verbose {
        report_resources(start);
    }
    Ok(())
}

fn example_cmd(a: &ExampleArgs) -> Result<()> {
    let pb = bar(0, "example");
    let s = btfgpu::example::run(&a.out, a.size, a.components, &mut follow(&pb))?;
    pb.finish_and_clear();
    warn_cap(
        s.components_requested,
        s.components,
        "the data's rows and texels",
    );
    eprintln!(
        "example: {} x {} texels, {} x {} directions, {} components -> {} and {} in {:.1} s",
        s.size, s.size, s.directions[0], s.directions[1], s.components, s.btf, s.png, s.seconds
    );
    Ok(())
}

fn demo_cmd(a: &DemoArgs) -> Result<()> {
    use btfgpu::demo::{run, DemoSettings};
    let start = Instant::now();
    let settings = DemoSettings {
        class: a.class,
        materials: a.materials,
        size: a.size,
        pairs: a.pairs,
        seed: a.seed,
        backend: a.backend,
        sampling: a.sampling.rule(),
        ..DemoSettings::default()
    };
    let mut pb = StagedBar::new();
    let report = run(&a.out, &settings, &mut |stage, done, total| {
        pb.update(stage, done, total)
    })?;
    pb.finish();
    for (k, v) in &report.seconds {
        eprintln!("  {k:<12} {v:>6.1} s");
    }
    eprintln!(
        "held-out {}: relative RMSE (linear RGB) BTF {:.4}{}, oracle {:.4}; lambda {:.3e},{:.3e}; {} in {:.1} s",
        report.held_out,
        report.btf.rel_rmse,
        report
            .ward
            .as_ref()
            .map(|w| format!(", Ward {:.4}", w.rel_rmse))
            .unwrap_or_default(),
        report.oracle.rel_rmse,
        report.lambda.chosen[0],
        report.lambda.chosen[1],
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
