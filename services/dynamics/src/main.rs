//! `uuv-dynamics`: the vehicle model as a service. Thin shell over `uuv_dynamics`: on clock
//! tick k it publishes the state at the decision (tick 0); on each actuation (k, j) it
//! integrates 0.1 s (`uuv_dynamics::integrate`, the call of the in-process mission loop) and
//! publishes the state of tick j + 1. It keeps the state at the start of the cycle, so a
//! replayed tick (after another service restarted) reruns the cycle from there; started with
//! `--resume` it continues from a state the supervisor recorded. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use iceoryx2::prelude::*;
use shared_types::ipc::{self, ServiceCore, Topic, Wake};
use shared_types::{
    Actuation, CONTROL_RATE_HZ, CONTROL_TICKS_PER_DECISION, ClockTick, HealthState, ProcessRole,
    VehicleState,
};
use uuv_dynamics::{State, Thrust, VehicleParams};

/// Vehicle dynamics service of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-dynamics", version, about)]
struct Args {
    /// Scenario file (start pose and speed).
    #[arg(long)]
    scenario: std::path::PathBuf,
    /// Vehicle parameters.
    #[arg(long, default_value = uuv_dynamics::DEFAULT_VEHICLE_PATH)]
    vehicle: std::path::PathBuf,
    /// Continue from this state (written by the supervisor after a restart).
    #[arg(long)]
    resume: Option<String>,
    /// TEST ONLY: hang-at-cycle=N, exit-at-cycle=N or kill-at-cycle=N.
    #[arg(long, hide = true)]
    fault: Option<String>,
}

fn main() -> ExitCode {
    shared_types::ipc::run_service(|| run(Args::parse()))
}

fn message(cycle: u64, tick: u32, s: &State) -> VehicleState {
    VehicleState {
        cycle,
        tick,
        _pad: 0,
        sim_time_s: ipc::tick_time_s(cycle, tick),
        x_m: s.x,
        y_m: s.y,
        psi_rad: s.psi,
        u_mps: s.u,
        v_mps: s.v,
        r_radps: s.r,
    }
}

fn run(a: Args) -> anyhow::Result<ExitCode> {
    let mut core = ServiceCore::start(ProcessRole::Dynamics, a.fault.as_deref())?;
    let params = VehicleParams::load(&a.vehicle)
        .with_context(|| format!("loading vehicle {}", a.vehicle.display()))?;
    let scenario = uuv_sonar::Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    let (mut cycle, mut state) = match &a.resume {
        Some(text) => {
            let r = ipc::decode_resume(text).map_err(anyhow::Error::msg)?;
            tracing::info!(cycle = r.cycle, "resuming from the supervisor's last state");
            (
                r.cycle,
                State { x: r.x_m, y: r.y_m, psi: r.psi_rad, u: r.u_mps, v: r.v_mps, r: r.r_radps },
            )
        }
        None => {
            let st = &scenario.start;
            (0, State::at_start(st.x_m, st.y_m, st.heading_deg, st.speed_mps))
        }
    };
    let mut cycle_start = state;
    let mut tick: u32 = 0;
    let dt = 1.0 / CONTROL_RATE_HZ;

    let clock_s = core.open::<ClockTick>(Topic::Clock)?;
    let clock_in = clock_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let act_s = core.open::<Actuation>(Topic::Actuation)?;
    let act_in = act_s.inbox(ipc::SUBSCRIBER_BUFFER, true)?;
    let vs_s = core.open::<VehicleState>(Topic::VehicleState)?;
    let mut vs_out = vs_s.outbox()?;

    let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>()?;
    let g_clock = ws.attach_deadline(
        clock_in.listener().context("clock listener")?,
        core.timing.supervisor_timeout,
    )?;
    let _g_act = ws.attach_notification(act_in.listener().context("actuation listener")?)?;
    let g_hb = ws.attach_interval(core.timing.heartbeat)?;
    core.health.set_state(HealthState::Ready)?;
    tracing::info!("ready");

    let mut cycle_ns: u64 = 0;
    let mut acts = [Actuation::default(); ipc::SUBSCRIBER_BUFFER];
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
            if k == cycle {
                // First tick of this cycle, or a replay: start from the cycle's first state.
                state = cycle_start;
            } else if k > cycle {
                if tick != CONTROL_TICKS_PER_DECISION {
                    tracing::warn!(
                        cycle,
                        tick,
                        next = k,
                        "cycle incomplete when the next one started"
                    );
                }
                cycle_start = state;
                cycle = k;
            } else {
                continue;
            }
            tick = 0;
            cycle_ns = 0;
            vs_out.publish(message(cycle, 0, &state))?;
        }
        let na = act_in.take_into(&mut acts)?;
        for x in &acts[..na] {
            let thrust = Thrust { tau_u: x.tau_u_n, tau_r: x.tau_r_nm };
            if x.cycle != cycle
                || x.tick != tick
                || tick >= CONTROL_TICKS_PER_DECISION
                || !(thrust.tau_u.is_finite() && thrust.tau_r.is_finite())
            {
                core.health.report_mut().rejected_inputs += 1;
                continue;
            }
            let started = Instant::now();
            state = uuv_dynamics::integrate(&params, &state, thrust, dt);
            cycle_ns += started.elapsed().as_nanos() as u64;
            tick += 1;
            vs_out.publish(message(cycle, tick, &state))?;
            if tick == CONTROL_TICKS_PER_DECISION {
                core.health.cycle_done(cycle, cycle_ns.max(1))?;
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
