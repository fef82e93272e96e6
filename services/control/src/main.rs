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

use anyhow::Context as _;
use clap::Parser;
use shared_types::ipc::{self, IpcError, Outbox};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{
    Actuation, CONTROL_TICKS_PER_DECISION, ClockTick, Guidance, PolicyKind, ProcessRole,
    VehicleState,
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
}

fn main() -> ExitCode {
    shared_types::node::service_main(ProcessRole::Control, run)
}

fn run(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    let vehicle = VehicleParams::load(&a.vehicle)
        .with_context(|| format!("loading vehicle {}", a.vehicle.display()))?;
    let cfg = ControllerConfig::load(&a.control)
        .with_context(|| format!("loading controller config {}", a.control.display()))?;
    let mut controller = HeadingSpeedController::new(&cfg, &vehicle);
    controller.reset();
    let held = Held { controller, last_setpoint: None, misses: 0 };

    node.input::<VehicleState>(Wakeup::Sample)?;
    // The guidance service's iceoryx2 deadline: a silent guidance stream wakes the loop, which
    // looks for dead nodes, as in iceoryx2's health_monitoring example.
    node.input::<Guidance>(Wakeup::SampleOrDeadline)?;
    let step = ControlStep {
        snapshot: held.clone(),
        held,
        guid_out: node.output()?,
        act_out: node.output()?,
        cycle: None,
        now: CycleProgress::default(),
        deadline_at: Instant::now(),
        total_misses: 0,
    };
    Ok(node.run(step)?)
}

fn state_of(v: &VehicleState) -> State {
    State { x: v.x_m, y: v.y_m, psi: v.psi_rad, u: v.u_mps, v: v.v_mps, r: v.r_radps }
}

/// Controller state carried from cycle to cycle, which a replayed cycle restores.
#[derive(Debug, Clone)]
struct Held {
    controller: HeadingSpeedController,
    last_setpoint: Option<Setpoint>,
    /// Consecutive misses (fail-safe latches on repeated misses).
    misses: u32,
}

/// What the current cycle has seen so far.
#[derive(Debug, Default)]
struct CycleProgress {
    tick: u32,
    setpoint: Option<Setpoint>,
    /// The policy's (yaw change, speed) of this cycle.
    command: Option<(f64, f64)>,
    /// The state at the decision (tick 0).
    decision: Option<State>,
    /// The state of the tick to actuate next.
    current: Option<VehicleState>,
    cycle_ns: u64,
}

struct ControlStep {
    held: Held,
    snapshot: Held,
    guid_out: Outbox<Guidance>,
    act_out: Outbox<Actuation>,
    cycle: Option<u64>,
    now: CycleProgress,
    deadline_at: Instant,
    total_misses: u64,
}

impl ControlStep {
    /// The setpoint of cycle `k`: from the command, or the fail-safe once the budget is over.
    fn decide(&mut self, cx: &mut Context<'_>, k: u64, s: &State) -> Result<(), IpcError> {
        let h = &mut self.held;
        if let Some((yaw, speed)) = self.now.command {
            // As the mission loop: a non-finite command is a miss, too.
            let started = Instant::now();
            let sp = if yaw.is_finite() && speed.is_finite() {
                h.misses = 0;
                Setpoint { heading_rad: s.psi + yaw, speed_mps: speed }
            } else {
                h.misses += 1;
                h.controller.fail_safe_setpoint(s, h.last_setpoint.as_ref(), h.misses)
            };
            self.now.cycle_ns += started.elapsed().as_nanos() as u64;
            h.last_setpoint = Some(sp);
            self.now.setpoint = Some(sp);
        } else if Instant::now() >= self.deadline_at {
            h.misses += 1;
            self.total_misses += 1;
            cx.report_mut().deadline_misses = self.total_misses;
            let sp = h.controller.fail_safe_setpoint(s, h.last_setpoint.as_ref(), h.misses);
            tracing::warn!(
                cycle = k,
                misses = h.misses,
                total_misses = self.total_misses,
                "guidance missed the cycle budget: fail-safe (hold heading, slow down)"
            );
            h.last_setpoint = Some(sp);
            self.now.setpoint = Some(sp);
            self.guid_out.publish(Guidance {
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
        Ok(())
    }

    /// Actuation (k, j) for the state of tick j, once the setpoint is known.
    fn actuate(&mut self, cx: &mut Context<'_>, k: u64, sp: &Setpoint) -> Result<(), IpcError> {
        let tick = self.now.tick;
        let Some(v) = self.now.current.take() else { return Ok(()) };
        if v.tick != tick || tick >= CONTROL_TICKS_PER_DECISION {
            return Ok(());
        }
        let started = Instant::now();
        let thrust = self.held.controller.update(&state_of(&v), sp);
        self.now.cycle_ns += started.elapsed().as_nanos() as u64;
        self.act_out.publish(Actuation {
            cycle: k,
            tick,
            fail_safe: u8::from(self.held.misses > 0),
            _pad: [0; 3],
            sim_time_s: v.sim_time_s,
            tau_u_n: thrust.tau_u,
            tau_r_nm: thrust.tau_r,
        })?;
        self.now.tick += 1;
        if self.now.tick == CONTROL_TICKS_PER_DECISION {
            cx.cycle_done(k, self.now.cycle_ns.max(1))?;
        }
        Ok(())
    }
}

impl Step for ControlStep {
    /// Tick k opens cycle k and its guidance budget; a repeated tick restores the controller
    /// of the cycle's start.
    fn on_tick(&mut self, _cx: &mut Context<'_>, t: &ClockTick) -> Result<(), IpcError> {
        if self.cycle == Some(t.cycle) {
            self.held = self.snapshot.clone();
        } else if self.cycle.is_none_or(|c| t.cycle > c) {
            self.snapshot = self.held.clone();
            self.cycle = Some(t.cycle);
        } else {
            return Ok(());
        }
        self.now = CycleProgress::default();
        self.deadline_at = Instant::now() + Duration::from_nanos(t.budget_ns);
        Ok(())
    }

    fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
        let now = &mut self.now;
        match input {
            Input::VehicleState(v) if Some(v.cycle) == self.cycle => {
                if v.tick == 0 {
                    now.decision = Some(state_of(v));
                }
                if v.tick == now.tick {
                    now.current = Some(*v);
                }
            }
            Input::Guidance(g)
                if Some(g.cycle) == self.cycle && !g.is_fail_safe() && now.command.is_none() =>
            {
                now.command = Some((g.yaw_delta_rad, g.speed_mps));
            }
            // The policy's guidance of a cycle already over (late or delayed): never applied,
            // counted.
            Input::Guidance(g) if !g.is_fail_safe() && self.cycle.is_some_and(|c| g.cycle < c) => {
                cx.report_mut().rejected_inputs += 1;
            }
            _ => {}
        }
        Ok(())
    }

    fn on_wake(&mut self, cx: &mut Context<'_>) -> Result<(), IpcError> {
        let Some(k) = self.cycle else { return Ok(()) };
        if let (None, Some(s)) = (self.now.setpoint, self.now.decision) {
            self.decide(cx, k, &s)?;
        }
        match self.now.setpoint {
            Some(sp) => self.actuate(cx, k, &sp),
            None => Ok(()),
        }
    }

    /// While the cycle waits for guidance: wake at the end of its budget.
    fn wake_by(&self) -> Option<Instant> {
        (self.cycle.is_some() && self.now.setpoint.is_none()).then_some(self.deadline_at)
    }

    /// Safe state: zero thrust.
    fn on_supervisor_lost(&mut self) {
        let _ = self.act_out.publish(Actuation {
            cycle: self.cycle.unwrap_or(0),
            tick: self.now.tick,
            fail_safe: 1,
            _pad: [0; 3],
            sim_time_s: 0.0,
            tau_u_n: 0.0,
            tau_r_nm: 0.0,
        });
    }

    fn on_stop(&mut self) {
        tracing::info!(total_misses = self.total_misses, "guidance deadline misses");
    }
}
