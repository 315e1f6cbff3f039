//! The GPU reconstruction driver: per chunk of texels, the gather kernel, then the batched
//! multiply for each channel, and exact CPU solves of the flagged texels.
//!
//! A [`Reconstructor`] owns clones of the caller's `wgpu::Device` and `Queue` (both are
//! reference-counted handles) and holds the class basis as anything that borrows one
//! (`Arc<Basis>` by default, so a render loop can keep it; `&Basis` for a scoped run).
//! Two ways to use it:
//!
//! - **Blocking, CPU results**: [`Reconstructor::reconstruct`] and
//!   [`Reconstructor::reconstruct_chunks`] stream a CPU image stack through the device
//!   chunk by chunk and hand back coefficients with flagged texels solved exactly.
//! - **Recorded, GPU results**: [`Reconstructor::prepare`] uploads a problem once (the
//!   shared inverses and sample tables), [`Reconstructor::outputs`] allocates result
//!   buffers (or the caller keeps their own [`GpuOutputs`] between frames), and
//!   [`Reconstructor::encode`] records the kernels into the caller's command encoder,
//!   reading image planes from a buffer already on the device. Nothing is submitted and
//!   nothing waits. Flagged texels (an invalid, non-finite sample) keep the kernels'
//!   result, which counts their invalid samples as 0, and are marked in
//!   [`GpuOutputs::flags`]; [`Reconstructor::solve_flagged`] fixes them with one readback
//!   of the flags and exact CPU solves when the caller has the planes on the CPU too.
//!
//! Chunks are sized from the device's storage binding limit (lavapipe and the WebGPU
//! defaults: 128 MiB) and every dispatch from `max_compute_workgroups_per_dimension`, so
//! any texel count runs in bounded device memory on any adapter. Device errors (out of
//! memory, validation) inside the blocking calls are caught with error scopes and
//! returned as [`GpuError::Wgpu`], never left to wgpu's default handler, which panics.

mod blocking;

use blocking::flagged_texels;

use std::borrow::Borrow;
use std::sync::Arc;

use faer::Mat;

use super::gather::{GatherBuffers, GatherKernel, GatherParams, FLAG_C, FLAG_Y};
use super::matmul::{pack_a, Kernel, MatmulKernel, MatmulParams};
use super::{output_buffer, read_buffer, storage_buffer, GpuError};
use crate::basis::Basis;
use crate::capture::Kind;
use crate::solve::{
    solve_flagged, ChunkSink, Coefficients, FlaggedCounts, Lambda, SampleMap, Stack,
};

/// Settings of the GPU path.
#[derive(Clone, Copy, Debug, Default)]
pub struct ReconstructorOptions {
    /// Pin the multiply kernel (`None`: the adapter's choice, [`super::tune::choose`]:
    /// the only candidate, the cached winner, or tuned now and cached).
    pub kernel: Option<Kernel>,
    /// Upper bound on texels per chunk (0: from the device limits only).
    pub max_chunk_texels: usize,
    /// Fill every output buffer with NaN before the kernels run, so that an element a
    /// kernel fails to write shows (a testing aid; costs an upload per buffer).
    pub poison_outputs: bool,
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

/// A problem on the device: one capture layout's sampling and lambda as the three shared
/// inverses and the gather's sample tables. Prepared once, used for any number of
/// [`Reconstructor::encode`] calls (every frame of a viewer, every chunk of a capture).
pub struct GpuProblem {
    a: [wgpu::Buffer; 3],
    k4: [u32; 3],
    samples_y: wgpu::Buffer,
    samples_c: wgpu::Buffer,
    planes: usize,
    samples: [usize; 2],
    ranks: [usize; 3],
    chunk: usize,
    shifts: [Option<Vec<f32>>; 3],
}

impl GpuProblem {
    /// Per channel, the prior's constant (`m - M A m`) under the class-mean prior: the
    /// kernels compute `M b`, and the host adds it after the readback
    /// (`Reconstructor::reconstruct_prepared`, [`Reconstructor::solve_flagged`]); a
    /// caller of [`Reconstructor::encode`] adds it itself.
    pub fn shifts(&self) -> &[Option<Vec<f32>>; 3] {
        &self.shifts
    }

    /// Image planes the input buffer holds per texel: one per mono image and three (R, G,
    /// B) per rgb image, in the capture's image order.
    pub fn planes(&self) -> usize {
        self.planes
    }

    /// The most texels one [`Reconstructor::encode`] may cover on this device (every
    /// binding and dispatch within its limits).
    pub fn max_texels(&self) -> usize {
        self.chunk
    }

    /// Rank per channel (Y, U, V).
    pub fn ranks(&self) -> [usize; 3] {
        self.ranks
    }
}

/// Result buffers of one [`Reconstructor::encode`] over `texels` texels, plus the
/// kernels' scratch. Allocate once with [`Reconstructor::outputs`] and reuse.
pub struct GpuOutputs {
    /// Per channel (Y, U, V): `k x stride` f32, coefficient j of texel t at
    /// `j * stride + t` (the layout [`crate::gpu::decode`] and a viewer's shaders read).
    pub coefficients: [wgpu::Buffer; 3],
    /// Per texel: `FLAG_Y` (1) if a Y sample was invalid, `FLAG_C` (2) if a U/V sample was.
    pub flags: wgpu::Buffer,
    /// Texels.
    pub texels: usize,
    /// Row stride in f32 (texels rounded up to a multiple of 4).
    pub stride: usize,
    /// Rank per channel.
    pub ranks: [usize; 3],
    sb_y: wgpu::Buffer,
    sb_c: wgpu::Buffer,
    sb_v: wgpu::Buffer,
}

/// Runs `f` inside out-of-memory and validation error scopes of `device` and returns the
/// first error they caught as [`GpuError::Wgpu`] (instead of wgpu's default handler, which
/// panics). Errors of work submitted inside `f` are caught too: native wgpu reports them
/// when the call that causes them returns.
pub fn scoped<T>(
    device: &wgpu::Device,
    what: &str,
    f: impl FnOnce() -> Result<T, GpuError>,
) -> Result<T, GpuError> {
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let out = f();
    // Scopes pop in reverse order of their pushes.
    let v = pollster::block_on(validation.pop());
    let o = pollster::block_on(oom.pop());
    match o.or(v) {
        Some(e) => Err(GpuError::Wgpu {
            what: what.to_string(),
            message: e.to_string(),
        }),
        None => out,
    }
}

/// Host wall time of the GPU path's phases, seconds, summed since the last
/// [`Reconstructor::take_times`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpuTimes {
    /// The shared inverses (CPU, f64) and their upload ([`Reconstructor::prepare`]).
    pub inverse: f64,
    /// Each chunk's planes uploaded, the gather and the multiplies run and the flags read
    /// back: submission to completion.
    pub kernels: f64,
    /// The coefficients read back.
    pub readback: f64,
    /// The exact solves of flagged texels (CPU).
    pub flagged: f64,
}

impl GpuTimes {
    /// The phases as `(name, seconds)` (`reconstruct -v` prints them as `solve: NAME`).
    pub fn stages(&self) -> Vec<(String, f64)> {
        [
            ("inverse", self.inverse),
            ("kernels", self.kernels),
            ("readback", self.readback),
            ("flagged", self.flagged),
        ]
        .into_iter()
        .map(|(n, t)| (n.to_string(), t))
        .collect()
    }
}

/// Runs the reconstruction on a caller's device and queue.
pub struct Reconstructor<B: Borrow<Basis> = Arc<Basis>> {
    device: wgpu::Device,
    queue: wgpu::Queue,
    basis: B,
    gather: GatherKernel,
    matmul: MatmulKernel,
    options: ReconstructorOptions,
    choice: super::tune::Choice,
    times: std::sync::Mutex<GpuTimes>,
}

impl<B: Borrow<Basis>> Reconstructor<B> {
    /// Compiles the kernels on `device`; keeps clones of the device and queue handles and
    /// the basis (`Arc<Basis>` to own it, `&Basis` to borrow).
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, basis: B) -> Self {
        Self::with_options(device, queue, basis, ReconstructorOptions::default())
    }

    /// [`Reconstructor::new`] with settings. A pinned kernel that does not fit the
    /// device's limits, or a tuner that fails, falls back to the adapter's default kernel
    /// (use [`Reconstructor::try_with_options`] to get the error instead).
    pub fn with_options(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        basis: B,
        options: ReconstructorOptions,
    ) -> Self {
        let info = device.adapter_info();
        let choice =
            super::tune::choose(device, queue, &info, options.kernel).unwrap_or_else(|_| {
                super::tune::Choice {
                    kernel: super::tune::default_kernel_for(&super::matmul::Target::of(device)),
                    source: super::tune::Source::Default,
                    measured: Vec::new(),
                    cache: None,
                }
            });
        Self::build(device, queue, basis, options, choice)
    }

    /// [`Reconstructor::with_options`] that returns the kernel choice's error (a pinned
    /// kernel over the device's limits, a failed tuning run).
    pub fn try_with_options(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        basis: B,
        options: ReconstructorOptions,
    ) -> Result<Self, GpuError> {
        let info = device.adapter_info();
        let choice = super::tune::choose(device, queue, &info, options.kernel)?;
        Ok(Self::build(device, queue, basis, options, choice))
    }

    fn build(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        basis: B,
        options: ReconstructorOptions,
        choice: super::tune::Choice,
    ) -> Self {
        Self {
            gather: GatherKernel::new(device),
            matmul: MatmulKernel::with_kernel(device, choice.kernel),
            device: device.clone(),
            queue: queue.clone(),
            basis,
            options,
            choice,
            times: Default::default(),
        }
    }

    /// Where the time went since the last call (or since the reconstructor was made),
    /// and a fresh start.
    pub fn take_times(&self) -> GpuTimes {
        std::mem::take(&mut *self.lock_times())
    }

    fn lock_times(&self) -> std::sync::MutexGuard<'_, GpuTimes> {
        // The times are plain sums: a panic elsewhere cannot leave them inconsistent.
        self.times.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn add_time(&self, field: fn(&mut GpuTimes) -> &mut f64, since: std::time::Instant) {
        *field(&mut self.lock_times()) += since.elapsed().as_secs_f64();
    }

    /// The multiply kernel in use and how it was chosen.
    pub fn kernel_choice(&self) -> &super::tune::Choice {
        &self.choice
    }

    /// The class basis.
    pub fn basis(&self) -> &Basis {
        self.basis.borrow()
    }

    /// The device the kernels run on.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue work is submitted to.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    fn rank(&self, c: usize) -> usize {
        self.basis().channels[c].rank()
    }

    /// Uploads a problem: the shared inverses of `sampling` at `lambda` (computed on the
    /// CPU in f64) and the sample tables for a capture whose images have `kinds`, in
    /// order (the planes' layout, see [`GpuProblem::planes`]).
    pub fn prepare(
        &self,
        kinds: &[Kind],
        sampling: &SampleMap,
        lambda: Lambda,
    ) -> Result<GpuProblem, GpuError> {
        lambda.check()?;
        let start = std::time::Instant::now();
        let (samples_y, samples_c, planes) = super::gather::sample_tables_for(kinds, sampling)?;
        let mut ms = Vec::with_capacity(3);
        let mut shifts: [Option<Vec<f32>>; 3] = Default::default();
        for (c, shift) in shifts.iter_mut().enumerate() {
            let u = self.basis().channels[c].u.as_ref();
            let (m, shift_f64) = sampling.inverse_and_shift(u, c, None, lambda.of(c))?;
            *shift = shift_f64.map(|d| d.iter().map(|&x| x as f32).collect());
            ms.push(m);
        }
        let chunk = self.chunk_texels(planes, sampling)?;
        let problem = scoped(&self.device, "uploading the shared inverses", || {
            let mut a = Vec::with_capacity(3);
            let mut k4 = [0u32; 3];
            for (c, m) in ms.iter().enumerate() {
                let (packed, g) = pack_a(m.as_ref());
                k4[c] = g;
                a.push(storage_buffer(
                    &self.device,
                    "btfgpu shared inverse",
                    &packed,
                ));
            }
            Ok(GpuProblem {
                a: a.try_into().map_err(|_| ()).expect("three channels"),
                k4,
                samples_y: storage_buffer(&self.device, "btfgpu samples y", &samples_y),
                samples_c: storage_buffer(&self.device, "btfgpu samples c", &samples_c),
                planes,
                samples: [sampling.len(0), sampling.len(1)],
                ranks: [0, 1, 2].map(|c| self.rank(c)),
                chunk,
                shifts,
            })
        });
        self.add_time(|t| &mut t.inverse, start);
        problem
    }

    /// [`Reconstructor::prepare`] for a CPU image stack's layout.
    pub fn prepare_stack(
        &self,
        stack: &Stack,
        sampling: &SampleMap,
        lambda: Lambda,
    ) -> Result<GpuProblem, GpuError> {
        let kinds: Vec<Kind> = stack.images.iter().map(|(k, _)| *k).collect();
        self.prepare(&kinds, sampling, lambda)
    }

    /// Result and scratch buffers for `texels` texels of `problem` (at most
    /// [`GpuProblem::max_texels`]).
    pub fn outputs(&self, problem: &GpuProblem, texels: usize) -> Result<GpuOutputs, GpuError> {
        if texels > problem.chunk {
            return Err(GpuError::Limits(format!(
                "{texels} texels do not fit one launch of at most {} on this device; split them (GpuProblem::max_texels)",
                problem.chunk
            )));
        }
        let stride = texels.next_multiple_of(4);
        let [ny, nc] = problem.samples;
        let dev = &self.device;
        scoped(dev, "allocating the result buffers", || {
            Ok(GpuOutputs {
                coefficients: problem
                    .ranks
                    .map(|k| output_buffer(dev, "btfgpu coefficients", (k * stride * 4) as u64)),
                flags: output_buffer(dev, "btfgpu flags", (texels * 4) as u64),
                texels,
                stride,
                ranks: problem.ranks,
                sb_y: output_buffer(dev, "btfgpu sb y", (ny * stride * 4) as u64),
                sb_c: output_buffer(dev, "btfgpu sb c", (2 * nc * stride * 4) as u64),
                sb_v: output_buffer(dev, "btfgpu sb v", (nc * stride * 4) as u64),
            })
        })
    }

    /// Records the reconstruction of `out.texels` texels into `encoder`: the gather from
    /// `planes` (a storage buffer of `problem.planes() x out.texels` f32, plane-major:
    /// plane p of texel t at `p * out.texels + t`; values as in the capture's images,
    /// linear RGB or luminance) and the three channels' multiplies into
    /// `out.coefficients`. Submits nothing and waits for nothing; the caller submits the
    /// encoder. Shapes and sizes are checked here, so a mismatch is an error, not a
    /// device fault.
    pub fn encode(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        problem: &GpuProblem,
        planes: &wgpu::Buffer,
        out: &GpuOutputs,
    ) -> Result<(), GpuError> {
        let n = out.texels;
        if out.ranks != problem.ranks || n > problem.chunk {
            return Err(GpuError::Limits(format!(
                "outputs for {n} texels of ranks {:?} do not belong to this problem (ranks {:?}, at most {} texels)",
                out.ranks, problem.ranks, problem.chunk
            )));
        }
        let need = (problem.planes * n * 4) as u64;
        if planes.size() < need {
            return Err(GpuError::Limits(format!(
                "the planes buffer holds {} bytes, but {} planes of {n} texels need {need}",
                planes.size(),
                problem.planes
            )));
        }
        if n == 0 {
            return Ok(());
        }
        let dev = &self.device;
        if self.options.poison_outputs {
            let mut bufs: Vec<&wgpu::Buffer> = out.coefficients.iter().collect();
            bufs.extend([&out.flags, &out.sb_y, &out.sb_c, &out.sb_v]);
            for b in bufs {
                let nan = vec![0xFFFF_FFFFu32; (b.size() / 4) as usize];
                self.queue.write_buffer(b, 0, bytemuck::cast_slice(&nan));
            }
        }
        let [ny, nc] = problem.samples;
        let stride = out.stride;
        self.gather.encode(
            dev,
            encoder,
            GatherParams {
                texels: n as u32,
                stride: stride as u32,
                n_y: ny as u32,
                n_c: nc as u32,
            },
            &GatherBuffers {
                stack: planes,
                samples_y: &problem.samples_y,
                samples_c: &problem.samples_c,
                sb_y: &out.sb_y,
                sb_c: &out.sb_c,
                flags: &out.flags,
            },
        );
        let t4 = (stride / 4) as u32;
        for c in 0..3 {
            let k = problem.ranks[c];
            let dst = &out.coefficients[c];
            let ns = problem.samples[if c == 0 { 0 } else { 1 }];
            if ns == 0 {
                // No samples: the shared inverse is k x 0 and the coefficients are 0.
                encoder.clear_buffer(dst, 0, None);
                continue;
            }
            let params = MatmulParams {
                n: ns as u32,
                k: k as u32,
                k4: problem.k4[c],
                t4,
            };
            // U and V rows share sb_c; V's rows start after the n_c U rows.
            let b = match c {
                0 => &out.sb_y,
                1 => &out.sb_c,
                _ => {
                    let bytes = (nc * stride * 4) as u64;
                    encoder.copy_buffer_to_buffer(&out.sb_c, bytes, &out.sb_v, 0, bytes);
                    &out.sb_v
                }
            };
            self.matmul
                .encode(dev, encoder, params, &problem.a[c], b, dst)?;
        }
        Ok(())
    }

    /// Reads `out.flags` back (the one readback of the GPU path) and replaces the flagged
    /// texels' coefficients in `out.coefficients` by exact solves over their valid
    /// samples, from the CPU `stack` (texels `t0..t0 + out.texels` of it) the planes came
    /// from. Returns the flagged counts per channel.
    pub fn solve_flagged(
        &self,
        problem: &GpuProblem,
        stack: &Stack,
        sampling: &SampleMap,
        lambda: Lambda,
        out: &GpuOutputs,
        t0: usize,
    ) -> Result<[FlaggedCounts; 3], GpuError> {
        let flags = read_buffer::<u32>(&self.device, &self.queue, &out.flags, out.texels)?;
        let mut counts = [FlaggedCounts::default(); 3];
        for (c, count) in counts.iter_mut().enumerate() {
            let list = flagged_texels(&flags, c, t0);
            let shift = problem.shifts[c].as_deref();
            if list.is_empty() && shift.is_none() {
                continue;
            }
            let (k, stride, n) = (out.ranks[c], out.stride, out.texels);
            let buf = &out.coefficients[c];
            let mut data = read_buffer::<f32>(&self.device, &self.queue, buf, k * stride)?;
            let mut coef = Mat::<f32>::from_fn(k, n, |j, t| data[j * stride + t]);
            if let Some(d) = shift {
                crate::solve::add_shift(&mut coef, d);
            }
            *count =
                self.solve_flagged_channel(stack, sampling, lambda, c, &list, &mut coef, t0)?;
            for j in 0..k {
                for t in 0..n {
                    data[j * stride + t] = coef[(j, t)];
                }
            }
            self.queue.write_buffer(buf, 0, bytemuck::cast_slice(&data));
        }
        Ok(counts)
    }
}
