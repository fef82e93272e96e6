//! Tracks that hold at the swath edge and through occlusion (issue 26, item 3), on generated
//! motion: the project's sonar (`uuv_sonar`) scans worlds of moving rectangles from the pose
//! of the mission vehicle, flown as the lab's missions fly it (3-DOF dynamics and the 10 Hz
//! controller, 8 kn, 1 Hz decisions; `common::fly`). Which beams returned from which
//! rectangle is ground truth from the same sonar (`common::beams_on_obstacle`). The
//! assertions are on the tracker's outputs (velocity error per scan, track ids) with the
//! shipped setting `services/tracker/robust.toml`; the default configuration (today's
//! tracker, kept for the committed models) is run beside it and its figures printed.
//! `cargo test -p uuv-tracker --test truncation -- --nocapture` prints the tables and the
//! `FIGURE` lines quoted in docs/tracker.md.

mod common;

use common::{Decision, EIGHT_KNOTS, beams_on_obstacle, fly, rect, robust, scenario};
use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::Scenario;
use uuv_tracker::{TrackEstimate, TrackerConfig};

/// One scan of a run, as seen by the tests.
#[derive(Debug, Clone)]
struct Row {
    k: usize,
    heading_deg: f64,
    /// Bearing of the rectangle's centroid from the vehicle, degrees (negative to port).
    bearing_deg: f64,
    /// Beams that returned from the rectangle (ground truth).
    beams: Vec<usize>,
    /// The rectangle's outline is cut: it reaches a swath edge beam, or a beam next to the
    /// ones it returned on holds a nearer return (another obstacle in front of it).
    cut: bool,
    /// Tracks whose position lies within the rectangle's bounding radius + 10 m of its
    /// centroid, and nearer to it than to any other obstacle's centroid.
    near: Vec<TrackEstimate>,
    /// Centroid of the cluster on it (the one sharing the most beams with it): what a
    /// cut-unaware tracker would measure.
    cluster_centroid: Option<[f64; 2]>,
    /// True centroid and velocity.
    centroid: [f64; 2],
    velocity: [f64; 2],
}

impl Row {
    fn track(&self, id: u32) -> Option<&TrackEstimate> {
        self.near.iter().find(|t| t.id == id)
    }
}

fn pose_of(d: &Decision<'_>) -> Pose {
    Pose { x_m: d.state.x, y_m: d.state.y, psi_rad: d.state.psi }
}

/// Flies `scans` decisions through `s` with `cfg`, following obstacle `i`.
fn follow(
    s: &Scenario,
    cfg: &TrackerConfig,
    i: usize,
    scans: usize,
    heading_deg: impl Fn(usize, &uuv_dynamics::State) -> f64,
) -> Vec<Row> {
    let mut rows = Vec::new();
    fly(s, cfg.clone(), scans, heading_deg, |d| {
        let pose = pose_of(d);
        let beams = beams_on_obstacle(s, i, d.k as f64, pose, d.ranges);
        let c = d.world.obstacle_centroid(i);
        let r = d.world.obstacle_bounding_radius(i);
        let cut = match (beams.first(), beams.last()) {
            (Some(&a), Some(&b)) => {
                let nearer = |n: usize| d.ranges[n] < d.ranges[a.max(b).min(n.max(a))] - 1.0;
                a == 0
                    || b == BEAM_COUNT - 1
                    || (a > 0 && nearer(a - 1) && d.ranges[a - 1] < d.ranges[a])
                    || (b + 1 < BEAM_COUNT && nearer(b + 1) && d.ranges[b + 1] < d.ranges[b])
            }
            _ => false,
        };
        let dist = |t: &TrackEstimate, p: [f64; 2]| (t.x_m - p[0]).hypot(t.y_m - p[1]);
        let near = d
            .tracker
            .tracks()
            .tracks()
            .iter()
            .filter(|t| dist(t, c) <= r + 10.0)
            .filter(|t| {
                (0..d.world.obstacle_count())
                    .all(|j| j == i || dist(t, d.world.obstacle_centroid(j)) > dist(t, c))
            })
            .copied()
            .collect();
        let cluster_centroid = d
            .tracker
            .segmentation()
            .clusters()
            .iter()
            .map(|cl| {
                (beams.iter().filter(|&&b| (cl.first_beam..=cl.last_beam).contains(&b)).count(), cl)
            })
            .filter(|(n, _)| *n > 0)
            .max_by_key(|(n, _)| *n)
            .map(|(_, cl)| cl.centroid);
        rows.push(Row {
            k: d.k,
            cluster_centroid,
            heading_deg: d.state.psi.to_degrees(),
            bearing_deg: ((c[1] - pose.y_m).atan2(c[0] - pose.x_m) - pose.psi_rad).to_degrees(),
            beams,
            cut,
            near,
            centroid: c,
            velocity: d.world.obstacle_velocity(i),
        });
    });
    rows
}

fn verr(t: &TrackEstimate, v: [f64; 2]) -> f64 {
    (t.vx_mps - v[0]).hypot(t.vy_mps - v[1])
}

fn print(title: &str, rows: &[Row]) {
    println!("{title}");
    println!(
        "  scan  psi deg  bearing  beams on it  cut | tracks near it: id status hits |v err| m/s"
    );
    for r in rows {
        let beams = match (r.beams.first(), r.beams.last()) {
            (Some(a), Some(b)) => format!("{a:2}..{b:2} ({:2})", r.beams.len()),
            _ => "hidden     ".to_string(),
        };
        let tracks: Vec<String> = r
            .near
            .iter()
            .map(|t| format!("{} s{} h{:2} {:.2}", t.id, t.status, t.hits, verr(t, r.velocity)))
            .collect();
        println!(
            "  {:4}  {:7.1}  {:7.1}  {beams}  {:3} | {}",
            r.k + 1,
            r.heading_deg,
            r.bearing_deg,
            if r.cut { "cut" } else { "" },
            tracks.join("; ")
        );
    }
}

/// Velocity of a rectangle whose position relative to a vehicle going north at 8 kn moves
/// along the ray at `bearing_deg` towards the vehicle at 8 kn (its own speed is 8 kn too).
fn along_ray_velocity(bearing_deg: f64) -> [f64; 2] {
    let (s, c) = bearing_deg.to_radians().sin_cos();
    [EIGHT_KNOTS - EIGHT_KNOTS * c, -EIGHT_KNOTS * s]
}

/// A point `range` m from the start (100, 400) at `bearing_deg` from north.
fn at(range: f64, bearing_deg: f64) -> [f64; 2] {
    let (s, c) = bearing_deg.to_radians().sin_cos();
    [100.0 + range * c, 400.0 + range * s]
}

/// Mission-like weave: 10 deg to starboard, then to port, switching every 8 s.
fn weave(k: usize, _: &uuv_dynamics::State) -> f64 {
    if (k / 8).is_multiple_of(2) { 10.0 } else { -10.0 }
}

fn north(_: usize, _: &uuv_dynamics::State) -> f64 {
    0.0
}

/// The edge cases: (name, rectangle, scans, heading plan).
type Plan = fn(usize, &uuv_dynamics::State) -> f64;
fn edge_cases() -> Vec<(&'static str, String, usize, Plan)> {
    vec![
        (
            "20x20 closing in along the port edge (-60 deg) at 8 kn, vehicle north at 8 kn",
            rect(at(100.0, -60.0), [20.0, 20.0], 0.0, along_ray_velocity(-60.0)),
            20,
            north as Plan,
        ),
        (
            "20x40 rotated 30 deg closing in along the port edge",
            rect(at(100.0, -60.0), [20.0, 40.0], 30.0, along_ray_velocity(-60.0)),
            20,
            north,
        ),
        (
            "20x20 closing in along the starboard edge (+60 deg)",
            rect(at(100.0, 60.0), [20.0, 20.0], 0.0, along_ray_velocity(60.0)),
            20,
            north,
        ),
        (
            "20x20 abeam of the port edge, north at 8 kn beside the vehicle weaving +-10 deg \
             (it leaves the swath and comes back)",
            rect(at(70.0, -60.0), [20.0, 20.0], 0.0, [EIGHT_KNOTS, 0.0]),
            40,
            weave,
        ),
    ]
}

/// A rectangle moving along the swath edge at 8 kn, its outline cut by the edge in (nearly)
/// every scan: from its track's fifth hit on, the velocity error stays below 0.5 m/s in every
/// scan, and one track (one id) follows it throughout, also when it leaves the swath for a few
/// scans and comes back (coasting meanwhile, its position uncertainty growing every scan).
#[test]
fn a_rectangle_moving_along_the_swath_edge_at_8_kn_keeps_its_velocity_error_below_half_a_metre_per_second()
 {
    for (name, obstacle, scans, plan) in edge_cases() {
        let s = scenario(&obstacle);
        for (label, cfg) in [("default", TrackerConfig::default()), ("robust", robust())] {
            let rows = follow(&s, &cfg, 0, scans, plan);
            print(&format!("{name} [{label}]"), &rows);
            let cut_scans = rows.iter().filter(|r| r.cut).count();
            let seen = rows.iter().filter(|r| !r.beams.is_empty()).count();
            let ids: std::collections::BTreeSet<u32> =
                rows.iter().flat_map(|r| r.near.iter().map(|t| t.id)).collect();
            // The id that follows it: the first track on it.
            let id = rows.iter().find_map(|r| r.near.first().map(|t| t.id)).expect("tracked");
            let errs: Vec<f64> = rows
                .iter()
                .filter_map(|r| r.track(id).filter(|t| t.hits >= 5).map(|t| verr(t, r.velocity)))
                .collect();
            let max = errs.iter().copied().fold(0.0, f64::max);
            let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
            println!(
                "FIGURE edge [{label}] {name}: cut in {cut_scans} of {seen} scans it was seen; \
                 ids {ids:?}; |v err| from the 5th hit: mean {mean:.3}, max {max:.3} m/s over {} \
                 scans",
                errs.len()
            );
            assert!(cut_scans * 10 >= seen * 7, "{name}: the edge cuts it: {cut_scans}/{seen}");
            // While it is out of the swath the track coasts, its position uncertainty growing.
            let sigma = |r: &Row| {
                r.track(id).map(|t| t.position_sigma_m()[0].hypot(t.position_sigma_m()[1]))
            };
            let coasting: Vec<(f64, f64)> = rows
                .windows(2)
                .filter(|w| w[1].beams.len() < 2)
                .filter_map(|w| Some((sigma(&w[0])?, sigma(&w[1])?)))
                .collect();
            if !coasting.is_empty() {
                println!(
                    "FIGURE edge [{label}] {name}: coasting in {} scans, position sigma (m) before -> \
                     after each: {:?}",
                    coasting.len(),
                    coasting.iter().map(|(a, b)| format!("{a:.1}->{b:.1}")).collect::<Vec<_>>()
                );
            }
            if label == "robust" {
                assert!(
                    coasting.iter().all(|(a, b)| b > a),
                    "{name}: uncertainty grows while coasting"
                );
                assert_eq!(ids.len(), 1, "{name}: one track follows it: {ids:?}");
                assert!(errs.len() + 6 >= seen, "{name}: tracked nearly throughout");
                assert!(max < 0.5, "{name}: velocity error {max} m/s");
            }
        }
    }
}

/// The occlusion cases: (occluder range, mover range when it crosses the vehicle's line,
/// occluder width). The occluder, 10 m deep, keeps station ahead of the vehicle (north at
/// 8 kn); the 20 x 20 m mover crosses east at 8 kn behind it, passing the vehicle's line 14 s
/// into the run; the geometry hides it wholly for 5 scans (checked).
const OCCLUSIONS: [(f64, f64, f64); 3] =
    [(30.0, 60.0, 18.0), (40.0, 70.0, 22.0), (40.0, 80.0, 18.0)];

fn occlusion_scenario(occluder_m: f64, mover_m: f64, width_m: f64) -> Scenario {
    let crossing_s = 14.0;
    let x_cross = 100.0 + EIGHT_KNOTS * crossing_s + mover_m;
    scenario(&format!(
        "{}{}",
        rect([100.0 + occluder_m, 400.0], [10.0, width_m], 0.0, [EIGHT_KNOTS, 0.0]),
        rect([x_cross, 400.0 - EIGHT_KNOTS * crossing_s], [20.0, 20.0], 0.0, [0.0, EIGHT_KNOTS])
    ))
}

/// The scans in which no beam returned from the mover, between its first and last sighting.
fn hidden_streak(rows: &[Row]) -> std::ops::Range<usize> {
    let first = rows.iter().position(|r| !r.beams.is_empty()).expect("seen");
    let start = first + rows[first..].iter().position(|r| r.beams.is_empty()).expect("hidden");
    let len = rows[start..].iter().position(|r| !r.beams.is_empty()).expect("reappears");
    start..start + len
}

/// A rectangle hidden for 5 scans behind another is re-associated with its track, not
/// duplicated: the track that followed it before (tentative: the mover is partly hidden for
/// most of its approach, so its velocity does not converge enough to confirm it) coasts while
/// it is hidden and takes it again when it reappears (first cut at the occluder's edge, then
/// whole, then cut at the starboard swath edge); no second track is started on it.
#[test]
fn a_rectangle_hidden_for_5_scans_behind_another_is_reassociated_not_duplicated() {
    for (occluder_m, mover_m, width_m) in OCCLUSIONS {
        let s = occlusion_scenario(occluder_m, mover_m, width_m);
        let name = format!(
            "occluder {width_m} m wide {occluder_m} m ahead, mover crossing {mover_m} m ahead"
        );
        for (label, cfg) in [("default", TrackerConfig::default()), ("robust", robust())] {
            let rows = follow(&s, &cfg, 1, 30, north);
            print(&format!("{name} [{label}]"), &rows);
            let hidden = hidden_streak(&rows);
            assert_eq!(hidden.len(), 5, "{name}: the geometry hides it for 5 scans");
            let before = rows[..hidden.start]
                .iter()
                .rev()
                .find_map(|r| r.near.iter().find(|t| t.hits >= 2))
                .map(|t| t.id);
            let after: Vec<&Row> =
                rows[hidden.end..].iter().filter(|r| r.beams.len() >= 2).collect();
            let ids_after: std::collections::BTreeSet<u32> =
                after.iter().flat_map(|r| r.near.iter().map(|t| t.id)).collect();
            let same_from = after.iter().position(|r| {
                before.is_some_and(|id| r.track(id).is_some_and(|t| t.time_since_update_s == 0.0))
            });
            let errs: Vec<f64> = after
                .iter()
                .filter_map(|r| before.and_then(|id| r.track(id)).map(|t| verr(t, r.velocity)))
                .collect();
            println!(
                "FIGURE occlusion [{label}] {name}: hidden scans {}..={}, track before {before:?}, \
                 tracks on it after {ids_after:?}, the same track updated again from scan {:?}; \
                 its |v err| after: max {:.3} m/s",
                hidden.start + 1,
                hidden.end,
                same_from.map(|p| after[p].k + 1),
                errs.iter().copied().fold(0.0, f64::max)
            );
            if label == "robust" {
                let id = before.expect("a track with a velocity before it was hidden");
                assert_eq!(ids_after, [id].into(), "{name}: re-associated, not duplicated");
                assert_eq!(same_from, Some(0), "{name}: updated from its first cluster again");
                assert!(after.len() >= 5);
            }
        }
    }
}

/// Jumps through the cuts of the outline of a rectangle seen whole: from the last whole scan
/// before a cut, through the cut (and any scans it is hidden) to the first whole scan after
/// it, the largest change between consecutive scans of the velocity of the track that followed
/// the whole view (once it has 5 hits) and of its position's offset from the true centroid;
/// and of the offset of the centroid of the cluster on the rectangle (what a tracker measuring
/// the centroid of what it sees would read as motion).
struct Jumps {
    cuts: usize,
    cut_scans: usize,
    velocity_mps: f64,
    centre_m: f64,
    cluster_centre_m: f64,
}

fn jumps_at_cuts(rows: &[Row]) -> Jumps {
    let offset = |p: [f64; 2], c: [f64; 2]| [p[0] - c[0], p[1] - c[1]];
    let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let whole = |r: &Row| !r.cut && r.beams.len() >= 2;
    let mut j =
        Jumps { cuts: 0, cut_scans: 0, velocity_mps: 0.0, centre_m: 0.0, cluster_centre_m: 0.0 };
    for k in 1..rows.len() {
        let (prev, now) = (&rows[k - 1], &rows[k]);
        if !(whole(prev) && now.cut) {
            continue;
        }
        let Some(id) =
            prev.near.iter().filter(|t| t.hits >= 5).max_by_key(|t| t.hits).map(|t| t.id)
        else {
            continue;
        };
        let end = rows[k..].iter().position(whole).map_or(rows.len() - 1, |p| k + p);
        j.cuts += 1;
        j.cut_scans += end - k;
        for w in rows[k - 1..=end].windows(2) {
            let (a, b) = (&w[0], &w[1]);
            if let (Some(ta), Some(tb)) = (a.track(id), b.track(id)) {
                let dv = (tb.vx_mps - ta.vx_mps).hypot(tb.vy_mps - ta.vy_mps);
                j.velocity_mps = j.velocity_mps.max(dv);
                j.centre_m = j.centre_m.max(dist(
                    offset([tb.x_m, tb.y_m], b.centroid),
                    offset([ta.x_m, ta.y_m], a.centroid),
                ));
            }
            if let (Some(ca), Some(cb)) = (a.cluster_centroid, b.cluster_centroid) {
                j.cluster_centre_m =
                    j.cluster_centre_m.max(dist(offset(cb, b.centroid), offset(ca, a.centroid)));
            }
        }
    }
    j
}

/// The partial-outline case: a rectangle tracked on a whole view whose outline then gets cut,
/// by the swath edge as the vehicle turns (mission-like weave) or by a nearer obstacle that
/// the vehicle's approach sweeps across it (hiding it for two scans). Through every cut, from
/// one scan to the next, the track's velocity changes by less than 0.25 m/s and its
/// position's offset from the body's centroid by less than 1.5 m, while the centroid of the
/// visible part moves by several metres.
#[test]
fn centre_and_velocity_do_not_jump_when_the_outline_is_cut() {
    let c48 = at(70.0, -48.0);
    let cases: Vec<(&str, String, usize, Plan)> = vec![
        (
            "20x20 beside the vehicle at -48 deg, north at 8 kn; vehicle weaving +-10 deg: \
             the port edge cuts it and lets it go",
            rect(c48, [20.0, 20.0], 0.0, [EIGHT_KNOTS, 0.0]),
            40,
            weave as Plan,
        ),
        (
            "20x40 rotated 20 deg, the same",
            rect(c48, [20.0, 40.0], 20.0, [EIGHT_KNOTS, 0.0]),
            40,
            weave,
        ),
        (
            "20x20 80 m ahead at -30 deg, north at 8 kn; a static 10x10 block the vehicle \
             approaches passes in front of it",
            format!(
                "{}{}",
                rect(at(80.0, -30.0), [20.0, 20.0], 0.0, [EIGHT_KNOTS, 0.0]),
                rect([100.0 + 88.0, 400.0 - 15.0], [10.0, 10.0], 0.0, [0.0, 0.0])
            ),
            26,
            north,
        ),
    ];
    for (name, obstacles, scans, plan) in cases {
        let s = scenario(&obstacles);
        for (label, cfg) in [("default", TrackerConfig::default()), ("robust", robust())] {
            let rows = follow(&s, &cfg, 0, scans, plan);
            print(&format!("{name} [{label}]"), &rows);
            let j = jumps_at_cuts(&rows);
            println!(
                "FIGURE partial outline [{label}] {name}: {} cuts, {} scans cut or hidden; largest \
                 change from one scan to the next through them: velocity {:.3} m/s, track \
                 position (offset from the body's centroid) {:.2} m; centroid of the visible part \
                 {:.2} m",
                j.cuts, j.cut_scans, j.velocity_mps, j.centre_m, j.cluster_centre_m
            );
            assert!(j.cuts >= 1, "{name}: the outline is cut");
            assert!(j.cluster_centre_m > 3.0, "{name}: the cut moves what is visible");
            assert!(j.velocity_mps < 0.25, "{name} [{label}]: velocity jump {}", j.velocity_mps);
            assert!(j.centre_m < 1.5, "{name} [{label}]: centre jump {}", j.centre_m);
        }
    }
}
