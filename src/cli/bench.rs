//! `btfgpu bench`: the stage benchmarks, `scaling`, `tune` and `fidelity`, each in its own
//! function; the harness (`btfgpu::bench`) measures, this module prints and draws.

use anyhow::Result;

use super::progress::StagedBar;
use super::*;

fn bench_fidelity(a: &BenchArgs) -> Result<()> {
    use btfgpu::bench::fidelity;
    let classes = match a.class {
        super::FidelityClass::Leather => vec![Class::Leather],
        super::FidelityClass::Fabric => vec![Class::Fabric],
        super::FidelityClass::All => vec![Class::Leather, Class::Fabric],
    };
    let mut config = if a.quick {
        fidelity::FidelityConfig::quick(classes)
    } else {
        fidelity::FidelityConfig::full(classes)
    };
    if a.cpu_only {
        config.backend = btfgpu::reconstruct::Backend::Cpu;
    }
    config.seed = a.fidelity_seed;
    let methods: Vec<String> = if a.methods.is_empty() {
        fidelity::DEFAULT_METHODS.map(String::from).to_vec()
    } else {
        a.methods.clone()
    };
    config = config
        .with_methods(&methods)
        .map_err(|e| anyhow::anyhow!("--methods: {e}"))?;
    if !a.presets.is_empty() {
        config = config
            .with_presets(&a.presets)
            .map_err(|e| anyhow::anyhow!("--presets: {e}"))?;
    }
    let mut pb = StagedBar::new();
    if a.curve {
        // Sides and component counts: the class's, halved twice.
        let (sides, comps): (Vec<usize>, Vec<usize>) = if a.quick {
            (vec![6, 12], vec![4, 8])
        } else {
            (vec![16, 32, 64], vec![8, 16, 32])
        };
        let points = fidelity::prior_curve(&config, &sides, &comps, &a.work, &mut |s, d, t| {
            pb.update(s, d, t)
        })?;
        pb.finish();
        let md = fidelity::curve_markdown(&points);
        return write_fidelity(a, "fidelity-curve", &points, &md, |p| {
            btfgpu::figure::prior_curve_plot(&points, p)
        });
    }
    let report = fidelity::run(&config, &a.work, &mut |stage, done, total| {
        pb.update(stage, done, total)
    })?;
    pb.finish();
    let md = fidelity::markdown(&report);
    write_fidelity(a, "fidelity", &report, &md, |p| {
        btfgpu::figure::fidelity_plot(&report, p)
    })
}

/// Writes `STEM.json`, `STEM.md` and the figure `STEM.png` into the work folder (each
/// atomically) and prints the JSON (`--json`) or the Markdown.
fn write_fidelity<T: serde::Serialize>(
    a: &BenchArgs,
    stem: &str,
    value: &T,
    md: &str,
    draw: impl FnOnce(&std::path::Path) -> Result<(), btfgpu::figure::FigureError>,
) -> Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    let [jp, mp, pp] = ["json", "md", "png"].map(|e| a.work.join(format!("{stem}.{e}")));
    btfgpu::output::write_text_atomically(&jp, &json)?;
    btfgpu::output::write_text_atomically(&mp, md)?;
    draw(&pp)?;
    if a.json {
        println!("{json}");
    } else {
        print!("{md}");
        eprintln!(
            "wrote {}, {} and {}",
            jp.display(),
            mp.display(),
            pp.display()
        );
    }
    Ok(())
}

pub(super) fn bench_cmd(a: &BenchArgs) -> Result<()> {
    use btfgpu::bench::Stage;
    let stages = match a.stage {
        BenchStage::Fidelity => return bench_fidelity(a),
        BenchStage::Scaling => return bench_scaling(a),
        BenchStage::Tune => return bench_tune(a),
        BenchStage::All => Stage::ALL.to_vec(),
        BenchStage::Stage(s) => vec![s],
    };
    let cfg = btfgpu::bench::Config {
        stages,
        texels: a.texels.clone(),
        rank: a.rank,
        device: a.device.clone(),
        runs: a.runs,
        materials: a.materials,
        components: a.components,
        work: a.work.clone(),
        cpu_only: a.cpu_only,
    };
    let report = btfgpu::bench::run(&cfg, &mut |m: &str| eprintln!("bench: {m}"))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{report}");
    }
    Ok(())
}

/// `bench scaling`: reconstruction time against texels and rank, as JSON and a plot.
fn bench_scaling(a: &BenchArgs) -> Result<()> {
    let mut progress = |m: &str| eprintln!("bench: {m}");
    let d = btfgpu::bench::scaling::Sweep::default();
    let sweep = btfgpu::bench::scaling::Sweep {
        sides: a.texels.clone().unwrap_or(d.sides),
        ranks: a.ranks.clone().unwrap_or(d.ranks),
        rank: a.rank.unwrap_or(d.rank),
        device: a.device.clone(),
        runs: a.runs.min(d.runs).max(1),
        cpu_only: a.cpu_only,
        ..d
    };
    if sweep.sides.contains(&0) || sweep.ranks.contains(&0) || sweep.rank == 0 {
        anyhow::bail!("bench scaling: --texels, --ranks and --rank must be positive");
    }
    // The sizes and the work folder before the sweep, not after it.
    btfgpu::bench::scaling::check(&sweep)?;
    btfgpu::output::work_folder(&a.work)?;
    let s = btfgpu::bench::scaling::run(&sweep, &mut progress)?;
    btfgpu::bench::scaling::write(&s, &a.work)?;
    btfgpu::figure::scaling_plot(&s, &a.work.join("scaling.png"))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "{:<7} {:<6} {:<5} {:>10} {:>9}",
            "texels", "rank", "path", "seconds", "GFLOP/s"
        );
        for p in s.by_texels.iter().chain(&s.by_rank) {
            println!(
                "{:<7} {:<6} {:<5} {:>10.3} {:>9.1}",
                format!("{0}^2", p.side),
                p.rank,
                p.path,
                p.seconds,
                p.gflops
            );
        }
        println!(
            "wrote {} and {}",
            a.work.join("scaling.json").display(),
            a.work.join("scaling.png").display()
        );
    }
    Ok(())
}

/// `bench tune`: times the multiply kernels that fit the adapter and caches the fastest.
fn bench_tune(a: &BenchArgs) -> Result<()> {
    let d = btfgpu::gpu::tune::TuneShape::default();
    let shape = btfgpu::gpu::tune::TuneShape {
        k: a.rank.unwrap_or(d.k),
        texels: a
            .texels
            .as_ref()
            .and_then(|t| t.first())
            .map_or(d.texels, |s| s * s),
        ..d
    };
    eprintln!(
        "bench: tune: timing the multiply kernels at k {} x n {} x {} texels",
        shape.k, shape.n, shape.texels
    );
    let (choice, adapter) = btfgpu::bench::tune(shape, true)?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "adapter": adapter,
                "kernel": choice.kernel.name(),
                "measured": choice.measured,
                "cache": choice.cache.as_ref().and_then(|c| c.as_ref().ok()),
                "cache_error": choice.cache.as_ref().and_then(|c| c.as_ref().err()),
            })
        );
    } else {
        println!("multiply kernels on {adapter}:");
        for (k, g) in &choice.measured {
            let mark = if *k == choice.kernel.name() {
                "  <- fastest"
            } else {
                ""
            };
            println!("  {k:<20} {g:8.1} GFLOP/s{mark}");
        }
        match &choice.cache {
            Some(Ok(p)) => println!("cached in {}", p.display()),
            Some(Err(why)) => println!("not cached: {why}"),
            None => println!("not cached: nothing was timed"),
        }
    }
    Ok(())
}
