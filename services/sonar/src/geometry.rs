//! Planar geometry on `[x, y]` points (x north, y east, metres): polygons, segments, rays.
//!
//! Everything is exact f64 arithmetic with no allocation; polygons are slices of vertices in
//! either orientation, implicitly closed (the last vertex connects back to the first).

/// A point or vector `[x_north_m, y_east_m]`.
pub type Point = [f64; 2];

/// `a - b`.
#[inline]
pub fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

/// Dot product.
#[inline]
pub fn dot(a: Point, b: Point) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// z component of the cross product `a x b`.
#[inline]
pub fn cross(a: Point, b: Point) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// Euclidean norm.
#[inline]
pub fn norm(a: Point) -> f64 {
    a[0].hypot(a[1])
}

/// Twice the signed area (positive when the vertices turn from x towards y).
pub fn signed_area2(v: &[Point]) -> f64 {
    let n = v.len();
    let mut s = 0.0;
    for i in 0..n {
        s += cross(v[i], v[(i + 1) % n]);
    }
    s
}

/// Area centroid of a simple polygon; the vertex mean if the area is zero.
pub fn centroid(v: &[Point]) -> Point {
    let n = v.len();
    if n == 0 {
        return [0.0, 0.0];
    }
    // Shift to the first vertex for accuracy far from the origin.
    let o = v[0];
    let (mut a2, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let p = sub(v[i], o);
        let q = sub(v[(i + 1) % n], o);
        let c = cross(p, q);
        a2 += c;
        cx += (p[0] + q[0]) * c;
        cy += (p[1] + q[1]) * c;
    }
    if a2.abs() < 1e-12 {
        let (sx, sy) = v.iter().fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
        return [sx / n as f64, sy / n as f64];
    }
    [o[0] + cx / (3.0 * a2), o[1] + cy / (3.0 * a2)]
}

/// Whether `p` lies strictly inside or on the boundary of the polygon (crossing number).
pub fn point_in_polygon(p: Point, v: &[Point]) -> bool {
    let n = v.len();
    if n < 3 {
        return false;
    }
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (v[j], v[i]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside || boundary_distance(p, v) == 0.0
}

/// Distance from `p` to the segment `a`-`b`.
#[inline]
pub fn point_segment_distance(p: Point, a: Point, b: Point) -> f64 {
    let ab = sub(b, a);
    let ap = sub(p, a);
    let l2 = dot(ab, ab);
    let t = if l2 > 0.0 { (dot(ap, ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    norm([ap[0] - t * ab[0], ap[1] - t * ab[1]])
}

/// Distance from `p` to the polygon's boundary (not signed).
pub fn boundary_distance(p: Point, v: &[Point]) -> f64 {
    let n = v.len();
    let mut d = f64::INFINITY;
    for i in 0..n {
        d = d.min(point_segment_distance(p, v[i], v[(i + 1) % n]));
    }
    d
}

/// Distance along the unit ray `o + t * dir` (t >= 0) to the segment `a`-`b`, if it crosses it.
///
/// A ray parallel to the segment never hits it (collinear grazing is reported by the
/// neighbouring edges at their shared vertex).
#[inline]
pub fn ray_segment(o: Point, dir: Point, a: Point, b: Point) -> Option<f64> {
    let e = sub(b, a);
    let den = cross(dir, e);
    if den == 0.0 {
        return None;
    }
    let ao = sub(a, o);
    let t = cross(ao, e) / den;
    let s = cross(ao, dir) / den;
    const TOL: f64 = 1e-12;
    if t >= 0.0 && (-TOL..=1.0 + TOL).contains(&s) { Some(t) } else { None }
}

fn orient(a: Point, b: Point, c: Point) -> f64 {
    cross(sub(b, a), sub(c, a))
}

fn on_segment(a: Point, b: Point, p: Point) -> bool {
    p[0] >= a[0].min(b[0])
        && p[0] <= a[0].max(b[0])
        && p[1] >= a[1].min(b[1])
        && p[1] <= a[1].max(b[1])
}

/// Whether the closed segments `a`-`b` and `c`-`d` share at least one point.
pub fn segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool {
    let d1 = orient(c, d, a);
    let d2 = orient(c, d, b);
    let d3 = orient(a, b, c);
    let d4 = orient(a, b, d);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on_segment(c, d, a))
        || (d2 == 0.0 && on_segment(c, d, b))
        || (d3 == 0.0 && on_segment(a, b, c))
        || (d4 == 0.0 && on_segment(a, b, d))
}

/// Checks that the polygon is simple: no two non-adjacent edges touch, and adjacent edges
/// share only their common vertex. Returns the first offending pair of edge indices
/// (edge `i` runs from vertex `i` to vertex `i + 1`).
pub fn find_self_intersection(v: &[Point]) -> Option<(usize, usize)> {
    let n = v.len();
    for i in 0..n {
        let (a, b) = (v[i], v[(i + 1) % n]);
        for j in i + 1..n {
            let (c, d) = (v[j], v[(j + 1) % n]);
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                // Adjacent edges overlap only if they fold back onto each other.
                let (shared, p, q) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                let u = sub(p, shared);
                let w = sub(q, shared);
                if cross(u, w) == 0.0 && dot(u, w) > 0.0 {
                    return Some((i, j));
                }
            } else if segments_intersect(a, b, c, d) {
                return Some((i, j));
            }
        }
    }
    None
}

/// Whether the polygon shares any point with the axis-aligned rectangle
/// `[0, x_max] x [0, y_max]`.
pub fn polygon_touches_rect(v: &[Point], x_max: f64, y_max: f64) -> bool {
    let inside = |p: Point| p[0] >= 0.0 && p[0] <= x_max && p[1] >= 0.0 && p[1] <= y_max;
    if v.iter().any(|&p| inside(p)) {
        return true;
    }
    let corners = [[0.0, 0.0], [x_max, 0.0], [x_max, y_max], [0.0, y_max]];
    if corners.iter().any(|&c| point_in_polygon(c, v)) {
        return true;
    }
    let n = v.len();
    (0..n).any(|i| {
        (0..4).any(|k| segments_intersect(v[i], v[(i + 1) % n], corners[k], corners[(k + 1) % 4]))
    })
}

/// Wraps an angle to `(-pi, pi]`.
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w += TAU;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: [Point; 4] = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];

    #[test]
    fn square_area_centroid_and_inside() {
        assert_eq!(signed_area2(&SQUARE), 200.0);
        assert_eq!(centroid(&SQUARE), [5.0, 5.0]);
        assert!(point_in_polygon([5.0, 5.0], &SQUARE));
        assert!(point_in_polygon([10.0, 5.0], &SQUARE), "boundary counts as inside");
        assert!(!point_in_polygon([10.1, 5.0], &SQUARE));
        assert_eq!(boundary_distance([5.0, 5.0], &SQUARE), 5.0);
        assert_eq!(boundary_distance([13.0, 14.0], &SQUARE), 5.0);
    }

    #[test]
    fn ray_hits_segment_at_exact_distance() {
        let t = ray_segment([0.0, 0.0], [1.0, 0.0], [50.0, -5.0], [50.0, 5.0]);
        assert_eq!(t, Some(50.0));
        assert_eq!(ray_segment([0.0, 0.0], [-1.0, 0.0], [50.0, -5.0], [50.0, 5.0]), None);
        assert_eq!(ray_segment([0.0, 0.0], [1.0, 0.0], [50.0, 1.0], [50.0, 5.0]), None);
    }

    #[test]
    fn bow_tie_is_not_simple_and_l_shape_is() {
        let bow = [[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]];
        assert!(find_self_intersection(&bow).is_some());
        let l = [[0.0, 0.0], [30.0, 0.0], [30.0, 10.0], [10.0, 10.0], [10.0, 40.0], [0.0, 40.0]];
        assert_eq!(find_self_intersection(&l), None);
        let spike = [[0.0, 0.0], [10.0, 0.0], [5.0, 0.0], [5.0, 5.0]];
        assert!(find_self_intersection(&spike).is_some());
    }

    #[test]
    fn wrap_pi_range() {
        use std::f64::consts::PI;
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-15);
        assert!((wrap_pi(-0.5 - 2.0 * PI) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn polygon_rect_overlap() {
        let far = [[2000.0, 0.0], [2010.0, 0.0], [2010.0, 10.0]];
        assert!(!polygon_touches_rect(&far, 1200.0, 800.0));
        assert!(polygon_touches_rect(&SQUARE, 1200.0, 800.0));
        // A big triangle covering the map with no vertex inside it.
        let big = [[-5000.0, -5000.0], [5000.0, -5000.0], [0.0, 5000.0]];
        assert!(polygon_touches_rect(&big, 1200.0, 800.0));
    }
}
