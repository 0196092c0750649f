//! The convex trajectory QP, solved with clarabel.
//!
//! ```text
//! min  sum_t u_t^T W u_t + rho * sum_i s_i
//! s.t. x_{t+1} = A_t x_t + B_t u_t + c_t           t = 0..T-1, x_0 given
//!      a_i^T x_{step_i} <= b_i + s_i,  s_i >= 0     soft rows: goal, state bounds, half-spaces
//!      u_min <= u_t <= u_max                        hard, tightened by an optional trust region
//! ```
//!
//! Every state constraint is soft with an exact L1 penalty, so the QP always has a
//! solution and the slack tells which constraints cannot be met: a solution with slack left
//! is how infeasibility is detected and explained, rather than a solver status that says
//! nothing about why. With `rho` far above any achievable cost, zero slack is found
//! whenever the constraints are feasible.
//!
//! The same QP serves any linear model: a linearisation about a previous candidate
//! (real-space planning) or the learned latent linear map.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT};
use nalgebra::{DMatrix, DVector};

/// Linear time-varying dynamics `x_{t+1} = A_t x_t + B_t u_t + c_t`, one entry per step.
#[derive(Debug, Clone)]
pub struct LinearDynamics {
    pub a: Vec<DMatrix<f64>>,
    pub b: Vec<DMatrix<f64>>,
    pub c: Vec<DVector<f64>>,
}

impl LinearDynamics {
    pub fn horizon(&self) -> usize {
        self.a.len()
    }
}

/// What a soft row stands for, so that a violated row can be explained to a user.
#[derive(Debug, Clone, PartialEq)]
pub enum RowKind {
    Goal,
    StateBound,
    /// Tangent half-space keeping the nominal state out of obstacle `k`.
    ObstacleSeparation(usize),
    /// The validator's safety constraint number `i`.
    Safety(usize),
}

/// A soft row `a^T x_step <= b`.
#[derive(Debug, Clone)]
pub struct StepConstraint {
    pub step: usize,
    pub a: DVector<f64>,
    pub b: f64,
    pub kind: RowKind,
}

/// One QP: the problem data, kept apart from the solver.
#[derive(Debug, Clone)]
pub struct TrajectoryQp {
    pub x0: DVector<f64>,
    pub dynamics: LinearDynamics,
    pub control_min: DVector<f64>,
    pub control_max: DVector<f64>,
    /// Diagonal of `W`.
    pub control_weights: DVector<f64>,
    pub rows: Vec<StepConstraint>,
    /// `(reference controls, radius per control coordinate)`: `|u_t - ref_t| <= radius`.
    pub trust_region: Option<(Vec<DVector<f64>>, DVector<f64>)>,
    /// `rho`, the price of one unit of constraint violation.
    pub violation_weight: f64,
}

#[derive(Debug, Clone)]
pub struct QpSolution {
    /// `x_0 ..= x_T` under the QP's linear model.
    pub states: Vec<DVector<f64>>,
    pub controls: Vec<DVector<f64>>,
    /// `sum_t u_t^T W u_t`, the planner's cost without the penalty.
    pub cost: f64,
    /// Slack of every soft row, in the order of `rows`.
    pub slack: Vec<f64>,
}

impl QpSolution {
    /// The penalised objective the QP minimised.
    pub fn objective(&self, violation_weight: f64) -> f64 {
        self.cost + violation_weight * self.slack.iter().sum::<f64>()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum QpError {
    #[error("the QP solver stopped with status {0:?}")]
    Solver(SolverStatus),
    #[error("a constraint refers to step {step}, outside 1..={horizon}")]
    BadStep { step: usize, horizon: usize },
}

/// Control cost `sum_t u_t^T W u_t`.
pub fn control_cost(controls: &[DVector<f64>], weights: &DVector<f64>) -> f64 {
    controls.iter().map(|u| u.iter().zip(weights.iter()).map(|(ui, wi)| wi * ui * ui).sum::<f64>()).sum()
}

/// Triplet builder for the constraint matrix `A` of clarabel's `A z + s = b, s in K`.
struct Rows {
    i: Vec<usize>,
    j: Vec<usize>,
    v: Vec<f64>,
    b: Vec<f64>,
}

impl Rows {
    fn push(&mut self, entries: impl IntoIterator<Item = (usize, f64)>, rhs: f64) {
        let row = self.b.len();
        for (col, val) in entries {
            if val != 0.0 {
                self.i.push(row);
                self.j.push(col);
                self.v.push(val);
            }
        }
        self.b.push(rhs);
    }
}

impl TrajectoryQp {
    /// Solves the QP. Variables are laid out `[x_1..x_T, u_0..u_{T-1}, s]`.
    pub fn solve(&self) -> Result<QpSolution, QpError> {
        let t_len = self.dynamics.horizon();
        let n = self.x0.len();
        let m = self.control_min.len();
        let ns = self.rows.len();
        let xi = |t: usize, k: usize| (t - 1) * n + k; // t in 1..=T
        let ui = |t: usize, k: usize| n * t_len + t * m + k; // t in 0..T
        let si = |r: usize| (n + m) * t_len + r;
        let nvar = (n + m) * t_len + ns;

        for row in &self.rows {
            if row.step == 0 || row.step > t_len {
                return Err(QpError::BadStep { step: row.step, horizon: t_len });
            }
        }

        // Objective: 0.5 z^T P z + q^T z with P = 2W on the controls.
        let mut p_i = Vec::with_capacity(m * t_len);
        let mut p_v = Vec::with_capacity(m * t_len);
        for t in 0..t_len {
            for k in 0..m {
                p_i.push(ui(t, k));
                p_v.push(2.0 * self.control_weights[k]);
            }
        }
        let p = CscMatrix::new_from_triplets(nvar, nvar, p_i.clone(), p_i, p_v);
        let mut q = vec![0.0; nvar];
        for r in 0..ns {
            q[si(r)] = self.violation_weight;
        }

        let mut rows = Rows { i: vec![], j: vec![], v: vec![], b: vec![] };
        // Dynamics (zero cone): x_{t+1} - A_t x_t - B_t u_t = c_t, with A_0 x_0 moved right.
        for t in 0..t_len {
            let (a, b, c) = (&self.dynamics.a[t], &self.dynamics.b[t], &self.dynamics.c[t]);
            for r in 0..n {
                let mut e = vec![(xi(t + 1, r), 1.0)];
                let mut rhs = c[r];
                if t == 0 {
                    rhs += (0..n).map(|k| a[(r, k)] * self.x0[k]).sum::<f64>();
                } else {
                    e.extend((0..n).map(|k| (xi(t, k), -a[(r, k)])));
                }
                e.extend((0..m).map(|k| (ui(t, k), -b[(r, k)])));
                rows.push(e, rhs);
            }
        }
        let n_eq = rows.b.len();

        // Soft rows and their slacks.
        for (r, row) in self.rows.iter().enumerate() {
            let mut e: Vec<(usize, f64)> = (0..n).map(|k| (xi(row.step, k), row.a[k])).collect();
            e.push((si(r), -1.0));
            rows.push(e, row.b);
            rows.push([(si(r), -1.0)], 0.0);
        }
        // Control box, tightened by the trust region.
        for t in 0..t_len {
            for k in 0..m {
                let (mut lo, mut hi) = (self.control_min[k], self.control_max[k]);
                if let Some((reference, radius)) = &self.trust_region {
                    lo = lo.max(reference[t][k] - radius[k]);
                    hi = hi.min(reference[t][k] + radius[k]);
                }
                rows.push([(ui(t, k), 1.0)], hi);
                rows.push([(ui(t, k), -1.0)], -lo);
            }
        }
        let n_ineq = rows.b.len() - n_eq;

        let a = CscMatrix::new_from_triplets(rows.b.len(), nvar, rows.i, rows.j, rows.v);
        let cones = [ZeroConeT(n_eq), NonnegativeConeT(n_ineq)];
        let settings = DefaultSettingsBuilder::default().verbose(false).build().expect("valid clarabel settings");
        let mut solver = DefaultSolver::new(&p, &q, &a, &rows.b, &cones, settings).map_err(|_| QpError::Solver(SolverStatus::NumericalError))?;
        solver.solve();
        let status = solver.solution.status;
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return Err(QpError::Solver(status));
        }
        let z = &solver.solution.x;
        let mut states = vec![self.x0.clone()];
        states.extend((1..=t_len).map(|t| DVector::from_iterator(n, (0..n).map(|k| z[xi(t, k)]))));
        let controls: Vec<DVector<f64>> = (0..t_len).map(|t| DVector::from_iterator(m, (0..m).map(|k| z[ui(t, k)]))).collect();
        let slack = (0..ns).map(|r| z[si(r)].max(0.0)).collect();
        let cost = control_cost(&controls, &self.control_weights);
        Ok(QpSolution { states, controls, cost, slack })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Double integrator in 1-D, x = (p, v), u = a.
    fn double_integrator(t_len: usize, dt: f64) -> LinearDynamics {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, dt, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * dt * dt, dt]);
        LinearDynamics { a: vec![a; t_len], b: vec![b; t_len], c: vec![DVector::zeros(2); t_len] }
    }

    fn goal_rows(t_len: usize, p: f64) -> Vec<StepConstraint> {
        // p_T = p, v_T = 0 as four inequalities.
        [(0, 1.0, p), (0, -1.0, -p), (1, 1.0, 0.0), (1, -1.0, 0.0)]
            .into_iter()
            .map(|(k, s, b)| {
                let mut a = DVector::zeros(2);
                a[k] = s;
                StepConstraint { step: t_len, a, b, kind: RowKind::Goal }
            })
            .collect()
    }

    fn qp(t_len: usize, rows: Vec<StepConstraint>, umax: f64) -> TrajectoryQp {
        TrajectoryQp {
            x0: DVector::zeros(2),
            dynamics: double_integrator(t_len, 1.0),
            control_min: DVector::from_element(1, -umax),
            control_max: DVector::from_element(1, umax),
            control_weights: DVector::from_element(1, 1.0),
            rows,
            trust_region: None,
            violation_weight: 1e4,
        }
    }

    #[test]
    fn minimum_energy_rest_to_rest_matches_the_closed_form() {
        // Two steps, p_2 = 1, v_2 = 0: u_0 = 1, u_1 = -1 is the only solution
        // (v_2 = u_0 + u_1 = 0, p_2 = u_0 * (1.5) + u_1 * 0.5 = 1).
        let sol = qp(2, goal_rows(2, 1.0), 10.0).solve().unwrap();
        assert!((sol.controls[0][0] - 1.0).abs() < 1e-6);
        assert!((sol.controls[1][0] + 1.0).abs() < 1e-6);
        assert!(sol.slack.iter().all(|s| *s < 1e-7));
        assert!((sol.cost - 2.0).abs() < 1e-5);
        // The returned states follow the dynamics.
        assert!((sol.states[2][0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn unreachable_goal_shows_up_as_slack_on_the_goal_rows() {
        // |u| <= 0.1 cannot travel 1 in two steps.
        let sol = qp(2, goal_rows(2, 1.0), 0.1).solve().unwrap();
        let goal_slack: f64 = sol.slack.iter().sum();
        assert!(goal_slack > 0.5, "slack {goal_slack}");
    }

    #[test]
    fn trust_region_limits_the_step() {
        let mut q = qp(4, goal_rows(4, 1.0), 10.0);
        q.trust_region = Some((vec![DVector::zeros(1); 4], DVector::from_element(1, 0.05)));
        let sol = q.solve().unwrap();
        assert!(sol.controls.iter().all(|u| u[0].abs() <= 0.05 + 1e-7));
    }

    #[test]
    fn rows_outside_the_horizon_are_refused() {
        let mut rows = goal_rows(2, 1.0);
        rows[0].step = 3;
        assert!(matches!(qp(2, rows, 1.0).solve(), Err(QpError::BadStep { step: 3, horizon: 2 })));
    }
}
