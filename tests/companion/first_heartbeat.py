"""Start-up of the bridge: the time from its start to its first HEARTBEAT on the autopilot link.

    python3 tests/companion/first_heartbeat.py BINARY CONFIG

Runs BINARY bridge --config CONFIG with its link pointed at a UDP socket of this script, five times,
and prints the times. Exits 1 if a start sends nothing within 10 s.
"""
import os
import socket
import subprocess
import sys
import tempfile
import time

binary, config = sys.argv[1], sys.argv[2]
times = []
for _ in range(5):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10.0)
    port = sock.getsockname()[1]
    with tempfile.TemporaryDirectory() as state:
        start = time.monotonic()
        bridge = subprocess.Popen(
            [binary, "bridge", "--config", config, "--link", f"udpout:127.0.0.1:{port}",
             "--state-dir", state],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while True:
                data, _ = sock.recvfrom(4096)
                # MAVLink 2: magic 0xFD, message id (3 bytes at 7..10) 0 is HEARTBEAT.
                if data[:1] == b"\xfd" and data[7:10] == b"\x00\x00\x00":
                    times.append(time.monotonic() - start)
                    break
        except socket.timeout:
            print("FAIL: no HEARTBEAT within 10 s")
            sys.exit(1)
        finally:
            bridge.terminate()
            bridge.wait()
            sock.close()
print("start to first HEARTBEAT: " + ", ".join(f"{t * 1e3:.1f}" for t in times) + " ms")
