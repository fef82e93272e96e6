//! Frames and units between MAVLink and the runtime.
//!
//! The runtime's planar frame (`shared_types`, `DESIGN.md`) is x north, y east, heading `psi`
//! from north towards east, `r = d(psi)/dt`, surge `u` forward and sway `v` to starboard, SI
//! units. MAVLink's `MAV_FRAME_LOCAL_NED` is x north, y east, z down, and `ATTITUDE.yaw` is the
//! rotation about the down axis, positive clockwise seen from above: from north towards east.
//! So in the horizontal plane the two frames are the same axes: x = north, y = east,
//! psi = yaw, r = yawspeed (body-z rate, equal to d(yaw)/dt for a level vehicle); only the
//! origin differs (the map's vs. the autopilot's EKF origin: [`Anchor`]), and depth (z) is left
//! to the autopilot, which holds it (vz = 0 in every setpoint). Surge and sway are the NED
//! velocity rotated into the body frame (forward-right-down). The heading is unwrapped
//! ([`Unwrap`]) so that it is continuous like the simulator's.
//!
//! `GLOBAL_POSITION_INT` (lat/lon in 1e-7 degrees, velocities in cm/s NED) is converted to
//! metres north/east of the first fix with the local flat-earth (equirectangular)
//! approximation on the WGS-84 equatorial radius: good to well below a metre over the
//! scenario's kilometre.

use core::f64::consts::PI;

/// WGS-84 equatorial radius, metres (the flat-earth conversion of `GLOBAL_POSITION_INT`).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// An angle wrapped into (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// The vehicle's heading as the autopilot reports it (`ATTITUDE`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Attitude {
    /// Yaw from north towards east, radians, as sent (-pi..pi).
    pub yaw_rad: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate_radps: f64,
}

/// A horizontal fix in a north-east frame: `LOCAL_POSITION_NED`, or `GLOBAL_POSITION_INT`
/// converted by [`GeoOrigin::to_ned`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NedFix {
    /// Metres north of the autopilot's origin.
    pub north_m: f64,
    /// Metres east of the autopilot's origin.
    pub east_m: f64,
    /// Velocity north, m/s.
    pub vn_mps: f64,
    /// Velocity east, m/s.
    pub ve_mps: f64,
}

/// The first `GLOBAL_POSITION_INT` fix, origin of the flat-earth conversion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoOrigin {
    lat0_rad: f64,
    lon0_rad: f64,
}

impl GeoOrigin {
    /// The origin at latitude / longitude in 1e-7 degrees (the message's units).
    pub fn new(lat_e7: i32, lon_e7: i32) -> Self {
        Self {
            lat0_rad: (f64::from(lat_e7) * 1e-7).to_radians(),
            lon0_rad: (f64::from(lon_e7) * 1e-7).to_radians(),
        }
    }

    /// The origin at latitude / longitude in degrees; `None` outside -90..=90 / -180..=180 or
    /// not finite.
    pub fn from_degrees(lat_deg: f64, lon_deg: f64) -> Option<Self> {
        let ok = lat_deg.is_finite()
            && lon_deg.is_finite()
            && (-90.0..=90.0).contains(&lat_deg)
            && (-180.0..=180.0).contains(&lon_deg);
        ok.then(|| Self { lat0_rad: lat_deg.to_radians(), lon0_rad: lon_deg.to_radians() })
    }

    /// The point `north_m`, `east_m` of the origin as latitude / longitude in 1e-7 degrees
    /// (`GLOBAL_POSITION_INT`), by the same flat-earth approximation as [`Self::to_ned`], whose
    /// inverse it is to the message's resolution (1e-7 degrees: about 1 cm). The longitude is
    /// wrapped into -180..180 degrees; the latitude is clamped to the poles.
    pub fn to_global(&self, north_m: f64, east_m: f64) -> (i32, i32) {
        let lat = (self.lat0_rad + north_m / EARTH_RADIUS_M).clamp(-PI / 2.0, PI / 2.0);
        let lon = wrap_pi(self.lon0_rad + east_m / (EARTH_RADIUS_M * self.lat0_rad.cos()));
        let e7 = |rad: f64| (rad.to_degrees() * 1e7).round() as i32;
        (e7(lat), e7(lon))
    }

    /// A `GLOBAL_POSITION_INT` fix (1e-7 degrees, cm/s) as metres and m/s north/east of the
    /// origin.
    pub fn to_ned(&self, lat_e7: i32, lon_e7: i32, vx_cms: i16, vy_cms: i16) -> NedFix {
        let lat = (f64::from(lat_e7) * 1e-7).to_radians();
        let lon = (f64::from(lon_e7) * 1e-7).to_radians();
        NedFix {
            north_m: (lat - self.lat0_rad) * EARTH_RADIUS_M,
            east_m: wrap_pi(lon - self.lon0_rad) * EARTH_RADIUS_M * self.lat0_rad.cos(),
            vn_mps: f64::from(vx_cms) / 100.0,
            ve_mps: f64::from(vy_cms) / 100.0,
        }
    }
}

/// Where the autopilot's origin lies on the scenario's map: the fix `ned0` taken when the
/// bridge started is the map point `(x0, y0)` (the scenario's start, or the state a restarted
/// bridge resumes from). A translation only: north stays north.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Map x (north) of the anchoring fix, metres.
    pub x0_m: f64,
    /// Map y (east) of the anchoring fix, metres.
    pub y0_m: f64,
    /// The anchoring fix, north of the autopilot's origin, metres.
    pub north0_m: f64,
    /// The anchoring fix, east of the autopilot's origin, metres.
    pub east0_m: f64,
}

impl Anchor {
    /// The fix `fix` is the map point `(x0, y0)`.
    pub fn at(x0_m: f64, y0_m: f64, fix: &NedFix) -> Self {
        Self { x0_m, y0_m, north0_m: fix.north_m, east0_m: fix.east_m }
    }

    /// A fix's map position (x north, y east).
    pub fn map_xy(&self, fix: &NedFix) -> (f64, f64) {
        (self.x0_m + fix.north_m - self.north0_m, self.y0_m + fix.east_m - self.east0_m)
    }
}

/// Unwraps a heading reported in (-pi, pi] into a continuous one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Unwrap {
    last: Option<f64>,
}

impl Unwrap {
    /// Continues from the continuous heading `psi` (a resumed state's).
    pub fn from(psi: f64) -> Self {
        Self { last: Some(psi) }
    }

    /// The continuous heading nearest the last one with the wrapped value `yaw`.
    pub fn next(&mut self, yaw: f64) -> f64 {
        let psi = match self.last {
            None => yaw,
            Some(prev) => prev + wrap_pi(yaw - prev),
        };
        self.last = Some(psi);
        psi
    }
}

/// The runtime's planar state from one attitude and one fix: (x, y, psi, u, v, r) with the
/// position on the map through `anchor` and psi already unwrapped.
pub fn planar_state(
    anchor: &Anchor,
    psi: f64,
    att: &Attitude,
    fix: &NedFix,
) -> (f64, f64, f64, f64, f64, f64) {
    let (x, y) = anchor.map_xy(fix);
    let (s, c) = psi.sin_cos();
    // NED velocity into the body frame (forward, starboard)
    let u = fix.vn_mps * c + fix.ve_mps * s;
    let v = -fix.vn_mps * s + fix.ve_mps * c;
    (x, y, psi, u, v, att.yaw_rate_radps)
}

/// The inverse of [`planar_state`] with the map's origin as the autopilot's (no anchor): a
/// runtime state (x north, y east, heading, surge, sway, yaw rate) as the attitude and the NED
/// fix an autopilot would report, the yaw wrapped into (-pi, pi].
pub fn telemetry_of(x: f64, y: f64, psi: f64, u: f64, v: f64, r: f64) -> (Attitude, NedFix) {
    let (s, c) = psi.sin_cos();
    let fix = NedFix { north_m: x, east_m: y, vn_mps: u * c - v * s, ve_mps: u * s + v * c };
    (Attitude { yaw_rad: wrap_pi(psi), yaw_rate_radps: r }, fix)
}

/// What the bridge asks the autopilot for: a horizontal velocity along the commanded heading
/// and that heading as the yaw target, depth held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Velocity north, m/s (`SET_POSITION_TARGET_LOCAL_NED.vx`).
    pub vn_mps: f32,
    /// Velocity east, m/s (`vy`).
    pub ve_mps: f32,
    /// Yaw target, radians in (-pi, pi] (`yaw`).
    pub yaw_rad: f32,
}

impl Setpoint {
    /// The setpoint of a guidance: heading `psi_k + yaw_delta` (psi_k the heading of the
    /// decision state the guidance answers) at `speed` m/s (negative: 0). `None` for a
    /// non-finite input.
    pub fn from_guidance(psi_k: f64, yaw_delta_rad: f64, speed_mps: f64) -> Option<Self> {
        if !(psi_k.is_finite() && yaw_delta_rad.is_finite() && speed_mps.is_finite()) {
            return None;
        }
        let heading = psi_k + yaw_delta_rad;
        let speed = speed_mps.max(0.0);
        let (s, c) = heading.sin_cos();
        Some(Self {
            vn_mps: (speed * c) as f32,
            ve_mps: (speed * s) as f32,
            yaw_rad: wrap_pi(heading) as f32,
        })
    }

    /// The hold: zero velocity, keep the heading `psi` (the fail-safe and the stop).
    pub fn hold(psi: f64) -> Self {
        let yaw = if psi.is_finite() { wrap_pi(psi) } else { 0.0 };
        Self { vn_mps: 0.0, ve_mps: 0.0, yaw_rad: yaw as f32 }
    }

    /// Whether this is a hold (zero velocity).
    pub fn is_hold(&self) -> bool {
        self.vn_mps == 0.0 && self.ve_mps == 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn wrap_is_into_minus_pi_exclusive_pi_inclusive() {
        assert!(close(wrap_pi(3.0 * PI), PI, 1e-12));
        assert!(close(wrap_pi(-PI), PI, 1e-12));
        assert!(close(wrap_pi(0.25), 0.25, 1e-15));
        assert!(close(wrap_pi(-0.25 - 4.0 * PI), -0.25, 1e-12));
    }

    #[test]
    fn ned_axes_are_the_runtime_axes() {
        // A vehicle heading east (yaw +90 deg, clockwise from north) moving at 2 m/s east and
        // 0.5 m/s north, 10 m north and 20 m east of the EKF origin, which is the map's
        // (100, 400) when the bridge started at the origin.
        let anchor = Anchor::at(100.0, 400.0, &NedFix::default());
        let fix = NedFix { north_m: 10.0, east_m: 20.0, vn_mps: 0.5, ve_mps: 2.0 };
        let att = Attitude { yaw_rad: PI / 2.0, yaw_rate_radps: 0.1 };
        let (x, y, psi, u, v, r) = planar_state(&anchor, att.yaw_rad, &att, &fix);
        assert!(close(x, 110.0, 1e-12) && close(y, 420.0, 1e-12), "{x} {y}");
        assert!(close(psi, PI / 2.0, 1e-15));
        // forward = east: surge 2 m/s; north is to port: sway -0.5 m/s (starboard positive)
        assert!(close(u, 2.0, 1e-12) && close(v, -0.5, 1e-12), "{u} {v}");
        assert!(close(r, 0.1, 1e-15));
    }

    #[test]
    fn the_anchor_is_a_translation() {
        let first = NedFix { north_m: 37.0, east_m: -12.0, ..Default::default() };
        let a = Anchor::at(100.0, 400.0, &first);
        assert_eq!(a.map_xy(&first), (100.0, 400.0));
        let later = NedFix { north_m: 47.0, east_m: -10.0, ..Default::default() };
        let (x, y) = a.map_xy(&later);
        assert!(close(x, 110.0, 1e-12) && close(y, 402.0, 1e-12));
    }

    #[test]
    fn unwrap_continues_across_the_pi_cut() {
        let mut u = Unwrap::default();
        assert!(close(u.next(3.1), 3.1, 1e-15));
        // -3.1 is 0.083 rad further clockwise, not 6.2 rad back
        assert!(close(u.next(-3.1), 2.0 * PI - 3.1, 1e-12));
        let mut r = Unwrap::from(4.0 * PI + 0.1);
        assert!(close(r.next(0.2), 4.0 * PI + 0.2, 1e-12));
    }

    #[test]
    fn a_guidance_becomes_a_velocity_along_the_commanded_heading() {
        // heading 350 deg at the decision, turn +30 deg: 20 deg (north-north-east), 4 m/s
        let psi_k = 350f64.to_radians();
        let sp = Setpoint::from_guidance(psi_k, 30f64.to_radians(), 4.0).expect("finite");
        assert!(close(f64::from(sp.yaw_rad), 20f64.to_radians(), 1e-6));
        assert!(close(f64::from(sp.vn_mps), 4.0 * 20f64.to_radians().cos(), 1e-5));
        assert!(close(f64::from(sp.ve_mps), 4.0 * 20f64.to_radians().sin(), 1e-5));
        assert!(!sp.is_hold());
        assert!(Setpoint::from_guidance(f64::NAN, 0.0, 1.0).is_none());
        assert!(Setpoint::from_guidance(0.0, 0.0, f64::INFINITY).is_none());
        let back = Setpoint::from_guidance(0.0, 0.0, -2.0).expect("finite");
        assert!(back.is_hold(), "a negative speed is a stop, never astern");
        let h = Setpoint::hold(7.0);
        assert!(h.is_hold() && close(f64::from(h.yaw_rad), wrap_pi(7.0), 1e-6));
    }

    #[test]
    fn global_fixes_are_metres_from_the_first() {
        // 0.001 deg of latitude is 111.3 m; of longitude at 60 deg N half that
        let o = GeoOrigin::new(600_000_000, 100_000_000);
        let f = o.to_ned(600_010_000, 100_010_000, 150, -250);
        assert!(close(f.north_m, 111.319, 1e-3), "{}", f.north_m);
        assert!(close(f.east_m, 55.660, 1e-3), "{}", f.east_m);
        assert!(close(f.vn_mps, 1.5, 1e-12) && close(f.ve_mps, -2.5, 1e-12));
    }

    #[test]
    fn a_state_as_telemetry_reads_back_as_the_same_state() {
        // heading 300 deg (past -pi after the wrap), surge 3, sway 0.4 to starboard
        let psi = 300f64.to_radians();
        let (att, fix) = telemetry_of(812.5, -40.25, psi, 3.0, 0.4, -0.05);
        assert!(close(att.yaw_rad, wrap_pi(psi), 1e-12) && att.yaw_rad < 0.0);
        // moving mostly north-west: north positive, east negative
        assert!(fix.vn_mps > 0.0 && fix.ve_mps < 0.0, "{fix:?}");
        let a = Anchor::at(0.0, 0.0, &NedFix::default());
        let back = planar_state(&a, Unwrap::from(psi).next(att.yaw_rad), &att, &fix);
        let want = (812.5, -40.25, psi, 3.0, 0.4, -0.05);
        for (got, want) in [
            (back.0, want.0),
            (back.1, want.1),
            (back.2, want.2),
            (back.3, want.3),
            (back.4, want.4),
            (back.5, want.5),
        ] {
            assert!(close(got, want, 1e-12), "{back:?} vs {want:?}");
        }
    }

    #[test]
    fn a_local_point_as_a_global_fix_reads_back_within_its_resolution() {
        let o = GeoOrigin::from_degrees(47.5, -122.25).expect("valid");
        let (lat, lon) = o.to_global(0.0, 0.0);
        assert_eq!((lat, lon), (475_000_000, -1_222_500_000));
        let first = GeoOrigin::new(lat, lon);
        for (n, e) in [(1000.0, 400.0), (-250.5, -1200.25), (0.01, 0.0)] {
            let (lat, lon) = o.to_global(n, e);
            let f = first.to_ned(lat, lon, 0, 0);
            // 1e-7 deg is 1.1 cm of latitude
            assert!(close(f.north_m, n, 0.012) && close(f.east_m, e, 0.012), "{f:?} vs {n} {e}");
        }
        // across the antimeridian the longitude wraps
        let (_, lon) = GeoOrigin::from_degrees(0.0, 179.9999).expect("valid").to_global(0.0, 100.0);
        assert!(lon < -1_799_000_000, "{lon}");
        for (la, lo) in [(91.0, 0.0), (0.0, -180.5), (f64::NAN, 0.0)] {
            assert!(GeoOrigin::from_degrees(la, lo).is_none(), "{la} {lo}");
        }
    }
}
