//! LaPlaSS: risk-bounded "generate and test" trajectory planning for stochastic systems
//! (Reeves & Williams). A convex planner proposes a trajectory from a linear model, a
//! validator samples the accurate stochastic model around it into a probabilistic flow
//! tube, assesses the collision risk against ellipsoidal obstacles and, when the risk
//! exceeds the bound, hands the planner a safety constraint at the riskiest step.
//!
//! The problem it solves (missions, obstacles, settings) is the `laplass_problem` crate's;
//! the flight data and the quadrotor plant that checks learned plans are the `blackbird`
//! crate's. Nothing here speaks MAVLink or runs an async runtime: the ground station
//! (`laplass-gcs`) and the fake vehicle (`sitl-replay`) sit on top.

pub mod bench;
pub mod flow_tube;
pub mod learn;
pub mod model;
pub mod physics;
pub mod plan;
pub mod planner;
pub mod reference;
pub mod risk;
pub mod svg;
pub mod validator;
