//! The stages' measurements: seeded inputs at each stage's shapes, the GPU path (with
//! timestamp queries where the adapter has them) and the CPU path in the same run.

use std::time::Instant;

use faer::{Mat, Par};
use rand::Rng;
use rayon::prelude::*;

use super::{counts, measure, wall, BenchError, Config, Roofline, Row, Stage, Timing};
use crate::basis::{BasisLearner, Ranks};
use crate::capture::{Entry, Kind};
use crate::directions::{Direction, DirectionSet, SamplingRule};
use crate::fixtures::{device_layout, random_basis, random_values, rng};
use crate::formats::dfmf::{Channel, FactorizedBtf};
use crate::formats::Scalar;
use crate::gpu::decode::{DecodeFactors, DecodeKernel};
use crate::gpu::gather::{sample_tables, GatherBuffers, GatherKernel, GatherParams};
use crate::gpu::matmul::{MatmulKernel, Operands};
use crate::gpu::{output_buffer, read_buffer, storage_buffer, AdapterChoice, GpuContext};
use crate::reconstruct::Backend;
use crate::solve::{SampleMap, Stack};

/// The machine's faer f32 GEMM peak (best of 5 at 2048^3) and memory copy bandwidth
/// (best of 5 copies of 256 MiB, counting the bytes read and written).
pub(super) fn roofline() -> Result<Roofline, BenchError> {
    let n = 2048;
    let gemm = 2.0 * (n * n * n) as f64 / faer_gemm(0, 5, n, n, n)?.min_s / 1e9;
    let bytes = 256usize << 20;
    let src = vec![1u8; bytes];
    let mut dst = vec![0u8; bytes];
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        // Parallel, as the stages themselves run.
        dst.par_chunks_mut(1 << 22)
            .zip(src.par_chunks(1 << 22))
            .for_each(|(d, s)| d.copy_from_slice(s));
        best = best.min(t.elapsed().as_secs_f64());
        std::hint::black_box(&dst);
    }
    Ok(Roofline {
        gemm_gflops: gemm,
        gemm_shape: format!("{n} x {n} x {n}"),
        copy_gbps: 2.0 * bytes as f64 / best / 1e9,
        copy_bytes: bytes,
        threads: rayon::current_num_threads(),
        gpu_copy_gbps: None,
    })
}

/// A device for the GPU rows, with timestamp queries when the adapter has them.
pub(super) struct GpuBench {
    ctx: GpuContext,
    timer: Option<(wgpu::QuerySet, wgpu::Buffer)>,
    choice: crate::gpu::tune::Choice,
}

impl GpuBench {
    pub(super) fn new() -> Result<Self, BenchError> {
        let want =
            wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS;
        let ctx = GpuContext::with_features(AdapterChoice::Any, want)?;
        let timer = ctx.device.features().contains(want).then(|| {
            let qs = ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("btfgpu bench timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            });
            let resolve = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("btfgpu bench timestamps"),
                size: 256,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            (qs, resolve)
        });
        let choice = crate::gpu::tune::choose(&ctx.device, &ctx.queue, &ctx.info, None)?;
        Ok(Self { ctx, timer, choice })
    }

    pub(super) fn is_cpu(&self) -> bool {
        self.ctx.info.device_type == wgpu::DeviceType::Cpu
    }

    fn clock(&self) -> &'static str {
        if self.timer.is_some() {
            "timestamp"
        } else {
            "wall"
        }
    }

    pub(super) fn report(&self) -> super::AdapterReport {
        let (i, l) = (&self.ctx.info, self.ctx.device.limits());
        super::AdapterReport {
            name: i.name.clone(),
            driver: i.driver.clone(),
            driver_info: i.driver_info.clone(),
            backend: format!("{:?}", i.backend),
            device_type: format!("{:?}", i.device_type),
            timestamps: self.timer.is_some(),
            max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
            max_buffer_size: l.max_buffer_size,
            max_compute_workgroups_per_dimension: l.max_compute_workgroups_per_dimension,
            max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
            max_compute_workgroup_storage_size: l.max_compute_workgroup_storage_size,
            kernel: self.choice.kernel.name(),
            kernel_source: format!("{:?}", self.choice.source).to_lowercase(),
            kernel_measured: self.choice.measured.clone(),
        }
    }

    /// Seconds of the work `record` puts into one encoder: between timestamps around it,
    /// or from submit to completion.
    fn time(
        &self,
        record: impl FnOnce(&mut wgpu::CommandEncoder) -> Result<(), crate::gpu::GpuError>,
    ) -> Result<f64, BenchError> {
        let (dev, queue) = (&self.ctx.device, &self.ctx.queue);
        let mut enc = dev.create_command_encoder(&Default::default());
        if let Some((qs, _)) = &self.timer {
            enc.write_timestamp(qs, 0);
        }
        record(&mut enc)?;
        if let Some((qs, resolve)) = &self.timer {
            enc.write_timestamp(qs, 1);
            enc.resolve_query_set(qs, 0..2, resolve, 0);
        }
        let t = Instant::now();
        queue.submit([enc.finish()]);
        dev.poll(wgpu::PollType::wait_indefinitely())
            .map_err(BenchError::from)?;
        let wall = t.elapsed().as_secs_f64();
        match &self.timer {
            Some((_, resolve)) => {
                let ts = read_buffer::<u64>(dev, queue, resolve, 2)?;
                let ns = ts[1].saturating_sub(ts[0]) as f64 * queue.get_timestamp_period() as f64;
                // A driver that writes no real timestamps gives 0: fall back to the wall.
                Ok(if ns > 0.0 { ns * 1e-9 } else { wall })
            }
            None => Ok(wall),
        }
    }

    /// Buffer-to-buffer copy bandwidth (read + write), best of 5 copies of 64 MiB.
    pub(super) fn copy_gbps(&self) -> Result<f64, BenchError> {
        let bytes = (64u64 << 20).min(crate::gpu::binding_limit(&self.ctx.device));
        let a = output_buffer(&self.ctx.device, "bench copy a", bytes);
        let b = output_buffer(&self.ctx.device, "bench copy b", bytes);
        let t = measure(1, 5, self.clock(), || {
            self.time(|enc| {
                enc.copy_buffer_to_buffer(&a, 0, &b, 0, bytes);
                Ok(())
            })
        })?;
        Ok(2.0 * bytes as f64 / t.min_s / 1e9)
    }
}

/// Times every candidate kernel of the adapter (all of them, even where only one would be
/// used, plus the tiled default on CPU drivers when `all` is set) at `shape` and caches
/// the winner. Returns the choice.
pub fn tune(
    shape: crate::gpu::tune::TuneShape,
    all: bool,
) -> Result<(crate::gpu::tune::Choice, String), BenchError> {
    let ctx = GpuContext::new(AdapterChoice::Any)?;
    let mut kernels =
        crate::gpu::tune::kernels_to_time(&crate::gpu::matmul::Target::of(&ctx.device));
    if all {
        let t = crate::gpu::matmul::Kernel::Workgroup(crate::gpu::matmul::TILED_DEFAULT);
        if !kernels.contains(&t) {
            kernels.push(t);
        }
    }
    let choice = crate::gpu::tune::tune(&ctx.device, &ctx.queue, &ctx.info, &kernels, shape)?;
    Ok((choice, ctx.describe()))
}

/// A random image stack of `texels` for the images of `entries`.
pub(super) fn random_stack(entries: &[Entry], texels: usize) -> Stack {
    let images = entries
        .par_iter()
        .enumerate()
        .map(|(i, e)| {
            let planes = if e.kind == Kind::Rgb { 3 } else { 1 };
            let mut r = rng(i as u64);
            (
                e.kind,
                (0..planes)
                    .map(|_| (0..texels).map(|_| 0.05 + r.random::<f32>()).collect())
                    .collect(),
            )
        })
        .collect();
    Stack { texels, images }
}

fn sides(cfg: &Config, default: usize) -> Vec<usize> {
    cfg.texels.clone().unwrap_or_else(|| vec![default])
}

/// Runs one stage at each of its sizes.
pub(super) fn run_stage(
    stage: Stage,
    cfg: &Config,
    gpu: Option<&GpuBench>,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<Row>, BenchError> {
    let mut rows = Vec::new();
    match stage {
        Stage::Matmul => {
            let entries = device_layout(&cfg.device)?;
            let ny = entries.len();
            let nc = entries.iter().filter(|e| e.kind == Kind::Rgb).count();
            let k = cfg.rank.unwrap_or(512);
            for side in sides(cfg, 64) {
                let t = side * side;
                for (what, n) in [("Y", ny), ("U/V", nc)] {
                    let shape = format!("{what}: k {k} x n {n} x {t} texels");
                    let work = counts::matmul(k, n, t);
                    progress(&format!("matmul {shape}: faer"));
                    rows.push(Row::new(
                        stage,
                        "faer",
                        shape.clone(),
                        work,
                        faer_gemm(1, cfg.runs, k, n, t)?,
                    ));
                    if let Some(g) = gpu {
                        // Every candidate of the adapter, the chosen kernel first.
                        let mut kernels = vec![g.choice.kernel];
                        let target = crate::gpu::matmul::Target::of(&g.ctx.device);
                        for c in crate::gpu::tune::kernels_to_time(&target) {
                            if !kernels.contains(&c) {
                                kernels.push(c);
                            }
                        }
                        for kernel in kernels {
                            progress(&format!("matmul {shape}: WGSL {kernel}"));
                            let timing = wgsl_gemm(cfg, g, kernel, k, n, t)?;
                            let mut row = Row::new(stage, "wgsl", shape.clone(), work, timing);
                            row.kernel = Some(kernel.name());
                            rows.push(row);
                        }
                    }
                }
            }
        }
        Stage::Gather => {
            let entries = device_layout(&cfg.device)?;
            let basis = random_basis(1);
            let sampling = SampleMap::with_rule(&entries, &basis, SamplingRule::Nearest)
                .map_err(BenchError::from)?;
            for side in sides(cfg, 64) {
                let t = side * side;
                let stack = random_stack(&entries, t);
                let planes: usize = stack.images.iter().map(|(_, p)| p.len()).sum();
                let (ny, nc) = (sampling.len(0), sampling.len(1));
                let shape = format!("{t} texels, {planes} planes -> {ny} Y + {nc} U/V rows");
                let work = counts::gather(t, planes, ny, nc);
                progress(&format!("gather {shape}: CPU"));
                let timing = measure(1, cfg.runs, "wall", || {
                    wall(|| {
                        for c in 0..3 {
                            // The CPU reconstruction's own gather (f32, transposed).
                            std::hint::black_box(crate::solve::gather_transposed(
                                &stack, &sampling, c, 0, t,
                            ));
                        }
                        Ok(())
                    })
                })?;
                rows.push(Row::new(stage, "cpu", shape.clone(), work, timing));
                if let Some(g) = gpu {
                    progress(&format!("gather {shape}: WGSL"));
                    rows.push(Row::new(
                        stage,
                        "wgsl",
                        shape,
                        work,
                        gpu_gather(cfg, g, &stack, &sampling)?,
                    ));
                }
            }
        }
        Stage::Decode => {
            let k = cfg.rank.unwrap_or(128);
            for side in sides(cfg, 256) {
                let t = side * side;
                let btf = random_btf(side, k);
                let shape = format!("{side} x {side} texels, k {k} x 3, interpolated");
                let work = counts::decode(t, [k; 3]);
                let (view, light) = (
                    Direction::from_degrees(31.0, 40.0),
                    Direction::from_degrees(52.0, 200.0),
                );
                progress(&format!("decode {shape}: CPU"));
                let timing = measure(1, cfg.runs, "wall", || {
                    wall(|| {
                        std::hint::black_box(
                            crate::formats::decode::decode_rgb_at(
                                &btf,
                                view,
                                light,
                                SamplingRule::Interpolated,
                            )
                            .map_err(BenchError::from)?,
                        );
                        Ok(())
                    })
                })?;
                rows.push(Row::new(stage, "cpu", shape.clone(), work, timing));
                if let Some(g) = gpu {
                    progress(&format!("decode {shape}: WGSL"));
                    let dev = &g.ctx.device;
                    let factors = DecodeFactors::upload(dev, &btf)?;
                    let kernel = DecodeKernel::new(dev);
                    let r = crate::formats::decode::interpolated_rows(
                        &btf,
                        view,
                        light,
                        SamplingRule::Interpolated,
                    );
                    let flat: Vec<f32> = r.iter().flatten().map(|&x| x as f32).collect();
                    let rows_buf = storage_buffer(dev, "bench decode rows", &flat);
                    let out = output_buffer(dev, "bench decode out", (t * 12) as u64);
                    let timing = measure(1, cfg.runs, g.clock(), || {
                        g.time(|enc| kernel.encode(dev, enc, &factors, &rows_buf, &out))
                    })?;
                    rows.push(Row::new(stage, "wgsl", shape, work, timing));
                }
            }
        }
        Stage::Reconstruct => {
            let k = cfg.rank.unwrap_or(512);
            let entries = device_layout(&cfg.device)?;
            let ny = entries.len();
            let nc = entries.iter().filter(|e| e.kind == Kind::Rgb).count();
            let planes = ny + 2 * nc;
            for side in sides(cfg, 64) {
                progress(&format!(
                    "reconstruct {side} x {side}, rank {k}: writing the basis and capture (reused)"
                ));
                let b = super::ReconstructBench {
                    size: side,
                    rank: k,
                    device: cfg.device.clone(),
                    work: cfg.work.clone(),
                };
                let (basis, cap) = super::prepare(&b)?;
                let out = cfg.work.join("reconstructed.btf");
                let work = counts::reconstruct(side * side, planes, ny, nc, [k; 3]);
                let mut paths = vec![("cpu", Backend::Cpu)];
                if gpu.is_some() {
                    paths.push(("wgsl", Backend::Gpu));
                }
                for (path, backend) in paths {
                    let mut paper_median = None;
                    for method in super::Method::ALL {
                        let shape = format!(
                            "{side} x {side} texels, k {k}, {}, files, {}",
                            cfg.device,
                            method.describe()
                        );
                        progress(&format!("reconstruct {shape}: {path}"));
                        // No warm-up run: the data were just written (or reused), and each
                        // run builds its own device and pipelines as the command does.
                        let timing = measure(0, cfg.runs, "wall", || {
                            Ok(super::end_to_end(&basis, &cap, &out, backend, method)?.0)
                        })?;
                        let mut row = Row::new(stage, path, shape, work, timing);
                        if path == "wgsl" {
                            row.kernel = gpu.map(|g| g.choice.kernel.name());
                        }
                        match method {
                            super::Method::Paper => paper_median = Some(row.timing.median_s),
                            super::Method::Default
                            | super::Method::Carrier
                            | super::Method::Lobe => {
                                row.vs_paper = paper_median.map(|p| row.timing.median_s / p)
                            }
                        }
                        rows.push(row);
                    }
                }
                let _ = std::fs::remove_file(&out);
                let _ = std::fs::remove_file(crate::reconstruct::sidecar_path(&out));
            }
        }
        Stage::Basis => {
            let (m, c) = (cfg.materials.max(1), cfg.components.max(1));
            let k = cfg.rank.unwrap_or(256).min(m * c);
            let set = DirectionSet::ubo2014();
            let nrows = set.len() * set.len();
            for side in sides(cfg, 64) {
                let t = side * side;
                progress(&format!(
                    "basis: {m} random materials of {side} x {side} texels, C {c}"
                ));
                let materials: Vec<FactorizedBtf> = (0..m)
                    .map(|i| {
                        let channels = (0..3)
                            .map(|ch| {
                                let seed = (i * 3 + ch) as u64;
                                let f16 = |v: Vec<f64>| {
                                    v.into_iter().map(|x| Scalar::F16.round(x)).collect()
                                };
                                Channel {
                                    scalar: Scalar::F16,
                                    components: c,
                                    sigma: vec![1.0; c],
                                    u: f16(random_values(nrows * c, 1000 + seed)),
                                    sxv: f16(random_values(t * c, 2000 + seed)),
                                }
                            })
                            .collect();
                        FactorizedBtf::model11(&set, &set, side, side, channels)
                    })
                    .collect();
                let shape = format!("{m} x {side} x {side} texels, 151 x 151, C {c} -> k {k}");
                let work = counts::basis(m, nrows, t, c, k);
                progress(&format!("basis {shape}: CPU"));
                let timing = measure(0, cfg.runs, "wall", || {
                    wall(|| {
                        let mut l = BasisLearner::new(Par::rayon(0));
                        for (i, b) in materials.iter().enumerate() {
                            l.add(&format!("m{i}"), b).map_err(BenchError::from)?;
                        }
                        std::hint::black_box(l.finish(Ranks([k; 3])).map_err(BenchError::from)?);
                        Ok(())
                    })
                })?;
                rows.push(Row::new(stage, "cpu", shape, work, timing));
            }
        }
        Stage::Synth => {
            let c = cfg.components.max(1);
            let set = DirectionSet::ubo2014();
            for side in sides(cfg, 32) {
                let t = side * side;
                let shape = format!("leather {side} x {side} texels, 151 x 151, C {c}");
                let work = counts::synth(t, set.len() * set.len(), c);
                progress(&format!("synth {shape}: CPU"));
                let material = crate::synth::Material::new(crate::synth::MaterialSpec::draw(
                    crate::synth::Class::Leather,
                    side,
                    side,
                    1,
                ));
                let params = crate::compress::CompressParams {
                    components: c,
                    ..Default::default()
                };
                let timing = measure(0, cfg.runs, "wall", || {
                    wall(|| {
                        std::hint::black_box(
                            crate::synth::synthesize(&material, &set, &set, &params, &mut |_| {})
                                .map_err(BenchError::from)?,
                        );
                        Ok(())
                    })
                })?;
                rows.push(Row::new(stage, "cpu", shape, work, timing));
            }
        }
    }
    Ok(rows)
}

/// faer's f32 GEMM `k x n` times `n x t`, `warmup` untimed runs, then `runs` timed.
fn faer_gemm(
    warmup: usize,
    runs: usize,
    k: usize,
    n: usize,
    t: usize,
) -> Result<Timing, BenchError> {
    let a = Mat::<f32>::from_fn(k, n, |i, j| ((i * 31 + j * 17) % 97) as f32 / 97.0 - 0.5);
    let b = Mat::<f32>::from_fn(n, t, |i, j| ((i * 13 + j * 7) % 89) as f32 / 89.0 - 0.5);
    let mut c = Mat::<f32>::zeros(k, t);
    measure(warmup, runs, "wall", || {
        wall(|| {
            faer::linalg::matmul::matmul(
                c.as_mut(),
                faer::Accum::Replace,
                a.as_ref(),
                b.as_ref(),
                1.0,
                Par::rayon(0),
            );
            Ok(())
        })
    })
}

fn wgsl_gemm(
    cfg: &Config,
    g: &GpuBench,
    kernel: crate::gpu::matmul::Kernel,
    k: usize,
    n: usize,
    t: usize,
) -> Result<Timing, BenchError> {
    let dev = &g.ctx.device;
    let t4 = t.div_ceil(4);
    let limit = crate::gpu::binding_limit(dev);
    let need = (n.max(k) * t4 * 16) as u64;
    if need > limit {
        return Err(BenchError::Settings(format!(
            "matmul with {t} texels needs a {need}-byte binding, over the adapter's {limit}; use fewer --texels"
        )));
    }
    let ops = Operands::synthetic(dev, k, n, t4);
    let kernel = MatmulKernel::with_kernel(dev, kernel);
    measure(1, cfg.runs, g.clock(), || {
        g.time(|enc| kernel.encode(dev, enc, ops.params, &ops.a, &ops.b, &ops.dst))
    })
}

fn gpu_gather(
    cfg: &Config,
    g: &GpuBench,
    stack: &Stack,
    sampling: &SampleMap,
) -> Result<Timing, BenchError> {
    let dev = &g.ctx.device;
    let t = stack.texels;
    let stride = t.next_multiple_of(4);
    let (sy, sc, nplanes) = sample_tables(stack, sampling)?;
    let (ny, nc) = (sampling.len(0), sampling.len(1));
    let limit = crate::gpu::binding_limit(dev);
    let need = (nplanes.max(ny).max(2 * nc) * stride * 4) as u64;
    if need > limit {
        return Err(BenchError::Settings(format!(
            "gather of {t} texels needs a {need}-byte binding, over the adapter's {limit}; use fewer --texels"
        )));
    }
    let planes: Vec<f32> = stack
        .images
        .iter()
        .flat_map(|(_, ps)| ps.iter().flatten().copied())
        .collect();
    let stack_buf = storage_buffer(dev, "bench stack", &planes);
    drop(planes);
    let (syb, scb) = (
        storage_buffer(dev, "bench sy", &sy),
        storage_buffer(dev, "bench sc", &sc),
    );
    let sb_y = output_buffer(dev, "bench sb y", (ny * stride * 4) as u64);
    let sb_c = output_buffer(dev, "bench sb c", (2 * nc * stride * 4) as u64);
    let flags = output_buffer(dev, "bench flags", (t * 4) as u64);
    let kernel = GatherKernel::new(dev);
    let params = GatherParams {
        texels: t as u32,
        stride: stride as u32,
        n_y: ny as u32,
        n_c: nc as u32,
    };
    measure(1, cfg.runs, g.clock(), || {
        g.time(|enc| {
            kernel.encode(
                dev,
                enc,
                params,
                &GatherBuffers {
                    stack: &stack_buf,
                    samples_y: &syb,
                    samples_c: &scb,
                    sb_y: &sb_y,
                    sb_c: &sb_c,
                    flags: &flags,
                },
            );
            Ok(())
        })
    })
}

/// A random factorized BTF on the UBO2014 directions (factors of a plausible scale).
fn random_btf(side: usize, k: usize) -> FactorizedBtf {
    let set = DirectionSet::ubo2014();
    let rows = set.len() * set.len();
    let t = side * side;
    let channels = (0..3u64)
        .map(|c| Channel {
            scalar: Scalar::F32,
            components: k,
            sigma: vec![1.0; k],
            u: random_values(rows * k, 300 + c)
                .into_iter()
                .map(|x| x * 0.2)
                .collect(),
            sxv: random_values(t * k, 400 + c)
                .into_iter()
                .map(|x| x * 0.2)
                .collect(),
        })
        .collect();
    FactorizedBtf::model11(&set, &set, side, side, channels)
}
