//! Scenario files (TOML) and the paper's random learning maps.
//!
//! The schema is documented in `docs/scenario-format.md`. Coordinates are `[x, y]` pairs in
//! metres with x north and y east; the map spans x in `[0, height_m]`, y in `[0, width_m]`.
//! Parsing ([`Scenario::from_toml_str`]) rejects unknown keys; [`Scenario::load`] also runs
//! [`Scenario::validate`] with a point vehicle (hull radius 0), so a loaded scenario is always
//! geometrically sound; call `validate(hull_radius_m)` again to check the start against a real hull.
//! A [`Scenario`] serialises back to the same schema with `toml::to_string` (round-trip tested),
//! e.g. to save a learning map as a file.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::geometry::{self, Point};

/// 8 knots in metres per second (the paper's cruise speed).
pub const EIGHT_KNOTS_MPS: f64 = 8.0 * 1852.0 / 3600.0;
/// Default mission time limit, seconds.
pub const DEFAULT_TIME_LIMIT_S: f64 = 600.0;
/// Default target radius, metres.
pub const DEFAULT_TARGET_RADIUS_M: f64 = 10.0;
/// Default side-length range of random rectangles, metres (the paper: between 20 and 30 m).
pub const DEFAULT_SIDE_RANGE_M: [f64; 2] = [20.0, 30.0];
/// Default clear zone around start and target for random rectangles, metres.
pub const DEFAULT_CLEAR_ZONE_M: f64 = 50.0;
/// Largest `time_limit_s` accepted (one day): the supervisor sizes its per-cycle tables from it.
pub const MAX_TIME_LIMIT_S: f64 = 86_400.0;
/// Largest map side accepted, metres (1000 km): figures and grids are sized from the map.
pub const MAX_MAP_SIDE_M: f64 = 1e6;
/// Largest coordinate magnitude of an obstacle's corner, metres (ten maps of the largest size).
pub const MAX_COORDINATE_M: f64 = 1e7;
/// Largest `random.count` accepted.
pub const MAX_RANDOM_COUNT: usize = 10_000;

/// Errors of loading, parsing and validating a scenario; each names the file (or scenario)
/// and the offending field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The scenario file could not be read.
    #[error("{path}: cannot read scenario file: {error}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error (part of the message, so not repeated as a source).
        error: std::io::Error,
    },
    /// The text is not TOML of the scenario schema (syntax, unknown or missing key, wrong type).
    #[error("{origin}:{line}:{column}: {message}")]
    Parse {
        /// File name or other origin of the text.
        origin: String,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error.
        column: usize,
        /// The parser's message (names the key).
        message: String,
    },
    /// A value is out of range or inconsistent with the rest of the scenario.
    #[error("{origin}: field `{field}`: {reason}")]
    Invalid {
        /// File name or other origin of the scenario.
        origin: String,
        /// Dotted path of the field, e.g. `obstacles[3].size`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// A complete scenario: map, start, target, obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Human-readable name.
    pub name: String,
    /// Map size (default 800 m east x 1200 m north).
    #[serde(default)]
    pub map: MapSpec,
    /// Start pose and speed.
    pub start: StartSpec,
    /// Target position and radius.
    pub target: TargetSpec,
    /// Mission time limit, seconds (default 600).
    #[serde(default = "default_time_limit_s")]
    pub time_limit_s: f64,
    /// Explicit obstacles.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Optional seeded generator of extra random rectangles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random: Option<RandomSpec>,
}

fn default_time_limit_s() -> f64 {
    DEFAULT_TIME_LIMIT_S
}

/// Map size. The map is the rectangle x in `[0, height_m]` (north), y in `[0, width_m]` (east).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapSpec {
    /// East extent (y), metres.
    pub width_m: f64,
    /// North extent (x), metres.
    pub height_m: f64,
}

impl Default for MapSpec {
    fn default() -> Self {
        Self { width_m: 800.0, height_m: 1200.0 }
    }
}

/// Start pose and speed of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartSpec {
    /// North position, metres.
    pub x_m: f64,
    /// East position, metres.
    pub y_m: f64,
    /// Heading from north towards east, degrees (default 0: north).
    #[serde(default)]
    pub heading_deg: f64,
    /// Initial surge speed, m/s (default 8 kn).
    #[serde(default = "default_speed")]
    pub speed_mps: f64,
}

fn default_speed() -> f64 {
    EIGHT_KNOTS_MPS
}

/// The target: reached when the vehicle's centre is within `radius_m` of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// North position, metres.
    pub x_m: f64,
    /// East position, metres.
    pub y_m: f64,
    /// Radius, metres (default 10).
    #[serde(default = "default_target_radius")]
    pub radius_m: f64,
}

fn default_target_radius() -> f64 {
    DEFAULT_TARGET_RADIUS_M
}

/// One obstacle, tagged by `shape` in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Obstacle {
    /// A rectangle given by centre, side lengths and rotation.
    Rectangle {
        /// Centre `[x, y]`, metres.
        center: Point,
        /// Side lengths `[along local x, along local y]`, metres; at rotation 0 the local x
        /// axis points north and the local y axis east.
        size: [f64; 2],
        /// Rotation about the centre, degrees, measured like a heading (from north towards
        /// east, clockwise seen from above). Default 0.
        #[serde(default)]
        rotation_deg: f64,
        /// Constant velocity `[vx, vy]`, m/s (default: static).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        velocity: Option<[f64; 2]>,
    },
    /// A simple polygon (concave allowed), vertices in either order.
    Polygon {
        /// Vertices `[x, y]`, metres; at least 3, implicitly closed.
        vertices: Vec<Point>,
        /// Constant velocity `[vx, vy]`, m/s (default: static).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        velocity: Option<[f64; 2]>,
    },
}

impl Obstacle {
    /// A static axis-aligned or rotated rectangle.
    pub fn rectangle(center: Point, size: [f64; 2], rotation_deg: f64) -> Self {
        Obstacle::Rectangle { center, size, rotation_deg, velocity: None }
    }

    /// The vertices at time 0, world frame. Rectangles list their corners counter-clockwise
    /// in the (x, y) plane.
    pub fn vertices(&self) -> Vec<Point> {
        match self {
            Obstacle::Rectangle { center, size, rotation_deg, .. } => {
                rectangle_corners(*center, *size, *rotation_deg).to_vec()
            }
            Obstacle::Polygon { vertices, .. } => vertices.clone(),
        }
    }

    /// The constant velocity `[vx, vy]` (zero when static), m/s.
    pub fn velocity(&self) -> [f64; 2] {
        match self {
            Obstacle::Rectangle { velocity, .. } | Obstacle::Polygon { velocity, .. } => {
                velocity.unwrap_or([0.0, 0.0])
            }
        }
    }

    /// Whether the obstacle moves.
    pub fn is_moving(&self) -> bool {
        self.velocity() != [0.0, 0.0]
    }
}

/// Corners of a rectangle, counter-clockwise in the (x, y) plane.
pub fn rectangle_corners(center: Point, size: [f64; 2], rotation_deg: f64) -> [Point; 4] {
    let (s, c) = rotation_deg.to_radians().sin_cos();
    let (hx, hy) = (size[0] / 2.0, size[1] / 2.0);
    let local = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
    local.map(|[a, b]| [center[0] + a * c - b * s, center[1] + a * s + b * c])
}

/// Seeded generator of random rectangles, added to the explicit obstacles.
///
/// Each rectangle draws its two sides uniformly in `side_range_m`, a rotation uniformly in
/// `[0, 90)` degrees if `rotated` (else axis-aligned), and its centre uniformly among the
/// positions that keep it wholly inside the map; a draw whose rectangle comes closer than
/// `clear_zone_m` to the start or target point is rejected and redrawn. Rectangles may
/// overlap each other. The stream is `ChaCha8Rng::seed_from_u64(seed)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomSpec {
    /// Number of rectangles.
    pub count: usize,
    /// Seed of the generator.
    pub seed: u64,
    /// `[min, max]` side length, metres (default `[20, 30]`).
    #[serde(default = "default_side_range")]
    pub side_range_m: [f64; 2],
    /// Minimum distance from start and target to any generated rectangle, metres (default 50).
    #[serde(default = "default_clear_zone")]
    pub clear_zone_m: f64,
    /// Rotate each rectangle by a uniform angle in `[0, 90)` degrees (default false).
    #[serde(default)]
    pub rotated: bool,
}

fn default_side_range() -> [f64; 2] {
    DEFAULT_SIDE_RANGE_M
}

fn default_clear_zone() -> f64 {
    DEFAULT_CLEAR_ZONE_M
}

impl RandomSpec {
    /// Draws the rectangles for a map with the given start and target points. Returns fewer
    /// than `count` only if `1000 * count + 1000` draws in total did not suffice (clear zones
    /// covering most of the map) or a side does not fit the map.
    pub fn generate(&self, map: &MapSpec, start: Point, target: Point) -> Vec<Obstacle> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut out = Vec::with_capacity(self.count.min(MAX_RANDOM_COUNT));
        let [lo, hi] = self.side_range_m;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo) {
            return out;
        }
        let mut attempts = 0usize;
        let max_attempts = 1000 * self.count.min(MAX_RANDOM_COUNT) + 1000;
        while out.len() < self.count.min(MAX_RANDOM_COUNT) && attempts < max_attempts {
            attempts += 1;
            let sx = if hi > lo { rng.random_range(lo..hi) } else { lo };
            let sy = if hi > lo { rng.random_range(lo..hi) } else { lo };
            let rot = if self.rotated { rng.random_range(0.0..90.0) } else { 0.0 };
            // Half extents of the rotated rectangle's bounding box.
            let (s, c) = f64::to_radians(rot).sin_cos();
            let hx = 0.5 * (sx * c.abs() + sy * s.abs());
            let hy = 0.5 * (sx * s.abs() + sy * c.abs());
            if 2.0 * hx >= map.height_m || 2.0 * hy >= map.width_m {
                return out;
            }
            let cx = rng.random_range(hx..map.height_m - hx);
            let cy = rng.random_range(hy..map.width_m - hy);
            let corners = rectangle_corners([cx, cy], [sx, sy], rot);
            let clear = |p: Point| {
                !geometry::point_in_polygon(p, &corners)
                    && geometry::boundary_distance(p, &corners) >= self.clear_zone_m
            };
            if clear(start) && clear(target) {
                out.push(Obstacle::rectangle([cx, cy], [sx, sy], rot));
            }
        }
        out
    }
}

/// The paper's learning map (Section 5.1): 800 m x 1200 m, `obstacle_count` axis-aligned
/// rectangles with sides uniform in `[20, 30]` m, start (x 100, y 400) heading north at 8 kn,
/// target (x 1100, y 400) with radius 10 m, 50 m clear zone around start and target, 600 s
/// limit. The rectangles are drawn by [`RandomSpec::generate`] with `seed` and stored as
/// explicit obstacles (`random` is `None`), so the map is fully visible to its users.
pub fn learning_map(obstacle_count: usize, seed: u64) -> Scenario {
    random_map(obstacle_count, seed, false)
}

/// [`learning_map`] with every rectangle rotated by an angle uniform in `[0, 90)` degrees
/// (the evaluation suite's "rotated rectangles"; a distribution no model learns on).
pub fn rotated_map(obstacle_count: usize, seed: u64) -> Scenario {
    let mut s = random_map(obstacle_count, seed, true);
    s.name = format!("rotated-{obstacle_count}-seed{seed}");
    s
}

fn random_map(obstacle_count: usize, seed: u64, rotated: bool) -> Scenario {
    let map = MapSpec::default();
    let start = StartSpec { x_m: 100.0, y_m: 400.0, heading_deg: 0.0, speed_mps: EIGHT_KNOTS_MPS };
    let target = TargetSpec { x_m: 1100.0, y_m: 400.0, radius_m: DEFAULT_TARGET_RADIUS_M };
    let spec = RandomSpec {
        count: obstacle_count,
        seed,
        side_range_m: DEFAULT_SIDE_RANGE_M,
        clear_zone_m: DEFAULT_CLEAR_ZONE_M,
        rotated,
    };
    let obstacles = spec.generate(&map, [start.x_m, start.y_m], [target.x_m, target.y_m]);
    Scenario {
        name: format!("learning-{obstacle_count}-seed{seed}"),
        map,
        start,
        target,
        time_limit_s: DEFAULT_TIME_LIMIT_S,
        obstacles,
        random: None,
    }
}

/// A dynamic version of [`learning_map`] (the statistical counterpart of the paper's designed
/// dynamic environment, Section 5.3): the map of `learning_map(obstacle_count, seed)` where the
/// first `moving` rectangles (the generator places them in random order, so any `moving` of
/// them) move at `speed_mps` in a direction drawn uniformly from `[0, 360)` degrees, reflected
/// at the map edges like every moving obstacle. The directions come from their own generator
/// (seeded from `seed`), so the rectangles are exactly those of the static map. `moving` is
/// capped at the number of rectangles; a non-finite or negative speed counts as 0 (static).
pub fn dynamic_map(obstacle_count: usize, moving: usize, speed_mps: f64, seed: u64) -> Scenario {
    let mut s = learning_map(obstacle_count, seed);
    s.name = format!("dynamic-{obstacle_count}-{moving}-seed{seed}");
    let speed = if speed_mps.is_finite() && speed_mps > 0.0 { speed_mps } else { 0.0 };
    // "moving" in ASCII: a fixed, documented stream separate from the rectangles' generator.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d6f_7669_6e67);
    for ob in s.obstacles.iter_mut().take(moving) {
        let dir = rng.random_range(0.0..std::f64::consts::TAU);
        let v = [speed * dir.cos(), speed * dir.sin()];
        match ob {
            Obstacle::Rectangle { velocity, .. } | Obstacle::Polygon { velocity, .. } => {
                *velocity = (speed > 0.0).then_some(v);
            }
        }
    }
    s
}

/// Line and column (1-based) of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text.as_bytes()[..offset];
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let col = before.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
    (line, col)
}

/// The last table header (`[x]` or `[[x]]`) at or above 1-based `line`.
fn enclosing_table(text: &str, line: usize) -> Option<String> {
    text.lines()
        .take(line)
        .map(str::trim)
        .filter(|l| l.starts_with('['))
        .last()
        .map(|l| l.split('#').next().unwrap_or(l).trim().to_string())
}

impl Scenario {
    /// Reads, parses and validates (with hull radius 0) a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|error| ScenarioError::Read { path: origin.clone(), error })?;
        Self::from_toml_str(&text, &origin)
    }

    /// Reads a scenario file and validates it for a vehicle of hull radius `hull_radius_m`.
    pub fn load_for_hull(path: &Path, hull_radius_m: f64) -> Result<Scenario, ScenarioError> {
        let s = Self::load(path)?;
        s.validate_in(hull_radius_m, &path.display().to_string())?;
        Ok(s)
    }

    /// Parses and validates (with hull radius 0) scenario TOML; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|r| line_col(text, r.start)).unwrap_or((1, 1));
            let mut message = e.message().trim().replace('\n', " ");
            if let Some(table) = enclosing_table(text, line) {
                message.push_str(&format!(" (in {table})"));
            }
            ScenarioError::Parse { origin: origin.to_string(), line, column, message }
        })?;
        s.validate_in(0.0, origin)?;
        Ok(s)
    }

    /// All obstacles: the explicit ones followed by those of the `random` generator.
    pub fn all_obstacles(&self) -> Vec<Obstacle> {
        let mut v = self.obstacles.clone();
        if let Some(r) = &self.random {
            v.extend(r.generate(
                &self.map,
                [self.start.x_m, self.start.y_m],
                [self.target.x_m, self.target.y_m],
            ));
        }
        v
    }

    /// Checks every value (finite, positive sizes, simple polygons, obstacles touching the
    /// map, moving obstacles starting inside it, start circle clear of obstacles and inside
    /// the map, target inside the map and not inside an obstacle).
    pub fn validate(&self, hull_radius_m: f64) -> Result<(), ScenarioError> {
        self.validate_in(hull_radius_m, &format!("scenario `{}`", self.name))
    }

    fn validate_in(&self, hull_radius_m: f64, origin: &str) -> Result<(), ScenarioError> {
        let bad = |field: &str, reason: String| ScenarioError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            reason,
        };
        let finite = |field: &str, v: f64| {
            if v.is_finite() { Ok(()) } else { Err(bad(field, format!("must be finite, got {v}"))) }
        };
        let positive = |field: &str, v: f64| {
            finite(field, v)?;
            if v > 0.0 { Ok(()) } else { Err(bad(field, format!("must be positive, got {v}"))) }
        };
        if !(hull_radius_m.is_finite() && hull_radius_m >= 0.0) {
            return Err(bad(
                "hull_radius_m",
                format!("must be finite and >= 0, got {hull_radius_m}"),
            ));
        }
        positive("map.width_m", self.map.width_m)?;
        positive("map.height_m", self.map.height_m)?;
        for (field, v) in [("map.width_m", self.map.width_m), ("map.height_m", self.map.height_m)] {
            if v > MAX_MAP_SIDE_M {
                return Err(bad(field, format!("must be at most {MAX_MAP_SIDE_M} m, got {v}")));
            }
        }
        positive("time_limit_s", self.time_limit_s)?;
        if self.time_limit_s > MAX_TIME_LIMIT_S {
            return Err(bad(
                "time_limit_s",
                format!(
                    "must be at most {MAX_TIME_LIMIT_S} s (one day), got {}",
                    self.time_limit_s
                ),
            ));
        }
        let (h, w) = (self.map.height_m, self.map.width_m);

        let st = &self.start;
        finite("start.x_m", st.x_m)?;
        finite("start.y_m", st.y_m)?;
        finite("start.heading_deg", st.heading_deg)?;
        finite("start.speed_mps", st.speed_mps)?;
        if st.speed_mps < 0.0 {
            return Err(bad("start.speed_mps", format!("must be >= 0, got {}", st.speed_mps)));
        }
        let r = hull_radius_m;
        if st.x_m - r < 0.0 || st.x_m + r > h || st.y_m - r < 0.0 || st.y_m + r > w {
            return Err(bad(
                "start",
                format!(
                    "vehicle circle at (x {}, y {}) with hull radius {r} m is not inside the \
                     {w} m x {h} m map",
                    st.x_m, st.y_m
                ),
            ));
        }
        let tg = &self.target;
        finite("target.x_m", tg.x_m)?;
        finite("target.y_m", tg.y_m)?;
        positive("target.radius_m", tg.radius_m)?;
        if tg.x_m < 0.0 || tg.x_m > h || tg.y_m < 0.0 || tg.y_m > w {
            return Err(bad(
                "target",
                format!("(x {}, y {}) is outside the {w} m x {h} m map", tg.x_m, tg.y_m),
            ));
        }

        for (i, ob) in self.obstacles.iter().enumerate() {
            let f = |name: &str| format!("obstacles[{i}].{name}");
            match ob {
                Obstacle::Rectangle { center, size, rotation_deg, .. } => {
                    finite(&f("center"), center[0])?;
                    finite(&f("center"), center[1])?;
                    positive(&f("size"), size[0])?;
                    positive(&f("size"), size[1])?;
                    finite(&f("rotation_deg"), *rotation_deg)?;
                }
                Obstacle::Polygon { vertices, .. } => {
                    if vertices.len() < 3 {
                        return Err(bad(
                            &f("vertices"),
                            format!("needs at least 3 vertices, got {}", vertices.len()),
                        ));
                    }
                    for (k, v) in vertices.iter().enumerate() {
                        finite(&f(&format!("vertices[{k}]")), v[0])?;
                        finite(&f(&format!("vertices[{k}]")), v[1])?;
                    }
                    if let Some((a, b)) = geometry::find_self_intersection(vertices) {
                        return Err(bad(
                            &f("vertices"),
                            format!("polygon is not simple: edge {a} touches edge {b}"),
                        ));
                    }
                    if geometry::signed_area2(vertices).abs() <= 1e-9 {
                        return Err(bad(&f("vertices"), "polygon has zero area".into()));
                    }
                }
            }
            let vel = ob.velocity();
            finite(&f("velocity"), vel[0])?;
            finite(&f("velocity"), vel[1])?;
            let verts = ob.vertices();
            if verts.iter().flatten().any(|c| c.abs() > MAX_COORDINATE_M) {
                // ray casting multiplies coordinates: beyond this they overflow to NaN ranges
                return Err(bad(
                    &format!("obstacles[{i}]"),
                    format!("reaches beyond +-{MAX_COORDINATE_M} m (size or position too large)"),
                ));
            }
            if !geometry::polygon_touches_rect(&verts, h, w) {
                return Err(bad(&format!("obstacles[{i}]"), "lies wholly outside the map".into()));
            }
            if ob.is_moving() {
                let inside =
                    verts.iter().all(|p| p[0] >= 0.0 && p[0] <= h && p[1] >= 0.0 && p[1] <= w);
                if !inside {
                    return Err(bad(
                        &format!("obstacles[{i}]"),
                        "a moving obstacle must start wholly inside the map (it is reflected \
                         at the map edges)"
                            .into(),
                    ));
                }
            }
        }

        if let Some(rs) = &self.random {
            if rs.count > MAX_RANDOM_COUNT {
                return Err(bad(
                    "random.count",
                    format!("must be at most {MAX_RANDOM_COUNT}, got {}", rs.count),
                ));
            }
            let [lo, hi] = rs.side_range_m;
            positive("random.side_range_m", lo)?;
            positive("random.side_range_m", hi)?;
            if hi < lo {
                return Err(bad("random.side_range_m", format!("min {lo} exceeds max {hi}")));
            }
            finite("random.clear_zone_m", rs.clear_zone_m)?;
            if rs.clear_zone_m < 0.0 {
                return Err(bad(
                    "random.clear_zone_m",
                    format!("must be >= 0, got {}", rs.clear_zone_m),
                ));
            }
            if hi * std::f64::consts::SQRT_2 >= h.min(w) {
                return Err(bad("random.side_range_m", format!("max {hi} m does not fit the map")));
            }
        }

        let all = self.all_obstacles();
        let n_explicit = self.obstacles.len();
        let name = |i: usize| {
            if i < n_explicit {
                format!("obstacles[{i}]")
            } else {
                format!("random (generated rectangle {})", i - n_explicit)
            }
        };
        if let Some(rs) = &self.random
            && all.len() - n_explicit < rs.count
        {
            return Err(bad(
                "random",
                format!(
                    "could place only {} of {} rectangles outside the clear zones",
                    all.len() - n_explicit,
                    rs.count
                ),
            ));
        }
        let sp = [st.x_m, st.y_m];
        let tp = [tg.x_m, tg.y_m];
        for (i, ob) in all.iter().enumerate() {
            let v = ob.vertices();
            let d = geometry::boundary_distance(sp, &v);
            if geometry::point_in_polygon(sp, &v) || d <= r {
                return Err(bad(
                    "start",
                    format!(
                        "vehicle at (x {}, y {}) with hull radius {r} m is inside or touching {}",
                        st.x_m,
                        st.y_m,
                        name(i)
                    ),
                ));
            }
            if geometry::point_in_polygon(tp, &v) {
                return Err(bad(
                    "target",
                    format!("(x {}, y {}) is inside {}", tg.x_m, tg.y_m, name(i)),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
[start]
x_m = 100.0
y_m = 400.0
[target]
x_m = 1100.0
y_m = 400.0
"#;

    fn parse(extra: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml_str(&format!("{MINIMAL}{extra}"), "test.toml")
    }

    fn err(extra: &str) -> String {
        parse(extra).unwrap_err().to_string()
    }

    #[test]
    fn minimal_file_takes_the_documented_defaults() {
        let s = parse("").unwrap();
        assert_eq!(s.map, MapSpec { width_m: 800.0, height_m: 1200.0 });
        assert_eq!(s.time_limit_s, 600.0);
        assert_eq!(s.target.radius_m, 10.0);
        assert_eq!(s.start.heading_deg, 0.0);
        assert!((s.start.speed_mps - 4.115_555).abs() < 1e-5);
        assert!(s.obstacles.is_empty() && s.random.is_none());
    }

    #[test]
    fn both_shapes_parse() {
        let s = parse(
            r#"
[[obstacles]]
shape = "rectangle"
center = [500.0, 400.0]
size = [30.0, 20.0]
rotation_deg = 30.0
velocity = [0.0, 4.0]
[[obstacles]]
shape = "polygon"
vertices = [[600.0, 300.0], [640.0, 300.0], [640.0, 340.0]]
"#,
        )
        .unwrap();
        assert_eq!(s.obstacles.len(), 2);
        assert_eq!(s.obstacles[0].velocity(), [0.0, 4.0]);
        assert!(!s.obstacles[1].is_moving());
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name_and_line() {
        let e = err("colour = 3\n");
        assert!(e.starts_with("test.toml:9:1: unknown field `colour`"), "{e}");
        assert!(e.ends_with("(in [target])"), "{e}");
        let e = err(
            "[[obstacles]]\nshape = \"rectangle\"\ncenter = [1.0, 1.0]\nsize = [1.0, 1.0]\nspin = 2.0\n",
        );
        assert!(e.contains("spin"), "{e}");
        let e = err("[[obstacles]]\nshape = \"circle\"\n");
        assert!(e.contains("circle"), "{e}");
        let e = Scenario::from_toml_str("name = \"x\"\n[start]\nx_m = 1.0\n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("y_m") || e.contains("target"), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
    }

    #[test]
    fn invalid_values_name_the_field() {
        let s = MINIMAL.replace("x_m = 100.0", "x_m = nan");
        let e = Scenario::from_toml_str(&s, "a.toml").unwrap_err().to_string();
        assert_eq!(e, "a.toml: field `start.x_m`: must be finite, got NaN");
        let e = err("[map]\nwidth_m = -5.0\n");
        assert!(e.contains("`map.width_m`: must be positive"), "{e}");
        let e = err(
            "[[obstacles]]\nshape = \"rectangle\"\ncenter = [500.0, 400.0]\nsize = [0.0, 3.0]\n",
        );
        assert!(e.contains("`obstacles[0].size`: must be positive"), "{e}");
        let e = err(
            "[[obstacles]]\nshape = \"rectangle\"\ncenter = [5000.0, 400.0]\nsize = [10.0, 3.0]\n",
        );
        assert!(e.contains("`obstacles[0]`: lies wholly outside the map"), "{e}");
        let e = err(
            "[[obstacles]]\nshape = \"rectangle\"\ncenter = [100.0, 400.0]\nsize = [10.0, 10.0]\n",
        );
        assert!(e.contains("`start`") && e.contains("obstacles[0]"), "{e}");
        let e = err(
            "[[obstacles]]\nshape = \"polygon\"\nvertices = [[500.0, 300.0], [520.0, 320.0], [520.0, 300.0], [500.0, 320.0]]\n",
        );
        assert!(e.contains("`obstacles[0].vertices`: polygon is not simple"), "{e}");
        let s = MINIMAL.replace("x_m = 1100.0", "x_m = 1300.0");
        let e = Scenario::from_toml_str(&s, "a.toml").unwrap_err().to_string();
        assert!(e.contains("`target`") && e.contains("outside"), "{e}");
        let e = err(
            "[[obstacles]]\nshape = \"rectangle\"\ncenter = [500.0, 2.0]\nsize = [10.0, 10.0]\nvelocity = [1.0, 0.0]\n",
        );
        assert!(e.contains("moving obstacle must start wholly inside"), "{e}");
    }

    #[test]
    fn hull_radius_matters_for_the_start() {
        let s = parse(
            "[[obstacles]]\nshape = \"rectangle\"\ncenter = [110.0, 400.0]\nsize = [10.0, 10.0]\n",
        )
        .unwrap();
        // The rectangle's near side is at x = 105: 5 m from the start.
        assert!(s.validate(4.9).is_ok());
        let e = s.validate(5.0).unwrap_err().to_string();
        assert!(e.contains("scenario `t`: field `start`"), "{e}");
    }

    #[test]
    fn learning_map_matches_the_paper_distribution() {
        for seed in 0..5 {
            let m = learning_map(30, seed);
            assert_eq!(m.obstacles.len(), 30);
            m.validate(3.0).unwrap();
            for ob in &m.obstacles {
                let Obstacle::Rectangle { center, size, rotation_deg, velocity } = ob else {
                    panic!("not a rectangle")
                };
                assert!(size.iter().all(|s| (20.0..30.0).contains(s)), "{size:?}");
                assert_eq!(*rotation_deg, 0.0);
                assert!(velocity.is_none());
                let v = ob.vertices();
                assert!(
                    v.iter()
                        .all(|p| (0.0..=1200.0).contains(&p[0]) && (0.0..=800.0).contains(&p[1]))
                );
                for p in [[100.0, 400.0], [1100.0, 400.0]] {
                    assert!(geometry::boundary_distance(p, &v) >= 50.0, "{center:?}");
                }
            }
        }
        assert_eq!(learning_map(30, 7), learning_map(30, 7));
        assert_ne!(learning_map(30, 7), learning_map(30, 8));
        assert_eq!(learning_map(80, 1).obstacles.len(), 80);
    }

    #[test]
    fn random_section_adds_seeded_rectangles() {
        let s = parse("[random]\ncount = 12\nseed = 3\nrotated = true\n").unwrap();
        let all = s.all_obstacles();
        assert_eq!(all.len(), 12);
        assert_eq!(all, s.all_obstacles());
        let rotated = all
            .iter()
            .filter(
                |o| matches!(o, Obstacle::Rectangle { rotation_deg, .. } if *rotation_deg != 0.0),
            )
            .count();
        assert_eq!(rotated, 12);
    }

    #[test]
    fn dynamic_map_moves_the_first_rectangles_of_the_static_map() {
        let base = learning_map(60, 11);
        let d = dynamic_map(60, 30, EIGHT_KNOTS_MPS, 11);
        assert_eq!(d.obstacles.len(), base.obstacles.len());
        assert_eq!(d, dynamic_map(60, 30, EIGHT_KNOTS_MPS, 11), "deterministic");
        assert_ne!(d.obstacles, dynamic_map(60, 30, EIGHT_KNOTS_MPS, 12).obstacles);
        let mut angles = Vec::new();
        for (i, (a, b)) in d.obstacles.iter().zip(&base.obstacles).enumerate() {
            let (
                Obstacle::Rectangle { center: ca, size: sa, .. },
                Obstacle::Rectangle { center: cb, size: sb, .. },
            ) = (a, b)
            else {
                panic!("learning maps hold rectangles");
            };
            assert_eq!((ca, sa), (cb, sb), "same rectangles as the static map");
            let v = a.velocity();
            if i < 30 {
                assert!((v[0].hypot(v[1]) - EIGHT_KNOTS_MPS).abs() < 1e-9, "obstacle {i}: {v:?}");
                angles.push(v[1].atan2(v[0]));
            } else {
                assert!(!a.is_moving(), "obstacle {i} must stay static");
            }
        }
        // Directions spread over the circle, not one heading.
        assert!(angles.iter().any(|&a| a > 1.0) && angles.iter().any(|&a| a < -1.0), "{angles:?}");
        assert!(dynamic_map(30, 100, EIGHT_KNOTS_MPS, 1).obstacles.iter().all(|o| o.is_moving()));
        assert!(dynamic_map(30, 30, f64::NAN, 1).obstacles.iter().all(|o| !o.is_moving()));
    }

    #[test]
    fn learning_map_round_trips_through_toml() {
        let m = learning_map(30, 4);
        let text = toml::to_string(&m).unwrap();
        let back = Scenario::from_toml_str(&text, "round-trip").unwrap();
        assert_eq!(back, m);
    }
}
