"""flexlab's protobuf messages for Python, built at run time from schemas/proto/flexlab.proto.

No protoc: the .proto file in the repository is the reference (the Rust side checks its own
descriptor set against it token for token), and it is simple enough to read here: one
package, messages of scalar fields, `optional` (proto3 explicit presence) and `repeated`.
A file this reader does not understand is refused, never guessed at.

    from flexlab_proto import messages
    M = messages()
    payload = M.MotorCurrent(index=k, time_ns=t, current=0.1).SerializeToString()
"""

import pathlib
import re

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PROTO = pathlib.Path(__file__).resolve().parents[2] / "schemas" / "proto" / "flexlab.proto"

_F = descriptor_pb2.FieldDescriptorProto
_TYPES = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "uint64": _F.TYPE_UINT64,
    "int64": _F.TYPE_INT64,
    "uint32": _F.TYPE_UINT32,
    "int32": _F.TYPE_INT32,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
    "bytes": _F.TYPE_BYTES,
}
_FIELD = re.compile(r"^(optional\s+|repeated\s+)?(\w+)\s+(\w+)\s*=\s*(\d+)\s*;$")


def file_descriptor(text):
    """The FileDescriptorProto of a flexlab .proto text."""
    text = re.sub(r"//[^\n]*", "", text)
    fd = descriptor_pb2.FileDescriptorProto(name="flexlab.proto", syntax="proto3")
    m = re.search(r"\bpackage\s+([\w.]+)\s*;", text)
    if not m:
        raise ValueError("flexlab.proto: no package")
    fd.package = m.group(1)
    for name, body in re.findall(r"\bmessage\s+(\w+)\s*\{([^{}]*)\}", text):
        msg = fd.message_type.add(name=name)
        for line in [l.strip() for l in body.split(";") if l.strip()]:
            f = _FIELD.match(line + ";")
            if not f or f.group(2) not in _TYPES:
                raise ValueError(f"flexlab.proto: message {name}: cannot read `{line}`")
            label, ty, fname, number = f.groups()
            field = msg.field.add(name=fname, number=int(number), type=_TYPES[ty])
            field.json_name = re.sub(r"_(\w)", lambda x: x.group(1).upper(), fname)
            if label and label.strip() == "repeated":
                field.label = _F.LABEL_REPEATED
            else:
                field.label = _F.LABEL_OPTIONAL
            if label and label.strip() == "optional":
                # proto3 explicit presence: a synthetic oneof per optional field.
                field.proto3_optional = True
                field.oneof_index = len(msg.oneof_decl)
                msg.oneof_decl.add(name="_" + fname)
    return fd


class _Messages:
    pass


def messages(path=PROTO):
    """The message classes (`MotorCurrent`, `ActuatorEncoder`, `AuxEncoders`,
    `CurrentCommand`, `ControllerEstimate`, `SessionEvent`) as attributes."""
    fd = file_descriptor(pathlib.Path(path).read_text())
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fd)
    out = _Messages()
    for m in fd.message_type:
        desc = pool.FindMessageTypeByName(f"{fd.package}.{m.name}")
        setattr(out, m.name, message_factory.GetMessageClass(desc))
    return out
