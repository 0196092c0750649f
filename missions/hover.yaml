# The embedded vehicle (`laplass-gcs --sim`) with the model learned from its own
# identification flights (`models/sim-quad`, made by `scripts/learn-sim-vehicle`), from where
# an operator starts: hovering 2 m up, facing north, in the south-west of the room; to a goal
# box about 4.1 m away to the north-east in 4 s, past a pillar on the straight path. The
# README's main command flies it.
# The model is of the vehicle under its own position controller: its control is the position
# target the ground station streams, relative to the vehicle's state (position, velocity and
# heading offsets), so a plan is the targets themselves and the vehicle's controller flies
# them. The start is one the model knows: the joint state check measures it against the
# hovers of the identification flights.
# Positions are NED in metres: x north, y east, z DOWN (z = -2 is 2 m above the origin).
# State (the model's full layout): x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r.
# Control bounds: dx, dy, dz [m], dvx, dvy, dvz [m/s], dyaw [rad] of the target from the
# vehicle, inside what the identification flights gave (their range: +-0.23 m horizontally,
# -0.14 to +0.15 m vertically, +-0.84 m/s, -0.26 to +0.23 m/s vertically; about 0.9 of it
# here, the heading held to +-0.09 rad). Vertical offsets over 5 cm come only from the
# flights' nudges, each pulled back within about a second: too few to plan on, so the
# vertical offset is kept to 5 cm.
# State bounds: about the trained positions (the identification box less its margin).
# The planner refines (backs its safety constraints off towards the bound) only where the
# loop's plan costs over 5 % more than its first candidate, the most refinement could gain:
# a plan that had to move a little is kept as the loop gives it, at the loop's time. A replan
# in flight never refines: it is due by its hand-over.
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
  control: {min: [-0.2, -0.19, -0.05, -0.8, -0.8, -0.23, -0.09], max: [0.2, 0.2, 0.055, 0.8, 0.8, 0.2, 0.09]}
cost: {control_weights: [1, 1, 1, 1, 1, 1, 1]}
planner: {samples: 10000, screening_samples: 2000, beta0: 4.6, max_iterations: 20, refine: true, refine_min_gain: 0.05}
