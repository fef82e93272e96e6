//! Coasting and deletion: occlusion behind a nearer obstacle, leaving the swath, misses in view.

mod common;

use common::{EIGHT_KNOTS, north_pose, rect, run, scenario};
use shared_types::{BEAM_COUNT, MAX_RANGE_M, Pose};
use uuv_tracker::{TrackStatus, Tracker, TrackerConfig};

#[test]
fn occluded_track_coasts_and_keeps_its_id_when_it_reappears() {
    // Static 10 x 30 m block 45 m ahead; a 20 x 20 m block 80 m ahead crossing east at 8 kn
    // passes behind it. Its shadow is ~53 m wide at the mover's range, so the mover is wholly
    // hidden for several scans (while it is partly hidden its uncut end updates the track).
    let s = scenario(&format!(
        "{}{}",
        rect([150.0, 400.0], [10.0, 30.0], 0.0, [0.0, 0.0]),
        rect([180.0, 330.0], [20.0, 20.0], 0.0, [0.0, EIGHT_KNOTS])
    ));
    let mut mover_ids = Vec::new();
    let mut coasted = false;
    run(
        &s,
        TrackerConfig::default(),
        36,
        |t| north_pose(0.0, t),
        |k, world, set| {
            let c = world.obstacle_centroid(1);
            let near = set
                .tracks()
                .iter()
                .filter(|t| t.is_confirmed() && (t.x_m - c[0]).hypot(t.y_m - c[1]) < 20.0)
                .min_by(|a, b| {
                    let d = |t: &&uuv_tracker::TrackEstimate| (t.x_m - c[0]).hypot(t.y_m - c[1]);
                    d(a).total_cmp(&d(b))
                });
            if let Some(t) = near {
                coasted |= t.status_kind() == Some(TrackStatus::Coasting);
                println!(
                    "scan {:2}: mover y {:6.1}, track {} status {} v ({:5.2}, {:5.2}) since update {}",
                    k + 1,
                    c[1],
                    t.id,
                    t.status,
                    t.vx_mps,
                    t.vy_mps,
                    t.time_since_update_s
                );
                mover_ids.push((k, t.id, t.time_since_update_s));
            } else {
                println!("scan {:2}: mover y {:6.1}, no confirmed track near it", k + 1, c[1]);
            }
        },
    );
    assert!(coasted, "the mover's track coasted while hidden");
    let first = mover_ids.first().expect("mover tracked").1;
    assert!(mover_ids.iter().all(|m| m.1 == first), "one id throughout: {mover_ids:?}");
    let longest = mover_ids.iter().map(|m| m.2).fold(0.0, f64::max);
    let last = mover_ids.last().unwrap();
    println!(
        "FIGURE occlusion: longest coast {longest} s, same id {first} until scan {}",
        last.0 + 1
    );
    assert!(longest >= 3.0, "it was hidden for a while");
    let coast_end = mover_ids.iter().position(|m| m.2 == longest).unwrap();
    assert!(
        mover_ids[coast_end..].iter().any(|m| m.2 == 0.0),
        "updated again after reappearing: {mover_ids:?}"
    );
}

#[test]
fn track_leaving_the_swath_coasts_then_is_deleted_after_max_coast() {
    // 20 x 20 m block 50 m ahead, crossing east at 8 kn: leaves the +60 deg edge after ~20 s.
    let s = scenario(&rect([150.0, 370.0], [20.0, 20.0], 0.0, [0.0, EIGHT_KNOTS]));
    let cfg = TrackerConfig::default();
    let max_coast = cfg.max_coast_s;
    let mut id = None;
    let mut last_seen = None;
    let mut coasting_from = None;
    let tracker = run(
        &s,
        cfg,
        50,
        |t| north_pose(0.0, t),
        |k, _, set| {
            let confirmed: Vec<_> = set.confirmed().collect();
            if let Some(t) = confirmed.first() {
                id.get_or_insert(t.id);
                assert_eq!(Some(t.id), id, "one track");
                if t.status_kind() == Some(TrackStatus::Coasting) && t.time_since_update_s > 0.0 {
                    coasting_from.get_or_insert(k);
                }
                last_seen = Some((k, t.time_since_update_s));
            }
        },
    );
    let (k, since) = last_seen.expect("tracked");
    println!(
        "FIGURE leaving the swath: coasting from scan {:?}, last reported at scan {} with {since} s \
         since its update (max_coast_s {max_coast})",
        coasting_from.map(|c| c + 1),
        k + 1
    );
    assert!(coasting_from.is_some(), "it coasted");
    assert!(since <= max_coast && since >= max_coast - 1.0, "kept for max_coast_s, then deleted");
    assert!(k < 49, "deleted before the end of the run");
    assert_eq!(tracker.tracks().count, 0);
}

#[test]
fn track_missed_inside_the_swath_is_deleted_after_delete_misses() {
    let cfg = TrackerConfig::default();
    let k_misses = cfg.delete_misses as usize;
    let mut tracker = Tracker::new(cfg).unwrap();
    let pose = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 0.0 };
    let mut seen = [MAX_RANGE_M; BEAM_COUNT];
    seen[36..44].fill(50.0);
    let empty = [MAX_RANGE_M; BEAM_COUNT];
    let mut t = 0.0;
    for _ in 0..12 {
        tracker.update(t, pose, &seen).unwrap();
        t += 1.0;
    }
    let id = tracker.tracks().confirmed().next().expect("confirmed").id;
    for miss in 1..=k_misses {
        let set = tracker.update(t, pose, &empty).unwrap();
        t += 1.0;
        if miss < k_misses {
            let tr = set.get(id).expect("still there");
            assert_eq!(
                (tr.misses as usize, tr.status_kind()),
                (miss, Some(TrackStatus::Confirmed))
            );
        } else {
            assert!(set.get(id).is_none(), "deleted after {k_misses} misses in view");
        }
    }
    // A new track for the same object gets a new id.
    for _ in 0..12 {
        tracker.update(t, pose, &seen).unwrap();
        t += 1.0;
    }
    assert!(tracker.tracks().confirmed().all(|tr| tr.id > id));
}
