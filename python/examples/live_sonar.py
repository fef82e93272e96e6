#!/usr/bin/env python3
"""Plots the live sonar fan of a running UUV process set (matplotlib), or prints it.

Join the run from the supervisor's first line or from its environment:

    uuv-supervisor run ... | tee run.log &          # first line: run <id> ... ipc root <root> ...
    PYTHONPATH=python:.peers/python python3 python/examples/live_sonar.py --run-line "$(head -1 run.log)"
    UUV_RUN_ID=<id> UUV_IPC_ROOT=<root> python3 python/examples/live_sonar.py --count 5 --no-plot

Each frame's 80 beams are drawn in the sonar frame (x forward, y to starboard, metres: beam i
points at -59.25 deg + 1.5 deg * i from the bow, positive to starboard); a beam that reads
MAX_RANGE_M (120 m) has no return. Without a display or matplotlib it prints one line per
frame: cycle, simulated time, pose and the nearest return with its bearing.
"""

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import uuv_bus  # noqa: E402


def bearing_rad(i: int) -> float:
    """Bearing of beam i from the bow, radians, positive to starboard (shared_types::beam_bearing_rad)."""
    first = -(uuv_bus.SWATH_DEG / 2.0) + uuv_bus.BEAM_SPACING_DEG / 2.0
    return math.radians(first + uuv_bus.BEAM_SPACING_DEG * i)


def describe(f) -> str:
    ranges = list(f.ranges_m)
    i = min(range(len(ranges)), key=lambda k: ranges[k])
    near = "none" if ranges[i] >= uuv_bus.MAX_RANGE_M else f"{ranges[i]:6.1f} m at {math.degrees(bearing_rad(i)):+6.1f} deg"
    return (
        f"cycle {f.cycle:4d} t={f.sim_time_s:6.1f}s x={f.pose.x_m:7.1f} y={f.pose.y_m:7.1f} "
        f"psi={math.degrees(f.pose.psi_rad):+6.1f} deg  nearest return {near}"
    )


def plotter():
    """A function drawing one frame, or None when matplotlib or a display is missing."""
    try:
        import matplotlib

        if not os.environ.get("DISPLAY") and matplotlib.get_backend().lower() == "agg":
            return None
        import matplotlib.pyplot as plt
    except Exception:
        return None
    plt.ion()
    fig, ax = plt.subplots()
    angles = [bearing_rad(i) for i in range(uuv_bus.BEAM_COUNT)]

    def draw(f):
        ax.clear()
        # sonar frame: x forward (up on screen), y to starboard (right)
        pts = [(r * math.sin(a), r * math.cos(a)) for a, r in zip(angles, f.ranges_m)]
        hit = [p for p, r in zip(pts, f.ranges_m) if r < uuv_bus.MAX_RANGE_M]
        for a in (angles[0], angles[-1]):
            ax.plot([0, 120 * math.sin(a)], [0, 120 * math.cos(a)], color="0.8")
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color="0.6", lw=0.8)
        ax.scatter([p[0] for p in hit], [p[1] for p in hit], s=8, color="C3")
        ax.set_aspect("equal")
        ax.set_xlim(-110, 110)
        ax.set_ylim(0, 125)
        ax.set_xlabel("starboard, m")
        ax.set_ylabel("forward, m")
        ax.set_title(f"cycle {f.cycle}  t={f.sim_time_s:.1f} s")
        plt.pause(0.001)

    return draw


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run-id", help="run id (default: $UUV_RUN_ID)")
    p.add_argument("--root", help="the run's iceoryx2 root (default: $UUV_IPC_ROOT)")
    p.add_argument("--run-line", help="the supervisor's 'run <id> ... ipc root <root> prefix ...' line")
    p.add_argument("--count", type=int, help="stop after N frames")
    p.add_argument("--once", action="store_true", help="stop after one frame (--count 1)")
    p.add_argument("--no-plot", action="store_true", help="print, never plot")
    p.add_argument("--timeout", type=float, default=10.0, help="stop after this long without a frame, s")
    a = p.parse_args(argv)
    count = 1 if a.once else a.count
    if count is not None and count < 1:
        p.error("--count must be at least 1")
    try:
        run_id, root = uuv_bus.parse_run_line(a.run_line) if a.run_line else (a.run_id, a.root)
        sonar = uuv_bus.join_run(run_id, root, node_name="uuv-live-sonar").subscribe("uuv/sonar_frame")
    except uuv_bus.BusError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    draw = None if a.no_plot else plotter()
    n = 0
    for f in sonar.messages(timeout_s=a.timeout):
        print(describe(f), flush=True)
        if draw is not None:
            draw(f)
        n += 1
        if count is not None and n >= count:
            return 0
    if count is not None:
        print(f"error: {n} of {count} frames before the run went quiet for {a.timeout} s", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
