//! The generate-and-test loop on the paper's Dubins problem, checked against the true
//! model by independent Monte Carlo.

use laplass::plan::MissionPlanner;
use laplass::planner::PlanStatus;
use laplass_problem::mission::{self, Mission};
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
        assert!(
            mc.rate <= m.risk_bound + 3.0 * mc.std_error(),
            "seed {seed}: MC risk {} ± {}",
            mc.rate,
            mc.std_error()
        );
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
    let m = edited(|t| {
        t.replace(
            "control: {min: [0.0, -3.14159], max: [2.0, 3.14159]}",
            "control: {min: [0.0, -3.14159], max: [0.2, 3.14159]}",
        )
    });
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
    use laplass_problem::settings::{RiskEstimate, RiskMethod, SafetyDirection};
    let m = dubins();
    let variants = [
        Variant {
            risk_estimate: RiskEstimate::FlowTube,
            risk_method: RiskMethod::Exact,
            safety_direction: SafetyDirection::LargestAxis,
        },
        Variant {
            risk_estimate: RiskEstimate::FlowTube,
            risk_method: RiskMethod::Ltz,
            safety_direction: SafetyDirection::MostLikelyCollision,
        },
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

/// The paper's loop alone: the same mission with `planner.refine: false`.
fn without_refinement(m: &Mission) -> Mission {
    let mut m = m.clone();
    m.planner.refine = false;
    m
}

#[test]
fn refinement_never_returns_a_plan_the_validator_calls_unsafe() {
    use laplass::validator::Validator;
    use laplass_problem::settings::{RiskEstimate, SafetyDirection};
    let m = dubins();
    let mut planner = MissionPlanner::new(&m).unwrap();
    for (estimate, direction) in [
        (RiskEstimate::FlowTube, SafetyDirection::LargestAxis),
        (RiskEstimate::Samples, SafetyDirection::MostLikelyCollision),
    ] {
        planner.settings.risk_estimate = estimate;
        planner.settings.safety_direction = direction;
        for seed in [0, 1, 2, 3] {
            let outcome = planner.plan(seed).unwrap();
            assert_eq!(outcome.status, PlanStatus::Safe, "seed {seed}: {:?}", outcome.reason);
            let refinement = outcome.refinement.as_ref().expect("refinement runs after a safe plan");
            assert!(refinement.trials.len() <= m.planner.refine_iterations);
            for t in &refinement.trials {
                let within = |r: Option<f64>| r.is_some_and(|r| r <= m.risk_bound);
                assert_eq!(
                    t.safe,
                    within(t.risk) && (t.sampled_risk.is_none() || within(t.sampled_risk)),
                    "seed {seed}: {t:?}"
                );
                assert_eq!(t.sampled_risk.is_some(), t.risk.is_some() && estimate == RiskEstimate::FlowTube);
            }
            // The plan, validated again from scratch with the planner's validator seed.
            let plan = outcome.plan().unwrap();
            let validator = Validator {
                model: planner.stochastic_model(),
                start: planner.start_distribution().clone(),
                obstacles: planner.obstacles(),
                risk_bound: m.risk_bound,
                samples: m.planner.samples,
                screening_samples: m.planner.screening_samples,
                risk_method: planner.settings.risk_method,
                risk_estimate: planner.settings.risk_estimate,
                seed,
            };
            // A refined plan must pass the strict check refinement applies.
            let refined = refinement.plan.is_some();
            let again = if refined {
                validator.validate_strictly(&plan.candidate.controls)
            } else {
                validator.validate(&plan.candidate.controls)
            }
            .unwrap();
            assert!(again.safe, "{estimate:?} seed {seed}: the refined plan's risk is {}", again.risk.total);
            assert_eq!(again.risk.total, plan.risk.total);
            assert!(m.goal.region.contains(plan.candidate.positions.last().unwrap()));
            // The plan keeps to the constraints it was planned under: the loop's, scaled.
            for c in outcome.safety_constraints() {
                let c = c.scaled(outcome.plan_scale());
                let gap = c.normal.dot(&plan.candidate.positions[c.step]) - c.offset();
                assert!(gap >= -1e-4, "seed {seed}: step {} misses its scaled constraint by {gap:e}", c.step);
            }
        }
    }
}

#[test]
fn refinement_costs_no_more_than_the_loops_plan_and_moves_towards_the_bound() {
    use laplass_problem::settings::{RiskEstimate, SafetyDirection};
    let m = dubins();
    let mut planner = MissionPlanner::new(&m).unwrap();
    planner.settings.risk_estimate = RiskEstimate::Samples;
    planner.settings.safety_direction = SafetyDirection::MostLikelyCollision;
    let mut cheaper = 0;
    for seed in [0, 1, 2, 3] {
        let outcome = planner.plan(seed).unwrap();
        let (plan, loop_plan) = (outcome.plan().unwrap(), outcome.last().unwrap());
        assert!(plan.candidate.cost <= loop_plan.candidate.cost, "seed {seed}");
        if outcome.refinement.as_ref().unwrap().plan.is_some() {
            assert!(plan.candidate.cost < loop_plan.candidate.cost && outcome.plan_scale() < 1.0);
            assert!(plan.risk.total > loop_plan.risk.total, "seed {seed}: a cheaper plan that is also safer?");
            cheaper += 1;
        } else {
            assert_eq!(outcome.plan_scale(), 1.0);
        }
    }
    // The loop's plans here sit well below delta; refinement must find cheaper ones.
    assert!(cheaper >= 3, "refinement improved only {cheaper} of 4 plans");
}

#[test]
fn refine_false_reproduces_the_loop_alone() {
    let m = dubins();
    let off = without_refinement(&m);
    for seed in [0, 4] {
        let refined = MissionPlanner::new(&m).unwrap().plan(seed).unwrap();
        let alone = MissionPlanner::new(&off).unwrap().plan(seed).unwrap();
        assert!(alone.refinement.is_none());
        assert_eq!(alone.plan_scale(), 1.0);
        // Refinement only comes after the loop: the loop's candidates are the same.
        assert_eq!(alone.iterations.len(), refined.iterations.len());
        for (a, b) in alone.iterations.iter().zip(&refined.iterations) {
            assert_eq!(a.candidate.controls, b.candidate.controls);
            assert_eq!(a.risk.total, b.risk.total);
        }
        let plan = alone.plan().unwrap();
        assert_eq!(plan.candidate.controls, alone.last().unwrap().candidate.controls);
        assert_eq!(alone.qp_solves(), alone.iterations.iter().map(|i| i.candidate.qp_solves).sum::<usize>());
    }
}
