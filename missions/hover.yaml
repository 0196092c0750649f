# The embedded vehicle (`laplass-gcs --sim`) with the model learned from its own
# identification flights (`models/sim-quad`, made by `scripts/learn-sim-vehicle`), from where
# an operator starts: hovering 2 m up, facing north, in the south-west of the room; to a goal
# box about 4.1 m away to the north-east in 4 s, past a pillar on the straight path.
# What it plans (`laplass plan --mission missions/hover.yaml`): the plan without the pillar is
# physical (velocities 0.3 m/s RMS from the positions' differences, thrust axis 1.7 deg off)
# and the plant flies it to the goal, but the model's flow tube is wide (its spread is 0.35 m
# after 0.5 s and 1 m after 3 s: the learned dynamics are open loop in the rotor speeds),
# so a safe plan must pass the pillar 1.4 m off, and the only such plan the latent planner
# finds is not physical (velocities 2.4 m/s RMS off the positions' differences): `laplass
# plan` refuses it and exits 2. The plant itself, in closed loop, tracks the plan without the
# pillar to 8 cm. The start is one the model knows: the joint state check measures it against
# the hovers of the identification flights.
# Positions are NED in metres: x north, y east, z DOWN (z = -2 is 2 m above the origin).
# State (the model's full layout): x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r.
# Rotor-speed limits: per rotor, the range of the 100 ms mean rotor speeds the model was
# trained on (its metadata: rotor 1 8.06k-13.26k, 2 5.83k-12.52k, 3 7.99k-13.27k, 4
# 5.81k-12.45k rpm), rounded inwards. State bounds: about the trained positions (the
# identification box less its margin).
# Format: see the module documentation of `laplass_problem::mission` (crates/problem).
name: sim-quad-hover
model: {kind: learned, path: ../models/sim-quad}
start:
  mean: [-2.0, -1.4, -2.0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]
  uniform_halfwidth: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0, 0, 0, 0, 0, 0, 0]
goal:
  box:
    min: [0.8, 0.6, -2.5, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [1.8, 1.6, -1.5, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
horizon: 40
risk_bound: 0.05
obstacles:
  - {name: pillar, center: [-0.35, -0.15, -2.0], semi_axes: [0.3, 0.3, 1.2]}
bounds:
  state:
    min: [-2.5, -2.5, -3.0, -10, -10, -10, -1, -1, -1, -1, -30, -30, -30]
    max: [2.5, 2.5, -1.0, 10, 10, 10, 1, 1, 1, 1, 30, 30, 30]
  control: {min: [8100, 5900, 8000, 5900], max: [13200, 12500, 13200, 12400]}
cost: {control_weights: [1.0, 1.0, 1.0, 1.0]}
planner: {samples: 10000, screening_samples: 2000, beta0: 4.6, max_iterations: 20, refine: false}
