//! Properties: any ranges (NaN, infinities, negatives, anything) never put NaN in a track and
//! never exceed MAX_TRACKS; the run is deterministic.

use proptest::prelude::*;
use shared_types::{BEAM_COUNT, Pose};
use uuv_tracker::{MAX_TRACKS, ObstacleTracks, Tracker, TrackerConfig};

fn any_range() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => 0.0f32..120.0,
        2 => Just(120.0f32),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => -50.0f32..0.0,
        1 => any::<f32>(),
    ]
}

fn run(scans: &[(Vec<f32>, f64, [f64; 3])]) -> Vec<ObstacleTracks> {
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    let mut t = 0.0;
    let mut out = Vec::new();
    for (ranges, dt, p) in scans {
        t += dt;
        let r: [f32; BEAM_COUNT] = ranges.as_slice().try_into().unwrap();
        let pose = Pose { x_m: p[0], y_m: p[1], psi_rad: p[2] };
        out.push(*tracker.update(t, pose, &r).unwrap());
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn random_scans_give_finite_bounded_deterministic_tracks(
        scans in prop::collection::vec(
            (
                prop::collection::vec(any_range(), BEAM_COUNT),
                0.05f64..5.0,
                (-1e3f64..1e3, -1e3f64..1e3, -10.0f64..10.0).prop_map(|(x, y, p)| [x, y, p]),
            ),
            1..25,
        )
    ) {
        let a = run(&scans);
        for set in &a {
            prop_assert!(set.count as usize <= MAX_TRACKS);
            for t in set.tracks() {
                let fields = [t.x_m, t.y_m, t.vx_mps, t.vy_mps, t.age_s, t.time_since_update_s,
                    t.extent_m, t.radius_m];
                prop_assert!(fields.iter().all(|v| v.is_finite()), "{t:?}");
                prop_assert!(t.covariance.iter().flatten().all(|v| v.is_finite()), "{t:?}");
                prop_assert!(t.status_kind().is_some() && t.id > 0);
            }
        }
        prop_assert_eq!(a, run(&scans));
    }
}
