//! Learned dynamics from flight logs (the paper's "Trajectory Planning with Learned Models").
//!
//! - [`dataset`] turns Blackbird flights (read by `blackbird::log`) into aligned samples
//!   on one fixed time step, in one of two state layouts, split by time into train / validation
//!   / test, with a normalisation fitted on the train split only.
//! - [`baselines`] holds the two reference models the learned models must beat (a linear
//!   least-squares ARX model and constant velocity) and the k-step evaluation on the test split.
//! - [`networks`] are the state and control VAEs, the accurate model's latent dynamics and the
//!   latent linear map (tch).
//! - [`train`] fits them; [`model`] saves, loads and runs them (mean and sampled rollouts);
//!   [`evaluation`] is what `laplass eval-model` reports, calibration included;
//!   [`kinematics`] is how their predicted positions follow from the decoded velocities.
//! - [`inference`] runs the accurate model's networks on the CPU for the validator and the
//!   planner (f32, blocks of rows on all cores); tch trains them and runs them on a GPU.
//! - [`sampler`] makes the learned model a [`crate::model::StochasticModel`] the validator samples.

pub mod baselines;
pub mod dataset;
pub mod evaluation;
pub mod inference;
pub mod kinematics;
pub mod model;
pub mod networks;
pub mod sampler;
pub mod train;
