#!/usr/bin/env python3
"""Reference controller in Python: the controller role of docs/bridge.md on zenoh.

- subscribes to `flexlab/<rig>/actuator/**` only (current and encoder: never the auxiliary
  encoders), then declares its token `flexlab/<rig>/alive/controller/<name>`, so a rig
  started with `--wait-for controller/<name>` begins only once this controller's
  subscriber is in place;
- asks the rig's configuration (`get` on `config`: the rig TOML) for Ts, the current limit
  and the set-point;
- for every complete sample k (both actuator keys), publishes one `command/current` with
  index k (the lockstep rule: command index = sample index; it applies over
  [t_k, t_{k+1})); samples are judged first: an index not above the last one, more than
  1000 ahead, or a non-finite value is refused and counted;
- the law is a plain PD on the actuator encoder toward the set-point (a reference for the
  wiring, not flexlab's sensorless LQR), clipped to the current limit;
- stops after `--samples` steps, or when no sample came for `--watchdog`: a zero command
  for the sample after the last, then a `stop` event (`reason=completed|watchdog`).
"""

import argparse
import json
import math
import queue
import sys
import time
import tomllib

import zenoh

import flexlab_proto
import flexlab_zenoh as fz


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig-id", default="lab1")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--name", default="py", help="the name in the liveliness token")
    ap.add_argument("--samples", type=int, required=True)
    ap.add_argument("--watchdog", type=float, default=1.0, help="s without a sample")
    ap.add_argument("--wait-rig", type=float, default=30.0, help="s")
    ap.add_argument("--bandwidth-hz", type=float, default=3.0)
    a = ap.parse_args()

    M = flexlab_proto.messages()
    rid = a.rig_id
    session = zenoh.open(fz.config(listen=["tcp/127.0.0.1:0"], connect=[a.connect]))
    command = fz.publisher(session, fz.key(rid, "command/current"))
    events = fz.publisher(session, fz.key(rid, "events"))
    received = queue.Queue()
    sub = session.declare_subscriber(
        fz.key(rid, "actuator/**"),
        lambda s: received.put((str(s.key_expr), s.payload.to_bytes())),
    )
    token = session.liveliness().declare_token(fz.participant_token(rid, "controller", a.name))

    # The rig's configuration.
    cfg, deadline = None, time.monotonic() + a.wait_rig
    while cfg is None and time.monotonic() < deadline:
        for reply in session.get(fz.key(rid, "config"), timeout=1.0):
            if reply.ok is not None:
                cfg = tomllib.loads(reply.ok.payload.to_bytes().decode())
                break
        if cfg is None:
            time.sleep(0.1)
    if cfg is None:
        print(f"controller: no configuration from rig {rid}", file=sys.stderr)
        return 2
    ts_ns = round(cfg["ts"] * 1e9)
    limit = cfg["current_limit"]
    target = cfg["target"]
    # PD gains for the whole moving mass at the given bandwidth, critically damped.
    mass = cfg["mass_nominal"] + sum(cfg["chain"]["masses"])
    w = 2 * math.pi * a.bandwidth_hz
    kp, kd = mass * w * w / cfg["kf_nominal"], 2 * mass * w / cfg["kf_nominal"]

    partial = {}  # index -> {"current": …, "encoder": (x, v)}
    last, steps, refused, peak = None, 0, 0, 0.0
    reason = "completed"
    heard = time.monotonic()
    started = False
    while steps < a.samples:
        try:
            k, payload = received.get(timeout=0.05)
        except queue.Empty:
            if time.monotonic() - heard > (a.watchdog if started else a.wait_rig):
                reason = "watchdog"
                break
            continue
        heard = time.monotonic()
        try:
            if k.endswith("/actuator/current"):
                m = M.MotorCurrent.FromString(payload)
                value, ok = ("current", m.current), math.isfinite(m.current)
            elif k.endswith("/actuator/encoder"):
                m = M.ActuatorEncoder.FromString(payload)
                value = ("encoder", (m.position, m.velocity, m.time_ns))
                ok = math.isfinite(m.position) and math.isfinite(m.velocity)
            else:
                continue
        except Exception:
            refused += 1
            continue
        if not ok or (last is not None and (m.index <= last or m.index - last > 1000)):
            refused += 1
            continue
        entry = partial.setdefault(m.index, {})
        if value[0] in entry:
            refused += 1
            continue
        entry[value[0]] = value[1]
        if len(entry) < 2:
            continue
        del partial[m.index]
        for stale in [i for i in partial if i < m.index]:
            del partial[stale]
        x, v, time_ns = entry["encoder"]
        u = kp * (target - x) - kd * v
        sat = abs(u) > limit
        u = max(-limit, min(limit, u))
        peak = max(peak, abs(u))
        command.put(M.CurrentCommand(index=m.index, time_ns=time_ns, current=u,
                                     saturated=sat).SerializeToString())
        last, steps, started = m.index, steps + 1, True

    # The safe stop: zero for the sample after the last answered, then the stop event.
    nxt = 0 if last is None else last + 1
    command.put(M.CurrentCommand(index=nxt, time_ns=nxt * ts_ns, current=0.0).SerializeToString())
    code = 0 if reason == "completed" else 3
    events.put(M.SessionEvent(index=nxt, time_ns=nxt * ts_ns, kind="stop",
                              detail=f"reason={reason} exit={code} controller=python-pd "
                                     f"steps={steps}").SerializeToString())
    time.sleep(0.3)
    print(json.dumps({"rig_id": rid, "stop": reason, "steps": steps, "last_index": last,
                      "refused": refused, "peak_command": peak}))
    del sub, token
    session.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
