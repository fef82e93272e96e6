#!/usr/bin/env python3
"""A ROS 2 peer on a DDS stack nobody here wrote: Eclipse Cyclone DDS (the `cyclonedds`
Python package, the DDS of ROS 2's default RMW in several distributions), with the ROS 2
message types written out as IDL dataclasses and the ROS 2 naming conventions by hand:
topic `/uuv/odom` is the DDS topic `rt/uuv/odom`, type `nav_msgs/msg/Odometry` the DDS
type `nav_msgs::msg::dds_::Odometry_`, XCDR1 (plain CDR) as rmw_cyclonedds writes it.

It shares no code with the bridge (services/ros2): its own frame conversion (REP 103 ENU /
FLU against the runtime's north-east frame) and its own range conventions (REP 117).

    listen   subscribe to the bridge's LaserScan, Odometry and Twist topics and write every
             message received as a JSON line (a "ready" line on stdout once subscribed)
    replay   play a vehicle's trace (JSON: per cycle the decision state and the 80 ranges in
             the runtime's frame) to the bridge's input topics as Odometry + LaserScan,
             one cycle per command (Twist) received, and log the commands; every few cycles
             it also sends a malformed Odometry (NaN) and LaserScan (79 beams) first

    PYTHONPATH=.peers/python python3 python/tools/ros2_peer.py listen --domain 0 --out rx.jsonl
"""


import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
import cyclonedds.idl.types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


# --- the ROS 2 message types (the .msg files, field for field) -----------------------------

@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class LaserScan(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header
    angle_min: t.float32
    angle_max: t.float32
    angle_increment: t.float32
    time_increment: t.float32
    scan_time: t.float32
    range_min: t.float32
    range_max: t.float32
    ranges: t.sequence[t.float32]
    intensities: t.sequence[t.float32]


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64
    y: t.float64
    z: t.float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64
    y: t.float64
    z: t.float64
    w: t.float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: t.array[t.float64, 36]


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64
    y: t.float64
    z: t.float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: t.array[t.float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


# --- conventions ---------------------------------------------------------------------------

BEAMS = 80
MAX_RANGE_M = 120.0
ANGLE_MIN = math.radians(-59.25)
ANGLE_INC = math.radians(1.5)


def qos(reliable: bool) -> Qos:
    rel = Policy.Reliability.Reliable(duration(seconds=1)) if reliable else Policy.Reliability.BestEffort
    return Qos(
        rel,
        Policy.Durability.Volatile,
        # deep enough that a listener starved of CPU for seconds (CI runs the ROS 2 tests in
        # parallel on two cores) loses nothing from its reader cache: 2000 odometry messages
        # are 18 s of a run at 10x
        Policy.History.KeepLast(2000),
        # plain CDR (XCDR1), what every ROS 2 RMW writes
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def stamp_of(s: float) -> Time:
    sec = math.floor(s)
    return Time(int(sec), min(int(round((s - sec) * 1e9)), 999_999_999))


def secs(tm: Time) -> float:
    return tm.sec + tm.nanosec * 1e-9


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def enu_of(state: dict, north_off: float, east_off: float):
    """The runtime's state (x north, y east, psi from north towards east, u fwd, v starboard,
    r clockwise) as REP 103 ENU position, yaw quaternion and FLU twist."""
    x_e = state["y_m"] + east_off
    y_n = state["x_m"] + north_off
    yaw = math.pi / 2 - state["psi_rad"]
    q = Quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return (Point(x_e, y_n, 0.0), q,
            Twist(Vector3(state["u_mps"], -state["v_mps"], 0.0), Vector3(0.0, 0.0, -state["r_radps"])))


def rep117(r: float) -> float:
    if r >= MAX_RANGE_M:
        return math.inf
    if r <= 0.0:
        return -math.inf
    return r


def jnum(x: float):
    """A float for JSON (infinities as strings)."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if math.isnan(x):
        return "nan"
    return x


# --- listen --------------------------------------------------------------------------------

def listen(a) -> int:
    dp = DomainParticipant(a.domain)
    readers = []
    for name, typ in ((a.scan_topic, LaserScan), (a.odom_topic, Odometry), (a.cmd_topic, Twist)):
        tp = Topic(dp, "rt" + name, typ, qos=qos(True))
        readers.append((name, typ, DataReader(dp, tp, qos=qos(True))))
    print("ready", flush=True)
    out = open(a.out, "w")
    started = time.monotonic()
    last = None
    n = 0
    while True:
        now = time.monotonic()
        if now - started > a.duration or (last is not None and now - last > a.idle):
            break
        got = False
        for name, typ, r in readers:
            for m in r.take(N=2000):
                if not isinstance(m, typ):
                    continue
                got = True
                rec = {"topic": name, "wall": time.time()}
                if typ is LaserScan:
                    rec.update(stamp=secs(m.header.stamp), frame_id=m.header.frame_id,
                               angle_min=m.angle_min, angle_max=m.angle_max,
                               angle_increment=m.angle_increment, range_min=m.range_min,
                               range_max=m.range_max, scan_time=m.scan_time,
                               ranges=[jnum(x) for x in m.ranges], intensities=len(m.intensities))
                elif typ is Odometry:
                    p, q = m.pose.pose.position, m.pose.pose.orientation
                    tw = m.twist.twist
                    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                    rec.update(stamp=secs(m.header.stamp), frame_id=m.header.frame_id,
                               child_frame_id=m.child_frame_id,
                               x=p.x, y=p.y, z=p.z, qx=q.x, qy=q.y, qz=q.z, qw=q.w,
                               # back in the runtime's frame, by this peer's own conversion
                               north=p.y, east=p.x, psi=wrap(math.pi / 2 - yaw),
                               u=tw.linear.x, v=-tw.linear.y, r=-tw.angular.z,
                               cov=len(m.pose.covariance) + len(m.twist.covariance))
                else:
                    rec.update(linear_x=m.linear.x, linear_y=m.linear.y, linear_z=m.linear.z,
                               angular_x=m.angular.x, angular_y=m.angular.y, angular_z=m.angular.z)
                out.write(json.dumps(rec) + "\n")
                n += 1
                last = time.monotonic()
        if not got:
            time.sleep(0.005)
    out.close()
    print(f"listened: {n} messages", file=sys.stderr)
    return 0


# --- replay --------------------------------------------------------------------------------

def replay(a) -> int:
    trace = json.load(open(a.trace))
    cycles = trace["cycles"]
    final = trace["final_state"]
    dp = DomainParticipant(a.domain)
    w_odom = DataWriter(dp, Topic(dp, "rt" + a.odom_in_topic, Odometry, qos=qos(True)), qos=qos(True))
    w_scan = DataWriter(dp, Topic(dp, "rt" + a.scan_in_topic, LaserScan, qos=qos(True)), qos=qos(True))
    r_cmd = DataReader(dp, Topic(dp, "rt" + a.cmd_topic, Twist, qos=qos(True)), qos=qos(True))
    out = open(a.out, "w")
    zeros = [0.0] * 36

    def odom(state: dict, sim_s: float, bad: bool = False) -> Odometry:
        p, q, tw = enu_of(state, a.north, a.east)
        if bad:
            p = Point(math.nan, p.y, 0.0)
        return Odometry(Header(stamp_of(sim_s), "odom"), "base_link",
                        PoseWithCovariance(Pose(p, q), zeros), TwistWithCovariance(tw, zeros))

    def scan(ranges: list, sim_s: float, bad: bool = False) -> LaserScan:
        # ROS beam j at ANGLE_MIN + j * ANGLE_INC (counter-clockwise) is the runtime's beam 79 - j
        rs = [rep117(r) for r in reversed(ranges)]
        if bad:
            rs = rs[:-1]
        return LaserScan(Header(stamp_of(sim_s), "sonar"), ANGLE_MIN, -ANGLE_MIN, ANGLE_INC,
                         0.0, 1.0, 0.0, MAX_RANGE_M, rs, [])

    k = 0
    sent_bad = {"odom": 0, "scan": 0}

    def send(k: int):
        c = cycles[min(k, len(cycles) - 1)]
        st = final if k >= len(cycles) else c["state"]
        sim_s = float(k)
        if a.bad_every > 0 and k % a.bad_every == 1 and k < len(cycles):
            w_odom.write(odom(st, sim_s, bad=True))
            w_scan.write(scan(c["ranges"], sim_s, bad=True))
            sent_bad["odom"] += 1
            sent_bad["scan"] += 1
            out.write(json.dumps({"event": "bad", "cycle": k}) + "\n")
        w_odom.write(odom(st, sim_s))
        w_scan.write(scan(c["ranges"], sim_s))

    print("ready", flush=True)
    # A vehicle listens before it talks: nothing is sent until the bridge's command writer has
    # matched this reader (at most --match-timeout s), so the set's first Twist, published
    # once the clock starts on this odometry, is not lost to DDS discovery (volatile QoS).
    match_until = time.monotonic() + a.match_timeout
    while not r_cmd.get_matched_publications() and time.monotonic() < match_until:
        time.sleep(0.01)
    out.write(json.dumps({"event": "matched", "writers": len(r_cmd.get_matched_publications())}) + "\n")
    started = time.monotonic()
    last_cmd = None
    next_resend = 0.0
    silent = False  # --stop-after: the vehicle went quiet
    while True:
        now = time.monotonic()
        if now - started > a.duration:
            break
        if last_cmd is not None and now - last_cmd > a.idle:
            break
        if now >= next_resend and not silent:
            # the current cycle's data again (a late-joining reader gets it; the bridge keeps
            # the latest)
            w_odom.write(odom(final if k >= len(cycles) else cycles[k]["state"], float(k)))
            w_scan.write(scan(cycles[min(k, len(cycles) - 1)]["ranges"], float(k)))
            next_resend = now + a.resend_s
        got = False
        for m in r_cmd.take(N=64):
            if not isinstance(m, Twist):
                continue
            got = True
            out.write(json.dumps({"event": "cmd", "cycle": k, "wall": time.time(),
                                  "linear_x": m.linear.x, "angular_z": m.angular.z}) + "\n")
            out.flush()
            last_cmd = time.monotonic()
            if silent:
                continue
            k += 1
            send(k)
            next_resend = time.monotonic() + a.resend_s
            if a.stop_after > 0 and k >= a.stop_after:
                silent = True
                out.write(json.dumps({"event": "stopped", "cycle": k, "unix_s": time.time()}) + "\n")
                out.flush()
        if not got:
            time.sleep(0.002)
    out.write(json.dumps({"event": "end", "cycles_sent": k, "bad": sent_bad}) + "\n")
    out.close()
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("listen", "replay"):
        s = sub.add_parser(name)
        s.add_argument("--domain", type=int, default=0)
        s.add_argument("--out", required=True)
        s.add_argument("--duration", type=float, default=60.0, help="stop after this many seconds")
        s.add_argument("--idle", type=float, default=3.0,
                       help="stop this long after the last message (once one came)")
        s.add_argument("--scan-topic", default="/uuv/sonar/scan")
        s.add_argument("--odom-topic", default="/uuv/odom")
        s.add_argument("--cmd-topic", default="/uuv/cmd_vel")
        s.add_argument("--odom-in-topic", default="/uuv/vehicle/odom")
        s.add_argument("--scan-in-topic", default="/uuv/vehicle/sonar/scan")
    r = sub.choices["replay"]
    r.add_argument("--trace", required=True)
    r.add_argument("--north", type=float, default=0.0, help="offset of the odometry frame, m north")
    r.add_argument("--east", type=float, default=0.0, help="offset of the odometry frame, m east")
    r.add_argument("--bad-every", type=int, default=0, help="a malformed pair every N cycles")
    r.add_argument("--resend-s", type=float, default=0.1)
    r.add_argument("--match-timeout", type=float, default=20.0,
                   help="send nothing until the set's command writer matched, at most this long (s)")
    r.add_argument("--stop-after", type=int, default=0,
                   help="publish nothing more once cycle N was sent (the vehicle goes quiet)")
    a = p.parse_args()
    return listen(a) if a.cmd == "listen" else replay(a)


if __name__ == "__main__":
    sys.exit(main())
