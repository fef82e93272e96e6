//! `uuv-inference`: the policy as a service. Thin shell over `uuv_inference`: loads the model
//! (or a classical policy) before reporting ready, then answers each sonar frame k with
//! guidance k, built from the same `Observation` as the in-process mission loop. A repeated
//! frame (a replayed cycle) gets the cached answer, so the policy's history sees each cycle
//! once. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use iceoryx2::prelude::*;
use shared_types::ipc::{self, ServiceCore, Topic, Wake};
use shared_types::{ClockTick, Guidance, HealthState, ProcessRole, SonarFrame, VehicleState};
use uuv_inference::model::Model;
use uuv_inference::policy::{CnnPolicy, Observation, Policy, classical_by_name};

/// Policy inference service of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-inference", version, about)]
struct Args {
    /// Scenario file (target position).
    #[arg(long)]
    scenario: std::path::PathBuf,
    /// Model file (policy cnn).
    #[arg(long, default_value = uuv_inference::model::DEFAULT_MODEL_PATH)]
    model: std::path::PathBuf,
    /// Policy: cnn, or a classical policy (straight, gap).
    #[arg(long, default_value = "cnn")]
    policy: String,
    /// Vehicle parameters (cruise speed of the classical policies).
    #[arg(long, default_value = uuv_dynamics::DEFAULT_VEHICLE_PATH)]
    vehicle: std::path::PathBuf,
    /// TEST ONLY: hang-at-cycle=N, exit-at-cycle=N or kill-at-cycle=N.
    #[arg(long, hide = true)]
    fault: Option<String>,
}

fn main() -> ExitCode {
    shared_types::ipc::run_service(|| run(Args::parse()))
}

fn run(a: Args) -> anyhow::Result<ExitCode> {
    let mut core = ServiceCore::start(ProcessRole::Inference, a.fault.as_deref())?;
    let scenario = uuv_sonar::Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    // Loading may be slow: the supervisor counts liveness only after "ready".
    let mut policy: Box<dyn Policy> = if a.policy == "cnn" {
        // UUV_CNN_KERNELS (or this CPU's fastest family); a bad value stops the start here.
        let family = uuv_inference::engine::process_kernels().context("CNN kernel family")?;
        let model = Model::load(&a.model)
            .with_context(|| format!("loading model {}", a.model.display()))?;
        let cnn = CnnPolicy::new(model).with_context(|| format!("model {}", a.model.display()))?;
        tracing::info!(%family, kernels = %cnn.kernel_summary(), "CNN convolution kernels");
        Box::new(cnn)
    } else {
        let vehicle = uuv_dynamics::VehicleParams::load(&a.vehicle)
            .with_context(|| format!("loading vehicle {}", a.vehicle.display()))?;
        classical_by_name(&a.policy, vehicle.cruise_speed_mps as f32).context("--policy")?
    };
    policy.reset();
    let kind = policy.kind() as u32;
    let target = (scenario.target.x_m, scenario.target.y_m);

    let clock_s = core.open::<ClockTick>(Topic::Clock)?;
    let clock_in = clock_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let vs_s = core.open::<VehicleState>(Topic::VehicleState)?;
    let vs_in = vs_s.inbox(ipc::SUBSCRIBER_BUFFER, false)?;
    let frame_s = core.open::<SonarFrame>(Topic::SonarFrame)?;
    let frame_in = frame_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let guid_s = core.open::<Guidance>(Topic::Guidance)?;
    let mut guid_out = guid_s.outbox()?;

    let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>()?;
    let g_clock = ws.attach_deadline(
        clock_in.listener().context("clock listener")?,
        core.timing.supervisor_timeout,
    )?;
    let _g_frame = ws.attach_notification(frame_in.listener().context("frame listener")?)?;
    let g_hb = ws.attach_interval(core.timing.heartbeat)?;
    core.health.set_state(HealthState::Ready)?;
    tracing::info!(policy = a.policy, "ready");

    let mut decision_state: Option<VehicleState> = None;
    let mut pending: Option<SonarFrame> = None;
    let mut cached: Option<Guidance> = None;
    loop {
        let (mut beat, mut silent) = (false, false);
        let r = ws.wait_and_process_once(|id| {
            if id.has_event_from(&g_hb) {
                beat = true;
            }
            if id.has_missed_deadline(&g_clock) {
                silent = true;
            }
            CallbackProgression::Continue
        });
        match ipc::wake_of(r) {
            Ok(Wake::Continue) => {}
            Ok(Wake::Signal) => break,
            Err(e) => anyhow::bail!("waitset: {e}"),
        }
        let mut stop = false;
        let mut last_tick: Option<u64> = None;
        clock_in.take(|t| {
            if t.stop != 0 {
                stop = true;
            } else {
                last_tick = Some(t.cycle);
            }
        })?;
        if stop {
            break;
        }
        if let Some(k) = last_tick {
            core.fault_at(k);
        }
        // States first: the decision state of a frame was published before the frame.
        vs_in.take(|v| {
            if v.tick == 0 {
                decision_state = Some(*v);
            }
        })?;
        frame_in.take(|f| pending = Some(*f))?;
        if let Some(f) = pending {
            if let Some(g) = cached.filter(|g| g.cycle == f.cycle) {
                pending = None;
                guid_out.publish(g)?;
            } else if let Some(s) = decision_state.filter(|s| s.cycle == f.cycle) {
                pending = None;
                let obs = Observation {
                    cycle: f.cycle,
                    time_s: f.sim_time_s,
                    pose: f.pose,
                    speed_mps: s.u_mps,
                    ranges_m: &f.ranges_m,
                    target_x_m: target.0,
                    target_y_m: target.1,
                };
                let started = Instant::now();
                let cmd = policy.decide(&obs);
                let ns = (started.elapsed().as_nanos() as u64).max(1);
                let g = Guidance {
                    cycle: f.cycle,
                    sim_time_s: f.sim_time_s,
                    yaw_delta_rad: cmd.yaw_delta_rad,
                    speed_mps: cmd.speed_mps,
                    compute_ns: ns,
                    policy: kind,
                    fail_safe: 0,
                    _pad: [0; 3],
                };
                guid_out.publish(g)?;
                cached = Some(g);
                core.health.report_mut().rejected_inputs = policy.rejected_inputs();
                core.health.cycle_done(f.cycle, ns)?;
            }
        }
        if beat && core.heartbeat()? {
            core.enter_safe_state();
            return Ok(ExitCode::from(ipc::EXIT_SUPERVISOR_LOST));
        }
        if silent && core.clock_silent() {
            core.enter_safe_state();
            return Ok(ExitCode::from(ipc::EXIT_SUPERVISOR_LOST));
        }
    }
    let _ = core.health.set_state(HealthState::Stopping);
    tracing::info!("stopped");
    Ok(ExitCode::SUCCESS)
}
