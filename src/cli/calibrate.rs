//! `btfgpu calibrate`: the reconstruction rule chosen from a class's own training
//! materials ([`btfgpu::calibrate`]), printed per scanner and written as JSON.

use std::path::Path;

use anyhow::{bail, Result};

use super::commands::check_output;
use super::progress::{bar, follow};
use super::*;
use btfgpu::formats::dfmf::FactorizedBtf;

pub(super) fn calibrate_cmd(a: &CalibrateArgs) -> Result<()> {
    use btfgpu::calibrate::{calibrate, markdown, Member, Scanner, Settings};
    use btfgpu::capture::device::Device;
    let mut inputs: Vec<&Path> = a.training.iter().map(|p| p.as_path()).collect();
    for d in &a.device {
        if Device::preset(d).is_none() {
            inputs.push(Path::new(d));
        }
    }
    if let Some(out) = &a.out {
        check_output(out, &inputs)?;
    }
    if let Some((i, j)) = btfgpu::output::first_duplicate(&a.training) {
        bail!(
            "--training {} is the same file as {} (or a copy of it): each material is reconstructed against a basis of the others, not of a copy of itself",
            a.training[j].display(),
            a.training[i].display()
        );
    }
    if a.training.len() < 2 {
        bail!(
            "--training {}: each material is reconstructed with a basis of the others, so calibrating needs at least 2",
            a.training[0].display()
        );
    }
    if a.rank == 0 {
        bail!("--rank must be at least 1");
    }
    if a.pairs == 0 {
        bail!("--pairs must be at least 1");
    }
    btfgpu::synth::simulate::Noise::shot(a.photons, 0)
        .map_err(|e| anyhow::anyhow!("--photons: {e}"))?;
    let scanners = a
        .device
        .iter()
        .map(|d| {
            Ok(Scanner {
                name: d.clone(),
                configs: Device::by_name_or_file(d)?.configurations(),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let names: Vec<String> = a
        .training
        .iter()
        .map(|p| {
            p.file_stem().map_or_else(
                || p.display().to_string(),
                |s| s.to_string_lossy().into_owned(),
            )
        })
        .collect();
    let btfs = a
        .training
        .iter()
        .map(|p| FactorizedBtf::read(p))
        .collect::<Result<Vec<_>, _>>()?;
    let members: Vec<Member> = names
        .iter()
        .zip(&btfs)
        .map(|(name, btf)| Member {
            name,
            btf,
            material: None,
        })
        .collect();
    let settings = Settings {
        photons: a.photons,
        seed: a.seed,
        pairs: a.pairs,
        ranks: btfgpu::basis::Ranks([a.rank; 3]),
        backend: a.backend,
    };
    // The simulated captures go to a scratch folder, removed at the end, on error and on
    // Ctrl-C.
    let scratch = btfgpu::output::PartialDir::create(
        &std::env::temp_dir().join(format!("btfgpu-calibrate-{}", std::process::id())),
    )?;
    let pb = bar(0, "calibrate");
    let cal = calibrate(
        &members,
        &scanners,
        &settings,
        scratch.path(),
        &mut follow(&pb),
    )?;
    pb.finish_and_clear();
    drop(scratch);
    let json = btfgpu::calibrate::file::to_json(
        &cal,
        &btfgpu::calibrate::file::Recorded {
            photons: a.photons,
            seed: a.seed,
            pairs: a.pairs,
            rank: a.rank,
        },
    );
    if let Some(out) = &a.out {
        btfgpu::output::write_text_atomically(out, &json)?;
    }
    if a.json {
        println!("{json}");
    } else {
        print!("{}", markdown(&cal));
        for c in &cal {
            println!(
                "{}: reconstruct with {} (relative RMSE {:.4} over {} training materials, each left out)",
                c.scanner,
                c.rule().flags(),
                c.scores[c.chosen].rel_rmse,
                c.materials.len()
            );
        }
    }
    Ok(())
}
