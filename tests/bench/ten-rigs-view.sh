#!/usr/bin/env bash
# Ten simulated 1 kHz rigs in real time, each recorded by its own `flexlab record`, all ten
# shown by one `flexlab view` in a Rerun gRPC server (which saves what it receives): what
# each recording kept, what the view sent and left out per rig, and the view's CPU.
# BENCHMARKS.md ("The live view of ten rigs") records the figures.
#
#   FLEXLAB_RERUN_BIN=$PWD/target/interop-venv/bin/rerun tests/bench/ten-rigs-view.sh [SECONDS [RIGS]]
#
# VIEW_END (default `--until-stop`) is how the view ends, e.g. `--duration 30s`;
# RECORDERS=0 runs the rigs without recorders (the view their only subscriber);
# PROFILE=release runs the release build.
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds=${1:-10}
rigs=${2:-10}
rerun=${FLEXLAB_RERUN_BIN:?set FLEXLAB_RERUN_BIN to the rerun of the interop venv}
if [ "${PROFILE:-dev}" = release ]; then
  bin=target/release/flexlab
  cargo build --release --locked -q -p flexlab
else
  bin=target/debug/flexlab
  cargo build --locked -q -p flexlab
fi
out=target/ten-rigs
rm -rf "$out" && mkdir -p "$out"
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

rp=$(port)
setsid "$rerun" --bind 127.0.0.1 --port "$rp" --save "$out/viewer.rrd" >/dev/null 2>&1 &
server=$!
until python3 -c "import socket; socket.create_connection(('127.0.0.1', $rp), 1)" 2>/dev/null; do sleep 0.1; done

ids=() connects=() ports=()
for k in $(seq 0 $((rigs - 1))); do
  ports+=("$(port)")
  ids+=(--rig-id "t$k")
  connects+=(--connect "tcp/127.0.0.1:${ports[$k]}")
done
pids=()
for k in $(seq 0 $((rigs - 1))); do
  /usr/bin/time -f "%U %S %e" -o "$out/rig-$k.time" "$bin" rig --rig-id "t$k" --realtime --excite multisine --duration "${seconds}s" \
    --wait-recorders "${RECORDERS:-1}" --wait-subscribers 60s --listen "tcp/127.0.0.1:${ports[$k]}" \
    >"$out/rig-$k.txt" 2>&1 &
  pids+=($!)
done
sleep 1
/usr/bin/time -f "%U %S %e" -o "$out/view.time" "$bin" view "${ids[@]}" ${VIEW_END:---until-stop} --json \
  --view-url "rerun+http://127.0.0.1:$rp/proxy" "${connects[@]}" >"$out/view.json" 2>"$out/view.err" &
view=$!
# The rigs start once their recorder is there: give the view time to be subscribed to all
# of them first (a view that joins a run late is warned about, its head not counted).
sleep "${VIEW_HEAD_START:-5}"
for k in $(seq 0 $((rigs * ${RECORDERS:-1} - 1))); do
  /usr/bin/time -f "%U %S %e" -o "$out/record-$k.time" "$bin" record --rig-id "t$k" --out "$out/t$k.mcap" --until-stop --json --quiet \
    --connect "tcp/127.0.0.1:${ports[$k]}" >"$out/record-$k.json" 2>"$out/record-$k.err" &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
wait "$view" || status=1
kill -TERM -- "-$server" 2>/dev/null || kill "$server"
wait "$server" 2>/dev/null || true

python3 - "$out" "$rigs" <<'PY'
import json, sys, pathlib
out, rigs = pathlib.Path(sys.argv[1]), int(sys.argv[2])
def seconds_of(out):
    return json.loads((out / "record-0.json").read_text())["summary"]["channels"][0]["messages"]
recorded = (out / "record-0.json").exists()
lost = written = 0
for k in range(rigs if recorded else 0):
    r = json.loads((out / f"record-{k}.json").read_text())
    lost += r["lost"]
    written += sum(c["messages"] for c in r["summary"]["channels"])
print(f"recordings: {rigs} files, {written} messages written, {lost} samples lost" if recorded
      else "recordings: none (RECORDERS=0)")
overruns = late = 0
for k in range(rigs):
    line = next(l for l in (out / f"rig-{k}.txt").read_text().splitlines() if l.startswith(f"rig t{k}:"))
    overruns += int(line.split(" overruns")[0].rsplit(" ", 1)[1])
    late = max(late, int(line.split("max late ")[1].split(" ")[0]))
print(f"rigs: {rigs} x {seconds_of(out) if recorded else '?'} samples, {overruns} overruns in all, max late {late} µs")
v = json.loads((out / "view.json").read_text())
off = sent = dec = drop = missed = 0
for c in v["channels"]:
    off += c["offered"]; sent += c["sent"]; dec += c["decimated"]; drop += c["dropped"]; missed += c["missed"]
print(f"view: {len(v['channels'])} channels, received {off} (never received {missed}), sent {sent}, "
      f"decimated {dec}, dropped {drop}, error {v.get('error')}")
u, s, e = (float(x) for x in (out / "view.time").read_text().split())
late = (out / "view.err").read_text().count("joined after the start")
print(f"view joined {late} of the {rigs} runs after their start")
print(f"view process CPU: {u + s:.1f} s over {e:.1f} s wall ({100 * (u + s) / e:.0f} % of one core)")
def cpu(name):
    u, s, e = (float(x) for x in (out / name).read_text().split()[-3:])
    return u + s, e
rig_cpu = [cpu(f"rig-{k}.time") for k in range(rigs)]
rec_cpu = [cpu(f"record-{k}.time") for k in range(rigs if recorded else 0)]
cores = __import__("os").cpu_count()
for what, t in (("rigs", rig_cpu), ("recorders", rec_cpu)):
    total = sum(c for c, _ in t)
    if not t:
        continue
    print(f"{what} CPU: {total:.1f} s in all, {total / rigs:.2f} s each over {max(w for _, w in t):.1f} s wall at most")
busy = sum(c for c, _ in rig_cpu + rec_cpu) + u + s
print(f"all processes: {busy:.1f} CPU s over {e:.1f} s of the view's wall on {cores} cores "
      f"({100 * busy / (e * cores):.0f} % of the machine)")
PY
exit $status
