//! The bridge's per-cycle work allocates nothing (a counting global allocator, every thread
//! counted): the state from a snapshot, the setpoint of a guidance, encoding and sending it,
//! the watchdog; and the reader thread decoding the vehicle's datagrams into the snapshot.

use shared_types::alloc_count::{CountingAllocator, allocations};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    ATTITUDE_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavMessage, MavModeFlag,
    MavState, MavType,
};
use uuv_mavlink::frames::{Anchor, Setpoint, Unwrap, planar_state};
use uuv_mavlink::link::Link;
use uuv_mavlink::watch::{LinkWatch, TickPacing};
use uuv_mavlink::wire::{Counts, Encoder, decode_datagram};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 4,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

#[test]
fn the_cycle_and_the_reader_allocate_nothing() {
    let mut bridge = Link::open("udpin:127.0.0.1:0", 255, 191).expect("bridge");
    let port = bridge.local_addr().expect("addr").port();
    let mut vehicle = Link::open(&format!("udpout:127.0.0.1:{port}"), 1, 1).expect("vehicle");
    let pos = |i: u32| {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: i,
            x: i as f32,
            vx: 1.0,
            ..Default::default()
        })
    };
    let att =
        MavMessage::ATTITUDE(ATTITUDE_DATA { yaw: 0.3, yawspeed: 0.01, ..Default::default() });
    // warm up: the peers learnt, the first messages in, the reader's one-time work done
    bridge
        .wait_for(
            "telemetry",
            Duration::from_secs(5),
            |_| {
                vehicle.send(&heartbeat());
                vehicle.send(&att);
                vehicle.send(&pos(0));
            },
            |s| s.local.is_some() && s.attitude.is_some(),
        )
        .expect("warm-up");
    assert!(bridge.send_heartbeat());
    // The vehicle's own reader thread must be running too: a thread that starts inside the
    // measured window allocates its name (std's per-thread info), which is not the bridge's
    // work (seen under load, 2 runs in 5).
    vehicle
        .wait_for(
            "the bridge's heartbeat",
            Duration::from_secs(5),
            |_| {
                bridge.send_heartbeat();
            },
            |s| s.counts.messages > 0,
        )
        .expect("the vehicle's reader runs");
    let snap = bridge.snapshot();
    let anchor = Anchor::at(100.0, 400.0, &snap.local.expect("fix"));
    let mut unwrap = Unwrap::default();
    let mut watch = LinkWatch::new(Duration::from_secs(2));
    let pacing = TickPacing::new(Duration::from_millis(100));
    let mut enc = Encoder::new(1, 1);
    let datagram_msg = pos(7);
    let mut sink = 0.0;

    let before = allocations();
    let t0 = Instant::now();
    for i in 1..200u32 {
        // the vehicle's telemetry, read by the reader thread
        vehicle.send(&heartbeat());
        vehicle.send(&pos(i));
        // the cycle's side
        let s = bridge.snapshot();
        let (att, fix) = (s.attitude.expect("att"), s.local.expect("fix"));
        let psi = unwrap.next(att.yaw_rad);
        let (x, y, psi, u, v, r) = planar_state(&anchor, psi, &att, &fix);
        sink += x + y + psi + u + v + r;
        let sp = Setpoint::from_guidance(psi, 0.1, 4.0).expect("finite");
        assert!(bridge.send_setpoint(&sp, i));
        let _ = watch.check(Instant::now(), s.heartbeat_at);
        let _ = watch.deadline(s.heartbeat_at);
        let _ = pacing.due(t0, i % 11);
        // decoding a datagram on this thread too
        let mut c = Counts::default();
        decode_datagram(enc.encode(&datagram_msg), |v| c.add(&v));
        assert_eq!(c.messages, 1);
        std::thread::sleep(Duration::from_micros(200));
    }
    // let the reader finish the last datagrams
    std::thread::sleep(Duration::from_millis(50));
    let after = allocations();
    assert_eq!(after - before, 0, "allocations in the cycle's work or the reader");
    assert!(sink.is_finite());
    assert!(bridge.snapshot().counts.messages > 300, "the reader kept reading");
}
