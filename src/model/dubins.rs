//! The paper's stochastic Dubins car (section "Planning Algorithm Performance"):
//!
//! ```text
//! x_{t+1} = x_t + dt (v_t + w_v) cos(theta_t + w_theta)
//! y_{t+1} = y_t + dt (v_t + w_v) sin(theta_t + w_theta)
//! ```
//! with the state `(x, y)`, the control `(v, theta)` (speed and heading) and independent
//! uniform noise `w_v`, `w_theta` at every step.

use super::{sample_seed, NominalModel, Samples, StartDistribution, StochasticModel};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

/// Dubins car with uniform noise on speed and heading.
#[derive(Debug, Clone, PartialEq)]
pub struct DubinsCar {
    pub dt: f64,
    /// Support `[lo, hi]` of the uniform noise on the speed.
    pub noise_v: (f64, f64),
    /// Support `[lo, hi]` of the uniform noise on the heading.
    pub noise_theta: (f64, f64),
}

/// Samples per rayon task: large enough that scheduling costs nothing, small enough to
/// keep both cores busy on 10^4 samples.
const CHUNK: usize = 256;

fn uniform(rng: &mut Pcg64Mcg, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

impl DubinsCar {
    /// Constant speed and heading along the straight line from `x0` to `target` in
    /// `horizon` steps: the first guess of the real-space planner.
    pub fn straight_line_guess(&self, x0: &DVector<f64>, target: &DVector<f64>, horizon: usize) -> Vec<DVector<f64>> {
        self.polyline_guess(&[x0.clone(), target.clone()], horizon)
    }

    /// Controls that follow the polyline through `points` at constant speed in `horizon`
    /// steps (each leg gets steps in proportion to its length).
    pub fn polyline_guess(&self, points: &[DVector<f64>], horizon: usize) -> Vec<DVector<f64>> {
        let legs: Vec<(f64, f64)> = points
            .windows(2)
            .map(|w| {
                let d = &w[1] - &w[0];
                (d.norm(), d[1].atan2(d[0]))
            })
            .collect();
        let length: f64 = legs.iter().map(|l| l.0).sum();
        let speed = length / (horizon as f64 * self.dt);
        let mut controls = Vec::with_capacity(horizon);
        let mut travelled = 0.0;
        let mut leg = 0;
        let mut leg_end = legs[0].0;
        for _ in 0..horizon {
            // Heading of the leg containing the middle of this step's travel.
            let mid = travelled + 0.5 * speed * self.dt;
            while mid > leg_end && leg + 1 < legs.len() {
                leg += 1;
                leg_end += legs[leg].0;
            }
            controls.push(DVector::from_vec(vec![speed, legs[leg].1]));
            travelled += speed * self.dt;
        }
        controls
    }
}

impl StochasticModel for DubinsCar {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn position_dim(&self) -> usize {
        2
    }

    fn sample(&self, start: &StartDistribution, controls: &[DVector<f64>], count: usize, seed: u64) -> Samples {
        let steps = controls.len() + 1;
        let mut data = vec![0.0; count * steps * 2];
        let StartDistribution::Uniform { mean, halfwidth } = start;
        let (m, h) = ((mean[0], mean[1]), (halfwidth[0], halfwidth[1]));
        let u: Vec<(f64, f64)> = controls.iter().map(|u| (u[0], u[1])).collect();
        data.par_chunks_mut(CHUNK * steps * 2).enumerate().for_each(|(chunk, out)| {
            for (j, traj) in out.chunks_mut(steps * 2).enumerate() {
                let index = (chunk * CHUNK + j) as u64;
                let mut rng = Pcg64Mcg::seed_from_u64(sample_seed(seed, index));
                let mut x = m.0 + uniform(&mut rng, (-h.0, h.0));
                let mut y = m.1 + uniform(&mut rng, (-h.1, h.1));
                traj[0] = x;
                traj[1] = y;
                for (t, &(v, theta)) in u.iter().enumerate() {
                    let v = v + uniform(&mut rng, self.noise_v);
                    let (s, c) = (theta + uniform(&mut rng, self.noise_theta)).sin_cos();
                    x += self.dt * v * c;
                    y += self.dt * v * s;
                    traj[2 * (t + 1)] = x;
                    traj[2 * (t + 1) + 1] = y;
                }
            }
        });
        Samples { count, steps, dim: 2, data }
    }
}

impl NominalModel for DubinsCar {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn position_indices(&self) -> Vec<usize> {
        vec![0, 1]
    }

    /// The noise-free step. The noise has zero mean, so this is also the mean step to first
    /// order (the exact mean speed along the heading is scaled by sin(a)/a for U[-a, a]
    /// heading noise: 0.998 for the paper's a = 0.1).
    fn step(&self, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        let (s, c) = u[1].sin_cos();
        DVector::from_vec(vec![x[0] + self.dt * u[0] * c, x[1] + self.dt * u[0] * s])
    }

    fn jacobians(&self, _x: &DVector<f64>, u: &DVector<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
        let (s, c) = u[1].sin_cos();
        let a = DMatrix::identity(2, 2);
        let b = DMatrix::from_row_slice(2, 2, &[self.dt * c, -self.dt * u[0] * s, self.dt * s, self.dt * u[0] * c]);
        (a, b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car() -> DubinsCar {
        DubinsCar { dt: 0.1, noise_v: (-0.1, 0.1), noise_theta: (-0.1, 0.1) }
    }

    fn start() -> StartDistribution {
        StartDistribution::Uniform {
            mean: DVector::from_vec(vec![0.0, 0.0]),
            halfwidth: DVector::from_vec(vec![0.1, 0.1]),
        }
    }

    #[test]
    fn sampling_is_reproducible_and_seed_dependent() {
        let u = vec![DVector::from_vec(vec![0.5, 0.4]); 5];
        let a = car().sample(&start(), &u, 1000, 7);
        let b = car().sample(&start(), &u, 1000, 7);
        let c = car().sample(&start(), &u, 1000, 8);
        assert_eq!(a.data, b.data);
        assert_ne!(a.data, c.data);
    }

    #[test]
    fn sample_mean_follows_the_nominal_rollout() {
        let u: Vec<_> = (0..20).map(|t| DVector::from_vec(vec![0.6, 0.05 * t as f64])).collect();
        let s = car().sample(&start(), &u, 20000, 1);
        let nominal = car().rollout(&DVector::zeros(2), &u);
        for t in [5, 20] {
            let mean: Vec<f64> =
                (0..2).map(|k| (0..s.count).map(|i| s.at(i, t)[k]).sum::<f64>() / s.count as f64).collect();
            // The mean differs from the noise-free rollout by the sin(a)/a shrinkage of the
            // heading noise (0.2 %) plus Monte Carlo error.
            for k in 0..2 {
                assert!((mean[k] - nominal[t][k]).abs() < 5e-3, "t={t} k={k} {} vs {}", mean[k], nominal[t][k]);
            }
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let m = car();
        let x = DVector::from_vec(vec![0.3, -0.2]);
        let u = DVector::from_vec(vec![0.7, 0.9]);
        let (_, b) = m.jacobians(&x, &u);
        let h = 1e-6;
        for j in 0..2 {
            let mut up = u.clone();
            up[j] += h;
            let fd = (m.step(&x, &up) - m.step(&x, &u)) / h;
            for i in 0..2 {
                assert!((fd[i] - b[(i, j)]).abs() < 1e-5);
            }
        }
    }
}
