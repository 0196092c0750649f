//! The generate-and-test loop on the paper's Dubins problem, checked against the true
//! model by independent Monte Carlo.

use laplass::mission::{self, Mission};
use laplass::plan::MissionPlanner;
use laplass::planner::PlanStatus;
use std::path::Path;

fn dubins() -> Mission {
    mission::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/dubins.yaml")).unwrap()
}

fn edited(f: impl FnOnce(&str) -> String) -> Mission {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/dubins.yaml");
    let text = f(&std::fs::read_to_string(&path).unwrap());
    mission::parse(&text, "edited dubins.yaml").unwrap()
}

#[test]
fn dubins_plan_is_safe_under_independent_monte_carlo() {
    let m = dubins();
    let planner = MissionPlanner::new(&m).unwrap();
    for seed in [0, 1, 2] {
        let outcome = planner.plan(seed).unwrap();
        assert_eq!(outcome.status, PlanStatus::Safe, "seed {seed}: {:?}", outcome.reason);
        let last = outcome.last().unwrap();
        assert!(last.risk.total <= m.risk_bound);
        let mc = planner.monte_carlo(&last.candidate.controls, seed);
        assert!(mc.rate <= m.risk_bound + 3.0 * mc.std_error(), "seed {seed}: MC risk {} ± {}", mc.rate, mc.std_error());
        // The obstacles force a detour: the plan needed at least one safety constraint or
        // bends around them, and it reaches the goal within the bounds.
        let end = last.candidate.positions.last().unwrap();
        assert!(m.goal.region.contains(end), "nominal end {end:?} outside the goal");
        for u in &last.candidate.controls {
            assert!(m.control_bounds.contains(u.as_slice()), "control {u:?} outside the bounds");
        }
    }
}

#[test]
fn planning_is_reproducible_from_the_seed() {
    let m = dubins();
    let planner = MissionPlanner::new(&m).unwrap();
    let a = planner.plan(5).unwrap();
    let b = planner.plan(5).unwrap();
    assert_eq!(a.iterations.len(), b.iterations.len());
    assert_eq!(a.last().unwrap().candidate.controls, b.last().unwrap().candidate.controls);
    assert_eq!(a.last().unwrap().risk.total, b.last().unwrap().risk.total);
}

#[test]
fn every_candidate_respects_the_safety_constraints_of_earlier_iterations() {
    let m = dubins();
    let outcome = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    let mut constraints = Vec::new();
    for it in &outcome.iterations {
        for c in &constraints {
            let c: &laplass::validator::SafetyConstraint = c;
            let x = &it.candidate.positions[c.step];
            let gap = c.normal.dot(x) - c.offset();
            assert!(gap >= -1e-4, "step {} violates a safety constraint by {gap:e} (tolerance 1e-4)", c.step);
        }
        constraints.extend(it.safety_constraint.clone());
    }
}

#[test]
fn obstacles_cost_something_and_the_floor_is_below() {
    let m = dubins();
    let planner = MissionPlanner::new(&m).unwrap();
    let outcome = planner.plan(0).unwrap();
    let floor = planner.plan_without_obstacles().unwrap();
    let cost = outcome.last().unwrap().candidate.cost;
    assert!(floor.cost < cost, "floor {} vs cost {cost}", floor.cost);
    assert!(outcome.iterations[0].candidate.cost <= cost + 1e-9);
}

#[test]
fn an_unreachable_goal_is_reported_infeasible_with_the_reason() {
    // At most 0.2 m/s for 2 s cannot cover the 1.1 m to the goal.
    let m = edited(|t| t.replace("control: {min: [0.0, -3.14159], max: [2.0, 3.14159]}", "control: {min: [0.0, -3.14159], max: [0.2, 3.14159]}"));
    let outcome = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Infeasible);
    let reason = outcome.reason.unwrap();
    assert!(reason.contains("goal"), "{reason}");
    assert!(outcome.iterations.is_empty());
}

#[test]
fn a_goal_half_covered_by_an_obstacle_is_never_called_safe() {
    // An obstacle over the upper half of the goal: the nominal end must sit in the lower
    // half, within about one start spread (0.058) of the obstacle, so no plan is safe; the
    // loop must stop, not claim safety.
    let m = edited(|t| {
        t.replace(
            "  - {center: [0.62, 0.48], semi_axes: [0.08, 0.08], angle_deg: 0.0}",
            "  - {center: [0.62, 0.48], semi_axes: [0.08, 0.08], angle_deg: 0.0}\n  - {center: [1.0, 0.6], semi_axes: [0.3, 0.1], angle_deg: 0.0}",
        )
        .replace("max_iterations: 20", "max_iterations: 6")
    });
    let outcome = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    assert_ne!(outcome.status, PlanStatus::Safe, "risk {:?}", outcome.last().map(|i| i.risk.total));
    assert!(outcome.reason.is_some());
}

#[test]
fn margin_reference_is_safe_under_monte_carlo_and_above_the_floor() {
    let m = dubins();
    let planner = MissionPlanner::new(&m).unwrap();
    let (margin, reference) = planner.margin_reference(0, 0.3).expect("some margin is safe");
    assert!(margin > 0.0, "the bare obstacles cannot be safe for this start spread");
    let mc = planner.monte_carlo(&reference.controls, 0);
    assert!(mc.rate <= m.risk_bound);
    assert!(reference.cost > planner.plan_without_obstacles().unwrap().cost);
}

#[test]
fn bench_reports_every_variant_and_trial() {
    use laplass::bench::{dubins as bench, Variant};
    use laplass::risk::RiskMethod;
    use laplass::validator::{RiskEstimate, SafetyDirection};
    let m = dubins();
    let variants = [
        Variant { risk_estimate: RiskEstimate::FlowTube, risk_method: RiskMethod::Exact, safety_direction: SafetyDirection::LargestAxis },
        Variant { risk_estimate: RiskEstimate::FlowTube, risk_method: RiskMethod::Ltz, safety_direction: SafetyDirection::MostLikelyCollision },
    ];
    let mut calls = 0;
    let report = bench(&m, 2, &variants, 9, |_, _| calls += 1).unwrap();
    assert_eq!(calls, 4);
    assert_eq!(report.trials.len(), 4);
    let labels: Vec<&str> = report.summaries.iter().map(|s| s.method.as_str()).collect();
    assert_eq!(labels, ["exact", "ltz+mlc"]);
    for s in &report.summaries {
        assert_eq!(s.trials, 2);
        assert!(s.plan_ms.unwrap().median > 0.0);
    }
    // The two trials start from different initial conditions, the same for each variant.
    assert_ne!(report.trials[0].start, report.trials[2].start);
    assert_eq!(report.trials[0].start, report.trials[1].start);
}
