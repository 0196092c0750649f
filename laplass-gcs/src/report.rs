//! The end-of-run report: text for the operator, JSON for `--report FILE`.

use crate::command::CommandRecord;
use crate::confirm::Takeover;
use crate::connection::ConnStats;
use crate::link::{Ignored, LinkEvent, VehicleId};
use crate::monitor::FlightStats;
use crate::planning::PlanSummary;
use crate::setpoint::StreamStats;
use crate::telemetry::StatusText;
use serde::Serialize;

/// How the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// The goal box was reached.
    Reached,
    /// Flown to the end of the plan without reaching the goal box.
    NotReached,
    /// An identification program flown to its end.
    Flown,
    /// Stopped before the end: by the operator, a lost link or a refused command.
    Aborted,
    /// The operator (or the lack of a terminal) said no; nothing was flown.
    Declined,
    /// The plan was uploaded as a mission (`--upload mission`) and not flown from here.
    Uploaded,
    /// Something failed before flying (no vehicle, no plan, a refused command).
    Failed,
}

impl Ending {
    /// The process exit code: 0 reached, flown (an identification program) or uploaded, 2 flown or stopped without reaching,
    /// 3 declined, 1 failure.
    pub fn exit_code(self) -> i32 {
        match self {
            Ending::Reached | Ending::Flown | Ending::Uploaded => 0,
            Ending::NotReached | Ending::Aborted => 2,
            Ending::Declined => 3,
            Ending::Failed => 1,
        }
    }
}

/// One plan and how fast it went out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanRecord {
    pub summary: PlanSummary,
    /// From the vehicle's state to the plan's first setpoint (None: not flown).
    pub timing: Option<PlanTiming>,
}

/// Where the time went from the vehicle's state to the plan's first setpoint, on the ground
/// station's clock (seconds since it started; durations in ms).
///
/// The requirement "planning time plus at most 20 ms" is about the ground station, so what
/// a person or the vehicle takes in between (the operator's answers; the offboard switch,
/// arming and climb) is measured and taken out: `overhead_ms` = `total_ms` − `planning_ms`
/// − `operator_ms` − `vehicle_setup_ms`. It includes `stream_wait_ms`, from the plan's
/// stream start to its first setpoint (the stream restarts its grid for a new plan, so this
/// is the event loop's reaction time, not a wait for the next slot).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanTiming {
    /// Arrival of the LOCAL_POSITION_NED sample the plan started from.
    pub state_s: f64,
    /// The planner call (on its worker thread), start and end.
    pub plan_start_s: f64,
    pub plan_end_s: f64,
    /// The plan's first setpoint handed to the socket.
    pub first_setpoint_s: f64,
    pub total_ms: f64,
    pub planning_ms: f64,
    pub operator_ms: f64,
    pub vehicle_setup_ms: f64,
    /// From the state's arrival to the planner call (part of the overhead).
    pub state_age_ms: f64,
    /// From the plan's stream start to its first setpoint (part of the overhead).
    pub stream_wait_ms: f64,
    pub overhead_ms: f64,
}

/// Collects a [`PlanTiming`] as the flow goes (times in µs on the session clock). Pure.
#[derive(Debug, Clone, Default)]
pub struct PlanClock {
    state_us: u64,
    plan_us: (u64, u64),
    operator_us: u64,
    setup_us: u64,
    stream_start_us: u64,
}

impl PlanClock {
    /// The plan starts from the state that arrived at `state_us`.
    pub fn new(state_us: u64) -> Self {
        PlanClock { state_us, ..Default::default() }
    }

    pub fn planned(&mut self, start_us: u64, end_us: u64) {
        self.plan_us = (start_us, end_us);
    }

    /// Time spent waiting for the operator.
    pub fn operator(&mut self, us: u64) {
        self.operator_us += us;
    }

    /// Time the vehicle took to switch mode, arm and climb (operator time not included).
    pub fn vehicle_setup(&mut self, us: u64) {
        self.setup_us += us;
    }

    pub fn stream_started(&mut self, at_us: u64) {
        self.stream_start_us = at_us;
    }

    pub fn finish(&self, first_setpoint_us: u64) -> PlanTiming {
        let ms = |us: u64| us as f64 * 1e-3;
        let total = first_setpoint_us.saturating_sub(self.state_us);
        let planning = self.plan_us.1.saturating_sub(self.plan_us.0);
        PlanTiming {
            state_s: self.state_us as f64 * 1e-6,
            plan_start_s: self.plan_us.0 as f64 * 1e-6,
            plan_end_s: self.plan_us.1 as f64 * 1e-6,
            first_setpoint_s: first_setpoint_us as f64 * 1e-6,
            total_ms: ms(total),
            planning_ms: ms(planning),
            operator_ms: ms(self.operator_us),
            vehicle_setup_ms: ms(self.setup_us),
            state_age_ms: ms(self.plan_us.0.saturating_sub(self.state_us)),
            stream_wait_ms: ms(first_setpoint_us.saturating_sub(self.stream_start_us)),
            overhead_ms: ms(total.saturating_sub(planning + self.operator_us + self.setup_us)),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub mission: String,
    pub ending: Ending,
    /// Why it ended so, for the operator.
    pub reason: String,
    pub reached: bool,
    pub vehicle: Option<VehicleId>,
    pub plans: Vec<PlanRecord>,
    /// Replans after leaving the tube (each from a hold).
    pub replans: usize,
    /// Receding-horizon replans made in flight (`--replan-period`), spliced or not.
    pub in_flight_replans: Vec<crate::receding::ReplanRecord>,
    /// The stops on leaving the flow tube, each with both predictions' clearances.
    pub stops: Vec<crate::stopping::Stop>,
    /// Why no replan could be made in flight, when `--replan-period` asked for them.
    pub in_flight_note: Option<String>,
    /// The risk the flight's plans take by the validator's accounting, over the steps flown
    /// of each plan and the rest of the last ([`crate::receding`]); at most the mission's bound.
    pub charged_risk: Option<f64>,
    /// Smallest clearance to any obstacle over the flight [m] (None: nothing flown).
    pub min_clearance_m: Option<f64>,
    pub flight: Option<FlightStats>,
    pub final_position: Option<[f64; 3]>,
    /// The setpoint stream as sent (the vehicle's own summary has it as received).
    pub setpoints: Option<StreamStats>,
    /// SET_ACTUATOR_CONTROL_TARGETs sent (the planned rotor speeds, with the positions).
    pub actuator_setpoints: usize,
    /// What became of the plans' rotor speeds (None: no plan had any).
    pub rotor_speeds: Option<String>,
    pub link_events: Vec<LinkEvent>,
    /// Whether the link was authenticated (signing) and how.
    pub link_security: String,
    /// Frames that changed nothing (unsigned, another address, system or component).
    pub link_ignored: Ignored,
    /// Autopilots heard that were not the vehicle.
    pub others_heard: Vec<VehicleId>,
    /// The vehicle changed mode or arming on its own in flight (the flight ended there).
    pub takeover: Option<Takeover>,
    pub commands: Vec<CommandRecord>,
    pub mission_upload: Option<String>,
    pub statustext: Vec<StatusText>,
    pub tlog: String,
    pub traffic: ConnStats,
    /// The identification program flown (None: a mission).
    pub identification: Option<crate::identify::Summary>,
}

impl Report {
    /// The text version.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let mut line = |l: String| {
            s.push_str(&l);
            s.push('\n');
        };
        line(format!("== laplass-gcs report: {} ==", self.mission));
        line(format!("result      {:?}: {}", self.ending, self.reason));
        match &self.identification {
            Some(p) => p.lines().into_iter().for_each(&mut line),
            None => line(format!("goal        {}", if self.reached { "reached" } else { "not reached" })),
        }
        if let Some(c) = self.min_clearance_m {
            line(format!("clearance   {c:.3} m minimum over the flight"));
        }
        if let Some(f) = &self.flight {
            // An identification program has no flow tube.
            let tube = match self.identification {
                None => format!("; {:.2} sigma max from the flow tube", f.max_tube_sigma),
                Some(_) => String::new(),
            };
            line(format!(
                "tracking    {:.3} m max, {:.3} m rms; {:.3} m max from the nominal path{tube}",
                f.max_tracking_error_m, f.rms_tracking_error_m, f.max_path_distance_m
            ));
            for (n, c) in &f.min_clearance_m {
                line(format!("clearance   {n}: {c:.3} m"));
            }
            if f.collision_samples > 0 {
                line(format!("COLLISION   {} position samples inside an obstacle", f.collision_samples));
            }
            if let Some(rest) = f.at_rest_after_end {
                let how = if rest { "until at rest" } else { "and it was still moving when the watch gave up" };
                line(format!("stop        watched {:.1} s after the end, {how}", f.watched_after_end_s));
            }
        }
        for (k, t) in self.plans.iter().enumerate().filter_map(|(k, p)| Some((k, p.timing.as_ref()?))) {
            line(format!(
                "latency     plan {}: state to first setpoint {:.1} ms = planning {:.1} + operator {:.1} + vehicle setup {:.1} + ground station {:.1} (state age {:.1}, stream start {:.1})",
                k + 1,
                t.total_ms,
                t.planning_ms,
                t.operator_ms,
                t.vehicle_setup_ms,
                t.overhead_ms,
                t.state_age_ms,
                t.stream_wait_ms
            ));
        }
        line(format!("replans     {}", self.replans));
        for s in &self.stops {
            line(format!(
                "stopped     {} at ({:.2}, {:.2}, {:.2}): predicted clearance along the plan {:.3} m, in place {:.3} m",
                match s.kind {
                    crate::stopping::StopKind::AlongPlan => "along the plan",
                    crate::stopping::StopKind::InPlace => "in place",
                },
                s.at[0],
                s.at[1],
                s.at[2],
                s.along_plan_clearance_m,
                s.in_place_clearance_m
            ));
        }
        if !self.in_flight_replans.is_empty() {
            line(crate::receding::summary(&self.in_flight_replans));
        }
        if let Some(why) = &self.in_flight_note {
            line(format!("in flight   {why}"));
        }
        if let Some(r) = self.charged_risk {
            line(format!(
                "risk        {r:.4} charged to the flight by its plans (flown steps and the last plan's rest)"
            ));
        }
        if let Some(st) = &self.setpoints {
            line(format!(
                "setpoints   {} sent at {:.1} Hz (period {:.1} ms, jitter {:.2} ms std, {:.2} ms max)",
                st.count, st.rate_hz, st.period_ms, st.jitter_std_ms, st.jitter_max_ms
            ));
        }
        if let Some(r) = &self.rotor_speeds {
            line(format!(
                "rotors      planned speeds {r}; {} SET_ACTUATOR_CONTROL_TARGET sent",
                self.actuator_setpoints
            ));
        }
        line(format!("security    link {}", self.link_security));
        let addr = |a: &Option<std::net::SocketAddr>| a.map_or("-".to_owned(), |a| a.to_string());
        for e in &self.link_events {
            line(match e {
                LinkEvent::Discovered { t_s, vehicle } => format!(
                    "link        {t_s:.2} s: vehicle {}/{} ({}, MAVLink {}) at {}",
                    vehicle.system_id,
                    vehicle.component_id,
                    vehicle.autopilot,
                    vehicle.mavlink_version,
                    addr(&vehicle.address)
                ),
                LinkEvent::Several { t_s, candidates } => format!(
                    "link        {t_s:.2} s: {} autopilots answered: {}",
                    candidates.len(),
                    candidates.iter().map(VehicleId::describe).collect::<Vec<_>>().join("; ")
                ),
                LinkEvent::Lost { t_s, silent_s } => {
                    format!("link        {t_s:.2} s: LOST after {silent_s:.1} s without a heartbeat")
                }
                LinkEvent::Regained { t_s, after_s, state } => {
                    format!("link        {t_s:.2} s: regained after {after_s:.1} s, vehicle {state}")
                }
                LinkEvent::Moved { t_s, after_s, previous, vehicle, state } => format!(
                    "link        {t_s:.2} s: vehicle back after {after_s:.1} s at a NEW address {} (was {}), vehicle {state}",
                    addr(&vehicle.address),
                    addr(previous)
                ),
                LinkEvent::Impostor { t_s, system_id, component_id, address } => format!(
                    "link        {t_s:.2} s: heartbeats as vehicle {system_id}/{component_id} from {}: ignored",
                    addr(address)
                ),
                LinkEvent::OtherAutopilot { t_s, vehicle } => {
                    format!("link        {t_s:.2} s: another autopilot, {}: ignored", vehicle.describe())
                }
            });
        }
        let i = &self.link_ignored;
        if i.total() > 0 {
            line(format!(
                "ignored     {} frames: {} unsigned, {} badly signed, {} from another address, {} another system, {} another component, {} before discovery",
                i.total(),
                i.unsigned,
                i.bad_signature,
                i.other_address,
                i.other_system,
                i.other_component,
                i.before_discovery
            ));
        }
        if let Some(t) = &self.takeover {
            line(format!("vehicle     {:.2} s: reported {} instead of {}: flight ended", t.t_s, t.seen, t.expected));
        }
        for c in &self.commands {
            line(format!(
                "command     {:.2} s {} -> {} ({} sent, {:.0} ms)",
                c.t_s, c.command, c.result, c.transmissions, c.duration_ms
            ));
        }
        if let Some(m) = &self.mission_upload {
            line(format!("mission     {m}"));
        }
        line(format!("tlog        {} ({} frames)", self.tlog, self.traffic.tlog_records));
        if let Some(e) = &self.traffic.tlog_error {
            line(format!("tlog        INCOMPLETE: {e}"));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_timing_takes_out_the_operator_and_the_vehicle() {
        let mut c = PlanClock::new(1_000_000);
        c.planned(1_000_300, 1_140_300);
        c.operator(2_000_000);
        c.vehicle_setup(500_000);
        c.stream_started(3_650_000);
        let t = c.finish(3_655_000);
        for (got, want) in
            [(t.state_s, 1.0), (t.plan_start_s, 1.0003), (t.plan_end_s, 1.1403), (t.first_setpoint_s, 3.655)]
        {
            assert!((got - want).abs() < 1e-12, "{t:?}");
        }
        assert!((t.total_ms - 2655.0).abs() < 1e-9 && (t.planning_ms - 140.0).abs() < 1e-9);
        assert!(
            (t.overhead_ms - 15.0).abs() < 1e-9
                && (t.stream_wait_ms - 5.0).abs() < 1e-9
                && (t.state_age_ms - 0.3).abs() < 1e-9,
            "{t:?}"
        );
        assert!((t.total_ms - t.planning_ms - t.operator_ms - t.vehicle_setup_ms - t.overhead_ms).abs() < 1e-9);
    }

    #[test]
    fn exit_codes_tell_the_endings_apart() {
        let codes: Vec<i32> = [
            Ending::Reached,
            Ending::NotReached,
            Ending::Aborted,
            Ending::Declined,
            Ending::Uploaded,
            Ending::Failed,
            Ending::Flown,
        ]
        .iter()
        .map(|e| e.exit_code())
        .collect();
        assert_eq!(codes, vec![0, 2, 2, 3, 0, 1, 0]);
        assert_eq!(serde_json::to_value(Ending::NotReached).unwrap(), "not_reached");
    }
}
