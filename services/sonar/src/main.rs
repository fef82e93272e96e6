//! `uuv-sonar`: the world and the forward-looking sonar as a service. Thin shell over
//! `uuv_sonar`: on clock tick k and the vehicle state at tick 0 it moves the world to t_k,
//! checks the status and scans (`SonarFrame`); on every later state of the cycle it moves the
//! world to that tick's time and checks the status again (`WorldStatus`), exactly as the
//! in-process mission loop does. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use iceoryx2::prelude::*;
use shared_types::ipc::{self, ServiceCore, Topic, Wake};
use shared_types::{
    BEAM_COUNT, CONTROL_TICKS_PER_DECISION, ClockTick, HealthState, MAX_RANGE_M, ProcessRole,
    SonarFrame, VehicleState, WorldStatus,
};
use uuv_sonar::{Scenario, Sonar, SonarConfig, World};

/// World + sonar service of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-sonar", version, about)]
struct Args {
    /// Scenario file.
    #[arg(long)]
    scenario: std::path::PathBuf,
    /// Vehicle parameters (for the hull radius).
    #[arg(long, default_value = "config/vehicles/npsauv.toml")]
    vehicle: std::path::PathBuf,
    /// Seed of the sonar noise.
    #[arg(long, default_value_t = 1)]
    sonar_seed: u64,
    /// TEST ONLY: hang-at-cycle=N, exit-at-cycle=N or kill-at-cycle=N.
    #[arg(long, hide = true)]
    fault: Option<String>,
}

fn main() -> ExitCode {
    shared_types::ipc::run_service(|| run(Args::parse()))
}

/// The vehicle file's `hull_radius_m` (the world library does not depend on the vehicle
/// model's crate; the value is the same TOML number `VehicleParams` reads).
fn hull_radius(path: &std::path::Path) -> anyhow::Result<f64> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading vehicle {}", path.display()))?;
    let v: toml::Value =
        toml::from_str(&text).with_context(|| format!("parsing vehicle {}", path.display()))?;
    v.get("hull_radius_m")
        .and_then(|x| x.as_float())
        .filter(|r| r.is_finite() && *r > 0.0)
        .with_context(|| {
            format!("vehicle {}: hull_radius_m must be a positive number", path.display())
        })
}

fn run(a: Args) -> anyhow::Result<ExitCode> {
    let mut core = ServiceCore::start(ProcessRole::Sonar, a.fault.as_deref())?;
    let hull = hull_radius(&a.vehicle)?;
    let scenario = Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    let mut world = World::new(&scenario);
    let sonar = Sonar::new(SonarConfig::default(), a.sonar_seed);

    let clock_s = core.open::<ClockTick>(Topic::Clock)?;
    let clock_in = clock_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let vs_s = core.open::<VehicleState>(Topic::VehicleState)?;
    let vs_in = vs_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let frame_s = core.open::<SonarFrame>(Topic::SonarFrame)?;
    let mut frame_out = frame_s.outbox()?;
    let world_s = core.open::<WorldStatus>(Topic::WorldStatus)?;
    let mut world_out = world_s.outbox()?;

    let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>()?;
    let clock_l = clock_in.listener().context("clock listener")?;
    let g_clock = ws.attach_deadline(clock_l, core.timing.supervisor_timeout)?;
    let _g_vs = ws.attach_notification(vs_in.listener().context("state listener")?)?;
    let g_hb = ws.attach_interval(core.timing.heartbeat)?;
    core.health.set_state(HealthState::Ready)?;
    tracing::info!("ready");

    let mut pending: Option<u64> = None;
    let mut decision_state: Option<VehicleState> = None;
    let mut ranges = [MAX_RANGE_M; BEAM_COUNT];
    let mut step_ns: u64 = 0;
    let mut states = [VehicleState::default(); ipc::SUBSCRIBER_BUFFER];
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
        let mut ticks = [0u64; ipc::SUBSCRIBER_BUFFER];
        let mut nt = 0;
        clock_in.take(|t| {
            if t.stop != 0 {
                stop = true;
            } else if nt < ticks.len() {
                ticks[nt] = t.cycle;
                nt += 1;
            }
        })?;
        if stop {
            break;
        }
        for &k in &ticks[..nt] {
            core.fault_at(k);
            pending = Some(k);
        }
        let ns = vs_in.take_into(&mut states)?;
        for v in &states[..ns] {
            if v.tick == 0 {
                decision_state = Some(*v);
                continue;
            }
            // Tick check: world at this tick's time, status at the new state.
            let t = ipc::tick_time_s(v.cycle, v.tick);
            let started = Instant::now();
            world.set_time(t);
            let status = world.status(v.x_m, v.y_m, hull);
            let msg = status.to_message(v.cycle, t);
            if v.tick >= CONTROL_TICKS_PER_DECISION || status.is_terminal() {
                world_out.publish(msg)?;
            } else {
                world_out.publish_quiet(msg)?;
            }
            if v.tick >= CONTROL_TICKS_PER_DECISION {
                step_ns += started.elapsed().as_nanos() as u64;
                core.health.cycle_done(v.cycle, step_ns.max(1))?;
            }
        }
        if let (Some(k), Some(s)) = (pending, decision_state)
            && s.cycle == k
        {
            pending = None;
            // Decision step: world to t_k, status, scan (the mission loop's steps 1-3).
            let t_k = ipc::decision_time_s(k);
            let started = Instant::now();
            world.set_time(t_k);
            let status = world.status(s.x_m, s.y_m, hull);
            let msg = status.to_message(k, t_k);
            if status.is_terminal() {
                world_out.publish(msg)?;
            } else {
                world_out.publish_quiet(msg)?;
                sonar.scan(&world, s.pose(), k, &mut ranges);
                frame_out.publish(SonarFrame {
                    cycle: k,
                    sim_time_s: t_k,
                    pose: s.pose(),
                    ranges_m: ranges,
                })?;
            }
            step_ns = started.elapsed().as_nanos() as u64;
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
