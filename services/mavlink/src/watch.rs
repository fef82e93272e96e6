//! The bridge's clocks: the heartbeat watchdog and the pacing of a cycle's control-tick
//! states.
//!
//! **Heartbeat fail-safe.** The link is lost when no vehicle `HEARTBEAT` arrived for more than
//! `timeout` (default 2 s; ArduPilot sends one per second). The bridge checks at every wake of
//! its loop (at least every health interval, 0.1 s, and at the watchdog's own deadline), so a
//! loss is seen at most one wake after `timeout`: within 2.1 s of the last heartbeat by
//! default. A lost link stays lost for the rest of the run (the mission is over: the
//! supervisor aborts it); heartbeats that come back are reported ([`LinkEvent::Back`]) but
//! never resume the mission's setpoints.

use std::time::{Duration, Instant};

/// What changed on the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkEvent {
    /// No heartbeat for `silence` (> the timeout).
    Lost {
        /// Time since the last heartbeat.
        silence: Duration,
    },
    /// A heartbeat after the loss.
    Back,
}

/// The heartbeat watchdog.
#[derive(Debug, Clone)]
pub struct LinkWatch {
    timeout: Duration,
    lost: bool,
    lost_heartbeat: Option<Instant>,
    back_reported: bool,
}

impl LinkWatch {
    /// A watchdog with this timeout.
    pub fn new(timeout: Duration) -> Self {
        Self { timeout, lost: false, lost_heartbeat: None, back_reported: false }
    }

    /// Whether the link was lost (it stays lost).
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Checks the last heartbeat at `now`; `None` when nothing changed.
    pub fn check(&mut self, now: Instant, last_heartbeat: Option<Instant>) -> Option<LinkEvent> {
        let hb = last_heartbeat?;
        if self.lost {
            if !self.back_reported && self.lost_heartbeat.is_some_and(|l| hb > l) {
                self.back_reported = true;
                return Some(LinkEvent::Back);
            }
            return None;
        }
        let silence = now.saturating_duration_since(hb);
        if silence > self.timeout {
            self.lost = true;
            self.lost_heartbeat = Some(hb);
            return Some(LinkEvent::Lost { silence });
        }
        None
    }

    /// When the link will count as lost if no heartbeat comes; `None` once lost.
    pub fn deadline(&self, last_heartbeat: Option<Instant>) -> Option<Instant> {
        if self.lost {
            return None;
        }
        // one millisecond past the timeout, so the check at the deadline sees `silence > timeout`
        last_heartbeat.map(|hb| hb + self.timeout + Duration::from_millis(1))
    }
}

/// The wall-clock instants of a cycle's control-tick states: state (k, j) is published at
/// `tick_at + j * spacing`, with `spacing` = 9 % of the wall period, so the last one (j = 10)
/// goes out at 90 % of the period and the sonar's end-of-cycle status reaches the supervisor
/// before the next tick.
#[derive(Debug, Clone, Copy)]
pub struct TickPacing {
    spacing: Duration,
}

impl TickPacing {
    /// Fraction of the wall period between two control-tick states.
    pub const SPACING_FRACTION: f64 = 0.09;

    /// The pacing for a wall period (`1 s / time_scale`).
    pub fn new(period_wall: Duration) -> Self {
        Self { spacing: period_wall.mul_f64(Self::SPACING_FRACTION) }
    }

    /// When state (k, j) is due, tick k having arrived at `tick_at`.
    pub fn due(&self, tick_at: Instant, j: u32) -> Instant {
        tick_at + self.spacing * j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stopped_heartbeat_is_lost_just_past_the_timeout_and_stays_lost() {
        let t0 = Instant::now();
        let mut w = LinkWatch::new(Duration::from_secs(2));
        assert_eq!(w.check(t0, None), None, "no heartbeat yet is the start-up's business");
        assert_eq!(w.check(t0 + Duration::from_millis(1999), Some(t0)), None);
        assert_eq!(
            w.check(t0 + Duration::from_secs(2), Some(t0)),
            None,
            "exactly 2 s is not > 2 s"
        );
        let d = w.deadline(Some(t0)).expect("deadline");
        assert!(d > t0 + Duration::from_secs(2) && d < t0 + Duration::from_millis(2002));
        let e = w.check(d, Some(t0));
        assert_eq!(e, Some(LinkEvent::Lost { silence: d - t0 }));
        assert!(w.is_lost());
        assert_eq!(w.deadline(Some(t0)), None);
        // still the same silent heartbeat: nothing new
        assert_eq!(w.check(d + Duration::from_secs(1), Some(t0)), None);
        // a heartbeat comes back: reported once, the link stays lost
        let back = d + Duration::from_secs(2);
        assert_eq!(w.check(back, Some(back)), Some(LinkEvent::Back));
        assert_eq!(w.check(back + Duration::from_secs(1), Some(back)), None);
        assert!(w.is_lost());
    }

    #[test]
    fn regular_heartbeats_never_trip_it() {
        let t0 = Instant::now();
        let mut w = LinkWatch::new(Duration::from_secs(2));
        for s in 0..100u64 {
            let hb = t0 + Duration::from_secs(s);
            assert_eq!(w.check(hb + Duration::from_millis(1999), Some(hb)), None);
        }
        assert!(!w.is_lost());
    }

    #[test]
    fn the_cycle_ends_before_the_next_tick() {
        let p = TickPacing::new(Duration::from_millis(50));
        let t0 = Instant::now();
        assert_eq!(p.due(t0, 0), t0);
        assert_eq!(p.due(t0, 10) - t0, Duration::from_micros(45_000));
    }
}
