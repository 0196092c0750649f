//! Reference models for learned dynamics, and the k-step evaluation they are compared with.
//!
//! A learned model is only worth having if it beats simple models fitted on the same data, so
//! `laplass eval-model` reports these two beside it:
//!
//! - [`Arx`]: linear least squares `x_{t+1} = A x_t + B u_t + c`, fitted on the train split.
//!   It is fitted in normalised coordinates (every channel mean 0, std 1 over the train split)
//!   and as the increment `x_{t+1} - x_t = (A - I) x_t + B u_t + c`, with a ridge penalty
//!   `λ·n·‖[A - I, B]‖²` (`λ` = [`Arx::DEFAULT_RIDGE`] = 1e-6, n the number of train pairs; `c`
//!   is not penalised). Normalising makes one `λ` mean the same for every channel; fitting the
//!   increment makes the penalty shrink towards "the state stays", not towards "the state
//!   jumps to 0". The penalty is light: it only fixes the directions the data hardly excite
//!   (such as combinations of quaternion components near the unit-norm constraint).
//! - [`ConstantVelocity`]: position advanced by the current velocity, every other channel held.
//!   With the full state the velocity is the state's own; the 6-D pose has none, so it is the
//!   backward difference of the last two poses (the only causal estimate a pose gives).
//!
//! Both roll out k steps from a test state with the true controls. [`evaluate`] does that from
//! every test step that has a previous step and k steps after it inside its segment, and
//! reports for k = 1, 10, 50 the **RMS** position error [m] and RMS attitude error [deg]
//! (the geodesic angle between true and predicted attitude), and the medians beside them. RMS
//! is the headline because it matches the squared-error losses the models are trained on and
//! does not hide the occasional large miss a planner must survive; the median shows the
//! typical case.
//!
//! Caveat for the full state: its velocity and body rates are central differences, so they use
//! the pose one step ahead. 1-step predictions from it are optimistic for every model alike.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::dataset::{Dataset, Normalization, Segment, Split};
use blackbird::frames::attitude_error_rad;
use laplass_problem::layout::StateLayout;

/// The horizons `laplass eval-model` reports, in steps of the dataset's grid.
pub const HORIZONS: [usize; 4] = [1, 10, 30, 50];

/// A dynamics model that can be rolled out from a state with given controls.
pub trait Predictor {
    /// Short name for reports.
    fn name(&self) -> String;
    /// The state layout it reads and writes.
    fn layout(&self) -> StateLayout;
    /// States `x_{t+1} .. x_{t+k}` (physical units) from `x_t`, with `prev` = `x_{t-1}` and
    /// `controls` = `u_t .. u_{t+k-1}` (physical units of the model's control layout).
    fn rollout(&self, prev: &[f64], x0: &[f64], controls: &[Vec<f64>]) -> Vec<Vec<f64>>;
    /// [`Predictor::rollout`] of many starts at once; models that batch (the networks)
    /// override it.
    fn rollout_batch(&self, starts: &[RolloutStart<'_>]) -> Vec<Vec<Vec<f64>>> {
        starts.iter().map(|s| self.rollout(s.prev, s.x0, s.controls)).collect()
    }
}

/// The arguments of one [`Predictor::rollout`].
#[derive(Debug, Clone, Copy)]
pub struct RolloutStart<'a> {
    pub prev: &'a [f64],
    pub x0: &'a [f64],
    pub controls: &'a [Vec<f64>],
}

/// Why a baseline could not be fitted or evaluated.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error(
        "the train split has {pairs} transitions for a {params}-parameter-per-channel ARX fit; load a longer flight"
    )]
    TooFewPairs { pairs: usize, params: usize },
    #[error("the ARX normal equations are not positive definite even with the ridge term; the train data are degenerate (check for constant or non-finite channels)")]
    Singular,
    #[error("no {split:?} segment is long enough for a {horizon}-step prediction (it needs {horizon} steps plus one before the start); use a longer flight or a shorter horizon")]
    NoStarts { split: Split, horizon: usize },
}

/// Linear ARX model in normalised coordinates (see the module docs).
#[derive(Debug, Clone)]
pub struct Arx {
    pub layout: StateLayout,
    pub normalization: Normalization,
    /// State matrix, normalised coordinates (`dim x dim`).
    pub a: DMatrix<f64>,
    /// Control matrix, normalised coordinates (`dim x 4`).
    pub b: DMatrix<f64>,
    /// Offset, normalised coordinates.
    pub c: DVector<f64>,
    /// Ridge weight `λ` used.
    pub ridge: f64,
    /// Number of train transitions fitted.
    pub train_pairs: usize,
    /// RMS one-step residual on the train split, per channel, normalised units.
    pub train_rms_residual: Vec<f64>,
}

impl Arx {
    /// Light ridge weight, relative to the number of pairs (unit-variance regressors).
    pub const DEFAULT_RIDGE: f64 = 1e-6;

    /// Fits on the train split's consecutive pairs (never across a segment boundary).
    pub fn fit(data: &Dataset, layout: StateLayout, ridge: f64) -> Result<Arx, BaselineError> {
        let norm = data.normalization(layout);
        let dx = layout.dim();
        let control = data.config.control;
        let du = control.dim();
        let p = dx + du + 1;
        let mut gram = DMatrix::<f64>::zeros(p, p);
        let mut rhs = DMatrix::<f64>::zeros(p, dx);
        let mut pairs = 0usize;
        let mut phi = DVector::<f64>::zeros(p);
        let mut y = DVector::<f64>::zeros(dx);
        let transitions = |seg: &Segment| {
            let z: Vec<(Vec<f64>, Vec<f64>)> = seg
                .samples
                .iter()
                .map(|s| (norm.normalize_state(&s.state(layout)), norm.normalize_control(&s.control(control))))
                .collect();
            z
        };
        for seg in data.segments(Split::Train) {
            let z = transitions(seg);
            for w in z.windows(2) {
                let ((x0, u0), (x1, _)) = (&w[0], &w[1]);
                regressor(&mut phi, x0, u0);
                for i in 0..dx {
                    y[i] = x1[i] - x0[i];
                }
                gram.ger(1.0, &phi, &phi, 1.0);
                rhs.ger(1.0, &phi, &y, 1.0);
                pairs += 1;
            }
        }
        if pairs < 2 * p {
            return Err(BaselineError::TooFewPairs { pairs, params: p });
        }
        for i in 0..p - 1 {
            gram[(i, i)] += ridge * pairs as f64;
        }
        let chol = gram.cholesky().ok_or(BaselineError::Singular)?;
        let theta = chol.solve(&rhs); // p x dx: y^T = phi^T theta
        let mut a = theta.rows(0, dx).transpose();
        for i in 0..dx {
            a[(i, i)] += 1.0;
        }
        let b = theta.rows(dx, du).transpose();
        let c = theta.row(p - 1).transpose();
        let mut arx = Arx {
            layout,
            normalization: norm.clone(),
            a,
            b,
            c,
            ridge,
            train_pairs: pairs,
            train_rms_residual: vec![0.0; dx],
        };
        // one-step residuals on train, for the report (and a check that the fit is sane)
        let mut ss = vec![0.0; dx];
        for seg in data.segments(Split::Train) {
            let z = transitions(seg);
            for w in z.windows(2) {
                let pred = arx.step_normalized(&w[0].0, &w[0].1);
                for i in 0..dx {
                    ss[i] += (pred[i] - w[1].0[i]).powi(2);
                }
            }
        }
        arx.train_rms_residual = ss.iter().map(|s| (s / pairs as f64).sqrt()).collect();
        Ok(arx)
    }

    /// One step in normalised coordinates.
    pub fn step_normalized(&self, z: &[f64], v: &[f64]) -> Vec<f64> {
        let z = DVector::from_column_slice(z);
        let v = DVector::from_column_slice(v);
        let next = &self.a * z + &self.b * v + &self.c;
        next.as_slice().to_vec()
    }

    /// One step in physical units.
    pub fn step(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        let n = &self.normalization;
        n.denormalize_state(&self.step_normalized(&n.normalize_state(x), &n.normalize_control(u)))
    }
}

fn regressor(phi: &mut DVector<f64>, x: &[f64], u: &[f64]) {
    let dx = x.len();
    phi.rows_mut(0, dx).copy_from_slice(x);
    phi.rows_mut(dx, u.len()).copy_from_slice(u);
    phi[dx + u.len()] = 1.0;
}

impl Predictor for Arx {
    fn name(&self) -> String {
        "arx".into()
    }
    fn layout(&self) -> StateLayout {
        self.layout
    }
    fn rollout(&self, _prev: &[f64], x0: &[f64], controls: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let n = &self.normalization;
        let mut z = n.normalize_state(x0);
        let mut out = Vec::with_capacity(controls.len());
        for u in controls {
            z = self.step_normalized(&z, &n.normalize_control(u));
            out.push(n.denormalize_state(&z));
        }
        out
    }
}

/// Constant-velocity extrapolation (see the module docs).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ConstantVelocity {
    pub layout: StateLayout,
    /// Grid step [s].
    pub dt_s: f64,
}

impl ConstantVelocity {
    pub fn new(layout: StateLayout, dt_s: f64) -> Self {
        ConstantVelocity { layout, dt_s }
    }
}

impl Predictor for ConstantVelocity {
    fn name(&self) -> String {
        "constant_velocity".into()
    }
    fn layout(&self) -> StateLayout {
        self.layout
    }
    fn rollout(&self, prev: &[f64], x0: &[f64], controls: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let v: [f64; 3] = match self.layout.velocity_channels() {
            Some(ch) => ch.map(|c| x0[c]),
            None => [0, 1, 2].map(|i| (x0[i] - prev[i]) / self.dt_s),
        };
        (1..=controls.len())
            .map(|k| {
                let mut x = x0.to_vec();
                for i in 0..3 {
                    x[i] += v[i] * self.dt_s * k as f64;
                }
                x
            })
            .collect()
    }
}

/// Errors of k-step predictions over a split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonError {
    /// Steps ahead.
    pub steps: usize,
    /// The same in seconds.
    pub seconds: f64,
    /// RMS Euclidean position error [m].
    pub position_rms_m: f64,
    /// Median Euclidean position error [m].
    pub position_median_m: f64,
    /// RMS attitude error [deg] (geodesic angle).
    pub attitude_rms_deg: f64,
    /// Median attitude error [deg].
    pub attitude_median_deg: f64,
}

/// One model's errors at every horizon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelEvaluation {
    pub model: String,
    pub layout: StateLayout,
    pub split: Split,
    /// Number of start states (the same for every horizon).
    pub starts: usize,
    pub horizons: Vec<HorizonError>,
}

impl ModelEvaluation {
    /// The entry for `steps`, if evaluated.
    pub fn at(&self, steps: usize) -> Option<&HorizonError> {
        self.horizons.iter().find(|h| h.steps == steps)
    }
}

/// Rolls `model` out from every usable step of `split` and measures the errors at `horizons`.
/// A start t needs t-1 (for causal velocity estimates) and t + max(horizons) in its segment, so
/// every horizon is measured on the same starts.
pub fn evaluate(
    model: &dyn Predictor,
    data: &Dataset,
    split: Split,
    horizons: &[usize],
) -> Result<ModelEvaluation, BaselineError> {
    let layout = model.layout();
    let kmax = horizons.iter().copied().max().unwrap_or(0);
    let mut pos: Vec<Vec<f64>> = vec![Vec::new(); horizons.len()];
    let mut att: Vec<Vec<f64>> = vec![Vec::new(); horizons.len()];
    let mut starts = 0;
    for seg in data.segments(split) {
        let n = seg.samples.len();
        if n < kmax + 2 {
            continue;
        }
        let xs: Vec<Vec<f64>> = seg.samples.iter().map(|s| s.state(layout)).collect();
        let us: Vec<Vec<f64>> = seg.samples.iter().map(|s| s.control(data.config.control)).collect();
        let args: Vec<RolloutStart> =
            (1..n - kmax).map(|t| RolloutStart { prev: &xs[t - 1], x0: &xs[t], controls: &us[t..t + kmax] }).collect();
        for (t, pred) in (1..n - kmax).zip(model.rollout_batch(&args)) {
            for (h, &k) in horizons.iter().enumerate() {
                let (p, truth) = (&pred[k - 1], &xs[t + k]);
                let (pp, pt) = (layout.position(p), layout.position(truth));
                let e = ((pp[0] - pt[0]).powi(2) + (pp[1] - pt[1]).powi(2) + (pp[2] - pt[2]).powi(2)).sqrt();
                pos[h].push(e);
                att[h].push(attitude_error_rad(layout.attitude(p), layout.attitude(truth)).to_degrees());
            }
            starts += 1;
        }
    }
    if starts == 0 {
        return Err(BaselineError::NoStarts { split, horizon: kmax });
    }
    let horizons = horizons
        .iter()
        .enumerate()
        .map(|(h, &k)| HorizonError {
            steps: k,
            seconds: k as f64 * data.dt_s(),
            position_rms_m: rms(&pos[h]),
            position_median_m: median(&mut pos[h]),
            attitude_rms_deg: rms(&att[h]),
            attitude_median_deg: median(&mut att[h]),
        })
        .collect();
    Ok(ModelEvaluation { model: model.name(), layout, split, starts, horizons })
}

/// Both baselines of one layout, fitted on train and evaluated on test at [`HORIZONS`].
#[derive(Debug, Clone, Serialize)]
pub struct BaselineReport {
    pub layout: StateLayout,
    pub arx: ModelEvaluation,
    pub constant_velocity: ModelEvaluation,
    /// The fitted ARX model's train-split one-step RMS residual per channel (normalised).
    pub arx_train_rms_residual: Vec<f64>,
}

/// Fits the ARX model on train and evaluates both baselines on the test split.
pub fn evaluate_baselines(data: &Dataset, layout: StateLayout) -> Result<BaselineReport, BaselineError> {
    let arx = Arx::fit(data, layout, Arx::DEFAULT_RIDGE)?;
    let cv = ConstantVelocity::new(layout, data.dt_s());
    Ok(BaselineReport {
        layout,
        arx: evaluate(&arx, data, Split::Test, &HORIZONS)?,
        constant_velocity: evaluate(&cv, data, Split::Test, &HORIZONS)?,
        arx_train_rms_residual: arx.train_rms_residual.clone(),
    })
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// Median; NaN (a diverged prediction) sorts last, so it counts as the largest error.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap_or_else(|| a.is_nan().cmp(&b.is_nan())));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
