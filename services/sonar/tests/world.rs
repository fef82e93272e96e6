//! World properties: closed-form motion is stateless and stays in the map; the culled
//! clearance equals a brute-force one.

use proptest::prelude::*;
use uuv_sonar::geometry;
use uuv_sonar::scenario::{Obstacle, Scenario, learning_map};
use uuv_sonar::world::World;

fn moving_map(seed: u64) -> Scenario {
    let mut s = learning_map(40, seed);
    for (k, ob) in s.obstacles.iter_mut().enumerate() {
        if let Obstacle::Rectangle { velocity, .. } = ob
            && k % 2 == 0
        {
            let a = k as f64 * 0.7 + seed as f64;
            *velocity = Some([4.1156 * a.cos(), 4.1156 * a.sin()]);
        }
    }
    s
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(100))]

    #[test]
    fn set_time_is_stateless_and_keeps_obstacles_in_the_map(
        seed in 0u64..500, t1 in 0.0f64..5000.0, t2 in 0.0f64..5000.0,
    ) {
        let s = moving_map(seed);
        let mut a = World::new(&s);
        a.set_time(t1);
        a.set_time(t2);
        let mut b = World::new(&s);
        b.set_time(t2);
        for i in 0..a.obstacle_count() {
            prop_assert_eq!(a.obstacle_vertices(i), b.obstacle_vertices(i));
            for p in a.obstacle_vertices(i) {
                prop_assert!(p[0] >= -1e-6 && p[0] <= 1200.0 + 1e-6);
                prop_assert!(p[1] >= -1e-6 && p[1] <= 800.0 + 1e-6);
            }
            // Rigid translation: shape unchanged.
            let (va, v0) = (a.obstacle_vertices(i).to_vec(), World::new(&s).obstacle_vertices(i).to_vec());
            let d0 = geometry::sub(va[0], v0[0]);
            for (p, q) in va.iter().zip(&v0) {
                let d = geometry::sub(*p, *q);
                prop_assert!((d[0] - d0[0]).abs() < 1e-9 && (d[1] - d0[1]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn status_matches_brute_force(
        seed in 0u64..500, x in -20.0f64..1220.0, y in -20.0f64..820.0,
        r in 0.0f64..5.0, t in 0.0f64..600.0,
    ) {
        let mut w = World::new(&moving_map(seed));
        w.set_time(t);
        let st = w.status(x, y, r);
        let mut best = f64::INFINITY;
        let mut inside = false;
        for i in 0..w.obstacle_count() {
            let v = w.obstacle_vertices(i);
            let d = geometry::boundary_distance([x, y], v);
            let sd = if geometry::point_in_polygon([x, y], v) { inside = true; -d } else { d };
            best = best.min(sd);
        }
        prop_assert!((st.clearance_m - (best - r)).abs() < 1e-9);
        prop_assert_eq!(st.collision, inside || best <= r);
        prop_assert_eq!(st.out_of_map, x < r || y < r || x > 1200.0 - r || y > 800.0 - r);
        let td = (x - 1100.0).hypot(y - 400.0);
        prop_assert!((st.target_distance_m - td).abs() < 1e-9);
        prop_assert_eq!(st.target_reached, td <= 10.0);
    }
}
