//! `uuv-ros2`: the ROS 2 bridge (started by `uuv-supervisor` when `[ros2] enabled = true`).
//! Thin shell over `uuv_ros2`, in one of three modes:
//!
//! - `--mode publish` (always, when the bridge is on): a read-only reader of the bus, like the
//!   recorder; every `SonarFrame` goes out as `sensor_msgs/LaserScan`, every `VehicleState` as
//!   `nav_msgs/Odometry`, every `Guidance` as `geometry_msgs/Twist`. Not a process of the
//!   cycle (no role, no health, no restart): the cycle never waits for it, and its failure
//!   never stops the mission.
//! - `--mode odom` (`[ros2] input` has `odom`): in the dynamics slot, a ROS 2 vehicle's
//!   `Odometry` is the vehicle state: state (k, 0) on tick k from the latest odometry, states
//!   (k, 1..10) paced over the cycle (as `uuv-mavlink` does); no valid odometry for
//!   `--input-timeout-s`: no more states, `Faulted` (the supervisor aborts the mission).
//! - `--mode scan` (`[ros2] input` has `scan`): in the sonar slot, the latest ROS 2
//!   `LaserScan` is the cycle's `SonarFrame`; the world status (target, map, obstacles of the
//!   scenario) is the scenario's, as `uuv-sonar` computes it; a stale scan: `Faulted`.

use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use shared_types::ipc::{
    self, IpcError, Open, Outbox, RunIpc, SUBSCRIBER_BUFFER, SupervisorWatch, Topic, TopicServices,
    Wake,
};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{
    BEAM_COUNT, CONTROL_TICKS_PER_DECISION, ClockTick, DECISION_PERIOD_S, Guidance, HealthState,
    ProcessRole, SonarFrame, VehicleState, WorldStatus,
};
use uuv_mavlink::frames::{Anchor, NedFix, Unwrap};
use uuv_mavlink::watch::TickPacing;
use uuv_ros2::dds::{Feed, RosNode};
use uuv_ros2::frames::{self, PlanarFix};
use uuv_ros2::msg::{Header, LaserScan, Odometry, Time, Twist};
use uuv_sonar::{Scenario, World};

/// What this process does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Mode {
    /// Publish the bus's sonar, state and commands on ROS 2 topics.
    Publish,
    /// Be the vehicle-state source (dynamics slot) from a ROS 2 Odometry.
    Odom,
    /// Be the sonar (sonar slot) from a ROS 2 LaserScan.
    Scan,
}

/// Header stamps of the published messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Stamp {
    /// The wall clock when published (what a live ROS 2 system expects).
    Wall,
    /// The run's simulated time (from 0 s at cycle 0; for `use_sim_time` consumers).
    Sim,
}

/// ROS 2 bridge of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-ros2", version, about)]
struct Args {
    /// What to do: publish (bus -> ROS 2), odom (ROS 2 Odometry -> vehicle state, dynamics
    /// slot) or scan (ROS 2 LaserScan -> sonar frame, sonar slot).
    #[arg(long, value_enum)]
    mode: Mode,
    /// DDS domain (ROS_DOMAIN_ID), 0..=232.
    #[arg(long, default_value_t = 0)]
    domain_id: u16,
    /// Scenario file (odom: the start the first fix is anchored on; scan: the world status).
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    /// Vehicle parameters (scan: the hull radius of the world status).
    #[arg(long, default_value = "config/vehicles/npsauv.toml")]
    vehicle: std::path::PathBuf,
    /// Published LaserScan topic.
    #[arg(long, default_value = "/uuv/sonar/scan")]
    scan_topic: String,
    /// Published Odometry topic.
    #[arg(long, default_value = "/uuv/odom")]
    odom_topic: String,
    /// Published Twist (command) topic.
    #[arg(long, default_value = "/uuv/cmd_vel")]
    cmd_topic: String,
    /// Odometry topic read in `odom` mode.
    #[arg(long, default_value = "/uuv/vehicle/odom")]
    odom_in_topic: String,
    /// LaserScan topic read in `scan` mode.
    #[arg(long, default_value = "/uuv/vehicle/sonar/scan")]
    scan_in_topic: String,
    /// Frame of the published odometry's pose (REP 105: odom or map).
    #[arg(long, default_value = "odom")]
    world_frame: String,
    /// The vehicle's body frame (FLU).
    #[arg(long, default_value = "base_link")]
    base_frame: String,
    /// The sonar's frame (FLU; the LaserScan's frame_id).
    #[arg(long, default_value = "sonar")]
    sonar_frame: String,
    /// Header stamps of published messages.
    #[arg(long, value_enum, default_value_t = Stamp::Wall)]
    stamp: Stamp,
    /// Simulated seconds per wall second of the supervisor's clock (odom: the pacing).
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// No valid input message for longer than this (wall seconds): the input is lost.
    #[arg(long, default_value_t = 2.0)]
    input_timeout_s: f64,
    /// Time allowed for the first valid input message (seconds).
    #[arg(long, default_value_t = 30.0)]
    connect_timeout_s: f64,
    /// odom: positions as received (the odometry frame is the scenario's map, x east =
    /// scenario y) instead of anchoring the first fix on the scenario's start.
    #[arg(long)]
    no_anchor: bool,
    /// Continue from this state (written by the supervisor after a restart).
    #[arg(long)]
    resume: Option<String>,
}

fn main() -> ExitCode {
    quiet_dds_logs();
    match mode_of_args() {
        Some(Mode::Odom) => shared_types::node::service_main(ProcessRole::Dynamics, run_odom),
        Some(Mode::Scan) => shared_types::node::service_main(ProcessRole::Sonar, run_scan),
        _ => ipc::run_service(|| -> anyhow::Result<ExitCode> { run_publish(Args::parse()) }),
    }
}

/// RustDDS and ros2-client log every discovery step at `info`: unless `RUST_LOG` names them,
/// only their warnings and errors go to the log.
fn quiet_dds_logs() {
    let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into());
    if !filter.contains("rustdds") && !filter.contains("ros2_client") {
        // SAFETY: at the start of main, before any thread of this process exists.
        unsafe { std::env::set_var("RUST_LOG", format!("{filter},rustdds=warn,ros2_client=warn")) };
    }
}

/// The `--mode` value, looked at before the full parse (which depends on the mode).
fn mode_of_args() -> Option<Mode> {
    let args: Vec<String> = std::env::args().collect();
    let v = args.iter().enumerate().find_map(|(i, a)| {
        a.strip_prefix("--mode=")
            .map(str::to_string)
            .or_else(|| (a == "--mode").then(|| args.get(i + 1).cloned()).flatten())
    })?;
    <Mode as clap::ValueEnum>::from_str(&v, false).ok()
}

fn seconds(name: &str, v: f64) -> anyhow::Result<Duration> {
    anyhow::ensure!(
        v.is_finite() && v > 0.0 && v <= 3600.0,
        "--{name} must be a positive number of seconds of at most 3600, got {v}"
    );
    Ok(Duration::from_secs_f64(v))
}

fn check_domain(d: u16) -> anyhow::Result<()> {
    anyhow::ensure!(d <= 232, "--domain-id must be in 0..=232 (ROS_DOMAIN_ID), got {d}");
    Ok(())
}

fn scenario_of(a: &Args) -> anyhow::Result<Scenario> {
    let p = a.scenario.as_ref().context("--scenario is needed in this mode")?;
    Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))
}

fn unix_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

fn header_stamp(h: &Header) -> f64 {
    h.stamp.as_secs_f64()
}

// ---------------------------------------------------------------------------------------
// publish: the bus -> ROS 2

/// What the publisher sent.
#[derive(Debug, Default)]
struct Sent {
    scans: u64,
    odometry: u64,
    commands: u64,
    failed: u64,
}

fn run_publish(a: Args) -> anyhow::Result<ExitCode> {
    check_domain(a.domain_id)?;
    // Off the cycle's path: below the set's processes on a busy CPU.
    // SAFETY: setpriority(2) on this process; no memory is passed.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 10) } != 0 {
        tracing::warn!("could not lower this process's priority (nice 10)");
    }
    let run = RunIpc::from_env().context("joining the run (UUV_RUN_ID, UUV_IPC_ROOT)")?;
    let node = run.node("uuv-ros2", true)?;
    let open = Open::Existing { timeout: Duration::from_secs(10) };
    let frames = TopicServices::<SonarFrame>::open(&node, Topic::SonarFrame, open)?
        .inbox(SUBSCRIBER_BUFFER, true)?;
    // States are not waited on: eleven a cycle, they are read on the other wakes (the frame,
    // the guidance, the end-of-cycle world status), so this process wakes three times a cycle,
    // twice of them when the cycle's work is over.
    // The deepest queue iceoryx2 allows here (1024 states, 93 s of a run): at nice 10 on a
    // busy machine this process may not run for a while, and a full queue overwrites the
    // oldest state unseen (64, the default, is under 6 s; at a 5x replay on a loaded CI
    // machine two states were lost that way).
    let states = TopicServices::<VehicleState>::open(&node, Topic::VehicleState, open)?
        .inbox(ipc::MAX_SUBSCRIBER_BUFFER, false)?;
    let world = TopicServices::<WorldStatus>::open(&node, Topic::WorldStatus, open)?
        .inbox(SUBSCRIBER_BUFFER, true)?;
    let guidance = TopicServices::<Guidance>::open(&node, Topic::Guidance, open)?
        .inbox(SUBSCRIBER_BUFFER, true)?;
    let clock = TopicServices::<ClockTick>::open(&node, Topic::Clock, open)?
        .inbox(SUBSCRIBER_BUFFER, true)?;

    let mut ros = RosNode::new(a.domain_id, "uuv_bridge")?;
    let scan_pub = ros.publisher::<LaserScan>(&a.scan_topic)?;
    let odom_pub = ros.publisher::<Odometry>(&a.odom_topic)?;
    let cmd_pub = ros.publisher::<Twist>(&a.cmd_topic)?;
    tracing::info!(
        domain = a.domain_id,
        scan = %a.scan_topic,
        odom = %a.odom_topic,
        cmd = %a.cmd_topic,
        stamp = ?a.stamp,
        "publishing the bus on ROS 2"
    );

    let ws = WaitSetBuilder::new()
        .create::<iceoryx2::service::ipc::Service>()
        .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
    let mut guards = Vec::new();
    for l in [frames.listener(), guidance.listener(), world.listener(), clock.listener()]
        .into_iter()
        .flatten()
    {
        guards.push(ws.attach_notification(l).map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?);
    }
    let stamp = |sim_s: f64| match a.stamp {
        Stamp::Wall => Time::from_secs_f64(unix_s()),
        Stamp::Sim => Time::from_secs_f64(sim_s),
    };
    let mut scan = LaserScan::default();
    frames::scan_geometry(&mut scan);
    scan.header.frame_id = a.sonar_frame.clone();
    scan.ranges.reserve(BEAM_COUNT);
    let mut odom = Odometry::default();
    odom.header.frame_id = a.world_frame.clone();
    odom.child_frame_id = a.base_frame.clone();
    let mut sent = Sent::default();
    let mut watch = SupervisorWatch::new();
    let mut next_watch = Instant::now();
    // After the stop tick the set may still publish what was in flight (a state of the last
    // control tick): read on for a moment, as the recorder's final drain does.
    let mut stop_at: Option<Instant> = None;
    let code = loop {
        let wait = stop_at.map_or(Duration::from_millis(200), |t| {
            t.saturating_duration_since(Instant::now()).min(Duration::from_millis(200))
        });
        let r = ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, wait);
        match ipc::wake_of(r) {
            Ok(Wake::Continue) => {}
            Ok(Wake::Signal) => break ExitCode::SUCCESS,
            Err(e) => anyhow::bail!("WaitSet: {e}"),
        }
        let mut stop = false;
        clock.take(|t| stop |= t.stop != 0)?;
        world.take(|_| {})?;
        frames.take(|f| {
            scan.header.stamp = stamp(f.sim_time_s);
            frames::scan_ranges_into(&f.ranges_m, &mut scan.ranges);
            match scan_pub.publish(scan.clone()) {
                Ok(()) => sent.scans += 1,
                Err(e) => {
                    sent.failed += 1;
                    tracing::debug!(error = ?e, "LaserScan not published");
                }
            }
        })?;
        states.take(|s| {
            let e = frames::EnuState::of(s);
            odom.header.stamp = stamp(s.sim_time_s);
            odom.pose.pose.position.x = e.x_east_m;
            odom.pose.pose.position.y = e.y_north_m;
            odom.pose.pose.orientation = frames::quaternion_of_yaw(e.yaw_rad);
            odom.twist.twist.linear.x = e.vx_forward_mps;
            odom.twist.twist.linear.y = e.vy_left_mps;
            odom.twist.twist.angular.z = e.wz_radps;
            match odom_pub.publish(odom.clone()) {
                Ok(()) => sent.odometry += 1,
                Err(e) => {
                    sent.failed += 1;
                    tracing::debug!(error = ?e, "Odometry not published");
                }
            }
        })?;
        guidance.take(|g| match cmd_pub.publish(frames::twist_of_guidance(g)) {
            Ok(()) => sent.commands += 1,
            Err(e) => {
                sent.failed += 1;
                tracing::debug!(error = ?e, "Twist not published");
            }
        })?;
        let now = Instant::now();
        if stop && stop_at.is_none() {
            stop_at = Some(now + Duration::from_millis(200));
        }
        if stop_at.is_some_and(|t| now >= t) {
            break ExitCode::SUCCESS;
        }
        if now >= next_watch {
            next_watch = now + Duration::from_millis(500);
            if watch.lost(&run) {
                tracing::warn!("the supervisor is gone: stopping");
                break ExitCode::from(ipc::EXIT_SUPERVISOR_LOST);
            }
        }
    };
    tracing::info!(
        scans = sent.scans,
        odometry = sent.odometry,
        commands = sent.commands,
        failed = sent.failed,
        "stopped"
    );
    Ok(code)
}

// ---------------------------------------------------------------------------------------
// odom: a ROS 2 vehicle's odometry as the vehicle state (dynamics slot)

fn fix_stamp(o: &Odometry) -> f64 {
    header_stamp(&o.header)
}

fn run_odom(a: Args, node: ServiceLoop) -> anyhow::Result<Stop> {
    check_domain(a.domain_id)?;
    anyhow::ensure!(
        a.time_scale.is_finite() && a.time_scale > 0.0 && a.time_scale <= 1000.0,
        "--time-scale must be in (0, 1000], got {}",
        a.time_scale
    );
    let timeout = seconds("input-timeout-s", a.input_timeout_s)?;
    let connect = seconds("connect-timeout-s", a.connect_timeout_s)?;
    let scenario = scenario_of(&a)?;
    let resume = match &a.resume {
        Some(text) => Some(ipc::decode_resume(text).map_err(anyhow::Error::msg)?),
        None => None,
    };
    let feed = Feed::start::<Odometry>(
        a.domain_id,
        "uuv_vehicle_odom",
        &a.odom_in_topic,
        frames::fix_of_odometry,
        fix_stamp,
    )?;
    tracing::info!(topic = %a.odom_in_topic, domain = a.domain_id, "waiting for the vehicle's odometry");
    let (fix, _, _) = feed.wait_first(connect)?;
    let (cycle, anchor, unwrap) = match (&resume, a.no_anchor) {
        (Some(r), false) => {
            tracing::info!(
                cycle = r.cycle,
                "resuming: the vehicle's fix now is the last recorded state"
            );
            (r.cycle, Some(Anchor::at(r.x_m, r.y_m, &ned(&fix))), Unwrap::from(r.psi_rad))
        }
        (Some(r), true) => (r.cycle, None, Unwrap::from(r.psi_rad)),
        (None, false) => {
            let s = &scenario.start;
            (0, Some(Anchor::at(s.x_m, s.y_m, &ned(&fix))), Unwrap::default())
        }
        (None, true) => (0, None, Unwrap::default()),
    };
    let off = frames::wrap_pi(fix.psi_rad - scenario.start.heading_deg.to_radians());
    if resume.is_none() && off.abs() > 10f64.to_radians() {
        tracing::warn!(
            vehicle_deg = fix.psi_rad.to_degrees(),
            scenario_deg = scenario.start.heading_deg,
            "the vehicle's heading differs from the scenario's start heading (the map is not rotated)"
        );
    }
    tracing::info!(x = fix.x_m, y = fix.y_m, anchored = anchor.is_some(), "first odometry");
    let period_wall = Duration::from_secs_f64(DECISION_PERIOD_S / a.time_scale);
    let step = OdomStep {
        feed,
        state_out: node.output()?,
        anchor,
        unwrap,
        timeout,
        faulted: false,
        pacing: TickPacing::new(period_wall),
        cycle,
        started: false,
        next_tick: CONTROL_TICKS_PER_DECISION + 1,
        tick_at: Instant::now(),
        cycle_ns: 0,
    };
    Ok(node.run(step)?)
}

fn ned(f: &PlanarFix) -> NedFix {
    NedFix { north_m: f.x_m, east_m: f.y_m, vn_mps: 0.0, ve_mps: 0.0 }
}

/// The vehicle state from the latest ROS 2 odometry.
struct OdomStep {
    feed: Feed<PlanarFix>,
    state_out: Outbox<VehicleState>,
    /// The first fix is the scenario's start (None: positions as received).
    anchor: Option<Anchor>,
    unwrap: Unwrap,
    timeout: Duration,
    /// The odometry stopped: no more states, for good.
    faulted: bool,
    pacing: TickPacing,
    cycle: u64,
    started: bool,
    next_tick: u32,
    tick_at: Instant,
    cycle_ns: u64,
}

impl OdomStep {
    fn publish(&mut self, tick: u32) -> Result<(), IpcError> {
        let Some((fix, _, _)) = self.feed.latest().value else { return Ok(()) };
        let s =
            uuv_ros2::state_of_fix(&fix, self.anchor.as_ref(), &mut self.unwrap, self.cycle, tick);
        self.state_out.publish(s)
    }
}

impl Step for OdomStep {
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

    fn on_wake(&mut self, cx: &mut Context<'_>) -> Result<(), IpcError> {
        let now = Instant::now();
        let latest = self.feed.latest();
        cx.report_mut().rejected_inputs = latest.rejected;
        if !self.faulted
            && let Some((_, at, _)) = latest.value
            && now.saturating_duration_since(at) > self.timeout
        {
            tracing::error!(
                topic = self.feed.topic(),
                silence_s = now.saturating_duration_since(at).as_secs_f64(),
                cycle = self.cycle,
                unix_s = unix_s(),
                "vehicle odometry lost: no valid Odometry past the timeout; no more states, \
                 reporting Faulted"
            );
            self.faulted = true;
            self.next_tick = CONTROL_TICKS_PER_DECISION + 1;
            cx.report_mut().state = HealthState::Faulted as u32;
            cx.report_mut().deadline_misses += 1;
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
        Ok(())
    }

    fn wake_by(&self) -> Option<Instant> {
        let tick = (self.started && self.next_tick <= CONTROL_TICKS_PER_DECISION)
            .then(|| self.pacing.due(self.tick_at, self.next_tick));
        let watchdog = (!self.faulted)
            .then(|| {
                self.feed
                    .latest()
                    .value
                    .map(|(_, at, _)| at + self.timeout + Duration::from_millis(1))
            })
            .flatten();
        [tick, watchdog].into_iter().flatten().min()
    }

    fn on_stop(&mut self) {
        let l = self.feed.latest();
        tracing::info!(received = l.received, rejected = l.rejected, "stopped");
    }
}

// ---------------------------------------------------------------------------------------
// scan: a ROS 2 LaserScan as the sonar frame (sonar slot)

fn scan_stamp(s: &LaserScan) -> f64 {
    header_stamp(&s.header)
}

/// The vehicle file's `hull_radius_m` (as `uuv-sonar` reads it).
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

fn run_scan(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    check_domain(a.domain_id)?;
    let timeout = seconds("input-timeout-s", a.input_timeout_s)?;
    let connect = seconds("connect-timeout-s", a.connect_timeout_s)?;
    let scenario = scenario_of(&a)?;
    let hull = hull_radius(&a.vehicle)?;
    let feed = Feed::start::<LaserScan>(
        a.domain_id,
        "uuv_vehicle_sonar",
        &a.scan_in_topic,
        frames::ranges_of_scan,
        scan_stamp,
    )?;
    tracing::info!(topic = %a.scan_in_topic, domain = a.domain_id, "waiting for the vehicle's sonar");
    feed.wait_first(connect)?;
    node.input::<VehicleState>(Wakeup::Sample)?;
    let step = ScanStep {
        feed,
        world: World::new(&scenario),
        hull,
        timeout,
        faulted: false,
        frame_out: node.output()?,
        world_out: node.output()?,
        pending: None,
        decision_state: None,
        step_ns: 0,
    };
    Ok(node.run(step)?)
}

/// The world of the scenario and the latest ROS 2 scan.
struct ScanStep {
    feed: Feed<[f32; BEAM_COUNT]>,
    world: World,
    hull: f64,
    timeout: Duration,
    faulted: bool,
    frame_out: Outbox<SonarFrame>,
    world_out: Outbox<WorldStatus>,
    pending: Option<u64>,
    decision_state: Option<VehicleState>,
    step_ns: u64,
}

impl Step for ScanStep {
    fn on_tick(&mut self, _cx: &mut Context<'_>, tick: &ClockTick) -> Result<(), IpcError> {
        self.pending = Some(tick.cycle);
        Ok(())
    }

    /// A control-tick state: the world status there (as `uuv-sonar`).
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

    /// Decision step once tick k and state (k, 0) are there: the world status, then the
    /// latest ROS 2 scan as frame k (from the decision state's pose).
    fn on_wake(&mut self, cx: &mut Context<'_>) -> Result<(), IpcError> {
        let latest = self.feed.latest();
        cx.report_mut().rejected_inputs = latest.rejected;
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
        let now = Instant::now();
        let fresh =
            latest.value.filter(|(_, at, _)| now.saturating_duration_since(*at) <= self.timeout);
        if status.is_terminal() {
            self.world_out.publish(msg)?;
        } else {
            self.world_out.publish_quiet(msg)?;
            match fresh {
                Some((ranges, _, _)) if !self.faulted => {
                    self.frame_out.publish(SonarFrame {
                        cycle: k,
                        sim_time_s: t_k,
                        pose: s.pose(),
                        ranges_m: ranges,
                    })?;
                }
                Some(_) => {}
                None => {
                    if !self.faulted {
                        let silence =
                            latest.value.map(|(_, at, _)| now.saturating_duration_since(at));
                        tracing::error!(
                            topic = self.feed.topic(),
                            silence_s = silence.map(|d| d.as_secs_f64()),
                            cycle = k,
                            unix_s = unix_s(),
                            "vehicle sonar lost: no valid LaserScan past the timeout; no more \
                             frames, reporting Faulted"
                        );
                        self.faulted = true;
                        cx.report_mut().state = HealthState::Faulted as u32;
                        cx.report_mut().deadline_misses += 1;
                    }
                }
            }
        }
        self.step_ns = started.elapsed().as_nanos() as u64;
        Ok(())
    }

    fn on_stop(&mut self) {
        let l = self.feed.latest();
        tracing::info!(received = l.received, rejected = l.rejected, "stopped");
    }
}
