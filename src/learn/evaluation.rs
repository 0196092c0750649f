//! What `laplass eval-model` measures, and the noise calibration training ends with.
//!
//! - Prediction errors of the accurate model and the latent linear model next to the two
//!   baselines of [`super::baselines`], fitted on the same train split, at the same model
//!   step, on the test split at 1, 10 and 50 model steps.
//! - Calibration: from each start, many sampled predictions of the position `k` steps ahead;
//!   a Gaussian fitted to them defines the predicted 90 % region (Mahalanobis distance below
//!   the chi-square quantile with 3 degrees of freedom); the share of true positions inside
//!   is what a well-calibrated model gets to 90 %. The position, because that is what the
//!   validator's flow tube is fitted to and what obstacles are checked against.

use nalgebra::{Matrix3, Vector3};

use super::baselines::{evaluate, Arx, BaselineError, ConstantVelocity, HORIZONS};
use super::dataset::{Dataset, Split};
use super::model::{Calibration, Dynamics, Evaluation, LearnedModel, MeanPredictor};

/// Chi-square quantile, 3 degrees of freedom, probability 0.9: a squared Mahalanobis distance
/// below it is inside a 3-D Gaussian's 90 % region.
pub const CHI2_3_090: f64 = 6.251_388_631_170_325;
/// Sampled predictions per start.
const SAMPLES_PER_START: usize = 100;
/// Starts used at most (evenly spread over the split), bounding the cost of one calibration.
const MAX_STARTS: usize = 600;

/// Share of true positions `steps` model steps ahead inside the predicted 90 % region, on
/// `split` of `data` (already at the model's step).
pub fn calibration(
    model: &LearnedModel,
    data: &Dataset,
    split: Split,
    steps: usize,
    seed: u64,
) -> Result<Calibration, BaselineError> {
    let predictions = Predictions::sample(model, data, split, steps, seed)?;
    Ok(predictions.calibration(model, model.meta.process_noise, model.meta.walk_decay()))
}

/// The sampled predictions of a calibration, kept before the process noise's walk: the
/// networks' part of the work, done once while [`fit_noise`] tries walks.
struct Predictions {
    steps: usize,
    seed: u64,
    /// (start state, the true position `steps` later), evenly spread over the split
    starts: Vec<(Vec<f64>, [f64; 3])>,
    /// [`LearnedModel::sample_channels`] of [`SAMPLES_PER_START`] rows per start
    decoded: Vec<f64>,
}

impl Predictions {
    fn sample(
        model: &LearnedModel,
        data: &Dataset,
        split: Split,
        steps: usize,
        seed: u64,
    ) -> Result<Self, BaselineError> {
        let layout = model.layout();
        let control = data.config.control;
        // (start state, the controls that followed, the true position `steps` later)
        type Start = (Vec<f64>, Vec<Vec<f64>>, [f64; 3]);
        let mut starts: Vec<Start> = Vec::new();
        for seg in data.segments(split) {
            let n = seg.samples.len();
            for t in 0..n.saturating_sub(steps) {
                let controls = seg.samples[t..t + steps].iter().map(|s| s.control(control)).collect();
                let truth = layout.position(&seg.samples[t + steps].state(layout));
                starts.push((seg.samples[t].state(layout), controls, truth));
            }
        }
        if starts.is_empty() {
            return Err(BaselineError::NoStarts { split, horizon: steps });
        }
        let stride = starts.len().div_ceil(MAX_STARTS);
        let starts: Vec<_> = starts.into_iter().step_by(stride).collect();
        let x0s: Vec<&[f64]> =
            starts.iter().flat_map(|s| std::iter::repeat_n(s.0.as_slice(), SAMPLES_PER_START)).collect();
        let us: Vec<&[Vec<f64>]> =
            starts.iter().flat_map(|s| std::iter::repeat_n(s.1.as_slice(), SAMPLES_PER_START)).collect();
        let decoded = model.sample_channels(&x0s, &us, 0, seed);
        Ok(Predictions { steps, seed, starts: starts.into_iter().map(|(x0, _, truth)| (x0, truth)).collect(), decoded })
    }

    /// The calibration of these predictions with a walk of step `sigma` and decay `decay`.
    fn calibration(&self, model: &LearnedModel, sigma: f64, decay: f64) -> Calibration {
        let steps = self.steps;
        let x0s: Vec<&[f64]> =
            self.starts.iter().flat_map(|s| std::iter::repeat_n(s.0.as_slice(), SAMPLES_PER_START)).collect();
        let pos = model.walk_and_integrate(&x0s, self.decoded.clone(), 0, self.seed, sigma, decay);
        let per_row = (steps + 1) * 3;
        let mut inside = 0;
        for (i, (_, truth)) in self.starts.iter().enumerate() {
            let end = |j: usize| {
                let o = (i * SAMPLES_PER_START + j) * per_row + steps * 3;
                Vector3::new(pos[o], pos[o + 1], pos[o + 2])
            };
            let mean = (0..SAMPLES_PER_START).map(end).sum::<Vector3<f64>>() / SAMPLES_PER_START as f64;
            let mut cov = Matrix3::zeros();
            for j in 0..SAMPLES_PER_START {
                let d = end(j) - mean;
                cov += d * d.transpose();
            }
            cov /= (SAMPLES_PER_START - 1) as f64;
            let d = Vector3::from(*truth) - mean;
            // a degenerate spread holds nothing but its mean: count it as outside
            if let Some(ch) = cov.cholesky() {
                if d.dot(&ch.solve(&d)) <= CHI2_3_090 {
                    inside += 1;
                }
            }
        }
        Calibration {
            steps,
            level: 0.9,
            share: inside as f64 / self.starts.len() as f64,
            starts: self.starts.len(),
            samples_per_start: SAMPLES_PER_START,
        }
    }
}

/// Horizons [model steps] at which the process noise is calibrated: 1 s, where the process
/// noise starts to dominate the encoders' spread, and 3 s, a planning horizon. A tube too
/// narrow at the horizon's end would make the validator's risk too small where the vehicle
/// is least certain; one too wide makes plans detour for risk that is not there.
pub const PROCESS_NOISE_HORIZONS: [usize; 2] = [10, 30];

/// The most damping [`fit_noise`] tries: the walk keeping this share of itself per step.
const MIN_WALK_DECAY: f64 = 0.5;

/// Fits the noise parameters on `split` of `data` (at the model's step): the encoder noise
/// scale for the 1-step share, then the process noise, a walk of the velocity (see
/// [`super::kinematics::Kinematics::add_walk`]), for the shares at both
/// [`PROCESS_NOISE_HORIZONS`], all to at least 90 %. Each share grows with its parameter
/// (the same draws are used at every trial), so each is a bisection. The walk begins after
/// the first step, so the noise scale is fitted first and alone, and the networks run once
/// per horizon while the walk is fitted ([`Predictions`]).
///
/// The walk has two parameters: its step `sigma` and its decay. For a decay, `sigma` is the
/// smallest that gives 90 % at 10 steps. An undamped walk's spread grows as `t^1.5`, which
/// for the embedded vehicle held 98.7 % of the held-out 30-step positions once the 10-step
/// share was met: the vehicle's controller pulls disturbances back. So the decay is the
/// smallest in `[MIN_WALK_DECAY, 1]` whose fitted walk still gives 90 % at 30 steps too
/// (the 30-step share falls as the walk is damped). Where even the undamped walk falls
/// short there, it stays undamped and `sigma` grows until both are met.
pub fn fit_noise(model: &mut LearnedModel, data: &Dataset, seed: u64) -> Result<(), BaselineError> {
    model.meta.process_noise = 0.0;
    model.meta.process_noise_decay = None;
    model.meta.noise_scale = bisect_log(1e-3, 1e3, |v| {
        model.meta.noise_scale = v;
        Ok(calibration(model, data, Split::Validation, 1, seed)?.share)
    })?;
    let [short, long] = PROCESS_NOISE_HORIZONS.map(|k| Predictions::sample(model, data, Split::Validation, k, seed));
    let walk = fit_walk(model, &short?, &long?)?;
    model.meta.process_noise = walk.sigma;
    model.meta.process_noise_decay = (walk.decay < 1.0).then_some(walk.decay);
    Ok(())
}

/// The process noise walk: its step [m/s] and the share of itself it keeps a step.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Walk {
    sigma: f64,
    decay: f64,
}

/// The walk for the predictions at the two [`PROCESS_NOISE_HORIZONS`] (see [`fit_noise`]).
fn fit_walk(model: &LearnedModel, short: &Predictions, long: &Predictions) -> Result<Walk, BaselineError> {
    let share = |at: &Predictions, sigma: f64, decay: f64| at.calibration(model, sigma, decay).share;
    // The smallest sigma with 90 % at `at`'s horizon for `decay` (0 if none is needed).
    let fit_sigma = |at: &Predictions, decay: f64| -> Result<f64, BaselineError> {
        if share(at, 0.0, decay) >= 0.9 {
            return Ok(0.0);
        }
        bisect_log(1e-4, 1e1, |v| Ok(share(at, v, decay)))
    };
    let sigma = fit_sigma(short, 1.0)?;
    if sigma == 0.0 || share(long, sigma, 1.0) < 0.9 {
        // The encoders' spread covers 1 s, or even the undamped walk falls short at the
        // longer horizon: an undamped walk fitted there.
        return Ok(Walk { sigma: fit_sigma(long, 1.0)?, decay: 1.0 });
    }
    most_damped_walk(sigma, |decay| {
        let sigma = fit_sigma(short, decay)?;
        Ok((share(long, sigma, decay), Walk { sigma, decay }))
    })
}

/// Damps the walk as far as the longer horizon allows: `long_share(decay)` gives, for a
/// decay in `[MIN_WALK_DECAY, 1]`, the share at the longer horizon and the walk whose sigma
/// is refitted at the shorter one; the share rises with the decay. The undamped walk
/// (`undamped_sigma`, decay 1) meets the longer horizon.
fn most_damped_walk<E>(
    undamped_sigma: f64,
    mut long_share: impl FnMut(f64) -> Result<(f64, Walk), E>,
) -> Result<Walk, E> {
    let (mut lo, mut hi, mut best) = (MIN_WALK_DECAY, 1.0, Walk { sigma: undamped_sigma, decay: 1.0 });
    let (at_lo, walk_lo) = long_share(lo)?;
    if at_lo >= 0.9 {
        (hi, best) = (lo, walk_lo);
    }
    while hi - lo > 0.005 {
        let mid = 0.5 * (lo + hi);
        let (at_mid, walk_mid) = long_share(mid)?;
        if at_mid >= 0.9 {
            (hi, best) = (mid, walk_mid);
        } else {
            lo = mid;
        }
    }
    Ok(best)
}

/// The smallest `v` in `[lo, hi]` (to about 2 %) with `share(v) >= 0.9`, `hi` if none is.
fn bisect_log(
    lo: f64,
    hi: f64,
    mut share: impl FnMut(f64) -> Result<f64, BaselineError>,
) -> Result<f64, BaselineError> {
    let (mut lo, mut hi) = (lo.ln(), hi.ln());
    if share(hi.exp())? < 0.9 {
        return Ok(hi.exp());
    }
    while hi - lo > 0.02 {
        let mid = 0.5 * (lo + hi);
        if share(mid.exp())? < 0.9 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(hi.exp())
}

/// Everything `laplass eval-model` reports, on the test split of `data` (the 10 ms dataset,
/// built with the model's dataset settings), the ARX baseline fitted on its train split.
pub fn evaluate_model(model: &LearnedModel, data: &Dataset, seed: u64) -> Result<Evaluation, BaselineError> {
    evaluate_model_on(model, data, data, seed)
}

/// [`evaluate_model`] on the test split of `test`, with the ARX baseline fitted on the train
/// split of `fit`: for flights the model was not trained on (see [`Dataset::held_out`]),
/// `fit` is the model's own training data.
pub fn evaluate_model_on(
    model: &LearnedModel,
    fit: &Dataset,
    test: &Dataset,
    seed: u64,
) -> Result<Evaluation, BaselineError> {
    let steps = model.meta.grid_steps_per_step;
    let coarse = test.with_model_step(steps);
    let layout = model.layout();
    let arx = Arx::fit(&fit.with_model_step(steps), layout, Arx::DEFAULT_RIDGE)?;
    let cv = ConstantVelocity::new(layout, coarse.dt_s());
    Ok(Evaluation {
        accurate: evaluate(&MeanPredictor { model, dynamics: Dynamics::Accurate }, &coarse, Split::Test, &HORIZONS)?,
        latent_linear: evaluate(&MeanPredictor { model, dynamics: Dynamics::Linear }, &coarse, Split::Test, &HORIZONS)?,
        arx: evaluate(&arx, &coarse, Split::Test, &HORIZONS)?,
        constant_velocity: evaluate(&cv, &coarse, Split::Test, &HORIZONS)?,
        calibration: [1, PROCESS_NOISE_HORIZONS[0], PROCESS_NOISE_HORIZONS[1]]
            .into_iter()
            .map(|k| calibration(model, &coarse, Split::Test, k, seed))
            .collect::<Result<_, _>>()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The damped walk's search, on a share that rises with the decay and crosses 90 % at
    /// 0.8: it returns the walk that `long_share` fitted there, sigma and decay each in its
    /// own place (a swapped pair once gave a model a walk of 0.99 m/s per step that kept
    /// 0.05 of itself).
    #[test]
    fn most_damped_walk_keeps_the_least_decay_that_meets_the_long_horizon() {
        let sigma_for = |decay: f64| 0.05 / decay;
        let walk =
            most_damped_walk::<()>(0.05, |decay| Ok((0.7 + 0.25 * decay, Walk { sigma: sigma_for(decay), decay })))
                .unwrap();
        assert!((walk.decay - 0.8).abs() < 0.01, "{walk:?}");
        assert!(walk.decay >= 0.8 - 1e-12, "the share there is at least 90 %: {walk:?}");
        assert_eq!(walk.sigma, sigma_for(walk.decay));
        // Met already at the most damping tried: that walk.
        let walk = most_damped_walk::<()>(0.05, |decay| Ok((0.95, Walk { sigma: sigma_for(decay), decay }))).unwrap();
        assert_eq!(walk, Walk { sigma: sigma_for(MIN_WALK_DECAY), decay: MIN_WALK_DECAY });
        // Met only undamped: the undamped walk.
        let walk = most_damped_walk::<()>(0.05, |decay| Ok((0.5, Walk { sigma: sigma_for(decay), decay }))).unwrap();
        assert_eq!(walk, Walk { sigma: 0.05, decay: 1.0 });
    }
}
