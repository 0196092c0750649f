//! The CPU inference path (`laplass::learn::inference`, [`Backend::Cpu`]) against tch
//! ([`Backend::Tch`]) on the committed model `models/blackbird-full`: the same draws give the
//! same rollouts, and the planner's calls the same values, to float tolerance.
//!
//! The two differ only in rounding: the products sum in another order and ELU's `e^x - 1` is a
//! polynomial here (within 2e-7 of the library's), both a few f32 ulps per layer, which the
//! 30 residual steps of a rollout carry forward: the largest position difference measured
//! here is about 7e-6 m (the f32 spacing of a coordinate of 10 m is 1e-6 m), of latent values
//! 4e-7. The tolerances, 1e-4 m and 1e-5, leave room for another machine's rounding (other
//! product kernels in libtorch) and are far below anything a plan could notice (the sampled
//! tubes are centimetres to metres wide) or any mistake in the draws would give.
//!
//! The embedded vehicle's model (`models/sim-quad`, of position targets) is sampled as the
//! vehicle is sent a plan, each row's control from its own state step by step: both paths
//! agree there too, and rows off the plan are pulled back to it.
//!
//! The tests skip, saying so, ONLY when the model they use is absent.

use blackbird::RotorSpeeds;
use laplass::learn::model::{Backend, LearnedModel, ModelMetadata};
use laplass::learn::networks::Architecture;
use laplass::model::{StartDistribution, StochasticModel};
use nalgebra::DVector;
use std::path::PathBuf;

/// Largest difference of sampled positions [m] the two paths may show.
const POSITION_TOLERANCE: f64 = 1e-4;
/// Largest difference of latent values, states and rotor speeds (relative to their size, at
/// least 1) the planner's calls may show.
const VALUE_TOLERANCE: f64 = 1e-5;

/// The committed model `models/NAME`, or `None`, saying so, when it is absent.
fn committed_model(name: &str) -> Option<LearnedModel> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models").join(name);
    if !dir.is_dir() {
        blackbird::fixtures::missing(
            &format!("the committed model {}", dir.display()),
            &format!("it is part of the repository: restore models/{name} from git"),
        );
        return None;
    }
    Some(LearnedModel::load(&dir).expect("the committed model loads"))
}

fn committed() -> Option<LearnedModel> {
    committed_model("blackbird-full")
}

/// `f` on both backends, the CPU one first; leaves the model on the CPU.
fn both<T>(m: &mut LearnedModel, f: impl Fn(&LearnedModel) -> T) -> (T, T) {
    m.set_backend(Backend::Cpu);
    let cpu = f(m);
    m.set_backend(Backend::Tch);
    let tch = f(m);
    m.set_backend(Backend::Cpu);
    (cpu, tch)
}

fn max_difference(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn max_relative_difference(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            assert_eq!(x.len(), y.len());
            x.iter().zip(y).map(|(x, y)| (x - y).abs() / x.abs().max(1.0))
        })
        .fold(0.0, f64::max)
}

/// A hover-ish start (the train mean, unit quaternion) and its spread: a few cm and cm/s.
fn start(m: &LearnedModel) -> StartDistribution {
    let n = &m.meta.normalization;
    let mut x0 = n.state_mean.clone();
    let q = &mut x0[6..10];
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.iter_mut().for_each(|v| *v /= norm);
    let mut halfwidth = DVector::zeros(x0.len());
    halfwidth.rows_mut(0, 6).fill(0.05);
    StartDistribution::Uniform { mean: DVector::from_vec(x0), halfwidth }
}

/// 30 steps of rotor speeds around the train mean, varied so that the controls matter.
fn controls(m: &LearnedModel, steps: usize) -> Vec<DVector<f64>> {
    let n = &m.meta.normalization;
    (0..steps)
        .map(|t| {
            DVector::from_iterator(
                4,
                n.control_mean
                    .iter()
                    .zip(&n.control_std)
                    .enumerate()
                    .map(|(k, (&mu, &s))| mu + 0.5 * s * ((t as f64 * 0.7 + k as f64).sin())),
            )
        })
        .collect()
}

#[test]
fn both_paths_sample_the_same_rollouts_of_the_committed_model() {
    let Some(mut m) = committed() else { return };
    let (start, us) = (start(&m), controls(&m, 30));
    let (cpu, tch) = both(&mut m, |m| m.sample(&start, &us, 200, 17));
    assert_eq!((cpu.count, cpu.steps, cpu.dim), (tch.count, tch.steps, tch.dim));
    let d = max_difference(&cpu.data, &tch.data);
    assert!(d < POSITION_TOLERANCE, "largest position difference {d} m");
    // the draws are the same ones: another seed moves the samples far more than the tolerance
    let other = m.sample(&start, &us, 200, 18);
    assert!(max_difference(&cpu.data, &other.data) > 100.0 * POSITION_TOLERANCE);
}

#[test]
fn a_range_of_rows_is_those_rows_of_the_whole_sample() {
    // the validator's full pass draws only the rows its screening pass has not: they must be
    // the same values as drawn in one batch, on either backend
    let Some(mut m) = committed() else { return };
    let (start, us) = (start(&m), controls(&m, 20));
    for backend in [Backend::Cpu, Backend::Tch] {
        m.set_backend(backend);
        let whole = m.sample(&start, &us, 300, 23);
        let (head, tail) = (m.sample_rows(&start, &us, 0..120, 23), m.sample_rows(&start, &us, 120..300, 23));
        assert_eq!(head.data, whole.rows(0..120).data, "{backend:?}");
        assert_eq!(tail.data, whole.rows(120..300).data, "{backend:?}");
        let mut joined = head;
        joined.append(tail);
        assert_eq!((joined.count, joined.data), (whole.count, whole.data), "{backend:?}");
    }
    m.set_backend(Backend::Cpu);
}

#[test]
fn both_paths_sample_the_same_rollouts_with_a_control_sequence_per_row() {
    let Some(mut m) = committed() else { return };
    let StartDistribution::Uniform { mean, .. } = start(&m);
    let sequences: Vec<Vec<RotorSpeeds>> =
        (0..40).map(|r| RotorSpeeds::sequence(&controls(&m, 10 + r % 3)[r % 3..])).collect();
    let x0s = vec![mean.as_slice(); sequences.len()];
    let us: Vec<&[RotorSpeeds]> = sequences.iter().map(|s| s.as_slice()).collect();
    let (cpu, tch) = both(&mut m, |m| m.sample_positions(&x0s, &us, 5));
    assert_eq!(cpu.len(), 40 * 11 * 3);
    let d = max_difference(&cpu, &tch);
    assert!(d < POSITION_TOLERANCE, "largest position difference {d} m");
}

#[test]
fn both_paths_agree_on_the_planners_calls() {
    let Some(mut m) = committed() else { return };
    let StartDistribution::Uniform { mean, .. } = start(&m);
    let x0 = mean.as_slice().to_vec();
    let rpm = RotorSpeeds::sequence(&controls(&m, 30));
    let ((z_cpu, zu_cpu), (z_tch, zu_tch)) = both(&mut m, |m| m.latent_mean_rollout(&x0, &rpm));
    assert_eq!(z_cpu.len(), 31);
    let close = |what: &str, a: &[Vec<f64>], b: &[Vec<f64>]| {
        let d = max_relative_difference(a, b);
        assert!(d < VALUE_TOLERANCE, "{what}: largest difference {d}");
    };
    close("latent mean rollout", &z_cpu, &z_tch);
    close("latent controls", &zu_cpu, &zu_tch);
    let steps = both(&mut m, |m| m.latent_steps(&z_cpu[..30], &zu_cpu));
    close("latent steps", &steps.0, &steps.1);
    let states = both(&mut m, |m| m.decode_states(&z_cpu));
    close("decoded states", &states.0, &states.1);
    let rpm_back = both(&mut m, |m| m.decode_controls(&zu_cpu));
    close("decoded controls", &rpm_back.0, &rpm_back.1);
    let encoded = both(&mut m, |m| m.encode_states(&[x0.as_slice()]));
    close("encoded states", &encoded.0, &encoded.1);
    let encoded_u = both(&mut m, |m| m.encode_controls(&rpm));
    close("encoded controls", &encoded_u.0, &encoded_u.1);
}

/// An untrained model of another shape (3 hidden layers of 37: more layers than the committed
/// model's, a width no product kernel divides) with the committed model's normalisation.
#[test]
fn both_paths_agree_on_an_untrained_model_of_another_shape() {
    let Some(m) = committed() else { return };
    let mut meta: ModelMetadata = m.meta.clone();
    meta.architecture = Architecture { layers: 3, width: 37, ..meta.architecture };
    let mut m = LearnedModel::untrained(meta);
    assert_eq!(m.backend(), Backend::Cpu, "without a GPU the CPU path is the default");
    let (start, us) = (start(&m), controls(&m, 12));
    let (cpu, tch) = both(&mut m, |m| m.sample(&start, &us, 100, 3));
    let d = max_difference(&cpu.data, &tch.data);
    assert!(d < POSITION_TOLERANCE, "largest position difference {d} m");
    let z = m.encode_states(&[start_mean(&start)]);
    let decoded = both(&mut m, |m| m.decode_states(&z));
    let d = max_relative_difference(&decoded.0, &decoded.1);
    assert!(d < VALUE_TOLERANCE, "decoded states: largest difference {d}");
}

fn start_mean(s: &StartDistribution) -> &[f64] {
    let StartDistribution::Uniform { mean, .. } = s;
    mean.as_slice()
}

/// The embedded vehicle's model, of position targets.
fn committed_of_targets() -> Option<LearnedModel> {
    committed_model("sim-quad")
}

/// A model of position targets samples a plan as the vehicle is sent it, each row's control
/// taken from its own state step by step (`LearnedModel::sample_targets_from`): both paths
/// give the same rollouts, a range of rows is those rows of the whole, and another seed moves
/// them.
#[test]
fn both_paths_sample_the_same_rollouts_of_a_plan_of_targets() {
    let Some(mut m) = committed_of_targets() else { return };
    let mut mean = vec![0.0; 13];
    mean[..3].copy_from_slice(&[-2.0, -1.4, -2.0]);
    mean[6] = 1.0;
    let mut halfwidth = vec![0.0; 13];
    halfwidth[..6].fill(0.05);
    let start = StartDistribution::Uniform { mean: DVector::from_vec(mean), halfwidth: DVector::from_vec(halfwidth) };
    // a target 0.15 m ahead along x and north-east climbing, then held
    let us: Vec<DVector<f64>> = (0..25)
        .map(|k| {
            let a = if k < 15 { 1.0 } else { 0.0 };
            DVector::from_vec(vec![0.15 * a, 0.05 * a, -0.02 * a, 0.3 * a, 0.1 * a, 0.0, 0.0])
        })
        .collect();
    let (cpu, tch) = both(&mut m, |m| m.sample(&start, &us, 200, 9));
    assert_eq!((cpu.count, cpu.steps, cpu.dim), (200, 26, 3));
    let d = max_difference(&cpu.data, &tch.data);
    assert!(d < POSITION_TOLERANCE, "largest position difference {d} m");
    for backend in [Backend::Cpu, Backend::Tch] {
        m.set_backend(backend);
        let whole = m.sample(&start, &us, 200, 9);
        assert_eq!(m.sample_rows(&start, &us, 70..200, 9).data, whole.rows(70..200).data, "{backend:?}");
    }
    m.set_backend(Backend::Cpu);
    let other = m.sample(&start, &us, 200, 10);
    assert!(max_difference(&cpu.data, &other.data) > 100.0 * POSITION_TOLERANCE);
}

/// The targets a plan sends are where the plan is, not where each row is: rows that start
/// off the plan are pulled back to it by the model's own response to the offset, where the
/// open-loop sampling (each row given the plan's offsets relative to itself) leaves them
/// where they started. Here a hold at the start, rows spread +-0.3 m along x about it.
#[test]
fn rows_off_a_plan_of_targets_are_pulled_back_to_it() {
    let Some(m) = committed_of_targets() else { return };
    let mut mean = vec![0.0; 13];
    mean[..3].copy_from_slice(&[0.0, 0.0, -2.0]);
    mean[6] = 1.0;
    let mut halfwidth = vec![0.0; 13];
    halfwidth[0] = 0.3;
    let start =
        StartDistribution::Uniform { mean: DVector::from_vec(mean.clone()), halfwidth: DVector::from_vec(halfwidth) };
    let hold = vec![DVector::zeros(7); 30];
    let spread_x = |positions: &[f64], steps: usize, k: usize| {
        let x: Vec<f64> = positions.chunks_exact(3 * (steps + 1)).map(|row| row[3 * k]).collect();
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
    };
    let sent = m.sample(&start, &hold, 400, 4);
    let (at_start, at_end) = (spread_x(&sent.data, 30, 0), spread_x(&sent.data, 30, 30));
    assert!((at_start - 0.3 / 3f64.sqrt()).abs() < 0.02, "the rows start spread: {at_start}");
    assert!(at_end < 0.4 * at_start, "after 3 s the rows are back about the plan: spread {at_start} -> {at_end} m");
    let x0s: Vec<Vec<f64>> = (0..400)
        .map(|r| {
            let mut x = mean.clone();
            x[0] = -0.3 + 0.6 * r as f64 / 399.0;
            x
        })
        .collect();
    let rows: Vec<&[f64]> = x0s.iter().map(|x| x.as_slice()).collect();
    let open = m.sample_positions(&rows, &[&hold], 4);
    let (open_start, open_end) = (spread_x(&open, 30, 0), spread_x(&open, 30, 30));
    assert!(
        open_end > 0.8 * open_start,
        "offsets relative to each row hold each where it is: {open_start} -> {open_end} m"
    );
}
