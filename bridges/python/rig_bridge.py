#!/usr/bin/env python3
"""Reference rig-side bridge in Python: what a real drive's bridge does on zenoh.

It plays the rig role of docs/bridge.md exactly as `flexlab rig` does, so `flexlab record`,
`flexlab control` and replay work with it unchanged:

- publishes per sample k, in this order, protobuf: `actuator/current` (MotorCurrent),
  `actuator/encoder` (ActuatorEncoder), `aux/encoders` (AuxEncoders), each with the index k
  and the sample time k·Ts in ns;
- applies the command for sample k (`command/current`, CurrentCommand with index k: the
  lockstep rule, command index = sample index) over [t_k, t_{k+1}); `--lockstep` waits for
  it, the default real-time pace takes the newest one at each period;
- judges every command (finite, at most 100 × the current limit, index in
  [k − window, k + 1], the first for its index); counts the others by reason;
- the drive-side watchdog: zero current when no valid command came for
  `--command-watchdog` since the first unanswered sample (events `command-watchdog`,
  `command-resumed`);
- holds the token `flexlab/<rig>/alive/rig`, puts and answers `config` (the rig TOML, the
  set-up JSON as attachment), announces `start` and `stop` (`last_index=N`) on `events`;
- the start handshake: waits for named participants (`--wait-for recorder,controller/ctl`)
  by their liveliness tokens; the drain: after `stop`, asks `drain/*` until every recorder
  present has received N on every channel;
- ends at zero current.

The drive here is the `Drive` class: a plain simulation of the chain from the rig file
(the same equations as flexlab-rig, without noise). A real bridge replaces it with the
drive's own interface: `measure()` reads the drive, `apply(current)` sets it.
"""

import argparse
import json
import math
import queue
import sys
import threading
import time
import tomllib

import zenoh

import flexlab_proto
import flexlab_zenoh as fz


class Drive:
    """The chain of the rig file, integrated with RK4 (stand-in for a real drive)."""

    def __init__(self, cfg):
        t = cfg["truth"]
        c = cfg["chain"]
        self.cfg, self.t = cfg, t
        self.n = len(c["masses"])
        self.masses = [cfg["mass_nominal"] + t["mass_deviation"]] + list(c["masses"])
        self.kf = cfg["kf_nominal"] + t["kf_deviation"]
        self.k, self.b = list(c["stiffness"]), list(c["damping"])
        self.state = [0.0] * (2 * (self.n + 1))
        self.current = 0.0
        self.a_f = math.exp(-cfg["g_f"] * cfg["ts"])
        self.velocity = 0.0
        self.prev = 0.0
        self.steps = 0

    def deriv(self, s):
        p, t = self.n + 1, self.t
        x0, v0 = s[0], s[p]
        fric = t["coulomb"] * math.tanh(v0 / t["coulomb_velocity"]) + t["viscous"] * v0
        ripple = t["ripple_amplitude"] * math.sin(
            2 * math.pi * x0 / t["ripple_pitch"] + t["ripple_phase"]
        )
        ds = s[p:] + [0.0] * p
        forces = []
        for j in range(self.n):
            forces.append(self.k[j] * (s[j] - s[j + 1]) + self.b[j] * (s[p + j] - s[p + j + 1]))
        ds[p] = (self.kf * self.current - forces[0] - fric + ripple) / self.masses[0]
        for j in range(1, p):
            right = forces[j] if j < self.n else 0.0
            ds[p + j] = (forces[j - 1] - right) / self.masses[j]
        return ds

    def quantise(self, x):
        q = self.cfg["encoder_resolution"]
        return round(x / q) * q

    def measure(self):
        """(current A, position m, velocity m/s, aux positions m)."""
        x = self.quantise(self.state[0])
        return self.current, x, self.velocity, [self.quantise(v) for v in self.state[1 : self.n + 1]]

    def apply(self, current):
        """Hold `current` for one period."""
        lim = self.cfg["current_limit"]
        self.current = max(-lim, min(lim, current))
        h = self.cfg["ts"] / self.cfg["substeps"]
        for _ in range(self.cfg["substeps"]):
            s = self.state
            k1 = self.deriv(s)
            k2 = self.deriv([a + 0.5 * h * b for a, b in zip(s, k1)])
            k3 = self.deriv([a + 0.5 * h * b for a, b in zip(s, k2)])
            k4 = self.deriv([a + h * b for a, b in zip(s, k3)])
            self.state = [
                a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)
            ]
        x = self.quantise(self.state[0])
        self.velocity = self.a_f * self.velocity + (1 - self.a_f) * (x - self.prev) / self.cfg["ts"]
        self.prev = x


class Gate:
    """Which commands are valid (docs/bridge.md, "Which commands are valid")."""

    def __init__(self, M, limit, window, first):
        self.M, self.limit, self.window, self.first = M, limit, window, first
        self.seen = {}
        self.newest = None
        self.counts = dict(received=0, applied=0, duplicate=0, conflicting=0, stale=0)
        self.rejected = dict(undecodable=0, non_finite=0, out_of_range=0, future=0, past=0)

    def judge(self, payload, k):
        """(index, current) to apply, or None."""
        self.counts["received"] += 1
        try:
            c = self.M.CurrentCommand.FromString(payload)
        except Exception:
            self.rejected["undecodable"] += 1
            return None
        if not c.HasField("current"):
            self.rejected["undecodable"] += 1
            return None
        if not math.isfinite(c.current):
            self.rejected["non_finite"] += 1
            return None
        if abs(c.current) > 100 * self.limit:
            self.rejected["out_of_range"] += 1
            return None
        if c.index > k + 1:
            self.rejected["future"] += 1
            return None
        if c.index < max(self.first, k - self.window):
            self.rejected["past"] += 1
            return None
        if c.index in self.seen:
            if self.seen[c.index] == c.current:
                self.counts["duplicate"] += 1
            else:
                self.counts["conflicting"] += 1
            return None
        self.seen[c.index] = c.current
        if len(self.seen) > 4096:
            self.seen.pop(min(self.seen))
        if self.newest is not None and c.index < self.newest:
            self.counts["stale"] += 1
            return None
        self.newest = c.index
        self.counts["applied"] += 1
        return c.index, c.current


class Participants:
    """Who holds a token under flexlab/<rig>/alive/** (the start handshake)."""

    def __init__(self, session, rig_id):
        self.present, self.lock = set(), threading.Lock()
        prefix = fz.key(rig_id, "alive/")

        def on(sample):
            rest = str(sample.key_expr)[len(prefix) :]
            if "/" not in rest:
                return
            with self.lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.present.add(rest)
                else:
                    self.present.discard(rest)

        self.sub = session.liveliness().declare_subscriber(prefix + "**", on, history=True)

    def missing(self, wanted):
        with self.lock:
            present = set(self.present)
        out = []
        for w in wanted:
            if "/" in w and not w.endswith("/*"):
                if w not in present:
                    out.append(w)
                else:
                    present.discard(w)
        for w in wanted:
            if "/" not in w or w.endswith("/*"):
                role = w.split("/")[0]
                match = next((p for p in sorted(present) if p.startswith(role + "/")), None)
                if match is None:
                    out.append(w)
                else:
                    present.discard(match)
        return out

    def recorders(self):
        with self.lock:
            return {p.split("/", 1)[1] for p in self.present if p.startswith("recorder/")}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig-toml", required=True, help="simulated rig file (flexlab design --simulator)")
    ap.add_argument("--rig-id", default="lab1")
    ap.add_argument("--listen", default="tcp/127.0.0.1:7447")
    ap.add_argument("--samples", type=int, required=True)
    ap.add_argument("--lockstep", action="store_true")
    ap.add_argument("--lockstep-timeout", type=float, default=1.0, help="s")
    ap.add_argument("--command-watchdog", type=float, default=0.020, help="s")
    ap.add_argument("--wait-for", default="", help="recorder,controller/NAME,…")
    ap.add_argument("--wait-timeout", type=float, default=30.0, help="s")
    ap.add_argument("--drain-timeout", type=float, default=10.0, help="s")
    a = ap.parse_args()

    M = flexlab_proto.messages()
    toml_text = open(a.rig_toml).read()
    cfg = tomllib.loads(toml_text)
    ts_ns = round(cfg["ts"] * 1e9)
    limit = cfg["current_limit"]
    rid = a.rig_id
    session = zenoh.open(fz.config(listen=[a.listen]))
    pub = {s: fz.publisher(session, fz.key(rid, s)) for s in
           ("actuator/current", "actuator/encoder", "aux/encoders", "events")}

    def event(index, kind, detail):
        pub["events"].put(M.SessionEvent(index=index, time_ns=index * ts_ns, kind=kind,
                                         detail=detail).SerializeToString())

    token = session.liveliness().declare_token(fz.rig_token(rid))
    participants = Participants(session, rid)
    setup = json.dumps({"chain_attached": True, "calibration_mass": 0.0}).encode()

    def on_config(query):
        query.reply(query.key_expr, toml_text.encode(), attachment=setup)

    config_q = session.declare_queryable(fz.key(rid, "config"), on_config)
    commands = queue.Queue()
    command_sub = session.declare_subscriber(
        fz.key(rid, "command/current"),
        lambda s: commands.put((time.monotonic(), s.payload.to_bytes())),
    )

    # The start handshake: named participants by their tokens, not "any subscriber".
    wanted = [w.strip() for w in a.wait_for.split(",") if w.strip()]
    deadline = time.monotonic() + a.wait_timeout
    while participants.missing(wanted):
        if time.monotonic() > deadline:
            print(f"rig bridge {rid}: missing {participants.missing(wanted)}", file=sys.stderr)
            return 2
        time.sleep(0.005)
    # Commands sent before the start are not for this run.
    while not commands.empty():
        commands.get_nowait()

    session.put(fz.key(rid, "config"), toml_text.encode(),
                congestion_control=zenoh.CongestionControl.BLOCK)
    event(0, "start", f"rig={cfg['name']} pace={'lockstep' if a.lockstep else 'realtime'} "
                      f"input=command/current start_index=0 chain=attached calibration_mass=0")
    drive = Drive(cfg)
    window = max(1, math.ceil(a.command_watchdog / cfg["ts"]))
    gate = Gate(M, limit, window, 0)
    held, last_valid, tripped, trips = 0.0, None, False, 0
    published_at = {}
    lockstep_timeouts = 0
    t0 = time.monotonic()

    def take(item, k):
        nonlocal held, last_valid, tripped
        at, payload = item
        got = gate.judge(payload, k)
        if got is None:
            return None
        index, current = got
        held = current
        if tripped:
            tripped = False
            event(k, "command-resumed", f"index={index} current={current}")
        last_valid = (index, current, at)
        return index

    for k in range(a.samples):
        if not a.lockstep:
            due = t0 + k * cfg["ts"]
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
        current, x, v, aux = drive.measure()
        t = k * ts_ns
        published_at[k] = time.monotonic()
        published_at.pop(k - 4 * window, None)
        pub["actuator/current"].put(M.MotorCurrent(index=k, time_ns=t, current=current).SerializeToString())
        pub["actuator/encoder"].put(
            M.ActuatorEncoder(index=k, time_ns=t, position=x, velocity=v).SerializeToString())
        pub["aux/encoders"].put(M.AuxEncoders(index=k, time_ns=t, positions=aux).SerializeToString())
        if a.lockstep:
            end = time.monotonic() + a.lockstep_timeout
            while gate.newest is None or gate.newest < k:
                left = end - time.monotonic()
                if left <= 0:
                    lockstep_timeouts += 1
                    event(k, "lockstep-timeout", f"no command for sample {k}")
                    break
                try:
                    take(commands.get(timeout=min(left, 0.05)), k)
                except queue.Empty:
                    pass
        while not commands.empty():
            take(commands.get_nowait(), k)
        # The drive-side watchdog: silence counts from the first unanswered sample.
        if last_valid is not None and not tripped and last_valid[1] != 0.0:
            nxt = last_valid[0] + 1
            if nxt <= k:
                since = max(last_valid[2], published_at.get(nxt, last_valid[2]))
                silence = time.monotonic() - since
                if silence > a.command_watchdog:
                    tripped, trips = True, trips + 1
                    event(k, "command-watchdog",
                          f"last_index={last_valid[0]} last_current={last_valid[1]} "
                          f"silence_ms={int(silence * 1000)}: no valid command; applying 0 A")
        drive.apply(0.0 if tripped else held)

    last = a.samples - 1
    drive.apply(0.0)  # the run is over: the drive ends at zero
    rejected = sum(gate.rejected.values())
    event(a.samples, "stop",
          f"samples={a.samples} lockstep_timeouts={lockstep_timeouts} last_index={last} "
          f"commands_applied={gate.counts['applied']} watchdog_trips={trips} "
          f"final_command=0 rejected_commands={rejected} "
          f"conflicting_commands={gate.counts['conflicting']}")

    # The drain: every recorder present confirms the last index on every channel.
    channels = ("actuator/current", "actuator/encoder", "aux/encoders")
    end = time.monotonic() + a.drain_timeout
    undrained = participants.recorders()
    while undrained and time.monotonic() < end:
        for reply in session.get(fz.key(rid, "drain/*"), timeout=0.5):
            if reply.ok is None:
                continue
            lines = reply.ok.payload.to_bytes().decode(errors="replace").splitlines()
            if not lines or not lines[0].startswith("name="):
                continue
            had = dict(l.split("=", 1) for l in lines[1:] if "=" in l)
            if all(had.get(c, "none").isdigit() and int(had[c]) >= last for c in channels):
                undrained.discard(lines[0][5:])
        undrained &= participants.recorders()
        if undrained:
            time.sleep(0.02)
    time.sleep(0.3)
    print(json.dumps({
        "rig_id": rid, "samples": a.samples, "last_index": last,
        "commands": gate.counts, "rejected": gate.rejected, "watchdog_trips": trips,
        "lockstep_timeouts": lockstep_timeouts, "undrained": sorted(undrained),
        "elapsed_s": time.monotonic() - t0,
    }))
    del config_q, command_sub, token
    session.close()
    return 1 if undrained or lockstep_timeouts else 0


if __name__ == "__main__":
    sys.exit(main())
