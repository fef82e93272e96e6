//! Bad input: rejected beams are counted and ignored, bad times and poses are errors.

use shared_types::{BEAM_COUNT, MAX_RANGE_M, Pose};
use uuv_tracker::{Tracker, TrackerConfig, UpdateError};

const POSE: Pose = Pose { x_m: 100.0, y_m: 400.0, psi_rad: 0.2 };

fn object_scan() -> [f32; BEAM_COUNT] {
    let mut s = [MAX_RANGE_M; BEAM_COUNT];
    s[30..40].fill(60.0);
    s
}

#[test]
fn nan_inf_and_negative_ranges_are_counted_and_ignored() {
    let mut clean = Tracker::new(TrackerConfig::default()).unwrap();
    let mut dirty = Tracker::new(TrackerConfig::default()).unwrap();
    let mut bad = object_scan();
    for (i, v) in
        [(0, f32::NAN), (5, f32::INFINITY), (10, f32::NEG_INFINITY), (70, -3.0), (75, 1e9)]
    {
        bad[i] = v;
    }
    for k in 0..10 {
        let t = k as f64;
        let a = *clean.update(t, POSE, &object_scan()).unwrap();
        let b = *dirty.update(t, POSE, &bad).unwrap();
        assert_eq!(b.rejected_beams, 5);
        assert_eq!(b.rejected_beams_total, 5 * (k + 1));
        // The bad beams are away from the object: the tracks are identical.
        assert_eq!(a.tracks, b.tracks);
    }
    let all_nan = [f32::NAN; BEAM_COUNT];
    let set = dirty.update(10.0, POSE, &all_nan).unwrap();
    assert_eq!(set.rejected_beams, BEAM_COUNT as u32);
    assert_eq!(set.clusters, 0);
    let tr = set.tracks()[0];
    assert!(tr.is_confirmed(), "a blinded sonar occludes: the track coasts, it is not missed");
    assert!([tr.x_m, tr.y_m, tr.vx_mps, tr.vy_mps].iter().all(|v| v.is_finite()));
}

#[test]
fn time_going_backwards_or_not_finite_is_an_error_and_changes_nothing() {
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    for k in 0..5 {
        tracker.update(k as f64, POSE, &object_scan()).unwrap();
    }
    let before = *tracker.tracks();
    let e = tracker.update(3.0, POSE, &object_scan()).unwrap_err();
    assert_eq!(e, UpdateError::TimeNotIncreasing { time_s: 3.0, previous_s: 4.0 });
    assert_eq!(e.to_string(), "tracker: scan time 3 s is not after the previous scan at 4 s");
    assert!(tracker.update(4.0, POSE, &object_scan()).is_err(), "equal time");
    assert!(matches!(
        tracker.update(f64::NAN, POSE, &object_scan()),
        Err(UpdateError::NonFiniteTime { .. })
    ));
    assert!(tracker.update(f64::INFINITY, POSE, &object_scan()).is_err());
    let bad_pose = Pose { psi_rad: f64::NAN, ..POSE };
    assert!(matches!(
        tracker.update(5.0, bad_pose, &object_scan()),
        Err(UpdateError::NonFinitePose { .. })
    ));
    assert_eq!(*tracker.tracks(), before, "state unchanged by rejected scans");
    tracker.update(5.0, POSE, &object_scan()).unwrap();
}
