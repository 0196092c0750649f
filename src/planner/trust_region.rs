//! The trust region of sequential convex programming, shared by the real-space and the
//! latent generators: both linearise a nonlinear model about the current controls, solve
//! the QP inside a box about them, and judge the step on the true model's rollout.

use nalgebra::DVector;

/// A per-coordinate radius on the controls, updated by the ratio of the decrease of the
/// penalised objective the true rollout achieved to the decrease the QP promised.
#[derive(Debug, Clone, PartialEq)]
pub struct TrustRegion {
    pub radius: DVector<f64>,
    /// Each control coordinate's full range: the largest radius, and the unit of `tolerance`.
    range: DVector<f64>,
    /// Convergence threshold, relative (see [`TrustRegion::judge`]).
    tolerance: f64,
}

/// What to do with a step the QP proposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Take the step; `done` when it converged.
    Accept { done: bool },
    /// Keep the current controls; `done` when the region has shrunk to nothing.
    Reject { done: bool },
}

impl TrustRegion {
    /// A region of `fraction` of each coordinate's `range`.
    pub fn new(range: DVector<f64>, fraction: f64, tolerance: f64) -> Self {
        TrustRegion { radius: &range * fraction, range, tolerance }
    }

    /// Judges a step: `merit` is the penalised objective at the current controls,
    /// `predicted` the decrease the QP promised, `actual` the decrease the true rollout of
    /// its controls achieved, and `moved` the largest move of each control coordinate over
    /// the horizon.
    ///
    /// A step that achieves a fair share of the promise is accepted, and the region grows
    /// when the model proved good. Once the QP promises almost nothing more the step is
    /// accepted and the search stops: near the optimum an active goal row makes every full
    /// step overshoot by a second-order amount, and chasing it costs QP solves for digits
    /// no plan needs.
    pub fn judge(&mut self, merit: f64, predicted: f64, actual: f64, moved: &DVector<f64>) -> Verdict {
        let converged = predicted <= self.tolerance * (1.0 + merit.abs());
        if actual >= 0.1 * predicted || converged {
            if actual >= 0.75 * predicted {
                self.radius = (&self.radius * 2.0).zip_map(&self.range, |r, full| r.min(full));
            }
            let step = moved.component_div(&self.range).amax();
            Verdict::Accept { done: converged || step < self.tolerance }
        } else {
            // Halve the step actually taken, not the radius: when the trust region was not
            // what limited the step, halving the radius alone would solve the same QP again.
            let tol = self.tolerance;
            self.radius = self.radius.zip_zip_map(moved, &self.range, |r, m, full| 0.5 * r.min(m).max(full * tol));
            Verdict::Reject { done: self.radius.component_div(&self.range).amax() < self.tolerance }
        }
    }
}

/// The largest move of each control coordinate between two control sequences.
pub fn largest_move(a: &[DVector<f64>], b: &[DVector<f64>]) -> DVector<f64> {
    let dim = a.first().map_or(0, |u| u.len());
    a.iter().zip(b).fold(DVector::zeros(dim), |m: DVector<f64>, (x, y)| m.zip_map(&(x - y), |m, d| m.max(d.abs())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_good_step_grows_the_region_and_a_bad_one_halves_the_move() {
        let range = DVector::from_vec(vec![2.0, 4.0]);
        let mut tr = TrustRegion::new(range, 0.25, 1e-3);
        assert_eq!(tr.radius, DVector::from_vec(vec![0.5, 1.0]));
        let moved = DVector::from_vec(vec![0.5, 0.2]);
        assert_eq!(tr.judge(10.0, 1.0, 0.9, &moved), Verdict::Accept { done: false });
        assert_eq!(tr.radius, DVector::from_vec(vec![1.0, 2.0]));
        assert_eq!(tr.judge(10.0, 1.0, -1.0, &moved), Verdict::Reject { done: false });
        assert_eq!(tr.radius, DVector::from_vec(vec![0.25, 0.1]));
        // A QP that promises nothing more ends the search.
        assert_eq!(tr.judge(10.0, 1e-4, -1.0, &moved), Verdict::Accept { done: true });
    }
}
