//! The summaries per class and preset, and the report as Markdown.

use super::*;

pub(super) fn summarize(config: &FidelityConfig, cases: &[Case]) -> Vec<Summary> {
    let mut out = Vec::new();
    for &class in &config.classes {
        for preset in PRESETS {
            let group: Vec<&Case> = cases
                .iter()
                .filter(|c| c.class == class && c.preset == preset)
                .collect();
            if group.is_empty() {
                continue;
            }
            let mean = |f: &dyn Fn(&Score) -> Option<f64>, method: &str| {
                let v: Vec<f64> = group
                    .iter()
                    .filter_map(|c| c.score(method).and_then(f))
                    .filter(|x| x.is_finite())
                    .collect();
                v.iter().sum::<f64>() / v.len().max(1) as f64
            };
            let oracle = mean(&|s| Some(s.rel_rmse), "oracle");
            for &method in &config.methods {
                let rel = mean(&|s| Some(s.rel_rmse), method);
                out.push(Summary {
                    class,
                    preset: preset.to_string(),
                    method: method.to_string(),
                    rel_rmse: rel,
                    psnr_db: mean(&|s| s.psnr_db, method),
                    ssim: mean(&|s| Some(s.ssim), method),
                    flip: mean(&|s| Some(s.flip), method),
                    to_oracle: rel / oracle,
                    beats_ward_rmse: group
                        .iter()
                        .filter(|c| match (c.score(method), c.score("ward")) {
                            (Some(a), Some(w)) => a.rel_rmse < w.rel_rmse,
                            _ => false,
                        })
                        .count(),
                    materials: group.len(),
                });
            }
        }
    }
    out
}

/// The report as Markdown: the per-class table, then every case.
pub fn markdown(r: &FidelityReport) -> String {
    let c = &r.config;
    let mut s = format!(
        "Fidelity: {} materials per class of {} x {} texels ({} components), basis rank {} from the others, the last {} held out in turn; {} captures with shot noise ({} photons); {} seeded UBO2014 view-light pairs against the exact model; {:.0} s.\n\n",
        c.materials,
        c.size,
        c.size,
        c.components,
        c.rank,
        c.held_out,
        c.presets
            .iter()
            .map(|p| format!("`{p}`"))
            .collect::<Vec<_>>()
            .join(" and "),
        c.photons,
        c.pairs,
        r.seconds
    );
    s.push_str("| class | preset | method | rel. RMSE | PSNR (dB) | SSIM | FLIP | RMSE / oracle | RMSE below ward |\n|---|---|---|---|---|---|---|---|---|\n");
    for m in &r.summary {
        s.push_str(&format!(
            "| {} | {} | {} | {:.4} | {:.2} | {:.4} | {:.4} | {:.2} | {}/{} |\n",
            m.class.name(),
            m.preset,
            m.method,
            m.rel_rmse,
            m.psnr_db,
            m.ssim,
            m.flip,
            m.to_oracle,
            m.beats_ward_rmse,
            m.materials
        ));
    }
    if !r.calibration.is_empty() {
        s.push_str("\n`btf-calibrated`: each rule's geometric mean of relative RMSE over the training materials that are never held out (each reconstructed with a basis of the others), and the rule chosen:\n\n| class | preset |");
        for rule in CALIBRATION_RULES {
            s.push_str(&format!(" {rule} |"));
        }
        s.push_str(" chosen |\n|---|---|");
        s.push_str(&"---|".repeat(CALIBRATION_RULES.len() + 1));
        s.push('\n');
        for k in &r.calibration {
            s.push_str(&format!("| {} | {} |", k.class.name(), k.preset));
            for (_, e) in &k.rel_rmse {
                s.push_str(&format!(" {e:.4} |"));
            }
            s.push_str(&format!(" {} |\n", k.chosen));
        }
    }
    s.push_str("\nPer material (relative RMSE / PSNR / SSIM / FLIP):\n\n| material | preset |");
    for m in &c.methods {
        s.push_str(&format!(" {m} |"));
    }
    s.push_str("\n|---|---|");
    s.push_str(&"---|".repeat(c.methods.len()));
    s.push('\n');
    for case in &r.cases {
        s.push_str(&format!("| {} | {} |", case.material, case.preset));
        for sc in &case.scores {
            s.push_str(&format!(
                " {:.4} / {} / {:.3} / {:.4} |",
                sc.rel_rmse,
                sc.psnr_db
                    .map_or_else(|| "inf".to_string(), |p| format!("{p:.2}")),
                sc.ssim,
                sc.flip
            ));
        }
        s.push('\n');
    }
    s
}
