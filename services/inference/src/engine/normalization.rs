//! The Min-Max normalisation of the inputs and outputs ([`Normalization`], stored in the model
//! file; re-exported by [`crate::model`]) and its precomputed per-input form
//! ([`InputScaling`]) the forward pass applies.

use serde::{Deserialize, Serialize};

use super::network::NetworkConfig;

/// Limits of the policy's command, used as the output normalisation range: with the tanh
/// output the de-normalised command always lies inside them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandLimits {
    /// Largest heading change per decision, either side, radians.
    pub max_yaw_delta_rad: f32,
    /// Smallest commanded speed, m/s.
    pub min_speed_mps: f32,
    /// Largest commanded speed, m/s.
    pub max_speed_mps: f32,
}

impl Default for CommandLimits {
    /// +-45 deg per 1 s decision, 0..5 m/s (the vehicle cruises at 8 kn = 4.1 m/s).
    fn default() -> Self {
        Self {
            max_yaw_delta_rad: std::f32::consts::FRAC_PI_4,
            min_speed_mps: 0.0,
            max_speed_mps: 5.0,
        }
    }
}

/// Min-Max normalisation of the inputs and outputs (the paper's choice).
///
/// Inputs map to `[0, 1]`: `x_n = (x - min) / (max - min)`; the grid uses one range for the
/// whole tensor (per-tensor), the side vector one range per feature. Outputs map to
/// `[-1, 1]`: `y_n = 2 (y - min) / (max - min) - 1`, the network's tanh range. Values outside
/// a range are not clipped (a zero-width range maps to 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    /// Grid minimum, metres.
    pub grid_min: f32,
    /// Grid maximum, metres.
    pub grid_max: f32,
    /// Per side feature minimum.
    pub side_min: Vec<f32>,
    /// Per side feature maximum.
    pub side_max: Vec<f32>,
    /// Per output minimum.
    pub output_min: Vec<f32>,
    /// Per output maximum.
    pub output_max: Vec<f32>,
}

impl Normalization {
    /// Physical ranges for the standard input (grid 0..120 m; side = target bearing +-pi,
    /// target distance 0..1500 m, then T (yaw delta, speed) pairs inside `limits`), outputs =
    /// `limits`. For a config whose side length is not `2 + 2 T` or whose outputs are not 2,
    /// the extra features get `[0, 1]`.
    pub fn standard(config: &NetworkConfig, limits: CommandLimits) -> Self {
        let pi = std::f32::consts::PI;
        let mut side_min = vec![0.0; config.side_inputs];
        let mut side_max = vec![1.0; config.side_inputs];
        for i in 0..config.side_inputs {
            let (lo, hi) = match i {
                0 => (-pi, pi),
                1 => (0.0, 1500.0),
                i if i % 2 == 0 => (-limits.max_yaw_delta_rad, limits.max_yaw_delta_rad),
                _ => (limits.min_speed_mps, limits.max_speed_mps),
            };
            side_min[i] = lo;
            side_max[i] = hi;
        }
        let mut output_min = vec![-1.0; config.outputs];
        let mut output_max = vec![1.0; config.outputs];
        if !output_min.is_empty() {
            output_min[0] = -limits.max_yaw_delta_rad;
            output_max[0] = limits.max_yaw_delta_rad;
        }
        if output_min.len() > 1 {
            output_min[1] = limits.min_speed_mps;
            output_max[1] = limits.max_speed_mps;
        }
        Self {
            grid_min: 0.0,
            grid_max: shared_types::MAX_RANGE_M,
            side_min,
            side_max,
            output_min,
            output_max,
        }
    }

    /// Min-Max fitted on a data set (`n` samples): the grid's global min/max, each side
    /// feature's min/max. Outputs keep `limits` (the command bounds), not the data range, so
    /// the tanh output can reach every admissible command.
    pub fn fit(
        config: &NetworkConfig,
        limits: CommandLimits,
        grid: &[f32],
        side: &[f32],
        n: usize,
    ) -> Self {
        let mut s = Self::standard(config, limits);
        let gl = config.input_height * config.input_width;
        let sl = config.side_inputs;
        if n == 0 {
            return s;
        }
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for &v in &grid[..n * gl] {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        s.grid_min = lo;
        s.grid_max = hi;
        for i in 0..sl {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for k in 0..n {
                let v = side[k * sl + i];
                lo = lo.min(v);
                hi = hi.max(v);
            }
            s.side_min[i] = lo;
            s.side_max[i] = hi;
        }
        s
    }

    /// Normalises output values `y` (one sample's outputs) into `[-1, 1]`.
    pub fn normalize_output(&self, i: usize, y: f32) -> f32 {
        let (lo, hi) = (self.output_min[i], self.output_max[i]);
        if hi > lo { 2.0 * (y - lo) / (hi - lo) - 1.0 } else { 0.0 }
    }

    /// De-normalises output `i` from `[-1, 1]`.
    pub fn denormalize_output(&self, i: usize, y: f32) -> f32 {
        let (lo, hi) = (self.output_min[i], self.output_max[i]);
        lo + (y + 1.0) * 0.5 * (hi - lo)
    }

    pub(crate) fn check(&self, config: &NetworkConfig) -> Result<(), String> {
        if self.side_min.len() != config.side_inputs || self.side_max.len() != config.side_inputs {
            return Err(format!("side_min/side_max must have {} values", config.side_inputs));
        }
        if self.output_min.len() != config.outputs || self.output_max.len() != config.outputs {
            return Err(format!("output_min/output_max must have {} values", config.outputs));
        }
        let all = [self.grid_min, self.grid_max]
            .into_iter()
            .chain(self.side_min.iter().copied())
            .chain(self.side_max.iter().copied())
            .chain(self.output_min.iter().copied())
            .chain(self.output_max.iter().copied());
        for v in all {
            if !v.is_finite() {
                return Err("all bounds must be finite".into());
            }
        }
        Ok(())
    }
}

/// Per-input scaling `x_n = (x - offset) * scale`, precomputed from a [`Normalization`].
#[derive(Clone, Debug, PartialEq)]
pub struct InputScaling {
    pub(super) grid_offset: f32,
    pub(super) grid_scale: f32,
    pub(super) side_offset: Vec<f32>,
    pub(super) side_scale: Vec<f32>,
}

impl InputScaling {
    /// From Min-Max bounds (a zero-width range maps to 0).
    pub fn new(n: &Normalization) -> Self {
        let sc = |lo: f32, hi: f32| if hi > lo { 1.0 / (hi - lo) } else { 0.0 };
        Self {
            grid_offset: n.grid_min,
            grid_scale: sc(n.grid_min, n.grid_max),
            side_offset: n.side_min.clone(),
            side_scale: n.side_min.iter().zip(&n.side_max).map(|(&a, &b)| sc(a, b)).collect(),
        }
    }
    /// Identity scaling (inputs already normalised), for tests and gradient checks.
    pub fn identity(side_len: usize) -> Self {
        Self {
            grid_offset: 0.0,
            grid_scale: 1.0,
            side_offset: vec![0.0; side_len],
            side_scale: vec![1.0; side_len],
        }
    }
}
