//! The planner's settings: the `planner` section of a mission file, and the choices it names
//! (how risk is computed, what the validator's path risk rests on, how safety constraints are
//! built and how they enter a learned model's latent space). One validated value, which the
//! planners take as it is.

use serde::{Deserialize, Serialize};

/// The `planner` section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerSettings {
    /// Trajectories sampled per validation (`N`).
    pub samples: usize,
    /// Trajectories of the validator's screening pass (0: none).
    pub screening_samples: usize,
    /// Initial `beta` of the safety constraints.
    pub beta0: f64,
    /// Factor by which `beta` grows each time a new candidate is still unsafe.
    pub beta_growth: f64,
    pub max_iterations: usize,
    /// Whether the refinement post-step runs after the paper's loop.
    pub refine: bool,
    /// Candidates the refinement post-step may try.
    pub refine_iterations: usize,
    /// Refinement runs only when the loop's plan costs more than this share above its
    /// route's first candidate, about the most refinement can gain (0: whenever the loop
    /// added a safety constraint).
    pub refine_min_gain: f64,
    /// Whether a Dubins route whose loop fails is planned again around the obstacles
    /// inflated by the smallest uniform margin the validator calls safe.
    pub margin_fallback: bool,
    pub seed: u64,
    pub risk_method: RiskMethod,
    /// How the validator builds safety constraints.
    pub safety_direction: SafetyDirection,
    /// What the validator's path risk is computed from.
    pub risk_estimate: RiskEstimate,
    /// Trajectories of the independent Monte Carlo check of the final plan.
    pub mc_samples: usize,
    /// How a learned model's planner puts safety constraints into the latent space.
    pub constraint_encoding: ConstraintEncoding,
    /// Which risky steps get a safety constraint in one iteration.
    pub safety_constraints: SafetyConstraints,
    /// What a safety constraint asks of the real-space planner's nominal path.
    pub safety_form: SafetyForm,
    /// Routes past the obstacles the planner starts from together, a batch (1: the paper's
    /// single start); see `laplass::planner::routes` and `generate_and_test_routes`.
    pub routes: usize,
    /// An obstacle the obstacle-free path passes within this distance of gets a side
    /// choice [position units].
    pub route_clearance: f64,
    /// Model steps of the stopping tail every plan carries after its horizon: the vehicle
    /// held at the plan's last target, validated with the plan (0: none). Only a model of
    /// position targets can be told to hold; the mission sets [`DEFAULT_STOPPING_TAIL`] for
    /// one and 0 for any other.
    pub stopping_tail: usize,
}

/// The stopping tail of a learned model of position targets unless the mission sets one
/// [model steps]: a second at the embedded vehicle's 0.1 s, long enough for it to brake from
/// the speeds its plans reach (1.6 m/s at 2 m/s² takes 0.8 s).
pub const DEFAULT_STOPPING_TAIL: usize = 10;

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            samples: 10_000,
            screening_samples: 0,
            beta0: 4.6,
            beta_growth: 1.5,
            max_iterations: 20,
            refine: true,
            refine_iterations: 4,
            refine_min_gain: 0.0,
            margin_fallback: true,
            seed: 0,
            risk_method: RiskMethod::Exact,
            safety_direction: SafetyDirection::MostLikelyCollision,
            risk_estimate: RiskEstimate::Samples,
            mc_samples: 100_000,
            constraint_encoding: ConstraintEncoding::default(),
            safety_constraints: SafetyConstraints::default(),
            safety_form: SafetyForm::default(),
            routes: 4,
            route_clearance: 0.3,
            stopping_tail: 0,
        }
    }
}

/// How to compute a collision probability. Serialised as `"exact"`, `"ltz"` or
/// `{"mc": {"samples": N, "seed": S}}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RiskMethod {
    /// Exact: relative error below 1e-6 in every tail (measured below 1e-9 against gx2),
    /// see `laplass::risk::WeightedChi2::cdf`.
    #[default]
    Exact,
    /// Liu-Tang-Zhang, as in the paper (`laplass::risk::WeightedChi2::ltz_cdf`).
    Ltz,
    /// Sampling in the original coordinates, reproducible from `seed`.
    #[serde(rename = "mc")]
    MonteCarlo { samples: usize, seed: u64 },
}

impl RiskMethod {
    /// The short name: `exact`, `ltz` or `mc`.
    pub fn name(&self) -> &'static str {
        match self {
            RiskMethod::Exact => "exact",
            RiskMethod::Ltz => "ltz",
            RiskMethod::MonteCarlo { .. } => "mc",
        }
    }
}

/// What the validator's path risk is computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum RiskEstimate {
    /// The paper's: the Gaussian of each step of the flow tube against each obstacle,
    /// combined over steps as if independent, `R_k = 1 - prod_t (1 - p_{k,t})`.
    FlowTube,
    /// The share of the sampled trajectories that enter obstacle `k` at some step, plus
    /// two binomial standard errors, so that a plan called safe is safe with ~97.5 %
    /// confidence. Successive steps of one trajectory are strongly correlated (the start
    /// spread persists), which the independence of `FlowTube` ignores, so `FlowTube`
    /// over-counts; this estimate does not, at the price of Monte Carlo error. The
    /// default (see the mission format).
    #[default]
    Samples,
}

/// How the validator picks the boundary point a safety constraint is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum SafetyDirection {
    /// The paper's rule: along the largest axis of the confidence ellipsoid.
    LargestAxis,
    /// The obstacle point of smallest Mahalanobis distance from the mean, where a
    /// collision is most likely; the hyperplane is tangent to the obstacle there. The
    /// paper's rule assumes one axis dominates the covariance; when it does not (a tube
    /// dominated by an isotropic start spread), the largest axis is decided by sampling
    /// noise and can point anywhere. The default (see the mission format).
    #[default]
    MostLikelyCollision,
}

/// How the goal, the state bounds and the safety constraints enter the latent QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum ConstraintEncoding {
    /// The paper's: each constraint's polytope (intersected with the environment bounds for
    /// a safety half-space) by the latent bounding box of its encoded vertices.
    BoundingBox,
    /// Each constraint stated on the predicted position, which the planner linearises
    /// through the decoder's Jacobian (of the velocity it integrates) at the current rollout.
    #[default]
    DecoderJacobian,
}

/// Which of the validator's risky steps get a safety constraint in one iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum SafetyConstraints {
    /// The paper's: one, at the riskiest step of the riskiest obstacle.
    Riskiest,
    /// Each obstacle over its share of the bound at its riskiest step, and at up to two more
    /// of its steps nearly as risky (see `laplass::validator::Validation::risky`): obstacles
    /// that bind together are constrained together. The default.
    #[default]
    EveryRisky,
}

/// What a safety constraint asks of the real-space planner's nominal path (the latent
/// planner takes every safety constraint as a half-space).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum SafetyForm {
    /// The paper's: the nominal position at the constraint's step beyond the validator's
    /// hyperplane, which stays where the validator put it.
    HalfSpace,
    /// The nominal position at the constraint's step, and at the steps next to it, at least
    /// the constraint's offset from the obstacle: outside the obstacle grown by that offset,
    /// linearised at the grown obstacle's boundary point nearest each iterate of sequential
    /// convexification (the validator's hyperplane is only where it starts). Among several
    /// obstacles a fixed half-space can cut off a channel the risk bound leaves open; this
    /// one turns with the path. The default: on `laplass bench random` it plans safe
    /// 90-100 % of the generated missions the margin reference plans, at every size, where
    /// the half-space form plans 30-50 % at 7 and 8 obstacles.
    #[default]
    Distance,
}
