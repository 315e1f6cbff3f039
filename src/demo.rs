//! `btfgpu demo`: the paper's method end to end on a synthetic class, measured.
//!
//! Synthesize a class (fabric by default, `docs/method.md#the-demos-class`), leave one material out, learn the basis from the others,
//! simulate a `tac7-30` capture of the held-out one with shot noise, reconstruct it (auto
//! backend, automatic lambda), fit the scanner vendor's Ward SVBRDF to the same capture
//! (the `auto` fit, [`crate::fit::FitModel::Auto`], as the baseline; for scale the plain
//! Ward fit with normals, the one without normals and a Lambertian fit),
//! and score both against the held-out material's exact model in image space, with the
//! basis's oracle (the held-out BTF projected onto the basis) as the floor. Writes
//! `report.json`, `report.md`, `figure.png` (the exact model | BTF | Ward at three
//! view-light pairs with error images and the lambda curve, [`crate::figure::compare`]),
//! `lambda.png` ([`crate::figure::lambda_curve`]) and the intermediate files into one
//! folder.

use crate::limits::{MAX_DEMO_COMPONENTS, MAX_DEMO_MATERIALS, MAX_DEMO_SIZE};
use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use thiserror::Error;

use crate::basis::{BasisLearner, Ranks};
use crate::capture::device::Device;
use crate::capture::Capture;
use crate::compress::CompressParams;
use crate::directions::{DirectionSet, SamplingRule};
use crate::eval::{compare_images, projection, ImageMetrics, Pairs};
use crate::formats::Scalar;
use crate::reconstruct::{reconstruct_capture, Backend, Options};
use crate::solve::{AutoLambda, LambdaChoice, LambdaSetting};
use crate::synth::simulate::{simulate, Noise, Subject};
use crate::synth::{synthesize, Class, Material, MaterialSpec};

/// Settings of the demo.
#[derive(Clone, Debug)]
pub struct DemoSettings {
    /// The synthetic class.
    pub class: Class,
    /// Materials in the class (one is held out).
    pub materials: usize,
    /// Texels per side.
    pub size: usize,
    /// Components per channel of each synthesized material.
    pub components: usize,
    /// Basis rank per channel.
    pub rank: usize,
    /// Photons per unit of reflectance of the simulated capture's shot noise.
    pub photons: f64,
    /// View-light pairs scored.
    pub pairs: usize,
    /// Seed of everything.
    pub seed: u64,
    /// Where the per-texel solve runs.
    pub backend: Backend,
    /// How the capture's directions map onto the basis directions.
    pub sampling: SamplingRule,
}

impl Default for DemoSettings {
    fn default() -> Self {
        Self {
            class: Class::Fabric,
            materials: 12,
            size: 32,
            components: 16,
            rank: 128,
            photons: 2000.0,
            pairs: 4000,
            seed: 1,
            backend: Backend::Auto,
            sampling: SamplingRule::default(),
        }
    }
}

/// Errors of the demo (each stage's own, named).
#[derive(Debug, Error)]
pub enum DemoError {
    /// Bad settings.
    #[error("{0}")]
    Settings(String),
    /// A stage failed.
    #[error("{stage}")]
    Stage {
        /// The stage.
        stage: &'static str,
        /// Its error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The output folder is refused or cannot be written.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

fn stage<E: std::error::Error + Send + Sync + 'static>(
    stage: &'static str,
) -> impl FnOnce(E) -> DemoError {
    move |e| DemoError::Stage {
        stage,
        source: Box::new(e),
    }
}

/// A scored method of the report.
#[derive(Clone, Debug, Serialize)]
pub struct Scored {
    /// Relative RMSE in linear RGB.
    pub rel_rmse: f64,
    /// All the image metrics.
    pub metrics: ImageMetrics,
}

/// The chosen weights.
#[derive(Clone, Debug, Serialize)]
pub struct LambdaReport {
    /// `[LY, LC]`.
    pub chosen: [f64; 2],
    /// The cross-validation that chose them.
    pub choice: Option<LambdaChoice>,
}

/// Sizes of the run.
#[derive(Clone, Debug, Serialize)]
pub struct Sizes {
    /// The class's name.
    pub class: String,
    /// Materials (training + 1).
    pub materials: usize,
    /// Texels per side.
    pub texels: usize,
    /// Directions of the class (views = lights).
    pub directions: usize,
    /// Basis rank per channel (Y, U, V).
    pub rank: [usize; 3],
    /// Capture images.
    pub images: usize,
    /// Pairs scored.
    pub pairs: usize,
}

/// `report.json`.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    /// The held-out material.
    pub held_out: String,
    /// The BTF reconstruction.
    pub btf: Scored,
    /// The Ward SVBRDF baseline of the same capture: the `auto` fit (per texel Lambert,
    /// Ward without normal or Ward with normal, chosen on held-out images).
    pub ward: Option<Scored>,
    /// The plain Ward fit with per-texel normals.
    pub ward_normals: Option<Scored>,
    /// The Ward fit with the normal fixed to z.
    pub ward_no_normal: Option<Scored>,
    /// A Lambertian fit (diffuse only).
    pub lambert: Option<Scored>,
    /// The held-out BTF projected onto the basis: the best the basis can do.
    pub oracle: Scored,
    /// The weights.
    pub lambda: LambdaReport,
    /// What ran the solve.
    pub backend: String,
    /// Sizes.
    pub sizes: Sizes,
    /// Spearman's rank correlation, per channel (Y, U, V), between the confidence map's
    /// predicted error of every view-light row and the reconstruction's measured error there.
    pub confidence_spearman: Vec<Option<f64>>,
    /// Seconds per stage.
    pub seconds: Vec<(String, f64)>,
}

impl DemoSettings {
    /// Checks every size before anything is allocated or written: at least 3 materials,
    /// a size, components and one pair; at most the `limits::MAX_DEMO_*` bounds, and no more pairs than
    /// the UBO2014 set has.
    pub fn check(&self) -> Result<(), DemoError> {
        let set = DirectionSet::ubo2014().len();
        let all_pairs = set * set;
        let bad = |m: String| Err(DemoError::Settings(m));
        if self.materials < 3 || self.materials > MAX_DEMO_MATERIALS {
            return bad(format!(
                "--materials {}: the demo takes 3 to {} materials",
                self.materials, MAX_DEMO_MATERIALS
            ));
        }
        if self.size == 0 || self.size > MAX_DEMO_SIZE {
            return bad(format!(
                "--size {}: the demo takes 1 to {} texels per side",
                self.size, MAX_DEMO_SIZE
            ));
        }
        if self.components == 0 || self.components > MAX_DEMO_COMPONENTS || self.rank == 0 {
            return bad(format!(
                "{} components and rank {}: the demo takes 1 to {} components and a rank of at least 1",
                self.components, self.rank, MAX_DEMO_COMPONENTS
            ));
        }
        if self.pairs == 0 || self.pairs > all_pairs {
            return bad(format!(
                "--pairs {}: score 1 to {all_pairs} view-light pairs (every UBO2014 pair)",
                self.pairs
            ));
        }
        Ok(())
    }
}

/// Runs the demo into `out` (created; must not exist or be empty). `progress(stage, done,
/// total)`.
pub fn run(
    out: &Path,
    settings: &DemoSettings,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<DemoReport, DemoError> {
    settings.check()?;
    let partial = crate::output::PartialDir::create(out)?;
    let dir = partial.path().to_path_buf();
    let mut seconds = Vec::new();
    let mut t = Instant::now();
    let mut lap = |name: &str, t: &mut Instant| {
        seconds.push((name.to_string(), t.elapsed().as_secs_f64()));
        *t = Instant::now();
    };
    let set = DirectionSet::ubo2014();
    let rows = set.len() * set.len();
    let class_dir = dir.join("class");
    std::fs::create_dir_all(&class_dir).map_err(stage("synth"))?;
    let params = CompressParams {
        components: settings.components,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    // 1. The class.
    let n = settings.materials;
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    let held = n - 1;
    let mut held_btf = None;
    let mut held_spec = None;
    for i in 0..n {
        let spec = MaterialSpec::draw(
            settings.class,
            settings.size,
            settings.size,
            settings.seed + i as u64,
        );
        let m = Material::new(spec.clone());
        let btf = synthesize(&m, &set, &set, &params, &mut |d| {
            progress("synth", i * rows + d, n * rows)
        })
        .map_err(stage("synth"))?;
        let name = format!("{}-{:02}", settings.class.name(), i + 1);
        btf.write(&class_dir.join(format!("{name}.btf")))
            .map_err(stage("synth"))?;
        crate::output::write_json(&class_dir.join(format!("{name}.json")), &spec)
            .map_err(stage("synth"))?;
        if i == held {
            held_btf = Some(btf);
            held_spec = Some(spec);
        } else {
            learner.add(&name, &btf).map_err(stage("basis"))?;
        }
    }
    lap("synth", &mut t);
    // 2. The basis from the others.
    progress("basis", 0, 1);
    let (basis, _caps) = learner
        .finish(Ranks([settings.rank; 3]))
        .map_err(stage("basis"))?;
    basis
        .save(&dir.join("class.basis"))
        .map_err(stage("basis"))?;
    progress("basis", 1, 1);
    lap("basis", &mut t);
    // 3. The capture.
    let held_btf = held_btf.expect("held out");
    let truth = Material::new(held_spec.expect("held out"));
    let configs = Device::preset("tac7-30")
        .expect("built-in preset")
        .configurations();
    let cap_dir = dir.join("capture");
    simulate(
        &Subject::Material(&truth),
        &configs,
        Noise::shot(settings.photons, settings.seed).map_err(DemoError::Settings)?,
        &cap_dir,
        &mut |d| progress("capture", d, configs.len()),
    )
    .map_err(stage("capture"))?;
    let capture = Capture::open(&cap_dir).map_err(stage("capture"))?;
    lap("capture", &mut t);
    // 4. The reconstruction.
    let texels = settings.size * settings.size;
    let rec = reconstruct_capture(
        &basis,
        &capture,
        &Options {
            lambda: LambdaSetting::Auto(AutoLambda::default()),
            sampling: settings.sampling,
            backend: settings.backend,
            scalar: Scalar::F16,
            confidence: true,
            tile: None,
            kernel: None,
            ..Default::default()
        },
        &mut |d| progress("reconstruct", d, texels),
    )
    .map_err(stage("reconstruct"))?;
    rec.btf
        .write(&dir.join("reconstruction.btf"))
        .map_err(stage("reconstruct"))?;
    // 6. Scores against the exact model.
    let pairs = Pairs::Random {
        count: settings.pairs,
        seed: settings.seed,
    };
    let score = |name: &str,
                 cand: &dyn crate::eval::Appearance,
                 progress: &mut dyn FnMut(&str, usize, usize)|
     -> Result<Scored, DemoError> {
        let metrics = compare_images(&truth, cand, &set, &set, pairs, &mut |d, n| {
            progress(name, d, n)
        })
        .map_err(stage("eval"))?;
        Ok(Scored {
            rel_rmse: metrics.rel_rmse,
            metrics,
        })
    };
    lap("reconstruct", &mut t);
    // 5. The vendor's SVBRDF route on the same capture, and two simpler baselines.
    let mut fits = Vec::new();
    for (name, model) in [
        ("fit ward (auto)", crate::fit::FitModel::Auto),
        ("fit ward", crate::fit::FitModel::Ward),
        ("fit ward-no-normal", crate::fit::FitModel::WardNoNormal),
        ("fit lambert", crate::fit::FitModel::Lambert),
    ] {
        let fit = crate::fit::fit_capture(&capture, model, &mut |d, n| progress(name, d, n))
            .map_err(stage("fit-ward"))?;
        fits.push(fit);
    }
    fits[0].save(&dir.join("ward")).map_err(stage("fit-ward"))?;
    lap("fit-ward", &mut t);
    let btf = score("eval btf", &rec.btf, progress)?;
    let ward = score("eval ward (auto)", &fits[0], progress)?;
    let ward_normals = score("eval ward", &fits[1], progress)?;
    let ward_no_normal = score("eval ward-no-normal", &fits[2], progress)?;
    let lambert = score("eval lambert", &fits[3], progress)?;
    let oracle_btf = projection(&basis, &held_btf).map_err(stage("eval"))?;
    // The confidence map against the measured error of every row (against the held-out
    // BTF, in the color model's encoded units).
    let conf = rec.report.confidence.clone().expect("asked for");
    let measured = crate::eval::row_errors(&rec.btf, &held_btf).map_err(stage("eval"))?;
    let spearman: Vec<Option<f64>> = conf
        .channels
        .iter()
        .zip(&measured)
        .map(|(c, m)| {
            let predicted = if c.sd.is_empty() {
                &c.prior_fraction
            } else {
                &c.sd
            };
            crate::solve::confidence::spearman(predicted, m)
        })
        .collect();
    crate::output::write_json(&dir.join("confidence.json"), &conf).map_err(stage("report"))?;
    let oracle = score("eval oracle", &oracle_btf, progress)?;
    lap("eval", &mut t);
    // 7. The figure (reference | BTF | Ward, errors, lambda curve) and the lambda plot.
    let held_name = format!("{}-{:02}", settings.class.name(), held + 1);
    let curves: Vec<(&str, &LambdaChoice)> = rec
        .report
        .lambda_choice
        .iter()
        .map(|c| ("BTF reconstruction", c))
        .collect();
    crate::figure::compare(
        &truth,
        &[
            ("BTF reconstruction", &rec.btf),
            ("Ward SVBRDF fit", &fits[0]),
        ],
        &crate::figure::CompareOptions {
            overall: pairs,
            reference_name: format!("{held_name} (exact model)"),
            ..crate::figure::CompareOptions::default()
        },
        &curves,
        &dir.join("figure.png"),
        &mut |d, n| progress("figure", d, n),
    )
    .map_err(stage("figure"))?;
    if let Some(choice) = &rec.report.lambda_choice {
        crate::figure::lambda_curve(choice, &dir.join("lambda.png")).map_err(stage("figure"))?;
    }
    lap("figure", &mut t);
    let report = DemoReport {
        held_out: held_name,
        btf,
        ward: Some(ward),
        ward_normals: Some(ward_normals),
        ward_no_normal: Some(ward_no_normal),
        lambert: Some(lambert),
        oracle,
        lambda: LambdaReport {
            chosen: [rec.report.lambda.luminance, rec.report.lambda.color],
            choice: rec.report.lambda_choice.clone(),
        },
        backend: rec.report.backend.clone(),
        sizes: Sizes {
            class: settings.class.name().to_string(),
            materials: n,
            texels: settings.size,
            directions: set.len(),
            rank: [0, 1, 2].map(|c| basis.channels[c].rank()),
            images: capture.len(),
            pairs: settings.pairs.min(rows),
        },
        confidence_spearman: spearman,
        seconds,
    };
    crate::output::write_json(&dir.join("report.json"), &report).map_err(stage("report"))?;
    std::fs::write(dir.join("report.md"), markdown(&report)).map_err(stage("report"))?;
    partial.commit()?;
    Ok(report)
}

/// The report as Markdown.
pub fn markdown(r: &DemoReport) -> String {
    let mut s = String::new();
    s.push_str("# btfgpu demo\n\n");
    s.push_str(&format!(
        "Held-out material {} of a synthetic {} class ({} materials, {} x {} texels, {} x {} directions), captured by a simulated `tac7-30` ({} images, shot noise), reconstructed with a basis of rank {:?} learned from the other {}; scored against the material's exact model at {} seeded view-light pairs (linear RGB).\n\n",
        r.held_out,
        r.sizes.class,
        r.sizes.materials,
        r.sizes.texels,
        r.sizes.texels,
        r.sizes.directions,
        r.sizes.directions,
        r.sizes.images,
        r.sizes.rank,
        r.sizes.materials - 1,
        r.sizes.pairs
    ));
    s.push_str("| method | relative RMSE | PSNR (dB) | SSIM | FLIP |\n|---|---|---|---|---|\n");
    let row = |name: &str, m: &ImageMetrics| {
        format!(
            "| {name} | {:.4} | {} | {:.4} | {} |\n",
            m.rel_rmse,
            m.psnr_db
                .map_or_else(|| "inf".to_string(), |p| format!("{p:.2}")),
            m.ssim,
            m.flip
                .map_or_else(|| "-".to_string(), |x| format!("{x:.4}"))
        )
    };
    s.push_str(&row("BTF reconstruction", &r.btf.metrics));
    if let Some(w) = &r.ward {
        s.push_str(&row(
            "Ward SVBRDF baseline (auto: Lambert, Ward or Ward with normal per texel, held-out choice)",
            &w.metrics,
        ));
    }
    if let Some(w) = &r.ward_normals {
        s.push_str(&row("Ward fit with normals", &w.metrics));
    }
    if let Some(w) = &r.ward_no_normal {
        s.push_str(&row("Ward fit without normals", &w.metrics));
    }
    if let Some(w) = &r.lambert {
        s.push_str(&row("Lambertian fit", &w.metrics));
    }
    s.push_str(&row(
        "oracle (projection onto the basis)",
        &r.oracle.metrics,
    ));
    s.push_str(&format!(
        "\nLambda (automatic): luminance {:.4e}, color {:.4e}. Backend: {}.\n\n",
        r.lambda.chosen[0], r.lambda.chosen[1], r.backend
    ));
    s.push_str(
        "![The held-out material's exact model, the BTF reconstruction and the Ward fit at three view-light pairs, with false-color luminance errors and the lambda curve](figure.png)\n\n",
    );
    if r.lambda.choice.is_some() {
        s.push_str("The automatic lambda's cross-validation curve: [lambda.png](lambda.png).\n\n");
    }
    let rho: Vec<String> = r
        .confidence_spearman
        .iter()
        .map(|x| x.map_or_else(|| "-".into(), |v| format!("{v:.3}")))
        .collect();
    s.push_str(&format!(
        "Confidence map (`confidence.json`): Spearman's rho between the predicted and the measured error per view-light row: Y {}, U {}, V {}.\n\n",
        rho[0], rho[1], rho[2]
    ));
    s.push_str("| stage | seconds |\n|---|---|\n");
    for (k, v) in &r.seconds {
        s.push_str(&format!("| {k} | {v:.1} |\n"));
    }
    s
}
