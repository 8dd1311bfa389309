#!/usr/bin/env python3
"""Reads a flight's MCAP back with Python's `mcap` package and checks it against the CSVs.

    python3 tests/live/read_mcap.py LOG_DIR [--truncated] [--expect /bridge/setpoint,...]
                                   [--layout docs/foxglove_layout.json]

LOG_DIR holds flight.mcap and setpoints.csv (the bridge's --log). It lists the channels and their
schemas, and checks that the `/bridge/setpoint` messages equal the rows of setpoints.csv, field by
field, in order. With --truncated (a file cut by kill -9: no summary, perhaps half a chunk at the
end) it reads the records up to the last whole one (any that does not decode before it is an
error, not a cut), and checks that those messages are the first rows of setpoints.csv and hold
every row but those of the last --flush-s. With --layout, every topic a Foxglove layout names is
in the record, and every field path it plots (`/bridge/series.f_hat_ned_n.x`) is in that topic's
first JSON message.
Prints one JSON report; exits 0 when every check holds.
"""

import argparse
import csv
import io
import json
import struct
import sys

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"


def read_all(path):
    """Channels by id, schemas by id and messages, from a finished file (summary and index)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(c, m) for _, c, m in reader.iter_messages(log_time_order=False)]
    return summary.channels, summary.schemas, messages


def whole_records_end(data):
    """Where the last whole record ends: every record is an opcode byte, a little-endian u64
    length and that many bytes; a record that runs past the end of the file is the one cut."""
    pos = len(MAGIC)
    while pos + 9 <= len(data):
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if pos + 9 + length > len(data):
            break
        pos += 9 + length
    return pos


def read_to_last_chunk(path):
    """The same from a file cut anywhere, up to its last whole record; and whether it is whole.

    Only a cut at the end is taken for one: the records before it must decode, every one, or the
    file is corrupt (the error is raised from here, not taken for a cut)."""
    with open(path, "rb") as f:
        data = f.read()
    if not data.startswith(MAGIC):
        raise McapError(f"{path}: no MCAP magic")
    end = whole_records_end(data)
    complete = end == len(data) - len(MAGIC) and data.endswith(MAGIC)
    channels, schemas, messages = {}, {}, []
    # Chunks whole, each checked against its CRC: a byte changed inside one is an error.
    records = StreamReader(io.BytesIO(data[:end]), skip_magic=False, emit_chunks=True,
                           validate_crcs=True).records
    try:
        for record in records:
            inner = (breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk)
                     else [record])
            for r in inner:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    messages.append((channels[r.channel_id], r))
    except EndOfFile:
        pass  # the end of the whole records: a cut file has no footer to end on
    return channels, schemas, messages, complete, 0 if complete else len(data) - end


def layout_paths(value):
    """Every string in a layout that names a topic: `/topic` or `/topic.field.sub`."""
    if isinstance(value, dict):
        for k, v in value.items():
            if k.startswith("/"):
                yield k
            yield from layout_paths(v)
    elif isinstance(value, list):
        for v in value:
            yield from layout_paths(v)
    elif isinstance(value, str) and value.startswith("/"):
        yield value


def layout_problems(layout_file, channels, by_topic):
    with open(layout_file) as f:
        layout = json.load(f)
    topics = {c.topic: c for c in channels.values()}
    checked, missing = 0, []
    for path in sorted(set(layout_paths(layout))):
        # The longest recorded topic the path starts with (topics hold slashes, fields dots).
        topic = max((t for t in topics if path == t or path.startswith(t + ".")), key=len,
                    default=None)
        checked += 1
        if topic is None:
            missing.append(path)
            continue
        fields = path[len(topic) + 1:].split(".") if path != topic else []
        if fields and topics[topic].message_encoding == "json":
            messages = by_topic.get(topic, [])
            value = json.loads(messages[0].data) if messages else None
            for field in fields:
                value = value.get(field) if isinstance(value, dict) else None
                if value is None:
                    break
            # A field that is null in the first message (an estimate not yet made) is looked
            # for in the last.
            if value is None and messages:
                value = json.loads(messages[-1].data)
                for field in fields:
                    value = value.get(field) if isinstance(value, dict) else None
            if value is None:
                missing.append(path)
    return {"checked": checked, "missing": missing}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log_dir")
    ap.add_argument("--truncated", action="store_true")
    ap.add_argument("--flush-s", type=float, default=0.5,
                    help="with --truncated: the writer flushes at least this often, s")
    ap.add_argument("--expect", default="/bridge/setpoint,/bridge/state,/bridge/scene,/log")
    ap.add_argument("--layout", help="a Foxglove layout whose topics and fields must be recorded")
    args = ap.parse_args()
    path = f"{args.log_dir}/flight.mcap"
    cut_bytes = 0
    if args.truncated:
        try:
            channels, schemas, messages, complete, cut_bytes = read_to_last_chunk(path)
        except Exception as e:  # anything but the end of the whole records: not a cut
            print(json.dumps({"file": path, "ok": False, "problem": f"corrupt before the cut: {e!r}"}))
            sys.exit(1)
    else:
        channels, schemas, messages = read_all(path)
        complete = True
    report = {"file": path, "complete": complete, "cut_bytes": cut_bytes, "channels": [],
              "ok": True}
    by_topic = {}
    for channel, message in messages:
        by_topic.setdefault(channel.topic, []).append(message)
    for c in sorted(channels.values(), key=lambda c: c.topic):
        schema = schemas.get(c.schema_id)
        report["channels"].append({
            "topic": c.topic,
            "encoding": c.message_encoding,
            "schema": schema.name if schema else None,
            "schema_encoding": schema.encoding if schema else None,
            "messages": len(by_topic.get(c.topic, [])),
        })
    topics = {c.topic for c in channels.values()}
    missing = [t for t in args.expect.split(",") if t and t not in topics]
    if missing:
        report["ok"] = False
        report["missing"] = missing

    if args.layout:
        problems = layout_problems(args.layout, channels, by_topic)
        report["layout_paths"] = problems["checked"]
        if problems["missing"]:
            report["ok"] = False
            report["layout_missing"] = problems["missing"]

    with open(f"{args.log_dir}/setpoints.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    setpoints = [json.loads(m.data) for m in by_topic.get("/bridge/setpoint", [])]
    report["setpoint_messages"] = len(setpoints)
    report["setpoint_rows"] = len(rows)
    if args.truncated:
        # Everything up to the last chunk: the first of the rows, and every row but those of the
        # last flush (the writer finishes a chunk with each flush of the CSV, at least every
        # --flush-s of the bridge's wall clock).
        last_s = float(rows[-1]["wall_time_s"]) if rows else 0.0
        flushed = sum(1 for r in rows if float(r["wall_time_s"]) <= last_s - args.flush_s)
        report["rows_before_the_last_flush"] = flushed
        same_count = flushed <= len(setpoints) <= len(rows) and len(setpoints) > 0
    else:
        same_count = len(setpoints) == len(rows)
    if not same_count:
        report["ok"] = False
        report["problem"] = "setpoint messages and rows differ in number"
    differ = []
    for i, (msg, row) in enumerate(zip(setpoints, rows)):
        if set(msg) != set(row):
            differ.append((i, "fields", sorted(set(msg) ^ set(row))))
            continue
        for key, value in row.items():
            if isinstance(msg[key], str):
                same = msg[key] == value
            else:
                same = float(value) == float(msg[key])
            if not same:
                differ.append((i, key, value, msg[key]))
        if len(differ) > 5:
            break
    if differ:
        report["ok"] = False
        report["differ"] = differ[:5]
    print(json.dumps(report, indent=1))
    sys.exit(0 if report["ok"] else 1)


if __name__ == "__main__":
    main()
