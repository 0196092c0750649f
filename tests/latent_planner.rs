//! Planning in the latent space of the committed Blackbird model (`models/blackbird-full`).
//!
//! The tests that need the model skip, saying so, ONLY when `models/blackbird-full` is absent
//! (a checkout without the committed model); with the model present every assertion runs.

use laplass::plan::{LatentReport, MissionPlanner, PlanReport};
use laplass::planner::PlanStatus;
use laplass_problem::mission::{self, Mission};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn model_present() -> bool {
    let dir = root().join("models/blackbird-full");
    if dir.is_dir() {
        return true;
    }
    blackbird::fixtures::missing(
        &format!("the committed model {}", dir.display()),
        "it is part of the repository: restore models/blackbird-full from git",
    );
    false
}

/// A mission file's text with `from` replaced by `to` (which must occur), parsed as if it
/// were `missions/NAME`.
fn variant(name: &str, from: &str, to: &str) -> Result<Mission, mission::MissionError> {
    let text = std::fs::read_to_string(root().join("missions").join(name)).unwrap();
    assert!(text.contains(from), "{name} has no `{from}`");
    let origin = root().join("missions").join(format!("variant-of-{name}"));
    mission::parse(&text.replacen(from, to, 1), &origin.display().to_string())
}

/// Plans `missions/NAME` and checks what every latent plan must satisfy.
fn plan_is_safe_within_limits_and_reaches_the_goal(name: &str) {
    if !model_present() {
        return;
    }
    let mut m = mission::load(&root().join("missions").join(name)).unwrap();
    // 3 * 10^4 independent rollouts: a standard error of about 1e-3 at delta 0.05.
    m.planner.mc_samples = 30_000;
    let planner = MissionPlanner::new(&m).unwrap();
    // Every obstacle lies on the path the planner takes without obstacles.
    let free = planner.plan_without_obstacles().unwrap();
    for (k, o) in planner.obstacles().iter().enumerate() {
        assert!(
            free.positions.iter().any(|p| o.contains(p)),
            "{name}: obstacle {k} is not on the plan without obstacles"
        );
    }
    let (outcome, details) = planner.plan_with_details(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe, "{name}: {:?}", outcome.reason);
    assert!(outcome.iterations.len() > 1, "{name}: the obstacles must make the loop add safety constraints");
    let last = outcome.plan().unwrap();
    let mc = planner.monte_carlo(&last.candidate.controls, 0);
    assert!(
        mc.rate <= m.risk_bound + 3.0 * mc.std_error(),
        "{name}: Monte Carlo risk {} ± {} above delta {}",
        mc.rate,
        mc.std_error(),
        m.risk_bound
    );
    for (t, u) in last.candidate.controls.iter().enumerate() {
        for k in 0..4 {
            assert!(
                m.control_bounds.min[k] <= u[k] && u[k] <= m.control_bounds.max[k],
                "{name}: rotor {k} at step {t} is {} rpm, outside [{}, {}]",
                u[k],
                m.control_bounds.min[k],
                m.control_bounds.max[k]
            );
        }
    }
    let mut report = PlanReport::new(&planner, &outcome, 0, Some(mc));
    assert_eq!(report.goal_reached, Some(true), "{name}: the decoded nominal path misses the goal");
    // Physical, and the plant flying its positions in closed loop does not refute its risk.
    let c = &last.candidate;
    let reference = planner.reference(&c.states, &c.controls).expect("a learned mission");
    report.plant = planner.plant_check(&reference, &c.controls, outcome.tube.as_ref(), 200, 0);
    assert!(report.consistency.is_some(), "{name}: a learned plan reports its consistency");
    assert_eq!(report.physical_refusal(), None, "{name}");
    assert_eq!(report.states.len(), m.horizon + 1);
    assert_eq!(report.states[0].len(), 13);
    // The latent report: one gap per step, and the start itself has none. Sequential
    // convexification ends where the latent plan and the learned model's rollout agree;
    // the paper's constant map, the first guess, lands metres away.
    let latent = LatentReport::new(&planner, details.as_ref().unwrap(), &outcome).unwrap();
    assert_eq!(latent.position_gap.len(), m.horizon + 1);
    assert!(latent.position_gap[0] < 1e-9);
    let gap = latent.position_gap.iter().copied().fold(0.0, f64::max);
    assert!(gap < 0.05, "{name}: the latent plan lands up to {gap} m from the model's rollout");
    let first = latent.constant_map_gap.iter().copied().fold(0.0, f64::max);
    assert!(first > 10.0 * gap, "{name}: constant map gap {first} against {gap}");
}

#[test]
fn avoid_gives_a_safe_plan() {
    plan_is_safe_within_limits_and_reaches_the_goal("avoid.yaml");
}

#[test]
fn avoid2_gives_a_safe_plan() {
    plan_is_safe_within_limits_and_reaches_the_goal("avoid2.yaml");
}

#[test]
fn refinement_restarts_the_latent_generator_and_keeps_the_plan_safe() {
    if !model_present() {
        return;
    }
    let m = variant("avoid.yaml", "refine: false", "refine: true").unwrap();
    let planner = MissionPlanner::new(&m).unwrap();
    let outcome = planner.plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe, "{:?}", outcome.reason);
    let refinement = outcome.refinement.as_ref().expect("refinement ran");
    assert!(refinement.trials.iter().all(|t| t.safe == t.risk.is_some_and(|r| r <= m.risk_bound)));
    assert!(outcome.plan().unwrap().risk.total <= m.risk_bound);
}

#[test]
fn the_papers_bounding_box_encoding_is_reported_not_safe_on_avoid() {
    // Measured, not tuned away: the latent goal box (velocity and attitude held at the
    // start's, as the vertices must fix them) is out of the model's reach, so the plan is
    // refused with the reason instead of being returned with the goal ignored.
    if !model_present() {
        return;
    }
    let m = mission::load(&root().join("missions/avoid.yaml")).unwrap();
    let mut planner = MissionPlanner::new(&m).unwrap();
    planner.settings.constraint_encoding = laplass_problem::settings::ConstraintEncoding::BoundingBox;
    let outcome = planner.plan(0).unwrap();
    assert_ne!(outcome.status, PlanStatus::Safe);
    assert!(outcome.reason.as_deref().is_some_and(|r| r.contains("goal")), "{:?}", outcome.reason);
}

#[test]
fn a_missing_model_directory_is_named() {
    let err = variant("avoid.yaml", "path: ../models/blackbird-full", "path: ../models/no-such-model")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("model.path") && err.contains("no such model directory") && err.contains("no-such-model"),
        "{err}"
    );
    let text = std::fs::read_to_string(root().join("missions/avoid.yaml")).unwrap();
    let line = 1 + text.lines().position(|l| l.contains("path: ../models/blackbird-full")).unwrap();
    assert!(err.contains(&format!(":{line}:")), "the line of model.path, {line}: {err}");
}

#[test]
fn a_pose_sized_start_is_refused_for_the_full_model() {
    if !model_present() {
        return;
    }
    let err = variant(
        "avoid.yaml",
        "mean: [-0.5862, -0.7442, -1.5195, -1.9955, -1.5683, 0.1131, 0.5565, -0.1276, -0.1967, -0.797, 0.4433, 1.0992, 1.3633]",
        "mean: [-0.5862, -0.7442, -1.5195, 0.0, 0.0, 0.0]",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("start.mean") && err.contains("has 6 entries") && err.contains("13"), "{err}");
}

#[test]
fn a_start_outside_the_trained_region_is_refused() {
    if !model_present() {
        return;
    }
    // 1.05 m up: inside bounds.state, but below every altitude of the clover flight
    // (1.17-1.79 m) by more than the margin.
    let err = variant("avoid.yaml", "-0.7442, -1.5195, -1.9955", "-0.7442, -1.05, -1.9955").unwrap_err().to_string();
    assert!(err.contains("start.mean") && err.contains("outside the region the model was trained on"), "{err}");
}

#[test]
fn a_hover_the_flight_never_flew_is_refused_though_every_channel_is_in_range() {
    if !model_present() {
        return;
    }
    // At rest, level, facing north at the start's place: every channel lies inside its
    // trained range (the flight has velocities through 0, qw near 1, rates through 0), but the
    // clover flight never hovers (its slowest state is 0.29 m/s at 27 degrees of tilt).
    let err = variant(
        "avoid.yaml",
        "mean: [-0.5862, -0.7442, -1.5195, -1.9955, -1.5683, 0.1131, 0.5565, -0.1276, -0.1967, -0.797, 0.4433, 1.0992, 1.3633]",
        "mean: [-0.5862, -0.7442, -1.5195, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("start.mean") && err.contains("from the nearest state the model was trained on"), "{err}");
}

#[test]
fn the_hover_mission_of_the_embedded_vehicle_plans_safe_physical_targets_the_plant_flies() {
    if !root().join("models/sim-quad").is_dir() {
        return blackbird::fixtures::missing("the committed model models/sim-quad", "restore it from git");
    }
    // Loading checks the hover start against the identification flights' states.
    let m = mission::load(&root().join("missions/hover.yaml")).unwrap();
    let planner = MissionPlanner::new(&m).unwrap();
    let outcome = planner.plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe, "{:?}", outcome.reason);
    let plan = &outcome.plan().unwrap().candidate;
    // The controls are targets relative to the vehicle, inside the mission's bounds.
    assert!(plan.controls.iter().all(|u| u.len() == 7));
    // The plan carries its stopping tail, validated with it: the target held where the last
    // one was, at rest, and the vehicle slowed nearly to rest by its end.
    let (t, k) = (m.horizon, m.planner.stopping_tail);
    assert_eq!((k, plan.controls.len(), plan.states.len()), (10, t + k, t + k + 1));
    assert!(outcome.plan().unwrap().risk.by_step.iter().all(|r| r.len() == t + k));
    let target = |s: usize| -> Vec<f64> { (0..3).map(|i| plan.states[s][i] + plan.controls[s][i]).collect() };
    let hold = target(t - 1);
    let b = &m.control_bounds;
    let unclamped =
        |s: usize| (0..6).all(|i| b.min[i] + 1e-9 < plan.controls[s][i] && plan.controls[s][i] < b.max[i] - 1e-9);
    let held: Vec<usize> = (t..t + k).filter(|&s| unclamped(s)).collect();
    assert!(held.len() >= k / 2, "tail steps inside the control bounds: {held:?}");
    for s in held {
        assert!(
            (0..3).all(|i| (target(s)[i] - hold[i]).abs() < 1e-9),
            "step {s} targets {:?}, not {hold:?}",
            target(s)
        );
        assert!((3..6).all(|i| (plan.states[s][i] + plan.controls[s][i]).abs() < 1e-9), "step {s}: a velocity target");
    }
    let end = &plan.states[t + k];
    let speed = (3..6).map(|i| end[i] * end[i]).sum::<f64>().sqrt();
    assert!(speed < 0.2, "the tail ends at {speed:.2} m/s");
    let mc = planner.monte_carlo(&plan.controls, 0);
    assert!(mc.rate <= m.risk_bound, "Monte Carlo {:.4} over the bound", mc.rate);
    let mut report = PlanReport::new(&planner, &outcome, 0, Some(mc));
    assert_eq!(report.goal_reached, Some(true));
    let tail = report.stopping_tail.as_ref().unwrap();
    assert!(tail.risk_to_horizon <= report.risk.unwrap() && (tail.end_speed_mps - speed).abs() < 1e-12);
    // The targets flown by the plant (its own controller, its noise): what the station does.
    let reference = planner.reference(&plan.states, &plan.controls).unwrap();
    assert_eq!(reference.knots().len(), plan.states.len());
    report.plant = planner.plant_check(&reference, &plan.controls, outcome.tube.as_ref(), 200, 0);
    assert_eq!(report.physical_refusal(), None);
    let plant = report.plant.as_ref().unwrap();
    assert!(plant.collision_rate <= m.risk_bound && plant.goal_rate >= 0.95, "{plant:?}");
    assert_eq!(plant.inside_tube_by_step.len(), plan.states.len() - 1);
    // The plant's own tube: its runs spread with the start's ±5 cm at first, and end
    // together, near where the plan ends.
    assert_eq!((plant.spread_by_step.len(), plant.mean_by_step.len()), (t + k, t + k));
    assert!(plant.spread_by_step[0].iter().all(|s| (0.01..0.05).contains(s)), "{:?}", plant.spread_by_step[0]);
    assert!(plant.spread_by_step[t + k - 1].iter().all(|s| *s < 0.01), "{:?}", plant.spread_by_step[t + k - 1]);
    let gap = (0..3).map(|i| (plant.mean_by_step[t + k - 1][i] - end[i]).powi(2)).sum::<f64>().sqrt();
    assert!(gap < 0.1, "the runs' mean ends {gap:.3} m from the plan");
    // The plan has no rotor speeds, so the open-loop rotor check does not apply.
    assert!(planner.physics_check(&plan.controls, 10, 0).is_none());
}

#[test]
fn a_stopping_tail_is_refused_for_a_model_of_rotor_speeds() {
    if !model_present() {
        return;
    }
    let err = variant("avoid.yaml", "planner: {", "planner: {stopping_tail: 10, ").unwrap_err().to_string();
    assert!(err.contains("planner.stopping_tail") && err.contains("rotor speeds"), "{err}");
    let m = mission::load(&root().join("missions/avoid.yaml")).unwrap();
    assert_eq!(m.planner.stopping_tail, 0);
}

#[test]
fn rotor_speeds_never_seen_in_training_are_refused() {
    if !model_present() {
        return;
    }
    let err = variant("avoid.yaml", "max: [12900, 15100, 13500, 14900]", "max: [12900, 15100, 13500, 40000]")
        .unwrap_err()
        .to_string();
    assert!(err.contains("bounds.control") && err.contains("rotor speeds seen in training"), "{err}");
}

#[test]
fn position_targets_never_seen_in_training_are_refused_by_channel() {
    if !root().join("models/sim-quad").is_dir() {
        return blackbird::fixtures::missing("the committed model models/sim-quad", "restore it from git");
    }
    let err = variant("hover.yaml", "max: [0.2, 0.2, 0.055,", "max: [0.9, 0.2, 0.055,").unwrap_err().to_string();
    assert!(
        err.contains("bounds.control") && err.contains("dx_sp_m") && err.contains("position targets seen"),
        "{err}"
    );
    let err = variant("hover.yaml", "control_weights: [1, 1, 1, 1, 1, 1, 1]", "control_weights: [1, 1, 1, 1]")
        .unwrap_err()
        .to_string();
    assert!(err.contains("cost.control_weights") && err.contains("dyaw_sp_rad"), "{err}");
}

#[test]
fn a_box_on_quaternion_components_is_refused() {
    if !model_present() {
        return;
    }
    let err = variant(
        "avoid.yaml",
        "min: [-3.5, 0.85, -1.8, -10, -10, -10, -1, -1, -1, -1,",
        "min: [-3.5, 0.85, -1.8, -10, -10, -10, 0.5, -1, -1, -1,",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("goal.box") && err.contains("qw"), "{err}");
}

#[test]
fn a_goal_out_of_reach_in_the_horizon_is_infeasible_with_the_reason() {
    if !model_present() {
        return;
    }
    let m = variant("avoid.yaml", "horizon: 30", "horizon: 3").unwrap();
    let outcome = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Infeasible);
    let reason = outcome.reason.unwrap();
    assert!(reason.contains("goal") && reason.contains("fastest speed in the training data"), "{reason}");
}

#[test]
fn a_learned_mission_path_is_resolved_against_the_mission_file() {
    if !model_present() {
        return;
    }
    // The same text read from another working directory names the same model.
    let text = std::fs::read_to_string(root().join("missions/avoid.yaml")).unwrap();
    let origin = root().join("missions/avoid.yaml");
    let m = mission::parse(&text, &origin.display().to_string()).unwrap();
    match &m.model {
        mission::ModelSpec::Learned(spec) => {
            assert_eq!(
                spec.dir.canonicalize().unwrap(),
                Path::new(&root()).join("models/blackbird-full").canonicalize().unwrap()
            )
        }
        other => panic!("expected a learned model, got {other:?}"),
    }
}

#[test]
fn the_random_benchmark_checks_learned_plans_against_the_model_and_the_plant() {
    if !model_present() {
        return;
    }
    let mut m = mission::load(&root().join("missions/avoid.yaml")).unwrap();
    m.planner.mc_samples = 2000;
    let report = laplass::bench::random::random(&m, &[2], 1, 0, |_, _| {}).unwrap();
    let (t, s) = (&report.trials[0], &report.summaries[0]);
    assert_eq!((report.model, t.obstacles_drawn.len()), ("learned", 2));
    if t.status == PlanStatus::Safe {
        // Every plan called safe is checked three ways: the model's Monte Carlo, the
        // plant in closed loop, and its physical consistency.
        assert!(t.mc_risk.is_some() && t.plant_risk.is_some() && t.consistent.is_some());
    } else {
        assert!(t.reason.is_some());
    }
    // The margin reference plans it too: feasible where it finds a plan, and a plan called
    // safe is priced against it.
    assert_eq!(s.feasible, usize::from(t.reference_cost.is_some()));
    assert_eq!(s.cost_over_reference.is_some(), t.status == PlanStatus::Safe && t.reference_cost.is_some());
    assert!(s.flyable.is_some() && s.plant_safe_within_3se.is_some());
}

#[test]
fn the_margin_reference_plans_the_learned_hover_around_the_inflated_pillar_within_the_bound() {
    if !root().join("models/sim-quad").is_dir() {
        return blackbird::fixtures::missing("the committed model models/sim-quad", "restore it from git");
    }
    let mut m = mission::load(&root().join("missions/hover.yaml")).unwrap();
    m.planner.mc_samples = 4000;
    let planner = MissionPlanner::new(&m).unwrap();
    let free = planner.plan_without_obstacles().unwrap();
    let (margin, plan) = planner.margin_reference(0, 1.0, 4).expect("a path past one pillar");
    // The free path runs through the pillar, so some margin is needed, and the plan keeps
    // its nominal positions (the stopping tail's too) out of the pillar grown by it.
    assert!(margin > 0.0 && margin < 1.0, "margin {margin}");
    let pillar = m.obstacles[0].ellipsoid.inflated(margin);
    let closest = plan.positions.iter().map(|p| pillar.level(p)).fold(f64::INFINITY, f64::min);
    assert!(closest >= 1.0 - 2e-3, "a position at level {closest} of the grown pillar");
    assert_eq!(plan.positions.len(), m.horizon + m.planner.stopping_tail + 1);
    // Within the bound by the Monte Carlo check it was tuned with, and dearer than the free
    // plan, which is the floor.
    let mc = planner.monte_carlo(&plan.controls, 0);
    assert!(mc.rate <= m.risk_bound, "Monte Carlo {:.4}", mc.rate);
    assert!(plan.cost > free.cost, "reference {} against the free plan's {}", plan.cost, free.cost);
    let outcome = planner.plan(0).unwrap();
    let cost = outcome.plan().unwrap().candidate.cost;
    eprintln!("margin {margin:.3} m, reference cost {:.2}, planner {cost:.2}, free {:.2}", plan.cost, free.cost);
}
