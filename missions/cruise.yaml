# The embedded vehicle's own model (`models/sim-quad`) from moving flight: 2 m up, flying at
# 1 m/s towards the goal box of `missions/hover.yaml` (heading 37 deg east of north, nose
# 2.9 deg down), 4.6 m from it, past the same pillar.
# What it plans: see `models/README.md` (`laplass plan --mission missions/cruise.yaml`).
# Positions are NED in metres (z = -2 is 2 m up); the bounds and control bounds are those of
# `missions/hover.yaml`, which explains them.
name: sim-quad-cruise
model: {kind: learned, path: ../models/sim-quad}
start:
  mean: [-2.2, -1.9, -2.0, 0.8, 0.6, 0, 0.9476, 0.008, -0.0237, 0.3184, 0, 0, 0]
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
  control: {min: [-0.2, -0.19, -0.05, -0.8, -0.8, -0.23, -0.09], max: [0.2, 0.2, 0.055, 0.8, 0.8, 0.2, 0.09]}
cost: {control_weights: [1, 1, 1, 1, 1, 1, 1]}
planner: {samples: 10000, screening_samples: 2000, beta0: 4.6, max_iterations: 20, refine: true, refine_min_gain: 0.05}
