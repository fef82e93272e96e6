//! The messages that cross process boundaries in the UUV runtime, and the constants every
//! process must agree on.
//!
//! Every message is a `#[repr(C)]` struct of plain fields with a fixed size and no pointer
//! into any process's heap, so iceoryx2 can hand it from publisher to subscriber in shared
//! memory without serialisation. Flags are `u8` (0 or 1) rather than `bool`, because a
//! `bool` holding any other bit pattern is undefined behaviour and shared memory can be
//! written by a faulty peer; readers go through the `is_*` accessors, which treat any
//! non-zero byte as set.
//!
//! Frames and units follow `DESIGN.md`: SI units, x north, y east, heading `psi` from north
//! towards east, `r = d(psi)/dt`. Vehicle state and geometry are `f64`; sonar ranges `f32`.
#![warn(missing_docs)]

use iceoryx2::prelude::ZeroCopySend;

pub mod alloc_count;
pub mod ipc;
pub mod node;
pub mod py_layouts;
pub mod realtime;
pub mod safe_fs;
pub mod tracks;

pub use tracks::{MAX_TRACKS, ObstacleTracks, TrackEstimate, TrackStatus};

/// Number of sonar beams in one forward-looking-sonar scan.
pub const BEAM_COUNT: usize = 80;
/// Angular spacing between neighbouring beams, degrees.
pub const BEAM_SPACING_DEG: f64 = 1.5;
/// Total swath covered by the beams, degrees.
pub const SWATH_DEG: f64 = 120.0;
/// Maximum detection range; a beam with no return reads exactly this value, metres.
pub const MAX_RANGE_M: f32 = 120.0;
/// Sonar scan and decision rate, hertz.
pub const DECISION_RATE_HZ: f64 = 1.0;
/// Decision period, seconds.
pub const DECISION_PERIOD_S: f64 = 1.0 / DECISION_RATE_HZ;
/// Number of past scans (and past outputs) the policy sees.
pub const HISTORY_T: usize = 10;
/// Rate of the heading/speed controller, hertz.
pub const CONTROL_RATE_HZ: f64 = 10.0;
/// Controller ticks per decision period.
pub const CONTROL_TICKS_PER_DECISION: u32 = 10;

/// Relative bearing of beam `i` (0 = port-most) from the heading, radians.
///
/// Beam `i` points at `-59.25 deg + 1.5 deg * i`; the swath is symmetric about the bow.
pub fn beam_bearing_rad(i: usize) -> f64 {
    let first = -(SWATH_DEG / 2.0) + BEAM_SPACING_DEG / 2.0;
    (first + BEAM_SPACING_DEG * i as f64).to_radians()
}

/// A planar pose in the North-East frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::Pose")]
#[repr(C)]
pub struct Pose {
    /// North position, metres.
    pub x_m: f64,
    /// East position, metres.
    pub y_m: f64,
    /// Heading from north towards east, radians.
    pub psi_rad: f64,
}

/// The vehicle's full 3-DOF state, published by the dynamics process.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::VehicleState")]
#[repr(C)]
pub struct VehicleState {
    /// Decision cycle this state belongs to.
    pub cycle: u64,
    /// Controller tick within the cycle (0..CONTROL_TICKS_PER_DECISION).
    pub tick: u32,
    /// Padding, always zero.
    pub _pad: u32,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// North position, metres.
    pub x_m: f64,
    /// East position, metres.
    pub y_m: f64,
    /// Heading, radians.
    pub psi_rad: f64,
    /// Surge velocity, m/s.
    pub u_mps: f64,
    /// Sway velocity, m/s.
    pub v_mps: f64,
    /// Yaw rate, rad/s.
    pub r_radps: f64,
}

impl VehicleState {
    /// The pose part of the state.
    pub fn pose(&self) -> Pose {
        Pose { x_m: self.x_m, y_m: self.y_m, psi_rad: self.psi_rad }
    }
}

/// One forward-looking-sonar scan, published by the sonar process.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("uuv::SonarFrame")]
#[repr(C)]
pub struct SonarFrame {
    /// Decision cycle of the scan.
    pub cycle: u64,
    /// Simulated time of the scan, seconds.
    pub sim_time_s: f64,
    /// Pose the scan was taken from.
    pub pose: Pose,
    /// Range per beam, port-most first, metres; `MAX_RANGE_M` means no return.
    pub ranges_m: [f32; BEAM_COUNT],
}

/// Why a whole sonar frame cannot be used ([`SonarFrame::defect`]); a single bad range is
/// not a defect of the frame: receivers sanitise or reject it beam by beam.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FrameDefect {
    /// Time or pose is not finite.
    NonFinitePose,
    /// Every beam reads exactly 0: the head inside an obstacle on all 80 beams, which a real
    /// scan never shows (a collision ends the mission before the scan).
    AllZero,
}

impl SonarFrame {
    /// What makes the whole frame unusable, if anything.
    pub fn defect(&self) -> Option<FrameDefect> {
        let p = &self.pose;
        if !(self.sim_time_s.is_finite()
            && p.x_m.is_finite()
            && p.y_m.is_finite()
            && p.psi_rad.is_finite())
        {
            Some(FrameDefect::NonFinitePose)
        } else if self.ranges_m.iter().all(|&r| r == 0.0) {
            Some(FrameDefect::AllZero)
        } else {
            None
        }
    }
}

impl Default for SonarFrame {
    fn default() -> Self {
        Self {
            cycle: 0,
            sim_time_s: 0.0,
            pose: Pose::default(),
            ranges_m: [MAX_RANGE_M; BEAM_COUNT],
        }
    }
}

/// Which policy produced a guidance command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
#[non_exhaustive]
pub enum PolicyKind {
    /// The trained CNN.
    Cnn = 1,
    /// A classical (hand-written) policy.
    Classical = 2,
    /// The privileged expert planner of the lab.
    Expert = 3,
    /// The controller's own fail-safe, applied when no guidance arrived in time.
    FailSafe = 4,
    /// The double deep Q-network baseline (issue 13; `uuv_inference::policy::DqnPolicy`).
    Drl = 5,
}

impl PolicyKind {
    /// Decodes the wire value; `None` for an unknown code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Cnn),
            2 => Some(Self::Classical),
            3 => Some(Self::Expert),
            4 => Some(Self::FailSafe),
            5 => Some(Self::Drl),
            _ => None,
        }
    }
}

/// A decision of the policy: change heading by `yaw_delta_rad` and hold `speed_mps`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::Guidance")]
#[repr(C)]
pub struct Guidance {
    /// Decision cycle the command answers.
    pub cycle: u64,
    /// Simulated time of the decision, seconds.
    pub sim_time_s: f64,
    /// Commanded heading change relative to the heading at decision time, radians.
    pub yaw_delta_rad: f64,
    /// Commanded surge speed, m/s.
    pub speed_mps: f64,
    /// Time the policy spent deciding, nanoseconds (wall clock).
    pub compute_ns: u64,
    /// `PolicyKind` as its `u32` code.
    pub policy: u32,
    /// 1 when this command is a fail-safe substitute, not a policy decision.
    pub fail_safe: u8,
    /// Padding, always zero.
    pub _pad: [u8; 3],
}

impl Guidance {
    /// Whether this command is a fail-safe substitute.
    pub fn is_fail_safe(&self) -> bool {
        self.fail_safe != 0
    }
    /// The producing policy, if the code is known.
    pub fn policy_kind(&self) -> Option<PolicyKind> {
        PolicyKind::from_code(self.policy)
    }
}

/// Thrust command from the controller to the dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::Actuation")]
#[repr(C)]
pub struct Actuation {
    /// Decision cycle.
    pub cycle: u64,
    /// Controller tick within the cycle.
    pub tick: u32,
    /// 1 when the controller is in its fail-safe.
    pub fail_safe: u8,
    /// Padding, always zero.
    pub _pad: [u8; 3],
    /// Simulated time the command applies from, seconds.
    pub sim_time_s: f64,
    /// Surge force, newtons.
    pub tau_u_n: f64,
    /// Yaw moment, newton-metres.
    pub tau_r_nm: f64,
}

/// How the supervisor drives the clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
#[non_exhaustive]
pub enum ClockMode {
    /// Real time, possibly scaled.
    RealTime = 1,
    /// Each step starts when the previous one completed.
    Lockstep = 2,
}

/// The supervisor's clock: start of decision cycle `cycle`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::ClockTick")]
#[repr(C)]
pub struct ClockTick {
    /// Decision cycle that starts.
    pub cycle: u64,
    /// Simulated time at the start of the cycle, seconds.
    pub sim_time_s: f64,
    /// Deadline budget for this cycle's guidance, nanoseconds of wall clock.
    pub budget_ns: u64,
    /// `ClockMode` as its `u32` code.
    pub mode: u32,
    /// 1 on the last tick: the mission is over and services should stop.
    pub stop: u8,
    /// Padding, always zero.
    pub _pad: [u8; 3],
}

/// The world's view of the mission, published by the sonar (world) process.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::WorldStatus")]
#[repr(C)]
pub struct WorldStatus {
    /// Decision cycle.
    pub cycle: u64,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// Distance from the vehicle's hull to the closest obstacle boundary, metres.
    pub clearance_m: f64,
    /// Distance from the vehicle to the target centre, metres.
    pub target_distance_m: f64,
    /// 1 when the hull touches an obstacle.
    pub collision: u8,
    /// 1 when the vehicle left the map.
    pub out_of_map: u8,
    /// 1 when the vehicle is within the target radius.
    pub target_reached: u8,
    /// Padding, always zero.
    pub _pad: [u8; 5],
}

impl WorldStatus {
    /// Whether the hull touches an obstacle.
    pub fn is_collision(&self) -> bool {
        self.collision != 0
    }
    /// Whether the vehicle left the map.
    pub fn is_out_of_map(&self) -> bool {
        self.out_of_map != 0
    }
    /// Whether the target was reached.
    pub fn is_target_reached(&self) -> bool {
        self.target_reached != 0
    }
}

/// Which process a health report comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
#[non_exhaustive]
pub enum ProcessRole {
    /// World and sonar simulation.
    Sonar = 1,
    /// Vehicle dynamics.
    Dynamics = 2,
    /// Policy inference.
    Inference = 3,
    /// Heading and speed control.
    Control = 4,
    /// The supervisor itself.
    Supervisor = 5,
    /// The MCAP recorder.
    Recorder = 6,
    /// Obstacle tracking (`uuv-tracker`).
    Tracker = 7,
}

impl ProcessRole {
    /// Decodes the wire value; `None` for an unknown code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Sonar),
            2 => Some(Self::Dynamics),
            3 => Some(Self::Inference),
            4 => Some(Self::Control),
            5 => Some(Self::Supervisor),
            6 => Some(Self::Recorder),
            7 => Some(Self::Tracker),
            _ => None,
        }
    }
}

/// Lifecycle state a process reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
#[non_exhaustive]
pub enum HealthState {
    /// Starting (loading configuration, model).
    Starting = 1,
    /// Ready and stepping.
    Ready = 2,
    /// In its safe state (e.g. zero thrust after losing the supervisor).
    Safe = 3,
    /// Stopping.
    Stopping = 4,
    /// Lost what it drives or reads from outside the process set (the MAVLink bridge: the
    /// vehicle's heartbeat), its outputs in their safe state: the mission cannot go on, and the
    /// supervisor aborts it (a restart would not bring the outside back).
    Faulted = 5,
}

/// Periodic liveness and statistics report of one process.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::HealthReport")]
#[repr(C)]
pub struct HealthReport {
    /// `ProcessRole` code.
    pub role: u32,
    /// `HealthState` code.
    pub state: u32,
    /// Operating-system process id.
    pub pid: u32,
    /// Wake-ups of the process's loop (every cause: inputs, clock, heartbeat, its own
    /// deadline) from its previous completed cycle to `cycle`'s completion.
    pub wakes: u32,
    /// Report sequence number, increasing by one per report.
    pub seq: u64,
    /// Last decision cycle the process completed.
    pub cycle: u64,
    /// Wall-clock duration of the last step, nanoseconds.
    pub last_step_ns: u64,
    /// Inputs rejected so far (malformed, NaN, out of order).
    pub rejected_inputs: u64,
    /// Deadline misses seen so far by this process.
    pub deadline_misses: u64,
}

// Compile-time layout checks: these structs are the wire format between processes.
const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<Pose>() == 24 && align_of::<Pose>() == 8);
    assert!(size_of::<VehicleState>() == 72 && align_of::<VehicleState>() == 8);
    assert!(
        size_of::<SonarFrame>() == 8 + 8 + 24 + 4 * BEAM_COUNT && align_of::<SonarFrame>() == 8
    );
    assert!(size_of::<Guidance>() == 48 && align_of::<Guidance>() == 8);
    assert!(size_of::<Actuation>() == 40 && align_of::<Actuation>() == 8);
    assert!(size_of::<ClockTick>() == 32 && align_of::<ClockTick>() == 8);
    assert!(size_of::<WorldStatus>() == 40 && align_of::<WorldStatus>() == 8);
    assert!(size_of::<HealthReport>() == 56 && align_of::<HealthReport>() == 8);
    assert!(BEAM_COUNT as f64 * BEAM_SPACING_DEG == SWATH_DEG);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_bearings_span_the_swath_symmetrically() {
        assert!((beam_bearing_rad(0).to_degrees() + 59.25).abs() < 1e-12);
        assert!((beam_bearing_rad(79).to_degrees() - 59.25).abs() < 1e-12);
        for i in 0..BEAM_COUNT / 2 {
            let a = beam_bearing_rad(i);
            let b = beam_bearing_rad(BEAM_COUNT - 1 - i);
            assert!((a + b).abs() < 1e-12, "beam {i} not mirrored");
        }
    }

    #[test]
    fn codes_round_trip() {
        for k in [
            PolicyKind::Cnn,
            PolicyKind::Classical,
            PolicyKind::Expert,
            PolicyKind::FailSafe,
            PolicyKind::Drl,
        ] {
            assert_eq!(PolicyKind::from_code(k as u32), Some(k));
        }
        assert_eq!(PolicyKind::from_code(0), None);
        for r in 1..=7 {
            assert_eq!(ProcessRole::from_code(r).map(|x| x as u32), Some(r));
        }
        assert_eq!(ProcessRole::from_code(8), None);
    }

    #[test]
    fn frame_defects() {
        let mut f = SonarFrame::default();
        assert_eq!(f.defect(), None);
        f.ranges_m = [0.0; BEAM_COUNT];
        assert_eq!(f.defect(), Some(FrameDefect::AllZero));
        f.ranges_m[3] = 0.5;
        assert_eq!(f.defect(), None, "one return is a real reading");
        f.pose.psi_rad = f64::NAN;
        assert_eq!(f.defect(), Some(FrameDefect::NonFinitePose));
    }

    #[test]
    fn flags_treat_any_nonzero_byte_as_set() {
        let w = WorldStatus { collision: 7, ..Default::default() };
        assert!(w.is_collision() && !w.is_out_of_map() && !w.is_target_reached());
        let g =
            Guidance { fail_safe: 1, policy: PolicyKind::FailSafe as u32, ..Default::default() };
        assert!(g.is_fail_safe());
        assert_eq!(g.policy_kind(), Some(PolicyKind::FailSafe));
    }
}
