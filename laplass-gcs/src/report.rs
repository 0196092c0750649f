//! The end-of-run report: text for the operator, JSON for `--report FILE`.

use crate::command::CommandRecord;
use crate::connection::ConnStats;
use crate::link::{LinkEvent, VehicleId};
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
    /// The process exit code: 0 reached or uploaded, 2 flown or stopped without reaching,
    /// 3 declined, 1 failure.
    pub fn exit_code(self) -> i32 {
        match self {
            Ending::Reached | Ending::Uploaded => 0,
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
    /// From the telemetry sample planned from to the plan's first setpoint [ms]
    /// (None: not flown). Includes operator answers and mode changes when they come between.
    pub state_to_first_setpoint_ms: Option<f64>,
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
    pub replans: usize,
    /// Smallest clearance to any obstacle over the flight [m] (None: nothing flown).
    pub min_clearance_m: Option<f64>,
    pub flight: Option<FlightStats>,
    pub final_position: Option<[f64; 3]>,
    /// The setpoint stream as sent (the vehicle's own summary has it as received).
    pub setpoints: Option<StreamStats>,
    pub link_events: Vec<LinkEvent>,
    pub commands: Vec<CommandRecord>,
    pub mission_upload: Option<String>,
    pub statustext: Vec<StatusText>,
    pub tlog: String,
    pub traffic: ConnStats,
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
        line(format!("goal        {}", if self.reached { "reached" } else { "not reached" }));
        if let Some(c) = self.min_clearance_m {
            line(format!("clearance   {c:.3} m minimum over the flight"));
        }
        if let Some(f) = &self.flight {
            line(format!(
                "tracking    {:.3} m max, {:.3} m rms; {:.3} m max from the nominal path; {:.2} sigma max from the flow tube",
                f.max_tracking_error_m, f.rms_tracking_error_m, f.max_path_distance_m, f.max_tube_sigma
            ));
            for (n, c) in &f.min_clearance_m {
                line(format!("clearance   {n}: {c:.3} m"));
            }
        }
        line(format!("replans     {}", self.replans));
        if let Some(st) = &self.setpoints {
            line(format!(
                "setpoints   {} sent at {:.1} Hz (period {:.1} ms, jitter {:.2} ms std, {:.2} ms max)",
                st.count, st.rate_hz, st.period_ms, st.jitter_std_ms, st.jitter_max_ms
            ));
        }
        for e in &self.link_events {
            line(match e {
                LinkEvent::Discovered { t_s, vehicle } => format!("link        {t_s:.2} s: vehicle {}/{} ({}, MAVLink {})", vehicle.system_id, vehicle.component_id, vehicle.autopilot, vehicle.mavlink_version),
                LinkEvent::Lost { t_s, silent_s } => format!("link        {t_s:.2} s: LOST after {silent_s:.1} s without a heartbeat"),
                LinkEvent::Regained { t_s, after_s, state } => format!("link        {t_s:.2} s: regained after {after_s:.1} s, vehicle {state}"),
            });
        }
        for c in &self.commands {
            line(format!("command     {:.2} s {} -> {} ({} sent, {:.0} ms)", c.t_s, c.command, c.result, c.transmissions, c.duration_ms));
        }
        if let Some(m) = &self.mission_upload {
            line(format!("mission     {m}"));
        }
        line(format!("tlog        {} ({} frames)", self.tlog, self.traffic.tlog_records));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_tell_the_endings_apart() {
        let codes: Vec<i32> = [Ending::Reached, Ending::NotReached, Ending::Aborted, Ending::Declined, Ending::Uploaded, Ending::Failed].iter().map(|e| e.exit_code()).collect();
        assert_eq!(codes, vec![0, 2, 2, 3, 0, 1]);
        assert_eq!(serde_json::to_value(Ending::NotReached).unwrap(), "not_reached");
    }
}
