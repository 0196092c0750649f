//! LaPlaSS: risk-bounded "generate and test" trajectory planning for stochastic systems
//! (Reeves & Williams). A convex planner proposes a trajectory from a linear model, a
//! validator samples the accurate stochastic model around it into a probabilistic flow
//! tube, assesses the collision risk against ellipsoidal obstacles and, when the risk
//! exceeds the bound, hands the planner a safety constraint at the riskiest step.

pub mod bench;
pub mod flow_tube;
pub mod learn;
pub mod mission;
pub mod model;
pub mod obstacle;
pub mod physics;
pub mod plan;
pub mod planner;
pub mod polytope;
pub mod risk;
pub mod svg;
pub mod validator;
