//! The latent-space candidate generator: the paper's "Planning in the Latent Space".
//!
//! The problem is encoded once into the learned model's latent space:
//!
//! - the start `x_0` through the state VAE's mean;
//! - every convex polytopic constraint by encoding its vertices (means) and taking their
//!   bounding hyperrectangle in the latent space, as the paper does: the goal region (at step
//!   `T`), the state bounds (at every step), and the control bounds through the control VAE;
//! - the cost is `w * sum_t ||z_u,t - z_u,trim||^2`, the deviation of the latent controls from
//!   the latent of the trim control (see [`trim_control`]: the model's own trim rotor speeds,
//!   or, for a model of position targets, holding where the vehicle is), `w` the mean of the
//!   mission's `control_weights`.
//!
//! # The paper's plan, then sequential convexification
//!
//! The first QP is the paper's: [`TrajectoryQp`] with the constant latent linear map
//! `z' = A z + B z_u + c` (written in `v = z_u - z_u,trim`, so that the cost is the QP's
//! `v^T W v`) and the latent boxes, every row soft. Its decoded plan and the learned model's
//! rollout of its rotor speeds part by metres over 30 steps (`constant_map_gap` in the
//! report: 2.2 m on `missions/avoid.yaml`), so a safety constraint placed on the latent plan
//! says little about where the validator's samples go, and the paper's latent goal box is
//! out of the model's reach (`laplass bench latent` shows both encodings).
//!
//! That plan is therefore only the first guess. From it the generator runs sequential
//! convex programming on the learned model itself, as the real-space generator does on the
//! Dubins car: the accurate latent dynamics `z' = z + g(z, z_u)` are linearised along the
//! current rollout (`A_t`, `B_t` by central differences, `B_t` through the controls' round
//! trip `v -> rotor speeds -> latent mean` that the validator's samples take; see
//! [`LatentPlanner::linearise`]), the QP is solved inside a trust region on `v`, and a step
//! is kept when the penalised cost of the model's true rollout falls (the shared
//! [`TrustRegion`]; a rejected step is first retried at half and a quarter of its length on
//! the rollout alone). The QP's dynamics stay linear in the latent space, time-varying
//! instead of constant; at convergence the latent plan and the model's rollout agree to
//! millimetres (`position_gap` in the report). [`TrajectoryQp::solve`] picks the QP's form:
//! condensed for these few rows on dense 16 x 16 latent dynamics, where the sparse form's
//! KKT system is mostly the states' equality rows; sparse for the paper's plan, whose latent
//! box at every step would make hundreds of dense rows.
//!
//! The candidate's controls are the decoded controls (rotor speeds, or position targets
//! relative to the vehicle: the model's [`ControlLayout`]), clamped onto the mission's
//! control bounds (which the latent control box only approximates), and its nominal states
//! the learned model's rollout of them, decoded: what the validator's tube is about.
//!
//! # Constraints on the predicted position
//!
//! The model's predicted position is not decoded but integrated from the decoded velocity
//! ([`crate::learn::kinematics`]), so the linearised problem's state is the latent state with
//! the position, `(z_t, p_t)`, and the position's update is linearised through the decoder
//! with the latent dynamics ([`LatentPlanner::linearise`]). With
//! [`ConstraintEncoding::DecoderJacobian`] (the default) the goal's position box, the position
//! part of the state bounds and the validator's safety constraints are rows on `p_t`,
//! `n^T p_t >= offset`; with [`ConstraintEncoding::BoundingBox`] (the paper's) they are the
//! latent boxes. Either way a candidate is judged on the model's rollout against
//! the physical constraints, and one that misses the goal, leaves the bounds or misses a
//! safety constraint by more than [`FEASIBILITY_TOLERANCE`] is reported infeasible with the
//! reason, never returned with the constraint ignored.
//!
//! # The stopping tail
//!
//! A plan ends in the goal at `T`, usually still moving (about 1 m/s on the embedded
//! vehicle's missions), and the vehicle then brakes. For a model of position targets the
//! candidate carries that stop as a tail of [`LatentPlanner::stopping_tail`] more steps: the
//! target held at the plan's last one with zero velocity (each step's control that target's
//! offset from the nominal state, clamped onto the control bounds), rolled on through the
//! learned model's mean ([`LatentPlanner::with_stopping_tail`]). The tail is not planned, it
//! is what the ground station streams after a plan's end, but the validator samples it with
//! the plan, so its risk is part of the plan's. A safety constraint the validator places in
//! the tail enters the QP at `T`, moved by the last tail's displacement from the position at
//! `T` along the constraint's normal: a tail from a hold point moves with that point (the
//! paper's bounding-box encoding takes its box at `T` as it is). The tail's positions are
//! judged against the constraints and the bounds like the plan's.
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

use super::qp::{control_cost, LinearDynamics, RowKind, StepConstraint, TrajectoryQp};
use super::trust_region::{largest_move, TrustRegion, Verdict};
use super::{Candidate, CandidateGenerator, GenerateError};
use crate::learn::model::{push_moved, Dynamics, LearnedModel};
use crate::validator::SafetyConstraint;
use blackbird::RotorSpeeds;
use laplass_problem::layout::{ControlLayout, StateLayout};
use laplass_problem::mission::{AxisBox, LearnedSpec};
use laplass_problem::settings::ConstraintEncoding;
use nalgebra::{DMatrix, DVector};
use std::time::{Duration, Instant};

/// Price of a unit of constraint violation (metres for position rows, latent units for
/// latent boxes; latents have about unit spread).
const VIOLATION_WEIGHT: f64 = 1e4;
/// Sequential convexification's QP solves per candidate, at most.
const SCP_ITERATIONS: usize = 25;
/// Initial trust-region radius, as a share of each latent control's box width.
const TRUST_FRACTION: f64 = 0.15;
/// Convergence threshold of sequential convexification (see [`TrustRegion::judge`]).
const SCP_TOLERANCE: f64 = 1e-3;
/// The goal's position box is tightened by this much [m] (at most a quarter of its width),
/// so that a converged plan, which may miss its rows by a little, ends inside the real one.
/// 3 cm was too little for the model of the embedded vehicle: from a hover its converged
/// plans ended 2-5 cm outside the goal box (`missions/hover.yaml`). 10 cm was too little for
/// the plant to end in the goal once the positions were integrated: the Blackbird avoid plan
/// reached the box's corner at 1 m/s, and none of 200 plant flights ended inside (all of them
/// with 20 cm).
const GOAL_MARGIN: f64 = 0.2;
/// Safety constraints are moved out by this much [m] in the QP (see
/// [`LatentPlanner::position_rows`]).
const SAFETY_MARGIN: f64 = 0.01;
/// Position bounds with more slack than this [m] at the linearisation point stay out of the
/// QP until a rollout comes that close.
const LAZY_MARGIN: f64 = 0.3;
/// Violation [m] of a safety constraint or a bound by the final rollout above which the
/// candidate is reported infeasible. Sequential convexification stops when the QP promises
/// little more, which can leave a row missed by millimetres; a safety constraint is the
/// validator's proxy, offset `sqrt(beta)` tube deviations (decimetres) from the obstacle,
/// and the validator tests the candidate anyway, so a centimetre is no reason to give up.
/// The goal is checked exactly (its rows are tightened instead).
const FEASIBILITY_TOLERANCE: f64 = 0.02;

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
    /// Encoding the problem and the constraints (the latent boxes and the position rows).
    pub encode: Duration,
    /// Linearising the learned latent dynamics, and the position's update through the
    /// decoder, along each rollout.
    pub linearise: Duration,
    pub qp: Duration,
    /// Decoding latent controls into rotor speeds and rolling them through the learned
    /// model's mean.
    pub rollout: Duration,
}

impl std::ops::AddAssign for LatentTimings {
    fn add_assign(&mut self, other: Self) {
        self.encode += other.encode;
        self.linearise += other.linearise;
        self.qp += other.qp;
        self.rollout += other.rollout;
    }
}

/// A latent plan and what it decodes to.
#[derive(Debug, Clone)]
pub struct LatentPlan {
    /// `z_0 ..= z_T`.
    pub states: Vec<DVector<f64>>,
    /// `z_u,0 .. z_u,T-1`.
    pub controls: Vec<DVector<f64>>,
    /// Decoded controls before clamping to the control bounds (physical units).
    pub decoded_controls: Vec<Vec<f64>>,
    /// Decoded states `0..=T` (step 0 is the start itself).
    pub decoded_states: Vec<Vec<f64>>,
}

/// The latent problem and its generator state. A clone carries on from the same state:
/// each route past the obstacles starts from a clone (see [`super::routes`]).
#[derive(Clone)]
pub struct LatentPlanner<'a> {
    pub model: &'a LearnedModel,
    pub spec: &'a LearnedSpec,
    pub x0: Vec<f64>,
    pub goal: AxisBox,
    pub state_bounds: AxisBox,
    pub control_bounds: AxisBox,
    pub horizon: usize,
    /// Steps of the stopping tail after the horizon (see the module docs); 0 for rotor speeds.
    pub stopping_tail: usize,
    pub constraint_encoding: ConstraintEncoding,
    /// The control the cost is centred on (see [`trim_control`]).
    pub trim: Vec<f64>,
    pub z0: DVector<f64>,
    pub zu_trim: DVector<f64>,
    pub goal_box: LatentBox,
    pub state_box: LatentBox,
    /// Latent control box, in `v = z_u - z_u,trim`.
    pub control_box: LatentBox,
    pub dynamics: LinearDynamics,
    pub weight: f64,
    /// The latent plan of the last accepted QP solution (at first the paper's plan).
    pub last: Option<LatentPlan>,
    /// Latent controls (relative to the trim) the next candidate starts from: the last
    /// candidate's, or what [`CandidateGenerator::restart_from`] set; `None` before the
    /// first, which starts from the paper's plan.
    guess: Option<Vec<DVector<f64>>>,
    /// Bounding boxes of the safety constraints seen so far, by index.
    safety_boxes: Vec<LatentBox>,
    /// The last candidate's stopping tail, each of its positions `T ..= T + K` less the
    /// position at `T`: where a safety constraint in the tail puts its row at `T`.
    tail_shift: Vec<[f64; 3]>,
    /// Per step `0..=T`, the distance [m] between the paper's plan (the constant linear map)
    /// decoded and the learned model's rollout of its rotor speeds.
    pub constant_map_gap: Option<Vec<f64>>,
    /// How far the start's decoded latent mean lies from the start [m]: the state VAE's
    /// reconstruction error there, which the predicted positions do not carry (they are
    /// integrated from the start; see [`crate::learn::kinematics`]).
    pub start_decoding_gap: f64,
    pub timings: LatentTimings,
}

/// The control the cost is centred on, inside `control`: for rotor speeds the model's own
/// trim ([`trim_rpm`]); for a position target (relative to the vehicle), zero: hold where it
/// is, so that the cost is how hard the plan pulls the vehicle.
pub fn trim_control(model: &LearnedModel, x0: &[f64], control: &AxisBox) -> Vec<f64> {
    let raw = match model.control_layout() {
        ControlLayout::RotorSpeeds => vec![trim_rpm(model, x0, control); 4],
        ControlLayout::PositionTarget => vec![0.0; ControlLayout::PositionTarget.dim()],
    };
    raw.iter().enumerate().map(|(k, &u)| u.clamp(control.min[k], control.max[k])).collect()
}

/// The equal rotor speed at which the learned model (mean rollout) from `x0` ends one second
/// later at the altitude it started. The model's own trim, not the physics' hover: the two
/// differ, and the planner plans with the model (which has never seen the vehicle at rest;
/// see the module docs).
pub fn trim_rpm(model: &LearnedModel, x0: &[f64], control: &AxisBox) -> f64 {
    let steps = (1.0 / model.meta.region.dt_s).round().max(1.0) as usize;
    let lo = control.min.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let hi = control.max.iter().copied().fold(f64::INFINITY, f64::min);
    let (mut lo, mut hi) = (lo.min(hi), hi.max(lo));
    let mut best = 0.5 * (lo + hi);
    // Two passes of a 33-point grid: the drift is smooth in the rotor speed, and one
    // batched rollout per pass is cheaper than a sequential root search.
    for _ in 0..2 {
        let grid: Vec<f64> = (0..33).map(|i| lo + (hi - lo) * i as f64 / 32.0).collect();
        let controls: Vec<Vec<RotorSpeeds>> = grid.iter().map(|&r| vec![RotorSpeeds([r; 4]); steps]).collect();
        let x0s: Vec<&[f64]> = vec![x0; grid.len()];
        let us: Vec<&[RotorSpeeds]> = controls.iter().map(|c| c.as_slice()).collect();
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
    let corner =
        |mask: usize| -> Vec<f64> { (0..dim).map(|k| if mask >> k & 1 == 1 { hi[k] } else { lo[k] }).collect() };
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
    (0..1usize << lo.len())
        .map(|mask| (0..lo.len()).map(|k| if mask >> k & 1 == 1 { hi[k] } else { lo[k] }).collect())
        .collect()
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
        stopping_tail: usize,
        control_weights: &[f64],
        constraint_encoding: ConstraintEncoding,
    ) -> Self {
        assert!(
            stopping_tail == 0 || model.control_layout() == ControlLayout::PositionTarget,
            "only a model of position targets can be told to hold"
        );
        let t = Instant::now();
        let layout = model.layout();
        let trim = trim_control(model, &x0, &control_bounds);
        let z0 = dvec(&model.encode_states(&[&x0])[0]);
        let decoded_start = model.layout().position(&model.decode_states(&[z0.iter().copied().collect()])[0]);
        let start = model.layout().position(&x0);
        let start_decoding_gap = (0..3).map(|k| (decoded_start[k] - start[k]).powi(2)).sum::<f64>().sqrt();
        let zu_trim = dvec(&model.encode_controls(&[trim.as_slice()])[0]);

        // The goal: restricted channels over their interval ends, the rest as at the start.
        let goal_states =
            Self::vertex_states(spec, &goal, &box_corners(&goal.min[..3], &goal.max[..3]), |k| vec![x0[k]]);
        let goal_box = Self::encode_box(model, &goal_states);

        // The state bounds: velocities over the trained range, attitude and rates as at the start.
        let velocity = layout.velocity_channels();
        let state_states = Self::vertex_states(
            spec,
            &state_bounds,
            &box_corners(&state_bounds.min[..3], &state_bounds.max[..3]),
            |k| {
                if velocity.is_some_and(|v| v.contains(&k)) {
                    vec![spec.region.state_min[k], spec.region.state_max[k]]
                } else {
                    vec![x0[k]]
                }
            },
        );
        let state_box = Self::encode_box(model, &state_states);

        let zu = LatentBox::bounding(&model.encode_controls(&box_corners(&control_bounds.min, &control_bounds.max)));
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
            stopping_tail,
            constraint_encoding,
            trim,
            z0,
            zu_trim,
            goal_box,
            state_box,
            control_box,
            dynamics,
            weight,
            last: None,
            guess: None,
            safety_boxes: Vec::new(),
            tail_shift: Vec::new(),
            constant_map_gap: None,
            start_decoding_gap,
            timings,
        }
    }

    /// Vertex states of a constraint whose position part has the vertices `positions`: each
    /// channel the box `bounds` restricts (below the trained range) at both interval ends,
    /// every other non-position channel at the values `free` gives it.
    fn vertex_states(
        spec: &LearnedSpec,
        bounds: &AxisBox,
        positions: &[Vec<f64>],
        free: impl Fn(usize) -> Vec<f64>,
    ) -> Vec<Vec<f64>> {
        let quaternion = spec.region.layout.quaternion_channels();
        let values: Vec<Vec<f64>> = (0..bounds.min.len())
            .map(|k| {
                let restricted = !spec.region.unrestricted(k, bounds.min[k], bounds.max[k])
                    && !quaternion.is_some_and(|q| q.contains(&k));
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
        self.spec.region.layout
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
        // A constraint in the stopping tail is about where the plan ends (see the module docs).
        let step = c.step.min(self.horizon);
        let reference = self.last.as_ref().map(|p| p.decoded_states[step].clone()).unwrap_or_else(|| self.x0.clone());
        let states = Self::vertex_states(self.spec, b, &positions, |k| vec![reference[k]]);
        Ok(Self::encode_box(self.model, &states))
    }

    /// The QP about the latent controls `v` from `x0` under `dynamics`, with a trust region
    /// of `radius` about `reference` when given.
    fn qp(
        &self,
        x0: DVector<f64>,
        dynamics: LinearDynamics,
        rows: Vec<StepConstraint>,
        trust: Option<(Vec<DVector<f64>>, DVector<f64>)>,
    ) -> TrajectoryQp {
        TrajectoryQp {
            x0,
            dynamics,
            control_min: self.control_box.lo.clone(),
            control_max: self.control_box.hi.clone(),
            control_weights: DVector::from_element(self.zu_trim.len(), self.weight),
            rows,
            trust_region: trust,
            violation_weight: VIOLATION_WEIGHT,
        }
    }

    /// The learned model's mean rollout of the latent controls `v` (relative to the trim):
    /// decoded into rotor speeds, clamped onto the rotor limits, and flown from the start
    /// exactly as the validator's samples are, noise aside.
    fn rollout(&mut self, v: Vec<DVector<f64>>) -> Rollout {
        let t = Instant::now();
        let zu: Vec<Vec<f64>> = v.iter().map(|v| (v + &self.zu_trim).iter().copied().collect()).collect();
        let decoded = self.model.decode_controls(&zu);
        let controls = self.clamped(&decoded);
        let us: Vec<&[f64]> = controls.iter().map(|u| u.as_slice()).collect();
        let (z, zu) = self.model.latent_mean_rollout(&self.x0, &us);
        let states = self.model.decode_trajectory(&self.x0, &z);
        self.timings.rollout += t.elapsed();
        Rollout {
            v,
            decoded,
            controls,
            zu: zu.iter().map(|z| dvec(z)).collect(),
            z: z.iter().map(|z| dvec(z)).collect(),
            states,
        }
    }

    /// The learned model linearised along `roll`, in the QP's variables: the latent state
    /// with the predicted position, `x_t = (z_t, p_t)` (see [`Self::augmented_start`]).
    /// `z_{t+1} ≈ A_t z_t + B_t v_t + c_t`: `A_t` and `∂g/∂z_u` are the residual network's
    /// Jacobians; `B_t` chains the latter with the Jacobian of the controls' round trip
    /// `v -> controls (clamped) -> latent mean` that the validator's samples go through. The
    /// position follows [`Kinematics::increment`](crate::learn::kinematics::Kinematics::increment), `p_{t+1} = p_t + a g_{t+1} + b g_t`, with
    /// the decoded channels `g` linearised through the decoder at `roll` (`g_t ≈ g(z̄_t) +
    /// J_t (z_t - z̄_t)`, plus the start's faded reconstruction gap). Exact at `roll`. Central
    /// differences, in batched passes (see [`LearnedModel::decode_with_jacobians`] for the
    /// step).
    fn linearise(&mut self, roll: &Rollout) -> LinearDynamics {
        const H: f64 = 1e-3;
        let t0 = Instant::now();
        let (nz, nu) = (self.z0.len(), self.zu_trim.len());
        let steps = roll.v.len();
        // The round trip's Jacobian, d z_u / d v, per step.
        let mut controls = Vec::with_capacity(steps * 2 * nu);
        for v in &roll.v {
            for k in 0..nu {
                for s in [H, -H] {
                    let mut p = v + &self.zu_trim;
                    p[k] += s;
                    controls.push(p.iter().copied().collect::<Vec<f64>>());
                }
            }
        }
        let clamped = self.clamped(&self.model.decode_controls(&controls));
        let encoded = self.model.encode_controls(&clamped.iter().map(|u| u.as_slice()).collect::<Vec<_>>());
        let round_trip: Vec<DMatrix<f64>> = encoded
            .chunks(2 * nu)
            .map(|c| DMatrix::from_fn(nu, nu, |i, k| (c[2 * k][i] - c[2 * k + 1][i]) / (2.0 * H)))
            .collect();
        // The step's Jacobians in z and z_u: each (z_t, z_u,t) moved by +H and -H along each
        // coordinate in turn, row-major f32 as the networks take them.
        let (mut zs, mut zus) =
            (Vec::with_capacity(steps * 2 * (nz + nu) * nz), Vec::with_capacity(steps * 2 * (nz + nu) * nu));
        for t in 0..steps {
            let (z, zu) = (&roll.z[t], &roll.zu[t]);
            for k in 0..nz + nu {
                for s in [H, -H] {
                    push_moved(&mut zs, z.as_slice(), (k < nz).then_some(k), s);
                    push_moved(&mut zus, zu.as_slice(), k.checked_sub(nz), s);
                }
            }
        }
        let next = self.model.latent_steps_flat(&zs, &zus);
        // The decoded channels the position follows from, and their Jacobians, at z_0 ..= z_T.
        let kinematics = self.model.kinematics();
        let points: Vec<Vec<f64>> = roll.z.iter().map(|z| z.iter().copied().collect()).collect();
        let decoded: Vec<(DVector<f64>, DMatrix<f64>)> = self
            .model
            .decode_with_jacobians(&points, kinematics.channels())
            .into_iter()
            .map(|(g, jac)| (DVector::from_column_slice(&g), DMatrix::from_fn(3, nz, |i, k| jac[k][i])))
            .collect();
        let gap = DVector::from_column_slice(&kinematics.gap(&self.x0, [0, 1, 2].map(|i| decoded[0].0[i])));
        // the part of a_t g_{t+1} + b_t g_t that is not linear in z: g(z̄) - J z̄ + w gap
        let offset = |t: usize| {
            let (g, jac) = &decoded[t];
            g - jac * &roll.z[t] + &gap * kinematics.anchor_weight(t)
        };
        let (inc_next, inc_now) = kinematics.increment();
        let n = nz + 3;
        let mut dynamics =
            LinearDynamics { a: Vec::with_capacity(steps), b: Vec::with_capacity(steps), c: Vec::with_capacity(steps) };
        for (t, c) in next.chunks(2 * (nz + nu) * nz).enumerate() {
            let d =
                |k: usize, i: usize| (f64::from(c[2 * k * nz + i]) - f64::from(c[(2 * k + 1) * nz + i])) / (2.0 * H);
            let a = DMatrix::from_fn(nz, nz, |i, k| d(k, i));
            let b_zu = DMatrix::from_fn(nz, nu, |i, k| d(nz + k, i));
            let b = b_zu * &round_trip[t];
            let c = &roll.z[t + 1] - &a * &roll.z[t] - &b * &roll.v[t];
            let (j_now, j_next) = (&decoded[t].1, &decoded[t + 1].1);
            // p_{t+1} = p_t + a J_{t+1} (A z_t + B v_t + c) + b J_t z_t + a offset_{t+1} + b offset_t
            let mut aa = DMatrix::zeros(n, n);
            aa.view_mut((0, 0), (nz, nz)).copy_from(&a);
            aa.view_mut((nz, 0), (3, nz)).copy_from(&(j_next * &a * inc_next + j_now * inc_now));
            aa.view_mut((nz, nz), (3, 3)).fill_with_identity();
            let mut bb = DMatrix::zeros(n, nu);
            bb.view_mut((0, 0), (nz, nu)).copy_from(&b);
            bb.view_mut((nz, 0), (3, nu)).copy_from(&(j_next * &b * inc_next));
            let mut cc = DVector::zeros(n);
            cc.rows_mut(0, nz).copy_from(&c);
            cc.rows_mut(nz, 3).copy_from(&((j_next * &c + offset(t + 1)) * inc_next + offset(t) * inc_now));
            dynamics.a.push(aa);
            dynamics.b.push(bb);
            dynamics.c.push(cc);
        }
        self.timings.linearise += t0.elapsed();
        dynamics
    }

    /// The start of the linearised problem of [`Self::linearise`]: `(z_0, p_0)`.
    fn augmented_start(&self) -> DVector<f64> {
        let p = self.layout().position(&self.x0);
        DVector::from_iterator(self.z0.len() + 3, self.z0.iter().copied().chain(p))
    }

    /// The steps whose nominal position must be in the goal box: `T`; for a model of position
    /// targets `T - 1` too. Its vehicle ends holding at the last target, which is offset from
    /// the nominal position at `T - 1` by at most the control bounds; and without that row the
    /// planner reached the goal by one last latent step that only the decoder makes (a plan of
    /// `models/sim-quad` jumped 0.96 m in its last 100 ms, which the plant could not follow). Not for rotor speeds: the Blackbird model never hovered, and its plans held in
    /// the goal for two steps asked the plant to brake harder than it could (goal reached by 0
    /// of 200 plant flights, against 200 of 200).
    fn goal_steps(&self) -> std::ops::RangeInclusive<usize> {
        match self.model.control_layout() {
            ControlLayout::RotorSpeeds => self.horizon..=self.horizon,
            ControlLayout::PositionTarget => self.horizon.saturating_sub(1).max(1)..=self.horizon,
        }
    }

    /// The position rows of the problem: the goal's position box at `T`, the position part
    /// of the state bounds at every step, and the safety constraints. `tightened` gives the
    /// QP's rows: the goal's moved in by [`GOAL_MARGIN`] and the safety constraints out by
    /// [`SAFETY_MARGIN`] (a converged plan may miss its rows by a little, and should still
    /// meet the real ones), and those of the stopping tail at `T`, moved by the last tail's
    /// displacement (see the module docs). Untightened, they are the rows a candidate is
    /// judged by, the tail's steps included.
    fn position_rows(&self, safety: &[SafetyConstraint], tightened: bool) -> Vec<PositionRow> {
        let mut rows = Vec::new();
        let axis = |k: usize, sign: f64| -> [f64; 3] {
            let mut n = [0.0; 3];
            n[k] = sign;
            n
        };
        let (g, b) = (&self.goal, &self.state_bounds);
        for step in self.goal_steps() {
            for k in 0..3 {
                let margin = if tightened { GOAL_MARGIN.min(0.25 * (g.max[k] - g.min[k])) } else { 0.0 };
                rows.push(PositionRow { step, n: axis(k, 1.0), offset: g.min[k] + margin, kind: RowKind::Goal });
                rows.push(PositionRow { step, n: axis(k, -1.0), offset: -(g.max[k] - margin), kind: RowKind::Goal });
            }
        }
        let last = if tightened { self.horizon } else { self.horizon + self.stopping_tail };
        for step in 1..=last {
            for k in 0..3 {
                rows.push(PositionRow { step, n: axis(k, 1.0), offset: b.min[k], kind: RowKind::StateBound });
                rows.push(PositionRow { step, n: axis(k, -1.0), offset: -b.max[k], kind: RowKind::StateBound });
            }
        }
        for (i, c) in safety.iter().enumerate() {
            let n = [c.normal[0], c.normal[1], c.normal[2]];
            let (step, offset) = match c.step.checked_sub(self.horizon) {
                Some(j) if tightened && j > 0 => {
                    let shift = self.tail_shift.get(j).copied().unwrap_or([0.0; 3]);
                    (self.horizon, c.offset() + SAFETY_MARGIN - (0..3).map(|k| n[k] * shift[k]).sum::<f64>())
                }
                _ => (c.step, c.offset() + if tightened { SAFETY_MARGIN } else { 0.0 }),
            };
            rows.push(PositionRow { step, n, offset, kind: RowKind::Safety(i) });
        }
        rows
    }

    /// The latent rows of the paper's encoding: the latent boxes of the goal (at `T`), of
    /// the state bounds (every step), and of the safety constraints (encoded as they come).
    fn latent_box_rows(&mut self, safety: &[SafetyConstraint]) -> Result<Vec<StepConstraint>, GenerateError> {
        while self.safety_boxes.len() < safety.len() {
            let b = self.safety_box(&safety[self.safety_boxes.len()])?;
            self.safety_boxes.push(b);
        }
        let mut rows = self.goal_box.rows(self.horizon, RowKind::Goal);
        for step in 1..=self.horizon {
            rows.extend(self.state_box.rows(step, RowKind::StateBound));
        }
        for (i, (c, b)) in safety.iter().zip(&self.safety_boxes).enumerate() {
            rows.extend(b.rows(c.step.min(self.horizon), RowKind::Safety(i)));
        }
        Ok(rows)
    }

    /// The penalised objective of `roll`: its cost plus `rho` times the violation of every
    /// row by the learned model's rollout (metres for position rows, latent units for
    /// latent ones).
    fn merit(&self, roll: &Rollout, position_rows: &[PositionRow], latent_rows: &[StepConstraint]) -> f64 {
        let positions = roll.positions(self.layout());
        let violation: f64 = position_rows.iter().map(|r| r.violation(&positions)).sum::<f64>()
            + latent_rows.iter().map(|r| (r.a.dot(&roll.z[r.step]) - r.b).max(0.0)).sum::<f64>();
        control_cost(&roll.v, &DVector::from_element(self.zu_trim.len(), self.weight)) + VIOLATION_WEIGHT * violation
    }

    /// The position rows that can matter at `roll`, as rows of the linearised problem's
    /// state (see [`PositionRow::row`]): the goal and safety rows, and the state bounds within
    /// [`LAZY_MARGIN`] of being active.
    fn active_rows(&self, roll: &Rollout, rows: &[PositionRow]) -> Vec<StepConstraint> {
        let positions = roll.positions(self.layout());
        let nz = self.z0.len();
        rows.iter()
            .filter(|r| {
                !matches!(r.kind, RowKind::StateBound)
                    || r.violation(&positions) > 0.0
                    || r.slack(&positions) < LAZY_MARGIN
            })
            .map(|r| r.row(nz))
            .collect()
    }

    /// The first constraint the learned model's rollout violates, in words, by its
    /// `positions` (`0 ..= T + K`, the stopping tail's included).
    fn explain(&self, positions: &[[f64; 3]], rows: &[PositionRow], safety: &[SafetyConstraint]) -> Option<String> {
        let goal = &self.goal;
        let end = positions[self.horizon];
        if (0..3).any(|k| end[k] < goal.min[k] || end[k] > goal.max[k]) {
            return Some(format!(
                "the goal region cannot be reached within the horizon and the rotor limits: the learned model's rollout of the best plan ends at [{:.2}, {:.2}, {:.2}]",
                end[0], end[1], end[2]
            ));
        }
        let (r, v) = rows
            .iter()
            .filter(|r| !matches!(r.kind, RowKind::Goal))
            .map(|r| (r, r.violation(positions)))
            .filter(|(_, v)| *v > FEASIBILITY_TOLERANCE)
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        Some(match &r.kind {
            RowKind::Safety(i) => format!(
                "safety constraint {i} (obstacle {}, step {}; {}) cannot be met together with the goal and the bounds: missed by {v:.3} m",
                safety[*i].obstacle,
                safety[*i].step,
                safety[*i].clearance_note()
            ),
            _ if r.step > self.horizon => format!(
                "the stopping tail (held at the plan's last target) leaves the position bounds of bounds.state at step {}: by {v:.3} m",
                r.step
            ),
            _ => format!("the position bounds of bounds.state cannot be kept at step {}: left by {v:.3} m", r.step),
        })
    }

    /// Checks the goal's distance against the fastest speed in the training data.
    fn reachable(&self) -> Result<(), GenerateError> {
        let Some(v) = self.layout().velocity_channels() else { return Ok(()) };
        let vmax = v
            .iter()
            .map(|&k| self.spec.region.state_min[k].abs().max(self.spec.region.state_max[k].abs()).powi(2))
            .sum::<f64>()
            .sqrt();
        let p = self.layout().position(&self.x0);
        let gap =
            (0..3).map(|k| (self.goal.min[k] - p[k]).max(p[k] - self.goal.max[k]).max(0.0).powi(2)).sum::<f64>().sqrt();
        let time = self.horizon as f64 * self.spec.region.dt_s;
        if gap > vmax * time {
            return Err(GenerateError::Infeasible(format!(
                "the goal region is {gap:.2} m from the start, but at the fastest speed in the training data ({vmax:.2} m/s) the vehicle covers at most {:.2} m in the horizon of {time:.1} s",
                vmax * time
            )));
        }
        Ok(())
    }

    /// The first restricted channel of the state bounds the decoded nominal path leaves,
    /// positions aside: they are rows of the problem, judged with [`FEASIBILITY_TOLERANCE`]
    /// by [`Self::explain`].
    fn leaves_state_bounds(&self, states: &[Vec<f64>]) -> Option<String> {
        let b = &self.state_bounds;
        let names = self.layout().channel_names();
        for (t, x) in states.iter().enumerate().skip(1) {
            if let Some(k) = (3..x.len()).find(|&k| {
                !self.spec.region.unrestricted(k, b.min[k], b.max[k]) && (x[k] < b.min[k] || x[k] > b.max[k])
            }) {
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
        let position_rows = match self.constraint_encoding {
            ConstraintEncoding::DecoderJacobian => self.position_rows(safety, true),
            // The paper's encoding states every constraint as a latent box; the position
            // rows are only checked on the final rollout.
            ConstraintEncoding::BoundingBox => Vec::new(),
        };
        let latent_rows = match self.constraint_encoding {
            ConstraintEncoding::DecoderJacobian => Vec::new(),
            ConstraintEncoding::BoundingBox => self.latent_box_rows(safety)?,
        };
        self.timings.encode += t.elapsed();

        let mut qp_solves = 0;
        let v0 = match self.guess.take() {
            Some(v) => v,
            None => {
                let (v, solves) = self.paper_plan()?;
                qp_solves += solves;
                v
            }
        };
        let mut roll = self.rollout(v0);
        let mut region = TrustRegion::new(&self.control_box.hi - &self.control_box.lo, TRUST_FRACTION, SCP_TOLERANCE);
        for _ in 0..SCP_ITERATIONS {
            let merit = self.merit(&roll, &position_rows, &latent_rows);
            let dynamics = self.linearise(&roll);
            let mut rows: Vec<StepConstraint> = latent_rows.iter().map(|r| r.with_zeros(3)).collect();
            rows.extend(self.active_rows(&roll, &position_rows));
            let t = Instant::now();
            let solution = self
                .qp(self.augmented_start(), dynamics, rows, Some((roll.v.clone(), region.radius.clone())))
                .solve()
                .map_err(|e| GenerateError::Solver(e.to_string()))?;
            self.timings.qp += t.elapsed();
            qp_solves += 1;
            let predicted = merit - solution.objective(VIOLATION_WEIGHT);
            let moved = largest_move(&solution.controls, &roll.v);
            // A rejected step is retried at half and a quarter of its length on the
            // rollout alone before the QP is solved again: the open-loop dynamics compound
            // over the horizon, so steps are often rejected, and a rollout costs a tenth of a
            // QP. The linear model is affine along the segment, so its prediction at
            // `alpha` is the blend of the two plans, and by convexity the QP's objective
            // falls by at least `alpha * predicted` there.
            let mut alpha = 1.0;
            let mut next = self.rollout(solution.controls.clone());
            let finished = loop {
                let actual = merit - self.merit(&next, &position_rows, &latent_rows);
                match region.judge(merit, alpha * predicted, actual, &(&moved * alpha)) {
                    Verdict::Accept { done } => {
                        let nz = self.z0.len();
                        let planned: Vec<DVector<f64>> =
                            roll.z.iter().zip(&solution.states).map(|(a, b)| a + (b.rows(0, nz) - a) * alpha).collect();
                        self.last = Some(self.latent_plan(&planned, &next));
                        roll = next;
                        break done;
                    }
                    Verdict::Reject { done: true } => break true,
                    Verdict::Reject { done: false } if alpha > 0.25 => {
                        alpha *= 0.5;
                        next = self
                            .rollout(roll.v.iter().zip(&solution.controls).map(|(a, b)| a + (b - a) * alpha).collect());
                    }
                    Verdict::Reject { done: false } => break false,
                }
            };
            if finished {
                break;
            }
        }
        self.guess = Some(roll.v.clone());
        let (tail, tail_states) = self.with_stopping_tail(&roll);
        let positions: Vec<[f64; 3]> = tail_states.iter().map(|x| self.layout().position(x)).collect();
        let end = positions[self.horizon];
        self.tail_shift = positions[self.horizon..].iter().map(|p| std::array::from_fn(|k| p[k] - end[k])).collect();

        // Judge the plan, tail and all, on the learned model's rollout against the physical
        // constraints, whichever encoding planned it.
        let all_rows = self.position_rows(safety, false);
        if let Some(why) = self.explain(&positions, &all_rows, safety) {
            return Err(GenerateError::Infeasible(why));
        }
        if let Some(why) = self.leaves_state_bounds(&tail_states) {
            return Err(GenerateError::Infeasible(why));
        }
        let cost = control_cost(&roll.v, &DVector::from_element(self.zu_trim.len(), self.weight));
        let states: Vec<DVector<f64>> = tail_states.iter().map(|x| dvec(x)).collect();
        let positions = positions.iter().map(|p| dvec(p)).collect();
        let planned_states = self.last.as_ref().map(|p| p.decoded_states.iter().map(|x| dvec(x)).collect());
        let controls = roll.controls.into_iter().chain(tail).collect();
        Ok(Candidate { controls, states, positions, planned_states, cost, qp_solves })
    }

    fn restart_from(&mut self, controls: &[DVector<f64>]) {
        let us: Vec<&[f64]> = controls.iter().map(|u| u.as_slice()).collect();
        self.guess = Some(self.model.encode_controls(&us).iter().map(|z| dvec(z) - &self.zu_trim).collect());
    }
}

impl LatentPlanner<'_> {
    /// A generator that carries on from this one's state with its own timings, from zero.
    pub fn fork(&self) -> Self {
        LatentPlanner { timings: LatentTimings::default(), ..self.clone() }
    }

    /// The stopping tail after `roll` (see the module docs): its [`Self::stopping_tail`]
    /// controls, and the decoded states `0 ..= T + K` of the plan followed by it. Rolled one
    /// step at a time, since each control is the held target's offset from the state its
    /// step starts at.
    fn with_stopping_tail(&mut self, roll: &Rollout) -> (Vec<DVector<f64>>, Vec<Vec<f64>>) {
        if self.stopping_tail == 0 {
            return (Vec::new(), roll.states.clone());
        }
        let t = Instant::now();
        let layout = self.layout();
        let v = layout.velocity_channels().expect("a model of position targets has the full state");
        let last = roll.controls.len() - 1;
        let p = layout.position(&roll.states[last]);
        let hold: [f64; 3] = std::array::from_fn(|k| p[k] + roll.controls[last][k]);
        let mut z: Vec<Vec<f64>> = roll.z.iter().map(|z| z.iter().copied().collect()).collect();
        // Each step decodes its new latent state only; the positions are integrated again
        // from the decoded states (arithmetic), as `LearnedModel::decode_trajectory` does.
        let kinematics = self.model.kinematics();
        let mut decoded = self.model.decode_states(&z);
        let mut states = roll.states.clone();
        let mut controls = Vec::with_capacity(self.stopping_tail);
        for _ in 0..self.stopping_tail {
            let x = states.last().expect("a rollout has its start");
            let p = layout.position(x);
            // dx dy dz to the held target, dvx dvy dvz to rest, the heading as it is
            let mut u = vec![0.0; ControlLayout::PositionTarget.dim()];
            for k in 0..3 {
                u[k] = hold[k] - p[k];
                u[3 + k] = -x[v[k]];
            }
            let u = self.clamped(&[u]).remove(0);
            let zu = self.model.encode_controls(&[u.as_slice()]);
            let next = self.model.latent_steps(&z[z.len() - 1..], &zu).remove(0);
            decoded.extend(self.model.decode_states(std::slice::from_ref(&next)));
            z.push(next);
            states = kinematics.trajectory(&self.x0, &decoded);
            controls.push(u);
        }
        self.timings.rollout += t.elapsed();
        (controls, states)
    }

    /// Decoded controls clamped onto the mission's control bounds.
    fn clamped(&self, decoded: &[Vec<f64>]) -> Vec<DVector<f64>> {
        let b = &self.control_bounds;
        let clamp = |u: &Vec<f64>| u.iter().enumerate().map(|(k, v)| v.clamp(b.min[k], b.max[k])).collect::<Vec<_>>();
        decoded.iter().map(|u| DVector::from_vec(clamp(u))).collect()
    }

    /// The paper's plan: the latent QP with the constant linear map and the latent boxes of
    /// the goal and the state bounds. It is the first guess of sequential convexification;
    /// how far the learned model's rollout of its rotor speeds lands from it is kept as
    /// [`LatentPlanner::constant_map_gap`]. Returns its latent controls and the QP solves
    /// it took.
    fn paper_plan(&mut self) -> Result<(Vec<DVector<f64>>, usize), GenerateError> {
        let mut rows = self.goal_box.rows(self.horizon, RowKind::Goal);
        for step in 1..=self.horizon {
            rows.extend(self.state_box.rows(step, RowKind::StateBound));
        }
        let t = Instant::now();
        // the latent box of the state bounds is seldom met: its rows (two a latent coordinate
        // a step) are added where a solution leaves it; with all of them this solve took
        // 33-50 ms, most of a plan's QP time

        let (solution, solves) = self
            .qp(self.z0.clone(), self.dynamics.clone(), rows, None)
            .solve_lazily(|r| r.kind == RowKind::Goal)
            .map_err(|e| GenerateError::Solver(e.to_string()))?;
        self.timings.qp += t.elapsed();
        let roll = self.rollout(solution.controls.clone());
        let plan = self.latent_plan(&solution.states, &roll);
        self.constant_map_gap = Some(position_gap(self.layout(), &plan.decoded_states, &roll.states));
        self.last = Some(plan);
        Ok((solution.controls, solves))
    }

    /// The latent plan `states` (`z_0 ..= z_T`), decoded, with `roll`, the rollout of its
    /// controls.
    fn latent_plan(&mut self, states: &[DVector<f64>], roll: &Rollout) -> LatentPlan {
        let t = Instant::now();
        let zs: Vec<Vec<f64>> = states.iter().map(|z| z.iter().copied().collect()).collect();
        let decoded_states = self.model.decode_trajectory(&self.x0, &zs);
        self.timings.rollout += t.elapsed();
        LatentPlan {
            states: states.to_vec(),
            controls: roll.v.iter().map(|v| v + &self.zu_trim).collect(),
            decoded_controls: roll.decoded.clone(),
            decoded_states,
        }
    }
}

/// Per step, the distance between the positions of two state sequences [m].
pub fn position_gap(layout: StateLayout, a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<f64> {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let (p, q) = (layout.position(x), layout.position(y));
            (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt()
        })
        .collect()
}

/// The learned model's mean rollout of a candidate's latent controls.
#[derive(Debug, Clone)]
struct Rollout {
    /// The QP's variables: latent controls relative to the trim's.
    v: Vec<DVector<f64>>,
    /// Controls decoded from `v`, before clamping (physical units).
    decoded: Vec<Vec<f64>>,
    /// The same, clamped onto the control bounds: the candidate's controls.
    controls: Vec<DVector<f64>>,
    /// The latent controls the model steps with: the means of `controls` encoded.
    zu: Vec<DVector<f64>>,
    /// Latent states `z_0 ..= z_T`.
    z: Vec<DVector<f64>>,
    /// Decoded states `0..=T` (the start itself first).
    states: Vec<Vec<f64>>,
}

impl Rollout {
    fn positions(&self, layout: StateLayout) -> Vec<[f64; 3]> {
        self.states.iter().map(|x| layout.position(x)).collect()
    }
}

/// A constraint on the predicted position at one step, `n^T p_step >= offset`.
#[derive(Debug, Clone)]
struct PositionRow {
    step: usize,
    n: [f64; 3],
    offset: f64,
    kind: RowKind,
}

impl PositionRow {
    fn slack(&self, positions: &[[f64; 3]]) -> f64 {
        (0..3).map(|k| self.n[k] * positions[self.step][k]).sum::<f64>() - self.offset
    }

    fn violation(&self, positions: &[[f64; 3]]) -> f64 {
        (-self.slack(positions)).max(0.0)
    }

    /// The row on the linearised problem's state `(z, p)` (`nz` latent coordinates, then
    /// the position; see [`LatentPlanner::linearise`]): `-n^T p <= -offset`.
    fn row(&self, nz: usize) -> StepConstraint {
        let a = DVector::from_iterator(nz + 3, std::iter::repeat_n(0.0, nz).chain(self.n.iter().map(|v| -v)));
        StepConstraint { step: self.step, a, b: -self.offset, kind: self.kind.clone() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A safety constraint the validator places in the stopping tail enters the QP at the
    /// horizon, moved by the tail's displacement, and the next candidate's tail meets it: here
    /// a half-space 10 cm north of the free plan's position five steps into its tail.
    #[test]
    fn a_safety_constraint_in_the_stopping_tail_is_met_by_the_next_candidates_tail() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        if !root.join("models/sim-quad").is_dir() {
            return blackbird::fixtures::missing("the committed model models/sim-quad", "restore it from git");
        }
        let m = laplass_problem::mission::load(&root.join("missions/hover.yaml")).unwrap();
        let planner = crate::plan::MissionPlanner::new(&m).unwrap();
        let mut g = planner.latent_generator().unwrap();
        let free = g.generate(&[]).unwrap();
        let (t, k) = (m.horizon, m.planner.stopping_tail);
        assert_eq!((free.controls.len(), free.positions.len()), (t + k, t + k + 1));
        let step = t + 5;
        let normal = DVector::from_vec(vec![1.0, 0.0, 0.0]);
        let point = &free.positions[step] + &normal * 0.1;
        let c = SafetyConstraint {
            step,
            obstacle: 0,
            normal: normal.clone(),
            boundary_point: point.clone(),
            point,
            beta: 0.0,
            construction: crate::validator::Construction::MostLikelyCollision,
        };
        let rows = g.position_rows(std::slice::from_ref(&c), true);
        let row = rows.iter().find(|r| r.kind == RowKind::Safety(0)).unwrap();
        assert_eq!(row.step, t, "the tail's row is at the horizon");
        let next = g.generate(std::slice::from_ref(&c)).unwrap();
        let p = &next.positions[step];
        assert!(normal.dot(p) >= c.offset() - FEASIBILITY_TOLERANCE, "{p:?} misses {}", c.offset());
        assert!(p[0] - free.positions[step][0] > 0.08, "moved {:.3} m north", p[0] - free.positions[step][0]);
    }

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
