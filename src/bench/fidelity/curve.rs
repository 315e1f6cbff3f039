//! The prior-size curve (`bench fidelity --curve`): the training materials cut to fewer
//! texels and components, and the errors against the prior's size.

use super::*;

/// One point of the prior curve ([`prior_curve`]): the default reconstruction and the
/// oracle with a basis learned from training materials cut to `side` x `side` texels and
/// `components` components per channel, means over the held-out materials.
#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    /// The class.
    pub class: Class,
    /// Training texels per material (`side * side`).
    pub texels: usize,
    /// Training texels per side.
    pub side: usize,
    /// Components per channel of each training material.
    pub components: usize,
    /// Basis rank per channel.
    pub rank: usize,
    /// The reconstruction's mean relative RMSE.
    pub rel_rmse: f64,
    /// Its mean PSNR, dB.
    pub psnr_db: f64,
    /// Its mean SSIM.
    pub ssim: f64,
    /// Its mean FLIP.
    pub flip: f64,
    /// The oracle's mean relative RMSE (the held-out material projected on the basis).
    pub oracle_rel_rmse: f64,
}

/// A training material cut to its top-left `side` x `side` texels and its first
/// `components` components per channel (the synthesized BTFs keep them in singular-value
/// order).
pub fn cut(btf: &FactorizedBtf, side: usize, components: usize) -> FactorizedBtf {
    let side = side.min(btf.width).min(btf.height);
    let mut out = btf.clone();
    out.width = side;
    out.height = side;
    for ch in &mut out.channels {
        let c = ch.components;
        let k = components.min(c).max(1);
        let rows = ch.u.len() / c.max(1);
        ch.u = (0..rows)
            .flat_map(|r| ch.u[r * c..r * c + k].to_vec())
            .collect();
        ch.sxv = (0..side * side)
            .flat_map(|t| {
                let src = (t / side) * btf.width + t % side;
                ch.sxv[src * c..src * c + k].to_vec()
            })
            .collect();
        ch.sigma.truncate(k);
        ch.components = k;
    }
    out
}

/// How the held-out errors move with the prior's size: for every side in `sides` and
/// component count in `components` (each at most the class's), the basis is learned from
/// the training materials cut to that size ([`cut`]), with rank
/// `min(config.rank, training materials x components)`, and the held-out materials
/// captured once with `tac7-30` are reconstructed with every default and scored, as is the
/// oracle. `progress(stage, done, total)`.
pub fn prior_curve(
    config: &FidelityConfig,
    sides: &[usize],
    components: &[usize],
    work: &Path,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Vec<CurvePoint>, FidelityError> {
    config.check().map_err(FidelityError::Config)?;
    if let Some(bad) = sides
        .iter()
        .chain(components)
        .find(|&&x| x == 0)
        .or_else(|| sides.iter().find(|&&s| s > config.size))
        .or_else(|| components.iter().find(|&&k| k > config.components))
    {
        return Err(FidelityError::Config(format!(
            "curve size {bad}: sides must be in 1..={} and components in 1..={}",
            config.size, config.components
        )));
    }
    let (set, pairs, scratch) = setup(config, work, "fidelity-curve-scratch")?;
    let preset = "tac7-30";
    let mut out = Vec::new();
    for &class in &config.classes {
        let c = class_of(config, class, work, progress)?;
        let n = config.materials;
        let held: Vec<usize> = (n - config.held_out..n).collect();
        // Each held-out material's capture and reference images, made once.
        let mut cases = Vec::new();
        for &h in &held {
            let dir = scratch.path().join(format!("{}-{preset}", c.names[h]));
            let seed = config.seed + 100 * h as u64;
            let capture = capture_of(config, &c.materials[h], preset, seed, &dir, "capture")?;
            let rendered =
                Rendered::new(&c.materials[h], &set, &set, pairs).map_err(stage("eval"))?;
            cases.push((h, capture, rendered));
        }
        let total = sides.len() * components.len();
        for (si, &side) in sides.iter().enumerate() {
            for (ki, &k) in components.iter().enumerate() {
                progress(
                    &format!("{} curve", class.name()),
                    si * components.len() + ki,
                    total,
                );
                let rank = config.rank.min((n - 1) * k);
                let mut sums = [0.0f64; 5];
                for (h, capture, rendered) in &cases {
                    let mut learner = BasisLearner::new(faer::Par::rayon(0));
                    for i in (0..n).filter(|i| i != h) {
                        learner
                            .add(&c.names[i], &cut(&c.btfs[i], side, k))
                            .map_err(stage("basis"))?;
                    }
                    let (basis, _) = learner.finish(Ranks([rank; 3])).map_err(stage("basis"))?;
                    let options = Options {
                        backend: config.backend,
                        ..Options::default()
                    };
                    let r = reconstruct_capture(&basis, capture, &options, &mut |_| {})
                        .map_err(stage("reconstruct"))?;
                    let m = compare_images(rendered, &r.btf, &set, &set, pairs, &mut |_, _| {})
                        .map_err(stage("eval"))?;
                    let oracle = projection(&basis, &c.btfs[*h]).map_err(stage("oracle"))?;
                    let o = compare_images(rendered, &oracle, &set, &set, pairs, &mut |_, _| {})
                        .map_err(stage("eval"))?;
                    for (acc, v) in sums.iter_mut().zip([
                        m.rel_rmse,
                        m.psnr_db.unwrap_or(f64::NAN),
                        m.ssim,
                        m.flip.unwrap_or(f64::NAN),
                        o.rel_rmse,
                    ]) {
                        *acc += v;
                    }
                }
                let mean = |i: usize| sums[i] / cases.len() as f64;
                out.push(CurvePoint {
                    class,
                    texels: side * side,
                    side,
                    components: k,
                    rank,
                    rel_rmse: mean(0),
                    psnr_db: mean(1),
                    ssim: mean(2),
                    flip: mean(3),
                    oracle_rel_rmse: mean(4),
                });
            }
        }
    }
    drop(scratch);
    Ok(out)
}

/// The prior curve as Markdown.
pub fn curve_markdown(points: &[CurvePoint]) -> String {
    let mut s = String::from(
        "| class | training texels per material | components | basis rank | rel. RMSE | PSNR (dB) | SSIM | FLIP | oracle rel. RMSE |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for p in points {
        s.push_str(&format!(
            "| {} | {} ({} x {}) | {} | {} | {:.4} | {:.2} | {:.4} | {:.4} | {:.4} |\n",
            p.class.name(),
            p.texels,
            p.side,
            p.side,
            p.components,
            p.rank,
            p.rel_rmse,
            p.psnr_db,
            p.ssim,
            p.flip,
            p.oracle_rel_rmse
        ));
    }
    s
}
