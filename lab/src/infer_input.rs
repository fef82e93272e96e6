//! `uuv-lab infer`'s lines: parsing and validation of the two input forms, the network input
//! they give and the answer line, kept in the library so the binary is a read-answer loop and
//! the property tests (`lab/tests/infer_props.rs`) can feed the parsers arbitrary lines.
//!
//! - The **policy form** ([`PolicyLines`]) is what a policy sees: the last T scans, the
//!   target's relative bearing and distance, the policy's last T commands and, for a
//!   motion-aware model (format version 2), the pose (and optionally the time) of every scan.
//!   The network input is assembled by [`uuv_inference::policy_input::PolicyInput`], the
//!   assembly the runtime's and the lab's policies use (through
//!   [`uuv_inference::policy::NetworkInput`]): for a version-2 model the obstacle tracker runs
//!   on the line's scans, oldest first, from a fresh state, and
//!   [`uuv_inference::prediction`] appends the predicted scans.
//! - The **raw form** ([`parse_raw`]) is the network's input exactly as the file's
//!   architecture says (the `[H, W]` grid in metres and the side inputs), for any model.
//!
//! Both forms are documented in `docs/model-format.md` ("Running a model: `uuv-lab infer`").

use anyhow::Context;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use shared_types::{BEAM_COUNT, DECISION_PERIOD_S, HISTORY_T, MAX_RANGE_M, Pose};
use uuv_inference::Model;
use uuv_inference::engine::Workspace;
use uuv_inference::policy::check_cnn_model;
use uuv_inference::policy::dqn::{action_yaw_rad, check_q_network, greedy_action};
use uuv_inference::policy_input::PolicyInput;
use uuv_inference::prediction::InputLayout;

/// A scan pose, named as in `shared_types::Pose` (the runtime's `SonarFrame::pose`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseIn {
    x_m: f64,
    y_m: f64,
    psi_rad: f64,
}

/// The keys of a policy-form line.
const POLICY_KEYS: [&str; 6] =
    ["sonar_m", "target_bearing_rad", "target_distance_m", "feedback", "poses", "sim_time_s"];
/// The keys of a raw-form line.
const RAW_KEYS: [&str; 2] = ["grid_m", "side"];

/// Parses a line into its JSON object: a syntax error (a `NaN` as Python writes it, say)
/// names the field it is in; a key not in `keys` is an error.
fn parse_object(line: &str, keys: &[&str]) -> anyhow::Result<Map<String, Value>> {
    let v: Value = serde_json::from_str(line).map_err(|e| {
        let at = byte_offset(line, e.line(), e.column());
        match json_path_at(line, at) {
            Some(path) => anyhow::anyhow!("invalid JSON request in `{path}`: {e}"),
            None => anyhow::anyhow!("invalid JSON request: {e}"),
        }
    })?;
    let Value::Object(map) = v else {
        anyhow::bail!("invalid JSON request: a line must be one JSON object {{..}}")
    };
    for k in map.keys() {
        anyhow::ensure!(
            keys.contains(&k.as_str()),
            "invalid JSON request: unknown field `{k}` (the fields are {})",
            keys.iter().map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(map)
}

/// Takes field `key` of `map` as a `T`; the error names the field.
fn field<T: DeserializeOwned>(map: &mut Map<String, Value>, key: &str) -> anyhow::Result<T> {
    let v = map.remove(key).ok_or_else(|| anyhow::anyhow!("`{key}` is missing"))?;
    serde_json::from_value(v).with_context(|| format!("invalid JSON request: `{key}`"))
}

/// Takes the optional field `key` (absent or `null`: `None`).
fn optional_field<T: DeserializeOwned>(
    map: &mut Map<String, Value>,
    key: &str,
) -> anyhow::Result<Option<T>> {
    match map.remove(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => {
            serde_json::from_value(v).with_context(|| format!("invalid JSON request: `{key}`"))
        }
    }
}

/// The byte offset of serde_json's 1-based (`line`, `column`) in `text`.
fn byte_offset(text: &str, line: usize, column: usize) -> usize {
    let start: usize = text.split_inclusive('\n').take(line.saturating_sub(1)).map(str::len).sum();
    (start + column).min(text.len())
}

/// The path (`sonar_m[3][17]`, `poses[2].x_m`) of the value being read at byte `at` of a JSON
/// text, from the structure before it; `None` outside any field.
fn json_path_at(text: &str, at: usize) -> Option<String> {
    enum Frame {
        Object { key: Option<String> },
        Array { index: usize },
    }
    let bytes = &text.as_bytes()[..at.min(text.len())];
    let mut stack: Vec<Frame> = Vec::new();
    let (mut i, mut expecting_key) = (0, false);
    while i < bytes.len() {
        match bytes[i] {
            b'"' => {
                // A string: a key if an object waits for one.
                let start = i + 1;
                i += 1;
                while i < bytes.len() && bytes[i] != b'"' {
                    i += if bytes[i] == b'\\' { 2 } else { 1 };
                }
                if let (true, Some(Frame::Object { key })) = (expecting_key, stack.last_mut()) {
                    let end = i.min(bytes.len());
                    *key = Some(String::from_utf8_lossy(&bytes[start..end]).into_owned());
                }
            }
            b'{' => {
                stack.push(Frame::Object { key: None });
                expecting_key = true;
            }
            b'[' => {
                stack.push(Frame::Array { index: 0 });
                expecting_key = false;
            }
            b'}' | b']' => {
                stack.pop();
                expecting_key = false;
            }
            b':' => expecting_key = false,
            b',' => match stack.last_mut() {
                Some(Frame::Array { index }) => *index += 1,
                Some(Frame::Object { key }) => {
                    *key = None;
                    expecting_key = true;
                }
                None => {}
            },
            _ => {}
        }
        i += 1;
    }
    let mut path = String::new();
    for f in &stack {
        match f {
            Frame::Object { key: Some(k) } => {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
            }
            Frame::Object { key: None } => break,
            Frame::Array { index } => path.push_str(&format!("[{index}]")),
        }
    }
    (!path.is_empty()).then_some(path)
}

/// The policy form for one [`InputLayout`]: each line is parsed, validated and turned into
/// the network input by a [`PolicyInput`] of that layout (reset for every line, so each line
/// is answered on its own).
#[derive(Debug)]
pub struct PolicyLines {
    input: PolicyInput,
    layout: InputLayout,
}

impl PolicyLines {
    /// The policy form of `layout` (validated).
    pub fn new(layout: &InputLayout) -> Result<Self, String> {
        Ok(Self { input: PolicyInput::new(layout)?, layout: layout.clone() })
    }

    /// The layout.
    pub fn layout(&self) -> &InputLayout {
        &self.layout
    }

    /// Grid values per sample: 80 x (T + predicted scans).
    pub fn grid_len(&self) -> usize {
        self.input.grid_len()
    }

    /// Parses and validates one line into the network input: `grid` ([`Self::grid_len`]
    /// values, `grid[beam * W + column]`, the T scans oldest first then the predicted scans)
    /// and `side` (2 + 2T). Any line gives `Ok` or an error naming the field; on an error the
    /// buffers may hold part of the line. A shorter buffer panics.
    pub fn parse(&mut self, line: &str, grid: &mut [f32], side: &mut [f32]) -> anyhow::Result<()> {
        let mut map = parse_object(line, &POLICY_KEYS)?;
        let sonar_m: Vec<Vec<f32>> = field(&mut map, "sonar_m")?;
        let target_bearing_rad: f32 = field(&mut map, "target_bearing_rad")?;
        let target_distance_m: f32 = field(&mut map, "target_distance_m")?;
        let feedback: Vec<[f32; 2]> = field(&mut map, "feedback")?;
        let pose_list: Option<Vec<PoseIn>> = optional_field(&mut map, "poses")?;
        let sim_time_s: Option<Vec<f64>> = optional_field(&mut map, "sim_time_s")?;
        let t = HISTORY_T;
        anyhow::ensure!(
            sonar_m.len() == t,
            "`sonar_m` has {} scans, the model needs {t}",
            sonar_m.len()
        );
        let mut scans = [[0.0f32; BEAM_COUNT]; HISTORY_T];
        for (k, scan) in sonar_m.iter().enumerate() {
            anyhow::ensure!(
                scan.len() == BEAM_COUNT,
                "`sonar_m[{k}]` has {} ranges, the model needs {BEAM_COUNT}",
                scan.len()
            );
            for (b, &v) in scan.iter().enumerate() {
                anyhow::ensure!(
                    v.is_finite() && (0.0..=MAX_RANGE_M).contains(&v),
                    "`sonar_m[{k}][{b}]` = {v} is not a range in [0, {MAX_RANGE_M}] m"
                );
            }
            scans[k].copy_from_slice(scan);
        }
        anyhow::ensure!(target_bearing_rad.is_finite(), "`target_bearing_rad` is not finite");
        anyhow::ensure!(
            target_distance_m.is_finite() && target_distance_m >= 0.0,
            "`target_distance_m` = {} is not a distance >= 0",
            target_distance_m
        );
        anyhow::ensure!(
            feedback.len() == t,
            "`feedback` has {} pairs, the model needs {t}",
            feedback.len()
        );
        for (k, p) in feedback.iter().enumerate() {
            anyhow::ensure!(p[0].is_finite() && p[1].is_finite(), "`feedback[{k}]` is not finite");
        }
        let mut poses = [Pose::default(); HISTORY_T];
        match &pose_list {
            Some(ps) => {
                anyhow::ensure!(
                    ps.len() == t,
                    "`poses` has {} poses, `sonar_m` has {t} scans (one pose per scan)",
                    ps.len()
                );
                for (k, p) in ps.iter().enumerate() {
                    for (name, v) in [("x_m", p.x_m), ("y_m", p.y_m), ("psi_rad", p.psi_rad)] {
                        anyhow::ensure!(v.is_finite(), "`poses[{k}].{name}` = {v} is not finite");
                    }
                    poses[k] = Pose { x_m: p.x_m, y_m: p.y_m, psi_rad: p.psi_rad };
                }
            }
            None => anyhow::ensure!(
                self.layout.is_standard(),
                "`poses` is missing: the model is motion-aware (format version 2, predicted scans \
                 at {:?} s) and its obstacle tracker needs the pose of every scan",
                self.layout.predicted_horizons_s
            ),
        }
        let mut times = [0.0f64; HISTORY_T];
        for (k, v) in times.iter_mut().enumerate() {
            *v = k as f64 * DECISION_PERIOD_S;
        }
        if let Some(ts) = &sim_time_s {
            anyhow::ensure!(
                ts.len() == t,
                "`sim_time_s` has {} times, `sonar_m` has {t} scans (one time per scan)",
                ts.len()
            );
            for (k, &v) in ts.iter().enumerate() {
                anyhow::ensure!(v.is_finite(), "`sim_time_s[{k}]` = {v} is not finite");
                anyhow::ensure!(
                    k == 0 || v > ts[k - 1],
                    "`sim_time_s[{k}]` = {v} is not after `sim_time_s[{}]` = {} (the scans are \
                     oldest first)",
                    k - 1,
                    ts[k - 1]
                );
                times[k] = v;
            }
        }

        // The line is valid: replay it through the policies' input assembly.
        self.input.reset(0.0);
        for k in 0..t {
            self.input.push_scan(times[k], poses[k], &scans[k]);
        }
        if let Some(p) = self.input.predictor() {
            anyhow::ensure!(
                p.rejected_scans() == 0,
                "the obstacle tracker refused {} of the scans (`poses`, `sim_time_s`)",
                p.rejected_scans()
            );
        }
        for p in &feedback {
            self.input.push_output(p[0], p[1]);
        }
        self.input.features(target_bearing_rad, target_distance_m, grid, side);
        Ok(())
    }
}

/// Parses and validates one raw-form line for a network reading an `h` x `w` grid and `s`
/// side inputs: `grid_m` (`h` rows of `w` values, `grid_m[beam][column]`, metres) into `grid`
/// (`h * w`, `grid[beam * w + column]`) and `side` (`s` values, unnormalised). Any finite
/// value is accepted (it is the network's input as is). Any line gives `Ok` or an error
/// naming the field; a shorter buffer panics.
pub fn parse_raw(
    line: &str,
    (h, w, s): (usize, usize, usize),
    grid: &mut [f32],
    side: &mut [f32],
) -> anyhow::Result<()> {
    let mut map = parse_object(line, &RAW_KEYS)?;
    let grid_m: Vec<Vec<f32>> = field(&mut map, "grid_m")?;
    let side_in: Vec<f32> = field(&mut map, "side")?;
    anyhow::ensure!(
        grid_m.len() == h,
        "`grid_m` has {} rows, the model's grid is {h} x {w} (beams x columns)",
        grid_m.len()
    );
    for (b, row) in grid_m.iter().enumerate() {
        anyhow::ensure!(
            row.len() == w,
            "`grid_m[{b}]` has {} values, the model's grid is {h} x {w} (beams x columns)",
            row.len()
        );
        for (c, &v) in row.iter().enumerate() {
            anyhow::ensure!(v.is_finite(), "`grid_m[{b}][{c}]` = {v} is not finite");
            grid[b * w + c] = v;
        }
    }
    anyhow::ensure!(
        side_in.len() == s,
        "`side` has {} values, the model has {s} side inputs",
        side_in.len()
    );
    for (i, &v) in side_in.iter().enumerate() {
        anyhow::ensure!(v.is_finite(), "`side[{i}]` = {v} is not finite");
        side[i] = v;
    }
    Ok(())
}

/// What the outputs of a model mean in the policy form.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Head {
    /// The CNN policy's (yaw_delta_rad, speed_mps).
    Command,
    /// The DQN's Q-values of the heading changes (`uuv_inference::policy::dqn`).
    QValues,
}

/// The network input as a raw-form line (what `--emit-inputs` adds).
#[derive(Debug, Serialize)]
struct RawInput {
    grid_m: Vec<Vec<f32>>,
    side: Vec<f32>,
}

/// One answer line; absent fields are not written.
#[derive(Debug, Serialize)]
struct Response {
    #[serde(skip_serializing_if = "Option::is_none")]
    yaw_delta_rad: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    speed_mps: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    q_values: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    outputs: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    inputs: Option<RawInput>,
    #[serde(skip_serializing_if = "Option::is_none")]
    predicted_horizons_s: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    predicted_m: Option<Vec<Vec<f32>>>,
}

/// A model answering `uuv-lab infer` lines in one form.
#[derive(Debug)]
pub struct Infer {
    model: Model,
    ws: Workspace,
    /// The policy form (`None`: the raw form).
    policy: Option<(PolicyLines, Head)>,
    emit_inputs: bool,
    grid: Vec<f32>,
    side: Vec<f32>,
    out: Vec<f32>,
}

impl Infer {
    /// The raw form for any model, or the policy form for a model that fits a policy (the
    /// CNN policy, version 1 or 2, or the DQN's Q-network); otherwise the error says why.
    /// `emit_inputs` (policy form) adds the assembled network input to every answer.
    pub fn new(model: Model, raw: bool, emit_inputs: bool) -> anyhow::Result<Self> {
        let c = model.network().config();
        let (grid_len, side_len, outputs) = (model.network().grid_len(), c.side_inputs, c.outputs);
        let policy = if raw {
            None
        } else {
            let head = match (check_cnn_model(&model), check_q_network(&model)) {
                (Ok(()), _) => Head::Command,
                (_, Ok(())) => Head::QValues,
                (Err(cnn), Err(_)) => anyhow::bail!(
                    "{cnn}; this model fits neither the CNN policy nor the DQN: run it with \
                     --raw (its network input as is)"
                ),
            };
            let lines = PolicyLines::new(model.inputs()).map_err(|e| anyhow::anyhow!(e))?;
            Some((lines, head))
        };
        Ok(Self {
            ws: model.workspace(),
            model,
            policy,
            emit_inputs,
            grid: vec![0.0; grid_len],
            side: vec![0.0; side_len],
            out: vec![0.0; outputs],
        })
    }

    /// Whether this answers the raw form.
    pub fn is_raw(&self) -> bool {
        self.policy.is_none()
    }

    /// The answer to one line (one JSON object, no newline), or an error naming the field.
    pub fn answer(&mut self, line: &str) -> anyhow::Result<String> {
        let c = self.model.network().config();
        let (h, w, s) = (c.input_height, c.input_width, c.side_inputs);
        let side = &mut self.side[..s];
        let mut resp = Response {
            yaw_delta_rad: None,
            speed_mps: None,
            q_values: None,
            outputs: None,
            inputs: None,
            predicted_horizons_s: None,
            predicted_m: None,
        };
        match &mut self.policy {
            None => {
                parse_raw(line, (h, w, s), &mut self.grid, side)?;
                self.model.forward(&mut self.ws, &self.grid, side, &mut self.out);
                resp.outputs = Some(self.out.clone());
            }
            Some((lines, head)) => {
                lines.parse(line, &mut self.grid, side)?;
                self.model.forward(&mut self.ws, &self.grid, side, &mut self.out);
                match head {
                    Head::Command => {
                        resp.yaw_delta_rad = Some(self.out[0]);
                        resp.speed_mps = Some(self.out[1]);
                    }
                    Head::QValues => {
                        resp.yaw_delta_rad = Some(action_yaw_rad(greedy_action(&self.out)) as f32);
                        resp.q_values = Some(self.out.clone());
                    }
                }
                if self.emit_inputs {
                    let rows = self.grid.chunks_exact(w).map(<[f32]>::to_vec).collect();
                    resp.inputs = Some(RawInput { grid_m: rows, side: side.to_vec() });
                    let horizons = &lines.layout().predicted_horizons_s;
                    if !horizons.is_empty() {
                        let predicted = (HISTORY_T..w)
                            .map(|col| (0..h).map(|b| self.grid[b * w + col]).collect())
                            .collect();
                        resp.predicted_horizons_s = Some(horizons.clone());
                        resp.predicted_m = Some(predicted);
                    }
                }
            }
        }
        Ok(serde_json::to_string(&resp)?)
    }
}
