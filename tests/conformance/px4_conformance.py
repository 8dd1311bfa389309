#!/usr/bin/env python3
"""PX4 conformance: one scripted MAVLink sequence against the real PX4 firmware (SIH quadrotor,
../shared/px4) and against our bundled SITL (`slungload sitl --flavor px4`), one after the other.
Prints a Markdown table, rule by rule, with what each autopilot did and whether they agree.

The script talks to each autopilot's onboard/offboard link as MAVSDK does: `udpin` on the port the
autopilot sends to (14540 + instance), a GCS HEARTBEAT at 1 Hz, commands to (sysid, component 1).
Every duration and timeout of the sequence is measured in the autopilot's own clock (time_boot_ms of
its telemetry), so `--speedup` changes nothing but the wall time. Each autopilot runs in a fresh
temporary directory (PX4 through a private bin/ of symlinks, see px4_bin_dir); nothing is written in
the source tree unless --out says so.

    python3 tests/conformance/px4_conformance.py [--instance 8] [--speedup 1] [--only px4|ours]
                                                 [--out FILE.md] [--strict] [--known 1,2,...]

Exit status: 0 when the run completed (differences are reported, not failures); 1 with --strict if
any row differs, or with --known if a row not in its list differs (CI runs it so, with the rows
docs/sitl.md lists as differences); 2 if a side could not be run to the end (no HEARTBEAT,
process gone, aborted).
"""
import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

m = mavutil.mavlink
REPO = Path(__file__).resolve().parents[2]
G = 9.80665

# MAVSDK's identity as a ground station.
OWN_SYSID, OWN_COMPID = 245, 190
AP_COMPID = 1

MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
              7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION", 11: "ALTITUDE_CRUISE"}
AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
            8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
POSCTL_SUB = {0: "", 1: "ORBIT", 2: "SLOW"}
RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
           5: "IN_PROGRESS", 6: "CANCELLED"}
MASK_RATES_IGNORED = 7
THROTTLE_IGNORE = 64


def mode_name(cm):
    if cm is None:
        return None
    main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
    name = MAIN_MODES.get(main, f"main{main}")
    if main == 4:
        name += "." + AUTO_SUB.get(sub, f"sub{sub}")
    elif main == 3 and sub:
        name += "." + POSCTL_SUB.get(sub, f"sub{sub}")
    elif sub:
        name += f".sub{sub}"
    return name


def res_name(r):
    return None if r is None else RESULTS.get(r, str(r))


def progress(msg):
    print(msg, file=sys.stderr, flush=True)


def dedup(seq):
    out = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


class Approx:
    """A number compared with a tolerance: |a - b| <= max(abs_tol, rel_tol * max(|a|, |b|))."""

    def __init__(self, value, abs_tol=0.0, rel_tol=0.0):
        self.value, self.abs_tol, self.rel_tol = value, abs_tol, rel_tol

    def matches(self, other):
        a, b = self.value, other.value
        if a is None or b is None:
            return a is None and b is None
        return abs(a - b) <= max(self.abs_tol, self.rel_tol * max(abs(a), abs(b)))

    def __repr__(self):
        return repr(self.value)


def same(a, b):
    if isinstance(a, Approx) and isinstance(b, Approx):
        return a.matches(b)
    return a == b


def jsonable(x):
    if isinstance(x, Approx):
        return {"value": x.value, "abs_tol": x.abs_tol, "rel_tol": x.rel_tol}
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


class Aborted(Exception):
    """The vehicle is in no state to go on (no link, not armed, not flying)."""


# ---------------------------------------------------------------------------------------------
# The link to one autopilot
# ---------------------------------------------------------------------------------------------

class Link:
    def __init__(self, label, port, speedup, hover):
        self.label = label
        self.speedup = speedup
        self.hover = hover
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=OWN_SYSID,
                                               source_component=OWN_COMPID)
        self.wall0 = time.time()
        self.sysid = None
        self.first_hb = None
        self.hb = None
        self.hb_count = 0
        self.mode_events = []      # every change of (custom_mode, base_mode, system_status)
        self.texts = []            # (ap, severity, text)
        self.text_ids = {}         # STATUSTEXT id -> index in texts, to join chunks
        self.acks = []             # (ap, command, result, src component)
        self.params = {}
        self.tb = None             # (autopilot s, wall s) of the newest telemetry time stamp
        self.h = float("nan")      # height above home, m (GLOBAL_POSITION_INT.relative_alt)
        self.alt_amsl = None
        self.vz = float("nan")     # NED, m/s (LOCAL_POSITION_NED)
        self.roll = float("nan")
        self.rollspeed = float("nan")
        self.att = []              # (ap, roll rad, pitch rad, rollspeed rad/s)
        self.pos = []              # (ap, h, vz)
        self.odom = {}             # component -> list of ap times
        self.odom_last = {}        # component -> (frame_id, child_frame_id, estimator_type)
        self.autopilot_version = None
        self.last_gcs_hb = 0.0
        self.last_hb_wall = None
        self.proc = None           # the autopilot's process, watched while pumping
        # Setpoint stream (SET_ATTITUDE_TARGET at 50 Hz of autopilot time).
        self.sp_on = False
        self.sp_mask = MASK_RATES_IGNORED
        self.sp_q = [1.0, 0.0, 0.0, 0.0]
        self.sp_rates = (0.0, 0.0, 0.0)
        self.sp_thrust = None      # None: hold height h_ref with a PD loop on the thrust
        self.h_ref = 5.0
        self.last_sp_ap = None
        self.sp_sent = 0
        self.sp_trace = []         # (ap, type_mask, thrust) of every setpoint sent

    # -- clocks ---------------------------------------------------------------------------------
    def wall(self):
        return time.time() - self.wall0

    def ap(self):
        """The autopilot's time since boot, s: its newest time stamp, carried on by the wall clock
        (at most 0.25 s of autopilot time, so a stalled autopilot stalls our clock too)."""
        if self.tb is None:
            return self.wall() * self.speedup
        return self.tb[0] + min((time.time() - self.tb[1]) * self.speedup, 0.25)

    def log(self, msg):
        progress(f"[{self.label} wall {self.wall():7.2f} ap {self.ap():7.2f}] {msg}")

    # -- receiving ------------------------------------------------------------------------------
    def handle(self, msg):
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.sysid is None:
            if t == "HEARTBEAT" and comp == AP_COMPID and msg.autopilot != m.MAV_AUTOPILOT_INVALID:
                self.sysid = src
            else:
                return
        if src != self.sysid:
            return
        if t in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED") and comp == AP_COMPID:
            tb = msg.time_boot_ms / 1000.0
            if self.tb is None or tb >= self.tb[0]:
                self.tb = (tb, time.time())
        now = self.ap()
        if t == "HEARTBEAT":
            if comp != AP_COMPID:
                return
            self.hb_count += 1
            self.last_hb_wall = time.time()
            info = {"type": msg.type, "autopilot": msg.autopilot, "sysid": src, "compid": comp,
                    "base_mode": msg.base_mode, "custom_mode": msg.custom_mode,
                    "mode": mode_name(msg.custom_mode), "system_status": msg.system_status,
                    "armed": bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)}
            if self.first_hb is None:
                self.first_hb = dict(info, ap=now, wall=self.wall())
            key = (msg.custom_mode, msg.base_mode, msg.system_status)
            if self.hb is None or key != (self.hb["custom_mode"], self.hb["base_mode"],
                                          self.hb["system_status"]):
                self.mode_events.append(dict(info, ap=round(now, 3)))
                self.log(f"HEARTBEAT {info['mode']} base_mode={msg.base_mode} "
                         f"status={msg.system_status} armed={info['armed']}")
            self.hb = info
        elif t == "STATUSTEXT":
            # Texts longer than 50 characters come in chunks with the same id (PX4 appends a tab
            # to every text it also sends as an event).
            sid, seq = getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0)
            if sid and seq and sid in self.text_ids:
                i = self.text_ids[sid]
                t0, sev, txt = self.texts[i]
                self.texts[i] = (t0, sev, (txt + msg.text).strip())
                self.log(f"STATUSTEXT sev {sev} (chunk {seq}): {self.texts[i][2]}")
                return
            self.texts.append((round(now, 3), msg.severity, msg.text.strip()))
            if sid:
                self.text_ids[sid] = len(self.texts) - 1
            self.log(f"STATUSTEXT sev {msg.severity}: {msg.text.strip()}")
        elif t == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) not in (0, OWN_SYSID):
                return
            self.acks.append((round(now, 3), msg.command, msg.result, comp))
            self.log(f"COMMAND_ACK cmd {msg.command} -> {res_name(msg.result)} (from comp {comp})")
        elif t == "GLOBAL_POSITION_INT" and comp == AP_COMPID:
            self.h = msg.relative_alt / 1000.0
            self.alt_amsl = msg.alt / 1000.0
            self.pos.append((now, self.h, self.vz))
        elif t == "LOCAL_POSITION_NED" and comp == AP_COMPID:
            self.vz = msg.vz
        elif t == "ATTITUDE" and comp == AP_COMPID:
            self.roll, self.rollspeed = msg.roll, msg.rollspeed
            self.att.append((now, msg.roll, msg.pitch, msg.rollspeed))
        elif t == "ODOMETRY":
            self.odom.setdefault(comp, []).append(now)
            self.odom_last[comp] = (msg.frame_id, msg.child_frame_id, msg.estimator_type)
        elif t == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
        elif t == "AUTOPILOT_VERSION" and comp == AP_COMPID:
            self.autopilot_version = {"ap": round(now, 3), "flight_sw_version": hex(msg.flight_sw_version),
                                      "capabilities": msg.capabilities}

    # -- sending --------------------------------------------------------------------------------
    def pd_thrust(self):
        if not (math.isfinite(self.h) and math.isfinite(self.vz)):
            return self.hover
        accel_up = max(-5.0, min(9.0, 1.5 * (self.h_ref - self.h) - 2.5 * (-self.vz)))
        return max(0.1, min(0.95, self.hover * (1.0 + accel_up / G)))

    def send_setpoint(self):
        thrust = self.sp_thrust if self.sp_thrust is not None else self.pd_thrust()
        r = self.sp_rates
        self.conn.mav.set_attitude_target_send(int(self.wall() * 1000) & 0xFFFFFFFF, self.sysid or 0,
                                               AP_COMPID, self.sp_mask, self.sp_q, r[0], r[1], r[2],
                                               thrust, [0.0, 0.0, 0.0])
        self.last_sp_ap = self.ap()
        self.sp_sent += 1
        self.sp_trace.append((round(self.last_sp_ap, 3), self.sp_mask, round(thrust, 3)))

    def pump(self, block_s=0.002):
        now = time.time()
        if self.proc is not None and self.proc.poll() is not None:
            raise Aborted(f"the autopilot process exited (status {self.proc.returncode})")
        if self.last_hb_wall is not None and now - self.last_hb_wall > 5.0:
            raise Aborted(f"no HEARTBEAT for {now - self.last_hb_wall:.1f} s")
        if now - self.last_gcs_hb >= 1.0:
            self.conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
            self.last_gcs_hb = now
        if self.sp_on and self.sysid is not None and (
                self.last_sp_ap is None or self.ap() - self.last_sp_ap >= 0.02):
            self.send_setpoint()
        msg = self.conn.recv_match(blocking=True, timeout=block_s)
        while msg is not None:
            self.handle(msg)
            msg = self.conn.recv_match(blocking=False)

    def wait(self, cond, timeout_ap, wall_cap=None):
        """Pumps until cond() or timeout_ap seconds of autopilot time (wall cap as a safety net)."""
        start_ap, start_wall = self.ap(), time.time()
        wall_cap = wall_cap if wall_cap is not None else timeout_ap / self.speedup * 2.0 + 5.0
        while True:
            if cond():
                return True
            if self.ap() - start_ap >= timeout_ap or time.time() - start_wall >= wall_cap:
                return bool(cond())
            self.pump()

    def run_for(self, dur_ap):
        self.wait(lambda: False, dur_ap)

    def command(self, cmd, *params, ack_timeout=1.0, retries=3, window=0.5):
        """COMMAND_LONG with MAVSDK-like retransmission; returns every ACK for it (a PX4 mode change
        is acknowledged twice: by the MAVLink module and by commander)."""
        p = list(params) + [0.0] * (7 - len(params))
        n0 = len(self.acks)
        t_send = self.ap()
        for confirmation in range(retries + 1):
            self.conn.mav.command_long_send(self.sysid, AP_COMPID, cmd, confirmation, *p)
            if self.wait(lambda: any(a[1] == cmd for a in self.acks[n0:]), ack_timeout):
                break
        else:
            return {"cmd": cmd, "results": [], "first": None, "last": None, "delay": None}
        self.run_for(window)
        mine = [a for a in self.acks[n0:] if a[1] == cmd]
        results = [a[2] for a in mine]
        final = [r for r in results if r != 5] or results
        return {"cmd": cmd, "results": results, "first": results[0], "last": final[-1],
                "delay": round(mine[0][0] - t_send, 3)}

    def read_param(self, name, timeout_ap=1.0):
        for _ in range(3):
            self.conn.mav.param_request_read_send(self.sysid, AP_COMPID, name.encode(), -1)
            if self.wait(lambda: name in self.params, timeout_ap):
                return round(self.params[name], 4)
        return None

    def mode(self):
        return self.hb["mode"] if self.hb else None

    def armed(self):
        return bool(self.hb and self.hb["armed"])

    def modes_since(self, t_ap):
        return [e for e in self.mode_events if e["ap"] >= t_ap]

    def texts_since(self, t_ap, t_end=None):
        return [x for x in self.texts if x[0] >= t_ap and (t_end is None or x[0] <= t_end)]

    def odom_rate(self, comp, t0, t1):
        n = sum(1 for t in self.odom.get(comp, []) if t0 <= t < t1)
        return round(n / (t1 - t0), 1) if t1 > t0 else None

    def close(self):
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass


# ---------------------------------------------------------------------------------------------
# Starting and stopping the two autopilots
# ---------------------------------------------------------------------------------------------

def px4_remote_port(n):
    # etc/init.d-posix/px4-rc.mavlink: udp_offboard_port_remote=$((14540+px4_instance)), 14549 above 9.
    return 14549 if n > 9 else 14540 + n


def px4_bin_dir(px4_dir, workdir):
    """A bin directory of real symlinks: rcS runs every PX4 command as `px4-<module>`, found in PATH
    next to argv[0] (platforms/posix/src/px4/common/main.cpp get_absolute_binary_path), and the
    client mode needs an executable named px4-<module>. In ../shared/px4/bin those are 3-byte
    text files ("px4", mode 0444: the symlinks were flattened by a copy), so rcS fails with
    "px4-param: Permission denied" unless it runs from a directory like this one."""
    src = Path(px4_dir) / "bin"
    dst = workdir / "bin"
    dst.mkdir()
    (dst / "px4").symlink_to(src / "px4")
    for f in src.iterdir():
        if f.name.startswith("px4-"):
            (dst / f.name).symlink_to(src / f.name if f.name == "px4-alias.sh" else src / "px4")
    return dst / "px4"


def start_px4(args, workdir):
    px4 = px4_bin_dir(args.px4_dir, workdir)
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_PARAM_SDLOG_BACKEND="0",
               PX4_SIM_SPEED_FACTOR=f"{args.speedup:g}")
    cmd = [str(px4), "-i", str(args.instance), "-d", str(Path(args.px4_dir) / "etc"), "-w", str(workdir),
           "-s", "etc/init.d-posix/rcS"]
    shown = (f"cd {workdir} && PX4_SIM_MODEL=sihsim_quadx PX4_PARAM_SDLOG_BACKEND=0 "
             f"PX4_SIM_SPEED_FACTOR={args.speedup:g} " + " ".join(cmd))
    log = open(workdir / "px4.log", "w")
    proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    return proc, shown, workdir / "px4.log"


def start_ours(args, workdir):
    cmd = [args.slungload, "sitl", "--flavor", "px4", "-i", str(args.instance), "--speedup",
           f"{args.speedup:g}", "--config", args.ours_config, "--log-dir", str(workdir / "sitl")]
    shown = f"cd {workdir} && " + " ".join(cmd)
    log = open(workdir / "sitl.log", "w")
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    return proc, shown, workdir / "sitl.log"


def stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def ours_hover_from_config(config_path):
    """Hover thrust of vehicle + hanging load on the SITL's thrust curve (config/sitl.toml and its
    scenario's [plant]); MPC_THR_HOVER of the SITL counts the vehicle alone."""
    cfg = tomllib.loads(Path(config_path).read_text())
    scen = cfg.get("scenario", "paper")
    path = Path(scen) if scen.endswith(".toml") else Path(config_path).parent / f"{scen}.toml"
    plant = tomllib.loads(path.read_text())["plant"]
    curve = cfg.get("thrust_curve", {})
    f_max = curve.get("max_thrust_n", plant.get("max_thrust_n", 60.0))
    k = curve.get("model_factor", 0.0)
    frac = (plant["vehicle_mass_kg"] + plant["load_mass_kg"]) * plant.get("gravity_mps2", G) / f_max
    if k == 0:
        return round(frac, 4)
    # (1 - k) u + k u^2 = frac
    return round((-(1 - k) + math.sqrt((1 - k) ** 2 + 4 * k * frac)) / (2 * k), 4)


# ---------------------------------------------------------------------------------------------
# The sequence
# ---------------------------------------------------------------------------------------------

RULES = [
    ("1", "HEARTBEAT identity at boot (disarmed)"),
    ("2", "Arming: ARM_DISARM result, time, HEARTBEAT after"),
    ("3", "Takeoff: NAV_TAKEOFF to AMSL home+5 m"),
    ("4", "OFFBOARD entry without a setpoint stream"),
    ("5", "OFFBOARD entry after 1.5 s of SET_ATTITUDE_TARGET (mask 7, hover)"),
    ("6", "THROTTLE_IGNORE-only setpoints (mask 71) in OFFBOARD for 2 s"),
    ("7", "Body rates with an attitude (mask 0, level q, roll rate 0.5 rad/s, 0.5 s)"),
    ("8", "Loss of OFFBOARD setpoints (6 s)"),
    ("9", "Stream resumes after the failsafe (no mode command)"),
    ("10", "ODOMETRY (component 1) and SET_MESSAGE_INTERVAL(331, 10000 us)"),
    ("11a", "Unsupported command (DO_SET_SERVO 183)"),
    ("11b", "REQUEST_MESSAGE(512) for AUTOPILOT_VERSION (148)"),
    ("11c", "NAV_LAND (21) and landing"),
]

# Tolerances for timing-like comparisons.
TIME_TOL = dict(abs_tol=1.5, rel_tol=0.4)


def texts_brief(texts, t0, limit=6):
    out = [f"+{t - t0:.1f}s s{sev} \"{txt}\"" for (t, sev, txt) in texts[:limit]]
    if len(texts) > limit:
        out.append(f"(+{len(texts) - limit} more)")
    return ", ".join(out) or "none"


def rec(obs, rid, shown, key, raw=None):
    obs[rid] = {"shown": shown, "key": key, "raw": raw or {}}
    progress(f"  rule {rid}: {shown}")


def ensure_offboard(L, raw, label):
    """Brings the vehicle back to OFFBOARD with the stream on (normal mask): waits for it to return
    by itself, else streams 1.5 s and sends DO_SET_MODE. Records what it took."""
    L.sp_on, L.sp_mask, L.sp_q, L.sp_rates, L.sp_thrust = True, MASK_RATES_IGNORED, [1, 0, 0, 0], (0, 0, 0), None
    t0 = L.ap()
    if L.mode() == "OFFBOARD":
        raw[label] = "still in OFFBOARD"
        return True
    if L.wait(lambda: L.mode() == "OFFBOARD", 1.5):
        raw[label] = f"back in OFFBOARD by itself after {L.ap() - t0:.2f} s"
        return True
    ack = L.command(m.MAV_CMD_DO_SET_MODE, 1, 6)
    ok = L.wait(lambda: L.mode() == "OFFBOARD", 1.5)
    raw[label] = f"needed DO_SET_MODE: ACKs {[res_name(r) for r in ack['results']]}, OFFBOARD={ok}"
    return ok


def settle(L, timeout_ap=20.0):
    """PD height hold at h_ref until near it, slow and level."""
    L.sp_thrust = None
    return L.wait(lambda: abs(L.h - L.h_ref) < 0.4 and abs(L.vz) < 0.3
                  and abs(math.degrees(L.roll)) < 3.0, timeout_ap)


def sequence(L, obs, args):
    # ---- 1. identity at boot -------------------------------------------------------------------
    if not L.wait(lambda: L.first_hb is not None, 60.0, wall_cap=60.0):
        raise Aborted("no HEARTBEAT from component 1 within 60 s")
    L.log(f"first HEARTBEAT from {L.sysid}/1 after {L.first_hb['wall']:.2f} s wall")
    L.wait(lambda: L.alt_amsl is not None and L.tb is not None, 10.0)
    hover_param = L.read_param("MPC_THR_HOVER")
    of_loss = L.read_param("COM_OF_LOSS_T")
    hb = L.first_hb
    statuses = dedup([e["system_status"] for e in L.mode_events])
    rec(obs, "1",
        f"type {hb['type']}, autopilot {hb['autopilot']}, sys/comp {hb['sysid']}/{hb['compid']}, "
        f"base_mode {hb['base_mode']}, {hb['mode']} ({hb['custom_mode']:#x}), status {hb['system_status']}"
        f" (statuses before arming: {statuses}); first HB {hb['wall']:.2f} s wall",
        {k: hb[k] for k in ("type", "autopilot", "sysid", "compid", "base_mode", "mode", "system_status")},
        {"first_hb": hb, "MPC_THR_HOVER": hover_param, "COM_OF_LOSS_T": of_loss})

    # ---- 2. arming -----------------------------------------------------------------------------
    attempts = []
    t_arm0 = L.ap()
    n_text = len(L.texts)
    while True:
        r = L.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, window=0.1)
        attempts.append((round(L.ap(), 2), res_name(r["last"])))
        if r["last"] == 0:
            break
        if L.ap() - t_arm0 > 60.0:
            raise Aborted(f"arming refused for 60 s: {attempts[-1]}")
        L.run_for(0.5)
    t_acc, wall_acc = L.ap(), L.wall()
    L.wait(lambda: L.armed(), 3.0)
    L.run_for(0.3)
    hb = L.hb
    denied = sorted({txt for (_, _, txt) in L.texts[n_text:] if "enied" in txt or "Fail" in txt})
    rec(obs, "2",
        f"first attempt {attempts[0][1]}, {len(attempts)} attempt(s), ACCEPTED at boot+{t_acc:.2f} s "
        f"({wall_acc:.2f} s wall); then base_mode {hb['base_mode']}, {hb['mode']}, status {hb['system_status']}"
        + (f"; refusals: {'; '.join(denied)}" if denied else ""),
        {"first_attempt": attempts[0][1], "final": "ACCEPTED", "base_mode": hb["base_mode"],
         "mode": hb["mode"], "system_status": hb["system_status"], "armed": hb["armed"]},
        {"attempts": attempts, "accepted_boot_s": round(t_acc, 3), "accepted_wall_s": round(wall_acc, 3),
         "texts": L.texts[n_text:]})
    if not L.armed():
        raise Aborted("HEARTBEAT never showed armed")

    # ---- 3. takeoff ----------------------------------------------------------------------------
    target = L.alt_amsl + args.takeoff_rel
    t0 = L.ap()
    n_text = len(L.texts)
    nan = float("nan")
    ack = L.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, target, window=0.1)
    reached = L.wait(lambda: L.h >= args.takeoff_rel - 0.3, 40.0)
    t_reach = L.ap() - t0
    L.wait(lambda: L.mode() == "AUTO.LOITER", 10.0)
    L.run_for(0.5)
    seq = dedup([e["mode"] for e in L.modes_since(t0 - 0.01)])
    rec(obs, "3",
        f"ACK {res_name(ack['last'])}; modes {' > '.join(seq)}; h {L.h:.2f} m "
        f"{'reached' if reached else 'NOT reached'} after {t_reach:.1f} s; mode after {L.mode()}; "
        f"texts: {texts_brief(L.texts[n_text:], t0)}",
        {"ack": res_name(ack["last"]), "mode_sequence": seq, "mode_after": L.mode(), "reached": reached,
         "time_to_5m_s": Approx(round(t_reach, 1), **TIME_TOL)},
        {"ack": ack, "target_amsl": target, "texts": L.texts[n_text:]})
    if not reached:
        raise Aborted("takeoff did not reach the target height")
    L.h_ref = L.h

    # ---- 4. OFFBOARD without a stream ----------------------------------------------------------
    t0 = L.ap()
    n_text = len(L.texts)
    ack = L.command(m.MAV_CMD_DO_SET_MODE, 1, 6, window=1.0)
    L.run_for(0.5)
    rec(obs, "4",
        f"ACKs {[res_name(r) for r in ack['results']]}; mode after {L.mode()}; "
        f"texts: {texts_brief(L.texts[n_text:], t0)}",
        {"acks": [res_name(r) for r in ack["results"]], "mode_after": L.mode()},
        {"ack": ack, "texts": L.texts[n_text:]})

    # ---- 5. OFFBOARD after streaming -----------------------------------------------------------
    hover = L.hover
    L.sp_on, L.sp_mask, L.sp_q, L.sp_thrust = True, MASK_RATES_IGNORED, [1.0, 0.0, 0.0, 0.0], hover
    L.run_for(1.5)
    t0 = L.ap()
    n_text = len(L.texts)
    ack = L.command(m.MAV_CMD_DO_SET_MODE, 1, 6, window=0.1)
    entered = L.wait(lambda: L.mode() == "OFFBOARD", 1.2)   # HEARTBEAT is 1 Hz
    t_enter = L.ap() - t0
    h_start = L.h
    L.run_for(3.0)
    t1 = L.ap()
    vzs = [vz for (t, h, vz) in L.pos if t1 - 1.0 <= t <= t1 and math.isfinite(vz)]
    vz_mean = round(sum(vzs) / len(vzs), 3) if vzs else None
    rec(obs, "5",
        f"ACKs {[res_name(r) for r in ack['results']]}; OFFBOARD {'in HEARTBEAT after ' + format(t_enter, '.2f') + ' s' if entered else 'NOT within 1 s'}"
        f"; thrust {hover} (MPC_THR_HOVER reads {obs['1']['raw']['MPC_THR_HOVER']}): vz {vz_mean} m/s "
        f"(NED, mean of last 1 s of 3 s), dh {L.h - h_start:+.2f} m",
        {"acks": [res_name(r) for r in ack["results"]], "offboard_within_1s": entered},
        {"ack": ack, "t_enter": t_enter, "thrust": hover, "texts": L.texts[n_text:]})
    if not entered:
        if not ensure_offboard(L, obs["5"]["raw"], "recovery"):
            raise Aborted("could not enter OFFBOARD")
    settle(L, 10.0)

    # ---- 6. THROTTLE_IGNORE --------------------------------------------------------------------
    h0 = L.h
    L.sp_mask, L.sp_thrust = MASK_RATES_IGNORED | THROTTLE_IGNORE, hover   # thrust field still filled
    t0 = L.ap()
    n_text = len(L.texts)
    aborted = L.wait(lambda: L.h < h0 - args.fall_limit, 2.0)
    t_phase = L.ap() - t0
    t_end = L.ap()
    hs = [h for (t, h, vz) in L.pos if t0 <= t <= L.ap()]
    dh_min = round(min(hs) - h0, 2) if hs else None
    dh_max = round(max(hs) - h0, 2) if hs else None
    # Restore the normal stream and catch the vehicle; the next HEARTBEAT (1 Hz) still tells what
    # the phase did to the mode.
    L.sp_mask, L.sp_thrust = MASK_RATES_IGNORED, None
    L.wait(lambda: L.ap() - t_end >= 1.1 and L.vz < 0.3, 4.0)
    ev6 = [e for e in L.modes_since(t0) if e["ap"] <= t_end + 1.1]
    modes6 = [f"+{e['ap'] - t0:.2f}s {e['mode']}" for e in ev6]
    kept = all(e["mode"] == "OFFBOARD" for e in ev6) and L.mode() == "OFFBOARD"
    mode_end = ev6[-1]["mode"] if ev6 else L.mode()
    raw6 = {"t_phase": t_phase, "aborted": aborted, "dh_min": dh_min, "dh_max": dh_max}
    # Height lost until the fall was stopped, from vz (the estimator's height can step on a reset:
    # PX4 SIH's relative_alt stepped by about -1.3 m for 0.12 s while catching the fall).
    samples = [(t, vz) for (t, h, vz) in L.pos if t >= t0 and math.isfinite(vz)]
    fall = 0.0
    for (ta, va), (tb, vb) in zip(samples, samples[1:]):
        fall += 0.5 * (va + vb) * (tb - ta)
        if ta > t_end and vb <= 0.0:
            break
    dh_total = round(-fall, 2)
    hs = [h for (t, h, vz) in L.pos if t0 <= t <= L.ap()]
    raw6["height_steps"] = [(round(t - t0, 3), round(b - a, 2)) for (t, a, b) in
                            ((L.pos[i + 1][0], L.pos[i][1], L.pos[i + 1][1]) for i in range(len(L.pos) - 1))
                            if t0 <= t <= L.ap() and abs(b - a) > 0.5]
    t_caught = L.ap()
    raw6["trace"] = {
        "pos": [(round(t - t0, 3), round(h, 2), round(vz, 2)) for (t, h, vz) in L.pos if t0 - 0.2 <= t <= t_caught],
        "att_deg": [(round(t - t0, 3), round(math.degrees(r), 1), round(math.degrees(p), 1))
                    for (t, r, p, _) in L.att if t0 - 0.2 <= t <= t_caught][::5],
        "setpoints": [(round(t - t0, 3), mk, th) for (t, mk, th) in L.sp_trace if t0 - 0.2 <= t <= t_caught][::2]}
    ensure_offboard(L, raw6, "after")
    settle(L, 20.0)
    if dh_min is not None and dh_min < -0.5:
        height = "falls"
    elif dh_max is not None and dh_max > 0.5:
        height = "climbs"
    else:
        height = "holds"
    rec(obs, "6",
        f"OFFBOARD kept: {kept}; modes {modes6 or 'no change'}; "
        + (f"fell {args.fall_limit} m in {t_phase:.2f} s, stopped early (lost {-dh_total:.2f} m in all, from vz)"
           if aborted else f"over {t_phase:.1f} s dh {dh_min:+.2f}..{dh_max:+.2f} m")
        + f"; texts: {texts_brief(L.texts[n_text:], t0)}; restore: {raw6['after']}",
        {"offboard_kept": kept, "height": height},
        dict(raw6, texts=L.texts[n_text:]))

    # ---- 7. body rates with an attitude ---------------------------------------------------------
    t_base = L.ap()
    L.run_for(0.5)
    t0 = L.ap()
    L.sp_mask, L.sp_rates = 0, (0.5, 0.0, 0.0)
    L.run_for(0.5)
    L.sp_mask, L.sp_rates = MASK_RATES_IGNORED, (0.0, 0.0, 0.0)
    L.run_for(1.0)
    base = [a for a in L.att if t_base <= a[0] < t0]
    win = [a for a in L.att if t0 <= a[0] <= L.ap()]
    max_roll = round(max(abs(math.degrees(a[1])) for a in win), 1) if win else None
    max_p = round(max(abs(a[3]) for a in win), 2) if win else None
    base_roll = round(max(abs(math.degrees(a[1])) for a in base), 1) if base else None
    if max_roll is not None and max_roll > 5.0:
        rolls = "rolls"
    elif max_p is not None and max_p > 0.2:
        rolls = "small roll (<5 deg)"
    else:
        rolls = "keeps level"
    rec(obs, "7",
        f"{rolls}: max |roll| {max_roll} deg, max |rollspeed| {max_p} rad/s "
        f"over 1.5 s (before: {base_roll} deg); mode {L.mode()}",
        {"rolls": rolls, "mode": L.mode()},
        {"max_roll_deg": max_roll, "max_rollspeed": max_p, "baseline_roll_deg": base_roll})
    settle(L, 10.0)
    if L.mode() != "OFFBOARD":
        ensure_offboard(L, obs["7"]["raw"], "after")
        settle(L, 10.0)

    # ---- 8. loss of setpoints ------------------------------------------------------------------
    L.sp_on = False
    t_last = L.last_sp_ap
    n_text = len(L.texts)
    L.log("setpoint stream stopped")
    L.wait(lambda: L.ap() - t_last >= 6.0, 6.0)
    ev = L.modes_since(t_last)
    texts = L.texts[n_text:]
    modes8 = [f"+{e['ap'] - t_last:.2f}s {e['mode']} (status {e['system_status']})" for e in ev]
    seq8 = dedup([e["mode"] for e in ev])
    first_delay = round(ev[0]["ap"] - t_last, 2) if ev else None
    first_text = texts[0] if texts else None
    loss_t = obs["1"]["raw"].get("COM_OF_LOSS_T")
    late = round(first_delay - loss_t, 2) if first_delay is not None and loss_t is not None else None
    rec(obs, "8",
        f"COM_OF_LOSS_T {loss_t} s; modes {modes8 or 'no change'} (HEARTBEAT 1 Hz); "
        f"texts: {texts_brief(texts, t_last)}",
        {"mode_sequence": seq8, "mode_change_minus_COM_OF_LOSS_T_s": Approx(late, abs_tol=1.0),
         "status_after": L.hb["system_status"] if L.hb else None,
         "first_text_severity": first_text[1] if first_text else None},
        {"t_last_setpoint": t_last, "modes": ev, "texts": texts})

    # ---- 9. stream resumes ---------------------------------------------------------------------
    if not L.armed():
        rec(obs, "9", "skipped: disarmed during the failsafe", {"returns": None})
        raise Aborted("disarmed during the offboard-loss failsafe")
    L.sp_on, L.sp_mask, L.sp_thrust, L.sp_rates = True, MASK_RATES_IGNORED, None, (0, 0, 0)
    L.last_sp_ap = None
    t0 = L.ap()
    back = L.wait(lambda: L.mode() == "OFFBOARD", 3.0)
    t_back = L.ap() - t0
    raw9 = {"mode_after_3s": L.mode()}
    if not back:
        ensure_offboard(L, raw9, "normalized")
    rec(obs, "9",
        (f"back in OFFBOARD by itself after {t_back:.2f} s" if back else
         f"stays {raw9['mode_after_3s']} for 3 s of streaming; then {raw9.get('normalized')}"),
        {"returns": back}, dict(raw9, t_back=t_back if back else None))
    settle(L, 20.0)

    # ---- 10. ODOMETRY --------------------------------------------------------------------------
    t0 = L.ap()
    L.run_for(2.0)
    t1 = L.ap()
    rate0 = L.odom_rate(AP_COMPID, t0, t1)
    frames = L.odom_last.get(AP_COMPID)
    others = {c: (L.odom_rate(c, t0, t1), L.odom_last[c]) for c in L.odom if c != AP_COMPID}
    ack = L.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 10000, window=0.3)
    t2 = L.ap()
    L.run_for(2.0)
    rate1 = L.odom_rate(AP_COMPID, t2, L.ap())
    fr = frames or (None, None, None)
    rec(obs, "10",
        f"frame_id {fr[0]}, child_frame_id {fr[1]}, estimator_type {fr[2]}; {rate0} Hz; "
        f"SET_MESSAGE_INTERVAL ACK {res_name(ack['last'])}; then {rate1} Hz"
        + (f"; other components' ODOMETRY: " + ", ".join(
            f"comp {c}: {r} Hz frames {f}" for c, (r, f) in others.items()) if others else ""),
        {"frame_id": fr[0], "child_frame_id": fr[1], "estimator_type": fr[2],
         "rate_hz": Approx(rate0, rel_tol=0.15), "ack": res_name(ack["last"]),
         "rate_after_hz": Approx(rate1, rel_tol=0.15)},
        {"ack": ack, "others": {str(c): v for c, v in others.items()}})

    # ---- 11a. unsupported command --------------------------------------------------------------
    ack = L.command(183, 1, 1500, window=0.5)
    rec(obs, "11a", f"ACKs {[res_name(r) for r in ack['results']]}",
        {"acks": [res_name(r) for r in ack["results"]]}, {"ack": ack})

    # ---- 11b. REQUEST_MESSAGE ------------------------------------------------------------------
    L.autopilot_version = None
    ack = L.command(m.MAV_CMD_REQUEST_MESSAGE, 148, window=0.1)
    L.wait(lambda: L.autopilot_version is not None, 1.0)
    av = L.autopilot_version
    rec(obs, "11b",
        f"ACKs {[res_name(r) for r in ack['results']]}; AUTOPILOT_VERSION "
        + (f"received (flight_sw_version {av['flight_sw_version']}, capabilities {av['capabilities']:#x})"
           if av else "NOT received within 1 s"),
        {"acks": [res_name(r) for r in ack["results"]], "received": av is not None},
        {"ack": ack, "autopilot_version": av})

    # ---- 11c. NAV_LAND -------------------------------------------------------------------------
    t0 = L.ap()
    n_text = len(L.texts)
    h_land = L.h
    ack = L.command(m.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan, window=0.1)
    L.wait(lambda: L.mode() != "OFFBOARD", 1.0)
    L.sp_on = False
    disarmed = L.wait(lambda: not L.armed(), 90.0)
    t_dis = L.ap() - t0
    L.run_for(1.0)
    seq = dedup([e["mode"] for e in L.modes_since(t0)])
    rec(obs, "11c",
        f"ACK {res_name(ack['last'])}; modes {' > '.join(seq)}; from {h_land:.1f} m "
        + (f"disarmed after {t_dis:.1f} s" if disarmed else f"NOT disarmed after {t_dis:.0f} s")
        + f"; mode after {L.mode()} (base_mode {L.hb['base_mode']}, status {L.hb['system_status']}); texts: {texts_brief(L.texts[n_text:], t0, 8)}",
        {"ack": res_name(ack["last"]), "landing_mode": seq[0] if seq else None, "disarmed": disarmed,
         "mode_after": L.mode(),
         "time_to_disarm_s": Approx(round(t_dis, 1) if disarmed else None, **TIME_TOL)},
        {"ack": ack, "modes": L.modes_since(t0), "texts": L.texts[n_text:], "h_start": h_land})


def run_side(side, args):
    workdir = Path(tempfile.mkdtemp(prefix=f"conformance-{side}-"))
    if side == "px4":
        starter, port, hover = start_px4, px4_remote_port(args.instance), args.px4_hover
    else:
        starter, port = start_ours, args.instance + 14540
        hover = args.ours_hover if args.ours_hover is not None else ours_hover_from_config(args.ours_config)
    label = {"px4": "PX4", "ours": "ours"}[side]
    L = Link(label, port, args.speedup, hover)   # bind before the autopilot starts sending
    wall0 = time.time()
    proc, shown, logfile = starter(args, workdir)
    L.wall0, L.proc = wall0, proc
    progress(f"== {label}: {shown}  (listening on udpin:0.0.0.0:{port}, hover thrust {hover})")
    obs, error = {}, None
    try:
        sequence(L, obs, args)
    except Aborted as e:
        error = f"aborted: {e}"
        progress(f"== {label}: {error}")
    except Exception as e:  # noqa: BLE001  (report and go on to the other side)
        error = f"error: {type(e).__name__}: {e}"
        import traceback
        traceback.print_exc()
    finally:
        rc = stop(proc)
        L.close()
    wall = time.time() - wall0
    progress(f"== {label}: done in {wall:.1f} s wall (exit {rc}); logs in {workdir}")
    report = None
    if side == "ours":
        text = logfile.read_text(errors="replace")
        start = text.rfind("\n{")
        try:
            report = json.loads(text[start + 1:] if start >= 0 else text[text.index("{"):])
        except (ValueError, json.JSONDecodeError):
            report = None
    return {"side": side, "command": shown, "port": port, "workdir": str(workdir), "hover_thrust": hover,
            "wall_s": round(wall, 1), "exit_code": rc, "error": error, "rules": obs,
            "sysid": L.sysid, "mode_events": L.mode_events, "texts": L.texts, "acks": L.acks,
            "setpoints_sent": L.sp_sent, "sitl_report": report}


def cell(s):
    return str(s).replace("|", "\\|").replace("\n", " ")


def table(results):
    sides = [s for s in ("px4", "ours") if s in results]
    head = {"px4": "real PX4 (SIH)", "ours": "ours (slungload sitl)"}
    lines = ["| # | rule | " + " | ".join(head[s] for s in sides) + " | verdict |",
             "|---|---|" + "---|" * len(sides) + "---|"]
    differs = []
    for rid, title in RULES:
        obs = {s: results[s]["rules"].get(rid) for s in sides}
        cells = [cell(o["shown"]) if o else "not reached" for o in obs.values()]
        if len(sides) < 2:
            verdict = "n/a"
        elif not all(obs.values()):
            verdict = "differs (not reached)"
            differs.append(rid)
        else:
            a, b = obs["px4"]["key"], obs["ours"]["key"]
            bad = [k for k in a if not same(a[k], b.get(k))]
            verdict = "same" if not bad else "differs: " + ", ".join(bad)
            if bad:
                differs.append(rid)
        lines.append(f"| {rid} | {cell(title)} | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(lines), differs


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instance", "-i", type=int, default=8, help="instance N for both (default 8)")
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="PX4_SIM_SPEED_FACTOR for PX4, --speedup for ours (default 1)")
    ap.add_argument("--only", choices=["px4", "ours"], help="run one side only")
    ap.add_argument("--strict", action="store_true", help="exit 1 if any row differs")
    ap.add_argument("--known", default="",
                    help="comma-separated rows known to differ (docs/sitl.md lists each with its reason): "
                         "exit 1 if any other row differs")
    ap.add_argument("--out", help="write the table here (Markdown) and the raw observations beside it (.json)")
    ap.add_argument("--px4-dir", default=str(REPO.parent / "shared" / "px4"))
    ap.add_argument("--slungload", default=str(REPO / "target" / "release" / "slungload"))
    ap.add_argument("--ours-config", default=str(REPO / "config" / "sitl.toml"))
    ap.add_argument("--px4-hover", type=float, default=0.487,
                    help="hover thrust of PX4 SIH (../shared/px4/README.md: vz = 0 at 0.486-0.487)")
    ap.add_argument("--ours-hover", type=float, default=None,
                    help="hover thrust of ours (default: vehicle + load on the config's thrust curve)")
    ap.add_argument("--takeoff-rel", type=float, default=5.0, help="takeoff height above home, m")
    ap.add_argument("--fall-limit", type=float, default=1.0,
                    help="rule 6 stops early once the vehicle has lost this much height, m")
    args = ap.parse_args()
    # Absolute: the firmware's bin folder is linked from a temporary folder of its own.
    args.px4_dir = str(Path(args.px4_dir).resolve())

    sides = [args.only] if args.only else ["px4", "ours"]
    results = {}
    t_all = time.time()
    for side in sides:
        results[side] = run_side(side, args)
    md, differs = table(results)
    footer = [f"- instance {args.instance}, speedup {args.speedup:g}"]
    for s in sides:
        r = results[s]
        footer.append(f"- {s}: {r['wall_s']} s wall; `{r['command']}`; listened on udpin:0.0.0.0:{r['port']}; "
                      f"hover thrust {r['hover_thrust']}" + (f"; **{r['error']}**" if r["error"] else ""))
    if len(sides) == 2:
        footer.append(f"- {len(differs)} of {len(RULES)} rows differ: {', '.join(differs) or 'none'}")
    text = md + "\n\n" + "\n".join(footer) + "\n"
    print(text)
    if args.out:
        out = Path(args.out)
        out.write_text(text)
        raw = {"args": vars(args), "total_wall_s": round(time.time() - t_all, 1), "results": results}
        out.with_suffix(".json").write_text(json.dumps(jsonable(raw), indent=1, default=str))
        progress(f"wrote {out} and {out.with_suffix('.json')}")
    if any(results[s]["error"] for s in sides):
        return 2
    if args.strict and differs:
        return 1
    known = {k.strip() for k in args.known.split(",") if k.strip()}
    unknown = [d for d in differs if d not in known] if known else []
    if unknown:
        progress(f"rows that differ and are not known to: {', '.join(unknown)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
