//! `uuv-control`: the heading/speed controller as a service. Thin shell over `uuv_control`:
//! on clock tick k it waits for guidance k within the cycle budget (the tick says how long);
//! the setpoint is the heading at the decision plus the commanded yaw change, as in the
//! in-process mission loop. Past the budget it applies `fail_safe_setpoint` (hold heading,
//! slow down), counts and logs the miss and publishes a guidance message marked fail-safe.
//! Then, per vehicle state (k, j), it publishes actuation (k, j) for j in 0..10.
//!
//! It snapshots the controller at the start of each cycle, so a replayed tick reruns the
//! cycle exactly. On a lost supervisor it commands zero thrust and exits. Started by
//! `uuv-supervisor`.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use iceoryx2::prelude::*;
use shared_types::ipc::{self, ServiceCore, Topic, Wake};
use shared_types::{
    Actuation, CONTROL_TICKS_PER_DECISION, ClockTick, Guidance, HealthState, PolicyKind,
    ProcessRole, VehicleState,
};
use uuv_control::{ControllerConfig, HeadingSpeedController, Setpoint};
use uuv_dynamics::{State, VehicleParams};

/// Heading and speed control service of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-control", version, about)]
struct Args {
    /// Scenario file (unused by the controller; accepted like every service).
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    /// Vehicle parameters.
    #[arg(long, default_value = uuv_dynamics::DEFAULT_VEHICLE_PATH)]
    vehicle: std::path::PathBuf,
    /// Controller configuration.
    #[arg(long, default_value = uuv_control::DEFAULT_CONTROL_PATH)]
    control: std::path::PathBuf,
    /// TEST ONLY: hang-at-cycle=N, exit-at-cycle=N or kill-at-cycle=N.
    #[arg(long, hide = true)]
    fault: Option<String>,
}

fn main() -> ExitCode {
    shared_types::ipc::run_service(|| run(Args::parse()))
}

fn state_of(v: &VehicleState) -> State {
    State { x: v.x_m, y: v.y_m, psi: v.psi_rad, u: v.u_mps, v: v.v_mps, r: v.r_radps }
}

/// Controller state that a replayed cycle restores.
#[derive(Debug, Clone)]
struct Snapshot {
    controller: HeadingSpeedController,
    last_setpoint: Option<Setpoint>,
    misses: u32,
}

fn run(a: Args) -> anyhow::Result<ExitCode> {
    let mut core = ServiceCore::start(ProcessRole::Control, a.fault.as_deref())?;
    let vehicle = VehicleParams::load(&a.vehicle)
        .with_context(|| format!("loading vehicle {}", a.vehicle.display()))?;
    let cfg = ControllerConfig::load(&a.control)
        .with_context(|| format!("loading controller config {}", a.control.display()))?;
    let mut controller = HeadingSpeedController::new(&cfg, &vehicle);
    controller.reset();
    let mut last_setpoint: Option<Setpoint> = None;
    let mut misses: u32 = 0;
    let mut snapshot = Snapshot { controller: controller.clone(), last_setpoint, misses };

    let clock_s = core.open::<ClockTick>(Topic::Clock)?;
    let clock_in = clock_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let vs_s = core.open::<VehicleState>(Topic::VehicleState)?;
    let vs_in = vs_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let guid_s = core.open::<Guidance>(Topic::Guidance)?;
    let guid_in = guid_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let mut guid_out = guid_s.outbox()?;
    let act_s = core.open::<Actuation>(Topic::Actuation)?;
    let mut act_out = act_s.outbox()?;

    let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>()?;
    let g_clock = ws.attach_deadline(
        clock_in.listener().context("clock listener")?,
        core.timing.supervisor_timeout,
    )?;
    let _g_vs = ws.attach_notification(vs_in.listener().context("state listener")?)?;
    // The guidance service's iceoryx2 deadline: a silent guidance stream wakes us and we look
    // for dead nodes, as in iceoryx2's health_monitoring example.
    let guid_l = guid_in.listener().context("guidance listener")?;
    let g_guid = match guid_l.deadline() {
        Some(d) => ws.attach_deadline(guid_l, d)?,
        None => ws.attach_notification(guid_l)?,
    };
    let g_hb = ws.attach_interval(core.timing.heartbeat)?;
    core.health.set_state(HealthState::Ready)?;
    tracing::info!("ready");

    let mut cycle: Option<u64> = None;
    let mut tick: u32 = 0;
    let mut setpoint: Option<Setpoint> = None;
    let mut command: Option<(f64, f64)> = None;
    let mut decision: Option<State> = None;
    let mut current: Option<VehicleState> = None;
    let mut deadline_at = Instant::now();
    let mut cycle_ns: u64 = 0;
    let mut total_misses: u64 = 0;
    let mut states = [VehicleState::default(); ipc::SUBSCRIBER_BUFFER];
    let mut guidance = [Guidance::default(); ipc::SUBSCRIBER_BUFFER];
    loop {
        let waiting = cycle.is_some() && setpoint.is_none();
        let timeout = if waiting {
            deadline_at.saturating_duration_since(Instant::now())
        } else {
            Duration::MAX
        };
        let (mut beat, mut silent, mut guid_silent) = (false, false, false);
        let r = ws.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&g_hb) {
                    beat = true;
                }
                if id.has_missed_deadline(&g_clock) {
                    silent = true;
                }
                if id.has_missed_deadline(&g_guid) {
                    guid_silent = true;
                }
                CallbackProgression::Continue
            },
            timeout,
        );
        match ipc::wake_of(r) {
            Ok(Wake::Continue) => {}
            Ok(Wake::Signal) => break,
            Err(e) => anyhow::bail!("waitset: {e}"),
        }
        // Data first, clock second: a state or guidance of cycle k is published only after
        // tick k, so whatever data we hold, its tick is already in the clock queue (draining
        // the clock first could miss a tick whose data then arrives in the same wake).
        let ns = vs_in.take_into(&mut states)?;
        let ng = guid_in.take_into(&mut guidance)?;
        let mut stop = false;
        let mut ticks = [ClockTick::default(); ipc::SUBSCRIBER_BUFFER];
        let mut nt = 0;
        clock_in.take(|t| {
            if t.stop != 0 {
                stop = true;
            } else if nt < ticks.len() {
                ticks[nt] = *t;
                nt += 1;
            }
        })?;
        if stop {
            break;
        }
        for t in &ticks[..nt] {
            core.fault_at(t.cycle);
            if cycle == Some(t.cycle) {
                // Replay of the current cycle: back to the controller of its start.
                controller = snapshot.controller.clone();
                last_setpoint = snapshot.last_setpoint;
                misses = snapshot.misses;
            } else if cycle.is_none_or(|c| t.cycle > c) {
                snapshot = Snapshot { controller: controller.clone(), last_setpoint, misses };
                cycle = Some(t.cycle);
            } else {
                continue;
            }
            tick = 0;
            setpoint = None;
            command = None;
            decision = None;
            current = None;
            cycle_ns = 0;
            deadline_at = Instant::now() + Duration::from_nanos(t.budget_ns);
        }
        for v in &states[..ns] {
            if Some(v.cycle) == cycle {
                if v.tick == 0 {
                    decision = Some(state_of(v));
                }
                if v.tick == tick {
                    current = Some(*v);
                }
            }
        }
        for g in &guidance[..ng] {
            if Some(g.cycle) == cycle && !g.is_fail_safe() && command.is_none() {
                command = Some((g.yaw_delta_rad, g.speed_mps));
            }
        }
        if guid_silent {
            tracing::debug!("guidance silent past the service deadline");
            let _ = core.run.cleanup_dead_nodes();
        }
        if let (Some(k), None, Some(s)) = (cycle, setpoint, decision) {
            if let Some((yaw, speed)) = command {
                // As the mission loop: a non-finite command is a miss, too.
                let started = Instant::now();
                let sp = if yaw.is_finite() && speed.is_finite() {
                    misses = 0;
                    Setpoint { heading_rad: s.psi + yaw, speed_mps: speed }
                } else {
                    misses += 1;
                    controller.fail_safe_setpoint(&s, last_setpoint.as_ref(), misses)
                };
                cycle_ns += started.elapsed().as_nanos() as u64;
                last_setpoint = Some(sp);
                setpoint = Some(sp);
            } else if Instant::now() >= deadline_at {
                misses += 1;
                total_misses += 1;
                core.health.report_mut().deadline_misses = total_misses;
                let sp = controller.fail_safe_setpoint(&s, last_setpoint.as_ref(), misses);
                tracing::warn!(
                    cycle = k,
                    misses,
                    total_misses,
                    "guidance missed the cycle budget: fail-safe (hold heading, slow down)"
                );
                last_setpoint = Some(sp);
                setpoint = Some(sp);
                guid_out.publish(Guidance {
                    cycle: k,
                    sim_time_s: ipc::decision_time_s(k),
                    yaw_delta_rad: sp.heading_rad - s.psi,
                    speed_mps: sp.speed_mps,
                    compute_ns: 0,
                    policy: PolicyKind::FailSafe as u32,
                    fail_safe: 1,
                    _pad: [0; 3],
                })?;
            }
        }
        if let (Some(k), Some(sp)) = (cycle, setpoint)
            && let Some(v) = current.take()
            && v.tick == tick
            && tick < CONTROL_TICKS_PER_DECISION
        {
            let started = Instant::now();
            let thrust = controller.update(&state_of(&v), &sp);
            cycle_ns += started.elapsed().as_nanos() as u64;
            act_out.publish(Actuation {
                cycle: k,
                tick,
                fail_safe: u8::from(misses > 0),
                _pad: [0; 3],
                sim_time_s: v.sim_time_s,
                tau_u_n: thrust.tau_u,
                tau_r_nm: thrust.tau_r,
            })?;
            tick += 1;
            if tick == CONTROL_TICKS_PER_DECISION {
                core.health.cycle_done(k, cycle_ns.max(1))?;
            }
        }
        let lost = (beat && core.heartbeat()?) || (silent && core.clock_silent());
        if lost {
            // Safe state: zero thrust, then exit.
            let _ = act_out.publish(Actuation {
                cycle: cycle.unwrap_or(0),
                tick,
                fail_safe: 1,
                _pad: [0; 3],
                sim_time_s: 0.0,
                tau_u_n: 0.0,
                tau_r_nm: 0.0,
            });
            core.enter_safe_state();
            return Ok(ExitCode::from(ipc::EXIT_SUPERVISOR_LOST));
        }
    }
    let _ = core.health.set_state(HealthState::Stopping);
    tracing::info!(total_misses, "stopped");
    Ok(ExitCode::SUCCESS)
}
