//! The MAVLink bridge: an autopilot (ArduSub in GUIDED mode) as the runtime's vehicle.
//!
//! When `[mavlink]` is enabled in the supervisor's configuration, `uuv-mavlink` takes the
//! place of `uuv-dynamics` (the same slot of the child table, role `dynamics`: the source of
//! every [`shared_types::VehicleState`]). It reads `HEARTBEAT`, `ATTITUDE` and
//! `LOCAL_POSITION_NED` (or `GLOBAL_POSITION_INT`) from the autopilot as the vehicle state,
//! and sends each [`shared_types::Guidance`] (the CNN's heading change and speed, or control's
//! fail-safe) as a `SET_POSITION_TARGET_LOCAL_NED` velocity-and-yaw setpoint; the sonar keeps
//! simulating the scenario's returns from the reported pose. A stopped heartbeat is a
//! fault: [`watch::LinkWatch`]. Frames and units: [`frames`]; the wire: [`wire`]; the socket
//! and the reader thread: [`link`]. The other direction, the runtime's vehicle as a MAVLink
//! vehicle for a ground station (a recording replayed onto QGroundControl's map):
//! [`telemetry`]. Operation, ArduSub setup and the fail-safe: `docs/integration.md`, section
//! "MAVLink bridge".

pub mod frames;
pub mod link;
pub mod telemetry;
pub mod watch;
pub mod wire;
