//! The trajectory validator (the paper's Algorithm 1) and its safety constraints.
//!
//! Given candidate controls, the validator samples the accurate stochastic model around
//! them, fits the probabilistic flow tube, assesses the path risk against every obstacle
//! and, when the risk exceeds the bound, computes a safety constraint at the riskiest step.

use crate::flow_tube::{FlowTube, Gaussian};
use crate::model::{Samples, StartDistribution, StochasticModel};
use crate::risk::{path_risk, PathRisk, RiskError};
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::{RiskEstimate, RiskMethod, SafetyDirection};
use nalgebra::{DVector, SymmetricEigen};
use std::time::{Duration, Instant};

/// The validator's inputs that stay fixed across planner iterations.
pub struct Validator<'a, M: StochasticModel> {
    pub model: &'a M,
    pub start: StartDistribution,
    pub obstacles: &'a [Ellipsoid],
    /// `delta`.
    pub risk_bound: f64,
    /// Trajectories sampled per validation (`N ~ 10^4` in the paper).
    pub samples: usize,
    /// Trajectories of a first, screening pass (0: none; see [`Validator::validate`]).
    pub screening_samples: usize,
    pub risk_method: RiskMethod,
    pub risk_estimate: RiskEstimate,
    pub seed: u64,
}

/// One validation of one candidate.
#[derive(Debug, Clone)]
pub struct Validation {
    /// Flow tube over steps `0..=T` (step 0 is the start distribution).
    pub tube: FlowTube,
    /// Path risk over steps `1..=T`: `per_step[k][s]` is step `s + 1`. The start is not
    /// counted: no plan can change it.
    pub risk: PathRisk,
    /// The share of colliding samples plus two standard errors ([`RiskEstimate::Samples`])
    /// when [`Validator::validate_strictly`] checked a flow-tube estimate with it.
    pub sampled_risk: Option<f64>,
    pub safe: bool,
    /// Trajectories the verdict rests on: [`Validator::samples`], or the screening pass's
    /// when it already showed the candidate unsafe.
    pub samples: usize,
    pub sample_time: Duration,
    pub fit_time: Duration,
    pub risk_time: Duration,
}

/// Steps of one obstacle that get a safety constraint in one iteration, at most (see
/// [`Validation::risky`]).
const STEPS_PER_OBSTACLE: usize = 3;
/// A step gets a constraint in the same iteration as its obstacle's riskiest one when its
/// risk is at least this share of that step's.
const STEP_SHARE: f64 = 0.5;

impl Validation {
    /// The riskiest `(obstacle, step)`, the step counted in the tube's numbering.
    pub fn riskiest(&self) -> Option<(usize, usize)> {
        self.risk.riskiest().map(|(k, s)| (k, s + 1))
    }

    /// Every `(obstacle, step)` that gets a safety constraint in this iteration under
    /// [`laplass_problem::settings::SafetyConstraints::EveryRisky`], steps in the tube's numbering, riskiest first:
    /// for each obstacle whose risk exceeds its share `delta / K` of the bound (`K`
    /// obstacles), its riskiest step and up to [`STEPS_PER_OBSTACLE`]` - 1` more whose risk
    /// is at least [`STEP_SHARE`] of that one's, not next to a step already taken; always at
    /// least the riskiest `(obstacle, step)`. When two obstacles both bind, the paper's rule
    /// constrains one per iteration while `beta` grows for both; and a tube that passes an
    /// obstacle over several steps needs a constraint at each, which one per iteration finds
    /// one by one.
    pub fn risky(&self, delta: f64) -> Vec<(usize, usize)> {
        let share = delta / self.risk.per_obstacle.len().max(1) as f64;
        let mut picked = Vec::new();
        for (k, steps) in self.risk.per_step.iter().enumerate() {
            if self.risk.per_obstacle[k] <= share {
                continue;
            }
            let mut order: Vec<usize> = (0..steps.len()).filter(|&s| steps[s] > 0.0).collect();
            order.sort_by(|&a, &b| steps[b].total_cmp(&steps[a]));
            let Some(&peak) = order.first() else { continue };
            let mut taken: Vec<usize> = Vec::new();
            for s in order {
                if taken.len() == STEPS_PER_OBSTACLE || steps[s] < STEP_SHARE * steps[peak] {
                    break;
                }
                if taken.iter().all(|&t| t.abs_diff(s) > 1) {
                    taken.push(s);
                }
            }
            picked.extend(taken.into_iter().map(|s| (steps[s], k, s + 1)));
        }
        picked.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut out: Vec<(usize, usize)> = picked.into_iter().map(|(_, k, m)| (k, m)).collect();
        if out.is_empty() {
            out.extend(self.riskiest());
        }
        out
    }
}

/// What a validation's screening pass found.
enum Screened {
    /// The validator does not screen.
    Off,
    /// Unsafe from the screening rows alone.
    Unsafe(Validation),
    /// Not clearly unsafe: the full pass goes on from these rows.
    Undecided(Samples),
}

impl<M: StochasticModel> Validator<'_, M> {
    /// Algorithm 1: the candidate is safe when its estimated path risk is within the bound.
    pub fn validate(&self, controls: &[nalgebra::DVector<f64>]) -> Result<Validation, RiskError> {
        self.run(controls, false)
    }

    /// As [`Validator::validate`], but a flow-tube estimate must be confirmed: the
    /// candidate is safe only when the share of its samples that collide (plus two
    /// standard errors, as [`RiskEstimate::Samples`]) is within the bound too. The flow
    /// tube's Gaussian steps are an approximation that can err either way; near the bound
    /// that error decides. For the `Samples` estimate this is `validate`.
    pub fn validate_strictly(&self, controls: &[nalgebra::DVector<f64>]) -> Result<Validation, RiskError> {
        self.run(controls, true)
    }

    fn run(&self, controls: &[nalgebra::DVector<f64>], strictly: bool) -> Result<Validation, RiskError> {
        let t = Instant::now();
        let first = match self.screen(controls)? {
            Screened::Unsafe(validation) => return Ok(validation),
            Screened::Undecided(samples) => Some(samples),
            Screened::Off => None,
        };
        let screening = t.elapsed();
        let mut validation = self.run_with(controls, self.samples, strictly, first)?;
        validation.sample_time += screening;
        Ok(validation)
    }

    /// The screening pass, for the `Samples` estimate with `screening_samples` set: the
    /// first `screening_samples` trajectories (the same as the full pass's first rows:
    /// every row has its own seed), and, when even the lower end of their collision share
    /// (each obstacle's share less three standard errors) exceeds the bound, the verdict
    /// unsafe from them, with their tube for the safety constraint. Far from the bound,
    /// as every candidate but the last usually is, a fifth of the samples tells as much as
    /// all of them; a safe verdict always rests on the full `samples`, so screening never
    /// makes a plan safe that the full pass would not. Undecided, its rows are the full
    /// pass's first and are not drawn again.
    fn screen(&self, controls: &[nalgebra::DVector<f64>]) -> Result<Screened, RiskError> {
        let n = self.screening_samples;
        if n == 0 || n >= self.samples || self.risk_estimate != RiskEstimate::Samples {
            return Ok(Screened::Off);
        }
        let t0 = Instant::now();
        let samples = finite(self.model.sample(&self.start, controls, n, self.seed))?;
        let t1 = Instant::now();
        // counted once: the lower bound below, and an unsafe verdict's path risk
        let counts = obstacle_collisions(&samples, self.obstacles);
        let lower: f64 = counts
            .iter()
            .map(|(_, first)| {
                let p = first.iter().sum::<usize>() as f64 / n as f64;
                (p - 3.0 * (p * (1.0 - p) / n as f64).sqrt()).max(0.0)
            })
            .sum();
        if lower <= self.risk_bound {
            return Ok(Screened::Undecided(samples));
        }
        let t2 = Instant::now();
        let tube = FlowTube::fit(&samples);
        let t3 = Instant::now();
        let risk = path_risk_of_counts(&counts, n);
        let t4 = Instant::now();
        Ok(Screened::Unsafe(Validation {
            tube,
            risk,
            sampled_risk: None,
            safe: false,
            samples: n,
            sample_time: t1 - t0,
            fit_time: t3 - t2,
            risk_time: (t2 - t1) + (t4 - t3),
        }))
    }

    fn run_with(
        &self,
        controls: &[nalgebra::DVector<f64>],
        count: usize,
        strictly: bool,
        first: Option<Samples>,
    ) -> Result<Validation, RiskError> {
        let t0 = Instant::now();
        // the screening pass's rows are the first rows of this pass: drawn once
        let samples = match first {
            Some(mut samples) if samples.count < count => {
                samples.append(finite(self.model.sample_rows(&self.start, controls, samples.count..count, self.seed))?);
                samples
            }
            _ => finite(self.model.sample(&self.start, controls, count, self.seed))?,
        };
        let t1 = Instant::now();
        let tube = FlowTube::fit(&samples);
        let t2 = Instant::now();
        let risk = match self.risk_estimate {
            RiskEstimate::FlowTube => {
                let future = FlowTube { steps: tube.steps[1..].to_vec() };
                path_risk(&future, self.obstacles, &self.risk_method)?
            }
            RiskEstimate::Samples => sampled_path_risk(&samples, self.obstacles),
        };
        let sampled_risk = (strictly && self.risk_estimate == RiskEstimate::FlowTube)
            .then(|| sampled_path_risk(&samples, self.obstacles).total);
        let t3 = Instant::now();
        if !(risk.total.is_finite() && sampled_risk.is_none_or(f64::is_finite)) {
            return Err(RiskError::NonFinite { what: "the path risk" });
        }
        let safe = risk.total <= self.risk_bound && sampled_risk.is_none_or(|r| r <= self.risk_bound);
        Ok(Validation {
            tube,
            risk,
            sampled_risk,
            safe,
            samples: count,
            sample_time: t1 - t0,
            fit_time: t2 - t1,
            risk_time: t3 - t2,
        })
    }
}

/// `samples` when every position is finite, else [`RiskError::NonFiniteSamples`].
fn finite(samples: Samples) -> Result<Samples, RiskError> {
    let per_sample = samples.steps * samples.dim;
    let bad = |i: usize| samples.data[i * per_sample..(i + 1) * per_sample].iter().position(|v| !v.is_finite());
    let count = (0..samples.count).filter(|&i| bad(i).is_some()).count();
    if count == 0 {
        return Ok(samples);
    }
    let step = (0..samples.count).filter_map(bad).map(|k| k / samples.dim).min().unwrap_or(0);
    Err(RiskError::NonFiniteSamples { count, total: samples.count, step })
}

/// For one obstacle: per step `1..T`, the samples inside it, and the samples that enter it
/// at some step. In blocks of trajectories on all cores (counts, so the order of the blocks
/// does not matter).
fn collisions(samples: &Samples, o: &Ellipsoid) -> (Vec<usize>, Vec<usize>) {
    use rayon::prelude::*;
    let t_len = samples.steps - 1;
    let per_row = samples.steps * samples.dim;
    let block = |rows: &[f64]| {
        let (mut inside, mut first) = (vec![0usize; t_len], vec![0usize; t_len]);
        for row in rows.chunks_exact(per_row) {
            let mut hit = false;
            for (t, (p, count)) in row.chunks_exact(samples.dim).skip(1).zip(&mut inside).enumerate() {
                if o.contains_point(p) {
                    *count += 1;
                    if !hit {
                        first[t] += 1;
                    }
                    hit = true;
                }
            }
        }
        (inside, first)
    };
    let add = |(mut a, mut b): (Vec<usize>, Vec<usize>), (c, d): (Vec<usize>, Vec<usize>)| {
        a.iter_mut().zip(c).for_each(|(a, c)| *a += c);
        b.iter_mut().zip(d).for_each(|(b, d)| *b += d);
        (a, b)
    };
    samples
        .data
        .par_chunks(COLLISION_BLOCK * per_row.max(1))
        .map(block)
        .reduce(|| (vec![0; t_len], vec![0; t_len]), add)
}

/// Trajectories per block of [`collisions`].
const COLLISION_BLOCK: usize = 1000;

/// Path risk from the sampled trajectories themselves (see [`RiskEstimate::Samples`]):
/// `per_step[k][s]` is the share of samples inside obstacle `k` at step `s + 1`, and
/// `per_obstacle[k]` the share that enter it at some step, raised by two standard errors
/// (`by_step[k][s]` likewise for the share that entered it by step `s + 1`).
fn sampled_path_risk(samples: &Samples, obstacles: &[Ellipsoid]) -> PathRisk {
    path_risk_of_counts(&obstacle_collisions(samples, obstacles), samples.count)
}

/// [`collisions`] of each obstacle.
fn obstacle_collisions(samples: &Samples, obstacles: &[Ellipsoid]) -> Vec<(Vec<usize>, Vec<usize>)> {
    use rayon::prelude::*;
    obstacles.par_iter().map(|o| collisions(samples, o)).collect()
}

/// [`sampled_path_risk`] from each obstacle's [`collisions`] among `count` samples.
fn path_risk_of_counts(counts: &[(Vec<usize>, Vec<usize>)], count: usize) -> PathRisk {
    let n = count as f64;
    let upper = |entered: usize| {
        let p = entered as f64 / n;
        (p + 2.0 * (p * (1.0 - p) / n).sqrt()).min(1.0)
    };
    let (per_step, by_step): (Vec<Vec<f64>>, Vec<Vec<f64>>) = counts
        .iter()
        .map(|(inside, first)| {
            let by_step = first
                .iter()
                .scan(0, |entered, &f| {
                    *entered += f;
                    Some(upper(*entered))
                })
                .collect();
            (inside.iter().map(|&c| c as f64 / n).collect(), by_step)
        })
        .unzip();
    let per_obstacle: Vec<f64> = by_step.iter().map(|b| b.last().copied().unwrap_or(0.0)).collect();
    let total = per_obstacle.iter().sum();
    PathRisk { per_step, per_obstacle, by_step, total }
}

/// A safety constraint: the nominal state at `step` must lie in the half-space
/// `normal^T x >= normal^T point`, intersected with the environment bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyConstraint {
    pub step: usize,
    pub obstacle: usize,
    /// Unit normal pointing away from the obstacle.
    pub normal: DVector<f64>,
    /// A point on the constraint's hyperplane: `boundary_point + sqrt(beta lambda_1) normal`.
    pub point: DVector<f64>,
    /// `x_k`, the point on the obstacle's boundary the constraint is built from.
    pub boundary_point: DVector<f64>,
    pub beta: f64,
    /// How `x_k` was found.
    pub construction: Construction,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Construction {
    /// Along the largest axis of the confidence ellipsoid, as the paper describes.
    LargestAxis,
    /// The largest axis through the mean misses the obstacle; the boundary point on the
    /// ray from the obstacle's centre through the mean is used instead, with the outward
    /// normal there.
    Radial,
    /// At the most likely collision point, with the obstacle's outward normal there.
    MostLikelyCollision,
    /// Not the validator's: a route constraint (see [`crate::planner::routes`]), the
    /// obstacle's tangent plane on the side a route passes it, with no offset.
    Route,
}

impl SafetyConstraint {
    /// Builds the safety constraint at the riskiest step ("Computing Safety
    /// Constraints"): from a boundary point `x_k` of the obstacle and a unit normal `n`
    /// pointing away from it, the hyperplane `n^T x = n^T (x_k + sqrt(beta lambda) n)`,
    /// where `lambda` is the variance along the direction used.
    pub fn compute(
        step: usize,
        obstacle_index: usize,
        g: &Gaussian,
        obstacle: &Ellipsoid,
        beta: f64,
        rule: SafetyDirection,
    ) -> Self {
        let built = match rule {
            SafetyDirection::LargestAxis => None,
            SafetyDirection::MostLikelyCollision => Self::most_likely_collision(g, obstacle),
        };
        let (boundary_point, normal, variance, construction) = built.unwrap_or_else(|| Self::largest_axis(g, obstacle));
        let point = &boundary_point + &normal * (beta * variance.max(0.0)).sqrt();
        SafetyConstraint { step, obstacle: obstacle_index, normal, point, boundary_point, beta, construction }
    }

    /// The paper's rule: `x_k` is the point of the obstacle's boundary closest to the mean
    /// along the largest axis `v_1` of the covariance; the hyperplane is perpendicular to
    /// `v_1`, `sqrt(beta lambda_1)` beyond `x_k` on the side away from the obstacle.
    fn largest_axis(g: &Gaussian, obstacle: &Ellipsoid) -> (DVector<f64>, DVector<f64>, f64, Construction) {
        let eig = SymmetricEigen::new(g.cov.clone());
        let i1 = eig.eigenvalues.imax();
        let lambda1 = eig.eigenvalues[i1];
        let v1: DVector<f64> = eig.eigenvectors.column(i1).into_owned();
        let mu = &g.mean;
        let inside = obstacle.contains(mu);
        match obstacle.line_crossings(mu, &v1) {
            Some((s1, s2)) if inside || s1 * s2 > 0.0 => {
                // The crossing nearest the mean. From outside both crossings lie on one side
                // and "away from the obstacle" points back past the mean; from inside it
                // points on through the nearest exit.
                let s = if s1.abs() <= s2.abs() { s1 } else { s2 };
                let direction = if inside { s.signum() } else { -s.signum() };
                let direction = if direction == 0.0 { 1.0 } else { direction };
                (mu + &v1 * s, &v1 * direction, lambda1, Construction::LargestAxis)
            }
            _ => {
                let (p, n) = if (mu - &obstacle.center).norm() > 0.0 {
                    obstacle.radial_boundary_point(mu)
                } else {
                    let (p, _) = obstacle.closest_boundary_point(mu);
                    let n = (&obstacle.shape * (&p - &obstacle.center)).normalize();
                    (p, n)
                };
                (p, n, lambda1, Construction::Radial)
            }
        }
    }

    /// The obstacle point nearest the mean in the metric of the covariance. In whitened
    /// coordinates `z = L^-1 (x - mu)` (`Sigma = L L^T`) the obstacle is another ellipsoid
    /// and that point is its closest point to the origin.
    fn most_likely_collision(
        g: &Gaussian,
        obstacle: &Ellipsoid,
    ) -> Option<(DVector<f64>, DVector<f64>, f64, Construction)> {
        let l = g.cov.clone().cholesky()?.l();
        let l_inv = l.clone().try_inverse()?;
        let whitened =
            Ellipsoid::from_matrix(&l_inv * (&obstacle.center - &g.mean), l.transpose() * &obstacle.shape * &l);
        let (z, _) = whitened.closest_boundary_point(&DVector::zeros(g.mean.len()));
        let x_k = &g.mean + &l * z;
        let normal = (&obstacle.shape * (&x_k - &obstacle.center)).normalize();
        let variance = normal.dot(&(&g.cov * &normal));
        Some((x_k, normal, variance, Construction::MostLikelyCollision))
    }

    /// The same constraint with its offset from the boundary point scaled by `scale`:
    /// `point = boundary_point + scale sqrt(beta lambda) normal`, which is the constraint
    /// built with `beta` replaced by `scale^2 beta` (the recorded `beta` says so).
    pub fn scaled(&self, scale: f64) -> Self {
        let point = &self.boundary_point + (&self.point - &self.boundary_point) * scale;
        SafetyConstraint { point, beta: self.beta * scale * scale, ..self.clone() }
    }

    /// How far the constraint lies beyond the obstacle, in words: its offset from the
    /// boundary point and the flow tube's spread along its normal that gave it, or that it
    /// is a route constraint. For the reason of an infeasible plan.
    pub fn clearance_note(&self) -> String {
        let offset = (&self.point - &self.boundary_point).norm();
        if self.construction == Construction::Route || self.beta <= 0.0 {
            return "the route's side of the obstacle".into();
        }
        format!(
            "{offset:.2} beyond the obstacle: sqrt(beta) = {:.2} times the flow tube's spread there, {:.2}",
            self.beta.sqrt(),
            offset / self.beta.sqrt()
        )
    }

    /// `normal^T point`: the constraint reads `normal^T x >= offset()`.
    pub fn offset(&self) -> f64 {
        self.normal.dot(&self.point)
    }

    pub fn is_satisfied_by(&self, x: &DVector<f64>) -> bool {
        self.normal.dot(x) >= self.offset() - 1e-9
    }
}

/// An independent check of a plan: the share of `count` rollouts of the stochastic model
/// (seeded apart from the validator) whose position is inside some obstacle at some step
/// `1..=T`. Unlike the validator's estimate it assumes neither Gaussian steps nor
/// independence across time. A rollout with a non-finite position counts as a collision:
/// nothing says where it is.
pub fn empirical_collision_rate<M: StochasticModel>(
    model: &M,
    start: &StartDistribution,
    controls: &[DVector<f64>],
    obstacles: &[Ellipsoid],
    count: usize,
    seed: u64,
) -> MonteCarloRate {
    use rayon::prelude::*;
    // Chunks bound the memory of 10^5+ rollouts; each chunk has its own derived seed.
    const CHUNK: usize = 10_000;
    let chunks = count.div_ceil(CHUNK);
    let hits: usize = (0..chunks)
        .map(|c| {
            let n = CHUNK.min(count - c * CHUNK);
            let s = model.sample(start, controls, n, crate::model::sample_seed(seed, c as u64));
            (0..n)
                .into_par_iter()
                .filter(|&i| {
                    (1..s.steps).any(|t| {
                        let p = s.at(i, t);
                        p.iter().any(|v| !v.is_finite()) || obstacles.iter().any(|o| o.contains_point(p))
                    })
                })
                .count()
        })
        .sum();
    MonteCarloRate { rate: hits as f64 / count as f64, hits, count }
}

/// A Monte Carlo estimate of a probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonteCarloRate {
    pub rate: f64,
    pub hits: usize,
    pub count: usize,
}

impl MonteCarloRate {
    /// Binomial standard error.
    pub fn std_error(&self) -> f64 {
        (self.rate * (1.0 - self.rate) / self.count as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// A Dubins car driving 2 m east in 20 steps, past one round obstacle at `(x, y)`.
    fn screened_validation(obstacle: [f64; 2], screening_samples: usize) -> Validation {
        let model = crate::model::dubins::DubinsCar { dt: 0.1, noise_v: (-0.2, 0.2), noise_theta: (-0.1, 0.1) };
        let obstacles = [Ellipsoid::planar(obstacle, [0.3, 0.3], 0.0)];
        let validator = Validator {
            model: &model,
            start: StartDistribution::Uniform { mean: DVector::zeros(2), halfwidth: DVector::from_element(2, 0.05) },
            obstacles: &obstacles,
            risk_bound: 0.05,
            samples: 4000,
            screening_samples,
            risk_method: RiskMethod::Exact,
            risk_estimate: RiskEstimate::Samples,
            seed: 7,
        };
        validator.validate(&vec![DVector::from_vec(vec![1.0, 0.0]); 20]).unwrap()
    }

    #[test]
    fn screening_judges_a_clearly_unsafe_candidate_from_its_first_samples() {
        let v = screened_validation([1.0, 0.0], 500);
        assert!(!v.safe);
        assert_eq!(v.samples, 500);
        assert!(v.risk.total > 0.5, "{}", v.risk.total);
    }

    #[test]
    fn screening_changes_nothing_near_or_below_the_bound() {
        // Far off the path: safe, so the verdict rests on every sample, as without screening.
        let (screened, full) = (screened_validation([1.0, 1.5], 500), screened_validation([1.0, 1.5], 0));
        assert!(screened.safe && full.safe);
        assert_eq!((screened.samples, full.samples), (4000, 4000));
        assert_eq!(screened.risk.total, full.risk.total);
        assert_eq!(screened.tube.steps[20].mean, full.tube.steps[20].mean);
    }

    /// The Dubins car with the positions of every `every`-th sample NaN from step 5 on: what a
    /// model with a NaN in its metadata or weights gives.
    struct Poisoned {
        car: crate::model::dubins::DubinsCar,
        every: usize,
    }

    impl StochasticModel for Poisoned {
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
            let mut s = self.car.sample(start, controls, count, seed);
            for i in (0..count).step_by(self.every) {
                for t in 5..s.steps {
                    let o = (i * s.steps + t) * s.dim;
                    s.data[o] = f64::NAN;
                }
            }
            s
        }
    }

    #[test]
    fn non_finite_samples_are_refused_not_counted_as_collision_free() {
        let model = Poisoned {
            car: crate::model::dubins::DubinsCar { dt: 0.1, noise_v: (-0.2, 0.2), noise_theta: (-0.1, 0.1) },
            every: 100,
        };
        // Right on the path: only the NaN samples (which "miss" it) could make this look safe.
        let obstacles = [Ellipsoid::planar([1.0, 0.0], [0.3, 0.3], 0.0)];
        let controls = vec![DVector::from_vec(vec![1.0, 0.0]); 20];
        for (estimate, screening) in
            [(RiskEstimate::Samples, 0), (RiskEstimate::Samples, 500), (RiskEstimate::FlowTube, 0)]
        {
            let validator = Validator {
                model: &model,
                start: StartDistribution::Uniform {
                    mean: DVector::zeros(2),
                    halfwidth: DVector::from_element(2, 0.05),
                },
                obstacles: &obstacles,
                risk_bound: 0.05,
                samples: 2000,
                screening_samples: screening,
                risk_method: RiskMethod::Exact,
                risk_estimate: estimate,
                seed: 7,
            };
            match validator.validate(&controls) {
                Err(RiskError::NonFiniteSamples { count, total, step }) => {
                    assert_eq!((count, step), (total.div_ceil(100), 5), "{estimate:?}")
                }
                other => panic!("{estimate:?}, screening {screening}: {other:?}"),
            }
        }
        // The independent check counts a rollout that is nowhere as a collision.
        let far = [Ellipsoid::planar([10.0, 10.0], [0.3, 0.3], 0.0)];
        let start = StartDistribution::Uniform { mean: DVector::zeros(2), halfwidth: DVector::from_element(2, 0.05) };
        let mc = empirical_collision_rate(&model, &start, &controls, &far, 1000, 3);
        assert_eq!(mc.hits, 10);
    }

    fn gaussian(mean: [f64; 2], cov: [f64; 4]) -> Gaussian {
        Gaussian { mean: DVector::from_column_slice(&mean), cov: DMatrix::from_row_slice(2, 2, &cov) }
    }

    #[test]
    fn largest_axis_construction_from_outside() {
        // Unit circle at the origin, mean at (-2, 0), covariance elongated along x.
        let o = Ellipsoid::planar([0.0, 0.0], [1.0, 1.0], 0.0);
        let g = gaussian([-2.0, 0.0], [0.04, 0.0, 0.0, 0.01]);
        let c = SafetyConstraint::compute(3, 0, &g, &o, 4.6, SafetyDirection::LargestAxis);
        assert_eq!(c.construction, Construction::LargestAxis);
        assert!((c.boundary_point[0] + 1.0).abs() < 1e-12 && c.boundary_point[1].abs() < 1e-12);
        // Away from the obstacle: towards -x, by sqrt(4.6 * 0.04).
        assert!((c.normal[0] + 1.0).abs() < 1e-12);
        assert!((c.point[0] - (-1.0 - (4.6f64 * 0.04).sqrt())).abs() < 1e-12);
        assert!(!c.is_satisfied_by(&g.mean.map(|v| v + 1.5)));
        assert!(c.is_satisfied_by(&g.mean));
    }

    #[test]
    fn largest_axis_construction_from_inside_exits_through_the_nearest_side() {
        let o = Ellipsoid::planar([0.0, 0.0], [1.0, 0.5], 0.0);
        let g = gaussian([0.0, 0.2], [0.01, 0.0, 0.0, 0.04]);
        let c = SafetyConstraint::compute(1, 0, &g, &o, 4.6, SafetyDirection::LargestAxis);
        assert_eq!(c.construction, Construction::LargestAxis);
        assert!((c.boundary_point[1] - 0.5).abs() < 1e-12);
        assert!((c.normal[1] - 1.0).abs() < 1e-12);
        assert!(!c.is_satisfied_by(&g.mean));
    }

    #[test]
    fn radial_fallback_when_the_largest_axis_misses() {
        let o = Ellipsoid::planar([0.0, 0.0], [1.0, 1.0], 0.0);
        // Mean above the circle, largest axis horizontal: the line misses.
        let g = gaussian([0.0, 2.0], [0.04, 0.0, 0.0, 0.01]);
        let c = SafetyConstraint::compute(1, 0, &g, &o, 4.6, SafetyDirection::LargestAxis);
        assert_eq!(c.construction, Construction::Radial);
        assert!((c.boundary_point[1] - 1.0).abs() < 1e-12);
        assert!((c.normal[1] - 1.0).abs() < 1e-12);
        assert!((c.offset() - (1.0 + (4.6f64 * 0.04).sqrt())).abs() < 1e-12);
    }

    #[test]
    fn most_likely_collision_point_is_tangent_and_faces_the_mean() {
        // Ellipse elongated along x, mean below it, covariance elongated along x too: the
        // paper's largest axis misses; the most likely collision point is straight above.
        let o = Ellipsoid::planar([0.0, 0.0], [1.0, 0.3], 0.0);
        let g = gaussian([0.0, -1.0], [0.09, 0.0, 0.0, 0.01]);
        let c = SafetyConstraint::compute(2, 0, &g, &o, 4.6, SafetyDirection::MostLikelyCollision);
        assert_eq!(c.construction, Construction::MostLikelyCollision);
        assert!(c.boundary_point[0].abs() < 1e-6 && (c.boundary_point[1] + 0.3).abs() < 1e-6);
        assert!((c.normal[1] + 1.0).abs() < 1e-6);
        // Offset by sqrt(beta) standard deviations along the normal (0.1 here).
        assert!((c.offset() - (0.3 + (4.6f64).sqrt() * 0.1)).abs() < 1e-6);
        assert!(c.is_satisfied_by(&g.mean));
    }

    #[test]
    fn most_likely_collision_matches_brute_force_on_a_rotated_case() {
        let o = Ellipsoid::planar([0.5, 0.25], [0.12, 0.06], 26.57f64.to_radians());
        let g = gaussian([0.7, 0.05], [0.004, 0.0015, 0.0015, 0.002]);
        let c = SafetyConstraint::compute(2, 0, &g, &o, 4.6, SafetyDirection::MostLikelyCollision);
        let inv = g.cov.clone().try_inverse().unwrap();
        let maha = |x: &DVector<f64>| (x - &g.mean).dot(&(&inv * (x - &g.mean)));
        let (len, dirs) = o.axes();
        let best = (0..20000)
            .map(|i| {
                let t = i as f64 / 20000.0 * std::f64::consts::TAU;
                &o.center + dirs.column(0) * (len[0] * t.cos()) + dirs.column(1) * (len[1] * t.sin())
            })
            .map(|x| maha(&x))
            .fold(f64::INFINITY, f64::min);
        assert!((maha(&c.boundary_point) - best).abs() < 1e-6 * best.max(1.0), "{} vs {best}", maha(&c.boundary_point));
    }

    /// The sampled estimate counts a sample once, at the step it first enters: by step `s` it is
    /// the share entered so far plus two standard errors, ending at the obstacle's risk.
    #[test]
    fn sampled_risk_by_step_counts_first_entries() {
        // Four samples of three steps (the start, then two), x per step on the line y = 0:
        // sample 0 is inside at steps 1 and 2, sample 1 at step 2 only, the others never.
        let data = [[5.0, 0.0, 0.0], [5.0, 5.0, 0.0], [5.0, 5.0, 5.0], [5.0, 5.0, 5.0]];
        let samples = Samples {
            count: 4,
            steps: 3,
            dim: 2,
            data: data.iter().flat_map(|s| s.iter().flat_map(|&x| [x, 0.0])).collect(),
        };
        let obstacles = [Ellipsoid::planar([0.0, 0.0], [0.5, 0.5], 0.0)];
        let r = sampled_path_risk(&samples, &obstacles);
        let upper = |p: f64| p + 2.0 * (p * (1.0 - p) / 4.0).sqrt();
        assert_eq!(r.per_step[0], vec![0.25, 0.5], "inside at each step");
        assert!((r.by_step[0][0] - upper(0.25)).abs() < 1e-12, "{:?}", r.by_step);
        assert!((r.by_step[0][1] - upper(0.5)).abs() < 1e-12, "{:?}", r.by_step);
        assert_eq!(r.by_step[0][1], r.per_obstacle[0]);
    }

    /// A validation whose risk is `per_step` (its tube is not used by [`Validation::risky`]).
    fn with_risk(per_step: Vec<Vec<f64>>) -> Validation {
        Validation {
            tube: FlowTube { steps: Vec::new() },
            risk: PathRisk::of_independent_steps(per_step),
            sampled_risk: None,
            safe: false,
            samples: 1,
            sample_time: Duration::ZERO,
            fit_time: Duration::ZERO,
            risk_time: Duration::ZERO,
        }
    }

    #[test]
    fn every_risky_constrains_each_obstacle_that_binds_at_its_riskiest_steps() {
        // Obstacle 0 is passed over steps 1-5 (tube steps 2-6), obstacle 1 at one step, and
        // obstacle 2 stays within its share of delta = 0.09 (0.03 each).
        let v = with_risk(vec![
            vec![0.0, 0.05, 0.08, 0.1, 0.09, 0.07, 0.02],
            vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.07, 0.0],
            vec![0.0, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]);
        // Riskiest first: obstacle 0 at its peak (tube step 4) and at the steps at least half
        // as risky that are not next to one taken (tube steps 6 and 2; 3 and 5 are next to 4),
        // and obstacle 1 at its one step.
        assert_eq!(v.risky(0.09), vec![(0, 4), (0, 6), (1, 6), (0, 2)]);
        // The paper's rule picks the first of them only.
        assert_eq!(v.riskiest(), Some((0, 4)));
        // Nothing over its share: the riskiest alone.
        let low = with_risk(vec![vec![0.0, 0.01], vec![0.02, 0.0]]);
        assert_eq!(low.risky(0.09), vec![(1, 1)]);
    }

    #[test]
    fn larger_beta_pushes_the_constraint_further() {
        let o = Ellipsoid::planar([0.0, 0.0], [1.0, 1.0], 0.0);
        let g = gaussian([-2.0, 0.0], [0.04, 0.0, 0.0, 0.01]);
        let a = SafetyConstraint::compute(1, 0, &g, &o, 4.6, SafetyDirection::LargestAxis);
        let b = SafetyConstraint::compute(1, 0, &g, &o, 9.2, SafetyDirection::LargestAxis);
        assert!(b.offset() > a.offset());
    }

    #[test]
    fn scaling_the_offset_is_building_with_a_scaled_beta() {
        let o = Ellipsoid::planar([0.0, 0.0], [1.0, 1.0], 0.0);
        let g = gaussian([-2.0, 0.3], [0.04, 0.01, 0.01, 0.02]);
        for rule in [SafetyDirection::LargestAxis, SafetyDirection::MostLikelyCollision] {
            let c = SafetyConstraint::compute(1, 0, &g, &o, 9.2, rule);
            let half = SafetyConstraint::compute(1, 0, &g, &o, 9.2 * 0.25, rule);
            let s = c.scaled(0.5);
            assert!((s.point - &half.point).norm() < 1e-12 && (s.beta - half.beta).abs() < 1e-12);
            assert!((c.scaled(1.0).point - &c.point).norm() < 1e-15 && c.scaled(1.0).beta == c.beta);
            // Scale 0 puts the hyperplane through the boundary point.
            assert!((c.scaled(0.0).offset() - c.normal.dot(&c.boundary_point)).abs() < 1e-12);
        }
    }
}
