#!/usr/bin/env python3
"""The baseline for benches/bridge_latency.rs: a minimal pymavlink relay. It listens on udpin PORT,
and answers every load ODOMETRY (component 25) with a fixed SET_ATTITUDE_TARGET, stamped as the
bridge stamps its own (time_boot_ms: the state's time in ms), so that each answer is matched to the
state it answers, as the bridge's are."""
import sys

from pymavlink import mavutil

port = int(sys.argv[1])
link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191, dialect="common")
print("ready", flush=True)
while True:
    msg = link.recv_match(type="ODOMETRY", blocking=True)
    if msg is None or msg.get_srcComponent() != 25:
        continue
    stamp_ms = (msg.time_usec // 1000) & 0xFFFFFFFF
    link.mav.set_attitude_target_send(stamp_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.49)
