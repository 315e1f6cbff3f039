//! The `btfgpu` command line: parsed arguments -> checked settings -> one library call per
//! command. Errors are `anyhow` here only, printed by `main` as `btfgpu: <chain>`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use crate::capture::{self, Capture, DenseLayout};
use crate::compress::CompressParams;
use crate::directions::Direction;
use crate::example::ExampleMaterial;
use crate::formats::dfmf::{self, FactorizedBtf, Scalar};
use crate::formats::image::{self as img, ExrPrecision, Image};
use crate::render;

/// Sparse SVBRDF-scanner measurements to full BTFs.
#[derive(Debug, Parser)]
#[command(name = "btfgpu", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print what a .btf file, a basis or a capture folder holds.
    Info(InfoArgs),
    /// Decode one image of a .btf (nearest stored view and light) or of a capture folder.
    Render(RenderArgs),
    /// Compress a dense capture folder into a DFMF .btf (color model 11, truncated SVD).
    Compress(CompressArgs),
    /// Learn a class basis from DFMF .btf files (per-material SVD, eigenspace merging).
    Basis(BasisArgs),
    /// Reconstruct a full BTF from a sparse capture and a class basis (Tikhonov, per texel).
    Reconstruct(ReconstructArgs),
    /// Synthesize a class of measured-like materials (height field, parallax, shadows,
    /// inter-reflection), each as a DFMF .btf and its parameters as JSON.
    Synth(SynthArgs),
    /// Simulate a scanner: write the capture a device would deliver of a material.
    Capture(CaptureArgs),
    /// Compare a BTF with a reference: relative errors per channel of color model 11, with
    /// the basis's best (projection) and the class mean as reference points.
    Eval(EvalArgs),
    /// Benchmarks (the same as `cargo bench`).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Run the pipeline on the built-in example material: compress it, write the .btf and
    /// a PNG grid of decoded images.
    Example(ExampleArgs),
}

/// Where the per-texel solve runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// A hardware GPU if present, else the CPU.
    Auto,
    /// The WGSL kernels on any adapter (lavapipe included).
    Gpu,
    /// The faer CPU reference.
    Cpu,
}

/// A material class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ClassArg {
    /// Cellular grain with creases.
    Leather,
    /// A plain weave of yarns.
    Fabric,
}

#[derive(Debug, Args)]
pub struct SynthArgs {
    /// The class.
    #[arg(long, value_enum)]
    pub class: ClassArg,
    /// Number of materials.
    #[arg(long, default_value_t = 1)]
    pub count: usize,
    /// Texels "WxH".
    #[arg(long, default_value = "256x256", value_parser = parse_size)]
    pub size: (usize, usize),
    /// Direction set: ubo2014, ubo2003, or a JSON file of [theta_deg, phi_deg] pairs.
    #[arg(long, default_value = "ubo2014")]
    pub directions: String,
    /// Components per channel of the stored SVD.
    #[arg(long, default_value_t = 32)]
    pub components: usize,
    /// Also write a PNG grid of the materials (rows) under a few lights (columns), rendered
    /// exactly from their parameters.
    #[arg(long)]
    pub grid: Option<PathBuf>,
    /// Seed of the first material (material i uses seed + i).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Scalar type of the stored factors.
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    pub precision: Precision,
}

fn parse_size(s: &str) -> std::result::Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, got {s:?}"))?;
    let p = |x: &str| match x.trim().parse::<usize>() {
        Ok(v) if v > 0 && v <= 1 << 14 => Ok(v),
        _ => Err(format!("size {x:?} is not an integer in 1..=16384")),
    };
    Ok((p(w)?, p(h)?))
}

/// Noise of simulated photographs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NoiseArg {
    /// Exact values.
    None,
    /// Poisson shot noise at the given exposure.
    Shot,
}

#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// The material: a JSON written by `btfgpu synth` (rendered exactly), or a .btf (each
    /// configuration's nearest stored view and light).
    #[arg(long)]
    pub material: PathBuf,
    /// Device: tac7-45, tac7-30, a device JSON file, or dense:SET for every pair of a
    /// direction set (ubo2014, ubo2003 or a file).
    #[arg(long)]
    pub device: String,
    /// Output capture folder (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Photon noise.
    #[arg(long, value_enum, default_value_t = NoiseArg::None)]
    pub noise: NoiseArg,
    /// Photon counts per unit of reflectance, for --noise shot.
    #[arg(long, default_value_t = 2000.0)]
    pub exposure: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The ground truth .btf.
    #[arg(long)]
    pub reference: PathBuf,
    /// The .btf to score.
    pub test: PathBuf,
    /// A basis: also report the error of the reference's projection onto it.
    #[arg(long)]
    pub basis: Option<PathBuf>,
    /// Training materials: also report the error of predicting their mean aBRDF.
    #[arg(long, num_args = 1..)]
    pub training: Vec<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Reconstruction at the paper's scale end to end, and the WGSL multiply against
    /// faer's f32 GEMM on the same shapes.
    Reconstruct {
        /// Texels per side.
        #[arg(long, default_value_t = 256)]
        size: usize,
        /// Basis rank per channel.
        #[arg(long, default_value_t = 512)]
        rank: usize,
        /// Device preset or file.
        #[arg(long, default_value = "tac7-30")]
        device: String,
        /// Folder for the generated data (reused).
        #[arg(long, default_value = "btfgpu-bench")]
        work: PathBuf,
        /// Texels of the multiply comparison (0: the reconstruction's own chunk on the
        /// adapter).
        #[arg(long, default_value_t = 0)]
        gemm_texels: usize,
    },
}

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
    /// Tikhonov weights "LY,LC" (R = lambda I): luminance, then both color channels. The
    /// default is the paper's choice for UBO2014-scale data; the useful range depends on
    /// the data's scale.
    #[arg(long, value_parser = parse_lambda, default_value = "5000,100", allow_hyphen_values = true)]
    pub lambda: crate::solve::Lambda,
    /// Where the per-texel work runs.
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Scalar type of the stored factors.
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    pub precision: Precision,
    /// Print time and peak memory at the end.
    #[arg(long, short = 'v')]
    pub verbose: bool,
}

fn parse_lambda(s: &str) -> std::result::Result<crate::solve::Lambda, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let num = |x: &str| -> std::result::Result<f64, String> {
        let v: f64 = x
            .parse()
            .map_err(|_| format!("lambda {x:?} is not a number"))?;
        if !v.is_finite() || v < 0.0 {
            return Err(format!("lambda must be finite and >= 0, got {x}"));
        }
        Ok(v)
    };
    match parts[..] {
        [l] => {
            let l = num(l)?;
            Ok(crate::solve::Lambda {
                luminance: l,
                color: l,
            })
        }
        [ly, lc] => Ok(crate::solve::Lambda {
            luminance: num(ly)?,
            color: num(lc)?,
        }),
        _ => Err(format!("expected LY,LC, got {s:?}")),
    }
}

#[derive(Debug, Args)]
pub struct BasisArgs {
    /// Output basis file (safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// The class's materials: DFMF .btf files in color model 11, one direction set.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Rank per channel: K for all three, or KY,KC for luminance and the two color channels.
    #[arg(long, value_parser = parse_ranks, default_value = "512")]
    pub rank: crate::basis::Ranks,
    /// Leave out the material with this file stem (leave-one-out studies).
    #[arg(long)]
    pub exclude: Vec<String>,
    /// Print time and peak memory at the end.
    #[arg(long, short = 'v')]
    pub verbose: bool,
}

fn parse_ranks(s: &str) -> std::result::Result<crate::basis::Ranks, String> {
    let parse = |x: &str| -> std::result::Result<usize, String> {
        match x.trim().parse::<usize>() {
            Ok(0) | Err(_) => Err(format!("rank {x:?} is not a positive integer")),
            Ok(k) => Ok(k),
        }
    };
    let parts: Vec<&str> = s.split(',').collect();
    match parts[..] {
        [k] => Ok(crate::basis::Ranks([parse(k)?; 3])),
        [ky, kc] => {
            let kc = parse(kc)?;
            Ok(crate::basis::Ranks([parse(ky)?, kc, kc]))
        }
        _ => Err(format!("expected K or KY,KC, got {s:?}")),
    }
}

#[derive(Debug, Args)]
pub struct InfoArgs {
    /// A .btf file, a .basis file, or a capture folder.
    pub file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A .btf file or a capture folder.
    pub input: PathBuf,
    /// View direction "THETA,PHI" in degrees (for a .btf).
    #[arg(long, value_parser = parse_angles, allow_hyphen_values = true)]
    pub view: Option<Direction>,
    /// Light direction "THETA,PHI" in degrees (for a .btf).
    #[arg(long, value_parser = parse_angles, allow_hyphen_values = true)]
    pub light: Option<Direction>,
    /// Image index (for a capture folder).
    #[arg(long)]
    pub image: Option<usize>,
    /// Output image: .exr (linear RGB, float) or .png (tone-mapped sRGB).
    #[arg(long)]
    pub out: PathBuf,
    /// Multiplier applied before tone mapping (PNG only).
    #[arg(long, default_value_t = 1.0)]
    pub exposure: f32,
}

/// Scalar precision of written factors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Precision {
    /// IEEE half.
    F16,
    /// f32.
    F32,
}

impl From<Precision> for Scalar {
    fn from(p: Precision) -> Self {
        match p {
            Precision::F16 => Scalar::F16,
            Precision::F32 => Scalar::F32,
        }
    }
}

#[derive(Debug, Args)]
pub struct CompressArgs {
    /// The dense capture folder (every view-light pair present).
    pub capture: PathBuf,
    /// Components kept per channel.
    #[arg(long, short = 'c')]
    pub components: usize,
    /// Output .btf file.
    #[arg(long)]
    pub out: PathBuf,
    /// Scalar type of the stored factors.
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    pub precision: Precision,
    /// Extra working rank while streaming (accuracy when the data's rank is higher).
    #[arg(long, default_value_t = 16)]
    pub oversample: usize,
    /// Images folded into the factorization per step (0: automatic, from the rank).
    #[arg(long, default_value_t = 0)]
    pub block_rows: usize,
    /// Mark the data as multiplied by the light's cosine (the header's cosine flag).
    #[arg(long)]
    pub cosine_flag: bool,
    /// Print time and peak memory at the end.
    #[arg(long, short = 'v')]
    pub verbose: bool,
}

#[derive(Debug, Args)]
pub struct ExampleArgs {
    /// Output folder (created): example.btf and example.png.
    #[arg(long, default_value = "btfgpu-example")]
    pub out: PathBuf,
    /// Texels per side.
    #[arg(long, default_value_t = 64)]
    pub size: usize,
    /// Components per channel.
    #[arg(long, default_value_t = 24)]
    pub components: usize,
}

fn parse_angles(s: &str) -> std::result::Result<Direction, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [t, p] = parts[..] else {
        return Err(format!("expected THETA,PHI in degrees, got {s:?}"));
    };
    let t: f64 = t
        .parse()
        .map_err(|_| format!("theta {t:?} is not a number"))?;
    let p: f64 = p
        .parse()
        .map_err(|_| format!("phi {p:?} is not a number"))?;
    if !(0.0..=90.0).contains(&t) || !p.is_finite() {
        return Err(format!(
            "direction ({t}, {p}) is not in the upper hemisphere (theta 0..=90)"
        ));
    }
    Ok(Direction::from_degrees(t, p))
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info(a) => info(&a),
        Command::Render(a) => render_cmd(&a),
        Command::Compress(a) => compress_cmd(&a),
        Command::Basis(a) => basis_cmd(&a),
        Command::Reconstruct(a) => reconstruct_cmd(&a),
        Command::Synth(a) => synth_cmd(&a),
        Command::Eval(a) => eval_cmd(&a),
        Command::Capture(a) => capture_cmd(&a),
        Command::Bench(BenchCommand::Reconstruct {
            size,
            rank,
            device,
            work,
            gemm_texels,
        }) => crate::bench::run_reconstruct(&crate::bench::ReconstructBench {
            size,
            rank,
            device,
            work,
            tiles: crate::gpu::matmul::BENCH_TILES.to_vec(),
            gemm_texels,
        })
        .map_err(|e| anyhow::anyhow!("{e}")),
        Command::Example(a) => example_cmd(&a),
    }
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:40}}] {{pos}}/{{len}} {{per_sec}} eta {{eta}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb
}

/// Prints elapsed time and peak memory (`--verbose`).
fn report_resources(start: std::time::Instant) {
    let peak = crate::peak_memory_bytes()
        .map(|b| format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64))
        .unwrap_or_else(|| "unknown".into());
    eprintln!(
        "time {:.2} s, peak memory {peak}",
        start.elapsed().as_secs_f64()
    );
}

fn is_dfmf(path: &Path) -> Result<bool> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    let mut head = [0u8; 5];
    let n = f
        .read(&mut head)
        .with_context(|| format!("{}", path.display()))?;
    Ok(head[..n] == b"!DFMF"[..n] && n == 5 || path.extension().is_some_and(|e| e == "btf"))
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn basis_info(a: &InfoArgs) -> Result<()> {
    let basis = crate::basis::Basis::load(&a.file)?;
    let ranks: Vec<usize> = basis.channels.iter().map(|c| c.rank()).collect();
    if a.json {
        let channels: Vec<serde_json::Value> = crate::basis::CHANNEL_NAMES
            .iter()
            .zip(&basis.channels)
            .map(|(n, c)| {
                serde_json::json!({"name": n, "rank": c.rank(),
                    "sigma_first": c.sigma.first(), "sigma_last": c.sigma.last()})
            })
            .collect();
        let obj = serde_json::json!({
            "file": a.file.display().to_string(),
            "format": crate::basis::BASIS_FORMAT,
            "views": basis.views.len(),
            "lights": basis.lights.len(),
            "rows": basis.rows(),
            "color_model": 11,
            "materials": basis.materials,
            "channels": channels,
        });
        println!("{}", serde_json::to_string_pretty(&obj)?);
        return Ok(());
    }
    println!("file            {}", a.file.display());
    println!(
        "format          {} version {}",
        crate::basis::BASIS_FORMAT,
        crate::basis::BASIS_VERSION
    );
    println!(
        "directions      {} views x {} lights = {} rows",
        basis.views.len(),
        basis.lights.len(),
        basis.rows()
    );
    println!("color model     11 (log Y, U/Y, V/Y)");
    println!("materials       {}", basis.materials.join(", "));
    for ((n, c), k) in crate::basis::CHANNEL_NAMES
        .iter()
        .zip(&basis.channels)
        .zip(ranks)
    {
        let first = c.sigma.first().copied().unwrap_or(0.0);
        let last = c.sigma.last().copied().unwrap_or(0.0);
        println!("channel {n:<7} rank {k}, singular values {first:.4e} .. {last:.4e}");
    }
    Ok(())
}

fn basis_cmd(a: &BasisArgs) -> Result<()> {
    let start = std::time::Instant::now();
    let stems: Vec<String> = a.files.iter().map(|f| stem(f)).collect();
    for ex in &a.exclude {
        if !stems.contains(ex) {
            bail!(
                "--exclude {ex}: no input file has that stem (inputs: {})",
                stems.join(", ")
            );
        }
    }
    let files: Vec<(&PathBuf, &String)> = a
        .files
        .iter()
        .zip(&stems)
        .filter(|(_, s)| !a.exclude.contains(s))
        .collect();
    if files.is_empty() {
        bail!("no materials left after --exclude");
    }
    let mut learner = crate::basis::BasisLearner::new(faer::Par::rayon(0));
    let pb = bar(files.len() as u64, "basis");
    for (path, name) in &files {
        pb.set_message(name.to_string());
        let btf = FactorizedBtf::read(path)?;
        learner
            .add(name, &btf)
            .with_context(|| format!("adding {}", path.display()))?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    let (basis, caps) = learner.finish(a.rank)?;
    for c in &caps {
        eprintln!(
            "warning: channel {}: rank {} requested, the data support {}; the basis has rank {}",
            c.channel, c.requested, c.available, c.available
        );
    }
    basis.save(&a.out)?;
    let ranks: Vec<String> = basis
        .channels
        .iter()
        .map(|c| c.rank().to_string())
        .collect();
    eprintln!(
        "wrote {}: {} materials, {} rows, ranks Y,U,V = {}",
        a.out.display(),
        basis.materials.len(),
        basis.rows(),
        ranks.join(",")
    );
    if a.verbose {
        report_resources(start);
    }
    Ok(())
}

fn eval_cmd(a: &EvalArgs) -> Result<()> {
    let reference = FactorizedBtf::read(&a.reference)?;
    let test = FactorizedBtf::read(&a.test)?;
    let errs = crate::eval::channel_errors(&test, &reference).with_context(|| {
        format!(
            "comparing {} with {}",
            a.test.display(),
            a.reference.display()
        )
    })?;
    let norms: Vec<f64> = errs.iter().map(|e| e.1.max(1e-300)).collect();
    let rel = |v: &[f64]| -> Vec<f64> { v.iter().zip(&norms).map(|(e, n)| e / n).collect() };
    let test_rel = rel(&errs.iter().map(|e| e.0).collect::<Vec<_>>());
    let proj = match &a.basis {
        Some(b) => Some(rel(&crate::eval::projection_errors(
            &crate::basis::Basis::load(b)?,
            &reference,
        )?)),
        None => None,
    };
    let mean = if a.training.is_empty() {
        None
    } else {
        let training = a
            .training
            .iter()
            .map(|p| FactorizedBtf::read(p))
            .collect::<Result<Vec<_>, _>>()?;
        Some(rel(&crate::eval::class_mean_errors(&training, &reference)?))
    };
    if a.json {
        let obj = serde_json::json!({"test": test_rel, "projection": proj, "class_mean": mean,
            "channels": ["Y", "U", "V"]});
        println!("{}", serde_json::to_string(&obj)?);
        return Ok(());
    }
    println!(
        "relative Frobenius error per channel (Y, U, V) against {}",
        a.reference.display()
    );
    let show = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("  {:<24} {}", a.test.display(), show(&test_rel));
    if let Some(p) = &proj {
        println!("  {:<24} {}", "projection onto basis", show(p));
    }
    if let Some(m) = &mean {
        println!("  {:<24} {}", "class mean", show(m));
    }
    Ok(())
}

fn synth_cmd(a: &SynthArgs) -> Result<()> {
    use crate::synth::{synthesize, Class, Material, MaterialSpec};
    if a.count == 0 || a.components == 0 {
        bail!("--count and --components must be at least 1");
    }
    let set = crate::directions::DirectionSet::by_name_or_file(&a.directions)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let class = match a.class {
        ClassArg::Leather => Class::Leather,
        ClassArg::Fabric => Class::Fabric,
    };
    let rows = set.len() * set.len();
    let pb = bar((rows * a.count) as u64, "synth");
    let start = std::time::Instant::now();
    let mut tiles = Vec::new();
    for i in 0..a.count {
        let name = format!("{}-{:02}", class.name(), i + 1);
        pb.set_message(name.clone());
        let spec = MaterialSpec::draw(class, a.size.0, a.size.1, a.seed + i as u64);
        let material = Material::new(spec.clone());
        let params = CompressParams {
            components: a.components,
            scalar: a.precision.into(),
            ..CompressParams::default()
        };
        let btf = synthesize(&material, &set, &set, &params, &mut |d| {
            pb.set_position((i * rows + d) as u64)
        })?;
        if a.grid.is_some() {
            let vs = material.view_samples(glam::DVec3::Z);
            for (zenith, azimuth) in [(0.0, 0.0), (60.0, 0.0), (60.0, 120.0), (75.0, 240.0)] {
                let mut rgb = vec![[0.0; 3]; material.width() * material.height()];
                material.shade(
                    &vs,
                    Direction::from_degrees(zenith, azimuth).to_vec(),
                    &mut rgb,
                );
                tiles.push(Image {
                    width: material.width(),
                    height: material.height(),
                    channels: 3,
                    data: rgb.iter().flat_map(|c| c.map(|x| x as f32)).collect(),
                });
            }
        }
        btf.write(&a.out.join(format!("{name}.btf")))?;
        let json = a.out.join(format!("{name}.json"));
        let text = serde_json::to_string_pretty(&spec)?;
        crate::formats::write_atomically(&json, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
        })
        .with_context(|| format!("writing {}", json.display()))?;
    }
    pb.finish_and_clear();
    if let Some(g) = &a.grid {
        img::write_png(g, &render::grid(&tiles, 4, 2), 3.0)?;
        eprintln!("wrote {}", g.display());
    }
    eprintln!(
        "wrote {} {} materials ({} x {} texels, {} x {} directions, {} components) to {} in {:.1} s",
        a.count,
        class.name(),
        a.size.0,
        a.size.1,
        set.len(),
        set.len(),
        a.components,
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn capture_cmd(a: &CaptureArgs) -> Result<()> {
    use crate::capture::simulate::{dense_configurations, simulate, Noise, Subject};
    let configs = match a.device.strip_prefix("dense:") {
        Some(set) => dense_configurations(&crate::directions::DirectionSet::by_name_or_file(set)?),
        None => crate::capture::device::Device::by_name_or_file(&a.device)?.configurations(),
    };
    let noise = match a.noise {
        NoiseArg::None => Noise::None,
        NoiseArg::Shot => {
            if !(a.exposure.is_finite() && a.exposure > 0.0) {
                bail!("--exposure must be a positive number, got {}", a.exposure);
            }
            Noise::Shot {
                exposure: a.exposure,
                seed: a.seed,
            }
        }
    };
    let pb = bar(configs.len() as u64, "capture");
    let mut progress = |d: usize| pb.set_position(d as u64);
    let is_btf = is_dfmf(&a.material)?;
    let out = if is_btf {
        let btf = FactorizedBtf::read(&a.material)?;
        simulate(&Subject::Btf(&btf), &configs, noise, &a.out, &mut progress)?
    } else {
        let text = std::fs::read_to_string(&a.material)
            .with_context(|| format!("reading {}", a.material.display()))?;
        let spec: crate::synth::MaterialSpec = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a btfgpu material JSON", a.material.display()))?;
        if let Err(e) = spec.validate() {
            bail!("{}: {e}", a.material.display());
        }
        let m = crate::synth::Material::new(spec);
        simulate(
            &Subject::Material(&m),
            &configs,
            noise,
            &a.out,
            &mut progress,
        )?
    };
    pb.finish_and_clear();
    let mono = configs
        .iter()
        .filter(|c| c.kind == crate::capture::Kind::Mono)
        .count();
    eprintln!(
        "wrote {}: {} images ({} mono, {} rgb)",
        out.display(),
        configs.len(),
        mono,
        configs.len() - mono
    );
    Ok(())
}

fn reconstruct_cmd(a: &ReconstructArgs) -> Result<()> {
    use crate::solve::{reconstruct_capture_to_file, Backend};
    let start = std::time::Instant::now();
    let basis = crate::basis::Basis::load(&a.basis)?;
    let cap = Capture::open(&a.capture)?;
    let backend = match a.backend {
        BackendArg::Auto => Backend::Auto,
        BackendArg::Gpu => Backend::Gpu,
        BackendArg::Cpu => Backend::Cpu,
    };
    let texels = cap.manifest.width * cap.manifest.height;
    let pb = bar(texels as u64, "reconstruct");
    let rec = reconstruct_capture_to_file(
        &basis,
        &cap,
        a.lambda,
        backend,
        a.precision.into(),
        &a.out,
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
    let s = &rec.sampling;
    eprintln!(
        "{}: {} images ({} Y samples, {} color samples), mapped to the basis directions within {:.2} degrees; backend: {}",
        a.capture.display(),
        cap.len(),
        s.len(0),
        s.len(1),
        s.max_distance_deg,
        rec.backend
    );
    let f = &rec.flagged;
    if f.iter().any(|c| c.partial + c.empty > 0) {
        eprintln!(
            "warning: texels with missing samples, solved on their own: Y {}, color {}; with no valid sample (zero coefficients): Y {}, color {}",
            f[0].partial, f[1].partial, f[0].empty, f[1].empty
        );
    }
    eprintln!(
        "wrote {} in {:.2} s",
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    if a.verbose {
        report_resources(start);
    }
    Ok(())
}

fn capture_info(a: &InfoArgs) -> Result<()> {
    let cap = Capture::open(&a.file)?;
    let m = &cap.manifest;
    let mono = m
        .images
        .iter()
        .filter(|e| e.kind == crate::capture::Kind::Mono)
        .count();
    let masked = m.images.iter().filter(|e| e.mask.is_some()).count();
    let range = |f: &dyn Fn(&crate::capture::Entry) -> f64| {
        let v: Vec<f64> = m.images.iter().map(f).collect();
        (
            v.iter().copied().fold(f64::INFINITY, f64::min),
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    };
    let (vt0, vt1) = range(&|e| e.view.theta);
    let (lt0, lt1) = range(&|e| e.light.theta);
    let dense = DenseLayout::of(&cap).ok();
    if a.json {
        let obj = serde_json::json!({
            "folder": a.file.display().to_string(),
            "format": m.format, "version": m.version,
            "width": m.width, "height": m.height,
            "images": m.images.len(), "mono": mono, "rgb": m.images.len() - mono,
            "masked": masked,
            "view_theta": [vt0, vt1], "light_theta": [lt0, lt1],
            "dense": dense.as_ref().map(|d| serde_json::json!({"views": d.views.len(), "lights": d.lights.len()})),
        });
        println!("{}", serde_json::to_string_pretty(&obj)?);
        return Ok(());
    }
    println!("capture         {}", a.file.display());
    println!("images          {} x {} texels", m.width, m.height);
    println!(
        "count           {} ({} mono, {} rgb, {} with a mask)",
        m.images.len(),
        mono,
        m.images.len() - mono,
        masked
    );
    println!("view zenith     {vt0:.2} .. {vt1:.2} degrees");
    println!("light zenith    {lt0:.2} .. {lt1:.2} degrees");
    match dense {
        Some(d) => println!(
            "dense           yes: {} views x {} lights",
            d.views.len(),
            d.lights.len()
        ),
        None => println!("dense           no (sparse capture)"),
    }
    Ok(())
}

fn info(a: &InfoArgs) -> Result<()> {
    if a.file.is_dir() {
        return capture_info(a);
    }
    if !is_dfmf(&a.file)? {
        return basis_info(a);
    }
    let btf = FactorizedBtf::read(&a.file)?;
    let h = &btf.header;
    let names: Vec<String> = if h.version > 3 {
        h.channel_names
            .iter()
            .map(|n| String::from_utf8_lossy(n).into_owned())
            .collect()
    } else {
        vec!["R".into(), "G".into(), "B".into()]
    };
    let signature = if btf.rotations.is_some() {
        "!DFMF08FCR"
    } else {
        "!DFMF08FC"
    };
    if a.json {
        let channels: Vec<serde_json::Value> = btf
            .channels
            .iter()
            .zip(&names)
            .map(|(c, n)| {
                serde_json::json!({"name": n, "scalar_size": c.scalar.size(), "components": c.components})
            })
            .collect();
        let obj = serde_json::json!({
            "file": a.file.display().to_string(),
            "signature": signature,
            "header_version": h.version,
            "measurement_setup": dfmf::text80_str(&h.measurement_setup),
            "image_sensor": dfmf::text80_str(&h.image_sensor),
            "light_source": dfmf::text80_str(&h.light_source),
            "cosine_flag": h.cosine_flag,
            "width": btf.width,
            "height": btf.height,
            "views": btf.views.len(),
            "lights": btf.lights.len(),
            "rotations": btf.rotations.as_ref().map_or(0, |r| r.len()),
            "components": btf.max_components(),
            "color_model": btf.color_model,
            "channels": channels,
        });
        println!("{}", serde_json::to_string_pretty(&obj)?);
        return Ok(());
    }
    println!("file            {}", a.file.display());
    println!("signature       {signature} (header version {})", h.version);
    println!("setup           {}", dfmf::text80_str(&h.measurement_setup));
    println!("sensor          {}", dfmf::text80_str(&h.image_sensor));
    println!("light source    {}", dfmf::text80_str(&h.light_source));
    println!("cosine flag     {}", h.cosine_flag);
    println!("texels          {} x {}", btf.width, btf.height);
    println!(
        "directions      {} views x {} lights = {} rows",
        btf.views.len(),
        btf.lights.len(),
        btf.rows()
    );
    let model = match btf.color_model {
        11 => "(log Y, U/Y, V/Y)",
        0 => "(plain channels)",
        _ => "(unknown)",
    };
    println!("color model     {} {model}", btf.color_model);
    for (c, n) in btf.channels.iter().zip(&names) {
        println!(
            "channel {n:<7} {} components, {}-byte scalars",
            c.components,
            c.scalar.size()
        );
    }
    Ok(())
}

enum OutKind {
    Exr,
    Png,
}

fn out_kind(path: &Path) -> Result<OutKind> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("exr") => Ok(OutKind::Exr),
        Some("png") => Ok(OutKind::Png),
        _ => bail!("output '{}' must end in .exr or .png", path.display()),
    }
}

fn write_rgb(path: &Path, image: &Image, exposure: f32) -> Result<()> {
    match out_kind(path)? {
        OutKind::Exr => img::write_exr(path, image, &["R", "G", "B"], ExrPrecision::Float)?,
        OutKind::Png => img::write_png(path, image, exposure)?,
    }
    Ok(())
}

fn render_cmd(a: &RenderArgs) -> Result<()> {
    out_kind(&a.out)?;
    if a.input.is_dir() {
        let Some(i) = a.image else {
            bail!("{} is a capture folder: give --image N", a.input.display());
        };
        let cap = Capture::open(&a.input)?;
        if i >= cap.len() {
            bail!(
                "{}: image {i} does not exist (the capture has {})",
                a.input.display(),
                cap.len()
            );
        }
        let ci = cap.load(i)?;
        let rgb = render::to_rgb(&ci.image);
        write_rgb(&a.out, &rgb, a.exposure)?;
        eprintln!(
            "image {i} ({}, view {:.2},{:.2}, light {:.2},{:.2}) -> {}",
            ci.entry.file,
            ci.entry.view.theta,
            ci.entry.view.phi,
            ci.entry.light.theta,
            ci.entry.light.phi,
            a.out.display()
        );
        return Ok(());
    }
    let (Some(view), Some(light)) = (a.view, a.light) else {
        bail!("rendering a .btf needs --view THETA,PHI and --light THETA,PHI");
    };
    let btf = FactorizedBtf::read(&a.input)?;
    let (v, l) = render::nearest_pair(&btf, view, light);
    let image = render::decode_rgb(&btf, v, l)
        .with_context(|| format!("decoding {}", a.input.display()))?;
    write_rgb(&a.out, &image, a.exposure)?;
    let deg = |x: [f32; 2]| (x[0].to_degrees(), x[1].to_degrees());
    let (vt, vp) = deg(btf.views[v]);
    let (lt, lp) = deg(btf.lights[l]);
    eprintln!(
        "view {v} ({vt:.2}, {vp:.2}), light {l} ({lt:.2}, {lp:.2}) -> {}",
        a.out.display()
    );
    Ok(())
}

fn compress_cmd(a: &CompressArgs) -> Result<()> {
    if a.components == 0 {
        bail!("--components must be at least 1");
    }
    let cap = Capture::open(&a.capture)?;
    let layout = DenseLayout::of(&cap)?;
    let rows = layout.image_of_row.len();
    eprintln!(
        "{}: {} views x {} lights, {} x {} texels -> {} components per channel",
        a.capture.display(),
        layout.views.len(),
        layout.lights.len(),
        cap.manifest.width,
        cap.manifest.height,
        a.components
    );
    let params = CompressParams {
        components: a.components,
        oversample: a.oversample,
        block_rows: a.block_rows,
        scalar: a.precision.into(),
        ..CompressParams::default()
    };
    let pb = bar(rows as u64, "compress");
    let start = std::time::Instant::now();
    let btf = capture::compress_dense(&cap, &layout, &params, &mut |done| {
        pb.set_position(done as u64)
    })
    .with_context(|| format!("compressing {}", a.capture.display()))?;
    pb.finish_and_clear();
    let mut btf = btf;
    btf.header.cosine_flag = a.cosine_flag;
    btf.write(&a.out)?;
    eprintln!(
        "wrote {} in {:.1} s",
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    if a.verbose {
        report_resources(start);
    }
    Ok(())
}

fn example_cmd(a: &ExampleArgs) -> Result<()> {
    if a.size == 0 || a.components == 0 {
        bail!("--size and --components must be at least 1");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut mat = ExampleMaterial::new(a.size);
    let (views, lights) = (mat.views().clone(), mat.lights().clone());
    let rows = views.len() * lights.len();
    let params = CompressParams {
        components: a.components,
        ..CompressParams::default()
    };
    let pb = bar(rows as u64, "example");
    let start = std::time::Instant::now();
    let channels =
        crate::compress::compress(&mut mat, &params, &mut |d| pb.set_position(d as u64))?;
    pb.finish_and_clear();
    let mut btf = FactorizedBtf::model11(&views, &lights, a.size, a.size, channels);
    // The example's values include the light's cosine.
    btf.header.cosine_flag = true;
    let btf_path = a.out.join("example.btf");
    btf.write(&btf_path)?;
    // A grid: rows are view zeniths, columns light azimuths.
    let mut tiles = Vec::new();
    for vt in [0.0, 45.0, 67.5] {
        for lp in [0.0, 90.0, 180.0, 270.0] {
            let (v, l) = render::nearest_pair(
                &btf,
                Direction::from_degrees(vt, 0.0),
                Direction::from_degrees(45.0, lp),
            );
            tiles.push(render::decode_rgb(&btf, v, l)?);
        }
    }
    let png = a.out.join("example.png");
    img::write_png(&png, &render::grid(&tiles, 4, 2), 2.0)?;
    eprintln!(
        "example: {} x {} texels, {} x {} directions, {} components -> {} and {} in {:.1} s",
        a.size,
        a.size,
        views.len(),
        lights.len(),
        a.components,
        btf_path.display(),
        png.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_well_formed() {
        Cli::command().debug_assert();
    }

    #[test]
    fn angles_parse_and_reject() {
        let d = parse_angles("45,90").unwrap();
        assert!((d.theta - 45f64.to_radians()).abs() < 1e-12);
        assert!(parse_angles("45").is_err());
        assert!(parse_angles("95,0").is_err());
        assert!(parse_angles("a,b").is_err());
    }
}
