#!/usr/bin/env python3
"""Finds the moments a CPU stopped while a thread spun on it: gaps in that CPU's own timer
interrupts while the busiest thread (the busy-polling bridge) was the one running there.

A thread that spins in user space keeps the scheduler tick running (every 4 ms at HZ=250), so a
gap of many ms between two events on its CPU means the CPU itself did not run: on a VM, the
hypervisor stopped the vCPU. Used for docs/robustness.md section 4:

    SOAK_BUSY=1 SOAK_S=300 cargo bench --bench bridge_latency &
    perf record -e sched:sched_switch -e irq_vectors:local_timer_entry -C 1 -o cpu1.data -- sleep 470
    perf script -i cpu1.data -F time,event,trace | python3 benches/vcpu_stalls.py [min_gap_ms]
"""
import collections
import re
import sys

SWITCH = re.compile(r"prev_comm=(.*?) prev_pid=(\d+) .*==> next_comm=(.*?) next_pid=(\d+)")
EVENT = re.compile(r"\s*([\d.]+):\s+(\S+):\s*(.*)")


def main():
    min_gap_s = (float(sys.argv[1]) if len(sys.argv) > 1 else 6.0) / 1e3
    events = [(float(m[1]), m[2], m[3]) for m in map(EVENT.match, sys.stdin) if m]
    if not events:
        sys.exit("no events on stdin")
    # Who ran, and for how long.
    runtime = collections.Counter()
    current, since = None, events[0][0]
    for t, name, args in events:
        if name == "sched:sched_switch" and (m := SWITCH.search(args)):
            if current:
                runtime[current] += t - since
            current, since = (m[3], m[4]), t
    spinner = next(c for c, _ in runtime.most_common() if not c[0].startswith("swapper"))
    print(f"busiest thread: {spinner[0]} (tid {spinner[1]}), {runtime[spinner]:.1f} s on this CPU")
    # Gaps between consecutive events while it ran.
    gaps, current = [], None
    for (t0, name, args), (t1, _, _) in zip(events, events[1:]):
        if name == "sched:sched_switch" and (m := SWITCH.search(args)):
            current = (m[3], m[4])
        if current == spinner and t1 - t0 >= min_gap_s:
            gaps.append((t0, t1 - t0))
    print(f"{len(gaps)} gaps of {min_gap_s * 1e3:.0f} ms or more with no interrupt while it spun:")
    for t0, gap in gaps:
        print(f"  at {t0:.3f} s (CLOCK_MONOTONIC), {gap * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
