//! `uuv-supervisor soak`: missions back to back through the real process set, with a restart
//! injected into one service per mission, while a sampler thread records the resident memory,
//! open file descriptors and threads of every process of the set (the supervisor itself and
//! each child, by pid) and the shared-memory files of its runs, every sample interval.
//!
//! After each mission its recording is read back and counted ([`crate::census`]): nothing
//! lost, nothing duplicated. At the end every (process role, resource) series gets a trend: the
//! least-squares slope within each process in each mission (its samples centred on their own
//! mean, so a restart or a new mission's fresh process does not read as a step), without its
//! warm-up and cool-down, in units per 1000 decision cycles; and the supervisor's memory after
//! each mission as a trend of its own, its descriptors and threads and its runs' `/dev/shm`
//! files after each mission, which must not change from mission to mission.
//!
//! Files in the soak folder: `samples.csv` (one row per process per sample), `missions.csv`,
//! `soak.json` (the [`SoakReport`]), `soak.md` (the tables), and each mission's run folder
//! under `missions/` (recording removed after its census unless kept).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use crate::census::{self, Census, RunFacts};
use crate::config::{RuntimeConfig, parse_fault_arg};
use crate::report::{Outcome, RunError, file_err};
use crate::runner::{self, RunOptions};

/// The services a restart is injected into, one per mission in turn.
const RESTART_ROLES: [&str; 5] = ["sonar", "dynamics", "tracker", "inference", "control"];

/// Options of one soak.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// Runtime configuration of every mission (its scenario is replaced in turn).
    pub config: RuntimeConfig,
    /// Scenarios, flown in turn.
    pub scenarios: Vec<PathBuf>,
    /// Missions are started until this many decision cycles have run.
    pub min_cycles: u64,
    /// Inject one `exit` fault per mission (services in turn).
    pub restarts: bool,
    /// Sampling period.
    pub sample_interval: Duration,
    /// Samples of a process younger than this are left out of its trend (start-up).
    pub warmup: Duration,
    /// Soak folder.
    pub out: PathBuf,
    /// Keep every mission's recording (otherwise removed after a clean census).
    pub keep_recordings: bool,
    /// Print one line per mission.
    pub progress: bool,
}

/// One sample of one process.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Seconds since the soak started.
    pub t_s: f64,
    /// Mission index (missions run back to back; the supervisor is also sampled between them).
    pub mission: u32,
    /// Whether the sample was taken while the soak checked the mission's recording (after the
    /// mission, before the next): the soak's own work, left out of the trends.
    pub checking: bool,
    /// Process id.
    pub pid: u32,
    /// `supervisor`, or the service's role (`sonar`, ...).
    pub role: String,
    /// Resident memory, KiB (`VmRSS`).
    pub rss_kib: u64,
    /// Open file descriptors.
    pub fds: u64,
    /// Threads.
    pub threads: u64,
    /// The `/dev/shm` files of this supervisor's runs at the sample (the same for every
    /// process of a sample).
    pub shm_files: u64,
}

/// One mission of the soak.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MissionRow {
    /// Index from 0.
    pub index: u32,
    /// Scenario file (shared with the soak's options: a row allocates nothing, see
    /// [`soak`]).
    #[serde(serialize_with = "serialize_path")]
    pub scenario: Arc<Path>,
    /// Outcome name.
    pub outcome: &'static str,
    /// Decision cycles.
    pub cycles: u64,
    /// The injected restart.
    pub injected: Option<Restart>,
    /// Restarts the supervisor made.
    pub restarts: u32,
    /// Cycle overruns.
    pub overruns: u64,
    /// Inputs rejected by the services.
    pub rejected_inputs: u64,
    /// The recording's census (the count of its exempt cycles, not their list).
    pub census: CensusTally,
    /// Files of the run left after its cleanup.
    pub leftovers: usize,
    /// Wall seconds.
    pub wall_s: f64,
    /// After the mission: the supervisor's resident memory (KiB), descriptors and threads,
    /// and its runs' `/dev/shm` files.
    pub after: [u64; 4],
    /// After the mission: the supervisor's heap in use (KiB, glibc `mallinfo2`: allocated,
    /// not freed), which tells a leak (it grows) from fragmentation (resident memory grows,
    /// this does not); `None` where the C library has no `mallinfo2`.
    pub heap_kib: Option<u64>,
}

/// A restart injected into a mission: the service exits at a cycle and the supervisor
/// restarts it (`ROLE:exit,at_cycle=N`, as `--fault` takes it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Restart {
    /// The service's role.
    pub role: &'static str,
    /// The cycle it exits at.
    pub at_cycle: u64,
}

impl std::fmt::Display for Restart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:exit,at_cycle={}", self.role, self.at_cycle)
    }
}

impl serde::Serialize for Restart {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

fn serialize_path<S: serde::Serializer>(p: &Arc<Path>, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&p.display())
}

/// A mission's [`Census`] as the soak keeps it: the counts, and the lines of whatever was lost
/// or duplicated (none in a clean mission, so a clean row holds no heap memory).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct CensusTally {
    /// Messages in the recording.
    pub messages: u64,
    /// Cycles that ticked.
    pub cycles: u64,
    /// Cycles exempt from completeness (fault cycles and the last cycle).
    pub exempt_cycles: u64,
    /// Health reports checked.
    pub health_reports: u64,
    /// Every missing message or count mismatch, one line each.
    pub lost: Vec<String>,
    /// Every repeated message key, one line each.
    pub duplicated: Vec<String>,
}

impl CensusTally {
    /// Whether nothing was lost or duplicated.
    pub fn clean(&self) -> bool {
        self.lost.is_empty() && self.duplicated.is_empty()
    }
}

impl From<Census> for CensusTally {
    fn from(c: Census) -> Self {
        Self {
            messages: c.messages,
            cycles: c.cycles,
            exempt_cycles: c.exempt_cycles.len() as u64,
            health_reports: c.health_reports,
            lost: c.lost,
            duplicated: c.duplicated,
        }
    }
}

/// Returns the heap's free memory to the system (glibc `malloc_trim`); nothing elsewhere.
fn trim_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free heap memory; it takes no pointers.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// This process's heap bytes in use, KiB (glibc `mallinfo2`: `uordblks + hblkhd`).
pub fn heap_in_use_kib() -> Option<u64> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallinfo2 only reads the allocator's statistics; it takes no pointers.
        let m = unsafe { libc::mallinfo2() };
        Some(((m.uordblks + m.hblkhd) / 1024) as u64)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}

/// The trend of one resource of one role.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Trend {
    /// Role.
    pub role: String,
    /// `rss_kib`, `fds`, `threads` or `shm_files`.
    pub metric: String,
    /// Processes of the role seen.
    pub processes: usize,
    /// Samples used (after warm-up).
    pub samples: usize,
    /// Median, minimum and maximum of those samples.
    pub median: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
    /// Within-process least-squares slope, units per 1000 decision cycles.
    pub slope_per_1000_cycles: f64,
    /// Whether the series is flat: the slope over the whole soak's cycles moves it by less than
    /// 1 % of its median (and by less than one unit for counts).
    pub flat: bool,
}

/// What a soak measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SoakReport {
    /// Decision cycles run.
    pub cycles: u64,
    /// Wall seconds.
    pub wall_s: f64,
    /// Wall seconds per decision cycle (the clock's period).
    pub period_s: f64,
    /// The missions.
    pub missions: Vec<MissionRow>,
    /// One trend per (role, resource).
    pub trends: Vec<Trend>,
    /// Messages checked, lost and duplicated over all missions.
    pub messages: u64,
    /// Lost messages (lines of the missions' censuses).
    pub lost: u64,
    /// Duplicated messages.
    pub duplicated: u64,
    /// Whether every check passed: no message lost or duplicated, no leftovers, every trend
    /// flat (the supervisor's memory between missions included), and the supervisor's
    /// descriptors, threads and its runs' `/dev/shm` files after each mission (from the
    /// second on) unchanged.
    pub passed: bool,
    /// Why not, one line each.
    pub failures: Vec<String>,
    /// `GLIBC_TUNABLES` of the soak's process (the allocator's caches change what its heap
    /// and resident memory read; docs/security.md, "Soak"), empty when unset.
    pub glibc_tunables: String,
}

/// Resource figures of one process from `/proc`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcFigures {
    /// Resident memory, KiB.
    pub rss_kib: u64,
    /// Open file descriptors.
    pub fds: u64,
    /// Threads.
    pub threads: u64,
}

/// Reads `VmRSS`, `Threads` and the descriptor count of `pid`; `None` when the process is gone.
pub fn proc_figures(pid: u32) -> Option<ProcFigures> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse::<u64>().ok())
    };
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some(ProcFigures { rss_kib: field("VmRSS:")?, fds, threads: field("Threads:")? })
}

/// The children of `parent` with their command names (`/proc/*/stat`).
pub fn children_of(parent: u32) -> Vec<(u32, String)> {
    let Ok(dir) = std::fs::read_dir("/proc") else { return Vec::new() };
    let mut out = Vec::new();
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // "pid (comm) state ppid ...": the name may hold spaces and parentheses.
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else { continue };
        let comm = stat[open + 1..close].to_string();
        let mut rest = stat[close + 1..].split_whitespace();
        if rest.nth(1).and_then(|p| p.parse::<u32>().ok()) == Some(parent) {
            out.push((pid, comm));
        }
    }
    out.sort();
    out
}

/// The files in `/dev/shm` of the runs of supervisor `pid` (iceoryx2's segments there are
/// named `uuv<run id>_...`, and a run id ends in `-<supervisor pid>`): other runs of the same
/// user (tests, another supervisor) are not counted.
pub fn run_shm_files(pid: u32) -> u64 {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else { return 0 };
    let tag = format!("-{pid}_");
    dir.flatten()
        .filter(|e| {
            e.file_name().to_str().is_some_and(|n| n.starts_with("uuv") && n.contains(&tag))
        })
        .count() as u64
}

/// The role of a child from its command name (`uuv-sonar` -> `sonar`).
fn role_of(comm: &str) -> String {
    comm.strip_prefix("uuv-").unwrap_or(comm).to_string()
}

/// Samples the supervisor (this process) and its children until told to stop.
struct Sampler {
    stop: crossbeam::channel::Sender<()>,
    thread: std::thread::JoinHandle<Result<(), RunError>>,
    mission: Arc<AtomicU32>,
    /// Held while a sample is taken: the sampler's own open `/proc` directories must not be
    /// counted in the supervisor's descriptors measured after a mission.
    busy: Arc<std::sync::Mutex<()>>,
}

impl Sampler {
    /// Starts sampling into `csv` (`samples.csv`). Rows go to the file as they are taken,
    /// through a fixed buffer: the sampler's own memory stays constant, so it does not read
    /// as growth of the supervisor it shares a process with.
    fn start(interval: Duration, t0: Instant, csv: &Path) -> Result<Self, RunError> {
        let file = std::fs::File::create(csv).map_err(io_err(csv))?;
        let mut w = std::io::BufWriter::new(file);
        writeln!(w, "{SAMPLES_HEADER}").map_err(io_err(csv))?;
        let (stop, stopped) = crossbeam::channel::bounded::<()>(1);
        let mission = Arc::new(AtomicU32::new(0));
        let busy = Arc::new(std::sync::Mutex::new(()));
        let (m, b, path) = (mission.clone(), busy.clone(), csv.to_path_buf());
        let thread = std::thread::spawn(move || -> Result<(), RunError> {
            let me = std::process::id();
            let mut procs: Vec<(u32, String)> = Vec::with_capacity(16);
            loop {
                let guard = b.lock().unwrap_or_else(|e| e.into_inner());
                let t_s = t0.elapsed().as_secs_f64();
                let tag = m.load(Ordering::Relaxed);
                let (mission, checking) = (tag & !CHECKING, u8::from(tag & CHECKING != 0));
                let shm_files = run_shm_files(me);
                procs.clear();
                procs.push((me, "supervisor".to_string()));
                procs.extend(children_of(me).into_iter().map(|(p, c)| (p, role_of(&c))));
                for (pid, role) in &procs {
                    if let Some(f) = proc_figures(*pid) {
                        writeln!(
                            w,
                            "{t_s:.3},{mission},{checking},{pid},{role},{},{},{},{shm_files}",
                            f.rss_kib, f.fds, f.threads
                        )
                        .map_err(io_err(&path))?;
                    }
                }
                drop(guard);
                // Sleeps on the channel: a stop ends the wait at once, nothing polls.
                match stopped.recv_timeout(interval) {
                    Err(crossbeam::channel::RecvTimeoutError::Timeout) => {}
                    _ => return w.flush().map_err(io_err(&path)),
                }
            }
        });
        Ok(Self { stop, thread, mission, busy })
    }

    fn finish(self) -> Result<(), RunError> {
        let _ = self.stop.send(());
        self.thread
            .join()
            .unwrap_or_else(|_| Err(RunError::WaitSet("the soak sampler panicked".into())))
    }
}

/// The header of `samples.csv`.
pub const SAMPLES_HEADER: &str = "t_s,mission,checking,pid,role,rss_kib,fds,threads,shm_files";

/// The bit of the sampler's mission tag set while the soak checks a recording.
const CHECKING: u32 = 1 << 31;

/// Reads a soak's `samples.csv`; a malformed row is an error naming the file and line.
pub fn read_samples(path: &Path) -> Result<Vec<Sample>, RunError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut lines = text.lines();
    if lines.next() != Some(SAMPLES_HEADER) {
        return Err(file_err(path, format!("the first line is not {SAMPLES_HEADER:?}")));
    }
    let mut out = Vec::new();
    for (i, l) in lines.enumerate() {
        let bad = || file_err(path, format!("line {}: {l:?} is not a sample row", i + 2));
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != 9 {
            return Err(bad());
        }
        let int = |k: usize| f[k].parse::<u64>().map_err(|_| bad());
        out.push(Sample {
            t_s: f[0].parse::<f64>().ok().filter(|t| t.is_finite()).ok_or_else(bad)?,
            mission: int(1)? as u32,
            checking: int(2)? != 0,
            pid: int(3)? as u32,
            role: f[4].to_string(),
            rss_kib: int(5)?,
            fds: int(6)?,
            threads: int(7)?,
            shm_files: int(8)?,
        });
    }
    Ok(out)
}

/// The value of one resource in a sample.
fn metric(s: &Sample, name: &str) -> f64 {
    match name {
        "rss_kib" => s.rss_kib as f64,
        "fds" => s.fds as f64,
        "threads" => s.threads as f64,
        _ => s.shm_files as f64,
    }
}

/// The resources a trend is computed for.
pub const METRICS: [&str; 4] = ["rss_kib", "fds", "threads", "shm_files"];

/// Within-process least-squares slope of `y` over `x` (per second): each group's points are
/// centred on their own means, so level differences between groups do not count. `None` with
/// fewer than two distinct times.
pub fn within_slope(groups: &[Vec<(f64, f64)>]) -> Option<f64> {
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for g in groups.iter().filter(|g| g.len() >= 2) {
        let n = g.len() as f64;
        let mx = g.iter().map(|p| p.0).sum::<f64>() / n;
        let my = g.iter().map(|p| p.1).sum::<f64>() / n;
        for &(x, y) in g {
            sxy += (x - mx) * (y - my);
            sxx += (x - mx) * (x - mx);
        }
    }
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Samples of a process (in one mission) closer than this to its last sample are left out of
/// its trend: the stop at a mission's end closes the services' ports and frees their memory.
pub const COOL_DOWN_S: f64 = 1.0;

/// The trends of every (role, resource) from the samples: the unit is one process in one
/// mission (the supervisor lives through the whole soak but starts every mission afresh; its
/// growth from mission to mission is [`between_missions`]), cut into segments at every
/// process start in its mission (a restart), each segment's first `warmup_s` and the
/// process's last [`COOL_DOWN_S`] left out; slopes per 1000 cycles at `period_s` wall seconds per cycle,
/// flat over `cycles`.
pub fn trends(samples: &[Sample], warmup_s: f64, period_s: f64, cycles: u64) -> Vec<Trend> {
    let mut span: BTreeMap<(u32, u32), (f64, f64)> = BTreeMap::new();
    let samples: Vec<&Sample> = samples.iter().filter(|s| !s.checking).collect();
    for s in &samples {
        let e = span.entry((s.pid, s.mission)).or_insert((s.t_s, s.t_s));
        e.0 = e.0.min(s.t_s);
        e.1 = e.1.max(s.t_s);
    }
    // A restart reconnects every process of the run to the new one (the supervisor's ports
    // and its recorder's included): each process start in a mission begins a new segment of
    // every process's series, with a warm-up of its own, and the segments are centred on
    // their own means like separate processes (a step at a restart is not a slope).
    let mut starts: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for (&(_, mission), &(first, _)) in &span {
        starts.entry(mission).or_default().push(first);
    }
    for v in starts.values_mut() {
        v.sort_by(f64::total_cmp);
    }
    // (segment, when it began) of a sample: the number of starts in its mission up to it.
    let segment = |mission: u32, t: f64| {
        let v = &starts[&mission];
        let n = v.partition_point(|&x| x <= t);
        (n, if n == 0 { f64::NEG_INFINITY } else { v[n - 1] })
    };
    let mut roles: Vec<&str> = samples.iter().map(|s| s.role.as_str()).collect();
    roles.sort();
    roles.dedup();
    let mut out = Vec::new();
    for role in roles {
        for name in METRICS {
            // The shared-memory count is the run's, not the process's: one series, over the
            // one process that lives through the whole soak.
            if name == "shm_files" && role != "supervisor" {
                continue;
            }
            let mut by_unit: BTreeMap<(u32, u32, usize), Vec<(f64, f64)>> = BTreeMap::new();
            for s in samples.iter().filter(|s| s.role == role) {
                let (first, last) = span[&(s.pid, s.mission)];
                let (seg, began) = segment(s.mission, s.t_s);
                if s.t_s - first.max(began) >= warmup_s && last - s.t_s >= COOL_DOWN_S {
                    by_unit
                        .entry((s.pid, s.mission, seg))
                        .or_default()
                        .push((s.t_s, metric(s, name)));
                }
            }
            let mut values: Vec<f64> = by_unit.values().flatten().map(|p| p.1).collect();
            if values.is_empty() {
                continue;
            }
            values.sort_by(f64::total_cmp);
            let median = values[values.len() / 2];
            let groups: Vec<Vec<(f64, f64)>> = by_unit.values().cloned().collect();
            let slope = within_slope(&groups).unwrap_or(0.0) * period_s * 1000.0;
            let drift = slope.abs() * cycles as f64 / 1000.0;
            let tolerance =
                if name == "rss_kib" { 0.01 * median } else { 1.0f64.max(0.01 * median) };
            let mut pids: Vec<u32> = by_unit.keys().map(|k| k.0).collect();
            pids.dedup();
            out.push(Trend {
                role: role.to_string(),
                metric: name.to_string(),
                processes: pids.len(),
                samples: values.len(),
                median,
                min: values[0],
                max: values[values.len() - 1],
                slope_per_1000_cycles: slope,
                flat: drift < tolerance,
            });
        }
    }
    out
}

/// The supervisor's resident memory and heap in use after each mission from mission
/// `warmup_missions` on (at least the second: the first round of the scenarios warms it up,
/// each scenario's first mission being the first to reach its code and buffer sizes),
/// against the cycles run so far: role `supervisor (between missions)`, same slope unit and
/// flat rule as [`trends`].
pub fn between_missions(missions: &[MissionRow], cycles: u64, warmup_missions: u32) -> Vec<Trend> {
    let mut out = Vec::new();
    let mut done = 0u64;
    let mut at: Vec<(f64, u64, Option<u64>)> = Vec::new();
    for m in missions {
        done += m.cycles;
        if m.index >= warmup_missions.max(1) {
            at.push((done as f64, m.after[0], m.heap_kib));
        }
    }
    for (name, values) in [
        ("rss_kib", at.iter().map(|a| (a.0, a.1 as f64)).collect::<Vec<_>>()),
        ("heap_kib", at.iter().filter_map(|a| a.2.map(|h| (a.0, h as f64))).collect()),
    ] {
        if values.len() < 2 {
            continue;
        }
        let mut ys: Vec<f64> = values.iter().map(|p| p.1).collect();
        ys.sort_by(f64::total_cmp);
        let slope = within_slope(std::slice::from_ref(&values)).unwrap_or(0.0) * 1000.0;
        // Judged against the process's resident memory: a heap that grows by 1 % of it
        // over the soak is a leak worth finding.
        let rss_median = {
            let mut r: Vec<f64> = at.iter().map(|a| a.1 as f64).collect();
            r.sort_by(f64::total_cmp);
            r[r.len() / 2]
        };
        out.push(Trend {
            role: "supervisor (between missions)".into(),
            metric: name.into(),
            processes: 1,
            samples: values.len(),
            median: ys[ys.len() / 2],
            min: ys[0],
            max: ys[ys.len() - 1],
            slope_per_1000_cycles: slope,
            flat: slope.abs() * cycles as f64 / 1000.0 < 0.01 * rss_median,
        });
    }
    out
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> RunError + '_ {
    move |e| file_err(path, e)
}

/// Runs the soak: missions until `min_cycles`, then the report (also written to the folder).
pub fn soak(opts: &SoakOptions) -> Result<SoakReport, RunError> {
    if opts.scenarios.is_empty() {
        return Err(file_err(&opts.out, "a soak needs at least one scenario"));
    }
    let absolute = std::path::absolute(&opts.out).map_err(io_err(&opts.out))?;
    shared_types::safe_fs::ensure_private_dir(&absolute, "soak folder")
        .map_err(|e| file_err(&opts.out, e))?;
    let t0 = Instant::now();
    let csv = opts.out.join("samples.csv");
    let sampler = Sampler::start(opts.sample_interval, t0, &csv)?;
    // The mission table lives through the soak; its rows are made after each mission's check,
    // when the heap has just shrunk back, so any allocation of theirs would pin a page of
    // its own and read as the supervisor's growth. The table is reserved and made resident
    // here (for missions of 25 cycles on average; beyond that it grows), and a clean row holds
    // no heap memory (shared scenario paths, static names, counts).
    let scenarios: Vec<Arc<Path>> = opts.scenarios.iter().map(|p| Arc::from(p.as_path())).collect();
    let mut missions = Vec::with_capacity((opts.min_cycles / 25).clamp(16, 1 << 16) as usize);
    shared_types::realtime::prefault_spare(&mut missions);
    let mut total = 0u64;
    let mut failure = None;
    while total < opts.min_cycles {
        let i = missions.len() as u32;
        sampler.mission.store(i, Ordering::Relaxed);
        match mission(opts, &scenarios, i, &sampler) {
            Ok(row) => {
                total += row.cycles;
                if opts.progress {
                    println!(
                        "mission {i:>3} {:<24} {:<10} {:>4} cycles  {:<28} census {} ({} messages)  {total}/{} cycles",
                        row.scenario.display().to_string(),
                        row.outcome,
                        row.cycles,
                        row.injected.map_or("no restart".to_string(), |r| r.to_string()),
                        if row.census.clean() { "clean" } else { "FAILED" },
                        row.census.messages,
                        opts.min_cycles
                    );
                }
                let stop = row.cycles == 0 || matches!(row.outcome, "interrupted" | "aborted");
                if stop {
                    failure = Some(format!(
                        "mission {i} ended {} after {} cycles",
                        row.outcome, row.cycles
                    ));
                }
                missions.push(row);
                if stop {
                    break;
                }
            }
            Err(e) => {
                let _ = sampler.finish();
                return Err(e);
            }
        }
    }
    sampler.finish()?;
    let samples = read_samples(&csv)?;
    let period_s = opts.config.period_wall().as_secs_f64();
    let mut trends = trends(&samples, opts.warmup.as_secs_f64(), period_s, total);
    trends.extend(between_missions(&missions, total, scenarios.len() as u32));
    let mut report = SoakReport {
        cycles: total,
        wall_s: t0.elapsed().as_secs_f64(),
        period_s,
        trends,
        messages: missions.iter().map(|m| m.census.messages).sum(),
        lost: missions.iter().map(|m| m.census.lost.len() as u64).sum(),
        duplicated: missions.iter().map(|m| m.census.duplicated.len() as u64).sum(),
        missions,
        passed: false,
        failures: failure.into_iter().collect(),
        glibc_tunables: std::env::var("GLIBC_TUNABLES").unwrap_or_default(),
    };
    judge(&mut report);
    write_report(&opts.out, &report)?;
    Ok(report)
}

/// Fills `passed` and `failures` from the missions and trends.
pub fn judge(r: &mut SoakReport) {
    for m in &r.missions {
        for l in m.census.lost.iter().chain(&m.census.duplicated) {
            r.failures.push(format!("mission {}: {l}", m.index));
        }
        if m.leftovers > 0 {
            r.failures
                .push(format!("mission {}: {} files left after cleanup", m.index, m.leftovers));
        }
    }
    for t in r.trends.iter().filter(|t| !t.flat) {
        r.failures.push(format!(
            "{} {}: slope {:+.3} per 1000 cycles is not flat (median {})",
            t.role, t.metric, t.slope_per_1000_cycles, t.median
        ));
    }
    // From the second mission on (the first one warms the supervisor up), the supervisor's
    // descriptors, threads and its runs' shared-memory files after each mission are equal
    // (its memory after each mission is judged by its trend, `between missions`).
    if let Some(first) = r.missions.get(1).map(|m| m.after) {
        for m in r.missions.iter().skip(2) {
            let names = ["descriptors", "threads", "/dev/shm files"];
            for (k, name) in names.iter().enumerate() {
                if m.after[k + 1] != first[k + 1] {
                    r.failures.push(format!(
                        "after mission {}: the supervisor's {name} {} (after mission 1: {})",
                        m.index,
                        m.after[k + 1],
                        first[k + 1]
                    ));
                }
            }
        }
    }
    r.passed = r.failures.is_empty();
}

/// One mission of the soak and its census.
fn mission(
    opts: &SoakOptions,
    scenarios: &[Arc<Path>],
    i: u32,
    sampler: &Sampler,
) -> Result<MissionRow, RunError> {
    let scenario = scenarios[i as usize % scenarios.len()].clone();
    let mut config = opts.config.clone();
    config.mission.scenario = scenario.to_path_buf();
    let mut faults = config.injected_faults("soak").map_err(|e| file_err(&scenario, e))?;
    let injected = opts.restarts.then(|| Restart {
        role: RESTART_ROLES[i as usize % RESTART_ROLES.len()],
        // Early enough for a short mission (cycles 5..25), different every mission.
        at_cycle: 5 + (i as u64 * 7) % 20,
    });
    if let Some(r) = injected {
        faults.push(parse_fault_arg(&r.to_string()).map_err(|e| file_err(&opts.out, e))?);
    }
    let run_dir = opts.out.join("missions").join(format!("{i:04}"));
    let result = runner::run(RunOptions {
        config,
        lockstep: false,
        record: None,
        run_dir: Some(run_dir.clone()),
        faults,
        progress: false,
        build: false,
        external: false,
        live: None,
        live_wait: None,
    });
    // From here to the next mission the soak checks the recording: its own work, which the
    // samples say so the trends leave it out.
    sampler.mission.store(i | CHECKING, Ordering::Relaxed);
    let summary = result?;
    let recording = run_dir.join("recording.mcap");
    let messages = census::read_recording(&recording).map_err(|e| file_err(&recording, e))?;
    let facts = RunFacts {
        cycles: summary.cycles,
        recorded: summary.recorded,
        dropped: summary.recorder_dropped,
        lost_in_recorder: summary.recording_lost,
        fault_cycles: summary.faults.iter().map(|f| f.cycle).collect(),
    };
    let census = CensusTally::from(census::census(&messages, &facts));
    drop(messages);
    if census.clean() && !opts.keep_recordings {
        shared_types::safe_fs::remove_entries(&run_dir, &|n| n == "recording.mcap");
    }
    // The census's memory is freed; give it back to the system so that what is measured next
    // is the supervisor's own (glibc keeps freed memory otherwise).
    trim_heap();
    let _quiet = sampler.busy.lock().unwrap_or_else(|e| e.into_inner());
    let f =
        proc_figures(std::process::id()).unwrap_or(ProcFigures { rss_kib: 0, fds: 0, threads: 0 });
    let heap_kib = heap_in_use_kib();
    Ok(MissionRow {
        index: i,
        scenario,
        outcome: summary.outcome.name(),
        cycles: summary.cycles,
        injected,
        restarts: summary.restarts.iter().map(|(_, n)| n).sum(),
        overruns: summary.cycle_overruns,
        rejected_inputs: summary.rejected_inputs.iter().map(|(_, n)| n).sum(),
        census,
        leftovers: summary.leftovers.len(),
        wall_s: summary.wall_s,
        after: [f.rss_kib, f.fds, f.threads, run_shm_files(std::process::id())],
        heap_kib,
    })
}

/// `soak.md`: the missions' totals, the trends and the verdict.
pub fn report_markdown(r: &SoakReport) -> String {
    let mut s = String::new();
    let reached = r.missions.iter().filter(|m| m.outcome == Outcome::Reached.name()).count();
    let restarts: u32 = r.missions.iter().map(|m| m.restarts).sum();
    s.push_str(&format!(
        "# Soak: {} decision cycles in {} missions, {:.0} s wall ({:.1} ms per cycle)\n\n",
        r.cycles,
        r.missions.len(),
        r.wall_s,
        r.period_s * 1e3
    ));
    s.push_str(&format!(
        "- missions reached: {reached} of {}; restarts made: {restarts}; cycle overruns: {}\n",
        r.missions.len(),
        r.missions.iter().map(|m| m.overruns).sum::<u64>()
    ));
    s.push_str(&format!(
        "- messages counted against the cycles: {}; lost: {}; duplicated: {}\n",
        r.messages, r.lost, r.duplicated
    ));
    s.push_str(&format!(
        "- allocator: {}\n",
        if r.glibc_tunables.is_empty() {
            "glibc defaults (GLIBC_TUNABLES unset)".to_string()
        } else {
            format!("GLIBC_TUNABLES={}", r.glibc_tunables)
        }
    ));
    s.push_str(&format!("- verdict: {}\n\n", if r.passed { "passed" } else { "FAILED" }));
    s.push_str("| process | resource | processes | samples | median | min | max | slope per 1000 cycles | flat |\n");
    s.push_str("|---|---|---:|---:|---:|---:|---:|---:|---|\n");
    for t in &r.trends {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:+.3} | {} |\n",
            t.role,
            t.metric,
            t.processes,
            t.samples,
            t.median,
            t.min,
            t.max,
            t.slope_per_1000_cycles,
            if t.flat { "yes" } else { "NO" }
        ));
    }
    s.push_str("\n| mission | scenario | outcome | cycles | injected | restarts | overruns | messages | lost | duplicated | supervisor after: RSS KiB / heap KiB / fds / threads | /dev/shm files after |\n");
    s.push_str("|---:|---|---|---:|---|---:|---:|---:|---:|---:|---|---:|\n");
    for m in &r.missions {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} / {} / {} / {} | {} |\n",
            m.index,
            m.scenario.display(),
            m.outcome,
            m.cycles,
            m.injected.map_or("-".to_string(), |r| r.to_string()),
            m.restarts,
            m.overruns,
            m.census.messages,
            m.census.lost.len(),
            m.census.duplicated.len(),
            m.after[0],
            m.heap_kib.map(|h| h.to_string()).unwrap_or_else(|| "-".into()),
            m.after[1],
            m.after[2],
            m.after[3]
        ));
    }
    if !r.failures.is_empty() {
        s.push_str("\n## Failures\n\n");
        for f in &r.failures {
            s.push_str(&format!("- {f}\n"));
        }
    }
    s
}

fn write_report(out: &Path, r: &SoakReport) -> Result<(), RunError> {
    let p = out.join("missions.csv");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&p).map_err(io_err(&p))?);
    writeln!(
        w,
        "mission,scenario,outcome,cycles,injected,restarts,overruns,rejected_inputs,messages,lost,duplicated,leftovers,wall_s,supervisor_rss_kib,supervisor_fds,supervisor_threads,shm_files,supervisor_heap_kib"
    )
    .map_err(io_err(&p))?;
    for m in &r.missions {
        writeln!(
            w,
            "{},{},{},{},\"{}\",{},{},{},{},{},{},{},{:.3},{},{},{},{},{}",
            m.index,
            m.scenario.display(),
            m.outcome,
            m.cycles,
            m.injected.map_or(String::new(), |r| r.to_string()),
            m.restarts,
            m.overruns,
            m.rejected_inputs,
            m.census.messages,
            m.census.lost.len(),
            m.census.duplicated.len(),
            m.leftovers,
            m.wall_s,
            m.after[0],
            m.after[1],
            m.after[2],
            m.after[3],
            m.heap_kib.map(|h| h.to_string()).unwrap_or_default()
        )
        .map_err(io_err(&p))?;
    }
    w.flush().map_err(io_err(&p))?;
    let p = out.join("soak.json");
    std::fs::write(&p, serde_json::to_string_pretty(r).unwrap_or_default()).map_err(io_err(&p))?;
    let p = out.join("soak.md");
    std::fs::write(&p, report_markdown(r)).map_err(io_err(&p))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64, pid: u32, role: &str, rss_kib: u64, fds: u64) -> Sample {
        Sample {
            t_s,
            mission: 0,
            checking: false,
            pid,
            role: role.into(),
            rss_kib,
            fds,
            threads: 3,
            shm_files: 7,
        }
    }

    #[test]
    fn within_slope_ignores_level_steps_between_processes() {
        // Two processes, each flat, at different levels: a pooled fit would see a rise.
        let g =
            vec![vec![(0.0, 100.0), (1.0, 100.0), (2.0, 100.0)], vec![(3.0, 900.0), (4.0, 900.0)]];
        assert_eq!(within_slope(&g), Some(0.0));
        // Each grows by 2 per second.
        let g = vec![vec![(0.0, 1.0), (1.0, 3.0)], vec![(5.0, 50.0), (6.0, 52.0), (7.0, 54.0)]];
        assert!((within_slope(&g).unwrap() - 2.0).abs() < 1e-12);
        assert_eq!(within_slope(&[vec![(1.0, 2.0)]]), None);
    }

    #[test]
    fn a_leak_is_not_flat_and_a_restart_is() {
        // 0.05 s per cycle. The sonar leaks 10 KiB per second = 0.5 KiB per cycle; the control
        // restarts at t = 5 with a fresh, smaller process and is otherwise constant.
        let mut s = Vec::new();
        for i in 0..100 {
            let t = i as f64 * 0.1;
            s.push(sample(t, 1, "sonar", 10_000 + (10.0 * t) as u64, 9));
            let (pid, rss) = if t < 5.0 { (2, 8000) } else { (3, 6000) };
            s.push(sample(t, pid, "control", rss, 9));
            // The supervisor reconnects to the restarted control: a step, then constant.
            s.push(sample(t, 9, "supervisor", if t < 5.5 { 40_000 } else { 40_100 }, 132));
        }
        let tr = trends(&s, 1.0, 0.05, 10_000);
        let get = |role: &str, m: &str| {
            tr.iter().find(|t| t.role == role && t.metric == m).unwrap().clone()
        };
        let leak = get("sonar", "rss_kib");
        assert!((leak.slope_per_1000_cycles - 500.0).abs() < 10.0, "{leak:?}");
        assert!(!leak.flat);
        let restart = get("control", "rss_kib");
        assert_eq!(restart.processes, 2);
        assert_eq!(restart.slope_per_1000_cycles, 0.0);
        assert!(restart.flat);
        assert!(get("sonar", "fds").flat);
        // The restart's transient is warm-up: the window starts a second after the restart.
        let sup = get("supervisor", "rss_kib");
        assert_eq!((sup.slope_per_1000_cycles, sup.flat), (0.0, true));
        // Without the segments the step inside one series would read as growth.
        let one_series: Vec<Sample> =
            s.iter().filter(|x| x.role == "supervisor").cloned().collect();
        let alone = trends(&one_series, 1.0, 0.05, 10_000);
        assert!(!alone.iter().find(|t| t.metric == "rss_kib").unwrap().flat);
        assert!(!tr.iter().any(|t| t.role == "sonar" && t.metric == "shm_files"));
        // Warm-up and cool-down: the first second after each start in the mission (t = 0
        // and the restart at t = 5) and the last second of each process are left out:
        // t = 1.0 ..= 4.9 and 6.0 ..= 8.9.
        assert_eq!(leak.samples, 70);
    }

    #[test]
    fn samples_round_trip_through_the_csv_and_a_bad_row_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("samples.csv");
        std::fs::write(&p, format!("{SAMPLES_HEADER}\n1.500,2,0,77,sonar,9000,110,1,80\n"))
            .unwrap();
        let s = read_samples(&p).unwrap();
        assert_eq!(
            s,
            vec![Sample {
                t_s: 1.5,
                mission: 2,
                checking: false,
                pid: 77,
                role: "sonar".into(),
                rss_kib: 9000,
                fds: 110,
                threads: 1,
                shm_files: 80
            }]
        );
        std::fs::write(&p, format!("{SAMPLES_HEADER}\n1.5,2,0,77,sonar,NaN,110,1,80\n")).unwrap();
        let e = read_samples(&p).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("samples.csv"), "{e}");
    }

    #[test]
    fn this_process_has_figures_and_a_child_is_found() {
        let me = proc_figures(std::process::id()).expect("own /proc");
        assert!(me.rss_kib > 0 && me.fds >= 3 && me.threads >= 1, "{me:?}");
        let mut child = std::process::Command::new("sleep").arg("5").spawn().unwrap();
        let kids = children_of(std::process::id());
        child.kill().ok();
        child.wait().ok();
        assert!(kids.iter().any(|(p, c)| *p == child.id() && c == "sleep"), "{kids:?}");
        assert_eq!(role_of("uuv-inference"), "inference");
    }

    #[test]
    fn judge_fails_on_a_lost_message_a_leftover_or_a_growing_supervisor() {
        let row = |index: u32, after: [u64; 4]| MissionRow {
            index,
            scenario: Arc::from(Path::new("s.toml")),
            outcome: "reached",
            cycles: 100,
            injected: None,
            restarts: 0,
            overruns: 0,
            rejected_inputs: 0,
            census: CensusTally::default(),
            leftovers: 0,
            wall_s: 1.0,
            after,
            heap_kib: None,
        };
        let mut r = SoakReport {
            cycles: 300,
            wall_s: 3.0,
            period_s: 0.01,
            missions: vec![
                row(0, [900, 9, 3, 0]),
                row(1, [1000, 10, 3, 0]),
                row(2, [1005, 10, 3, 0]),
            ],
            trends: Vec::new(),
            messages: 0,
            lost: 0,
            duplicated: 0,
            passed: false,
            failures: Vec::new(),
            glibc_tunables: String::new(),
        };
        judge(&mut r);
        assert!(r.passed, "{:?}", r.failures);
        // Memory between missions is a trend: 5 KiB in 100 cycles is 50 KiB per 1000, more
        // than 1 % of ~1000 KiB over 300 cycles.
        let b = between_missions(&r.missions, 300, 1);
        assert_eq!(b.len(), 1, "{b:?}"); // no heap figures in these rows
        assert!((b[0].slope_per_1000_cycles - 50.0).abs() < 1e-9 && !b[0].flat, "{b:?}");
        // Missions before `warmup_missions` (the first round of scenarios) are not judged:
        // from mission 2 on there is one point, no trend.
        assert!(between_missions(&r.missions, 300, 2).is_empty());
        r.missions[2].after[1] = 11;
        r.missions[2].census.lost.push("uuv/guidance cycle 3: 0 of 1 messages".into());
        r.missions[1].leftovers = 2;
        r.failures.clear();
        judge(&mut r);
        assert!(!r.passed);
        assert_eq!(r.failures.len(), 3, "{:?}", r.failures);
        assert!(report_markdown(&r).contains("FAILED"));
    }
}
