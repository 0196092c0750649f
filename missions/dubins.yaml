# The paper's Dubins benchmark (Reeves & Williams, LaPlaSS, section "Dubins car"):
# x += dt (v + w_v) cos(theta + w_theta), y += dt (v + w_v) sin(theta + w_theta), dt 0.1,
# noises w_v and w_theta uniform on [-0.1, 0.1], start uniform on [-0.1, 0.1]^2, goal centred
# on [1, 0.5], risk bound delta 0.1, cost sum_t v_t^2 + theta_t^2.
# The obstacles, horizon, goal size and bounds are ours: the paper does not give them.
# Format: see the module documentation of `laplass_problem::mission` (crates/problem).
# The planner settings left out take the format's defaults, which are not all the paper's:
# for the paper's loop add `routes: 1, safety_constraints: riskiest, safety_form: half_space,
# refine: false, margin_fallback: false`.
name: dubins-paper
model: {kind: dubins, dt: 0.1, noise: {v: [-0.1, 0.1], theta: [-0.1, 0.1]}}
start: {mean: [0.0, 0.0], uniform_halfwidth: [0.1, 0.1]}
goal: {box: {min: [0.95, 0.45], max: [1.05, 0.55]}}
horizon: 20
risk_bound: 0.1
obstacles:
  - {center: [0.5, 0.25], semi_axes: [0.12, 0.06], angle_deg: 26.57}
  - {center: [0.62, 0.48], semi_axes: [0.08, 0.08], angle_deg: 0.0}
bounds:
  state: {min: [-0.5, -0.5], max: [1.5, 1.0]}
  control: {min: [0.0, -3.14159], max: [2.0, 3.14159]}
cost: {control_weights: [1.0, 1.0]}
planner: {samples: 10000, beta0: 4.6, max_iterations: 20}
