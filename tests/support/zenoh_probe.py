"""A Zenoh client under one identity that tries things and prints what happened, as one JSON line: for
tests that run it inside a network namespace (tests/system/test_robot_network_netns.py).

    python tests/support/zenoh_probe.py --config client.json5 --connect tcp/127.0.0.1:7447 put KEY [KEY ...] [--seconds S]
    python tests/support/zenoh_probe.py --config client.json5 --connect tcp/127.0.0.1:7447 query KEY [KEY ...]

``put`` sends, every 10 ms for ``--seconds``, a well-formed joint velocity command (0.3 rad/s on every
joint) and a malformed one (bytes a bridge counts as a bad command) on each KEY: ``{"puts": n}``.
``query`` asks each KEY once (1 s each): ``{"replies": {KEY: [payload, …]}}``, successful replies only.
"""

from __future__ import annotations

import argparse
import json
import time

from contract.cdr import JointStateCdr, Stamp
from contract.robot import ARM_JOINTS
from contract.zenoh_io import ZenohConfig, open_session

MALFORMED = b"\x00\x01\x00\x00not a JointState"


def _command(dq: float) -> bytes:
    return JointStateCdr(Stamp.from_ns(time.time_ns()), "", list(ARM_JOINTS), [], [dq] * 7, []).encode()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", required=True, help="the identity's client json5 file")
    parser.add_argument("--connect", required=True, help="the router's endpoint")
    sub = parser.add_subparsers(dest="action", required=True)
    put = sub.add_parser("put")
    put.add_argument("keys", nargs="+")
    put.add_argument("--seconds", type=float, default=1.0)
    query = sub.add_parser("query")
    query.add_argument("keys", nargs="+")
    args = parser.parse_args()

    session = open_session(ZenohConfig(mode="client", listen=(), connect=(args.connect,), config_file=args.config))
    try:
        time.sleep(0.5)  # the router's declarations (the bridge's subscriber) reach this session
        if args.action == "put":
            n, end = 0, time.monotonic() + args.seconds
            while time.monotonic() < end:
                for key in args.keys:
                    session.put(key, _command(0.3))
                    session.put(key, MALFORMED)
                    n += 2
                time.sleep(0.01)
            time.sleep(0.2)  # what is queued leaves before the session closes
            print(json.dumps({"puts": n}), flush=True)
        else:
            replies = {k: [r.ok.payload.to_string() for r in session.get(k, timeout=1.0) if r.ok] for k in args.keys}
            print(json.dumps({"replies": replies}), flush=True)
    finally:
        session.close()


if __name__ == "__main__":
    main()
