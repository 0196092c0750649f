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
//!
//! Two formulations of the one problem: [`TrajectoryQp::solve_sparse`] keeps the states as
//! variables with the dynamics as equality rows (right for small states, or for many rows,
//! as in real space and the latent planner's first plan with a latent box at every step),
//! and [`TrajectoryQp::solve_condensed`] eliminates them, so that each soft row becomes a
//! dense row on the controls (right for dense latent dynamics with few rows: the KKT system
//! shrinks from states plus controls to controls alone). [`TrajectoryQp::solve`] picks the
//! one whose constraint matrix has fewer entries, which is what the factorisation's work
//! follows: on the latent planner's first plan (a latent box at each of 30 steps) the
//! condensed form has 113 284 entries and the sparse one 14 660, and that solve is an order
//! of magnitude faster sparse. The condensed problem, a separable quadratic in a box with a
//! few dense rows, is solved through its dual ([`super::box_qp`]); clarabel takes it over
//! only when that does not settle.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT};
use nalgebra::{DMatrix, DVector};

use super::box_qp::BoxQp;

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

impl StepConstraint {
    /// The same row on a state with `extra` more coordinates after its own.
    pub fn with_zeros(&self, extra: usize) -> StepConstraint {
        let a =
            DVector::from_iterator(self.a.len() + extra, self.a.iter().copied().chain(std::iter::repeat_n(0.0, extra)));
        StepConstraint { a, ..self.clone() }
    }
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
    /// Solves the QP in the formulation whose constraint matrix has fewer entries (see the
    /// module documentation); both give the same solution to the solver's tolerance.
    pub fn solve(&self) -> Result<QpSolution, QpError> {
        if self.condensed_entries() < self.sparse_entries() {
            self.solve_condensed()
        } else {
            self.solve_sparse()
        }
    }

    /// Solves the QP keeping only the rows that can matter: first those `initially` picks,
    /// then, solved again, any row the solution violates (on the QP's own linear states),
    /// until it violates none. The result is the solution of the QP with every row (adding
    /// rows a minimiser meets does not move it), at a fraction of its size where most rows
    /// are far from active, as state bounds usually are. The slack is of every row, in the
    /// order of `rows` (zero for those left out). Returns the number of solves too.
    pub fn solve_lazily(mut self, initially: impl Fn(&StepConstraint) -> bool) -> Result<(QpSolution, usize), QpError> {
        let all = std::mem::take(&mut self.rows);
        let mut active: Vec<bool> = all.iter().map(initially).collect();
        for solves in 1.. {
            self.rows = all.iter().zip(&active).filter(|(_, a)| **a).map(|(r, _)| r.clone()).collect();
            let mut solution = self.solve()?;
            let mut added = false;
            for (r, a) in all.iter().zip(active.iter_mut()) {
                if !*a && r.a.dot(&solution.states[r.step]) - r.b > 0.0 {
                    *a = true;
                    added = true;
                }
            }
            if !added {
                let mut slack = solution.slack.into_iter();
                solution.slack = active.iter().map(|&a| if a { slack.next().unwrap_or(0.0) } else { 0.0 }).collect();
                return Ok((solution, solves));
            }
        }
        unreachable!("the loop returns once no row is added, and rows are finitely many")
    }

    /// Entries of [`Self::solve_sparse`]'s constraint matrix, about: the dynamics rows and
    /// each soft row's state and slack.
    fn sparse_entries(&self) -> usize {
        let (n, m) = (self.x0.len(), self.control_min.len());
        self.dynamics.horizon() * n * (1 + n + m) + self.rows.len() * (n + 2)
    }

    /// Entries of [`Self::solve_condensed`]'s constraint matrix, about: each soft row is
    /// dense on the controls before its step.
    fn condensed_entries(&self) -> usize {
        let m = self.control_min.len();
        self.rows.iter().map(|r| r.step * m + 2).sum()
    }

    /// Solves the QP with the states as variables, laid out `[x_1..x_T, u_0..u_{T-1}, s]`.
    pub fn solve_sparse(&self) -> Result<QpSolution, QpError> {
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
        self.push_control_box(&mut rows, ui);
        let n_ineq = rows.b.len() - n_eq;
        let z = self.run_clarabel(nvar, p_i, p_v, q, rows, &[ZeroConeT(n_eq), NonnegativeConeT(n_ineq)])?;
        let mut states = vec![self.x0.clone()];
        states.extend((1..=t_len).map(|t| DVector::from_iterator(n, (0..n).map(|k| z[xi(t, k)]))));
        let controls: Vec<DVector<f64>> =
            (0..t_len).map(|t| DVector::from_iterator(m, (0..m).map(|k| z[ui(t, k)]))).collect();
        let slack = (0..ns).map(|r| z[si(r)].max(0.0)).collect();
        let cost = control_cost(&controls, &self.control_weights);
        Ok(QpSolution { states, controls, cost, slack })
    }

    /// Solves the same QP with the states eliminated: variables `[u_0..u_{T-1}, s]`. With
    /// `x_t = d_t + sum_{s<t} G_{t,s} u_s` (`d` the rollout of zero controls), a soft row
    /// `a^T x_k <= b` is `sum_{s<k} (G_{k,s}^T a)^T u_s <= b - a^T d_k`, and the
    /// coefficients come from the adjoint sweep `lambda_k = a`,
    /// `lambda_s = A_s^T lambda_{s+1}`, `G_{k,s}^T a = B_s^T lambda_{s+1}`.
    pub fn solve_condensed(&self) -> Result<QpSolution, QpError> {
        let t_len = self.dynamics.horizon();
        let m = self.control_min.len();
        let ns = self.rows.len();
        let ui = |t: usize, k: usize| t * m + k;
        let nu = m * t_len;
        for row in &self.rows {
            if row.step == 0 || row.step > t_len {
                return Err(QpError::BadStep { step: row.step, horizon: t_len });
            }
        }
        let d = self.rollout(&vec![DVector::zeros(m); t_len]);
        let mut g = DMatrix::zeros(ns, nu);
        let mut h = DVector::zeros(ns);
        for (r, row) in self.rows.iter().enumerate() {
            let mut lambda = row.a.clone();
            for s in (0..row.step).rev() {
                let coefficients = self.dynamics.b[s].tr_mul(&lambda);
                for k in 0..m {
                    g[(r, ui(s, k))] = coefficients[k];
                }
                lambda = self.dynamics.a[s].tr_mul(&lambda);
            }
            h[r] = row.b - row.a.dot(&d[row.step]);
        }
        let (lo, hi) = self.control_box();
        let weights: Vec<f64> = (0..t_len).flat_map(|_| self.control_weights.iter().copied()).collect();
        let by_dual =
            BoxQp { weights: &weights, lo: &lo, hi: &hi, rows: &g, rhs: &h, rho: self.violation_weight }.solve();
        let z = match by_dual {
            Some(solution) => solution.u.as_slice().to_vec(),
            None => self.condensed_by_clarabel(&g, &h, &lo, &hi)?,
        };
        let controls: Vec<DVector<f64>> =
            (0..t_len).map(|t| DVector::from_iterator(m, (0..m).map(|k| z[ui(t, k)]))).collect();
        let states = self.rollout(&controls);
        // a row's slack is what its nominal state leaves unmet
        let slack = self.rows.iter().map(|row| (row.a.dot(&states[row.step]) - row.b).max(0.0)).collect();
        let cost = control_cost(&controls, &self.control_weights);
        Ok(QpSolution { states, controls, cost, slack })
    }

    /// [`Self::solve_condensed`]'s problem by clarabel, for one [`BoxQp`] gives back:
    /// variables `[u_0..u_{T-1}, s]`.
    fn condensed_by_clarabel(
        &self,
        g: &DMatrix<f64>,
        h: &DVector<f64>,
        lo: &[f64],
        hi: &[f64],
    ) -> Result<Vec<f64>, QpError> {
        let (ns, nu) = g.shape();
        let nvar = nu + ns;
        let p_i: Vec<usize> = (0..nu).collect();
        let p_v: Vec<f64> = (0..nu).map(|i| 2.0 * self.control_weights[i % self.control_min.len()]).collect();
        let mut q = vec![0.0; nvar];
        q[nu..].iter_mut().for_each(|v| *v = self.violation_weight);
        let mut rows = Rows { i: vec![], j: vec![], v: vec![], b: vec![] };
        for r in 0..ns {
            let mut e: Vec<(usize, f64)> = (0..nu).map(|i| (i, g[(r, i)])).collect();
            e.push((nu + r, -1.0));
            rows.push(e, h[r]);
            rows.push([(nu + r, -1.0)], 0.0);
        }
        for i in 0..nu {
            rows.push([(i, 1.0)], hi[i]);
            rows.push([(i, -1.0)], -lo[i]);
        }
        let n_ineq = rows.b.len();
        Ok(self.run_clarabel(nvar, p_i, p_v, q, rows, &[NonnegativeConeT(n_ineq)])?[..nu].to_vec())
    }

    /// `x_0 ..= x_T` under the QP's dynamics.
    fn rollout(&self, controls: &[DVector<f64>]) -> Vec<DVector<f64>> {
        let d = &self.dynamics;
        let mut states = vec![self.x0.clone()];
        for (t, u) in controls.iter().enumerate() {
            let next = &d.a[t] * &states[t] + &d.b[t] * u + &d.c[t];
            states.push(next);
        }
        states
    }

    /// The control box `u_min <= u_t <= u_max`, tightened by the trust region, as rows.
    fn push_control_box(&self, rows: &mut Rows, ui: impl Fn(usize, usize) -> usize) {
        let (lo, hi) = self.control_box();
        let m = self.control_min.len();
        for t in 0..self.dynamics.horizon() {
            for k in 0..m {
                rows.push([(ui(t, k), 1.0)], hi[t * m + k]);
                rows.push([(ui(t, k), -1.0)], -lo[t * m + k]);
            }
        }
    }

    /// The control box `u_min <= u_t <= u_max`, tightened by the trust region: the lower and
    /// upper bounds of `u_0 .. u_{T-1}` in turn.
    fn control_box(&self) -> (Vec<f64>, Vec<f64>) {
        let m = self.control_min.len();
        let (mut lo, mut hi) = (Vec::with_capacity(m * self.dynamics.horizon()), Vec::new());
        for t in 0..self.dynamics.horizon() {
            for k in 0..m {
                let (mut l, mut h) = (self.control_min[k], self.control_max[k]);
                if let Some((reference, radius)) = &self.trust_region {
                    l = l.max(reference[t][k] - radius[k]);
                    h = h.min(reference[t][k] + radius[k]);
                }
                lo.push(l);
                hi.push(h);
            }
        }
        (lo, hi)
    }

    /// Solves `min 0.5 z^T P z + q^T z, A z + s = b, s in cones` (`P` diagonal, given by
    /// its nonzero entries) and returns `z`.
    fn run_clarabel(
        &self,
        nvar: usize,
        p_i: Vec<usize>,
        p_v: Vec<f64>,
        q: Vec<f64>,
        rows: Rows,
        cones: &[clarabel::solver::SupportedConeT<f64>],
    ) -> Result<Vec<f64>, QpError> {
        let p = CscMatrix::new_from_triplets(nvar, nvar, p_i.clone(), p_i, p_v);
        let a = CscMatrix::new_from_triplets(rows.b.len(), nvar, rows.i, rows.j, rows.v);
        // The planner's QPs are small (about 100 variables for the Dubins car) and solved by
        // the hundred a plan: no iterative refinement of each KKT solve, which for these
        // sizes cost as much as the factorisation. The tolerances stay clarabel's: an
        // unreachable row's penalty makes the objective large, and a relative gap of 1e-6
        // of it moved the controls by more than 1e-3 (the test of the two formulations).
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .iterative_refinement_enable(false)
            .build()
            .expect("valid clarabel settings");
        let mut solver = DefaultSolver::new(&p, &q, &a, &rows.b, cones, settings)
            .map_err(|_| QpError::Solver(SolverStatus::NumericalError))?;
        solver.solve();
        let status = solver.solution.status;
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return Err(QpError::Solver(status));
        }
        Ok(solver.solution.x.clone())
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
    fn a_lazy_solve_adds_the_rows_it_violates_and_ends_at_the_full_solution() {
        // Rest to rest over 1 in 6 steps, the speed capped at 0.25 at every step: the
        // unconstrained profile peaks at 0.3, so a cap left out at first is violated and
        // added; caps it never reaches stay out.
        let t_len = 6;
        let mut rows = goal_rows(t_len, 1.0);
        rows.extend((1..=t_len).map(|step| StepConstraint {
            step,
            a: DVector::from_row_slice(&[0.0, 1.0]),
            b: 0.25,
            kind: RowKind::StateBound,
        }));
        let full = qp(t_len, rows.clone(), 10.0).solve().unwrap();
        let (lazy, solves) = qp(t_len, rows.clone(), 10.0).solve_lazily(|r| r.kind == RowKind::Goal).unwrap();
        assert!(solves >= 2, "a cap is violated by the first solve, {solves} solve(s)");
        assert_eq!(lazy.slack.len(), rows.len());
        assert!(full.states.iter().any(|x| (x[1] - 0.25).abs() < 1e-6), "the cap binds");
        for (a, b) in lazy.controls.iter().zip(&full.controls) {
            assert!((a[0] - b[0]).abs() < 1e-5, "{} against {}", a[0], b[0]);
        }
        assert!((lazy.cost - full.cost).abs() < 1e-6 && lazy.slack.iter().all(|s| *s < 1e-7));
    }

    #[test]
    fn the_condensed_formulation_solves_the_same_problem() {
        // Dense, time-varying dynamics (3 states, 2 controls), a goal row, a half-space and
        // a trust region, with one row that cannot be met: both formulations agree on
        // controls, states, cost and slack.
        let t_len = 6;
        let f = |t: usize, i: usize, j: usize| ((t * 7 + i * 3 + j * 5) % 11) as f64 / 11.0 - 0.45;
        let a: Vec<DMatrix<f64>> =
            (0..t_len).map(|t| DMatrix::identity(3, 3) + DMatrix::from_fn(3, 3, |i, j| 0.2 * f(t, i, j))).collect();
        let b: Vec<DMatrix<f64>> = (0..t_len).map(|t| DMatrix::from_fn(3, 2, |i, j| f(t + 1, i, j))).collect();
        let c: Vec<DVector<f64>> = (0..t_len).map(|t| DVector::from_fn(3, |i, _| 0.1 * f(t + 2, i, 0))).collect();
        let row = |step: usize, a: [f64; 3], b: f64| StepConstraint {
            step,
            a: DVector::from_row_slice(&a),
            b,
            kind: RowKind::Goal,
        };
        let q = TrajectoryQp {
            x0: DVector::from_row_slice(&[0.3, -0.2, 0.1]),
            dynamics: LinearDynamics { a, b, c },
            control_min: DVector::from_element(2, -1.0),
            control_max: DVector::from_element(2, 1.0),
            control_weights: DVector::from_row_slice(&[1.0, 2.0]),
            rows: vec![row(6, [-1.0, 0.0, 0.0], -1.5), row(3, [0.0, 1.0, 1.0], -0.4), row(1, [1.0, 0.0, 0.0], -50.0)],
            trust_region: Some((vec![DVector::zeros(2); t_len], DVector::from_element(2, 0.8))),
            violation_weight: 1e3,
        };
        let (sparse, dense) = (q.solve_sparse().unwrap(), q.solve_condensed().unwrap());
        // three rows over six steps: the condensed form has fewer entries, and is the one used
        assert!(q.condensed_entries() < q.sparse_entries());
        assert_eq!(q.solve().unwrap().controls, dense.controls);
        // clarabel's interior-point solution is as accurate as its duality gap, which with
        // the unreachable row's penalty (1e3 x 50) leaves about 1e-4 in the controls; the
        // condensed form's dual solution meets its rows to 1e-10, so its objective is the
        // lower of the two
        let (a, b) = (dense.objective(q.violation_weight), sparse.objective(q.violation_weight));
        assert!(a <= b + 1e-9 * b.abs(), "condensed {a} against sparse {b}");
        for (u, v) in sparse.controls.iter().zip(&dense.controls) {
            assert!((u - v).amax() < 1e-3, "{u} against {v}");
        }
        for (x, y) in sparse.states.iter().zip(&dense.states) {
            assert!((x - y).amax() < 1e-3, "{x} against {y}");
        }
        assert!((sparse.cost - dense.cost).abs() < 1e-3);
        assert!(dense.slack[2] > 1.0, "the unreachable row keeps its slack: {:?}", dense.slack);
        for (s, d) in sparse.slack.iter().zip(&dense.slack) {
            assert!((s - d).abs() < 1e-3);
        }
    }

    #[test]
    fn rows_outside_the_horizon_are_refused() {
        let mut rows = goal_rows(2, 1.0);
        rows[0].step = 3;
        assert!(matches!(qp(2, rows, 1.0).solve(), Err(QpError::BadStep { step: 3, horizon: 2 })));
    }
}
