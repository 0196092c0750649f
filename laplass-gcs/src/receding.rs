//! Receding-horizon flight: while the vehicle flies a plan, the next one is planned from the
//! state the plan predicts at a hand-over knot a lead time ahead, and spliced into the flown
//! plan at that knot ([`FlightPlan::splice`]), so the stream goes on without a hold or a
//! restart. Pure: times and plans in, requests and verdicts out; the session runs the planner.
//!
//! **Where a replan starts.** At the flown plan's nominal state at the hand-over knot, with
//! the spread the plan's flow tube has there (north and east, the mission's start spread where
//! that is wider): the prediction is as uncertain as the tube says, and a replan validated
//! from a narrower start would make the tube the vehicle is held to shrink at every splice.
//! The vehicle's controller tracks the plan and the monitor holds it to the tube (leaving it
//! ends the leg with a checked stop and a replan from there, [`crate::stopping`]). Starting
//! from the measured state instead would discard the controller's correction and, for a
//! vehicle that lags its reference, make each plan start further behind.
//!
//! **Timing.** Requests come every `period` while no replan is running. The hand-over knot
//! is the first one the plan reaches more than `lead` from now, plus [`SPLICE_KNOTS`]: the
//! reference between knots is a cubic whose tangents use the neighbouring knots, so a splice
//! at knot `h` changes it from knot `h - 2` on, and that time is the deadline. `lead` is the
//! period or 1.5 times the slowest plan of the flight so far, whichever is longer, so a slow
//! planner asks for hand-overs it can meet. A plan that arrives after its deadline, or is not
//! safe, or fails, is dropped and the vehicle flies on the plan it has: that plan was
//! validated to its end, which is in the goal, and then through its stopping tail, where the
//! vehicle is held at the plan's last target until it is at rest (for a model of position
//! targets; see `laplass::planner::latent`). So the stop that ends a flight whose replans all
//! failed is a checked manoeuvre, charged to the bound with the plan. A replan is for the
//! steps to the flown plan's goal knot ([`FlightPlan::goal_knot`]) and brings its own tail.
//!
//! **The risk bound over a flight.** Each plan's steps are charged to the mission's bound as
//! they are flown: a replan from knot `h` must meet the bound less the validator's risk of
//! entering an obstacle in the flown plan's first `h` steps ([`FlightPlan::risk_of_first`])
//! and less what plans left at a stop took in their flown steps. The flight collides only if
//! one of its pieces does, so by the union bound its risk is at most the sum of the pieces'
//! charges, which is at most the mission's bound whatever is replanned or dropped. This is
//! the validator's own accounting; it assumes, as the validator does, that each plan's start
//! spread covers where the vehicle really is, which the repeated flights check against the
//! plant.

use crate::planning::{FlightPlan, LiveState, PlanBudget, PlanError};
use serde::Serialize;

/// Knots before the hand-over at which a splice starts to change the reference.
pub const SPLICE_KNOTS: usize = 2;
/// A replan needs at least this many steps after the hand-over; the last of a plan is flown
/// as it is.
pub const MIN_STEPS: usize = 5;
/// The lead is at least this many times the slowest plan so far.
const LEAD_PER_PLAN_TIME: f64 = 1.5;
/// The longest replan period: the "at most 0.5 s".
pub const MAX_PERIOD_S: f64 = 0.5;

/// A replan to make: from `start`, the flown plan's nominal state at `handover_knot`, for
/// `budget`, spliced in no later than `deadline_us`.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub requested_us: u64,
    pub handover_knot: usize,
    pub handover_us: u64,
    pub deadline_us: u64,
    pub start: LiveState,
    pub budget: PlanBudget,
}

/// What became of a replan.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "outcome", content = "why")]
pub enum Outcome {
    /// Spliced into the flown plan at its hand-over knot.
    Spliced,
    /// Ready after its deadline: the vehicle flew on.
    Late,
    /// No plan: not safe within the budget, refused, or failed (the planner's words).
    NoPlan(String),
    /// The flight's leg ended (the goal, the tube left, an abort) before it was ready.
    Abandoned,
}

/// One replan in flight, for the report (times in seconds on the session clock).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplanRecord {
    pub requested_s: f64,
    pub handover_knot: usize,
    pub handover_s: f64,
    pub deadline_s: f64,
    /// The steps and risk bound the replan was asked for.
    pub horizon: usize,
    pub risk_budget: f64,
    /// When the planner returned (None: abandoned first).
    pub ready_s: Option<f64>,
    pub planning_ms: Option<f64>,
    /// Deadline less readiness: how much earlier than needed the plan came (negative: late).
    pub margin_ms: Option<f64>,
    /// The new plan's validated risk and cost, when there is one.
    pub risk: Option<f64>,
    pub cost: Option<f64>,
    #[serde(flatten)]
    pub outcome: Outcome,
}

/// See the module documentation.
#[derive(Debug, Clone)]
pub struct Receding {
    /// None: no replans in flight, only the charging of plans left at a stop.
    period_us: Option<u64>,
    risk_bound: f64,
    /// Risk of the steps flown of plans that were left at a stop.
    spent_before: f64,
    last_request_us: Option<u64>,
    slowest_plan_us: u64,
}

impl Receding {
    /// Replans every `period_s` (None: never in flight) in a flight whose mission bound is
    /// `risk_bound`; the first plan took `first_plan_us`.
    ///
    /// # Panics
    /// When the period is not in `(0, MAX_PERIOD_S]` (the command line checks it).
    pub fn new(period_s: Option<f64>, risk_bound: f64, first_plan_us: u64) -> Self {
        if let Some(p) = period_s {
            assert!(p > 0.0 && p <= MAX_PERIOD_S, "replan period {p} s");
        }
        Receding {
            period_us: period_s.map(|p| (p * 1e6).round() as u64),
            risk_bound,
            spent_before: 0.0,
            last_request_us: None,
            slowest_plan_us: first_plan_us,
        }
    }

    /// How far ahead a replan's hand-over lies [µs].
    pub fn lead_us(&self) -> u64 {
        self.period_us.unwrap_or(0).max((self.slowest_plan_us as f64 * LEAD_PER_PLAN_TIME) as u64)
    }

    /// The bound left for a plan that starts after the flown steps charged so far and the
    /// first `steps` steps of `plan`.
    pub fn budget_left(&self, plan: &FlightPlan, steps: usize) -> f64 {
        self.risk_bound - self.spent_before - plan.risk_of_first(steps)
    }

    /// Why no replan can be made while `plan` is flown from its start, if none can: the lead
    /// leaves fewer than [`MIN_STEPS`] steps after the earliest hand-over.
    pub fn out_of_reach(&self, plan: &FlightPlan) -> Option<String> {
        self.period_us?;
        let steps = plan.goal_knot;
        let lead_s = self.lead_us() as f64 * 1e-6;
        let earliest = (lead_s / plan.dt).ceil() as usize + SPLICE_KNOTS;
        (earliest + MIN_STEPS > steps).then(|| {
            format!(
                "no replan in flight: a plan took {:.2} s, so a hand-over lies at least {lead_s:.2} s ahead, which leaves fewer than {MIN_STEPS} of the plan's {steps} steps after it",
                self.slowest_plan_us as f64 * 1e-6
            )
        })
    }

    /// The replan due at `now_us` for `plan`, flown since `leg_start_us`, if any (the caller
    /// asks only while none runs): one every period, none within [`MIN_STEPS`] of the plan's
    /// end, none when the flown steps leave no budget.
    pub fn due(&mut self, now_us: u64, leg_start_us: u64, plan: &FlightPlan) -> Option<Request> {
        let period = self.period_us?;
        if self.last_request_us.is_some_and(|t| now_us < t + period) {
            return None;
        }
        let dt_us = plan.dt * 1e6;
        let ahead = now_us.saturating_sub(leg_start_us) + self.lead_us();
        let handover_knot = (ahead as f64 / dt_us).ceil() as usize + SPLICE_KNOTS;
        // The steps to the goal: the stopping tail after it is the plan's end, not a leg to
        // plan again (each replan brings its own).
        let steps = plan.goal_knot;
        if handover_knot + MIN_STEPS > steps {
            return None;
        }
        let risk_bound = self.budget_left(plan, handover_knot);
        if risk_bound <= 0.0 {
            return None;
        }
        self.last_request_us = Some(now_us);
        let at = |k: usize| leg_start_us + (k as f64 * dt_us).round() as u64;
        Some(Request {
            requested_us: now_us,
            handover_knot,
            handover_us: at(handover_knot),
            deadline_us: at(handover_knot - SPLICE_KNOTS),
            start: plan.states[handover_knot].clone(),
            budget: PlanBudget {
                horizon: steps - handover_knot,
                risk_bound,
                start_sigma_ne: plan
                    .tube
                    .get(handover_knot)
                    .map_or([0.0; 2], |t| [t.cov[0][0].sqrt(), t.cov[1][1].sqrt()]),
                refine: false,
            },
        })
    }

    /// The replan `request` returned `result` at `now_us` after `planning_us` of planning:
    /// its record, and the plan to splice in when it is one.
    pub fn judge(
        &mut self,
        request: &Request,
        result: Result<FlightPlan, PlanError>,
        now_us: u64,
        planning_us: u64,
    ) -> (ReplanRecord, Option<FlightPlan>) {
        self.slowest_plan_us = self.slowest_plan_us.max(planning_us);
        let mut record = self.record(request);
        record.ready_s = Some(s(now_us));
        record.planning_ms = Some(planning_us as f64 * 1e-3);
        record.margin_ms = Some((request.deadline_us as f64 - now_us as f64) * 1e-3);
        let plan = match result {
            Err(e) => {
                record.outcome = Outcome::NoPlan(e.to_string());
                return (record, None);
            }
            Ok(p) => p,
        };
        record.risk = plan.summary.risk;
        record.cost = plan.summary.cost;
        if now_us > request.deadline_us {
            record.outcome = Outcome::Late;
            return (record, None);
        }
        record.outcome = Outcome::Spliced;
        (record, Some(plan))
    }

    /// The record of a replan whose leg ended before it was ready.
    pub fn abandoned(&self, request: &Request) -> ReplanRecord {
        ReplanRecord { outcome: Outcome::Abandoned, ..self.record(request) }
    }

    fn record(&self, r: &Request) -> ReplanRecord {
        ReplanRecord {
            requested_s: s(r.requested_us),
            handover_knot: r.handover_knot,
            handover_s: s(r.handover_us),
            deadline_s: s(r.deadline_us),
            horizon: r.budget.horizon,
            risk_budget: r.budget.risk_bound,
            ready_s: None,
            planning_ms: None,
            margin_ms: None,
            risk: None,
            cost: None,
            outcome: Outcome::Abandoned,
        }
    }

    /// `plan` was left at a stop ([`crate::stopping`]) `flown_s` into it: the steps begun are charged.
    pub fn left_at_stop(&mut self, plan: &FlightPlan, flown_s: f64) {
        let steps = ((flown_s / plan.dt).ceil().max(0.0) as usize).min(plan.knots.len() - 1);
        self.spent_before += plan.risk_of_first(steps);
        self.last_request_us = None;
    }

    /// The risk the flight is charged if it flies `plan` (the plan of the current leg) to its
    /// end: the plans left at stops, and all of this one. At most the mission's bound.
    pub fn charged(&self, plan: &FlightPlan) -> f64 {
        self.spent_before + plan.risk_of_first(plan.knots.len() - 1)
    }

    /// The budget of a plan made after a stop: the mission's horizon, the bound not yet spent.
    pub fn after_stop(&self, horizon: usize) -> PlanBudget {
        PlanBudget { horizon, risk_bound: self.risk_bound - self.spent_before, start_sigma_ne: [0.0; 2], refine: true }
    }
}

/// The report's line on the replans of a flight.
pub fn summary(records: &[ReplanRecord]) -> String {
    let count = |f: fn(&Outcome) -> bool| records.iter().filter(|r| f(&r.outcome)).count();
    let mut planning: Vec<f64> = records.iter().filter_map(|r| r.planning_ms).collect();
    planning.sort_by(f64::total_cmp);
    let margin = records.iter().filter_map(|r| r.margin_ms).fold(f64::INFINITY, f64::min);
    let mut l = format!(
        "in flight   {} replans: {} spliced, {} late, {} without a plan, {} abandoned",
        records.len(),
        count(|o| *o == Outcome::Spliced),
        count(|o| *o == Outcome::Late),
        count(|o| matches!(o, Outcome::NoPlan(_))),
        count(|o| *o == Outcome::Abandoned),
    );
    if !planning.is_empty() {
        l += &format!(
            "; planning median {:.0} ms, max {:.0} ms; least margin {margin:.0} ms",
            planning[planning.len() / 2],
            planning[planning.len() - 1]
        );
    }
    l
}

fn s(us: u64) -> f64 {
    us as f64 * 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::{PlanSummary, TubeStep};

    /// A straight plan of `steps` steps 0.1 s apart along north, each step adding risk `p` of
    /// entering obstacle 0.
    fn plan(steps: usize, p: f64) -> FlightPlan {
        let knots: Vec<[f64; 3]> = (0..=steps).map(|k| [k as f64 * 0.1, 0.0, -1.5]).collect();
        FlightPlan {
            tube: knots.iter().map(|k| TubeStep { mean: [k[0], k[1]], cov: [[0.01, 0.0], [0.0, 0.01]] }).collect(),
            states: knots
                .iter()
                .map(|&position_ned| LiveState {
                    position_ned,
                    velocity_ned: [1.0, 0.0, 0.0],
                    attitude: [1.0, 0.0, 0.0, 0.0],
                    body_rates: [0.0; 3],
                    rotor_rpm: None,
                })
                .collect(),
            goal_knot: steps,
            knots,
            dt: 0.1,
            start_velocity: [0.0; 3],
            velocity_targets: None,
            rotor_rpm: None,
            risk_by_step: vec![(1..=steps).map(|s| s as f64 * p).collect()],
            summary: PlanSummary {
                planner: "test".into(),
                status: "safe".into(),
                risk_bound: 0.1,
                risk: Some(0.05),
                cost: Some(1.0),
                duration_s: steps as f64 * 0.1,
                clearance: Vec::new(),
                iterations: 1,
                plan_ms: 100.0,
                start: [0.0, 0.0],
                stopping_tail_s: None,
            },
        }
    }

    #[test]
    fn requests_come_every_period_with_a_hand_over_past_the_lead() {
        let flown = plan(30, 0.001);
        let mut r = Receding::new(Some(0.5), 0.1, 100_000);
        let start = 1_000_000;
        let q = r.due(start, start, &flown).unwrap();
        // Lead 0.5 s = 5 knots, plus the two a splice changes.
        assert_eq!(q.handover_knot, 7);
        assert_eq!(q.deadline_us, start + 500_000);
        assert_eq!(q.handover_us, start + 700_000);
        assert_eq!(q.start.position_ned, flown.knots[7]);
        assert_eq!(q.budget.horizon, 23);
        // As uncertain as the tube there (0.1 m each way).
        assert!(q.budget.start_sigma_ne.iter().all(|s| (s - 0.1).abs() < 1e-12), "{:?}", q.budget);
        assert!((q.budget.risk_bound - (0.1 - 0.007)).abs() < 1e-12, "{:?}", q.budget);
        // Due by the hand-over: no refinement.
        assert!(!q.budget.refine);
        // Not again within the period.
        assert!(r.due(start + 400_000, start, &flown).is_none());
        let q = r.due(start + 600_000, start, &flown).unwrap();
        assert_eq!(q.handover_knot, 13);
        // None in the last steps.
        assert!(r.due(start + 2_400_000, start, &flown).is_none());
    }

    /// A plan of 30 steps to its goal and a stopping tail of `tail` more.
    fn with_tail(steps: usize, tail: usize, p: f64) -> FlightPlan {
        FlightPlan { goal_knot: steps, ..plan(steps + tail, p) }
    }

    /// The stopping tail is a plan's end, not steps to plan again: a replan is for the steps
    /// to the goal (and brings a tail of its own), the spliced plan reaches the goal where
    /// the replan does, and the risk charged is the whole flown plan's, tail and all.
    #[test]
    fn a_replan_is_for_the_steps_to_the_goal_and_brings_its_own_tail() {
        let flown = with_tail(30, 10, 0.001);
        let mut r = Receding::new(Some(0.5), 0.1, 100_000);
        let q = r.due(1_000_000, 1_000_000, &flown).unwrap();
        assert_eq!((q.handover_knot, q.budget.horizon), (7, 23));
        let next = with_tail(q.budget.horizon, 10, 0.001);
        let spliced = flown.splice(q.handover_knot, &next);
        assert_eq!((spliced.goal_knot, spliced.knots.len()), (30, 41));
        assert!((r.charged(&spliced) - 40.0 * 0.001).abs() < 1e-12, "{}", r.charged(&spliced));
        // None once fewer than MIN_STEPS are left to the goal, though the tail has 10.
        assert!(r.due(1_000_000 + 2_400_000, 1_000_000, &spliced).is_none());
        let why = Receding::new(Some(0.5), 0.1, 1_800_000).out_of_reach(&with_tail(30, 10, 0.0)).unwrap();
        assert!(why.contains("plan's 30 steps"), "{why}");
    }

    #[test]
    fn a_slow_planner_gets_a_longer_lead() {
        let flown = plan(30, 0.0);
        let mut r = Receding::new(Some(0.5), 0.1, 600_000);
        assert_eq!(r.lead_us(), 900_000);
        assert_eq!(r.due(0, 0, &flown).unwrap().handover_knot, 11);
        // A slower replan lengthens it further.
        let q = r.due(1_000_000, 0, &flown).unwrap();
        let (_, next) = r.judge(&q, Ok(plan(q.budget.horizon, 0.0)), 1_500_000, 1_000_000);
        assert!(next.is_some());
        assert_eq!(r.lead_us(), 1_500_000);
    }

    #[test]
    fn a_planner_too_slow_for_the_plan_says_so() {
        let r = Receding::new(Some(0.5), 0.1, 1_800_000);
        let why = r.out_of_reach(&plan(30, 0.0)).unwrap();
        assert!(why.contains("1.80 s") && why.contains("2.70 s"), "{why}");
        assert!(Receding::new(Some(0.5), 0.1, 100_000).out_of_reach(&plan(30, 0.0)).is_none());
        assert!(Receding::new(None, 0.1, 1_800_000).out_of_reach(&plan(30, 0.0)).is_none());
    }

    #[test]
    fn late_unsafe_and_failed_replans_are_dropped() {
        let flown = plan(30, 0.0);
        let mut r = Receding::new(Some(0.5), 0.1, 100_000);
        let q = r.due(0, 0, &flown).unwrap();
        let (rec, next) = r.judge(&q, Ok(plan(q.budget.horizon, 0.0)), q.deadline_us + 1, 400_000);
        assert_eq!((rec.outcome, next), (Outcome::Late, None));
        assert!(rec.margin_ms.unwrap() < 0.0);
        let e = PlanError::NotSafe { status: "iteration_limit".into(), reason: None };
        let (rec, next) = r.judge(&q, Err(e), q.deadline_us - 1, 400_000);
        assert!(matches!(rec.outcome, Outcome::NoPlan(ref why) if why.contains("iteration_limit")) && next.is_none());
        let (rec, next) = r.judge(&q, Ok(plan(q.budget.horizon, 0.0)), q.deadline_us, 400_000);
        assert_eq!(rec.outcome, Outcome::Spliced);
        assert_eq!(rec.margin_ms, Some(0.0));
        assert!(next.is_some());
        assert_eq!(r.abandoned(&q).outcome, Outcome::Abandoned);
    }

    #[test]
    fn the_spliced_plan_stays_within_the_bound() {
        let flown = plan(30, 0.002);
        let mut r = Receding::new(Some(0.5), 0.1, 100_000);
        let q = r.due(0, 0, &flown).unwrap();
        // The replan spends its whole budget, evenly over its steps.
        let b = q.budget;
        let next = plan(b.horizon, b.risk_bound / b.horizon as f64);
        assert!((next.risk_of_first(b.horizon) - b.risk_bound).abs() < 1e-12);
        let spliced = flown.splice(q.handover_knot, &next);
        assert_eq!(spliced.knots.len(), flown.knots.len());
        assert_eq!(spliced.risk_by_step[0].len(), 30);
        assert!((spliced.risk_of_first(7) - flown.risk_of_first(7)).abs() < 1e-15);
        let whole = spliced.risk_of_first(30);
        assert!((whole - 0.1).abs() < 1e-12, "{whole}");
        assert!((r.charged(&spliced) - whole).abs() < 1e-15);
        // Knots up to the hand-over are the flown plan's, then the new plan's.
        assert_eq!(&spliced.knots[..q.handover_knot], &flown.knots[..q.handover_knot]);
        assert_eq!(spliced.knots[q.handover_knot], next.knots[0]);
    }

    #[test]
    fn a_stop_charges_the_steps_flown_and_no_budget_means_no_replan() {
        let flown = plan(30, 0.01);
        let mut r = Receding::new(Some(0.5), 0.1, 100_000);
        r.left_at_stop(&flown, 0.45);
        assert!((r.after_stop(30).risk_bound - 0.05).abs() < 1e-12);
        // Planned while the vehicle holds: no deadline, so the mission's refinement may run.
        assert!(r.after_stop(30).refine);
        // 5 more steps of this plan (to the hand-over) spend the rest: nothing to replan with.
        assert!(r.due(0, 0, &flown).is_none());
        r.left_at_stop(&flown, 0.95);
        assert!(r.after_stop(30).risk_bound <= 1e-12);
    }

    #[test]
    fn without_a_period_nothing_is_replanned_but_stops_are_charged() {
        let flown = plan(30, 0.01);
        let mut r = Receding::new(None, 0.1, 100_000);
        assert!(r.due(0, 0, &flown).is_none());
        r.left_at_stop(&flown, 0.25);
        assert!((r.after_stop(30).risk_bound - 0.07).abs() < 1e-12);
    }
}
