//! Benchmark: `btfgpu compress` of a dense 151 x 151 capture of 128 x 128 texels (22,801
//! RGB float EXR images, 4.5 GB of f32 pixels), the scale.
//!
//! `cargo bench --bench compress [-- COMPONENTS [SIZE]]`. The capture (the built-in example
//! material) is written once to `target/bench-data/` and reused; the compression runs as
//! the real binary with `--verbose`, which reports its time and peak memory.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use btfgpu::capture::{CaptureWriter, Kind};
use btfgpu::example::ExampleMaterial;
use btfgpu::formats::Scalar;
use rayon::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let components: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(32);
    let size: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(128);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&root).unwrap();
    let cap = root.join(format!("dense-ubo2014-{size}"));
    if !cap.join("manifest.json").is_file() {
        let _ = std::fs::remove_dir_all(&cap);
        let t = Instant::now();
        let mat = ExampleMaterial::new(size);
        let (views, lights) = (mat.views().clone(), mat.lights().clone());
        let nl = lights.len();
        let rows = views.len() * nl;
        let mut w = CaptureWriter::new(&cap, size, size, Scalar::F32).unwrap();
        (0..rows).into_par_iter().for_each(|row| {
            let img = mat.rgb_image(views.get(row / nl), lights.get(row % nl));
            w.write_file(&format!("img-{row:05}.exr"), Kind::Rgb, &img)
                .unwrap();
        });
        for row in 0..rows {
            w.push_entry(
                &format!("img-{row:05}.exr"),
                Kind::Rgb,
                views.get(row / nl),
                lights.get(row % nl),
            );
        }
        w.finish().unwrap();
        eprintln!(
            "wrote {rows} images of {size} x {size} in {:.1} s",
            t.elapsed().as_secs_f64()
        );
    }
    let out = root.join(format!("dense-ubo2014-{size}-c{components}.btf"));
    let bin = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/release/btfgpu");
    assert!(
        bin.is_file(),
        "build the binary first: cargo build --release"
    );
    let t = Instant::now();
    let status = Command::new(&bin)
        .args([
            "compress",
            cap.to_str().unwrap(),
            "--components",
            &components.to_string(),
            "--verbose",
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    println!(
        "compress 151x151 directions, {size}x{size} texels, {components} components: {:.1} s wall",
        t.elapsed().as_secs_f64()
    );
}
