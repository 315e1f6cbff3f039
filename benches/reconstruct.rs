//! Benchmark of the reconstruction at the paper's scale: 256 x 256 texels, 151 x 151
//! directions, rank 512 per channel, a `tac7-30` capture (672 mono + 112 rgb images), end
//! to end with a given lambda on the CPU and the GPU adapter, and the multiply on the
//! same shapes (WGSL and faer). The same as `btfgpu bench reconstruct --texels 256 --rank
//! 512` followed by `btfgpu bench matmul --rank 512`.
//!
//! `cargo bench --bench reconstruct`

fn main() {
    let cfg = btfgpu::bench::Config {
        stages: vec![btfgpu::bench::Stage::Reconstruct],
        texels: Some(vec![256]),
        rank: Some(512),
        work: std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("target/bench-data/reconstruct"),
        ..Default::default()
    };
    let mut progress = |m: &str| eprintln!("bench: {m}");
    let report = btfgpu::bench::run(&cfg, &mut progress).expect("benchmark");
    print!("{report}");
    let cfg = btfgpu::bench::Config {
        stages: vec![btfgpu::bench::Stage::Matmul],
        rank: Some(512),
        ..cfg
    };
    let report = btfgpu::bench::run(&cfg, &mut progress).expect("benchmark");
    print!("{report}");
}
