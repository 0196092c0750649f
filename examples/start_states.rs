//! Which states of a flight the learned model predicts well: how a learned mission's start
//! is chosen (`missions/avoid.yaml` says why that matters).
//!
//! For every 5th model step of every segment of the flight (train, validation and test
//! parts), it prints the grid row (the row of the flight's groundTruthPoses.csv, 10 ms
//! apart), the split, how far the state's encoding decodes from it (m), how far the model
//! (its latent linear map, as the planner uses it) lands from the flight 1 and 10 steps
//! ahead with the rotor speeds that were flown (m), the distance of the state to the nearest
//! training state of the joint state check (`laplass_problem::known`; the threshold is in the
//! first line), the horizontal speed and the state.
//!
//! ```text
//! cargo run --release --example start_states -- models/blackbird-full ../shared/blackbird/clover/yawForward/maxSpeed5p0
//! ```

use laplass::learn::dataset::{load_dataset, Split};
use laplass::learn::model::{Dynamics, LearnedModel};
use std::path::Path;

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model_dir, flight_dir] = args.as_slice() else {
        anyhow::bail!("usage: start_states MODEL_DIR FLIGHT_DIR");
    };
    let model = LearnedModel::load(Path::new(model_dir))?;
    let step = model.meta.settings.grid_steps_per_step;
    let data = load_dataset(&[flight_dir], &model.meta.data.dataset)?.with_model_step(step);
    let layout = model.layout();
    let known = model.meta.region.known_states.as_ref();
    println!("# known-state threshold {:?}", known.map(|k| k.threshold));
    println!("row split decoding_gap_m error_1_step_m error_10_steps_m known_distance speed_mps state");
    for split in [Split::Train, Split::Validation, Split::Test] {
        for seg in data.segments(split) {
            let s = &seg.samples;
            for k in (0..s.len().saturating_sub(10)).step_by(5) {
                let x0 = s[k].state(layout);
                let decoded = model.decode_states(&model.encode_states(&[&x0]));
                let flown: Vec<Vec<f64>> = (0..10).map(|j| s[k + j].control(data.config.control)).collect();
                let predicted = &model.predict(&[&x0], &[&flown], Dynamics::Linear)[0];
                let ahead =
                    |j: usize| distance(layout.position(&predicted[j - 1]), layout.position(&s[k + j].state(layout)));
                let v = s[k].velocity_ned;
                println!(
                    "{} {split:?} {:.3} {:.3} {:.3} {:.2} {:.2} {:?}",
                    seg.first_step + k * step,
                    distance(layout.position(&decoded[0]), layout.position(&x0)),
                    ahead(1),
                    ahead(10),
                    known.map_or(f64::NAN, |k| k.distance(layout, &x0)),
                    v[0].hypot(v[1]),
                    x0.iter().map(|x| (x * 1e4).round() / 1e4).collect::<Vec<_>>()
                );
            }
        }
    }
    Ok(())
}
