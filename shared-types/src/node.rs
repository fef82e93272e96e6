//! The node API: the one loop every service process runs, so that a service is only its
//! inputs, its outputs and its step.
//!
//! A service's `main` calls [`service_main`], which parses its options and joins the run; the
//! service then loads what it needs, declares the topics it reads ([`ServiceLoop::input`],
//! each with how it wakes the loop: [`Wakeup`]), opens the ones it writes
//! ([`ServiceLoop::output`]) and hands the loop its [`Step`]. The loop owns everything the
//! services used to write four times: the WaitSet with the clock's supervisor deadline, the
//! heartbeat interval and the inputs' listeners; the health states (`Ready`, `Stopping`,
//! `Safe`); draining every inbox into a fixed buffer on each wake, data before the clock; the
//! stop tick and SIGINT/SIGTERM; the injected process faults at the start of a cycle
//! ([`crate::ipc::Fault`], off unless configured); and a lost supervisor (the step's safe state, then exit code
//! [`crate::ipc::EXIT_SUPERVISOR_LOST`]).
//!
//! Each wake, in this order: drain every input (declaration order), then the clock; stop on a
//! stop tick; for each tick, oldest first, play the fault and call [`Step::on_tick`]; for each
//! input in declaration order and each of its samples, oldest first, [`Step::on_input`]; then
//! [`Step::on_wake`] once; then the heartbeat and the supervisor checks. Data is drained
//! before the clock because data of cycle k is published only after tick k: whatever data a
//! wake holds, its tick is already in the clock queue.
//!
//! The per-wake path allocates nothing (the buffers are sized at start-up) and never
//! busy-polls: the loop sleeps on the WaitSet, with a timeout only when the step asks for one
//! ([`Step::wake_by`], the controller's guidance budget).
//!
//! ```no_run
//! use std::process::ExitCode;
//!
//! use shared_types::ipc::{IpcError, Outbox};
//! use shared_types::node::{Context, Input, ServiceLoop, Step, Stop, Wakeup};
//! use shared_types::{Guidance, ProcessRole, SonarFrame};
//!
//! #[derive(Debug, clap::Parser)]
//! struct Args {}
//!
//! /// Answers every sonar frame with a guidance of the same cycle.
//! struct Echo {
//!     guidance: Outbox<Guidance>,
//! }
//!
//! impl Step for Echo {
//!     fn on_input(&mut self, cx: &mut Context<'_>, input: Input<'_>) -> Result<(), IpcError> {
//!         if let Input::SonarFrame(f) = input {
//!             self.guidance.publish(Guidance { cycle: f.cycle, ..Default::default() })?;
//!             cx.cycle_done(f.cycle, 1)?;
//!         }
//!         Ok(())
//!     }
//! }
//!
//! fn run(_args: Args, mut node: ServiceLoop) -> Result<Stop, Box<dyn std::error::Error + Send + Sync>> {
//!     node.input::<SonarFrame>(Wakeup::Sample)?;
//!     let step = Echo { guidance: node.output()? };
//!     Ok(node.run(step)?)
//! }
//!
//! fn main() -> ExitCode {
//!     shared_types::node::service_main(ProcessRole::Inference, run)
//! }
//! ```

use core::cell::Cell;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ZeroCopySend};

use crate::ipc::{
    self, Inbox, IpcError, MessageFault, Outbox, SUBSCRIBER_BUFFER, ServiceCore, Topic, Wake,
};
use crate::{
    Actuation, ClockTick, Guidance, HealthReport, HealthState, ObstacleTracks, ProcessRole,
    SonarFrame, VehicleState, WorldStatus,
};

type IpcService = iceoryx2::service::ipc::Service;

/// The command-line options the loop itself takes, added to every service's own by
/// [`service_main`].
#[derive(Debug, Clone, Default)]
pub struct NodeArgs {
    /// `--fault SPEC`, repeatable: the faults to play ([`crate::ipc::Fault::parse`]; the
    /// supervisor passes them from its `[faults]` configuration and `--fault ROLE:SPEC`).
    pub faults: Vec<String>,
}

impl NodeArgs {
    /// Adds the loop's options to a service's command (by hand rather than derived: a derived
    /// `Args` would replace the command's `about` with its own doc comment).
    pub fn augment(cmd: clap::Command) -> clap::Command {
        cmd.arg(
            clap::Arg::new("fault")
                .long("fault")
                .value_name("SPEC")
                .action(clap::ArgAction::Append)
                .help(
                    "Fault to inject (repeatable; given by uuv-supervisor): \
                     KIND,at_cycle=N[,KEY=VALUE]... with KIND exit, panic, abort, hang, \
                     stall (stall_s), slow (delay_ms, cycles), corrupt (values), \
                     stale-frame, repeat-frame, drop, duplicate or delay (topic); see \
                     docs/faults.md",
                ),
        )
    }

    /// The loop's options from the parsed command line.
    pub fn from_matches(matches: &clap::ArgMatches) -> Self {
        Self {
            faults: matches.get_many::<String>("fault").into_iter().flatten().cloned().collect(),
        }
    }
}

/// The `main` of every service binary: parses the service's `A` together with [`NodeArgs`]
/// (clap's usage error and exit on bad options), sets up logging and the error line
/// ([`ipc::run_service`]), joins the run as `role` ([`ServiceLoop::start`]) and hands the loop
/// to `run`, which loads what the service needs, declares its ports and calls
/// [`ServiceLoop::run`]. The exit code is [`Stop::exit_code`], or failure after an error.
pub fn service_main<A, E>(
    role: ProcessRole,
    run: impl FnOnce(A, ServiceLoop) -> Result<Stop, E>,
) -> ExitCode
where
    A: clap::Parser,
    E: From<IpcError> + AsRef<dyn std::error::Error + Send + Sync + 'static>,
{
    let matches = NodeArgs::augment(A::command()).get_matches();
    let args = A::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let node_args = NodeArgs::from_matches(&matches);
    ipc::run_service(|| -> Result<ExitCode, E> {
        let node = ServiceLoop::start(role, &node_args)?;
        Ok(run(args, node)?.exit_code())
    })
}

/// A message a node reads or writes: the topic that carries it and its [`Input`] variant.
pub trait Message: core::fmt::Debug + Copy + Default + ZeroCopySend + 'static {
    /// The topic of this message type.
    const TOPIC: Topic;
    /// The sample as the step sees it.
    fn as_input(&self) -> Input<'_>;
    /// The decision cycle the message belongs to (what a message fault matches).
    fn cycle(&self) -> u64;
}

/// One sample of an input, as [`Step::on_input`] receives it: one variant per data topic.
#[derive(Debug, Clone, Copy)]
#[non_exhaustive]
pub enum Input<'a> {
    /// [`Topic::VehicleState`]: the vehicle state at tick j of cycle k.
    VehicleState(&'a VehicleState),
    /// [`Topic::SonarFrame`]: the scan of cycle k.
    SonarFrame(&'a SonarFrame),
    /// [`Topic::Guidance`]: the policy's command of cycle k (or control's fail-safe).
    Guidance(&'a Guidance),
    /// [`Topic::Actuation`]: the thrust for tick j of cycle k.
    Actuation(&'a Actuation),
    /// [`Topic::WorldStatus`]: the world's status at a tick.
    WorldStatus(&'a WorldStatus),
    /// [`Topic::ObstacleTracks`]: the obstacle tracks after the scan of cycle k.
    ObstacleTracks(&'a ObstacleTracks),
}

macro_rules! message {
    ($($ty:ident),*) => {$(
        impl Message for $ty {
            const TOPIC: Topic = Topic::$ty;
            fn as_input(&self) -> Input<'_> {
                Input::$ty(self)
            }
            fn cycle(&self) -> u64 {
                self.cycle
            }
        }
    )*};
}
message!(VehicleState, SonarFrame, Guidance, Actuation, WorldStatus, ObstacleTracks);

/// How an input wakes the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wakeup {
    /// Every sample wakes the loop.
    Sample,
    /// Samples never wake the loop; they are drained on the wakes of the other inputs (for
    /// data that always comes before a sample of another input).
    Never,
    /// Every sample wakes the loop, and so does silence past the topic's iceoryx2 deadline (if
    /// the supervisor gave it one): the loop then removes dead nodes' resources, as in
    /// iceoryx2's health-monitoring example.
    SampleOrDeadline,
}

/// Why [`ServiceLoop::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Stop {
    /// The supervisor sent a stop tick.
    StopTick,
    /// SIGINT or SIGTERM.
    Signal,
    /// The supervisor is gone: the step's safe state was applied and `Safe` reported.
    SupervisorLost,
}

impl Stop {
    /// The process exit code: success for a requested stop,
    /// [`ipc::EXIT_SUPERVISOR_LOST`] after a lost supervisor.
    pub fn exit_code(self) -> ExitCode {
        match self {
            Stop::StopTick | Stop::Signal => ExitCode::SUCCESS,
            Stop::SupervisorLost => ExitCode::from(ipc::EXIT_SUPERVISOR_LOST),
        }
    }
}

/// What a step may touch of its process besides its own outputs: the health report.
#[derive(Debug)]
pub struct Context<'a> {
    core: &'a mut ServiceCore,
}

impl Context<'_> {
    /// Records that `cycle` is complete with `step_ns` of compute (the supervisor's per-stage
    /// latency; give at least 1).
    pub fn cycle_done(&mut self, cycle: u64, step_ns: u64) -> Result<(), IpcError> {
        self.core.health.cycle_done(cycle, step_ns)
    }

    /// The health report sent next (its counters: rejected inputs, deadline misses).
    pub fn report_mut(&mut self) -> &mut HealthReport {
        self.core.health.report_mut()
    }

    /// The process's role.
    pub fn role(&self) -> ProcessRole {
        self.core.role
    }

    /// The sonar-frame fault planned for cycle `cycle`, once per cycle (a replayed cycle's
    /// frame is clean); `None` without one.
    pub fn frame_fault(&mut self, cycle: u64) -> Option<ipc::FrameFault> {
        self.core.faults.frame_fault(cycle)
    }
}

/// What a service does, called by [`ServiceLoop::run`] on every wake (order: module docs).
/// Every method has a default that does nothing; a step implements the ones it needs.
pub trait Step {
    /// A clock tick of cycle `tick.cycle` (called after an injected fault had its chance). A tick
    /// for the cycle already running means "rerun this cycle" (restarts and the supervisor's
    /// stall watchdog replay ticks); a tick older than the current cycle is stale.
    fn on_tick(&mut self, _cx: &mut Context<'_>, _tick: &ClockTick) -> Result<(), IpcError> {
        Ok(())
    }

    /// One sample of a declared input: after the wake's ticks, inputs in declaration order,
    /// samples oldest first.
    fn on_input(&mut self, _cx: &mut Context<'_>, _input: Input<'_>) -> Result<(), IpcError> {
        Ok(())
    }

    /// Once per wake, after the ticks and the inputs (also after a [`Step::wake_by`]
    /// timeout): the work that needs all of this wake's data.
    fn on_wake(&mut self, _cx: &mut Context<'_>) -> Result<(), IpcError> {
        Ok(())
    }

    /// The latest instant of the next wake when nothing arrives (a deadline of the step's
    /// own); `None` waits for events only. Asked before every wait.
    fn wake_by(&self) -> Option<Instant> {
        None
    }

    /// The supervisor is lost: put the outputs in their safe state (the loop then reports
    /// `Safe` and returns [`Stop::SupervisorLost`]). Best effort, so it cannot fail.
    fn on_supervisor_lost(&mut self) {}

    /// A clean stop (stop tick or signal), before `Stopping` is reported.
    fn on_stop(&mut self) {}
}

/// The loop of one service process: its [`ServiceCore`] and the inputs it declared.
#[derive(Debug)]
pub struct ServiceLoop {
    core: ServiceCore,
    inputs: Vec<Box<dyn Port>>,
}

impl ServiceLoop {
    /// Joins the run (from the environment), creates the node and reports `Starting`; the
    /// service loads its model or configuration after this, before [`ServiceLoop::run`]
    /// reports `Ready`.
    pub fn start(role: ProcessRole, args: &NodeArgs) -> Result<Self, IpcError> {
        // Asked by the supervisor's [realtime] settings: lock before the loop allocates.
        crate::realtime::lock_memory_if_asked();
        let core = ServiceCore::start(role, &args.faults)?;
        Ok(Self { core, inputs: Vec::new() })
    }

    /// Declares an input: the loop drains `T`'s topic on every wake into a buffer of
    /// [`SUBSCRIBER_BUFFER`] samples and hands them to [`Step::on_input`].
    pub fn input<T: Message>(&mut self, wakeup: Wakeup) -> Result<(), IpcError> {
        let services = self.core.open::<T>(T::TOPIC)?;
        let inbox = services.inbox(SUBSCRIBER_BUFFER, wakeup != Wakeup::Never)?;
        let buf = (0..SUBSCRIBER_BUFFER).map(|_| Cell::new(T::default())).collect();
        let faults = self
            .core
            .faults
            .message_faults(T::TOPIC)
            .map(|(fault, cycle)| PortFault { fault, cycle, fired: Cell::new(false) })
            .collect();
        self.inputs.push(Box::new(InputPort {
            inbox,
            wakeup,
            buf,
            len: Cell::new(0),
            faults,
            held: Cell::new(None),
        }));
        Ok(())
    }

    /// Opens an output: the publisher of `T`'s topic, for the step to own.
    pub fn output<T: Message>(&self) -> Result<Outbox<T>, IpcError> {
        self.core.open::<T>(T::TOPIC)?.outbox()
    }

    /// Reports `Ready` and runs `step` until a stop tick, a signal or a lost supervisor.
    pub fn run(self, mut step: impl Step) -> Result<Stop, IpcError> {
        let Self { mut core, inputs } = self;
        // A message fault must hit an input of this service (the supervisor checks the role
        // too): an error before `Ready`, so a start-up error with this line.
        if let Some(t) =
            core.faults.message_topics().find(|t| !inputs.iter().any(|p| p.topic() == *t))
        {
            return Err(IpcError::InvalidFault {
                spec: ipc::message_topic_name(t).to_string(),
                why: format!("{} does not read this topic", ipc::role_name(core.role)),
            });
        }
        let clock_services = core.open::<ClockTick>(Topic::Clock)?;
        let clock = clock_services.inbox(SUBSCRIBER_BUFFER, true)?;

        let ws = WaitSetBuilder::new().create::<IpcService>().map_err(waitset_err("create"))?;
        let g_clock = ws
            .attach_deadline(listener_of(&clock)?, core.timing.supervisor_timeout)
            .map_err(waitset_err("attach the clock"))?;
        let mut notified = Vec::with_capacity(inputs.len());
        let mut watched = Vec::with_capacity(inputs.len());
        for port in &inputs {
            let wakeup = port.wakeup();
            let Some(listener) = port.listener() else { continue };
            match (wakeup, listener.deadline()) {
                (Wakeup::SampleOrDeadline, Some(d)) => watched
                    .push(ws.attach_deadline(listener, d).map_err(waitset_err("attach an input"))?),
                _ => notified.push(
                    ws.attach_notification(listener).map_err(waitset_err("attach an input"))?,
                ),
            }
        }
        let g_heartbeat =
            ws.attach_interval(core.timing.heartbeat).map_err(waitset_err("attach heartbeat"))?;
        core.health.set_state(HealthState::Ready)?;
        tracing::info!("ready");

        let mut ticks = [ClockTick::default(); SUBSCRIBER_BUFFER];
        // The latest cycle a tick started (a delayed message is released after a later one).
        let mut last_tick: Option<u64> = None;
        let stop = loop {
            let timeout = step
                .wake_by()
                .map_or(Duration::MAX, |at| at.saturating_duration_since(Instant::now()));
            let (mut beat, mut clock_silent, mut input_silent) = (false, false, false);
            let r = ws.wait_and_process_once_with_timeout(
                |id| {
                    beat |= id.has_event_from(&g_heartbeat);
                    clock_silent |= id.has_missed_deadline(&g_clock);
                    input_silent |= watched.iter().any(|g| id.has_missed_deadline(g));
                    CallbackProgression::Continue
                },
                timeout,
            );
            match ipc::wake_of(r) {
                Ok(Wake::Continue) => core.health.note_wake(),
                Ok(Wake::Signal) => break Stop::Signal,
                Err(detail) => return Err(IpcError::WaitSet { op: "wait", detail }),
            }
            for port in &inputs {
                port.drain()?;
            }
            let (mut stop, mut nt) = (false, 0);
            clock.take(|t| {
                if t.stop != 0 {
                    stop = true;
                } else if let Some(slot) = ticks.get_mut(nt) {
                    *slot = *t;
                    nt += 1;
                }
            })?;
            if stop {
                break Stop::StopTick;
            }
            let mut cx = Context { core: &mut core };
            for t in &ticks[..nt] {
                cx.core.fault_at(t.cycle);
                step.on_tick(&mut cx, t)?;
                last_tick = last_tick.max(Some(t.cycle));
            }
            for port in &inputs {
                port.dispatch(last_tick, &mut |input| step.on_input(&mut cx, input))?;
            }
            if input_silent {
                tracing::debug!("an input is silent past its service deadline");
                let _ = cx.core.run.cleanup_dead_nodes();
            }
            step.on_wake(&mut cx)?;
            if (beat && core.heartbeat()?) || (clock_silent && core.clock_silent()) {
                step.on_supervisor_lost();
                core.enter_safe_state();
                return Ok(Stop::SupervisorLost);
            }
        };
        step.on_stop();
        let _ = core.health.set_state(HealthState::Stopping);
        tracing::info!(?stop, "stopped");
        Ok(stop)
    }
}

fn waitset_err<E: core::fmt::Debug>(op: &'static str) -> impl Fn(E) -> IpcError {
    move |e| IpcError::WaitSet { op, detail: format!("{e:?}") }
}

fn listener_of<T: core::fmt::Debug + ZeroCopySend + Copy + 'static>(
    inbox: &Inbox<T>,
) -> Result<&Listener<IpcService>, IpcError> {
    inbox.listener().ok_or(IpcError::WaitSet { op: "attach", detail: "no listener".into() })
}

/// A declared input behind one type: the loop holds them in declaration order.
trait Port: core::fmt::Debug {
    fn topic(&self) -> Topic;
    fn wakeup(&self) -> Wakeup;
    fn listener(&self) -> Option<&Listener<IpcService>>;
    /// Replaces the buffer's contents with the inbox's pending samples (after the port's
    /// message faults: a dropped one left out, a duplicated one twice, a delayed one held).
    fn drain(&self) -> Result<(), IpcError>;
    /// Calls `f` on a held (delayed) sample once a tick after its cycle started (`last_tick`),
    /// then on every buffered sample, oldest first.
    fn dispatch(
        &self,
        last_tick: Option<u64>,
        f: &mut dyn FnMut(Input<'_>) -> Result<(), IpcError>,
    ) -> Result<(), IpcError>;
}

/// A message fault of one input: fires on the first sample of its cycle, once.
#[derive(Debug)]
struct PortFault {
    fault: MessageFault,
    cycle: u64,
    fired: Cell<bool>,
}

/// An inbox and its fixed buffer. The buffer is made of cells because the WaitSet borrows
/// the inbox's listener for the whole loop, so draining must work through `&self`.
#[derive(Debug)]
struct InputPort<T: Message> {
    inbox: Inbox<T>,
    wakeup: Wakeup,
    buf: Box<[Cell<T>]>,
    len: Cell<usize>,
    /// Injected message faults (empty unless configured).
    faults: Box<[PortFault]>,
    /// A delayed sample, until a later cycle's tick.
    held: Cell<Option<T>>,
}

impl<T: Message> InputPort<T> {
    /// How many copies of `v` go into the buffer (1 unless a message fault fires on it).
    fn copies(&self, v: &T) -> usize {
        let Some(pf) = self.faults.iter().find(|pf| !pf.fired.get() && pf.cycle == v.cycle())
        else {
            return 1;
        };
        pf.fired.set(true);
        let (topic, cycle) = (ipc::message_topic_name(T::TOPIC), pf.cycle);
        tracing::warn!(topic, cycle, fault = pf.fault.name(), "fault injection: message");
        match pf.fault {
            MessageFault::Drop => 0,
            MessageFault::Duplicate => 2,
            MessageFault::Delay => {
                self.held.set(Some(*v));
                0
            }
        }
    }
}

impl<T: Message> Port for InputPort<T> {
    fn topic(&self) -> Topic {
        T::TOPIC
    }

    fn wakeup(&self) -> Wakeup {
        self.wakeup
    }

    fn listener(&self) -> Option<&Listener<IpcService>> {
        self.inbox.listener()
    }

    fn drain(&self) -> Result<(), IpcError> {
        let mut n = 0;
        self.inbox.take(|v| {
            let copies = if self.faults.is_empty() { 1 } else { self.copies(v) };
            for _ in 0..copies {
                if let Some(slot) = self.buf.get(n) {
                    slot.set(*v);
                    n += 1;
                }
            }
        })?;
        self.len.set(n);
        Ok(())
    }

    fn dispatch(
        &self,
        last_tick: Option<u64>,
        f: &mut dyn FnMut(Input<'_>) -> Result<(), IpcError>,
    ) -> Result<(), IpcError> {
        if let Some(h) = self.held.get()
            && last_tick.is_some_and(|k| k > h.cycle())
        {
            self.held.set(None);
            tracing::warn!(cycle = h.cycle(), "fault injection: delayed message delivered");
            f(h.as_input())?;
        }
        for slot in self.buf.iter().take(self.len.get()) {
            f(slot.get().as_input())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_message_names_its_own_topic_and_variant() {
        let v = VehicleState { cycle: 3, ..Default::default() };
        assert_eq!(VehicleState::TOPIC, Topic::VehicleState);
        assert!(matches!(v.as_input(), Input::VehicleState(s) if s.cycle == 3));
        assert_eq!(SonarFrame::TOPIC, Topic::SonarFrame);
        assert_eq!(Guidance::TOPIC, Topic::Guidance);
        assert!(matches!(Guidance::default().as_input(), Input::Guidance(_)));
        assert_eq!(Actuation::TOPIC, Topic::Actuation);
        assert!(matches!(Actuation::default().as_input(), Input::Actuation(_)));
        assert_eq!(WorldStatus::TOPIC, Topic::WorldStatus);
    }

    #[test]
    fn exit_codes() {
        assert_eq!(Stop::StopTick.exit_code(), ExitCode::SUCCESS);
        assert_eq!(Stop::Signal.exit_code(), ExitCode::SUCCESS);
        assert_eq!(Stop::SupervisorLost.exit_code(), ExitCode::from(ipc::EXIT_SUPERVISOR_LOST));
    }
}
