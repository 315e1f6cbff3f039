//! The viewer's GPU side: the scene and composite pipelines (`shaders/viewer.wgsl` after
//! the library's surface WGSL), the HDR targets, the overlay texture, the materials
//! (`btfgpu::gpu::surface::SurfaceMaterial`, uploaded once each) and the screenshot
//! readback. Everything BTF-specific comes from the library's public API.

use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::gpu::surface::{self, SurfaceMaterial};
use glam::DVec3;

use crate::overlay;

/// The HDR scene targets' format (renderable, and exact for the error view).
const HDR: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
/// The screenshot's format: the composite encodes sRGB itself.
pub const SHOT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Lines of the overlay.
pub const OVERLAY_LINES: usize = 3;

/// What is shown: one of the files, a channel view, a shape, camera and light.
#[derive(Clone, Debug)]
pub struct View {
    /// Index of the file shown.
    pub file: usize,
    /// 0 RGB, 1 Y, 2 U/Y, 3 V/Y, 4 error against file 0.
    pub channel: u32,
    /// 0 plane, 1 sphere.
    pub shape: u32,
    /// Camera direction from the object's centre (theta, phi degrees).
    pub camera: (f64, f64),
    /// Towards the light (theta, phi degrees).
    pub light: (f64, f64),
    /// Vertical field of view, degrees.
    pub fov: f64,
    /// Multiplier before tone mapping.
    pub exposure: f32,
    /// |Y error| x exposure shown as the colormap's top.
    pub error_scale: f32,
}

/// The names of the channel views.
pub const CHANNELS: [&str; 5] = ["RGB", "Y", "U/Y", "V/Y", "error vs file 1"];

/// The camera of a view: eye, right, up, forward (world; z is the plane's normal).
/// The camera looks at the origin from `distance` along the camera direction; right is
/// `(-sin phi, cos phi, 0)`, up is right x forward.
pub fn camera(v: &View) -> [DVec3; 4] {
    let (t, p) = (v.camera.0.to_radians(), v.camera.1.to_radians());
    let dir = DVec3::new(p.cos() * t.sin(), p.sin() * t.sin(), t.cos());
    let distance = 1.18 / (v.fov.to_radians() / 2.0).tan();
    let forward = -dir;
    let right = DVec3::new(-p.sin(), p.cos(), 0.0);
    let up = right.cross(forward);
    [dir * distance, right, up, forward]
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct SceneUniform {
    eye: [f32; 4],
    right: [f32; 4],
    up: [f32; 4],
    forward: [f32; 4],
    light: [f32; 4],
    size: [f32; 4],
    shape: [u32; 4],
    tiles: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CompositeUniform {
    mode: [u32; 4],
    scale: [f32; 4],
    origin: [f32; 4],
}

/// Size-dependent resources.
struct Targets {
    size: (u32, u32),
    hdr: [wgpu::TextureView; 2],
    composite: wgpu::BindGroup,
}

/// A file shown by the viewer.
pub struct Entry {
    /// What the overlay calls it.
    pub name: String,
    /// Its texel size and components, for the overlay.
    pub summary: String,
    /// The material on the GPU.
    pub material: SurfaceMaterial,
}

/// The viewer's device and pipelines.
pub struct Renderer {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub entries: Vec<Entry>,
    material_layout: wgpu::BindGroupLayout,
    composite_layout: wgpu::BindGroupLayout,
    scene_pipeline: wgpu::RenderPipeline,
    window_pipeline: wgpu::RenderPipeline,
    shot_pipeline: wgpu::RenderPipeline,
    scene_buf: wgpu::Buffer,
    composite_buf: wgpu::Buffer,
    scene_bg: wgpu::BindGroup,
    overlay: wgpu::Texture,
    targets: Targets,
    /// The window's format encodes sRGB itself.
    window_srgb: bool,
}

fn pipeline(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::PipelineLayout,
    entry: &str,
    format: wgpu::TextureFormat,
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(entry),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[],
        },
        primitive: wgpu::PrimitiveState::default(),
        depth_stencil: None,
        multisample: wgpu::MultisampleState::default(),
        fragment: Some(wgpu::FragmentState {
            module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}

fn uniform_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn texture_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable: false },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

fn uniform_buffer(device: &wgpu::Device, label: &str, size: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

impl Renderer {
    /// Pipelines for a window of `format` and `size`.
    pub fn new(
        device: wgpu::Device,
        queue: wgpu::Queue,
        format: wgpu::TextureFormat,
        size: (u32, u32),
    ) -> Result<Self, String> {
        let have = device.limits().max_storage_buffers_per_shader_stage;
        if have < 7 {
            return Err(format!(
                "the adapter allows {have} storage buffers per shader stage; the surface material needs 7"
            ));
        }
        let material_layout = SurfaceMaterial::layout(&device);
        let scene_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("viewer scene"),
            entries: &[uniform_entry(0)],
        });
        let composite_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("viewer composite"),
            entries: &[
                uniform_entry(1),
                texture_entry(2),
                texture_entry(3),
                texture_entry(4),
            ],
        });
        let source = surface::library(1, "btf") + include_str!("../../shaders/viewer.wgsl");
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("viewer"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let scene_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("viewer scene"),
            bind_group_layouts: &[Some(&scene_layout), Some(&material_layout)],
            immediate_size: 0,
        });
        let composite_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("viewer composite"),
            bind_group_layouts: &[Some(&composite_layout)],
            immediate_size: 0,
        });
        let scene_pipeline = pipeline(&device, &module, &scene_pl, "fs_scene", HDR);
        let window_pipeline = pipeline(&device, &module, &composite_pl, "fs_composite", format);
        let shot_pipeline = pipeline(&device, &module, &composite_pl, "fs_composite", SHOT);
        let scene_buf = uniform_buffer(&device, "viewer scene", size_of::<SceneUniform>());
        let composite_buf =
            uniform_buffer(&device, "viewer composite", size_of::<CompositeUniform>());
        let scene_bg = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("viewer scene"),
            layout: &scene_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: scene_buf.as_entire_binding(),
            }],
        });
        let overlay = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewer overlay"),
            size: wgpu::Extent3d {
                width: overlay::WIDTH,
                height: overlay::height(OVERLAY_LINES),
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let targets = Self::targets(&device, &composite_layout, &composite_buf, &overlay, size);
        Ok(Self {
            device,
            queue,
            entries: Vec::new(),
            material_layout,
            composite_layout,
            scene_pipeline,
            window_pipeline,
            shot_pipeline,
            scene_buf,
            composite_buf,
            scene_bg,
            overlay,
            targets,
            window_srgb: format.is_srgb(),
        })
    }

    fn targets(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        composite_buf: &wgpu::Buffer,
        overlay: &wgpu::Texture,
        size: (u32, u32),
    ) -> Targets {
        let make = || {
            device
                .create_texture(&wgpu::TextureDescriptor {
                    label: Some("viewer hdr"),
                    size: wgpu::Extent3d {
                        width: size.0.max(1),
                        height: size.1.max(1),
                        depth_or_array_layers: 1,
                    },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format: HDR,
                    usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                        | wgpu::TextureUsages::TEXTURE_BINDING,
                    view_formats: &[],
                })
                .create_view(&Default::default())
        };
        let hdr = [make(), make()];
        let overlay_view = overlay.create_view(&Default::default());
        let composite = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("viewer composite"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: composite_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(&hdr[0]),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: wgpu::BindingResource::TextureView(&hdr[1]),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: wgpu::BindingResource::TextureView(&overlay_view),
                },
            ],
        });
        Targets {
            size,
            hdr,
            composite,
        }
    }

    /// Follows a new window size.
    pub fn resize(&mut self, size: (u32, u32)) {
        if size != self.targets.size {
            self.targets = Self::targets(
                &self.device,
                &self.composite_layout,
                &self.composite_buf,
                &self.overlay,
                size,
            );
        }
    }

    /// The current size.
    pub fn size(&self) -> (u32, u32) {
        self.targets.size
    }

    /// Uploads a BTF as one more entry.
    pub fn add(&mut self, name: &str, btf: &FactorizedBtf) -> Result<(), String> {
        let material = SurfaceMaterial::upload(&self.device, &self.material_layout, btf)
            .map_err(|e| format!("{name}: {e}"))?;
        let k = material.k;
        self.entries.push(Entry {
            name: name.to_string(),
            summary: format!(
                "{} x {} texels, {} x {} directions, k = {}/{}/{}",
                btf.width,
                btf.height,
                btf.views.len(),
                btf.lights.len(),
                k[0],
                k[1],
                k[2]
            ),
            material,
        });
        Ok(())
    }

    /// Replaces the overlay's text.
    pub fn set_overlay(&self, lines: &[String]) {
        let mut lines = lines.to_vec();
        lines.resize(OVERLAY_LINES, String::new());
        let pixels = overlay::rasterize(&lines);
        let h = overlay::height(OVERLAY_LINES);
        self.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &self.overlay,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            &pixels,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(overlay::WIDTH * 4),
                rows_per_image: Some(h),
            },
            wgpu::Extent3d {
                width: overlay::WIDTH,
                height: h,
                depth_or_array_layers: 1,
            },
        );
    }

    /// Records the frame of `view` into `target` (the window's texture, or the
    /// screenshot's when `shot`).
    pub fn encode(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        view: &View,
        target: &wgpu::TextureView,
        shot: bool,
    ) {
        let (w, h) = self.targets.size;
        let [eye, right, up, forward] = camera(view);
        let v4 = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
        let (lt, lp) = (view.light.0.to_radians(), view.light.1.to_radians());
        let light = DVec3::new(lp.cos() * lt.sin(), lp.sin() * lt.sin(), lt.cos());
        let scene = SceneUniform {
            eye: v4(eye),
            right: v4(right),
            up: v4(up),
            forward: v4(forward),
            light: v4(light),
            size: [
                w as f32,
                h as f32,
                (view.fov.to_radians() / 2.0).tan() as f32,
                0.0,
            ],
            shape: [view.shape, 0, 0, 0],
            tiles: [4.0, 2.0, 0.0, 0.0],
        };
        self.queue
            .write_buffer(&self.scene_buf, 0, bytemuck::bytes_of(&scene));
        let error = view.channel == 4 && !self.entries.is_empty();
        let composite = CompositeUniform {
            mode: [
                view.channel,
                u32::from(!shot && self.window_srgb),
                overlay::WIDTH,
                overlay::height(OVERLAY_LINES),
            ],
            scale: [view.exposure, view.error_scale, 0.25, 0.0],
            origin: [8.0, 8.0, 0.0, 0.0],
        };
        self.queue
            .write_buffer(&self.composite_buf, 0, bytemuck::bytes_of(&composite));
        let mut scenes = vec![(view.file, 0)];
        if error {
            scenes.push((0, 1));
        }
        for (file, slot) in scenes {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("viewer scene"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.targets.hdr[slot],
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            if let Some(entry) = self.entries.get(file) {
                pass.set_pipeline(&self.scene_pipeline);
                pass.set_bind_group(0, &self.scene_bg, &[]);
                pass.set_bind_group(1, entry.material.bind_group(), &[]);
                pass.draw(0..3, 0..1);
            }
        }
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("viewer composite"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(if shot {
            &self.shot_pipeline
        } else {
            &self.window_pipeline
        });
        pass.set_bind_group(0, &self.targets.composite, &[]);
        pass.draw(0..3, 0..1);
    }

    /// Renders `view` offscreen and returns its RGB8 pixels (rows top-down).
    pub fn screenshot(&self, view: &View) -> Result<Vec<u8>, String> {
        let (w, h) = self.targets.size;
        let texture = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewer screenshot"),
            size: wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: SHOT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let pitch = (w * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("viewer screenshot"),
            size: pitch as u64 * h as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        self.encode(
            &mut enc,
            view,
            &texture.create_view(&Default::default()),
            true,
        );
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(pitch),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([enc.finish()]);
        let slice = buffer.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| format!("screenshot readback: {e}"))?;
        rx.recv()
            .map_err(|e| format!("screenshot readback: {e}"))?
            .map_err(|e| format!("screenshot readback: {e}"))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| format!("screenshot readback: {e}"))?;
        let mut rgb = Vec::with_capacity((w * h * 3) as usize);
        for row in data.chunks_exact(pitch as usize) {
            for px in row[..(w * 4) as usize].chunks_exact(4) {
                rgb.extend_from_slice(&px[..3]);
            }
        }
        Ok(rgb)
    }
}
