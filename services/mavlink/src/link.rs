//! The UDP link to the autopilot: one socket, a reader thread that decodes every datagram
//! ([`crate::wire`]) into the latest [`Snapshot`] (heartbeat, attitude, position, the last
//! command acknowledgement, the counts), and the sends of the bridge (its own heartbeat,
//! arming, GUIDED mode, setpoints).
//!
//! Nothing here blocks without a deadline: the reader waits on the socket with a read timeout
//! (so it sees the stop flag) and never busy-polls; a send has a write timeout; the cycle
//! takes the snapshot under a mutex the reader holds only to copy one message in; waiting for
//! the vehicle at start-up waits on a condition variable with a timeout.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag,
    MavResult, MavState, MavType, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

use crate::frames::{Attitude, GeoOrigin, NedFix, Setpoint};
use crate::wire::{self, Counts, Encoder, Verdict};

/// ArduSub's custom mode number of GUIDED (ArduSub `mode.h`: `Mode::Number::GUIDED = 4`).
pub const ARDUSUB_GUIDED: u32 = 4;

/// The `type_mask` of every setpoint: position (bits 0-2), acceleration (bits 6-8) and yaw
/// rate (bit 11) ignored; velocity (vx, vy, vz) and yaw used. `0b1001_1100_0111` = 2503.
pub const VELOCITY_YAW_MASK: u16 = 0b1001_1100_0111;

/// How long the reader waits on the socket before looking at its stop flag.
const READ_TIMEOUT: Duration = Duration::from_millis(100);
/// A send that cannot go out this fast is dropped (UDP: the next one follows).
const WRITE_TIMEOUT: Duration = Duration::from_millis(20);

/// Failure of the link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The address does not parse.
    #[error(
        "MAVLink address {0:?}: expected udpin:HOST:PORT (listen) or udpout:HOST:PORT (send to)"
    )]
    Address(String),
    /// A socket call failed.
    #[error("MAVLink socket {addr}: {op}: {source}")]
    Socket {
        /// The address.
        addr: String,
        /// What was tried.
        op: &'static str,
        /// OS error.
        source: std::io::Error,
    },
    /// The vehicle did not do what start-up needs in time.
    #[error("MAVLink {addr}: {what} within {timeout_s} s")]
    Timeout {
        /// The address.
        addr: String,
        /// What did not happen.
        what: String,
        /// The time allowed.
        timeout_s: f64,
    },
}

/// Where the autopilot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkAddress {
    /// Listen on this address; the peer is whoever sends the first valid frame (SITL or
    /// MAVProxy `--out udp:HOST:PORT`, BlueOS endpoints of type client).
    UdpIn(SocketAddr),
    /// Send to this address from an ephemeral port (an autopilot or router that listens).
    UdpOut(SocketAddr),
}

impl LinkAddress {
    /// Parses `udpin:HOST:PORT` or `udpout:HOST:PORT` (pymavlink's and the `mavlink` crate's
    /// spelling).
    pub fn parse(s: &str) -> Result<Self, LinkError> {
        let bad = || LinkError::Address(s.to_string());
        let (kind, rest) = s.split_once(':').ok_or_else(bad)?;
        let addr = rest.to_socket_addrs().map_err(|_| bad())?.next().ok_or_else(bad)?;
        match kind {
            "udpin" => Ok(Self::UdpIn(addr)),
            "udpout" => Ok(Self::UdpOut(addr)),
            _ => Err(bad()),
        }
    }
}

/// What the link knows of the vehicle, copied out for the cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct Snapshot {
    /// When the last vehicle HEARTBEAT arrived.
    pub heartbeat_at: Option<Instant>,
    /// Heartbeats from the vehicle so far.
    pub heartbeats: u64,
    /// The last heartbeat's custom mode (ArduSub: 4 = GUIDED).
    pub custom_mode: u32,
    /// The last heartbeat's armed flag.
    pub armed: bool,
    /// The vehicle's system id (learnt from its first heartbeat).
    pub vehicle_system: Option<u8>,
    /// The latest attitude.
    pub attitude: Option<Attitude>,
    /// The latest `LOCAL_POSITION_NED`.
    pub local: Option<NedFix>,
    /// The latest `GLOBAL_POSITION_INT`, in metres from the first one.
    pub global: Option<NedFix>,
    /// Updates of the attitude and position so far (a new one between two reads means fresh
    /// telemetry).
    pub telemetry_updates: u64,
    /// The last `COMMAND_ACK`: command and result.
    pub ack: Option<(MavCmd, MavResult)>,
    /// Frames read, ignored and rejected so far.
    pub counts: Counts,
    /// Valid messages refused for their content (non-finite values).
    pub bad_values: u64,
}

impl Snapshot {
    /// Everything rejected: bad frames and bad values.
    pub fn rejected(&self) -> u64 {
        self.counts.rejected + self.bad_values
    }
}

#[derive(Debug, Default)]
struct Shared {
    snap: Snapshot,
    peer: Option<SocketAddr>,
    geo_origin: Option<GeoOrigin>,
}

/// The link: the socket, the reader thread and the encoder of what the bridge sends.
#[derive(Debug)]
pub struct Link {
    addr_text: String,
    socket: UdpSocket,
    shared: Arc<(Mutex<Shared>, Condvar)>,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
    encoder: Encoder,
    sent: u64,
    send_errors: u64,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic in the reader cannot leave a half-written snapshot (plain copies): go on.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Link {
    /// Opens the socket and starts the reader; frames are sent as system `system_id`,
    /// component `component_id`.
    pub fn open(addr: &str, system_id: u8, component_id: u8) -> Result<Self, LinkError> {
        let parsed = LinkAddress::parse(addr)?;
        let sock_err = |op: &'static str| {
            move |source| LinkError::Socket { addr: addr.to_string(), op, source }
        };
        let (socket, peer) = match parsed {
            LinkAddress::UdpIn(a) => (UdpSocket::bind(a).map_err(sock_err("bind"))?, None),
            LinkAddress::UdpOut(a) => {
                let any: SocketAddr = if a.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }
                    .parse()
                    .map_err(|_| LinkError::Address(addr.to_string()))?;
                (UdpSocket::bind(any).map_err(sock_err("bind"))?, Some(a))
            }
        };
        socket.set_read_timeout(Some(READ_TIMEOUT)).map_err(sock_err("set_read_timeout"))?;
        socket.set_write_timeout(Some(WRITE_TIMEOUT)).map_err(sock_err("set_write_timeout"))?;
        let shared = Arc::new((Mutex::new(Shared { peer, ..Default::default() }), Condvar::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let socket = socket.try_clone().map_err(sock_err("clone"))?;
            let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
            let learn_peer = peer.is_none();
            std::thread::Builder::new()
                .name("mavlink-reader".into())
                .spawn(move || read_loop(&socket, &shared, &stop, learn_peer))
                .map_err(sock_err("spawn the reader"))?
        };
        Ok(Self {
            addr_text: addr.to_string(),
            socket,
            shared,
            stop,
            reader: Some(reader),
            encoder: Encoder::new(system_id, component_id),
            sent: 0,
            send_errors: 0,
        })
    }

    /// The latest of everything read.
    pub fn snapshot(&self) -> Snapshot {
        lock(&self.shared.0).snap
    }

    /// The local address of the socket.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    /// Messages sent, and sends that failed (or had no peer yet).
    pub fn sent(&self) -> (u64, u64) {
        (self.sent, self.send_errors)
    }

    /// Sends one message to the peer; false when there is none yet or the send failed
    /// (counted; UDP: the next send follows).
    pub fn send(&mut self, msg: &MavMessage) -> bool {
        let Some(peer) = lock(&self.shared.0).peer else {
            self.send_errors += 1;
            return false;
        };
        let bytes = self.encoder.encode(msg);
        match self.socket.send_to(bytes, peer) {
            Ok(_) => {
                self.sent += 1;
                true
            }
            Err(e) => {
                self.send_errors += 1;
                tracing::debug!(error = %e, "MAVLink send failed");
                false
            }
        }
    }

    /// The bridge's own HEARTBEAT (a companion computer: `MAV_TYPE_ONBOARD_CONTROLLER`, no
    /// autopilot), which ArduSub's GCS failsafe watches (`FS_GCS_ENABLE`, from the system id
    /// `SYSID_MYGCS`).
    pub fn send_heartbeat(&mut self) -> bool {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
    }

    fn command(&mut self, command: MavCmd, p1: f32, p2: f32) -> bool {
        let target = self.snapshot().vehicle_system.unwrap_or(1);
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: target,
            target_component: 1,
            command,
            confirmation: 0,
            param1: p1,
            param2: p2,
            ..Default::default()
        }))
    }

    /// `MAV_CMD_COMPONENT_ARM_DISARM` with param1 = 1 (arm).
    pub fn send_arm(&mut self) -> bool {
        self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
    }

    /// `MAV_CMD_SET_MESSAGE_INTERVAL`: message `id` every `1 / hz` s (ArduPilot streams only
    /// what a peer asks for, or its `SRn_` rates).
    pub fn send_message_interval(&mut self, id: u32, hz: f64) -> bool {
        self.command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, id as f32, (1e6 / hz) as f32)
    }

    /// `MAV_CMD_DO_SET_MODE` with `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED` and ArduSub's GUIDED.
    pub fn send_guided_mode(&mut self) -> bool {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
            ARDUSUB_GUIDED as f32,
        )
    }

    /// One `SET_POSITION_TARGET_LOCAL_NED`: `MAV_FRAME_LOCAL_NED`, [`VELOCITY_YAW_MASK`],
    /// velocity (vn, ve, 0) and the yaw target; `time_boot_ms` is the bridge's own clock.
    pub fn send_setpoint(&mut self, sp: &Setpoint, time_boot_ms: u32) -> bool {
        let target = self.snapshot().vehicle_system.unwrap_or(1);
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms,
            target_system: target,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: PositionTargetTypemask::from_bits_retain(VELOCITY_YAW_MASK),
            vx: sp.vn_mps,
            vy: sp.ve_mps,
            vz: 0.0,
            yaw: sp.yaw_rad,
            ..Default::default()
        }))
    }

    /// Waits (on the reader's condition variable, never longer than `until`) for `done` to
    /// hold of a snapshot; calls `retry` at once and then every second meanwhile (the sends
    /// that make it happen: our heartbeat, a command). Start-up only, before `Ready`.
    pub fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        mut retry: impl FnMut(&mut Self),
        done: impl Fn(&Snapshot) -> bool,
    ) -> Result<Snapshot, LinkError> {
        let until = Instant::now() + timeout;
        let mut next_retry = Instant::now();
        loop {
            let now = Instant::now();
            if now >= next_retry {
                retry(self);
                next_retry = now + Duration::from_secs(1);
            }
            let (m, cv) = &*self.shared;
            let g = lock(m);
            if done(&g.snap) {
                return Ok(g.snap);
            }
            let now = Instant::now();
            if now >= until {
                return Err(LinkError::Timeout {
                    addr: self.addr_text.clone(),
                    what: what.to_string(),
                    timeout_s: timeout.as_secs_f64(),
                });
            }
            let wait = next_retry.min(until).saturating_duration_since(now);
            let _ = cv.wait_timeout(g, wait);
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }
}

/// The reader thread: every datagram decoded into the shared snapshot.
fn read_loop(
    socket: &UdpSocket,
    shared: &(Mutex<Shared>, Condvar),
    stop: &AtomicBool,
    learn_peer: bool,
) {
    let mut buf = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                        | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                continue;
            }
            Err(e) => {
                tracing::warn!(error = %e, "MAVLink socket read failed");
                std::thread::sleep(READ_TIMEOUT);
                continue;
            }
        };
        let (m, cv) = shared;
        let mut g = lock(m);
        let mut any_valid = false;
        wire::decode_datagram(&buf[..n], |v| {
            g.snap.counts.add(&v);
            if let Verdict::Message(h, msg) = v {
                any_valid = true;
                apply(&mut g, h.system_id, h.component_id, msg);
            }
        });
        if learn_peer && any_valid && g.peer != Some(from) {
            tracing::info!(%from, "MAVLink peer");
            g.peer = Some(from);
        }
        drop(g);
        cv.notify_all();
    }
}

fn finite(xs: &[f32]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

/// One valid message into the snapshot. Only the vehicle's messages count: its heartbeat is
/// the first one from an autopilot (not a GCS or another companion); later frames of other
/// systems are ignored.
fn apply(g: &mut Shared, system_id: u32, component_id: u8, msg: &MavMessage) {
    let sys = u8::try_from(system_id).unwrap_or(0);
    let s = &mut g.snap;
    if let MavMessage::HEARTBEAT(hb) = msg {
        let autopilot = hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && hb.mavtype != MavType::MAV_TYPE_GCS;
        if !autopilot || s.vehicle_system.is_some_and(|v| v != sys) {
            return;
        }
        s.vehicle_system = Some(sys);
        s.heartbeat_at = Some(Instant::now());
        s.heartbeats += 1;
        s.custom_mode = hb.custom_mode;
        s.armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        return;
    }
    if s.vehicle_system != Some(sys) {
        return;
    }
    let _ = component_id;
    match msg {
        MavMessage::ATTITUDE(a) => {
            if !finite(&[a.yaw, a.yawspeed]) {
                s.bad_values += 1;
                return;
            }
            s.attitude =
                Some(Attitude { yaw_rad: f64::from(a.yaw), yaw_rate_radps: f64::from(a.yawspeed) });
            s.telemetry_updates += 1;
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            if !finite(&[p.x, p.y, p.vx, p.vy]) {
                s.bad_values += 1;
                return;
            }
            s.local = Some(NedFix {
                north_m: f64::from(p.x),
                east_m: f64::from(p.y),
                vn_mps: f64::from(p.vx),
                ve_mps: f64::from(p.vy),
            });
            s.telemetry_updates += 1;
        }
        MavMessage::GLOBAL_POSITION_INT(p) => {
            let valid_lat = (-900_000_000..=900_000_000).contains(&p.lat);
            let valid_lon = (-1_800_000_000..=1_800_000_000).contains(&p.lon);
            if !(valid_lat && valid_lon) || (p.lat == 0 && p.lon == 0) {
                // 0, 0: no fix yet (ArduPilot sends zeros before the EKF has an origin)
                s.bad_values += u64::from(!(valid_lat && valid_lon));
                return;
            }
            let origin = *g.geo_origin.get_or_insert_with(|| GeoOrigin::new(p.lat, p.lon));
            g.snap.global = Some(origin.to_ned(p.lat, p.lon, p.vx, p.vy));
            g.snap.telemetry_updates += 1;
        }
        MavMessage::COMMAND_ACK(a) => s.ack = Some((a.command, a.result)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_or_are_named() {
        assert_eq!(
            LinkAddress::parse("udpin:127.0.0.1:14550").expect("udpin"),
            LinkAddress::UdpIn("127.0.0.1:14550".parse().expect("addr"))
        );
        assert!(matches!(
            LinkAddress::parse("udpout:127.0.0.1:14551").expect("udpout"),
            LinkAddress::UdpOut(_)
        ));
        for bad in ["tcp:127.0.0.1:5760", "udpin:nohost", "udpin", ""] {
            let e = LinkAddress::parse(bad).expect_err(bad);
            assert!(e.to_string().contains("udpin:HOST:PORT"), "{e}");
        }
    }

    #[test]
    fn the_mask_uses_velocity_and_yaw_only() {
        let m = PositionTargetTypemask::from_bits_retain(VELOCITY_YAW_MASK);
        use PositionTargetTypemask as T;
        for ignored in [
            T::POSITION_TARGET_TYPEMASK_X_IGNORE,
            T::POSITION_TARGET_TYPEMASK_Y_IGNORE,
            T::POSITION_TARGET_TYPEMASK_Z_IGNORE,
            T::POSITION_TARGET_TYPEMASK_AX_IGNORE,
            T::POSITION_TARGET_TYPEMASK_AY_IGNORE,
            T::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
            T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        ] {
            assert!(m.contains(ignored), "{ignored:?}");
        }
        for used in [
            T::POSITION_TARGET_TYPEMASK_VX_IGNORE,
            T::POSITION_TARGET_TYPEMASK_VY_IGNORE,
            T::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
            T::POSITION_TARGET_TYPEMASK_YAW_IGNORE,
            T::POSITION_TARGET_TYPEMASK_FORCE_SET,
        ] {
            assert!(!m.contains(used), "{used:?}");
        }
        assert_eq!(VELOCITY_YAW_MASK, 2503);
    }

    /// Two links on loopback: what one sends, the other's reader turns into its snapshot;
    /// bad datagrams are counted.
    #[test]
    fn a_loopback_pair_exchanges_heartbeat_and_telemetry() {
        let mut bridge = Link::open("udpin:127.0.0.1:0", 255, 191).expect("bridge");
        let port = bridge.local_addr().expect("addr").port();
        let mut vehicle = Link::open(&format!("udpout:127.0.0.1:{port}"), 1, 1).expect("vehicle");
        // the vehicle side speaks first (the bridge learns its peer from it)
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: ARDUSUB_GUIDED,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let att = MavMessage::ATTITUDE(mavlink::dialects::common::ATTITUDE_DATA {
            yaw: 0.5,
            yawspeed: -0.1,
            ..Default::default()
        });
        let snap = bridge
            .wait_for(
                "a vehicle heartbeat and attitude",
                Duration::from_secs(5),
                |_| {
                    vehicle.send(&hb);
                    vehicle.send(&att);
                },
                |s| s.attitude.is_some() && s.heartbeats > 0,
            )
            .expect("heartbeat");
        assert_eq!(snap.vehicle_system, Some(1));
        assert_eq!(snap.custom_mode, ARDUSUB_GUIDED);
        assert!(snap.armed);
        assert_eq!(snap.attitude.map(|a| a.yaw_rad), Some(0.5));
        // and back: the bridge now knows its peer
        assert!(bridge.send_heartbeat());
        // garbage is counted, not fatal
        let raw = UdpSocket::bind("127.0.0.1:0").expect("raw");
        raw.send_to(b"\xfd\x09garbage", ("127.0.0.1", port)).expect("send");
        let s = bridge
            .wait_for("a rejection", Duration::from_secs(5), |_| {}, |s| s.counts.rejected > 0)
            .expect("rejected");
        assert!(s.counts.rejected >= 1);
        // a timeout names what did not happen
        let e = bridge
            .wait_for("nothing", Duration::from_millis(50), |_| {}, |_| false)
            .expect_err("timeout");
        assert!(e.to_string().contains("nothing within"), "{e}");
    }
}
