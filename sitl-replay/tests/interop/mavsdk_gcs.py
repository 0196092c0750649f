"""MAVSDK (native Python binding, mavsdk 4.x) as the ground station against sitl-replay.

Usage: python mavsdk_gcs.py PORT
Listens on udpin://127.0.0.1:PORT (sitl-replay sends there with --connect udpout:...),
then: connects, receives position (LOCAL_POSITION_NED) and attitude, uploads a 5-item
mission (MissionRaw, local NED frame), arms, sets a position setpoint and starts offboard.
Prints one JSON line of results and exits 0 when every step succeeded.
"""

import asyncio
import json
import sys
import time

from mavsdk.asyncio import Mavsdk, Configuration, ComponentType
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mission_raw import MissionItem
from mavsdk.plugins.offboard import PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode

MAV_FRAME_LOCAL_NED = 1
MAV_CMD_NAV_WAYPOINT = 16


async def first(gen, timeout):
    async def get():
        async for x in gen:
            return x
    return await asyncio.wait_for(get(), timeout)


async def main(port):
    out = {}
    t0 = time.monotonic()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        if system is None:
            raise SystemExit("no autopilot discovered within 10 s")
        out["connected_s"] = round(time.monotonic() - t0, 3)
        telemetry = TelemetryAsync(system)
        pv = await first(telemetry.subscribe_position_velocity_ned(), 5)
        out["position_ned"] = [pv.position.north_m, pv.position.east_m, pv.position.down_m]
        att = await first(telemetry.subscribe_attitude_euler(), 5)
        out["attitude_deg"] = [att.roll_deg, att.pitch_deg, att.yaw_deg]

        mission = MissionRawAsync(system)
        items = [
            MissionItem(seq=i, frame=MAV_FRAME_LOCAL_NED, command=MAV_CMD_NAV_WAYPOINT, current=1 if i == 0 else 0,
                        autocontinue=1, param1=0.0, param2=0.5, param3=0.0, param4=float("nan"),
                        x=int(i * 1e4), y=0, z=-1.5, mission_type=0)
            for i in range(5)
        ]
        await mission.upload_mission(items)
        out["mission_uploaded"] = len(items)
        back = await mission.download_mission()
        out["mission_downloaded"] = len(back)

        action = ActionAsync(system)
        await action.arm()
        out["armed"] = await first(telemetry.subscribe_armed(), 5)

        offboard = OffboardAsync(system)
        here = out["position_ned"]
        await offboard.set_position_ned(PositionNedYaw(here[0], here[1], here[2] - 0.5, 0.0))
        # MAVSDK resends the setpoint at 20 Hz; give the vehicle a stream above 2 Hz.
        await asyncio.sleep(0.6)
        await offboard.start()
        mode = None
        end = time.monotonic() + 3
        async for m in telemetry.subscribe_flight_mode():
            mode = FlightMode(m).name
            if mode == "OFFBOARD" or time.monotonic() > end:
                break
        out["flight_mode"] = mode
        await asyncio.sleep(1.0)
        pv = await first(telemetry.subscribe_position_velocity_ned(), 5)
        out["position_after_offboard"] = [pv.position.north_m, pv.position.east_m, pv.position.down_m]
        out["total_s"] = round(time.monotonic() - t0, 3)
    print(json.dumps(out), flush=True)
    ok = out["mission_downloaded"] == 5 and out["armed"] and "OFFBOARD" in (out["flight_mode"] or "")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main(int(sys.argv[1]))))
