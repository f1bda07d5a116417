//! Stage 1: bias and scale/misalignment matrix by least squares over the step means.
//!
//! Each step mean gives three equations `mean_i = bias_i + sum_j M[i][j] * true_j`, twelve
//! unknowns in all. The three outputs share one design matrix `A = [1, wx, wy, wz]` (one row per
//! step), so the fit is a single least-squares solve `A X = B` with three right-hand sides, done by
//! SVD (not normal equations, which would square the condition number). The columns of `A` are
//! scaled to unit norm first, so the condition number reported is about the geometry of the
//! steps, not their units.

use super::axis::Axis;
use super::error::FitError;
use super::steps::Step;
use nalgebra::{DMatrix, Matrix3, Vector3};

/// Singular values below this fraction of the largest mean the steps do not pin down all twelve
/// unknowns: at 1e-10 the solution would carry noise amplified ten billion times.
const RANK_TOLERANCE: f64 = 1e-10;

#[derive(Clone, Debug, PartialEq)]
pub struct Stage1Fit {
    pub bias: Vector3<f64>,
    pub matrix: Matrix3<f64>,
    pub inverse_matrix: Matrix3<f64>,
    /// Condition number of the column-scaled design matrix.
    pub condition_number: f64,
    /// Steps the fit used (those within the linear range).
    pub steps_used: usize,
    /// Per step of the input, `mean - (bias + M * true)`, deg/s.
    pub residuals: Vec<[f64; 3]>,
}

/// Fits bias and matrix on the steps with `|rate| <= linear_range_dps` (all steps when `None`).
pub fn fit(steps: &[Step], linear_range_dps: Option<f64>) -> Result<Stage1Fit, FitError> {
    if let Some(limit) = linear_range_dps
        && !(limit.is_finite() && limit > 0.0)
    {
        return Err(FitError::InvalidSettings(format!(
            "linear range must be a positive number of deg/s, got {limit}"
        )));
    }
    let used: Vec<&Step> = steps
        .iter()
        .filter(|s| linear_range_dps.is_none_or(|limit| s.rate_dps.abs() <= limit))
        .collect();
    check_rates(&used, linear_range_dps)?;

    let design = DMatrix::from_fn(used.len(), 4, |r, c| match c {
        0 => 1.0,
        _ => used[r].true_rate()[c - 1],
    });
    let means = DMatrix::from_fn(used.len(), 3, |r, c| used[r].mean[c]);
    let column_norms: Vec<f64> = (0..4).map(|c| design.column(c).norm()).collect();
    let scaled = DMatrix::from_fn(used.len(), 4, |r, c| design[(r, c)] / column_norms[c]);

    let svd = scaled.svd(true, true);
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    let condition_number = s_max / s_min;
    if !(s_min > RANK_TOLERANCE * s_max) {
        return Err(FitError::RankDeficient { condition_number });
    }
    let scaled_solution = svd
        .solve(&means, 0.0)
        .map_err(|_| FitError::RankDeficient { condition_number })?;
    // Row r of the solution belongs to design column r: undo its scaling.
    let solution = DMatrix::from_fn(4, 3, |r, c| scaled_solution[(r, c)] / column_norms[r]);

    let bias = Vector3::new(solution[(0, 0)], solution[(0, 1)], solution[(0, 2)]);
    // X[1 + j][i] multiplies true_j in output i: M[i][j].
    let matrix = Matrix3::from_fn(|i, j| solution[(1 + j, i)]);
    let inverse_matrix = matrix.try_inverse().ok_or(FitError::SingularMatrix)?;
    let residuals = steps
        .iter()
        .map(|s| {
            let r = Vector3::from(s.mean) - (bias + matrix * Vector3::from(s.true_rate()));
            [r.x, r.y, r.z]
        })
        .collect();
    Ok(Stage1Fit {
        bias,
        matrix,
        inverse_matrix,
        condition_number,
        steps_used: used.len(),
        residuals,
    })
}

/// Each axis needs three distinct rates so that its column of the matrix is determined with
/// at least one degree of freedom left to see the noise.
fn check_rates(used: &[&Step], linear_range_dps: Option<f64>) -> Result<(), FitError> {
    const NEEDED: usize = 3;
    for axis in Axis::ALL {
        let mut rates: Vec<f64> = used
            .iter()
            .filter(|s| s.axis == axis)
            .map(|s| s.rate_dps)
            .collect();
        rates.sort_by(f64::total_cmp);
        rates.dedup();
        if rates.len() < NEEDED {
            let detail = match linear_range_dps {
                Some(limit) => format!("within the linear range of {limit} deg/s"),
                None => "in the session".to_string(),
            };
            return Err(FitError::TooFewRates {
                axis,
                found: rates.len(),
                needed: NEEDED,
                detail,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic_steps(bias: [f64; 3], m: [[f64; 3]; 3]) -> Vec<Step> {
        let mut steps = Vec::new();
        for axis in Axis::ALL {
            for i in -30..=30 {
                let rate = i as f64 * 10.0;
                let mut w = [0.0; 3];
                w[axis.index()] = rate;
                let mean = [0, 1, 2].map(|r| bias[r] + (0..3).map(|c| m[r][c] * w[c]).sum::<f64>());
                steps.push(Step {
                    axis,
                    rate_dps: rate,
                    count: 500,
                    mean,
                    covariance: [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
                    temperature_c: None,
                });
            }
        }
        steps
    }

    const M: [[f64; 3]; 3] = [
        [1.020263089, 0.000260592, 0.000230804],
        [-9.697347220e-05, 1.020340178, -0.000214016],
        [-0.000230130, 0.000355058, 1.020015376],
    ];
    const BIAS: [f64; 3] = [-0.072113333, -0.006933333, 0.063420999];

    #[test]
    fn exact_step_means_give_back_the_exact_model() {
        let fit = fit(&synthetic_steps(BIAS, M), None).unwrap();
        // Noise-free means: only rounding error remains, a few ulps of 300 deg/s.
        for i in 0..3 {
            assert!((fit.bias[i] - BIAS[i]).abs() < 1e-12);
            for j in 0..3 {
                assert!((fit.matrix[(i, j)] - M[i][j]).abs() < 1e-13);
            }
        }
        assert!(fit.residuals.iter().flatten().all(|r| r.abs() < 1e-11));
        assert_eq!(fit.steps_used, 183);
        // Steps only on one axis at a time with symmetric rates: a well-conditioned design.
        assert!(fit.condition_number < 10.0, "{}", fit.condition_number);
    }

    #[test]
    fn linear_range_keeps_only_the_inner_steps() {
        let fit = fit(&synthetic_steps(BIAS, M), Some(100.0)).unwrap();
        assert_eq!(fit.steps_used, 3 * 21);
        assert_eq!(fit.residuals.len(), 183);
    }

    #[test]
    fn too_narrow_a_linear_range_names_the_axis() {
        let err = fit(&synthetic_steps(BIAS, M), Some(5.0)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "axis x has 1 distinct rates within the linear range of 5 deg/s; the fit needs at least 3"
        );
    }

    #[test]
    fn rates_that_barely_differ_make_the_design_rank_deficient() {
        // Every axis stepped at 1e9 deg/s plus a hundredth or two: the rate columns are almost
        // multiples of the per-axis indicator, and their sum almost the column of ones.
        let steps: Vec<Step> = synthetic_steps(BIAS, M)
            .into_iter()
            .filter(|s| (0.0..=20.0).contains(&s.rate_dps))
            .map(|s| Step {
                rate_dps: 1e9 + s.rate_dps * 1e-3,
                ..s
            })
            .collect();
        let err = fit(&steps, None).unwrap_err();
        assert!(matches!(err, FitError::RankDeficient { .. }), "{err}");
    }
}
