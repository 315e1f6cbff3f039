//! The chunk solvers the streaming is written against: `ChunkSolver`, the faer
//! reference (`CpuSolver`) and the GPU one, each solving a block of texel rows chunk by
//! chunk and handing the coefficients to a sink.

use super::*;

/// One row block of a capture, loaded: the output texel of its first texel and its
/// images' planes (the block's texels only).
pub(crate) struct Block {
    /// Index, in the reconstructed output, of the block's first texel.
    pub t0: usize,
    /// The block's images.
    pub stack: Stack,
}

/// Solves the texels of a capture block by block and chunk by chunk, handing each chunk's
/// coefficients (k x n per channel, flagged texels solved, texel indices of the output) to
/// a sink. The shared part of the problem (the inverses) is made once for all blocks. The
/// faer path and the GPU path implement it, so the streaming above them is written once.
pub(crate) trait ChunkSolver {
    /// What runs: "cpu (faer)" or the adapter's description.
    fn describe(&self) -> String;

    /// Solves every texel of every block `blocks` yields (stopping at the first error);
    /// `progress(texels_done)`.
    fn solve_blocks(
        &self,
        sampling: &SampleMap,
        lambda: Lambda,
        blocks: &mut dyn Iterator<Item = Result<Block, ReconstructError>>,
        progress: &mut dyn FnMut(usize),
        sink: &mut ChunkSink<'_, ReconstructError>,
    ) -> Result<Solved, ReconstructError>;
}

/// What [`ChunkSolver::solve_blocks`] did.
pub(crate) struct Solved {
    /// Texels solved on their own, per channel.
    pub counts: [FlaggedCounts; 3],
    /// Where the solve's time went, seconds: the CPU path's inverse, gather, multiply and
    /// flagged solves; the GPU path's inverse, kernels, readback and flagged solves
    /// ([`crate::gpu::GpuTimes`]).
    pub seconds: Vec<(String, f64)>,
}

/// Adds a block's counts to a total.
pub(super) fn add_counts(total: &mut [FlaggedCounts; 3], block: [FlaggedCounts; 3]) {
    for (t, b) in total.iter_mut().zip(block) {
        *t += b;
    }
}

/// The faer reference as a `ChunkSolver`.
pub(crate) struct CpuSolver<'a> {
    /// The class basis.
    pub basis: &'a Basis,
    /// Texels gathered at a time.
    pub chunk_texels: usize,
}

impl ChunkSolver for CpuSolver<'_> {
    fn describe(&self) -> String {
        "cpu (faer)".to_string()
    }

    fn solve_blocks(
        &self,
        sampling: &SampleMap,
        lambda: Lambda,
        blocks: &mut dyn Iterator<Item = Result<Block, ReconstructError>>,
        progress: &mut dyn FnMut(usize),
        sink: &mut ChunkSink<'_, ReconstructError>,
    ) -> Result<Solved, ReconstructError> {
        let problem = crate::solve::CpuProblem::new(self.basis, sampling, lambda)?;
        let (mut counts, mut done) = ([FlaggedCounts::default(); 3], 0);
        for block in blocks {
            let block = block?;
            let c = problem.solve_chunks::<ReconstructError>(
                &block.stack,
                self.chunk_texels,
                &mut |t, chunk: [Coefficients; 3]| {
                    let n = chunk[0].ncols();
                    sink(block.t0 + t, chunk)?;
                    done += n;
                    progress(done);
                    Ok(())
                },
            )?;
            add_counts(&mut counts, c);
        }
        Ok(Solved {
            counts,
            seconds: problem.seconds(),
        })
    }
}

/// A GPU reconstructor with the description of the adapter it runs on.
pub(super) struct GpuSolver<'a> {
    pub(super) rec: Reconstructor<&'a Basis>,
    pub(super) adapter: String,
}

impl ChunkSolver for GpuSolver<'_> {
    fn describe(&self) -> String {
        self.adapter.clone()
    }

    fn solve_blocks(
        &self,
        sampling: &SampleMap,
        lambda: Lambda,
        blocks: &mut dyn Iterator<Item = Result<Block, ReconstructError>>,
        progress: &mut dyn FnMut(usize),
        sink: &mut ChunkSink<'_, ReconstructError>,
    ) -> Result<Solved, ReconstructError> {
        let (mut counts, mut done) = ([FlaggedCounts::default(); 3], 0);
        let mut problem = None;
        self.rec.take_times();
        for block in blocks {
            let block = block?;
            let problem = match &problem {
                Some(p) => p,
                None => problem.insert(self.rec.prepare_stack(&block.stack, sampling, lambda)?),
            };
            let c = self.rec.reconstruct_prepared(
                problem,
                &block.stack,
                sampling,
                lambda,
                &mut |t| progress(done + t),
                &mut |t, chunk: [Coefficients; 3]| sink(block.t0 + t, chunk),
            )?;
            done += block.stack.texels;
            add_counts(&mut counts, c);
        }
        Ok(Solved {
            counts,
            seconds: self.rec.take_times().stages(),
        })
    }
}
