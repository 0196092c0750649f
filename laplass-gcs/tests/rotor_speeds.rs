//! Planned rotor speeds flown end to end: a plan that carries rotor speeds goes out as
//! SET_POSITION_TARGET_LOCAL_NED plus SET_ACTUATOR_CONTROL_TARGET to a vehicle whose
//! AUTOPILOT_VERSION says it takes them, and as positions only to one that does not.
//!
//! Today only the learned quadrotor planner would plan rotor speeds, and it is not built
//! yet, so the plan comes from a test planner: the 2-D planner's plan with the Blackbird's
//! hover speed on every rotor (equal speeds, so the vehicle's torque feed-forward is zero
//! and the flight is the 2-D one). The ground station runs as a library (its `Session`),
//! not through a CLI flag: nothing in the product can fake rotor speeds.

mod common;

use blackbird::quadrotor::QuadrotorParams;
use common::*;
use laplass_gcs::connection::Connection;
use laplass_gcs::planning::{FlightPlan, LiveState, PlanBudget, PlanError, Planner, RealSpace2d};
use laplass_gcs::report::{Ending, Report};
use laplass_gcs::session::{Operator, Session, Settings, UploadMode};
use std::sync::Arc;
use std::time::Duration;

/// The 2-D plan with the hover speed on every rotor at every step.
struct WithRotorSpeeds(RealSpace2d);

impl Planner for WithRotorSpeeds {
    fn name(&self) -> &str {
        "real-space 2-D with hover rotor speeds (test)"
    }

    fn needs_rotor_speeds(&self) -> bool {
        false
    }

    fn starts_from_rest(&self) -> bool {
        true
    }

    fn plan(&self, state: &LiveState, budget: PlanBudget) -> Result<FlightPlan, PlanError> {
        let mut p = self.0.plan(state, budget)?;
        p.rotor_rpm = Some(vec![blackbird::RotorSpeeds([QuadrotorParams::blackbird().hover_rpm(); 4]); p.knots.len()]);
        Ok(p)
    }
}

/// Flies the Dubins mission against a hovering vehicle started with `vehicle_args`; returns
/// the ground station's report and the vehicle's summary.
fn fly(vehicle_args: &[&str], rotor_rpm_max: Option<f64>) -> (Report, serde_json::Value) {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let m = mission("dubins.yaml");
    let summary = tmp.path().join("vehicle.json");
    let mut args = vec!["--place=0,0,-1.5", "--ground-z=10"];
    args.extend_from_slice(vehicle_args);
    let mut v = vehicle(tmp.path(), port, &m, &summary, &args);
    let mission = laplass_problem::mission::load(&m).unwrap();
    let planner: Arc<dyn Planner + Sync> = Arc::new(WithRotorSpeeds(RealSpace2d { mission: mission.clone(), seed: 0 }));
    let address = format!("udpin:127.0.0.1:{port}");
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let report = rt
        .block_on(async {
            let conn = Connection::open(&address, &tmp.path().join("gcs.tlog"), u64::MAX, None).await?;
            let settings = Settings {
                operator: Operator::Yes,
                auto_replan: true,
                upload: UploadMode::Setpoints,
                rate_hz: 50.0,
                discover_timeout: Duration::from_secs(10),
                recovery_timeout: Duration::from_secs(5),
                takeoff_height_m: 1.0,
                max_replans: 3,
                replan_period_s: None,
                address: address.clone(),
                rotor_rpm_max,
                signing: laplass_gcs::link::Signing::Off,
                system_id: None,
            };
            Session::new(conn, settings).run(&mission, planner).await
        })
        .unwrap();
    rt.shutdown_background();
    std::thread::sleep(Duration::from_millis(300));
    stop(&mut v);
    println!("{}", report.text());
    (report, json(&summary))
}

fn actuator_count(s: &serde_json::Value) -> u64 {
    s["autopilot"]["setpoints"]["by_type"]["SET_ACTUATOR_CONTROL_TARGET"].as_u64().unwrap_or(0)
}

#[test]
fn rotor_speeds_go_out_with_the_positions_to_a_vehicle_that_takes_them() {
    let rpm_max = QuadrotorParams::blackbird().rpm_max;
    let (r, s) = fly(&[], Some(rpm_max));
    assert_eq!(r.ending, Ending::Reached, "{}", r.reason);
    let note = r.rotor_speeds.as_deref().unwrap_or_default();
    assert!(note.contains("sent as SET_ACTUATOR_CONTROL_TARGET") && note.contains("21000"), "{note}");
    // The vehicle's own count: every actuator target sent arrived (loopback, no faults),
    // one per position setpoint while the 2 s plan ran (50 Hz), none in the holds around it.
    let got = actuator_count(&s);
    assert_eq!(got, r.actuator_setpoints as u64, "{}", s["autopilot"]["setpoints"]);
    assert!((90..=130).contains(&got), "about 2 s × 50 Hz: {got}");
    let positions = s["autopilot"]["setpoints"]["by_type"]["SET_POSITION_TARGET_LOCAL_NED"].as_u64().unwrap();
    assert!(positions > got, "the holds before and after stream positions only: {positions} vs {got}");
    assert_eq!(s["autopilot"]["setpoints"]["rejected"], 0);
    assert_eq!(s["goal"]["reached"], true);
    assert_eq!(s["collisions"].as_array().unwrap().len(), 0);
}

#[test]
fn positions_only_to_a_vehicle_that_does_not_take_them_or_without_the_scale() {
    // The capability bit clear: nothing to send them to.
    let (r, s) = fly(&["--no-actuator-target"], Some(QuadrotorParams::blackbird().rpm_max));
    assert_eq!(r.ending, Ending::Reached, "{}", r.reason);
    assert!(
        r.rotor_speeds.as_deref().unwrap_or_default().contains("does not have the SET_ACTUATOR_TARGET capability"),
        "{:?}",
        r.rotor_speeds
    );
    assert_eq!((r.actuator_setpoints, actuator_count(&s)), (0, 0));
    assert_eq!(s["autopilot"]["setpoints"]["rejected"], 0, "nothing was sent for the vehicle to refuse");
    // The vehicle takes them but the ground station does not know the scale.
    let (r, s) = fly(&[], None);
    assert_eq!(r.ending, Ending::Reached, "{}", r.reason);
    assert!(r.rotor_speeds.as_deref().unwrap_or_default().contains("pass --rotor-rpm-max"), "{:?}", r.rotor_speeds);
    assert_eq!((r.actuator_setpoints, actuator_count(&s)), (0, 0));
}
