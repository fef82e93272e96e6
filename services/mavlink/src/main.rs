//! `uuv-mavlink`: the MAVLink bridge as a service, in the dynamics slot of the process set
//! (started by `uuv-supervisor` when `[mavlink] enabled = true`). Thin shell over
//! `uuv_mavlink`: before `Ready` it connects to the autopilot (its heartbeat, arming, GUIDED,
//! a first attitude and fix, which anchors the autopilot's origin on the scenario's start);
//! then on tick k it publishes the state (k, 0) from the latest telemetry and the states
//! (k, 1..10) paced over the cycle's wall time (`watch::TickPacing`), sends each guidance as a
//! velocity-and-yaw setpoint (resent every `--setpoint-period-s`), and watches the vehicle's
//! heartbeat: past `--heartbeat-timeout-s`, or when the heartbeat shows the vehicle out of
//! GUIDED or disarmed (a pilot took over), it sends a hold (zero velocity, the last heading),
//! stops publishing states and reports `Faulted` (the supervisor aborts the mission).

use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use clap::Parser;
use shared_types::ipc::{self, IpcError, Outbox};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{
    CONTROL_TICKS_PER_DECISION, ClockTick, DECISION_PERIOD_S, Guidance, HealthState, ProcessRole,
    VehicleState,
};
use uuv_mavlink::frames::{Anchor, NedFix, Setpoint, Unwrap, planar_state};
use uuv_mavlink::link::{ARDUSUB_GUIDED, Link, Snapshot};
use uuv_mavlink::watch::{LinkEvent, LinkWatch, TickPacing};

/// Which message gives the position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Position {
    /// `LOCAL_POSITION_NED` (metres from the EKF origin).
    LocalNed,
    /// `GLOBAL_POSITION_INT` (converted to metres from its first fix).
    GlobalInt,
}

/// MAVLink bridge of the UUV runtime: an ArduSub autopilot as the vehicle (started by
/// uuv-supervisor in place of uuv-dynamics).
#[derive(Debug, Parser)]
#[command(name = "uuv-mavlink", version, about)]
struct Args {
    /// Scenario file (the start pose the vehicle's first fix is anchored on).
    #[arg(long)]
    scenario: std::path::PathBuf,
    /// The autopilot: udpin:HOST:PORT (listen) or udpout:HOST:PORT (send to).
    #[arg(long, default_value = "udpin:127.0.0.1:14550")]
    connect: String,
    /// Simulated seconds per wall second of the supervisor's clock (1 for a real vehicle).
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// No vehicle HEARTBEAT for longer than this (wall seconds): the link is lost.
    #[arg(long, default_value_t = 2.0)]
    heartbeat_timeout_s: f64,
    /// Time allowed to find the vehicle, arm it, set GUIDED and get a first fix (seconds).
    #[arg(long, default_value_t = 30.0)]
    connect_timeout_s: f64,
    /// Resend the current setpoint this often (wall seconds; ArduSub drops a velocity target
    /// after 3 s without one).
    #[arg(long, default_value_t = 0.5)]
    setpoint_period_s: f64,
    /// Position source.
    #[arg(long, value_enum, default_value_t = Position::LocalNed)]
    position: Position,
    /// Do not arm or set GUIDED (the operator did); the vehicle must already be armed and in
    /// GUIDED.
    #[arg(long)]
    no_arm: bool,
    /// MAVLink system id of the bridge (ArduSub's SYSID_MYGCS for its GCS failsafe).
    #[arg(long, default_value_t = 255)]
    system_id: u8,
    /// MAVLink component id of the bridge (191: MAV_COMP_ID_ONBOARD_COMPUTER).
    #[arg(long, default_value_t = 191)]
    component_id: u8,
    /// Continue from this state (written by the supervisor after a restart): the vehicle's
    /// fix now is anchored there.
    #[arg(long)]
    resume: Option<String>,
}

fn main() -> ExitCode {
    shared_types::node::service_main(ProcessRole::Dynamics, run)
}

fn seconds(name: &str, v: f64) -> anyhow::Result<Duration> {
    anyhow::ensure!(
        v.is_finite() && v > 0.0 && v <= 3600.0,
        "--{name} must be a positive number of seconds of at most 3600, got {v}"
    );
    Ok(Duration::from_secs_f64(v))
}

fn unix_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

fn fix_of(snap: &Snapshot, p: Position) -> Option<NedFix> {
    match p {
        Position::LocalNed => snap.local,
        Position::GlobalInt => snap.global,
    }
}

fn run(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    anyhow::ensure!(
        a.time_scale.is_finite() && a.time_scale > 0.0 && a.time_scale <= 1000.0,
        "--time-scale must be in (0, 1000], got {}",
        a.time_scale
    );
    let hb_timeout = seconds("heartbeat-timeout-s", a.heartbeat_timeout_s)?;
    let connect_timeout = seconds("connect-timeout-s", a.connect_timeout_s)?;
    let setpoint_period = seconds("setpoint-period-s", a.setpoint_period_s)?;
    let scenario = uuv_sonar::Scenario::load(&a.scenario)
        .with_context(|| format!("loading scenario {}", a.scenario.display()))?;
    let resume = match &a.resume {
        Some(text) => Some(ipc::decode_resume(text).map_err(anyhow::Error::msg)?),
        None => None,
    };

    let mut link = Link::open(&a.connect, a.system_id, a.component_id)?;
    tracing::info!(connect = %a.connect, local = ?link.local_addr(), "waiting for the vehicle");
    let snap = link.wait_for(
        "no HEARTBEAT from an autopilot",
        connect_timeout,
        |l| {
            l.send_heartbeat();
        },
        |s| s.heartbeats > 0,
    )?;
    tracing::info!(
        system = ?snap.vehicle_system,
        custom_mode = snap.custom_mode,
        armed = snap.armed,
        "vehicle heartbeat"
    );
    if a.no_arm {
        anyhow::ensure!(
            snap.custom_mode == ARDUSUB_GUIDED && snap.armed,
            "--no-arm: the vehicle must be armed and in GUIDED ({ARDUSUB_GUIDED}); it is in custom \
             mode {}, armed {}",
            snap.custom_mode,
            snap.armed
        );
    } else {
        link.wait_for(
            "the vehicle not armed (MAV_CMD_COMPONENT_ARM_DISARM refused?)",
            connect_timeout,
            |l| {
                l.send_heartbeat();
                l.send_arm();
            },
            |s| s.armed,
        )?;
        link.wait_for(
            "the vehicle not in GUIDED (MAV_CMD_DO_SET_MODE refused?)",
            connect_timeout,
            |l| {
                l.send_heartbeat();
                l.send_guided_mode();
            },
            |s| s.custom_mode == ARDUSUB_GUIDED,
        )?;
        tracing::info!("vehicle armed and in GUIDED");
    }
    let pos = a.position;
    // ATTITUDE (id 30) and the position message (LOCAL_POSITION_NED 32, GLOBAL_POSITION_INT
    // 33) at ten per simulated second (at most 50 Hz), asked again while none has come
    let telemetry_hz = (10.0 * a.time_scale).min(50.0);
    let pos_id = match pos {
        Position::LocalNed => 32,
        Position::GlobalInt => 33,
    };
    let snap = link.wait_for(
        "no ATTITUDE and position fix",
        connect_timeout,
        |l| {
            l.send_heartbeat();
            l.send_message_interval(30, telemetry_hz);
            l.send_message_interval(pos_id, telemetry_hz);
        },
        |s| s.attitude.is_some() && fix_of(s, pos).is_some(),
    )?;
    let (Some(att), Some(fix)) = (snap.attitude, fix_of(&snap, pos)) else {
        anyhow::bail!("no attitude or fix after waiting for both");
    };
    let (cycle, x0, y0, unwrap) = match &resume {
        Some(r) => {
            tracing::info!(
                cycle = r.cycle,
                "resuming: the vehicle's fix now is the last recorded state"
            );
            (r.cycle, r.x_m, r.y_m, Unwrap::from(r.psi_rad))
        }
        None => (0, scenario.start.x_m, scenario.start.y_m, Unwrap::default()),
    };
    let anchor = Anchor::at(x0, y0, &fix);
    let start_heading = scenario.start.heading_deg.to_radians();
    let off = uuv_mavlink::frames::wrap_pi(att.yaw_rad - start_heading).to_degrees();
    if resume.is_none() && off.abs() > 10.0 {
        tracing::warn!(
            vehicle_deg = att.yaw_rad.to_degrees(),
            scenario_deg = scenario.start.heading_deg,
            "the vehicle's heading differs from the scenario's start heading (the map is not rotated)"
        );
    }
    tracing::info!(
        north_m = fix.north_m,
        east_m = fix.east_m,
        x0,
        y0,
        "anchored: this fix is the map point (x0, y0)"
    );

    node.input::<Guidance>(Wakeup::Sample)?;
    let now = Instant::now();
    let period_wall = Duration::from_secs_f64(DECISION_PERIOD_S / a.time_scale);
    let step = Bridge {
        link,
        state_out: node.output()?,
        position: pos,
        anchor,
        unwrap,
        watch: LinkWatch::new(hb_timeout),
        faulted: false,
        pacing: TickPacing::new(period_wall),
        cycle,
        started: false,
        next_tick: CONTROL_TICKS_PER_DECISION + 1,
        tick_at: now,
        psi_k: att.yaw_rad,
        last_psi: att.yaw_rad,
        setpoint: None,
        setpoint_period,
        next_setpoint_at: now,
        next_heartbeat_at: now,
        boot: now,
        rejected_guidance: 0,
        cycle_ns: 0,
        setpoints: 0,
    };
    Ok(node.run(step)?)
}

/// The bridge between the cycle and the link.
struct Bridge {
    link: Link,
    state_out: Outbox<VehicleState>,
    position: Position,
    anchor: Anchor,
    unwrap: Unwrap,
    watch: LinkWatch,
    /// The heartbeat was lost or the vehicle left GUIDED: holds only, for good.
    faulted: bool,
    pacing: TickPacing,
    /// The current cycle.
    cycle: u64,
    /// A tick came.
    started: bool,
    /// The next control-tick state of the cycle to publish (past 10: none).
    next_tick: u32,
    /// When the cycle's tick arrived.
    tick_at: Instant,
    /// Heading of the cycle's decision state (what the guidance's yaw change is relative to).
    psi_k: f64,
    /// The last heading published.
    last_psi: f64,
    /// The setpoint being held (resent every period).
    setpoint: Option<Setpoint>,
    setpoint_period: Duration,
    next_setpoint_at: Instant,
    next_heartbeat_at: Instant,
    boot: Instant,
    rejected_guidance: u64,
    cycle_ns: u64,
    setpoints: u64,
}

impl Bridge {
    /// Publishes state (cycle, tick) from the latest telemetry.
    fn publish(&mut self, tick: u32) -> Result<(), IpcError> {
        let snap = self.link.snapshot();
        let (Some(att), Some(fix)) = (snap.attitude, fix_of(&snap, self.position)) else {
            return Ok(());
        };
        let psi = self.unwrap.next(att.yaw_rad);
        let (x, y, psi, u, v, r) = planar_state(&self.anchor, psi, &att, &fix);
        self.last_psi = psi;
        if tick == 0 {
            self.psi_k = psi;
        }
        self.state_out.publish(VehicleState {
            cycle: self.cycle,
            tick,
            _pad: 0,
            sim_time_s: ipc::tick_time_s(self.cycle, tick),
            x_m: x,
            y_m: y,
            psi_rad: psi,
            u_mps: u,
            v_mps: v,
            r_radps: r,
        })
    }

    fn send_setpoint(&mut self, now: Instant) {
        if let Some(sp) = self.setpoint {
            let ms = u32::try_from(self.boot.elapsed().as_millis()).unwrap_or(u32::MAX);
            if self.link.send_setpoint(&sp, ms) {
                self.setpoints += 1;
            }
        }
        self.next_setpoint_at = now + self.setpoint_period;
    }

    /// The vehicle is lost to the mission: a hold, no more states or guidance, `Faulted` (the
    /// supervisor aborts the mission).
    fn fault(&mut self, cx: &mut Context<'_>, now: Instant) {
        self.faulted = true;
        cx.report_mut().state = HealthState::Faulted as u32;
        self.next_tick = CONTROL_TICKS_PER_DECISION + 1;
        self.hold(now);
    }

    fn hold(&mut self, now: Instant) {
        self.setpoint = Some(Setpoint::hold(self.last_psi));
        self.send_setpoint(now);
    }
}

impl Step for Bridge {
    /// Tick k: the decision state (k, 0) now; a repeated tick republishes it from the vehicle
    /// as it is now (a real vehicle cannot rewind).
    fn on_tick(&mut self, _cx: &mut Context<'_>, t: &ClockTick) -> Result<(), IpcError> {
        let k = t.cycle;
        if self.started && k < self.cycle {
            return Ok(());
        }
        if self.started && k > self.cycle && self.next_tick <= CONTROL_TICKS_PER_DECISION {
            let (cycle, tick) = (self.cycle, self.next_tick);
            tracing::warn!(cycle, tick, next = k, "cycle incomplete when the next one started");
        }
        self.started = true;
        self.cycle = k;
        self.cycle_ns = 0;
        self.tick_at = Instant::now();
        if self.faulted {
            self.next_tick = CONTROL_TICKS_PER_DECISION + 1;
            return Ok(());
        }
        let started = Instant::now();
        self.publish(0)?;
        self.cycle_ns += started.elapsed().as_nanos() as u64;
        self.next_tick = 1;
        Ok(())
    }

    /// A guidance of this cycle: the setpoint, sent at once.
    fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
        let Input::Guidance(g) = input else { return Ok(()) };
        if self.faulted {
            return Ok(());
        }
        let sp = (self.started && g.cycle == self.cycle)
            .then(|| Setpoint::from_guidance(self.psi_k, g.yaw_delta_rad, g.speed_mps))
            .flatten();
        let Some(sp) = sp else {
            self.rejected_guidance += 1;
            cx.report_mut().rejected_inputs += 1;
            return Ok(());
        };
        if self.setpoint.is_none() {
            tracing::info!(cycle = g.cycle, "first setpoint to the vehicle");
        }
        self.setpoint = Some(sp);
        self.send_setpoint(Instant::now());
        Ok(())
    }

    fn on_wake(&mut self, cx: &mut Context<'_>) -> Result<(), IpcError> {
        let now = Instant::now();
        let snap = self.link.snapshot();
        match self.watch.check(now, snap.heartbeat_at) {
            Some(LinkEvent::Lost { silence }) => {
                tracing::error!(
                    silence_s = silence.as_secs_f64(),
                    unix_s = unix_s(),
                    cycle = self.cycle,
                    "vehicle link lost: no HEARTBEAT past the timeout; holding (zero velocity, \
                     last heading), no more states, reporting Faulted"
                );
                cx.report_mut().deadline_misses += 1;
                self.fault(cx, now);
            }
            Some(LinkEvent::Back) => {
                tracing::warn!(
                    unix_s = unix_s(),
                    "vehicle heartbeat back after the loss: still holding; the mission does not resume"
                );
                self.hold(now);
            }
            None => {}
        }
        if !self.faulted && (snap.custom_mode != ARDUSUB_GUIDED || !snap.armed) {
            tracing::error!(
                custom_mode = snap.custom_mode,
                armed = snap.armed,
                unix_s = unix_s(),
                cycle = self.cycle,
                "the vehicle left GUIDED or was disarmed (a pilot took over?): no more commands \
                 but a hold, no more states, reporting Faulted"
            );
            self.fault(cx, now);
        }
        if now >= self.next_heartbeat_at {
            self.link.send_heartbeat();
            self.next_heartbeat_at = now + Duration::from_secs(1);
        }
        while self.started
            && self.next_tick <= CONTROL_TICKS_PER_DECISION
            && now >= self.pacing.due(self.tick_at, self.next_tick)
        {
            let started = Instant::now();
            let j = self.next_tick;
            self.publish(j)?;
            self.next_tick += 1;
            self.cycle_ns += started.elapsed().as_nanos() as u64;
            if j == CONTROL_TICKS_PER_DECISION {
                cx.cycle_done(self.cycle, self.cycle_ns.max(1))?;
            }
        }
        if self.setpoint.is_some() && now >= self.next_setpoint_at {
            self.send_setpoint(now);
        }
        cx.report_mut().rejected_inputs = self.rejected_guidance + snap.rejected();
        Ok(())
    }

    fn wake_by(&self) -> Option<Instant> {
        let snap = self.link.snapshot();
        let tick = (self.started && self.next_tick <= CONTROL_TICKS_PER_DECISION)
            .then(|| self.pacing.due(self.tick_at, self.next_tick));
        let setpoint = self.setpoint.map(|_| self.next_setpoint_at);
        [tick, setpoint, self.watch.deadline(snap.heartbeat_at), Some(self.next_heartbeat_at)]
            .into_iter()
            .flatten()
            .min()
    }

    fn on_supervisor_lost(&mut self) {
        self.hold(Instant::now());
    }

    fn on_stop(&mut self) {
        self.hold(Instant::now());
        let snap = self.link.snapshot();
        let (sent, send_errors) = self.link.sent();
        tracing::info!(
            setpoints = self.setpoints,
            sent,
            send_errors,
            heartbeats = snap.heartbeats,
            messages = snap.counts.messages,
            unknown = snap.counts.unknown,
            rejected = snap.rejected(),
            rejected_guidance = self.rejected_guidance,
            unix_s = unix_s(),
            "stopped: the vehicle holds (zero velocity, last heading)"
        );
    }
}
