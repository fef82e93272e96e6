//! The DDS side: a ROS 2 node (`ros2_client` on RustDDS) in a domain, its publishers, and the
//! reader thread that turns a subscription into the latest valid value for the cycle.
//!
//! Topic names are ROS 2 names (`/uuv/sonar/scan`); on the wire they are `rt/uuv/sonar/scan`
//! with the ROS 2 type names (`sensor_msgs::msg::dds_::LaserScan_`), as every ROS 2 RMW maps
//! them. QoS: publishers are reliable, volatile, keep-last 32 (a reliable writer matches both
//! reliable and best-effort readers, such as `ros2 topic echo` and RViz's sensor defaults);
//! subscriptions are best effort, volatile, keep-last 10 (they match both kinds of writer).
//!
//! **Nothing blocks the cycle.** A subscription is read by its own thread, which waits on a
//! `mio` poll with a 100 ms timeout (so it sees its stop flag; never a busy poll), takes every
//! message, validates it ([`crate::frames`]) and copies the result into a [`Latest`] under a
//! mutex held only for the copy; the cycle takes a `Copy` of it. RustDDS deserialises on that
//! thread and allocates the message's strings and sequences there, never on the cycle's thread.
//! Start-up waits for the first valid message on a condition variable with a timeout.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions};
use ros2_client::{Publisher, QosProfile, Subscription};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::frames::Reject;
use crate::msg::RosType;

/// How long the reader waits on its poll before looking at its stop flag.
const POLL_TIMEOUT: Duration = Duration::from_millis(100);

/// Failure of the DDS side.
#[derive(Debug, thiserror::Error)]
pub enum DdsError {
    /// A topic or node name ROS 2 does not accept.
    #[error("ROS 2 name {name:?}: {detail}")]
    Name {
        /// The name.
        name: String,
        /// What is wrong.
        detail: String,
    },
    /// RustDDS / ros2-client refused to create something.
    #[error("ROS 2 {what}: {detail}")]
    Create {
        /// What was being created.
        what: String,
        /// The library's error.
        detail: String,
    },
    /// Nothing valid arrived in time.
    #[error(
        "ROS 2 topic {topic}: no valid {kind} within {timeout_s} s ({received} received, {rejected} rejected{last})"
    )]
    Timeout {
        /// The topic.
        topic: String,
        /// The message type.
        kind: &'static str,
        /// The time allowed.
        timeout_s: f64,
        /// Messages received.
        received: u64,
        /// Messages refused.
        rejected: u64,
        /// The last refusal, if any.
        last: String,
    },
}

/// A ROS 2 topic name (`/uuv/sonar/scan`) as namespace and base name.
pub fn ros_name(topic: &str) -> Result<Name, DdsError> {
    let bad = |detail: &str| DdsError::Name { name: topic.to_string(), detail: detail.into() };
    if !topic.starts_with('/') || topic.ends_with('/') || topic.contains("//") {
        return Err(bad("must be absolute (/a/b), without an empty part"));
    }
    let (ns, base) = topic.rsplit_once('/').ok_or_else(|| bad("no base name"))?;
    let ns = if ns.is_empty() { "/" } else { ns };
    Name::new(ns, base).map_err(|e| bad(&format!("{e:?}")))
}

/// The DDS topic name of a ROS 2 topic: `rt` + the name (`rt/uuv/sonar/scan`).
pub fn dds_topic_name(topic: &str) -> String {
    format!("rt{topic}")
}

/// The QoS of the bridge's publishers: reliable (waiting at most 20 ms for a full send
/// window, then dropping the sample), volatile, keep-last 32 (a cycle's eleven states go out
/// together).
pub fn publisher_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(20)))
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 32 })
}

/// The QoS of the bridge's subscriptions: best effort, volatile, keep-last 10.
pub fn subscription_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability_best_effort()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// A ROS 2 node in a DDS domain.
pub struct RosNode {
    node: Node,
}

impl std::fmt::Debug for RosNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosNode").field("name", &self.node.fully_qualified_name()).finish()
    }
}

fn create_err(what: impl Into<String>) -> impl FnOnce(String) -> DdsError {
    let what = what.into();
    move |detail| DdsError::Create { what, detail }
}

impl RosNode {
    /// Joins DDS domain `domain_id` (ROS_DOMAIN_ID) as the node `/uuv/<name>`.
    pub fn new(domain_id: u16, name: &str) -> Result<Self, DdsError> {
        let ctx =
            Context::with_options(ContextOptions::new().domain_id(domain_id)).map_err(|e| {
                create_err(format!("DDS participant in domain {domain_id}"))(format!("{e:?}"))
            })?;
        let node_name = NodeName::new("/uuv", name)
            .map_err(|e| DdsError::Name { name: name.into(), detail: format!("{e:?}") })?;
        let node = ctx
            .new_node(node_name, NodeOptions::new())
            .map_err(|e| create_err(format!("node /uuv/{name}"))(format!("{e:?}")))?;
        Ok(Self { node })
    }

    /// A publisher of `M` on `topic`.
    pub fn publisher<M: RosType + Serialize>(
        &mut self,
        topic: &str,
    ) -> Result<Publisher<M>, DdsError> {
        let name = ros_name(topic)?;
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), &publisher_qos())
            .map_err(|e| create_err(format!("topic {topic}"))(format!("{e:?}")))?;
        self.node
            .create_publisher::<M>(&t, None)
            .map_err(|e| create_err(format!("publisher of {topic}"))(format!("{e:?}")))
    }

    /// A subscription to `M` on `topic`.
    pub fn subscription<M: RosType + DeserializeOwned + 'static>(
        &mut self,
        topic: &str,
    ) -> Result<Subscription<M>, DdsError> {
        let name = ros_name(topic)?;
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), &subscription_qos())
            .map_err(|e| create_err(format!("topic {topic}"))(format!("{e:?}")))?;
        self.node
            .create_subscription::<M>(&t, None)
            .map_err(|e| create_err(format!("subscription to {topic}"))(format!("{e:?}")))
    }
}

/// The latest valid value of a subscription and its counts.
#[derive(Debug, Clone, Copy)]
pub struct Latest<T: Copy> {
    /// The last valid value, when it arrived, and its header stamp (seconds).
    pub value: Option<(T, Instant, f64)>,
    /// Messages received.
    pub received: u64,
    /// Messages refused ([`Reject`]).
    pub rejected: u64,
    /// The last refusal.
    pub last_reject: Option<Reject>,
}

impl<T: Copy> Default for Latest<T> {
    fn default() -> Self {
        Self { value: None, received: 0, rejected: 0, last_reject: None }
    }
}

impl<T: Copy> Latest<T> {
    /// One decoded message into the store: its parsed value, or a counted refusal (logged for
    /// the first one and then every 100th, so a bad publisher cannot flood the log).
    /// Allocates nothing.
    pub fn apply(&mut self, parsed: Result<T, Reject>, stamp_s: f64, now: Instant, topic: &str) {
        self.received += 1;
        match parsed {
            Ok(v) => self.value = Some((v, now, stamp_s)),
            Err(e) => {
                self.rejected += 1;
                if self.rejected % 100 == 1 {
                    tracing::warn!(topic, rejected = self.rejected, reason = %e, "ROS 2 message rejected");
                }
                self.last_reject = Some(e);
            }
        }
    }
}

fn lock<T: Copy>(m: &Mutex<Latest<T>>) -> MutexGuard<'_, Latest<T>> {
    // The reader holds the lock only to copy plain values in: a poisoned lock holds no torn
    // state.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The [`Latest`] value shared by a reader thread (which puts) and the cycle (which copies it
/// out): a mutex held only for the copy, and a condition variable for start-up.
#[derive(Debug)]
pub struct Store<T: Copy>(Arc<(Mutex<Latest<T>>, Condvar)>);

impl<T: Copy> Clone for Store<T> {
    fn clone(&self) -> Self {
        Self(Arc::clone(&self.0))
    }
}

impl<T: Copy> Default for Store<T> {
    fn default() -> Self {
        Self(Arc::new((Mutex::new(Latest::default()), Condvar::new())))
    }
}

impl<T: Copy> Store<T> {
    /// The latest of everything put (a copy; no allocation).
    pub fn latest(&self) -> Latest<T> {
        *lock(&self.0.0)
    }

    /// One decoded message ([`Latest::apply`]), and a wake-up of a start-up wait. Allocates
    /// nothing.
    pub fn put(&self, parsed: Result<T, Reject>, stamp_s: f64, topic: &str) {
        lock(&self.0.0).apply(parsed, stamp_s, Instant::now(), topic);
        self.0.1.notify_all();
    }

    /// A message that could not be decoded at all: received and rejected.
    pub fn undecodable(&self) -> u64 {
        let mut g = lock(&self.0.0);
        g.received += 1;
        g.rejected += 1;
        g.rejected
    }

    /// Waits (on the condition variable, at most `timeout`) for a first valid value.
    pub fn wait_first(
        &self,
        timeout: Duration,
        topic: &str,
        kind: &'static str,
    ) -> Result<(T, Instant, f64), DdsError> {
        let until = Instant::now() + timeout;
        let (m, cv) = &*self.0;
        let mut g = lock(m);
        loop {
            if let Some(v) = g.value {
                return Ok(v);
            }
            let now = Instant::now();
            if now >= until {
                return Err(DdsError::Timeout {
                    topic: topic.to_string(),
                    kind,
                    timeout_s: timeout.as_secs_f64(),
                    received: g.received,
                    rejected: g.rejected,
                    last: g.last_reject.map_or(String::new(), |r| format!("; last: {r}")),
                });
            }
            g = cv.wait_timeout(g, until - now).map_or_else(|p| p.into_inner().0, |(g, _)| g);
        }
    }
}

/// A subscription read by its own thread into a [`Store`].
#[derive(Debug)]
pub struct Feed<T: Copy + Send + 'static> {
    topic: String,
    kind: &'static str,
    store: Store<T>,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
}

impl<T: Copy + Send + 'static> Feed<T> {
    /// Joins domain `domain_id` as node `/uuv/<node>` in a thread of its own, subscribes to
    /// `M` on `topic` and keeps the latest value `parse` accepts (with the message's stamp
    /// from `stamp`). Fails when the node or subscription cannot be made (within 10 s).
    pub fn start<M>(
        domain_id: u16,
        node: &str,
        topic: &str,
        parse: fn(&M) -> Result<T, Reject>,
        stamp: fn(&M) -> f64,
    ) -> Result<Self, DdsError>
    where
        M: RosType + DeserializeOwned + 'static,
    {
        let store = Store::<T>::default();
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<(), DdsError>>(1);
        let reader = {
            let (store, stop) = (store.clone(), Arc::clone(&stop));
            let (node, topic) = (node.to_string(), topic.to_string());
            std::thread::Builder::new()
                .name("ros2-reader".into())
                .spawn(move || {
                    let opened = RosNode::new(domain_id, &node)
                        .and_then(|mut n| n.subscription::<M>(&topic).map(|s| (n, s)));
                    match opened {
                        Ok((_node, sub)) => {
                            let _ = tx.send(Ok(()));
                            read_loop(&topic, sub, &store, &stop, parse, stamp);
                        }
                        Err(e) => {
                            let _ = tx.send(Err(e));
                        }
                    }
                })
                .map_err(|e| create_err("reader thread")(e.to_string()))?
        };
        let feed =
            Self { topic: topic.to_string(), kind: M::NAME, store, stop, reader: Some(reader) };
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => Ok(feed),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(create_err(format!("subscription to {topic}"))(
                "the DDS participant was not up within 10 s".into(),
            )),
        }
    }

    /// The latest of everything read (a copy; no allocation).
    pub fn latest(&self) -> Latest<T> {
        self.store.latest()
    }

    /// Waits (at most `timeout`) for a first valid value.
    pub fn wait_first(&self, timeout: Duration) -> Result<(T, Instant, f64), DdsError> {
        self.store.wait_first(timeout, &self.topic, self.kind)
    }

    /// The topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

impl<T: Copy + Send + 'static> Drop for Feed<T> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }
}

fn read_loop<M, T>(
    topic: &str,
    mut sub: Subscription<M>,
    store: &Store<T>,
    stop: &AtomicBool,
    parse: fn(&M) -> Result<T, Reject>,
    stamp: fn(&M) -> f64,
) where
    M: DeserializeOwned + 'static,
    T: Copy,
{
    let mut poll = match Poll::new() {
        Ok(p) => p,
        Err(e) => {
            tracing::error!(topic, error = %e, "ROS 2 reader: no poll; the topic is not read");
            return;
        }
    };
    if let Err(e) = poll.registry().register(&mut sub, Token(1), Interest::READABLE) {
        tracing::error!(topic, error = %e, "ROS 2 reader: cannot register; the topic is not read");
        return;
    }
    let mut events = Events::with_capacity(8);
    while !stop.load(Ordering::Relaxed) {
        if let Err(e) = poll.poll(&mut events, Some(POLL_TIMEOUT))
            && e.kind() != std::io::ErrorKind::Interrupted
        {
            tracing::warn!(topic, error = %e, "ROS 2 reader: poll failed");
            std::thread::sleep(POLL_TIMEOUT);
        }
        // edge-triggered: take everything there is (also after a timeout, which costs one
        // empty take)
        loop {
            match sub.take() {
                Ok(Some((msg, _info))) => store.put(parse(&msg), stamp(&msg), topic),
                Ok(None) => break,
                Err(e) => {
                    // a sample RustDDS could not deserialise (wrong layout): refused, counted
                    let rejected = store.undecodable();
                    if rejected % 100 == 1 {
                        tracing::warn!(topic, error = ?e, rejected, "ROS 2 message could not be decoded");
                    }
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_are_ros2_names() {
        assert!(ros_name("/uuv/sonar/scan").is_ok());
        assert!(ros_name("/odom").is_ok());
        assert_eq!(dds_topic_name("/uuv/odom"), "rt/uuv/odom");
        for bad in ["uuv/odom", "/uuv/", "/uuv//odom", "/", ""] {
            let e = ros_name(bad).expect_err(bad);
            assert!(e.to_string().contains(bad), "{e}");
        }
    }

    #[test]
    fn refusals_are_counted_and_keep_the_last_good_value() {
        let mut l = Latest::<u32>::default();
        let t = Instant::now();
        l.apply(Ok(3), 1.0, t, "/t");
        l.apply(Err(Reject::BeamCount(3)), 2.0, t, "/t");
        assert_eq!(l.value.map(|v| v.0), Some(3));
        assert_eq!((l.received, l.rejected), (2, 1));
        assert_eq!(l.last_reject, Some(Reject::BeamCount(3)));
    }
}
