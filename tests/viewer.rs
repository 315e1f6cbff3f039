//! The viewer example (`examples/viewer/`) end to end: built here, run under Xvfb
//! (`xvfb-run`) on whatever Vulkan adapter is present (Mesa lavapipe in CI) with
//! `--screenshot`, its screenshot's centre compared with `btfgpu render --interpolate` of
//! the same view and light, and the light, the shape and the error view checked to change
//! what it shows. Bad input fails with a message naming it. Skips, saying why, only where
//! `xvfb-run` or a Vulkan adapter is missing on a developer's machine; where the `CI`
//! environment variable is set (`.ci/run` sets it; CI installs both), a missing one fails
//! the test, so a broken viewer setup cannot pass CI unnoticed.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use btfgpu::compress::{compress, CompressParams};
use btfgpu::directions::DirectionSet;
use btfgpu::example::ExampleMaterial;
use btfgpu::formats::dfmf::FactorizedBtf;
use common::*;
use glam::DVec3;

/// The window of every run (small: lavapipe shades it on the CPU).
const W: u32 = 480;
const H: u32 = 360;
/// The field of view of the comparisons: narrow (the camera far away), so that every
/// compared pixel's own view direction is within 0.6 degrees of the render's single one.
const FOV: f64 = 2.0;

/// Why the viewer cannot run here, if it cannot.
fn missing() -> Option<String> {
    let xvfb = Command::new("sh")
        .args(["-c", "command -v xvfb-run"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !xvfb {
        return Some("xvfb-run is not installed (Debian: xvfb)".into());
    }
    if let Err(e) = btfgpu::gpu::GpuContext::new(btfgpu::gpu::AdapterChoice::Any) {
        return Some(format!(
            "no Vulkan adapter ({e}; Debian: mesa-vulkan-drivers)"
        ));
    }
    None
}

/// Whether the test cannot run here: prints why and returns true on a developer's machine,
/// fails where `CI` is set (to anything but empty, `0` or `false`).
fn skip() -> bool {
    let Some(why) = missing() else {
        return false;
    };
    let ci = std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "0" && v != "false");
    assert!(!ci, "CI is set, so the viewer test must run, but {why}");
    eprintln!("SKIPPED: {why}");
    true
}

/// Builds the example in this test's profile and returns its path.
fn viewer_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    // target/<profile>/deps/viewer-HASH -> target/<profile>/examples/viewer
    let profile_dir = exe.parent().unwrap().parent().unwrap().to_path_buf();
    let release = profile_dir.file_name().is_some_and(|n| n == "release");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "--example", "viewer"])
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    if release {
        cmd.arg("--release");
    }
    let out = cmd.output().expect("run cargo build --example viewer");
    assert!(
        out.status.success(),
        "cargo build --example viewer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bin = profile_dir.join("examples").join("viewer");
    assert!(bin.is_file(), "{} was not built", bin.display());
    bin
}

/// Runs the viewer under Xvfb with `args`.
fn run_viewer(bin: &Path, args: &[&str]) -> Output {
    let xdg = std::env::temp_dir().join(format!("xdg-runtime-viewer-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&xdg);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&xdg, std::fs::Permissions::from_mode(0o700));
    }
    Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x720x24"])
        .arg(bin)
        .args(args)
        .env("XDG_RUNTIME_DIR", &xdg)
        .output()
        .expect("run xvfb-run")
}

/// A screenshot of the viewer with `extra` arguments; prints its frame-time line.
fn screenshot(bin: &Path, dir: &Path, name: &str, files: &[&Path], extra: &[&str]) -> Rgb {
    let out = dir.join(format!("{name}.png"));
    let size = format!("{W}x{H}");
    let mut args: Vec<&str> = files.iter().map(|p| p.to_str().unwrap()).collect();
    let fov = FOV.to_string();
    args.extend([
        "--screenshot",
        out.to_str().unwrap(),
        "--frames",
        "2",
        "--size",
        &size,
        "--fov",
        &fov,
    ]);
    args.extend(extra);
    let o = run_viewer(bin, &args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "viewer {args:?} failed ({}): {stdout}{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let line = stdout
        .lines()
        .find(|l| l.starts_with("frame time: "))
        .unwrap_or_else(|| panic!("no frame time printed: {stdout}"));
    eprintln!("{name}: {line}");
    read_png(&out)
}

/// An 8-bit RGB image.
struct Rgb {
    w: usize,
    h: usize,
    data: Vec<u8>,
}

impl Rgb {
    fn at(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.w + x);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

fn read_png(path: &Path) -> Rgb {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    Rgb {
        w: img.width() as usize,
        h: img.height() as usize,
        data: img.into_raw(),
    }
}

/// The viewer's camera (examples/viewer/render.rs, `camera`): at distance 1.18 /
/// tan(fov / 2) along the view direction, looking at the origin; right = (-sin phi,
/// cos phi, 0), up = right x forward. Returns the plane point (z = 0) a pixel centre sees.
fn plane_hit(view: (f64, f64), x: usize, y: usize) -> Option<(f64, f64)> {
    let (t, p) = (view.0.to_radians(), view.1.to_radians());
    let dir = DVec3::new(p.cos() * t.sin(), p.sin() * t.sin(), t.cos());
    let tan = (FOV.to_radians() / 2.0).tan();
    let eye = dir * (1.18 / tan);
    let forward = -dir;
    let right = DVec3::new(-p.sin(), p.cos(), 0.0);
    let up = right.cross(forward);
    let nx = (x as f64 + 0.5) / W as f64 * 2.0 - 1.0;
    let ny = 1.0 - (y as f64 + 0.5) / H as f64 * 2.0;
    let ray = (forward + right * (nx * tan * W as f64 / H as f64) + up * (ny * tan)).normalize();
    if ray.z >= 0.0 {
        return None;
    }
    let hit = eye + ray * (-eye.z / ray.z);
    (hit.x.abs() < 1.0 && hit.y.abs() < 1.0).then_some((hit.x, hit.y))
}

/// Compares the screenshot's centre (a box of 200 x 180 pixels below the overlay) with
/// the render of the same view and light at the texel each pixel sees; returns (pixels
/// compared, largest channel difference, share of channel values off by more than 2).
fn compare_centre(shot: &Rgb, render: &Rgb, view: (f64, f64)) -> (usize, u8, f64) {
    assert_eq!((shot.w, shot.h), (W as usize, H as usize));
    let (mut n, mut worst, mut over) = (0usize, 0u8, 0usize);
    for y in (H as usize / 2 - 80)..(H as usize / 2 + 100) {
        for x in (W as usize / 2 - 100)..(W as usize / 2 + 100) {
            let Some((px, py)) = plane_hit(view, x, y) else {
                continue;
            };
            // Texel coordinates (u along the columns, v down the rows).
            let u = (px + 1.0) / 2.0 * render.w as f64;
            let v = (1.0 - py) / 2.0 * render.h as f64;
            // Pixels within a tenth of a texel of a texel edge could round either way.
            let near_edge = |c: f64| (c - c.round()).abs() < 0.1;
            if near_edge(u) || near_edge(v) {
                continue;
            }
            let (tx, ty) = (u as usize, v as usize);
            let (a, b) = (shot.at(x, y), render.at(tx, ty));
            for c in 0..3 {
                let d = a[c].abs_diff(b[c]);
                worst = worst.max(d);
                over += usize::from(d > 2);
            }
            n += 1;
        }
    }
    (n, worst, over as f64 / (3 * n.max(1)) as f64)
}

/// A 16 x 16 material: the library's example (spatially varying Ward lobes with bumps) on
/// the UBO2003 directions, compressed to 8 components.
fn material(dir: &Path) -> PathBuf {
    let (views, lights) = (DirectionSet::ubo2003(), DirectionSet::ubo2003());
    let mut mat = ExampleMaterial::with_directions(16, views.clone(), lights.clone());
    let params = CompressParams {
        components: 8,
        ..CompressParams::default()
    };
    let channels = compress(&mut mat, &params, &mut |_| {}).unwrap();
    let mut btf = FactorizedBtf::model11(&views, &lights, 16, 16, channels);
    btf.header.cosine_flag = true;
    let path = dir.join("material.btf");
    btf.write(&path).unwrap();
    path
}

#[test]
fn viewer_screenshot_matches_render_and_follows_the_light() {
    if skip() {
        return;
    }
    let dir = scratch("viewer");
    let bin = viewer_binary();
    let btf = material(&dir);
    let b = btf.to_str().unwrap();
    // Top-down and oblique, each against `btfgpu render --interpolate` (CPU decode).
    // Tolerance: at most 1% of channel values more than 2 levels (of 255) off and none
    // more than 4 (measured on lavapipe: at most 2). Sources of difference: f32 on the GPU against the CPU's f64 (a level
    // of rounding at most), and each pixel's own view direction, up to 0.6 degrees from
    // the render's at the box's corners, which moves the interpolation weights.
    let light = (40.0, 30.0);
    let mut last = None;
    for (name, view) in [("top", (0.0, 270.0)), ("oblique", (45.0, 300.0))] {
        let (vs, ls) = (
            format!("{},{}", view.0, view.1),
            format!("{},{}", light.0, light.1),
        );
        let shot = screenshot(&bin, &dir, name, &[&btf], &["--view", &vs, "--light", &ls]);
        let ref_png = dir.join(format!("{name}-render.png"));
        btfgpu_ok(&[
            "render",
            b,
            "--view",
            &vs,
            "--light",
            &ls,
            "--interpolate",
            "--backend",
            "cpu",
            "--out",
            ref_png.to_str().unwrap(),
        ]);
        let render = read_png(&ref_png);
        let (n, worst, over) = compare_centre(&shot, &render, view);
        eprintln!(
            "{name}: {n} pixels compared, largest difference {worst}, {:.3}% over 2 levels",
            over * 100.0
        );
        assert!(n > 5000, "{name}: only {n} pixels compared");
        assert!(over <= 0.01 && worst <= 4, "{name}: {worst} levels, {over}");
        last = Some(shot);
    }
    // Another light: the same view looks different.
    let oblique = last.unwrap();
    let moved = screenshot(
        &bin,
        &dir,
        "moved",
        &[&btf],
        &["--view", "45,300", "--light", "40,210"],
    );
    let diff: f64 = oblique
        .data
        .iter()
        .zip(&moved.data)
        .map(|(a, b)| a.abs_diff(*b) as f64)
        .sum::<f64>()
        / oblique.data.len() as f64;
    eprintln!("moving the light: mean difference {diff:.2} levels");
    assert!(
        diff > 2.0,
        "moving the light changed the image by {diff} levels only"
    );
    // The sphere shows the material at the centre (not the background).
    let sphere = screenshot(&bin, &dir, "sphere", &[&btf], &["--shape", "sphere"]);
    let bg = sphere.at(W as usize / 2, H as usize - 2);
    let c = sphere.at(W as usize / 2, H as usize / 2);
    assert_ne!(c, bg, "the sphere's centre shows the background");
    // The error view of a file against itself is zero: the colormap's bottom.
    let err = screenshot(&bin, &dir, "error", &[&btf, &btf], &["--channel", "error"]);
    let e = err.at(W as usize / 2, H as usize / 2);
    let viridis0 = [68u8, 1, 84];
    assert!(
        (0..3).all(|i| e[i].abs_diff(viridis0[i]) <= 3),
        "error view of a file against itself: {e:?}"
    );
}

#[test]
fn viewer_refuses_bad_input_with_a_message() {
    if skip() {
        return;
    }
    let bin = viewer_binary();
    let dir = scratch("viewer-bad");
    let absent = dir.join("absent.btf");
    let o = run_viewer(&bin, &[absent.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("absent.btf") && !err.contains("panicked"),
        "{err}"
    );
    let junk = dir.join("junk.btf");
    std::fs::write(&junk, b"not a btf").unwrap();
    let o = run_viewer(&bin, &[junk.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("junk.btf") && !err.contains("panicked"),
        "{err}"
    );
    for bad in ["45", "a,b", "95,0", "45,inf"] {
        let o = run_viewer(&bin, &[junk.to_str().unwrap(), "--view", bad]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "--view {bad}: {err}");
        assert!(err.contains("--view") && !err.contains("panicked"), "{err}");
    }
}

#[test]
fn viewer_reconstructs_a_capture_on_its_own_device() {
    if skip() {
        return;
    }
    let bin = viewer_binary();
    let dir = scratch("viewer-capture");
    let d = |p: &str| dir.join(p).to_str().unwrap().to_string();
    btfgpu_ok(&[
        "synth",
        "--class",
        "leather",
        "--count",
        "2",
        "--size",
        "8x8",
        "--directions",
        "ubo2003",
        "--components",
        "6",
        "--seed",
        "5",
        "--out",
        &d("class"),
    ]);
    btfgpu_ok(&[
        "basis",
        "--out",
        &d("class.basis"),
        &d("class/leather-01.btf"),
    ]);
    btfgpu_ok(&[
        "capture",
        "--material",
        &d("class/leather-02.json"),
        "--device",
        "tac7-30",
        "--out",
        &d("capture"),
    ]);
    // The truth first, the reconstruction second, shown as its error against the truth.
    let shot = d("rec.png");
    let size = format!("{W}x{H}");
    let o = run_viewer(
        &bin,
        &[
            &d("class/leather-02.btf"),
            "--capture",
            &d("capture"),
            "--basis",
            &d("class.basis"),
            "--lambda",
            "10,1",
            "--file",
            "2",
            "--channel",
            "error",
            "--size",
            &size,
            "--screenshot",
            &shot,
            "--frames",
            "1",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("reconstructed") && err.contains("viewer's device"),
        "{err}"
    );
    let img = read_png(Path::new(&shot));
    // The reconstruction is not the truth: the error view is not all the colormap's
    // bottom over the plane.
    let viridis0 = [68u8, 1, 84];
    let off = (H as usize / 2 - 40..H as usize / 2 + 60)
        .flat_map(|y| (W as usize / 2 - 60..W as usize / 2 + 60).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let p = img.at(x, y);
            (0..3).any(|i| p[i].abs_diff(viridis0[i]) > 6)
        })
        .count();
    assert!(
        off > 100,
        "the reconstruction's error view is flat ({off} pixels off)"
    );
}
