//! Imitation dataset: generation on seeded learning maps with DAgger rounds, and the shard
//! format (`docs/dataset-format.md`).
//!
//! Round 0: the expert drives and labels. Later rounds: the student (a [`CnnPolicy`] loaded
//! from a model file) drives -- each decision handed to the expert instead with probability
//! `beta` -- and the expert labels every visited state, so the network sees the states its own
//! mistakes lead to. A sample is exactly the network input at one decision, as
//! [`NetworkInput`] builds it for the [`CnnPolicy`] (sanitising, history and any predicted scans; the executed commands are the fed-back
//! outputs), plus the expert's label.
//!
//! Episodes are pure functions of their map seed ([`crate::seeds::learning_seed`]), run in
//! parallel chunks and appended in seed order, so a dataset does not depend on the number of
//! threads.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use shared_types::{BEAM_COUNT, HISTORY_T, PolicyKind};
use uuv_control::ControllerConfig;
use uuv_dynamics::{State, VehicleParams};
use uuv_inference::model::Model;
use uuv_inference::policy::{CnnPolicy, Command, NetworkInput, Observation, Policy};
use uuv_inference::policy_input::{MAX_GRID_LEN, SIDE_LEN};
use uuv_inference::prediction::InputLayout;
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::learning_map;
use uuv_sonar::world::World;

use crate::expert::{Expert, ExpertConfig};
use crate::mission::{MissionPolicy, MissionSetup, Outcome, run_mission_with_hook};
use crate::seeds;

mod sharded;
pub use sharded::{
    DatasetFingerprint, PARTIAL_FILE, PARTIAL_FORMAT, PartialEpisode, PartialRound,
    compare_datasets, default_slack, generate_round_shard, load_partial, merge_rounds,
};

/// Version of the on-disk layout (manifest + shards); bumped on any incompatible change.
pub const FORMAT_VERSION: u32 = 1;
/// Name of the manifest file inside a dataset directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Values per label: `(yaw_delta_rad, speed_mps)`.
pub const LABEL_LEN: usize = 2;
/// Default samples per shard file.
pub const DEFAULT_SHARD_SAMPLES: usize = 50_000;
/// Generator identification written into manifests.
pub const GENERATOR_VERSION: &str = concat!("uuv-lab ", env!("CARGO_PKG_VERSION"), " dataset/1");

/// Errors of generating, writing and reading datasets; each names the file and field.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The manifest is missing, not JSON of the manifest schema, or inconsistent.
    #[error("{path}: manifest field `{field}`: {reason}")]
    Manifest {
        /// The manifest file.
        path: String,
        /// The offending field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A shard is not safetensors, or a tensor has the wrong dtype or shape.
    #[error("{path}: tensor `{tensor}`: {reason}")]
    Shard {
        /// The shard file.
        path: String,
        /// The tensor name (or `header`).
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// A tensor holds a NaN or infinite value.
    #[error(
        "{path}: tensor `{tensor}`: non-finite value {value} at sample {sample}, element {element}"
    )]
    NonFinite {
        /// The shard file.
        path: String,
        /// The tensor name.
        tensor: String,
        /// Sample index within the shard.
        sample: usize,
        /// Element index within the sample.
        element: usize,
        /// The value.
        value: f32,
    },
    /// The generation settings are invalid (e.g. a student round without a model).
    #[error("dataset config field `{field}`: {reason}")]
    Config {
        /// The offending field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// Partial rounds do not form one round (`uuv-lab merge`), or two datasets differ.
    #[error("merging {path}: {reason}")]
    Merge {
        /// The shard's folder.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// Two datasets differ (`uuv-lab merge --compare-to`).
    #[error("{a} and {b} differ: {what}")]
    Differ {
        /// The first folder.
        a: String,
        /// The second folder.
        b: String,
        /// The first difference.
        what: String,
    },
    /// The student model could not be loaded or does not fit the policy input.
    #[error("{path}: model: {reason}")]
    Model {
        /// The model file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.display().to_string(), source }
}

/// Settings of one generation round (recorded in the manifest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundConfig {
    /// Samples to generate in this round.
    pub samples: usize,
    /// Obstacles per learning map (the paper: 30).
    pub obstacles: usize,
    /// How many of them move (0, the paper's static learning maps, unless a study asks for
    /// [`uuv_sonar::scenario::dynamic_map`]s).
    #[serde(default)]
    pub moving: usize,
    /// Speed of the moving ones, m/s.
    #[serde(default = "default_moving_speed")]
    pub moving_speed_mps: f64,
    /// A mix of speeds instead (m/s): the map of seed s moves at `mix[s % len]` (empty: every
    /// map at `moving_speed_mps`).
    #[serde(default)]
    pub moving_speed_mix_mps: Vec<f64>,
    /// Generator seed (selects the block of learning-map seeds, see [`crate::seeds`]).
    pub seed: u64,
    /// Probability that the expert, not the student, drives a decision (student rounds only).
    pub beta: f64,
    /// Student model for rounds > 0 (`None`: the expert drives).
    pub model: Option<PathBuf>,
    /// Samples per shard file.
    pub shard_samples: usize,
    /// Episodes run per parallel chunk.
    pub chunk_episodes: usize,
    /// The expert's tuning.
    pub expert: ExpertConfig,
    /// The network input the samples hold (the paper's by default; predicted scans for a
    /// motion-aware model, [`uuv_inference::prediction`]). Every round of a dataset has the
    /// same, and a student model must read it.
    #[serde(default)]
    pub inputs: InputLayout,
}

fn default_moving_speed() -> f64 {
    uuv_sonar::scenario::EIGHT_KNOTS_MPS
}

impl Default for RoundConfig {
    fn default() -> Self {
        Self {
            samples: 10_000,
            obstacles: 30,
            moving: 0,
            moving_speed_mps: default_moving_speed(),
            moving_speed_mix_mps: Vec::new(),
            seed: 0,
            beta: 0.0,
            model: None,
            shard_samples: DEFAULT_SHARD_SAMPLES,
            chunk_episodes: 64,
            expert: ExpertConfig::default(),
            inputs: InputLayout::standard(),
        }
    }
}

/// One shard file in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardEntry {
    /// File name relative to the dataset directory.
    pub file: String,
    /// Samples in the shard.
    pub samples: usize,
    /// DAgger round the samples come from.
    pub round: u32,
}

/// One generation round in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundEntry {
    /// Round index (0 = expert-driven).
    pub round: u32,
    /// Who drove: `expert` or `student`.
    pub driver: String,
    /// Samples written.
    pub samples: usize,
    /// Episodes (maps) run.
    pub episodes: u64,
    /// First learning-map seed used.
    pub first_map_seed: u64,
    /// Last learning-map seed used.
    pub last_map_seed: u64,
    /// Episode outcomes: reached, collision, out_of_map, timeout.
    pub outcomes: HashMap<String, u64>,
    /// FNV-1a 64 hash of the student model file (hex), if any.
    pub model_fnv1a64: Option<String>,
    /// Wall time of the round, seconds.
    pub wall_s: f64,
    /// The settings.
    pub config: RoundConfig,
}

/// `manifest.json`: what a dataset directory holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always `uuv-dataset`.
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// [`GENERATOR_VERSION`] of the last writer.
    pub generator_version: String,
    /// `git describe --always --dirty` of the working tree at generation, if available.
    pub git_describe: Option<String>,
    /// Beams per scan (80).
    pub beams: usize,
    /// History length T (10).
    pub history: usize,
    /// Side-vector length (2 + 2T).
    pub side_len: usize,
    /// Label length (2).
    pub label_len: usize,
    /// Total samples over all shards.
    pub samples: usize,
    /// Shards in order.
    pub shards: Vec<ShardEntry>,
    /// Rounds in order.
    pub rounds: Vec<RoundEntry>,
    /// The network input every sample holds (absent in datasets of the paper's input): the
    /// grid is 80 x `inputs.grid_width()`.
    #[serde(default, skip_serializing_if = "InputLayout::is_standard")]
    pub inputs: InputLayout,
}

impl Manifest {
    fn empty() -> Self {
        Self {
            format: "uuv-dataset".into(),
            format_version: FORMAT_VERSION,
            generator_version: GENERATOR_VERSION.into(),
            git_describe: git_describe(),
            beams: BEAM_COUNT,
            history: HISTORY_T,
            side_len: SIDE_LEN,
            label_len: LABEL_LEN,
            samples: 0,
            shards: Vec::new(),
            rounds: Vec::new(),
            inputs: InputLayout::standard(),
        }
    }

    /// Takes the input layout of `cfg` for a new dataset, or checks that it is the one the
    /// dataset already holds.
    pub(crate) fn adopt_inputs(&mut self, cfg: &RoundConfig) -> Result<(), DatasetError> {
        if self.rounds.is_empty() {
            self.inputs = cfg.inputs.clone();
            Ok(())
        } else if self.inputs != cfg.inputs {
            Err(cerr(
                "inputs",
                "differs from the input layout of the dataset's earlier rounds (predicted \
                 horizons or tracker)",
            ))
        } else {
            Ok(())
        }
    }

    /// Reads and checks `DIR/manifest.json` (format, version, shapes, counts).
    pub fn load(dir: &Path) -> Result<Manifest, DatasetError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let p = path.display().to_string();
        let m: Manifest = serde_json::from_str(&text).map_err(|e| DatasetError::Manifest {
            path: p.clone(),
            field: "(document)".into(),
            reason: e.to_string(),
        })?;
        let bad = |field: &str, reason: String| DatasetError::Manifest {
            path: p.clone(),
            field: field.into(),
            reason,
        };
        if m.format != "uuv-dataset" {
            return Err(bad("format", format!("`{}`, expected `uuv-dataset`", m.format)));
        }
        if m.format_version != FORMAT_VERSION {
            return Err(bad(
                "format_version",
                format!("{} not supported (this build reads {FORMAT_VERSION})", m.format_version),
            ));
        }
        for (field, got, want) in [
            ("beams", m.beams, BEAM_COUNT),
            ("history", m.history, HISTORY_T),
            ("side_len", m.side_len, SIDE_LEN),
            ("label_len", m.label_len, LABEL_LEN),
        ] {
            if got != want {
                return Err(bad(field, format!("{got}, this build needs {want}")));
            }
        }
        m.inputs.validate().map_err(|e| bad("inputs", e))?;
        let total: usize = m.shards.iter().map(|s| s.samples).sum();
        if total != m.samples {
            return Err(bad("samples", format!("{} but the shards hold {total}", m.samples)));
        }
        for (i, s) in m.shards.iter().enumerate() {
            if s.file.contains('/') || s.file.contains('\\') || s.file.starts_with('.') {
                return Err(bad(
                    &format!("shards[{i}].file"),
                    format!("`{}` is not a plain file name", s.file),
                ));
            }
        }
        Ok(m)
    }

    fn save(&self, dir: &Path) -> Result<(), DatasetError> {
        let path = dir.join(MANIFEST_FILE);
        let tmp = dir.join(format!("{MANIFEST_FILE}.tmp"));
        let text = serde_json::to_string_pretty(self).map_err(|e| DatasetError::Manifest {
            path: path.display().to_string(),
            field: "(document)".into(),
            reason: e.to_string(),
        })?;
        std::fs::write(&tmp, text + "\n").map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io_err(&path))
    }
}

fn git_describe() -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["describe", "--always", "--dirty"])
        .stderr(std::process::Stdio::null())
        .output()
        .ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// A dataset in memory: contiguous row-major f32 arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    /// `[N, 1, 80, T]` (NCHW): `grid[i * 800 + beam * T + t]`, t = 0 oldest.
    pub grid: Vec<f32>,
    /// `[N, 22]`: target bearing (rad), target distance (m), T pairs (yaw_delta_rad,
    /// speed_mps) of executed commands, oldest first.
    pub side: Vec<f32>,
    /// `[N, 2]`: the expert's (yaw_delta_rad, speed_mps).
    pub label: Vec<f32>,
    /// `[N]`: learning-map seed of each sample's episode.
    pub map_seed: Vec<u64>,
    /// `[N]`: decision cycle within the episode.
    pub cycle: Vec<u32>,
    /// `[N]`: DAgger round.
    pub round: Vec<u32>,
}

impl Dataset {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.label.len() / LABEL_LEN
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.label.is_empty()
    }

    /// Grid values per sample (80 x the layout's width; 0 when empty).
    pub fn grid_len(&self) -> usize {
        self.grid.len().checked_div(self.len()).unwrap_or(0)
    }

    fn push_from(&mut self, other: &Dataset, i: usize) {
        let gl = other.grid_len();
        self.grid.extend_from_slice(&other.grid[i * gl..(i + 1) * gl]);
        self.side.extend_from_slice(&other.side[i * SIDE_LEN..(i + 1) * SIDE_LEN]);
        self.label.extend_from_slice(&other.label[i * LABEL_LEN..(i + 1) * LABEL_LEN]);
        self.map_seed.push(other.map_seed[i]);
        self.cycle.push(other.cycle[i]);
        self.round.push(other.round[i]);
    }

    fn append(&mut self, other: &mut Dataset) {
        self.grid.append(&mut other.grid);
        self.side.append(&mut other.side);
        self.label.append(&mut other.label);
        self.map_seed.append(&mut other.map_seed);
        self.cycle.append(&mut other.cycle);
        self.round.append(&mut other.round);
    }

    /// Splits off a test set of exactly `test_samples` samples made of whole episodes
    /// (map seeds drawn in a seeded random order), so no test episode leaks into training; the
    /// rest of the episode that completes the count is dropped from both sets. Returns
    /// `(train, test)`; the train set keeps the original order.
    pub fn split(self, test_samples: usize, seed: u64) -> (Dataset, Dataset) {
        let n = self.len();
        let test_samples = test_samples.min(n);
        // Distinct episodes in first-appearance order, then a seeded shuffle.
        let mut seen = HashMap::new();
        let mut episodes = Vec::new();
        for &s in &self.map_seed {
            seen.entry(s).or_insert_with(|| {
                episodes.push(s);
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for i in (1..episodes.len()).rev() {
            let j = rng.random_range(0..=i);
            episodes.swap(i, j);
        }
        let mut count: HashMap<u64, usize> = HashMap::new();
        for &s in &self.map_seed {
            *count.entry(s).or_default() += 1;
        }
        let mut test_eps = HashMap::new();
        let mut total = 0;
        for s in episodes {
            if total >= test_samples {
                break;
            }
            test_eps.insert(s, ());
            total += count[&s];
        }
        let mut train = Dataset::default();
        let mut test = Dataset::default();
        let train_n = n - total;
        train.grid.reserve_exact(train_n * self.grid_len());
        train.side.reserve_exact(train_n * SIDE_LEN);
        train.label.reserve_exact(train_n * LABEL_LEN);
        for i in 0..n {
            if test_eps.contains_key(&self.map_seed[i]) {
                if test.len() < test_samples {
                    test.push_from(&self, i);
                }
            } else {
                train.push_from(&self, i);
            }
        }
        (train, test)
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * 4);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Writes one shard file holding `d` (all samples from `round`).
pub fn write_shard(path: &Path, d: &Dataset, round: u32) -> Result<(), DatasetError> {
    use safetensors::{Dtype, tensor::TensorView};
    let n = d.len();
    let width = d.grid_len() / BEAM_COUNT;
    let grid = f32_bytes(&d.grid);
    let side = f32_bytes(&d.side);
    let label = f32_bytes(&d.label);
    let seed: Vec<u8> = d.map_seed.iter().flat_map(|x| x.to_le_bytes()).collect();
    let cycle: Vec<u8> = d.cycle.iter().flat_map(|x| x.to_le_bytes()).collect();
    let rounds: Vec<u8> = d.round.iter().flat_map(|x| x.to_le_bytes()).collect();
    let p = path.display().to_string();
    fn view<'a>(
        p: &str,
        name: &str,
        dtype: Dtype,
        shape: Vec<usize>,
        data: &'a [u8],
    ) -> Result<TensorView<'a>, DatasetError> {
        TensorView::new(dtype, shape, data).map_err(|e| DatasetError::Shard {
            path: p.to_string(),
            tensor: name.into(),
            reason: e.to_string(),
        })
    }
    let tensors = vec![
        ("grid", view(&p, "grid", Dtype::F32, vec![n, 1, BEAM_COUNT, width], &grid)?),
        ("side", view(&p, "side", Dtype::F32, vec![n, SIDE_LEN], &side)?),
        ("label", view(&p, "label", Dtype::F32, vec![n, LABEL_LEN], &label)?),
        ("map_seed", view(&p, "map_seed", Dtype::U64, vec![n], &seed)?),
        ("cycle", view(&p, "cycle", Dtype::U32, vec![n], &cycle)?),
        ("round", view(&p, "round", Dtype::U32, vec![n], &rounds)?),
    ];
    let meta = HashMap::from([
        ("format".to_string(), "uuv-dataset".to_string()),
        ("format_version".to_string(), FORMAT_VERSION.to_string()),
        ("round".to_string(), round.to_string()),
    ]);
    let bytes = safetensors::serialize(tensors, Some(meta)).map_err(|e| DatasetError::Shard {
        path: p.clone(),
        tensor: "header".into(),
        reason: e.to_string(),
    })?;
    std::fs::write(path, bytes).map_err(io_err(path))
}

/// Reads one shard and checks dtypes, shapes (`expected` samples) and finiteness.
pub fn read_shard(path: &Path, expected: usize) -> Result<Dataset, DatasetError> {
    use safetensors::{Dtype, SafeTensors};
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let p = path.display().to_string();
    let st = SafeTensors::deserialize(&bytes).map_err(|e| DatasetError::Shard {
        path: p.clone(),
        tensor: "header".into(),
        reason: format!("not a safetensors file: {e}"),
    })?;
    let get = |name: &str, dtype: Dtype, shape: &[usize]| {
        let t = st.tensor(name).map_err(|e| DatasetError::Shard {
            path: p.clone(),
            tensor: name.into(),
            reason: format!("missing: {e}"),
        })?;
        if t.dtype() != dtype || t.shape() != shape {
            return Err(DatasetError::Shard {
                path: p.clone(),
                tensor: name.into(),
                reason: format!("{:?} {:?}, expected {dtype:?} {shape:?}", t.dtype(), t.shape()),
            });
        }
        Ok(t.data())
    };
    let n = expected;
    let floats = |name: &str, shape: &[usize], per: usize| -> Result<Vec<f32>, DatasetError> {
        let data = get(name, Dtype::F32, shape)?;
        let mut out = Vec::with_capacity(n * per);
        for (k, c) in data.chunks_exact(4).enumerate() {
            let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            if !v.is_finite() {
                return Err(DatasetError::NonFinite {
                    path: p.clone(),
                    tensor: name.into(),
                    sample: k / per,
                    element: k % per,
                    value: v,
                });
            }
            out.push(v);
        }
        Ok(out)
    };
    // The grid's width is the dataset's input layout (checked against the manifest by
    // `load_dataset`): T scans and up to MAX_PREDICTED predicted ones.
    let width = match st.tensor("grid") {
        Ok(t) if t.shape().len() == 4 => t.shape()[3],
        _ => HISTORY_T,
    };
    let width =
        if (HISTORY_T..=MAX_GRID_LEN / BEAM_COUNT).contains(&width) { width } else { HISTORY_T };
    let grid = floats("grid", &[n, 1, BEAM_COUNT, width], BEAM_COUNT * width)?;
    let side = floats("side", &[n, SIDE_LEN], SIDE_LEN)?;
    let label = floats("label", &[n, LABEL_LEN], LABEL_LEN)?;
    let map_seed = get("map_seed", Dtype::U64, &[n])?
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    let u32s = |name: &str| -> Result<Vec<u32>, DatasetError> {
        Ok(get(name, Dtype::U32, &[n])?
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect())
    };
    let cycle = u32s("cycle")?;
    let round = u32s("round")?;
    Ok(Dataset { grid, side, label, map_seed, cycle, round })
}

/// Loads a whole dataset directory (manifest + every shard, validated) into memory.
pub fn load_dataset(dir: &Path) -> Result<Dataset, DatasetError> {
    let m = Manifest::load(dir)?;
    let mut all = Dataset::default();
    let gl = m.inputs.grid_len();
    all.grid.reserve_exact(m.samples * gl);
    all.side.reserve_exact(m.samples * SIDE_LEN);
    all.label.reserve_exact(m.samples * LABEL_LEN);
    for s in &m.shards {
        let mut d = read_shard(&dir.join(&s.file), s.samples)?;
        if d.grid.len() != s.samples * gl {
            return Err(DatasetError::Shard {
                path: dir.join(&s.file).display().to_string(),
                tensor: "grid".into(),
                reason: format!(
                    "{} values per sample, the manifest's input layout has {gl}",
                    d.grid_len()
                ),
            });
        }
        all.append(&mut d);
    }
    Ok(all)
}

/// Everything a generation run needs besides the per-round settings.
#[derive(Debug, Clone)]
pub struct GenerateEnv {
    /// The vehicle model.
    pub vehicle: VehicleParams,
    /// The controller configuration.
    pub control: ControllerConfig,
    /// The sonar configuration (noise off by default).
    pub sonar: SonarConfig,
    /// Show an indicatif progress bar on stderr.
    pub progress: bool,
}

/// The student as a mission driver: the CNN, with each decision handed to the expert with
/// probability `beta` (seeded per episode).
struct StudentDriver {
    student: CnnPolicy,
    expert: Option<Expert>,
    beta: f64,
    rng: ChaCha8Rng,
    state: Option<State>,
}

impl MissionPolicy for StudentDriver {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Cnn
    }
    fn reset(&mut self) {
        self.student.reset();
        if let Some(e) = &mut self.expert {
            MissionPolicy::reset(e);
        }
    }
    fn observe_state(&mut self, state: &State) {
        self.state = Some(*state);
    }
    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        let cnn = self.student.decide(obs);
        let mut cmd = cnn;
        if let (Some(e), Some(s)) = (&mut self.expert, self.state) {
            if self.rng.random::<f64>() < self.beta {
                cmd = e.label(obs, world, &s);
                // The CNN's own feedback must be what was executed.
                self.student.replace_last_output(&cmd);
            }
            e.set_previous_command(s.psi, &cmd);
        }
        cmd
    }
}

/// Runs one episode on the learning map `map_seed` and returns its samples and outcome.
fn run_episode(
    env: &GenerateEnv,
    cfg: &RoundConfig,
    round: u32,
    map_seed: u64,
    model: Option<&Model>,
) -> Result<(Dataset, Outcome), DatasetError> {
    let scenario = if cfg.moving > 0 {
        let mix = &cfg.moving_speed_mix_mps;
        let speed = if mix.is_empty() {
            cfg.moving_speed_mps
        } else {
            mix[(map_seed % mix.len() as u64) as usize]
        };
        uuv_sonar::scenario::dynamic_map(cfg.obstacles, cfg.moving, speed, map_seed)
    } else {
        learning_map(cfg.obstacles, map_seed)
    };
    let setup = MissionSetup {
        scenario,
        vehicle: env.vehicle.clone(),
        control: env.control.clone(),
        sonar: env.sonar,
        sonar_seed: map_seed,
    };
    let mut out = Dataset::default();
    // The network input exactly as the CNN assembles it (sanitising included).
    let mut input = NetworkInput::with_layout(&cfg.inputs).map_err(|e| cerr("inputs", &e))?;
    let cap = (setup.scenario.time_limit_s.max(0.0) as usize + 1).min(100_000);
    out.grid.reserve(cap * cfg.inputs.grid_len());
    let mut labeler = Expert::new(cfg.expert.clone(), &env.vehicle, &env.control);
    let expert_drives = model.is_none();
    let mut record = |ctx: &crate::mission::DecisionContext<'_>| {
        let obs = ctx.obs;
        input.observe(obs);
        let label = if expert_drives {
            ctx.command
        } else {
            let l = labeler.label(obs, ctx.world, ctx.state);
            labeler.set_previous_command(ctx.state.psi, &ctx.command);
            l
        };
        input.push_output(ctx.command.yaw_delta_rad as f32, ctx.command.speed_mps as f32);
        out.grid.extend_from_slice(input.grid());
        out.side.extend_from_slice(input.side());
        out.label.extend_from_slice(&[label.yaw_delta_rad as f32, label.speed_mps as f32]);
        out.map_seed.push(map_seed);
        out.cycle.push(obs.cycle as u32);
        out.round.push(round);
    };
    let result = match model {
        None => {
            let mut e = Expert::new(cfg.expert.clone(), &env.vehicle, &env.control);
            run_mission_with_hook(&setup, &mut e, &mut record)
        }
        Some(m) => {
            let student = CnnPolicy::new(m.clone()).map_err(|e| DatasetError::Model {
                path: cfg.model.as_deref().unwrap_or(Path::new("?")).display().to_string(),
                reason: e.to_string(),
            })?;
            let expert = (cfg.beta > 0.0)
                .then(|| Expert::new(cfg.expert.clone(), &env.vehicle, &env.control));
            let mut driver = StudentDriver {
                student,
                expert,
                beta: cfg.beta,
                rng: ChaCha8Rng::seed_from_u64(map_seed ^ 0x5eed_da66),
                state: None,
            };
            run_mission_with_hook(&setup, &mut driver, &mut record)
        }
    };
    Ok((out, result.outcome))
}

use crate::shard::fnv1a64;

fn cerr(field: &str, reason: &str) -> DatasetError {
    DatasetError::Config { field: field.into(), reason: reason.into() }
}

/// Checks the settings of a round.
fn validate_round(cfg: &RoundConfig) -> Result<(), DatasetError> {
    if cfg.samples == 0 {
        return Err(cerr("samples", "must be at least 1"));
    }
    if cfg.shard_samples == 0 {
        return Err(cerr("shard_samples", "must be at least 1"));
    }
    if !(0.0..=1.0).contains(&cfg.beta) {
        return Err(cerr("beta", "must lie in [0, 1]"));
    }
    if cfg.obstacles > uuv_sonar::scenario::MAX_RANDOM_COUNT {
        return Err(cerr("obstacles", "too many"));
    }
    if cfg.moving > cfg.obstacles {
        return Err(cerr("moving", "more moving obstacles than obstacles"));
    }
    if !(cfg.moving_speed_mps.is_finite() && cfg.moving_speed_mps >= 0.0) {
        return Err(cerr("moving_speed_mps", "must be a finite speed >= 0"));
    }
    if cfg.moving_speed_mix_mps.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(cerr("moving_speed_mix_mps", "every speed must be finite and >= 0"));
    }
    cfg.inputs.validate().map_err(|e| cerr("inputs", &e))?;
    Ok(())
}

/// The student of `cfg.model` (checked against the policy input) and its file's FNV-1a 64.
fn load_student(cfg: &RoundConfig) -> Result<(Option<Model>, Option<String>), DatasetError> {
    match &cfg.model {
        None => Ok((None, None)),
        Some(p) => {
            let bytes = std::fs::read(p).map_err(io_err(p))?;
            let m = Model::load(p).map_err(|e| DatasetError::Model {
                path: p.display().to_string(),
                reason: e.to_string(),
            })?;
            CnnPolicy::new(m.clone()).map_err(|e| DatasetError::Model {
                path: p.display().to_string(),
                reason: e.to_string(),
            })?;
            if *m.inputs() != cfg.inputs {
                return Err(DatasetError::Model {
                    path: p.display().to_string(),
                    reason: "the model reads another input layout than the round's `inputs` \
                             (predicted horizons or tracker)"
                        .into(),
                });
            }
            Ok((Some(m), Some(format!("{:016x}", fnv1a64(&bytes)))))
        }
    }
}

/// Generates one round into `dir` (created if needed; an existing dataset gets the round
/// appended with the next round index) and rewrites the manifest. Round 0 must be
/// expert-driven; a round > 0 is driven by the student in `cfg.model`, or by the expert when
/// no model is given.
pub fn generate_round(
    dir: &Path,
    cfg: &RoundConfig,
    env: &GenerateEnv,
) -> Result<RoundEntry, DatasetError> {
    validate_round(cfg)?;
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let mut manifest =
        if dir.join(MANIFEST_FILE).exists() { Manifest::load(dir)? } else { Manifest::empty() };
    manifest.generator_version = GENERATOR_VERSION.into();
    manifest.git_describe = git_describe();
    let round = manifest.rounds.len() as u32;
    manifest.adopt_inputs(cfg)?;
    if round == 0 && cfg.model.is_some() {
        return Err(cerr("model", "round 0 is expert-driven: generate it without a model first"));
    }
    let (model, model_hash) = load_student(cfg)?;
    let started = std::time::Instant::now();
    let bar = if env.progress {
        let b = indicatif::ProgressBar::new(cfg.samples as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "round {msg} [{elapsed_precise}] {wide_bar} {pos}/{len} samples ({per_sec}, eta {eta})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_message(round.to_string());
        b
    } else {
        indicatif::ProgressBar::hidden()
    };

    let mut outcomes: HashMap<String, u64> = HashMap::new();
    let mut pending = Dataset::default();
    let mut written = 0usize;
    let mut shard_index = manifest.shards.iter().filter(|s| s.round == round).count();
    let mut episode: u64 = 0;
    let first_seed = seeds::learning_seed(cfg.seed, round as u64, 0)
        .ok_or_else(|| cerr("seed", "outside the learning-seed layout (see uuv_lab::seeds)"))?;
    let mut last_seed = first_seed;
    let produced = AtomicU64::new(0);
    let max_chunk = cfg.chunk_episodes.max(1) as u64;
    let threads = rayon::current_num_threads().max(1) as u64;
    let mut flush = |pending: &mut Dataset, force: bool, manifest: &mut Manifest| {
        flush_pending(dir, pending, force, manifest, round, cfg.shard_samples, &mut shard_index)
    };
    while written + pending.len() < cfg.samples {
        // Run about as many episodes as the remaining samples need (the average so far; two
        // per thread to start), at least one per thread: few wasted episodes at the end.
        // The dataset does not depend on this: episodes are consumed in seed order.
        let done = (written + pending.len()) as u64;
        let remaining = cfg.samples as u64 - done;
        let chunk = match done.checked_div(episode) {
            None => (2 * threads).min(max_chunk),
            Some(avg) => remaining.div_ceil(avg.max(1)).clamp(threads.min(max_chunk), max_chunk),
        };
        let seeds_chunk: Vec<u64> = (episode..episode + chunk)
            .map(|e| seeds::learning_seed(cfg.seed, round as u64, e))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| cerr("samples", "needs more episodes than a round's seed block"))?;
        let results: Vec<Result<(Dataset, Outcome), DatasetError>> = seeds_chunk
            .par_iter()
            .map(|&s| {
                let r = run_episode(env, cfg, round, s, model.as_ref());
                if let Ok((d, _)) = &r {
                    let before = produced.fetch_add(d.len() as u64, Ordering::Relaxed);
                    let now = (before + d.len() as u64).min(cfg.samples as u64);
                    bar.set_position(now);
                }
                r
            })
            .collect();
        for (s, r) in seeds_chunk.iter().zip(results) {
            if written + pending.len() >= cfg.samples {
                break;
            }
            let (mut d, outcome) = r?;
            episode += 1;
            last_seed = *s;
            *outcomes.entry(outcome.as_str().to_string()).or_default() += 1;
            let room = cfg.samples - written - pending.len();
            if d.len() > room {
                let mut cut = Dataset::default();
                for i in 0..room {
                    cut.push_from(&d, i);
                }
                d = cut;
            }
            pending.append(&mut d);
            let before = pending.len();
            flush(&mut pending, false, &mut manifest)?;
            written += before - pending.len();
        }
    }
    let before = pending.len();
    flush(&mut pending, true, &mut manifest)?;
    written += before - pending.len();
    bar.finish_and_clear();
    let entry = RoundEntry {
        round,
        driver: if model.is_some() { "student".into() } else { "expert".into() },
        samples: written,
        episodes: episode,
        first_map_seed: first_seed,
        last_map_seed: last_seed,
        outcomes,
        model_fnv1a64: model_hash,
        wall_s: started.elapsed().as_secs_f64(),
        config: cfg.clone(),
    };
    manifest.rounds.push(entry.clone());
    manifest.save(dir)?;
    Ok(entry)
}

/// Writes full shard files of `shard_samples` from the front of `pending` (and, with `force`,
/// the rest as a last shorter one) into `dir`, named `round{round}-shard{index}` from
/// `*shard_index` up, and lists them in `manifest`.
fn flush_pending(
    dir: &Path,
    pending: &mut Dataset,
    force: bool,
    manifest: &mut Manifest,
    round: u32,
    shard_samples: usize,
    shard_index: &mut usize,
) -> Result<(), DatasetError> {
    while pending.len() >= shard_samples || (force && !pending.is_empty()) {
        let take = pending.len().min(shard_samples);
        let mut shard = Dataset::default();
        for i in 0..take {
            shard.push_from(pending, i);
        }
        let mut rest = Dataset::default();
        for i in take..pending.len() {
            rest.push_from(pending, i);
        }
        *pending = rest;
        let file = format!("round{round:02}-shard{:05}.safetensors", *shard_index);
        write_shard(&dir.join(&file), &shard, round)?;
        manifest.shards.push(ShardEntry { file, samples: take, round });
        manifest.samples += take;
        *shard_index += 1;
    }
    Ok(())
}

/// A retraining step between DAgger rounds: given the dataset folder after `round`, returns
/// the model file of the student for the next round.
pub type Retrain<'a> =
    dyn FnMut(u32, &Path) -> Result<PathBuf, Box<dyn std::error::Error + Send + Sync>> + 'a;

/// Full DAgger: round 0 driven by the expert (unless the folder already has rounds), then
/// `rounds - 1` student rounds, calling `retrain` after every round but the last to get the
/// next student. Each round generates `base.samples` samples; `base.model` is ignored.
pub fn generate_dagger(
    dir: &Path,
    base: &RoundConfig,
    env: &GenerateEnv,
    rounds: u32,
    retrain: &mut Retrain<'_>,
) -> Result<Vec<RoundEntry>, DatasetError> {
    let mut entries: Vec<RoundEntry> = Vec::with_capacity(rounds as usize);
    let mut last_round = if dir.join(MANIFEST_FILE).exists() {
        Manifest::load(dir)?.rounds.last().map(|r| r.round)
    } else {
        None
    };
    for _ in 0..rounds {
        let model = match last_round {
            None => None,
            Some(last) => Some(retrain(last, dir).map_err(|e| DatasetError::Model {
                path: dir.display().to_string(),
                reason: format!("retraining after round {last}: {e}"),
            })?),
        };
        let e = generate_round(dir, &RoundConfig { model, ..base.clone() }, env)?;
        last_round = Some(e.round);
        entries.push(e);
    }
    Ok(entries)
}
