//! The condensed trajectory QP's own solver: a separable quadratic in a box with a few dense
//! soft rows, solved through its dual by projected Newton.
//!
//! ```text
//! min_u  sum_i w_i u_i^2 + rho sum_r max(0, g_r^T u - h_r)      lo <= u <= hi,  w > 0
//! ```
//!
//! This is [`TrajectoryQp::solve_condensed`](super::qp::TrajectoryQp::solve_condensed)'s
//! problem: hundreds of controls (280 for a learned mission of 40 steps) and a few dozen
//! rows. clarabel, an interior-point method for general conic problems, took 10 to 16
//! iterations and 4 to 15 ms for it (in the one-off log below), and the latent planner
//! solves 15 to 40 of them per plan.
//! The dual has one variable per row, `lambda` in `[0, rho]^R` (a row's slack costs `rho`,
//! so its multiplier never exceeds it), and for a given `lambda` the controls minimise
//! coordinate by coordinate: `u_i = clip(-(G^T lambda)_i / (2 w_i), lo_i, hi_i)`. The dual is
//! concave and piecewise quadratic, its gradient is the rows' residual `G u - h`, and its
//! Hessian on the rows not held at a bound is `-G_F D G_F^T` over the unclipped controls `F`
//! (`D = 1 / 2w`), an `R x R` matrix. Bertsekas' projected Newton method (with his
//! epsilon-active set and an Armijo search along the projection arc) takes the exact Newton
//! step once the clipped set settles. One-off counts (a temporary log and a temporary switch
//! to clarabel, neither kept; one `laplass plan` each): median 7 Newton steps a solve on
//! `avoid.yaml`, 10 on `hover.yaml`, 23 on `avoid2.yaml` (p90 92, where many rows are held at
//! a bound and the held set changes from step to step); against clarabel in the same run,
//! `avoid2.yaml`'s condensed solves took 4.1 ms against 9.3 ms each and the plan 2.3 s
//! against 4.7 s, at the same cost. `laplass bench latent` times the QP as it now is.
//!
//! A problem it does not finish in [`MAX_ITERATIONS`] returns `None` (10 of `avoid2.yaml`'s
//! 264 in that count), and the caller solves it with clarabel instead.

use nalgebra::{DMatrix, DVector};

/// Newton steps before giving the problem back.
pub const MAX_ITERATIONS: usize = 200;

/// The problem: weights `w`, the box, the rows `G` (`R x N`) with their right-hand sides, and
/// the price `rho` of a unit of violation.
#[derive(Debug, Clone)]
pub struct BoxQp<'a> {
    pub weights: &'a [f64],
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    pub rows: &'a DMatrix<f64>,
    pub rhs: &'a DVector<f64>,
    pub rho: f64,
}

#[derive(Debug, Clone)]
pub struct BoxQpSolution {
    pub u: DVector<f64>,
    /// `max(0, g_r^T u - h_r)` of each row.
    pub slack: Vec<f64>,
    /// The rows' multipliers, in `[0, rho]`.
    pub multipliers: DVector<f64>,
    pub iterations: usize,
}

impl BoxQp<'_> {
    /// The controls minimising the Lagrangian for `lambda`, and which of them are inside
    /// their box (the coordinates the dual's curvature comes from).
    fn primal(&self, lambda: &DVector<f64>) -> (DVector<f64>, Vec<bool>) {
        let slope = self.rows.tr_mul(lambda);
        let mut free = vec![false; slope.len()];
        let u = DVector::from_fn(slope.len(), |i, _| {
            let v = -slope[i] / (2.0 * self.weights[i]);
            if v <= self.lo[i] {
                self.lo[i]
            } else if v >= self.hi[i] {
                self.hi[i]
            } else {
                free[i] = true;
                v
            }
        });
        (u, free)
    }

    /// The dual function at `lambda`, with the primal it came from.
    fn dual(&self, lambda: &DVector<f64>) -> (f64, DVector<f64>, Vec<bool>) {
        let (u, free) = self.primal(lambda);
        let residual = self.rows * &u - self.rhs;
        let quadratic: f64 = u.iter().zip(self.weights).map(|(u, w)| w * u * u).sum();
        (quadratic + lambda.dot(&residual), u, free)
    }

    fn project(&self, lambda: &mut DVector<f64>) {
        lambda.iter_mut().for_each(|l| *l = l.clamp(0.0, self.rho));
    }

    /// Solves the problem, `None` when it does not settle in [`MAX_ITERATIONS`] steps (or a
    /// weight is not positive, or the box is empty).
    pub fn solve(&self) -> Option<BoxQpSolution> {
        let (r, n) = self.rows.shape();
        let valid = self.weights.len() == n
            && self.lo.len() == n
            && self.hi.len() == n
            && self.rhs.len() == r
            && self.weights.iter().all(|&w| w > 0.0 && w.is_finite())
            && self.lo.iter().zip(self.hi).all(|(l, h)| l <= h)
            && self.rho > 0.0;
        if !valid {
            return None;
        }
        // a residual this small (in the rows' own units) is met
        let tolerance = 1e-10 * (1.0 + self.rhs.amax());
        let mut lambda = DVector::zeros(r);
        let (mut value, mut u, mut free) = self.dual(&lambda);
        for iteration in 0..MAX_ITERATIONS {
            let grad = self.rows * &u - self.rhs;
            // how far a projected gradient step moves: zero exactly at the optimum
            let stationarity =
                (0..r).map(|i| (lambda[i] - (lambda[i] + grad[i]).clamp(0.0, self.rho)).abs()).fold(0.0, f64::max);
            if stationarity <= tolerance {
                let slack = grad.iter().map(|g| g.max(0.0)).collect();
                return Some(BoxQpSolution { u, slack, multipliers: lambda, iterations: iteration });
            }
            // rows held at a bound, within epsilon of it with the gradient pushing outward
            let epsilon = stationarity.min(1e-6 * self.rho);
            let held: Vec<bool> = (0..r)
                .map(|i| {
                    (lambda[i] <= epsilon && grad[i] <= 0.0) || (lambda[i] >= self.rho - epsilon && grad[i] >= 0.0)
                })
                .collect();
            let moving: Vec<usize> = (0..r).filter(|&i| !held[i]).collect();
            let curvature = self.curvature(&free, &moving);
            // A row whose controls are all clipped has no curvature: the dual is linear along
            // its multiplier up to the next control that unclips, where a Newton step cannot
            // see. Such rows are moved one at a time, each to its exact maximum, before
            // Newton goes on.
            let floor = 1e-9 * curvature.diagonal().amax().max(1.0);
            let flat = |a: usize| curvature[(a, a)] <= floor;
            // Every such row in turn, each seeing the others' new multipliers, the furthest
            // from stationary first.
            let mut flat_rows: Vec<(usize, f64)> = (0..moving.len())
                .filter(|&a| flat(a))
                .map(|a| {
                    (moving[a], (lambda[moving[a]] - (lambda[moving[a]] + grad[moving[a]]).clamp(0.0, self.rho)).abs())
                })
                .filter(|&(_, pg)| pg > tolerance)
                .collect();
            flat_rows.sort_by(|x, y| y.1.total_cmp(&x.1));
            if !flat_rows.is_empty() {
                for (i, _) in flat_rows {
                    lambda[i] = self.row_maximum(&lambda, i);
                }
            } else {
                let kept: Vec<usize> = (0..moving.len()).filter(|&a| !flat(a)).collect();
                let direction = self.newton_direction(&grad, &curvature, &moving, &kept);
                // Armijo along the projection arc; the dual is concave, so a step that
                // overshoots comes back within a few halvings
                let mut alpha = 1.0;
                let mut accepted = None;
                for _ in 0..60 {
                    let mut trial = &lambda + &direction * alpha;
                    self.project(&mut trial);
                    let (v, tu, tf) = self.dual(&trial);
                    let rise = grad.dot(&(&trial - &lambda));
                    if v >= value + 1e-4 * rise && v.is_finite() {
                        accepted = Some((trial, v, tu, tf));
                        break;
                    }
                    alpha *= 0.5;
                }
                // the accepted trial's dual and primal are the next iterate's
                (lambda, value, u, free) = accepted?;
                continue;
            }
            (value, u, free) = self.dual(&lambda);
        }
        None
    }

    /// `G_M D_F G_M^T`: the dual's curvature (negated) on the `moving` rows, over the
    /// unclipped controls `free`.
    fn curvature(&self, free: &[bool], moving: &[usize]) -> DMatrix<f64> {
        let n = free.len();
        let scaled = DMatrix::from_fn(moving.len(), n, |a, i| {
            if free[i] {
                self.rows[(moving[a], i)] / (2.0 * self.weights[i])
            } else {
                0.0
            }
        });
        let rows = DMatrix::from_fn(moving.len(), n, |a, i| if free[i] { self.rows[(moving[a], i)] } else { 0.0 });
        scaled * rows.transpose()
    }

    /// The ascent direction: Newton on the `moving` rows listed in `kept`
    /// (`curvature p = grad` there), zero on the other moving rows, the gradient on the rows
    /// held at a bound (which the projection then keeps there).
    fn newton_direction(
        &self,
        grad: &DVector<f64>,
        curvature: &DMatrix<f64>,
        moving: &[usize],
        kept: &[usize],
    ) -> DVector<f64> {
        let mut direction = grad.clone();
        for &i in moving {
            direction[i] = 0.0;
        }
        if kept.is_empty() {
            return direction;
        }
        let mut h = DMatrix::from_fn(kept.len(), kept.len(), |a, b| curvature[(kept[a], kept[b])]);
        // rows that depend on each other make the system singular: a small ridge keeps it
        // solvable
        let ridge = 1e-12 * h.diagonal().amax();
        for a in 0..kept.len() {
            h[(a, a)] += ridge;
        }
        let rhs = DVector::from_fn(kept.len(), |a, _| grad[moving[kept[a]]]);
        let step = match h.clone().cholesky() {
            Some(c) => c.solve(&rhs),
            None => match h.lu().solve(&rhs) {
                Some(s) => s,
                None => return direction,
            },
        };
        for (a, &k) in kept.iter().enumerate() {
            direction[moving[k]] = step[a];
        }
        direction
    }

    /// The multiplier of row `i` that maximises the dual with the others held at `lambda`:
    /// where the row's residual, falling as its multiplier rises, crosses zero (bisection;
    /// the residual is piecewise linear), or the bound it runs into.
    fn row_maximum(&self, lambda: &DVector<f64>, i: usize) -> f64 {
        let slope = self.rows.tr_mul(lambda);
        let residual = |l: f64| -> f64 {
            let t = l - lambda[i];
            (0..slope.len())
                .map(|k| {
                    let g = self.rows[(i, k)];
                    let v = (-(slope[k] + t * g) / (2.0 * self.weights[k])).clamp(self.lo[k], self.hi[k]);
                    g * v
                })
                .sum::<f64>()
                - self.rhs[i]
        };
        let (mut lo, mut hi) = (0.0, self.rho);
        if residual(hi) >= 0.0 {
            return hi;
        }
        if residual(lo) <= 0.0 {
            return lo;
        }
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if residual(mid) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    /// The same problem with slacks, by clarabel: `[u, s]`.
    fn by_clarabel(p: &BoxQp) -> (Vec<f64>, Vec<f64>) {
        let (r, n) = p.rows.shape();
        let nvar = n + r;
        let p_i: Vec<usize> = (0..n).collect();
        let pm =
            CscMatrix::new_from_triplets(nvar, nvar, p_i.clone(), p_i, p.weights.iter().map(|w| 2.0 * w).collect());
        let mut q = vec![0.0; nvar];
        q[n..].iter_mut().for_each(|v| *v = p.rho);
        let (mut ii, mut jj, mut vv, mut b) = (vec![], vec![], vec![], vec![]);
        let mut push = |entries: Vec<(usize, f64)>, rhs: f64| {
            let row = b.len();
            for (j, v) in entries {
                ii.push(row);
                jj.push(j);
                vv.push(v);
            }
            b.push(rhs);
        };
        for k in 0..r {
            let mut e: Vec<(usize, f64)> = (0..n).map(|i| (i, p.rows[(k, i)])).collect();
            e.push((n + k, -1.0));
            push(e, p.rhs[k]);
            push(vec![(n + k, -1.0)], 0.0);
        }
        for i in 0..n {
            push(vec![(i, 1.0)], p.hi[i]);
            push(vec![(i, -1.0)], -p.lo[i]);
        }
        let a = CscMatrix::new_from_triplets(b.len(), nvar, ii, jj, vv);
        let settings = DefaultSettingsBuilder::default().verbose(false).build().unwrap();
        let m = b.len();
        let mut solver = DefaultSolver::new(&pm, &q, &a, &b, &[NonnegativeConeT(m)], settings).unwrap();
        solver.solve();
        let x = solver.solution.x.clone();
        (x[..n].to_vec(), x[n..].to_vec())
    }

    fn objective(p: &BoxQp, u: &[f64]) -> f64 {
        let u = DVector::from_column_slice(u);
        let quadratic: f64 = u.iter().zip(p.weights).map(|(u, w)| w * u * u).sum();
        quadratic + p.rho * (p.rows * &u - p.rhs).iter().map(|v| v.max(0.0)).sum::<f64>()
    }

    #[test]
    fn random_problems_match_clarabel() {
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let mut with_slack = 0;
        for case in 0..60 {
            let n = rng.random_range(1..60);
            let r = rng.random_range(0..12);
            let weights: Vec<f64> = (0..n).map(|_| rng.random_range(0.1..3.0)).collect();
            // boxes that hold zero and boxes that do not (a trust region away from it)
            let centre: Vec<f64> =
                (0..n).map(|_| if case % 3 == 0 { rng.random_range(-2.0..2.0) } else { 0.0 }).collect();
            let lo: Vec<f64> = centre.iter().map(|c| c - rng.random_range(0.05..1.5)).collect();
            let hi: Vec<f64> = centre.iter().map(|c| c + rng.random_range(0.05..1.5)).collect();
            // triangular rows, as the condensed problem's are
            let rows =
                DMatrix::from_fn(
                    r,
                    n,
                    |k, i| if i <= (k + 1) * n / r.max(1) { rng.random_range(-1.0..1.0) } else { 0.0 },
                );
            let rhs = DVector::from_fn(r, |_, _| rng.random_range(-3.0..1.0));
            let p = BoxQp { weights: &weights, lo: &lo, hi: &hi, rows: &rows, rhs: &rhs, rho: 1e3 };
            let ours = p.solve().unwrap_or_else(|| panic!("case {case} did not settle"));
            let (u, _) = by_clarabel(&p);
            // clarabel is as accurate as its duality gap (1e-8 of the objective), which leaves
            // up to about 1e-3 in a control with a small weight; the dual's solution meets
            // its rows to 1e-10, so its objective is never higher beyond both tolerances
            let (a, b) = (objective(&p, ours.u.as_slice()), objective(&p, &u));
            assert!(a <= b + 1e-7 * (1.0 + b.abs()), "case {case}: {a} against clarabel's {b}");
            for (x, y) in ours.u.iter().zip(&u) {
                assert!((x - y).abs() < 2e-3, "case {case}: {x} against {y}");
            }
            assert!(ours.u.iter().zip(&lo).zip(&hi).all(|((u, l), h)| *l <= *u && *u <= *h));
            with_slack += usize::from(ours.slack.iter().any(|&s| s > 1e-6));
        }
        assert!(with_slack > 5, "the cases include rows that cannot be met: {with_slack}");
    }

    #[test]
    fn a_row_no_control_can_move_keeps_its_slack() {
        // u_1 is fixed at 0.5 by its box: the row u_1 <= 0 cannot be met
        let weights = [1.0, 1.0];
        let (lo, hi) = ([-1.0, 0.5], [1.0, 0.5]);
        let rows = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, 0.0]);
        let rhs = DVector::from_column_slice(&[0.0, -0.2]);
        let p = BoxQp { weights: &weights, lo: &lo, hi: &hi, rows: &rows, rhs: &rhs, rho: 100.0 };
        let s = p.solve().unwrap();
        assert!((s.slack[0] - 0.5).abs() < 1e-12 && s.slack[1] < 1e-12, "{:?}", s.slack);
        assert!((s.u[0] - 0.2).abs() < 1e-9, "u_0 is pushed to the row's edge: {}", s.u[0]);
    }

    #[test]
    fn a_bad_problem_is_given_back() {
        let rows = DMatrix::zeros(0, 1);
        let rhs = DVector::zeros(0);
        let zero = BoxQp { weights: &[0.0], lo: &[0.0], hi: &[1.0], rows: &rows, rhs: &rhs, rho: 1.0 };
        assert!(zero.solve().is_none());
        let empty = BoxQp { weights: &[1.0], lo: &[1.0], hi: &[0.0], rows: &rows, rhs: &rhs, rho: 1.0 };
        assert!(empty.solve().is_none());
    }
}
