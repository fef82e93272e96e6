//! VFH+ and the potential field: the behaviour each stage promises (turning away from a wall,
//! straight at the target in open water, hysteresis, masking by the turning circle, escape
//! from a symmetric local minimum), bad input counted without a panic, and the parameter
//! files' errors.

use std::path::{Path, PathBuf};

use shared_types::{BEAM_COUNT, Pose, beam_bearing_rad};
use uuv_dynamics::VehicleParams;
use uuv_inference::policy::apf::DEFAULT_APF_PATH;
use uuv_inference::policy::vfh::DEFAULT_VFH_PATH;
use uuv_inference::policy::{
    ApfConfig, Observation, ParamsError, Policy, PolicyError, PotentialField, VfhConfig, VfhPlus,
    classical_by_name,
};

const CRUISE: f64 = 4.115;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn vehicle() -> VehicleParams {
    VehicleParams::load(&root().join(uuv_dynamics::DEFAULT_VEHICLE_PATH)).unwrap()
}

/// The vehicle at (0, 400) heading north; the target `dist` m away at relative `bearing_deg`.
fn obs(ranges: &[f32; BEAM_COUNT], bearing_deg: f64, dist: f64) -> Observation<'_> {
    let b = bearing_deg.to_radians();
    Observation {
        cycle: 0,
        time_s: 0.0,
        pose: Pose { x_m: 0.0, y_m: 400.0, psi_rad: 0.0 },
        speed_mps: CRUISE,
        ranges_m: ranges,
        target_x_m: dist * b.cos(),
        target_y_m: 400.0 + dist * b.sin(),
    }
}

fn beam_at_deg(deg: f64) -> usize {
    (0..BEAM_COUNT)
        .min_by(|&a, &b| {
            let da = (beam_bearing_rad(a).to_degrees() - deg).abs();
            let db = (beam_bearing_rad(b).to_degrees() - deg).abs();
            da.total_cmp(&db)
        })
        .unwrap()
}

/// A flat wall across the whole swath, `dist` m ahead.
fn flat_wall(dist: f64) -> [f32; BEAM_COUNT] {
    std::array::from_fn(|i| (dist / beam_bearing_rad(i).cos()).min(120.0) as f32)
}

/// Fixed test parameters (independent of the tuned defaults), so the numbers in the comments
/// hold: window 60 m, enlargement 2.65 + 5 m, thresholds 1 / 2.
fn vfh_cfg() -> VfhConfig {
    VfhConfig {
        window_m: 60.0,
        safety_distance_m: 5.0,
        threshold_low: 1.0,
        threshold_high: 2.0,
        ..VfhConfig::default()
    }
}

/// Fixed test parameters: every return within 40 m of clearance repels.
fn apf_cfg() -> ApfConfig {
    ApfConfig {
        repulsion_gain: 400.0,
        influence_m: 40.0,
        safety_distance_m: 3.0,
        ..ApfConfig::default()
    }
}

fn vfh(cfg: VfhConfig) -> VfhPlus {
    VfhPlus::new(cfg, &vehicle(), CRUISE).unwrap()
}

fn apf(cfg: ApfConfig) -> PotentialField {
    PotentialField::new(cfg, &vehicle(), CRUISE).unwrap()
}

#[test]
fn vfh_goes_straight_at_the_target_in_open_water() {
    let open = [120.0f32; BEAM_COUNT];
    let mut p = vfh(VfhConfig::default());
    for bearing in [0.0, 10.0, -25.0] {
        let c = p.decide(&obs(&open, bearing, 800.0));
        assert!((c.yaw_delta_rad - f64::to_radians(bearing)).abs() < 1e-9, "{bearing}: {c:?}");
        assert_eq!(c.speed_mps, CRUISE);
    }
    // A target behind: the turn is at the limit, towards it.
    let c = p.decide(&obs(&open, 120.0, 800.0));
    assert!((c.yaw_delta_rad - 45f64.to_radians()).abs() < 1e-9, "{c:?}");
}

#[test]
fn vfh_turns_away_from_a_wall_ahead_towards_the_open_side() {
    // Wall 30 m away from beam 20 (-29 deg) to the starboard edge; the port side is open.
    let mut wall = [120.0f32; BEAM_COUNT];
    for r in wall.iter_mut().skip(20) {
        *r = 30.0;
    }
    let mut p = vfh(vfh_cfg());
    let c = p.decide(&obs(&wall, 0.0, 800.0));
    assert!(c.yaw_delta_rad < -20f64.to_radians(), "turns to port: {c:?}");
    assert_eq!(p.no_opening_decisions(), 0, "through the opening, not the no-opening turn");
    assert!(c.speed_mps < CRUISE, "slows down with the wall ahead: {c:?}");
    // The mirror image turns to starboard.
    let mirror: [f32; BEAM_COUNT] = std::array::from_fn(|i| wall[BEAM_COUNT - 1 - i]);
    let mut p = vfh(vfh_cfg());
    let c = p.decide(&obs(&mirror, 0.0, 800.0));
    assert!(c.yaw_delta_rad > 20f64.to_radians(), "turns to starboard: {c:?}");
}

#[test]
fn vfh_hysteresis_keeps_a_sector_between_the_thresholds_as_it_was() {
    let cfg = vfh_cfg();
    // Returns at 30 m add 1 - (30/60)^2 = 0.75 each to beam 40's sector.
    let returns = |beams: std::ops::Range<usize>| {
        let mut s = [120.0f32; BEAM_COUNT];
        for i in beams {
            s[i] = 30.0;
        }
        s
    };
    let (high, middle, low) = (returns(38..43), returns(39..41), returns(40..41));
    let mut p = vfh(cfg.clone());
    p.decide(&obs(&middle, 0.0, 800.0));
    let h = p.polar_histogram()[40];
    assert!(h > 1.0 && h < 2.0, "density between the thresholds: {h}");
    assert!(!p.binary_histogram()[40], "fresh: a sector between the thresholds is free");
    p.decide(&obs(&high, 0.0, 800.0));
    assert!(p.polar_histogram()[40] > 2.0 && p.binary_histogram()[40]);
    p.decide(&obs(&middle, 0.0, 800.0));
    assert!(p.binary_histogram()[40], "blocked before: stays blocked between the thresholds");
    p.decide(&obs(&low, 0.0, 800.0));
    assert!(!p.binary_histogram()[40], "below the low threshold: free");
    p.decide(&obs(&middle, 0.0, 800.0));
    assert!(!p.binary_histogram()[40], "free before: stays free between the thresholds");
    // reset() forgets the previous histogram.
    p.decide(&obs(&high, 0.0, 800.0));
    p.reset();
    p.decide(&obs(&middle, 0.0, 800.0));
    assert!(!p.binary_histogram()[40]);
}

#[test]
fn vfh_hysteresis_memory_is_kept_in_the_world_frame() {
    let cfg = vfh_cfg();
    let mut high = [120.0f32; BEAM_COUNT];
    let mut middle = [120.0f32; BEAM_COUNT];
    for i in 38..43 {
        high[i] = 30.0;
    }
    // After a 15 deg turn to starboard the same obstacle lies 10 beams further to port.
    for i in 29..31 {
        middle[i] = 30.0;
    }
    let mut p = vfh(cfg);
    p.decide(&obs(&high, 0.0, 800.0));
    let mut o = obs(&middle, 0.0, 800.0);
    o.pose.psi_rad = 15f64.to_radians();
    p.decide(&o);
    assert!(p.binary_histogram()[30], "the sector that looked at the blocked place stays blocked");
}

#[test]
fn vfh_masking_forbids_directions_behind_the_turning_circle() {
    let cfg = VfhConfig {
        threshold_low: 0.3,
        threshold_high: 0.5,
        turning_radius_m: Some(18.8),
        ..vfh_cfg()
    };
    // One return 25 m away at 30.75 deg to starboard, inside the right turning circle
    // (+ hull + safety): every direction beyond it is out of reach.
    let mut s = [120.0f32; BEAM_COUNT];
    let i = beam_at_deg(30.75);
    s[i] = 25.0;
    let mut p = vfh(cfg.clone());
    assert_eq!(p.turning_radius_m(), 18.8);
    p.decide(&obs(&s, 55.0, 800.0));
    let (b, m) = (p.binary_histogram(), p.masked_histogram());
    let beyond: Vec<usize> = (i + 1..BEAM_COUNT).filter(|&k| !b[k]).collect();
    assert!(!beyond.is_empty(), "the enlarged return leaves the outer sectors free in H_b");
    assert!(beyond.iter().all(|&k| m[k]), "but the turning circle masks them");
    assert!((0..BEAM_COUNT).filter(|&k| beam_bearing_rad(k) < 0.0).all(|k| !m[k]));
    // With a tight turning circle the same return masks nothing beyond its enlargement.
    let mut p = vfh(VfhConfig { turning_radius_m: Some(1.0), ..cfg });
    p.decide(&obs(&s, 55.0, 800.0));
    assert_eq!(p.binary_histogram(), p.masked_histogram());
    assert!(!p.masked_histogram()[BEAM_COUNT - 1]);
}

#[test]
fn vfh_turning_radius_comes_from_the_vehicle() {
    let p = vfh(VfhConfig::default());
    // docs/vehicle-model.md: the controlled turn of the NPS AUV at 8 kn has radius 18.8 m.
    assert!((p.turning_radius_m() - 18.8).abs() < 0.2, "{}", p.turning_radius_m());
}

#[test]
fn apf_is_pulled_to_the_target_in_open_water() {
    let open = [120.0f32; BEAM_COUNT];
    let mut p = apf(apf_cfg());
    for bearing in [0.0, 20.0, -30.0] {
        let c = p.decide(&obs(&open, bearing, 800.0));
        assert!((c.yaw_delta_rad - f64::to_radians(bearing)).abs() < 1e-9, "{bearing}: {c:?}");
        assert_eq!(c.speed_mps, CRUISE);
    }
}

#[test]
fn apf_is_pushed_away_from_a_close_return() {
    let mut s = [120.0f32; BEAM_COUNT];
    for i in beam_at_deg(5.0)..beam_at_deg(20.0) {
        s[i] = 15.0;
    }
    let mut p = apf(apf_cfg());
    let c = p.decide(&obs(&s, 0.0, 800.0));
    assert!(c.yaw_delta_rad < -5f64.to_radians(), "pushed to port: {c:?}");
    assert!(c.speed_mps < CRUISE, "slows near the return: {c:?}");
    // Beyond the influence distance the same return does nothing.
    let far: [f32; BEAM_COUNT] = std::array::from_fn(|i| if s[i] < 120.0 { 60.0 } else { 120.0 });
    let c = apf(apf_cfg()).decide(&obs(&far, 0.0, 800.0));
    assert_eq!(c.yaw_delta_rad, 0.0);
}

#[test]
fn apf_escape_fires_in_a_symmetric_local_minimum() {
    let cfg = ApfConfig { stall_decisions: 5, ..apf_cfg() };
    let wall = flat_wall(15.0);
    let mut p = apf(cfg);
    // The wall's push balances the pull straight back: the field gives no side.
    for k in 0..5 {
        let c = p.decide(&obs(&wall, 0.0, 500.0));
        assert!(c.yaw_delta_rad.abs() < 1f64.to_radians(), "decision {k}: {c:?}");
        assert!(!p.escape_active(), "decision {k}");
    }
    // No progress for 5 decisions: the sub-goal abeam takes over and the vehicle turns away.
    let c = p.decide(&obs(&wall, 0.0, 500.0));
    assert!(p.escape_active() && p.escapes() == 1);
    assert!(c.yaw_delta_rad.abs() > 40f64.to_radians(), "{c:?}");
    // After the escape's budget the target is the goal again.
    for _ in 0..ApfConfig::default().escape_max_decisions {
        p.decide(&obs(&wall, 0.0, 500.0));
    }
    assert!(!p.escape_active());
    // Without the escape (a stall limit never reached) it stays put.
    let mut p = apf(ApfConfig { stall_decisions: u32::MAX, ..apf_cfg() });
    for _ in 0..50 {
        assert!(p.decide(&obs(&wall, 0.0, 500.0)).yaw_delta_rad.abs() < 1f64.to_radians());
    }
    assert_eq!(p.escapes(), 0);
}

#[test]
fn bad_input_is_counted_and_never_panics() {
    let mut s = [80.0f32; BEAM_COUNT];
    s[3] = f32::NAN;
    s[10] = f32::INFINITY;
    s[20] = f32::NEG_INFINITY;
    s[30] = -5.0;
    let v = vehicle();
    for name in ["vfh", "apf"] {
        let mut p = classical_by_name(name, &v, CRUISE, None).unwrap();
        let c = p.decide(&obs(&s, 0.0, 800.0));
        assert!(c.yaw_delta_rad.is_finite() && c.speed_mps.is_finite(), "{name}: {c:?}");
        assert_eq!(p.rejected_inputs(), 4, "{name}");
        let mut o = obs(&s, 0.0, 800.0);
        o.pose.psi_rad = f64::NAN;
        o.target_x_m = f64::INFINITY;
        let c = p.decide(&o);
        assert!(c.yaw_delta_rad.is_finite() && c.speed_mps.is_finite(), "{name}: {c:?}");
        assert_eq!(p.rejected_inputs(), 9, "{name}: 4 beams + the target");
        let nan = [f32::NAN; BEAM_COUNT];
        let c = p.decide(&obs(&nan, 0.0, 800.0));
        assert!(c.yaw_delta_rad.is_finite() && c.speed_mps >= 0.0, "{name}: {c:?}");
    }
}

#[test]
fn default_parameters_equal_the_committed_files() {
    assert_eq!(VfhConfig::load(&root().join(DEFAULT_VFH_PATH)).unwrap(), VfhConfig::default());
    assert_eq!(ApfConfig::load(&root().join(DEFAULT_APF_PATH)).unwrap(), ApfConfig::default());
    let v = vehicle();
    for (name, file) in [("vfh", DEFAULT_VFH_PATH), ("apf", DEFAULT_APF_PATH)] {
        assert!(classical_by_name(name, &v, CRUISE, Some(&root().join(file))).is_ok());
    }
}

#[test]
fn parameter_errors_name_the_file_and_the_field() {
    let e = VfhConfig::from_toml_str("window_m = 60.0\nwindwo_m = 1.0\n", "v.toml").unwrap_err();
    assert!(matches!(e, ParamsError::Parse { .. }), "{e:?}");
    assert!(e.to_string().contains("v.toml") && e.to_string().contains("windwo_m"), "{e}");
    for (text, field) in [
        ("window_m = nan\n", "window_m"),
        ("safety_distance_m = -1.0\n", "safety_distance_m"),
        ("threshold_low = 3.0\nthreshold_high = 2.0\n", "threshold_low"),
        ("wide_opening_sectors = 1\n", "wide_opening_sectors"),
        ("turning_radius_m = -4.0\n", "turning_radius_m"),
        ("max_yaw_delta_deg = inf\n", "max_yaw_delta_deg"),
    ] {
        let e = VfhConfig::from_toml_str(text, "v.toml").unwrap_err();
        assert!(
            matches!(&e, ParamsError::Invalid { field: f, .. } if *f == field),
            "{text}: {e:?}"
        );
        assert!(e.to_string().contains("v.toml") && e.to_string().contains(field), "{e}");
    }
    for (text, field) in [
        ("repulsion_gain = -1.0\n", "repulsion_gain"),
        ("influence_m = nan\n", "influence_m"),
        ("min_distance_m = 150.0\n", "min_distance_m"),
        ("stall_decisions = 0\n", "stall_decisions"),
    ] {
        let e = ApfConfig::from_toml_str(text, "a.toml").unwrap_err();
        assert!(
            matches!(&e, ParamsError::Invalid { field: f, .. } if *f == field),
            "{text}: {e:?}"
        );
    }
    let e = ApfConfig::from_toml_str("stall_decisions = -3\n", "a.toml").unwrap_err();
    assert!(e.to_string().contains("stall_decisions"), "{e}");
    // Through the one constructor: a missing file names itself.
    let e = classical_by_name("vfh", &vehicle(), CRUISE, Some(Path::new("no/such/vfh.toml")))
        .err()
        .unwrap();
    assert!(matches!(e, PolicyError::Params(ParamsError::Read { .. })), "{e:?}");
    assert!(e.to_string().contains("no/such/vfh.toml"), "{e}");
}
