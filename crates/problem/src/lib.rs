//! The planning problem of LaPlaSS, as a mission file states it: the part that the planner,
//! the ground station and the fake vehicle all read, in one place.
//!
//! - [`mission`]: the mission format (YAML), its defaults and its checks, with errors that
//!   name the file, line and field.
//! - [`obstacle`] and [`polytope`]: the geometry of obstacles (ellipsoids) and of goal regions
//!   and safety constraints (polytopes).
//! - [`layout`]: the state vector of a learned model.
//! - [`settings`]: the planner's settings and the choices they name.
//! - [`trained`]: the region a learned model was trained on, read from its metadata, and
//!   [`known`]: whether a state is one it knows, judged on the whole state.
//!
//! No solver and no neural-network library: the fake vehicle reads missions through this
//! crate and builds without libtorch.

pub mod known;
pub mod layout;
pub mod mission;
pub mod obstacle;
pub mod polytope;
pub mod settings;
pub mod trained;
