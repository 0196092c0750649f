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

/// The independent Monte Carlo check of `controls`, seeded by `seed`, within the bound by
/// three standard errors.
fn assert_safe_under_monte_carlo(
    planner: &MissionPlanner,
    m: &Mission,
    controls: &[nalgebra::DVector<f64>],
    seed: u64,
) {
    let mc = planner.monte_carlo(controls, seed);
    assert!(mc.rate <= m.risk_bound + 3.0 * mc.std_error(), "seed {seed}: MC risk {} ± {}", mc.rate, mc.std_error());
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
        assert_safe_under_monte_carlo(&planner, &m, &last.candidate.controls, seed);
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
fn every_candidate_respects_the_half_space_safety_constraints_of_earlier_iterations() {
    let m = edited(|t| t.replace("planner: {samples: 10000,", "planner: {samples: 10000, safety_form: half_space,"));
    let outcome = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    let mut constraints = outcome.route.clone();
    for it in &outcome.iterations {
        for c in &constraints {
            let c: &laplass::validator::SafetyConstraint = c;
            let x = &it.candidate.positions[c.step];
            let gap = c.normal.dot(x) - c.offset();
            assert!(gap >= -1e-4, "step {} violates a safety constraint by {gap:e} (tolerance 1e-4)", c.step);
        }
        constraints.extend(it.safety_constraints.iter().cloned());
    }
}

#[test]
fn distance_safety_constraints_keep_each_constrained_position_its_offset_from_the_obstacle() {
    let m = edited(|t| t.replace("planner: {samples: 10000,", "planner: {samples: 10000, refine: false,"));
    let planner = MissionPlanner::new(&m).unwrap();
    for seed in [0, 1] {
        let outcome = planner.plan(seed).unwrap();
        assert_eq!(outcome.status, PlanStatus::Safe, "seed {seed}: {:?}", outcome.reason);
        let mut constraints = outcome.route.clone();
        let mut checked = 0;
        for it in &outcome.iterations {
            for c in constraints.iter().filter(|c| c.construction != laplass::validator::Construction::Route) {
                let offset = (&c.point - &c.boundary_point).norm();
                let grown = m.obstacles[c.obstacle].ellipsoid.inflated(offset);
                // At the constraint's step and the steps either side of it.
                let span = laplass::planner::real_space::DISTANCE_SPAN;
                for step in c.step.saturating_sub(span).max(1)..=(c.step + span).min(m.horizon) {
                    let (_, distance) = grown.closest_boundary_point(&it.candidate.positions[step]);
                    assert!(distance >= -1e-3, "seed {seed}, step {step}: {distance:e} inside the grown obstacle");
                    checked += 1;
                }
            }
            constraints.extend(it.safety_constraints.iter().cloned());
        }
        assert!(checked > 0, "seed {seed}: no candidate came after a safety constraint");
        let last = outcome.last().unwrap();
        assert_safe_under_monte_carlo(&planner, &m, &last.candidate.controls, seed);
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
    // Safety constraints add cost; sequential convexification is local, so a later
    // candidate may find a slightly cheaper optimum than the first (here by 0.6 %): the
    // route pruning relies on this holding to within a few per cent.
    assert!(
        outcome.iterations[0].candidate.cost <= 1.02 * cost,
        "first {} vs {cost}",
        outcome.iterations[0].candidate.cost
    );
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
    let (margin, reference) = planner.margin_reference(0, 0.3, 4).expect("some margin is safe");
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
                // A route constraint is a half-space (tolerance 1e-4); a safety constraint of
                // the distance form (the default) keeps the position outside the obstacle
                // grown by its offset (a distance, tolerance 1e-3 as in the distance test).
                let (gap, tolerance) = if c.construction == laplass::validator::Construction::Route {
                    (c.normal.dot(&plan.candidate.positions[c.step]) - c.offset(), 1e-4)
                } else {
                    let grown = m.obstacles[c.obstacle].ellipsoid.inflated((&c.point - &c.boundary_point).norm());
                    (grown.closest_boundary_point(&plan.candidate.positions[c.step]).1, 1e-3)
                };
                assert!(gap >= -tolerance, "seed {seed}: step {} misses its scaled constraint by {gap:e}", c.step);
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
    // One route: among several, refinement changes the cheapest safe plan and so which
    // routes are pruned, and the plan may come from another route.
    let mut m = dubins();
    m.planner.routes = 1;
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

/// `missions/dubins.yaml` with its start moved to `(-0.05, 0.04)`, where the free path runs
/// into the gap between the two obstacles, and `planner` settings added.
fn dubins_from_the_gap(planner: &str) -> Mission {
    edited(|t| {
        t.replace("start: {mean: [0.0, 0.0]", "start: {mean: [-0.05, 0.04]")
            .replace("planner: {samples: 10000", &format!("planner: {{{planner}samples: 10000"))
    })
}

#[test]
fn route_choice_finds_the_safe_plan_the_single_start_misses() {
    // The paper's single start (and safety form) threads the gap, too narrow for the flow
    // tube at delta 0.1, and comes out not safe; with route choice a way round is found and
    // is safe.
    let single = dubins_from_the_gap(
        "routes: 1, safety_constraints: riskiest, safety_form: half_space, margin_fallback: false, ",
    );
    let outcome = MissionPlanner::new(&single).unwrap().plan(0).unwrap();
    assert_ne!(outcome.status, PlanStatus::Safe, "the single start now finds a plan: pick another start");
    assert!(outcome.routes.len() <= 1 && outcome.route.is_empty());

    // The same safety constraints, routes chosen. (With the default distance constraints
    // the free route's own loop plans a safe way here.)
    let m = dubins_from_the_gap("safety_constraints: riskiest, safety_form: half_space, margin_fallback: false, ");
    let planner = MissionPlanner::new(&m).unwrap();
    let outcome = planner.plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe, "{:?}", outcome.reason);
    assert!(outcome.routes[0].passages.is_empty(), "the free route leads");
    assert_ne!(outcome.routes[0].outcome, laplass::planner::RouteOutcome::Planned(PlanStatus::Safe));
    let plan = outcome.plan().unwrap();
    let mc = planner.monte_carlo(&plan.candidate.controls, 0);
    assert!(mc.rate <= m.risk_bound + 3.0 * mc.std_error(), "MC {} ± {}", mc.rate, mc.std_error());
    // The plan keeps its route's constraints, one per obstacle near the free path.
    assert_eq!(outcome.route.len(), 2);
    for c in &outcome.route {
        let gap = c.normal.dot(&plan.candidate.positions[c.step]) - c.offset();
        assert!(gap >= -1e-4, "route constraint at step {} missed by {gap:e}", c.step);
    }
}

#[test]
fn the_plan_is_the_cheapest_safe_route_and_every_route_is_reported() {
    use laplass::planner::RouteOutcome;
    let m = dubins();
    let outcome = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe);
    // Both obstacles lie near the free path: the free route, then both sides of each, four
    // routes in the first batch.
    assert_eq!(outcome.routes.len(), 4);
    assert!(outcome.routes[0].passages.is_empty());
    let cost = outcome.plan().unwrap().candidate.cost;
    for (i, t) in outcome.routes.iter().enumerate() {
        assert_eq!(t.passages.len(), if i == 0 { 0 } else { 2 });
        match t.outcome {
            // A route is pruned only when its first candidate already costs at least the plan.
            RouteOutcome::Pruned => assert!(t.first_cost.unwrap() >= cost),
            RouteOutcome::Planned(PlanStatus::Safe) => assert!(t.cost.unwrap() >= cost - 1e-9),
            _ => assert!(t.reason.is_some()),
        }
    }
    assert_eq!(outcome.starts, outcome.routes.iter().filter(|t| matches!(t.outcome, RouteOutcome::Planned(_))).count());
}

#[test]
fn a_tight_bound_plans_safe_and_the_monte_carlo_check_resolves_it() {
    // delta = 0.001: 10^5 Monte Carlo rollouts give a standard error of 1e-4 at the bound.
    let m = edited(|t| t.replace("risk_bound: 0.1", "risk_bound: 0.001"));
    let planner = MissionPlanner::new(&m).unwrap();
    let outcome = planner.plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe, "{:?}", outcome.reason);
    let plan = outcome.plan().unwrap();
    assert!(plan.risk.total <= 0.001);
    let mc = planner.monte_carlo(&plan.candidate.controls, 0);
    assert_eq!(mc.count, 100_000);
    assert!(mc.rate <= 0.001 + 3.0 * mc.std_error(), "MC {} ± {}", mc.rate, mc.std_error());
    // A tighter bound costs more than delta 0.1 does.
    let loose = MissionPlanner::new(&dubins()).unwrap().plan(0).unwrap();
    assert!(plan.candidate.cost > loose.plan().unwrap().candidate.cost);
}

#[test]
fn the_random_benchmark_checks_every_plan_and_reports_each_size() {
    let m = dubins();
    let report = laplass::bench::random::random(&m, &[1, 3], 2, 0, |_, _| {}).unwrap();
    assert_eq!(report.trials.len(), 4);
    assert_eq!(report.summaries.len(), 2);
    for t in &report.trials {
        assert_eq!(t.obstacles_drawn.len(), t.obstacles);
        if t.status == PlanStatus::Safe {
            let (rate, se) = (t.mc_risk.unwrap(), t.mc_std_error.unwrap());
            assert!(rate <= m.risk_bound + 3.0 * se, "size {} mission {}: MC {rate} ± {se}", t.obstacles, t.index);
        } else {
            assert!(t.reason.is_some());
        }
    }
    for s in &report.summaries {
        assert_eq!(s.missions, 2);
        let found = report.trials.iter().filter(|t| t.obstacles == s.obstacles && t.reference_cost.is_some()).count();
        assert!(s.feasible == found && s.plant_safe_within_3se.is_none());
    }
    // Seeded: the same missions again.
    let again = laplass::bench::random::random(&m, &[1], 1, 0, |_, _| {}).unwrap();
    assert_eq!(again.trials[0].obstacles_drawn[0].center, report.trials[0].obstacles_drawn[0].center);
}

#[test]
fn a_generator_given_other_first_guesses_keeps_the_cheapest_candidate_of_them() {
    use laplass::planner::CandidateGenerator;
    use nalgebra::DVector;
    let m = dubins();
    let planner = MissionPlanner::new(&m).unwrap();
    // A first guess by a wide detour below both obstacles: sequential convexification from it
    // settles in a dearer optimum than from the straight line.
    let points = [[0.0, 0.0], [0.5, -0.4], [1.0, 0.5]].map(|p| DVector::from_column_slice(&p));
    let detour = planner.dubins().polyline_guess(&points, m.horizon);
    let from_detour = planner.generator_from(detour.clone()).generate(&[]).unwrap();
    let mut straight = planner.generator();
    let straight_guess = straight.guess.clone();
    let from_straight = straight.generate(&[]).unwrap();
    assert!(from_detour.cost > 1.05 * from_straight.cost, "{} against {}", from_detour.cost, from_straight.cost);

    let mut both = planner.generator_from(detour);
    both.other_guesses = vec![straight_guess];
    let kept = both.generate(&[]).unwrap();
    assert_eq!(kept.controls, from_straight.controls);
    assert_eq!(kept.qp_solves, from_detour.qp_solves + from_straight.qp_solves);
    // The other guesses serve one call; the next starts from the kept candidate.
    assert!(both.other_guesses.is_empty());
    assert_eq!(both.guess, kept.controls);
}

/// `missions/dubins.yaml` with four obstacles of `laplass bench random` (size 4, mission
/// 28) between the start and the goal, and `planner` settings added.
fn dubins_among_four(planner: &str) -> Mission {
    edited(|t| {
        let (head, rest) = t.split_once("obstacles:\n").unwrap();
        let (_, tail) = rest.split_once("bounds:").unwrap();
        let obstacles = "obstacles:
  - {center: [0.7388, 0.2821], semi_axes: [0.1234, 0.1269], angle_deg: 81.31}
  - {center: [0.4125, 0.4798], semi_axes: [0.1261, 0.0457], angle_deg: 3.37}
  - {center: [0.5999, 0.4526], semi_axes: [0.0448, 0.0995], angle_deg: 177.58}
  - {center: [0.4690, 0.4834], semi_axes: [0.1259, 0.0706], angle_deg: 150.36}
";
        format!("{head}{obstacles}bounds:{tail}")
            .replace("planner: {samples: 10000", &format!("planner: {{{planner}samples: 10000"))
    })
}

#[test]
fn a_route_whose_loop_fails_is_planned_around_the_obstacles_inflated_by_a_margin() {
    use laplass::planner::RouteOutcome;
    // Without the fallback, the cheap routes' loops fail (their safety constraints close
    // the gaps between the obstacles) and a long way round is the plan.
    let m = dubins_among_four("margin_fallback: false, ");
    let without = MissionPlanner::new(&m).unwrap().plan(0).unwrap();
    assert!(without.routes.iter().all(|t| t.outcome != RouteOutcome::Inflated && t.margin.is_none()));
    let failed = |t: &&laplass::planner::RouteTrial| {
        matches!(t.outcome, RouteOutcome::Planned(PlanStatus::Infeasible | PlanStatus::IterationLimit))
    };
    assert!(without.routes.iter().any(|t| failed(&t)), "no route's loop fails here now: pick other obstacles");

    let m = dubins_among_four("");
    let planner = MissionPlanner::new(&m).unwrap();
    let outcome = planner.plan(0).unwrap();
    assert_eq!(outcome.status, PlanStatus::Safe, "{:?}", outcome.reason);
    let plan = outcome.plan().unwrap();
    assert!(plan.risk.total <= m.risk_bound);
    assert_safe_under_monte_carlo(&planner, &m, &plan.candidate.controls, 0);
    let inflated: Vec<_> = outcome.routes.iter().filter(|t| t.outcome == RouteOutcome::Inflated).collect();
    assert!(!inflated.is_empty(), "the fallback planned no route");
    // Here the plan is an inflated route's, the cheapest of them, and cheaper than the plan
    // without the fallback.
    let cost = plan.candidate.cost;
    assert!(
        cost < without.plan().unwrap().candidate.cost,
        "{cost} against {:?}",
        without.plan().map(|p| p.candidate.cost)
    );
    for t in &inflated {
        assert!(t.reason.is_some(), "an inflated route keeps its loop's reason");
        assert!(t.cost.unwrap() >= cost - 1e-9);
    }
    let best = inflated.iter().min_by(|a, b| a.cost.unwrap().total_cmp(&b.cost.unwrap())).unwrap();
    assert!((best.cost.unwrap() - cost).abs() < 1e-9);
    // Its nominal path keeps the margin out of every obstacle.
    let margin = best.margin.unwrap();
    assert!(margin > 0.0);
    let obstacles = planner.obstacles();
    for (t, p) in plan.candidate.positions.iter().enumerate().skip(1) {
        for o in obstacles {
            let d = o.signed_distance(p);
            assert!(d >= margin - 1e-3, "step {t}: {d} from an obstacle, margin {margin}");
        }
    }
}
