#!/usr/bin/env python3
"""Write a minimal flexlab session with nothing but the official `mcap` and
`mcap-protobuf-support` packages, following docs/session-format.md alone (no flexlab code).

usage: write_session.py OUT.mcap [--samples N]

The session is what a lab's own data-acquisition program would record on a real rig:
the rig's description (`flexlab.rig`: what the lab knows, no simulator section), the
experiment (`flexlab.experiment`), and per sample the measured motor current, the
actuator encoder position (no drive velocity: flexlab derives it) and the auxiliary
encoders of the chain masses (ground truth). The "rig" is a small simulation in this
script: the actuator and a chain of 3 masses under a PD position loop; only the numbers
it records matter to the test.
"""
import argparse
import json
import math

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap_protobuf.writer import Writer

RIG_ID = "py-bench"

# What the lab knows of its rig (docs/session-format.md, "The rig description").
RIG_TOML = """name = "py-bench"
ts = 0.001
kf_nominal = 4.3
mass_nominal = 0.222
g_dist = 50.0
g_reac = 50.0
g_f = 20.0
current_limit = 2.0
encoder_resolution = 1e-6
target = 0.01
magnet_pitch = 0.03

[chain]
masses = [0.15, 0.15, 0.15]
stiffness = [250.0, 250.0, 250.0]
damping = [0.2, 0.2, 0.2]
"""


def flexlab_messages():
    """The flexlab message classes of docs/session-format.md ("Schemas"), built at run time
    (the same definitions as the .proto listed there, without protoc)."""
    f = descriptor_pb2.FileDescriptorProto(
        name="flexlab.proto", package="flexlab", syntax="proto3"
    )
    T = descriptor_pb2.FieldDescriptorProto

    def message(name, fields):
        m = f.message_type.add(name=name)
        for number, (fname, ftype, kind) in enumerate(fields, start=1):
            field = m.field.add(name=fname, number=number, type=ftype)
            if kind == "repeated":
                field.label = T.LABEL_REPEATED
            else:
                field.label = T.LABEL_OPTIONAL
            if kind == "optional":
                # proto3 `optional`: explicit presence through a synthetic oneof.
                field.proto3_optional = True
                field.oneof_index = len(m.oneof_decl)
                m.oneof_decl.add(name="_" + fname)

    stamp = [("index", T.TYPE_UINT64, ""), ("time_ns", T.TYPE_UINT64, "")]
    message("MotorCurrent", stamp + [("current", T.TYPE_DOUBLE, "optional")])
    message(
        "ActuatorEncoder",
        stamp
        + [("position", T.TYPE_DOUBLE, "optional"), ("velocity", T.TYPE_DOUBLE, "optional")],
    )
    message("AuxEncoders", stamp + [("positions", T.TYPE_DOUBLE, "repeated")])
    message("SessionEvent", stamp + [("kind", T.TYPE_STRING, ""), ("detail", T.TYPE_STRING, "")])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(f)
    get = lambda n: message_factory.GetMessageClass(pool.FindMessageTypeByName("flexlab." + n))
    return (get(n) for n in ("MotorCurrent", "ActuatorEncoder", "AuxEncoders", "SessionEvent"))


class Chain:
    """The actuator (mass 0.24 kg, force constant 4.13 N/A: not the nominal values) and 3
    masses joined by springs and dampers, integrated with RK4 under a held current."""

    def __init__(self):
        self.m = [0.24, 0.15, 0.15, 0.15]
        self.k = [250.0, 250.0, 250.0]
        self.b = [0.2, 0.2, 0.2]
        self.kf = 4.13
        self.x = [0.0] * 4
        self.v = [0.0] * 4

    def accel(self, x, v, current):
        n = len(self.m)
        f = [0.0] * n
        f[0] = self.kf * current
        for j in range(n - 1):
            link = self.k[j] * (x[j] - x[j + 1]) + self.b[j] * (v[j] - v[j + 1])
            f[j] -= link
            f[j + 1] += link
        return [f[j] / self.m[j] for j in range(n)]

    def step(self, current, ts, substeps=10):
        h = ts / substeps
        for _ in range(substeps):
            x, v = self.x, self.v

            def deriv(dx, dv, s):
                xs = [x[j] + s * dx[j] for j in range(4)]
                vs = [v[j] + s * dv[j] for j in range(4)]
                return vs, self.accel(xs, vs, current)

            k1x, k1v = deriv([0.0] * 4, [0.0] * 4, 0.0)
            k2x, k2v = deriv(k1x, k1v, h / 2)
            k3x, k3v = deriv(k2x, k2v, h / 2)
            k4x, k4v = deriv(k3x, k3v, h)
            self.x = [x[j] + h / 6 * (k1x[j] + 2 * k2x[j] + 2 * k3x[j] + k4x[j]) for j in range(4)]
            self.v = [v[j] + h / 6 * (k1v[j] + 2 * k2v[j] + 2 * k3v[j] + k4v[j]) for j in range(4)]


def quantise(x, q=1e-6):
    return round(x / q) * q


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args()
    MotorCurrent, ActuatorEncoder, AuxEncoders, SessionEvent = flexlab_messages()
    ts, ts_ns, target = 0.001, 1_000_000, 0.01
    key = lambda suffix: f"flexlab/{RIG_ID}/{suffix}"
    rig = Chain()
    with open(args.out, "wb") as f, Writer(f) as w:
        w.add_metadata("flexlab.rig", {"toml": RIG_TOML, "rig_id": RIG_ID})
        params = {"controller": "pid", "target": target, "chain_attached": True,
                  "calibration_mass": 0.0}
        w.add_metadata("flexlab.experiment", {"name": "regulate", "parameters": json.dumps(params)})
        w.write_message(key("events"), SessionEvent(index=0, time_ns=0, kind="start",
                                                    detail="start_index=0"),
                        log_time=0, publish_time=0, sequence=0)
        held = 0.0  # the current over the interval before the sample
        prev_x = 0.0
        for k in range(args.samples):
            t = k * ts_ns
            x0 = quantise(rig.x[0])
            # What the drive measured over [t_(k-1), t_k), then the position loop's command
            # for [t_k, t_(k+1)) (a PD with the derivative on the encoder difference).
            w.write_message(key("actuator/current"), MotorCurrent(index=k, time_ns=t, current=held),
                            log_time=t, publish_time=t, sequence=k)
            w.write_message(key("actuator/encoder"), ActuatorEncoder(index=k, time_ns=t, position=x0),
                            log_time=t, publish_time=t, sequence=k)
            w.write_message(key("aux/encoders"),
                            AuxEncoders(index=k, time_ns=t, positions=[quantise(x) for x in rig.x[1:]]),
                            log_time=t, publish_time=t, sequence=k)
            command = 50.0 * (target - x0) - 2.0 * (x0 - prev_x) / ts
            command = max(-2.0, min(2.0, command))
            prev_x = x0
            rig.step(command, ts)
            held = command
        last = (args.samples - 1) * ts_ns
        w.write_message(key("events"), SessionEvent(index=args.samples - 1, time_ns=last,
                                                    kind="stop", detail="reason=completed"),
                        log_time=last, publish_time=last, sequence=1)


if __name__ == "__main__":
    main()
