//! `uuv-inference`: the policy as a service. Thin shell over `uuv_inference`: loads the model
//! (or a classical policy) before reporting ready, then answers each sonar frame k with
//! guidance k, built from the same `Observation` as the in-process mission loop. A repeated
//! frame (a replayed cycle) gets the cached answer, so the policy's history sees each cycle
//! once. A stale frame (of a cycle before the latest tick) or a defective one (non-finite
//! pose, every beam 0) is rejected and counted without an answer; bad single ranges are
//! sanitised and counted by the policy. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use clap::Parser;
use shared_types::ipc::{IpcError, Outbox};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{ClockTick, Guidance, ProcessRole, SonarFrame, VehicleState};
use uuv_inference::model::Model;
use uuv_inference::policy::{CnnPolicy, DqnPolicy, Observation, Policy, classical_by_name};

/// Policy inference service of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-inference", version, about)]
struct Args {
    /// Scenario file (target position).
    #[arg(long)]
    scenario: std::path::PathBuf,
    /// Model file (policies cnn and drl); default: the policy's own model
    /// (`uuv_inference::default_model_path`: cnn models/default.safetensors, drl
    /// models/drl.safetensors).
    #[arg(long)]
    model: Option<std::path::PathBuf>,
    /// Policy: cnn, drl (the double-DQN baseline; speed = the vehicle's cruise speed), or a
    /// classical policy (straight, gap, vfh, apf).
    #[arg(long, default_value = "cnn")]
    policy: String,
    /// Parameter file of a classical planner (vfh, apf; e.g. config/policies/vfh.toml);
    /// default: its built-in parameters.
    #[arg(long)]
    policy_params: Option<std::path::PathBuf>,
    /// Vehicle parameters (cruise speed, hull and turning radius of the classical policies).
    #[arg(long, default_value = uuv_dynamics::DEFAULT_VEHICLE_PATH)]
    vehicle: std::path::PathBuf,
}

fn main() -> ExitCode {
    shared_types::node::service_main(ProcessRole::Inference, run)
}

fn run(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    let scenario = uuv_sonar::Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    // Loading may be slow: the supervisor counts liveness only after "ready".
    let vehicle = || {
        uuv_dynamics::VehicleParams::load(&a.vehicle)
            .with_context(|| format!("loading vehicle {}", a.vehicle.display()))
    };
    let mut policy: Box<dyn Policy> = if a.policy == "cnn" || a.policy == "drl" {
        // UUV_CNN_KERNELS (or this CPU's fastest family); a bad value stops the start here.
        let family = uuv_inference::engine::process_kernels().context("CNN kernel family")?;
        // UUV_CNN_CONV (direct, winograd or auto); likewise.
        let conv = uuv_inference::engine::process_conv().context("CNN convolution algorithm")?;
        // UUV_CNN_DENSE (f32 or f16); likewise.
        let dense = uuv_inference::engine::process_dense().context("CNN dense weights")?;
        let path = a
            .model
            .clone()
            .or_else(|| uuv_inference::default_model_path(&a.policy).map(Into::into))
            .with_context(|| format!("--policy {} has no default model: pass --model", a.policy))?;
        let model =
            Model::load(&path).with_context(|| format!("loading model {}", path.display()))?;
        // Which file (the default is a link) and whether it reads predicted scans.
        let (motion_aware, width) = (!model.inputs().is_standard(), model.inputs().grid_width());
        tracing::info!(model = %path.display(), motion_aware, grid_width = width, "model loaded");
        let in_model = || format!("model {} for --policy {}", path.display(), a.policy);
        if a.policy == "cnn" {
            let cnn = CnnPolicy::new(model).with_context(in_model)?;
            tracing::info!(%family, %conv, dense = dense.name(), kernels = %cnn.kernel_summary(), "CNN convolution kernels");
            Box::new(cnn)
        } else {
            let cruise = vehicle()?.cruise_speed_mps;
            Box::new(DqnPolicy::new(model, cruise).with_context(in_model)?)
        }
    } else {
        let vehicle = vehicle()?;
        classical_by_name(&a.policy, &vehicle, vehicle.cruise_speed_mps, a.policy_params.as_deref())
            .with_context(|| format!("--policy {}", a.policy))?
    };
    policy.reset();
    let kind = policy.kind() as u32;
    let target = (scenario.target.x_m, scenario.target.y_m);
    tracing::info!(policy = a.policy, "policy loaded");

    // States first: the decision state of a frame was published before the frame, so the
    // states never need to wake us.
    node.input::<VehicleState>(Wakeup::Never)?;
    node.input::<SonarFrame>(Wakeup::Sample)?;
    let step = InferenceStep {
        policy,
        kind,
        target,
        guid_out: node.output()?,
        decision_state: None,
        pending: None,
        cached: None,
        current: None,
        rejected_frames: 0,
    };
    Ok(node.run(step)?)
}

/// The policy and the frame waiting for its decision state.
struct InferenceStep {
    policy: Box<dyn Policy>,
    kind: u32,
    target: (f64, f64),
    guid_out: Outbox<Guidance>,
    decision_state: Option<VehicleState>,
    pending: Option<SonarFrame>,
    /// The last answer, sent again for a repeated frame.
    cached: Option<Guidance>,
    /// The latest cycle whose tick came: a frame of an earlier cycle is stale.
    current: Option<u64>,
    /// Whole frames refused (stale, or defective: [`SonarFrame::defect`]).
    rejected_frames: u64,
}

impl InferenceStep {
    fn report_rejections(&self, cx: &mut Context<'_>) {
        cx.report_mut().rejected_inputs = self.policy.rejected_inputs() + self.rejected_frames;
    }
}

impl Step for InferenceStep {
    fn on_tick(&mut self, _cx: &mut Context<'_>, tick: &ClockTick) -> Result<(), IpcError> {
        self.current = self.current.max(Some(tick.cycle));
        Ok(())
    }

    fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
        match input {
            Input::VehicleState(v) if v.tick == 0 => self.decision_state = Some(*v),
            Input::SonarFrame(f) => {
                // A frame of a cycle already over, or one no real scan can be, never reaches
                // the policy: counted, no answer (control's budget then gives its fail-safe).
                let stale = self.current.is_some_and(|c| f.cycle < c);
                if stale || f.defect().is_some() {
                    self.rejected_frames += 1;
                    tracing::warn!(
                        cycle = f.cycle,
                        current = self.current,
                        defect = ?f.defect(),
                        stale,
                        "sonar frame rejected"
                    );
                    self.report_rejections(cx);
                } else {
                    self.pending = Some(*f);
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Answers the latest frame once its decision state is there.
    fn on_wake(&mut self, cx: &mut Context<'_>) -> Result<(), IpcError> {
        let Some(f) = self.pending else { return Ok(()) };
        if let Some(g) = self.cached.filter(|g| g.cycle == f.cycle) {
            self.pending = None;
            return self.guid_out.publish(g);
        }
        let Some(s) = self.decision_state.filter(|s| s.cycle == f.cycle) else { return Ok(()) };
        self.pending = None;
        let obs = Observation {
            cycle: f.cycle,
            time_s: f.sim_time_s,
            pose: f.pose,
            speed_mps: s.u_mps,
            ranges_m: &f.ranges_m,
            target_x_m: self.target.0,
            target_y_m: self.target.1,
        };
        let started = Instant::now();
        let cmd = self.policy.decide(&obs);
        let ns = (started.elapsed().as_nanos() as u64).max(1);
        let g = Guidance {
            cycle: f.cycle,
            sim_time_s: f.sim_time_s,
            yaw_delta_rad: cmd.yaw_delta_rad,
            speed_mps: cmd.speed_mps,
            compute_ns: ns,
            policy: self.kind,
            fail_safe: 0,
            _pad: [0; 3],
        };
        self.guid_out.publish(g)?;
        self.cached = Some(g);
        self.report_rejections(cx);
        cx.cycle_done(f.cycle, ns)
    }
}
