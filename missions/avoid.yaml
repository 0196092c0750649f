# The Blackbird quadrotor (the paper's case study) with the learned model of the clover
# flight, planned in the model's latent space: from a state the vehicle flew in the clover
# flight (row 14254 of its groundTruthPoses.csv, in the held-out test part of the flight:
# 2.5 m/s south-west, banked, yawing) to a goal box about 3 m away to the north-west, in
# 3 s, past an ellipsoidal pillar on the path the plan takes without it (`laplass plan`
# prints that plan's cost as "without obstacles"; the model carries the vehicle on south-west
# first and round to the north, as the clover flight did, so that path is not the straight
# line).
# Why this state: the model predicts the flight from it well (1 s ahead with the flown
# rotor speeds it lands 0.06 m from where the vehicle was; the state decodes 0.06 m from
# itself: `cargo run --release --example start_states` lists both for every state of a
# flight), so a plan from it asks for motion a quadrotor can make. From a state the model
# gets wrong (row 1050: 1.66 m off after 1 s, the start of earlier versions of this
# mission) the plan is as safe under the model, but its first steps ask for motion the
# vehicle cannot make, and closed-loop flights in sitl-replay clipped the pillar.
# Positions are NED in metres: x north, y east, z DOWN (z = -1.5 is 1.5 m above the origin).
# State (the model's full layout): x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r.
# Rotor-speed limits: per rotor, the range of the 100 ms mean rotor speeds the model was
# trained on (its metadata: rotor 1 8.39k-12.99k, 2 8.96k-15.17k, 3 8.85k-13.53k, 4 9.10k-14.94k rpm),
# rounded inwards.
# Format: see the module documentation of `laplass_problem::mission` (crates/problem).
name: blackbird-avoid
model: {kind: learned, path: ../models/blackbird-full}
start:
  mean: [-0.5862, -0.7442, -1.5195, -1.9955, -1.5683, 0.1131, 0.5565, -0.1276, -0.1967, -0.797, 0.4433, 1.0992, 1.3633]
  uniform_halfwidth: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0, 0, 0, 0, 0, 0, 0]
goal:
  box:
    min: [-3.5, 0.85, -1.8, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [-2.7, 1.65, -1.2, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
horizon: 30
risk_bound: 0.05
obstacles:
  - {name: pillar, center: [-2.8, -1.1, -1.55], semi_axes: [0.25, 0.25, 0.8]}
bounds:
  state:
    min: [-4.0, -3.5, -2.0, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [4.0, 3.0, -1.0, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
  control: {min: [8400, 9000, 8900, 9100], max: [12900, 15100, 13500, 14900]}
cost: {control_weights: [1.0, 1.0, 1.0, 1.0]}
# Refinement is off: its extra validations would not fit the 2 s a plan may take; the
# screening pass judges the clearly unsafe candidates from 2000 of the 10^4 samples.
planner: {samples: 10000, screening_samples: 2000, beta0: 4.6, max_iterations: 20, refine: false}
