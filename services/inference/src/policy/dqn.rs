//! The DRL baseline of issue 13: a deep Q-network policy (trained as a double DQN by
//! `uuv_lab::drl`, `docs/baselines.md`).
//!
//! The network is this crate's CNN ([`crate::engine`]) on the CNN's input (the last T scans,
//! the target's bearing and distance, its own last T commands: [`NetworkInput`]) with
//! [`DQN_ACTIONS`] linear outputs, one Q-value per discrete heading change
//! ([`action_yaw_rad`]: -45, -30, ..., +45 deg, one decision per second); the speed is fixed
//! at cruise. A decision is the greedy action (the first of equal maxima; a NaN Q-value never
//! wins; all NaN = straight ahead), allocation-free.

use shared_types::PolicyKind;

use super::{Command, NetworkInput, Observation, Policy, PolicyError};
use crate::engine::{NetworkConfig, OutputActivation, Workspace};
use crate::model::{CommandLimits, Model, Normalization};
use crate::policy_input::{GRID_LEN, SIDE_LEN};

/// Where the shipped DQN lives, relative to the repository root.
pub const DRL_MODEL_PATH: &str = "models/drl.safetensors";
/// Discrete actions: heading changes spread evenly over +-45 deg.
pub const DQN_ACTIONS: usize = 7;
/// Largest heading change, radians (45 deg, the CNN's limit).
pub const DQN_MAX_YAW_RAD: f64 = std::f64::consts::FRAC_PI_4;
/// The action that keeps the heading.
pub const DQN_STRAIGHT: usize = DQN_ACTIONS / 2;

/// The heading change of action `a` (`a < DQN_ACTIONS`): `-45 deg + a * 15 deg`.
pub fn action_yaw_rad(a: usize) -> f64 {
    let step = 2.0 * DQN_MAX_YAW_RAD / (DQN_ACTIONS - 1) as f64;
    -DQN_MAX_YAW_RAD + a as f64 * step
}

/// The greedy action of one sample's Q-values (the first of equal maxima; NaN never wins;
/// [`DQN_STRAIGHT`] when every value is NaN).
pub fn greedy_action(q: &[f32]) -> usize {
    let mut best = DQN_STRAIGHT;
    let mut best_q = f32::NEG_INFINITY;
    let mut any = false;
    for (a, &v) in q.iter().enumerate() {
        if !v.is_nan() && (!any || v > best_q) {
            best = a;
            best_q = v;
            any = true;
        }
    }
    best
}

/// The Q-network's architecture: the default CNN's conv and dense layers with
/// [`DQN_ACTIONS`] linear outputs and no dropout.
pub fn q_network_config() -> NetworkConfig {
    NetworkConfig {
        outputs: DQN_ACTIONS,
        dropout_keep: 1.0,
        output_activation: OutputActivation::Linear,
        ..NetworkConfig::default()
    }
}

/// The Q-network's normalisation: the CNN's standard input ranges (grid 0..120 m, bearing
/// +-pi, distance 0..1500 m, past commands inside the default command limits) and the
/// identity on the outputs (`[-1, 1]`, so the network's outputs are the Q-values).
pub fn q_normalization(config: &NetworkConfig) -> Normalization {
    let mut n = Normalization::standard(config, CommandLimits::default());
    n.output_min = vec![-1.0; config.outputs];
    n.output_max = vec![1.0; config.outputs];
    n
}

/// A seeded, untrained Q-network of architecture `config` (its outputs and activation are
/// forced to the Q-network's), for tests and the runtime before a trained model exists.
pub fn random_q_model(
    config: NetworkConfig,
    seed: u64,
) -> Result<Model, crate::engine::ConfigError> {
    let config = NetworkConfig {
        outputs: DQN_ACTIONS,
        output_activation: OutputActivation::Linear,
        ..config
    };
    let network = crate::engine::Network::new(config)?;
    let params = network.init_params(seed);
    let norm = q_normalization(network.config());
    Ok(Model::new(network, params, norm, format!("random Q-network, seed {seed}"))
        .expect("fresh parameters are finite and sized"))
}

/// Whether `model` is a Q-network for this policy: the standard input, [`DQN_ACTIONS`]
/// linear outputs with the identity output normalisation (`[-1, 1]`: raw Q-values).
pub fn check_q_network(model: &Model) -> Result<(), PolicyError> {
    let c = model.network().config();
    let identity = (0..c.outputs).all(|i| model.output_range(i) == (-1.0, 1.0));
    if model.network().grid_len() != GRID_LEN
        || c.side_inputs != SIDE_LEN
        || c.outputs != DQN_ACTIONS
        || c.output_activation != OutputActivation::Linear
        || !identity
    {
        return Err(PolicyError::ModelShape(format!(
            "grid {}x{}, side {}, {} {:?} outputs{}; a Q-network needs {GRID_LEN} grid values, \
             {SIDE_LEN} side inputs and {DQN_ACTIONS} linear outputs with output range [-1, 1]",
            c.input_height,
            c.input_width,
            c.side_inputs,
            c.outputs,
            c.output_activation,
            if identity { "" } else { " (output range not [-1, 1])" }
        )));
    }
    Ok(())
}

/// The trained Q-network as a policy: greedy heading change, cruise speed. Construct it on
/// the thread that will call `decide` (as [`super::CnnPolicy`]).
#[derive(Debug)]
pub struct DqnPolicy {
    model: Model,
    ws: Workspace,
    input: NetworkInput,
    cruise_speed_mps: f64,
    q: [f32; DQN_ACTIONS],
}

impl DqnPolicy {
    /// Wraps a Q-network (see [`check_q_network`]); the speed setpoint is always
    /// `cruise_speed_mps`.
    pub fn new(model: Model, cruise_speed_mps: f64) -> Result<Self, PolicyError> {
        check_q_network(&model)?;
        if !(cruise_speed_mps.is_finite() && cruise_speed_mps > 0.0) {
            return Err(PolicyError::Setup(format!(
                "drl: cruise speed {cruise_speed_mps} m/s must be > 0"
            )));
        }
        let ws = model.workspace();
        Ok(Self { model, ws, input: NetworkInput::new(), cruise_speed_mps, q: [0.0; DQN_ACTIONS] })
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The Q-values of the last decision, one per action.
    pub fn last_q(&self) -> &[f32; DQN_ACTIONS] {
        &self.q
    }
}

impl Policy for DqnPolicy {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Drl
    }

    fn reset(&mut self) {
        self.input.reset();
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        self.input.observe(obs);
        self.model.forward(&mut self.ws, self.input.grid(), self.input.side(), &mut self.q);
        let yaw = action_yaw_rad(greedy_action(&self.q));
        self.input.push_output(yaw as f32, self.cruise_speed_mps as f32);
        Command { yaw_delta_rad: yaw, speed_mps: self.cruise_speed_mps }
    }

    fn rejected_inputs(&self) -> u64 {
        self.input.rejected()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_span_plus_minus_45_deg_in_15_deg_steps() {
        let deg: Vec<f64> = (0..DQN_ACTIONS).map(|a| action_yaw_rad(a).to_degrees()).collect();
        for (a, d) in deg.iter().enumerate() {
            assert!((d - (-45.0 + 15.0 * a as f64)).abs() < 1e-9, "{deg:?}");
        }
        assert_eq!(action_yaw_rad(DQN_STRAIGHT), 0.0);
    }

    #[test]
    fn greedy_takes_the_first_maximum_and_ignores_nan() {
        assert_eq!(greedy_action(&[0.0, 2.0, 1.0, 2.0, -1.0, 0.0, 0.0]), 1);
        assert_eq!(greedy_action(&[f32::NAN, -5.0, -6.0, f32::NAN, -7.0, -8.0, -9.0]), 1);
        assert_eq!(greedy_action(&[f32::NAN; 7]), DQN_STRAIGHT);
        assert_eq!(greedy_action(&[-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, f32::INFINITY]), 6);
    }
}
