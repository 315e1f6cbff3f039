//! The GPU reconstruction driver: per chunk of texels, upload the image stack slice, run
//! the gather kernel, then the batched multiply for each channel, read the coefficients
//! back (or leave them on the device), and solve flagged texels exactly on the CPU.
//!
//! Chunks are sized from the device's storage binding limit (lavapipe: 128 MiB), so any
//! texel count runs in bounded device memory.

use faer::Mat;

use super::gather::{GatherBuffers, GatherKernel, GatherParams, FLAG_C, FLAG_Y};
use super::matmul::{pack_a, MatmulKernel, MatmulParams, Tile, DEFAULT_TILE};
use super::{output_buffer, read_buffer, storage_buffer, GpuError};
use crate::basis::{Basis, CHANNEL_NAMES};
use crate::solve::{
    shared_inverse, solve_flagged, ChunkSink, Coefficients, FlaggedCounts, Lambda, Sampling, Stack,
};

/// Settings of the GPU path.
#[derive(Clone, Copy, Debug)]
pub struct ReconstructorOptions {
    /// The multiply's register tile.
    pub tile: Tile,
    /// Upper bound on texels per chunk (0: from the device limits only).
    pub max_chunk_texels: usize,
    /// Fill every output buffer with NaN before the kernels run, so that an element a
    /// kernel fails to write shows (a testing aid; costs an upload per buffer).
    pub poison_outputs: bool,
}

impl Default for ReconstructorOptions {
    fn default() -> Self {
        Self {
            tile: DEFAULT_TILE,
            max_chunk_texels: 0,
            poison_outputs: false,
        }
    }
}

/// Coefficients left on the device: per channel a buffer of k x t4 vec4 (row j, texel t
/// at `j * 4 * t4 + t`).
pub struct GpuCoefficients {
    /// One buffer per channel (Y, U, V).
    pub buffers: [wgpu::Buffer; 3],
    /// Rank per channel.
    pub ranks: [usize; 3],
    /// Texels.
    pub texels: usize,
    /// Row stride in f32 (texels padded to a multiple of 4).
    pub stride: usize,
    /// Flagged texel counts per channel.
    pub flagged: [FlaggedCounts; 3],
}

/// Runs the reconstruction on a caller's device and queue.
pub struct Reconstructor<'a> {
    device: &'a wgpu::Device,
    queue: &'a wgpu::Queue,
    basis: &'a Basis,
    gather: GatherKernel,
    matmul: MatmulKernel,
    options: ReconstructorOptions,
}

/// Per-channel device data of one problem.
struct Prepared {
    a: [wgpu::Buffer; 3],
    k4: [u32; 3],
    samples_y: wgpu::Buffer,
    samples_c: wgpu::Buffer,
    planes: usize,
}

impl<'a> Reconstructor<'a> {
    /// Compiles the kernels on `device`.
    pub fn new(device: &'a wgpu::Device, queue: &'a wgpu::Queue, basis: &'a Basis) -> Self {
        Self::with_options(device, queue, basis, ReconstructorOptions::default())
    }

    /// [`Reconstructor::new`] with settings.
    pub fn with_options(
        device: &'a wgpu::Device,
        queue: &'a wgpu::Queue,
        basis: &'a Basis,
        options: ReconstructorOptions,
    ) -> Self {
        Self {
            device,
            queue,
            basis,
            gather: GatherKernel::new(device),
            matmul: MatmulKernel::new(device, options.tile),
            options,
        }
    }

    fn prepare(
        &self,
        stack: &Stack,
        sampling: &Sampling,
        lambda: Lambda,
    ) -> Result<Prepared, GpuError> {
        lambda.check()?;
        let (samples_y, samples_c, planes) = super::gather::sample_tables(stack, sampling);
        let mut a = Vec::with_capacity(3);
        let mut k4 = [0u32; 3];
        for c in 0..3 {
            let m = shared_inverse(
                sampling
                    .design_all(self.basis.channels[c].u.as_ref(), c)
                    .as_ref(),
                lambda.of(c),
                CHANNEL_NAMES[c],
            )?;
            let (packed, g) = pack_a(m.as_ref());
            k4[c] = g;
            a.push(storage_buffer(
                self.device,
                "btfgpu shared inverse",
                &packed,
            ));
        }
        Ok(Prepared {
            a: a.try_into().map_err(|_| ()).expect("three channels"),
            k4,
            samples_y: storage_buffer(self.device, "btfgpu samples y", &samples_y),
            samples_c: storage_buffer(self.device, "btfgpu samples c", &samples_c),
            planes,
        })
    }

    /// Texels per chunk for this problem: every binding within the device's limit, a
    /// multiple of the multiply's workgroup width.
    pub fn chunk_texels(&self, planes: usize, sampling: &Sampling) -> Result<usize, GpuError> {
        let limit = super::binding_limit(self.device);
        let kmax = self
            .basis
            .channels
            .iter()
            .map(|c| c.rank())
            .max()
            .unwrap_or(1);
        let widest = planes
            .max(sampling.len(0))
            .max(2 * sampling.len(1))
            .max(kmax)
            .max(1) as u64;
        let quantum = self.options.tile.texels_per_workgroup() as u64;
        let mut chunk = limit / (4 * widest);
        // Every dispatch within the device's per-dimension workgroup limit: the gather
        // runs one texel per invocation, the multiply `workgroup * cols` vec4 columns per
        // workgroup.
        let max_wg = self.device.limits().max_compute_workgroups_per_dimension as u64;
        let t = self.options.tile;
        chunk = chunk
            .min(max_wg * super::gather::WORKGROUP as u64)
            .min(max_wg * (t.workgroup * t.cols) as u64 * 4);
        if self.options.max_chunk_texels > 0 {
            chunk = chunk.min(self.options.max_chunk_texels as u64);
        }
        if chunk >= quantum {
            chunk -= chunk % quantum;
        } else {
            chunk -= chunk % 4;
        }
        if chunk == 0 {
            return Err(GpuError::Limits(format!(
                "a row of {widest} values does not fit the device's {limit}-byte storage binding"
            )));
        }
        Ok(chunk as usize)
    }

    /// Runs the kernels on texels `t0..t1`; returns the coefficient buffers (k x stride
    /// each) and the per-texel flags.
    fn run_chunk(
        &self,
        prep: &Prepared,
        stack: &Stack,
        sampling: &Sampling,
        t0: usize,
        t1: usize,
    ) -> Result<([wgpu::Buffer; 3], usize, Vec<u32>), GpuError> {
        let n = t1 - t0;
        let stride = n.next_multiple_of(4);
        let mut planes = Vec::with_capacity(prep.planes * n);
        for (_, ps) in &stack.images {
            for p in ps {
                planes.extend_from_slice(&p[t0..t1]);
            }
        }
        let dev = self.device;
        let stack_buf = storage_buffer(dev, "btfgpu stack", &planes);
        drop(planes);
        let (ny, nc) = (sampling.len(0), sampling.len(1));
        let sb_y = output_buffer(dev, "btfgpu sb y", (ny * stride * 4) as u64);
        let sb_c = output_buffer(dev, "btfgpu sb c", (2 * nc * stride * 4) as u64);
        let flags = output_buffer(dev, "btfgpu flags", (n * 4) as u64);
        let poison = |b: &wgpu::Buffer| {
            if self.options.poison_outputs {
                let nan = vec![0xFFFF_FFFFu32; (b.size() / 4) as usize];
                self.queue.write_buffer(b, 0, bytemuck::cast_slice(&nan));
            }
        };
        poison(&sb_y);
        poison(&sb_c);
        poison(&flags);
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("btfgpu reconstruct"),
        });
        self.gather.encode(
            dev,
            &mut enc,
            GatherParams {
                texels: n as u32,
                stride: stride as u32,
                n_y: ny as u32,
                n_c: nc as u32,
            },
            &GatherBuffers {
                stack: &stack_buf,
                samples_y: &prep.samples_y,
                samples_c: &prep.samples_c,
                sb_y: &sb_y,
                sb_c: &sb_c,
                flags: &flags,
            },
        );
        let t4 = (stride / 4) as u32;
        let mut outs = Vec::with_capacity(3);
        for c in 0..3 {
            let k = self.basis.channels[c].rank();
            let out = output_buffer(dev, "btfgpu coefficients", (k * stride * 4) as u64);
            poison(&out);
            let ns = sampling.len(c);
            if ns == 0 {
                // No samples: the shared inverse is k x 0 and the coefficients are 0.
                enc.clear_buffer(&out, 0, None);
            } else {
                // U and V rows share one buffer; V starts after the n_c U rows.
                let b = match c {
                    0 => sb_y.clone(),
                    _ => sb_c.clone(),
                };
                let params = MatmulParams {
                    n: ns as u32,
                    k: k as u32,
                    k4: prep.k4[c],
                    t4,
                };
                if c == 2 {
                    let v_rows = output_buffer(dev, "btfgpu sb v", (nc * stride * 4) as u64);
                    enc.copy_buffer_to_buffer(
                        &sb_c,
                        (nc * stride * 4) as u64,
                        &v_rows,
                        0,
                        (nc * stride * 4) as u64,
                    );
                    self.matmul
                        .encode(dev, &mut enc, params, &prep.a[c], &v_rows, &out)?;
                } else {
                    self.matmul
                        .encode(dev, &mut enc, params, &prep.a[c], &b, &out)?;
                }
            }
            outs.push(out);
        }
        self.queue.submit([enc.finish()]);
        let flags = read_buffer::<u32>(dev, self.queue, &flags, n)?;
        Ok((
            outs.try_into().map_err(|_| ()).expect("three channels"),
            stride,
            flags,
        ))
    }

    /// Exact solves of a chunk's flagged texels of channel `c` into `coef` (column 0 =
    /// texel `t0`).
    #[allow(clippy::too_many_arguments)] // the problem, the channel and the output window
    fn solve_flagged_channel(
        &self,
        stack: &Stack,
        sampling: &Sampling,
        lambda: Lambda,
        c: usize,
        flagged: &[usize],
        coef: &mut Coefficients,
        t0: usize,
    ) -> Result<FlaggedCounts, GpuError> {
        let u = self.basis.channels[c].u.as_ref();
        Ok(solve_flagged(
            u,
            stack,
            sampling,
            c,
            lambda.of(c),
            flagged,
            coef,
            t0,
        )?)
    }

    /// Reconstructs all texels chunk by chunk, handing each chunk's coefficients (k x n per
    /// channel, flagged texels already solved) to `sink`; `progress(texels_done)`.
    pub fn reconstruct_chunks<E: From<GpuError>>(
        &self,
        stack: &Stack,
        sampling: &Sampling,
        lambda: Lambda,
        progress: &mut dyn FnMut(usize),
        sink: &mut ChunkSink<'_, E>,
    ) -> Result<[FlaggedCounts; 3], E> {
        let prep = self.prepare(stack, sampling, lambda)?;
        let texels = stack.texels;
        let chunk = self.chunk_texels(prep.planes, sampling)?;
        let mut counts = [FlaggedCounts::default(); 3];
        let mut t0 = 0;
        while t0 < texels {
            let t1 = (t0 + chunk).min(texels);
            let n = t1 - t0;
            let (bufs, stride, flags) = self.run_chunk(&prep, stack, sampling, t0, t1)?;
            let mut out = Vec::with_capacity(3);
            for (c, count) in counts.iter_mut().enumerate() {
                let k = self.basis.channels[c].rank();
                let data = read_buffer::<f32>(self.device, self.queue, &bufs[c], k * stride)?;
                let mut coef = Mat::<f32>::from_fn(k, n, |j, i| data[j * stride + i]);
                let flagged = flagged_texels(&flags, c, t0);
                *count += self
                    .solve_flagged_channel(stack, sampling, lambda, c, &flagged, &mut coef, t0)?;
                out.push(coef);
            }
            sink(t0, out.try_into().map_err(|_| ()).expect("three channels"))?;
            t0 = t1;
            progress(t1);
        }
        Ok(counts)
    }

    /// Reconstructs all texels and returns the coefficients (k x texels per channel) on
    /// the CPU, with the flagged texel counts.
    pub fn reconstruct(
        &self,
        stack: &Stack,
        sampling: &Sampling,
        lambda: Lambda,
        progress: &mut dyn FnMut(usize),
    ) -> Result<([Coefficients; 3], [FlaggedCounts; 3]), GpuError> {
        let ranks = [0, 1, 2].map(|c| self.basis.channels[c].rank());
        crate::solve::assemble(ranks, stack.texels, |sink: &mut ChunkSink<'_, GpuError>| {
            self.reconstruct_chunks(stack, sampling, lambda, progress, sink)
        })
    }

    /// Reconstructs a capture that fits one chunk and leaves the coefficients in device
    /// buffers for the caller's shaders (flagged texels are solved on the CPU and written
    /// back into the buffers).
    pub fn reconstruct_to_buffers(
        &self,
        stack: &Stack,
        sampling: &Sampling,
        lambda: Lambda,
    ) -> Result<GpuCoefficients, GpuError> {
        let prep = self.prepare(stack, sampling, lambda)?;
        let texels = stack.texels;
        let chunk = self.chunk_texels(prep.planes, sampling)?;
        if texels > chunk {
            return Err(GpuError::Limits(format!(
                "{texels} texels do not fit one chunk of {chunk} on this device; use reconstruct()"
            )));
        }
        let (bufs, stride, flags) = self.run_chunk(&prep, stack, sampling, 0, texels)?;
        let mut counts = [FlaggedCounts::default(); 3];
        for c in 0..3 {
            let list = flagged_texels(&flags, c, 0);
            if list.is_empty() {
                continue;
            }
            let k = self.basis.channels[c].rank();
            let mut data = read_buffer::<f32>(self.device, self.queue, &bufs[c], k * stride)?;
            let mut coef = Mat::<f32>::from_fn(k, texels, |j, t| data[j * stride + t]);
            counts[c] =
                self.solve_flagged_channel(stack, sampling, lambda, c, &list, &mut coef, 0)?;
            for &t in &list {
                for j in 0..k {
                    data[j * stride + t] = coef[(j, t)];
                }
            }
            self.queue
                .write_buffer(&bufs[c], 0, bytemuck::cast_slice(&data));
        }
        Ok(GpuCoefficients {
            ranks: [0, 1, 2].map(|c| self.basis.channels[c].rank()),
            buffers: bufs,
            texels,
            stride,
            flagged: counts,
        })
    }
}

/// Texels (global indices, the chunk starting at `t0`) whose gather flag marks an invalid
/// sample of channel `c`.
fn flagged_texels(flags: &[u32], c: usize, t0: usize) -> Vec<usize> {
    let bit = if c == 0 { FLAG_Y } else { FLAG_C };
    (0..flags.len())
        .filter(|&i| flags[i] & bit != 0)
        .map(|i| t0 + i)
        .collect()
}
