//! Frames, units and conventions between the runtime and ROS 2.
//!
//! **The runtime** (`shared_types`, DESIGN.md): a planar north-east world, x north, y east
//! (metres), heading `psi` from north towards east (radians, clockwise seen from above),
//! `r = d(psi)/dt`, surge `u` forward and sway `v` to starboard; sonar beam `i` (0 = port-most)
//! at the bearing `-59.25 deg + 1.5 deg * i` from the bow, positive to starboard; a range of
//! exactly 120 m is no return, 0 the head inside an obstacle.
//!
//! **ROS 2** (REP 103): the world frame (`odom`) is ENU, x east, y north, z up, yaw about z
//! counter-clockwise from east; the body frame (`base_link`) and the sonar frame (`sonar`) are
//! FLU, x forward, y left, z up. So:
//!
//! | ROS 2 (ENU / FLU) | runtime (NED-like) |
//! |---|---|
//! | `position.x` (east) | `y_m` |
//! | `position.y` (north) | `x_m` |
//! | yaw (from east, counter-clockwise) | `pi/2 - psi` (wrapped into (-pi, pi]) |
//! | `twist.linear.x` (forward) | `u_mps` |
//! | `twist.linear.y` (left) | `-v_mps` |
//! | `twist.angular.z` (counter-clockwise) | `-r_radps` |
//! | LaserScan beam `j` at `angle_min + j * angle_increment`, angle counter-clockwise | beam `79 - j` (bearing `-angle`) |
//!
//! The mapping is its own inverse on positions (a swap of the two axes) and on the heading
//! (`psi = pi/2 - yaw` and `yaw = pi/2 - psi`); the tests below run it both ways. Orientation
//! is a unit quaternion about z only (`(0, 0, sin(yaw/2), cos(yaw/2))`); on the way in, the
//! yaw of any unit quaternion is taken (`atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))`), roll and
//! pitch are the vehicle's own business. Ranges follow REP 117 on the way out: no return is
//! `+inf`, the head inside an obstacle (0) is `-inf`.

use core::f64::consts::FRAC_PI_2;
#[cfg(test)]
use core::f64::consts::PI;

use shared_types::{BEAM_COUNT, DECISION_PERIOD_S, Guidance, MAX_RANGE_M, VehicleState};

use crate::msg::{LaserScan, Quaternion, Twist, Vector3};

pub use uuv_mavlink::frames::wrap_pi;

/// A heading from north towards east (the runtime's `psi`) as an ENU yaw (from east,
/// counter-clockwise), and back: the same formula both ways.
pub fn yaw_enu_of_heading(psi: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - psi)
}

/// An ENU yaw as the runtime's heading (wrapped into (-pi, pi]).
pub fn heading_of_yaw_enu(yaw: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw)
}

/// The unit quaternion of a rotation by `yaw` about z.
pub fn quaternion_of_yaw(yaw: f64) -> Quaternion {
    let h = 0.5 * yaw;
    Quaternion { x: 0.0, y: 0.0, z: h.sin(), w: h.cos() }
}

/// The yaw of a quaternion (normalised first); `None` when a component is not finite or the
/// norm is far from 1 (not an orientation: norm outside [0.5, 2]).
pub fn yaw_of_quaternion(q: &Quaternion) -> Option<f64> {
    let n2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w;
    if !n2.is_finite() || !(0.25..=4.0).contains(&n2) {
        return None;
    }
    let (x, y, z, w) = (q.x / n2.sqrt(), q.y / n2.sqrt(), q.z / n2.sqrt(), q.w / n2.sqrt());
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    yaw.is_finite().then_some(yaw)
}

/// A vehicle state in ROS 2 terms: ENU position, ENU yaw, FLU body twist.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnuState {
    /// East, metres.
    pub x_east_m: f64,
    /// North, metres.
    pub y_north_m: f64,
    /// Yaw from east, counter-clockwise, radians.
    pub yaw_rad: f64,
    /// Forward velocity, m/s.
    pub vx_forward_mps: f64,
    /// Leftward velocity, m/s.
    pub vy_left_mps: f64,
    /// Yaw rate, counter-clockwise, rad/s.
    pub wz_radps: f64,
}

impl EnuState {
    /// The runtime's state in ENU / FLU.
    pub fn of(s: &VehicleState) -> Self {
        Self {
            x_east_m: s.y_m,
            y_north_m: s.x_m,
            yaw_rad: yaw_enu_of_heading(s.psi_rad),
            vx_forward_mps: s.u_mps,
            vy_left_mps: -s.v_mps,
            wz_radps: -s.r_radps,
        }
    }

    /// Back in the runtime's frame: (x north, y east, psi wrapped, u, v starboard, r).
    pub fn planar(&self) -> PlanarFix {
        PlanarFix {
            x_m: self.y_north_m,
            y_m: self.x_east_m,
            psi_rad: heading_of_yaw_enu(self.yaw_rad),
            u_mps: self.vx_forward_mps,
            v_mps: -self.vy_left_mps,
            r_radps: -self.wz_radps,
        }
    }
}

/// A vehicle fix in the runtime's frame (heading wrapped into (-pi, pi]; the bridge unwraps
/// it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanarFix {
    /// North, metres.
    pub x_m: f64,
    /// East, metres.
    pub y_m: f64,
    /// Heading from north towards east, radians, wrapped.
    pub psi_rad: f64,
    /// Surge, m/s.
    pub u_mps: f64,
    /// Sway (starboard), m/s.
    pub v_mps: f64,
    /// Yaw rate (clockwise seen from above), rad/s.
    pub r_radps: f64,
}

/// Why an incoming message was refused (counted as a rejected input).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Reject {
    /// A field the bridge uses is NaN or infinite.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    /// The orientation is not a unit quaternion.
    #[error("pose.orientation is not a unit quaternion (norm {0})")]
    Quaternion(f64),
    /// Not the sonar's 80 beams.
    #[error("LaserScan has {0} ranges; the sonar has 80 beams")]
    BeamCount(usize),
    /// Not the sonar's angles.
    #[error(
        "LaserScan angles (angle_min {angle_min} rad, angle_increment {increment} rad) are not \
         the sonar's (-1.03411 rad and 0.02618 rad, or +1.03411 and -0.02618)"
    )]
    Angles {
        /// angle_min received.
        angle_min: f32,
        /// angle_increment received.
        increment: f32,
    },
    /// A range is NaN (REP 117: an invalid measurement) or negative.
    #[error("LaserScan range {index} is {value} (NaN or negative)")]
    Range {
        /// Index in the message.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// The fix of a `nav_msgs/Odometry` (pose in ENU, twist in FLU), or why it is refused.
pub fn fix_of_odometry(o: &crate::msg::Odometry) -> Result<PlanarFix, Reject> {
    let p = &o.pose.pose;
    let t = &o.twist.twist;
    let check = |name: &'static str, v: f64| if v.is_finite() { Ok(()) } else { Err(name) };
    let fields = [
        ("pose.position.x", p.position.x),
        ("pose.position.y", p.position.y),
        ("twist.linear.x", t.linear.x),
        ("twist.linear.y", t.linear.y),
        ("twist.angular.z", t.angular.z),
        ("pose.orientation", p.orientation.x + p.orientation.y + p.orientation.z + p.orientation.w),
    ];
    for (name, v) in fields {
        check(name, v).map_err(Reject::NonFinite)?;
    }
    let q = &p.orientation;
    let yaw = yaw_of_quaternion(q)
        .ok_or(Reject::Quaternion((q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt()))?;
    Ok(EnuState {
        x_east_m: p.position.x,
        y_north_m: p.position.y,
        yaw_rad: yaw,
        vx_forward_mps: t.linear.x,
        vy_left_mps: t.linear.y,
        wz_radps: t.angular.z,
    }
    .planar())
}

/// The angle (FLU, counter-clockwise) of the runtime's beam `i`.
pub fn beam_angle_flu(i: usize) -> f64 {
    -shared_types::beam_bearing_rad(i)
}

/// `angle_min` of the published scan: the starboard-most beam (runtime beam 79), -59.25 deg.
pub fn scan_angle_min() -> f32 {
    beam_angle_flu(BEAM_COUNT - 1) as f32
}

/// `angle_increment` of the published scan: 1.5 deg.
pub fn scan_angle_increment() -> f32 {
    shared_types::BEAM_SPACING_DEG.to_radians() as f32
}

/// One runtime range as REP 117 publishes it: no return (120 m) `+inf`, the head inside an
/// obstacle (0) `-inf`, anything else as is.
pub fn rep117_range(r: f32) -> f32 {
    if r >= MAX_RANGE_M {
        f32::INFINITY
    } else if r <= 0.0 {
        f32::NEG_INFINITY
    } else {
        r
    }
}

/// Fills `out` (cleared first; no allocation once it has 80 slots) with the runtime's ranges
/// in the published order: beam `j` at `angle_min + j * angle_increment`, i.e. runtime beam
/// `79 - j`.
pub fn scan_ranges_into(ranges: &[f32; BEAM_COUNT], out: &mut Vec<f32>) {
    out.clear();
    out.extend(ranges.iter().rev().map(|&r| rep117_range(r)));
}

/// The sonar geometry fields of a published `LaserScan` (header and ranges left to the
/// caller): angles, `scan_time` = one decision period, `range_min` 0, `range_max` 120 m.
pub fn scan_geometry(scan: &mut LaserScan) {
    scan.angle_min = scan_angle_min();
    scan.angle_increment = scan_angle_increment();
    scan.angle_max = -scan.angle_min;
    scan.time_increment = 0.0;
    scan.scan_time = DECISION_PERIOD_S as f32;
    scan.range_min = 0.0;
    scan.range_max = MAX_RANGE_M;
}

/// The runtime's 80 ranges from a `LaserScan` with the sonar's geometry, in either beam order
/// (`angle_increment` +1.5 deg from -59.25 deg, or -1.5 deg from +59.25 deg; within 1e-3 rad).
/// REP 117: `+inf` and anything beyond `range_max` or 120 m is no return (120 m), `-inf` is 0
/// (closer than measurable); NaN or a negative range refuses the scan.
pub fn ranges_of_scan(scan: &LaserScan) -> Result<[f32; BEAM_COUNT], Reject> {
    if scan.ranges.len() != BEAM_COUNT {
        return Err(Reject::BeamCount(scan.ranges.len()));
    }
    let (amin, inc) = (scan.angle_min, scan.angle_increment);
    let near = |a: f32, b: f32| (a - b).abs() <= 1e-3;
    let (lo, step) = (scan_angle_min(), scan_angle_increment());
    let ascending = near(amin, lo) && near(inc, step);
    let descending = near(amin, -lo) && near(inc, -step);
    if !(ascending || descending) {
        return Err(Reject::Angles { angle_min: amin, increment: inc });
    }
    let far = if scan.range_max.is_finite() && scan.range_max > 0.0 {
        scan.range_max.min(MAX_RANGE_M)
    } else {
        MAX_RANGE_M
    };
    let mut out = [MAX_RANGE_M; BEAM_COUNT];
    for (j, &r) in scan.ranges.iter().enumerate() {
        let i = if ascending { BEAM_COUNT - 1 - j } else { j };
        out[i] = if r == f32::NEG_INFINITY || r == 0.0 {
            0.0
        } else if r.is_nan() || r < 0.0 {
            return Err(Reject::Range { index: j, value: r });
        } else if r >= far {
            MAX_RANGE_M
        } else {
            r
        };
    }
    Ok(out)
}

/// The decision as a `geometry_msgs/Twist` in `base_link` (FLU): `linear.x` the commanded
/// speed (m/s), `angular.z` the turn rate that makes the commanded heading change in one
/// decision period (`-yaw_delta / 1 s`, counter-clockwise positive: a change to starboard is
/// negative).
pub fn twist_of_guidance(g: &Guidance) -> Twist {
    Twist {
        linear: Vector3 { x: g.speed_mps, y: 0.0, z: 0.0 },
        angular: Vector3 { x: 0.0, y: 0.0, z: -g.yaw_delta_rad / DECISION_PERIOD_S },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Odometry, Point};

    fn state(x: f64, y: f64, psi: f64, u: f64, v: f64, r: f64) -> VehicleState {
        VehicleState {
            x_m: x,
            y_m: y,
            psi_rad: psi,
            u_mps: u,
            v_mps: v,
            r_radps: r,
            ..Default::default()
        }
    }

    fn odometry(e: &EnuState) -> Odometry {
        let mut o = Odometry::default();
        o.pose.pose.position = Point { x: e.x_east_m, y: e.y_north_m, z: 0.0 };
        o.pose.pose.orientation = quaternion_of_yaw(e.yaw_rad);
        o.twist.twist.linear = Vector3 { x: e.vx_forward_mps, y: e.vy_left_mps, z: 0.0 };
        o.twist.twist.angular = Vector3 { x: 0.0, y: 0.0, z: e.wz_radps };
        o
    }

    /// Headings of the compass in the runtime's convention and their ENU yaw (REP 103).
    #[test]
    fn compass_points_map_to_rep103_yaw() {
        let deg = |d: f64| d.to_radians();
        for (psi, yaw) in [(0.0, 90.0), (90.0, 0.0), (180.0, -90.0), (-90.0, 180.0), (45.0, 45.0)] {
            let got = yaw_enu_of_heading(deg(psi));
            assert!((wrap_pi(got - deg(yaw))).abs() < 1e-12, "psi {psi}: yaw {got}");
            assert!((wrap_pi(heading_of_yaw_enu(deg(yaw)) - deg(psi))).abs() < 1e-12);
        }
        // heading north moving at 2 m/s: ENU velocity (0, 2), forward in FLU; a starboard turn
        // (r > 0, clockwise) is a negative angular.z
        let e = EnuState::of(&state(10.0, 20.0, 0.0, 2.0, 0.5, 0.1));
        assert_eq!((e.x_east_m, e.y_north_m), (20.0, 10.0));
        assert_eq!((e.vx_forward_mps, e.vy_left_mps, e.wz_radps), (2.0, -0.5, -0.1));
    }

    /// Runtime -> ROS 2 -> runtime is the identity (heading modulo 2 pi), through a real
    /// quaternion, over a grid of states.
    #[test]
    fn the_conversion_round_trips_both_ways() {
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            let f = k as f64;
            let s = state(
                100.0 + 3.7 * f,
                -250.0 + 1.3 * f,
                -7.0 + 0.007 * f,
                (0.01 * f).sin() * 3.0,
                (0.02 * f).cos(),
                (0.03 * f).sin() * 0.2,
            );
            let e = EnuState::of(&s);
            let back = fix_of_odometry(&odometry(&e)).expect("valid");
            worst = worst
                .max((back.x_m - s.x_m).abs())
                .max((back.y_m - s.y_m).abs())
                .max(wrap_pi(back.psi_rad - s.psi_rad).abs())
                .max((back.u_mps - s.u_mps).abs())
                .max((back.v_mps - s.v_mps).abs())
                .max((back.r_radps - s.r_radps).abs());
            // and ROS 2 -> runtime -> ROS 2
            let yaw = -PI + 0.003 * f;
            let ros = EnuState { yaw_rad: yaw, ..e };
            let again = EnuState::of(&state(
                ros.planar().x_m,
                ros.planar().y_m,
                ros.planar().psi_rad,
                ros.planar().u_mps,
                ros.planar().v_mps,
                ros.planar().r_radps,
            ));
            assert!(wrap_pi(again.yaw_rad - yaw).abs() < 1e-12, "{yaw}");
            assert_eq!((again.x_east_m, again.y_north_m), (ros.x_east_m, ros.y_north_m));
        }
        assert!(worst < 1e-9, "worst round-trip error {worst}");
    }

    #[test]
    fn a_tilted_or_unnormalised_quaternion_still_gives_its_yaw() {
        let q = quaternion_of_yaw(0.7);
        let scaled = Quaternion { x: q.x * 1.2, y: q.y * 1.2, z: q.z * 1.2, w: q.w * 1.2 };
        assert!((yaw_of_quaternion(&scaled).expect("yaw") - 0.7).abs() < 1e-12);
        // roll 0.3 then yaw 0.7 (q = q_yaw * q_roll)
        let (cr, sr) = ((0.15f64).cos(), (0.15f64).sin());
        let t = Quaternion { x: q.w * sr, y: q.z * sr, z: q.z * cr, w: q.w * cr };
        assert!((yaw_of_quaternion(&t).expect("yaw") - 0.7).abs() < 1e-12);
        assert_eq!(yaw_of_quaternion(&Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 }), None);
        let nan = Quaternion { w: f64::NAN, ..q };
        assert_eq!(yaw_of_quaternion(&nan), None);
    }

    #[test]
    fn bad_odometry_is_refused_by_name() {
        let good = odometry(&EnuState::of(&state(1.0, 2.0, 0.3, 1.0, 0.0, 0.0)));
        assert!(fix_of_odometry(&good).is_ok());
        let mut o = good.clone();
        o.pose.pose.position.x = f64::NAN;
        assert_eq!(fix_of_odometry(&o), Err(Reject::NonFinite("pose.position.x")));
        let mut o = good.clone();
        o.twist.twist.angular.z = f64::INFINITY;
        assert_eq!(fix_of_odometry(&o), Err(Reject::NonFinite("twist.angular.z")));
        let mut o = good.clone();
        o.pose.pose.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        assert!(matches!(fix_of_odometry(&o), Err(Reject::Quaternion(_))));
        let mut o = good;
        o.pose.pose.orientation.z = f64::NAN;
        let e = fix_of_odometry(&o).expect_err("nan");
        assert!(e.to_string().contains("orientation"), "{e}");
    }

    fn published(ranges: &[f32; BEAM_COUNT]) -> LaserScan {
        let mut s = LaserScan::default();
        scan_geometry(&mut s);
        scan_ranges_into(ranges, &mut s.ranges);
        s
    }

    /// The published scan's beam j points where the runtime's beam 79 - j does, and the scan
    /// reads back into the same ranges (REP 117 infinities included).
    #[test]
    fn the_scan_round_trips_with_rep117_ranges() {
        let mut r = [0.0f32; BEAM_COUNT];
        for (i, v) in r.iter_mut().enumerate() {
            *v = 1.0 + i as f32 * 1.4;
        }
        r[3] = MAX_RANGE_M;
        r[10] = 0.0;
        let s = published(&r);
        assert_eq!(s.ranges.len(), BEAM_COUNT);
        assert!((s.angle_min as f64 + 59.25f64.to_radians()).abs() < 1e-6);
        assert!((s.angle_max as f64 - 59.25f64.to_radians()).abs() < 1e-6);
        for j in 0..BEAM_COUNT {
            let angle = s.angle_min as f64 + j as f64 * s.angle_increment as f64;
            let i = BEAM_COUNT - 1 - j;
            // the runtime's bearing is positive to starboard, the FLU angle to port
            assert!((angle + shared_types::beam_bearing_rad(i)).abs() < 1e-5, "beam {j}");
        }
        assert_eq!(s.ranges[BEAM_COUNT - 1 - 3], f32::INFINITY);
        assert_eq!(s.ranges[BEAM_COUNT - 1 - 10], f32::NEG_INFINITY);
        assert_eq!(s.ranges[BEAM_COUNT - 1], r[0]);
        assert_eq!(ranges_of_scan(&s).expect("valid"), r);
        // the other beam order reads the same
        let mut d = s.clone();
        d.angle_min = s.angle_max;
        d.angle_increment = -s.angle_increment;
        d.ranges.reverse();
        assert_eq!(ranges_of_scan(&d).expect("valid"), r);
        // beyond range_max: no return
        let mut c = s.clone();
        c.range_max = 50.0;
        c.ranges[0] = 60.0;
        assert_eq!(ranges_of_scan(&c).expect("valid")[BEAM_COUNT - 1], MAX_RANGE_M);
    }

    #[test]
    fn bad_scans_are_refused_by_name() {
        let s = published(&[50.0; BEAM_COUNT]);
        let mut short = s.clone();
        short.ranges.pop();
        assert_eq!(ranges_of_scan(&short), Err(Reject::BeamCount(79)));
        let mut nan = s.clone();
        nan.ranges[7] = f32::NAN;
        assert!(matches!(ranges_of_scan(&nan), Err(Reject::Range { index: 7, .. })));
        let mut neg = s.clone();
        neg.ranges[0] = -1.0;
        assert!(matches!(ranges_of_scan(&neg), Err(Reject::Range { index: 0, .. })));
        let mut wide = s;
        wide.angle_increment *= 2.0;
        let e = ranges_of_scan(&wide).expect_err("angles");
        assert!(e.to_string().contains("angle_increment"), "{e}");
    }

    #[test]
    fn the_command_twist_turns_the_ros_way() {
        let g = Guidance { yaw_delta_rad: 0.2, speed_mps: 3.5, ..Default::default() };
        let t = twist_of_guidance(&g);
        assert_eq!(t.linear.x, 3.5);
        assert!((t.angular.z + 0.2).abs() < 1e-12, "a starboard change turns clockwise");
    }
}
