"""Prints the messages of a running set's topics as JSON lines, one per message:
``{"topic": "uuv/sonar_frame", "msg": {...}}`` (field names and units of the Rust types,
padding left out).

    python3 -m uuv_bus --run-line "$(head -1 run.log)" --count 5 uuv/sonar_frame uuv/guidance
    UUV_RUN_ID=... UUV_IPC_ROOT=... python3 -m uuv_bus uuv/vehicle_state

Exits 0 once every topic gave ``--count`` messages (or, without ``--count``, when the run has
been quiet for ``--timeout`` seconds); exits 1 with the reason when a topic cannot be opened
or fewer messages came before the run went quiet.
"""

import argparse
import json
import sys

from . import BusError, join_run, parse_run_line, to_dict, watch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m uuv_bus", description=__doc__.split("\n")[0])
    p.add_argument("topics", nargs="+", help="service names (uuv/sonar_frame, ...)")
    p.add_argument("--run-id", help="run id (default: $UUV_RUN_ID)")
    p.add_argument("--root", help="the run's iceoryx2 root (default: $UUV_IPC_ROOT)")
    p.add_argument("--run-line", help="the supervisor's 'run <id> ... ipc root <root> prefix ...' line")
    p.add_argument("--count", type=int, help="stop after this many messages of every topic")
    p.add_argument("--timeout", type=float, default=10.0, help="stop after this long without a message, s")
    a = p.parse_args(argv)
    if a.count is not None and a.count < 1:
        p.error("--count must be at least 1")
    try:
        run_id, root = parse_run_line(a.run_line) if a.run_line else (a.run_id, a.root)
        run = join_run(run_id, root)
        topics = [run.subscribe(t) for t in a.topics]
        got = {t: 0 for t in a.topics}
        for service, m in watch(topics, a.timeout):
            if a.count is not None and got[service] >= a.count:
                continue
            got[service] += 1
            print(json.dumps({"topic": service, "msg": to_dict(m)}), flush=True)
            if a.count is not None and all(n >= a.count for n in got.values()):
                return 0
    except BusError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if a.count is not None:
        short = {t: n for t, n in got.items() if n < a.count}
        print(f"error: the run went quiet for {a.timeout} s with too few messages: {short}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
