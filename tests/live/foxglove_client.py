#!/usr/bin/env python3
"""A Foxglove WebSocket client (protocol v1) that checks a live view.

It connects to ws://ADDR, subscribes to every channel the server advertises, and counts the
messages of each for --seconds. Each channel's advertisement says its rate in its metadata:
`rate_hz` (per second of the flight's clock, which runs --speedup times the wall's), `every row`
(a message per log row) or `on change`. The client checks that:
  - the server advertises every topic of --expect;
  - every advertised channel sends at least one message;
  - every channel with `rate_hz` arrives at that rate, within --tolerance, once the flight's clock
    is taken into account.
It prints one JSON report and exits 0 when every check holds, 1 otherwise.

    python3 tests/live/foxglove_client.py --address 127.0.0.1:8765 --seconds 10 --speedup 5
"""

import argparse
import asyncio
import json
import struct
import sys
import time

import websockets

# The Foxglove WebSocket protocol v1, under its first name and under the SDK's (the `foxglove`
# crate serves it as foxglove.sdk.v1): the same messages, the same binary frames.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01


async def watch(address, seconds, connect_timeout):
    deadline = time.monotonic() + connect_timeout
    while True:
        try:
            ws = await websockets.connect(
                f"ws://{address}", subprotocols=SUBPROTOCOLS, max_size=None
            )
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    async with ws:
        assert ws.subprotocol in SUBPROTOCOLS, ws.subprotocol
        subprotocol = ws.subprotocol
        channels = {}
        subscriptions = {}
        counts = {}
        first = {}
        last = {}
        started = None
        end = None
        while True:
            now = time.monotonic()
            if end is not None and now >= end:
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.2)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        sub_id = len(subscriptions) + 1
                        subscriptions[sub_id] = ch["id"]
                        new.append({"id": sub_id, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    print(f"subscribed to {len(new)} channels", file=sys.stderr, flush=True)
                    if started is None:
                        # Measure from the first subscription on.
                        started = time.monotonic()
                        end = started + seconds
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
            topic = channels[subscriptions[sub_id]]["topic"]
            t = time.monotonic()
            counts[topic] = counts.get(topic, 0) + 1
            first.setdefault(topic, t)
            last[topic] = t
        window = (end - started) if started else 0.0
        return subprotocol, channels, counts, first, last, window


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--address", required=True)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="the flight's clock seconds per wall second (the SITL's speedup)")
    ap.add_argument("--tolerance", type=float, default=0.25)
    ap.add_argument("--connect-timeout", type=float, default=60.0)
    ap.add_argument("--expect", default="", help="comma-separated topics that must be advertised")
    args = ap.parse_args()

    subprotocol, channels, counts, first, last, window = asyncio.run(
        watch(args.address, args.seconds, args.connect_timeout))
    report = {"subprotocol": subprotocol, "window_s": window, "channels": []}
    ok = True
    topics = {ch["topic"] for ch in channels.values()}
    missing = [t for t in args.expect.split(",") if t and t not in topics]
    if missing:
        ok = False
        report["missing"] = missing
    for ch in sorted(channels.values(), key=lambda c: c["topic"]):
        topic = ch["topic"]
        meta = ch.get("metadata", {})
        n = counts.get(topic, 0)
        entry = {"topic": topic, "schema": ch["schemaName"], "encoding": ch["encoding"],
                 "messages": n, "claim": meta}
        if n == 0:
            entry["problem"] = "no message"
            ok = False
        elif "rate_hz" in meta and n > 2:
            span = last[topic] - first[topic]
            measured = (n - 1) / span / args.speedup if span > 0 else float("inf")
            claim = float(meta["rate_hz"])
            entry["rate_hz_flight_clock"] = round(measured, 2)
            if abs(measured - claim) > args.tolerance * claim:
                entry["problem"] = f"rate {measured:.2f} Hz against {claim} Hz claimed"
                ok = False
        report["channels"].append(entry)
    report["ok"] = ok
    print(json.dumps(report, indent=1))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
