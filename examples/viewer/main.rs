//! btfgpu viewer: an interactive look at BTFs, built on the library's public API only.
//!
//! It opens `.btf` files, or a capture and a class basis that it reconstructs on its own
//! device (`btfgpu::gpu::Reconstructor`), uploads each material once
//! (`btfgpu::gpu::surface::SurfaceMaterial`) and shades a plane or a sphere with the BTF
//! evaluated per pixel, at that pixel's own view and light directions, interpolated
//! between the stored ones (barycentric, 3 x 3 rows). This file owns the command line,
//! the loading and the window loop; `render.rs` the GPU side, `overlay.rs` the text.
//!
//! ```text
//! cargo run --release --example viewer -- REF.btf [MORE.btf ...]
//!     [--capture CAPDIR --basis CLASS.basis [--lambda auto|LY,LC]]
//!     [--shape plane|sphere] [--view T,P] [--light T,P] [--fov DEG] [--exposure E]
//!     [--channel rgb|y|u|v|error] [--file N] [--size WxH] [--screenshot OUT.png [--frames N]]
//! ```
//!
//! Mouse: drag moves the light, right-drag (or shift-drag) orbits the camera. Keys: 1-9
//! and Tab pick the file, R Y U V E the channel view (E: luminance error against the
//! first file), Space plane/sphere, + and - the exposure, [ and ] the error scale, Esc
//! quits. `--screenshot` renders `--frames` frames without interaction, writes the last
//! one as a PNG, prints the frame time and exits.

mod overlay;
mod render;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use btfgpu::basis::Basis;
use btfgpu::capture::Capture;
use btfgpu::directions::SamplingRule;
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::Scalar;
use btfgpu::gpu::Reconstructor;
use btfgpu::solve::{AutoLambda, Lambda, LambdaSetting, SampleMap};
use winit::application::ApplicationHandler;
use winit::event::{ElementState, MouseButton, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{Key, ModifiersState, NamedKey};
use winit::window::{Window, WindowId};

use render::{Renderer, View, CHANNELS};

const USAGE: &str = "usage: viewer FILE.btf [FILE.btf ...] [--capture CAPDIR --basis CLASS.basis [--lambda auto|LY,LC]]
              [--shape plane|sphere] [--view T,P] [--light T,P] [--fov DEG] [--exposure E]
              [--channel rgb|y|u|v|error] [--file N] [--size WxH] [--screenshot OUT.png [--frames N]]
  --file N       the file shown first (1-based; a reconstruction comes after the .btf files)
  --view T,P     camera direction from the object (zenith, azimuth in degrees; default 45,270)
  --light T,P    direction towards the light (default 45,200)
  --screenshot   render --frames frames (default 10) without interaction, write the last as
                 a PNG, print the frame time, exit";

/// A usage error (exit status 2) or a failure (1).
enum Failure {
    Usage(String),
    Run(String),
}

/// The command line.
struct Args {
    files: Vec<PathBuf>,
    capture: Option<PathBuf>,
    basis: Option<PathBuf>,
    lambda: LambdaSetting,
    view: View,
    size: (u32, u32),
    screenshot: Option<PathBuf>,
    frames: usize,
}

fn parse_angles(flag: &str, s: &str, max_theta: f64) -> Result<(f64, f64), Failure> {
    let bad = || {
        Failure::Usage(format!(
            "{flag} expects THETA,PHI in degrees with 0 <= THETA <= {max_theta} (e.g. 45,270), got {s:?}"
        ))
    };
    let (t, p) = s.split_once(',').ok_or_else(bad)?;
    let t: f64 = t.trim().parse().map_err(|_| bad())?;
    let p: f64 = p.trim().parse().map_err(|_| bad())?;
    if !(0.0..=max_theta).contains(&t) || !p.is_finite() {
        return Err(bad());
    }
    Ok((t, p))
}

fn parse_number(flag: &str, s: &str, lo: f64, hi: f64) -> Result<f64, Failure> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x >= lo && x <= hi => Ok(x),
        _ => Err(Failure::Usage(format!(
            "{flag} expects a number from {lo} to {hi}, got {s:?}"
        ))),
    }
}

fn parse_args(argv: Vec<String>) -> Result<Args, Failure> {
    let mut a = Args {
        files: Vec::new(),
        capture: None,
        basis: None,
        lambda: LambdaSetting::Auto(AutoLambda::default()),
        view: View {
            file: 0,
            channel: 0,
            shape: 0,
            camera: (45.0, 270.0),
            light: (45.0, 200.0),
            fov: 40.0,
            exposure: 1.0,
            error_scale: 0.1,
        },
        size: (1280, 720),
        screenshot: None,
        frames: 10,
    };
    let mut it = argv.into_iter();
    while let Some(arg) = it.next() {
        if !arg.starts_with("--") {
            a.files.push(PathBuf::from(arg));
            continue;
        }
        if arg == "--help" {
            println!("{USAGE}");
            std::process::exit(0);
        }
        let value = it
            .next()
            .ok_or_else(|| Failure::Usage(format!("{arg} needs a value")))?;
        match arg.as_str() {
            "--capture" => a.capture = Some(value.into()),
            "--basis" => a.basis = Some(value.into()),
            "--lambda" if value == "auto" => {}
            "--lambda" => {
                let (l, c) = value
                    .split_once(',')
                    .and_then(|(l, c)| Some((l.trim().parse().ok()?, c.trim().parse().ok()?)))
                    .ok_or_else(|| {
                        Failure::Usage(format!("--lambda expects auto or LY,LC, got {value:?}"))
                    })?;
                a.lambda = LambdaSetting::Given(Lambda {
                    luminance: l,
                    color: c,
                });
            }
            "--shape" => {
                a.view.shape = match value.as_str() {
                    "plane" => 0,
                    "sphere" => 1,
                    _ => {
                        return Err(Failure::Usage(format!(
                            "--shape expects plane or sphere, got {value:?}"
                        )))
                    }
                }
            }
            "--view" => a.view.camera = parse_angles(&arg, &value, 89.0)?,
            "--light" => a.view.light = parse_angles(&arg, &value, 90.0)?,
            "--fov" => a.view.fov = parse_number(&arg, &value, 1.0, 120.0)?,
            "--exposure" => a.view.exposure = parse_number(&arg, &value, 1e-6, 1e6)? as f32,
            "--channel" => {
                a.view.channel = match value.to_ascii_lowercase().as_str() {
                    "rgb" => 0,
                    "y" => 1,
                    "u" => 2,
                    "v" => 3,
                    "error" => 4,
                    _ => {
                        return Err(Failure::Usage(format!(
                            "--channel expects rgb, y, u, v or error, got {value:?}"
                        )))
                    }
                }
            }
            "--size" => {
                let bad = || Failure::Usage(format!("--size expects WxH, got {value:?}"));
                let (w, h) = value.split_once(['x', 'X']).ok_or_else(bad)?;
                let w: u32 = w.trim().parse().map_err(|_| bad())?;
                let h: u32 = h.trim().parse().map_err(|_| bad())?;
                if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
                    return Err(bad());
                }
                a.size = (w, h);
            }
            "--file" => a.view.file = parse_number(&arg, &value, 1.0, 1e6)? as usize - 1,
            "--screenshot" => a.screenshot = Some(value.into()),
            "--frames" => a.frames = parse_number(&arg, &value, 1.0, 100000.0)? as usize,
            _ => return Err(Failure::Usage(format!("unknown option {arg}"))),
        }
    }
    if a.capture.is_some() != a.basis.is_some() {
        return Err(Failure::Usage(
            "--capture and --basis go together (a capture is reconstructed with a basis)".into(),
        ));
    }
    if a.files.is_empty() && a.capture.is_none() {
        return Err(Failure::Usage(
            "nothing to show: give .btf files, or --capture and --basis".into(),
        ));
    }
    let count = a.files.len() + usize::from(a.capture.is_some());
    if a.view.file >= count {
        return Err(Failure::Usage(format!(
            "--file {} is beyond the {count} given",
            a.view.file + 1
        )));
    }
    Ok(a)
}

/// What the viewer shows before the GPU is up: the files read, the reconstruction's
/// inputs opened (so a bad path fails before a window opens).
struct Inputs {
    btfs: Vec<(String, FactorizedBtf)>,
    reconstruct: Option<(String, Basis, Capture, LambdaSetting)>,
}

fn name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

fn load(args: &Args) -> Result<Inputs, Failure> {
    let mut btfs = Vec::new();
    for path in &args.files {
        if !path.is_file() {
            return Err(Failure::Run(format!(
                "{}: no such file (expected a .btf)",
                path.display()
            )));
        }
        let btf = FactorizedBtf::read(path)
            .map_err(|e| Failure::Run(format!("{}: {e}", path.display())))?;
        btfs.push((name_of(path), btf));
    }
    let reconstruct = match (&args.capture, &args.basis) {
        (Some(c), Some(b)) => {
            let basis =
                Basis::load(b).map_err(|e| Failure::Run(format!("{}: {e}", b.display())))?;
            let capture =
                Capture::open(c).map_err(|e| Failure::Run(format!("{}: {e}", c.display())))?;
            Some((
                format!("{} (reconstructed)", name_of(c)),
                basis,
                capture,
                args.lambda,
            ))
        }
        _ => None,
    };
    Ok(Inputs { btfs, reconstruct })
}

/// Reconstructs a capture on the viewer's own device with the library's public pieces:
/// the sampling, the loaded images, the weights, then the GPU reconstructor.
fn reconstruct_on(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    basis: &Basis,
    capture: &Capture,
    setting: LambdaSetting,
) -> Result<FactorizedBtf, String> {
    let t = Instant::now();
    let dir = capture.dir.display().to_string();
    let sampling = SampleMap::with_rule(&capture.manifest.images, basis, SamplingRule::default())
        .map_err(|e| format!("{dir}: {e}"))?;
    let stack = btfgpu::reconstruct::load_stack(capture).map_err(|e| format!("{dir}: {e}"))?;
    let (lambda, _) = btfgpu::reconstruct::resolve_lambda(setting, basis, &stack, &sampling)
        .map_err(|e| format!("{dir}: {e}"))?;
    let rec = Reconstructor::new(device, queue, basis);
    let (coef, _) = rec
        .reconstruct(&stack, &sampling, lambda, &mut |_| {})
        .map_err(|e| format!("{dir}: {e}"))?;
    let (w, h) = (capture.manifest.width, capture.manifest.height);
    let btf = btfgpu::solve::to_btf(basis, w, h, &coef, Scalar::F32);
    eprintln!(
        "viewer: reconstructed {dir} ({w} x {h} texels, {} images, lambda {}, {}) on the viewer's device in {:.1} s",
        capture.len(),
        lambda.luminance,
        lambda.color,
        t.elapsed().as_secs_f64()
    );
    Ok(btf)
}

/// The window, its surface and the renderer.
struct Gfx {
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    renderer: Renderer,
    adapter: String,
}

struct App {
    args: Args,
    inputs: Option<Inputs>,
    gfx: Option<Gfx>,
    view: View,
    error: Option<String>,
    frames: usize,
    times: Vec<f64>,
    overlay_at: Option<Instant>,
    modifiers: ModifiersState,
    cursor: Option<(f64, f64)>,
    /// The drag in progress: true moves the camera, false the light.
    drag: Option<bool>,
}

impl App {
    fn init(&mut self, event_loop: &ActiveEventLoop) -> Result<Gfx, String> {
        let attrs = Window::default_attributes()
            .with_title("btfgpu viewer")
            .with_inner_size(winit::dpi::PhysicalSize::new(
                self.args.size.0,
                self.args.size.1,
            ));
        let window = Arc::new(
            event_loop
                .create_window(attrs)
                .map_err(|e| format!("cannot open a window: {e}"))?,
        );
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_with_display_handle_from_env(
                Box::new(event_loop.owned_display_handle()),
            ));
        let surface = instance
            .create_surface(window.clone())
            .map_err(|e| format!("cannot create a surface for the window: {e}"))?;
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            compatible_surface: Some(&surface),
            force_fallback_adapter: false,
            apply_limit_buckets: false,
        }))
        .map_err(|e| format!("no GPU adapter can draw to the window: {e}"))?;
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?})", info.name, info.backend);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("btfgpu viewer"),
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| format!("cannot create a device on {adapter_name}: {e}"))?;
        let size = window.inner_size();
        let (w, h) = (size.width.max(1), size.height.max(1));
        let mut config = surface
            .get_default_config(&adapter, w, h)
            .ok_or_else(|| format!("{adapter_name} cannot present to this window"))?;
        // Prefer a format that does not encode sRGB: the composite pass encodes it itself,
        // as the screenshot does.
        let caps = surface.get_capabilities(&adapter);
        if let Some(&f) = caps.formats.iter().find(|f| !f.is_srgb()) {
            config.format = f;
        }
        surface.configure(&device, &config);
        let mut renderer = Renderer::new(device, queue, config.format, (w, h))?;
        let inputs = self.inputs.take().expect("inputs are loaded once");
        for (name, btf) in &inputs.btfs {
            renderer.add(name, btf)?;
        }
        if let Some((name, basis, capture, setting)) = &inputs.reconstruct {
            let btf = reconstruct_on(&renderer.device, &renderer.queue, basis, capture, *setting)?;
            renderer.add(name, &btf)?;
        }
        Ok(Gfx {
            window,
            surface,
            config,
            renderer,
            adapter: adapter_name,
        })
    }

    fn median_ms(&self) -> Option<f64> {
        let recent = &self.times[self.times.len().saturating_sub(60)..];
        if recent.is_empty() {
            return None;
        }
        let mut v = recent.to_vec();
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    }

    fn overlay_lines(&self) -> Vec<String> {
        let g = self.gfx.as_ref().expect("running");
        let entries = &g.renderer.entries;
        let e = &entries[self.view.file];
        let (w, h) = g.renderer.size();
        let time = match self.median_ms() {
            Some(ms) => format!("frame {ms:.1} ms (median of {})", self.times.len().min(60)),
            None => "frame -".into(),
        };
        vec![
            format!(
                "[{}/{}] {}  ({})",
                self.view.file + 1,
                entries.len(),
                e.name,
                e.summary
            ),
            format!(
                "{}  {}  view {:.1},{:.1}  light {:.1},{:.1}  exposure {:.3}{}  |  {time} at {w}x{h}  |  {}",
                CHANNELS[self.view.channel as usize],
                ["plane", "sphere"][self.view.shape as usize],
                self.view.camera.0,
                self.view.camera.1,
                self.view.light.0,
                self.view.light.1,
                self.view.exposure,
                if self.view.channel == 4 {
                    format!("  error scale {:.3}", self.view.error_scale)
                } else {
                    String::new()
                },
                g.adapter
            ),
            "drag: light  right/shift-drag: camera  1-9 Tab: file  R Y U V E: channel  Space: plane/sphere  + -: exposure  [ ]: error scale".into(),
        ]
    }

    fn frame(&mut self, event_loop: &ActiveEventLoop) {
        let Some(g) = self.gfx.as_mut() else { return };
        let frame = match g.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                g.surface.configure(&g.renderer.device, &g.config);
                return;
            }
            _ => return,
        };
        let start = Instant::now();
        let target = frame.texture.create_view(&Default::default());
        let mut enc = g
            .renderer
            .device
            .create_command_encoder(&Default::default());
        g.renderer.encode(&mut enc, &self.view, &target, false);
        g.renderer.queue.submit([enc.finish()]);
        // Wait for the GPU, so that the frame time is the frame's own work.
        if let Err(e) = g.renderer.device.poll(wgpu::PollType::wait_indefinitely()) {
            self.error = Some(format!("the GPU failed: {e}"));
            event_loop.exit();
            return;
        }
        self.times.push(start.elapsed().as_secs_f64() * 1000.0);
        g.window.pre_present_notify();
        g.renderer.queue.present(frame);
        self.frames += 1;
        let stale = self
            .overlay_at
            .is_none_or(|t| t.elapsed().as_secs_f64() > 0.25);
        if stale || self.args.screenshot.is_some() {
            let lines = self.overlay_lines();
            self.gfx
                .as_ref()
                .expect("running")
                .renderer
                .set_overlay(&lines);
            self.overlay_at = Some(Instant::now());
        }
        if let Some(path) = self.args.screenshot.clone() {
            if self.frames >= self.args.frames {
                if let Err(e) = self.write_screenshot(&path) {
                    self.error = Some(e);
                }
                event_loop.exit();
            }
        }
    }

    fn write_screenshot(&self, path: &Path) -> Result<(), String> {
        let g = self.gfx.as_ref().expect("running");
        let rgb = g.renderer.screenshot(&self.view)?;
        let (w, h) = g.renderer.size();
        let img = image::RgbImage::from_raw(w, h, rgb).ok_or("screenshot size mismatch")?;
        img.save(path)
            .map_err(|e| format!("{}: cannot write the screenshot: {e}", path.display()))?;
        let ms = self.median_ms().unwrap_or(f64::NAN);
        let min = self.times.iter().copied().fold(f64::INFINITY, f64::min);
        let e = &g.renderer.entries[self.view.file];
        println!(
            "frame time: {ms:.1} ms (median of {} frames, fastest {min:.1} ms) at {w}x{h}, {} {}, {} ({}), adapter {}",
            self.times.len().min(60),
            ["plane", "sphere"][self.view.shape as usize],
            CHANNELS[self.view.channel as usize],
            e.name,
            e.summary,
            g.adapter
        );
        println!("screenshot: {}", path.display());
        Ok(())
    }

    fn key(&mut self, key: &Key) {
        let n = self.gfx.as_ref().map_or(1, |g| g.renderer.entries.len());
        let v = &mut self.view;
        match key {
            Key::Named(NamedKey::Tab) => v.file = (v.file + 1) % n,
            Key::Named(NamedKey::Space) => v.shape = 1 - v.shape,
            Key::Character(c) => match c.to_ascii_lowercase().as_str() {
                d @ ("1" | "2" | "3" | "4" | "5" | "6" | "7" | "8" | "9") => {
                    let i = d.parse::<usize>().unwrap_or(1) - 1;
                    if i < n {
                        v.file = i;
                    }
                }
                "r" => v.channel = 0,
                "y" => v.channel = 1,
                "u" => v.channel = 2,
                "v" => v.channel = 3,
                "e" => v.channel = 4,
                "+" | "=" => v.exposure *= 1.25,
                "-" => v.exposure /= 1.25,
                "]" => v.error_scale *= 1.5,
                "[" => v.error_scale /= 1.5,
                _ => {}
            },
            _ => {}
        }
        self.overlay_at = None;
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gfx.is_some() {
            return;
        }
        match self.init(event_loop) {
            Ok(g) => self.gfx = Some(g),
            Err(e) => {
                self.error = Some(e);
                event_loop.exit();
            }
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _: WindowId, event: WindowEvent) {
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::Resized(size) => {
                if let Some(g) = self.gfx.as_mut() {
                    if size.width > 0 && size.height > 0 {
                        g.config.width = size.width;
                        g.config.height = size.height;
                        g.surface.configure(&g.renderer.device, &g.config);
                        g.renderer.resize((size.width, size.height));
                    }
                }
            }
            WindowEvent::RedrawRequested => self.frame(event_loop),
            WindowEvent::ModifiersChanged(m) => self.modifiers = m.state(),
            WindowEvent::KeyboardInput { event, .. } if event.state == ElementState::Pressed => {
                if event.logical_key == Key::Named(NamedKey::Escape)
                    || event.logical_key == Key::Character("q".into())
                {
                    event_loop.exit();
                } else {
                    self.key(&event.logical_key);
                }
            }
            WindowEvent::MouseInput { state, button, .. } => {
                self.drag = match (state, button) {
                    (ElementState::Pressed, MouseButton::Left) => Some(self.modifiers.shift_key()),
                    (ElementState::Pressed, MouseButton::Right) => Some(true),
                    _ => None,
                };
            }
            WindowEvent::CursorMoved { position, .. } => {
                let (x, y) = (position.x, position.y);
                if let (Some(camera), Some((px, py))) = (self.drag, self.cursor) {
                    let (dx, dy) = (x - px, y - py);
                    let (target, max) = if camera {
                        (&mut self.view.camera, 89.0)
                    } else {
                        (&mut self.view.light, 90.0)
                    };
                    target.0 = (target.0 + dy * 0.3).clamp(0.0, max);
                    target.1 = (target.1 - dx * 0.4).rem_euclid(360.0);
                    self.overlay_at = None;
                }
                self.cursor = Some((x, y));
            }
            _ => {}
        }
    }

    fn about_to_wait(&mut self, _: &ActiveEventLoop) {
        if let Some(g) = &self.gfx {
            g.window.request_redraw();
        }
    }
}

fn run() -> Result<(), Failure> {
    let args = parse_args(std::env::args().skip(1).collect())?;
    let inputs = load(&args)?;
    let event_loop = EventLoop::new().map_err(|e| {
        Failure::Run(format!(
            "cannot connect to a display ({e}); under no display run it with xvfb-run"
        ))
    })?;
    event_loop.set_control_flow(ControlFlow::Poll);
    let mut app = App {
        view: args.view.clone(),
        args,
        inputs: Some(inputs),
        gfx: None,
        error: None,
        frames: 0,
        times: Vec::new(),
        overlay_at: None,
        modifiers: ModifiersState::default(),
        cursor: None,
        drag: None,
    };
    event_loop
        .run_app(&mut app)
        .map_err(|e| Failure::Run(format!("the window loop failed: {e}")))?;
    match app.error {
        Some(e) => Err(Failure::Run(e)),
        None => Ok(()),
    }
}

fn main() {
    match run() {
        Ok(()) => {}
        Err(Failure::Usage(m)) => {
            eprintln!("viewer: {m}\n{USAGE}");
            std::process::exit(2);
        }
        Err(Failure::Run(m)) => {
            eprintln!("viewer: {m}");
            std::process::exit(1);
        }
    }
}
