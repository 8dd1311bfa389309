#!/usr/bin/env python3
"""A stock companion SDK against the bundled SITL: MAVSDK (the native binding, `pip install mavsdk`)
connects on udp 14540 as it would to PX4 SITL, reads position and attitude, arms, takes off, flies
offboard with set_attitude, and lands. Exits non-zero on any failure.

    slungload sitl &            # PX4 flavour, sends to 127.0.0.1:14540
    python3 tests/mavsdk/offboard.py
"""
import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import Attitude
from mavsdk.plugins.telemetry import FlightMode

HOVER_THRUST = 3.0 * 9.80665 / 60.0  # vehicle + load on the default 60 N linear thrust curve


async def wait_for(what, predicate, timeout_s):
    deadline = asyncio.get_running_loop().time() + timeout_s
    while True:
        value = await predicate()
        if value:
            return value
        if asyncio.get_running_loop().time() > deadline:
            raise SystemExit(f"FAIL: timed out waiting for {what}")
        await asyncio.sleep(0.1)


async def main(url):
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        if system is None:
            raise SystemExit("FAIL: no autopilot discovered on " + url)
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def known_position():
            p = await telemetry.position()
            return p if p.latitude_deg == p.latitude_deg else None  # NaN until telemetry arrives
        position = await wait_for("a position", known_position, 10)
        attitude = await telemetry.attitude_euler()
        print(f"position lat {position.latitude_deg:.6f} lon {position.longitude_deg:.6f} "
              f"rel alt {position.relative_altitude_m:.2f} m; attitude roll {attitude.roll_deg:.1f} "
              f"pitch {attitude.pitch_deg:.1f} yaw {attitude.yaw_deg:.1f} deg")
        if abs(position.latitude_deg - 47.397742) > 1e-4:
            raise SystemExit("FAIL: position is not around the SITL's home")

        await action.arm()
        await wait_for("armed", telemetry.armed, 5)
        await action.set_takeoff_altitude(3.0)
        await action.takeoff()

        async def high_enough():
            return (await telemetry.position()).relative_altitude_m > 2.5
        await wait_for("takeoff to 3 m", high_enough, 30)
        print("airborne at", (await telemetry.position()).relative_altitude_m, "m")

        # PX4's rule: setpoints must have streamed for more than a second, at 2 Hz or faster, before
        # OFFBOARD engages. Each set_attitude() before start() sends one setpoint.
        for _ in range(15):
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, HOVER_THRUST))
            await asyncio.sleep(0.1)
        await offboard.start()

        async def in_offboard():
            return await telemetry.flight_mode() == FlightMode.OFFBOARD
        await wait_for("OFFBOARD", in_offboard, 10)
        start = (await telemetry.position()).relative_altitude_m
        # A 5 deg roll to the right, then level, all at hover thrust.
        await offboard.set_attitude(Attitude(5.0, 0.0, 0.0, HOVER_THRUST))
        await asyncio.sleep(1.0)
        roll = (await telemetry.attitude_euler()).roll_deg
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, HOVER_THRUST))
        await asyncio.sleep(1.0)
        end = (await telemetry.position()).relative_altitude_m
        print(f"offboard: roll reached {roll:.1f} deg, altitude {start:.2f} -> {end:.2f} m")
        if not 3.0 < roll < 7.0:
            raise SystemExit(f"FAIL: set_attitude roll 5 deg gave {roll:.1f} deg")
        if end < 1.0:
            raise SystemExit("FAIL: fell in offboard")
        await offboard.stop()
        await action.land()

        async def landed():
            return not await telemetry.armed()
        await wait_for("landed and disarmed", landed, 60)
        print("PASS: MAVSDK flew the SITL offboard with set_attitude and landed")


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1] if len(sys.argv) > 1 else "udpin://0.0.0.0:14540"))
