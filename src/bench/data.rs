//! The reconstruct stage's data: a random basis and a random capture written once to the
//! work folder and reused, one end-to-end run over them, and quick GFLOP/s probes of
//! faer's f32 GEMM and the WGSL multiply.

use std::path::{Path, PathBuf};
use std::time::Instant;

use faer::{Mat, Par};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::basis::{Basis, BasisChannel};
use crate::capture::device::Device;
use crate::capture::{Capture, CaptureWriter};
use crate::directions::DirectionSet;
use crate::formats::dfmf::Scalar;
use crate::formats::image::Image;
use crate::gpu::matmul::{pack_a, MatmulKernel, MatmulParams, Tile};
use crate::gpu::{output_buffer, read_buffer, storage_buffer, GpuContext};
use crate::reconstruct::{reconstruct_capture_to_file, Backend};

/// Settings of the reconstruction benchmark.
#[derive(Clone, Debug)]
pub struct ReconstructBench {
    /// Texels per side.
    pub size: usize,
    /// Basis rank per channel.
    pub rank: usize,
    /// Device preset or file.
    pub device: String,
    /// Folder for the generated basis and capture (reused when present).
    pub work: PathBuf,
    /// Tiles of the WGSL multiply to measure.
    pub tiles: Vec<Tile>,
    /// Texels of the multiply comparison; 0: the chunk the reconstruction itself uses on
    /// the adapter (from its binding limit), so the shapes are the real run's.
    pub gemm_texels: usize,
}

/// Writes a random basis on the UBO2014 directions and a random capture of `device`,
/// unless they exist.
pub fn prepare(b: &ReconstructBench) -> Result<(PathBuf, PathBuf), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(&b.work)?;
    let basis_path = b.work.join(format!("random-k{}.basis", b.rank));
    if !basis_path.is_file() {
        let set = DirectionSet::ubo2014();
        let rows = set.len() * set.len();
        let channels = [0u64, 1, 2].map(|c| {
            let mut r = rand::rngs::StdRng::seed_from_u64(c);
            BasisChannel {
                u: Mat::from_fn(rows, b.rank, |_, _| r.random::<f64>() - 0.5),
                sigma: vec![1.0; b.rank],
            }
        });
        Basis {
            views: set.clone(),
            lights: set,
            channels,
            materials: vec!["random".into()],
        }
        .save(&basis_path)?;
    }
    let cap = b.work.join(format!("{}-{}", b.device, b.size));
    if !cap.join(crate::capture::MANIFEST).is_file() {
        let _ = std::fs::remove_dir_all(&cap);
        let device = Device::by_name_or_file(&b.device)?;
        let configs = device.configurations();
        let mut w = CaptureWriter::new(&cap, b.size, b.size, Scalar::F16)?;
        let n = b.size * b.size;
        configs.par_iter().enumerate().try_for_each(|(i, c)| {
            let mut r = rand::rngs::StdRng::seed_from_u64(i as u64);
            let ch = c.kind.channel_names().len();
            let img = Image {
                width: b.size,
                height: b.size,
                channels: ch,
                data: (0..n * ch).map(|_| 0.05 + r.random::<f32>()).collect(),
            };
            w.write_file(&format!("img-{i:05}.exr"), c.kind, &img)
        })?;
        for (i, c) in configs.iter().enumerate() {
            w.push_entry(&format!("img-{i:05}.exr"), c.kind, c.view, c.light);
        }
        w.finish()?;
    }
    Ok((basis_path, cap))
}

/// One end-to-end run: load basis and capture, solve, write the `.btf`. Returns seconds
/// and the backend that ran.
pub fn end_to_end(
    basis: &Path,
    capture: &Path,
    out: &Path,
    backend: Backend,
) -> Result<(f64, String), Box<dyn std::error::Error>> {
    let t = Instant::now();
    let basis = Basis::load(basis)?;
    let cap = Capture::open(capture)?;
    let options = crate::reconstruct::Options {
        lambda: crate::solve::PAPER_LAMBDA.into(),
        backend,
        scalar: Scalar::F16,
        ..Default::default()
    };
    let rec = reconstruct_capture_to_file(&basis, &cap, &options, out, &mut |_| {})?;
    Ok((t.elapsed().as_secs_f64(), rec.backend))
}

/// GFLOP/s of faer's f32 GEMM for `k x n` times `n x t`, best of `reps`.
pub fn faer_gflops(k: usize, n: usize, t: usize, reps: usize) -> f64 {
    let a = Mat::<f32>::from_fn(k, n, |i, j| ((i * 31 + j * 17) % 97) as f32 / 97.0 - 0.5);
    let b = Mat::<f32>::from_fn(n, t, |i, j| ((i * 13 + j * 7) % 89) as f32 / 89.0 - 0.5);
    let mut c = Mat::<f32>::zeros(k, t);
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let s = Instant::now();
        faer::linalg::matmul::matmul(
            c.as_mut(),
            faer::Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0,
            Par::rayon(0),
        );
        best = best.min(s.elapsed().as_secs_f64());
    }
    2.0 * (k * n * t) as f64 / best / 1e9
}

/// GFLOP/s of the WGSL multiply for a tile on `ctx`, best of `reps` (wall clock of
/// submit to completion, inputs already on the device).
pub fn wgsl_gflops(
    ctx: &GpuContext,
    tile: Tile,
    k: usize,
    n: usize,
    t: usize,
    reps: usize,
) -> Result<f64, Box<dyn std::error::Error>> {
    let dev = &ctx.device;
    let a = Mat::<f64>::from_fn(k, n, |i, j| ((i * 31 + j * 17) % 97) as f64 / 97.0 - 0.5);
    let (packed, k4) = pack_a(a.as_ref());
    let t4 = t.div_ceil(4);
    let b: Vec<f32> = (0..n * t4 * 4)
        .map(|i| (i % 89) as f32 / 89.0 - 0.5)
        .collect();
    let (abuf, bbuf) = (
        storage_buffer(dev, "bench a", &packed),
        storage_buffer(dev, "bench b", &b),
    );
    let out = output_buffer(dev, "bench c", (k * t4 * 16) as u64);
    let kernel = MatmulKernel::new(dev, tile);
    let params = MatmulParams {
        n: n as u32,
        k: k as u32,
        k4,
        t4: t4 as u32,
    };
    let mut best = f64::INFINITY;
    for _ in 0..reps + 1 {
        let s = Instant::now();
        let mut enc = dev.create_command_encoder(&Default::default());
        kernel.encode(dev, &mut enc, params, &abuf, &bbuf, &out)?;
        ctx.queue.submit([enc.finish()]);
        dev.poll(wgpu::PollType::wait_indefinitely())?;
        best = best.min(s.elapsed().as_secs_f64());
    }
    // One readback so the work cannot be elided.
    let _ = read_buffer::<f32>(dev, &ctx.queue, &out, 4)?;
    Ok(2.0 * (k * n * t) as f64 / best / 1e9)
}
