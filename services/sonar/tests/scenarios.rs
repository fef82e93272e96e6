//! The shipped scenarios load and validate, have the intended content, and (for the static
//! obstacles) admit a path for an 8 kn vehicle turning on a ~41 m radius.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::PathBuf;

use uuv_sonar::geometry;
use uuv_sonar::scenario::{Obstacle, Scenario};
use uuv_sonar::world::World;

/// A generous hull radius: the NPS AUV is 5.3 m long.
const HULL_M: f64 = 3.0;

fn path(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios")).join(name)
}

fn load(name: &str) -> Scenario {
    Scenario::load_for_hull(&path(name), HULL_M).unwrap_or_else(|e| panic!("{e}"))
}

/// Lattice search over (position, heading): steps of 10 m, heading changes of at most 14 deg
/// per step (turning radius >= 10 m / 0.244 rad = 41 m), every step's end and midpoint at
/// least `margin_m` from every obstacle and the hull inside the map. Returns the number of
/// steps of the path found to within 15 m of the target, if any.
fn kinematic_path(world: &World, margin_m: f64) -> Option<usize> {
    let s = world.scenario();
    let (h, w) = (s.map.height_m, s.map.width_m);
    let cell = 5.0;
    let nx = (h / cell) as usize + 1;
    let ny = (w / cell) as usize + 1;
    let nh = 36usize;
    let mut seen = vec![false; nx * ny * nh];
    let key = |x: f64, y: f64, psi: f64| {
        let i = ((x / cell).round() as usize).min(nx - 1);
        let j = ((y / cell).round() as usize).min(ny - 1);
        let k = (psi.to_degrees().rem_euclid(360.0) / 10.0).round() as usize % nh;
        (i * ny + j) * nh + k
    };
    let free = |x: f64, y: f64| {
        x - HULL_M > 0.0
            && x + HULL_M < h
            && y - HULL_M > 0.0
            && y + HULL_M < w
            && world.signed_distance(x, y) > HULL_M + margin_m
    };
    let (tx, ty) = (s.target.x_m, s.target.y_m);
    // A* on path length with the straight-line distance as heuristic (keys in millimetres).
    let mut nodes = vec![(s.start.x_m, s.start.y_m, s.start.heading_deg.to_radians(), 0usize)];
    let mut queue = BinaryHeap::new();
    let h_mm = |x: f64, y: f64| ((x - tx).hypot(y - ty) * 1000.0) as u64;
    seen[key(nodes[0].0, nodes[0].1, nodes[0].2)] = true;
    queue.push(Reverse((h_mm(nodes[0].0, nodes[0].1), 0usize)));
    while let Some(Reverse((_, id))) = queue.pop() {
        let (x, y, psi, n) = nodes[id];
        if (x - tx).hypot(y - ty) <= 15.0 {
            return Some(n);
        }
        for dpsi_deg in [-14.0f64, -7.0, 0.0, 7.0, 14.0] {
            let p2 = psi + dpsi_deg.to_radians();
            let pm = psi + 0.5 * dpsi_deg.to_radians();
            let (xm, ym) = (x + 5.0 * pm.cos(), y + 5.0 * pm.sin());
            let (x2, y2) = (x + 10.0 * pm.cos(), y + 10.0 * pm.sin());
            if !free(xm, ym) || !free(x2, y2) {
                continue;
            }
            let k = key(x2, y2, p2);
            if !seen[k] {
                seen[k] = true;
                nodes.push((x2, y2, p2, n + 1));
                let f = (n as u64 + 1) * 10_000 + h_mm(x2, y2);
                queue.push(Reverse((f, nodes.len() - 1)));
            }
        }
    }
    None
}

fn static_only(mut s: Scenario) -> Scenario {
    s.obstacles.retain(|o| !o.is_moving());
    s
}

#[test]
fn static_1_has_discrete_rectangles_and_a_path() {
    let s = load("static-1.toml");
    assert_eq!(s.name, "static-1");
    assert!((10..=20).contains(&s.obstacles.len()), "{}", s.obstacles.len());
    assert!(s.obstacles.iter().all(|o| matches!(o, Obstacle::Rectangle { .. }) && !o.is_moving()));
    let w = World::new(&s);
    // The straight line from start to target is blocked: avoidance is needed.
    let blocked = (0..=1000).any(|k| w.signed_distance(100.0 + k as f64, 400.0) <= HULL_M);
    assert!(blocked);
    let n = kinematic_path(&w, 5.0).expect("no path in static-1");
    assert!(n >= 100, "path of {n} steps is shorter than the 1000 m line");
}

#[test]
fn static_2_has_large_concave_obstacles_and_a_path() {
    let s = load("static-2.toml");
    let concave = s
        .obstacles
        .iter()
        .filter(|o| {
            let v = o.vertices();
            let n = v.len();
            let sign = geometry::signed_area2(&v).signum();
            (0..n).any(|i| {
                let a = geometry::sub(v[(i + 1) % n], v[i]);
                let b = geometry::sub(v[(i + 2) % n], v[(i + 1) % n]);
                geometry::cross(a, b) * sign < 0.0
            })
        })
        .count();
    assert!(concave >= 4, "{concave} concave obstacles");
    let large = s
        .obstacles
        .iter()
        .filter(|o| geometry::signed_area2(&o.vertices()).abs() / 2.0 > 3000.0)
        .count();
    assert!(large >= 5, "{large} large obstacles");
    let w = World::new(&s);
    assert!(kinematic_path(&w, 5.0).is_some(), "no path in static-2");
}

#[test]
fn dynamic_has_30_moving_at_8_knots_and_30_static() {
    let s = load("dynamic.toml");
    let moving: Vec<_> = s.obstacles.iter().filter(|o| o.is_moving()).collect();
    assert_eq!(moving.len(), 30);
    for o in &moving {
        let v = o.velocity();
        assert!((v[0].hypot(v[1]) - 4.1156).abs() < 1e-3, "{v:?}");
    }
    let all = s.all_obstacles();
    assert_eq!(all.len(), 60);
    assert_eq!(all.iter().filter(|o| !o.is_moving()).count(), 30);
    // Directions vary: at least 8 distinct headings.
    let mut dirs: Vec<i64> = moving
        .iter()
        .map(|o| o.velocity()[1].atan2(o.velocity()[0]).to_degrees().round() as i64)
        .collect();
    dirs.sort();
    dirs.dedup();
    assert!(dirs.len() >= 8, "{dirs:?}");
    // The moving obstacles stay inside the map at all times (reflection at the edges).
    let mut w = World::new(&s);
    for t in [0.0, 37.5, 150.0, 433.0, 600.0] {
        w.set_time(t);
        for i in 0..w.obstacle_count() {
            for p in w.obstacle_vertices(i) {
                assert!(
                    p[0] >= -1e-9 && p[0] <= 1200.0 + 1e-9 && p[1] >= -1e-9 && p[1] <= 800.0 + 1e-9
                );
            }
        }
    }
    let w = World::new(&static_only(s));
    assert!(kinematic_path(&w, 5.0).is_some(), "no path among the static obstacles");
}

#[test]
fn every_shipped_scenario_loads() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios"));
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            Scenario::load_for_hull(&p, HULL_M).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3);
}

#[test]
fn the_documented_example_parses() {
    let doc = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/scenario-format.md"
    ))
    .unwrap();
    let start = doc.find("```toml\n").expect("toml block") + 8;
    let end = start + doc[start..].find("```").unwrap();
    let s = Scenario::from_toml_str(&doc[start..end], "docs/scenario-format.md").unwrap();
    s.validate(HULL_M).unwrap();
    assert_eq!(s.all_obstacles().len(), 22);
    assert_eq!(s.obstacles[1].velocity(), [0.0, 2.0]);
}
