# The Blackbird quadrotor (the paper's case study) with the learned model of the clover
# flight, planned in the model's latent space: from a state the vehicle flew in the clover
# flight (row 1050 of its groundTruthPoses.csv: 1.7 m/s north-east, banked, yawing) to a
# goal box about 3 m north, in 3 s, past two ellipsoidal pillars, both on the path the plan
# takes without them (at about 0.45 s and 2 s along it; the model carries the vehicle
# north-east first, as the clover flight did, so that path is not the straight line).
# The same start and goal as missions/avoid.yaml.
# Positions are NED in metres: x north, y east, z DOWN (z = -1.5 is 1.5 m above the origin).
# State (the model's full layout): x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r.
# Rotor-speed limits: per rotor, the range of the 100 ms mean rotor speeds the model was
# trained on (its metadata: rotor 1 8.39k-12.99k, 2 8.96k-15.17k, 3 8.85k-13.53k, 4 9.10k-14.94k rpm),
# rounded inwards.
# Format: see the module documentation of `laplass::mission`.
name: blackbird-avoid2
model: {kind: learned, path: ../models/blackbird-full}
start:
  mean: [-0.523, -1.072, -1.547, 1.344, 0.99, -0.246, 0.7543, -0.2757, -0.2664, 0.5329, -0.495, 0.355, -3.572]
  uniform_halfwidth: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0, 0, 0, 0, 0, 0, 0]
goal:
  box:
    min: [2.1, -1.5, -1.8, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [2.9, -0.7, -1.2, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
horizon: 30
risk_bound: 0.05
obstacles:
  - {name: first, center: [1.0, -0.25, -1.55], semi_axes: [0.2, 0.2, 0.8]}
  - {name: second, center: [1.2, 1.35, -1.55], semi_axes: [0.2, 0.2, 0.8]}
bounds:
  state:
    min: [-4.0, -3.5, -2.0, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [4.0, 3.0, -1.0, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
  control: {min: [8400, 9000, 8900, 9100], max: [12900, 15100, 13500, 14900]}
cost: {control_weights: [1.0, 1.0, 1.0, 1.0]}
# Refinement is off: its extra validations would not fit the 2 s a plan may take; the
# screening pass judges the clearly unsafe candidates from 2000 of the 10^4 samples.
planner: {samples: 10000, screening_samples: 2000, beta0: 4.6, max_iterations: 20, refine: false}
