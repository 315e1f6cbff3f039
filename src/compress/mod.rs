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
//! The right factor is kept beside the next block (transposed) in one working buffer, so a
//! step is two large products: the Gram matrix of the buffer and the buffer times the
//! small rotation.
//! The source fills the next block while the current one is folded in, the channels side
//! by side.
//!
//! The result is stored the Bonn way: `U` = left singular vectors, `SxV = W diag(s)`.

mod dense;
pub use dense::{compress_dense, write_dense_from_btf, DenseSource};

use crate::limits::MAX_WORKING_RANK;
use faer::{Mat, MatMut, MatRef, Par};
use thiserror::Error;

use crate::formats::dfmf::Channel;
use crate::formats::Scalar;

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
    /// A parameter over its bound.
    #[error("invalid compression parameters")]
    Bound(#[from] crate::limits::OverBound),
    /// The working set would not fit in memory.
    #[error(transparent)]
    TooLarge(#[from] crate::limits::TooLarge),
}

/// A dense matrix delivered in blocks of rows, several channels at once.
pub trait RowSource {
    /// Number of rows (view-light pairs).
    fn rows(&self) -> usize;
    /// Number of columns (texels).
    fn cols(&self) -> usize;
    /// Number of channels.
    fn channels(&self) -> usize;
    /// Fills `out[c]` (`end - start` x cols) with rows `start..end` of channel `c`; every
    /// entry must be written. The views are the compressor's own working buffers, stored
    /// row by row (column stride 1), so a row's texels are contiguous.
    fn fill(
        &mut self,
        start: usize,
        end: usize,
        out: &mut [MatMut<'_, f64>],
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>>;
}

/// Writes encoded rows (one `[c0, c1, c2]` per texel) into the three channel blocks of
/// [`RowSource::fill`]: row `i` of the slice becomes row `i` of each block.
pub(crate) fn scatter_rows(rows: &[Vec<[f64; 3]>], out: &mut [MatMut<'_, f64>]) {
    for (i, r) in rows.iter().enumerate() {
        for (k, m) in out.iter_mut().enumerate() {
            for (t, c) in r.iter().enumerate() {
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
    /// Rows folded in per step; 0 picks `auto_block_rows` of the working rank.
    pub block_rows: usize,
    /// Scalar type of the written factors.
    pub scalar: Scalar,
    /// Parallelism of a step's products: `Par::Seq` runs its tasks (texel ranges of
    /// every channel) one after the other, anything else runs them on rayon's pool.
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
/// `channels` channels into `components` (+ oversampling): per channel two working
/// buffers of `cols x (k + b)` f64 (the right factor beside a block of rows, one read by
/// the step and one written by it and by the source), and the left factor and its update
/// (`rows x k` f64, twice).
pub(crate) fn estimate_memory(
    params: &CompressParams,
    rows: usize,
    cols: usize,
    channels: usize,
) -> u64 {
    let k = (params.components + params.oversample) as u64;
    let b = match params.block_rows {
        0 => auto_block_rows(k as usize),
        b => b,
    }
    .min(rows) as u64;
    let (rows, cols) = (rows as u64, cols as u64);
    channels as u64 * (2 * cols * (k + b) * 8 + 2 * rows * k * 8)
}

/// Rows per step for working rank `k`: a step costs about `texels * (k + b)^2` flops for
/// `b` rows, least per row near `b = k`; larger blocks keep the matrix products efficient
/// and amortise the left-factor update (measured with `btfgpu example`).
pub(crate) fn auto_block_rows(k: usize) -> usize {
    (2 * k).max(BLOCK_ROWS_MIN)
}

/// Smallest automatic block.
pub(crate) const BLOCK_ROWS_MIN: usize = 96;

/// A rank-k factorization of the rows seen so far.
///
/// The right factor lives in a working buffer of `texels x (k_max + b_max)` beside the
/// next block of rows (stored transposed), so one step's products are two large ones:
/// the Gram matrix of the whole buffer and the buffer times the small rotation. Two such
/// buffers alternate: a step reads one and writes the new right factor into the other,
/// whose block columns the source fills meanwhile.
pub(crate) struct IncrementalSvd {
    k_max: usize,
    u: Mat<f64>,
    s: Vec<f64>,
    bufs: [Mat<f64>; 2],
    /// The buffer holding the right factor (columns `0..k`) and the next block
    /// (columns `k_max..k_max + b`).
    cur: usize,
}

/// One step's view of an [`IncrementalSvd`]: its factors, the buffer it reads and the
/// right-factor columns of the buffer it writes.
struct Step<'a> {
    u: &'a mut Mat<f64>,
    s: &'a mut Vec<f64>,
    k_max: usize,
    m: MatMut<'a, f64>,
    w_out: MatMut<'a, f64>,
}

impl IncrementalSvd {
    /// An empty factorization of matrices with `cols` columns, keeping rank `k_max`, with
    /// room for blocks of up to `b_max` rows.
    fn with_block_rows(cols: usize, k_max: usize, b_max: usize) -> Self {
        Self {
            k_max,
            u: Mat::zeros(0, 0),
            s: Vec::new(),
            bufs: [
                Mat::zeros(cols, k_max + b_max),
                Mat::zeros(cols, k_max + b_max),
            ],
            cur: 0,
        }
    }

    #[cfg(test)]
    /// An empty factorization of matrices with `cols` columns, keeping rank `k_max`.
    fn new(cols: usize, k_max: usize) -> Self {
        Self::with_block_rows(cols, k_max, 0)
    }

    #[cfg(test)]
    /// Rows folded in so far.
    fn rows(&self) -> usize {
        self.u.nrows()
    }

    #[cfg(test)]
    /// Folds in a block of rows (`b` x cols).
    fn push(
        &mut self,
        block: MatRef<'_, f64>,
        par: Par,
    ) -> Result<(), faer::linalg::evd::EvdError> {
        let b = block.nrows();
        assert_eq!(block.ncols(), self.bufs[0].nrows(), "block width");
        if b == 0 {
            return Ok(());
        }
        if b > self.bufs[0].ncols() - self.k_max {
            // Grow the buffers, keeping the right factor.
            let mut grown = Self::with_block_rows(self.bufs[0].nrows(), self.k_max, b);
            grown.bufs[0]
                .as_mut()
                .subcols_mut(0, self.s.len())
                .copy_from(self.w());
            grown.u = std::mem::replace(&mut self.u, Mat::zeros(0, 0));
            grown.s = std::mem::take(&mut self.s);
            *self = grown;
        }
        self.block_mut(b).copy_from(block);
        fold_all(vec![self.split(0).0], b, par)?;
        self.cur = 1 - self.cur;
        Ok(())
    }

    /// The current right factor `W` (texels x k, orthonormal columns).
    fn w(&self) -> MatRef<'_, f64> {
        self.bufs[self.cur].as_ref().subcols(0, self.s.len())
    }

    /// The next block's place (`b` x texels, stored row by row) in the current buffer.
    fn block_mut(&mut self, b: usize) -> MatMut<'_, f64> {
        let k_max = self.k_max;
        self.bufs[self.cur]
            .as_mut()
            .subcols_mut(k_max, b)
            .transpose_mut()
    }

    /// Splits into the step that folds the current buffer's block in, and the block place
    /// of the other buffer (for the next block, `b` rows), which the step does not touch.
    fn split(&mut self, b: usize) -> (Step<'_>, MatMut<'_, f64>) {
        let k_max = self.k_max;
        let [b0, b1] = &mut self.bufs;
        let (cur, next) = if self.cur == 0 { (b0, b1) } else { (b1, b0) };
        let (w_out, block) = next.as_mut().split_at_col_mut(k_max);
        let step = Step {
            u: &mut self.u,
            s: &mut self.s,
            k_max,
            m: cur.as_mut(),
            w_out,
        };
        (step, block.subcols_mut(0, b).transpose_mut())
    }

    /// The leading `c` components as a DFMF channel (`U`, `SxV = W diag(s)`), padded with
    /// zero components when the data had lower rank.
    pub(crate) fn to_channel(&self, c: usize, scalar: Scalar) -> Channel {
        let rows = self.u.nrows();
        let w = self.w();
        let cols = w.nrows();
        let k = self.s.len().min(c);
        let mut u = vec![0.0; rows * c];
        let mut sxv = vec![0.0; cols * c];
        for i in 0..rows {
            for j in 0..k {
                u[i * c + j] = self.u[(i, j)];
            }
        }
        for j in 0..k {
            for (i, x) in w.col(j).iter().enumerate() {
                sxv[i * c + j] = x * self.s[j];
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
}

/// Texels per task of a step's products: each product runs on one thread over a range of
/// texels, and all ranges of all channels run side by side, so both cores stay busy
/// (three channels alone do not share two cores evenly, and splitting each product
/// across threads costs more than it gains at these thin shapes).
/// 2048 measured fastest for the buffer-times-rotation product (`k = 48, b = 151`: 41
/// GFLOP/s on one Zen 2 core, against 34 at 4096 and 27 at 8192).
const TEXEL_TASK: usize = 2048;

/// Rows per block of [`gram_lower_add`]: the microkernel's height (12 for f64 on AVX2).
const GRAM_ROWS: usize = 12;

/// `g += F^T F` on and below the diagonal (and on some entries above it, which callers
/// ignore), on one thread: a staircase of `GRAM_ROWS`-high products `F_i^T F[:, ..=i]`.
/// faer's triangular product recurses down to small diagonal blocks that its kernels
/// handle at edge-tile speed; the staircase keeps every product full height (measured:
/// 1.9 ms against 2.1 ms for a 2048 x 199 `F`, one Zen 2 core).
fn gram_lower_add(mut g: MatMut<'_, f64>, f: MatRef<'_, f64>) {
    let n = f.ncols();
    let mut r0 = 0;
    while r0 < n {
        let m = GRAM_ROWS.min(n - r0);
        faer::linalg::matmul::matmul(
            g.as_mut().submatrix_mut(r0, 0, m, r0 + m),
            faer::Accum::Add,
            f.subcols(r0, m).transpose(),
            f.subcols(0, r0 + m),
            1.0,
            Par::Seq,
        );
        r0 += m;
    }
}

/// What a step's eigendecomposition decided for one channel.
struct Rotation {
    /// The new singular values (their count is the new rank).
    sigma: Vec<f64>,
    /// The leading eigenvectors of the Gram matrix (`(k + b) x k_new`).
    zk: Mat<f64>,
    /// `diag(s, 1) Z_k Sigma^-1`: the buffer times this is the new right factor.
    rot: Mat<f64>,
}

impl Step<'_> {
    /// Makes the live columns `[W | B^T]` contiguous and returns their first column: a
    /// right factor narrower than `k_max` (low-rank data) has the block moved next to it.
    fn live(&mut self, b: usize) -> usize {
        let (k, k_max) = (self.s.len(), self.k_max);
        if k == 0 {
            return k_max;
        }
        if k < k_max {
            for j in 0..b {
                let (left, right) = self.m.as_mut().split_at_col_mut(k_max + j);
                left.col_mut(k + j).copy_from(right.col(0));
            }
        }
        0
    }

    /// The new rank, singular values and rotation from the Gram matrix `F^T F` of the
    /// live columns: `G = diag(s, 1) F^T F diag(s, 1) = Z Lambda Z^T`.
    fn rotation(&self, mut g: Mat<f64>) -> Result<Rotation, faer::linalg::evd::EvdError> {
        let (s, k_max) = (&*self.s, self.k_max);
        let (k, n) = (s.len(), g.nrows());
        let scale = |i: usize| if i < k { s[i] } else { 1.0 };
        for j in 0..n {
            for i in j..n {
                let x = g[(i, j)] * scale(i) * scale(j);
                g[(i, j)] = x;
                g[(j, i)] = x;
            }
        }
        let evd = g.self_adjoint_eigen(faer::Side::Lower)?;
        let (z, lambda) = (evd.U(), evd.S().column_vector());
        // Eigenvalues come in nondecreasing order; take the largest first.
        let lmax = lambda[n - 1].max(0.0);
        let mut k_new = n.min(k_max);
        // Directions at rounding level of the Gram matrix carry no data.
        while k_new > 0 && lambda[n - k_new] <= lmax * 1e-24 {
            k_new -= 1;
        }
        let order: Vec<usize> = (0..k_new).map(|i| n - 1 - i).collect();
        let sigma: Vec<f64> = order.iter().map(|&i| lambda[i].sqrt()).collect();
        let zk = Mat::<f64>::from_fn(n, k_new, |r, c| z[(r, order[c])]);
        // W' = M Z_k Sigma^-1 = F (diag(s, 1) Z_k Sigma^-1).
        let rot = Mat::<f64>::from_fn(n, k_new, |r, c| scale(r) * zk[(r, c)] / sigma[c]);
        Ok(Rotation { sigma, zk, rot })
    }

    /// The left factor `[[U, 0], [0, I]] Z_k` and the new singular values.
    fn finish(self, b: usize, r: Rotation) {
        use faer::linalg::matmul::matmul;
        let k = self.s.len();
        let k_new = r.sigma.len();
        let rows_old = self.u.nrows();
        let mut u = Mat::<f64>::zeros(rows_old + b, k_new);
        if k > 0 {
            matmul(
                u.as_mut().subrows_mut(0, rows_old),
                faer::Accum::Replace,
                self.u.as_ref(),
                r.zk.as_ref().subrows(0, k),
                1.0,
                Par::Seq,
            );
        }
        u.as_mut()
            .subrows_mut(rows_old, b)
            .copy_from(r.zk.as_ref().subrows(k, b));
        *self.u = u;
        *self.s = r.sigma;
    }
}

/// Folds the `b` rows stored (transposed) in each step's read buffer, columns
/// `k_max..k_max + b`, into that step's channel; all channels together.
///
/// `M = [W diag(s) | B^T]` has the same singular values as the stacked rows, and its
/// small Gram matrix `G = M^T M = Z Lambda Z^T` gives them without a QR of the tall `M`:
/// the new right factor is `M Z Lambda^-1/2` and the new left factor `[[U, 0], [0, I]] Z`.
/// `G` is formed from the actual `W`, so any loss of orthogonality in `W` does not
/// accumulate from block to block. The two large products (the Gram matrix of the live
/// buffer columns and the buffer times the rotation) run in texel ranges
/// ([`TEXEL_TASK`]), in parallel unless `par` is sequential.
fn fold_all(
    mut steps: Vec<Step<'_>>,
    b: usize,
    par: Par,
) -> Result<(), faer::linalg::evd::EvdError> {
    use faer::linalg::matmul::matmul;
    use faer::Accum;
    let seq = matches!(par, Par::Seq);
    let offs: Vec<usize> = steps.iter_mut().map(|s| s.live(b)).collect();
    let cols = steps.first().map_or(0, |s| s.m.nrows());
    let ranges: Vec<(usize, usize)> = (0..cols.div_ceil(TEXEL_TASK))
        .map(|i| (i * TEXEL_TASK, TEXEL_TASK.min(cols - i * TEXEL_TASK)))
        .collect();
    let live = |c: usize| {
        let st = &steps[c];
        st.m.as_ref().subcols(offs[c], st.s.len() + b)
    };
    // The Gram matrices' lower triangles: a partial sum per channel and group of
    // GRAM_GROUP texel ranges, added in order, so the result does not depend on how the
    // tasks were scheduled.
    let groups: Vec<(usize, &[(usize, usize)])> = (0..steps.len())
        .flat_map(|c| ranges.chunks(GRAM_GROUP).map(move |g| (c, g)))
        .collect();
    let partials = run_tasks(seq, groups, |(c, group)| {
        let n = live(c).ncols();
        let mut g = Mat::<f64>::zeros(n, n);
        for &(a, l) in group {
            gram_lower_add(g.as_mut(), live(c).subrows(a, l));
        }
        (c, g)
    });
    let mut grams: Vec<Mat<f64>> = (0..steps.len())
        .map(|c| Mat::zeros(live(c).ncols(), live(c).ncols()))
        .collect();
    for (c, g) in partials {
        grams[c] += g;
    }
    let rots: Vec<Rotation> = run_tasks(seq, steps.iter().zip(grams).collect(), |(s, g)| {
        s.rotation(g)
    })
    .into_iter()
    .collect::<Result<_, _>>()?;
    // The new right factors, in the same texel ranges.
    let mut updates = Vec::new();
    for ((st, r), &off) in steps.iter_mut().zip(&rots).zip(&offs) {
        let n = st.s.len() + b;
        let Step { m, w_out, .. } = st;
        let f = m.as_ref().subcols(off, n);
        let mut rest = w_out.as_mut().subcols_mut(0, r.sigma.len());
        for &(a, l) in &ranges {
            let (head, tail) = rest.split_at_row_mut(l);
            updates.push((f.subrows(a, l), head, r.rot.as_ref()));
            rest = tail;
        }
    }
    run_tasks(seq, updates, |(f, w, rot)| {
        matmul(w, Accum::Replace, f, rot, 1.0, Par::Seq)
    });
    run_tasks(seq, steps.into_iter().zip(rots).collect(), |(s, r)| {
        s.finish(b, r)
    });
    Ok(())
}

/// Texel ranges per partial Gram sum (a fixed grouping, so sums are reproducible).
const GRAM_GROUP: usize = 4;

/// `f` over `items`, one after the other when `seq`, else on rayon's pool; the results in
/// the items' order.
fn run_tasks<T: Send, R: Send>(
    seq: bool,
    items: Vec<T>,
    f: impl Fn(T) -> R + Sync + Send,
) -> Vec<R> {
    use rayon::prelude::*;
    if seq {
        items.into_iter().map(f).collect()
    } else {
        items.into_par_iter().map(f).collect()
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
    for (what, n) in [
        ("components", params.components),
        ("oversampling (--oversample)", params.oversample),
        ("rows per block (--block-rows)", params.block_rows),
    ] {
        crate::limits::at_most(what, n, MAX_WORKING_RANK, "")?;
    }
    crate::limits::check_memory(
        "compressing this capture",
        estimate_memory(params, rows, cols, nch),
    )?;
    let k_max = params.components + params.oversample;
    let block_rows = match params.block_rows {
        0 => auto_block_rows(k_max),
        b => b,
    }
    .min(rows.max(1));
    let mut svds: Vec<IncrementalSvd> = (0..nch)
        .map(|_| IncrementalSvd::with_block_rows(cols, k_max, block_rows))
        .collect();
    let block_end = |start: usize| (start + block_rows).min(rows);
    if rows == 0 {
        return Ok(svds
            .iter()
            .map(|s| s.to_channel(params.components, params.scalar))
            .collect());
    }
    // Block 0 into the current buffers.
    let first = block_end(0);
    {
        let mut views: Vec<MatMut<'_, f64>> = svds.iter_mut().map(|s| s.block_mut(first)).collect();
        source
            .fill(0, first, &mut views)
            .map_err(CompressError::Source)?;
    }
    let mut pending = (0, first);
    loop {
        let (start, end) = pending;
        let next = (end < rows).then(|| (end, block_end(end)));
        let b_next = next.map_or(0, |(a, e)| e - a);
        // Block i is folded in, the channels side by side (each step's products are too
        // thin to keep two cores busy on their own), on another thread while the source
        // fills block i + 1 on this one (sources need not be Send).
        let (steps, mut views): (Vec<Step<'_>>, Vec<MatMut<'_, f64>>) =
            svds.iter_mut().map(|s| s.split(b_next)).unzip();
        let (filled, pushed) = std::thread::scope(|scope| {
            let pusher = scope.spawn(move || {
                fold_all(steps, end - start, params.par)
                    .map_err(|_| CompressError::Svd { start, end })
            });
            let filled =
                next.map(|(a, e)| source.fill(a, e, &mut views).map_err(CompressError::Source));
            let pushed = pusher
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p));
            (filled, pushed)
        });
        pushed?;
        for s in &mut svds {
            s.cur = 1 - s.cur;
        }
        progress(end);
        match (next, filled) {
            (Some(n), Some(f)) => {
                f?;
                pending = n;
            }
            _ => break,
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

    /// A source serving the rows of a matrix, several channels.
    struct MatSource(Vec<Mat<f64>>);

    impl RowSource for MatSource {
        fn rows(&self) -> usize {
            self.0[0].nrows()
        }
        fn cols(&self) -> usize {
            self.0[0].ncols()
        }
        fn channels(&self) -> usize {
            self.0.len()
        }
        fn fill(
            &mut self,
            start: usize,
            end: usize,
            out: &mut [MatMut<'_, f64>],
        ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
            for (m, o) in self.0.iter().zip(out.iter_mut()) {
                o.copy_from(m.as_ref().subrows(start, end - start));
            }
            Ok(())
        }
    }

    #[test]
    fn compress_matches_the_dense_svd_over_uneven_blocks_and_ranks() {
        // Channel 0 has rank 5 (below the working rank 4 + 3 = 7: the step that moves the
        // block next to a narrow right factor), channel 1 full rank with a fast-decaying
        // spectrum; 101 rows in blocks of 12 leave a last block of 5.
        let full = {
            let mut rng = rand::rngs::StdRng::seed_from_u64(7);
            let a = Mat::from_fn(101, 60, |_, _| rng.random::<f64>() - 0.5);
            let svd = a.thin_svd().unwrap();
            let s = Mat::from_fn(
                60,
                60,
                |i, j| if i == j { 0.3f64.powi(i as i32) } else { 0.0 },
            );
            svd.U() * &s * svd.V().transpose()
        };
        let mut src = MatSource(vec![random_low_rank(101, 60, 5, 3), full]);
        let params = CompressParams {
            components: 4,
            oversample: 3,
            block_rows: 12,
            scalar: Scalar::F64,
            par: Par::Seq,
        };
        let mut seen = Vec::new();
        let channels = compress(&mut src, &params, &mut |d| seen.push(d)).unwrap();
        assert_eq!(seen.last(), Some(&101));
        assert_eq!(seen.len(), 9);
        for (ch, a) in channels.iter().zip(&src.0) {
            let exact = a.thin_svd().unwrap();
            let s = exact.S().column_vector();
            for j in 0..4 {
                let rel = (ch.sigma[j] - s[j]).abs() / s[0];
                assert!(rel < 1e-9, "sigma {j}: {} vs {} ({rel})", ch.sigma[j], s[j]);
            }
            // The rank-4 reconstruction is as good as the truncated SVD's.
            let mut err: f64 = 0.0;
            let mut best: f64 = 0.0;
            for i in 0..101 {
                for t in 0..60 {
                    let mut trunc = 0.0;
                    for j in 0..4 {
                        trunc += exact.U()[(i, j)] * s[j] * exact.V()[(t, j)];
                    }
                    err = err.max((ch.value(i, t) - a[(i, t)]).abs());
                    best = best.max((trunc - a[(i, t)]).abs());
                }
            }
            assert!(err <= best * (1.0 + 1e-6) + 1e-12, "{err} vs {best}");
        }
    }
}
