//! The blocking use of a [`Reconstructor`]: a CPU image stack streamed through the device
//! chunk by chunk (chunks sized from the device's limits), coefficients read back, and the
//! flagged texels solved exactly on the CPU.

use super::*;

impl<B: Borrow<Basis>> Reconstructor<B> {
    /// Texels per chunk for this problem: every binding within the device's limit, every
    /// dispatch within its per-dimension workgroup limit, a multiple of the multiply's
    /// workgroup width.
    pub fn chunk_texels(&self, planes: usize, sampling: &SampleMap) -> Result<usize, GpuError> {
        let limit = crate::gpu::binding_limit(&self.device);
        let kmax = (0..3).map(|c| self.rank(c)).max().unwrap_or(1);
        let widest = planes
            .max(sampling.len(0))
            .max(2 * sampling.len(1))
            .max(kmax)
            .max(1) as u64;
        let kernel = self.choice.kernel;
        let quantum = kernel.texels_per_workgroup() as u64;
        let mut chunk = limit / (4 * widest);
        // The gather runs one texel per invocation, the multiply a kernel-dependent number
        // of vec4 columns per workgroup.
        let max_wg = self.device.limits().max_compute_workgroups_per_dimension as u64;
        chunk = chunk
            .min(max_wg * crate::gpu::gather::WORKGROUP as u64)
            .min(max_wg * kernel.texels_per_workgroup() as u64);
        // The texture kernel's operands (samples x texels / 4 vec4) must fit its textures.
        if let Some(max) = kernel.max_operand_vec4(&self.device.limits()) {
            let n = sampling.len(0).max(sampling.len(1)).max(1) as u64;
            chunk = chunk.min(max / n * 4);
        }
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

    /// Uploads texels `t0..t0 + out.texels` of a CPU stack, runs the kernels into `out`
    /// and returns the per-texel flags (the submission and the readback inside error
    /// scopes).
    pub(super) fn run_chunk(
        &self,
        problem: &GpuProblem,
        stack: &Stack,
        out: &GpuOutputs,
        t0: usize,
    ) -> Result<Vec<u32>, GpuError> {
        let t1 = t0 + out.texels;
        scoped(&self.device, "reconstructing a chunk", || {
            let mut planes = Vec::with_capacity(problem.planes * out.texels);
            for (_, ps) in &stack.images {
                for p in ps {
                    planes.extend_from_slice(&p[t0..t1]);
                }
            }
            let stack_buf = storage_buffer(&self.device, "btfgpu stack", &planes);
            drop(planes);
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("btfgpu reconstruct"),
                });
            self.encode(&mut enc, problem, &stack_buf, out)?;
            self.queue.submit([enc.finish()]);
            read_buffer::<u32>(&self.device, &self.queue, &out.flags, out.texels)
        })
    }

    /// Exact solves of a chunk's flagged texels of channel `c` into `coef` (column 0 =
    /// texel `t0`).
    #[allow(clippy::too_many_arguments)] // the problem, the channel and the output window
    pub(super) fn solve_flagged_channel(
        &self,
        stack: &Stack,
        sampling: &SampleMap,
        lambda: Lambda,
        c: usize,
        flagged: &[usize],
        coef: &mut Coefficients,
        t0: usize,
    ) -> Result<FlaggedCounts, GpuError> {
        let u = self.basis().channels[c].u.as_ref();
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
    /// channel, flagged texels already solved) to `sink`; `progress(texels_done)`. Blocks
    /// on each chunk's readback.
    pub(crate) fn reconstruct_chunks<E: From<GpuError>>(
        &self,
        stack: &Stack,
        sampling: &SampleMap,
        lambda: Lambda,
        progress: &mut dyn FnMut(usize),
        sink: &mut ChunkSink<'_, E>,
    ) -> Result<[FlaggedCounts; 3], E> {
        let problem = self.prepare_stack(stack, sampling, lambda)?;
        self.reconstruct_prepared(&problem, stack, sampling, lambda, progress, sink)
    }

    /// [`Reconstructor::reconstruct_chunks`] for a problem already prepared (its shared
    /// inverses uploaded): the stacks of one capture's row blocks share one problem.
    /// `sampling` and `lambda` must be the ones `problem` was prepared with.
    pub(crate) fn reconstruct_prepared<E: From<GpuError>>(
        &self,
        problem: &GpuProblem,
        stack: &Stack,
        sampling: &SampleMap,
        lambda: Lambda,
        progress: &mut dyn FnMut(usize),
        sink: &mut ChunkSink<'_, E>,
    ) -> Result<[FlaggedCounts; 3], E> {
        let texels = stack.texels;
        let chunk = problem.chunk;
        let mut counts = [FlaggedCounts::default(); 3];
        // One set of buffers for the full chunks, another for the last, shorter one.
        let mut full: Option<GpuOutputs> = None;
        let mut t0 = 0;
        while t0 < texels {
            let t1 = (t0 + chunk).min(texels);
            let n = t1 - t0;
            let last;
            let out = match &full {
                Some(o) if o.texels == n => o,
                _ if n == chunk => full.insert(self.outputs(problem, n)?),
                _ => {
                    last = self.outputs(problem, n)?;
                    &last
                }
            };
            let start = std::time::Instant::now();
            let flags = self.run_chunk(problem, stack, out, t0)?;
            self.add_time(|t| &mut t.kernels, start);
            let mut coefs = Vec::with_capacity(3);
            for (c, count) in counts.iter_mut().enumerate() {
                let (k, stride) = (out.ranks[c], out.stride);
                let start = std::time::Instant::now();
                let data = read_buffer::<f32>(
                    &self.device,
                    &self.queue,
                    &out.coefficients[c],
                    k * stride,
                )?;
                let mut coef = Mat::<f32>::from_fn(k, n, |j, i| data[j * stride + i]);
                if let Some(d) = &problem.shifts[c] {
                    crate::solve::add_shift(&mut coef, d);
                }
                self.add_time(|t| &mut t.readback, start);
                let start = std::time::Instant::now();
                let flagged = flagged_texels(&flags, c, t0);
                *count += self
                    .solve_flagged_channel(stack, sampling, lambda, c, &flagged, &mut coef, t0)?;
                self.add_time(|t| &mut t.flagged, start);
                coefs.push(coef);
            }
            sink(
                t0,
                coefs.try_into().map_err(|_| ()).expect("three channels"),
            )?;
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
        sampling: &SampleMap,
        lambda: Lambda,
        progress: &mut dyn FnMut(usize),
    ) -> Result<([Coefficients; 3], [FlaggedCounts; 3]), GpuError> {
        let ranks = [0, 1, 2].map(|c| self.rank(c));
        crate::solve::assemble(ranks, stack.texels, |sink: &mut ChunkSink<'_, GpuError>| {
            self.reconstruct_chunks(stack, sampling, lambda, progress, sink)
        })
    }

    /// Reconstructs a CPU stack that fits one launch and leaves the coefficients in device
    /// buffers for the caller's shaders (flagged texels solved exactly on the CPU and
    /// written back into the buffers). Blocks until done.
    pub fn reconstruct_to_buffers(
        &self,
        stack: &Stack,
        sampling: &SampleMap,
        lambda: Lambda,
    ) -> Result<GpuCoefficients, GpuError> {
        let problem = self.prepare_stack(stack, sampling, lambda)?;
        let out = self.outputs(&problem, stack.texels)?;
        self.run_chunk(&problem, stack, &out, 0)?;
        let flagged = self.solve_flagged(&problem, stack, sampling, lambda, &out, 0)?;
        Ok(GpuCoefficients {
            ranks: out.ranks,
            texels: out.texels,
            stride: out.stride,
            buffers: out.coefficients,
            flagged,
        })
    }
}

/// Texels (global indices, the chunk starting at `t0`) whose gather flag marks an invalid
/// sample of channel `c`.
pub(super) fn flagged_texels(flags: &[u32], c: usize, t0: usize) -> Vec<usize> {
    let bit = if c == 0 { FLAG_Y } else { FLAG_C };
    (0..flags.len())
        .filter(|&i| flags[i] & bit != 0)
        .map(|i| t0 + i)
        .collect()
}
