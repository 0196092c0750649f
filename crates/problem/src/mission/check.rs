//! The semantic checks of a mission, each reporting the line of the value it rejects.

use super::limits;
use super::raw::*;
use super::*;
use crate::layout::ControlLayout;
use crate::settings::{PlannerSettings, RiskMethod, DEFAULT_STOPPING_TAIL};
use crate::trained::{TrainedRegion, TRAINED_MARGIN};
use blackbird::ROTOR_NAMES;
use nalgebra::{DMatrix, DVector, Rotation3, SymmetricEigen};
use serde_saphyr::{Location, Spanned};
use std::fmt;

/// The coordinates a vector is given in: their names, and what they are for messages.
struct Space {
    names: Vec<&'static str>,
    what: String,
}

/// The semantic checks, each reporting the line of the value it rejects.
pub(super) struct Checker<'a> {
    pub(super) origin: &'a str,
    /// What relative paths in the mission are resolved against: the file's directory.
    pub(super) base: &'a Path,
}

impl Checker<'_> {
    fn error(&self, at: &Location, field: &str, message: impl Into<String>) -> MissionError {
        MissionError::Invalid {
            origin: self.origin.to_string(),
            line: at.line(),
            field: field.to_string(),
            message: message.into(),
        }
    }

    pub(super) fn mission(&self, raw: RawMission) -> Result<Mission, MissionError> {
        let model = self.model(&raw.model)?;
        let kind = model.kind();
        let state = Space { names: model.state_names().to_vec(), what: format!("the {kind} state") };
        let control = Space { names: model.control_names().to_vec(), what: format!("the {kind} control") };
        let position = Space {
            names: model.position_indices().iter().map(|&i| model.state_names()[i]).collect(),
            what: format!("a {kind} position"),
        };

        let state_bounds = self.axis_box(&raw.bounds.state, "bounds.state", &state)?;
        let control_bounds = self.axis_box(&raw.bounds.control, "bounds.control", &control)?;

        let mean = self.vector(&raw.start.mean, "start.mean", &state)?;
        if !state_bounds.contains(&mean) {
            return Err(self.error(
                &raw.start.mean.referenced,
                "start.mean",
                format!("{mean:?} lies outside bounds.state; move the start inside the state bounds"),
            ));
        }
        let halfwidth = self.vector(&raw.start.uniform_halfwidth, "start.uniform_halfwidth", &state)?;
        if let Some(i) = halfwidth.iter().position(|&h| h < 0.0) {
            return Err(self.error(
                &raw.start.uniform_halfwidth.referenced,
                "start.uniform_halfwidth",
                format!("the {} half-width is {}; half-widths must be >= 0", state.names[i], halfwidth[i]),
            ));
        }

        let goal_box = self.axis_box(&raw.goal.bbox.value, "goal.box", &state)?;
        if let Some(i) = (0..goal_box.min.len())
            .find(|&i| goal_box.max[i] < state_bounds.min[i] || goal_box.min[i] > state_bounds.max[i])
        {
            return Err(self.error(
                &raw.goal.bbox.referenced,
                "goal.box",
                format!(
                    "lies entirely outside bounds.state: its {} range [{}, {}] misses the state \
                     range [{}, {}]; the goal must overlap the state bounds",
                    state.names[i], goal_box.min[i], goal_box.max[i], state_bounds.min[i], state_bounds.max[i]
                ),
            ));
        }

        if raw.obstacles.len() > limits::OBSTACLES {
            let at = &raw.obstacles[limits::OBSTACLES].referenced;
            return Err(self.error(
                at,
                "obstacles",
                format!("has {} obstacles; a mission may have at most {}", raw.obstacles.len(), limits::OBSTACLES),
            ));
        }
        let obstacles = raw
            .obstacles
            .iter()
            .enumerate()
            .map(|(k, o)| self.obstacle(k, o, &position))
            .collect::<Result<Vec<_>, _>>()?;
        let start_position =
            DVector::from_iterator(model.position_dim(), model.position_indices().iter().map(|&i| mean[i]));
        if let Some((k, o)) = obstacles.iter().enumerate().find(|(_, o)| o.ellipsoid.contains(&start_position)) {
            let which = match &o.name {
                Some(name) => format!("obstacle `{name}` (obstacles[{k}])"),
                None => format!("obstacles[{k}]"),
            };
            return Err(self.error(
                &raw.start.mean.referenced,
                "start.mean",
                format!("{mean:?} lies inside {which}; move the start or the obstacle"),
            ));
        }

        let horizon = self.checked(
            &raw.horizon,
            "horizon",
            |t| (1..=limits::HORIZON).contains(&t),
            &format!("must be at least 1 (it is the number of control steps) and at most {}", limits::HORIZON),
        )?;
        let risk_bound = self.checked(
            &raw.risk_bound,
            "risk_bound",
            |d| d > 0.0 && d < 1.0,
            "must lie strictly between 0 and 1 (it bounds the probability of a collision)",
        )?;

        let control_weights = match &raw.cost.control_weights {
            Some(w) => {
                let weights = self.vector(w, "cost.control_weights", &control)?;
                if let Some(i) = weights.iter().position(|&x| x < 0.0) {
                    return Err(self.error(
                        &w.referenced,
                        "cost.control_weights",
                        format!("the {} weight is {}; weights must be >= 0", control.names[i], weights[i]),
                    ));
                }
                weights
            }
            None => vec![1.0; model.control_dim()],
        };

        let mut planner = self.planner(&raw.planner)?;
        planner.stopping_tail = self.stopping_tail(&raw.planner, &model)?;
        let steps = horizon + planner.stopping_tail;
        if let Some(at) = raw.planner.samples.as_ref().map(|s| &s.referenced) {
            self.sample_steps(at, "planner.samples", planner.samples, steps, planner.stopping_tail)?;
        } else {
            self.sample_steps(&raw.horizon.referenced, "horizon", planner.samples, steps, planner.stopping_tail)?;
        }
        if let (Some(e), ModelSpec::Dubins { .. }) = (&raw.planner.constraint_encoding, &model) {
            return Err(self.error(
                &e.referenced,
                "planner.constraint_encoding",
                "applies to `kind: learned` models only (how safety constraints enter the latent space); a Dubins mission plans in real space",
            ));
        }
        let mission = Mission {
            name: self.name(&raw.name.referenced, "name", &raw.name.value)?,
            origin: self.origin.to_string(),
            start: Start { mean, uniform_halfwidth: halfwidth },
            goal: Goal { region: Polytope::from_box(&goal_box.min, &goal_box.max), aabb: goal_box },
            horizon,
            risk_bound,
            obstacles,
            state_bounds,
            control_bounds,
            control_weights,
            planner,
            model,
        };
        if let ModelSpec::Learned(spec) = &mission.model {
            self.learned_checks(&spec.region, &raw, &mission)?;
        }
        Ok(mission)
    }

    fn model(&self, raw: &RawModel) -> Result<ModelSpec, MissionError> {
        match raw {
            RawModel::Dubins(m) => Ok(ModelSpec::Dubins {
                dt: self.checked(&m.dt, "model.dt", |dt| in_range(dt) && dt > 0.0, "the time step must be > 0")?,
                noise_v: self.interval(&m.noise.v, "model.noise.v")?,
                noise_theta: self.interval(&m.noise.theta, "model.noise.theta")?,
            }),
            RawModel::Learned(m) => {
                let dir = self.base.join(&m.path.value);
                let region = TrainedRegion::read(&dir)
                    .map_err(|e| self.error(&m.path.referenced, "model.path", e.to_string()))?;
                Ok(ModelSpec::Learned(LearnedSpec { dir, region }))
            }
        }
    }

    /// What a learned model cannot take: a start outside the region it was trained on (with
    /// a margin of [`TRAINED_MARGIN`] of each channel's range) or not one it knows as a whole
    /// state (see [`crate::known`]), a spread on quaternion
    /// components, rotor speeds it has never seen, a box on quaternion components, a goal
    /// outside the trained positions.
    fn learned_checks(&self, spec: &TrainedRegion, raw: &RawMission, m: &Mission) -> Result<(), MissionError> {
        let names = spec.layout.channel_names();
        let quaternion = spec.layout.quaternion_channels();
        let margin = |k: usize| TRAINED_MARGIN * (spec.state_max[k] - spec.state_min[k]);
        let outside = |x: &[f64]| spec.outside_trained_region(x);
        let mut start = m.start.mean.clone();
        if let Some(q) = quaternion {
            let norm = q.iter().map(|&i| start[i] * start[i]).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return Err(self.error(
                    &raw.start.mean.referenced,
                    "start.mean",
                    format!(
                        "the attitude quaternion (qw, qx, qy, qz) has norm {norm:.4}; it must be a unit quaternion"
                    ),
                ));
            }
            start = spec.with_trained_quaternion_sign(&start);
            if let Some(&k) = q.iter().find(|&&k| m.start.uniform_halfwidth[k] != 0.0) {
                return Err(self.error(
                    &raw.start.uniform_halfwidth.referenced,
                    "start.uniform_halfwidth",
                    format!("the {} half-width is {}; a spread on quaternion components leaves the unit sphere, so quaternion half-widths must be 0", names[k], m.start.uniform_halfwidth[k]),
                ));
            }
        }
        if let Some(k) = outside(&start) {
            return Err(self.error(
                &raw.start.mean.referenced,
                "start.mean",
                format!(
                    "{} = {} lies outside the region the model was trained on ([{}, {}] plus a margin of {:.0} % of that range); the model cannot be trusted there: start inside the trained region or retrain on data that covers it",
                    names[k], start[k], short(spec.state_min[k]), short(spec.state_max[k]), 100.0 * TRAINED_MARGIN
                ),
            ));
        }
        spec.judge_known(&start).map_err(|e| self.error(&raw.start.mean.referenced, "start.mean", e.to_string()))?;
        let c = &m.control_bounds;
        let control_names = match spec.control {
            ControlLayout::RotorSpeeds => &ROTOR_NAMES[..],
            c => c.channel_names(),
        };
        for (k, name) in control_names.iter().enumerate().take(c.min.len()) {
            // A bound at the trained range's rounded edge is inside.
            let slack = 1e-3 * (spec.control_max[k] - spec.control_min[k]);
            if c.min[k] < spec.control_min[k] - slack || c.max[k] > spec.control_max[k] + slack {
                let (lo, hi) = (short(spec.control_min[k]), short(spec.control_max[k]));
                let why = match spec.control {
                    ControlLayout::RotorSpeeds => format!(
                        "{name} range [{}, {}] rpm goes outside the rotor speeds seen in training ([{lo}, {hi}] rpm); the model has never seen those rotor speeds: keep the bounds inside that range",
                        c.min[k], c.max[k]
                    ),
                    ControlLayout::PositionTarget => format!(
                        "{name} range [{}, {}] goes outside the position targets seen in training ([{lo}, {hi}]); the model has never seen the vehicle given those targets: keep the bounds inside that range",
                        c.min[k], c.max[k]
                    ),
                };
                return Err(self.error(&raw.bounds.control.min.referenced, "bounds.control", why));
            }
        }
        if let Some(q) = quaternion {
            for (field, b, at) in [
                ("goal.box", &m.goal.aabb, &raw.goal.bbox.referenced),
                ("bounds.state", &m.state_bounds, &raw.bounds.state.min.referenced),
            ] {
                if let Some(&k) = q.iter().find(|&&k| b.min[k] > -1.0 || b.max[k] < 1.0) {
                    return Err(self.error(
                        at,
                        field,
                        format!("restricts {} to [{}, {}]; a box on quaternion components is not a set of attitudes, so give [-1, 1] for qw, qx, qy and qz", names[k], b.min[k], b.max[k]),
                    ));
                }
            }
        }
        let g = &m.goal.aabb;
        if let Some(k) =
            (0..3).find(|&k| g.max[k] < spec.state_min[k] - margin(k) || g.min[k] > spec.state_max[k] + margin(k))
        {
            return Err(self.error(
                &raw.goal.bbox.referenced,
                "goal.box",
                format!(
                    "its {} range [{}, {}] lies outside the positions the model was trained on ([{}, {}] plus a {:.0} % margin); move the goal inside the trained region",
                    names[k], g.min[k], g.max[k], short(spec.state_min[k]), short(spec.state_max[k]), 100.0 * TRAINED_MARGIN
                ),
            ));
        }
        Ok(())
    }

    fn planner(&self, raw: &RawPlanner) -> Result<PlannerSettings, MissionError> {
        let defaults = PlannerSettings::default();
        Ok(PlannerSettings {
            samples: self.setting(
                &raw.samples,
                "planner.samples",
                defaults.samples,
                |n| (2..=limits::SAMPLES).contains(&n),
                &format!("must be at least 2 (a covariance needs two samples) and at most {}", limits::SAMPLES),
            )?,
            screening_samples: self.setting(
                &raw.screening_samples,
                "planner.screening_samples",
                defaults.screening_samples,
                |n| n == 0 || (2..=limits::SAMPLES).contains(&n),
                &format!("must be 0 (no screening) or between 2 and {}", limits::SAMPLES),
            )?,
            beta0: self.setting(
                &raw.beta0,
                "planner.beta0",
                defaults.beta0,
                |b| b > 0.0 && b <= limits::MAGNITUDE,
                &format!("must be > 0 and at most {}", limits::MAGNITUDE),
            )?,
            beta_growth: self.setting(
                &raw.beta_growth,
                "planner.beta_growth",
                defaults.beta_growth,
                |g| g > 1.0 && g <= limits::MAGNITUDE,
                &format!(
                    "must be > 1, or beta would never grow past an unsafe candidate, and at most {}",
                    limits::MAGNITUDE
                ),
            )?,
            max_iterations: self.setting(
                &raw.max_iterations,
                "planner.max_iterations",
                defaults.max_iterations,
                |n| (1..=limits::ITERATIONS).contains(&n),
                &format!("must be at least 1 and at most {}", limits::ITERATIONS),
            )?,
            refine: raw.refine.unwrap_or(defaults.refine),
            margin_fallback: raw.margin_fallback.unwrap_or(defaults.margin_fallback),
            refine_iterations: self.setting(
                &raw.refine_iterations,
                "planner.refine_iterations",
                defaults.refine_iterations,
                |n| (1..=limits::ITERATIONS).contains(&n),
                &format!(
                    "must be at least 1 (`refine: false` switches refinement off) and at most {}",
                    limits::ITERATIONS
                ),
            )?,
            refine_min_gain: self.setting(
                &raw.refine_min_gain,
                "planner.refine_min_gain",
                defaults.refine_min_gain,
                |g| (0.0..=limits::MAGNITUDE).contains(&g),
                &format!("must be at least 0 (a share of the cost) and at most {}", limits::MAGNITUDE),
            )?,
            seed: raw.seed.unwrap_or(defaults.seed),
            risk_method: match &raw.risk_method {
                None => defaults.risk_method,
                Some(m) => match m.value {
                    RiskMethod::MonteCarlo { samples, .. } if !(1..=limits::MC_SAMPLES).contains(&samples) => {
                        return Err(self.error(
                            &m.referenced,
                            "planner.risk_method.mc.samples",
                            format!("is {samples}; must be at least 1 and at most {}", limits::MC_SAMPLES),
                        ))
                    }
                    method => method,
                },
            },
            safety_direction: raw.safety_direction.unwrap_or(defaults.safety_direction),
            risk_estimate: raw.risk_estimate.unwrap_or(defaults.risk_estimate),
            mc_samples: self.setting(
                &raw.mc_samples,
                "planner.mc_samples",
                defaults.mc_samples,
                |n| (1..=limits::MC_SAMPLES).contains(&n),
                &format!("must be at least 1 and at most {}", limits::MC_SAMPLES),
            )?,
            constraint_encoding: raw.constraint_encoding.as_ref().map_or(defaults.constraint_encoding, |e| e.value),
            safety_constraints: raw.safety_constraints.unwrap_or(defaults.safety_constraints),
            safety_form: raw.safety_form.unwrap_or(defaults.safety_form),
            routes: self.setting(
                &raw.routes,
                "planner.routes",
                defaults.routes,
                |n| (1..=limits::ROUTES).contains(&n),
                &format!("must be at least 1 (1: the paper's single start) and at most {}", limits::ROUTES),
            )?,
            route_clearance: self.setting(
                &raw.route_clearance,
                "planner.route_clearance",
                defaults.route_clearance,
                |c| (0.0..=limits::MAGNITUDE).contains(&c),
                &format!("must be >= 0 and at most {}", limits::MAGNITUDE),
            )?,
            // The model decides it (see `Self::stopping_tail`).
            stopping_tail: defaults.stopping_tail,
        })
    }

    /// `planner.stopping_tail`: [`DEFAULT_STOPPING_TAIL`] for a learned model of position
    /// targets unless given, 0 for any other model, which cannot be told to hold.
    fn stopping_tail(&self, raw: &RawPlanner, model: &ModelSpec) -> Result<usize, MissionError> {
        if !model.holds() {
            return match &raw.stopping_tail {
                Some(t) if t.value > 0 => Err(self.error(
                    &t.referenced,
                    "planner.stopping_tail",
                    "applies to learned models of position targets only: the tail holds the vehicle at the plan's last target, and a model of rotor speeds or the Dubins car cannot be told to hold; leave it out (or 0)",
                )),
                _ => Ok(0),
            };
        }
        self.setting(
            &raw.stopping_tail,
            "planner.stopping_tail",
            DEFAULT_STOPPING_TAIL,
            |n| n <= limits::HORIZON,
            &format!("must be at most {} model steps (0: no tail)", limits::HORIZON),
        )
    }

    fn obstacle(&self, k: usize, raw: &Spanned<RawObstacle>, position: &Space) -> Result<Obstacle, MissionError> {
        let field = format!("obstacles[{k}]");
        let o = &raw.value;
        let center = DVector::from_vec(self.vector(&o.center, &format!("{field}.center"), position)?);
        let dim = center.len();
        let ellipsoid = match (&o.semi_axes, &o.matrix) {
            (Some(axes), None) => self.oriented_ellipsoid(o, &field, center, axes, position)?,
            (None, Some(matrix)) => {
                let orientation = o.angle_deg.as_ref().map(|a| (&a.referenced, "angle_deg"));
                let orientation = orientation.or(o.rotation_deg.as_ref().map(|r| (&r.referenced, "rotation_deg")));
                if let Some((at, key)) = orientation {
                    return Err(self.error(
                        at,
                        &format!("{field}.{key}"),
                        "does not apply to a `matrix` obstacle, whose matrix fixes its orientation",
                    ));
                }
                Ellipsoid::from_matrix(center, self.shape_matrix(matrix, &format!("{field}.matrix"), dim)?)
            }
            _ => {
                return Err(self.error(
                    &raw.referenced,
                    &field,
                    "give exactly one of `semi_axes` (with `angle_deg` in 2-D or `rotation_deg` \
                     in 3-D) or `matrix`",
                ));
            }
        };
        let name = o.name.as_ref().map(|n| self.name(&raw.referenced, &format!("{field}.name"), n)).transpose()?;
        Ok(Obstacle { name, ellipsoid })
    }

    /// An obstacle given by `semi_axes` and its optional orientation.
    fn oriented_ellipsoid(
        &self,
        o: &RawObstacle,
        field: &str,
        center: DVector<f64>,
        axes: &Spanned<Vec<f64>>,
        position: &Space,
    ) -> Result<Ellipsoid, MissionError> {
        let dim = center.len();
        let axes_field = format!("{field}.semi_axes");
        let lengths = self.vector(axes, &axes_field, position)?;
        if let Some(i) = lengths.iter().position(|&a| a <= 0.0) {
            return Err(self.error(
                &axes.referenced,
                &axes_field,
                format!("semi_axes[{i}] is {}; semi-axis lengths must be > 0", lengths[i]),
            ));
        }
        if let Some(angle) = o.angle_deg.as_ref().filter(|_| dim != 2) {
            return Err(self.error(
                &angle.referenced,
                &format!("{field}.angle_deg"),
                format!(
                    "orients 2-D obstacles only, and this one is {dim}-D; \
                     orient a 3-D obstacle with rotation_deg: [roll, pitch, yaw]"
                ),
            ));
        }
        if let Some(rotation) = o.rotation_deg.as_ref().filter(|_| dim != 3) {
            return Err(self.error(
                &rotation.referenced,
                &format!("{field}.rotation_deg"),
                format!(
                    "orients 3-D obstacles only, and this one is {dim}-D; \
                     orient a 2-D obstacle with angle_deg"
                ),
            ));
        }
        Ok(match (&o.angle_deg, &o.rotation_deg) {
            (Some(angle), _) => {
                let angle = self.checked(angle, &format!("{field}.angle_deg"), in_range, &magnitude_rule())?;
                Ellipsoid::planar([center[0], center[1]], [lengths[0], lengths[1]], angle.to_radians())
            }
            (None, Some(rotation)) => {
                let angles = Space { names: vec!["roll", "pitch", "yaw"], what: "a rotation".to_string() };
                let rpy = self.vector(rotation, &format!("{field}.rotation_deg"), &angles)?;
                let r = Rotation3::from_euler_angles(rpy[0].to_radians(), rpy[1].to_radians(), rpy[2].to_radians());
                let r = DMatrix::from_column_slice(3, 3, r.matrix().as_slice());
                Ellipsoid::from_semi_axes(center, &lengths, &r)
            }
            (None, None) => Ellipsoid::from_semi_axes(center, &lengths, &DMatrix::identity(dim, dim)),
        })
    }

    /// The paper's `Q`: `dim x dim`, symmetric and positive definite.
    fn shape_matrix(
        &self,
        raw: &Spanned<Vec<Vec<f64>>>,
        field: &str,
        dim: usize,
    ) -> Result<DMatrix<f64>, MissionError> {
        let at = &raw.referenced;
        let rows = &raw.value;
        if rows.len() != dim || rows.iter().any(|r| r.len() != dim) {
            return Err(self.error(
                at,
                field,
                format!(
                    "must be {dim}x{dim}, written as a list of {dim} rows of {dim} numbers \
                     (e.g. [[a, b], [b, c]] in 2-D)"
                ),
            ));
        }
        if rows.iter().flatten().any(|&x| !in_range(x)) {
            return Err(self.error(at, field, magnitude_rule()));
        }
        let q = DMatrix::from_fn(dim, dim, |i, j| rows[i][j]);
        let tolerance = 1e-9 * q.amax().max(1.0);
        for i in 0..dim {
            for j in i + 1..dim {
                if (q[(i, j)] - q[(j, i)]).abs() > tolerance {
                    return Err(self.error(
                        at,
                        field,
                        format!(
                            "not symmetric: row {i} column {j} is {} but row {j} column {i} \
                             is {}; Q must equal its transpose",
                            q[(i, j)],
                            q[(j, i)]
                        ),
                    ));
                }
            }
        }
        let q = (&q + q.transpose()) * 0.5;
        let mut eigenvalues: Vec<f64> = SymmetricEigen::new(q.clone()).eigenvalues.iter().copied().collect();
        eigenvalues.sort_by(f64::total_cmp);
        if eigenvalues[0] <= 0.0 {
            let listed: Vec<String> = eigenvalues.iter().map(|&l| short(l)).collect();
            return Err(self.error(
                at,
                field,
                format!(
                    "not positive definite (eigenvalues {}); all eigenvalues must be > 0 \
                     for (x - c)^T Q (x - c) <= 1 to be a bounded ellipsoid",
                    listed.join(", ")
                ),
            ));
        }
        Ok(q)
    }

    /// A box in `space` with `min <= max`.
    fn axis_box(&self, raw: &RawBox, field: &str, space: &Space) -> Result<AxisBox, MissionError> {
        let min = self.vector(&raw.min, &format!("{field}.min"), space)?;
        let max = self.vector(&raw.max, &format!("{field}.max"), space)?;
        if let Some(i) = (0..min.len()).find(|&i| min[i] > max[i]) {
            return Err(self.error(
                &raw.min.referenced,
                field,
                format!(
                    "min is above max in {} ({} > {}); every min must be <= its max",
                    space.names[i], min[i], max[i]
                ),
            ));
        }
        Ok(AxisBox { min, max })
    }

    /// A vector of one finite number per coordinate of `space`.
    fn vector(&self, raw: &Spanned<Vec<f64>>, field: &str, space: &Space) -> Result<Vec<f64>, MissionError> {
        let names = &space.names;
        if raw.value.len() != names.len() {
            return Err(self.error(
                &raw.referenced,
                field,
                format!(
                    "has {} entries but {} has {} ({}); give one number per coordinate",
                    raw.value.len(),
                    space.what,
                    names.len(),
                    names.join(", ")
                ),
            ));
        }
        if let Some(i) = raw.value.iter().position(|x| !in_range(*x)) {
            return Err(self.error(
                &raw.referenced,
                field,
                format!("the {} entry is {}; {}", names[i], number(raw.value[i]), magnitude_rule()),
            ));
        }
        Ok(raw.value.clone())
    }

    /// An interval `[low, high]` of finite numbers with `low <= high`.
    fn interval(&self, raw: &Spanned<(f64, f64)>, field: &str) -> Result<(f64, f64), MissionError> {
        let (low, high) = raw.value;
        if !(in_range(low) && in_range(high)) {
            return Err(self.error(
                &raw.referenced,
                field,
                format!("[{}, {}]: {}", number(low), number(high), magnitude_rule()),
            ));
        }
        if low > high {
            return Err(self.error(
                &raw.referenced,
                field,
                format!("[{low}, {high}] has negative width; give [low, high] with low <= high"),
            ));
        }
        Ok(raw.value)
    }

    /// An optional setting: `default` when absent, else as [`Self::checked`].
    fn setting<T: Copy + fmt::Display>(
        &self,
        raw: &Option<Spanned<T>>,
        field: &str,
        default: T,
        valid: impl Fn(T) -> bool,
        rule: &str,
    ) -> Result<T, MissionError> {
        raw.as_ref().map_or(Ok(default), |v| self.checked(v, field, valid, rule))
    }

    /// The `samples x (steps + 1)` positions a validation holds (`steps`: the horizon and the
    /// stopping tail, `tail` of them), within [`limits::SAMPLE_STEPS`]; reported at `field`,
    /// the key that set the larger of the two.
    fn sample_steps(
        &self,
        at: &Location,
        field: &str,
        samples: usize,
        steps: usize,
        tail: usize,
    ) -> Result<(), MissionError> {
        if samples.saturating_mul(steps + 1) <= limits::SAMPLE_STEPS {
            return Ok(());
        }
        let what = if tail > 0 { "horizon + planner.stopping_tail + 1" } else { "horizon + 1" };
        Err(self.error(
            at,
            field,
            format!(
                "planner.samples x ({what}) is {samples} x {} = {}; the validator holds that many sampled positions, at most {}: lower planner.samples or the horizon",
                steps + 1,
                samples as u128 * (steps as u128 + 1),
                limits::SAMPLE_STEPS
            ),
        ))
    }

    /// A name for reports, with control characters escaped (`\u{1b}`, `\n`) so that printing it
    /// cannot move the cursor or recolour the operator's terminal.
    fn name(&self, at: &Location, field: &str, raw: &str) -> Result<String, MissionError> {
        let name = printable(raw);
        if raw.chars().count() > limits::NAME_CHARS {
            let start: String = name.chars().take(40).collect();
            return Err(self.error(
                at,
                field,
                format!("`{start}...` is longer than {} characters", limits::NAME_CHARS),
            ));
        }
        Ok(name)
    }

    /// `raw`'s value if `valid` holds for it, else an error that quotes it and states `rule`.
    fn checked<T: Copy + fmt::Display>(
        &self,
        raw: &Spanned<T>,
        field: &str,
        valid: impl Fn(T) -> bool,
        rule: &str,
    ) -> Result<T, MissionError> {
        if valid(raw.value) {
            Ok(raw.value)
        } else {
            Err(self.error(&raw.referenced, field, format!("is {}; {rule}", raw.value)))
        }
    }
}

/// Whether `x` is a number a mission may hold (see [`limits::MAGNITUDE`]).
fn in_range(x: f64) -> bool {
    x.is_finite() && x.abs() <= limits::MAGNITUDE
}

/// `x` as written in a file, in exponent form when it is large.
fn number(x: f64) -> String {
    if x.abs() >= 1e6 {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

fn magnitude_rule() -> String {
    format!("every number must be finite and at most {:e} in magnitude", limits::MAGNITUDE)
}

/// `s` with every control character written as its escape (`\u{1b}`, `\n`, `\t`).
pub(crate) fn printable(s: &str) -> String {
    s.chars().map(|c| if c.is_control() { c.escape_default().to_string() } else { c.to_string() }).collect()
}

/// `x` to at most six decimals, without trailing zeros.
fn short(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds an obstacle the way a mission with `names` positions would.
    fn obstacle(yaml: &str, names: &[&'static str]) -> Result<Obstacle, MissionError> {
        let raw: Spanned<RawObstacle> = serde_saphyr::from_str(yaml).unwrap();
        let space = Space { names: names.to_vec(), what: "a test position".to_string() };
        Checker { origin: "test", base: Path::new("") }.obstacle(0, &raw, &space)
    }

    #[test]
    fn rotation_deg_is_intrinsic_zyx() {
        let (roll, pitch, yaw) = (30f64.to_radians(), 20f64.to_radians(), 10f64.to_radians());
        let o = obstacle("{center: [1, 2, 3], semi_axes: [3, 2, 1], rotation_deg: [30, 20, 10]}", &["x", "y", "z"])
            .unwrap();
        let (lengths, dirs) = o.ellipsoid.axes();
        let ((sr, cr), (sp, cp), (sy, cy)) = (roll.sin_cos(), pitch.sin_cos(), yaw.sin_cos());
        let rz = DMatrix::from_row_slice(3, 3, &[cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0]);
        let ry = DMatrix::from_row_slice(3, 3, &[cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp]);
        let rx = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr]);
        let r = rz * ry * rx;
        for i in 0..3 {
            assert!((lengths[i] - [3.0, 2.0, 1.0][i]).abs() < 1e-12);
            assert!((dirs.column(i).dot(&r.column(i)).abs() - 1.0).abs() < 1e-12, "axis {i}");
        }
        assert_eq!(o.ellipsoid.center, DVector::from_vec(vec![1.0, 2.0, 3.0]));
    }

    #[test]
    fn yaw_of_ninety_degrees_turns_the_first_axis_onto_y() {
        let o =
            obstacle("{center: [0, 0, 0], semi_axes: [3, 2, 1], rotation_deg: [0, 0, 90]}", &["x", "y", "z"]).unwrap();
        let (_, dirs) = o.ellipsoid.axes();
        assert!((dirs[(1, 0)].abs() - 1.0).abs() < 1e-12);
        assert!((dirs[(0, 1)].abs() - 1.0).abs() < 1e-12);
        assert!((dirs[(2, 2)].abs() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn orientation_keys_must_match_the_dimension() {
        let err = obstacle("{center: [0, 0, 0], semi_axes: [3, 2, 1], angle_deg: 10}", &["x", "y", "z"]).unwrap_err();
        assert!(err.to_string().starts_with("test:1: obstacles[0].angle_deg: orients 2-D obstacles only"), "{err}");
        let err = obstacle("{center: [0, 0], semi_axes: [3, 2], rotation_deg: [0, 0, 10]}", &["x", "y"]).unwrap_err();
        assert!(err.to_string().starts_with("test:1: obstacles[0].rotation_deg: orients 3-D obstacles only"), "{err}");
        let err = obstacle("{center: [0, 0], matrix: [[1, 0], [0, 1]], angle_deg: 10}", &["x", "y"]).unwrap_err();
        assert!(err.to_string().contains("obstacles[0].angle_deg: does not apply to a `matrix` obstacle"), "{err}");
    }

    #[test]
    fn short_numbers() {
        assert_eq!(short(-0.3), "-0.3");
        assert_eq!(short(2.0), "2");
        assert_eq!(short(-1e-12), "0");
    }
}
