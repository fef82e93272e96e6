//! The supervisor's side of the run's topics: it creates every service (with the deadlines of
//! its configuration) before any child starts, publishes the clock and reads everything else.
//! The end-of-cycle world status and the health reports wake it; the other topics are drained
//! on those wakes without waking it, into the mission bookkeeping, the child table and the
//! recorder (a `try_send` per message).

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shared_types::ipc::{self, CHILD_ROLES, Inbox, Open, Outbox, Topic, TopicServices};
use shared_types::{
    Actuation, ClockTick, Guidance, HealthReport, ObstacleTracks, SonarFrame, VehicleState,
    WorldStatus,
};

use crate::children::Children;
use crate::mission::Mission;
use crate::recorder::{Msg, Recorder};
use crate::report::RunError;

/// The run's topic services and the supervisor's ports on them.
pub(crate) struct Ports {
    vs_in: Inbox<VehicleState>,
    sonar_in: Inbox<SonarFrame>,
    guid_in: Inbox<Guidance>,
    act_in: Inbox<Actuation>,
    pub(crate) world_in: Inbox<WorldStatus>,
    tracks_in: Inbox<ObstacleTracks>,
    pub(crate) health_in: Vec<Inbox<HealthReport>>,
    // Last field: the services are dropped after the ports on them.
    _services: Services,
}

struct Services {
    _clock: TopicServices<ClockTick>,
    _vs: TopicServices<VehicleState>,
    _sonar: TopicServices<SonarFrame>,
    _guid: TopicServices<Guidance>,
    _act: TopicServices<Actuation>,
    _world: TopicServices<WorldStatus>,
    _tracks: TopicServices<ObstacleTracks>,
    _health: Vec<TopicServices<HealthReport>>,
}

impl Ports {
    /// Creates every topic of the run on `node`: the guidance service carries
    /// `budget + period` as its iceoryx2 deadline (a guidance stream silent that long is a
    /// deadline violation), each health service the liveness timeout. Returns the ports and
    /// the clock's publisher.
    pub(crate) fn create(
        node: &Node<iceoryx2::service::ipc::Service>,
        guidance_deadline: Duration,
        liveness: Duration,
    ) -> Result<(Self, Outbox<ClockTick>), RunError> {
        let create = |deadline| Open::Create { deadline };
        let clock = TopicServices::<ClockTick>::open(node, Topic::Clock, create(None))?;
        let vs = TopicServices::<VehicleState>::open(node, Topic::VehicleState, create(None))?;
        let sonar = TopicServices::<SonarFrame>::open(node, Topic::SonarFrame, create(None))?;
        let guid = TopicServices::<Guidance>::open(
            node,
            Topic::Guidance,
            create(Some(guidance_deadline)),
        )?;
        let act = TopicServices::<Actuation>::open(node, Topic::Actuation, create(None))?;
        let world = TopicServices::<WorldStatus>::open(node, Topic::WorldStatus, create(None))?;
        let tracks =
            TopicServices::<ObstacleTracks>::open(node, Topic::ObstacleTracks, create(None))?;
        let mut health = Vec::new();
        for role in CHILD_ROLES {
            health.push(TopicServices::<HealthReport>::open(
                node,
                Topic::Health(role),
                create(Some(liveness)),
            )?);
        }
        let clock_out = clock.outbox()?;
        let big = ipc::MAX_SUBSCRIBER_BUFFER;
        let ports = Ports {
            vs_in: vs.inbox(big, false)?,
            sonar_in: sonar.inbox(256, false)?,
            guid_in: guid.inbox(256, false)?,
            act_in: act.inbox(big, false)?,
            world_in: world.inbox(big, true)?,
            tracks_in: tracks.inbox(256, false)?,
            health_in: health.iter().map(|s| s.inbox(256, true)).collect::<Result<_, _>>()?,
            _services: Services {
                _clock: clock,
                _vs: vs,
                _sonar: sonar,
                _guid: guid,
                _act: act,
                _world: world,
                _tracks: tracks,
                _health: health,
            },
        };
        Ok((ports, clock_out))
    }

    /// Drains every topic of one wake: health reports first, then the data, into the
    /// bookkeeping and the recorder.
    pub(crate) fn drain(
        &self,
        m: &mut Mission,
        children: &mut Children,
        recorder: &Recorder,
        now: Instant,
    ) -> Result<(), RunError> {
        for h in &self.health_in {
            h.take(|rep| {
                children.on_health(rep, now);
                m.on_health(rep);
                recorder.record(Msg::Health(*rep));
            })?;
        }
        self.vs_in.take(|v| {
            m.on_state(v);
            recorder.record(Msg::State(*v));
        })?;
        self.sonar_in.take(|s| recorder.record(Msg::Sonar(*s)))?;
        self.guid_in.take(|g| {
            m.on_guidance(g);
            recorder.record(Msg::Guidance(*g));
        })?;
        self.act_in.take(|a| recorder.record(Msg::Actuation(*a)))?;
        self.world_in.take(|w| {
            m.on_world(w, now);
            recorder.record(Msg::World(*w));
        })?;
        self.tracks_in.take(|t| recorder.record_tracks(t))?;
        Ok(())
    }

    /// After the children stopped: the last messages they published, recorded (only the
    /// states still reach the bookkeeping, for the final state).
    pub(crate) fn drain_final(&self, m: &mut Mission, recorder: &Recorder) -> Result<(), RunError> {
        self.vs_in.take(|v| {
            m.on_state(v);
            recorder.record(Msg::State(*v));
        })?;
        self.sonar_in.take(|s| recorder.record(Msg::Sonar(*s)))?;
        self.guid_in.take(|g| recorder.record(Msg::Guidance(*g)))?;
        self.act_in.take(|a| recorder.record(Msg::Actuation(*a)))?;
        self.world_in.take(|w| recorder.record(Msg::World(*w)))?;
        self.tracks_in.take(|t| recorder.record_tracks(t))?;
        for h in &self.health_in {
            h.take(|rep| {
                m.note_rejections(rep);
                recorder.record(Msg::Health(*rep));
            })?;
        }
        Ok(())
    }
}
