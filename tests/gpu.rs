//! GPU kernels against the CPU reference, on whatever adapter is present (Mesa lavapipe
//! in CI, where a missing adapter fails the test). Fresh random inputs, outputs poisoned
//! with NaN first, sizes that are not multiples of the tile, several chunks.

#![allow(clippy::needless_range_loop)] // channel loops index several arrays at once

mod common;

use btfgpu::basis::{Basis, BasisChannel};
use btfgpu::capture::{Entry, Kind};
use btfgpu::directions::{Direction, DirectionSet, SamplingRule};
use btfgpu::formats::Scalar;
use btfgpu::gpu::gather::{GatherBuffers, GatherKernel, GatherParams, FLAG_C, FLAG_Y};
use btfgpu::gpu::matmul::{
    pack_a, Kernel, MatmulKernel, MatmulParams, RegisterTile, WorkgroupTile, DEFAULT_REGISTER_TILE,
};
use btfgpu::gpu::{
    output_buffer, read_buffer, storage_buffer, AdapterChoice, GpuContext, Reconstructor,
    ReconstructorOptions,
};
use btfgpu::solve::{gather, reconstruct_cpu, Lambda, Prior, SampleMap, Stack};
use common::*;
use faer::linalg::solvers::Solve;
use faer::Mat;
use rand::Rng;

fn context() -> GpuContext {
    let ctx =
        GpuContext::new(AdapterChoice::Any).expect("a GPU adapter (CI installs Mesa lavapipe)");
    eprintln!("adapter: {}", ctx.describe());
    ctx
}

fn poison(ctx: &GpuContext, buf: &wgpu::Buffer) {
    let nan = vec![0xFFFF_FFFFu32; (buf.size() / 4) as usize];
    ctx.queue.write_buffer(buf, 0, bytemuck::cast_slice(&nan));
}

fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - y).powi(2))
        .sum::<f64>();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>();
    assert!(
        a.iter().all(|x| x.is_finite()),
        "non-finite output (unwritten element?)"
    );
    (num / den.max(1e-300)).sqrt()
}

fn matmul_case(ctx: &GpuContext, tile: Kernel, k: usize, n: usize, texels: usize, seed: u64) {
    let mut r = rng(seed);
    let a = Mat::<f64>::from_fn(k, n, |_, _| r.random::<f64>() - 0.5);
    let stride = texels.next_multiple_of(4);
    let b = Mat::<f64>::from_fn(n, stride, |_, t| {
        if t < texels {
            r.random::<f64>() - 0.5
        } else {
            0.0
        }
    });
    let (packed, k4) = pack_a(a.as_ref());
    let b32: Vec<f32> = (0..n)
        .flat_map(|s| (0..stride).map(move |t| (s, t)))
        .map(|(s, t)| b[(s, t)] as f32)
        .collect();
    let dev = &ctx.device;
    let (abuf, bbuf) = (
        storage_buffer(dev, "a", &packed),
        storage_buffer(dev, "b", &b32),
    );
    let out = output_buffer(dev, "c", (k * stride * 4) as u64);
    poison(ctx, &out);
    let kernel = MatmulKernel::with_kernel(dev, tile);
    let mut enc = dev.create_command_encoder(&Default::default());
    let params = MatmulParams {
        n: n as u32,
        k: k as u32,
        k4,
        t4: (stride / 4) as u32,
    };
    kernel
        .encode(dev, &mut enc, params, &abuf, &bbuf, &out)
        .unwrap();
    ctx.queue.submit([enc.finish()]);
    let got = read_buffer::<f32>(dev, &ctx.queue, &out, k * stride).unwrap();
    let want = &a * &b;
    let (mut g, mut w) = (Vec::new(), Vec::new());
    for j in 0..k {
        for t in 0..texels {
            g.push(got[j * stride + t]);
            w.push(want[(j, t)]);
        }
    }
    let e = rel_err(&g, &w);
    assert!(
        e <= 1e-5,
        "kernel {tile} k {k} n {n} texels {texels}: relative error {e:e}"
    );
}

/// Every kernel of `kernels` against the CPU product at shapes that are multiples of no
/// tile: one row, odd counts, a texel count one past a power of two, and (for the texture
/// kernels) B spanning texture rows with a partial last one (70 x 1200 vec4 = 20.5 rows of
/// 4096). Each failure names the kernel and the shape.
fn matmul_kernels_match_cpu(ctx: &GpuContext, kernels: &[Kernel], seed: u64) {
    assert!(!kernels.is_empty(), "no kernel to test");
    for (i, &kernel) in kernels.iter().enumerate() {
        for (k, n, texels) in [
            (1, 1, 1),
            (13, 7, 63),
            (9, 40, 4097),
            (33, 3, 130),
            (130, 37, 517),
            (5, 70, 4797),
        ] {
            matmul_case(ctx, kernel, k, n, texels, seed + i as u64);
        }
    }
}

#[test]
fn matmul_register_kernels_match_cpu_for_uneven_shapes() {
    let ctx = context();
    let mut kernels = [
        DEFAULT_REGISTER_TILE,
        RegisterTile {
            workgroup: 64,
            rows: 4,
            cols: 1,
            unroll: 1,
        },
        RegisterTile {
            workgroup: 32,
            rows: 8,
            cols: 4,
            unroll: 4,
        },
        RegisterTile {
            workgroup: 16,
            rows: 12,
            cols: 3,
            unroll: 3,
        },
    ]
    .map(Kernel::Register)
    .to_vec();
    // And the register kernels among a discrete GPU's candidates.
    let discrete =
        btfgpu::gpu::tune::candidates(wgpu::DeviceType::DiscreteGpu, &wgpu::Limits::default());
    kernels.extend(
        discrete
            .into_iter()
            .filter(|k| matches!(k, Kernel::Register(_))),
    );
    matmul_kernels_match_cpu(&ctx, &kernels, 100);
}

#[test]
fn matmul_workgroup_kernels_match_cpu_for_uneven_shapes() {
    let ctx = context();
    // The workgroup-memory kernels real GPUs get (every candidate of a discrete GPU under
    // the WebGPU default limits), and an odd one: 3 x 5 invocations, 8 rows x 3 vec4
    // columns each, 5 samples per step, so no shape is a multiple of its block.
    let mut kernels =
        btfgpu::gpu::tune::candidates(wgpu::DeviceType::DiscreteGpu, &wgpu::Limits::default());
    kernels.retain(|k| matches!(k, Kernel::Workgroup(_)));
    assert!(
        !kernels.is_empty(),
        "a discrete GPU gets workgroup-memory kernels"
    );
    kernels.push(Kernel::Workgroup(WorkgroupTile {
        wx: 3,
        wy: 5,
        tm4: 2,
        tn: 3,
        bk: 5,
    }));
    matmul_kernels_match_cpu(&ctx, &kernels, 200);
}

#[test]
fn matmul_texture_kernels_match_cpu_for_uneven_shapes() {
    let ctx = context();
    // The texture kernels a CPU driver gets, and odd ones: a workgroup of 4 inside a
    // subgroup of 8, rows that need two fetches of A (8 x 44 rows = 11 vec4 groups over
    // 8 invocations), an unrolled one.
    let target = btfgpu::gpu::matmul::Target::of(&ctx.device);
    let mut kernels = btfgpu::gpu::tune::cpu_kernels(&target);
    for (workgroup, rows, cols, unroll, subgroup) in [
        (4, 8, 3, 1, true),
        (8, 44, 1, 1, true),
        (8, 12, 2, 3, false),
    ] {
        let k = Kernel::Texture {
            tile: RegisterTile {
                workgroup,
                rows,
                cols,
                unroll,
            },
            subgroup,
        };
        if k.usable(&target) {
            kernels.push(k);
        } else {
            eprintln!("skipping {k}: {}", k.unusable_because(&target).unwrap());
        }
    }
    assert!(
        kernels.iter().any(|k| matches!(k, Kernel::Texture { .. })),
        "no texture kernel runs on this adapter"
    );
    matmul_kernels_match_cpu(&ctx, &kernels, 400);
}

#[test]
fn reconstructor_with_a_pinned_tiled_kernel_matches_cpu() {
    let ctx = context();
    let lambda = Lambda {
        luminance: 0.3,
        color: 0.2,
    };
    let p = problem(2049, [9, 5, 6], 40, 51, 0.01);
    let sampling = SampleMap::new(&p.entries, &p.basis).unwrap();
    let (cpu, cc) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 300).unwrap();
    let target = btfgpu::gpu::matmul::Target::of(&ctx.device);
    for kernel in btfgpu::gpu::tune::candidates(wgpu::DeviceType::DiscreteGpu, &ctx.device.limits())
        .into_iter()
        .chain(btfgpu::gpu::tune::cpu_kernels(&target))
    {
        let opts = ReconstructorOptions {
            kernel: Some(kernel),
            max_chunk_texels: 700,
            poison_outputs: true,
        };
        let rec = Reconstructor::try_with_options(&ctx.device, &ctx.queue, &p.basis, opts).unwrap();
        assert_eq!(rec.kernel_choice().kernel, kernel);
        assert_eq!(
            rec.kernel_choice().source,
            btfgpu::gpu::tune::Source::Pinned
        );
        let (gpu, gc) = rec
            .reconstruct(&p.stack, &sampling, lambda, &mut |_| {})
            .unwrap();
        assert_eq!(gc, cc);
        compare_coefficients(&gpu, &cpu, &format!("kernel {kernel}"));
    }
    // A pinned kernel over the device's limits is an error, not a device fault.
    let huge = Kernel::Workgroup(WorkgroupTile {
        wx: 64,
        wy: 64,
        tm4: 1,
        tn: 1,
        bk: 1,
    });
    let opts = ReconstructorOptions {
        kernel: Some(huge),
        ..Default::default()
    };
    let e = Reconstructor::try_with_options(&ctx.device, &ctx.queue, &p.basis, opts)
        .err()
        .expect("4096 invocations do not fit");
    assert!(e.to_string().contains("wg-64x64"), "{e}");
}

#[test]
fn tuner_times_candidates_and_caches_the_winner() {
    let ctx = context();
    let dir = tempfile::tempdir().unwrap();
    // Only this test reads or writes the cache: the others run on a CPU adapter, whose
    // single candidate needs no cache.
    std::env::set_var("BTFGPU_CACHE_DIR", dir.path());
    let kernels = [
        Kernel::DEFAULT,
        Kernel::Workgroup(btfgpu::gpu::matmul::TILED_DEFAULT),
    ];
    let info = ctx.device.adapter_info();
    // A small shape: lavapipe runs the tiled kernel slowly.
    let shape = btfgpu::gpu::tune::TuneShape {
        k: 24,
        n: 50,
        texels: 1000,
    };
    let choice = btfgpu::gpu::tune::tune(&ctx.device, &ctx.queue, &info, &kernels, shape).unwrap();
    assert_eq!(choice.source, btfgpu::gpu::tune::Source::Tuned);
    assert_eq!(choice.measured.len(), 2);
    assert!(choice.measured.iter().all(|(_, g)| *g > 0.0));
    let best = choice
        .measured
        .iter()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    assert_eq!(best.0, choice.kernel.name());
    let cache = btfgpu::gpu::tune::read_cache();
    let entry = cache
        .get(&btfgpu::gpu::tune::adapter_key(&info))
        .expect("cached under the adapter's key");
    assert_eq!(entry.kernel, choice.kernel.name());
    assert!(dir.path().join("kernels.json").is_file());
    assert_eq!(
        choice.cache.as_ref().map(|c| c.as_ref().ok().cloned()),
        Some(Some(dir.path().join("kernels.json")))
    );
    // Issue 19, class 5: a cache folder that is a file is reported, not claimed written.
    let file = dir.path().join("not-a-folder");
    std::fs::write(&file, b"x").unwrap();
    std::env::set_var("BTFGPU_CACHE_DIR", &file);
    let again = btfgpu::gpu::tune::tune(&ctx.device, &ctx.queue, &info, &kernels, shape).unwrap();
    let why = again
        .cache
        .expect("tuned")
        .expect_err("a file is not a cache folder");
    assert!(
        why.contains("not-a-folder") && why.contains("not a folder"),
        "{why}"
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"x");
    std::env::remove_var("BTFGPU_CACHE_DIR");
}

/// A random problem: basis on 12 x 12 directions, images at exact directions, a sixth
/// of them rgb.
struct Problem {
    basis: Basis,
    entries: Vec<Entry>,
    stack: Stack,
}

fn problem(
    texels: usize,
    ranks: [usize; 3],
    images: usize,
    seed: u64,
    bad_fraction: f64,
) -> Problem {
    let mut r = rng(seed);
    let (views, lights) = (ubo_subset(12), ubo_subset(12));
    let rows = 144;
    let channels = ranks.map(|k| BasisChannel {
        u: Mat::from_fn(rows, k, |_, _| r.random::<f64>() - 0.5),
        sigma: vec![1.0; k],
        mean: None,
    });
    let basis = Basis {
        views: views.clone(),
        lights: lights.clone(),
        channels,
        materials: vec![],
        residual: None,
    };
    let mut entries = Vec::new();
    let mut imgs = Vec::new();
    for i in 0..images {
        let kind = if i % 6 == 5 { Kind::Rgb } else { Kind::Mono };
        let (v, l) = (r.random_range(0..12), r.random_range(0..12));
        entries.push(Entry {
            file: format!("img-{i}.exr"),
            kind,
            view: views.get(v),
            light: lights.get(l),
            mask: None,
        });
        let nplanes = if kind == Kind::Rgb { 3 } else { 1 };
        let planes: Vec<Vec<f32>> = (0..nplanes)
            .map(|_| {
                (0..texels)
                    .map(|_| {
                        let x = 0.05 + r.random::<f32>();
                        if r.random_bool(bad_fraction) {
                            [f32::NAN, -0.5, 0.0, f32::INFINITY][r.random_range(0..4)]
                        } else {
                            x
                        }
                    })
                    .collect()
            })
            .collect();
        imgs.push((kind, planes));
    }
    Problem {
        basis,
        entries,
        stack: Stack {
            texels,
            images: imgs,
        },
    }
}

#[test]
fn gather_matches_cpu_gather() {
    let ctx = context();
    let dev = &ctx.device;
    let kernel = GatherKernel::new(dev);
    for (texels, seed) in [(1usize, 1u64), (63, 2), (4097, 3)] {
        let p = problem(texels, [4, 3, 3], 30, seed, 0.01);
        let sampling = SampleMap::new(&p.entries, &p.basis).unwrap();
        let (sy, sc, _) = btfgpu::gpu::gather::sample_tables(&p.stack, &sampling).unwrap();
        let planes: Vec<f32> = p
            .stack
            .images
            .iter()
            .flat_map(|(_, ps)| ps.iter().flatten().copied())
            .collect();
        let stride = texels.next_multiple_of(4);
        let (ny, nc) = (sampling.len(0), sampling.len(1));
        let stack = storage_buffer(dev, "stack", &planes);
        let (sy_b, sc_b) = (
            storage_buffer(dev, "sy", &sy),
            storage_buffer(dev, "sc", &sc),
        );
        let sb_y = output_buffer(dev, "sb_y", (ny * stride * 4) as u64);
        let sb_c = output_buffer(dev, "sb_c", (2 * nc * stride * 4) as u64);
        let flags = output_buffer(dev, "flags", (texels * 4) as u64);
        for b in [&sb_y, &sb_c, &flags] {
            poison(&ctx, b);
        }
        let mut enc = dev.create_command_encoder(&Default::default());
        let params = GatherParams {
            texels: texels as u32,
            stride: stride as u32,
            n_y: ny as u32,
            n_c: nc as u32,
        };
        kernel.encode(
            dev,
            &mut enc,
            params,
            &GatherBuffers {
                stack: &stack,
                samples_y: &sy_b,
                samples_c: &sc_b,
                sb_y: &sb_y,
                sb_c: &sb_c,
                flags: &flags,
            },
        );
        ctx.queue.submit([enc.finish()]);
        let gy = read_buffer::<f32>(dev, &ctx.queue, &sb_y, ny * stride).unwrap();
        let gc = read_buffer::<f32>(dev, &ctx.queue, &sb_c, 2 * nc * stride).unwrap();
        let gf = read_buffer::<u32>(dev, &ctx.queue, &flags, texels).unwrap();
        let (cy, fy) = gather(&p.stack, &sampling, 0, 0, texels);
        let (cu, fc) = gather(&p.stack, &sampling, 1, 0, texels);
        let (cv, _) = gather(&p.stack, &sampling, 2, 0, texels);
        let mut nflag = 0;
        for t in 0..texels {
            assert_eq!(gf[t] & FLAG_Y != 0, fy[t], "texels {texels}: Y flag of {t}");
            assert_eq!(gf[t] & FLAG_C != 0, fc[t], "texels {texels}: C flag of {t}");
            nflag += fy[t] as usize;
            for s in 0..ny {
                let (g, w) = (gy[s * stride + t] as f64, cy[(s, t)]);
                assert!(
                    (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                    "Y sample {s} texel {t}: {g} vs {w}"
                );
            }
            for s in 0..nc {
                for (g, w) in [
                    (gc[s * stride + t], cu[(s, t)]),
                    (gc[(nc + s) * stride + t], cv[(s, t)]),
                ] {
                    assert!(
                        (g as f64 - w).abs() <= 1e-4 * w.abs().max(1.0),
                        "C sample {s} texel {t}: {g} vs {w}"
                    );
                }
            }
        }
        if texels > 1000 {
            assert!(nflag > 0, "the test must exercise invalid samples");
        }
    }
}

fn compare_coefficients(gpu: &[Mat<f32>; 3], cpu: &[Mat<f32>; 3], what: &str) {
    for c in 0..3 {
        let (g, w) = (&gpu[c], &cpu[c]);
        let gv: Vec<f32> = (0..g.nrows())
            .flat_map(|j| (0..g.ncols()).map(move |t| g[(j, t)]))
            .collect();
        let wv: Vec<f64> = (0..w.nrows())
            .flat_map(|j| (0..w.ncols()).map(move |t| w[(j, t)] as f64))
            .collect();
        let e = rel_err(&gv, &wv);
        assert!(e <= 1e-4, "{what}: channel {c} relative error {e:e}");
    }
}

#[test]
fn reconstruction_matches_cpu_reference_including_chunks() {
    let ctx = context();
    let lambda = Lambda {
        luminance: 0.3,
        color: 0.2,
    };
    for (texels, max_chunk, seed) in [
        (1usize, 0usize, 11u64),
        (63, 0, 12),
        (4097, 0, 13),
        (4097, 1000, 14),
        (2500, 512, 15),
    ] {
        let p = problem(texels, [9, 5, 6], 48, seed, 0.0);
        let sampling = SampleMap::new(&p.entries, &p.basis).unwrap();
        let opts = ReconstructorOptions {
            max_chunk_texels: max_chunk,
            poison_outputs: true,
            ..Default::default()
        };
        let rec = Reconstructor::with_options(&ctx.device, &ctx.queue, &p.basis, opts);
        if max_chunk > 0 {
            let chunk = rec
                .chunk_texels(p.stack.images.len() * 3, &sampling)
                .unwrap();
            assert!(
                texels.div_ceil(chunk) >= 3,
                "must force several chunks ({chunk})"
            );
        }
        let (gpu, gc) = rec
            .reconstruct(&p.stack, &sampling, lambda, &mut |_| {})
            .unwrap();
        let (cpu, cc) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 777).unwrap();
        assert_eq!(gc, cc);
        compare_coefficients(&gpu, &cpu, &format!("texels {texels}, chunk {max_chunk}"));
    }
}

/// Texel `t`'s coefficients of channel `c` from its own normal equations, written out
/// plainly over its valid samples (the row of a sample is the weighted sum of the basis
/// rows of its image's taps), toward `mean` (zero when `None`): `(A^T A + lambda^2 I)^-1
/// (A^T b + lambda^2 m)`. Also the count of valid samples.
fn own_solution(
    p: &Problem,
    sampling: &SampleMap,
    c: usize,
    t: usize,
    lambda: f64,
    mean: Option<&[f64]>,
) -> (Vec<f64>, usize) {
    let bu = &p.basis.channels[c].u;
    let k = bu.ncols();
    let valid: Vec<(Vec<f64>, f64)> = sampling.images[c]
        .iter()
        .filter_map(|&img| {
            btfgpu::solve::encoded(&p.stack, img, c, t).map(|v| {
                let row = (0..k)
                    .map(|j| {
                        sampling.taps[img]
                            .iter()
                            .map(|&(r, w)| w * bu[(r, j)])
                            .sum()
                    })
                    .collect();
                (row, v)
            })
        })
        .collect();
    let a = Mat::<f64>::from_fn(valid.len(), k, |i, j| valid[i].0[j]);
    let b = Mat::<f64>::from_fn(valid.len(), 1, |i, _| valid[i].1);
    let l2 = lambda * lambda;
    let g = a.transpose() * &a + Mat::<f64>::from_fn(k, k, |i, j| if i == j { l2 } else { 0.0 });
    let rhs =
        a.transpose() * &b + Mat::<f64>::from_fn(k, 1, |j, _| l2 * mean.map_or(0.0, |m| m[j]));
    let x = g.partial_piv_lu().solve(&rhs);
    ((0..k).map(|j| x[(j, 0)]).collect(), valid.len())
}

/// The class-mean prior: every texel (valid, partly masked, empty; interpolated
/// sampling; a size that is no multiple of a tile, over several chunks) gets the MAP
/// solution `(A^T A + lambda^2 I)^-1 (A^T b + lambda^2 m)` of its own valid samples,
/// written out here plainly, on the CPU path, the GPU path and the GPU path that leaves
/// the coefficients in device buffers; the prior moves the result; a basis without a
/// mean is a clear error.
#[test]
fn class_mean_prior_is_the_map_solution_on_both_backends() {
    let ctx = context();
    let lambda = Lambda {
        luminance: 0.8,
        color: 0.6,
    };
    let texels = 389;
    let mut p = problem(texels, [6, 4, 5], 36, 71, 0.04);
    for (_, planes) in &mut p.stack.images {
        for pl in planes.iter_mut() {
            pl[11] = f32::NAN;
        }
    }
    for e in &mut p.entries {
        e.view = Direction::new(e.view.theta + 2f64.to_radians(), e.view.phi + 0.05);
        e.light = Direction::new(e.light.theta + 1f64.to_radians(), e.light.phi - 0.04);
    }
    let mut sampling =
        SampleMap::with_rule(&p.entries, &p.basis, SamplingRule::Interpolated).unwrap();
    let e = sampling.set_prior(&p.basis, Prior::Mean).unwrap_err();
    assert!(e.to_string().contains("no class mean"), "{e}");
    let mut r = rng(72);
    for ch in &mut p.basis.channels {
        ch.mean = Some(
            (0..ch.rank())
                .map(|_| 2.0 * r.random::<f64>() - 1.0)
                .collect(),
        );
    }
    let (zero, _) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 100).unwrap();
    sampling.set_prior(&p.basis, Prior::Mean).unwrap();
    let (cpu, counts) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 100).unwrap();
    assert!(counts[0].partial > 20 && counts[0].empty == 1, "{counts:?}");
    let opts = ReconstructorOptions {
        poison_outputs: true,
        max_chunk_texels: 128,
        ..Default::default()
    };
    let rec = Reconstructor::with_options(&ctx.device, &ctx.queue, &p.basis, opts);
    let (gpu, gc) = rec
        .reconstruct(&p.stack, &sampling, lambda, &mut |_| {})
        .unwrap();
    assert_eq!(gc, counts);
    compare_coefficients(&gpu, &cpu, "class-mean prior");
    let rec1 = Reconstructor::with_options(
        &ctx.device,
        &ctx.queue,
        &p.basis,
        ReconstructorOptions {
            poison_outputs: true,
            ..Default::default()
        },
    );
    let bufs = rec1
        .reconstruct_to_buffers(&p.stack, &sampling, lambda)
        .unwrap();
    let in_buffers: [Mat<f32>; 3] = [0, 1, 2].map(|c| {
        let k = bufs.ranks[c];
        let data: Vec<f32> =
            btfgpu::gpu::read_buffer(&ctx.device, &ctx.queue, &bufs.buffers[c], k * bufs.stride)
                .unwrap();
        Mat::<f32>::from_fn(k, texels, |j, t| data[j * bufs.stride + t])
    });
    compare_coefficients(&in_buffers, &cpu, "class-mean prior, device buffers");
    let mut moved = 0f64;
    for t in [0usize, 11, 57, 200, 388] {
        for c in 0..3 {
            let k = p.basis.channels[c].rank();
            let m = p.basis.channels[c].mean.as_deref();
            let (want, valid) = own_solution(&p, &sampling, c, t, lambda.of(c), m);
            let got: Vec<f32> = (0..k).map(|j| cpu[c][(j, t)]).collect();
            let e = rel_err(&got, &want);
            assert!(e <= 1e-4, "texel {t} channel {c}: {e:e}");
            if t == 11 {
                assert_eq!(valid, 0, "texel 11 has no valid sample");
            }
            for j in 0..k {
                moved = moved.max((cpu[c][(j, t)] - zero[c][(j, t)]).abs() as f64);
            }
        }
    }
    assert!(moved > 1e-2, "the prior changed nothing ({moved:e})");
}

#[test]
fn masked_and_empty_texels_match_per_texel_solve() {
    let ctx = context();
    let lambda = Lambda {
        luminance: 0.5,
        color: 0.5,
    };
    let mut p = problem(300, [6, 4, 4], 36, 21, 0.05);
    // Texel 7 has no valid sample in any image.
    for (_, planes) in &mut p.stack.images {
        for pl in planes.iter_mut() {
            pl[7] = f32::NAN;
        }
    }
    // Images a few degrees off the basis directions, so that interpolated sampling
    // blends several basis rows per sample.
    for e in &mut p.entries {
        e.view = Direction::new(e.view.theta + 2f64.to_radians(), e.view.phi + 0.05);
        e.light = Direction::new(e.light.theta + 1f64.to_radians(), e.light.phi - 0.04);
    }
    for rule in [SamplingRule::Nearest, SamplingRule::Interpolated] {
        let sampling = SampleMap::with_rule(&p.entries, &p.basis, rule).unwrap();
        if rule == SamplingRule::Interpolated {
            assert!(sampling.taps.iter().any(|t| t.len() > 1), "{rule:?}");
        }
        let opts = ReconstructorOptions {
            poison_outputs: true,
            ..Default::default()
        };
        let rec = Reconstructor::with_options(&ctx.device, &ctx.queue, &p.basis, opts);
        let (gpu, counts) = rec
            .reconstruct(&p.stack, &sampling, lambda, &mut |_| {})
            .unwrap();
        assert!(counts[0].partial > 50, "{counts:?}");
        assert_eq!(counts[0].empty, 1);
        assert_eq!(counts[1].empty, 1);
        for c in 0..3 {
            for j in 0..gpu[c].nrows() {
                assert_eq!(gpu[c][(j, 7)], 0.0, "empty texel gets zero coefficients");
            }
        }
        // Each texel against its own normal equations, written out plainly: the row of a
        // sample is the weighted sum of the basis rows of its image's taps.
        for t in [0usize, 3, 150, 299] {
            for c in 0..3 {
                let k = p.basis.channels[c].rank();
                let (want, _) = own_solution(&p, &sampling, c, t, lambda.of(c), None);
                let got: Vec<f32> = (0..k).map(|j| gpu[c][(j, t)]).collect();
                let e = rel_err(&got, &want);
                assert!(e <= 1e-4, "{rule:?} texel {t} channel {c}: {e:e}");
            }
        }
    }
}

#[test]
fn coefficients_left_on_the_device() {
    let ctx = context();
    let lambda = Lambda {
        luminance: 0.3,
        color: 0.3,
    };
    let p = problem(130, [5, 4, 4], 24, 31, 0.02);
    let sampling = SampleMap::new(&p.entries, &p.basis).unwrap();
    let rec = Reconstructor::new(&ctx.device, &ctx.queue, &p.basis);
    let gc = rec
        .reconstruct_to_buffers(&p.stack, &sampling, lambda)
        .unwrap();
    let (cpu, counts) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 64).unwrap();
    assert_eq!(gc.flagged, counts);
    for c in 0..3 {
        let k = gc.ranks[c];
        let data =
            read_buffer::<f32>(&ctx.device, &ctx.queue, &gc.buffers[c], k * gc.stride).unwrap();
        let got: Vec<f32> = (0..k)
            .flat_map(|j| (0..130).map(move |t| (j, t)))
            .map(|(j, t)| data[j * gc.stride + t])
            .collect();
        let want: Vec<f64> = (0..k)
            .flat_map(|j| (0..130).map(move |t| (j, t)))
            .map(|(j, t)| cpu[c][(j, t)] as f64)
            .collect();
        assert!(rel_err(&got, &want) <= 1e-4);
    }
}

#[test]
fn every_shader_validates_with_naga() {
    let mut sources = vec![
        ("gather", btfgpu::gpu::gather::source()),
        ("decode", btfgpu::gpu::decode::source()),
        // The surface library alone, its probe, and the viewer example's shader (which
        // the example compiles after the library at group 1, as here).
        ("surface", btfgpu::gpu::surface::library(0, "btf")),
        ("surface_probe", btfgpu::gpu::surface::probe_source()),
        (
            "viewer",
            btfgpu::gpu::surface::library(1, "btf") + include_str!("../shaders/viewer.wgsl"),
        ),
    ];
    for tile in [
        DEFAULT_REGISTER_TILE,
        RegisterTile {
            workgroup: 32,
            rows: 16,
            cols: 1,
            unroll: 2,
        },
    ] {
        sources.push(("matmul", btfgpu::gpu::matmul::source(tile)));
    }
    for k in btfgpu::gpu::tune::candidates(wgpu::DeviceType::DiscreteGpu, &wgpu::Limits::default())
    {
        if let Kernel::Workgroup(w) = k {
            sources.push(("matmul_tiled", btfgpu::gpu::matmul::tiled_source(w)));
        }
    }
    for k in [
        btfgpu::gpu::matmul::TEXTURE_DEFAULT,
        btfgpu::gpu::matmul::TEXTURE_SUBGROUP_DEFAULT,
    ] {
        if let Kernel::Texture { tile, subgroup } = k {
            sources.push((
                "matmul_texture",
                btfgpu::gpu::matmul::texture_source(tile, subgroup),
            ));
        }
    }
    // Every file in shaders/ must be covered above.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for f in files_in(&dir) {
        let stem = f.trim_end_matches(".wgsl");
        assert!(
            sources.iter().any(|(n, _)| *n == stem),
            "shaders/{f} is not validated"
        );
    }
    for (name, src) in sources {
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::all(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {e:?}"));
    }
}

/// Relative RMS of `a` against `b` over the whole image.
fn rel_rms32(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    assert!(
        a.iter().all(|x| x.is_finite()),
        "non-finite output (unwritten texel?)"
    );
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-300)).sqrt()
}

#[test]
fn decode_matches_cpu_nearest_and_interpolated() {
    use btfgpu::formats::decode::{decode_rgb, decode_rgb_at, interpolated_rows};
    use btfgpu::gpu::decode::{DecodeFactors, DecodeKernel};
    let ctx = context();
    let kernel = DecodeKernel::new(&ctx.device);
    let set = DirectionSet::ubo2014();
    let mut r = rng(77);
    // Odd sizes: texel counts that are not multiples of the workgroup.
    for (w, h, k, seed) in [
        (37, 23, [5, 3, 2], 1u64),
        (1, 1, [1, 1, 1], 2),
        (64, 9, [7, 4, 6], 3),
    ] {
        let btf = random_btf(&set, &set, w, h, k, Scalar::F32, seed);
        let factors = DecodeFactors::upload(&ctx.device, &btf).unwrap();
        for i in 0..6 {
            let (view, light) = if i < 2 {
                // Stored directions.
                (
                    set.get(r.random_range(0..set.len())),
                    set.get(r.random_range(0..set.len())),
                )
            } else {
                (
                    Direction::from_degrees(r.random::<f64>() * 80.0, r.random::<f64>() * 360.0),
                    Direction::from_degrees(r.random::<f64>() * 80.0, r.random::<f64>() * 360.0),
                )
            };
            for rule in [SamplingRule::Nearest, SamplingRule::Interpolated] {
                let cpu = decode_rgb_at(&btf, view, light, rule).unwrap();
                let rows = interpolated_rows(&btf, view, light, rule);
                let gpu = kernel
                    .decode(&ctx.device, &ctx.queue, &factors, &rows, true)
                    .unwrap();
                let e = rel_rms32(&gpu, &cpu.data);
                assert!(e <= 1e-5, "{w}x{h} {rule:?} {view:?} {light:?}: {e:e}");
            }
            if i < 2 {
                // At a stored pair the interpolated image is the stored image.
                let (vi, li) = (set.nearest(view).unwrap().0, set.nearest(light).unwrap().0);
                let stored = decode_rgb(&btf, vi, li).unwrap();
                let at = decode_rgb_at(&btf, view, light, SamplingRule::Interpolated).unwrap();
                assert_eq!(stored.data, at.data, "interpolated at a stored pair");
            }
        }
        // Between stored directions the rules differ (interpolation is not nearest); with
        // one component per channel every stored row is the same (random_btf's first
        // column is constant), so only there they agree.
        if k[0] == 1 {
            continue;
        }
        let view = Direction::from_degrees(33.0, 41.0);
        let light = Direction::from_degrees(52.0, 200.0);
        let a = decode_rgb_at(&btf, view, light, SamplingRule::Nearest).unwrap();
        let b = decode_rgb_at(&btf, view, light, SamplingRule::Interpolated).unwrap();
        assert_ne!(a.data, b.data);
    }
}

#[test]
fn decode_respects_a_small_dispatch_limit() {
    use btfgpu::formats::decode::{decode_rgb_at, interpolated_rows};
    use btfgpu::gpu::decode::{DecodeFactors, DecodeKernel};
    // A device whose per-dimension workgroup limit is 4: 1000 texels need 16 workgroups,
    // so the dispatch goes 2-D.
    let (device, queue) = device_with(wgpu::Limits {
        max_compute_workgroups_per_dimension: 4,
        ..wgpu::Limits::default()
    });
    let set = DirectionSet::ubo2014();
    let btf = random_btf(&set, &set, 40, 25, [3, 2, 2], Scalar::F32, 9);
    let factors = DecodeFactors::upload(&device, &btf).unwrap();
    let kernel = DecodeKernel::new(&device);
    let (view, light) = (
        Direction::from_degrees(20.0, 10.0),
        Direction::from_degrees(40.0, 100.0),
    );
    let rows = interpolated_rows(&btf, view, light, SamplingRule::Interpolated);
    let gpu = kernel
        .decode(&device, &queue, &factors, &rows, true)
        .unwrap();
    let cpu = decode_rgb_at(&btf, view, light, SamplingRule::Interpolated).unwrap();
    assert!(rel_rms32(&gpu, &cpu.data) <= 1e-5);
    // Beyond 4 x 4 workgroups: a clear error, no panic.
    let big = random_btf(&set, &set, 40, 30, [1, 1, 1], Scalar::F32, 10);
    let f = DecodeFactors::upload(&device, &big).unwrap();
    let rows = interpolated_rows(&big, view, light, SamplingRule::Nearest);
    let err = kernel
        .decode(&device, &queue, &f, &rows, false)
        .unwrap_err();
    assert!(err.to_string().contains("workgroups"), "{err}");
}

/// A device on the first adapter with `limits` (the WebGPU defaults a viewer can count on,
/// or smaller).
fn device_with(limits: wgpu::Limits) -> (wgpu::Device, wgpu::Queue) {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .into_iter()
        .next()
        .expect("a GPU adapter (CI installs Mesa lavapipe)");
    pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("limited"),
        required_limits: limits,
        ..Default::default()
    }))
    .expect("a device with the requested limits")
}

#[test]
fn reconstructor_runs_under_webgpu_default_and_small_dispatch_limits() {
    let lambda = Lambda {
        luminance: 0.3,
        color: 0.2,
    };
    for (name, limits) in [
        ("WebGPU defaults", wgpu::Limits::default()),
        (
            "at most 3 workgroups per dimension",
            wgpu::Limits {
                max_compute_workgroups_per_dimension: 3,
                ..wgpu::Limits::default()
            },
        ),
    ] {
        let (device, queue) = device_with(limits);
        let p = problem(1001, [9, 5, 6], 40, 31, 0.02);
        let sampling = SampleMap::new(&p.entries, &p.basis).unwrap();
        let opts = ReconstructorOptions {
            poison_outputs: true,
            ..Default::default()
        };
        let rec = Reconstructor::with_options(&device, &queue, &p.basis, opts);
        let (gpu, gc) = rec
            .reconstruct(&p.stack, &sampling, lambda, &mut |_| {})
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let (cpu, cc) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 777).unwrap();
        assert_eq!(gc, cc, "{name}");
        compare_coefficients(&gpu, &cpu, name);
    }
}

/// The planes of a CPU stack as the GPU path's input layout: plane-major, `texels` apart.
fn planes_of(stack: &Stack) -> Vec<f32> {
    stack
        .images
        .iter()
        .flat_map(|(_, ps)| ps.iter().flat_map(|p| p.iter().copied()))
        .collect()
}

#[test]
fn owned_reconstructor_records_into_the_callers_encoder_from_gpu_planes() {
    let ctx = context();
    let lambda = Lambda {
        luminance: 0.4,
        color: 0.3,
    };
    let texels = 1031; // not a multiple of any tile
    let p = problem(texels, [7, 5, 6], 30, 41, 0.02);
    let sampling = SampleMap::new(&p.entries, &p.basis).unwrap();
    let (cpu, counts) = reconstruct_cpu(&p.basis, &p.stack, &sampling, lambda, 256).unwrap();
    assert!(
        counts[0].partial > 0,
        "the test must exercise flagged texels"
    );
    let opts = ReconstructorOptions {
        poison_outputs: true,
        ..Default::default()
    };
    // Owned: the device and queue handles are cloned, the basis is an Arc, so the
    // reconstructor is 'static and Send and can live in another thread (a render loop).
    let rec: Reconstructor = Reconstructor::with_options(
        &ctx.device,
        &ctx.queue,
        std::sync::Arc::new(p.basis.clone()),
        opts,
    );
    let handle = std::thread::spawn(move || rec);
    let rec = handle.join().unwrap();

    let problem = rec.prepare_stack(&p.stack, &sampling, lambda).unwrap();
    assert_eq!(
        problem.planes(),
        p.stack.images.iter().map(|(_, ps)| ps.len()).sum::<usize>()
    );
    let out = rec.outputs(&problem, texels).unwrap();
    let planes = storage_buffer(&ctx.device, "caller planes", &planes_of(&p.stack));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    rec.encode(&mut enc, &problem, &planes, &out).unwrap();
    ctx.queue.submit([enc.finish()]);

    // Before the flagged solves: the flags mark exactly the texels with an invalid
    // sample, and every other texel equals the CPU reference.
    let flags = read_buffer::<u32>(&ctx.device, &ctx.queue, &out.flags, texels).unwrap();
    let read = |c: usize| {
        let k = out.ranks[c];
        read_buffer::<f32>(
            &ctx.device,
            &ctx.queue,
            &out.coefficients[c],
            k * out.stride,
        )
        .unwrap()
    };
    for c in 0..3 {
        let bit = if c == 0 { FLAG_Y } else { FLAG_C };
        let data = read(c);
        let k = out.ranks[c];
        let mut nflag = 0;
        for t in 0..texels {
            let invalid = sampling.images[c]
                .iter()
                .any(|&i| btfgpu::solve::encoded(&p.stack, i, c, t).is_none());
            assert_eq!(flags[t] & bit != 0, invalid, "texel {t} channel {c}");
            if invalid {
                nflag += 1;
                continue;
            }
            let got: Vec<f32> = (0..k).map(|j| data[j * out.stride + t]).collect();
            let want: Vec<f64> = (0..k).map(|j| cpu[c][(j, t)] as f64).collect();
            assert!(rel_err(&got, &want) <= 1e-4, "texel {t} channel {c}");
        }
        assert!(nflag > 0 && nflag < texels, "channel {c}: {nflag} flagged");
    }
    // After the one readback and the exact solves: every texel.
    let fixed = rec
        .solve_flagged(&problem, &p.stack, &sampling, lambda, &out, 0)
        .unwrap();
    assert_eq!(fixed, counts);
    let gpu: [Mat<f32>; 3] = [0, 1, 2].map(|c| {
        let data = read(c);
        Mat::<f32>::from_fn(out.ranks[c], texels, |j, t| data[j * out.stride + t])
    });
    compare_coefficients(&gpu, &cpu, "recorded path");

    // Mismatches are errors, not device faults.
    let small = storage_buffer(&ctx.device, "short planes", &vec![0f32; 100]);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let e = rec.encode(&mut enc, &problem, &small, &out).unwrap_err();
    assert!(e.to_string().contains("planes buffer"), "{e}");
    let e = rec
        .outputs(&problem, problem.max_texels() + 1)
        .err()
        .expect("over the launch limit");
    assert!(e.to_string().contains("do not fit one launch"), "{e}");
}

#[test]
fn device_errors_are_returned_not_panicked() {
    let ctx = context();
    let max = ctx.device.limits().max_buffer_size;
    let e = btfgpu::gpu::scoped(&ctx.device, "allocating a huge buffer", || {
        Ok(ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("too large"),
            size: max.saturating_add(1 << 20) & !3,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        }))
    })
    .expect_err("a buffer over max_buffer_size is a device error");
    assert!(matches!(e, btfgpu::gpu::GpuError::Wgpu { .. }), "{e:?}");
    assert!(e.to_string().contains("allocating a huge buffer"), "{e}");
    // And the device still works after the caught error.
    let b = storage_buffer(&ctx.device, "fine", &[1f32, 2.0, 3.0, 4.0]);
    assert_eq!(
        read_buffer::<f32>(&ctx.device, &ctx.queue, &b, 4).unwrap(),
        vec![1.0, 2.0, 3.0, 4.0]
    );
}

#[test]
fn surface_matches_cpu_decode_at_random_texels_views_and_lights() {
    use btfgpu::formats::decode::decode_rgb_at;
    use btfgpu::gpu::surface::{SurfaceMaterial, SurfaceProbe, SurfaceQuery};
    // The limits every WebGPU device has: the material's 7 storage bindings plus the
    // probe's one are within the default 8 per stage.
    let (device, queue) = device_with(wgpu::Limits::default());
    let layout = SurfaceMaterial::layout(&device);
    let probe = SurfaceProbe::new(&device, &layout);
    let mut r = rng(4242);
    let one = DirectionSet::new(vec![Direction::from_degrees(10.0, 30.0)]);
    let two = DirectionSet::new(vec![
        Direction::from_degrees(0.0, 0.0),
        Direction::from_degrees(50.0, 90.0),
    ]);
    // Odd sizes and component counts; views and lights from different sets (the light
    // count is the row stride), and degenerate sets: one direction, two (no triangle).
    for (views, lights, w, h, k, seed) in [
        (
            DirectionSet::ubo2014(),
            DirectionSet::ubo2003(),
            37,
            23,
            [5, 3, 2],
            1u64,
        ),
        (
            DirectionSet::ubo2003(),
            DirectionSet::ubo2014(),
            1,
            1,
            [1, 2, 1],
            2,
        ),
        (one.clone(), two.clone(), 9, 4, [3, 1, 2], 3),
        (two, DirectionSet::ubo2003(), 5, 7, [2, 2, 3], 4),
    ] {
        let btf = random_btf(&views, &lights, w, h, k, Scalar::F32, seed);
        let material = SurfaceMaterial::upload(&device, &layout, &btf).unwrap();
        let mut cases = Vec::new();
        for i in 0..60 {
            let pick = |r: &mut rand::rngs::StdRng, set: &DirectionSet| {
                if i % 5 == 0 {
                    // A stored direction.
                    set.get(r.random_range(0..set.len()))
                } else {
                    // Anywhere up to 89 degrees: inside and beyond the outermost ring.
                    Direction::from_degrees(r.random::<f64>() * 89.0, r.random::<f64>() * 360.0)
                }
            };
            let (view, light) = (pick(&mut r, &btf.views), pick(&mut r, &btf.lights));
            let (x, y) = (r.random_range(0..w), r.random_range(0..h));
            cases.push((view, light, y * w + x));
        }
        let queries: Vec<SurfaceQuery> = cases
            .iter()
            .map(|&(view, light, t)| SurfaceQuery {
                uv: [
                    ((t % w) as f32 + 0.5) / w as f32,
                    ((t / w) as f32 + 0.5) / h as f32,
                ],
                view: view.to_vec().as_vec3().to_array(),
                light: light.to_vec().as_vec3().to_array(),
            })
            .collect();
        let gpu = probe
            .evaluate(&device, &queue, &material, &queries, true)
            .unwrap();
        for (q, ((view, light, t), got)) in cases.iter().zip(&gpu).enumerate() {
            let cpu = decode_rgb_at(&btf, *view, *light, SamplingRule::Interpolated).unwrap();
            let want = &cpu.data[3 * t..3 * t + 3];
            for c in 0..3 {
                let (g, e) = (got[c] as f64, want[c] as f64);
                assert!(
                    g.is_finite() && (g - e).abs() <= 2e-4 * (1.0 + e.abs()),
                    "{w}x{h} query {q} ({view:?}, {light:?}, texel {t}) channel {c}: GPU {g}, CPU {e}"
                );
            }
        }
    }
}
