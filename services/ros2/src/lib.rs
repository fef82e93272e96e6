//! The ROS 2 bridge: the process set on DDS topics named the ROS 2 way, with no ROS
//! installation (`ros2-client` on RustDDS).
//!
//! Out: the sonar scan as `sensor_msgs/msg/LaserScan` (`/uuv/sonar/scan`), the vehicle state
//! as `nav_msgs/msg/Odometry` (`/uuv/odom`, REP 103: ENU `odom` frame, `base_link` FLU) and
//! the decision as `geometry_msgs/msg/Twist` (`/uuv/cmd_vel`), read from the bus like the
//! recorder (`uuv-ros2 --mode publish`, never on the cycle's path). In: a ROS 2 vehicle's
//! `Odometry` as the vehicle state (the dynamics slot, as `uuv-mavlink` takes it) and its
//! `LaserScan` as the sonar frame (the sonar slot), so the CNN runs on a real vehicle's data.
//! Messages and type names: [`msg`]; frames, units and the ENU/NED conversion: [`frames`];
//! the DDS node, QoS and the reader thread: [`dds`]. Operation: `docs/integration.md`,
//! section "ROS 2 bridge".

pub mod dds;
pub mod frames;
pub mod msg;

use shared_types::VehicleState;
use uuv_mavlink::frames::{Anchor, NedFix, Unwrap};

use crate::frames::PlanarFix;

/// The runtime's state (cycle, tick) from a ROS 2 fix: its position on the map through
/// `anchor` (the first fix is the scenario's start; `None`: the odometry frame is the map),
/// the heading unwrapped to be continuous, `sim_time_s` the nominal tick time. Allocates
/// nothing.
pub fn state_of_fix(
    fix: &PlanarFix,
    anchor: Option<&Anchor>,
    unwrap: &mut Unwrap,
    cycle: u64,
    tick: u32,
) -> VehicleState {
    let (x, y) = match anchor {
        Some(a) => {
            a.map_xy(&NedFix { north_m: fix.x_m, east_m: fix.y_m, vn_mps: 0.0, ve_mps: 0.0 })
        }
        None => (fix.x_m, fix.y_m),
    };
    VehicleState {
        cycle,
        tick,
        _pad: 0,
        sim_time_s: shared_types::ipc::tick_time_s(cycle, tick),
        x_m: x,
        y_m: y,
        psi_rad: unwrap.next(fix.psi_rad),
        u_mps: fix.u_mps,
        v_mps: fix.v_mps,
        r_radps: fix.r_radps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_anchored_fix_lands_on_the_map_and_the_heading_stays_continuous() {
        let first = PlanarFix { x_m: 37.0, y_m: -12.0, psi_rad: 3.1, ..Default::default() };
        let a = Anchor::at(
            100.0,
            400.0,
            &NedFix { north_m: 37.0, east_m: -12.0, vn_mps: 0.0, ve_mps: 0.0 },
        );
        let mut u = Unwrap::default();
        let s = state_of_fix(&first, Some(&a), &mut u, 3, 0);
        assert_eq!((s.x_m, s.y_m, s.psi_rad, s.cycle, s.tick), (100.0, 400.0, 3.1, 3, 0));
        assert_eq!(s.sim_time_s, 3.0);
        // 2 m north, 1 m east further, heading across the +-pi seam
        let next = PlanarFix { x_m: 39.0, y_m: -11.0, psi_rad: -3.1, ..first };
        let s = state_of_fix(&next, Some(&a), &mut u, 3, 5);
        assert_eq!((s.x_m, s.y_m), (102.0, 401.0));
        assert!((s.psi_rad - (2.0 * core::f64::consts::PI - 3.1)).abs() < 1e-12, "{}", s.psi_rad);
        assert!((s.sim_time_s - 3.5).abs() < 1e-12);
        let raw = state_of_fix(&next, None, &mut Unwrap::default(), 0, 0);
        assert_eq!((raw.x_m, raw.y_m), (39.0, -11.0));
    }
}
