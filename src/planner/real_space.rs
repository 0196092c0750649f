//! The real-space candidate generator: sequential convex programming on a nominal model.
//!
//! The dynamics are linearised about the current guess, the obstacles are replaced by
//! the half-space tangent to each obstacle at the radial projection of the guess's state
//! (an inner approximation of the free space: satisfying it keeps the nominal state out of
//! the obstacle), the QP is solved inside a trust region, and the step is accepted when
//! the penalised objective of the true nonlinear rollout decreases. This repeats until the
//! controls stop changing. The first guess is supplied by the caller; later candidates
//! start from the previous one, which is why the loop's later iterations are cheap.
//!
//! The validator's safety constraints enter as its fixed half-spaces (the paper's), or, with
//! [`SafetyForm::Distance`] (the default), as a distance from the obstacle at the constraint's
//! step and the steps next to it, rebuilt at every iterate the way the separation rows are.

use super::qp::{control_cost, LinearDynamics, QpSolution, RowKind, StepConstraint, TrajectoryQp};
use super::trust_region::{largest_move, TrustRegion, Verdict};
use super::{Candidate, CandidateGenerator, GenerateError};
use crate::model::NominalModel;
use crate::validator::{Construction, SafetyConstraint};
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::polytope::Polytope;
use laplass_problem::settings::SafetyForm;
use nalgebra::DVector;

/// Sequential convex programming settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScpSettings {
    pub max_iterations: usize,
    /// Initial trust-region radius as a fraction of each control's range.
    pub trust_fraction: f64,
    /// Stop when the QP promises a relative decrease of the penalised cost below this, or
    /// when no control moves by more than this fraction of its range.
    pub tolerance: f64,
    /// Price of a unit of constraint violation (`rho` of the QP).
    pub violation_weight: f64,
    /// Violation, in state units, above which a converged solution is declared infeasible.
    pub feasibility_tolerance: f64,
    /// Rows with more slack than this (state units) at the linearisation point are left
    /// out of the QP until a solution violates them.
    pub lazy_margin: f64,
    /// What a safety constraint asks of the nominal path (see [`SafetyForm`]).
    pub safety_form: SafetyForm,
}

impl Default for ScpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 40,
            trust_fraction: 0.25,
            tolerance: 1e-3,
            violation_weight: 1e4,
            feasibility_tolerance: 1e-4,
            lazy_margin: 0.1,
            safety_form: SafetyForm::default(),
        }
    }
}

/// A [`SafetyForm::Distance`] safety constraint keeps the nominal position out of its grown
/// obstacle at its step and this many steps either side. At its step alone, the path bends
/// back towards the obstacle at the next steps, the validator finds the risk there in the
/// next iteration, and among several obstacles the loop runs out of room or iterations. On
/// `laplass bench random` (10 missions per size) one step either side planned 100 % safe at
/// 6 and 7 obstacles against 80 and 90 % at the step alone, and its 90th-percentile cost
/// over the margin reference was lower at every size but 4 (1.70 against 1.38).
pub const DISTANCE_SPAN: usize = 1;

/// A real-space planning problem for a [`NominalModel`].
pub struct RealSpacePlanner<'a, M: NominalModel> {
    pub model: &'a M,
    pub x0: DVector<f64>,
    pub goal: Polytope,
    pub state_bounds: (DVector<f64>, DVector<f64>),
    pub control_bounds: (DVector<f64>, DVector<f64>),
    pub control_weights: DVector<f64>,
    pub obstacles: &'a [Ellipsoid],
    pub settings: ScpSettings,
    /// Controls of the previous candidate (or the caller's first guess).
    pub guess: Vec<DVector<f64>>,
    /// More first guesses for the next [`CandidateGenerator::generate`] only: it plans from
    /// each of them and from `guess`, and keeps the cheapest candidate. Sequential
    /// convexification is local, and a route's own waypoints can settle it in a dearer
    /// optimum on that route than the straight line does.
    pub other_guesses: Vec<Vec<DVector<f64>>>,
}

impl<M: NominalModel> RealSpacePlanner<'_, M> {
    fn position(&self, x: &DVector<f64>) -> DVector<f64> {
        let idx = self.model.position_indices();
        DVector::from_iterator(idx.len(), idx.iter().map(|&i| x[i]))
    }

    /// Embeds a position-space row `a^T p <= b` into the state.
    fn state_row(&self, step: usize, a_pos: &DVector<f64>, b: f64, kind: RowKind) -> StepConstraint {
        let mut a = DVector::zeros(self.model.state_dim());
        for (j, &i) in self.model.position_indices().iter().enumerate() {
            a[i] = a_pos[j];
        }
        StepConstraint { step, a, b, kind }
    }

    /// Rows that do not depend on the linearisation point.
    fn fixed_rows(&self, horizon: usize, safety: &[SafetyConstraint]) -> Vec<StepConstraint> {
        let n = self.model.state_dim();
        let mut rows = Vec::new();
        // The goal is tightened by the feasibility tolerance, so that a converged plan,
        // which may miss its rows by that much, still ends inside the real goal region.
        for r in 0..self.goal.a.nrows() {
            let a = self.goal.a.row(r).transpose();
            let b = self.goal.b[r] - self.settings.feasibility_tolerance * a.norm();
            rows.push(StepConstraint { step: horizon, a, b, kind: RowKind::Goal });
        }
        let (lo, hi) = &self.state_bounds;
        for t in 1..=horizon {
            for k in 0..n {
                let mut e = DVector::zeros(n);
                e[k] = 1.0;
                rows.push(StepConstraint { step: t, a: e.clone(), b: hi[k], kind: RowKind::StateBound });
                rows.push(StepConstraint { step: t, a: -e, b: -lo[k], kind: RowKind::StateBound });
            }
        }
        for (i, c) in safety.iter().enumerate() {
            if self.relinearised(c) {
                continue;
            }
            // normal^T p >= offset  <=>  -normal^T p <= -offset
            rows.push(self.state_row(c.step, &-&c.normal, -c.offset(), RowKind::Safety(i)));
        }
        rows
    }

    /// Whether `c` is a row rebuilt at every iterate ([`SafetyForm::Distance`]) rather than
    /// a fixed one: a route constraint only picks a side, and stays a half-space.
    fn relinearised(&self, c: &SafetyConstraint) -> bool {
        self.settings.safety_form == SafetyForm::Distance && c.construction != Construction::Route
    }

    /// The [`SafetyForm::Distance`] rows at `states`: for each safety constraint, at its step
    /// and the [`DISTANCE_SPAN`] steps either side, the half-space tangent to its obstacle
    /// grown by the constraint's offset, at the grown obstacle's boundary point nearest the
    /// nominal position. That half-space holds the position exactly when it is outside the
    /// grown obstacle.
    fn distance_rows(&self, safety: &[SafetyConstraint], states: &[DVector<f64>]) -> Vec<StepConstraint> {
        let mut rows = Vec::new();
        for (i, c) in safety.iter().enumerate().filter(|(_, c)| self.relinearised(c)) {
            let grown = self.obstacles[c.obstacle].inflated((&c.point - &c.boundary_point).norm());
            let steps = c.step.saturating_sub(DISTANCE_SPAN).max(1)..=(c.step + DISTANCE_SPAN).min(states.len() - 1);
            for step in steps {
                let (q, _) = grown.closest_boundary_point(&self.position(&states[step]));
                let n = (&grown.shape * (&q - &grown.center)).normalize();
                rows.push(self.state_row(step, &-&n, -n.dot(&q), RowKind::Safety(i)));
            }
        }
        rows
    }

    /// Tangent half-spaces keeping each nominal position out of each obstacle.
    fn separation_rows(&self, states: &[DVector<f64>]) -> Vec<StepConstraint> {
        let mut rows = Vec::new();
        for (t, x) in states.iter().enumerate().skip(1) {
            let p = self.position(x);
            for (k, o) in self.obstacles.iter().enumerate() {
                let (q, n) = if (&p - &o.center).norm() > 1e-12 {
                    o.radial_boundary_point(&p)
                } else {
                    // At the centre every direction is as good; leave along the minor axis.
                    let (len, dirs) = o.axes();
                    let minor = dirs.column(dirs.ncols() - 1).into_owned();
                    (&o.center + &minor * len[len.len() - 1], minor)
                };
                // n^T p >= n^T q
                rows.push(self.state_row(t, &-&n, -n.dot(&q), RowKind::ObstacleSeparation(k)));
            }
        }
        rows
    }

    fn linearise(&self, states: &[DVector<f64>], controls: &[DVector<f64>]) -> LinearDynamics {
        let mut dynamics = LinearDynamics { a: vec![], b: vec![], c: vec![] };
        for (x, u) in states.iter().zip(controls) {
            let (a, b) = self.model.jacobians(x, u);
            let c = self.model.step(x, u) - &a * x - &b * u;
            dynamics.a.push(a);
            dynamics.b.push(b);
            dynamics.c.push(c);
        }
        dynamics
    }

    /// The QP linearised about `(states, controls)`, with trust region `radius`.
    fn qp_about(
        &self,
        states: &[DVector<f64>],
        controls: &[DVector<f64>],
        rows: Vec<StepConstraint>,
        radius: &DVector<f64>,
    ) -> TrajectoryQp {
        TrajectoryQp {
            x0: self.x0.clone(),
            dynamics: self.linearise(states, controls),
            control_min: self.control_bounds.0.clone(),
            control_max: self.control_bounds.1.clone(),
            control_weights: self.control_weights.clone(),
            rows,
            trust_region: Some((controls.to_vec(), radius.clone())),
            violation_weight: self.settings.violation_weight,
        }
    }

    /// Solves the QP over `rows` keeping only the rows that can matter
    /// ([`TrajectoryQp::solve_lazily`]): at first the goal, the safety constraints and the rows
    /// within `lazy_margin` of being active at `states`; most state-bound and separation rows
    /// are far from active.
    fn solve_lazily(
        &self,
        states: &[DVector<f64>],
        controls: &[DVector<f64>],
        rows: &[StepConstraint],
        radius: &DVector<f64>,
    ) -> Result<(QpSolution, usize), GenerateError> {
        let margin = self.settings.lazy_margin;
        self.qp_about(states, controls, rows.to_vec(), radius)
            .solve_lazily(|r| {
                matches!(r.kind, RowKind::Goal | RowKind::Safety(_)) || r.a.dot(&states[r.step]) - r.b > -margin
            })
            .map_err(|e| GenerateError::Solver(e.to_string()))
    }

    /// The first QP that [`CandidateGenerator::generate`] solves from the current guess.
    pub fn qp_about_guess(&self, safety: &[SafetyConstraint]) -> TrajectoryQp {
        let (umin, umax) = &self.control_bounds;
        let range = umax - umin;
        let states = self.model.rollout(&self.x0, &self.guess);
        let mut rows = self.fixed_rows(self.guess.len(), safety);
        rows.extend(self.separation_rows(&states));
        rows.extend(self.distance_rows(safety, &states));
        self.qp_about(&states, &self.guess, rows, &(&range * self.settings.trust_fraction))
    }

    /// Sum of violations of `rows` by the true rollout `states`.
    fn violation(rows: &[StepConstraint], states: &[DVector<f64>]) -> f64 {
        rows.iter().map(|r| (r.a.dot(&states[r.step]) - r.b).max(0.0)).sum()
    }
}

impl<M: NominalModel> CandidateGenerator for RealSpacePlanner<'_, M> {
    fn generate(&mut self, safety: &[SafetyConstraint]) -> Result<Candidate, GenerateError> {
        let others = std::mem::take(&mut self.other_guesses);
        if others.is_empty() {
            return self.generate_from_guess(safety);
        }
        let first = self.guess.clone();
        let mut best = self.generate_from_guess(safety);
        let mut qp_solves = best.as_ref().map_or(0, |c| c.qp_solves);
        for guess in others {
            self.guess = guess;
            let other = self.generate_from_guess(safety);
            if let Ok(c) = &other {
                qp_solves += c.qp_solves;
                if best.as_ref().map_or(true, |b| c.cost < b.cost) {
                    best = other;
                }
            }
        }
        // The kept candidate's controls are the next guess, as after any `generate`.
        self.guess = best.as_ref().map_or(first, |c| c.controls.clone());
        best.map(|c| Candidate { qp_solves, ..c })
    }

    fn restart_from(&mut self, controls: &[DVector<f64>]) {
        self.guess = controls.to_vec();
    }
}

impl<M: NominalModel> RealSpacePlanner<'_, M> {
    /// Sequential convexification from `guess`; on success the candidate's controls become
    /// the next guess.
    fn generate_from_guess(&mut self, safety: &[SafetyConstraint]) -> Result<Candidate, GenerateError> {
        let horizon = self.guess.len();
        let (umin, umax) = self.control_bounds.clone();
        let range = &umax - &umin;
        let mut region = TrustRegion::new(range.clone(), self.settings.trust_fraction, self.settings.tolerance);
        let rho = self.settings.violation_weight;
        let fixed = self.fixed_rows(horizon, safety);

        let mut controls: Vec<DVector<f64>> =
            self.guess.iter().map(|u| u.zip_zip_map(&umin, &umax, |v, lo, hi| v.clamp(lo, hi))).collect();
        let mut states = self.model.rollout(&self.x0, &controls);
        let mut qp_solves = 0;

        for _ in 0..self.settings.max_iterations {
            let mut rows = fixed.clone();
            rows.extend(self.separation_rows(&states));
            rows.extend(self.distance_rows(safety, &states));
            let merit = control_cost(&controls, &self.control_weights) + rho * Self::violation(&rows, &states);

            let (solution, solves) = self.solve_lazily(&states, &controls, &rows, &region.radius)?;
            qp_solves += solves;
            let predicted = merit - solution.objective(rho);
            let new_states = self.model.rollout(&self.x0, &solution.controls);
            let new_merit =
                control_cost(&solution.controls, &self.control_weights) + rho * Self::violation(&rows, &new_states);
            let moved = largest_move(&solution.controls, &controls);
            match region.judge(merit, predicted, merit - new_merit, &moved) {
                Verdict::Accept { done } => {
                    controls = solution.controls;
                    states = new_states;
                    if done {
                        break;
                    }
                }
                Verdict::Reject { done: true } => break,
                Verdict::Reject { done: false } => {}
            }
        }

        // Judge feasibility on the final true rollout against every row. The separation
        // half-spaces are rebuilt at the final states: a position satisfies the tangent
        // half-space at its own radial projection exactly when it is outside the obstacle
        // (and a distance row at its nearest point, when outside the grown obstacle).
        let mut rows = fixed;
        rows.extend(self.separation_rows(&states));
        rows.extend(self.distance_rows(safety, &states));
        let violated: Vec<&StepConstraint> =
            rows.iter().filter(|r| r.a.dot(&states[r.step]) - r.b > self.settings.feasibility_tolerance).collect();
        if let Some(worst) =
            violated.iter().max_by(|a, b| (a.a.dot(&states[a.step]) - a.b).total_cmp(&(b.a.dot(&states[b.step]) - b.b)))
        {
            let what = match &worst.kind {
                RowKind::Goal => {
                    "the goal region cannot be reached within the horizon and the control bounds".to_string()
                }
                RowKind::StateBound => format!("the state bounds cannot be kept at step {}", worst.step),
                RowKind::ObstacleSeparation(k) => format!("no path clears obstacle {k} at step {}", worst.step),
                RowKind::Safety(i) => {
                    let c = &safety[*i];
                    // A distance constraint holds at the steps next to its own too.
                    let at = if worst.step == c.step { String::new() } else { format!(" at step {}", worst.step) };
                    format!(
                        "safety constraint {i} (obstacle {}, step {}; {}) cannot be met{at} together with the goal and bounds",
                        c.obstacle,
                        c.step,
                        c.clearance_note()
                    )
                }
            };
            return Err(GenerateError::Infeasible(format!(
                "{what} (violated by {:.3e}; {} constraint(s) violated)",
                worst.a.dot(&states[worst.step]) - worst.b,
                violated.len()
            )));
        }

        self.guess = controls.clone();
        let positions = states.iter().map(|x| self.position(x)).collect();
        let cost = control_cost(&controls, &self.control_weights);
        Ok(Candidate { controls, states, positions, planned_states: None, cost, qp_solves })
    }
}
