//! `uuv-sonar`: the world and the forward-looking sonar as a service. Thin shell over
//! `uuv_sonar`: on clock tick k and the vehicle state at tick 0 it moves the world to t_k,
//! checks the status and scans (`SonarFrame`); on every later state of the cycle it moves the
//! world to that tick's time and checks the status again (`WorldStatus`), exactly as the
//! in-process mission loop does. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use clap::Parser;
use shared_types::ipc::{self, FrameFault, IpcError, Outbox};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{
    BEAM_COUNT, CONTROL_TICKS_PER_DECISION, ClockTick, MAX_RANGE_M, ProcessRole, SonarFrame,
    VehicleState, WorldStatus,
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
}

fn main() -> ExitCode {
    shared_types::node::service_main(ProcessRole::Sonar, run)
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

fn run(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    let hull = hull_radius(&a.vehicle)?;
    let scenario = Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    node.input::<VehicleState>(Wakeup::Sample)?;
    let step = SonarStep {
        world: World::new(&scenario),
        sonar: Sonar::new(SonarConfig::default(), a.sonar_seed),
        hull,
        frame_out: node.output()?,
        world_out: node.output()?,
        pending: None,
        decision_state: None,
        ranges: [MAX_RANGE_M; BEAM_COUNT],
        step_ns: 0,
        last_frame: None,
    };
    Ok(node.run(step)?)
}

/// The world, the sonar and the decision waiting for its state.
struct SonarStep {
    world: World,
    sonar: Sonar,
    hull: f64,
    frame_out: Outbox<SonarFrame>,
    world_out: Outbox<WorldStatus>,
    /// The cycle whose tick came and whose decision step has not run yet.
    pending: Option<u64>,
    decision_state: Option<VehicleState>,
    ranges: [f32; BEAM_COUNT],
    step_ns: u64,
    /// The last frame scanned, uncorrupted (what a `stale-frame` fault publishes again).
    last_frame: Option<SonarFrame>,
}

impl Step for SonarStep {
    fn on_tick(&mut self, _cx: &mut Context<'_>, tick: &ClockTick) -> Result<(), IpcError> {
        self.pending = Some(tick.cycle);
        Ok(())
    }

    fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
        let Input::VehicleState(v) = input else { return Ok(()) };
        if v.tick == 0 {
            self.decision_state = Some(*v);
            return Ok(());
        }
        // Tick check: world at this tick's time, status at the new state.
        let started = Instant::now();
        let (msg, wake) = self.world.tick_status(v, self.hull);
        if wake {
            self.world_out.publish(msg)?;
        } else {
            self.world_out.publish_quiet(msg)?;
        }
        if v.tick >= CONTROL_TICKS_PER_DECISION {
            self.step_ns += started.elapsed().as_nanos() as u64;
            cx.cycle_done(v.cycle, self.step_ns.max(1))?;
        }
        Ok(())
    }

    /// Decision step once tick k and the state (k, 0) are both there: world to t_k, status,
    /// scan (the mission loop's steps 1-3).
    fn on_wake(&mut self, cx: &mut Context<'_>) -> Result<(), IpcError> {
        let (Some(k), Some(s)) = (self.pending, self.decision_state) else { return Ok(()) };
        if s.cycle != k {
            return Ok(());
        }
        self.pending = None;
        let t_k = ipc::decision_time_s(k);
        let started = Instant::now();
        self.world.set_time(t_k);
        let status = self.world.status(s.x_m, s.y_m, self.hull);
        let msg = status.to_message(k, t_k);
        if status.is_terminal() {
            self.world_out.publish(msg)?;
        } else {
            self.world_out.publish_quiet(msg)?;
            self.sonar.scan(&self.world, s.pose(), k, &mut self.ranges);
            let frame =
                SonarFrame { cycle: k, sim_time_s: t_k, pose: s.pose(), ranges_m: self.ranges };
            let published = ipc::latency_clock();
            // An injected frame fault (off unless configured; docs/faults.md).
            match cx.frame_fault(k) {
                None => self.frame_out.publish(frame)?,
                Some(FrameFault::Corrupt(c)) => {
                    self.frame_out
                        .publish(SonarFrame { ranges_m: [c.value(); BEAM_COUNT], ..frame })?;
                }
                Some(FrameFault::Stale) => {
                    self.frame_out.publish(self.last_frame.unwrap_or(frame))?;
                }
                Some(FrameFault::Repeat) => {
                    self.frame_out.publish(frame)?;
                    self.frame_out.publish(frame)?;
                }
            }
            ipc::latency_point("frame", k, published);
            self.last_frame = Some(frame);
        }
        self.step_ns = started.elapsed().as_nanos() as u64;
        Ok(())
    }
}
