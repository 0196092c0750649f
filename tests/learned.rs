//! A short training on the real clover flight (or, where the Blackbird fixtures are absent, a
//! synthetic flight in the same layout): the loss goes down, the saved files load back and
//! give the same predictions and samples, the sampler is reproducible, and bad model
//! directories are reported with the file, a flight held out is evaluated whole. The full training is `laplass train` with its
//! defaults (see models/README.md); CI runs only this short one.

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

use laplass::learn::dataset::{load_dataset, Dataset, DatasetConfig, Split};
use laplass::learn::model::{Dynamics, LearnedModel};
use laplass::learn::train::{train, TrainSettings};
use laplass::model::{StartDistribution, StochasticModel};
use laplass_problem::trained::{ModelError, METADATA_FILE};
use nalgebra::DVector;

mod common;
use common::{clover_dir, temp_dir};

fn dataset() -> &'static Dataset {
    static DATA: OnceLock<Dataset> = OnceLock::new();
    DATA.get_or_init(|| load_dataset(&[&clover_dir().0], &DatasetConfig::default()).expect("clover dataset"))
}

fn short_settings() -> TrainSettings {
    TrainSettings { epochs: 6, linear_epochs: 3, horizon: 10, width: 32, seed: 3, ..TrainSettings::default() }
}

/// One short training shared by the tests (it is the slow part).
fn trained() -> &'static LearnedModel {
    static MODEL: OnceLock<LearnedModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let stop = AtomicBool::new(false);
        train(dataset(), vec![clover_dir().0.clone()], &short_settings(), tch::Device::Cpu, &stop, &mut |_| {})
            .expect("short training")
    })
}

/// A test state and the controls that followed it.
fn test_window(steps: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let m = trained();
    let coarse = dataset().with_model_step(m.meta.grid_steps_per_step);
    let seg = coarse.segments(Split::Test).find(|s| s.samples.len() > steps).expect("a test segment");
    (seg.samples[0].state(m.layout()), seg.samples[..steps].iter().map(|s| s.control(coarse.config.control)).collect())
}

#[test]
fn short_training_lowers_the_loss() {
    let t = &trained().meta.training;
    assert_eq!(t.epochs_run, 6);
    assert!(!t.stopped_early);
    let (first, last) = (t.history[0], *t.history.last().unwrap());
    assert!(last.0 < first.0, "train loss did not go down: {:?}", t.history);
    assert!(t.best_validation_loss < first.1, "validation prediction loss did not go down: {:?}", t.history);
    assert!(t.linear_validation_loss.is_finite());
    let m = &trained().meta;
    assert!(m.noise_scale > 0.0 && m.noise_scale.is_finite());
    let e = m.evaluation.as_ref().expect("evaluation in the metadata");
    assert_eq!(e.accurate.horizons.len(), laplass::learn::baselines::HORIZONS.len());
    assert!(e.calibration.iter().all(|c| (0.0..=1.0).contains(&c.share)));
    // What missions and plans are checked with comes with the model: the training states
    // of the joint state check (which knows the test states) and the rotors' thrust.
    let known = m.region.known_states.as_ref().expect("the joint state check's training states");
    let coarse = dataset().with_model_step(m.grid_steps_per_step);
    let test: Vec<Vec<f64>> =
        coarse.segments(Split::Test).flat_map(|g| &g.samples).map(|s| s.state(m.region.layout)).collect();
    let known_share =
        test.iter().filter(|x| known.judge(m.region.layout, x).is_ok()).count() as f64 / test.len() as f64;
    assert!(known_share > 0.95, "only {:.1} % of the test states are known", 100.0 * known_share);
    let thrust = m.thrust.as_ref().expect("a thrust fit");
    assert!(thrust.per_rpm2 > 1e-9 && thrust.per_rpm2 < 1e-7, "{thrust:?}");
}

#[test]
fn a_flight_held_out_is_evaluated_whole_with_arx_fitted_on_the_training_data() {
    let m = trained();
    let whole = load_dataset(&[&clover_dir().0], &DatasetConfig { gap_steps: 0, ..DatasetConfig::default() })
        .unwrap()
        .held_out();
    assert!(whole.segments.iter().all(|s| s.split == Split::Test));
    let e = laplass::learn::evaluation::evaluate_model_on(m, dataset(), &whole, 0).unwrap();
    let test_only = m.meta.evaluation.as_ref().unwrap();
    // Every step of the flight, not its last 15 %: several times the starts.
    assert!(
        e.accurate.starts > 4 * test_only.accurate.starts,
        "{} vs {}",
        e.accurate.starts,
        test_only.accurate.starts
    );
    for model in [&e.accurate, &e.arx, &e.constant_velocity] {
        assert!(model.horizons.iter().all(|h| h.position_rms_m.is_finite()), "{}", model.model);
    }
}

#[test]
fn saved_model_loads_back_with_the_same_predictions() {
    let m = trained();
    let dir = temp_dir("model").join("blackbird-short");
    m.save(&dir).expect("save");
    for f in ["accurate.safetensors", "latent_linear.safetensors", METADATA_FILE] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let back = LearnedModel::load(&dir).expect("load");
    assert_eq!(back.meta.settings, m.meta.settings);
    assert_eq!(back.meta.normalization, m.meta.normalization);
    assert_eq!(back.meta.noise_scale, m.meta.noise_scale);
    let (x0, us) = test_window(10);
    for dynamics in [Dynamics::Accurate, Dynamics::Linear] {
        let a = m.predict(&[&x0], &[&us], dynamics);
        let b = back.predict(&[&x0], &[&us], dynamics);
        assert_eq!(a, b, "{dynamics:?} predictions differ after loading");
    }
    let x0s = vec![x0.as_slice(); 8];
    assert_eq!(m.sample_positions(&x0s, &[&us], 5), back.sample_positions(&x0s, &[&us], 5));
    assert_eq!(m.linear_map(), back.linear_map());
}

#[test]
fn sampler_is_reproducible_and_rows_do_not_depend_on_the_batch() {
    let m = trained();
    let (x0, us) = test_window(30);
    let start = StartDistribution::Uniform { halfwidth: DVector::zeros(x0.len()), mean: DVector::from_vec(x0.clone()) };
    let controls: Vec<DVector<f64>> = us.iter().map(|u| DVector::from_column_slice(u.as_slice())).collect();
    let a = m.sample(&start, &controls, 200, 11);
    let b = m.sample(&start, &controls, 200, 11);
    assert_eq!(a.data, b.data);
    assert_eq!((a.count, a.steps, a.dim), (200, 31, 3));
    let small = m.sample(&start, &controls, 50, 11);
    assert_eq!(&a.data[..small.data.len()], &small.data[..], "row i must not depend on the batch size");
    let other = m.sample(&start, &controls, 200, 12);
    assert_ne!(a.data, other.data);
    // the samples spread around the mean prediction: the spread is real but bounded
    let mean_path = m.predict(&[&x0], &[&us], Dynamics::Accurate).remove(0);
    let last = &mean_path[29];
    let avg: Vec<f64> = (0..3).map(|c| (0..200).map(|i| a.at(i, 30)[c]).sum::<f64>() / 200.0).collect();
    let spread: f64 =
        (0..200).map(|i| (0..3).map(|c| (a.at(i, 30)[c] - avg[c]).powi(2)).sum::<f64>()).sum::<f64>() / 200.0;
    assert!(spread > 0.0, "no spread in the samples");
    let offset: f64 = (0..3).map(|c| (avg[c] - last[c]).powi(2)).sum::<f64>().sqrt();
    assert!(offset < 3.0 * spread.sqrt() + 0.5, "sample mean {avg:?} far from the mean prediction {last:?}");
}

#[test]
fn a_stopped_training_still_returns_a_complete_model() {
    let stop = AtomicBool::new(true);
    let s = TrainSettings { epochs: 50, linear_epochs: 2, ..short_settings() };
    let m = train(dataset(), vec![], &s, tch::Device::Cpu, &stop, &mut |_| {}).expect("stopped training");
    assert!(m.meta.training.stopped_early);
    assert_eq!(m.meta.training.epochs_run, 0);
    let dir = temp_dir("stopped").join("m");
    m.save(&dir).expect("save");
    LearnedModel::load(&dir).expect("a stopped model loads");
}

#[test]
fn bad_model_directories_name_the_file() {
    let missing = temp_dir("missing").join("nope");
    let e = LearnedModel::load(&missing).unwrap_err();
    assert!(matches!(e, ModelError::Missing(_)));
    assert!(e.to_string().contains("laplass train"), "{e}");

    let dir = temp_dir("corrupt").join("m");
    trained().save(&dir).expect("save");
    std::fs::write(dir.join(METADATA_FILE), b"not msgpack").unwrap();
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains(METADATA_FILE) && e.contains("retrain"), "{e}");

    let dir = temp_dir("noweights").join("m");
    trained().save(&dir).expect("save");
    std::fs::write(dir.join("accurate.safetensors"), b"truncated").unwrap();
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains("accurate.safetensors"), "{e}");
}
