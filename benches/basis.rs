//! Benchmark at the paper's scale: a class basis from 11 materials of 151 x 151 directions,
//! 400 x 400 texels and 100 components per channel (random factors, half precision), to
//! rank 512 per channel.
//!
//! `cargo bench --bench basis [-- MATERIALS TEXELS_PER_SIDE COMPONENTS RANK]`. The
//! materials are written once to `target/bench-data/` and reused; the basis is learned by
//! the real binary with `--verbose`, which reports time and peak memory.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use btfgpu::directions::DirectionSet;
use btfgpu::formats::dfmf::{Channel, FactorizedBtf};
use btfgpu::formats::Scalar;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

fn random_factors(n: usize, seed: u64, scale: f64) -> Vec<f64> {
    // Chunks with their own seeded generators, so generation runs in parallel.
    let chunk = 1 << 16;
    let mut v = vec![0.0; n];
    v.par_chunks_mut(chunk).enumerate().for_each(|(i, c)| {
        let mut r = rand::rngs::StdRng::seed_from_u64(
            seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        for x in c {
            *x = Scalar::F16.round(scale * (r.random::<f64>() - 0.5));
        }
    });
    v
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let count = args.first().copied().unwrap_or(11);
    let size = args.get(1).copied().unwrap_or(400);
    let comps = args.get(2).copied().unwrap_or(100);
    let rank = args.get(3).copied().unwrap_or(512);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&root).unwrap();
    let set = DirectionSet::ubo2014();
    let rows = set.len() * set.len();
    let mut files = Vec::new();
    let t = Instant::now();
    for m in 0..count {
        let path = root.join(format!(
            "random{:02}_W{size}xH{size}_L151xV151_C{comps}.btf",
            m + 1
        ));
        if !path.is_file() {
            let channels = (0..3u64)
                .map(|c| {
                    let seed = 1000 * m as u64 + c;
                    Channel {
                        scalar: Scalar::F16,
                        components: comps,
                        sigma: vec![1.0; comps],
                        u: random_factors(rows * comps, seed, 1.0),
                        sxv: random_factors(size * size * comps, seed + 500, 1.0),
                    }
                })
                .collect();
            FactorizedBtf::model11(&set, &set, size, size, channels)
                .write(&path)
                .unwrap();
        }
        files.push(path);
    }
    eprintln!(
        "{count} materials ready in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let bin = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/release/btfgpu");
    assert!(
        bin.is_file(),
        "build the binary first: cargo build --release"
    );
    let out = root.join("bench.basis");
    let t = Instant::now();
    let status = Command::new(&bin)
        .args(["basis", "--verbose", "--rank", &rank.to_string(), "--out"])
        .arg(&out)
        .args(&files)
        .status()
        .unwrap();
    assert!(status.success());
    println!(
        "basis: {count} materials, 151x151 directions, {size}x{size} texels, {comps} components -> rank {rank}: {:.1} s wall",
        t.elapsed().as_secs_f64()
    );
}
