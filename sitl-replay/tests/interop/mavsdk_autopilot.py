"""MAVSDK (native Python binding, mavsdk 4.x) as the autopilot, for a ground station to upload to.

Usage: python mavsdk_autopilot.py PORT SECONDS
Sends to udpout://127.0.0.1:PORT (where the ground station listens with udpin:), as an
autopilot component: MAVSDK's own heartbeat, LOCAL_POSITION_NED (at rest at 0, 0, -1.5)
and ATTITUDE (level) at 20 Hz, and a MissionRawServer that takes uploads.
Runs until the first mission arrives or SECONDS pass; prints one JSON line with what the
MissionRawServer received and exits 0 if a mission came.
"""

import asyncio
import json
import sys
import time

from mavsdk.asyncio import Mavsdk, Configuration, ComponentType
from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync
from mavsdk.plugins.mission_raw_server import MissionRawServerResult
from mavsdk.plugins.telemetry_server import (
    AngularVelocityBody,
    EulerAngle,
    PositionNed,
    PositionVelocityNed,
    VelocityNed,
)


async def publish(telemetry, stop):
    here = PositionVelocityNed(PositionNed(0.0, 0.0, -1.5), VelocityNed(0.0, 0.0, 0.0))
    level = EulerAngle(0.0, 0.0, 0.0, 0)
    still = AngularVelocityBody(0.0, 0.0, 0.0)
    while not stop.is_set():
        await telemetry.publish_position_velocity_ned(here)
        await telemetry.publish_attitude(level, still)
        await asyncio.sleep(0.05)


async def main(port, seconds):
    out = {}
    t0 = time.monotonic()
    config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        server = await mavsdk.server_component()
        missions = MissionRawServerAsync(server)
        telemetry = TelemetryServerAsync(server)
        stop = asyncio.Event()
        feeder = asyncio.create_task(publish(telemetry, stop))

        async def first_mission():
            async for result, plan in missions.subscribe_incoming_mission():
                return result, plan

        try:
            result, plan = await asyncio.wait_for(first_mission(), seconds)
        except asyncio.TimeoutError:
            result, plan = None, None
        stop.set()
        await feeder
        out["received_s"] = round(time.monotonic() - t0, 3)
        out["result"] = None if result is None else MissionRawServerResult(result).name
        items = [] if plan is None else plan.mission_items
        out["items"] = len(items)
        out["first"] = [items[0].x, items[0].y, items[0].z, items[0].frame, items[0].command] if items else None
        out["last"] = [items[-1].x, items[-1].y, items[-1].z] if items else None
        # Give MAVSDK time to send its MISSION_ACK before the connection closes.
        await asyncio.sleep(0.5)
    print(json.dumps(out), flush=True)
    return 0 if items else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main(int(sys.argv[1]), float(sys.argv[2]))))
