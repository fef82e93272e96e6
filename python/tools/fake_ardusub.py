#!/usr/bin/env python3
"""A fake ArduSub on loopback UDP, written with pymavlink: the peer of the MAVLink bridge's
tests (tests/tests/mavlink.rs) and a way to try `uuv-supervisor run --mavlink` without a
simulator.

What it does, as ArduSub does it (docs/integration.md, "MAVLink bridge"):
- sends HEARTBEAT once per wall second as MAV_TYPE_SUBMARINE / MAV_AUTOPILOT_ARDUPILOTMEGA,
  base_mode with CUSTOM_MODE_ENABLED (and SAFETY_ARMED once armed), custom_mode the ArduSub
  mode number (MANUAL 19 at start, GUIDED 4);
- accepts MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE and MAV_CMD_SET_MESSAGE_INTERVAL
  (logged; its telemetry keeps --rate-hz) in COMMAND_LONG (answered with COMMAND_ACK) and the
  SET_MODE message;
- in GUIDED only, accepts SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with position
  and acceleration ignored: the velocity (vx, vy) gives the target speed, the yaw (unless
  ignored; else the velocity's direction) the target heading; a velocity target older than
  3 s is dropped (ArduSub's GUIDED_POSVEL_TIMEOUT_MS) and the vehicle stops;
- follows the targets with simple first-order kinematics in simulated time (wall time x
  --time-scale): yaw rate r' = k_r (clamp(k_psi e, +-r_max) - r), surge u' = k_u (u_t - u),
  motion along the heading (the project's controller's closed loop, docs/vehicle-model.md
  section 6: k_psi 0.5 1/s, k_r 2 1/s, turn-rate limit 0.22 rad/s, k_u 0.5 1/s);
- sends ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT (the EKF origin at --lat/--lon,
  the local position converted with the flat-earth approximation) at --rate-hz (wall);
- with --stop-heartbeat-after S, stops its heartbeat S wall seconds after the first setpoint
  (telemetry and command handling go on), to test the bridge's fail-safe;
- with --bad-input-every S, sends every S wall seconds three things the bridge must reject
  and count: a truncated frame, a HEARTBEAT with a broken CRC, an ATTITUDE with a NaN yaw
  (each logged as one "bad input" event);
- with --leave-guided-after S, switches itself to MANUAL S wall seconds after the first
  setpoint (a pilot taking over).

Every setpoint received and every event goes to --log as one JSON object per line (the
test's proof that the commands really crossed MAVLink).
"""

import argparse
import json
import math
import os
import signal
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

MANUAL, GUIDED = 19, 4
EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial, as the bridge's conversion
POSVEL_TIMEOUT_S = 3.0


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--connect", required=True, help="pymavlink address, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--north", type=float, default=0.0, help="start, metres north of the EKF origin")
    p.add_argument("--east", type=float, default=0.0, help="start, metres east of the EKF origin")
    p.add_argument("--lat", type=float, default=47.0, help="latitude of the EKF origin, degrees")
    p.add_argument("--lon", type=float, default=8.0, help="longitude of the EKF origin, degrees")
    p.add_argument("--heading-deg", type=float, default=0.0, help="start heading")
    p.add_argument("--rate-hz", type=float, default=0.0,
                   help="telemetry rate, wall Hz (default: 10 per simulated second, 5..250)")
    p.add_argument("--stop-heartbeat-after", type=float, default=None,
                   help="stop the heartbeat this many wall seconds after the first setpoint")
    p.add_argument("--leave-guided-after", type=float, default=None,
                   help="switch to MANUAL this many wall seconds after the first setpoint")
    p.add_argument("--bad-input-every", type=float, default=None,
                   help="send three malformed messages every this many wall seconds")
    p.add_argument("--duration", type=float, default=300.0, help="exit after this many wall seconds")
    p.add_argument("--log", default=None, help="JSON-lines log of setpoints and events")
    p.add_argument("--system", type=int, default=1)
    a = p.parse_args()
    if not (a.time_scale > 0 and math.isfinite(a.time_scale)):
        sys.exit("fake_ardusub: --time-scale must be a positive number")
    rate = a.rate_hz if a.rate_hz > 0 else min(max(10.0 * a.time_scale, 5.0), 250.0)

    log = open(a.log, "a", buffering=1) if a.log else None

    def event(**kv):
        kv.setdefault("unix_s", time.time())
        if log:
            log.write(json.dumps(kv) + "\n")

    m = mavutil.mavlink_connection(a.connect, source_system=a.system, source_component=1,
                                   dialect="common")
    stop = {"now": False}

    def on_signal(_sig, _frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    # vehicle state (simulated time)
    x, y, psi, u, r = a.north, a.east, math.radians(a.heading_deg), 0.0, 0.0
    mode, armed = MANUAL, False
    target_yaw, target_speed, target_at = None, 0.0, None
    k_psi, k_r, r_max, k_u = 0.5, 2.0, 0.22, 0.5
    t0 = time.monotonic()
    last = t0
    next_hb = t0
    next_tel = t0
    first_setpoint_at = None
    heartbeat_on = True
    last_hb_unix = None
    setpoints = 0
    next_bad = t0 + (a.bad_input_every or 0.0)
    bad_sent = 0
    event(event="start", connect=a.connect, time_scale=a.time_scale, rate_hz=rate)

    def ack(cmd, ok):
        m.mav.command_ack_send(cmd, mavutil.mavlink.MAV_RESULT_ACCEPTED if ok
                               else mavutil.mavlink.MAV_RESULT_DENIED)

    while not stop["now"]:
        now = time.monotonic()
        if now - t0 > a.duration:
            event(event="duration over")
            break
        # commands
        while True:
            msg = m.recv_match(blocking=False)
            if msg is None:
                break
            t = msg.get_type()
            if t == "COMMAND_LONG":
                if msg.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    armed = msg.param1 == 1.0
                    event(event="armed" if armed else "disarmed")
                    ack(msg.command, True)
                elif msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    # accepted and logged; the telemetry keeps --rate-hz
                    event(event="message interval", id=int(msg.param1), interval_us=msg.param2)
                    ack(msg.command, True)
                elif msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
                    mode = int(msg.param2)
                    event(event="mode", custom_mode=mode)
                    ack(msg.command, True)
                else:
                    ack(msg.command, False)
            elif t == "SET_MODE":
                mode = int(msg.custom_mode)
                event(event="mode", custom_mode=mode)
            elif t == "SET_POSITION_TARGET_LOCAL_NED":
                mask = msg.type_mask
                pos_ignored = mask & 0b111 == 0b111
                vel_used = mask & 0b111000 == 0
                yaw_used = mask & (1 << 10) == 0
                ok = (mode == GUIDED and msg.coordinate_frame == mavutil.mavlink.MAV_FRAME_LOCAL_NED
                      and pos_ignored and vel_used)
                event(event="setpoint", accepted=ok, vx=msg.vx, vy=msg.vy, vz=msg.vz, yaw=msg.yaw,
                      type_mask=mask, frame=msg.coordinate_frame, mode=mode, armed=armed,
                      heartbeat=heartbeat_on, north=x, east=y)
                if ok:
                    setpoints += 1
                    target_speed = math.hypot(msg.vx, msg.vy)
                    target_yaw = msg.yaw if yaw_used else (
                        math.atan2(msg.vy, msg.vx) if target_speed > 0 else psi)
                    target_at = now
                    if first_setpoint_at is None:
                        first_setpoint_at = now
            elif t == "HEARTBEAT":
                pass
        # kinematics over the wall time since the last step, in simulated time
        dt = (now - last) * a.time_scale
        last = now
        if target_at is not None and now - target_at > POSVEL_TIMEOUT_S:
            event(event="velocity target timed out: stopping")
            target_speed, target_at = 0.0, None
        active = armed and mode == GUIDED
        u_t = target_speed if (active and target_at is not None) else 0.0
        yaw_t = target_yaw if (active and target_yaw is not None) else psi
        # small substeps keep the first-order lags stable at any scale
        n = max(1, int(math.ceil(dt / 0.02)))
        h = dt / n
        for _ in range(n):
            e = wrap(yaw_t - psi)
            r_ref = max(-r_max, min(r_max, k_psi * e))
            r += k_r * (r_ref - r) * h
            psi = wrap(psi + r * h)
            u += k_u * (u_t - u) * h
            x += u * math.cos(psi) * h
            y += u * math.sin(psi) * h
        if (a.leave_guided_after is not None and mode == GUIDED and first_setpoint_at is not None
                and now - first_setpoint_at >= a.leave_guided_after):
            mode = MANUAL
            a.leave_guided_after = None
            event(event="left guided", custom_mode=mode)
        # heartbeat, 1 Hz wall
        if (heartbeat_on and a.stop_heartbeat_after is not None and first_setpoint_at is not None
                and now - first_setpoint_at >= a.stop_heartbeat_after):
            heartbeat_on = False
            event(event="heartbeat stopped", last_heartbeat_unix_s=last_hb_unix)
        if heartbeat_on and now >= next_hb:
            base = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if armed:
                base |= mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_SUBMARINE,
                                 mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode,
                                 mavutil.mavlink.MAV_STATE_ACTIVE)
            last_hb_unix = time.time()
            next_hb = now + 1.0
        if now >= next_tel:
            boot_ms = int((now - t0) * 1000) & 0xFFFFFFFF
            m.mav.attitude_send(boot_ms, 0.0, 0.0, psi, 0.0, 0.0, r)
            vn, ve = u * math.cos(psi), u * math.sin(psi)
            m.mav.local_position_ned_send(boot_ms, x, y, 5.0, vn, ve, 0.0)
            lat = a.lat + math.degrees(x / EARTH_RADIUS_M)
            lon = a.lon + math.degrees(y / (EARTH_RADIUS_M * math.cos(math.radians(a.lat))))
            m.mav.global_position_int_send(boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                           -5000, -5000, int(round(vn * 100)), int(round(ve * 100)),
                                           0, int(math.degrees(psi) % 360 * 100))
            next_tel = now + 1.0 / rate
        if a.bad_input_every and now >= next_bad and first_setpoint_at is not None:
            # a truncated MAVLink 2 frame, a heartbeat whose CRC is broken, a NaN yaw
            m.write(b"\xfd\x09trunc")
            frame = bytearray(m.mav.heartbeat_encode(
                mavutil.mavlink.MAV_TYPE_SUBMARINE, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
                mavutil.mavlink.MAV_STATE_ACTIVE).pack(m.mav))
            frame[-1] ^= 0xFF
            m.write(bytes(frame))
            m.mav.attitude_send(0, 0.0, 0.0, float("nan"), 0.0, 0.0, 0.0)
            bad_sent += 3
            event(event="bad input", count=3)
            next_bad = now + a.bad_input_every
        sleep = min(next_tel, next_hb if heartbeat_on else next_tel) - time.monotonic()
        if sleep > 0:
            time.sleep(min(sleep, 0.05))
    event(event="exit", setpoints=setpoints, bad_input=bad_sent, north=x, east=y, heading=psi)
    if log:
        log.close()


if __name__ == "__main__":
    main()
