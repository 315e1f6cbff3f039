//! Streaming truncated SVD: a dense BTF, delivered in blocks of rows (view-light pairs),
//! into DFMF factors, without ever holding the dense matrix.
//!
//! Each channel keeps a rank-`k` factorization `A_seen ~ U diag(s) W^T` (U: rows seen x k,
//! W: texels x k, both orthonormal) and folds in a block `B` (b rows x texels) by one
//! incremental SVD step (Brand 2002):
//!
//! ```text
//! M = [W diag(s) | B^T]              (texels x (k + b))
//! M^T M = Z S^2 Z^T                  (eigendecomposition of the small Gram matrix)
//! W <- M Z[:, :k] S[:k]^-1,  s <- S[:k],  U <- [[U, 0], [0, I]] Z[:, :k]
//! ```
//!
//! which is exact when the data's rank is at most `k`; otherwise each step discards the
//! smallest singular values of what it has seen. The working rank is the requested
//! component count plus an oversampling margin, and only the leading `components` are
//! written. Memory: `O((rows + texels) * k + texels * b)` per channel, f64 throughout.
//! The source fills the next block while the current one is folded in, the channels side
//! by side.
//!
//! The result is stored the Bonn way: `U` = left singular vectors, `SxV = W diag(s)`.

mod dense;
pub use dense::{compress_dense, write_dense_from_btf, DenseSource};

use faer::{Mat, MatRef, Par};
use thiserror::Error;

use crate::formats::dfmf::{Channel, Scalar};

/// Errors of the compressor.
#[derive(Debug, Error)]
pub enum CompressError {
    /// The data source failed (an unreadable image, say).
    #[error(transparent)]
    Source(Box<dyn std::error::Error + Send + Sync>),
    /// The eigendecomposition of a small Gram matrix did not converge.
    #[error("eigendecomposition did not converge while folding in rows {start}..{end}")]
    Svd { start: usize, end: usize },
    /// Parameters that cannot work.
    #[error("invalid compression parameters: {0}")]
    Params(String),
}

/// A dense matrix delivered in blocks of rows, several channels at once.
pub trait RowSource {
    /// Number of rows (view-light pairs).
    fn rows(&self) -> usize;
    /// Number of columns (texels).
    fn cols(&self) -> usize;
    /// Number of channels.
    fn channels(&self) -> usize;
    /// Fills `out[c]` (`end - start` x cols) with rows `start..end` of channel `c`.
    fn fill(
        &mut self,
        start: usize,
        end: usize,
        out: &mut [Mat<f64>],
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>>;
}

/// Writes encoded rows (one `[c0, c1, c2]` per texel) into the three channel blocks of
/// [`RowSource::fill`]: row `i` of the slice becomes row `i` of each block.
pub fn scatter_rows(rows: &[Vec<[f64; 3]>], out: &mut [Mat<f64>]) {
    for (i, r) in rows.iter().enumerate() {
        for (t, c) in r.iter().enumerate() {
            for (k, m) in out.iter_mut().enumerate() {
                m[(i, t)] = c[k];
            }
        }
    }
}

/// Compression settings.
#[derive(Clone, Debug)]
pub struct CompressParams {
    /// Components kept per channel.
    pub components: usize,
    /// Extra working rank during streaming (improves accuracy when the data's rank is
    /// above `components`).
    pub oversample: usize,
    /// Rows folded in per step; 0 picks [`auto_block_rows`] of the working rank.
    pub block_rows: usize,
    /// Scalar type of the written factors.
    pub scalar: Scalar,
    /// Parallelism of the dense kernels.
    pub par: Par,
}

impl Default for CompressParams {
    fn default() -> Self {
        Self {
            components: 32,
            oversample: 16,
            block_rows: 0,
            scalar: Scalar::F16,
            par: Par::rayon(0),
        }
    }
}

/// The component count a `rows` x `cols` matrix supports: its rank is at most
/// `min(rows, cols)`, so more components than that store only zeros. Returns the capped
/// count and whether it was capped.
pub fn cap_components(components: usize, rows: usize, cols: usize) -> (usize, bool) {
    let max = rows.min(cols).max(1);
    (components.min(max), components > max)
}

/// Estimated peak host memory (bytes) of compressing `rows` x `cols` per channel with
/// `channels` channels into `components` (+ oversampling): per channel the working right
/// factor and its update (`cols x (k + b)` f64, twice), and two blocks of rows of every
/// channel (`b x cols` f64: the one being folded in and the next, filled meanwhile).
pub fn estimate_memory(params: &CompressParams, rows: usize, cols: usize, channels: usize) -> u64 {
    let k = (params.components + params.oversample) as u64;
    let b = match params.block_rows {
        0 => auto_block_rows(k as usize),
        b => b,
    }
    .min(rows) as u64;
    let cols = cols as u64;
    channels as u64 * (2 * cols * (k + b) * 8 + 2 * b * cols * 8)
}

/// Rows per step for working rank `k`: a step costs about `texels * (k + b)^2` flops for
/// `b` rows, least per row near `b = k`; larger blocks keep the matrix products efficient
/// and amortise the left-factor update (measured with `btfgpu example`).
pub fn auto_block_rows(k: usize) -> usize {
    (2 * k).max(BLOCK_ROWS_MIN)
}

/// Smallest automatic block.
pub const BLOCK_ROWS_MIN: usize = 96;

/// A rank-k factorization of the rows seen so far.
pub struct IncrementalSvd {
    k_max: usize,
    u: Mat<f64>,
    s: Vec<f64>,
    w: Mat<f64>,
}

impl IncrementalSvd {
    /// An empty factorization of matrices with `cols` columns, keeping rank `k_max`.
    pub fn new(cols: usize, k_max: usize) -> Self {
        Self {
            k_max,
            u: Mat::zeros(0, 0),
            s: Vec::new(),
            w: Mat::zeros(cols, 0),
        }
    }

    /// Rows folded in so far.
    pub fn rows(&self) -> usize {
        self.u.nrows()
    }

    /// Folds in a block of rows (`b` x cols).
    ///
    /// `M = [W diag(s) | B^T]` has the same singular values as the stacked rows, and its
    /// small Gram matrix `G = M^T M = Z Lambda Z^T` gives them without a QR of the tall
    /// `M`: the new right factor is `M Z Lambda^-1/2` and the new left factor
    /// `[[U, 0], [0, I]] Z`. `G` is formed from the actual `W`, so any loss of
    /// orthogonality in `W` does not accumulate from block to block.
    pub fn push(
        &mut self,
        block: MatRef<'_, f64>,
        par: Par,
    ) -> Result<(), faer::linalg::evd::EvdError> {
        use faer::linalg::matmul::matmul;
        use faer::Accum;
        let k = self.s.len();
        let b = block.nrows();
        let cols = self.w.nrows();
        assert_eq!(block.ncols(), cols, "block width");
        if b == 0 {
            return Ok(());
        }
        let n = k + b;
        // G = M^T M in blocks, without forming M = [W S | B^T]:
        // [[S W^T W S, S W^T B^T], [B W S, B B^T]].
        let bt = block.transpose();
        let mut g = Mat::<f64>::zeros(n, n);
        let mut wtw = Mat::<f64>::zeros(k, k);
        matmul(
            wtw.as_mut(),
            Accum::Replace,
            self.w.transpose(),
            self.w.as_ref(),
            1.0,
            par,
        );
        let mut wtb = Mat::<f64>::zeros(k, b);
        matmul(
            wtb.as_mut(),
            Accum::Replace,
            self.w.transpose(),
            bt,
            1.0,
            par,
        );
        let mut bbt = Mat::<f64>::zeros(b, b);
        faer::linalg::matmul::triangular::matmul(
            bbt.as_mut(),
            faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
            Accum::Replace,
            block,
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            bt,
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            1.0,
            par,
        );
        let s = &self.s;
        for i in 0..k {
            for j in 0..k {
                g[(i, j)] = s[i] * wtw[(i, j)] * s[j];
            }
            for j in 0..b {
                g[(i, k + j)] = s[i] * wtb[(i, j)];
                g[(k + j, i)] = s[i] * wtb[(i, j)];
            }
        }
        for i in 0..b {
            for j in 0..=i {
                g[(k + i, k + j)] = bbt[(i, j)];
                g[(k + j, k + i)] = bbt[(i, j)];
            }
        }
        let evd = g.self_adjoint_eigen(faer::Side::Lower)?;
        let (z, lambda) = (evd.U(), evd.S().column_vector());
        // Eigenvalues come in nondecreasing order; take the largest first.
        let lmax = lambda[n - 1].max(0.0);
        let mut k_new = n.min(self.k_max);
        // Directions at rounding level of the Gram matrix carry no data.
        while k_new > 0 && lambda[n - k_new] <= lmax * 1e-24 {
            k_new -= 1;
        }
        let order: Vec<usize> = (0..k_new).map(|i| n - 1 - i).collect();
        let sigma: Vec<f64> = order.iter().map(|&i| lambda[i].sqrt()).collect();
        let zk = Mat::<f64>::from_fn(n, k_new, |r, c| z[(r, order[c])]);
        // W' = M Z_k Sigma^-1 = W (S Z_top Sigma^-1) + B^T (Z_bot Sigma^-1).
        let top = Mat::<f64>::from_fn(k, k_new, |r, c| s[r] * zk[(r, c)] / sigma[c]);
        let bottom = Mat::<f64>::from_fn(b, k_new, |r, c| zk[(k + r, c)] / sigma[c]);
        let mut w = Mat::<f64>::zeros(cols, k_new);
        if k > 0 {
            matmul(
                w.as_mut(),
                Accum::Replace,
                self.w.as_ref(),
                top.as_ref(),
                1.0,
                par,
            );
        }
        matmul(
            w.as_mut(),
            if k > 0 { Accum::Add } else { Accum::Replace },
            bt,
            bottom.as_ref(),
            1.0,
            par,
        );
        let rows_old = self.u.nrows();
        let mut u = Mat::<f64>::zeros(rows_old + b, k_new);
        if k > 0 {
            matmul(
                u.as_mut().subrows_mut(0, rows_old),
                Accum::Replace,
                self.u.as_ref(),
                zk.as_ref().subrows(0, k),
                1.0,
                par,
            );
        }
        u.as_mut()
            .subrows_mut(rows_old, b)
            .copy_from(zk.as_ref().subrows(k, b));
        self.u = u;
        self.w = w;
        self.s = sigma;
        Ok(())
    }

    /// The leading `c` components as a DFMF channel (`U`, `SxV = W diag(s)`), padded with
    /// zero components when the data had lower rank.
    pub fn to_channel(&self, c: usize, scalar: Scalar) -> Channel {
        let rows = self.u.nrows();
        let cols = self.w.nrows();
        let k = self.s.len().min(c);
        let mut u = vec![0.0; rows * c];
        let mut sxv = vec![0.0; cols * c];
        for i in 0..rows {
            for j in 0..k {
                u[i * c + j] = self.u[(i, j)];
            }
        }
        for i in 0..cols {
            for j in 0..k {
                sxv[i * c + j] = self.w[(i, j)] * self.s[j];
            }
        }
        let mut sigma = self.s[..k].to_vec();
        sigma.resize(c, 0.0);
        Channel {
            scalar,
            components: c,
            sigma,
            u,
            sxv,
        }
    }

    /// Singular values kept so far.
    pub fn singular_values(&self) -> &[f64] {
        &self.s
    }
}

/// Compresses every channel of a row source; `progress(rows_done)` is called after each
/// block. Returns one DFMF channel per source channel.
pub fn compress(
    source: &mut dyn RowSource,
    params: &CompressParams,
    progress: &mut dyn FnMut(usize),
) -> Result<Vec<Channel>, CompressError> {
    let (rows, cols, nch) = (source.rows(), source.cols(), source.channels());
    if params.components == 0 {
        return Err(CompressError::Params(
            "components must be at least 1".into(),
        ));
    }
    let k_max = params.components + params.oversample;
    let block_rows = match params.block_rows {
        0 => auto_block_rows(k_max),
        b => b,
    };
    let mut svds: Vec<IncrementalSvd> =
        (0..nch).map(|_| IncrementalSvd::new(cols, k_max)).collect();
    // Folds a filled block into every channel, the channels side by side (each push's
    // products are too thin to keep two cores busy on their own).
    let push = |svds: &mut Vec<IncrementalSvd>,
                (start, end, blocks): (usize, usize, Vec<Mat<f64>>)| {
        use rayon::prelude::*;
        svds.par_iter_mut()
            .zip(blocks.par_iter())
            .try_for_each(|(svd, block)| svd.push(block.as_ref(), params.par))
            .map_err(|_| CompressError::Svd { start, end })?;
        Ok::<usize, CompressError>(end)
    };
    // The source fills block i + 1 (on this thread: sources need not be Send) while block
    // i is folded in on another.
    let mut pending: Option<(usize, usize, Vec<Mat<f64>>)> = None;
    let mut start = 0;
    loop {
        let next = (start < rows).then(|| (start, (start + block_rows).min(rows)));
        if next.is_none() && pending.is_none() {
            break;
        }
        let (filled, pushed) = std::thread::scope(|scope| {
            let pusher = pending.take().map(|p| {
                let svds = &mut svds;
                scope.spawn(move || push(svds, p))
            });
            let filled = next.map(|(a, b)| {
                let mut blocks: Vec<Mat<f64>> = (0..nch).map(|_| Mat::zeros(b - a, cols)).collect();
                source
                    .fill(a, b, &mut blocks)
                    .map(|()| (a, b, blocks))
                    .map_err(CompressError::Source)
            });
            let pushed = pusher.map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
            (filled, pushed)
        });
        if let Some(done) = pushed {
            progress(done?);
        }
        if let Some(f) = filled {
            let f = f?;
            start = f.1;
            pending = Some(f);
        }
    }
    Ok(svds
        .iter()
        .map(|s| s.to_channel(params.components, params.scalar))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_low_rank(m: usize, n: usize, r: usize, seed: u64) -> Mat<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let a = Mat::from_fn(m, r, |_, _| rng.random::<f64>() - 0.5);
        let b = Mat::from_fn(r, n, |_, _| rng.random::<f64>() - 0.5);
        &a * &b
    }

    #[test]
    fn exact_for_low_rank_in_uneven_blocks() {
        let a = random_low_rank(97, 40, 6, 1);
        let mut svd = IncrementalSvd::new(40, 8);
        let mut start = 0;
        for b in [1, 13, 30, 7, 46] {
            svd.push(a.as_ref().subrows(start, b), Par::Seq).unwrap();
            start += b;
        }
        assert_eq!(svd.rows(), 97);
        let ch = svd.to_channel(6, Scalar::F64);
        let mut err: f64 = 0.0;
        for i in 0..97 {
            for t in 0..40 {
                err = err.max((ch.value(i, t) - a[(i, t)]).abs());
            }
        }
        assert!(err < 1e-12, "{err}");
    }
}
