//! The network's input, assembled from the last T scans and the policy's last T outputs.
//!
//! Conventions (also in `docs/model-format.md`):
//! - grid `[H = 80][W = T]`, row-major: `grid[beam * T + t]` is beam `beam` (0 = port-most)
//!   of scan `t`, `t = 0` the oldest and `t = T - 1` the newest;
//! - side `[target bearing relative to the heading (rad, wrapped to (-pi, pi]), target
//!   distance (m), then T pairs (yaw_delta_rad, speed_mps), oldest first]` = 22 values;
//! - before T scans exist, the missing older scans repeat the first scan; before T outputs
//!   exist, the missing ones are (0, initial speed) -- the state of a vehicle cruising
//!   straight ahead. Until the first scan arrives, the grid reads `MAX_RANGE_M` (no returns).

use shared_types::{BEAM_COUNT, HISTORY_T, MAX_RANGE_M, Pose};

use crate::prediction::{InputLayout, MAX_PREDICTED, Predictor};

/// Grid values per sample.
pub const GRID_LEN: usize = BEAM_COUNT * HISTORY_T;
/// Side values per sample.
pub const SIDE_LEN: usize = 2 + 2 * HISTORY_T;
/// Grid values per sample of the widest layout (T scans and [`MAX_PREDICTED`] predictions).
pub const MAX_GRID_LEN: usize = BEAM_COUNT * (HISTORY_T + MAX_PREDICTED);

/// The last T scans and the last T policy outputs, in fixed arrays (no heap).
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyHistory {
    /// Ring of scans; `scans[(head + t) % T]` is the t-th oldest.
    scans: [[f32; BEAM_COUNT]; HISTORY_T],
    /// Ring of (yaw_delta_rad, speed_mps); same indexing, own head.
    outputs: [[f32; 2]; HISTORY_T],
    scan_head: usize,
    output_head: usize,
    scan_count: u64,
}

impl PolicyHistory {
    /// An empty history: no scans, outputs (0, `initial_speed_mps`).
    pub fn new(initial_speed_mps: f32) -> Self {
        Self {
            scans: [[MAX_RANGE_M; BEAM_COUNT]; HISTORY_T],
            outputs: [[0.0, initial_speed_mps]; HISTORY_T],
            scan_head: 0,
            output_head: 0,
            scan_count: 0,
        }
    }

    /// Back to the state of [`PolicyHistory::new`].
    pub fn reset(&mut self, initial_speed_mps: f32) {
        *self = Self::new(initial_speed_mps);
    }

    /// Scans pushed since the last reset.
    pub fn scan_count(&self) -> u64 {
        self.scan_count
    }

    /// Appends the newest scan (the first one fills the whole history).
    pub fn push_scan(&mut self, ranges: &[f32; BEAM_COUNT]) {
        if self.scan_count == 0 {
            self.scans = [*ranges; HISTORY_T];
            self.scan_head = 0;
        } else {
            // Overwrite the oldest, which becomes the newest.
            self.scans[self.scan_head] = *ranges;
            self.scan_head = (self.scan_head + 1) % HISTORY_T;
        }
        self.scan_count += 1;
    }

    /// Appends the newest output of the policy.
    pub fn push_output(&mut self, yaw_delta_rad: f32, speed_mps: f32) {
        self.outputs[self.output_head] = [yaw_delta_rad, speed_mps];
        self.output_head = (self.output_head + 1) % HISTORY_T;
    }

    /// Replaces the newest output (e.g. with the command actually executed when another
    /// driver overrode the policy; used by the lab's DAgger rounds).
    pub fn replace_last_output(&mut self, yaw_delta_rad: f32, speed_mps: f32) {
        let newest = (self.output_head + HISTORY_T - 1) % HISTORY_T;
        self.outputs[newest] = [yaw_delta_rad, speed_mps];
    }

    /// Writes the network input: `grid` (`GRID_LEN` values) and `side` (`SIDE_LEN`).
    ///
    /// # Panics
    /// If `grid` or `side` is shorter than the layout above.
    pub fn features(
        &self,
        target_bearing_rad: f32,
        target_distance_m: f32,
        grid: &mut [f32],
        side: &mut [f32],
    ) {
        self.write_scans(HISTORY_T, grid);
        self.write_side(target_bearing_rad, target_distance_m, side);
    }

    /// Writes the T scans into columns `0..T` of a grid `width` columns wide.
    fn write_scans(&self, width: usize, grid: &mut [f32]) {
        let grid = &mut grid[..BEAM_COUNT * width];
        for t in 0..HISTORY_T {
            let scan = &self.scans[(self.scan_head + t) % HISTORY_T];
            for (b, &r) in scan.iter().enumerate() {
                grid[b * width + t] = r;
            }
        }
    }

    /// The newest scan (`MAX_RANGE_M` everywhere before the first).
    pub fn newest_scan(&self) -> &[f32; BEAM_COUNT] {
        &self.scans[(self.scan_head + HISTORY_T - 1) % HISTORY_T]
    }

    fn write_side(&self, target_bearing_rad: f32, target_distance_m: f32, side: &mut [f32]) {
        side[0] = target_bearing_rad;
        side[1] = target_distance_m;
        for t in 0..HISTORY_T {
            let o = &self.outputs[(self.output_head + t) % HISTORY_T];
            side[2 + 2 * t] = o[0];
            side[3 + 2 * t] = o[1];
        }
    }
}

/// The whole network input of a model's [`InputLayout`]: the [`PolicyHistory`] and, for a
/// layout with predicted scans, the [`Predictor`] fed with the same scans. The CNN policy and
/// the lab's dataset generation both build their samples with it, so a model sees at run time
/// exactly what it was trained on. Allocates nothing after construction.
#[derive(Debug, Clone)]
pub struct PolicyInput {
    history: PolicyHistory,
    predictor: Option<Predictor>,
    width: usize,
    pose: Pose,
}

impl PolicyInput {
    /// The input of `layout` (validated) with an empty history.
    pub fn new(layout: &InputLayout) -> Result<Self, String> {
        layout.validate()?;
        let predictor = (!layout.is_standard()).then(|| Predictor::new(layout)).transpose()?;
        Ok(Self {
            history: PolicyHistory::new(0.0),
            predictor,
            width: layout.grid_width(),
            pose: Pose::default(),
        })
    }

    /// Grid values per sample (80 x width).
    pub fn grid_len(&self) -> usize {
        BEAM_COUNT * self.width
    }

    /// The scan and output history.
    pub fn history(&self) -> &PolicyHistory {
        &self.history
    }

    /// The predictor, for a layout with predicted scans.
    pub fn predictor(&self) -> Option<&Predictor> {
        self.predictor.as_ref()
    }

    /// Scans pushed since the last reset.
    pub fn scan_count(&self) -> u64 {
        self.history.scan_count()
    }

    /// Forgets everything: outputs (0, `initial_speed_mps`), no scans, no tracks.
    pub fn reset(&mut self, initial_speed_mps: f32) {
        self.history.reset(initial_speed_mps);
        if let Some(p) = &mut self.predictor {
            p.reset();
        }
    }

    /// Appends the newest (sanitised) scan, taken at `time_s` from `pose`.
    pub fn push_scan(&mut self, time_s: f64, pose: Pose, ranges: &[f32; BEAM_COUNT]) {
        self.history.push_scan(ranges);
        self.pose = pose;
        if let Some(p) = &mut self.predictor {
            p.push_scan(time_s, pose, ranges);
        }
    }

    /// Appends the newest output of the policy.
    pub fn push_output(&mut self, yaw_delta_rad: f32, speed_mps: f32) {
        self.history.push_output(yaw_delta_rad, speed_mps);
    }

    /// Replaces the newest output (see [`PolicyHistory::replace_last_output`]).
    pub fn replace_last_output(&mut self, yaw_delta_rad: f32, speed_mps: f32) {
        self.history.replace_last_output(yaw_delta_rad, speed_mps);
    }

    /// Writes the network input: `grid` ([`PolicyInput::grid_len`] values, `grid[beam * W +
    /// t]`, the T scans then the predicted scans) and `side` (`SIDE_LEN`).
    ///
    /// # Panics
    /// If `grid` or `side` is shorter than that.
    pub fn features(
        &self,
        target_bearing_rad: f32,
        target_distance_m: f32,
        grid: &mut [f32],
        side: &mut [f32],
    ) {
        let w = self.width;
        self.history.write_scans(w, grid);
        self.history.write_side(target_bearing_rad, target_distance_m, side);
        if let Some(p) = &self.predictor {
            let mut column = [MAX_RANGE_M; BEAM_COUNT];
            for k in 0..p.count() {
                p.predict(k, self.pose, self.history.newest_scan(), &mut column);
                for (b, &r) in column.iter().enumerate() {
                    grid[b * w + HISTORY_T + k] = r;
                }
            }
        }
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let mut w = a.rem_euclid(tau);
    if w > std::f64::consts::PI {
        w -= tau;
    }
    w
}

/// The target's bearing relative to the heading (radians, wrapped to (-pi, pi], positive =
/// starboard, i.e. clockwise as the heading) and its distance (m) from `pose`.
pub fn target_relative(pose: Pose, target_x: f64, target_y: f64) -> (f64, f64) {
    let (dx, dy) = (target_x - pose.x_m, target_y - pose.y_m);
    let bearing = dy.atan2(dx); // from north towards east
    (wrap_angle(bearing - pose.psi_rad), dx.hypot(dy))
}
