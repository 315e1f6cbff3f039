//! Running a multiply kernel: the pipeline ([`MatmulKernel`]), texture staging of the
//! operands for the texture kernels, and the operands of a benchmark or test
//! ([`Operands`], [`pack_a`]).

use super::*;

/// Whether wgpu's injected bounds checks stay on. Every index in the generated shader is
/// clamped (`min`) or guarded before use, so they are redundant.
const CHECKED: bool = false;

/// The matmul pipeline for one kernel.
pub struct MatmulKernel {
    pipeline: wgpu::ComputePipeline,
    kernel: Kernel,
}

impl MatmulKernel {
    /// Compiles the register kernel for a tile.
    pub fn new(device: &wgpu::Device, tile: RegisterTile) -> Self {
        Self::with_kernel(device, Kernel::Register(tile))
    }

    /// Compiles any kernel (the caller checks [`Kernel::fits`] first; the tuner's
    /// candidates all do).
    pub fn with_kernel(device: &wgpu::Device, kernel: Kernel) -> Self {
        Self {
            pipeline: crate::gpu::pipeline(
                device,
                "btfgpu matmul",
                &kernel_source(kernel),
                CHECKED,
            ),
            kernel,
        }
    }

    /// The kernel.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Records `dst = A b` into `encoder` (layouts in the module docs). The shader runs
    /// without wgpu's injected bounds checks, so this checks first that `params` agree
    /// with each other and that every buffer holds what they say it must, and that the
    /// dispatch fits the device's limits: a mismatch is an error, never an access out of
    /// bounds. The texture kernel copies `a_t` and `b` into textures first (in `encoder`),
    /// so they need [`wgpu::BufferUsages::COPY_SRC`].
    #[allow(clippy::too_many_arguments)] // device, encoder, shape and the three operands
    pub fn encode(
        &self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        params: MatmulParams,
        a_t: &wgpu::Buffer,
        b: &wgpu::Buffer,
        dst: &wgpu::Buffer,
    ) -> Result<(), crate::gpu::GpuError> {
        if params.k == 0 || params.t4 == 0 {
            return Ok(());
        }
        let bad = |m: String| Err(crate::gpu::GpuError::Limits(format!("matmul: {m}")));
        if params.k4 != params.k.div_ceil(4) {
            return bad(format!(
                "k4 = {} but k = {} needs {}",
                params.k4,
                params.k,
                params.k.div_ceil(4)
            ));
        }
        let vec4 = 16u64;
        let (n, k, k4, t4) = (
            params.n as u64,
            params.k as u64,
            params.k4 as u64,
            params.t4 as u64,
        );
        for (what, buf, need) in [
            ("a (n x k4 vec4)", a_t, n * k4 * vec4),
            ("b (n x t4 vec4)", b, n * t4 * vec4),
            ("dst (k x t4 vec4)", dst, k * t4 * vec4),
        ] {
            if buf.size() < need {
                return bad(format!(
                    "buffer {what} holds {} bytes, needs {need}",
                    buf.size()
                ));
            }
        }
        let x = params.k.div_ceil(self.kernel.rows_per_workgroup());
        let y = params.t4.div_ceil(self.kernel.vec4_cols_per_workgroup());
        let max = device.limits().max_compute_workgroups_per_dimension;
        if x > max || y > max {
            return bad(format!(
                "dispatch {x} x {y} workgroups exceeds the device's {max} per dimension"
            ));
        }
        let uniform = crate::gpu::uniform_buffer(device, "btfgpu matmul params", &params);
        let bg = if let Kernel::Texture { .. } = self.kernel {
            let l = device.limits();
            let max = self.kernel.max_operand_vec4(&l).unwrap_or(u64::MAX);
            if n * k4 > max || n * t4 > max {
                return bad(format!(
                    "operands of {} and {} vec4 exceed the texture kernel's {max} (textures of {TEXTURE_WIDTH} x {})",
                    n * k4,
                    n * t4,
                    l.max_texture_dimension_2d
                ));
            }
            if !(a_t.usage() & b.usage()).contains(wgpu::BufferUsages::COPY_SRC) {
                return bad(format!(
                    "kernel {} copies a and b into textures: both buffers need COPY_SRC usage",
                    self.kernel
                ));
            }
            let ta = linear_texture(device, encoder, a_t, n * k4, "btfgpu matmul a");
            let tb = linear_texture(device, encoder, b, n * t4, "btfgpu matmul b");
            let (va, vb) = (
                ta.create_view(&Default::default()),
                tb.create_view(&Default::default()),
            );
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("btfgpu matmul"),
                layout: &self.pipeline.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&va),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: wgpu::BindingResource::TextureView(&vb),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: dst.as_entire_binding(),
                    },
                ],
            })
        } else {
            crate::gpu::bind_group(
                device,
                &self.pipeline,
                "btfgpu matmul",
                &[&uniform, a_t, b, dst],
            )
        };
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("btfgpu matmul"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(x, y, 1);
        Ok(())
    }
}

/// A read-only storage texture holding the first `len` vec4 of `buf` as a linear array,
/// [`TEXTURE_WIDTH`] texels a row (the last row partly filled), copied in `encoder`. The
/// caller checked that `buf` holds `len` vec4 and that the rows fit the device.
fn linear_texture(
    device: &wgpu::Device,
    encoder: &mut wgpu::CommandEncoder,
    buf: &wgpu::Buffer,
    len: u64,
    label: &str,
) -> wgpu::Texture {
    let w = TEXTURE_WIDTH as u64;
    let (full, rest) = (len / w, len % w);
    let rows = (full + (rest > 0) as u64).max(1) as u32;
    let texture = device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: TEXTURE_WIDTH,
            height: rows,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let row_bytes = (w * 16) as u32;
    let mut copy = |offset: u64, y: u32, width: u32, height: u32| {
        encoder.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: buf,
                layout: wgpu::TexelCopyBufferLayout {
                    offset,
                    bytes_per_row: Some(row_bytes),
                    rows_per_image: Some(height),
                },
            },
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: 0, y, z: 0 },
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
    };
    if full > 0 {
        copy(0, 0, TEXTURE_WIDTH, full as u32);
    }
    if rest > 0 {
        copy(full * w * 16, full as u32, rest as u32, 1);
    }
    texture
}

/// Deterministic operands of a `k x n` times `n x 4 t4` multiply on a device (the
/// benchmarks' and the tuner's input; the values only keep the arithmetic finite).
pub(crate) struct Operands {
    /// A^T, packed ([`pack_a`]).
    pub a: wgpu::Buffer,
    /// B, n x t4 vec4.
    pub b: wgpu::Buffer,
    /// C, k x t4 vec4 (uninitialised).
    pub dst: wgpu::Buffer,
    /// The shape.
    pub params: MatmulParams,
}

impl Operands {
    /// Uploads the operands of `k x n` times `n x 4 t4`.
    pub fn synthetic(device: &wgpu::Device, k: usize, n: usize, t4: usize) -> Self {
        let a =
            faer::Mat::<f64>::from_fn(k, n, |i, j| ((i * 31 + j * 17) % 97) as f64 / 97.0 - 0.5);
        let (packed, k4) = pack_a(a.as_ref());
        let b: Vec<f32> = (0..n * t4 * 4)
            .map(|i| (i % 89) as f32 / 89.0 - 0.5)
            .collect();
        Self {
            a: crate::gpu::storage_buffer(device, "btfgpu synthetic a", &packed),
            b: crate::gpu::storage_buffer(device, "btfgpu synthetic b", &b),
            dst: crate::gpu::output_buffer(device, "btfgpu synthetic c", (k * t4 * 16) as u64),
            params: MatmulParams {
                n: n as u32,
                k: k as u32,
                k4,
                t4: t4 as u32,
            },
        }
    }
}

/// A (k x n, row-major f64) as the kernel's `a` buffer content: transposed, rows padded
/// to a multiple of 4, f32.
pub fn pack_a(a: faer::MatRef<'_, f64>) -> (Vec<f32>, u32) {
    let (k, n) = (a.nrows(), a.ncols());
    let k4 = k.div_ceil(4);
    let mut out = vec![0f32; n * k4 * 4];
    for s in 0..n {
        for j in 0..k {
            out[s * k4 * 4 + j] = a[(j, s)] as f32;
        }
    }
    (out, k4 as u32)
}
