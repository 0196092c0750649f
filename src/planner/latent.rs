//! The latent-space candidate generator: the paper's "Planning in the Latent Space".
//!
//! The problem is encoded once into the learned model's latent space:
//!
//! - the start `x_0` through the state VAE's mean;
//! - every convex polytopic constraint by encoding its vertices (means) and taking their
//!   bounding hyperrectangle in the latent space, as the paper does: the goal region (at step
//!   `T`), the state bounds (at every step), and the control bounds through the control VAE;
//! - the cost is `w * sum_t ||z_u,t - z_u,trim||^2`, the deviation of the latent controls from
//!   the latent of the model's own trim rotor speeds (see [`trim_rpm`]), `w` the mean of the
//!   mission's `control_weights`.
//!
//! The QP is [`TrajectoryQp`] with the latent linear map `z' = A z + B z_u + c_t` (written in
//! `v = z_u - z_u,trim`, so that the cost is the QP's `v^T W v`), every latent box a soft row.
//! `A` and `B` are the paper's constant map; the offsets `c_t` start at its constant `c` and are
//! then corrected along the accurate model's rollout of the last solution (see
//! [`LatentPlanner::correct`]): the constant map alone lands metres from the accurate model
//! over 30 steps, which the report shows as `constant_map_gap`. Its latent controls are decoded into rotor speeds (clamped to the mission's
//! rotor limits, which the latent control box only approximates) and its latent states into the
//! nominal states whose positions the validator's safety constraints are stated in.
//!
//! # The channels a constraint does not restrict
//!
//! A vertex is a full state, and a box over all 13 channels of the full state is not a set of
//! states (its quaternion corners are not attitudes). A constraint restricts some channels:
//! those its interval narrows below the range seen in training (the mission refuses boxes on
//! quaternion components). The vertices vary the restricted channels over their interval ends
//! (positions over the polytope's vertices) and set every other channel as follows:
//!
//! - the goal: the start state's values (velocity, attitude, rates). Not a hover: the Blackbird
//!   clover flight never flies slower than 0.3 m/s, so a state at rest is outside what the model
//!   knows, while the start is a state it knows; and a box spanning every velocity at step `T`
//!   would pin the final latent state to nothing;
//! - the state bounds: velocities over the range seen in training, attitude and rates at the
//!   start's: the bounds apply at every step while the vehicle moves, so they must not pin its
//!   velocity; attitude and rates are held because the latent box of their trained range spans
//!   the latent space whatever the positions;
//! - a safety constraint (bounding-box encoding): the candidate's own nominal state at the
//!   constraint's step: the constraint is about where the vehicle is at that step, and holding
//!   the rest at what the candidate does there asks least of the next candidate.
//!
//! # Safety constraints
//!
//! [`SafetyEncoding::BoundingBox`] is the paper's rule: the half-space intersected with the
//! environment (the position part of the state bounds) is a polytope, encoded like the others.
//! [`SafetyEncoding::DecoderJacobian`] states the half-space on the decoded position instead,
//! linearised at the previous candidate's latent state at that step,
//! `n^T (p(z̄) + J (z - z̄)) >= offset`: exact to first order where the bounding box of a
//! large polytope constrains almost nothing. `laplass bench latent` measures both.

use super::qp::{LinearDynamics, QpSolution, RowKind, StepConstraint, TrajectoryQp};
use super::{Candidate, CandidateGenerator, GenerateError};
use crate::learn::dataset::StateLayout;
use crate::learn::model::{Dynamics, LearnedModel};
use crate::mission::{AxisBox, LearnedSpec};
use crate::validator::SafetyConstraint;
use nalgebra::{DMatrix, DVector};
use std::time::{Duration, Instant};

/// How the validator's safety constraints enter the latent QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SafetyEncoding {
    /// The paper's: the latent bounding box of the encoded vertices of the half-space
    /// intersected with the environment bounds.
    BoundingBox,
    /// The half-space on the decoded position, linearised through the decoder's position
    /// Jacobian at the previous candidate.
    #[default]
    DecoderJacobian,
}

/// Price of a unit of latent constraint violation (latents have about unit spread).
const VIOLATION_WEIGHT: f64 = 1e4;
/// Slack (latent units) above which a soft row counts as violated.
const SLACK_TOLERANCE: f64 = 1e-4;
/// QP solves per candidate: each corrects the latent dynamics' offsets along the accurate
/// model's rollout of the last solution (see [`LatentPlanner::correct`]) and re-linearises the
/// goal and safety rows there.
const CORRECTIONS: usize = 12;
/// Trust-region radius of a corrected QP, as a share of each latent control's box width.
const TRUST_FRACTION: f64 = 0.15;
/// Largest distance [m] between the decoded latent plan and the accurate model's rollout at
/// which a candidate is accepted without a further correction.
const GAP_TOLERANCE: f64 = 0.05;

/// An axis-aligned box in the latent space.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentBox {
    pub lo: DVector<f64>,
    pub hi: DVector<f64>,
}

impl LatentBox {
    /// The bounding box of `points`.
    pub fn bounding(points: &[Vec<f64>]) -> Self {
        let n = points[0].len();
        let mut lo = DVector::from_element(n, f64::INFINITY);
        let mut hi = DVector::from_element(n, f64::NEG_INFINITY);
        for p in points {
            for k in 0..n {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        LatentBox { lo, hi }
    }

    /// `lo <= z_step <= hi` as `2 n` rows.
    fn rows(&self, step: usize, kind: RowKind) -> Vec<StepConstraint> {
        let n = self.lo.len();
        let mut rows = Vec::with_capacity(2 * n);
        for k in 0..n {
            let mut e = DVector::zeros(n);
            e[k] = 1.0;
            rows.push(StepConstraint { step, a: e.clone(), b: self.hi[k], kind: kind.clone() });
            rows.push(StepConstraint { step, a: -e, b: -self.lo[k], kind: kind.clone() });
        }
        rows
    }
}

/// Wall-clock time the generator spent, by part.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LatentTimings {
    /// Encoding the problem and the safety constraints (and the decoder Jacobians).
    pub encode: Duration,
    pub qp: Duration,
    /// Decoding the latent plan into rotor speeds and states.
    pub decode: Duration,
}

/// A latent plan and what it decodes to.
#[derive(Debug, Clone)]
pub struct LatentPlan {
    /// `z_0 ..= z_T`.
    pub states: Vec<DVector<f64>>,
    /// `z_u,0 .. z_u,T-1`.
    pub controls: Vec<DVector<f64>>,
    /// Decoded rotor speeds before clamping to the rotor limits [rpm].
    pub decoded_rpm: Vec<[f64; 4]>,
    /// Decoded states `0..=T` (step 0 is the start itself).
    pub decoded_states: Vec<Vec<f64>>,
}

/// The latent problem and its generator state.
pub struct LatentPlanner<'a> {
    pub model: &'a LearnedModel,
    pub spec: &'a LearnedSpec,
    pub x0: Vec<f64>,
    pub goal: AxisBox,
    pub state_bounds: AxisBox,
    pub control_bounds: AxisBox,
    pub horizon: usize,
    pub safety_encoding: SafetyEncoding,
    /// Equal rotor speed at which the model holds the start's altitude [rpm].
    pub trim_rpm: f64,
    pub z0: DVector<f64>,
    pub zu_trim: DVector<f64>,
    pub goal_box: LatentBox,
    pub state_box: LatentBox,
    /// Latent control box, in `v = z_u - z_u,trim`.
    pub control_box: LatentBox,
    pub dynamics: LinearDynamics,
    pub weight: f64,
    /// The last candidate's latent plan.
    pub last: Option<LatentPlan>,
    /// Bounding boxes of the safety constraints seen so far, by index.
    safety_boxes: Vec<LatentBox>,
    /// Per step `0..=T`, the distance [m] between the first latent plan (the paper's constant
    /// map, no correction) decoded and the accurate model's rollout of its rotor speeds.
    pub constant_map_gap: Option<Vec<f64>>,
    pub timings: LatentTimings,
}

/// The equal rotor speed at which the learned model (mean rollout) from `x0` ends one second
/// later at the altitude it started: the control the cost is centred on. The model's own trim,
/// not the physics' hover: the two differ, and the planner plans with the model (which has
/// never seen the vehicle at rest; see the module docs).
pub fn trim_rpm(model: &LearnedModel, x0: &[f64], control: &AxisBox) -> f64 {
    let steps = (1.0 / model.meta.dt_s).round().max(1.0) as usize;
    let lo = control.min.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let hi = control.max.iter().copied().fold(f64::INFINITY, f64::min);
    let (mut lo, mut hi) = (lo.min(hi), hi.max(lo));
    let mut best = 0.5 * (lo + hi);
    // Two passes of a 33-point grid: the drift is smooth in the rotor speed, and one
    // batched rollout per pass is cheaper than a sequential root search.
    for _ in 0..2 {
        let grid: Vec<f64> = (0..33).map(|i| lo + (hi - lo) * i as f64 / 32.0).collect();
        let controls: Vec<Vec<[f64; 4]>> = grid.iter().map(|&r| vec![[r; 4]; steps]).collect();
        let x0s: Vec<&[f64]> = vec![x0; grid.len()];
        let us: Vec<&[[f64; 4]]> = controls.iter().map(|c| c.as_slice()).collect();
        let rolled = model.predict(&x0s, &us, Dynamics::Accurate);
        let drift = |r: &Vec<Vec<f64>>| (r[steps - 1][2] - x0[2]).abs();
        let i = (0..grid.len()).min_by(|&a, &b| drift(&rolled[a]).total_cmp(&drift(&rolled[b]))).expect("a grid");
        best = grid[i];
        let step = (hi - lo) / 32.0;
        (lo, hi) = (best - step, best + step);
    }
    best
}

/// Vertices of `{p in [lo, hi] : n^T p >= d}` (the box's corners on the safe side and the
/// points where its edges cross the plane); empty when the half-space misses the box.
pub fn clipped_box_vertices(lo: &[f64], hi: &[f64], n: &[f64], d: f64) -> Vec<Vec<f64>> {
    let dim = lo.len();
    let corner = |mask: usize| -> Vec<f64> { (0..dim).map(|k| if mask >> k & 1 == 1 { hi[k] } else { lo[k] }).collect() };
    let f = |p: &[f64]| p.iter().zip(n).map(|(a, b)| a * b).sum::<f64>() - d;
    let mut out = Vec::new();
    for mask in 0..1usize << dim {
        let a = corner(mask);
        let fa = f(&a);
        if fa >= 0.0 {
            out.push(a.clone());
        }
        for k in (0..dim).filter(|k| mask >> k & 1 == 0) {
            let b = corner(mask | 1 << k);
            let fb = f(&b);
            if (fa < 0.0) != (fb < 0.0) {
                let s = fa / (fa - fb);
                out.push(a.iter().zip(&b).map(|(x, y)| x + s * (y - x)).collect());
            }
        }
    }
    out
}

/// Full states for the vertices of a constraint: every position of `positions`, combined with
/// every choice among `values[k]` for each other channel `k` (one value: held; two: the ends
/// of an interval).
fn product_states(positions: &[Vec<f64>], values: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut states: Vec<Vec<f64>> = positions.to_vec();
    for choices in &values[positions[0].len()..] {
        states = states
            .iter()
            .flat_map(|s| {
                choices.iter().map(move |&v| {
                    let mut s = s.clone();
                    s.push(v);
                    s
                })
            })
            .collect();
    }
    states
}

/// Corners of a box on positions.
fn box_corners(lo: &[f64], hi: &[f64]) -> Vec<Vec<f64>> {
    (0..1usize << lo.len()).map(|mask| (0..lo.len()).map(|k| if mask >> k & 1 == 1 { hi[k] } else { lo[k] }).collect()).collect()
}

fn dvec(v: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(v)
}

impl<'a> LatentPlanner<'a> {
    /// Encodes the problem (see the module docs).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        model: &'a LearnedModel,
        spec: &'a LearnedSpec,
        x0: Vec<f64>,
        goal: AxisBox,
        state_bounds: AxisBox,
        control_bounds: AxisBox,
        horizon: usize,
        control_weights: &[f64],
        safety_encoding: SafetyEncoding,
    ) -> Self {
        let t = Instant::now();
        let layout = model.layout();
        let trim = trim_rpm(model, &x0, &control_bounds);
        let z0 = dvec(&model.encode_states(&[&x0])[0]);
        let zu_trim = dvec(&model.encode_controls(&[[trim; 4]])[0]);

        // The goal: restricted channels over their interval ends, the rest as at the start.
        let goal_states = Self::vertex_states(spec, &goal, &box_corners(&goal.min[..3], &goal.max[..3]), |k| vec![x0[k]]);
        let goal_box = Self::encode_box(model, &goal_states);

        // The state bounds: velocities over the trained range, attitude and rates as at the start.
        let velocity = layout.velocity_channels();
        let state_states = Self::vertex_states(
            spec,
            &state_bounds,
            &box_corners(&state_bounds.min[..3], &state_bounds.max[..3]),
            |k| {
                if velocity.is_some_and(|v| v.contains(&k)) {
                    vec![spec.state_min[k], spec.state_max[k]]
                } else {
                    vec![x0[k]]
                }
            },
        );
        let state_box = Self::encode_box(model, &state_states);

        let corners = box_corners(&control_bounds.min, &control_bounds.max);
        let rotor_corners: Vec<[f64; 4]> = corners.iter().map(|c| [c[0], c[1], c[2], c[3]]).collect();
        let zu = LatentBox::bounding(&model.encode_controls(&rotor_corners));
        let control_box = LatentBox { lo: &zu.lo - &zu_trim, hi: &zu.hi - &zu_trim };

        let (a, b, c) = model.linear_map();
        let a = DMatrix::from_fn(a.len(), a.len(), |i, j| a[i][j]);
        let b = DMatrix::from_fn(b.len(), b[0].len(), |i, j| b[i][j]);
        // z' = A z + B (v + z_u,trim) + c
        let c = dvec(&c) + &b * &zu_trim;
        let dynamics = LinearDynamics { a: vec![a; horizon], b: vec![b; horizon], c: vec![c; horizon] };
        let weight = control_weights.iter().sum::<f64>() / control_weights.len().max(1) as f64;
        let timings = LatentTimings { encode: t.elapsed(), ..Default::default() };
        LatentPlanner {
            model,
            spec,
            x0,
            goal,
            state_bounds,
            control_bounds,
            horizon,
            safety_encoding,
            trim_rpm: trim,
            z0,
            zu_trim,
            goal_box,
            state_box,
            control_box,
            dynamics,
            weight,
            last: None,
            safety_boxes: Vec::new(),
            constant_map_gap: None,
            timings,
        }
    }

    /// Vertex states of a constraint whose position part has the vertices `positions`: each
    /// channel the box `bounds` restricts (below the trained range) at both interval ends,
    /// every other non-position channel at the values `free` gives it.
    fn vertex_states(spec: &LearnedSpec, bounds: &AxisBox, positions: &[Vec<f64>], free: impl Fn(usize) -> Vec<f64>) -> Vec<Vec<f64>> {
        let quaternion = spec.layout.quaternion_channels();
        let values: Vec<Vec<f64>> = (0..bounds.min.len())
            .map(|k| {
                let restricted = !spec.unrestricted(k, bounds.min[k], bounds.max[k]) && !quaternion.is_some_and(|q| q.contains(&k));
                if k < 3 || !restricted {
                    free(k)
                } else {
                    vec![bounds.min[k], bounds.max[k]]
                }
            })
            .collect();
        product_states(positions, &values)
    }

    fn encode_box(model: &LearnedModel, states: &[Vec<f64>]) -> LatentBox {
        let rows: Vec<&[f64]> = states.iter().map(|s| s.as_slice()).collect();
        LatentBox::bounding(&model.encode_states(&rows))
    }

    fn layout(&self) -> StateLayout {
        self.spec.layout
    }

    /// The latent box of safety constraint `c` (bounding-box encoding): the half-space
    /// intersected with the environment's position box, the other channels at the last
    /// candidate's nominal state at the constraint's step.
    fn safety_box(&self, c: &SafetyConstraint) -> Result<LatentBox, GenerateError> {
        let b = &self.state_bounds;
        let n: Vec<f64> = c.normal.iter().copied().collect();
        let positions = clipped_box_vertices(&b.min[..3], &b.max[..3], &n, c.offset());
        if positions.is_empty() {
            return Err(GenerateError::Infeasible(format!(
                "the safety constraint at step {} (obstacle {}) leaves no room inside bounds.state",
                c.step, c.obstacle
            )));
        }
        let reference = self.last.as_ref().map(|p| p.decoded_states[c.step].clone()).unwrap_or_else(|| self.x0.clone());
        let states = Self::vertex_states(self.spec, b, &positions, |k| vec![reference[k]]);
        Ok(Self::encode_box(self.model, &states))
    }

    /// Position half-spaces `n^T p(z_step) >= offset` on the decoded position, linearised
    /// through the decoder at `zbar`: `n^T (p(z̄) + J (z - z̄)) >= offset`.
    fn linearised_rows(&self, rows: &[(usize, [f64; 3], f64, RowKind)], zbar: &[DVector<f64>]) -> Vec<StepConstraint> {
        let points: Vec<Vec<f64>> = rows.iter().map(|(step, ..)| zbar[*step].iter().copied().collect()).collect();
        let linearised = self.model.decode_positions_with_jacobians(&points);
        rows.iter()
            .zip(linearised)
            .map(|((step, n, offset, kind), (p, jac))| {
                let g = DVector::from_iterator(jac.len(), jac.iter().map(|col| (0..3).map(|k| n[k] * col[k]).sum::<f64>()));
                let np: f64 = (0..3).map(|k| n[k] * p[k]).sum();
                // -g^T z <= -offset + n^T p - g^T z̄
                StepConstraint { step: *step, a: -&g, b: -offset + np - g.dot(&zbar[*step]), kind: kind.clone() }
            })
            .collect()
    }

    /// The decoder-Jacobian safety rows, linearised at the latent states `zbar`.
    fn jacobian_rows(&self, safety: &[SafetyConstraint], zbar: &[DVector<f64>]) -> Vec<StepConstraint> {
        let rows: Vec<(usize, [f64; 3], f64, RowKind)> =
            safety.iter().enumerate().map(|(i, c)| (c.step, [c.normal[0], c.normal[1], c.normal[2]], c.offset(), RowKind::Safety(i))).collect();
        self.linearised_rows(&rows, zbar)
    }

    /// The goal's position box at step `T` on the decoded position, linearised at `zbar`.
    fn goal_rows_at(&self, zbar: &[DVector<f64>]) -> Vec<StepConstraint> {
        let g = &self.goal;
        let rows: Vec<(usize, [f64; 3], f64, RowKind)> = (0..3)
            .flat_map(|k| {
                let mut e = [0.0; 3];
                e[k] = 1.0;
                let m = e.map(|v| -v);
                [(self.horizon, e, g.min[k], RowKind::Goal), (self.horizon, m, -g.max[k], RowKind::Goal)]
            })
            .collect();
        self.linearised_rows(&rows, zbar)
    }

    fn qp(&self, rows: Vec<StepConstraint>, trust: Option<(Vec<DVector<f64>>, DVector<f64>)>) -> TrajectoryQp {
        TrajectoryQp {
            x0: self.z0.clone(),
            dynamics: self.dynamics.clone(),
            control_min: self.control_box.lo.clone(),
            control_max: self.control_box.hi.clone(),
            control_weights: DVector::from_element(self.zu_trim.len(), self.weight),
            rows,
            trust_region: trust,
            violation_weight: VIOLATION_WEIGHT,
        }
    }

    /// The first infeasibility the slack shows, in words.
    fn explain(&self, rows: &[StepConstraint], solution: &QpSolution, safety: &[SafetyConstraint]) -> Option<String> {
        let (r, slack) = rows.iter().zip(&solution.slack).filter(|(_, s)| **s > SLACK_TOLERANCE).max_by(|a, b| a.1.total_cmp(b.1))?;
        let what = match &r.kind {
            RowKind::Goal => "the latent goal box cannot be reached within the horizon and the latent control box".to_string(),
            RowKind::StateBound => format!("the latent box of bounds.state cannot be kept at step {}", r.step),
            RowKind::Safety(i) => format!(
                "safety constraint {i} (obstacle {}, step {}) cannot be met together with the goal and bounds in the latent space",
                safety[*i].obstacle, safety[*i].step
            ),
            RowKind::ObstacleSeparation(k) => format!("obstacle {k} at step {}", r.step),
        };
        let violated = solution.slack.iter().filter(|s| **s > SLACK_TOLERANCE).count();
        Some(format!("{what} (latent slack {slack:.3e}; {violated} latent row(s) violated)"))
    }

    /// Checks the goal's distance against the fastest speed in the training data.
    fn reachable(&self) -> Result<(), GenerateError> {
        let Some(v) = self.layout().velocity_channels() else { return Ok(()) };
        let vmax = v.iter().map(|&k| self.spec.state_min[k].abs().max(self.spec.state_max[k].abs()).powi(2)).sum::<f64>().sqrt();
        let p = self.layout().position(&self.x0);
        let gap = (0..3).map(|k| (self.goal.min[k] - p[k]).max(p[k] - self.goal.max[k]).max(0.0).powi(2)).sum::<f64>().sqrt();
        let time = self.horizon as f64 * self.spec.dt;
        if gap > vmax * time {
            return Err(GenerateError::Infeasible(format!(
                "the goal region is {gap:.2} m from the start, but at the fastest speed in the training data ({vmax:.2} m/s) the vehicle covers at most {:.2} m in the horizon of {time:.1} s",
                vmax * time
            )));
        }
        Ok(())
    }

    /// Decodes a QP solution (see the module docs).
    fn decode(&self, solution: &QpSolution) -> LatentPlan {
        let controls: Vec<DVector<f64>> = solution.controls.iter().map(|v| v + &self.zu_trim).collect();
        let zu: Vec<Vec<f64>> = controls.iter().map(|z| z.iter().copied().collect()).collect();
        let decoded_rpm = self.model.decode_controls(&zu);
        let zs: Vec<Vec<f64>> = solution.states[1..].iter().map(|z| z.iter().copied().collect()).collect();
        let mut decoded_states = vec![self.x0.clone()];
        decoded_states.extend(self.model.decode_states(&zs));
        LatentPlan { states: solution.states.clone(), controls, decoded_rpm, decoded_states }
    }

    /// The first restricted channel of the state bounds the decoded nominal path leaves.
    fn leaves_state_bounds(&self, states: &[Vec<f64>]) -> Option<String> {
        let b = &self.state_bounds;
        let names = self.layout().channel_names();
        for (t, x) in states.iter().enumerate().skip(1) {
            if let Some(k) = (0..x.len()).find(|&k| !self.spec.unrestricted(k, b.min[k], b.max[k]) && (x[k] < b.min[k] || x[k] > b.max[k])) {
                return Some(format!(
                    "the decoded nominal path leaves bounds.state at step {t}: {} = {:.3} outside [{}, {}]",
                    names[k], x[k], b.min[k], b.max[k]
                ));
            }
        }
        None
    }
}

impl CandidateGenerator for LatentPlanner<'_> {
    fn generate(&mut self, safety: &[SafetyConstraint]) -> Result<Candidate, GenerateError> {
        self.reachable()?;
        let t = Instant::now();
        let mut box_rows = Vec::new();
        if self.safety_encoding == SafetyEncoding::BoundingBox {
            while self.safety_boxes.len() < safety.len() {
                let b = self.safety_box(&safety[self.safety_boxes.len()])?;
                self.safety_boxes.push(b);
            }
            for (i, (c, b)) in safety.iter().zip(&self.safety_boxes).enumerate() {
                box_rows.extend(b.rows(c.step, RowKind::Safety(i)));
            }
        }
        self.timings.encode += t.elapsed();

        let mut qp_solves = 0;
        let mut plan: Option<(LatentPlan, f64, f64)> = None;
        for _ in 0..CORRECTIONS {
            // The paper's latent goal box for the very first plan; after it, the goal's
            // position box on the decoded position, linearised at the latest plan: the box
            // holds the final latent state near the start's velocity and attitude, which the
            // corrected dynamics cannot meet (measured: `missions/avoid.yaml` is infeasible
            // with it after one correction), while the goal restricts the position only.
            let latest = plan.as_ref().map(|p| p.0.states.clone()).or(self.last.as_ref().map(|l| l.states.clone()));
            let t = Instant::now();
            let mut rows = match &latest {
                None => self.goal_box.rows(self.horizon, RowKind::Goal),
                Some(zbar) => self.goal_rows_at(zbar),
            };
            for step in 1..=self.horizon {
                rows.extend(self.state_box.rows(step, RowKind::StateBound));
            }
            match (&latest, self.safety_encoding) {
                (_, SafetyEncoding::BoundingBox) => rows.extend(box_rows.iter().cloned()),
                (Some(zbar), SafetyEncoding::DecoderJacobian) => rows.extend(self.jacobian_rows(safety, zbar)),
                (None, SafetyEncoding::DecoderJacobian) => {}
            }
            self.timings.encode += t.elapsed();
            let t = Instant::now();
            // The corrected offsets hold along the last solution only: a trust region on the
            // latent controls about it keeps the next step where they still mean something.
            let trust = plan.as_ref().map(|p| {
                let reference: Vec<DVector<f64>> = p.0.controls.iter().map(|z| z - &self.zu_trim).collect();
                (reference, (&self.control_box.hi - &self.control_box.lo) * TRUST_FRACTION)
            });
            let solution = self.qp(rows.clone(), trust).solve().map_err(|e| GenerateError::Solver(e.to_string()))?;
            self.timings.qp += t.elapsed();
            qp_solves += 1;
            if let Some(why) = self.explain(&rows, &solution, safety) {
                return Err(GenerateError::Infeasible(why));
            }
            let t = Instant::now();
            let decoded = self.decode(&solution);
            let gap = self.correct(&solution, &decoded);
            self.timings.decode += t.elapsed();
            let reached = self.goal.contains(decoded.decoded_states.last().expect("a final state"));
            plan = Some((decoded, solution.cost, gap));
            if reached && gap <= GAP_TOLERANCE {
                break;
            }
        }
        let (decoded, cost, gap) = plan.expect("at least one QP");
        let last = decoded.decoded_states.last().expect("a final state");
        if !self.goal.contains(last) || gap > GAP_TOLERANCE {
            let p = self.layout().position(last);
            return Err(GenerateError::Infeasible(format!(
                "after {CORRECTIONS} corrections of the latent dynamics the decoded plan {} (final position [{:.2}, {:.2}, {:.2}]) and lands up to {gap:.3} m from the accurate model's rollout",
                if self.goal.contains(last) { "ends in the goal region" } else { "misses the goal region" },
                p[0],
                p[1],
                p[2]
            )));
        }
        if let Some(why) = self.leaves_state_bounds(&decoded.decoded_states) {
            return Err(GenerateError::Infeasible(why));
        }
        let states: Vec<DVector<f64>> = decoded.decoded_states.iter().map(|x| dvec(x)).collect();
        let positions = decoded.decoded_states.iter().map(|x| dvec(&self.layout().position(x))).collect();
        let controls = self.clamped(&decoded.decoded_rpm);
        self.last = Some(decoded);
        Ok(Candidate { controls, states, positions, cost, qp_solves })
    }
}

impl LatentPlanner<'_> {
    /// The decoded rotor speeds clamped onto the mission's rotor limits.
    fn clamped(&self, rpm: &[[f64; 4]]) -> Vec<DVector<f64>> {
        let b = &self.control_bounds;
        rpm.iter().map(|u| DVector::from_iterator(4, (0..4).map(|k| u[k].clamp(b.min[k], b.max[k])))).collect()
    }

    /// Rolls the decoded (clamped) rotor speeds through the accurate model in the latent space
    /// and sets the dynamics' offsets `c_t` so that the QP's model, with the same latent
    /// controls, reproduces that rollout exactly:
    /// `c_t = z^acc_{t+1} - A z^acc_t - B v_t`. `A` and `B` stay the paper's constant linear
    /// map; only the offsets follow the accurate model along the last candidate. Without this
    /// the constant map's error compounds over 30 steps into metres (measured: 4.6 m on
    /// `missions/avoid.yaml`), and no safety constraint placed on the latent plan says anything
    /// about where the validator's samples go. Returns the largest distance between the
    /// decoded latent plan and the accurate rollout's decoded positions before the correction.
    fn correct(&mut self, solution: &QpSolution, decoded: &LatentPlan) -> f64 {
        let us: Vec<[f64; 4]> = self.clamped(&decoded.decoded_rpm).iter().map(|u| [u[0], u[1], u[2], u[3]]).collect();
        let (z_acc, _) = self.model.latent_mean_rollout(&self.x0, &us);
        let z_acc: Vec<DVector<f64>> = z_acc.iter().map(|z| dvec(z)).collect();
        let accurate = self.model.decode_states(&z_acc[1..].iter().map(|z| z.iter().copied().collect()).collect::<Vec<_>>());
        let mut per_step = vec![0.0];
        per_step.extend(
            accurate.iter().zip(&decoded.decoded_states[1..]).map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()),
        );
        let gap = per_step.iter().copied().fold(0.0, f64::max);
        self.constant_map_gap.get_or_insert(per_step);
        let d = &mut self.dynamics;
        for t in 0..self.horizon {
            d.c[t] = &z_acc[t + 1] - &d.a[t] * &z_acc[t] - &d.b[t] * &solution.controls[t];
        }
        gap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_cube_has_the_expected_vertices() {
        // The unit cube cut by x >= 0.5: four corners at x = 1 and four edge points at x = 0.5.
        let v = clipped_box_vertices(&[0.0; 3], &[1.0; 3], &[1.0, 0.0, 0.0], 0.5);
        assert_eq!(v.len(), 8);
        assert_eq!(v.iter().filter(|p| (p[0] - 1.0).abs() < 1e-12).count(), 4);
        assert_eq!(v.iter().filter(|p| (p[0] - 0.5).abs() < 1e-12).count(), 4);
        // A diagonal cut through one corner region: the corner and three edge points.
        let v = clipped_box_vertices(&[0.0; 3], &[1.0; 3], &[1.0, 1.0, 1.0], 2.5);
        assert_eq!(v.len(), 4);
        assert!(v.iter().all(|p| p.iter().sum::<f64>() >= 2.5 - 1e-12));
        // A half-space that misses the box.
        assert!(clipped_box_vertices(&[0.0; 3], &[1.0; 3], &[1.0, 0.0, 0.0], 2.0).is_empty());
    }

    #[test]
    fn product_states_combine_every_choice() {
        let s = product_states(&[vec![0.0], vec![1.0]], &[vec![], vec![5.0], vec![-1.0, 1.0]]);
        assert_eq!(s, vec![vec![0.0, 5.0, -1.0], vec![0.0, 5.0, 1.0], vec![1.0, 5.0, -1.0], vec![1.0, 5.0, 1.0]]);
    }

    #[test]
    fn latent_box_rows_bound_each_coordinate() {
        let b = LatentBox::bounding(&[vec![0.0, 2.0], vec![1.0, -1.0]]);
        assert_eq!(b.lo, dvec(&[0.0, -1.0]));
        assert_eq!(b.hi, dvec(&[1.0, 2.0]));
        let rows = b.rows(3, RowKind::Goal);
        let inside = dvec(&[0.5, 0.0]);
        let outside = dvec(&[0.5, 2.5]);
        assert!(rows.iter().all(|r| r.a.dot(&inside) <= r.b));
        assert!(rows.iter().any(|r| r.a.dot(&outside) > r.b));
    }
}
