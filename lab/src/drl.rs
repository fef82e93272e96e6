//! The DRL baseline of issue 13: a double deep Q-network (van Hasselt et al. 2016, as in Wang
//! et al. 2021) trained on the in-process mission loop, `uuv-lab train-drl`.
//!
//! - **Network** ([`uuv_inference::policy::dqn`]): the CNN engine on the CNN's input (80 x T
//!   scans, target bearing and distance, the last T commands), 7 linear outputs = one Q-value
//!   per heading change -45, -30, ..., +45 deg; speed fixed at cruise; one decision per second.
//! - **Environment**: [`crate::mission::run_mission`] on seeded learning maps (the CNN's:
//!   `learning_map(obstacles, learning_seed(seed, 0, episode))`; with `moving > 0` every odd
//!   episode is a `dynamic_map` of which `moving` rectangles move), never an evaluation seed.
//! - **Reward** ([`RewardConfig`]) per decision, from decision k to k + 1:
//!   `progress_per_m * (d_k - d_{k+1})` (d = distance to the target) `- clearance_penalty *
//!   max(0, 1 - c_{k+1} / clearance_m)` (c = true hull clearance to the nearest obstacle);
//!   the last decision of a mission gets its progress plus `reach_bonus` (target reached) or
//!   `collision_penalty` (collision or leaving the map), and is terminal; a timeout is a
//!   truncation (the last transition is dropped, not bootstrapped from a missing state). No
//!   smoothness term.
//! - **Learning**: replay buffer of `replay_capacity` transitions (ring, oldest overwritten),
//!   uniform mini-batches; epsilon-greedy with epsilon linear from `epsilon_start` to
//!   `epsilon_end` over `epsilon_decay_decisions` decisions, then constant; one update every
//!   `train_every` decisions once `learning_starts` transitions are stored; double-DQN target
//!   `r + gamma * Q_target(s', argmax_a Q_online(s', a))` (0 after a terminal transition);
//!   Huber loss on the taken action only ([`Trainer::train_step_selected`]), Adam; the target
//!   network is a copy of the online one, refreshed every `target_sync_updates` updates.
//! - **Seeds**: initialisation from `seed`; the exploration draw of decision i and the
//!   mini-batch of update j are pure functions of (`seed`, i) and (`seed`, j), so a run is
//!   reproducible and a checkpoint needs no random-generator state: a resumed run equals the
//!   uninterrupted one bit for bit (tested).
//! - **Outputs** (`--out`): `model.safetensors`, `training.csv` (one row per episode),
//!   `validation.csv` (greedy success on held-out learning maps every `validate_every`
//!   episodes), `training.png` (return and success rate), `drl-config.json`,
//!   `drl-summary.json`, and the checkpoint (`checkpoint*.safetensors`, `checkpoint-replay.bin`,
//!   `checkpoint.json`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared_types::PolicyKind;
use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::engine::{self, ConvSpec, InputScaling, NetworkConfig, Workspace};
use uuv_inference::model::{Model, ModelError};
use uuv_inference::policy::dqn::{
    self, DQN_ACTIONS, DqnPolicy, action_yaw_rad, greedy_action, q_network_config,
};
use uuv_inference::policy::{Command, NetworkInput, Observation};
use uuv_inference::policy_input::{GRID_LEN, SIDE_LEN};
use uuv_inference::train::{TrainError, TrainOptions, Trainer};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::{Scenario, dynamic_map, learning_map};
use uuv_sonar::world::World;

use crate::mission::{MissionPolicy, MissionSetup, Outcome, SensorOnly, run_mission};
use crate::seeds;

/// Reward terms (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Reward per metre of distance gained towards the target.
    pub progress_per_m: f64,
    /// Largest clearance penalty per decision (at zero clearance).
    pub clearance_penalty: f64,
    /// Clearance below which the penalty applies, metres.
    pub clearance_m: f64,
    /// Terminal reward for reaching the target.
    pub reach_bonus: f64,
    /// Terminal reward for a collision or leaving the map (negative).
    pub collision_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            progress_per_m: 0.05,
            clearance_penalty: 0.2,
            clearance_m: 15.0,
            reach_bonus: 10.0,
            collision_penalty: -10.0,
        }
    }
}

impl RewardConfig {
    /// The reward of a non-terminal step: `progress_m` gained, clearance `clearance_m` after it.
    pub fn step(&self, progress_m: f64, clearance_m: f64) -> f64 {
        let near = if self.clearance_m > 0.0 {
            (1.0 - clearance_m / self.clearance_m).clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.progress_per_m * progress_m - self.clearance_penalty * near
    }
}

/// Everything `uuv-lab train-drl` can set (TOML with these keys; every key optional).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DrlConfig {
    /// Training episodes (one mission on one learning map each).
    pub episodes: u64,
    /// Seed of the initialisation, exploration, mini-batches, and generator seed of the maps.
    pub seed: u64,
    /// Obstacles per learning map.
    pub obstacles: usize,
    /// Moving rectangles of the odd episodes' maps (0 = static maps only).
    pub moving: usize,
    /// Their speed, m/s.
    pub moving_speed_mps: f64,
    /// Time limit of a training mission, seconds (the straight path takes ~245 s).
    pub time_limit_s: f64,
    /// Discount factor.
    pub gamma: f32,
    /// Adam step size.
    pub learning_rate: f32,
    /// Mini-batch size.
    pub batch: usize,
    /// Replay-buffer capacity, transitions.
    pub replay_capacity: usize,
    /// Transitions stored before the first update.
    pub learning_starts: usize,
    /// One update every this many decisions.
    pub train_every: u64,
    /// Target-network refresh period, updates.
    pub target_sync_updates: u64,
    /// Initial exploration probability.
    pub epsilon_start: f64,
    /// Final exploration probability.
    pub epsilon_end: f64,
    /// Decisions over which epsilon falls linearly from start to end.
    pub epsilon_decay_decisions: u64,
    /// Huber threshold of the TD loss (`inf` = squared error).
    pub huber_delta: f32,
    /// Greedy validation every this many episodes (0 = never).
    pub validate_every: u64,
    /// Validation maps (learning maps of a round the training never uses).
    pub validate_maps: u64,
    /// Checkpoint (and CSV / figure) every this many episodes.
    pub checkpoint_every: u64,
    /// Trainer threads (the result depends on it).
    pub threads: usize,
    /// The Q-network's conv layers (default: the CNN's).
    pub conv: Vec<ConvSpec>,
    /// The Q-network's hidden dense layers (default: the CNN's, 64).
    pub dense_hidden: Vec<usize>,
    /// Reward terms.
    pub reward: RewardConfig,
}

impl Default for DrlConfig {
    fn default() -> Self {
        Self {
            episodes: 1000,
            seed: 0,
            obstacles: 30,
            moving: 0,
            moving_speed_mps: 2.06,
            time_limit_s: 400.0,
            gamma: 0.98,
            learning_rate: 5e-4,
            batch: 32,
            replay_capacity: 50_000,
            learning_starts: 5_000,
            train_every: 2,
            target_sync_updates: 1_000,
            epsilon_start: 1.0,
            epsilon_end: 0.05,
            epsilon_decay_decisions: 100_000,
            huber_delta: 1.0,
            validate_every: 50,
            validate_maps: 30,
            checkpoint_every: 200,
            threads: 1,
            conv: q_network_config().conv,
            dense_hidden: q_network_config().dense_hidden,
            reward: RewardConfig::default(),
        }
    }
}

/// Round of the validation maps (a round the training episodes, round 0, never use).
pub const VALIDATION_ROUND: u64 = seeds::LEARNING_ROUNDS_PER_SEED - 1;

/// DRL training failed.
#[derive(Debug, thiserror::Error)]
pub enum DrlError {
    /// A configuration value is unusable.
    #[error("{origin}: `{field}` {why}")]
    Config {
        /// File or "command line".
        origin: String,
        /// Field.
        field: &'static str,
        /// Why.
        why: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A checkpoint or configuration file is malformed.
    #[error("{path}: {reason}")]
    Format {
        /// File.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A model or checkpoint file failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The trainer refused a step.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A figure could not be drawn.
    #[error(transparent)]
    Figure(#[from] crate::figures::FigureError),
}

impl DrlConfig {
    /// Reads a TOML file (unknown keys are errors) and validates it.
    pub fn load(path: &Path) -> Result<Self, DrlError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| DrlError::Io { path: path.to_path_buf(), source })?;
        let cfg: DrlConfig = toml::from_str(&text)
            .map_err(|e| DrlError::Format { path: path.to_path_buf(), reason: e.to_string() })?;
        cfg.validate(&path.display().to_string())?;
        Ok(cfg)
    }

    /// Checks every number; `origin` names the source in errors.
    pub fn validate(&self, origin: &str) -> Result<(), DrlError> {
        let bad = |field: &'static str, why: String| {
            Err(DrlError::Config { origin: origin.to_string(), field, why })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if self.episodes == 0 {
            return bad("episodes", "must be >= 1".into());
        }
        if self.obstacles > uuv_sonar::scenario::MAX_RANDOM_COUNT {
            return bad("obstacles", format!("at most {}", uuv_sonar::scenario::MAX_RANDOM_COUNT));
        }
        if self.moving > self.obstacles {
            return bad("moving", format!("= {}: at most `obstacles`", self.moving));
        }
        if !(self.moving_speed_mps.is_finite() && self.moving_speed_mps >= 0.0) {
            return bad("moving_speed_mps", "must be finite and >= 0".into());
        }
        if !pos(self.time_limit_s) {
            return bad("time_limit_s", "must be > 0".into());
        }
        if !(self.gamma >= 0.0 && self.gamma < 1.0) {
            return bad("gamma", format!("= {}: must be in [0, 1)", self.gamma));
        }
        if !pos(self.learning_rate as f64) {
            return bad("learning_rate", "must be > 0".into());
        }
        if self.batch == 0 {
            return bad("batch", "must be >= 1".into());
        }
        if self.replay_capacity < self.batch {
            return bad("replay_capacity", "must be >= batch".into());
        }
        if self.learning_starts < self.batch || self.learning_starts > self.replay_capacity {
            return bad("learning_starts", "must be in [batch, replay_capacity]".into());
        }
        if self.train_every == 0 {
            return bad("train_every", "must be >= 1".into());
        }
        if self.target_sync_updates == 0 {
            return bad("target_sync_updates", "must be >= 1".into());
        }
        for (field, v) in [("epsilon_start", self.epsilon_start), ("epsilon_end", self.epsilon_end)]
        {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, format!("= {v}: must be in [0, 1]"));
            }
        }
        if self.huber_delta.is_nan() || self.huber_delta <= 0.0 {
            return bad("huber_delta", "must be > 0".into());
        }
        if self.validate_every > 0 && self.validate_maps == 0 {
            return bad("validate_maps", "must be >= 1 when validate_every > 0".into());
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "must be >= 1".into());
        }
        if self.threads == 0 {
            return bad("threads", "must be >= 1".into());
        }
        if let Err(e) = uuv_inference::engine::Network::new(self.network()) {
            return bad("conv", format!("/ `dense_hidden`: {e}"));
        }
        let r = &self.reward;
        for (field, v) in [
            ("reward.progress_per_m", r.progress_per_m),
            ("reward.clearance_penalty", r.clearance_penalty),
            ("reward.clearance_m", r.clearance_m),
            ("reward.reach_bonus", r.reach_bonus),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("= {v}: must be finite and >= 0"));
            }
        }
        if !(r.collision_penalty.is_finite() && r.collision_penalty <= 0.0) {
            return bad("reward.collision_penalty", "must be finite and <= 0".into());
        }
        if seeds::learning_seed(self.seed, 0, self.episodes - 1).is_none() {
            return bad("seed", "or `episodes` outside the learning-seed layout".into());
        }
        Ok(())
    }

    /// The Q-network's architecture.
    pub fn network(&self) -> NetworkConfig {
        NetworkConfig {
            conv: self.conv.clone(),
            dense_hidden: self.dense_hidden.clone(),
            ..q_network_config()
        }
    }

    /// The exploration probability at decision `i` (see the module docs).
    pub fn epsilon(&self, decision: u64) -> f64 {
        if decision >= self.epsilon_decay_decisions {
            return self.epsilon_end;
        }
        let f = decision as f64 / self.epsilon_decay_decisions as f64;
        self.epsilon_start + f * (self.epsilon_end - self.epsilon_start)
    }

    /// The map of training `episode` (round 0 of generator `seed`).
    pub fn episode_map(&self, episode: u64) -> Scenario {
        self.map(seeds::learning_seed(self.seed, 0, episode).expect("validated"), episode)
    }

    /// Validation map `i` (round [`VALIDATION_ROUND`] of generator `seed`).
    pub fn validation_map(&self, i: u64) -> Scenario {
        let seed = seeds::learning_seed(self.seed, VALIDATION_ROUND, i).expect("in range");
        self.map(seed, i)
    }

    fn map(&self, map_seed: u64, index: u64) -> Scenario {
        let mut s = if self.moving > 0 && index % 2 == 1 {
            dynamic_map(self.obstacles, self.moving, self.moving_speed_mps, map_seed)
        } else {
            learning_map(self.obstacles, map_seed)
        };
        s.time_limit_s = self.time_limit_s;
        s
    }
}

/// SplitMix64 finaliser: the hash behind every seeded draw here.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A generator that is a pure function of (seed, stream, counter).
fn rng_for(seed: u64, stream: u64, counter: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(seed ^ mix(stream ^ mix(counter))))
}

const STREAM_EXPLORE: u64 = 0x6578_706c; // "expl"
const STREAM_BATCH: u64 = 0x6261_7463; // "batc"

/// The double-DQN regression targets of a mini-batch: for sample `s`,
/// `y_s = r_s + gamma * Q_target(s'_s, argmax_a Q_online(s'_s, a))`, or `r_s` when the
/// transition is terminal. `q_online_next` and `q_target_next` hold [`DQN_ACTIONS`] values per
/// sample.
pub fn double_dqn_targets(
    q_online_next: &[f32],
    q_target_next: &[f32],
    rewards: &[f32],
    terminal: &[bool],
    gamma: f32,
    out: &mut [f32],
) {
    for (s, y) in out.iter_mut().enumerate() {
        let q = s * DQN_ACTIONS..(s + 1) * DQN_ACTIONS;
        *y = if terminal[s] {
            rewards[s]
        } else {
            let a = greedy_action(&q_online_next[q.clone()]);
            rewards[s] + gamma * q_target_next[q][a]
        };
    }
}

/// Fixed-capacity ring of transitions (state, action, reward, next state, terminal); once full,
/// each push overwrites the oldest.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    len: usize,
    head: usize,
    grid: Vec<f32>,
    side: Vec<f32>,
    next_grid: Vec<f32>,
    next_side: Vec<f32>,
    action: Vec<u8>,
    reward: Vec<f32>,
    terminal: Vec<bool>,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions (allocates all of it now).
    pub fn new(capacity: usize) -> Self {
        let c = capacity.max(1);
        Self {
            capacity: c,
            len: 0,
            head: 0,
            grid: vec![0.0; c * GRID_LEN],
            side: vec![0.0; c * SIDE_LEN],
            next_grid: vec![0.0; c * GRID_LEN],
            next_side: vec![0.0; c * SIDE_LEN],
            action: vec![0; c],
            reward: vec![0.0; c],
            terminal: vec![false; c],
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Stores a transition in slot `head` (the oldest once full).
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        grid: &[f32],
        side: &[f32],
        action: usize,
        reward: f32,
        next_grid: &[f32],
        next_side: &[f32],
        terminal: bool,
    ) {
        let i = self.head;
        self.grid[i * GRID_LEN..(i + 1) * GRID_LEN].copy_from_slice(grid);
        self.side[i * SIDE_LEN..(i + 1) * SIDE_LEN].copy_from_slice(side);
        self.next_grid[i * GRID_LEN..(i + 1) * GRID_LEN].copy_from_slice(next_grid);
        self.next_side[i * SIDE_LEN..(i + 1) * SIDE_LEN].copy_from_slice(next_side);
        self.action[i] = action as u8;
        self.reward[i] = reward;
        self.terminal[i] = terminal;
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// (action, reward, terminal) of slot `i`.
    pub fn meta(&self, i: usize) -> (usize, f32, bool) {
        (self.action[i] as usize, self.reward[i], self.terminal[i])
    }

    /// `batch` slots drawn uniformly with replacement from the stored ones, a pure function
    /// of (`seed`, `update`) and the fill level.
    pub fn sample(&self, seed: u64, update: u64, batch: usize, out: &mut Vec<usize>) {
        let mut rng = rng_for(seed, STREAM_BATCH, update);
        out.clear();
        out.extend((0..batch).map(|_| rng.random_range(0..self.len.max(1))));
    }

    /// Copies the slots `idx` into mini-batch buffers (state, next state, action, reward,
    /// terminal).
    fn gather(&self, idx: &[usize], b: &mut Batch) {
        let n = idx.len();
        b.resize(n);
        for (k, &i) in idx.iter().enumerate() {
            let (g, s) = (k * GRID_LEN..(k + 1) * GRID_LEN, k * SIDE_LEN..(k + 1) * SIDE_LEN);
            b.grid[g.clone()].copy_from_slice(&self.grid[i * GRID_LEN..(i + 1) * GRID_LEN]);
            b.side[s.clone()].copy_from_slice(&self.side[i * SIDE_LEN..(i + 1) * SIDE_LEN]);
            b.next_grid[g].copy_from_slice(&self.next_grid[i * GRID_LEN..(i + 1) * GRID_LEN]);
            b.next_side[s].copy_from_slice(&self.next_side[i * SIDE_LEN..(i + 1) * SIDE_LEN]);
            b.action[k] = self.action[i] as usize;
            b.reward[k] = self.reward[i];
            b.terminal[k] = self.terminal[i];
        }
    }

    /// Writes the buffer as raw little-endian data (`checkpoint-replay.bin`).
    pub fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        for v in [self.capacity as u64, self.len as u64, self.head as u64] {
            w.write_all(&v.to_le_bytes())?;
        }
        for part in [&self.grid, &self.side, &self.next_grid, &self.next_side, &self.reward] {
            for v in part.iter() {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        w.write_all(&self.action)?;
        let t: Vec<u8> = self.terminal.iter().map(|&b| b as u8).collect();
        w.write_all(&t)
    }

    /// Reads what [`ReplayBuffer::write_to`] wrote; `None` when the bytes do not fit.
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        let word = |i: usize| {
            Some(u64::from_le_bytes(bytes.get(i * 8..i * 8 + 8)?.try_into().ok()?) as usize)
        };
        let (capacity, len, head) = (word(0)?, word(1)?, word(2)?);
        if capacity == 0 || len > capacity || head >= capacity {
            return None;
        }
        let mut b = Self::new(capacity);
        let mut at = 24;
        let mut floats = |v: &mut Vec<f32>| -> Option<()> {
            let n = v.len() * 4;
            let src = bytes.get(at..at + n)?;
            for (d, c) in v.iter_mut().zip(src.chunks_exact(4)) {
                *d = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            }
            at += n;
            Some(())
        };
        floats(&mut b.grid)?;
        floats(&mut b.side)?;
        floats(&mut b.next_grid)?;
        floats(&mut b.next_side)?;
        floats(&mut b.reward)?;
        b.action.copy_from_slice(bytes.get(at..at + capacity)?);
        at += capacity;
        let t = bytes.get(at..at + capacity)?;
        if at + capacity != bytes.len() {
            return None;
        }
        for (d, &v) in b.terminal.iter_mut().zip(t) {
            *d = v != 0;
        }
        b.len = len;
        b.head = head;
        Some(b)
    }
}

/// Mini-batch buffers.
#[derive(Debug, Default)]
struct Batch {
    grid: Vec<f32>,
    side: Vec<f32>,
    next_grid: Vec<f32>,
    next_side: Vec<f32>,
    action: Vec<usize>,
    reward: Vec<f32>,
    terminal: Vec<bool>,
    q_online: Vec<f32>,
    q_target: Vec<f32>,
    y: Vec<f32>,
}

impl Batch {
    fn resize(&mut self, n: usize) {
        self.grid.resize(n * GRID_LEN, 0.0);
        self.side.resize(n * SIDE_LEN, 0.0);
        self.next_grid.resize(n * GRID_LEN, 0.0);
        self.next_side.resize(n * SIDE_LEN, 0.0);
        self.action.resize(n, 0);
        self.reward.resize(n, 0.0);
        self.terminal.resize(n, false);
        self.q_online.resize(n * DQN_ACTIONS, 0.0);
        self.q_target.resize(n * DQN_ACTIONS, 0.0);
        self.y.resize(n, 0.0);
    }
}

/// One training episode in the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    /// Episode index.
    pub episode: u64,
    /// Map seed (a learning seed).
    pub map_seed: u64,
    /// Outcome name.
    pub outcome: String,
    /// Sum of the rewards.
    pub episode_return: f64,
    /// Decisions of the mission.
    pub decisions: u64,
    /// Epsilon at the episode's first decision.
    pub epsilon: f64,
    /// Updates so far (end of the episode).
    pub updates: u64,
    /// Mean TD loss of the episode's updates (none without updates).
    pub mean_loss: Option<f64>,
    /// Wall time since the start of the run (resumed runs continue the count), seconds.
    pub elapsed_s: f64,
}

/// One greedy validation in the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationRow {
    /// Episodes trained before it.
    pub episode: u64,
    /// Reached missions / validation maps.
    pub success_rate: f64,
    /// Collisions.
    pub collisions: u64,
    /// Map exits.
    pub out_of_map: u64,
    /// Timeouts.
    pub timeouts: u64,
}

/// The agent: online network (in its trainer), target network, replay buffer, counters.
pub struct DqnAgent {
    cfg: DrlConfig,
    vehicle: VehicleParams,
    control: ControllerConfig,
    trainer: Trainer,
    target: Vec<f32>,
    scaling: InputScaling,
    act_ws: Workspace,
    target_ws: Workspace,
    replay: ReplayBuffer,
    input: NetworkInput,
    decisions: u64,
    updates: u64,
    q: [f32; DQN_ACTIONS],
    pending: Option<Pending>,
    batch: Batch,
    idx: Vec<usize>,
    episode_return: f64,
    episode_loss: (f64, u64),
    error: Option<TrainError>,
}

impl std::fmt::Debug for DqnAgent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DqnAgent(decisions {}, updates {})", self.decisions, self.updates)
    }
}

/// The last decision's state and action, waiting for its reward.
#[derive(Clone, Debug)]
struct Pending {
    grid: Vec<f32>,
    side: Vec<f32>,
    action: usize,
    target_distance_m: f64,
}

/// Counters of a checkpoint (`checkpoint.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointState {
    episodes_done: u64,
    decisions: u64,
    updates: u64,
    elapsed_s: f64,
    config: DrlConfig,
    log: Vec<EpisodeRow>,
    validation: Vec<ValidationRow>,
}

impl DqnAgent {
    /// A fresh agent: seeded initialisation, target = online, empty replay.
    pub fn new(
        cfg: DrlConfig,
        vehicle: VehicleParams,
        control: ControllerConfig,
    ) -> Result<Self, DrlError> {
        let net = cfg.network();
        let norm = dqn::q_normalization(&net);
        let trainer = Trainer::new(net, norm, Self::options(&cfg), cfg.seed)?;
        let target = trainer.params().to_vec();
        Ok(Self::assemble(cfg, (vehicle, control), trainer, target, None, 0, 0))
    }

    fn options(cfg: &DrlConfig) -> TrainOptions {
        TrainOptions {
            learning_rate: cfg.learning_rate,
            threads: cfg.threads,
            chunk: cfg.batch.min(engine::DEFAULT_CHUNK),
            ..TrainOptions::default()
        }
    }

    fn assemble(
        cfg: DrlConfig,
        (vehicle, control): (VehicleParams, ControllerConfig),
        trainer: Trainer,
        target: Vec<f32>,
        replay: Option<ReplayBuffer>,
        decisions: u64,
        updates: u64,
    ) -> Self {
        let replay = replay.unwrap_or_else(|| ReplayBuffer::new(cfg.replay_capacity));
        let net = trainer.network();
        Self {
            scaling: InputScaling::new(trainer.normalization()),
            act_ws: Workspace::new(net, 1),
            target_ws: Workspace::new(net, cfg.batch.min(engine::DEFAULT_CHUNK)),
            idx: Vec::with_capacity(cfg.batch),
            cfg,
            vehicle,
            control,
            trainer,
            target,
            replay,
            input: NetworkInput::new(),
            decisions,
            updates,
            q: [0.0; DQN_ACTIONS],
            pending: None,
            batch: Batch::default(),
            episode_return: 0.0,
            episode_loss: (0.0, 0),
            error: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &DrlConfig {
        &self.cfg
    }
    /// Decisions taken so far (all episodes).
    pub fn decisions(&self) -> u64 {
        self.decisions
    }
    /// Updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    /// The replay buffer.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }
    /// The online network's parameters.
    pub fn params(&self) -> &[f32] {
        self.trainer.params()
    }
    /// The target network's parameters.
    pub fn target_params(&self) -> &[f32] {
        &self.target
    }

    /// The online network as a model file.
    pub fn model(&self, provenance: &str) -> Model {
        self.trainer.to_model(provenance)
    }

    fn setup(&self, scenario: Scenario) -> MissionSetup {
        MissionSetup {
            scenario,
            vehicle: self.vehicle.clone(),
            control: self.control.clone(),
            sonar: SonarConfig::default(),
            sonar_seed: 0,
        }
    }

    /// Runs training `episode` (epsilon-greedy, learning as it goes) on its learning map;
    /// returns its log row (`elapsed_s` = `started_s` + the time on `clock`).
    pub fn run_episode(
        &mut self,
        episode: u64,
        started_s: f64,
        clock: &Instant,
    ) -> Result<EpisodeRow, DrlError> {
        let scenario = self.cfg.episode_map(episode);
        let map_seed = seeds::learning_seed(self.cfg.seed, 0, episode).expect("validated");
        let mut row = self.run_episode_on(scenario)?;
        row.episode = episode;
        row.map_seed = map_seed;
        row.elapsed_s = started_s + clock.elapsed().as_secs_f64();
        Ok(row)
    }

    /// One training episode on `scenario` (its row's episode, map seed and time are 0).
    pub fn run_episode_on(&mut self, scenario: Scenario) -> Result<EpisodeRow, DrlError> {
        let target = (scenario.target.x_m, scenario.target.y_m);
        let setup = self.setup(scenario);
        let epsilon = self.cfg.epsilon(self.decisions);
        let first_decision = self.decisions;
        self.episode_return = 0.0;
        self.episode_loss = (0.0, 0);
        self.pending = None;
        let result = run_mission(&setup, &mut Explorer(self));
        if let Some(e) = self.error.take() {
            return Err(e.into());
        }
        if let Some(p) = self.pending.take() {
            let d = (result.final_state.x - target.0).hypot(result.final_state.y - target.1);
            let r = &self.cfg.reward;
            let terminal = match result.outcome {
                Outcome::Reached => Some(r.reach_bonus),
                Outcome::Collision | Outcome::OutOfMap => Some(r.collision_penalty),
                Outcome::Timeout => None,
            };
            if let Some(bonus) = terminal {
                let reward = r.progress_per_m * (p.target_distance_m - d) + bonus;
                self.episode_return += reward;
                self.replay.push(&p.grid, &p.side, p.action, reward as f32, &p.grid, &p.side, true);
            }
        }
        let (loss_sum, loss_n) = self.episode_loss;
        Ok(EpisodeRow {
            episode: 0,
            map_seed: 0,
            outcome: result.outcome.as_str().to_string(),
            episode_return: self.episode_return,
            decisions: self.decisions - first_decision,
            epsilon,
            updates: self.updates,
            mean_loss: (loss_n > 0).then(|| loss_sum / loss_n as f64),
            elapsed_s: 0.0,
        })
    }

    /// One decision of a training mission (see [`Explorer`]).
    fn step(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        let status = world.status(obs.pose.x_m, obs.pose.y_m, self.vehicle.hull_radius_m);
        self.input.observe(obs);
        if let Some(p) = self.pending.take() {
            let reward = self
                .cfg
                .reward
                .step(p.target_distance_m - status.target_distance_m, status.clearance_m);
            self.episode_return += reward;
            let (g, s) = (self.input.grid(), self.input.side());
            self.replay.push(&p.grid, &p.side, p.action, reward as f32, g, s, false);
        }
        let eps = self.cfg.epsilon(self.decisions);
        let mut rng = rng_for(self.cfg.seed, STREAM_EXPLORE, self.decisions);
        let action = if rng.random::<f64>() < eps {
            rng.random_range(0..DQN_ACTIONS)
        } else {
            engine::enable_flush_denormals();
            let net = self.trainer.network();
            let q = engine::forward(
                net,
                self.trainer.params(),
                &self.scaling,
                self.input.grid(),
                self.input.side(),
                1,
                &mut self.act_ws,
                None,
            );
            self.q.copy_from_slice(q);
            greedy_action(&self.q)
        };
        self.decisions += 1;
        if self.error.is_none()
            && self.replay.len() >= self.cfg.learning_starts
            && self.decisions.is_multiple_of(self.cfg.train_every)
        {
            match self.update() {
                Ok(loss) => {
                    self.episode_loss.0 += loss as f64;
                    self.episode_loss.1 += 1;
                }
                Err(e) => self.error = Some(e),
            }
        }
        self.pending = Some(Pending {
            grid: self.input.grid().to_vec(),
            side: self.input.side().to_vec(),
            action,
            target_distance_m: status.target_distance_m,
        });
        let yaw = action_yaw_rad(action);
        let speed = self.vehicle.cruise_speed_mps;
        self.input.push_output(yaw as f32, speed as f32);
        Command { yaw_delta_rad: yaw, speed_mps: speed }
    }

    /// One double-DQN update on a mini-batch from the replay buffer; returns the TD loss.
    fn update(&mut self) -> Result<f32, TrainError> {
        let b = self.cfg.batch;
        self.replay.sample(self.cfg.seed, self.updates, b, &mut self.idx);
        self.replay.gather(&self.idx, &mut self.batch);
        let bt = &mut self.batch;
        self.trainer.predict(&bt.next_grid, &bt.next_side, b, &mut bt.q_online)?;
        engine::enable_flush_denormals();
        engine::forward_chunks(
            self.trainer.network(),
            &self.target,
            &self.scaling,
            &bt.next_grid,
            &bt.next_side,
            b,
            &mut self.target_ws,
            &mut bt.q_target,
        );
        double_dqn_targets(
            &bt.q_online,
            &bt.q_target,
            &bt.reward,
            &bt.terminal,
            self.cfg.gamma,
            &mut bt.y,
        );
        let loss = self.trainer.train_step_selected(
            &bt.grid,
            &bt.side,
            &bt.action,
            &bt.y,
            self.cfg.huber_delta,
        )?;
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.target_sync_updates) {
            self.target.copy_from_slice(self.trainer.params());
        }
        Ok(loss)
    }

    /// Greedy success of the current online network on the validation maps.
    pub fn validate(&self, episode: u64) -> ValidationRow {
        let maps: Vec<Scenario> =
            (0..self.cfg.validate_maps).map(|i| self.cfg.validation_map(i)).collect();
        self.validate_on(episode, &maps)
    }

    /// Greedy outcomes of the current online network (as [`DqnPolicy`]) on `maps`.
    pub fn validate_on(&self, episode: u64, maps: &[Scenario]) -> ValidationRow {
        let model = self.model("validation");
        let mut row =
            ValidationRow { episode, success_rate: 0.0, collisions: 0, out_of_map: 0, timeouts: 0 };
        let mut reached = 0u64;
        let cruise = self.vehicle.cruise_speed_mps;
        let mut policy =
            SensorOnly(DqnPolicy::new(model, cruise).expect("the agent's network is a Q-network"));
        for map in maps {
            let setup = self.setup(map.clone());
            match run_mission(&setup, &mut policy).outcome {
                Outcome::Reached => reached += 1,
                Outcome::Collision => row.collisions += 1,
                Outcome::OutOfMap => row.out_of_map += 1,
                Outcome::Timeout => row.timeouts += 1,
            }
        }
        row.success_rate = reached as f64 / maps.len().max(1) as f64;
        row
    }

    /// Writes the checkpoint files into `dir`.
    fn save_checkpoint(&self, dir: &Path, state: &CheckpointState) -> Result<(), DrlError> {
        self.trainer.save_checkpoint(&dir.join(CHECKPOINT), "DRL checkpoint (online network)")?;
        let target = Model::new(
            self.trainer.network().clone(),
            self.target.clone(),
            self.trainer.normalization().clone(),
            "DRL checkpoint (target network)",
        )?;
        target.save(&dir.join(CHECKPOINT_TARGET))?;
        let replay_path = dir.join(CHECKPOINT_REPLAY);
        write_atomic(&replay_path, |w| self.replay.write_to(w))?;
        let json = serde_json::to_string(state).expect("serialisable");
        write_atomic(&dir.join(CHECKPOINT_STATE), |w| w.write_all(json.as_bytes()))
    }

    /// Loads the agent and its log from the checkpoint in `dir`.
    fn load_checkpoint(
        dir: &Path,
        vehicle: (VehicleParams, ControllerConfig),
    ) -> Result<(Self, CheckpointState), DrlError> {
        let state_path = dir.join(CHECKPOINT_STATE);
        let text = std::fs::read_to_string(&state_path)
            .map_err(|source| DrlError::Io { path: state_path.clone(), source })?;
        let state: CheckpointState = serde_json::from_str(&text)
            .map_err(|e| DrlError::Format { path: state_path.clone(), reason: e.to_string() })?;
        let trainer =
            Trainer::load_checkpoint(&dir.join(CHECKPOINT), Some(Self::options(&state.config)))?;
        let target = Model::load(&dir.join(CHECKPOINT_TARGET))?;
        let replay_path = dir.join(CHECKPOINT_REPLAY);
        let bytes = std::fs::read(&replay_path)
            .map_err(|source| DrlError::Io { path: replay_path.clone(), source })?;
        let replay = ReplayBuffer::from_bytes(&bytes).ok_or_else(|| DrlError::Format {
            path: replay_path.clone(),
            reason: "not a replay buffer of this build".into(),
        })?;
        if replay.capacity() != state.config.replay_capacity
            || target.params().len() != trainer.params().len()
        {
            return Err(DrlError::Format {
                path: dir.to_path_buf(),
                reason: "checkpoint files do not belong together".into(),
            });
        }
        let agent = Self::assemble(
            state.config.clone(),
            vehicle,
            trainer,
            target.params().to_vec(),
            Some(replay),
            state.decisions,
            state.updates,
        );
        Ok((agent, state))
    }
}

/// The agent as the mission loop's policy during a training episode: observes the reward of
/// its previous decision, stores the transition, acts epsilon-greedily and learns.
struct Explorer<'a>(&'a mut DqnAgent);

impl MissionPolicy for Explorer<'_> {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Drl
    }
    fn reset(&mut self) {
        self.0.input.reset();
        self.0.pending = None;
    }
    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        self.0.step(obs, world)
    }
}

/// Checkpoint file of the online network and its Adam state.
pub const CHECKPOINT: &str = "checkpoint.safetensors";
/// Checkpoint file of the target network.
pub const CHECKPOINT_TARGET: &str = "checkpoint-target.safetensors";
/// Checkpoint file of the replay buffer.
pub const CHECKPOINT_REPLAY: &str = "checkpoint-replay.bin";
/// Checkpoint counters, configuration and log.
pub const CHECKPOINT_STATE: &str = "checkpoint.json";

fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> Result<(), DrlError> {
    let err = |source| DrlError::Io { path: path.to_path_buf(), source };
    let tmp = path.with_extension("tmp");
    let file = std::fs::File::create(&tmp).map_err(err)?;
    let mut w = std::io::BufWriter::new(file);
    write(&mut w).map_err(err)?;
    w.flush().map_err(err)?;
    drop(w);
    std::fs::rename(&tmp, path).map_err(err)
}

/// What a finished (or stopped) run reports.
#[derive(Clone, Debug, Serialize)]
pub struct DrlSummary {
    /// Episodes trained.
    pub episodes: u64,
    /// Decisions taken.
    pub decisions: u64,
    /// Updates.
    pub updates: u64,
    /// Success rate of the last 100 training episodes (epsilon-greedy).
    pub training_success_last_100: f64,
    /// The last greedy validation, if any.
    pub last_validation: Option<ValidationRow>,
    /// Wall time, seconds (a resumed run adds to the checkpoint's).
    pub elapsed_s: f64,
    /// The model file written.
    pub model: PathBuf,
}

/// When to stop a run early (with a checkpoint and every output).
#[derive(Clone, Copy, Debug, Default)]
pub struct StopAt {
    /// After this many episodes in total.
    pub episodes: Option<u64>,
    /// At the first episode end past this wall time of this process, seconds.
    pub wall_s: Option<f64>,
}

/// Trains a fresh agent (see the module docs) into `out`.
pub fn train(
    cfg: &DrlConfig,
    vehicle: &VehicleParams,
    control: &ControllerConfig,
    out: &Path,
    stop: StopAt,
    progress: &indicatif::ProgressBar,
) -> Result<DrlSummary, DrlError> {
    cfg.validate("configuration")?;
    std::fs::create_dir_all(out)
        .map_err(|source| DrlError::Io { path: out.to_path_buf(), source })?;
    let agent = DqnAgent::new(cfg.clone(), vehicle.clone(), control.clone())?;
    let state = CheckpointState {
        episodes_done: 0,
        decisions: 0,
        updates: 0,
        elapsed_s: 0.0,
        config: cfg.clone(),
        log: Vec::new(),
        validation: Vec::new(),
    };
    let json = serde_json::to_string_pretty(cfg).expect("serialisable");
    write_atomic(&out.join("drl-config.json"), |w| w.write_all(json.as_bytes()))?;
    run(agent, state, out, stop, progress)
}

/// Continues the run in `out` from its checkpoint; `episodes` replaces the total when given.
pub fn resume(
    vehicle: &VehicleParams,
    control: &ControllerConfig,
    out: &Path,
    episodes: Option<u64>,
    stop: StopAt,
    progress: &indicatif::ProgressBar,
) -> Result<DrlSummary, DrlError> {
    let (mut agent, mut state) =
        DqnAgent::load_checkpoint(out, (vehicle.clone(), control.clone()))?;
    if let Some(e) = episodes {
        agent.cfg.episodes = e;
        state.config.episodes = e;
        agent.cfg.validate("--episodes")?;
    }
    run(agent, state, out, stop, progress)
}

fn run(
    mut agent: DqnAgent,
    mut state: CheckpointState,
    out: &Path,
    stop: StopAt,
    progress: &indicatif::ProgressBar,
) -> Result<DrlSummary, DrlError> {
    let clock = Instant::now();
    let base_s = state.elapsed_s;
    let total = agent.cfg.episodes;
    progress.set_length(total);
    progress.set_position(state.episodes_done);
    let mut ep = state.episodes_done;
    while ep < total {
        let row = agent.run_episode(ep, base_s, &clock)?;
        state.log.push(row);
        ep += 1;
        let c = &agent.cfg;
        if c.validate_every > 0 && ep.is_multiple_of(c.validate_every) {
            let v = agent.validate(ep);
            tracing::info!(
                episode = ep,
                success = format!("{:.1} %", 100.0 * v.success_rate),
                collisions = v.collisions,
                timeouts = v.timeouts,
                epsilon = format!("{:.3}", c.epsilon(agent.decisions)),
                "greedy validation"
            );
            state.validation.push(v);
        }
        progress.inc(1);
        progress.set_message(format!(
            "success (last 50) {:.0} %, epsilon {:.2}, {} updates",
            100.0 * recent_success(&state.log, 50),
            agent.cfg.epsilon(agent.decisions),
            agent.updates
        ));
        let stopping = stop.episodes.is_some_and(|s| ep >= s)
            || stop.wall_s.is_some_and(|s| clock.elapsed().as_secs_f64() >= s);
        if ep.is_multiple_of(agent.cfg.checkpoint_every) || ep == total || stopping {
            state.episodes_done = ep;
            state.decisions = agent.decisions;
            state.updates = agent.updates;
            state.elapsed_s = base_s + clock.elapsed().as_secs_f64();
            agent.save_checkpoint(out, &state)?;
            write_logs(out, &state)?;
        }
        if stopping {
            break;
        }
    }
    let model_path = out.join("model.safetensors");
    let provenance = format!(
        "double DQN (uuv-lab train-drl), {} episodes on {}-obstacle learning maps{} (generator \
         seed {}), {} decisions, {} updates, {:.0} s wall; config {}",
        ep,
        agent.cfg.obstacles,
        if agent.cfg.moving > 0 {
            format!(
                ", odd episodes with {} moving at {} m/s",
                agent.cfg.moving, agent.cfg.moving_speed_mps
            )
        } else {
            String::new()
        },
        agent.cfg.seed,
        agent.decisions,
        agent.updates,
        state.elapsed_s,
        serde_json::to_string(&agent.cfg).expect("serialisable")
    );
    agent.model(&provenance).save(&model_path)?;
    let summary = DrlSummary {
        episodes: ep,
        decisions: agent.decisions,
        updates: agent.updates,
        training_success_last_100: recent_success(&state.log, 100),
        last_validation: state.validation.last().cloned(),
        elapsed_s: base_s + clock.elapsed().as_secs_f64(),
        model: model_path,
    };
    let json = serde_json::to_string_pretty(&summary).expect("serialisable");
    write_atomic(&out.join("drl-summary.json"), |w| w.write_all(json.as_bytes()))?;
    Ok(summary)
}

/// Share of reached targets among the last `n` episodes of `log`.
pub fn recent_success(log: &[EpisodeRow], n: usize) -> f64 {
    let tail = &log[log.len().saturating_sub(n)..];
    if tail.is_empty() {
        return 0.0;
    }
    tail.iter().filter(|r| r.outcome == "reached").count() as f64 / tail.len() as f64
}

/// Header of `training.csv`.
pub const TRAINING_CSV_HEADER: &str =
    "episode,map_seed,outcome,return,decisions,epsilon,updates,mean_loss,success_last_50,elapsed_s";

fn write_logs(out: &Path, state: &CheckpointState) -> Result<(), DrlError> {
    write_atomic(&out.join("training.csv"), |w| {
        writeln!(w, "{TRAINING_CSV_HEADER}")?;
        for (i, r) in state.log.iter().enumerate() {
            writeln!(
                w,
                "{},{},{},{:.4},{},{:.4},{},{},{:.3},{:.1}",
                r.episode,
                r.map_seed,
                r.outcome,
                r.episode_return,
                r.decisions,
                r.epsilon,
                r.updates,
                r.mean_loss.map(|l| format!("{l:.6}")).unwrap_or_default(),
                recent_success(&state.log[..=i], 50),
                r.elapsed_s
            )?;
        }
        Ok(())
    })?;
    write_atomic(&out.join("validation.csv"), |w| {
        writeln!(w, "episode,success_rate,collisions,out_of_map,timeouts")?;
        for v in &state.validation {
            writeln!(
                w,
                "{},{:.4},{},{},{}",
                v.episode, v.success_rate, v.collisions, v.out_of_map, v.timeouts
            )?;
        }
        Ok(())
    })?;
    let returns: Vec<(f64, f64)> =
        state.log.iter().map(|r| (r.episode as f64 + 1.0, r.episode_return)).collect();
    let success: Vec<(f64, f64)> = (0..state.log.len())
        .map(|i| (i as f64 + 1.0, 100.0 * recent_success(&state.log[..=i], 50)))
        .collect();
    let validation: Vec<(f64, f64)> =
        state.validation.iter().map(|v| (v.episode as f64, 100.0 * v.success_rate)).collect();
    crate::figures::drl_curves_png(
        &out.join("training.png"),
        &returns,
        &success,
        &validation,
        &format!("double DQN, {} obstacles", state.config.obstacles),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn td_target_uses_the_target_net_value_of_the_online_argmax() {
        // Sample 0: the online net prefers action 2, the target net action 5; the double-DQN
        // target takes the target net's value of action 2 (not its own max, 9.0).
        // Sample 1: terminal, so the target is the reward alone.
        // Sample 2: online argmax = action 0 (first of equal maxima).
        let q_online = [
            0.0, 1.0, 3.0, 0.5, 0.0, 2.0, 0.0, //
            9.0, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0, //
            4.0, 1.0, 4.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let q_target = [
            1.0, 1.0, 0.25, 1.0, 1.0, 9.0, 1.0, //
            5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, //
            -2.0, 3.0, 8.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let rewards = [0.5, -10.0, 1.0];
        let terminal = [false, true, false];
        let mut y = [0.0f32; 3];
        double_dqn_targets(&q_online, &q_target, &rewards, &terminal, 0.9, &mut y);
        assert_eq!(y, [0.5 + 0.9 * 0.25, -10.0, 1.0 + 0.9 * -2.0]);
    }

    fn push_n(b: &mut ReplayBuffer, from: usize, to: usize) {
        for k in from..to {
            let g = vec![k as f32; GRID_LEN];
            let s = vec![-(k as f32); SIDE_LEN];
            let ng = vec![k as f32 + 0.5; GRID_LEN];
            b.push(&g, &s, k % DQN_ACTIONS, k as f32 * 10.0, &ng, &s, k % 2 == 1);
        }
    }

    #[test]
    fn replay_buffer_wraps_around_and_keeps_the_newest() {
        let mut b = ReplayBuffer::new(3);
        assert!(b.is_empty());
        push_n(&mut b, 0, 2);
        assert_eq!((b.len(), b.head), (2, 2));
        push_n(&mut b, 2, 5); // 0, 1 overwritten by 3, 4
        assert_eq!((b.len(), b.head), (3, 2));
        // Slot 0 holds transition 3, slot 1 transition 4, slot 2 transition 2.
        for (slot, k) in [(0usize, 3usize), (1, 4), (2, 2)] {
            assert_eq!(b.meta(slot), (k % DQN_ACTIONS, k as f32 * 10.0, k % 2 == 1), "slot {slot}");
            assert!(b.grid[slot * GRID_LEN..(slot + 1) * GRID_LEN].iter().all(|&v| v == k as f32));
            assert!(
                b.next_grid[slot * GRID_LEN..(slot + 1) * GRID_LEN]
                    .iter()
                    .all(|&v| v == k as f32 + 0.5)
            );
            assert_eq!(b.side[slot * SIDE_LEN], -(k as f32));
        }
        let mut batch = Batch::default();
        b.gather(&[2, 0], &mut batch);
        assert_eq!(batch.action, vec![2, 3]);
        assert_eq!(batch.reward, vec![20.0, 30.0]);
        assert_eq!(batch.terminal, vec![false, true]);
        assert_eq!(batch.next_grid[GRID_LEN], 3.5);
    }

    #[test]
    fn replay_sampling_is_seeded_uniform_and_inside_the_fill() {
        let mut b = ReplayBuffer::new(100);
        push_n(&mut b, 0, 10);
        let (mut a, mut c, mut d) = (Vec::new(), Vec::new(), Vec::new());
        b.sample(7, 3, 64, &mut a);
        b.sample(7, 3, 64, &mut c);
        b.sample(7, 4, 64, &mut d);
        assert_eq!(a, c, "same (seed, update) = same batch");
        assert_ne!(a, d, "another update draws another batch");
        assert!(a.iter().all(|&i| i < 10), "only stored slots: {a:?}");
        let mut e = Vec::new();
        b.sample(8, 3, 64, &mut e);
        assert_ne!(a, e, "another seed draws another batch");
        // Uniform: over many draws every stored slot comes up.
        let mut seen = [0u32; 10];
        for u in 0..50 {
            b.sample(1, u, 64, &mut a);
            for &i in &a {
                seen[i] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n > 200), "{seen:?}"); // 320 expected each
    }

    #[test]
    fn replay_buffer_round_trips_through_its_checkpoint_bytes() {
        let mut b = ReplayBuffer::new(4);
        push_n(&mut b, 0, 6);
        let mut bytes = Vec::new();
        b.write_to(&mut bytes).unwrap();
        assert_eq!(ReplayBuffer::from_bytes(&bytes), Some(b));
        assert_eq!(ReplayBuffer::from_bytes(&bytes[..bytes.len() - 1]), None);
        assert_eq!(ReplayBuffer::from_bytes(&[]), None);
    }

    #[test]
    fn epsilon_falls_linearly_then_stays() {
        let c = DrlConfig {
            epsilon_start: 1.0,
            epsilon_end: 0.1,
            epsilon_decay_decisions: 100,
            ..DrlConfig::default()
        };
        assert_eq!(c.epsilon(0), 1.0);
        assert!((c.epsilon(50) - 0.55).abs() < 1e-12);
        assert_eq!(c.epsilon(100), 0.1);
        assert_eq!(c.epsilon(10_000), 0.1);
    }

    #[test]
    fn reward_terms() {
        let r = RewardConfig::default();
        assert!((r.step(4.0, 100.0) - 0.2).abs() < 1e-12); // progress only
        assert!((r.step(0.0, 7.5) + 0.1).abs() < 1e-12); // half the clearance penalty
        assert!((r.step(-2.0, -1.0) - (-0.1 - 0.2)).abs() < 1e-12); // clamped at full
    }

    #[test]
    fn config_rejects_bad_values_and_unknown_keys() {
        assert!(DrlConfig::default().validate("x").is_ok());
        let e = DrlConfig { gamma: 1.0, ..DrlConfig::default() }.validate("cfg.toml").unwrap_err();
        assert_eq!(e.to_string(), "cfg.toml: `gamma` = 1: must be in [0, 1)");
        let e = DrlConfig { learning_starts: 10, ..DrlConfig::default() }.validate("x");
        assert!(e.unwrap_err().to_string().contains("learning_starts"));
        let e = DrlConfig { moving: 31, ..DrlConfig::default() }.validate("x");
        assert!(e.unwrap_err().to_string().contains("moving"));
        let e = DrlConfig { dense_hidden: vec![0], ..DrlConfig::default() }.validate("x");
        let e = e.unwrap_err().to_string();
        assert!(e.contains("dense_hidden"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("drl.toml");
        std::fs::write(&p, "episodes = 3\ngamma_typo = 0.9\n").unwrap();
        let e = DrlConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("gamma_typo"), "{e}");
        std::fs::write(&p, "episodes = 3\n[reward]\nreach_bonus = 5.0\n").unwrap();
        let c = DrlConfig::load(&p).unwrap();
        assert_eq!((c.episodes, c.reward.reach_bonus), (3, 5.0));
    }

    #[test]
    fn maps_are_learning_maps_and_the_moving_mix_alternates() {
        let c = DrlConfig { moving: 10, ..DrlConfig::default() };
        for e in 0..4 {
            let s = c.episode_map(e);
            let seed = seeds::learning_seed(0, 0, e).unwrap();
            assert!(!seeds::is_eval_seed(seed));
            let moving = s.obstacles.iter().filter(|o| o.is_moving()).count();
            assert_eq!(moving, if e % 2 == 1 { 10 } else { 0 }, "episode {e}");
            assert_eq!(s.time_limit_s, c.time_limit_s);
        }
        let v = seeds::learning_seed(0, VALIDATION_ROUND, 0).unwrap();
        assert!(!seeds::is_eval_seed(v));
        assert_ne!(c.validation_map(0).obstacles, c.episode_map(0).obstacles);
    }
}
