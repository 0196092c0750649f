//! Ground truth that is not the planner's model, two ways: [`fly_closed_loop`] flies a
//! plan's positions the way the ground station does (the plant's own controller tracking
//! the streamed reference: the check of what the vehicle will do), and [`fly_open_loop`]
//! flies its rotor speeds without feedback (the check of what the model says they do).
//!
//! Open loop: a plan's rotor speeds flown open loop in the
//! rigid-body quadrotor simulation of `sitl-replay` (Blackbird's physical parameters, RK4 at
//! 1 ms, first-order rotors), many times with process noise, and the collision rate counted
//! the way the planner's risk is: a run collides when its position is inside an obstacle at
//! some model step `1..=T`.
//!
//! Open loop means what the planner hands over: rotor speeds held over each model step, no
//! feedback. A quadrotor is open-loop unstable in attitude, so small model errors grow; the
//! report shows how far the physics and the learned model part, step by step, rather than
//! hiding it.

use crate::flow_tube::FlowTube;
use crate::learn::evaluation::CHI2_3_090;
use crate::model::sample_seed;
use blackbird::quadrotor::controller::{PositionTarget, Setpoint};
use blackbird::quadrotor::{ProcessNoise, QuadState, SimConfig, Simulation};
use blackbird::RotorSpeeds;
use laplass_problem::layout::StateLayout;
use laplass_problem::obstacle::Ellipsoid;
use nalgebra::{DVector, Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::Serialize;

/// Salt of the physics runs' seeds, apart from the validator's and the Monte Carlo check's.
const PHYSICS_SEED_SALT: u64 = 0x0070_6879_7369_6373;
/// Salt of the closed-loop plant check's seeds.
const PLANT_SEED_SALT: u64 = 0x0070_6c61_6e74;

/// What the open-loop flights showed.
#[derive(Debug, Clone, Serialize)]
pub struct PhysicsCheck {
    pub runs: usize,
    /// The process noise: force [N], torque [N m], rotor command [rpm] standard deviations.
    pub noise: NoiseLevels,
    /// Share of runs inside some obstacle at some model step.
    pub collision_rate: f64,
    pub collision_std_error: f64,
    /// Share of runs whose position at the last step is inside the goal box.
    pub goal_rate: f64,
    /// Mean position of the runs at each model step `0..=T` [m, NED].
    pub mean_positions: Vec<[f64; 3]>,
    /// Per step, the distance of the runs' mean position from the reference path given to
    /// [`fly_open_loop`] (the learned model's mean rollout) [m].
    pub gap_to_reference: Vec<f64>,
    /// Per step, the runs' mean tilt (angle of the body z axis from the vertical) [deg].
    pub mean_tilt_deg: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct NoiseLevels {
    pub force_std_n: f64,
    pub torque_std_nm: f64,
    pub rotor_rpm_std: f64,
}

/// The simulator's state for a state vector of `layout` (a 6-D pose starts at rest); rotors
/// already at `rpm`, the first command, so the run does not begin with a spin-up the plan
/// never asked for.
fn quad_state(layout: StateLayout, x: &[f64], rpm: RotorSpeeds) -> QuadState {
    let p = layout.position(x);
    let q = layout.attitude(x);
    let velocity = layout.velocity_channels().map_or(Vector3::zeros(), |v| Vector3::new(x[v[0]], x[v[1]], x[v[2]]));
    let body_rates = match layout {
        StateLayout::Full => Vector3::new(x[10], x[11], x[12]),
        StateLayout::Pose6 => Vector3::zeros(),
    };
    QuadState {
        position: Vector3::new(p[0], p[1], p[2]),
        velocity,
        attitude: blackbird::frames::unit_quaternion(q),
        body_rates,
        rotor_rpm: rpm.vector(),
    }
}

impl NoiseLevels {
    fn of(noise: &ProcessNoise) -> Self {
        NoiseLevels {
            force_std_n: noise.force_std.x,
            torque_std_nm: noise.torque_std.x,
            rotor_rpm_std: noise.rotor_rpm_std,
        }
    }
}

/// One run's simulation: from a start drawn uniformly from `start ± halfwidth`, rotors at
/// `rpm` (at the plant's hover speed when `None`), with `noise` seeded by `run_seed` (which
/// also draws the start).
fn noisy_run(
    layout: StateLayout,
    start: &[f64],
    halfwidth: &[f64],
    rpm: Option<RotorSpeeds>,
    noise: &ProcessNoise,
    run_seed: u64,
) -> Simulation {
    let mut rng = Pcg64Mcg::seed_from_u64(run_seed);
    let x0: Vec<f64> =
        start.iter().zip(halfwidth).map(|(&m, &h)| if h > 0.0 { m + rng.random_range(-h..=h) } else { m }).collect();
    let cfg = SimConfig { noise: noise.clone(), ground_z: None, seed: run_seed, ..SimConfig::default() };
    let rpm = rpm.unwrap_or_else(|| RotorSpeeds([cfg.params.hover_rpm(); 4]));
    Simulation::new(cfg, quad_state(layout, &x0, rpm))
}

/// Flies `rotor_speeds` (one row per model step of `dt` seconds) open loop `runs` times, each
/// from a start drawn uniformly from `start ± halfwidth` with its own noise seed derived from
/// `seed`, and compares the runs with `reference` (positions `0..=T`).
#[allow(clippy::too_many_arguments)]
pub fn fly_open_loop(
    layout: StateLayout,
    start: &[f64],
    halfwidth: &[f64],
    rotor_speeds: &[DVector<f64>],
    dt: f64,
    obstacles: &[Ellipsoid],
    goal: &laplass_problem::mission::AxisBox,
    reference: &[[f64; 3]],
    runs: usize,
    seed: u64,
) -> PhysicsCheck {
    let noise = ProcessNoise::moderate();
    let steps = rotor_speeds.len();
    let rotor_speeds = RotorSpeeds::sequence(rotor_speeds);
    let first = rotor_speeds.first().copied();
    let flights: Vec<(Vec<[f64; 3]>, Vec<f64>)> = (0..runs)
        .into_par_iter()
        .map(|i| {
            let mut sim = noisy_run(
                layout,
                start,
                halfwidth,
                first,
                &noise,
                sample_seed(sample_seed(seed, PHYSICS_SEED_SALT), i as u64),
            );
            let record = |s: &Simulation| {
                let st = s.state();
                let up = st.attitude * Vector3::z();
                ([st.position.x, st.position.y, st.position.z], up.z.clamp(-1.0, 1.0).acos().to_degrees())
            };
            let mut positions = Vec::with_capacity(steps + 1);
            let mut tilts = Vec::with_capacity(steps + 1);
            let (p, tilt) = record(&sim);
            positions.push(p);
            tilts.push(tilt);
            for u in &rotor_speeds {
                sim.set_setpoint(Setpoint::RotorSpeeds(u.vector()));
                sim.step(dt);
                let (p, tilt) = record(&sim);
                positions.push(p);
                tilts.push(tilt);
            }
            (positions, tilts)
        })
        .collect();
    let n = runs.max(1) as f64;
    let hits =
        flights.iter().filter(|(p, _)| p.iter().skip(1).any(|q| obstacles.iter().any(|o| o.contains_point(q)))).count();
    let in_goal = flights
        .iter()
        .filter(|(p, _)| {
            let last = p.last().expect("a start");
            (0..3).all(|k| goal.min[k] <= last[k] && last[k] <= goal.max[k])
        })
        .count();
    let mean_positions: Vec<[f64; 3]> =
        (0..=steps).map(|t| [0, 1, 2].map(|k| flights.iter().map(|(p, _)| p[t][k]).sum::<f64>() / n)).collect();
    let mean_tilt_deg = (0..=steps).map(|t| flights.iter().map(|(_, a)| a[t]).sum::<f64>() / n).collect();
    let gap_to_reference = mean_positions
        .iter()
        .zip(reference)
        .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt())
        .collect();
    let rate = hits as f64 / n;
    PhysicsCheck {
        runs,
        noise: NoiseLevels::of(&noise),
        collision_rate: rate,
        collision_std_error: (rate * (1.0 - rate) / n).sqrt(),
        goal_rate: in_goal as f64 / n,
        mean_positions,
        gap_to_reference,
        mean_tilt_deg,
    }
}

/// How long the closed-loop check keeps flying after the plan's end, holding its last point
/// [s]: the stop at the goal is part of the flight (a vehicle that overshoots into an
/// obstacle there has collided).
pub const HOLD_AFTER_S: f64 = 1.0;
/// The setpoint period of the closed-loop check [s]: the ground station's stream (50 Hz).
pub const SETPOINT_PERIOD_S: f64 = 0.02;

/// What flying a plan's positions in closed loop showed: the plant's own position
/// controller tracking the reference the ground station streams, with process noise.
#[derive(Debug, Clone, Serialize)]
pub struct PlantCheck {
    pub runs: usize,
    pub noise: NoiseLevels,
    /// Share of runs inside some obstacle at some setpoint tick of the plan or of the
    /// [`HOLD_AFTER_S`] after it.
    pub collision_rate: f64,
    pub collision_std_error: f64,
    /// Share of runs inside the goal box at the plan's end or during the [`HOLD_AFTER_S`]
    /// after it, on the plan's last point (the ground station counts a flight that settles
    /// into the box after the plan's end as reached too).
    pub goal_rate: f64,
    /// The largest distance of a run from the reference during the plan [m]: median and
    /// largest over the runs.
    pub tracking_error_median_m: f64,
    pub tracking_error_max_m: f64,
    /// The model step [s].
    pub step_s: f64,
    /// Per model step `1..=T`, the share of runs inside the validator's 90 % flow-tube
    /// region (empty without a tube): the tube checked against the vehicle.
    pub inside_tube_by_step: Vec<f64>,
    /// Per model step `1..=T`, the runs' standard deviation in x, y and z [m], to set beside
    /// the flow tube's: where the share above is off, this says whether the tube is too
    /// narrow or too wide, and on which axis.
    pub spread_by_step: Vec<[f64; 3]>,
    /// Per model step `1..=T`, the runs' mean position [m]: set beside the tube's mean, the
    /// model's bias on this plan.
    pub mean_by_step: Vec<[f64; 3]>,
}

impl PlantCheck {
    /// The mean of [`PlantCheck::inside_tube_by_step`] over the steps of the first second.
    pub fn inside_tube_first_second(&self) -> Option<f64> {
        let steps = (1.0 / self.step_s).round().max(1.0) as usize;
        let s = &self.inside_tube_by_step[..steps.min(self.inside_tube_by_step.len())];
        (!s.is_empty()).then(|| s.iter().sum::<f64>() / s.len() as f64)
    }

    /// The median of [`PlantCheck::inside_tube_by_step`].
    pub fn inside_tube_median(&self) -> Option<f64> {
        let mut s = self.inside_tube_by_step.clone();
        s.sort_by(f64::total_cmp);
        s.get(s.len() / 2).copied()
    }
}

/// One run of [`fly_closed_loop`].
struct PlantRun {
    collided: bool,
    /// In the goal at the end.
    in_goal: bool,
    /// The largest tracking error [m].
    worst: f64,
    /// Inside the tube's 90 % region, by model step.
    inside: Vec<bool>,
    /// The positions at the model steps `1..=T`.
    at_steps: Vec<[f64; 3]>,
}

/// Flies `reference` (the plan's, as the ground station streams it) `runs` times in closed
/// loop: streamed every [`SETPOINT_PERIOD_S`] as position, velocity and acceleration
/// setpoints to the plant's controller, each run from a start drawn uniformly from
/// `start ± halfwidth` (rotors at `first_rpm`, or at hover) with its own process-noise seed
/// derived from `seed`. With the plan's flow `tube` (one Gaussian per model step of the
/// reference), counts the runs inside its 90 % region at each step.
#[allow(clippy::too_many_arguments)]
pub fn fly_closed_loop(
    layout: StateLayout,
    start: &[f64],
    halfwidth: &[f64],
    first_rpm: Option<RotorSpeeds>,
    reference: &crate::reference::Reference,
    tube: Option<&FlowTube>,
    obstacles: &[Ellipsoid],
    goal: &laplass_problem::mission::AxisBox,
    runs: usize,
    seed: u64,
) -> PlantCheck {
    let noise = ProcessNoise::moderate();
    let plan_ticks = (reference.duration_s() / SETPOINT_PERIOD_S).round() as usize;
    let ticks = plan_ticks + (HOLD_AFTER_S / SETPOINT_PERIOD_S).round() as usize;
    let ticks_per_step = (reference.dt() / SETPOINT_PERIOD_S).round().max(1.0) as usize;
    // The tube's 90 % regions by step, as inverse covariances about the means.
    let regions: Vec<(Vector3<f64>, Matrix3<f64>)> = tube.map_or_else(Vec::new, |t| {
        let m = |g: &crate::flow_tube::Gaussian| {
            let cov = Matrix3::from_fn(|i, j| g.cov[(i, j)]);
            (Vector3::new(g.mean[0], g.mean[1], g.mean[2]), cov.try_inverse().unwrap_or_else(Matrix3::zeros))
        };
        t.steps.iter().skip(1).map(m).collect()
    });
    let steps = plan_ticks / ticks_per_step;
    let flights: Vec<PlantRun> = (0..runs)
        .into_par_iter()
        .map(|i| {
            let mut sim = noisy_run(
                layout,
                start,
                halfwidth,
                first_rpm,
                &noise,
                sample_seed(sample_seed(seed, PLANT_SEED_SALT), i as u64),
            );
            let (mut collided, mut in_goal, mut worst) = (false, false, 0.0f64);
            let mut inside = Vec::with_capacity(regions.len());
            let mut at_steps = Vec::with_capacity(steps);
            for tick in 0..=ticks {
                let r = reference.at(tick as f64 * SETPOINT_PERIOD_S);
                let here = sim.state().position;
                if tick > 0 && tick % ticks_per_step == 0 {
                    if let Some((mean, inv)) = regions.get(tick / ticks_per_step - 1) {
                        let d = here - mean;
                        inside.push((d.transpose() * inv * d)[0] <= CHI2_3_090);
                    }
                    if at_steps.len() < steps {
                        at_steps.push([here.x, here.y, here.z]);
                    }
                }
                let p = [here.x, here.y, here.z];
                collided |= tick > 0 && obstacles.iter().any(|o| o.contains_point(&p));
                if tick <= plan_ticks {
                    worst = worst.max((0..3).map(|k| (p[k] - r.p[k]).powi(2)).sum::<f64>().sqrt());
                }
                if tick >= plan_ticks {
                    in_goal |= (0..3).all(|k| goal.min[k] <= p[k] && p[k] <= goal.max[k]);
                }
                sim.set_setpoint(Setpoint::Position(PositionTarget {
                    position: Some(Vector3::from(r.p)),
                    velocity: Some(Vector3::from(r.v)),
                    acceleration: Some(Vector3::from(r.a)),
                    ..PositionTarget::default()
                }));
                sim.step(SETPOINT_PERIOD_S);
            }
            PlantRun { collided, in_goal, worst, inside, at_steps }
        })
        .collect();
    // The plant's own flow tube over steps 1..=T: the runs' Gaussian at each model step,
    // fitted as the validator fits its samples'. Every run has a position at each step (the
    // loop runs past the plan's end).
    debug_assert!(flights.iter().all(|f| f.at_steps.len() == steps));
    let runs_at_steps = crate::model::Samples {
        count: flights.len(),
        steps,
        dim: 3,
        data: flights.iter().flat_map(|f| f.at_steps.iter().flatten().copied()).collect(),
    };
    let plant_tube = if flights.is_empty() { Vec::new() } else { FlowTube::fit(&runs_at_steps).steps };
    let (mean_by_step, spread_by_step) = plant_tube
        .iter()
        .map(|g| ([0, 1, 2].map(|i| g.mean[i]), [0, 1, 2].map(|i| g.cov[(i, i)].max(0.0).sqrt())))
        .unzip();
    let inside_tube_by_step = (0..regions.len())
        .map(|k| {
            flights.iter().filter(|f| f.inside.get(k).copied().unwrap_or(false)).count() as f64 / runs.max(1) as f64
        })
        .collect();
    let n = runs.max(1) as f64;
    let rate = flights.iter().filter(|f| f.collided).count() as f64 / n;
    let mut worst: Vec<f64> = flights.iter().map(|f| f.worst).collect();
    worst.sort_by(f64::total_cmp);
    PlantCheck {
        runs,
        noise: NoiseLevels::of(&noise),
        collision_rate: rate,
        collision_std_error: (rate * (1.0 - rate) / n).sqrt(),
        goal_rate: flights.iter().filter(|f| f.in_goal).count() as f64 / n,
        tracking_error_median_m: worst.get(worst.len() / 2).copied().unwrap_or(f64::NAN),
        tracking_error_max_m: worst.last().copied().unwrap_or(f64::NAN),
        step_s: reference.dt(),
        inside_tube_by_step,
        spread_by_step,
        mean_by_step,
    }
}
