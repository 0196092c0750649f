//! Unit tests of the autopilot state machine: messages in, messages out, no I/O.

use super::*;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavProtocolCapability, MavResult, COMMAND_INT_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    PARAM_REQUEST_LIST_DATA, PARAM_SET_DATA,
};

const GCS: MavHeader = MavHeader { system_id: 255, component_id: 190, sequence: 0 };
const MS: u64 = 1000;

fn ap() -> Autopilot {
    Autopilot::new(AutopilotConfig {
        system_id: 1,
        component_id: 1,
        streams: [30u32, 32].into_iter().collect(),
        rpm_max: 20_000.0,
        home: Vector3::new(0.0, 0.0, -1.0),
        armed: false,
        mode: Mode::Hold,
        t0_us: 0,
        deny_arming: None,
        false_arm_ack: false,
        actuator_targets: true,
    })
}

fn air() -> VehicleView {
    VehicleView { position: Vector3::new(1.0, 2.0, -1.0), attitude: UnitQuaternion::identity(), on_ground: false }
}

fn ground() -> VehicleView {
    VehicleView { on_ground: true, position: Vector3::zeros(), ..air() }
}

fn long(command: MavCmd, p: [f32; 7], confirmation: u8) -> MavMessage {
    laplass_protocol::messages::command_long(command, p, (1, 1), confirmation)
}

fn set_mode(main: u8, sub: u8) -> MavMessage {
    long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0], 0)
}

fn acks(out: &[Action]) -> Vec<(MavCmd, MavResult)> {
    out.iter()
        .filter_map(|a| match a {
            Action::Send(MavMessage::COMMAND_ACK(a)) => Some((a.command, a.result)),
            _ => None,
        })
        .collect()
}

fn texts(out: &[Action]) -> Vec<String> {
    out.iter()
        .filter_map(|a| match a {
            Action::Send(MavMessage::STATUSTEXT(s)) => Some(s.text.to_str().unwrap_or("").to_owned()),
            _ => None,
        })
        .collect()
}

fn setpoint(z: f32) -> MavMessage {
    laplass_protocol::messages::position_setpoint([1.0, 2.0, z], (1, 1))
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA { mavtype: MavType::MAV_TYPE_GCS, ..Default::default() })
}

#[test]
fn arm_disarm_and_duplicates() {
    let mut a = ap();
    let arm = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0);
    let out = a.handle(0, &GCS, &arm, &ground());
    assert_eq!(acks(&out), vec![(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED)]);
    assert!(a.armed());
    // The resend is answered the same and not executed again (one arming change recorded).
    let resend = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1);
    assert_eq!(acks(&a.handle(100 * MS, &GCS, &resend, &ground()))[0].1, MavResult::MAV_RESULT_ACCEPTED);
    let r = a.report();
    assert_eq!(r.mode_changes.len(), 1);
    assert!(r.commands[1].duplicate && !r.commands[0].duplicate);
    // Disarm in the air is refused unless forced.
    let disarm = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], 0);
    let out = a.handle(200 * MS, &GCS, &disarm, &air());
    assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_DENIED);
    assert!(texts(&out)[0].contains("in the air"));
    let force = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0);
    assert_eq!(acks(&a.handle(300 * MS, &GCS, &force, &air()))[0].1, MavResult::MAV_RESULT_ACCEPTED);
    assert!(!a.armed());
    assert_eq!(a.guidance(300 * MS, &air()), Setpoint::motors_off());
}

#[test]
fn offboard_needs_a_stream_and_falls_back_to_hold() {
    let mut a = ap();
    a.handle(0, &GCS, &long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0), &air());
    let out = a.handle(10 * MS, &GCS, &set_mode(6, 0), &air());
    assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_DENIED);
    assert!(texts(&out).concat().contains("Offboard denied"), "{:?}", texts(&out));
    // Two setpoints in a second are 2 Hz: still not enough.
    a.handle(100 * MS, &GCS, &setpoint(-2.0), &air());
    a.handle(600 * MS, &GCS, &setpoint(-2.0), &air());
    assert_eq!(acks(&a.handle(700 * MS, &GCS, &set_mode(6, 0), &air()))[0].1, MavResult::MAV_RESULT_DENIED);
    // 20 Hz.
    let mut t = 700 * MS;
    for _ in 0..10 {
        t += 50 * MS;
        a.handle(t, &GCS, &setpoint(-2.0), &air());
    }
    assert_eq!(acks(&a.handle(t, &GCS, &set_mode(6, 0), &air()))[0].1, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(a.mode(), Mode::Offboard);
    match a.guidance(t, &air()) {
        Setpoint::Position(p) => assert_eq!(p.position, Some(Vector3::new(1.0, 2.0, -2.0))),
        s => panic!("{s:?}"),
    }
    // The stream stops: 0.5 s later, hold where the vehicle is.
    assert!(a.tick(t + 500 * MS, &air()).is_empty());
    let out = a.tick(t + 501 * MS, &air());
    assert_eq!(a.mode(), Mode::Hold);
    assert!(texts(&out)[0].contains("holding"), "{:?}", texts(&out));
    assert_eq!(a.guidance(t + 501 * MS, &air()), Setpoint::Position(PositionTarget::hold(air().position, 0.0)));
    assert_eq!(a.report().mode_changes.last().unwrap().reason, "offboard_loss");
}

#[test]
fn gcs_loss_holds_or_lands_by_parameter() {
    for (action, mode) in [(1.0f32, Mode::Hold), (3.0, Mode::Land)] {
        let mut a = ap();
        a.handle(0, &GCS, &gcs_heartbeat(), &air());
        a.handle(0, &GCS, &long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0), &air());
        a.handle(0, &GCS, &set_mode(3, 0), &air());
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: params::encode(
                action as f64,
                mavlink::dialects::ardupilotmega::MavParamType::MAV_PARAM_TYPE_INT32,
            ),
            target_system: 1,
            target_component: 1,
            param_id: "NAV_DLL_ACT".into(),
            param_type: mavlink::dialects::ardupilotmega::MavParamType::MAV_PARAM_TYPE_INT32,
        });
        let out = a.handle(0, &GCS, &set, &air());
        assert!(
            matches!(&out[0], Action::Send(MavMessage::PARAM_VALUE(v)) if params::decode(v.param_value, v.param_type) == action as f64)
        );
        a.handle(1000 * MS, &GCS, &gcs_heartbeat(), &air());
        assert!(texts(&a.tick(6000 * MS, &air())).is_empty());
        let out = a.tick(6001 * MS, &air());
        assert!(texts(&out)[0].contains("Data link lost"), "{:?}", texts(&out));
        assert_eq!(a.mode(), mode);
        if mode == Mode::Land {
            assert!(
                matches!(a.guidance(6001 * MS, &air()), Setpoint::Position(PositionTarget { velocity: Some(v), .. }) if v.z > 0.0)
            );
            let out = a.tick(7000 * MS, &ground());
            assert!(!a.armed());
            assert!(texts(&out)[0].contains("Landed"));
        }
        // Heartbeats again: regained.
        let out = a.handle(8000 * MS, &GCS, &gcs_heartbeat(), &air());
        assert!(texts(&out)[0].contains("regained"));
        let g = a.report().gcs.unwrap();
        assert_eq!((g.lost_s.len(), g.regained_s.len()), (1, 1));
    }
}

#[test]
#[allow(deprecated)] // GET_HOME_POSITION: MAVProxy still sends it
fn params_messages_and_unknown_commands() {
    let mut a = ap();
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 });
    let out = a.handle(0, &GCS, &list, &air());
    assert_eq!(out.len(), a.params().len());
    // SET_MESSAGE_INTERVAL of a stream changes it; of anything else is unsupported.
    let out = a.handle(
        0,
        &GCS,
        &long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0),
        &air(),
    );
    assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_ACCEPTED);
    assert!(out.contains(&Action::SetInterval { message_id: 32, interval_us: 100_000 }));
    let out = a.handle(
        0,
        &GCS,
        &long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [33.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0),
        &air(),
    );
    assert_eq!(acks(&out)[0].1, MavResult::MAV_RESULT_UNSUPPORTED);
    // REQUEST_MESSAGE: ACK first, then the message.
    let out =
        a.handle(0, &GCS, &long(MavCmd::MAV_CMD_REQUEST_MESSAGE, [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0), &air());
    assert!(matches!(
        &out[..],
        [Action::Send(MavMessage::COMMAND_ACK(_)), Action::Send(MavMessage::AUTOPILOT_VERSION(_))]
    ));
    let out =
        a.handle(0, &GCS, &long(MavCmd::MAV_CMD_REQUEST_MESSAGE, [30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0), &air());
    assert!(out.contains(&Action::SendNow { message_id: 30 }));
    // GET_HOME_POSITION via COMMAND_INT.
    let int = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        command: MavCmd::MAV_CMD_GET_HOME_POSITION,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let out = a.handle(0, &GCS, &int, &air());
    assert!(matches!(&out[1], Action::Send(MavMessage::HOME_POSITION(h)) if h.z == -1.0));
    assert_eq!(
        acks(&a.handle(0, &GCS, &long(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, [1.0; 7], 0), &air()))[0].1,
        MavResult::MAV_RESULT_UNSUPPORTED
    );
    // Unknown mode.
    assert_eq!(acks(&a.handle(0, &GCS, &set_mode(4, 4), &air()))[0].1, MavResult::MAV_RESULT_UNSUPPORTED);
    // For another system: ignored.
    let other = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 9,
        ..Default::default()
    });
    assert!(a.handle(0, &GCS, &other, &air()).is_empty());
    assert!(!a.armed());
}

#[test]
fn ftp_gets_a_nak_and_long_texts_are_chunked() {
    let mut a = ap();
    let mut payload = [0u8; 251];
    payload[0] = 7; // seq 7
    payload[3] = 4; // OpenFileRO
    let req = MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
        target_network: 0,
        target_system: 1,
        target_component: 1,
        payload,
    });
    let out = a.handle(0, &GCS, &req, &air());
    let Action::Send(MavMessage::FILE_TRANSFER_PROTOCOL(r)) = &out[0] else { panic!("{out:?}") };
    assert_eq!((r.payload[0], r.payload[3], r.payload[5], r.payload[12]), (8, 129, 4, 10));
    assert_eq!((r.target_system, r.target_component), (255, 190));
    let mut out = Vec::new();
    a.say(0, MavSeverity::MAV_SEVERITY_INFO, &"x".repeat(120), &mut out);
    assert_eq!(out.len(), 3);
}

#[test]
fn arming_denied_with_the_configured_reason() {
    let mut a = Autopilot::new(AutopilotConfig { deny_arming: Some("battery too low".into()), ..ap().cfg });
    let out = a.handle(
        0,
        &GCS,
        &long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0),
        &ground(),
    );
    let acks: Vec<_> = out
        .iter()
        .filter_map(|x| match x {
            Action::Send(MavMessage::COMMAND_ACK(k)) => Some(k.result),
            _ => None,
        })
        .collect();
    assert_eq!(acks, vec![MavResult::MAV_RESULT_DENIED]);
    assert!(!a.armed());
    assert!(a.report().statustext.iter().any(|s| s.text.contains("battery too low")), "{:?}", a.report().statustext);
    // Disarming stays allowed: it is the safe direction.
    let out = a.handle(MS, &GCS, &long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], 0), &ground());
    assert!(out
        .iter()
        .any(|x| matches!(x, Action::Send(MavMessage::COMMAND_ACK(k)) if k.result == MavResult::MAV_RESULT_ACCEPTED)));
}

#[test]
fn a_false_arm_ack_says_accepted_and_stays_disarmed() {
    let mut a = Autopilot::new(AutopilotConfig { false_arm_ack: true, ..ap().cfg });
    let out = a.handle(
        0,
        &GCS,
        &long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0),
        &ground(),
    );
    assert!(out
        .iter()
        .any(|x| matches!(x, Action::Send(MavMessage::COMMAND_ACK(k)) if k.result == MavResult::MAV_RESULT_ACCEPTED)));
    assert!(!a.armed(), "the heartbeat keeps saying disarmed");
    assert!(!a.heartbeat_fields().0.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
}

#[test]
fn its_own_mode_change_is_recorded_and_said() {
    let mut a = ap();
    let out = a.own_mode_change(2 * MS, Mode::Hold, &air(), "fault");
    assert!(out.is_empty(), "already in HOLD: no change");
    let mut a = Autopilot::new(AutopilotConfig { mode: Mode::Offboard, armed: true, ..ap().cfg });
    let out = a.own_mode_change(3 * MS, Mode::Hold, &air(), "fault");
    assert_eq!(a.mode(), Mode::Hold);
    assert!(out.iter().any(|x| matches!(x, Action::Send(MavMessage::STATUSTEXT(_)))));
    let last = a.report().mode_changes.last().cloned().unwrap();
    assert_eq!((last.from.as_str(), last.to.as_str(), last.reason.as_str()), ("OFFBOARD", "HOLD", "fault"));
}

#[test]
fn actuator_targets_are_advertised_and_taken_unless_switched_off() {
    use mavlink::dialects::ardupilotmega::SET_ACTUATOR_CONTROL_TARGET_DATA;
    let caps = |a: &mut Autopilot| {
        let out =
            a.handle(0, &GCS, &long(MavCmd::MAV_CMD_REQUEST_MESSAGE, [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0), &air());
        match &out[1] {
            Action::Send(MavMessage::AUTOPILOT_VERSION(v)) => v.capabilities,
            o => panic!("{o:?}"),
        }
    };
    let act = MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
        controls: [0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0],
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let mut on = ap();
    assert!(caps(&mut on).contains(laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET));
    assert!(on.handle(0, &GCS, &act, &air()).is_empty());
    let st = on.report().setpoints;
    assert_eq!((st.by_type.get("SET_ACTUATOR_CONTROL_TARGET"), st.rejected), (Some(&1), 0));

    let mut off = Autopilot::new(AutopilotConfig { actuator_targets: false, ..ap().cfg });
    let c = caps(&mut off);
    assert!(
        !c.contains(laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET)
            && c.contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
    );
    let out = off.handle(0, &GCS, &act, &air());
    assert!(
        !out.is_empty() && out.iter().all(|o| matches!(o, Action::Send(MavMessage::STATUSTEXT(_)))),
        "says once why: {out:?}"
    );
    assert!(off.handle(MS, &GCS, &act, &air()).is_empty());
    let st = off.report().setpoints;
    assert_eq!((st.by_type.get("SET_ACTUATOR_CONTROL_TARGET"), st.rejected), (None, 2));
}
