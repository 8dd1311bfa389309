#!/usr/bin/env bash
# The build for the companion computer, checked as it ships:
#  1. what each binary links: the C library and nothing else (no fontconfig, freetype, udev, ...);
#  2. the aarch64 build under qemu-user: `sim --scenario paper` prints the x86 figures digit for digit;
#  3. the aarch64 bridge, under qemu, flies the demo against the x86 SITL inside the demo's bounds;
#  4. the Debian packages: both built, the amd64 one installed with dpkg, its unit verified, and the
#     installed binary started against the SITL; its size and its start-up to the first HEARTBEAT.
# Needs: gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user binutils systemd, the rustup target
# aarch64-unknown-linux-gnu, cargo-deb, and the x86 release build (`cargo build --release`).
set -euo pipefail
cd "$(dirname "$0")/../.."
target=aarch64-unknown-linux-gnu
x86=target/release/slungload
arm=target/$target/release/slungload
qemu="qemu-aarch64 -L /usr/aarch64-linux-gnu"
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT

cargo build --release --bin slungload
cargo build --release --target "$target" --bin slungload

echo "== 1. linked libraries"
allowed='^(libc\.so\.6|libm\.so\.6|libgcc_s\.so\.1|ld-linux-x86-64\.so\.2|ld-linux-aarch64\.so\.1)$'
for bin in "$x86" "$arm"; do
  needed=$(readelf -d "$bin" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p')
  echo "$bin: $(echo "$needed" | tr '\n' ' ')"
  if echo "$needed" | grep -Evq "$allowed"; then
    echo "FAIL: a system library is linked: $(echo "$needed" | grep -Ev "$allowed")"
    exit 1
  fi
done
# No crate of either build links a native library of its own (a -sys crate's `links`).
for t in x86_64-unknown-linux-gnu "$target"; do
  cargo metadata --format-version 1 --filter-platform "$t" | python3 -c '
import json, sys
d = json.load(sys.stdin)
used = {n["id"] for n in d["resolve"]["nodes"]}
# rayon-core declares `links` only to be unique in a build; it links nothing.
bad = [p["name"] for p in d["packages"] if p["id"] in used and p.get("links") not in (None, "rayon-core")]
print(sys.argv[1] + ": crates that link a native library:", bad or "none")
sys.exit(1 if bad else 0)' "$t"
done

echo "== 2. the paper simulation, x86 and aarch64 under qemu"
figures() { grep -v -e 'real-time factor' -e 'wrote' ; }
"$x86" sim --scenario paper --out "$work/sim-x86" | figures >"$work/sim-x86.txt"
start=$(date +%s.%N)
$qemu "$arm" sim --scenario paper --out "$work/sim-arm" | figures >"$work/sim-arm.txt"
echo "aarch64 sim under qemu: $(echo "$(date +%s.%N) - $start" | bc) s wall"
grep 'real-time factor' <("$x86" sim --scenario paper --out "$work/sim-x86b") | sed 's/^/x86:     /'
grep 'real-time factor' <($qemu "$arm" sim --scenario paper --out "$work/sim-armb") | sed 's/^/aarch64: /'
if ! diff "$work/sim-x86.txt" "$work/sim-arm.txt"; then
  echo "FAIL: the aarch64 figures differ from the x86 ones"
  exit 1
fi
cat "$work/sim-arm.txt"
echo "aarch64 = x86, every printed line"

echo "== 3. the aarch64 bridge flies the demo against the x86 SITL"
"$x86" demo --speedup 5 --bridge-exe "$qemu $arm" --out "$work/demo-arm" | tee "$work/demo-arm.txt"
python3 - "$work/demo-arm/summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
b = s["bridge"]
ok = (s["tracking_rms_m"] <= 0.15 and len(s["holds"]) == 2
      and all(h["estimation_error_n"] <= 0.3 and h["compliance_error_ratio"] <= 0.10 for h in s["holds"])
      and b["setpoints_sent"] == b["setpoint_rows"] > 0)
print("aarch64 bridge: tracking %.3f m, estimation %s N, compliance %s, setpoints %d sent, %d logged: %s" % (
    s["tracking_rms_m"], [round(h["estimation_error_n"], 3) for h in s["holds"]],
    [round(h["compliance_error_ratio"], 3) for h in s["holds"]], b["setpoints_sent"], b["setpoint_rows"],
    "inside" if ok else "OUT"))
sys.exit(0 if ok else 1)
PY

echo "== 4. the Debian packages"
cargo deb --no-build
cargo deb --no-build --target "$target"
amd64=$(ls target/debian/slungload_*_amd64.deb)
arm64=$(ls target/$target/debian/slungload_*_arm64.deb)
ls -l "$amd64" "$arm64"
dpkg-deb --contents "$amd64" | awk '{print $6}'
dpkg -i "$amd64"
systemd-analyze verify /usr/lib/systemd/system/slungload-bridge.service
echo "conffiles: $(dpkg-query --control-show slungload conffiles | tr '\n' ' ')"
echo "stripped /usr/bin/slungload: $(stat -c %s /usr/bin/slungload) bytes; aarch64: $(dpkg-deb --fsys-tarfile "$arm64" | tar -xO ./usr/bin/slungload | wc -c) bytes"
echo "symbols: $(dpkg -L slungload | grep '/usr/lib/debug/' | grep '\.debug$' | xargs -r ls -l | awk '{print $5, $9}')"
python3 tests/companion/first_heartbeat.py /usr/bin/slungload /etc/slungload/px4.toml
# The installed binary, with the installed config, against the SITL on PX4's offboard port.
"$x86" sitl --log-dir "$work/sitl" >"$work/sitl.log" 2>&1 &
sitl=$!
/usr/bin/slungload bridge --config /etc/slungload/px4.toml --log "$work/installed" \
  --state-dir "$work/state" >"$work/installed.json" 2>"$work/installed.log" &
bridge=$!
for _ in $(seq 600); do
  rows=$( (wc -l <"$work/installed/setpoints.csv") 2>/dev/null || echo 0)
  [ "$rows" -gt 200 ] && break
  sleep 0.1
done
kill -INT "$bridge"; wait "$bridge"
kill "$sitl"; wait "$sitl" 2>/dev/null || true
python3 - "$work/installed.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
print("installed bridge against the SITL: %d setpoints sent, %d logged, %d control steps" % (
    r["setpoints_sent"], r["setpoint_rows"], r["control_steps"]))
sys.exit(0 if r["setpoints_sent"] > 200 and r["control_steps"] > 200 else 1)
PY
dpkg -r slungload >/dev/null
echo "companion: 1 passed, 0 failed"
