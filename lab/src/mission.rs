//! The in-process mission loop: world -> sonar -> policy -> controller -> dynamics, exactly in
//! the order of the decision cycle of `CONTRACTS.md` (the single source of truth shared with the
//! multi-process runtime, whose lockstep run must reproduce [`run_mission`] bit for bit).
//!
//! For decision `k` at simulated time `t_k = k * DECISION_PERIOD_S`:
//! 1. `world.set_time(t_k)`;
//! 2. `world.status(x, y, hull_radius)`: the mission ends on collision, leaving the map or
//!    reaching the target (in that priority), then on timeout (`t_k >= time_limit_s`);
//! 3. `sonar.scan(&world, pose_k, k, &mut ranges)`;
//! 4. `policy.decide(obs, world)` -> heading setpoint `psi_k + yaw_delta`, speed setpoint
//!    `speed_mps` (a non-finite command is replaced by the controller's fail-safe setpoint);
//! 5. ten controller ticks of 0.1 s: `controller.update` then `uuv_dynamics::integrate`, then
//!    `world.set_time(t_k + (j + 1) * 0.1)` and a status check at the new state, so a collision
//!    between decisions ends the mission at the tick where it happens.
//!
//! The time limit is the scenario's `time_limit_s` (600 s unless the scenario file says
//! otherwise); a mission that reaches it without another outcome is a [`Outcome::Timeout`].
//! Only `decision_ns` (wall time of `decide`) differs between two runs of the same inputs;
//! [`MissionResult::same_trajectory`] compares everything else bit for bit.

use std::io::{self, Write};
use std::path::Path;
use std::time::Instant;

use shared_types::{
    BEAM_COUNT, CONTROL_RATE_HZ, CONTROL_TICKS_PER_DECISION, DECISION_PERIOD_S, MAX_RANGE_M,
    PolicyKind, Pose,
};
use uuv_control::{ControllerConfig, HeadingSpeedController, Setpoint};
use uuv_dynamics::{State, VehicleParams};
use uuv_inference::policy::{Command, Observation, Policy};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::scenario::Scenario;
use uuv_sonar::world::{Status, World};

/// A policy as the lab runs it: it sees the observation (what the vehicle's sensors give) and,
/// for privileged planners such as the expert, the world itself.
pub trait MissionPolicy: Send {
    /// Which kind of policy this is (recorded in traces and runtime messages).
    fn kind(&self) -> PolicyKind;
    /// Forgets everything from a previous mission; called once before the first decision.
    fn reset(&mut self);
    /// Decides the command for this cycle. The world is at time `obs.time_s`.
    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command;
    /// Tells the policy the vehicle's full state right before [`MissionPolicy::decide`]
    /// (privileged: sway and yaw rate are not in the observation). Ignored by default.
    fn observe_state(&mut self, _state: &State) {}
}

/// Makes any sensor-only [`uuv_inference::policy::Policy`] (the CNN, the classical policies)
/// a [`MissionPolicy`] that ignores the world.
#[derive(Debug, Clone)]
pub struct SensorOnly<P>(pub P);

impl<P: Policy> MissionPolicy for SensorOnly<P> {
    fn kind(&self) -> PolicyKind {
        self.0.kind()
    }
    fn reset(&mut self) {
        self.0.reset();
    }
    fn decide(&mut self, obs: &Observation<'_>, _world: &World) -> Command {
        self.0.decide(obs)
    }
}

/// A boxed [`Policy`] as a [`Policy`] (so `SensorOnly(DynPolicy(boxed))` works for the
/// classical policies chosen by name at run time).
pub struct DynPolicy(pub Box<dyn Policy>);

impl std::fmt::Debug for DynPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DynPolicy({:?})", self.0.kind())
    }
}

impl Policy for DynPolicy {
    fn kind(&self) -> PolicyKind {
        self.0.kind()
    }
    fn reset(&mut self) {
        self.0.reset();
    }
    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        self.0.decide(obs)
    }
    fn rejected_inputs(&self) -> u64 {
        self.0.rejected_inputs()
    }
}

impl MissionPolicy for Box<dyn MissionPolicy> {
    fn kind(&self) -> PolicyKind {
        (**self).kind()
    }
    fn reset(&mut self) {
        (**self).reset();
    }
    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        (**self).decide(obs, world)
    }
    fn observe_state(&mut self, state: &State) {
        (**self).observe_state(state);
    }
}

/// Everything a mission needs besides the policy.
#[derive(Debug, Clone)]
pub struct MissionSetup {
    /// The scenario (map, start, target, obstacles, time limit).
    pub scenario: Scenario,
    /// The vehicle model.
    pub vehicle: VehicleParams,
    /// The heading/speed controller's configuration.
    pub control: ControllerConfig,
    /// The sonar model's configuration (noise off by default).
    pub sonar: SonarConfig,
    /// Seed of the sonar noise (unused when noise is off).
    pub sonar_seed: u64,
}

/// How a mission ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Outcome {
    /// The vehicle's centre came within the target radius.
    Reached,
    /// The hull touched an obstacle.
    Collision,
    /// The vehicle left the map.
    OutOfMap,
    /// The scenario's time limit passed without another outcome.
    Timeout,
}

impl Outcome {
    /// Lower-case name used in CSV, JSON and summaries (`reached`, `collision`, `out_of_map`,
    /// `timeout`).
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Reached => "reached",
            Outcome::Collision => "collision",
            Outcome::OutOfMap => "out_of_map",
            Outcome::Timeout => "timeout",
        }
    }

    /// The outcome a status reports, if any: collision first, then out of map, then reached.
    pub fn from_status(status: &Status) -> Option<Outcome> {
        if status.collision {
            Some(Outcome::Collision)
        } else if status.out_of_map {
            Some(Outcome::OutOfMap)
        } else if status.target_reached {
            Some(Outcome::Reached)
        } else {
            None
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One decision of a mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceStep {
    /// Decision cycle `k`.
    pub cycle: u64,
    /// Simulated time of the decision, seconds.
    pub time_s: f64,
    /// Vehicle state at the decision.
    pub state: State,
    /// The command executed for this cycle (after the fail-safe substitution of a non-finite
    /// command).
    pub command: Command,
    /// Clearance between hull and the closest obstacle at the decision, metres.
    pub clearance_m: f64,
    /// Distance to the target centre at the decision, metres.
    pub target_distance_m: f64,
    /// Wall time of the policy's `decide` call, nanoseconds.
    pub decision_ns: u64,
    /// The sonar scan the policy saw, metres.
    pub ranges_m: [f32; BEAM_COUNT],
}

/// The result of one mission.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionResult {
    /// How it ended.
    pub outcome: Outcome,
    /// One entry per decision taken.
    pub steps: Vec<TraceStep>,
    /// State when the mission ended.
    pub final_state: State,
    /// Distance travelled, summed over the 10 Hz ticks, metres.
    pub path_length_m: f64,
    /// Smallest clearance seen at any status check, metres (negative or zero on collision).
    pub min_clearance_m: f64,
    /// Simulated time at the end, seconds.
    pub duration_s: f64,
}

impl MissionResult {
    /// Whether two results describe the same mission bit for bit, ignoring only the wall-clock
    /// `decision_ns`.
    pub fn same_trajectory(&self, other: &MissionResult) -> bool {
        fn st(a: &State, b: &State) -> bool {
            [a.x, a.y, a.psi, a.u, a.v, a.r].map(f64::to_bits)
                == [b.x, b.y, b.psi, b.u, b.v, b.r].map(f64::to_bits)
        }
        self.outcome == other.outcome
            && st(&self.final_state, &other.final_state)
            && self.path_length_m.to_bits() == other.path_length_m.to_bits()
            && self.min_clearance_m.to_bits() == other.min_clearance_m.to_bits()
            && self.duration_s.to_bits() == other.duration_s.to_bits()
            && self.steps.len() == other.steps.len()
            && self.steps.iter().zip(&other.steps).all(|(a, b)| {
                a.cycle == b.cycle
                    && a.time_s.to_bits() == b.time_s.to_bits()
                    && st(&a.state, &b.state)
                    && a.command.yaw_delta_rad.to_bits() == b.command.yaw_delta_rad.to_bits()
                    && a.command.speed_mps.to_bits() == b.command.speed_mps.to_bits()
                    && a.clearance_m.to_bits() == b.clearance_m.to_bits()
                    && a.target_distance_m.to_bits() == b.target_distance_m.to_bits()
                    && a.ranges_m.map(f32::to_bits) == b.ranges_m.map(f32::to_bits)
            })
    }

    /// Smoothness and cost figures of the mission (see [`MissionMetrics`]).
    pub fn metrics(&self) -> MissionMetrics {
        MissionMetrics::of(self)
    }
}

/// Yaw-change threshold below which a command counts as "straight" when counting reversals,
/// radians (0.5 deg).
pub const REVERSAL_DEADBAND_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// Summary figures of one mission, as reported by `uuv-lab mission` and the expert sweep.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MissionMetrics {
    /// Outcome name (`reached`, ...).
    pub outcome: &'static str,
    /// Distance travelled, metres.
    pub path_length_m: f64,
    /// Simulated duration, seconds.
    pub duration_s: f64,
    /// Smallest clearance, metres.
    pub min_clearance_m: f64,
    /// Mean of |commanded yaw change| over the decisions, degrees.
    pub mean_abs_yaw_delta_deg: f64,
    /// Largest |commanded yaw change|, degrees.
    pub max_abs_yaw_delta_deg: f64,
    /// Sign reversals of the commanded yaw change (ignoring |yaw| below
    /// [`REVERSAL_DEADBAND_RAD`]), per kilometre of path.
    pub yaw_reversals_per_km: f64,
    /// Mean wall time of one decision, microseconds.
    pub mean_decision_us: f64,
    /// Number of decisions.
    pub decisions: usize,
}

impl MissionMetrics {
    /// Computes the metrics of a mission result.
    pub fn of(r: &MissionResult) -> MissionMetrics {
        let n = r.steps.len();
        let mut sum_abs = 0.0;
        let mut max_abs: f64 = 0.0;
        let mut sum_ns = 0u128;
        let mut reversals = 0usize;
        let mut last_sign = 0.0f64;
        for s in &r.steps {
            let y = s.command.yaw_delta_rad;
            sum_abs += y.abs();
            max_abs = max_abs.max(y.abs());
            sum_ns += s.decision_ns as u128;
            if y.abs() > REVERSAL_DEADBAND_RAD {
                let sign = y.signum();
                if last_sign != 0.0 && sign != last_sign {
                    reversals += 1;
                }
                last_sign = sign;
            }
        }
        let nf = n.max(1) as f64;
        MissionMetrics {
            outcome: r.outcome.as_str(),
            path_length_m: r.path_length_m,
            duration_s: r.duration_s,
            min_clearance_m: r.min_clearance_m,
            mean_abs_yaw_delta_deg: (sum_abs / nf).to_degrees(),
            max_abs_yaw_delta_deg: max_abs.to_degrees(),
            yaw_reversals_per_km: if r.path_length_m > 0.0 {
                reversals as f64 / (r.path_length_m / 1000.0)
            } else {
                0.0
            },
            mean_decision_us: sum_ns as f64 / nf / 1000.0,
            decisions: n,
        }
    }
}

/// What a [`run_mission_with_hook`] callback sees at each decision, after the policy decided
/// and before the controller runs (the world is still at `obs.time_s`).
#[derive(Debug)]
pub struct DecisionContext<'a> {
    /// The observation the policy saw.
    pub obs: &'a Observation<'a>,
    /// The world at the decision time.
    pub world: &'a World,
    /// The vehicle's full state at the decision.
    pub state: &'a State,
    /// The world status at the decision.
    pub status: &'a Status,
    /// The command that will be executed.
    pub command: Command,
}

/// Runs one mission to its end; see the module documentation for the exact cycle.
pub fn run_mission(setup: &MissionSetup, policy: &mut dyn MissionPolicy) -> MissionResult {
    run_mission_with_hook(setup, policy, &mut |_| {})
}

/// The vehicle's initial state for a scenario: start pose, surge at the start speed, at rest
/// otherwise.
pub fn initial_state(scenario: &Scenario) -> State {
    let st = &scenario.start;
    State::at_start(st.x_m, st.y_m, st.heading_deg, st.speed_mps)
}

/// The pose part of a dynamics state.
pub fn pose_of(s: &State) -> Pose {
    Pose { x_m: s.x, y_m: s.y, psi_rad: s.psi }
}

/// [`run_mission`] with a callback at each decision (dataset generation labels the visited
/// states with the expert from it).
pub fn run_mission_with_hook(
    setup: &MissionSetup,
    policy: &mut dyn MissionPolicy,
    hook: &mut dyn FnMut(&DecisionContext<'_>),
) -> MissionResult {
    let scenario = &setup.scenario;
    let vehicle = &setup.vehicle;
    let hull = vehicle.hull_radius_m;
    let mut world = World::new(scenario);
    let sonar = Sonar::new(setup.sonar, setup.sonar_seed);
    let mut controller = HeadingSpeedController::new(&setup.control, vehicle);
    controller.reset();
    policy.reset();

    let tick_dt = 1.0 / CONTROL_RATE_HZ;
    let time_limit = scenario.time_limit_s;
    let max_steps = if time_limit.is_finite() && time_limit > 0.0 {
        (time_limit / DECISION_PERIOD_S).ceil() as usize + 1
    } else {
        1
    };
    let mut steps = Vec::with_capacity(max_steps);
    let mut state = initial_state(scenario);
    let mut ranges = [MAX_RANGE_M; BEAM_COUNT];
    let mut path_length = 0.0;
    let mut min_clearance = f64::INFINITY;
    let mut last_setpoint: Option<Setpoint> = None;
    let mut misses = 0u32;
    let target = (scenario.target.x_m, scenario.target.y_m);

    let mut k: u64 = 0;
    let (outcome, end_time) = 'mission: loop {
        let t_k = k as f64 * DECISION_PERIOD_S;
        // 1-2. move the world, check the status.
        world.set_time(t_k);
        let status = world.status(state.x, state.y, hull);
        min_clearance = min_clearance.min(status.clearance_m);
        if let Some(o) = Outcome::from_status(&status) {
            break 'mission (o, t_k);
        }
        if t_k >= time_limit || time_limit.is_nan() {
            break 'mission (Outcome::Timeout, t_k);
        }
        // 3. scan.
        let pose = pose_of(&state);
        sonar.scan(&world, pose, k, &mut ranges);
        // 4. decide.
        let obs = Observation {
            cycle: k,
            time_s: t_k,
            pose,
            speed_mps: state.u,
            ranges_m: &ranges,
            target_x_m: target.0,
            target_y_m: target.1,
        };
        policy.observe_state(&state);
        let started = Instant::now();
        let mut command = policy.decide(&obs, &world);
        let decision_ns = started.elapsed().as_nanos() as u64;
        let setpoint = if command.yaw_delta_rad.is_finite() && command.speed_mps.is_finite() {
            misses = 0;
            Setpoint {
                heading_rad: state.psi + command.yaw_delta_rad,
                speed_mps: command.speed_mps,
            }
        } else {
            misses += 1;
            let sp = controller.fail_safe_setpoint(&state, last_setpoint.as_ref(), misses);
            command =
                Command { yaw_delta_rad: sp.heading_rad - state.psi, speed_mps: sp.speed_mps };
            sp
        };
        last_setpoint = Some(setpoint);
        hook(&DecisionContext {
            obs: &obs,
            world: &world,
            state: &state,
            status: &status,
            command,
        });
        steps.push(TraceStep {
            cycle: k,
            time_s: t_k,
            state,
            command,
            clearance_m: status.clearance_m,
            target_distance_m: status.target_distance_m,
            decision_ns,
            ranges_m: ranges,
        });
        // 5. controller ticks.
        for j in 0..CONTROL_TICKS_PER_DECISION {
            let thrust = controller.update(&state, &setpoint);
            let next = uuv_dynamics::integrate(vehicle, &state, thrust, tick_dt);
            path_length += (next.x - state.x).hypot(next.y - state.y);
            state = next;
            let t = t_k + (j + 1) as f64 * tick_dt;
            world.set_time(t);
            let status = world.status(state.x, state.y, hull);
            min_clearance = min_clearance.min(status.clearance_m);
            if let Some(o) = Outcome::from_status(&status) {
                break 'mission (o, t);
            }
        }
        k += 1;
    };

    MissionResult {
        outcome,
        steps,
        final_state: state,
        path_length_m: path_length,
        min_clearance_m: min_clearance,
        duration_s: end_time,
    }
}

/// Header of the trace CSV written by [`write_trace_csv`]; `docs/expert.md` and
/// `uuv-lab mission --help` describe each column.
pub const TRACE_CSV_HEADER: &str = "cycle,time_s,x_m,y_m,psi_rad,u_mps,v_mps,r_radps,\
yaw_delta_rad,speed_cmd_mps,heading_setpoint_rad,clearance_m,target_distance_m,\
min_range_m,decision_ns";

/// Writes one CSV row per decision (columns: [`TRACE_CSV_HEADER`]); `min_range_m` is the
/// shortest of the 80 sonar ranges (120 = nothing seen).
pub fn write_trace_csv(result: &MissionResult, path: &Path) -> io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut w = io::BufWriter::new(file);
    writeln!(w, "{TRACE_CSV_HEADER}")?;
    for s in &result.steps {
        let min_range = s.ranges_m.iter().copied().fold(f32::INFINITY, f32::min);
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.cycle,
            s.time_s,
            s.state.x,
            s.state.y,
            s.state.psi,
            s.state.u,
            s.state.v,
            s.state.r,
            s.command.yaw_delta_rad,
            s.command.speed_mps,
            s.state.psi + s.command.yaw_delta_rad,
            s.clearance_m,
            s.target_distance_m,
            min_range,
            s.decision_ns
        )?;
    }
    w.flush()
}

/// Runs `policy_for`-made policies on many scenarios in parallel (rayon, one mission per task)
/// and returns the results in input order. `policy_for(i)` builds a fresh policy for scenario
/// `i`.
pub fn run_many<F>(base: &MissionSetup, scenarios: &[Scenario], policy_for: F) -> Vec<MissionResult>
where
    F: Fn(usize) -> Box<dyn MissionPolicy> + Sync,
{
    use rayon::prelude::*;
    scenarios
        .par_iter()
        .enumerate()
        .map(|(i, sc)| {
            let setup = MissionSetup { scenario: sc.clone(), ..base.clone() };
            let mut p = policy_for(i);
            run_mission(&setup, &mut p)
        })
        .collect()
}

/// Flies every labelled policy once on the same setup (in order, one after the other), as the
/// paper's Figures 5 and 6 compare two policies on one environment.
pub fn run_policies(
    setup: &MissionSetup,
    policies: Vec<(String, Box<dyn MissionPolicy>)>,
) -> Vec<(String, MissionResult)> {
    policies
        .into_iter()
        .map(|(label, mut p)| {
            let r = run_mission(setup, &mut p);
            (label, r)
        })
        .collect()
}

/// Colours of successive missions in [`write_mission_png`].
const SERIES_COLORS: [(u8, u8, u8); 5] =
    [(200, 20, 120), (30, 90, 200), (20, 150, 60), (120, 60, 170), (230, 130, 0)];

/// Draws the missions' tracks over the scenario's map (obstacles at t = 0 with velocity
/// arrows) and their commanded yaw change against time, like the paper's Figures 5-7.
pub fn write_mission_png(
    path: &Path,
    scenario: &Scenario,
    missions: &[(&str, &MissionResult)],
    caption: &str,
) -> Result<(), crate::figures::FigureError> {
    let world = World::new(scenario);
    let series: Vec<crate::figures::MissionSeries> = missions
        .iter()
        .enumerate()
        .map(|(i, (label, r))| {
            let (cr, cg, cb) = SERIES_COLORS[i % SERIES_COLORS.len()];
            let mut track: Vec<(f64, f64)> =
                r.steps.iter().map(|s| (s.state.x, s.state.y)).collect();
            track.push((r.final_state.x, r.final_state.y));
            crate::figures::MissionSeries {
                label: format!("{label} ({})", r.outcome),
                color: plotters::style::RGBColor(cr, cg, cb),
                track,
                yaw_deg: r
                    .steps
                    .iter()
                    .map(|s| (s.time_s, s.command.yaw_delta_rad.to_degrees()))
                    .collect(),
            }
        })
        .collect();
    crate::figures::mission_png(path, &world, &series, caption)
}
