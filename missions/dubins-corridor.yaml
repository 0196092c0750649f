# A longer flight of the paper's Dubins car (same model, noise and cost as dubins.yaml): 4 m
# in 4 s past three obstacles near the straight line, long enough for receding-horizon flight
# (`laplass-gcs --replan-period 0.5`) to replan several times on the way.
# Format: see the module documentation of `laplass_problem::mission` (crates/problem).
name: dubins-corridor
model: {kind: dubins, dt: 0.1, noise: {v: [-0.1, 0.1], theta: [-0.1, 0.1]}}
start: {mean: [0.0, 0.0], uniform_halfwidth: [0.1, 0.1]}
goal: {box: {min: [3.9, 0.45], max: [4.1, 0.65]}}
horizon: 40
risk_bound: 0.05
obstacles:
  - {name: first, center: [1.2, 0.05], semi_axes: [0.2, 0.2], angle_deg: 0.0}
  - {name: second, center: [2.3, 0.45], semi_axes: [0.25, 0.12], angle_deg: 20.0}
  - {name: third, center: [3.2, 0.3], semi_axes: [0.15, 0.15], angle_deg: 0.0}
bounds:
  state: {min: [-0.5, -1.0], max: [4.5, 1.5]}
  control: {min: [0.0, -3.14159], max: [2.0, 3.14159]}
cost: {control_weights: [1.0, 1.0]}
planner: {samples: 10000, beta0: 4.6, max_iterations: 20}
