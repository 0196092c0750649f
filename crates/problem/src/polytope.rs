//! Convex polytopes `{x : A x <= b}`: the goal region and the planner's convex state
//! constraints.

use nalgebra::{DMatrix, DVector};

#[derive(Debug, Clone, PartialEq)]
pub struct Polytope {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
}

impl Polytope {
    /// The box `min <= x <= max` as `2n` half-spaces.
    pub fn from_box(min: &[f64], max: &[f64]) -> Self {
        let n = min.len();
        assert_eq!(n, max.len());
        let mut a = DMatrix::zeros(2 * n, n);
        let mut b = DVector::zeros(2 * n);
        for k in 0..n {
            a[(2 * k, k)] = 1.0;
            b[2 * k] = max[k];
            a[(2 * k + 1, k)] = -1.0;
            b[2 * k + 1] = -min[k];
        }
        Self { a, b }
    }

    pub fn dim(&self) -> usize {
        self.a.ncols()
    }

    /// Largest violation `max_i (a_i^T x - b_i)`: non-positive inside.
    pub fn violation(&self, x: &DVector<f64>) -> f64 {
        (&self.a * x - &self.b).max()
    }

    pub fn contains(&self, x: &DVector<f64>) -> bool {
        self.violation(x) <= 1e-9
    }
}
