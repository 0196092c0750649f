//! The in-flight procedure as a pure state machine: fed the vehicle's position samples with
//! their times, it watches the flight against the plan ([`Monitor`]) and says what to do
//! next: keep streaming, settle at the goal box's centre once the plan's time is up (a plan
//! without a stopping tail; one with a tail ends held at its last target), stop
//! (the checked stop of [`crate::stopping`]) and replan after leaving the flow tube, or
//! continue the plan with a replan spliced in ([`FlightProcedure::splice`]), or finish with an [`Ending`] and its reason. A
//! non-finite position, or none for [`POSITION_TIMEOUT_US`], is a fault that ends the flight.
//! Clearance is watched over every position, holds and replans included, and after the end
//! until the vehicle is at rest ([`FlightProcedure::watch_after_end`]): a hold commanded at
//! speed is a manoeuvre that can hit something.
//!
//! An identification program ([`FlightProcedure::program`]) is flown the same way, with no
//! tube, goal or replan: it ends once its time is up ([`End::Flown`]), or as soon as the
//! vehicle is outside the program's box ([`End::LeftBox`]).
//!
//! [`crate::session`] carries the actions out (setpoints, the hold command, the planner, the
//! operator's question); nothing here does I/O or reads a clock, so the rules are tested
//! directly.

use crate::monitor::{self, FlightStats, Monitor, Progress};
use crate::planning::{FlightPlan, PlanError};
use crate::report::Ending;
use crate::setpoint::Reference;
use laplass_problem::mission::Mission;

/// How long the vehicle stays in the goal box after the plan's end before the flight counts
/// as reached [s].
pub const GOAL_DWELL_S: f64 = 0.5;
/// How long after the plan's end the vehicle may take to settle in the goal box [s].
pub const SETTLE_LIMIT_S: f64 = 5.0;
/// Silence of the vehicle's position in flight after which it is a fault [µs]: the plan is
/// flown blind past this (positions come at 30-50 Hz).
pub const POSITION_TIMEOUT_US: u64 = 500_000;
/// The vehicle is at rest after the end once slower than this [m/s] ...
pub const REST_SPEED_MPS: f64 = 0.15;
/// ... for this long [s].
pub const REST_DWELL_S: f64 = 0.5;
/// The longest watch after the end [s]: a vehicle drifting in wind never comes to rest.
pub const WATCH_LIMIT_S: f64 = 10.0;

/// What the session does after a sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Keep streaming what is streaming.
    Continue,
    /// The plan's time is up and it ends in the goal box: hold at this point (the box's
    /// centre) while the vehicle settles.
    Settle([f64; 3]),
    /// Left the tube before the plan's end, with a replan left: hold at `from` (where the
    /// vehicle is) and plan again from there, then [`FlightProcedure::fly_replan`] or
    /// [`FlightProcedure::replan_declined`] / [`FlightProcedure::replan_failed`].
    Replan { from: [f64; 3] },
    /// The flight is over: command a hold and end with [`End::ending`] and [`End::reason`].
    Finish(End),
}

/// How a flight that took off ends.
#[derive(Debug, Clone, PartialEq)]
pub enum End {
    /// In the goal box after the plan's end.
    Reached,
    /// The settle time ran out with the vehicle never in the goal box after the plan's end.
    NotReached,
    /// Left the tube with the replan limit used up.
    ReplanLimit { replans: usize },
    /// The planner found no plan from where the vehicle left the tube.
    ReplanFailed(String),
    /// The operator did not want the new plan.
    ReplanDeclined,
    /// The vehicle reported a position that is not a number.
    BadPosition([f64; 3]),
    /// No position from the vehicle for this long [s].
    PositionLost { silent_s: f64 },
    /// An identification program flown to its end.
    Flown,
    /// The vehicle was outside the identification box, here.
    LeftBox([f64; 3]),
}

impl End {
    pub fn ending(&self) -> Ending {
        match self {
            End::Reached => Ending::Reached,
            End::NotReached => Ending::NotReached,
            End::Flown => Ending::Flown,
            End::LeftBox(_)
            | End::ReplanLimit { .. }
            | End::ReplanFailed(_)
            | End::ReplanDeclined
            | End::BadPosition(_)
            | End::PositionLost { .. } => Ending::Aborted,
        }
    }

    /// The report's reason; `position` is where the vehicle is once the hold is commanded.
    pub fn reason(&self, position: [f64; 3]) -> String {
        match self {
            End::Reached => "goal box reached; vehicle holding there".into(),
            End::NotReached => format!("plan flown; the vehicle ended at {position:?}, outside the goal box; holding"),
            End::ReplanLimit { replans } => format!("left the flow tube again after {replans} replans; holding"),
            End::ReplanFailed(e) => format!("replanning failed: {e}; holding"),
            End::ReplanDeclined => "the operator declined the replan; holding".into(),
            End::BadPosition(p) => format!("the vehicle reported a non-finite position {p:?}; holding"),
            End::PositionLost { silent_s } => {
                format!("no position from the vehicle for {silent_s:.1} s in flight; holding")
            }
            End::Flown => "identification program flown to its end; holding".into(),
            End::LeftBox(p) => format!("the vehicle left the identification box at {p:?}; holding"),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// A plan is loaded; its stream has not started yet ([`FlightProcedure::start_leg`]).
    Ready,
    Flying,
    /// Holding while a new plan is made and shown.
    Replanning,
    Done,
}

/// One plan flown: the decision state of the samples since its stream started.
#[derive(Debug, Clone)]
struct Leg {
    start_us: u64,
    duration_s: f64,
    /// Time of the last sample taken; the vehicle's state repeats between its messages.
    last_sample_us: u64,
    /// When the vehicle was first in the goal box after the plan's end [s into the leg].
    reached_at_s: Option<f64>,
    /// The plan's time is up (the settle target, if any, was given).
    settling: bool,
}

/// How long an identification program's last hover is watched past its end [s].
pub const PROGRAM_END_S: f64 = 1.0;

/// See the module documentation.
pub struct FlightProcedure {
    monitor: Monitor,
    /// An identification program: flown to its end inside the monitor's goal box (its box).
    program: bool,
    goal: (Vec<f64>, Vec<f64>),
    position_dim: usize,
    max_replans: usize,
    replans: usize,
    /// Whether a leg has ended (the flight's figures are shown from then on).
    leg_ended: bool,
    phase: Phase,
    leg: Leg,
    /// Time of the last position taken outside a leg (holds, replans, after the end).
    last_watch_us: u64,
    /// After the end: when the watch started, and since when the vehicle has been at rest.
    stopping: Option<(u64, Option<u64>)>,
    /// The plan flown ends in a stopping tail ([`FlightPlan::goal_knot`]): held at its last
    /// target, the end the validator checked, with no settle move after it.
    tailed: bool,
}

impl FlightProcedure {
    /// A flight of `plan` in `mission` with at most `max_replans` replans.
    pub fn new(mission: &Mission, plan: &FlightPlan, max_replans: usize) -> Self {
        let mut f = Self::with(
            Monitor::new(mission, plan),
            (mission.goal.aabb.min.clone(), mission.goal.aabb.max.clone()),
            mission.model.position_dim(),
            max_replans,
        );
        f.tailed = plan.has_stopping_tail();
        f
    }

    /// An identification program's flight: `reference` inside the box `min..max` (NED).
    pub fn program(reference: Reference, min: [f64; 3], max: [f64; 3]) -> Self {
        let mut f = Self::with(Monitor::program(reference, min, max), (min.to_vec(), max.to_vec()), 3, 0);
        f.program = true;
        f
    }

    fn with(monitor: Monitor, goal: (Vec<f64>, Vec<f64>), position_dim: usize, max_replans: usize) -> Self {
        FlightProcedure {
            monitor,
            program: false,
            goal,
            position_dim,
            max_replans,
            replans: 0,
            leg_ended: false,
            phase: Phase::Ready,
            leg: Leg { start_us: 0, duration_s: 0.0, last_sample_us: 0, reached_at_s: None, settling: false },
            last_watch_us: 0,
            stopping: None,
            tailed: false,
        }
    }

    /// The reference of the plan being flown (or about to be).
    pub fn reference(&self) -> &Reference {
        self.monitor.reference()
    }

    /// Replans so far (a failed or declined one included).
    pub fn replans(&self) -> usize {
        self.replans
    }

    /// The flight's figures: None until the first leg ends (by leaving the tube or
    /// finishing); the clearance and collisions count every position taken since.
    pub fn stats(&self) -> Option<&FlightStats> {
        self.leg_ended.then_some(&self.monitor.stats)
    }

    /// The stream of the current plan started at `now_us`: its time counts from here.
    pub fn start_leg(&mut self, now_us: u64) {
        debug_assert_eq!(self.phase, Phase::Ready, "a leg starts once per plan");
        self.phase = Phase::Flying;
        self.leg = Leg {
            start_us: now_us,
            duration_s: self.monitor.reference().duration_s(),
            last_sample_us: 0,
            reached_at_s: None,
            settling: false,
        };
    }

    /// Takes the vehicle's position `p` sampled at `t_us`. None when there is nothing to
    /// decide: no leg flying, or the sample was already taken (the state is polled faster
    /// than positions arrive).
    /// A non-finite position ends the flight ([`End::BadPosition`]).
    pub fn on_position(&mut self, t_us: u64, p: [f64; 3]) -> Option<(Progress, Action)> {
        let finite = p.iter().all(|v| v.is_finite());
        if self.phase != Phase::Flying || t_us == self.leg.last_sample_us {
            return None;
        }
        self.leg.last_sample_us = t_us;
        let t_s = t_us.saturating_sub(self.leg.start_us) as f64 * 1e-6;
        if !finite {
            self.leg_ended = true;
            let d = self.leg.duration_s;
            let fraction = if d > 0.0 { (t_s / d).clamp(0.0, 1.0) } else { 1.0 };
            let g = Progress {
                t_s,
                fraction,
                tracking_error_m: f64::NAN,
                path_distance_m: f64::NAN,
                tube_sigma: f64::INFINITY,
                clearance_m: f64::NAN,
                in_goal: false,
            };
            return Some((g, self.finish(End::BadPosition(p))));
        }
        let g = self.monitor.update(t_s, p);
        let action = self.decide(&g, p);
        Some((g, action))
    }

    /// Takes the vehicle's position `p` sampled at `t_us` outside a leg (holding for a replan
    /// or the operator's answer, before a leg, after the end): it decides nothing, but counts
    /// for the clearance and collisions. In a leg [`Self::on_position`] takes the samples, so
    /// this does nothing then; a non-finite or repeated sample is left out.
    pub fn watch(&mut self, t_us: u64, p: [f64; 3]) {
        if self.phase != Phase::Flying && p.iter().all(|v| v.is_finite()) && t_us != self.last_watch_us {
            self.last_watch_us = t_us;
            self.monitor.clearance(p);
        }
    }

    /// The time-driven part, at `now_us`, with `heard_us` the time of the vehicle's last
    /// heartbeat: in a leg, a vehicle that is heard but whose position has been silent for
    /// [`POSITION_TIMEOUT_US`] ends the flight ([`End::PositionLost`]). A vehicle that is not
    /// heard either is a link loss, which the link's own timeout and procedure handle.
    pub fn on_time(&mut self, now_us: u64, heard_us: u64) -> Option<Action> {
        if self.phase != Phase::Flying {
            return None;
        }
        let last = self.leg.start_us.max(self.leg.last_sample_us);
        let silent = now_us.saturating_sub(last);
        if silent <= POSITION_TIMEOUT_US || heard_us <= last {
            return None;
        }
        self.leg_ended = true;
        Some(self.finish(End::PositionLost { silent_s: silent as f64 * 1e-6 }))
    }

    /// After the flight's end (the hold commanded): takes the vehicle's position and speed at
    /// `t_us`; true while the watch goes on, until the vehicle has been slower than
    /// [`REST_SPEED_MPS`] for [`REST_DWELL_S`], or [`WATCH_LIMIT_S`] after the first call.
    /// However the flight ended (an abort or a failure included), it is over from here.
    pub fn watch_after_end(&mut self, t_us: u64, p: [f64; 3], speed_mps: f64) -> bool {
        self.phase = Phase::Done;
        // An end before any leg flew (a failure as the first stream started) has no figures.
        self.leg_ended |= self.monitor.stats.samples > 0;
        self.watch(t_us, p);
        let (start, rest_since) = self.stopping.get_or_insert((t_us, None));
        let start = *start;
        *rest_since =
            if speed_mps.is_finite() && speed_mps < REST_SPEED_MPS { rest_since.or(Some(t_us)) } else { None };
        let at_rest = rest_since.is_some_and(|r| t_us.saturating_sub(r) as f64 * 1e-6 >= REST_DWELL_S);
        let watched = t_us.saturating_sub(start) as f64 * 1e-6;
        let stats = &mut self.monitor.stats;
        stats.watched_after_end_s = watched;
        stats.at_rest_after_end = Some(at_rest);
        !at_rest && watched < WATCH_LIMIT_S
    }

    fn decide(&mut self, g: &Progress, p: [f64; 3]) -> Action {
        let (t_s, duration) = (g.t_s, self.leg.duration_s);
        if self.program {
            self.leg_ended = !g.in_goal || t_s >= duration + PROGRAM_END_S;
            return match (g.in_goal, self.leg_ended) {
                (false, _) => self.finish(End::LeftBox(p)),
                (true, true) => self.finish(End::Flown),
                (true, false) => Action::Continue,
            };
        }
        // Off the tube after the plan's end is the settling at the goal's centre, not a fault.
        if monitor::left_tube(g) && t_s < duration {
            self.leg_ended = true;
            if self.replans >= self.max_replans {
                return self.finish(End::ReplanLimit { replans: self.replans });
            }
            self.replans += 1;
            self.phase = Phase::Replanning;
            return Action::Replan { from: p };
        }
        let mut settle = None;
        if t_s >= duration && !self.leg.settling {
            self.leg.settling = true;
            settle = self.settle_target();
        }
        if g.in_goal && t_s >= duration {
            self.leg.reached_at_s.get_or_insert(t_s);
        }
        let dwelt = self.leg.reached_at_s.is_some_and(|r| t_s >= r + GOAL_DWELL_S);
        if dwelt || t_s > duration + SETTLE_LIMIT_S {
            self.leg_ended = true;
            // In the goal at some time after the plan's end counts, dwell done or not.
            let end = if self.leg.reached_at_s.is_some() { End::Reached } else { End::NotReached };
            // A settle target given on this sample too would be stopped by the hold at once.
            return self.finish(end);
        }
        settle.map_or(Action::Continue, Action::Settle)
    }

    /// The cheapest plan ends on the goal box's edge, where any tracking error is outside.
    /// Finish at the box's centre: a straight line inside the box. Only for a plan that ends
    /// in the box without a stopping tail (a 2-D mission's box has no height, so it keeps
    /// the plan's): a tail's hold is the end the validator checked, and a move after it is
    /// not (an obstacle may stand in the box).
    fn settle_target(&self) -> Option<[f64; 3]> {
        if self.tailed {
            return None;
        }
        let last = *self.monitor.reference().knots().last().expect("a plan has knots");
        if !self.monitor.in_goal(last) {
            return None;
        }
        let (lo, hi) = &self.goal;
        let z = if self.position_dim == 3 { 0.5 * (lo[2] + hi[2]) } else { last[2] };
        Some([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), z])
    }

    fn finish(&mut self, end: End) -> Action {
        self.phase = Phase::Done;
        Action::Finish(end)
    }

    /// The new plan is flown: its leg starts with [`Self::start_leg`]. The flight's figures
    /// carry on.
    pub fn fly_replan(&mut self, plan: &FlightPlan) {
        debug_assert_eq!(self.phase, Phase::Replanning);
        self.monitor.replace_plan(plan);
        self.tailed = plan.has_stopping_tail();
        self.phase = Phase::Ready;
    }

    /// The plan flown continues with a replan from knot `at` ([`FlightPlan::splice`]): the
    /// leg goes on, its time counted from the same start.
    pub fn splice(&mut self, plan: &FlightPlan) {
        debug_assert_eq!(self.phase, Phase::Flying);
        self.monitor.replace_plan(plan);
        self.tailed = plan.has_stopping_tail();
        self.leg.duration_s = self.monitor.reference().duration_s();
    }

    /// The checked stop ([`crate::stopping`]) for a vehicle at `p` moving at `v` at `t_us`,
    /// on the plan flown.
    pub fn choose_stop(&self, t_us: u64, p: [f64; 3], v: [f64; 3]) -> crate::stopping::Stop {
        let t_s = t_us.saturating_sub(self.leg.start_us) as f64 * 1e-6;
        crate::stopping::choose(self.monitor.reference(), t_s, p, v, |q| self.monitor.clearance_of(q))
    }

    /// The leg's start [µs on the session clock] and the seconds flown of it by `now_us`.
    pub fn leg_time(&self, now_us: u64) -> (u64, f64) {
        (self.leg.start_us, now_us.saturating_sub(self.leg.start_us) as f64 * 1e-6)
    }

    /// The operator said no to the new plan.
    pub fn replan_declined(&mut self) -> End {
        debug_assert_eq!(self.phase, Phase::Replanning);
        self.phase = Phase::Done;
        End::ReplanDeclined
    }

    /// No new plan.
    pub fn replan_failed(&mut self, error: &PlanError) -> End {
        debug_assert_eq!(self.phase, Phase::Replanning);
        self.phase = Phase::Done;
        End::ReplanFailed(error.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::{LiveState, PlanSummary, TubeStep};

    /// The session time the first leg starts at [µs].
    const START: u64 = 7_000_000;

    fn mission(name: &str) -> Mission {
        let path = format!("{}/../missions/{name}", env!("CARGO_MANIFEST_DIR"));
        laplass_problem::mission::load(std::path::Path::new(&path)).unwrap()
    }

    /// The Dubins mission; its goal box is 0.95..1.05 x 0.45..0.55.
    fn dubins() -> Mission {
        mission("dubins.yaml")
    }

    /// A straight plan of 21 knots 0.1 s apart (2 s) with a tube 5 cm wide (one σ).
    fn line(from: [f64; 3], to: [f64; 3]) -> FlightPlan {
        let knots: Vec<[f64; 3]> = (0..=20)
            .map(|k| {
                let s = k as f64 / 20.0;
                [0, 1, 2].map(|i| from[i] + s * (to[i] - from[i]))
            })
            .collect();
        let tube = knots.iter().map(|k| TubeStep { mean: [k[0], k[1]], cov: [[0.0025, 0.0], [0.0, 0.0025]] }).collect();
        let states = knots
            .iter()
            .map(|&p| LiveState {
                position_ned: p,
                velocity_ned: [0.0; 3],
                attitude: [1.0, 0.0, 0.0, 0.0],
                body_rates: [0.0; 3],
                rotor_rpm: None,
            })
            .collect();
        FlightPlan {
            goal_knot: knots.len() - 1,
            knots,
            dt: 0.1,
            start_velocity: [0.0; 3],
            velocity_targets: None,
            tube,
            rotor_rpm: None,
            states,
            risk_by_step: vec![(1..=20).map(|s| s as f64 * 0.001).collect()],
            summary: PlanSummary {
                planner: "test".into(),
                status: "Success".into(),
                risk_bound: 0.1,
                risk: None,
                cost: None,
                duration_s: 2.0,
                clearance: Vec::new(),
                iterations: 0,
                plan_ms: 0.0,
                start: [from[0], from[1]],
                stopping_tail_s: None,
            },
        }
    }

    /// Ends inside the goal box, off its centre (1, 0.5).
    fn into_goal() -> FlightPlan {
        line([0.0, 0.0, -1.5], [0.97, 0.47, -1.5])
    }

    fn at(leg_start_us: u64, t_s: f64) -> u64 {
        leg_start_us + (t_s * 1e6).round() as u64
    }

    /// A flight of `plan` whose first leg has started.
    fn flying(m: &Mission, plan: &FlightPlan, max_replans: usize) -> FlightProcedure {
        let mut f = FlightProcedure::new(m, plan, max_replans);
        f.start_leg(START);
        f
    }

    /// Feeds the vehicle on the plan's knots every 0.1 s, the last one just after the plan's
    /// end (2.05 s: clear of the boundary); returns the actions.
    fn fly_on_plan(f: &mut FlightProcedure, leg_start_us: u64, plan: &FlightPlan) -> Vec<Action> {
        let n = plan.knots.len();
        (0..n)
            .map(|k| {
                let t = if k + 1 == n { k as f64 * 0.1 + 0.05 } else { k as f64 * 0.1 };
                f.on_position(at(leg_start_us, t), plan.knots[k]).expect("a new sample").1
            })
            .collect()
    }

    fn off_to_the_side(p: [f64; 3]) -> [f64; 3] {
        [p[0], p[1] + 0.3, p[2]]
    }

    #[test]
    fn reaching_the_goal_settles_at_its_centre_and_ends_reached_after_the_dwell() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        let actions = fly_on_plan(&mut f, START, &plan);
        // Streaming until the plan's time is up, then the box's centre.
        assert!(actions[..20].iter().all(|a| *a == Action::Continue), "{actions:?}");
        assert_eq!(actions[20], Action::Settle([1.0, 0.5, -1.5]));
        assert!(f.stats().is_none(), "no figures before the leg ends");
        let centre = [1.0, 0.5, -1.5];
        // In the goal since 2.05 s: still dwelling at 2.5 s, done at 2.6 s.
        assert_eq!(f.on_position(at(START, 2.2), centre).unwrap().1, Action::Continue);
        assert_eq!(f.on_position(at(START, 2.5), centre).unwrap().1, Action::Continue);
        let (g, a) = f.on_position(at(START, 2.6), centre).unwrap();
        assert!(g.in_goal, "{g:?}");
        assert_eq!(a, Action::Finish(End::Reached));
        assert_eq!(End::Reached.ending(), Ending::Reached);
        assert_eq!(End::Reached.reason(centre), "goal box reached; vehicle holding there");
        let stats = f.stats().expect("figures once finished");
        assert!(stats.goal_reached && stats.samples == 24, "{stats:?}");
        assert_eq!(f.replans(), 0);
        // Finished: later samples decide nothing.
        assert_eq!(f.on_position(at(START, 2.7), centre), None);
    }

    /// A plan with a stopping tail ends held at its last target, the end its validation
    /// covered: no settle move to the box's centre after it.
    #[test]
    fn a_plan_with_a_stopping_tail_ends_at_its_hold_without_a_settle_move() {
        let m = dubins();
        let plan = FlightPlan { goal_knot: 15, ..into_goal() };
        assert!(plan.has_stopping_tail() && !into_goal().has_stopping_tail());
        let mut f = flying(&m, &plan, 3);
        let actions = fly_on_plan(&mut f, START, &plan);
        assert!(actions.iter().all(|a| *a == Action::Continue), "{actions:?}");
        let end = *plan.knots.last().unwrap();
        assert_eq!(f.on_position(at(START, 2.2), end).unwrap().1, Action::Continue);
        assert_eq!(f.on_position(at(START, 2.6), end).unwrap().1, Action::Finish(End::Reached));
    }

    #[test]
    fn leaving_the_tube_before_the_plan_ends_asks_for_a_hold_and_a_replan() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        for k in 0..=10 {
            assert_eq!(f.on_position(at(START, k as f64 * 0.1), plan.knots[k]).unwrap().1, Action::Continue);
        }
        let off = off_to_the_side(plan.knots[11]);
        let (g, a) = f.on_position(at(START, 1.1), off).unwrap();
        assert!(monitor::left_tube(&g), "{g:?}");
        assert_eq!(a, Action::Replan { from: off });
        assert_eq!(f.replans(), 1);
        assert_eq!(f.stats().map(|s| s.samples), Some(12), "figures as the vehicle left the tube");
        // While replanning, samples decide nothing.
        assert_eq!(f.on_position(at(START, 1.2), off), None);
        // The new plan from where it left: on it is in the tube (far from the old one), and
        // its time counts from its own start.
        let next = line(off, [0.97, 0.47, -1.5]);
        f.fly_replan(&next);
        assert_eq!(f.on_position(at(START, 1.3), off), None, "no leg until its stream starts");
        let second = at(START, 1.5);
        f.start_leg(second);
        let actions = fly_on_plan(&mut f, second, &next);
        assert!(actions[..20].iter().all(|a| *a == Action::Continue), "{actions:?}");
        assert_eq!(actions[20], Action::Settle([1.0, 0.5, -1.5]));
        assert_eq!(f.replans(), 1);
    }

    #[test]
    fn leaving_the_tube_after_the_plan_ends_is_no_replan() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        for k in 0..20 {
            f.on_position(at(START, k as f64 * 0.1), plan.knots[k]);
        }
        // Off the tube (and the goal) from the plan's end on: settling, then the timeout.
        let off = off_to_the_side(plan.knots[20]);
        for (t, want) in [(2.1, Action::Settle([1.0, 0.5, -1.5])), (3.0, Action::Continue), (6.9, Action::Continue)] {
            let (g, a) = f.on_position(at(START, t), off).unwrap();
            assert!(monitor::left_tube(&g) && !g.in_goal, "{g:?}");
            assert_eq!(a, want, "at {t} s");
        }
        assert_eq!(f.on_position(at(START, 7.05), off).unwrap().1, Action::Finish(End::NotReached));
        assert_eq!(f.replans(), 0);
    }

    #[test]
    fn the_settle_timeout_ends_not_reached() {
        // The plan ends short of the goal: no settle target, and never in the goal.
        let m = dubins();
        let plan = line([0.0, 0.0, -1.5], [0.8, 0.3, -1.5]);
        let mut f = flying(&m, &plan, 3);
        let actions = fly_on_plan(&mut f, START, &plan);
        assert!(actions.iter().all(|a| *a == Action::Continue), "no settle target: {actions:?}");
        let end = plan.knots[20];
        assert_eq!(f.on_position(at(START, 6.95), end).unwrap().1, Action::Continue);
        assert_eq!(f.on_position(at(START, 7.05), end).unwrap().1, Action::Finish(End::NotReached));
        assert_eq!(End::NotReached.ending(), Ending::NotReached);
        assert_eq!(
            End::NotReached.reason([0.8, 0.25, -1.5]),
            "plan flown; the vehicle ended at [0.8, 0.25, -1.5], outside the goal box; holding"
        );
        assert!(f.stats().is_some_and(|s| !s.goal_reached));
    }

    #[test]
    fn in_the_goal_only_late_still_ends_reached_at_the_settle_timeout() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        for k in 0..20 {
            f.on_position(at(START, k as f64 * 0.1), plan.knots[k]);
        }
        // Short of the box at the plan's end, in it from 6.8 s: the dwell is not done by the
        // timeout, and the flight counts as reached (as it always has).
        let short = [0.9, 0.47, -1.5];
        assert_eq!(f.on_position(at(START, 2.05), short).unwrap().1, Action::Settle([1.0, 0.5, -1.5]));
        assert_eq!(f.on_position(at(START, 4.0), short).unwrap().1, Action::Continue);
        assert_eq!(f.on_position(at(START, 6.8), [1.0, 0.5, -1.5]).unwrap().1, Action::Continue);
        assert_eq!(f.on_position(at(START, 7.05), [1.0, 0.5, -1.5]).unwrap().1, Action::Finish(End::Reached));
    }

    #[test]
    fn the_replan_limit_aborts() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 1);
        let off = off_to_the_side(plan.knots[5]);
        assert_eq!(f.on_position(at(START, 0.5), off).unwrap().1, Action::Replan { from: off });
        let next = line(off, [0.97, 0.47, -1.5]);
        f.fly_replan(&next);
        let second = at(START, 1.0);
        f.start_leg(second);
        let off_again = off_to_the_side(next.knots[3]);
        let end = End::ReplanLimit { replans: 1 };
        assert_eq!(f.on_position(at(second, 0.3), off_again).unwrap().1, Action::Finish(end.clone()));
        assert_eq!(f.replans(), 1, "no replan past the limit");
        assert_eq!(f.stats().map(|s| s.samples), Some(2));
        assert_eq!(end.ending(), Ending::Aborted);
        assert_eq!(end.reason(off_again), "left the flow tube again after 1 replans; holding");
        // No replans allowed: the first exit aborts.
        let mut f = flying(&m, &plan, 0);
        assert_eq!(f.on_position(at(START, 0.5), off).unwrap().1, Action::Finish(End::ReplanLimit { replans: 0 }));
    }

    #[test]
    fn a_repeated_sample_time_is_ignored() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        let t = at(START, 0.5);
        assert_eq!(f.on_position(t, plan.knots[5]).unwrap().1, Action::Continue);
        // The same sample again, even one that would be off the tube, is not looked at.
        assert_eq!(f.on_position(t, off_to_the_side(plan.knots[5])), None);
        assert_eq!(f.replans(), 0);
        let (g, _) = f.on_position(at(START, 0.6), plan.knots[6]).unwrap();
        assert!(!monitor::left_tube(&g));
        let off = off_to_the_side(plan.knots[7]);
        assert_eq!(f.on_position(at(START, 0.7), off).unwrap().1, Action::Replan { from: off });
        assert_eq!(f.stats().map(|s| s.samples), Some(3), "the repeat was not counted");
    }

    #[test]
    fn a_declined_or_failed_replan_ends_aborted_with_its_reason() {
        let (m, plan) = (dubins(), into_goal());
        let off = off_to_the_side(plan.knots[5]);
        let mut f = flying(&m, &plan, 3);
        assert!(matches!(f.on_position(at(START, 0.5), off).unwrap().1, Action::Replan { .. }));
        let end = f.replan_declined();
        assert_eq!(end.ending(), Ending::Aborted);
        assert_eq!(end.reason(off), "the operator declined the replan; holding");
        assert_eq!(f.on_position(at(START, 0.6), off), None, "over");
        assert_eq!(f.replans(), 1, "a declined replan counts");

        let mut f = flying(&m, &plan, 3);
        assert!(matches!(f.on_position(at(START, 0.5), off).unwrap().1, Action::Replan { .. }));
        let e = PlanError::InsideObstacle { x: 0.5, y: 0.25, name: "obstacle 0".into() };
        let end = f.replan_failed(&e);
        assert_eq!(end.ending(), Ending::Aborted);
        assert_eq!(
            end.reason(off),
            "replanning failed: the vehicle is at (0.50, 0.25), inside obstacle obstacle 0; move it out before planning; holding"
        );
        assert_eq!(f.on_position(at(START, 0.6), off), None, "over");
    }

    #[test]
    fn the_settle_target_is_the_goal_centre_at_the_plans_height_in_2d_and_the_boxs_in_3d() {
        // 2-D: the box has no height; the plan's (-2.0) is kept.
        let m = dubins();
        let plan = line([0.0, 0.0, -2.0], [1.04, 0.54, -2.0]);
        let mut f = flying(&m, &plan, 3);
        assert_eq!(fly_on_plan(&mut f, START, &plan)[20], Action::Settle([1.0, 0.5, -2.0]));
        // 3-D: the avoid mission's box is -3.5..-2.7 x 0.85..1.65 x -1.8..-1.2.
        let m = mission("avoid.yaml");
        let plan = line([0.0, 0.0, -1.5], [-3.0, 1.0, -1.3]);
        let mut f = flying(&m, &plan, 3);
        let a = fly_on_plan(&mut f, START, &plan)[20].clone();
        let Action::Settle(c) = a else { panic!("{a:?}") };
        assert!(c.iter().zip([-3.1, 1.25, -1.5]).all(|(a, b)| (a - b).abs() < 1e-12), "{c:?}");
        // A 3-D plan ending above the box (z -1.0) is not in it: no settle target.
        let plan = line([0.0, 0.0, -1.5], [-3.0, 1.0, -1.0]);
        let mut f = flying(&m, &plan, 3);
        assert!(fly_on_plan(&mut f, START, &plan).iter().all(|a| *a == Action::Continue));
    }

    #[test]
    fn a_non_finite_position_in_flight_ends_it_and_is_left_out_of_the_figures() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        f.on_position(at(START, 0.0), plan.knots[0]).unwrap();
        let bad = [f64::NAN, 0.1, -1.5];
        let (g, a) = f.on_position(at(START, 0.1), bad).unwrap();
        assert!(!monitor::left_tube(&g) || g.tube_sigma.is_infinite());
        let Action::Finish(end) = a else { panic!("{a:?}") };
        assert!(matches!(end, End::BadPosition([x, y, _]) if x.is_nan() && y == 0.1), "{end:?}");
        assert_eq!(end.ending(), Ending::Aborted);
        assert!(end.reason([0.0; 3]).contains("non-finite position"));
        let s = f.stats().unwrap();
        assert!(s.min_clearance_m.iter().all(|c| c.1.is_finite()), "{s:?}");
        assert_eq!(s.samples, 1);
    }

    #[test]
    fn silence_of_the_position_in_flight_is_a_fault() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        let heard = at(START, 0.6);
        assert_eq!(f.on_time(START + POSITION_TIMEOUT_US, heard), None, "no sample yet, but not silent long");
        f.on_position(at(START, 0.2), plan.knots[2]).unwrap();
        assert_eq!(f.on_time(at(START, 0.2) + POSITION_TIMEOUT_US, heard), None);
        // Silent and not heard since: a link loss, not this fault.
        assert_eq!(f.on_time(at(START, 0.2) + POSITION_TIMEOUT_US + 1, at(START, 0.2)), None);
        let a = f.on_time(at(START, 0.2) + POSITION_TIMEOUT_US + 1, heard).unwrap();
        assert!(matches!(a, Action::Finish(End::PositionLost { silent_s }) if (silent_s - 0.5).abs() < 1e-5), "{a:?}");
        assert_eq!(f.on_time(at(START, 5.0), at(START, 5.0)), None, "once");
    }

    #[test]
    fn clearance_counts_the_holds_and_the_stop_after_the_end() {
        let (m, plan) = (dubins(), into_goal());
        let mut f = flying(&m, &plan, 3);
        for k in 0..=10 {
            f.on_position(at(START, k as f64 * 0.1), plan.knots[k]).unwrap();
        }
        let off = off_to_the_side(plan.knots[11]);
        assert!(matches!(f.on_position(at(START, 1.1), off).unwrap().1, Action::Replan { .. }));
        let (before, clear) = f.stats().map(|s| (s.collision_samples, s.min_clearance_m[1].1)).unwrap();
        assert!(clear > 0.0);
        // Holding for the replan, the vehicle overshoots into the second obstacle (centre
        // (0.62, 0.48)): no decision, but the collision counts.
        assert_eq!(f.on_position(at(START, 1.2), [0.62, 0.48, -1.5]), None);
        f.watch(at(START, 1.2), [0.62, 0.48, -1.5]);
        f.watch(at(START, 1.2), [0.62, 0.48, -1.5]);
        let s = f.stats().unwrap();
        assert_eq!(s.collision_samples, before + 1);
        assert!(s.min_clearance_m[1].1 < 0.0, "{s:?}");
        // Declined: the flight ends; the watch goes on while the vehicle brakes, until it has
        // been below the rest speed for the dwell.
        f.replan_declined();
        let t0 = at(START, 1.3);
        assert!(f.watch_after_end(t0, [0.6, 0.9, -1.5], 1.0));
        assert!(f.watch_after_end(t0 + 100_000, [0.61, 0.9, -1.5], 0.1));
        assert!(f.watch_after_end(t0 + 400_000, [0.61, 0.9, -1.5], 0.05), "not yet the dwell");
        assert!(!f.watch_after_end(t0 + 600_000, [0.61, 0.9, -1.5], 0.05), "at rest");
        let s = f.stats().unwrap();
        assert_eq!((s.at_rest_after_end, s.watched_after_end_s), (Some(true), 0.6));
        // A vehicle that never stops is watched for the limit, then given up on.
        let mut f = flying(&m, &plan, 0);
        f.on_position(at(START, 0.0), plan.knots[0]).unwrap();
        let a = f.on_position(at(START, 0.1), off_to_the_side(plan.knots[1])).unwrap().1;
        assert!(matches!(a, Action::Finish(End::ReplanLimit { replans: 0 })), "{a:?}");
        assert!(f.watch_after_end(t0, [0.0, 1.0, -1.5], 2.0));
        assert!(!f.watch_after_end(t0 + (WATCH_LIMIT_S * 1e6) as u64, [0.0, 1.0, -1.5], 2.0));
        assert_eq!(f.stats().unwrap().at_rest_after_end, Some(false));
    }

    /// A program in the box -1..1 x -1..1 x -2..0: 2 s from (0, 0, -1) to (0.5, 0, -1).
    fn program() -> FlightProcedure {
        let knots = (0..=20).map(|k| [0.025 * k as f64, 0.0, -1.0]).collect();
        let mut f = FlightProcedure::program(Reference::new(knots, 0.1, [0.0; 3]), [-1.0, -1.0, -2.0], [1.0, 1.0, 0.0]);
        f.start_leg(START);
        f
    }

    #[test]
    fn a_program_is_flown_to_its_end_and_never_replanned() {
        let mut f = program();
        // Far from the reference (no tube to leave) but in the box: it goes on.
        for k in 0..=29 {
            let t = k as f64 * 0.1;
            assert_eq!(f.on_position(at(START, t), [0.9, -0.9, -1.9]).unwrap().1, Action::Continue, "at {t} s");
        }
        // Its time and the last hover's second are up.
        assert_eq!(f.on_position(at(START, 3.01), [0.5, 0.0, -1.0]).unwrap().1, Action::Finish(End::Flown));
        assert_eq!(End::Flown.ending(), Ending::Flown);
        assert_eq!(f.replans(), 0);
        assert!(f.stats().is_some());
    }

    #[test]
    fn a_program_ends_as_soon_as_the_vehicle_leaves_its_box() {
        let mut f = program();
        assert_eq!(f.on_position(at(START, 0.5), [0.1, 0.0, -1.0]).unwrap().1, Action::Continue);
        let out = [0.1, 0.0, 0.05];
        assert_eq!(f.on_position(at(START, 0.6), out).unwrap().1, Action::Finish(End::LeftBox(out)));
        assert_eq!(End::LeftBox(out).ending(), Ending::Aborted);
        assert!(End::LeftBox(out).reason(out).contains("left the identification box"));
    }
}
