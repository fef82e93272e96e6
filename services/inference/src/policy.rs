//! Policies: the [`Policy`] trait the lab and the runtime call once per decision, the CNN
//! policy and the classical policies: two simple reactive ones here ([`StraightToTarget`],
//! [`GapFollower`]) and the two planners a vehicle team would pick, each in its own module
//! with its parameters in a TOML file ([`vfh`]: VFH+, `config/policies/vfh.toml`; [`apf`]:
//! an artificial potential field, `config/policies/apf.toml`). [`classical_by_name`] builds
//! any classical policy by name.
//!
//! Input sanitising (all policies): a sonar range that is NaN, negative, infinite or above
//! `MAX_RANGE_M` is not fed as is. Negative values become 0, values above the maximum (and
//! +inf) become `MAX_RANGE_M`; NaN (no information) becomes the same beam's value of the
//! previous scan, or `MAX_RANGE_M` for the first scan (CNN), or 0 (obstacle; classical
//! policies, which have no history). Each substituted value, and a non-finite target
//! bearing/distance, counts once in [`Policy::rejected_inputs`].

use std::path::Path;

use shared_types::{BEAM_COUNT, MAX_RANGE_M, PolicyKind, Pose, beam_bearing_rad};
use uuv_dynamics::VehicleParams;

use crate::engine::Workspace;
use crate::model::Model;
use crate::policy_input::{MAX_GRID_LEN, PolicyHistory, PolicyInput, SIDE_LEN, target_relative};
use crate::prediction::InputLayout;

pub mod apf;
pub mod dqn;
pub mod params;
pub mod vfh;

pub use apf::{ApfConfig, PotentialField};
pub use dqn::DqnPolicy;
pub use params::ParamsError;
pub use vfh::{VfhConfig, VfhPlus};

/// What a policy sees at one decision.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'a> {
    /// Decision cycle.
    pub cycle: u64,
    /// Simulated time, seconds.
    pub time_s: f64,
    /// Vehicle pose at decision time.
    pub pose: Pose,
    /// Current surge speed, m/s.
    pub speed_mps: f64,
    /// Sonar ranges, port-most beam first, metres.
    pub ranges_m: &'a [f32; BEAM_COUNT],
    /// Target north position, metres.
    pub target_x_m: f64,
    /// Target east position, metres.
    pub target_y_m: f64,
}

/// A decision: change the heading by `yaw_delta_rad` (positive = starboard) and hold
/// `speed_mps`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// Heading change relative to the heading at decision time, radians.
    pub yaw_delta_rad: f64,
    /// Speed setpoint, m/s.
    pub speed_mps: f64,
}

/// A guidance policy, called once per decision cycle.
pub trait Policy: Send {
    /// Which kind of policy this is (reported in `Guidance`).
    fn kind(&self) -> PolicyKind;
    /// Forgets all history (new mission).
    fn reset(&mut self);
    /// The command for this decision. Never panics on bad input; allocates nothing.
    fn decide(&mut self, obs: &Observation<'_>) -> Command;
    /// Input values substituted since construction (see the module docs).
    fn rejected_inputs(&self) -> u64 {
        0
    }
}

/// Choosing or building a policy failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PolicyError {
    /// No classical policy has this name.
    #[error("unknown policy `{name}` (known: {known})")]
    Unknown {
        /// The name given.
        name: String,
        /// The names accepted.
        known: &'static str,
    },
    /// The model does not take the standard input (80 x T grid, 2 + 2T side, 2 outputs).
    #[error("model does not fit the policy input: {0}")]
    ModelShape(String),
    /// A parameter file could not be used (names the file and the field).
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// A parameter file was given to a policy that has none.
    #[error("policy `{0}` takes no parameter file (only vfh and apf do)")]
    ParamsNotTaken(String),
    /// The policy cannot be set up for this vehicle.
    #[error("{0}")]
    Setup(String),
}

/// Sanitises one scan into `out`; returns the number of substituted values. NaN takes
/// `nan_fill[i]`.
fn sanitize(
    ranges: &[f32; BEAM_COUNT],
    nan_fill: &[f32; BEAM_COUNT],
    out: &mut [f32; BEAM_COUNT],
) -> u64 {
    let mut bad = 0;
    for i in 0..BEAM_COUNT {
        let r = ranges[i];
        out[i] = if r.is_nan() {
            bad += 1;
            nan_fill[i]
        } else if r < 0.0 {
            bad += 1;
            0.0
        } else if r > MAX_RANGE_M {
            bad += 1;
            MAX_RANGE_M
        } else {
            r
        };
    }
    bad
}

/// The trained CNN (Figure 4 of the paper): the last T scans, the target's relative
/// bearing and distance, and its own last T outputs go in; a (yaw change, speed) comes out.
///
/// `decide` uses the batch-1 path (allocation-free), clamps the command to the model's
/// output range, and feeds the clamped command back. The feedback of a fresh history is
/// (0, speed of the first observation). Construct it on the thread that will call `decide`:
/// the construction warms up faer's per-thread GEMM memory, so the first `decide` on
/// another thread may allocate once.
#[derive(Debug)]
pub struct CnnPolicy {
    model: Model,
    ws: Workspace,
    input: NetworkInput,
}

/// The network input of the learnt policies (the CNN, the DQN), assembled per decision from
/// the observation and the policy's own past commands: sanitised scans (NaN = the same
/// beam's previous value, see the module docs) in a [`PolicyInput`] (the history and, for a
/// motion-aware layout, the predicted scans), then the grid and side vectors. Fixed arrays:
/// allocation-free.
#[derive(Clone, Debug)]
pub struct NetworkInput {
    input: PolicyInput,
    grid: [f32; MAX_GRID_LEN],
    side: [f32; SIDE_LEN],
    clean: [f32; BEAM_COUNT],
    last_scan: [f32; BEAM_COUNT],
    rejected: u64,
}

impl Default for NetworkInput {
    fn default() -> Self {
        Self::new()
    }
}

impl NetworkInput {
    /// A fresh input of the paper's layout (no scans yet).
    pub fn new() -> Self {
        Self::with_layout(&InputLayout::standard()).expect("the paper's layout is valid")
    }

    /// A fresh input of `layout` (validated).
    pub fn with_layout(layout: &InputLayout) -> Result<Self, String> {
        Ok(Self {
            input: PolicyInput::new(layout)?,
            grid: [0.0; MAX_GRID_LEN],
            side: [0.0; SIDE_LEN],
            clean: [0.0; BEAM_COUNT],
            last_scan: [MAX_RANGE_M; BEAM_COUNT],
            rejected: 0,
        })
    }

    /// Forgets the mission (the rejected-input count stays).
    pub fn reset(&mut self) {
        self.input.reset(0.0);
        self.last_scan = [MAX_RANGE_M; BEAM_COUNT];
    }

    /// Pushes this observation's scan and writes the grid and side vectors (read them with
    /// [`NetworkInput::grid`] and [`NetworkInput::side`]). The first observation of a
    /// mission sets the output feedback to (0, its speed).
    pub fn observe(&mut self, obs: &Observation<'_>) {
        if self.input.scan_count() == 0 {
            let v = if obs.speed_mps.is_finite() { obs.speed_mps as f32 } else { 0.0 };
            self.input.reset(v);
        }
        self.rejected += sanitize(obs.ranges_m, &self.last_scan, &mut self.clean);
        self.last_scan = self.clean;
        self.input.push_scan(obs.time_s, obs.pose, &self.clean);
        let (mut bearing, mut dist) = target_relative(obs.pose, obs.target_x_m, obs.target_y_m);
        if !bearing.is_finite() || !dist.is_finite() {
            self.rejected += 1;
            bearing = 0.0;
            dist = 0.0;
        }
        let gl = self.input.grid_len();
        self.input.features(bearing as f32, dist as f32, &mut self.grid[..gl], &mut self.side);
    }

    /// The grid of the last [`NetworkInput::observe`] (`[beam][column]`: the scans oldest
    /// first, then any predicted scans).
    pub fn grid(&self) -> &[f32] {
        &self.grid[..self.input.grid_len()]
    }

    /// The side vector of the last [`NetworkInput::observe`].
    pub fn side(&self) -> &[f32; SIDE_LEN] {
        &self.side
    }

    /// Feeds back the command decided for the last observation.
    pub fn push_output(&mut self, yaw_delta_rad: f32, speed_mps: f32) {
        self.input.push_output(yaw_delta_rad, speed_mps);
    }

    /// Replaces the newest fed-back command (see [`PolicyHistory::replace_last_output`]).
    pub fn replace_last_output(&mut self, yaw_delta_rad: f32, speed_mps: f32) {
        self.input.replace_last_output(yaw_delta_rad, speed_mps);
    }

    /// The history.
    pub fn history(&self) -> &PolicyHistory {
        self.input.history()
    }

    /// The whole input state (history and, for predicted scans, the tracker).
    pub fn policy_input(&self) -> &PolicyInput {
        &self.input
    }

    /// Input values substituted since construction.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

/// Whether `model` fits [`CnnPolicy`]: the grid of its [`InputLayout`] (80 x T, or
/// 80 x (T + K) with K predicted scans), the 2 + 2T side inputs and 2 outputs (yaw change,
/// speed).
pub fn check_cnn_model(model: &Model) -> Result<(), PolicyError> {
    let c = model.network().config();
    let width = model.inputs().grid_width();
    if c.input_height != BEAM_COUNT
        || c.input_width != width
        || c.side_inputs != SIDE_LEN
        || c.outputs != 2
    {
        return Err(PolicyError::ModelShape(format!(
            "grid {}x{}, side {}, outputs {}; need {BEAM_COUNT}x{width}, {SIDE_LEN}, 2",
            c.input_height, c.input_width, c.side_inputs, c.outputs
        )));
    }
    Ok(())
}

impl CnnPolicy {
    /// Wraps a model whose input is the standard one (80 x T grid, 2 + 2T side, 2 outputs),
    /// or a version-2 model's (80 x (T + K) with K predicted scans, [`crate::prediction`]).
    pub fn new(model: Model) -> Result<Self, PolicyError> {
        check_cnn_model(&model)?;
        let input = NetworkInput::with_layout(model.inputs()).map_err(PolicyError::ModelShape)?;
        let ws = model.workspace();
        Ok(Self { model, ws, input })
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Which convolution kernels the decisions run, per layer (see
    /// [`crate::engine::Workspace::kernel_summary`]); allocates, for logs.
    pub fn kernel_summary(&self) -> String {
        self.ws.kernel_summary()
    }

    /// The current history.
    pub fn history(&self) -> &PolicyHistory {
        self.input.history()
    }

    /// The whole input state (history and, for predicted scans, the tracker).
    pub fn input(&self) -> &PolicyInput {
        self.input.policy_input()
    }

    /// Feeds back `command` instead of the policy's own last output (the command executed
    /// when another driver overrode this decision, as in the lab's DAgger rounds).
    pub fn replace_last_output(&mut self, command: &Command) {
        self.input.replace_last_output(command.yaw_delta_rad as f32, command.speed_mps as f32);
    }
}

impl Policy for CnnPolicy {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Cnn
    }

    fn reset(&mut self) {
        self.input.reset();
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        self.input.observe(obs);
        let mut out = [0.0f32; 2];
        self.model.forward(&mut self.ws, self.input.grid(), self.input.side(), &mut out);
        let (ylo, yhi) = self.model.output_range(0);
        let (slo, shi) = self.model.output_range(1);
        let yaw = if out[0].is_finite() { out[0].clamp(ylo, yhi) } else { 0.0 };
        let speed = if out[1].is_finite() { out[1].clamp(slo, shi) } else { slo.max(0.0) };
        self.input.push_output(yaw, speed);
        Command { yaw_delta_rad: yaw as f64, speed_mps: speed as f64 }
    }

    fn rejected_inputs(&self) -> u64 {
        self.input.rejected()
    }
}

/// Classical baseline: turn straight towards the target, ignore the sonar.
#[derive(Clone, Debug, PartialEq)]
pub struct StraightToTarget {
    /// Speed setpoint, m/s.
    pub cruise_speed_mps: f32,
    /// Largest heading change per decision, radians.
    pub max_yaw_delta_rad: f32,
    rejected: u64,
}

impl StraightToTarget {
    /// At `cruise_speed_mps`, turning at most `max_yaw_delta_rad` per decision.
    pub fn new(cruise_speed_mps: f32, max_yaw_delta_rad: f32) -> Self {
        Self { cruise_speed_mps, max_yaw_delta_rad, rejected: 0 }
    }
}

impl Policy for StraightToTarget {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Classical
    }
    fn reset(&mut self) {}
    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        let (mut b, _) = target_relative(obs.pose, obs.target_x_m, obs.target_y_m);
        if !b.is_finite() {
            self.rejected += 1;
            b = 0.0;
        }
        let m = self.max_yaw_delta_rad as f64;
        Command { yaw_delta_rad: b.clamp(-m, m), speed_mps: self.cruise_speed_mps as f64 }
    }
    fn rejected_inputs(&self) -> u64 {
        self.rejected
    }
}

/// Settings of [`GapFollower`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GapFollowerConfig {
    /// A beam is free when it reads at least this far (or beyond the target), metres.
    pub safe_range_m: f32,
    /// A heading is acceptable when this many beams on each side of it are free too.
    pub margin_beams: usize,
    /// Speed when the way ahead is clear, m/s.
    pub cruise_speed_mps: f32,
    /// Speed when an obstacle is closer than `slow_range_m` ahead, m/s.
    pub slow_speed_mps: f32,
    /// Range ahead (+-15 deg) below which the vehicle slows down, metres.
    pub slow_range_m: f32,
    /// Largest heading change per decision, radians.
    pub max_yaw_delta_rad: f32,
}

impl Default for GapFollowerConfig {
    fn default() -> Self {
        Self {
            safe_range_m: 50.0,
            margin_beams: 4,
            cruise_speed_mps: 4.1,
            slow_speed_mps: 2.0,
            slow_range_m: 25.0,
            max_yaw_delta_rad: std::f32::consts::FRAC_PI_4,
        }
    }
}

/// Classical reactive policy: steer towards the free sonar sector closest to the target
/// bearing. A beam is free when its range reaches `safe_range_m` or the target distance; a
/// heading is acceptable when the `margin_beams` neighbours on both sides are free too. If
/// the target lies outside the swath and the edge towards it is acceptable, it turns towards
/// the target; with no acceptable beam it turns hard to the side with more open water and
/// slows down.
#[derive(Clone, Debug, PartialEq)]
pub struct GapFollower {
    cfg: GapFollowerConfig,
    clean: [f32; BEAM_COUNT],
    rejected: u64,
}

impl GapFollower {
    /// With settings `cfg`.
    pub fn new(cfg: GapFollowerConfig) -> Self {
        Self { cfg, clean: [0.0; BEAM_COUNT], rejected: 0 }
    }
}

impl Policy for GapFollower {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Classical
    }
    fn reset(&mut self) {}
    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        let c = &self.cfg;
        self.rejected += sanitize(obs.ranges_m, &[0.0; BEAM_COUNT], &mut self.clean);
        let r = &self.clean;
        let (mut bearing, mut dist) = target_relative(obs.pose, obs.target_x_m, obs.target_y_m);
        if !bearing.is_finite() || !dist.is_finite() {
            self.rejected += 1;
            bearing = 0.0;
            dist = f64::INFINITY;
        }
        let need = c.safe_range_m.min(dist as f32);
        let free = |i: usize| r[i] >= need;
        let m = c.margin_beams;
        let acceptable = |i: usize| (i.saturating_sub(m)..=(i + m).min(BEAM_COUNT - 1)).all(free);
        let max = c.max_yaw_delta_rad as f64;
        let half_swath = beam_bearing_rad(BEAM_COUNT - 1);
        let mut best: Option<(f64, f64)> = None; // (cost, heading)
        for i in 0..BEAM_COUNT {
            if acceptable(i) {
                let b = beam_bearing_rad(i);
                // Inside the swath the exact target bearing is reachable from its own beam.
                let heading = if (bearing - b).abs() <= 0.75f64.to_radians() { bearing } else { b };
                let cost = (heading - bearing).abs();
                if best.is_none_or(|(bc, _)| cost < bc) {
                    best = Some((cost, heading));
                }
            }
        }
        if bearing.abs() > half_swath {
            let edge = if bearing > 0.0 { BEAM_COUNT - 1 } else { 0 };
            if acceptable(edge) {
                best = Some((0.0, bearing));
            }
        }
        let ahead =
            (BEAM_COUNT / 2 - 10..BEAM_COUNT / 2 + 10).map(|i| r[i]).fold(f32::INFINITY, f32::min);
        match best {
            Some((_, heading)) => Command {
                yaw_delta_rad: heading.clamp(-max, max),
                speed_mps: if ahead < c.slow_range_m {
                    c.slow_speed_mps
                } else {
                    c.cruise_speed_mps
                } as f64,
            },
            None => {
                let port: f32 = r[..BEAM_COUNT / 2].iter().sum();
                let stbd: f32 = r[BEAM_COUNT / 2..].iter().sum();
                Command {
                    yaw_delta_rad: if stbd >= port { max } else { -max },
                    speed_mps: c.slow_speed_mps as f64,
                }
            }
        }
    }
    fn rejected_inputs(&self) -> u64 {
        self.rejected
    }
}

/// Names accepted by [`classical_by_name`].
pub const CLASSICAL_POLICIES: &str = "straight, gap, vfh, apf";

/// A classical policy by name, for `vehicle` cruising at `cruise_speed_mps`:
/// `straight` = [`StraightToTarget`], `gap` = [`GapFollower`], `vfh` = [`VfhPlus`] and
/// `apf` = [`PotentialField`]. The last two read their parameters from `params` (a TOML
/// file, see `config/policies/`) or, without one, take the built-in defaults (equal to
/// `config/policies/vfh.toml` and `apf.toml`); the first two take no file.
pub fn classical_by_name(
    name: &str,
    vehicle: &VehicleParams,
    cruise_speed_mps: f64,
    params: Option<&Path>,
) -> Result<Box<dyn Policy>, PolicyError> {
    if params.is_some() && matches!(name, "straight" | "gap") {
        return Err(PolicyError::ParamsNotTaken(name.to_string()));
    }
    let cruise = cruise_speed_mps as f32;
    match name {
        "straight" => Ok(Box::new(StraightToTarget::new(cruise, std::f32::consts::FRAC_PI_4))),
        "gap" => Ok(Box::new(GapFollower::new(GapFollowerConfig {
            cruise_speed_mps: cruise,
            ..GapFollowerConfig::default()
        }))),
        "vfh" => {
            let cfg = params.map(VfhConfig::load).transpose()?.unwrap_or_default();
            Ok(Box::new(VfhPlus::new(cfg, vehicle, cruise_speed_mps)?))
        }
        "apf" => {
            let cfg = params.map(ApfConfig::load).transpose()?.unwrap_or_default();
            Ok(Box::new(PotentialField::new(cfg, vehicle, cruise_speed_mps)?))
        }
        _ => Err(PolicyError::Unknown { name: name.to_string(), known: CLASSICAL_POLICIES }),
    }
}

/// A boxed policy is a policy (so `classical_by_name`'s result can be wrapped and passed on).
impl<P: Policy + ?Sized> Policy for Box<P> {
    fn kind(&self) -> PolicyKind {
        (**self).kind()
    }
    fn reset(&mut self) {
        (**self).reset()
    }
    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        (**self).decide(obs)
    }
    fn rejected_inputs(&self) -> u64 {
        (**self).rejected_inputs()
    }
}
