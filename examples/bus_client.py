"""A minimal SEIKO bus client: read the state, send one teleop command, print the reply.

Nothing but ``zenoh`` and the standard library, to show what any client needs (docs/protocol.md):

    seiko run                                   # in another terminal (or seiko bus/robot/control)
    python examples/bus_client.py
    python examples/bus_client.py --command '{"type": "move", "effector": "left_hand", "delta": [0.05, 0, 0]}'
    python examples/bus_client.py --command '{"type": "push", "effector": "left_hand", "normal_force": 20}'

It prints the robot description (``P/robot/info``), one decoded sensor frame, one control state,
then the command's reply: ``{"ok": true, ...}`` or ``{"ok": false, "error": {"field", "message", "kind"}}``.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading

import zenoh

HEADER = struct.Struct("<4sIIId")      # magic, seq, epoch, flags, time (s)


def open_session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def first(session: zenoh.Session, key: str, timeout: float = 3.0) -> bytes:
    """The payload of the next sample on ``key``."""
    box, done = [], threading.Event()

    def on_sample(sample):                 # copy only: no Zenoh call and no blocking in a callback
        if not box:
            box.append(sample.payload.to_bytes())
            done.set()
    sub = session.declare_subscriber(key, on_sample)
    try:
        if not done.wait(timeout):
            raise TimeoutError(f"nothing on {key} within {timeout} s (is the live service running?)")
        return box[0]
    finally:
        sub.undeclare()


def query(session: zenoh.Session, key: str, payload: dict | None = None, timeout: float = 5.0) -> dict:
    body = json.dumps(payload).encode() if payload is not None else None
    for reply in session.get(key, payload=body, timeout=timeout):
        sample = reply.ok if reply.ok is not None else reply.err
        return json.loads(sample.payload.to_bytes())
    raise TimeoutError(f"no reply on {key} (is the node running?)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="tcp/127.0.0.1:7448", help="the hub's endpoint")
    p.add_argument("--prefix", default="seiko")
    p.add_argument("--command", default='{"type": "push", "effector": "left_foot", "normal_force": 430}',
                   help="one teleop command as JSON")
    args = p.parse_args(argv)
    P = args.prefix
    with open_session(args.connect) as session:
        info = query(session, f"{P}/robot/info")
        n, effectors = len(info["joint_names"]), info["effectors"]
        print(f"robot {info['robot']}: {n} joints, effectors {[e['name'] for e in effectors]}, "
              f"dt {info['control_dt']} s, epoch {info['epoch']}")

        frame = first(session, f"{P}/robot/sensors")
        magic, seq, epoch, flags, t = HEADER.unpack_from(frame, 0)
        fields = {f["name"]: f for f in info["sensor_layout"]["fields"]}

        def block(name):
            f = fields[name]
            return struct.unpack_from(f"<{f['size']}d", frame, f["offset"])
        fz = [block(f"wrench.{e['name']}")[2] for e in effectors if e["kind"] == "plane"]
        print(f"sensor frame {magic.decode()} seq {seq} t {t:.3f} s flags {flags}: "
              f"sole normal forces {[round(f, 1) for f in fz]} N, IMU {[round(x, 4) for x in block('imu_quaternion')]}")

        state = json.loads(first(session, f"{P}/control/state"))
        print(f"control state t {state['time']:.3f} s, mode {state['mode']}, robot link {state['robot_link']}")
        for name, c in state["contacts"].items():
            print(f"  {name:<11} {c['phase']:<9} desired {[round(x, 1) for x in c['force_desired']]} N, "
                  f"measured {[round(x, 1) for x in c['force_measured'] or []]} N")
        print(f"  solver {state['solver']['controller']}, tick {state['solver']['tick_ms']:.2f} ms, "
              f"{state['solver']['tick_hz'] or 0:.0f} Hz")

        command = json.loads(args.command)
        reply = query(session, f"{P}/control/command", command)
        print(f"command {command}\nreply   {reply}")
        return 0 if reply.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
