//! FLS scans checked against analytic answers, and properties against a brute-force caster.

use proptest::prelude::*;
use shared_types::{BEAM_COUNT, MAX_RANGE_M, Pose, beam_bearing_rad};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::geometry;
use uuv_sonar::scenario::{MapSpec, Obstacle, Scenario, StartSpec, TargetSpec, learning_map};
use uuv_sonar::world::World;

fn scenario(obstacles: Vec<Obstacle>) -> Scenario {
    Scenario {
        name: "fls-test".into(),
        map: MapSpec::default(),
        start: StartSpec { x_m: 100.0, y_m: 400.0, heading_deg: 0.0, speed_mps: 4.0 },
        target: TargetSpec { x_m: 1100.0, y_m: 400.0, radius_m: 10.0 },
        time_limit_s: 600.0,
        obstacles,
        random: None,
    }
}

fn scan_at(world: &World, x: f64, y: f64, psi_deg: f64) -> [f32; BEAM_COUNT] {
    let mut out = [0.0f32; BEAM_COUNT];
    Sonar::new(SonarConfig::default(), 0).scan(
        world,
        Pose { x_m: x, y_m: y, psi_rad: psi_deg.to_radians() },
        0,
        &mut out,
    );
    out
}

fn rect(cx: f64, cy: f64, sx: f64, sy: f64) -> Obstacle {
    Obstacle::rectangle([cx, cy], [sx, sy], 0.0)
}

/// `want` is the exact distance to the first crossing; beyond 120 m the beam reads 120.
fn assert_close(got: f32, want: f64, what: &str) {
    if want >= 120.0 {
        assert_eq!(got, 120.0, "{what}: crossing at {want} m is beyond the range");
        return;
    }
    assert!((got as f64 - want).abs() < 1e-3, "{what}: got {got}, want {want}");
}

#[test]
fn wall_perpendicular_at_50_m_reads_50_over_cos_bearing() {
    // Near face at x = 550, 50 m ahead of the head at x = 500; 400 m wide: every beam hits.
    let w = World::new(&scenario(vec![rect(560.0, 400.0, 20.0, 400.0)]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    for i in 0..BEAM_COUNT {
        assert_close(r[i], 50.0 / beam_bearing_rad(i).cos(), &format!("beam {i}"));
    }
    // Same geometry turned by 30 deg: a rotated wall seen from a rotated heading.
    let (s, c) = 30f64.to_radians().sin_cos();
    let centre = [500.0 + 60.0 * c, 400.0 + 60.0 * s];
    let w = World::new(&scenario(vec![Obstacle::rectangle(centre, [20.0, 400.0], 30.0)]));
    let r = scan_at(&w, 500.0, 400.0, 30.0);
    for i in 0..BEAM_COUNT {
        assert_close(r[i], 50.0 / beam_bearing_rad(i).cos(), &format!("rotated, beam {i}"));
    }
}

#[test]
fn narrow_wall_is_seen_only_by_the_beams_that_cross_it() {
    // Face at x = 550 spanning y in [380, 420]: hit iff 50 |tan b| <= 20.
    let w = World::new(&scenario(vec![rect(560.0, 400.0, 20.0, 40.0)]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    let mut hits = 0;
    for i in 0..BEAM_COUNT {
        let b = beam_bearing_rad(i);
        if 50.0 * b.tan().abs() <= 20.0 {
            hits += 1;
            assert_close(r[i], 50.0 / b.cos(), &format!("beam {i}"));
        } else {
            assert_eq!(r[i], 120.0, "beam {i} passes beside the block");
        }
    }
    assert_eq!(hits, 30, "beams within +-21.8 deg");
}

#[test]
fn beam_zero_is_port() {
    // Heading north, port is west (smaller y). An obstacle to the north-west is seen by the
    // low beams only.
    let w = World::new(&scenario(vec![rect(560.0, 330.0, 20.0, 20.0)]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    let seen: Vec<usize> = (0..BEAM_COUNT).filter(|&i| r[i] < 120.0).collect();
    assert!(!seen.is_empty() && seen.iter().all(|&i| i < 40), "{seen:?}");
}

#[test]
fn obstacle_just_outside_the_swath_is_not_seen() {
    // A 4 m square whose angular extent from the head is about [61, 66] deg starboard.
    let (d, b) = (60.0, 63.6f64.to_radians());
    let c = [500.0 + d * b.cos(), 400.0 + d * b.sin()];
    let w = World::new(&scenario(vec![rect(c[0], c[1], 4.0, 4.0)]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    assert!(r.iter().all(|&x| x == MAX_RANGE_M), "{r:?}");
    // Turning 5 deg starboard brings it into the swath of the last beams.
    let r = scan_at(&w, 500.0, 400.0, 5.0);
    assert!(r[79] < 120.0 && r[..70].iter().all(|&x| x == MAX_RANGE_M), "{r:?}");
}

#[test]
fn obstacle_beyond_120_m_is_not_seen_and_no_return_is_exactly_120() {
    let w = World::new(&scenario(vec![rect(630.0, 400.0, 20.0, 400.0)]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    // Face at 120 m: still no return by definition (first crossing within 120 m).
    assert!(r.iter().all(|&x| x == 120.0), "{r:?}");
    let w = World::new(&scenario(vec![rect(629.0, 400.0, 20.0, 400.0)]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    assert_close(r[39], 119.0 / beam_bearing_rad(39).cos(), "beam 39");
    assert_eq!(r[0], 120.0, "119/cos(59 deg) > 120");
}

#[test]
fn nearer_obstacle_occludes_the_farther_one() {
    // Near block: face x = 540, y in [390, 410]; far wall: face x = 580, y in [300, 500].
    let near = rect(545.0, 400.0, 10.0, 20.0);
    let far = rect(590.0, 400.0, 20.0, 200.0);
    let w = World::new(&scenario(vec![near.clone(), far.clone()]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    let wf = World::new(&scenario(vec![far]));
    let rf = scan_at(&wf, 500.0, 400.0, 0.0);
    for i in 0..BEAM_COUNT {
        let b = beam_bearing_rad(i);
        if 80.0 * b.tan().abs() <= 100.0 {
            assert_close(rf[i], 80.0 / b.cos(), &format!("far alone, beam {i}"));
        } else {
            assert_eq!(rf[i], 120.0, "beam {i} passes beside the far wall");
        }
        if 40.0 * b.tan().abs() <= 10.0 {
            assert_close(r[i], 40.0 / b.cos(), &format!("occluded, beam {i}"));
        } else {
            assert_eq!(r[i], rf[i], "beam {i} passes beside the near block");
        }
    }
}

#[test]
fn rotated_square_corner_first() {
    // A 20 m square rotated 45 deg with its near corner at (550, 400): for a small bearing b
    // the ray meets the face x - 550 = |y - 400| at t = 50 / (cos b - sin |b|).
    let half_diag = 10.0 * 2f64.sqrt();
    let w = World::new(&scenario(vec![Obstacle::rectangle(
        [550.0 + half_diag, 400.0],
        [20.0, 20.0],
        45.0,
    )]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    for i in 0..BEAM_COUNT {
        let b = beam_bearing_rad(i);
        let t = 50.0 / (b.cos() - b.sin().abs());
        if t > 0.0 && t * b.sin().abs() <= half_diag {
            assert_close(r[i], t, &format!("beam {i}"));
        } else {
            assert_eq!(r[i], 120.0, "beam {i}");
        }
    }
    assert_close(r[40], 50.0 / (0.75f64.to_radians().cos() - 0.75f64.to_radians().sin()), "b40");
}

fn u_shape() -> Obstacle {
    // Outer x in [550, 600], y in [350, 450]; notch x in [550, 580], y in [390, 410], open south.
    Obstacle::Polygon {
        vertices: vec![
            [550.0, 350.0],
            [600.0, 350.0],
            [600.0, 450.0],
            [550.0, 450.0],
            [550.0, 410.0],
            [580.0, 410.0],
            [580.0, 390.0],
            [550.0, 390.0],
        ],
        velocity: None,
    }
}

#[test]
fn beam_enters_the_notch_of_a_concave_polygon() {
    let w = World::new(&scenario(vec![u_shape()]));
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    for i in 0..BEAM_COUNT {
        let b = beam_bearing_rad(i);
        let (tn, ts) = (b.tan().abs(), b.sin().abs());
        let want = if 50.0 * tn > 10.0 && 50.0 * tn <= 50.0 {
            50.0 / b.cos() // front face
        } else if 80.0 * tn <= 10.0 {
            80.0 / b.cos() // notch bottom
        } else if 50.0 * tn <= 10.0 {
            10.0 / ts // notch side wall
        } else {
            continue; // passes the front corner: outer side wall or nothing
        };
        assert_close(r[i], want, &format!("beam {i}"));
    }
    assert_close(r[40], 80.0 / 0.75f64.to_radians().cos(), "into the notch");
    assert_close(r[46], 10.0 / 9.75f64.to_radians().sin(), "notch side wall");
}

#[test]
fn moving_obstacle_is_scanned_where_it_is_at_time_t() {
    // Wall face at x = 600 moving south at 2 m/s: at t = 10 s the face is at x = 580.
    let wall = Obstacle::Rectangle {
        center: [610.0, 400.0],
        size: [20.0, 100.0],
        rotation_deg: 0.0,
        velocity: Some([-2.0, 0.0]),
    };
    let mut w = World::new(&scenario(vec![wall]));
    w.set_time(10.0);
    let r = scan_at(&w, 500.0, 400.0, 0.0);
    assert_close(r[40], 80.0 / beam_bearing_rad(40).cos(), "t = 10");
    // Reflection: a block moving north at 10 m/s from centre x 1150 with half-length 10
    // touches x = 1200 after 4 s and is back at centre 1150 at t = 8 s, 1110 at t = 12 s.
    let block = Obstacle::Rectangle {
        center: [1150.0, 400.0],
        size: [20.0, 100.0],
        rotation_deg: 0.0,
        velocity: Some([10.0, 0.0]),
    };
    let mut w = World::new(&scenario(vec![block]));
    w.set_time(12.0);
    let r = scan_at(&w, 1000.0, 400.0, 0.0);
    assert_close(r[40], 100.0 / beam_bearing_rad(40).cos(), "after reflection");
    w.set_time(3.0);
    assert_eq!(scan_at(&w, 1000.0, 400.0, 0.0)[40], 120.0, "face at 1170: 170 m away");
}

#[test]
fn head_inside_an_obstacle_reads_zero_everywhere() {
    let w = World::new(&scenario(vec![rect(500.0, 400.0, 30.0, 30.0), u_shape()]));
    assert!(scan_at(&w, 505.0, 395.0, 17.0).iter().all(|&x| x == 0.0));
    // Inside the U's wall but not its bounding-box centre.
    assert!(scan_at(&w, 590.0, 440.0, 0.0).iter().all(|&x| x == 0.0));
    // In the notch (free space) the head sees the notch walls, not zeros.
    let r = scan_at(&w, 560.0, 400.0, 0.0);
    assert_close(r[40], 20.0 / beam_bearing_rad(40).cos(), "notch bottom from inside notch");
    let nan = scan_at(&w, f64::NAN, 0.0, 0.0);
    assert!(nan.iter().all(|&x| x == 0.0));
}

#[test]
fn map_edges_are_not_obstacles() {
    let w = World::new(&scenario(vec![]));
    assert!(scan_at(&w, 1190.0, 5.0, 0.0).iter().all(|&x| x == 120.0));
}

fn noisy_world() -> World {
    // Face at x = 550 spanning y in [380, 420]: 30 returns and 50 no-returns.
    World::new(&scenario(vec![rect(560.0, 400.0, 20.0, 40.0)]))
}

#[test]
fn noise_is_deterministic_per_seed_and_cycle_and_keeps_no_returns() {
    let w = noisy_world();
    let pose = Pose { x_m: 500.0, y_m: 400.0, psi_rad: 0.0 };
    let clean = scan_at(&w, 500.0, 400.0, 0.0);
    let cfg =
        SonarConfig { range_sigma_m: 2.0, dropout_probability: 0.1, false_return_probability: 0.0 };
    let a = Sonar::new(cfg, 42);
    let b = Sonar::new(cfg, 42);
    let scan = |s: &Sonar, cycle: u64| {
        let mut out = [0.0f32; BEAM_COUNT];
        s.scan(&w, pose, cycle, &mut out);
        out
    };
    // Same (seed, cycle) in another instance and after other cycles: identical.
    let first = scan(&a, 7);
    let _ = scan(&b, 3);
    assert_eq!(first, scan(&b, 7));
    assert_ne!(first, scan(&a, 8));
    assert_ne!(first, scan(&Sonar::new(cfg, 43), 7));
    let (mut sum, mut sum2, mut n, mut dropped, mut returns) = (0.0, 0.0, 0.0, 0, 0);
    for cycle in 0..400 {
        let r = scan(&a, cycle);
        for i in 0..BEAM_COUNT {
            assert!((0.0..=120.0).contains(&r[i]));
            if clean[i] == 120.0 {
                assert_eq!(r[i], 120.0, "a no-return stays a no-return");
                continue;
            }
            returns += 1;
            if r[i] == 120.0 {
                dropped += 1;
            } else {
                let e = (r[i] - clean[i]) as f64;
                sum += e;
                sum2 += e * e;
                n += 1.0;
            }
        }
    }
    let frac = dropped as f64 / returns as f64;
    assert!((frac - 0.1).abs() < 0.015, "dropout fraction {frac}");
    let mean = sum / n;
    let sd = (sum2 / n - mean * mean).sqrt();
    assert!(mean.abs() < 0.05 && (sd - 2.0).abs() < 0.05, "mean {mean}, sd {sd}");
}

#[test]
fn noise_clamps_to_the_range_and_leaves_inside_zeros() {
    let w = noisy_world();
    let huge = Sonar::new(
        SonarConfig {
            range_sigma_m: 500.0,
            dropout_probability: 0.0,
            false_return_probability: 0.0,
        },
        1,
    );
    let mut out = [0.0f32; BEAM_COUNT];
    let mut saw_zero = false;
    for cycle in 0..20 {
        huge.scan(&w, Pose { x_m: 500.0, y_m: 400.0, psi_rad: 0.0 }, cycle, &mut out);
        assert!(out.iter().all(|x| (0.0..=120.0).contains(x)));
        saw_zero |= out.contains(&0.0);
    }
    assert!(saw_zero, "large negative noise clamps to 0");
    huge.scan(&w, Pose { x_m: 560.0, y_m: 400.0, psi_rad: 0.0 }, 5, &mut out);
    assert!(out.iter().all(|&x| x == 0.0));
    let all_drop = Sonar::new(
        SonarConfig { range_sigma_m: 0.0, dropout_probability: 1.0, false_return_probability: 0.0 },
        1,
    );
    all_drop.scan(&w, Pose { x_m: 500.0, y_m: 400.0, psi_rad: 0.0 }, 0, &mut out);
    assert!(out.iter().all(|&x| x == 120.0));
}

#[test]
fn config_validation_names_the_field() {
    let e = SonarConfig {
        range_sigma_m: f64::NAN,
        dropout_probability: 0.0,
        false_return_probability: 0.0,
    }
    .validate();
    assert!(e.unwrap_err().to_string().contains("range_sigma_m"));
    let e =
        SonarConfig { range_sigma_m: 1.0, dropout_probability: 1.5, false_return_probability: 0.0 }
            .validate();
    assert!(e.unwrap_err().to_string().contains("dropout_probability"));
    assert!(SonarConfig::default().validate().is_ok());
}

/// Every beam against every edge, no culling.
fn brute_force(world: &World, pose: Pose) -> [f32; BEAM_COUNT] {
    let o = [pose.x_m, pose.y_m];
    let mut out = [120.0f32; BEAM_COUNT];
    for k in 0..world.obstacle_count() {
        if geometry::point_in_polygon(o, world.obstacle_vertices(k)) {
            return [0.0; BEAM_COUNT];
        }
    }
    for (i, r) in out.iter_mut().enumerate() {
        let a = pose.psi_rad + beam_bearing_rad(i);
        let dir = [a.cos(), a.sin()];
        let mut best = 120.0f64;
        for k in 0..world.obstacle_count() {
            let v = world.obstacle_vertices(k);
            for j in 0..v.len() {
                if let Some(t) = geometry::ray_segment(o, dir, v[j], v[(j + 1) % v.len()]) {
                    best = best.min(t);
                }
            }
        }
        *r = if best >= 120.0 { 120.0 } else { (best as f32).min(120.0) };
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn scan_equals_brute_force_and_stays_in_range(
        seed in 0u64..1000,
        count in prop_oneof![Just(30usize), Just(80usize)],
        x in 0.0f64..1200.0,
        y in 0.0f64..800.0,
        psi in -7.0f64..7.0,
        t in 0.0f64..300.0,
    ) {
        let mut s = learning_map(count, seed);
        // Make every third obstacle move so the moved geometry is exercised too.
        for (k, ob) in s.obstacles.iter_mut().enumerate() {
            if let Obstacle::Rectangle { velocity, .. } = ob && k % 3 == 0 {
                *velocity = Some([4.1 * (k as f64).cos(), 4.1 * (k as f64).sin()]);
            }
        }
        let mut w = World::new(&s);
        w.set_time(t);
        let pose = Pose { x_m: x, y_m: y, psi_rad: psi };
        let mut fast = [0.0f32; BEAM_COUNT];
        Sonar::new(SonarConfig::default(), 0).scan(&w, pose, 0, &mut fast);
        let slow = brute_force(&w, pose);
        for i in 0..BEAM_COUNT {
            prop_assert!((0.0..=120.0).contains(&fast[i]));
            prop_assert!((fast[i] - slow[i]).abs() <= 1e-4, "beam {} fast {} slow {}", i, fast[i], slow[i]);
            // The return point lies on a boundary and nothing before it is inside an obstacle.
            if fast[i] > 0.0 && fast[i] < 120.0 {
                let a = psi + beam_bearing_rad(i);
                let r = fast[i] as f64;
                let on = w.signed_distance(x + r * a.cos(), y + r * a.sin());
                prop_assert!(on.abs() < 1e-3, "beam {} return point {} from boundary", i, on);
            }
        }
    }

    #[test]
    fn adding_an_obstacle_never_lengthens_a_beam(
        seed in 0u64..1000,
        x in 50.0f64..1150.0,
        y in 50.0f64..750.0,
        psi in -3.2f64..3.2,
        cx in 0.0f64..1200.0,
        cy in 0.0f64..800.0,
        sx in 1.0f64..60.0,
        sy in 1.0f64..60.0,
        rot in 0.0f64..180.0,
    ) {
        let base = learning_map(30, seed);
        let mut more = base.clone();
        more.obstacles.push(Obstacle::rectangle([cx, cy], [sx, sy], rot));
        let pose = Pose { x_m: x, y_m: y, psi_rad: psi };
        let sonar = Sonar::new(SonarConfig::default(), 0);
        let (mut a, mut b) = ([0.0f32; BEAM_COUNT], [0.0f32; BEAM_COUNT]);
        sonar.scan(&World::new(&base), pose, 0, &mut a);
        sonar.scan(&World::new(&more), pose, 0, &mut b);
        for i in 0..BEAM_COUNT {
            prop_assert!(b[i] <= a[i], "beam {}: {} > {}", i, b[i], a[i]);
        }
    }
}

#[test]
fn false_returns_come_at_their_rate_nearer_than_the_truth_and_leave_the_other_noise() {
    let w = noisy_world();
    let pose = Pose { x_m: 500.0, y_m: 400.0, psi_rad: 0.0 };
    let clean = scan_at(&w, 500.0, 400.0, 0.0);
    let base = SonarConfig { range_sigma_m: 0.5, dropout_probability: 0.05, ..Default::default() };
    let with = SonarConfig { false_return_probability: 0.02, ..base };
    let (a, b) = (Sonar::new(base, 9), Sonar::new(with, 9));
    let (mut changed, mut beams) = (0, 0);
    for cycle in 0..500 {
        let (mut ra, mut rb) = ([0.0f32; BEAM_COUNT], [0.0f32; BEAM_COUNT]);
        a.scan(&w, pose, cycle, &mut ra);
        b.scan(&w, pose, cycle, &mut rb);
        for i in 0..BEAM_COUNT {
            beams += 1;
            if rb[i] != ra[i] {
                // A false return: nearer than what the beam read without it.
                changed += 1;
                assert!(rb[i] < ra[i] && rb[i] >= 0.0, "beam {i}: {} vs {}", rb[i], ra[i]);
            }
            assert!(rb[i] <= clean[i].max(ra[i]));
        }
    }
    let rate = changed as f64 / beams as f64;
    assert!((rate - 0.02).abs() < 0.004, "false-return rate {rate}");
    let e = SonarConfig { false_return_probability: 1.5, ..base }.validate().unwrap_err();
    assert!(e.to_string().contains("false_return_probability"), "{e}");
}
