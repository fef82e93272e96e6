#!/usr/bin/env python3
"""A minimal MAVLink ground station written with pymavlink: the peer of the replay's MAVLink
stream test (tests/tests/mavlink.rs, `uuv-supervisor replay RUN.mcap --mavlink ...`) and a
way to look at that stream without QGroundControl.

It listens on --listen (udpin:HOST:PORT), sends its own GCS HEARTBEAT once a second to whoever
spoke first, and writes every HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT
it receives to --out, one JSON object per line, with what it makes of them by its own
conversions (not the project's):
- GLOBAL_POSITION_INT as metres north and east of --origin (flat earth on the WGS-84
  equatorial radius: north = dlat * R, east = dlon * R * cos(lat0));
- LOCAL_POSITION_NED's velocity rotated into the body frame by the latest ATTITUDE yaw:
  surge u = vn cos(yaw) + ve sin(yaw), sway v = -vn sin(yaw) + ve cos(yaw).
It prints "ready" once its socket is bound; it stops after --duration seconds, or --idle seconds without a message once one came.
"""

import argparse
import json
import math
import sys
import time

from pymavlink import mavutil

R = 6378137.0


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", required=True, help="udpin:HOST:PORT")
    p.add_argument("--out", required=True)
    p.add_argument("--origin", default="0,0", help="LAT,LON of the map's origin, degrees")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--idle", type=float, default=3.0)
    a = p.parse_args()
    lat0, lon0 = (math.radians(float(x)) for x in a.origin.split(","))
    m = mavutil.mavlink_connection(a.listen, source_system=255, source_component=190)
    out = open(a.out, "w")
    print("ready", flush=True)
    start = time.monotonic()
    last_msg = None
    last_hb = 0.0
    yaw = None
    n = 0
    while True:
        now = time.monotonic()
        if now - start > a.duration or (last_msg is not None and now - last_msg > a.idle):
            break
        if now - last_hb > 1.0 and last_msg is not None:
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_hb = now
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        t = msg.get_type()
        rec = None
        if t == "HEARTBEAT":
            rec = {"type": t, "sysid": msg.get_srcSystem(), "compid": msg.get_srcComponent(),
                   "mavtype": msg.type, "autopilot": msg.autopilot, "base_mode": msg.base_mode,
                   "system_status": msg.system_status}
        elif t == "ATTITUDE":
            yaw = msg.yaw
            rec = {"type": t, "t_ms": msg.time_boot_ms, "yaw": msg.yaw, "yawspeed": msg.yawspeed,
                   "roll": msg.roll, "pitch": msg.pitch}
        elif t == "LOCAL_POSITION_NED":
            rec = {"type": t, "t_ms": msg.time_boot_ms, "north": msg.x, "east": msg.y, "z": msg.z,
                   "vn": msg.vx, "ve": msg.vy}
            if yaw is not None:
                rec["u"] = msg.vx * math.cos(yaw) + msg.vy * math.sin(yaw)
                rec["v"] = -msg.vx * math.sin(yaw) + msg.vy * math.cos(yaw)
        elif t == "GLOBAL_POSITION_INT":
            lat = math.radians(msg.lat * 1e-7)
            lon = math.radians(msg.lon * 1e-7)
            dlon = (lon - lon0 + math.pi) % (2 * math.pi) - math.pi
            rec = {"type": t, "t_ms": msg.time_boot_ms, "lat": msg.lat, "lon": msg.lon,
                   "north": (lat - lat0) * R, "east": dlon * R * math.cos(lat0),
                   "hdg_cdeg": msg.hdg, "vn": msg.vx / 100.0, "ve": msg.vy / 100.0}
        if rec is None:
            continue
        last_msg = time.monotonic()
        out.write(json.dumps(rec) + "\n")
        n += 1
    out.close()
    print(f"mavlink_gcs: {n} messages", file=sys.stderr)


if __name__ == "__main__":
    main()
