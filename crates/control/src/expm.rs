//! Matrix exponential of a small square matrix, panic-free.
//!
//! Scaling and squaring with a truncated Taylor series: the matrix is scaled by `2^-s` until its
//! 1-norm is at most 0.5, the series is summed to degree 18 (truncation error below 1e-22 at that
//! norm), and the result is squared `s` times. For the 3×3 augmented matrices of the admittance
//! discretisation this is exact to rounding; unlike `nalgebra`'s Padé version it never solves a
//! linear system, so it cannot fail on a finite input.

use nalgebra::Matrix3;

/// `e^m` for a finite 3×3 matrix (a non-finite input gives a non-finite output).
pub(crate) fn expm3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let norm = (0..3)
        .map(|j| m.column(j).iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0_f64, f64::max);
    let mut squarings = 0_u32;
    let mut scale = 1.0_f64;
    while norm * scale > 0.5 && squarings < 1000 {
        scale *= 0.5;
        squarings += 1;
    }
    let a = m * scale;
    let mut term = Matrix3::identity();
    let mut sum = Matrix3::identity();
    for k in 1..=18 {
        term = term * a / f64::from(k);
        sum += term;
    }
    for _ in 0..squarings {
        sum = sum * sum;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_of_zero_is_identity() {
        assert_eq!(expm3(&Matrix3::zeros()), Matrix3::identity());
    }

    #[test]
    fn exp_of_diagonal_matches_scalar_exp() {
        let m = Matrix3::from_diagonal(&nalgebra::Vector3::new(-3.0, 0.5, 7.0));
        let e = expm3(&m);
        for (i, x) in [-3.0_f64, 0.5, 7.0].iter().enumerate() {
            assert!((e[(i, i)] - x.exp()).abs() <= 1e-12 * x.exp());
        }
        assert_eq!(e[(0, 1)], 0.0);
    }

    #[test]
    fn exp_of_rotation_generator_is_rotation() {
        // exp of the skew matrix of theta·z is a rotation by theta about z.
        let theta = 2.5_f64;
        let m = Matrix3::new(0.0, -theta, 0.0, theta, 0.0, 0.0, 0.0, 0.0, 0.0);
        let e = expm3(&m);
        assert!((e[(0, 0)] - theta.cos()).abs() < 1e-13);
        assert!((e[(1, 0)] - theta.sin()).abs() < 1e-13);
        assert!((e[(2, 2)] - 1.0).abs() < 1e-13);
    }
}
