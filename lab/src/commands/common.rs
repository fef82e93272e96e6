//! Arguments several subcommands share: the vehicle, controller and expert configuration.

use std::path::{Path, PathBuf};

use anyhow::Context;
use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_lab::expert::ExpertConfig;

/// `--vehicle`, `--control` and `--expert-config` (flattened into a subcommand's arguments).
#[derive(Debug, clap::Args)]
pub struct SetupArgs {
    /// Vehicle TOML file.
    #[arg(long, default_value = uuv_dynamics::DEFAULT_VEHICLE_PATH)]
    pub vehicle: PathBuf,
    /// Controller TOML file.
    #[arg(long, default_value = uuv_control::DEFAULT_CONTROL_PATH)]
    pub control: PathBuf,
    /// Expert configuration TOML (keys of `ExpertConfig`, docs/expert.md); default: built in.
    #[arg(long)]
    pub expert_config: Option<PathBuf>,
}

/// The configurations [`SetupArgs`] name, loaded and validated.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The vehicle model.
    pub vehicle: VehicleParams,
    /// The heading/speed controller.
    pub control: ControllerConfig,
    /// The expert's tuning.
    pub expert: ExpertConfig,
}

impl SetupArgs {
    /// Loads the three files; an error names the file (and the key, for TOML errors).
    pub fn load(&self) -> anyhow::Result<Setup> {
        let vehicle = VehicleParams::load(&self.vehicle)
            .with_context(|| format!("loading vehicle {}", self.vehicle.display()))?;
        let control = ControllerConfig::load(&self.control)
            .with_context(|| format!("loading controller config {}", self.control.display()))?;
        let expert = ExpertConfig::load_or_default(self.expert_config.as_deref())?;
        Ok(Setup { vehicle, control, expert })
    }
}

/// The model file of `policy`: `given` (`--model`), else the policy's own default
/// ([`uuv_inference::default_model_path`]: `drl` -> models/drl.safetensors, `cnn` ->
/// models/default.safetensors); `None` for a policy without a model.
pub fn model_path(policy: &str, given: Option<&Path>) -> Option<PathBuf> {
    uuv_inference::default_model_path(policy)
        .map(|d| given.map_or_else(|| PathBuf::from(d), Path::to_path_buf))
}
