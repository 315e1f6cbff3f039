//! Benchmark of the reconstruction at the paper's scale: 256 x 256 texels, 151 x 151
//! directions, rank 512 per channel, a `tac7-30` capture (672 mono + 112 rgb images). Prints
//! the end-to-end time with `--backend auto` and the WGSL multiply's GFLOP/s against faer's
//! f32 GEMM on the same shapes. Same as `btfgpu bench reconstruct`.
//!
//! `cargo bench --bench reconstruct`

fn main() {
    let b = btfgpu::bench::ReconstructBench {
        size: 256,
        rank: 512,
        device: "tac7-30".into(),
        work: std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("target/bench-data/reconstruct"),
        tiles: btfgpu::gpu::matmul::BENCH_TILES.to_vec(),
        gemm_texels: 0,
    };
    btfgpu::bench::run_reconstruct(&b).expect("benchmark");
}
