//! The supervisor: starts the process set, drives the cycle clock, enforces deadlines,
//! restarts failed children and records the run.
//!
//! - [`config`]: `config/runtime.toml` (every key and its default).
//! - [`report`]: what a run reports ([`report::Summary`], [`report::Outcome`],
//!   [`report::FaultEvent`], [`report::StageStats`]) and the supervisor's errors
//!   ([`report::RunError`]); every other module imports them from here (one-way dependencies).
//! - [`runner`]: one supervised mission ([`runner::run`]) and its [`report::Summary`]; its
//!   event loop (`run_inner`) is the wait, the drain, the reactions and the clock, each in
//!   its own private module: `ports` (the run's topics), `children` (the child table:
//!   spawn, detect, stop), `reactions` (what a stopped child means: start-up error, restart
//!   or abort), `clock` (ticks, lockstep replays, real-time overruns) and `mission` (the
//!   bookkeeping behind the trace and the summary).
//! - [`restart`]: the restart decision (policy, window, doubling backoff).
//! - [`recorder`]: the MCAP recorder thread (JSON + JSON schema, bounded queues, drops
//!   counted), and the queues of the live view beside it.
//! - [`channels`]: the channels of a recording (raw `uuv/...` and Foxglove's well-known
//!   schemas) and the one encoder the recorder and the live view share.
//! - [`live`]: the live view (`--live`): the channels over the Foxglove WebSocket protocol.
//! - [`replay`]: a recording played back through the live view.
//! - [`trace`]: `trace.csv`, the per-decision trace with exact f64 bits.
//! - [`stats`]: p50 / p99 / max.
//! - [`soak`]: `uuv-supervisor soak`, missions back to back with injected restarts while every
//!   process's memory, descriptors, threads and the user's `/dev/shm` files are sampled; each
//!   recording is counted by [`census`] (nothing lost, nothing duplicated).
//!
//! The message flow of one decision cycle `k` (lockstep and real time alike):
//!
//! ```text
//! supervisor --ClockTick(k)--> dynamics --VehicleState(k,0)--> sonar --WorldStatus, SonarFrame(k)--> inference
//! inference --Guidance(k)--> control                       (or control's fail-safe after the budget)
//! for j in 0..10: control --Actuation(k,j)--> dynamics --VehicleState(k,j+1)--> control, sonar (WorldStatus)
//! sonar --WorldStatus(end of k)--> supervisor              (lockstep: the next tick goes out now)
//! ```
//!
//! Exit codes of `uuv-supervisor run`: 0 mission finished (reached, collision, out of map,
//! timeout), 2 interrupted by a signal, 3 aborted (a child failed beyond the restart policy),
//! 1 configuration or startup error.
#![warn(missing_docs)]

pub mod census;
pub mod channels;
mod children;
mod clock;
pub mod config;
pub mod live;
mod mission;
mod ports;
mod reactions;
pub mod recorder;
pub mod replay;
pub mod replay_bus;
pub mod report;
pub mod restart;
mod ros2;
pub mod runner;
pub mod soak;
pub mod stats;
pub mod trace;
