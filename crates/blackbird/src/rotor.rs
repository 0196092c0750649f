//! The rotor-speed vector.

use nalgebra::{DVector, Vector4};

/// Names of the rotors in vector order, as the Blackbird logs number them: 1 front-left,
/// 2 front-right, 3 rear-right, 4 rear-left.
pub const ROTOR_NAMES: [&str; 4] = ["rpm1_fl", "rpm2_fr", "rpm3_rr", "rpm4_rl"];

/// Speeds of the four rotors [rpm], in the order of [`ROTOR_NAMES`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
pub struct RotorSpeeds(pub [f64; 4]);

impl RotorSpeeds {
    /// From a control vector of a model or a plan: its first four entries.
    ///
    /// # Panics
    /// If `u` has fewer than four entries: a control vector of the quadrotor always has four,
    /// so a shorter one is a programming error, not bad input.
    pub fn from_slice(u: &[f64]) -> Self {
        assert!(u.len() >= 4, "a rotor-speed vector needs 4 entries, got {}", u.len());
        RotorSpeeds([u[0], u[1], u[2], u[3]])
    }

    /// The speeds of a sequence of control vectors (see [`RotorSpeeds::from_slice`]).
    pub fn sequence(controls: &[DVector<f64>]) -> Vec<RotorSpeeds> {
        controls.iter().map(|u| RotorSpeeds::from_slice(u.as_slice())).collect()
    }

    /// The speeds as a slice.
    pub fn as_slice(&self) -> &[f64] {
        &self.0
    }

    /// As the plant's input vector.
    pub fn vector(&self) -> Vector4<f64> {
        Vector4::from(self.0)
    }
}

// The speeds are an array with a name: indexing and iterating them reads as an array does.
impl std::ops::Deref for RotorSpeeds {
    type Target = [f64; 4];
    fn deref(&self) -> &[f64; 4] {
        &self.0
    }
}

impl std::ops::DerefMut for RotorSpeeds {
    fn deref_mut(&mut self) -> &mut [f64; 4] {
        &mut self.0
    }
}

impl From<[f64; 4]> for RotorSpeeds {
    fn from(a: [f64; 4]) -> Self {
        RotorSpeeds(a)
    }
}

// A model's control vector, wherever one of any layout is taken.
impl AsRef<[f64]> for RotorSpeeds {
    fn as_ref(&self) -> &[f64] {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_a_control_vector_in_rotor_order() {
        let u = DVector::from_vec(vec![1.0, 2.0, 3.0, 4.0]);
        let r = RotorSpeeds::sequence(&[u]);
        assert_eq!(r[0].0, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(r[0].vector(), Vector4::new(1.0, 2.0, 3.0, 4.0));
    }

    #[test]
    #[should_panic(expected = "needs 4 entries")]
    fn a_short_vector_is_refused() {
        RotorSpeeds::from_slice(&[1.0, 2.0]);
    }
}
