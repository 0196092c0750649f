//! Learned dynamics from flight logs (the paper's "Trajectory Planning with Learned Models").
//!
//! This part needs no libtorch:
//!
//! - [`dataset`] turns Blackbird flights (read by `sitl_replay::blackbird`) into aligned samples
//!   on one fixed time step, in one of two state layouts, split by time into train / validation
//!   / test, with a normalisation fitted on the train split only.
//! - [`baselines`] holds the two reference models the learned models must beat (a linear
//!   least-squares ARX model and constant velocity) and the k-step evaluation on the test split
//!   that `laplass eval-model` reports.
//!
//! The VAE models (state and control encoders, latent linear map) build on these types: they
//! consume [`dataset::Windows`] and carry [`dataset::Normalization`] in their metadata.

pub mod baselines;
pub mod dataset;
