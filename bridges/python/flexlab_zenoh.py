"""The zenoh side of a flexlab participant in Python (`eclipse-zenoh`, the zenoh version of
the Rust side: 1.10.2): the configuration, the key space and the presence tokens.

flexlab's own configuration (nodes/src/net.rs): peer mode, multicast scouting off,
gossip on; the rig listens (`tcp/127.0.0.1:7447` by default) and everyone else connects to
it and listens on an ephemeral loopback port, so that two participants that meet through
the rig can link directly. Publishers are reliable with congestion control BLOCK.
"""

import json

import zenoh

PREFIX = "flexlab"


def config(listen=(), connect=()):
    """flexlab's zenoh configuration with these endpoints."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "true")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if connect:
        c.insert_json5("open/return_conditions/connect_scouted", "false")
    c.insert_json5(
        "connect/retry",
        "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}",
    )
    c.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close", "60000000"
    )
    return c


def key(rig_id, suffix):
    """`flexlab/<rig-id>/<suffix>`."""
    return f"{PREFIX}/{rig_id}/{suffix}"


def rig_token(rig_id):
    return key(rig_id, "alive/rig")


def participant_token(rig_id, role, name):
    """`flexlab/<rig-id>/alive/<role>/<name>` (role: recorder or controller)."""
    if "/" in name or not name:
        raise ValueError(f"a participant name is one key segment, not `{name}`")
    return key(rig_id, f"alive/{role}/{name}")


def publisher(session, k):
    # Reliable is zenoh's default; BLOCK: a full queue slows the publisher, never drops.
    return session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
