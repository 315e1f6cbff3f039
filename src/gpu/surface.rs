//! A BTF as a material in a caller's render pipeline: [`SurfaceMaterial`] uploads a
//! factorized BTF once (every basis row of each channel, the per-texel `SxV` factors, and
//! interpolation tables for its view and light sets), and [`library`] gives the WGSL
//! (`shaders/surface.wgsl`) that evaluates it at any texture coordinate, view and light,
//! so a fragment shader can shade every pixel with its own local directions. The weights
//! are the CPU's barycentric interpolation ([`crate::directions::Interpolator`], up to
//! 3 view x 3 light rows), found through a grid over the projected hemisphere, so a pixel
//! equals [`crate::formats::decode::decode_rgb_at`] with [`SamplingRule::Interpolated`] at its
//! texel, view and light (up to f32 rounding). [`SurfaceProbe`] runs that same function
//! at a list of queries in a compute pass (tests, picking).
//!
//! Use: build [`SurfaceMaterial::layout`] once, put it at some bind group `G` of the
//! caller's pipeline layout, prepend `library(G, "btf")` to the caller's WGSL and call
//! `btf_rgb(uv, view, light)` there; bind [`SurfaceMaterial::bind_group`] at `G`. The
//! material takes 7 storage bindings in the stages it is visible in (fragment and
//! compute), within `wgpu::Limits::default()`'s 8.

use bytemuck::{Pod, Zeroable};
use glam::DVec2;

use super::GpuError;
use crate::directions::{DirectionSet, Interpolator, SamplingRule};
use crate::formats::dfmf::FactorizedBtf;

/// The block between these markers in `shaders/surface.wgsl` is repeated per channel.
const CHANNEL_BEGIN: &str = "// ---- per channel ----";
const CHANNEL_END: &str = "// ---- end per channel ----";

/// Marks an edge (two directions) among the triangles of a cell list.
const NONE: u32 = u32::MAX;

/// The material's uniform block (`{P}_Params`, 32 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct SurfaceParams {
    /// Texels per row.
    pub width: u32,
    /// Texel rows.
    pub height: u32,
    /// Components of Y, U, V.
    pub k: [u32; 3],
    /// Color model: 11 or 0.
    pub model: u32,
    /// Light directions (the row stride of a view).
    pub lights: u32,
    /// Padding.
    pub pad: u32,
}

/// The WGSL library with the material at bind group `group` and every name prefixed by
/// `prefix` (`{prefix}_rgb`, `{prefix}_channels`, ...; a valid identifier), the color
/// model's constants substituted. Two materials in one module need two prefixes.
pub fn library(group: u32, prefix: &str) -> String {
    use crate::color::{EPS, KB_U, KG_U, KG_V, KR_V};
    let f = |x: f64| format!("{:?}", x as f32);
    let template = include_str!("../../shaders/surface.wgsl");
    let (head, rest) = template
        .split_once(CHANNEL_BEGIN)
        .expect("surface.wgsl has its per-channel block");
    let (block, tail) = rest
        .split_once(CHANNEL_END)
        .expect("surface.wgsl closes its per-channel block");
    let mut src = head.to_string();
    for c in ["y", "u", "v"] {
        src.push_str(&block.replace("{{C}}", c));
    }
    src.push_str(tail);
    src.replace("{{G}}", &group.to_string())
        .replace("{{P}}", prefix)
        .replace("{{EPS}}", &f(EPS))
        .replace("{{KR_V}}", &f(KR_V))
        .replace("{{KG_U}}", &f(KG_U))
        .replace("{{KG_V}}", &f(KG_V))
        .replace("{{KB_U}}", &f(KB_U))
        .replace("{{SNAP}}", &f(crate::directions::interpolate::SNAP_RADIANS))
}

/// The probe's WGSL: [`library`] at group 1, prefix `btf`, and `shaders/surface_probe.wgsl`.
pub fn probe_source() -> String {
    library(1, "btf") + include_str!("../../shaders/surface_probe.wgsl")
}

/// One direction set's lookup tables (see `shaders/surface.wgsl`).
struct SetTables {
    mode: u32,
    count: u32,
    n: u32,
    extent: f32,
    starts: Vec<u32>,
    lists: Vec<u32>,
    prims: Vec<[u32; 4]>,
    points: Vec<[f32; 2]>,
}

/// Signed area test: > 0 when `p` is left of `a -> b`.
fn cross(a: DVec2, b: DVec2, p: DVec2) -> f64 {
    (b - a).perp_dot(p - a)
}

fn segment_distance(a: DVec2, b: DVec2, p: DVec2) -> f64 {
    let ab = b - a;
    let s = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * s - p).length()
}

impl SetTables {
    fn new(set: &DirectionSet) -> Self {
        let ip = Interpolator::new(set, SamplingRule::Interpolated);
        let points: Vec<DVec2> = ip.points().to_vec();
        let count = points.len() as u32;
        let extent = std::f64::consts::FRAC_PI_2 * 1.001;
        let f32_points = points.iter().map(|p| [p.x as f32, p.y as f32]).collect();
        let mode = match (points.len(), ip.triangles().is_empty()) {
            (0 | 1, _) => 1,
            (_, true) => 2,
            _ => 0,
        };
        if mode != 0 {
            return Self {
                mode,
                count,
                n: 1,
                extent: extent as f32,
                starts: vec![0, 0],
                lists: Vec::new(),
                prims: Vec::new(),
                points: f32_points,
            };
        }
        let n = ((points.len() as f64).sqrt() * 8.0)
            .ceil()
            .clamp(4.0, 128.0) as usize;
        let cell = 2.0 * extent / n as f64;
        let mut prims: Vec<[u32; 4]> = ip
            .triangles()
            .iter()
            .map(|t| [t[0] as u32, t[1] as u32, t[2] as u32, 0])
            .collect();
        let tri_count = prims.len();
        let hull = ip.hull();
        let edges: Vec<(usize, usize)> = (0..hull.len())
            .map(|i| (hull[i], hull[(i + 1) % hull.len()]))
            .collect();
        prims.extend(edges.iter().map(|&(a, b)| [a as u32, b as u32, NONE, 0]));
        // The hull's orientation (delaunator's is counter-clockwise; do not rely on it).
        let area: f64 = edges
            .iter()
            .map(|&(a, b)| points[a].perp_dot(points[b]))
            .sum();
        let inside_hull = |p: DVec2| {
            edges
                .iter()
                .all(|&(a, b)| cross(points[a], points[b], p) * area.signum() > 1e-9)
        };
        let margin = 1e-6;
        let (mut starts, mut lists) = (Vec::with_capacity(n * n + 1), Vec::new());
        for cy in 0..n {
            for cx in 0..n {
                starts.push(lists.len() as u32);
                let lo = DVec2::new(-extent + cx as f64 * cell, -extent + cy as f64 * cell)
                    - DVec2::splat(margin);
                let hi = lo + DVec2::splat(cell + 2.0 * margin);
                let corners = [lo, DVec2::new(hi.x, lo.y), hi, DVec2::new(lo.x, hi.y)];
                for (i, t) in ip.triangles().iter().enumerate() {
                    let [a, b, c] = t.map(|j| points[j]);
                    let tmin = a.min(b).min(c);
                    let tmax = a.max(b).max(c);
                    if tmax.x < lo.x || tmax.y < lo.y || tmin.x > hi.x || tmin.y > hi.y {
                        continue;
                    }
                    // Separating axis along each triangle edge: all corners outside.
                    let orient = cross(a, b, c).signum();
                    let separated = [(a, b), (b, c), (c, a)]
                        .iter()
                        .any(|&(p, q)| corners.iter().all(|&k| cross(p, q, k) * orient < 0.0));
                    if !separated {
                        lists.push(i as u32);
                    }
                }
                if corners.iter().all(|&k| inside_hull(k)) || edges.is_empty() {
                    continue;
                }
                // Edges that can be nearest for some point of the cell.
                let centre = (lo + hi) * 0.5;
                let h = (hi - lo).length() * 0.5;
                let dist: Vec<f64> = edges
                    .iter()
                    .map(|&(a, b)| segment_distance(points[a], points[b], centre))
                    .collect();
                let best = dist.iter().copied().fold(f64::INFINITY, f64::min);
                for (e, &d) in dist.iter().enumerate() {
                    if d <= best + 2.0 * h + 1e-9 {
                        lists.push((tri_count + e) as u32);
                    }
                }
            }
        }
        starts.push(lists.len() as u32);
        Self {
            mode,
            count,
            n: n as u32,
            extent: extent as f32,
            starts,
            lists,
            prims,
            points: f32_points,
        }
    }
}

/// The tables of a BTF's view and light sets in the layout of `shaders/surface.wgsl`.
pub(crate) fn direction_tables(views: &DirectionSet, lights: &DirectionSet) -> Vec<u32> {
    let sets = [SetTables::new(views), SetTables::new(lights)];
    let mut out = vec![0u32; 16];
    for (s, t) in sets.iter().enumerate() {
        let h = 8 * s;
        out[h] = t.mode;
        out[h + 1] = t.count;
        out[h + 2] = t.n;
        out[h + 7] = t.extent.to_bits();
        out[h + 3] = out.len() as u32;
        out.extend_from_slice(&t.starts);
        out[h + 4] = out.len() as u32;
        out.extend_from_slice(&t.lists);
        out[h + 5] = out.len() as u32;
        for p in &t.prims {
            let at = |i: u32| match t.points.get(i as usize) {
                Some(q) => [q[0].to_bits(), q[1].to_bits()],
                None => [0, 0],
            };
            let (a, b, c) = (at(p[0]), at(p[1]), at(p[2]));
            out.extend_from_slice(&[
                p[0], p[1], p[2], 0, a[0], a[1], b[0], b[1], c[0], c[1], 0, 0,
            ]);
        }
        out[h + 6] = out.len() as u32;
        out.extend(t.points.iter().flatten().map(|x| x.to_bits()));
    }
    out
}

/// A factorized BTF on the GPU as a material: uniform parameters, the direction tables,
/// every basis row (`U`) and the per-texel factors (`SxV`) of each channel, as f32, in
/// one bind group of [`SurfaceMaterial::layout`].
pub struct SurfaceMaterial {
    /// Texels per row.
    pub width: usize,
    /// Texel rows.
    pub height: usize,
    /// Components per channel.
    pub k: [usize; 3],
    /// Color model (11 or 0).
    pub model: u32,
    /// Bytes uploaded.
    pub bytes: u64,
    bind_group: wgpu::BindGroup,
}

impl SurfaceMaterial {
    /// The bind group layout of a material: binding 0 the uniform block, 1 the tables, 2-4
    /// `U` of Y, U, V, 5-7 `SxV` of Y, U, V (read-only storage), visible to the fragment
    /// and compute stages.
    pub fn layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
        let entry = |binding: u32| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT | wgpu::ShaderStages::COMPUTE,
            ty: if binding == 0 {
                wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                }
            } else {
                wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: true },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                }
            },
            count: None,
        };
        let entries: Vec<_> = (0..8).map(entry).collect();
        device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("btfgpu surface material"),
            entries: &entries,
        })
    }

    /// Uploads a three-channel BTF in color model 11 or 0 (interpolation tables built
    /// here); each channel's `U` and `SxV` must fit one storage binding of the device.
    pub fn upload(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        btf: &FactorizedBtf,
    ) -> Result<Self, GpuError> {
        if btf.channels.len() != 3 || !(btf.color_model == 11 || btf.color_model == 0) {
            return Err(GpuError::Decode(format!(
                "a surface material needs 3 channels in color model 11 or 0, not {} in model {}",
                btf.channels.len(),
                btf.color_model
            )));
        }
        let limit = super::binding_limit(device);
        let (rows, texels) = (btf.rows(), btf.texels());
        let mut k = [0usize; 3];
        let mut bufs = Vec::with_capacity(6);
        for (what, pick) in [("U", 0), ("SxV", 1)] {
            for (c, ch) in btf.channels.iter().enumerate() {
                k[c] = ch.components;
                let (data, n) = if pick == 0 {
                    (&ch.u, rows)
                } else {
                    (&ch.sxv, texels)
                };
                if data.len() != n * ch.components {
                    return Err(GpuError::Decode(format!(
                        "channel {c}'s {what} has {} values, not {n} x {}",
                        data.len(),
                        ch.components
                    )));
                }
                let bytes = (data.len() * 4) as u64;
                if bytes > limit || data.len() > u32::MAX as usize {
                    return Err(GpuError::Limits(format!(
                        "channel {c}'s {what} takes {bytes} bytes, over the device's {limit}-byte storage binding"
                    )));
                }
                let f: Vec<f32> = data.iter().map(|&x| x as f32).collect();
                bufs.push(super::storage_buffer(device, "btfgpu surface factors", &f));
            }
        }
        let tables = direction_tables(&btf.views, &btf.lights);
        let params = SurfaceParams {
            width: btf.width as u32,
            height: btf.height as u32,
            k: k.map(|x| x as u32),
            model: btf.color_model,
            lights: btf.lights.len() as u32,
            pad: 0,
        };
        let uniform = super::uniform_buffer(device, "btfgpu surface params", &params);
        let tables_buf = super::storage_buffer(device, "btfgpu surface tables", &tables);
        let bytes = bufs.iter().map(|b| b.size()).sum::<u64>() + tables_buf.size();
        let mut all = vec![&uniform, &tables_buf];
        all.extend(bufs.iter());
        let entries: Vec<_> = all
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("btfgpu surface material"),
            layout,
            entries: &entries,
        });
        Ok(Self {
            width: btf.width,
            height: btf.height,
            k,
            model: btf.color_model,
            bytes,
            bind_group,
        })
    }

    /// The bind group to set at the group the caller gave [`library`].
    pub fn bind_group(&self) -> &wgpu::BindGroup {
        &self.bind_group
    }
}

/// One evaluation: texture coordinates and unit view and light vectors in the material's
/// local frame (x along the texel columns, y up the rows, z the normal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceQuery {
    /// `u` along the columns, `v` down the rows (wrapped), row 0 at `v = 0`.
    pub uv: [f32; 2],
    /// Towards the viewer.
    pub view: [f32; 3],
    /// Towards the light.
    pub light: [f32; 3],
}

/// The surface function in a compute pass (`shaders/surface_probe.wgsl`).
pub struct SurfaceProbe {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
}

/// Invocations per workgroup of the probe.
const PROBE_WORKGROUP: usize = 64;

impl SurfaceProbe {
    /// Compiles the probe for materials of `material_layout` ([`SurfaceMaterial::layout`]).
    pub fn new(device: &wgpu::Device, material_layout: &wgpu::BindGroupLayout) -> Self {
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("btfgpu surface probe"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: false },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("btfgpu surface probe"),
            bind_group_layouts: &[Some(&layout), Some(material_layout)],
            immediate_size: 0,
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("btfgpu surface probe"),
            source: wgpu::ShaderSource::Wgsl(probe_source().into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("btfgpu surface probe"),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        Self { pipeline, layout }
    }

    /// Linear RGB of `material` at each query. `poison` fills the outputs with NaN
    /// first (tests: an unwritten value shows).
    pub fn evaluate(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        material: &SurfaceMaterial,
        queries: &[SurfaceQuery],
        poison: bool,
    ) -> Result<Vec<[f32; 3]>, GpuError> {
        if queries.is_empty() {
            return Ok(Vec::new());
        }
        let groups = queries.len().div_ceil(PROBE_WORKGROUP);
        let max = device.limits().max_compute_workgroups_per_dimension as usize;
        if groups > max {
            return Err(GpuError::Limits(format!(
                "{} queries need {groups} workgroups, over the device's {max}",
                queries.len()
            )));
        }
        let fill = if poison { f32::NAN } else { 0.0 };
        let data: Vec<f32> = queries
            .iter()
            .flat_map(|q| {
                [
                    q.uv[0], q.uv[1], q.view[0], q.view[1], q.view[2], q.light[0], q.light[1],
                    q.light[2], fill, fill, fill, 0.0,
                ]
            })
            .collect();
        let buf = super::storage_buffer(device, "btfgpu surface probe", &data);
        let bg = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("btfgpu surface probe"),
            layout: &self.layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: buf.as_entire_binding(),
            }],
        });
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("btfgpu surface probe"),
        });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("btfgpu surface probe"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &bg, &[]);
            pass.set_bind_group(1, material.bind_group(), &[]);
            pass.dispatch_workgroups(groups as u32, 1, 1);
        }
        queue.submit([enc.finish()]);
        let out = super::read_buffer::<f32>(device, queue, &buf, data.len())?;
        Ok(out.chunks_exact(12).map(|q| [q[8], q[9], q[10]]).collect())
    }
}
