//! Velocity accuracy on obstacles crossing the swath at 8 kn (figures quoted in
//! docs/tracker.md: `cargo test -p uuv-tracker --test moving -- --nocapture`).

mod common;

use common::{EIGHT_KNOTS, nearest, north_pose, rect, run, scenario, velocity_error};
use uuv_tracker::TrackerConfig;

/// Per scan: (time, velocity error of the track nearest the truth, its status code,
/// distance from the track to the true centroid, velocity sigma).
type Row = (usize, Option<(f64, u32, f64, f64, u32)>);

fn crossing(obstacle: &str, vehicle_speed: f64, scans: usize) -> Vec<Row> {
    let s = scenario(obstacle);
    let mut rows = Vec::new();
    run(
        &s,
        TrackerConfig::default(),
        scans,
        |t| north_pose(vehicle_speed, t),
        |k, world, set| {
            let truth_p = world.obstacle_centroid(0);
            let truth_v = world.obstacle_velocity(0);
            let r = world.obstacle_bounding_radius(0);
            let row = nearest(set, truth_p, r + 5.0).map(|t| {
                let d = (t.x_m - truth_p[0]).hypot(t.y_m - truth_p[1]);
                let sv = t.velocity_sigma_mps();
                (velocity_error(&t, truth_v), t.status, d, sv[0].hypot(sv[1]), t.id)
            });
            rows.push((k, row));
        },
    );
    rows
}

fn print(title: &str, rows: &[Row]) {
    println!("{title}");
    println!("  scan  status  id  |v err| m/s  sigma_v m/s  |p - centroid| m");
    for (k, r) in rows {
        match r {
            Some((e, st, d, sv, id)) => {
                println!("  {:4}  {st:6}  {id:2}  {e:11.3}  {sv:11.3}  {d:16.2}", k + 1)
            }
            None => println!("  {:4}  (no track)", k + 1),
        }
    }
}

fn error_after(rows: &[Row], scans: usize) -> f64 {
    rows[scans - 1].1.expect("a track on the obstacle").0
}

/// 20 m x 20 m block 70 m ahead, 60 m to port, crossing east at 8 kn: its east face reaches
/// the vehicle's line after 12 s, so the first 10 scans see the same two faces.
fn crossing_block() -> String {
    rect([170.0, 340.0], [20.0, 20.0], 0.0, [0.0, EIGHT_KNOTS])
}

#[test]
fn crossing_block_static_vehicle_velocity_within_half_a_metre_per_second_after_5_scans() {
    let rows = crossing(&crossing_block(), 0.0, 30);
    print("crossing 20x20 block at 8 kn, vehicle static:", &rows);
    let e5 = error_after(&rows, 5);
    println!("FIGURE static-vehicle |v err| after 5 scans: {e5:.3} m/s");
    assert!(e5 < 0.5, "velocity error after 5 scans {e5}");
    // The same id throughout the first 10 scans.
    let ids: Vec<u32> = rows[2..10].iter().filter_map(|r| r.1.map(|x| x.4)).collect();
    assert_eq!(ids.len(), 8);
    assert!(ids.iter().all(|&i| i == ids[0]), "{ids:?}");
}

#[test]
fn crossing_block_moving_vehicle_velocity_within_half_a_metre_per_second_after_5_scans() {
    let rows = crossing(&crossing_block(), EIGHT_KNOTS, 20);
    print("crossing 20x20 block at 8 kn, vehicle north at 8 kn:", &rows);
    let e5 = error_after(&rows, 5);
    println!("FIGURE moving-vehicle |v err| after 5 scans: {e5:.3} m/s");
    assert!(e5 < 0.5, "velocity error after 5 scans {e5}");
}

#[test]
fn large_rotated_rectangle_is_tracked_with_a_noisier_velocity() {
    // 25 m x 60 m at 30 deg, 90 m ahead, crossing west to east at 8 kn: several faces come
    // into and out of view, and the visible-surface centroid moves on the body.
    let ob = rect([190.0, 330.0], [25.0, 60.0], 30.0, [0.0, EIGHT_KNOTS]);
    let rows = crossing(&ob, 0.0, 40);
    print("crossing 25x60 rectangle rotated 30 deg at 8 kn, vehicle static:", &rows);
    // Its long face runs beyond the 120 m range for the first scans: the cluster is truncated
    // and starts no track until the whole face is in range.
    let first = rows.iter().position(|r| r.1.is_some()).expect("tracked at some scan");
    let errs: Vec<f64> = rows[first + 4..].iter().filter_map(|r| r.1.map(|x| x.0)).collect();
    let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
    let max = errs.iter().copied().fold(0.0, f64::max);
    println!(
        "FIGURE rotated 25x60: tracked from scan {}; |v err| after 5 scans of track {:.3} m/s; \
         from then on mean {mean:.3}, max {max:.3} m/s over {} scans",
        first + 1,
        rows[first + 4].1.map_or(f64::NAN, |x| x.0),
        errs.len()
    );
    assert!(errs.len() >= 10, "tracked for at least 10 scans");
    assert!(mean < 1.0, "mean velocity error {mean}");
}

/// A 20 m x 20 m block closing in from outside the port swath edge at 8 kn: 60 m from the
/// static vehicle at -75 deg, moving east. While it straddles the edge its clusters are cut at
/// beam 0; the track follows their uncut (starboard) end, so it is confirmed with a good
/// velocity before the block is wholly inside the swath. (Without end tracking no track started
/// until then.)
#[test]
fn block_closing_in_across_the_swath_edge_is_tracked_while_it_straddles_it() {
    use shared_types::BEAM_COUNT;
    use uuv_sonar::{Sonar, SonarConfig, World};
    use uuv_tracker::Tracker;

    let b = (-75f64).to_radians();
    let s = scenario(&rect(
        [100.0 + 60.0 * b.cos(), 400.0 + 60.0 * b.sin()],
        [20.0, 20.0],
        0.0,
        [0.0, EIGHT_KNOTS],
    ));
    let mut world = World::new(&s);
    let sonar = Sonar::new(SonarConfig::default(), 0);
    let mut tracker = Tracker::new(TrackerConfig::default()).expect("config");
    let mut ranges = [0.0f32; BEAM_COUNT];
    // Per scan: the block seen at all, seen cut by the port edge, the confirmed track's error.
    let mut rows = Vec::new();
    for k in 0..20 {
        let t = k as f64;
        world.set_time(t);
        let p = north_pose(0.0, t);
        sonar.scan(&world, p, k, &mut ranges);
        let set = tracker.update(t, p, &ranges).expect("update");
        let truth_p = world.obstacle_centroid(0);
        let track = nearest(set, truth_p, 25.0).filter(|t| t.is_confirmed());
        let err = track.map(|t| velocity_error(&t, world.obstacle_velocity(0)));
        let clusters = tracker.segmentation().clusters();
        let seen = !clusters.is_empty();
        let straddling = clusters.iter().any(|c| c.first_beam == 0);
        println!(
            "scan {:2}: seen {seen:5} straddling the edge {straddling:5} confirmed |v err| {err:?}",
            k + 1
        );
        rows.push((seen, straddling, err));
    }
    let first_seen = rows.iter().position(|r| r.0).expect("the block comes into view");
    let inside = rows.iter().position(|r| r.0 && !r.1).expect("it gets wholly inside");
    let confirmed = rows.iter().position(|r| r.2.is_some()).expect("it is tracked");
    println!(
        "FIGURE edge crossing: seen from scan {}, wholly inside from scan {}, confirmed from \
         scan {} with |v err| {:.3} m/s; at the first wholly-inside scan {:?}",
        first_seen + 1,
        inside + 1,
        confirmed + 1,
        rows[confirmed].2.unwrap_or(f64::NAN),
        rows[inside].2
    );
    assert!(inside >= first_seen + 4, "the test geometry straddles the edge for a while");
    assert!(confirmed < inside, "confirmed while straddling the edge");
    let e = rows[inside].2.expect("confirmed when wholly inside");
    assert!(e < 0.5, "velocity error {e} m/s when it gets wholly inside");
}

/// A 20 m x 20 m block on a collision course from just outside the starboard swath edge: both
/// move at 8 kn, the vehicle north, the block so that its bearing stays at 66 deg while the
/// range closes (constant bearing, decreasing range: the geometry of most of the space-time
/// teacher's 8 kn collisions, docs/tracker.md, "The swath edge"). Only its near corner
/// reaches the edge beam, on one beam, scan after scan. With the default
/// `edge_min_cluster_beams` (2) that single return is dropped and no track ever starts; with 1
/// it starts an end track on the corner, whose velocity is the block's.
#[test]
fn block_closing_on_a_steady_bearing_outside_the_swath_is_tracked_on_the_edge_beam() {
    // Meeting point 200 m ahead after T s; the block starts where the isosceles triangle of
    // the two equal-speed tracks puts it at a 66 deg bearing.
    let (v, t_meet) = (EIGHT_KNOTS, 200.0 / EIGHT_KNOTS);
    let bearing = 66f64.to_radians();
    let course_from_meet = std::f64::consts::PI - (std::f64::consts::PI - 2.0 * bearing);
    let meet = [100.0 + v * t_meet, 400.0];
    let start = [
        meet[0] + v * t_meet * course_from_meet.cos(),
        meet[1] + v * t_meet * course_from_meet.sin(),
    ];
    let vel = [-v * course_from_meet.cos(), -v * course_from_meet.sin()];
    let s = scenario(&rect(start, [20.0, 20.0], 0.0, vel));
    let scans = 40usize;
    let follow = |cfg: TrackerConfig| {
        let mut rows = Vec::new();
        run(
            &s,
            cfg,
            scans,
            |t| north_pose(v, t),
            |k, world, set| {
                let c = world.obstacle_centroid(0);
                let t = nearest(set, c, 20.0);
                rows.push((k, t.map(|t| velocity_error(&t, vel)), t.map(|t| t.hits)));
            },
        );
        rows
    };
    let default = follow(TrackerConfig::default());
    let edge = follow(TrackerConfig { edge_min_cluster_beams: 1, ..TrackerConfig::default() });
    for (d, e) in default.iter().zip(&edge) {
        println!("scan {:2}: default {:?}, edge 1 {:?}", d.0 + 1, d.1, e.1);
    }
    let first = |rows: &[(usize, Option<f64>, Option<u32>)], within: f64| {
        rows.iter().position(|r| r.1.is_some_and(|e| e < within))
    };
    let (d_any, e_any) = (first(&default, f64::INFINITY), first(&edge, f64::INFINITY));
    let (d_good, e_good) = (first(&default, 0.5), first(&edge, 0.5));
    println!(
        "FIGURE steady bearing at the edge: a track from scan {:?} (default) / {:?} (edge 1), \
         |v err| < 0.5 m/s from scan {:?} / {:?} of {scans}",
        d_any.map(|k| k + 1),
        e_any.map(|k| k + 1),
        d_good.map(|k| k + 1),
        e_good.map(|k| k + 1)
    );
    let (d_any, e_any) = (d_any.expect("default: tracked once wide"), e_any.expect("edge 1"));
    let (d_good, e_good) = (d_good.expect("default settles"), e_good.expect("edge 1 settles"));
    assert!(e_any + 4 <= d_any, "edge 1 starts a track while only the edge beam sees the block");
    assert!(e_good + 4 <= d_good, "and has its velocity (< 0.5 m/s) scans earlier");
    assert!(edge[d_any].1.unwrap() < 0.5, "when the default's track starts, edge 1's is good");
    // Once good, edge 1's track stays good to the end.
    let worst = edge[e_good..].iter().map(|r| r.1.unwrap_or(f64::INFINITY)).fold(0.0, f64::max);
    assert!(worst < 1.0, "edge 1 velocity error up to {worst} m/s after settling");
}
