//! `btfgpu bench`: the table's rows and counts, the JSON object, the scaling outputs and
//! bad settings. Tiny shapes (timings here are not asserted, only their presence and
//! consistency).

use std::process::Command;

use btfgpu::bench::counts;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_btfgpu"));
    c.env(
        "XDG_RUNTIME_DIR",
        std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()),
    );
    c
}

fn json(args: &[&str]) -> serde_json::Value {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

#[test]
fn matmul_and_gather_rows_carry_counts_from_their_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().to_str().unwrap();
    let r = json(&[
        "bench", "matmul", "--texels", "13", "--rank", "9", "--runs", "2", "--json", "--work", w,
    ]);
    let adapter = &r["adapter"];
    assert!(
        adapter["name"].is_string(),
        "an adapter heads the report: {r}"
    );
    assert!(r["roofline"]["gemm_gflops"].as_f64().unwrap() > 0.0);
    assert!(r["roofline"]["copy_gbps"].as_f64().unwrap() > 0.0);
    let rows = r["rows"].as_array().unwrap();
    // tac7-30: 784 Y samples, 112 U/V samples; faer and each kernel the adapter has
    // (at least the chosen one, named) for each.
    let path = |p: &str| rows.iter().filter(|r| r["path"] == p).count();
    assert_eq!(path("faer"), 2, "{rows:?}");
    assert!(path("wgsl") >= 2 && path("wgsl") % 2 == 0, "{rows:?}");
    assert_eq!(path("faer") + path("wgsl"), rows.len());
    assert!(rows
        .iter()
        .filter(|r| r["path"] == "wgsl")
        .all(|r| r["kernel"].is_string()));
    for row in rows {
        let n = if row["shape"].as_str().unwrap().starts_with("Y") {
            784
        } else {
            112
        };
        let want = counts::matmul(9, n, 169);
        assert_eq!(row["work"]["flops"].as_f64(), want.flops);
        assert_eq!(row["work"]["bytes"].as_f64(), Some(want.bytes));
        let t = &row["timing"];
        assert_eq!(t["runs_s"].as_array().unwrap().len(), 2);
        let (lo, med, hi) = (
            t["min_s"].as_f64().unwrap(),
            t["median_s"].as_f64().unwrap(),
            t["max_s"].as_f64().unwrap(),
        );
        assert!(0.0 < lo && lo <= med && med <= hi, "{t}");
        let g = row["gflops"].as_f64().unwrap();
        assert!((g - want.flops.unwrap() / med / 1e9).abs() <= 1e-9 * g.max(1.0));
        assert!(row["of_limit"].as_f64().unwrap() > 0.0);
        if row["path"] == "wgsl" {
            assert!(row["vs_cpu"].as_f64().unwrap() > 0.0, "{row}");
            let clock = t["clock"].as_str().unwrap();
            assert_eq!(clock == "timestamp", adapter["timestamps"] == true);
        }
    }
    let r = json(&[
        "bench", "gather", "--texels", "7", "--runs", "1", "--json", "--work", w,
    ]);
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    // 672 mono + 112 rgb images: 1008 planes, 784 Y and 112 U/V rows.
    let want = counts::gather(49, 1008, 784, 112);
    for row in rows {
        assert_eq!(row["work"]["bytes"].as_f64(), Some(want.bytes));
        assert!(row["work"]["flops"].is_null());
    }
}

#[test]
fn table_and_cpu_only() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin()
        .args([
            "bench",
            "decode",
            "--texels",
            "5",
            "--rank",
            "3",
            "--runs",
            "1",
            "--cpu-only",
        ])
        .args(["--work", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("roofline"), "{text}");
    assert!(text.contains("adapter: none (--cpu-only)"), "{text}");
    let rows: Vec<&str> = text.lines().filter(|l| l.starts_with("decode")).collect();
    assert_eq!(rows.len(), 1, "{text}");
    assert!(rows[0].contains("5 x 5 texels, k 3 x 3"), "{text}");
}

#[test]
fn scaling_writes_json_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("s");
    let r = json(&[
        "bench",
        "scaling",
        "--texels",
        "6,9",
        "--ranks",
        "4,5",
        "--rank",
        "3",
        "--runs",
        "1",
        "--json",
        "--work",
        w.to_str().unwrap(),
    ]);
    let paths = if r["adapter"].is_null() { 1 } else { 2 };
    assert_eq!(r["by_texels"].as_array().unwrap().len(), 2 * paths, "{r}");
    assert_eq!(r["by_rank"].as_array().unwrap().len(), 2 * paths, "{r}");
    for p in r["by_texels"].as_array().unwrap() {
        assert_eq!(p["rank"], 3);
        assert!(p["seconds"].as_f64().unwrap() > 0.0);
    }
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.join("scaling.json")).unwrap()).unwrap();
    assert_eq!(saved["by_rank"], r["by_rank"]);
    let png = image::open(w.join("scaling.png")).unwrap();
    assert!(png.width() > 500 && png.height() > 200);
}

#[test]
fn bad_settings_are_clear_errors() {
    for (args, msg) in [
        (
            &["bench", "matmul", "--runs", "0"][..],
            "--runs must be at least 1",
        ),
        (
            &["bench", "matmul", "--texels", "0"][..],
            "positive texels per side",
        ),
        (
            &["bench", "decode", "--rank", "0"][..],
            "--rank must be positive",
        ),
        // Issue 19, class 2: sizes checked before anything is allocated (these panicked,
        // aborted, or silently benchmarked one texel).
        (
            &["bench", "matmul", "--texels", "1000000"][..],
            "--texels 1000000 is more than 8192",
        ),
        (
            &["bench", "matmul", "--texels", "18446744073709551615"][..],
            "is more than 8192",
        ),
        (
            &["bench", "matmul", "--rank", "1000000000"][..],
            "--rank 1000000000 is more than 4096",
        ),
        (
            &["bench", "matmul", "--runs", "4294967296"][..],
            "--runs 4294967296 is more than 1000",
        ),
        (
            &["bench", "matmul", "--texels", "8192", "--rank", "4096"][..],
            "GiB of memory",
        ),
        (
            &["bench", "scaling", "--ranks", "64,100000"][..],
            "rank 100000 is more than 4096",
        ),
        // Issue 19, class 6: the message says what the name is not.
        (
            &["bench", "matmul", "--device", "no-such-device"][..],
            "device 'no-such-device': not a device preset (tac7-30, tac7-45) and not a readable device file",
        ),
    ] {
        let out = bin().args(args).args(["--cpu-only"]).output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(msg), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// `bench fidelity` on the smallest class it allows (fabric, 4 materials of 8 x 8 texels,
/// one held out): every method scored for both presets, the Ward baseline never worse
/// than the Lambertian fit, the oracle below the simplest fit; the class is cached, so a
/// second run synthesizes nothing and scores the same; the CLI writes JSON and Markdown.
#[test]
fn fidelity_scores_every_method_and_caches_the_class() {
    use btfgpu::bench::fidelity::{self, FidelityConfig, METHODS, PRESETS};
    use btfgpu::synth::Class;
    let dir = tempfile::tempdir().unwrap();
    let config = FidelityConfig {
        materials: 4,
        held_out: 1,
        size: 8,
        components: 6,
        rank: 12,
        pairs: 120,
        backend: btfgpu::reconstruct::Backend::Cpu,
        ..FidelityConfig::quick(vec![Class::Fabric])
    };
    // Every method on one preset (the other preset is the same code with other
    // directions; the second run below covers both).
    let one = config
        .clone()
        .with_presets(&["tac7-30".to_string()])
        .unwrap();
    assert_eq!(one.presets, ["tac7-30"]);
    let mut synth_calls = 0;
    let a = fidelity::run(&one, dir.path(), &mut |stage, _, _| {
        synth_calls += usize::from(stage == "fabric")
    })
    .unwrap();
    assert!(synth_calls > 0);
    assert_eq!(a.cases.len(), 1);
    assert_eq!(a.summary.len(), METHODS.len());
    for case in &a.cases {
        assert_eq!(case.material, "fabric-04");
        assert_eq!(case.preset, "tac7-30");
        let names: Vec<&str> = case.scores.iter().map(|s| s.method.as_str()).collect();
        assert_eq!(names, METHODS);
        let r = |m: &str| case.score(m).unwrap().rel_rmse;
        for s in &case.scores {
            assert!(s.rel_rmse.is_finite() && s.rel_rmse > 0.0, "{s:?}");
            assert!(s.ssim > -1.0 && s.ssim <= 1.0, "{s:?}");
            assert!(s.flip > 0.0 && s.flip < 1.0, "{s:?}");
        }
        assert!(r("ward") <= r("lambert") * 1.001, "{case:?}");
        assert!(r("oracle") < r("lambert"), "{case:?}");
    }
    // The calibration: per preset, from the training materials only (never the held-out
    // fabric-04), the rule with the lowest geometric mean, and `btf-calibrated` is that
    // rule's reconstruction of the held-out capture.
    assert_eq!(a.calibration.len(), 1);
    for (k, case) in a.calibration.iter().zip(&a.cases) {
        assert_eq!(k.preset, case.preset);
        assert_eq!(k.materials, ["fabric-01", "fabric-02", "fabric-03"]);
        let names: Vec<&str> = k.rel_rmse.iter().map(|r| r.0.as_str()).collect();
        assert_eq!(names, fidelity::CALIBRATION_RULES);
        let best = k
            .rel_rmse
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!(
            k.rel_rmse.iter().all(|r| r.1.is_finite() && r.1 > 0.0),
            "{k:?}"
        );
        assert_eq!(k.chosen, best.0, "{k:?}");
        assert_eq!(
            case.score("btf-calibrated").unwrap().rel_rmse,
            case.score(&k.chosen).unwrap().rel_rmse,
            "{k:?} {case:?}"
        );
    }
    // The second run, of a few methods on both presets: the cached class, only those
    // methods (with the Ward baseline and the oracle), the same scores on the preset both
    // runs share.
    let mut again = 0;
    let few = config
        .clone()
        .with_methods(&["lambert".to_string(), "btf".to_string()])
        .unwrap();
    let b = fidelity::run(&few, dir.path(), &mut |stage, _, _| {
        again += usize::from(stage == "fabric")
    })
    .unwrap();
    assert_eq!(again, 0, "the class was synthesized again");
    assert_eq!(b.summary.len(), PRESETS.len() * 4);
    let presets: Vec<&str> = b.cases.iter().map(|c| c.preset.as_str()).collect();
    assert_eq!(presets, PRESETS);
    for (x, y) in a.cases.iter().zip(&b.cases) {
        let names: Vec<&str> = y.scores.iter().map(|s| s.method.as_str()).collect();
        assert_eq!(names, ["btf", "ward", "lambert", "oracle"]);
        for t in &y.scores {
            let s = x.score(&t.method).unwrap();
            assert_eq!(s.rel_rmse, t.rel_rmse, "{s:?} {t:?}");
        }
    }
    let e = config
        .clone()
        .with_methods(&["btf-nosuch".to_string()])
        .unwrap_err();
    assert!(e.contains("btf-nosuch") && e.contains("btf-w-lum"), "{e}");
    let e = config
        .clone()
        .with_presets(&["tac7-99".to_string()])
        .unwrap_err();
    assert!(e.contains("tac7-99") && e.contains("tac7-45"), "{e}");
    let md = fidelity::markdown(&b);
    assert!(md.contains("| fabric | tac7-45 | ward |"), "{md}");
    assert!(md.contains("`tac7-30` and `tac7-45` captures"), "{md}");
    let md_one = fidelity::markdown(&a);
    assert!(md_one.contains("; `tac7-30` captures"), "{md_one}");
    assert!(!md_one.contains("| tac7-45 |"), "{md_one}");
    // The figure: a PNG of the means.
    let png = dir.path().join("fidelity.png");
    btfgpu::figure::fidelity_plot(&b, &png).unwrap();
    assert!(image::open(&png).unwrap().width() > 1000);
    // The prior curve: one point per side and component count, on the cached class.
    let points =
        fidelity::prior_curve(&config, &[4, 8], &[3, 6], dir.path(), &mut |_, _, _| {}).unwrap();
    assert_eq!(points.len(), 4);
    for (p, (side, k)) in points.iter().zip([(4, 3), (4, 6), (8, 3), (8, 6)]) {
        assert_eq!(
            (p.side, p.texels, p.components),
            (side, side * side, k),
            "{p:?}"
        );
        assert_eq!(p.rank, (3 * k).min(config.rank), "{p:?}");
        assert!(p.rel_rmse.is_finite() && p.rel_rmse > 0.0, "{p:?}");
        assert!(
            p.oracle_rel_rmse.is_finite() && p.oracle_rel_rmse > 0.0,
            "{p:?}"
        );
    }
    let curve_png = dir.path().join("curve.png");
    btfgpu::figure::prior_curve_plot(&points, &curve_png).unwrap();
    assert!(image::open(&curve_png).unwrap().width() > 1000);
    assert!(fidelity::curve_markdown(&points).contains("| fabric | 16 (4 x 4) | 3 |"));
    // Sizes beyond the class are refused, naming the bound.
    let e = fidelity::prior_curve(&config, &[9], &[3], dir.path(), &mut |_, _, _| {}).unwrap_err();
    assert!(e.to_string().contains("1..=8"), "{e}");
    // Bad sizes are refused before anything runs.
    let bad = FidelityConfig {
        materials: 2,
        ..config.clone()
    };
    let e = fidelity::run(&bad, dir.path(), &mut |_, _, _| {}).unwrap_err();
    assert!(e.to_string().contains("at least 2 must train"), "{e}");
}

/// The CLI's `bench fidelity` refuses a work folder that is a file, naming it.
#[test]
fn fidelity_cli_names_a_bad_work_folder() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("f");
    std::fs::write(&file, b"x").unwrap();
    let out = bin()
        .args([
            "bench", "fidelity", "--quick", "--class", "fabric", "--work",
        ])
        .arg(&file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&*file.to_string_lossy()), "{err}");
    // Issue 19, class 6: every stage with a work folder says what is wrong with it (it
    // used to print "File exists (os error 17)").
    for stage in ["reconstruct", "scaling"] {
        let out = bin()
            .args([
                "bench",
                stage,
                "--cpu-only",
                "--texels",
                "8",
                "--rank",
                "4",
                "--work",
            ])
            .arg(&file)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{stage}: {err}");
        assert!(
            err.contains(&*file.to_string_lossy()) && err.contains("a regular file, not a folder"),
            "{stage}: {err}"
        );
    }
}

/// `bench fidelity --methods` (and `--presets`) with an unknown name is a clear error naming
/// the known ones, before any work.
#[test]
fn fidelity_cli_refuses_an_unknown_method() {
    let dir = tempfile::tempdir().unwrap();
    for (flag, value, named, known) in [
        ("--methods", "btf,nosuch", "'nosuch'", "btf-cv-rows"),
        ("--presets", "tac7-30,tac9", "'tac9'", "tac7-45"),
    ] {
        let out = bin()
            .args(["bench", "fidelity", "--quick", flag, value, "--work"])
            .arg(dir.path().join("w"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(flag) && err.contains(named) && err.contains(known),
            "{err}"
        );
        assert!(!dir.path().join("w").exists());
    }
}

/// `bench reconstruct` times the paper's method, the default and the carrier
/// reconstructions (closed-form and lobe-refined carrier) side by side on the same capture,
/// each later one with its ratio to the paper's method; the carriers' residual bases are
/// written beside the class basis.
#[test]
fn bench_reconstruct_times_the_carrier_beside_the_paper_and_the_default() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("w");
    let out = bin()
        .args([
            "bench",
            "reconstruct",
            "--cpu-only",
            "--texels",
            "9",
            "--rank",
            "5",
            "--runs",
            "1",
            "--json",
            "--work",
        ])
        .arg(&work)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    let shapes: Vec<&str> = rows.iter().map(|r| r["shape"].as_str().unwrap()).collect();
    assert_eq!(rows.len(), 4, "{shapes:?}");
    assert!(shapes[0].contains("paper's method"), "{shapes:?}");
    assert!(shapes[1].contains("default"), "{shapes:?}");
    assert!(shapes[2].contains("carrier"), "{shapes:?}");
    assert!(shapes[3].contains("lobe-refined carrier"), "{shapes:?}");
    assert!(rows[0]["vs_paper"].is_null());
    for r in &rows[1..] {
        let ratio = r["vs_paper"].as_f64().unwrap();
        let t = r["timing"]["median_s"].as_f64().unwrap();
        let paper = rows[0]["timing"]["median_s"].as_f64().unwrap();
        assert!((ratio - t / paper).abs() < 1e-9 * ratio.max(1.0), "{r}");
    }
    let basis =
        btfgpu::basis::Basis::residual_of_file(&work.join("random-k5.residual.basis")).unwrap();
    assert_eq!(basis.unwrap().carrier, btfgpu::residual::LINEAR_NORMALS);
    let lobe = btfgpu::basis::Basis::residual_of_file(&work.join("random-k5.lobe.basis")).unwrap();
    assert_eq!(lobe.unwrap().carrier, btfgpu::residual::WARD_LOBE);
}
