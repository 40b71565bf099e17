//! The matrix product of [`crate::conv`]'s GEMMs: the `gemm` crate called exactly as burn-flex
//! 0.22.1's `float_matmul` calls it (so the same bits), into one fresh buffer.
//!
//! flex's `float_matmul` allocates its output as `FlexTensor::empty`: a zeroed `Vec<u8>` whose
//! alignment (1) is below the 16 bytes its storage asks for, so the zeroed buffer is copied into
//! a second, aligned one before the product overwrites it: two allocations and a copy of every
//! product. Here the output is one zeroed `Vec<f32>`, which flex's `from_data` takes as it is.
//! That is less work, not a measured speed-up: the training-loop bench's paper row read the same
//! before and after, alternated three times (`docs/results/training-speed.md`).
//!
//! This module holds the crate's one `unsafe` call; its operands are checked first (rank 2, f32,
//! non-negative strides, every element inside its storage), and anything else goes to flex's
//! own `float_matmul`.

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::tensor::{DType, TensorData};

/// flex's threshold for a threaded product (`m·n·k`, burn-flex 0.22.1 `ops/matmul.rs`): at or
/// above it the `gemm` crate runs on the current rayon pool, below it on the calling thread.
const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;

/// The fewest output values a product has for [`matmul`] to compute it (4 MiB): below it flex's
/// `float_matmul` runs, whose extra buffer and copy are then small and cache-resident (with no
/// threshold the quick start's probe read 0.94–0.96x, `docs/results/training-speed.md`).
const OWN_OUTPUT_MIN: usize = 1 << 20;

/// One operand of a product: its values and where its elements lie.
struct Operand<'a> {
    /// The storage from the operand's first element on.
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: isize,
    col_stride: isize,
}

impl<'a> Operand<'a> {
    /// `t` as a matrix, when it is a rank-2 f32 tensor with non-negative strides whose every
    /// element lies inside its storage.
    fn of(t: &'a FlexTensor) -> Option<Operand<'a>> {
        let layout = t.layout();
        let (shape, strides) = (layout.shape(), layout.strides());
        if t.dtype() != DType::F32 || shape.num_dims() != 2 || strides.len() != 2 {
            return None;
        }
        let (rows, cols) = (shape[0], shape[1]);
        let (row_stride, col_stride) = (strides[0], strides[1]);
        let (rs, cs) = (
            usize::try_from(row_stride).ok()?,
            usize::try_from(col_stride).ok()?,
        );
        let storage = t.storage::<f32>();
        let data = storage.get(layout.start_offset()..)?;
        if rows > 0 && cols > 0 {
            let last = (rows - 1)
                .checked_mul(rs)?
                .checked_add((cols - 1).checked_mul(cs)?)?;
            if last >= data.len() {
                return None;
            }
        }
        Some(Operand {
            data,
            rows,
            cols,
            row_stride,
            col_stride,
        })
    }
}

/// `lhs · rhs` (`[m, k] · [k, n]`, f32) as a contiguous `[m, n]` flex tensor: the same `gemm`
/// call as flex's `float_matmul`, the same values bit for bit (tested). Products of fewer than
/// [`OWN_OUTPUT_MIN`] values, and operands it cannot check, go to `float_matmul`.
pub(crate) fn matmul(lhs: &FlexTensor, rhs: &FlexTensor) -> FlexTensor {
    match product(lhs, rhs, OWN_OUTPUT_MIN) {
        Some(out) => out,
        None => Flex::float_matmul(lhs.clone(), rhs.clone()),
    }
}

/// [`matmul`]'s own product, when the operands check and the output has at least `min_len`
/// values.
fn product(lhs: &FlexTensor, rhs: &FlexTensor, min_len: usize) -> Option<FlexTensor> {
    let (a, b) = (Operand::of(lhs)?, Operand::of(rhs)?);
    if a.cols != b.rows || a.rows.saturating_mul(b.cols) < min_len {
        return None;
    }
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let mut out = vec![0.0f32; m * n];
    if k > 0 && m > 0 && n > 0 {
        let parallelism = if m.saturating_mul(n).saturating_mul(k) >= PARALLEL_THRESHOLD {
            gemm::Parallelism::Rayon(0)
        } else {
            gemm::Parallelism::None
        };
        let n_stride = isize::try_from(n).ok()?;
        // SAFETY: `out` holds exactly `m·n` f32 values, written row-major (column stride 1, row
        // stride `n`), and nothing else refers to it; `Operand::of` checked that every element
        // `(i, j)` of each operand, at `i·row_stride + j·col_stride` (both non-negative) from
        // its data's start, lies inside that slice, which outlives the call (`read_dst` false,
        // alpha 0, beta 1: flex's call).
        #[allow(unsafe_code)]
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                out.as_mut_ptr(),
                1,
                n_stride,
                false,
                a.data.as_ptr(),
                a.col_stride,
                a.row_stride,
                b.data.as_ptr(),
                b.col_stride,
                b.row_stride,
                0.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
    }
    Some(FlexTensor::from_data(TensorData::new(out, [m, n])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::prelude::Shape;

    fn tensor(rows: usize, cols: usize, seed: u32) -> FlexTensor {
        let values: Vec<f32> = (0..rows * cols)
            .map(|i| {
                let h = (i as u32 ^ seed).wrapping_mul(0x9E37_79B9).rotate_left(13);
                (h % 2001) as f32 / 1000.0 - 1.0
            })
            .collect();
        FlexTensor::from_data(TensorData::new(values, [rows, cols]))
    }

    fn bits(t: &FlexTensor) -> Vec<u32> {
        crate::conv::values(t).iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn the_product_is_flexs_bit_for_bit_at_every_layout_and_size() {
        // Small (one thread) and above the threading threshold; plain, transposed and narrowed
        // operands, as the convolutions pass them.
        for (m, k, n) in [(3, 5, 4), (16, 147, 64), (300, 200, 160), (64, 576, 900)] {
            let (a, b) = (tensor(m, k, 1), tensor(k, n, 2));
            let at = tensor(k, m, 3).transpose(0, 1);
            let bt = tensor(n, k, 4).transpose(0, 1);
            let wide = tensor(m, k + 7, 5).narrow(1, 3, k);
            for (lhs, rhs) in [(&a, &b), (&at, &b), (&a, &bt), (&at, &bt), (&wide, &bt)] {
                let theirs = Flex::float_matmul(lhs.clone(), rhs.clone());
                let Some(ours) = product(lhs, rhs, 0) else {
                    panic!("{m}x{k}x{n}: the operands check");
                };
                assert_eq!(ours.layout().shape(), &Shape::new([m, n]));
                assert_eq!(bits(&matmul(lhs, rhs)), bits(&theirs), "{m}x{k}x{n}");
                assert_eq!(bits(&ours), bits(&theirs), "{m}x{k}x{n}");
            }
        }
    }

    #[test]
    fn small_products_and_operands_it_cannot_check_go_to_flex() {
        // Rank 3 goes to flex (mismatched inner sizes are flex's to refuse), and so does a
        // product below the size; an empty inner dimension is zeros.
        let a = tensor(4, 6, 1).reshape(Shape::new([2, 2, 6]));
        let b = tensor(6, 3, 2).reshape(Shape::new([1, 6, 3]));
        assert!(product(&a, &b, 0).is_none());
        let theirs = Flex::float_matmul(a.clone(), b.clone());
        assert_eq!(bits(&matmul(&a, &b)), bits(&theirs));
        let (c, d) = (tensor(4, 6, 1), tensor(6, 3, 2));
        assert!(product(&c, &d, 13).is_none());
        assert!(product(&c, &d, 12).is_some());
        let empty = product(&tensor(3, 0, 1), &tensor(0, 2, 2), 0);
        let zeros = empty.map(|t| crate::conv::values(&t).into_owned());
        assert_eq!(zeros.as_deref(), Some(&[0.0; 6][..]));
    }
}
