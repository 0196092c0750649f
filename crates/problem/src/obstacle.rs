//! Ellipsoidal obstacles, `{x : (x - c)^T E (x - c) <= 1}` with `E` positive definite.
//!
//! This is the one representation of an obstacle shared by the mission file, the risk
//! assessment, the validator's safety constraints, the planner and the plots.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

/// An ellipsoid `{x : (x - c)^T E (x - c) <= 1}` in 2-D or 3-D.
#[derive(Debug, Clone, PartialEq)]
pub struct Ellipsoid {
    /// Centre `c`.
    pub center: DVector<f64>,
    /// Shape matrix `E` (the paper's `Q_k`), symmetric positive definite.
    pub shape: DMatrix<f64>,
}

impl Ellipsoid {
    /// Builds the ellipsoid from its shape matrix. The caller guarantees that `shape` is
    /// symmetric positive definite (the mission loader checks it and reports the field).
    pub fn from_matrix(center: DVector<f64>, shape: DMatrix<f64>) -> Self {
        assert_eq!(center.len(), shape.nrows());
        assert_eq!(shape.nrows(), shape.ncols());
        Self { center, shape }
    }

    /// Builds the ellipsoid `R diag(1/a_i^2) R^T` from semi-axes `a_i` along the columns of
    /// the rotation `R` (body axes expressed in the world frame).
    pub fn from_semi_axes(center: DVector<f64>, semi_axes: &[f64], rotation: &DMatrix<f64>) -> Self {
        let d =
            DMatrix::from_diagonal(&DVector::from_iterator(semi_axes.len(), semi_axes.iter().map(|a| 1.0 / (a * a))));
        let shape = rotation * d * rotation.transpose();
        Self::from_matrix(center, (&shape + shape.transpose()) * 0.5)
    }

    /// A 2-D ellipse with semi-axes `(a, b)`, the first axis at `angle` radians from +x.
    pub fn planar(center: [f64; 2], semi_axes: [f64; 2], angle: f64) -> Self {
        let (s, c) = angle.sin_cos();
        let r = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        Self::from_semi_axes(DVector::from_column_slice(&center), &semi_axes, &r)
    }

    /// The same ellipsoid with every semi-axis longer by `margin`.
    pub fn inflated(&self, margin: f64) -> Self {
        let (len, dirs) = self.axes();
        let grown: Vec<f64> = len.iter().map(|a| a + margin).collect();
        Self::from_semi_axes(self.center.clone(), &grown, &dirs)
    }

    pub fn dim(&self) -> usize {
        self.center.len()
    }

    /// `(x - c)^T E (x - c)`: below 1 inside, 1 on the boundary.
    pub fn level(&self, x: &DVector<f64>) -> f64 {
        let d = x - &self.center;
        d.dot(&(&self.shape * &d))
    }

    pub fn contains(&self, x: &DVector<f64>) -> bool {
        self.level(x) <= 1.0
    }

    /// [`Ellipsoid::contains`] for a point given as a slice, without allocating: the Monte
    /// Carlo loops call it for every sample at every step.
    pub fn contains_point(&self, x: &[f64]) -> bool {
        let (c, e) = (self.center.as_slice(), self.shape.as_slice());
        // `shape` is column-major and symmetric; the plane and the room written out, as the
        // validator and the Monte Carlo call this for every sample at every step
        let q = match (x, c) {
            ([x0, x1], [c0, c1]) => {
                let (d0, d1) = (x0 - c0, x1 - c1);
                e[0] * d0 * d0 + 2.0 * e[1] * d0 * d1 + e[3] * d1 * d1
            }
            ([x0, x1, x2], [c0, c1, c2]) => {
                let (d0, d1, d2) = (x0 - c0, x1 - c1, x2 - c2);
                e[0] * d0 * d0
                    + e[4] * d1 * d1
                    + e[8] * d2 * d2
                    + 2.0 * (e[1] * d0 * d1 + e[2] * d0 * d2 + e[5] * d1 * d2)
            }
            _ => {
                let d: Vec<f64> = x.iter().zip(c).map(|(x, c)| x - c).collect();
                e.chunks_exact(d.len())
                    .zip(&d)
                    .map(|(column, db)| db * column.iter().zip(&d).map(|(e, da)| e * da).sum::<f64>())
                    .sum()
            }
        };
        q <= 1.0
    }

    /// Semi-axis lengths and their directions (columns), longest first.
    pub fn axes(&self) -> (DVector<f64>, DMatrix<f64>) {
        let eig = SymmetricEigen::new(self.shape.clone());
        let mut idx: Vec<usize> = (0..self.dim()).collect();
        // Longest semi-axis = smallest eigenvalue of E.
        idx.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
        let lengths = DVector::from_iterator(idx.len(), idx.iter().map(|&i| 1.0 / eig.eigenvalues[i].sqrt()));
        let dirs =
            DMatrix::from_columns(&idx.iter().map(|&i| eig.eigenvectors.column(i).into_owned()).collect::<Vec<_>>());
        (lengths, dirs)
    }

    /// Parameters `s` where the line `origin + s * dir` crosses the boundary, smaller first,
    /// or `None` when the line misses the ellipsoid.
    pub fn line_crossings(&self, origin: &DVector<f64>, dir: &DVector<f64>) -> Option<(f64, f64)> {
        let d = origin - &self.center;
        let ed = &self.shape * dir;
        let a = dir.dot(&ed);
        let b = 2.0 * d.dot(&ed);
        let c = d.dot(&(&self.shape * &d)) - 1.0;
        let disc = b * b - 4.0 * a * c;
        if a <= 0.0 || disc < 0.0 {
            return None;
        }
        // Numerically stable roots of a s^2 + b s + c.
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let (r1, r2) = if q == 0.0 { (0.0, 0.0) } else { (q / a, c / q) };
        Some((r1.min(r2), r1.max(r2)))
    }

    /// The boundary point on the ray from the centre through `x` (the radial projection in
    /// the ellipsoid's own metric), and the outward unit normal there. `x` must differ from
    /// the centre.
    pub fn radial_boundary_point(&self, x: &DVector<f64>) -> (DVector<f64>, DVector<f64>) {
        let d = x - &self.center;
        let level = d.dot(&(&self.shape * &d));
        let p = &self.center + &d / level.sqrt();
        let n = (&self.shape * (&p - &self.center)).normalize();
        (p, n)
    }
}

impl Ellipsoid {
    /// Signed Euclidean distance from `x` to the boundary: positive outside, negative
    /// inside.
    pub fn signed_distance(&self, x: &DVector<f64>) -> f64 {
        self.closest_boundary_point(x).1
    }

    /// The boundary point closest to `x` and the signed distance to it (positive outside).
    /// The closest point `p` satisfies `x - p = t E (p - c)` for a multiplier `t`; in the
    /// ellipsoid's axes that is `p_i = y_i a_i^2 / (a_i^2 + t)`, and `t` is the root of the
    /// decreasing function `sum_i (y_i a_i / (a_i^2 + t))^2 - 1` on `t > -min a_i^2`,
    /// found by bisection (robust; the planner calls it a few times per iterate of
    /// sequential convexification, cheap beside the iterate's QP). At the centre itself
    /// the answer is the tip of the shortest semi-axis.
    pub fn closest_boundary_point(&self, x: &DVector<f64>) -> (DVector<f64>, f64) {
        let (a, dirs) = self.axes();
        let y = dirs.transpose() * (x - &self.center);
        let n = a.len();
        if y.norm() == 0.0 {
            let tip = &self.center + dirs.column(n - 1) * a[n - 1];
            return (tip, -a[n - 1]);
        }
        let f = |t: f64| (0..n).map(|i| (y[i] * a[i] / (a[i] * a[i] + t)).powi(2)).sum::<f64>() - 1.0;
        let amin2 = a.iter().fold(f64::INFINITY, |m, v| m.min(v * v));
        let inside = f(0.0) <= 0.0;
        let (mut lo, mut hi) = if inside { (-amin2, 0.0) } else { (0.0, 1.0) };
        if !inside {
            while f(hi) > 0.0 {
                hi *= 2.0;
            }
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if f(mid) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let t = 0.5 * (lo + hi);
        let mut p = DVector::from_iterator(n, (0..n).map(|i| y[i] * a[i] * a[i] / (a[i] * a[i] + t)));
        // Inside, with no component along the shortest axis (`f` then stays negative up to
        // its pole): the closest points lie on that axis's side, `t = -min a_i^2`, and the
        // formula is 0 / 0 there. The shortest axis takes what is left of the boundary.
        if inside && t + amin2 <= 1e-9 * amin2 {
            let shortest = (0..n).filter(|&i| a[i] * a[i] <= amin2 * (1.0 + 1e-9)).collect::<Vec<_>>();
            let mut used = 0.0;
            for i in 0..n {
                if shortest.contains(&i) {
                    p[i] = 0.0;
                } else {
                    p[i] = y[i] * a[i] * a[i] / (a[i] * a[i] - amin2);
                    used += (p[i] / a[i]).powi(2);
                }
            }
            let k = shortest[0];
            p[k] = a[k] * (1.0 - used).max(0.0).sqrt() * if y[k] < 0.0 { -1.0 } else { 1.0 };
        }
        let d = (&y - &p).norm();
        (&self.center + &dirs * p, if inside { -d } else { d })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_boundary_point_inside_on_the_long_axis() {
        // Inside, on the long axis off the centre: the closest boundary point is across the
        // short axis (the case where the multiplier sits at its pole).
        let e = Ellipsoid::planar([1.0, 0.05], [0.2, 0.3], 0.0);
        let x = DVector::from_vec(vec![1.0, 0.0]);
        let (p, d) = e.closest_boundary_point(&x);
        // Brute force over the boundary.
        let best = (0..100_000)
            .map(|k| {
                let s = k as f64 * std::f64::consts::TAU / 100_000.0;
                ((1.0 + 0.2 * s.cos() - 1.0).powi(2) + (0.05 + 0.3 * s.sin()).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!((d + best).abs() < 1e-6, "{d} against {best}");
        assert!((e.level(&p) - 1.0).abs() < 1e-9 && ((&p - &x).norm() - best).abs() < 1e-6, "{p}");
        // Just off the axis the general formula gives the same.
        let (_, near) = e.closest_boundary_point(&DVector::from_vec(vec![1.0 + 1e-7, 0.0]));
        assert!((near - d).abs() < 1e-5, "{near} against {d}");
    }

    #[test]
    fn contains_point_agrees_with_contains() {
        let e = Ellipsoid::planar([0.5, 0.25], [0.12, 0.06], 0.46);
        for (x, y) in [(0.5, 0.25), (0.6, 0.3), (0.61, 0.25), (0.4, 0.3), (0.5, 0.32)] {
            let p = DVector::from_vec(vec![x, y]);
            assert_eq!(e.contains_point(p.as_slice()), e.contains(&p), "({x}, {y})");
        }
    }

    #[test]
    fn contains_point_agrees_with_contains_in_every_dimension() {
        // A rotated ellipsoid in 3-D (the room's written-out form) and in 4-D (the general
        // one), on a grid of points through and around it.
        for d in [3, 4] {
            let (s, c) = 0.7f64.sin_cos();
            let mut r = DMatrix::identity(d, d);
            r[(0, 0)] = c;
            r[(0, 1)] = -s;
            r[(1, 0)] = s;
            r[(1, 1)] = c;
            let semi: Vec<f64> = (0..d).map(|k| 0.3 + 0.2 * k as f64).collect();
            let e = Ellipsoid::from_semi_axes(DVector::from_element(d, 0.1), &semi, &r);
            let mut inside = 0;
            for i in 0..9usize.pow(d as u32) {
                let p =
                    DVector::from_iterator(d, (0..d).map(|k| -0.9 + 0.225 * ((i / 9usize.pow(k as u32)) % 9) as f64));
                if (e.level(&p) - 1.0).abs() > 1e-9 {
                    assert_eq!(e.contains_point(p.as_slice()), e.contains(&p), "{d}-D at {p:?}");
                    inside += usize::from(e.contains(&p));
                }
            }
            assert!(inside > 0, "{d}-D: the grid reaches inside");
        }
    }

    #[test]
    fn inflating_lengthens_every_semi_axis() {
        let e = Ellipsoid::planar([0.5, 0.25], [0.12, 0.06], 0.4).inflated(0.03);
        let (len, dirs) = e.axes();
        assert!((len[0] - 0.15).abs() < 1e-12 && (len[1] - 0.09).abs() < 1e-12);
        assert!((dirs[(1, 0)] / dirs[(0, 0)] - 0.4f64.tan()).abs() < 1e-9);
    }

    #[test]
    fn signed_distance_to_circle_and_ellipse() {
        let c = Ellipsoid::planar([1.0, 1.0], [0.5, 0.5], 0.0);
        assert!((c.signed_distance(&DVector::from_vec(vec![3.0, 1.0])) - 1.5).abs() < 1e-9);
        assert!((c.signed_distance(&DVector::from_vec(vec![1.2, 1.0])) + 0.3).abs() < 1e-9);
        // Along an axis of a rotated ellipse the closest point is the axis tip.
        let e = Ellipsoid::planar([0.0, 0.0], [2.0, 1.0], 0.5);
        let (_, dirs) = e.axes();
        let x = dirs.column(1) * 3.0;
        assert!((e.signed_distance(&x.into_owned()) - 2.0).abs() < 1e-9);
    }

    #[test]
    fn planar_axes_and_level() {
        let e = Ellipsoid::planar([1.0, 2.0], [0.2, 0.1], 0.3);
        let (len, dirs) = e.axes();
        assert!((len[0] - 0.2).abs() < 1e-12 && (len[1] - 0.1).abs() < 1e-12);
        let tip = &e.center + dirs.column(0) * 0.2;
        assert!((e.level(&tip) - 1.0).abs() < 1e-12);
        assert!((dirs[(1, 0)] / dirs[(0, 0)] - 0.3f64.tan()).abs() < 1e-9);
    }

    #[test]
    fn line_crossings_of_a_circle() {
        let e = Ellipsoid::planar([0.0, 0.0], [1.0, 1.0], 0.0);
        let o = DVector::from_vec(vec![-3.0, 0.0]);
        let (s1, s2) = e.line_crossings(&o, &DVector::from_vec(vec![1.0, 0.0])).unwrap();
        assert!((s1 - 2.0).abs() < 1e-12 && (s2 - 4.0).abs() < 1e-12);
        assert!(e.line_crossings(&o, &DVector::from_vec(vec![0.0, 1.0])).is_none());
    }

    #[test]
    fn radial_point_lies_on_boundary_with_outward_normal() {
        let e = Ellipsoid::planar([0.5, 0.25], [0.12, 0.06], 26.57f64.to_radians());
        let x = DVector::from_vec(vec![0.9, 0.1]);
        let (p, n) = e.radial_boundary_point(&x);
        assert!((e.level(&p) - 1.0).abs() < 1e-12);
        assert!(n.dot(&(&x - &p)) > 0.0);
    }
}
