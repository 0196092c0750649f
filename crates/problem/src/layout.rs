//! The state vector of a learned model: which channels, in which order, in which units.

use blackbird::frames::euler_to_quat;
use serde::{Deserialize, Serialize};

/// Which state vector the models see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum StateLayout {
    /// The paper's pose: `x, y, z` [m, NED], `roll, pitch, yaw` [rad], yaw unwrapped.
    Pose6,
    /// `x, y, z` [m], `vx, vy, vz` [m/s, NED], `qw, qx, qy, qz` (body->NED), `p, q, r` [rad/s].
    Full,
}

impl StateLayout {
    /// Both layouts.
    pub const ALL: [StateLayout; 2] = [StateLayout::Pose6, StateLayout::Full];

    /// Number of channels.
    pub fn dim(self) -> usize {
        match self {
            StateLayout::Pose6 => 6,
            StateLayout::Full => 13,
        }
    }

    /// Channel names with units, in vector order.
    pub fn channel_names(self) -> &'static [&'static str] {
        match self {
            StateLayout::Pose6 => &["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_unwrapped_rad"],
            StateLayout::Full => &[
                "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "qw", "qx", "qy", "qz", "p_radps", "q_radps",
                "r_radps",
            ],
        }
    }

    /// Position [m, NED] of a state vector of this layout.
    pub fn position(self, x: &[f64]) -> [f64; 3] {
        [x[0], x[1], x[2]]
    }

    /// Unit attitude quaternion `[w, x, y, z]` (body->NED) of a state vector of this layout.
    /// A predicted quaternion need not have unit norm; it is normalised here.
    pub fn attitude(self, x: &[f64]) -> [f64; 4] {
        match self {
            StateLayout::Pose6 => euler_to_quat([x[3], x[4], x[5]]),
            StateLayout::Full => {
                let q = [x[6], x[7], x[8], x[9]];
                let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
                if n > 0.0 && n.is_finite() {
                    q.map(|c| c / n)
                } else {
                    // a diverged prediction: report it as the largest possible error, not NaN
                    [0.0, 0.0, 0.0, 0.0]
                }
            }
        }
    }

    /// `x` with its attitude quaternion normalised, as [`Self::attitude`] reads it: the
    /// state a predicted state stands for.
    pub fn with_unit_attitude(self, x: &[f64]) -> Vec<f64> {
        let mut out = x.to_vec();
        if let Some(channels) = self.quaternion_channels() {
            let q = self.attitude(x);
            channels.iter().zip(q).for_each(|(&k, v)| out[k] = v);
        }
        out
    }

    /// Indices of the attitude quaternion channels, where the layout has them.
    pub fn quaternion_channels(self) -> Option<[usize; 4]> {
        match self {
            StateLayout::Pose6 => None,
            StateLayout::Full => Some([6, 7, 8, 9]),
        }
    }

    /// Indices of the body-rate channels, where the layout has them.
    pub fn body_rate_channels(self) -> Option<[usize; 3]> {
        match self {
            StateLayout::Pose6 => None,
            StateLayout::Full => Some([10, 11, 12]),
        }
    }

    /// Indices of the NED velocity channels, where the layout has them.
    pub fn velocity_channels(self) -> Option<[usize; 3]> {
        match self {
            StateLayout::Pose6 => None,
            StateLayout::Full => Some([3, 4, 5]),
        }
    }
}

/// Which control vector the models see: what the planner plans and the ground station sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum ControlLayout {
    /// The paper's: the four rotor speeds [rpm], rotors 1-4 (front-left, front-right,
    /// rear-right, rear-left). The model is of the vehicle without its controller.
    #[default]
    RotorSpeeds,
    /// The position target the vehicle's own position controller tracks (what offboard
    /// SET_POSITION_TARGET_LOCAL_NED sends), relative to the vehicle's state: the target's
    /// position less the vehicle's [m, NED], its velocity less the vehicle's [m/s], its
    /// heading less the vehicle's [rad, wrapped]. The model is of the vehicle under its
    /// controller, the loop a ground station flies. Relative, because a vehicle is only ever
    /// given targets near where it is (a model extrapolates far from them), and holding where
    /// it is, zero, is then the natural centre of a plan's cost.
    PositionTarget,
}

impl ControlLayout {
    /// Number of channels.
    pub fn dim(self) -> usize {
        match self {
            ControlLayout::RotorSpeeds => 4,
            ControlLayout::PositionTarget => 7,
        }
    }

    /// Channel names with units, in vector order.
    pub fn channel_names(self) -> &'static [&'static str] {
        match self {
            ControlLayout::RotorSpeeds => &["rotor1_rpm", "rotor2_rpm", "rotor3_rpm", "rotor4_rpm"],
            ControlLayout::PositionTarget => {
                &["dx_sp_m", "dy_sp_m", "dz_sp_m", "dvx_sp_mps", "dvy_sp_mps", "dvz_sp_mps", "dyaw_sp_rad"]
            }
        }
    }

    /// Whether this is the default, rotor speeds (a model's metadata leaves the default out,
    /// so that models written before the choice existed keep their checksums).
    pub fn is_rotor_speeds(&self) -> bool {
        *self == ControlLayout::RotorSpeeds
    }
}
