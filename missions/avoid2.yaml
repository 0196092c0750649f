# The Blackbird quadrotor with the learned model of the clover flight (as missions/avoid.yaml),
# past two ellipsoidal obstacles on the direct path: from row 2420 of the clover flight's
# groundTruthPoses.csv (1.4 m/s north-east, banked, yawing) to a goal box about 3.2 m
# north-north-east, in 3 s.
# Positions are NED in metres: x north, y east, z DOWN (z = -1.5 is 1.5 m above the origin).
# State (the model's full layout): x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r.
# Rotor-speed limits: per rotor, the range of the 100 ms mean rotor speeds the model was
# trained on (its metadata: rotor 1 8.39k-12.99k, 2 8.96k-15.17k, 3 8.85k-13.53k, 4 9.10k-14.94k rpm),
# rounded inwards.
# Format: see the module documentation of `laplass::mission`.
name: blackbird-avoid2
model: {kind: learned, path: ../models/blackbird-full}
start:
  mean: [-0.576, -1.229, -1.473, 0.674, 1.18, -0.325, 0.5986, -0.2664, -0.1676, 0.7366, -0.997, 0.664, -2.603]
  uniform_halfwidth: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0, 0, 0, 0, 0, 0, 0]
goal:
  box:
    min: [2.0, -0.4, -1.8, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [2.8, 0.4, -1.2, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
horizon: 30
risk_bound: 0.05
obstacles:
  - {name: first, center: [0.45, -0.8, -1.5], semi_axes: [0.25, 0.25, 0.6]}
  - {name: second, center: [1.45, -0.4, -1.5], semi_axes: [0.25, 0.25, 0.6], rotation_deg: [0, 0, 30]}
bounds:
  state:
    min: [-4.0, -3.5, -2.0, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [4.0, 3.0, -1.0, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
  control: {min: [8400, 9000, 8900, 9100], max: [12900, 15100, 13500, 14900]}
cost: {control_weights: [1.0, 1.0, 1.0, 1.0]}
planner: {samples: 10000, beta0: 4.6, max_iterations: 20}
