//! `uuv-tracker`: obstacle-state estimation as a service. Thin shell over `uuv_tracker`: loads
//! and validates its configuration before reporting ready, then feeds every sonar frame k to
//! the same [`Tracker::update`] the lab calls and publishes `ObstacleTracks` k. A repeated
//! frame (a replayed cycle) gets the cached answer, so the tracker sees each scan once; a
//! restarted tracker starts with no tracks. Started by `uuv-supervisor`.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use clap::Parser;
use shared_types::ipc::{IpcError, Outbox};
use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
use shared_types::{ObstacleTracks, ProcessRole, SonarFrame};
use uuv_tracker::{Tracker, TrackerConfig};

/// Obstacle tracking service of the UUV runtime (started by uuv-supervisor).
#[derive(Debug, Parser)]
#[command(name = "uuv-tracker", version, about)]
struct Args {
    /// Scenario file (accepted for symmetry with the other services; not read).
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    /// Tracker configuration TOML (keys of `TrackerConfig`, docs/tracker.md); default: the
    /// built-in defaults (= services/tracker/tracker.toml).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
}

fn main() -> ExitCode {
    shared_types::node::service_main(ProcessRole::Tracker, run)
}

fn run(a: Args, mut node: ServiceLoop) -> anyhow::Result<Stop> {
    let cfg = match &a.config {
        Some(p) => TrackerConfig::load(p)
            .with_context(|| format!("loading tracker config {}", p.display()))?,
        None => TrackerConfig::default(),
    };
    let tracker = Tracker::new(cfg).context("tracker configuration")?;
    node.input::<SonarFrame>(Wakeup::Sample)?;
    let step = TrackerStep { tracker, out: node.output()?, cached: None, rejected_scans: 0 };
    Ok(node.run(step)?)
}

/// The tracker and its last answer.
struct TrackerStep {
    tracker: Tracker,
    out: Outbox<ObstacleTracks>,
    /// The last answer, sent again for a repeated frame.
    cached: Option<ObstacleTracks>,
    /// Frames refused (stale, defective, or refused by the tracker: non-finite pose or time,
    /// time not increasing).
    rejected_scans: u64,
}

impl Step for TrackerStep {
    fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
        let Input::SonarFrame(f) = input else { return Ok(()) };
        // Off the critical path, the tracker may read frame k after tick k + 1: a frame is
        // stale only when its sequence number goes back behind the last answered one.
        let stale = self.cached.as_ref().is_some_and(|c| f.cycle < c.cycle);
        if stale || f.defect().is_some() {
            self.rejected_scans += 1;
            tracing::warn!(cycle = f.cycle, stale, defect = ?f.defect(), "sonar frame rejected");
            cx.report_mut().rejected_inputs =
                self.rejected_scans + self.tracker.tracks().rejected_beams_total;
            return Ok(());
        }
        if let Some(c) = self.cached.as_ref().filter(|c| c.cycle == f.cycle) {
            return self.out.publish(*c);
        }
        let started = Instant::now();
        if let Err(e) = self.tracker.update(f.sim_time_s, f.pose, &f.ranges_m) {
            // Counted and reported; the tracks stay as they were and nothing is published
            // for this frame.
            self.rejected_scans += 1;
            tracing::warn!(cycle = f.cycle, error = %e, "sonar frame rejected");
            cx.report_mut().rejected_inputs =
                self.rejected_scans + self.tracker.tracks().rejected_beams_total;
            return Ok(());
        }
        let mut msg = *self.tracker.tracks();
        msg.cycle = f.cycle;
        let ns = (started.elapsed().as_nanos() as u64).max(1);
        self.out.publish(msg)?;
        self.cached = Some(msg);
        cx.report_mut().rejected_inputs = self.rejected_scans + msg.rejected_beams_total;
        cx.cycle_done(f.cycle, ns)
    }
}
