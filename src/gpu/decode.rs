//! Launcher of `shaders/decode.wgsl`: the image at any (view, light) from factors held on
//! the GPU. [`DecodeFactors`] uploads a `.btf`'s per-texel factors once (a viewer keeps
//! them); each decode uploads only the channels' basis rows at the pair, nearest or
//! interpolated ([`crate::formats::decode::interpolated_rows`], the same weights the CPU decode and
//! the interpolated sampling use), and runs one kernel: dot products and the inverse color
//! model.
//!
//! Uniform layout (`DecodeParams`, 32 bytes): `texels, pitch, k_y, k_u, k_v, model`, two
//! pads (u32 each).

use bytemuck::{Pod, Zeroable};

use super::GpuError;
use crate::formats::dfmf::FactorizedBtf;

/// Invocations per workgroup (one texel each).
pub(crate) const WORKGROUP: u32 = 64;

/// The shader's uniform block.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct DecodeParams {
    /// Texels.
    pub texels: u32,
    /// Texels per row of the 2-D dispatch (a multiple of the workgroup size).
    pub pitch: u32,
    /// Components of Y, U, V.
    pub k: [u32; 3],
    /// Color model: 11 or 0.
    pub model: u32,
    /// Padding.
    pub pad: [u32; 2],
}

/// The WGSL source with the workgroup size and the color model's constants substituted.
pub fn source() -> String {
    use crate::color::{EPS, KB_U, KG_U, KG_V, KR_V};
    let f = |x: f64| format!("{:?}", x as f32);
    include_str!("../../shaders/decode.wgsl")
        .replace("{{WG}}", &WORKGROUP.to_string())
        .replace("{{EPS}}", &f(EPS))
        .replace("{{KR_V}}", &f(KR_V))
        .replace("{{KG_U}}", &f(KG_U))
        .replace("{{KG_V}}", &f(KG_V))
        .replace("{{KB_U}}", &f(KB_U))
}

/// A BTF's per-texel factors on the GPU (f32), uploaded once.
pub struct DecodeFactors {
    /// Texels per row.
    pub width: usize,
    /// Texel rows.
    pub height: usize,
    /// Components per channel.
    pub k: [usize; 3],
    /// Color model (11 or 0).
    pub model: u32,
    sxv: [wgpu::Buffer; 3],
}

impl DecodeFactors {
    /// Uploads the `SxV` factors of a three-channel BTF in color model 11 or 0; each must fit
    /// one storage binding of the device.
    pub fn upload(device: &wgpu::Device, btf: &FactorizedBtf) -> Result<Self, GpuError> {
        if btf.channels.len() != 3 || !(btf.color_model == 11 || btf.color_model == 0) {
            return Err(GpuError::Decode(format!(
                "GPU decode needs 3 channels in color model 11 or 0, not {} in model {}",
                btf.channels.len(),
                btf.color_model
            )));
        }
        let limit = super::binding_limit(device);
        let mut k = [0usize; 3];
        let mut bufs = Vec::with_capacity(3);
        for (c, ch) in btf.channels.iter().enumerate() {
            k[c] = ch.components;
            let bytes = (ch.sxv.len() * 4) as u64;
            if bytes > limit {
                return Err(GpuError::Limits(format!(
                    "channel {c}'s factors take {bytes} bytes, over the device's {limit}-byte storage binding"
                )));
            }
            let data: Vec<f32> = ch.sxv.iter().map(|&x| x as f32).collect();
            bufs.push(super::storage_buffer(
                device,
                "btfgpu decode factors",
                &data,
            ));
        }
        Ok(Self {
            width: btf.width,
            height: btf.height,
            k,
            model: btf.color_model,
            sxv: bufs
                .try_into()
                .map_err(|_| GpuError::Decode("three channels".into()))?,
        })
    }

    /// Texels.
    pub fn texels(&self) -> usize {
        self.width * self.height
    }
}

/// The decode pipeline.
pub struct DecodeKernel {
    pipeline: wgpu::ComputePipeline,
}

impl DecodeKernel {
    /// Compiles the kernel.
    pub fn new(device: &wgpu::Device) -> Self {
        Self {
            pipeline: super::pipeline(device, "btfgpu decode", &source(), true),
        }
    }

    /// Records one decode into `encoder`: `rows` holds the Y, U and V rows back to back
    /// (`k_y + k_u + k_v` f32), `out` receives `texels x 3` f32 (R, G, B). Checks the
    /// buffers' sizes and the dispatch against the device's limits.
    pub fn encode(
        &self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        factors: &DecodeFactors,
        rows: &wgpu::Buffer,
        out: &wgpu::Buffer,
    ) -> Result<(), GpuError> {
        let texels = factors.texels();
        let k = factors.k;
        let need_rows = (k.iter().sum::<usize>() * 4) as u64;
        let need_out = (texels * 12) as u64;
        if rows.size() < need_rows || out.size() < need_out {
            return Err(GpuError::Limits(format!(
                "decode buffers too small: rows {} bytes (need {need_rows}), out {} bytes (need {need_out})",
                rows.size(),
                out.size()
            )));
        }
        let max = device.limits().max_compute_workgroups_per_dimension.max(1) as usize;
        let groups = texels.div_ceil(WORKGROUP as usize).max(1);
        let gx = groups.min(max);
        let gy = groups.div_ceil(gx);
        if gy > max {
            return Err(GpuError::Limits(format!(
                "{texels} texels need {groups} workgroups, over the device's {max} x {max}"
            )));
        }
        let params = DecodeParams {
            texels: texels as u32,
            pitch: (gx * WORKGROUP as usize) as u32,
            k: k.map(|x| x as u32),
            model: factors.model,
            pad: [0; 2],
        };
        let uniform = super::uniform_buffer(device, "btfgpu decode params", &params);
        let bg = super::bind_group(
            device,
            &self.pipeline,
            "btfgpu decode",
            &[
                &uniform,
                rows,
                &factors.sxv[0],
                &factors.sxv[1],
                &factors.sxv[2],
                out,
            ],
        );
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("btfgpu decode"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(gx as u32, gy as u32, 1);
        Ok(())
    }

    /// Decodes one image and reads it back: `rows` per channel (as
    /// [`crate::formats::decode::interpolated_rows`] gives them); linear RGB, texels in image
    /// order. `poison` fills the output with NaN first (tests: an unwritten texel shows).
    pub fn decode(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        factors: &DecodeFactors,
        rows: &[Vec<f64>],
        poison: bool,
    ) -> Result<Vec<f32>, GpuError> {
        if rows.len() != 3 || (0..3).any(|c| rows[c].len() != factors.k[c]) {
            return Err(GpuError::Decode(format!(
                "decode rows have {:?} values, the factors {:?} components",
                rows.iter().map(|r| r.len()).collect::<Vec<_>>(),
                factors.k
            )));
        }
        let flat: Vec<f32> = rows.iter().flatten().map(|&x| x as f32).collect();
        let rows_buf = super::storage_buffer(device, "btfgpu decode rows", &flat);
        let n = factors.texels() * 3;
        let out = super::output_buffer(device, "btfgpu decode out", (n * 4) as u64);
        if poison {
            queue.write_buffer(&out, 0, bytemuck::cast_slice(&vec![f32::NAN; n]));
        }
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("btfgpu decode"),
        });
        self.encode(device, &mut enc, factors, &rows_buf, &out)?;
        queue.submit([enc.finish()]);
        super::read_buffer(device, queue, &out, n)
    }
}
