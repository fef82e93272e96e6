//! The runtime's vehicle as a MAVLink vehicle, for a ground station: what `uuv-supervisor
//! replay RUN.mcap --mavlink udpout:HOST:14550` sends, so QGroundControl, Mission Planner or a
//! MAVProxy console shows a recorded run on its map.
//!
//! It is the bridge's other direction. The bridge ([`crate::link`]) talks to an autopilot as a
//! companion computer: it reads the autopilot's telemetry and sends setpoints. This stream
//! talks to a ground station as the vehicle: a `HEARTBEAT` (`MAV_TYPE_SUBMARINE`,
//! `MAV_AUTOPILOT_GENERIC`, armed, active) once per decision cycle, and for every state
//! `ATTITUDE`, `LOCAL_POSITION_NED` and `GLOBAL_POSITION_INT`, made by
//! [`crate::frames::telemetry_of`] and [`GeoOrigin::to_global`], the inverses of the
//! conversions the bridge reads an autopilot with (tested by reading the stream back with the
//! bridge's own link). The map's origin is the local origin; `GLOBAL_POSITION_INT` places it
//! at the latitude and longitude given. Depth and altitude are 0 (the model is planar).
//! `time_boot_ms` is the state's simulated time. It never sends a command: a recording is
//! never steered into a vehicle.

use mavlink::dialects::common::{
    ATTITUDE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot,
    MavMessage, MavModeFlag, MavState, MavType,
};
use shared_types::VehicleState;

use crate::frames::{GeoOrigin, telemetry_of};
use crate::link::{Link, LinkError};

/// The MAVLink system id of the stream, unless told otherwise (ArduSub's default `SYSID_THISMAV`).
pub const DEFAULT_SYSTEM_ID: u8 = 1;

/// A vehicle's telemetry stream to a ground station.
#[derive(Debug)]
pub struct VehicleStream {
    link: Link,
    origin: GeoOrigin,
    /// The cycle of the last heartbeat sent.
    heartbeat_cycle: Option<u64>,
    states: u64,
    skipped: u64,
}

impl VehicleStream {
    /// Opens the link (`udpout:HOST:PORT` to a ground station that listens, QGroundControl's
    /// default being 14550; or `udpin:` to wait for one) as system `system_id`, component 1
    /// (the autopilot's), with the map's origin at `origin`.
    pub fn open(addr: &str, system_id: u8, origin: GeoOrigin) -> Result<Self, LinkError> {
        Ok(Self {
            link: Link::open(addr, system_id, 1)?,
            origin,
            heartbeat_cycle: None,
            states: 0,
            skipped: 0,
        })
    }

    /// Sends one state (and the cycle's heartbeat, on the first state of a cycle); a state
    /// with a non-finite value is skipped and counted. False when nothing went out (no peer
    /// yet, a failed send, a skipped state).
    pub fn send_state(&mut self, s: &VehicleState) -> bool {
        let values = [s.sim_time_s, s.x_m, s.y_m, s.psi_rad, s.u_mps, s.v_mps, s.r_radps];
        if !values.iter().all(|x| x.is_finite()) || s.sim_time_s < 0.0 {
            self.skipped += 1;
            return false;
        }
        if self.heartbeat_cycle != Some(s.cycle) {
            self.heartbeat_cycle = Some(s.cycle);
            self.link.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_SUBMARINE,
                autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
                base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        let time_boot_ms = (s.sim_time_s * 1000.0).round().min(f64::from(u32::MAX)) as u32;
        let (att, fix) = telemetry_of(s.x_m, s.y_m, s.psi_rad, s.u_mps, s.v_mps, s.r_radps);
        let (lat, lon) = self.origin.to_global(fix.north_m, fix.east_m);
        let cms =
            |mps: f64| (mps * 100.0).round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        let heading_cdeg =
            (att.yaw_rad.to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000;
        let sent = [
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                yaw: att.yaw_rad as f32,
                yawspeed: att.yaw_rate_radps as f32,
                ..Default::default()
            }),
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: fix.north_m as f32,
                y: fix.east_m as f32,
                z: 0.0,
                vx: fix.vn_mps as f32,
                vy: fix.ve_mps as f32,
                vz: 0.0,
            }),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms,
                lat,
                lon,
                alt: 0,
                relative_alt: 0,
                vx: cms(fix.vn_mps),
                vy: cms(fix.ve_mps),
                vz: 0,
                hdg: heading_cdeg,
            }),
        ]
        .iter()
        .filter(|m| self.link.send(m))
        .count();
        self.states += u64::from(sent == 3);
        sent == 3
    }

    /// States sent whole, states skipped for a non-finite value, and the link's (messages
    /// sent, sends failed).
    pub fn counts(&self) -> (u64, u64, (u64, u64)) {
        (self.states, self.skipped, self.link.sent())
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    /// The stream read back by the bridge's own link (its reader's conversions) gives the
    /// state that was sent.
    #[test]
    fn the_bridge_reads_a_streamed_state_back() {
        let mut bridge = Link::open("udpin:127.0.0.1:0", 255, 190).expect("bridge");
        let port = bridge.local_addr().expect("addr").port();
        let origin = GeoOrigin::from_degrees(47.5, -122.25).expect("origin");
        let mut stream =
            VehicleStream::open(&format!("udpout:127.0.0.1:{port}"), 7, origin).expect("stream");
        let psi = 200f64.to_radians();
        let s = VehicleState {
            cycle: 3,
            tick: 0,
            sim_time_s: 3.0,
            x_m: 0.0,
            y_m: 0.0,
            psi_rad: psi,
            u_mps: 2.0,
            v_mps: -0.25,
            r_radps: 0.03,
            ..Default::default()
        };
        let moved = VehicleState { tick: 5, sim_time_s: 3.5, x_m: 150.0, y_m: -80.0, ..s };
        let snap = bridge
            .wait_for(
                "the streamed state",
                Duration::from_secs(5),
                |_| {
                    stream.send_state(&s);
                    stream.send_state(&moved);
                },
                |x| x.global.is_some_and(|g| g.north_m != 0.0) && x.local.is_some(),
            )
            .expect("telemetry");
        assert_eq!(snap.vehicle_system, Some(7));
        assert!(snap.armed);
        let a = snap.attitude.expect("attitude");
        assert!((a.yaw_rad - crate::frames::wrap_pi(psi)).abs() < 1e-6, "{a:?}");
        assert!((a.yaw_rate_radps - 0.03).abs() < 1e-6);
        let l = snap.local.expect("local");
        assert_eq!((l.north_m, l.east_m), (150.0, -80.0));
        let (_, want) = telemetry_of(150.0, -80.0, psi, 2.0, -0.25, 0.03);
        assert!((l.vn_mps - want.vn_mps).abs() < 1e-6 && (l.ve_mps - want.ve_mps).abs() < 1e-6);
        // the global fix, in metres from the first one (the map's origin), to 1e-7 degrees
        let g = snap.global.expect("global");
        assert!((g.north_m - 150.0).abs() < 0.02 && (g.east_m + 80.0).abs() < 0.02, "{g:?}");
        assert!((g.vn_mps - want.vn_mps).abs() <= 0.005, "{g:?}");
        // a state with a NaN is not sent
        assert!(!stream.send_state(&VehicleState { x_m: f64::NAN, ..moved }));
        let (states, skipped, _) = stream.counts();
        assert!(states >= 2 && skipped == 1, "{:?}", stream.counts());
    }
}
