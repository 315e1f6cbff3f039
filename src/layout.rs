//! Row-major buffers to and from faer's column-major matrices.
//!
//! Files store matrices row-major (the DFMF `U` and `SxV` blocks, the basis tensors);
//! faer holds them column-major. A plain element-by-element conversion reads or writes one
//! side with a stride of a whole row, a new cache line (often a new page) per element;
//! these convert square tiles at a time, so both sides stay in cache.

use faer::{Mat, MatRef};

/// Side of the square tiles the conversions work in.
const TILE: usize = 8;

/// The `rows x cols` matrix of a row-major buffer (`data[i * cols + j]` is entry `(i, j)`),
/// each entry through `f`.
pub(crate) fn mat_from_row_major<T: Copy>(
    rows: usize,
    cols: usize,
    data: &[T],
    f: impl Fn(T) -> f64,
) -> Mat<f64> {
    assert_eq!(data.len(), rows * cols, "a rows x cols buffer");
    let mut m = Mat::<f64>::zeros(rows, cols);
    for i0 in (0..rows).step_by(TILE) {
        let i1 = (i0 + TILE).min(rows);
        for j0 in (0..cols).step_by(TILE) {
            for j in j0..(j0 + TILE).min(cols) {
                let mut col = m.as_mut().col_mut(j);
                for i in i0..i1 {
                    col[i] = f(data[i * cols + j]);
                }
            }
        }
    }
    m
}

/// The entries of `m` row-major (`out[i * ncols + j]` is entry `(i, j)`), each through `f`.
pub(crate) fn row_major_of<T: Copy + Default>(m: MatRef<'_, T>, f: impl Fn(T) -> f64) -> Vec<f64> {
    let (rows, cols) = (m.nrows(), m.ncols());
    let mut out = vec![0.0; rows * cols];
    for i0 in (0..rows).step_by(TILE) {
        let i1 = (i0 + TILE).min(rows);
        for j0 in (0..cols).step_by(TILE) {
            for j in j0..(j0 + TILE).min(cols) {
                let col = m.col(j);
                for i in i0..i1 {
                    out[i * cols + j] = f(col[i]);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_uneven_shapes_exactly() {
        for (r, c) in [(0, 3), (1, 1), (31, 33), (70, 5), (5, 70), (64, 64)] {
            let data: Vec<f32> = (0..r * c).map(|x| x as f32 * 0.5 - 7.0).collect();
            let m = mat_from_row_major(r, c, &data, |x| x as f64);
            for i in 0..r {
                for j in 0..c {
                    assert_eq!(m[(i, j)], data[i * c + j] as f64, "({i}, {j}) of {r}x{c}");
                }
            }
            let back = row_major_of(m.as_ref(), |x| x);
            assert_eq!(back, data.iter().map(|&x| x as f64).collect::<Vec<_>>());
        }
    }
}
