//! `uuv-supervisor`: runs the multi-process mission (see `uuv-supervisor run --help`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use uuv_supervisor::config::{
    ClockModeConfig, DEFAULT_RUNTIME_PATH, RuntimeConfig, parse_fault_arg,
};
use uuv_supervisor::runner::{self, Outcome, RunOptions};

/// Supervisor of the UUV runtime: starts sonar, dynamics, inference and control as processes
/// over iceoryx2, drives the 1 Hz decision clock, enforces deadlines, restarts failed
/// services and records the run.
#[derive(Debug, Parser)]
#[command(name = "uuv-supervisor", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

// Parsed once at start: the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run one mission with the process set; leaves recording, trace, logs and figures in a
    /// run folder (default runs/<UTC timestamp>/).
    Run(RunArgs),
    /// Play a recording back, paced by its simulated time, through the live view (Foxglove
    /// WebSocket), on a bus of its own, through the ROS 2 bridge and to a MAVLink ground
    /// station: the run shown again without re-simulating.
    Replay(ReplayArgs),
    /// Soak the process set: missions back to back (scenarios in turn, one injected restart
    /// each) until --cycles decision cycles have run, sampling the memory, descriptors and
    /// threads of every process and its runs' /dev/shm files, and counting every
    /// recording's messages against the cycles (nothing lost, nothing duplicated). Writes
    /// samples.csv, missions.csv, soak.json, soak.md and soak.png into the soak folder; exits 4
    /// when a check fails.
    Soak(SoakArgs),
}

/// The address of `--live`: IP:PORT (port 0: any free port, printed).
fn parse_live_addr(s: &str) -> Result<std::net::SocketAddr, String> {
    s.parse().map_err(|e| {
        format!(
            "{s:?} is not an IP:PORT address (e.g. {}): {e}",
            uuv_supervisor::live::DEFAULT_ADDR
        )
    })
}

#[derive(Debug, clap::Args)]
struct ReplayArgs {
    /// The recording (an MCAP file of `uuv-supervisor run`).
    recording: PathBuf,
    /// Serve the live view (default 127.0.0.1:8765, loopback only). On unless only --ros2,
    /// --bus or --mavlink are given.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = uuv_supervisor::live::DEFAULT_ADDR, value_parser = parse_live_addr)]
    live: Option<std::net::SocketAddr>,
    /// Play the bus channels on a run's bus and through the ROS 2 bridge's publisher (the
    /// `[ros2]` settings of --config: domain, topics, frames, stamps).
    #[arg(long)]
    ros2: bool,
    /// Play the bus channels on a run's bus (for Python readers: the first line printed is
    /// the run line they join with). Implied by --ros2.
    #[arg(long)]
    bus: bool,
    /// Stream the vehicle to a MAVLink ground station as a vehicle's telemetry
    /// (udpout:HOST:PORT, QGroundControl listens on 14550; or udpin:HOST:PORT).
    #[arg(long, value_name = "ADDR")]
    mavlink: Option<String>,
    /// Latitude and longitude (degrees) of the map's origin, for GLOBAL_POSITION_INT.
    #[arg(long, value_name = "LAT,LON", default_value = "0,0", value_parser = parse_origin)]
    origin: (f64, f64),
    /// The MAVLink system id of the streamed vehicle.
    #[arg(long, default_value_t = uuv_mavlink::telemetry::DEFAULT_SYSTEM_ID)]
    system_id: u8,
    /// Runtime configuration (its `[ros2]` and `ipc` tables).
    #[arg(long, default_value = DEFAULT_RUNTIME_PATH)]
    config: PathBuf,
    /// Simulated seconds per wall second (default 1: as recorded; 10: ten times faster).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Start at once instead of waiting (up to 10 minutes) for a live-view client to subscribe.
    #[arg(long)]
    no_wait: bool,
    /// Seconds to wait after the ROS 2 bridge started, before playing: DDS discovery
    /// (a reader that matched the bridge's writers only later misses what came before, as
    /// with `ros2 bag play --delay`). Default 2 with --ros2, else 0.
    #[arg(long, value_name = "SECONDS")]
    delay: Option<f64>,
    /// Do not build uuv-ros2 with cargo first (--ros2).
    #[arg(long)]
    no_build: bool,
}

/// `LAT,LON` in degrees.
fn parse_origin(s: &str) -> Result<(f64, f64), String> {
    let bad = || format!("{s:?} is not LAT,LON in degrees (e.g. 47.6,-122.3)");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let lat: f64 = a.trim().parse().map_err(|_| bad())?;
    let lon: f64 = b.trim().parse().map_err(|_| bad())?;
    uuv_mavlink::frames::GeoOrigin::from_degrees(lat, lon)
        .map(|_| (lat, lon))
        .ok_or_else(|| format!("{s:?}: latitude must be in -90..=90 and longitude in -180..=180"))
}

#[derive(Debug, clap::Args)]
struct SoakArgs {
    /// Decision cycles to run at least (missions are started until then).
    #[arg(long, default_value_t = 10_000)]
    cycles: u64,
    /// Scenario files, flown in turn (repeatable).
    #[arg(long, default_values = ["scenarios/static-1.toml", "scenarios/static-2.toml", "scenarios/dynamic.toml"])]
    scenario: Vec<PathBuf>,
    /// Model file (default: mission.model of the config, else the policy's own).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Policy of uuv-inference (default: mission.policy of the config).
    #[arg(long)]
    policy: Option<String>,
    /// Real-time clock scaled by this factor.
    #[arg(long, default_value_t = 20.0)]
    time_scale: f64,
    /// Do not inject a restart into each mission.
    #[arg(long)]
    no_restarts: bool,
    /// Sampling period, milliseconds.
    #[arg(long, default_value_t = 100)]
    sample_ms: u64,
    /// Samples of a process younger than this, or closer than this after a restart in its
    /// mission, are left out of its trend, seconds.
    #[arg(long, default_value_t = 2.0)]
    warmup_s: f64,
    /// Soak folder (default: <mission.runs_dir>/soak-<UTC timestamp>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Keep every mission's recording (default: removed after a clean census).
    #[arg(long)]
    keep_recordings: bool,
    /// Real-time scheduling for the process set (as `run --realtime`).
    #[arg(long)]
    realtime: bool,
    /// Runtime configuration.
    #[arg(long, default_value = DEFAULT_RUNTIME_PATH)]
    config: PathBuf,
    /// Do not build the service binaries with cargo first.
    #[arg(long)]
    no_build: bool,
    /// Do not draw soak.png.
    #[arg(long)]
    no_figures: bool,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Scenario file (default: mission.scenario of the config).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Model file (default: mission.model of the config, else the policy's own:
    /// models/default.safetensors for cnn, models/drl.safetensors for drl).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Policy of uuv-inference: cnn, drl or a classical policy (straight, gap, vfh, apf).
    #[arg(long)]
    policy: Option<String>,
    /// Parameter file of a classical planner (vfh, apf; default: mission.policy_params of the
    /// config, else its built-in parameters).
    #[arg(long)]
    policy_params: Option<PathBuf>,
    /// Real-time clock scaled by this factor (simulated seconds per wall second).
    #[arg(long, conflicts_with = "lockstep")]
    time_scale: Option<f64>,
    /// Lockstep clock: each cycle starts when the previous one is complete.
    #[arg(long)]
    lockstep: bool,
    /// An autopilot over MAVLink is the vehicle (enables [mavlink] with this address,
    /// udpin:HOST:PORT or udpout:HOST:PORT): uuv-mavlink replaces uuv-dynamics; real-time
    /// clock only (docs/integration.md, "MAVLink bridge").
    #[arg(long, value_name = "ADDR", conflicts_with = "lockstep")]
    mavlink: Option<String>,
    /// Publish the sonar, the vehicle state and the commands on ROS 2 (enables [ros2] with
    /// the configuration's topics and domain; docs/integration.md, "ROS 2 bridge").
    #[arg(long)]
    ros2: bool,
    /// MCAP recording file (default: <run dir>/recording.mcap).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Runtime configuration.
    #[arg(long, default_value = DEFAULT_RUNTIME_PATH)]
    config: PathBuf,
    /// Run folder (default: <mission.runs_dir>/<UTC timestamp>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed of the sonar noise (default: mission.sonar_seed of the config).
    #[arg(long)]
    sonar_seed: Option<u64>,
    /// Do not build the service binaries with cargo first.
    #[arg(long)]
    no_build: bool,
    /// The services are started by systemd units (deploy/): adopt them, do not spawn.
    #[arg(long)]
    external_services: bool,
    /// Do not draw the figures after the mission.
    #[arg(long)]
    no_figures: bool,
    /// Real-time scheduling for the supervisor and the services: SCHED_FIFO priorities in
    /// pipeline order, locked memory (the config's [realtime] section sets priority,
    /// lock_memory and cpus). What each process got is in the summary; a refusal is a warning.
    #[arg(long)]
    realtime: bool,
    /// Inject a fault into a service (repeatable; added to the config's [[faults.inject]];
    /// a restarted service gets those due after the cycle it resumes in). ROLE is sonar,
    /// dynamics, tracker, inference, control or recorder; SPEC is
    /// KIND,at_cycle=N[,KEY=VALUE]... with KIND one of: exit, panic, abort (crash), hang (for
    /// good), stall (stall_s=S: once, then resume), slow (delay_ms=D,cycles=N), for the
    /// sonar corrupt (values=nan|inf|-inf|negative|over-range|zero), stale-frame,
    /// repeat-frame; drop, duplicate, delay (topic=vehicle-state|sonar-frame|guidance|
    /// actuation, an input of the role); for the recorder disk-full (after_bytes=N) and panic.
    /// Example: --fault inference:slow,at_cycle=5,delay_ms=800,cycles=2.
    /// Detection and reaction per fault: docs/faults.md.
    #[arg(long, value_name = "ROLE:SPEC")]
    fault: Vec<String>,
    /// Serve the live view over the Foxglove WebSocket protocol during the run, on ADDR
    /// (default 127.0.0.1:8765, loopback only; port 0: any free port). Open it in Foxglove
    /// with "Open connection" and the layout deploy/foxglove/uuv-layout.json (docs/live.md).
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = uuv_supervisor::live::DEFAULT_ADDR, value_parser = parse_live_addr)]
    live: Option<std::net::SocketAddr>,
    /// With --live: before starting the services, wait up to SECS seconds for a client to
    /// subscribe, so it sees the run from its first cycle.
    #[arg(long, value_name = "SECS", requires = "live")]
    live_wait: Option<f64>,
}

/// The runtime configuration of `--config`; the default file may be absent (every key has a
/// default), any other must exist.
fn load_config(path: &std::path::Path) -> anyhow::Result<RuntimeConfig> {
    Ok(if path.exists() || path != std::path::Path::new(DEFAULT_RUNTIME_PATH) {
        RuntimeConfig::load(path)?
    } else {
        RuntimeConfig::default()
    })
}

fn check_time_scale(x: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        x.is_finite()
            && (uuv_supervisor::config::MIN_TIME_SCALE..=uuv_supervisor::config::MAX_SECONDS)
                .contains(&x),
        "--time-scale must be a number in [{:e}, {:e}], got {x}",
        uuv_supervisor::config::MIN_TIME_SCALE,
        uuv_supervisor::config::MAX_SECONDS
    );
    Ok(())
}

fn check_model(cfg: &RuntimeConfig) -> anyhow::Result<()> {
    if let Some(model) = cfg.mission.model_path() {
        anyhow::ensure!(
            model.exists(),
            "model {} not found (train one with uuv-lab train or train-drl, or pass --model / \
             --policy)",
            model.display()
        );
    }
    Ok(())
}

fn soak(a: SoakArgs) -> anyhow::Result<ExitCode> {
    let mut cfg = load_config(&a.config)?;
    if let Some(m) = a.model {
        cfg.mission.model = Some(m);
    }
    if let Some(p) = a.policy {
        cfg.mission.policy = p;
    }
    if a.realtime {
        cfg.realtime.enabled = true;
    }
    check_time_scale(a.time_scale)?;
    cfg.clock.time_scale = a.time_scale;
    cfg.clock.mode = ClockModeConfig::Realtime;
    check_model(&cfg)?;
    for s in &a.scenario {
        anyhow::ensure!(s.exists(), "scenario {} not found", s.display());
    }
    anyhow::ensure!(a.cycles > 0, "--cycles must be at least 1");
    anyhow::ensure!(
        (1..=60_000).contains(&a.sample_ms),
        "--sample-ms must be in 1..=60000, got {}",
        a.sample_ms
    );
    anyhow::ensure!(
        a.warmup_s.is_finite() && a.warmup_s >= 0.0,
        "--warmup-s must be a non-negative number, got {}",
        a.warmup_s
    );
    if !a.no_build
        && cfg.binaries.build_with_cargo
        && runner::build_services_with_cargo(cfg.mavlink.enabled, cfg.ros2.enabled)?
    {
        tracing::info!("service binaries built with cargo");
    }
    let bin_dir = runner::binary_dir(&cfg);
    let out =
        a.out.unwrap_or_else(|| cfg.mission.runs_dir.join(format!("soak-{}", runner::utc_stamp())));
    let opts = uuv_supervisor::soak::SoakOptions {
        config: cfg,
        scenarios: a.scenario,
        min_cycles: a.cycles,
        restarts: !a.no_restarts,
        sample_interval: std::time::Duration::from_millis(a.sample_ms),
        warmup: std::time::Duration::from_secs_f64(a.warmup_s),
        out: out.clone(),
        keep_recordings: a.keep_recordings,
        progress: true,
    };
    println!("soak folder {}", out.display());
    let report = uuv_supervisor::soak::soak(&opts).context("running the soak")?;
    print!("{}", uuv_supervisor::soak::report_markdown(&report));
    if !a.no_figures {
        let lab = bin_dir.join("uuv-lab");
        let drawn = lab.exists()
            && std::process::Command::new(&lab)
                .arg("plot-soak")
                .arg("--soak")
                .arg(&out)
                .status()
                .is_ok_and(|s| s.success());
        if !drawn {
            eprintln!("warning: no soak.png (uuv-lab plot-soak --soak {} failed)", out.display());
        }
    }
    Ok(if report.passed { ExitCode::SUCCESS } else { ExitCode::from(4) })
}

fn run(a: RunArgs) -> anyhow::Result<ExitCode> {
    let mut cfg = load_config(&a.config)?;
    if let Some(s) = a.scenario {
        cfg.mission.scenario = s;
    }
    if let Some(m) = a.model {
        cfg.mission.model = Some(m);
    }
    if let Some(p) = a.policy {
        cfg.mission.policy = p;
    }
    if let Some(p) = a.policy_params {
        cfg.mission.policy_params = Some(p);
    }
    if let Some(p) = &cfg.mission.policy_params {
        anyhow::ensure!(p.exists(), "policy parameters {} not found", p.display());
    }
    if let Some(s) = a.sonar_seed {
        cfg.mission.sonar_seed = s;
    }
    if a.realtime {
        cfg.realtime.enabled = true;
    }
    if let Some(x) = a.time_scale {
        check_time_scale(x)?;
        cfg.clock.time_scale = x;
        cfg.clock.mode = ClockModeConfig::Realtime;
    }
    let lockstep =
        a.lockstep || (a.time_scale.is_none() && cfg.clock.mode == ClockModeConfig::Lockstep);
    if let Some(addr) = a.mavlink {
        cfg.mavlink.enabled = true;
        cfg.mavlink.connect = addr;
        let mut check = cfg.clone();
        if !lockstep {
            check.clock.mode = ClockModeConfig::Realtime;
        }
        check.validate("--mavlink")?;
    }
    if a.ros2 {
        cfg.ros2.enabled = true;
    }
    if cfg.ros2.enabled {
        let mut check = cfg.clone();
        if !lockstep {
            check.clock.mode = ClockModeConfig::Realtime;
        }
        check.validate("[ros2]")?;
        anyhow::ensure!(
            !lockstep || cfg.ros2.input.is_empty(),
            "ROS 2 input ([ros2] input) needs the real-time clock: a ROS 2 vehicle cannot wait \
             for --lockstep (give --time-scale instead)"
        );
    }
    anyhow::ensure!(
        !(lockstep && cfg.mavlink.enabled),
        "the MAVLink bridge needs the real-time clock: an outside vehicle cannot wait for \
         --lockstep (give --time-scale instead)"
    );
    anyhow::ensure!(
        cfg.mission.scenario.exists(),
        "scenario {} not found",
        cfg.mission.scenario.display()
    );
    check_model(&cfg)?;
    let live_wait = match a.live_wait {
        Some(s) if s.is_finite() && (0.0..=86_400.0).contains(&s) => {
            Some(std::time::Duration::from_secs_f64(s))
        }
        Some(s) => anyhow::bail!("--live-wait must be a number of seconds in [0, 86400], got {s}"),
        None => None,
    };
    let mut faults = cfg.injected_faults(&a.config.display().to_string())?;
    for f in &a.fault {
        faults.push(parse_fault_arg(f)?);
    }
    if !a.no_build
        && cfg.binaries.build_with_cargo
        && runner::build_services_with_cargo(cfg.mavlink.enabled, cfg.ros2.enabled)?
    {
        tracing::info!("service binaries built with cargo");
    }
    let bin_dir = runner::binary_dir(&cfg);
    let opts = RunOptions {
        config: cfg,
        lockstep,
        record: a.record,
        run_dir: a.run_dir,
        faults,
        progress: true,
        build: !a.no_build,
        external: a.external_services,
        live: a.live,
        live_wait,
    };
    let summary = runner::run(opts).context("running the mission")?;
    print!("{}", runner::summary_text(&summary));
    if !a.no_figures
        && let Some(rec) = &summary.recording
    {
        {
            let lab = bin_dir.join("uuv-lab");
            if lab.exists() {
                let st = std::process::Command::new(&lab)
                    .args(["plot", "--recording"])
                    .arg(rec)
                    .arg("--out")
                    .arg(&summary.run_dir)
                    .status();
                match st {
                    Ok(s) if s.success() => {
                        println!("figures:          {}", summary.run_dir.display())
                    }
                    _ => eprintln!("warning: uuv-lab plot failed; the recording is complete"),
                }
            } else {
                println!(
                    "figures:          uuv-lab plot --recording {} --out {}",
                    rec.display(),
                    summary.run_dir.display()
                );
            }
        }
    }
    if !summary.leftovers.is_empty() {
        eprintln!("warning: files of the run left behind: {:?}", summary.leftovers);
    }
    Ok(match summary.outcome {
        Outcome::Interrupted => ExitCode::from(2),
        Outcome::Aborted(_) => ExitCode::from(3),
        _ => ExitCode::SUCCESS,
    })
}

fn replay(a: ReplayArgs) -> anyhow::Result<ExitCode> {
    use uuv_supervisor::live::{DEFAULT_ADDR, LiveServer};
    use uuv_supervisor::replay::{Outputs, ReplayOptions, replay};
    anyhow::ensure!(
        a.speed.is_finite() && a.speed > 0.0,
        "--speed must be a positive finite number, got {}",
        a.speed
    );
    anyhow::ensure!(a.recording.is_file(), "recording {} not found", a.recording.display());
    let delay = a.delay.unwrap_or(if a.ros2 { 2.0 } else { 0.0 });
    anyhow::ensure!(
        delay.is_finite() && (0.0..=600.0).contains(&delay),
        "--delay must be 0 to 600 seconds, got {delay}"
    );
    let on_bus = a.ros2 || a.bus;
    let mut bus = if on_bus {
        let cfg = load_config(&a.config)
            .with_context(|| format!("loading the runtime config {}", a.config.display()))?;
        if a.ros2
            && !a.no_build
            && cfg.binaries.build_with_cargo
            && runner::build_services_with_cargo(false, true)?
        {
            tracing::info!("service binaries built with cargo");
        }
        let logs =
            cfg.mission.runs_dir.join(format!("replay-{}", runner::utc_stamp())).join("logs");
        let b = uuv_supervisor::replay_bus::ReplayBus::open(&cfg, a.ros2, &logs)
            .context("opening the replay's bus")?;
        // first, in a run's form, for a Python reader's `--run-line "$(head -1 ...)"`
        println!("{}", b.run_line(&a.recording));
        if a.ros2 {
            println!(
                "ROS 2: domain {} topics {} {} {} (log {})",
                cfg.ros2.domain_id,
                cfg.ros2.scan_topic,
                cfg.ros2.odom_topic,
                cfg.ros2.cmd_topic,
                logs.join("ros2.log").display()
            );
        }
        Some(b)
    } else {
        None
    };
    let mut server = match (a.live, on_bus || a.mavlink.is_some()) {
        (None, true) => None,
        (addr, _) => {
            let addr = match addr {
                Some(x) => x,
                None => parse_live_addr(DEFAULT_ADDR).map_err(anyhow::Error::msg)?,
            };
            let s = LiveServer::start_low_priority(addr).context("starting the live view")?;
            println!("live view: ws://{} (Foxglove: Open connection)", s.local_addr());
            Some(s)
        }
    };
    let mut stream = match &a.mavlink {
        Some(addr) => {
            let origin = uuv_mavlink::frames::GeoOrigin::from_degrees(a.origin.0, a.origin.1)
                .context("--origin")?;
            let s = uuv_mavlink::telemetry::VehicleStream::open(addr, a.system_id, origin)
                .with_context(|| format!("opening the MAVLink link {addr}"))?;
            println!("MAVLink: the vehicle as system {} to {addr}", a.system_id);
            Some(s)
        }
        None => None,
    };
    std::thread::sleep(std::time::Duration::from_secs_f64(delay));
    let wait = (server.is_some() && !a.no_wait).then(|| std::time::Duration::from_secs(600));
    if wait.is_some() {
        println!("waiting for a client to subscribe (--no-wait starts at once)");
    }
    let opts = ReplayOptions { speed: a.speed, wait_for_client: wait };
    let mut out = Outputs { live: server.as_mut(), bus: bus.as_mut(), mavlink: stream.as_mut() };
    let r = replay(&a.recording, &mut out, &opts)
        .with_context(|| format!("replaying {}", a.recording.display()))?;
    println!(
        "replayed {} messages on {} channels: {:.1} s simulated in {:.1} s",
        r.messages, r.channels, r.sim_s, r.wall_s
    );
    std::thread::sleep(std::time::Duration::from_millis(200));
    if let Some(b) = bus {
        let br = b
            .finish(r.last_cycle, std::time::Duration::from_secs(5))
            .context("ending the replay's bus")?;
        println!("bus: {} messages published", br.published);
        if let Some(f) = br.ros2_failure {
            anyhow::bail!("the ROS 2 bridge failed: {f} (its log has the details)");
        }
    }
    if let Some(s) = &stream {
        let (states, skipped, (sent, failed)) = s.counts();
        println!(
            "MAVLink: {states} states streamed ({skipped} skipped, {sent} messages sent, {failed} sends failed)"
        );
    }
    if let Some(mut s) = server {
        s.stop();
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let r = match cli.command {
        Cmd::Run(a) => run(a),
        Cmd::Replay(a) => replay(a),
        Cmd::Soak(a) => soak(a),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", shared_types::ipc::error_line(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}
