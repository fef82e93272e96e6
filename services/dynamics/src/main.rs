//! `uuv-dynamics`: the vehicle model as a service. Thin shell over `uuv_dynamics`: on clock
//! tick k it publishes the state at the decision (tick 0); on each actuation (k, j) it
//! integrates 0.1 s (`uuv_dynamics::integrate`, the call of the in-process mission loop) and
//! publishes the state of tick j + 1. It keeps the state at the start of the cycle, so a
//! replayed tick (after another service restarted) reruns the cycle from there; started with
//! `--resume` it continues from a state the supervisor recorded. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use clap::Parser;
use shared_types::ipc::{self, IpcError, Outbox};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{
    Actuation, CONTROL_RATE_HZ, CONTROL_TICKS_PER_DECISION, ClockTick, ProcessRole, VehicleState,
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
}

fn main() -> ExitCode {
    shared_types::node::service_main(ProcessRole::Dynamics, run)
}

fn run(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    let params = VehicleParams::load(&a.vehicle)
        .with_context(|| format!("loading vehicle {}", a.vehicle.display()))?;
    let scenario = uuv_sonar::Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    let (cycle, state) = match &a.resume {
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
    node.input::<Actuation>(Wakeup::Sample)?;
    let step = DynamicsStep {
        params,
        state_out: node.output()?,
        cycle,
        cycle_start: state,
        state,
        tick: 0,
        cycle_ns: 0,
    };
    Ok(node.run(step)?)
}

/// The vehicle: its state now and at the start of the cycle, and the tick it is at.
struct DynamicsStep {
    params: VehicleParams,
    state_out: Outbox<VehicleState>,
    cycle: u64,
    cycle_start: State,
    state: State,
    tick: u32,
    cycle_ns: u64,
}

impl DynamicsStep {
    fn publish(&mut self) -> Result<(), IpcError> {
        let s = &self.state;
        self.state_out.publish(VehicleState {
            cycle: self.cycle,
            tick: self.tick,
            _pad: 0,
            sim_time_s: ipc::tick_time_s(self.cycle, self.tick),
            x_m: s.x,
            y_m: s.y,
            psi_rad: s.psi,
            u_mps: s.u,
            v_mps: s.v,
            r_radps: s.r,
        })
    }
}

impl Step for DynamicsStep {
    /// Tick k: the state at the decision, from the cycle's first state on a replay.
    fn on_tick(&mut self, _cx: &mut Context<'_>, t: &ClockTick) -> Result<(), IpcError> {
        let k = t.cycle;
        if k == self.cycle {
            // First tick of this cycle, or a replay: start from the cycle's first state.
            self.state = self.cycle_start;
        } else if k > self.cycle {
            if self.tick != CONTROL_TICKS_PER_DECISION {
                let (cycle, tick) = (self.cycle, self.tick);
                tracing::warn!(cycle, tick, next = k, "cycle incomplete when the next one started");
            }
            self.cycle_start = self.state;
            self.cycle = k;
        } else {
            return Ok(());
        }
        self.tick = 0;
        self.cycle_ns = 0;
        self.publish()
    }

    /// Actuation (k, j): integrate 0.1 s and publish the state of tick j + 1.
    fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
        let Input::Actuation(x) = input else { return Ok(()) };
        let thrust = Thrust { tau_u: x.tau_u_n, tau_r: x.tau_r_nm };
        if x.cycle != self.cycle
            || x.tick != self.tick
            || self.tick >= CONTROL_TICKS_PER_DECISION
            || !(thrust.tau_u.is_finite() && thrust.tau_r.is_finite())
        {
            cx.report_mut().rejected_inputs += 1;
            return Ok(());
        }
        let started = Instant::now();
        self.state =
            uuv_dynamics::integrate(&self.params, &self.state, thrust, 1.0 / CONTROL_RATE_HZ);
        self.cycle_ns += started.elapsed().as_nanos() as u64;
        if self.tick == 0 {
            ipc::latency_point("actuation", self.cycle, ipc::latency_clock());
        }
        self.tick += 1;
        self.publish()?;
        if self.tick == CONTROL_TICKS_PER_DECISION {
            cx.cycle_done(self.cycle, self.cycle_ns.max(1))?;
        }
        Ok(())
    }
}
