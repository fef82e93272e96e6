//! IPC latency over iceoryx2 with the runtime's own plumbing (`shared_types::ipc`): loaned
//! samples, event notifications, WaitSet wake-ups, one node per thread (the same code path as
//! between processes: shared memory + event fds).
//!
//! `cargo bench -p uuv-bench --bench ipc`
//! - `ipc/round_trip_sonar_frame_guidance`: a SonarFrame out, a Guidance back.
//! - `ipc/lockstep_cycle_no_compute`: the full message pattern of one lockstep decision cycle
//!   (ClockTick -> VehicleState(k,0) -> SonarFrame -> Guidance -> 10 x (Actuation ->
//!   VehicleState) -> WorldStatus), 25 hops across 5 threads with no compute: the runtime's
//!   per-cycle IPC overhead (target < 1 ms). With `UUV_MULTIBEAM_BYTES=N` (e.g. 524288 or
//!   4194304) the sonar stage also sends an N-byte multibeam image per cycle, a loaned
//!   shared-memory slice it fills in place before the frame, and the inference stage reads one
//!   word per 4 KiB page of it (`UUV_MULTIBEAM_READ=all`: every byte) before it answers: the
//!   cycle with a multibeam-sized sonar payload (`lockstep_cycle_multibeam_<N/1024>KiB`).
//! - `ipc/round_trip_sonar_frame_guidance_uds` and `..._crossbeam`: the same hop (a
//!   SonarFrame's bytes out, a Guidance's back) over a Unix domain socket pair between two
//!   threads and over in-process crossbeam channels, in the same run, as reference points.
//!   After the criterion groups, each of the three transports is also timed one round trip
//!   at a time ([`PER_HOP_SAMPLES`]) and its p50 / p99 / max printed (`peer: ...` lines).
//! - `peer: iceoryx2-polled` / `uds-polled`: the same hop with both ends busy-polling, to
//!   split the event-driven figures into transport and wake-up (the runtime never polls).
//!
//! `UUV_HOG=N` runs N busy threads (a CPU hog) for the whole bench run: the same figures
//! under load.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use iceoryx2::prelude::*;
use shared_types::ipc::{Inbox, Open, RunIpc, Topic, TopicServices};
use shared_types::{
    Actuation, CONTROL_TICKS_PER_DECISION, ClockTick, Guidance, SonarFrame, VehicleState,
    WorldStatus,
};

type Ws = WaitSet<iceoryx2::service::ipc::Service>;

fn run_ipc(tag: &str) -> RunIpc {
    let id = format!("bench-{tag}-{}", std::process::id());
    let run = RunIpc::with_default_root(&id).expect("run id");
    run.remove_leftovers();
    run.secure_root(Some(&shared_types::ipc::default_root_base())).expect("private root");
    run
}

fn open<T: core::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<iceoryx2::service::ipc::Service>,
    topic: Topic,
) -> TopicServices<T> {
    TopicServices::open(node, topic, Open::Create { deadline: None }).expect("service")
}

/// Waits on `ws` until woken (or 50 ms passed, to notice `stop`).
fn wait(ws: &Ws) {
    let _ = ws.wait_and_process_once_with_timeout(
        |_| CallbackProgression::Continue,
        Duration::from_millis(50),
    );
}

fn spawn_stage(
    run: &RunIpc,
    name: &'static str,
    stop: &Arc<AtomicBool>,
    body: impl FnOnce(Node<iceoryx2::service::ipc::Service>, Arc<AtomicBool>) + Send + 'static,
) -> JoinHandle<()> {
    let run = run.clone();
    let stop = stop.clone();
    std::thread::spawn(move || {
        let node = run.node(name, false).expect("node");
        body(node, stop);
    })
}

fn attach<'a, T: core::fmt::Debug + ZeroCopySend + Copy + 'static>(
    ws: &'a Ws,
    inbox: &'a Inbox<T>,
) -> WaitSetGuard<'a, 'a, iceoryx2::service::ipc::Service> {
    ws.attach_notification(inbox.listener().expect("listener")).expect("attach")
}

/// Round trips timed one at a time per transport for the percentile lines.
const PER_HOP_SAMPLES: usize = 20_000;

/// Times `n` single calls of `once` and prints their p50 / p99 / max (microseconds).
fn per_hop(name: &str, n: usize, mut once: impl FnMut()) {
    for _ in 0..n / 10 {
        once(); // warm-up
    }
    let mut ns: Vec<u64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            once();
            t.elapsed().as_nanos() as u64
        })
        .collect();
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0;
    println!(
        "peer: {name:<15} round trip SonarFrame -> Guidance, {n} samples: p50 {:.2} us, p99 {:.2} us, max {:.2} us",
        q(0.5),
        q(0.99),
        q(1.0)
    );
}

fn round_trip(c: &mut Criterion) {
    let run = run_ipc("rt");
    let stop = Arc::new(AtomicBool::new(false));
    let echo = spawn_stage(&run, "echo", &stop, |node, stop| {
        let frames = open::<SonarFrame>(&node, Topic::SonarFrame);
        let guid = open::<Guidance>(&node, Topic::Guidance);
        let inbox = frames.inbox(16, true).expect("inbox");
        let mut out = guid.outbox().expect("outbox");
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let _g = attach(&ws, &inbox);
        while !stop.load(Ordering::Relaxed) {
            wait(&ws);
            let mut last = None;
            inbox.take(|f| last = Some(f.cycle)).expect("take");
            if let Some(k) = last {
                out.publish(Guidance { cycle: k, ..Default::default() }).expect("publish");
            }
        }
    });
    {
        let node = run.node("client", false).expect("node");
        let frames = open::<SonarFrame>(&node, Topic::SonarFrame);
        let guid = open::<Guidance>(&node, Topic::Guidance);
        let mut out = frames.outbox().expect("outbox");
        let inbox = guid.inbox(16, true).expect("inbox");
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let _g = attach(&ws, &inbox);
        std::thread::sleep(Duration::from_millis(100));
        let mut k = 0u64;
        let once = || {
            k += 1;
            out.publish(SonarFrame { cycle: k, ..Default::default() }).expect("publish");
            let mut got = false;
            while !got {
                wait(&ws);
                inbox.take(|r| got |= r.cycle == k).expect("take");
            }
        };
        bench_hop(c, "round_trip_sonar_frame_guidance", "iceoryx2", once);
        stop.store(true, Ordering::Relaxed);
        let _ = echo.join();
    }
    run.remove_leftovers();
}

const FRAME_BYTES: usize = size_of::<SonarFrame>();
const GUIDANCE_BYTES: usize = size_of::<Guidance>();

/// The criterion bench `ipc/<id>` of one round trip `once`, then its per-hop percentiles
/// (`peer: <label> ...`).
fn bench_hop(c: &mut Criterion, id: &str, label: &str, mut once: impl FnMut()) {
    let mut g = c.benchmark_group("ipc");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    g.bench_function(id, |b| b.iter(&mut once));
    g.finish();
    per_hop(label, PER_HOP_SAMPLES, once);
}

/// Reads exactly `buf.len()` bytes, blocking; false at EOF or on an error.
fn read_blocking(s: &mut UnixStream, buf: &mut [u8]) -> bool {
    s.read_exact(buf).is_ok()
}

/// Reads exactly `buf.len()` bytes from a non-blocking socket, spinning; false at EOF or on
/// an error.
fn read_spinning(s: &mut UnixStream, buf: &mut [u8]) -> bool {
    let mut at = 0;
    while at < buf.len() {
        match s.read(&mut buf[at..]) {
            Ok(0) => return false,
            Ok(n) => at += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::hint::spin_loop(),
            Err(_) => return false,
        }
    }
    true
}

type SocketRead = fn(&mut UnixStream, &mut [u8]) -> bool;

/// A socket pair with an echo thread on one end answering each frame's bytes with a
/// guidance's carrying the same cycle (first eight bytes); returns the round trip on the
/// other end (`read`s with `read`) and the echo thread, which ends when the round trip drops.
fn uds_echo(read: SocketRead, non_blocking: bool) -> (impl FnMut(), JoinHandle<()>) {
    let (mut client, mut server) = UnixStream::pair().expect("socket pair");
    client.set_nonblocking(non_blocking).expect("socket mode");
    server.set_nonblocking(non_blocking).expect("socket mode");
    let echo = std::thread::spawn(move || {
        let mut frame = [0u8; FRAME_BYTES];
        let mut guidance = [0u8; GUIDANCE_BYTES];
        while read(&mut server, &mut frame) {
            guidance[..8].copy_from_slice(&frame[..8]);
            if server.write_all(&guidance).is_err() {
                break;
            }
        }
    });
    let mut frame = [0u8; FRAME_BYTES];
    let mut guidance = [0u8; GUIDANCE_BYTES];
    let mut k = 0u64;
    let once = move || {
        k += 1;
        frame[..8].copy_from_slice(&k.to_le_bytes());
        client.write_all(&frame).expect("write");
        assert!(read(&mut client, &mut guidance), "echo closed");
        assert_eq!(guidance[..8], k.to_le_bytes());
    };
    (once, echo)
}

/// The same hop over a Unix domain socket pair (blocking reads): a frame's bytes out, a
/// guidance's bytes back with the cycle.
fn round_trip_uds(c: &mut Criterion) {
    let (mut once, echo) = uds_echo(read_blocking, false);
    bench_hop(c, "round_trip_sonar_frame_guidance_uds", "uds", &mut once);
    drop(once);
    let _ = echo.join();
}

/// The same hop over in-process crossbeam channels (one slot each way).
fn round_trip_crossbeam(c: &mut Criterion) {
    let (frame_tx, frame_rx) = crossbeam::channel::bounded::<SonarFrame>(1);
    let (guid_tx, guid_rx) = crossbeam::channel::bounded::<Guidance>(1);
    let echo = std::thread::spawn(move || {
        for f in frame_rx.iter() {
            if guid_tx.send(Guidance { cycle: f.cycle, ..Default::default() }).is_err() {
                break;
            }
        }
    });
    let mut k = 0u64;
    let mut once = || {
        k += 1;
        frame_tx.send(SonarFrame { cycle: k, ..Default::default() }).expect("send");
        let g = guid_rx.recv().expect("recv");
        assert_eq!(g.cycle, k);
    };
    bench_hop(c, "round_trip_sonar_frame_guidance_crossbeam", "crossbeam", &mut once);
    drop(frame_tx);
    let _ = echo.join();
}

/// The same hop with both ends busy-polling (no event, no WaitSet, no blocking read), for
/// iceoryx2 (`publish_quiet` + `drain`: the zero-copy data path alone) and for the Unix socket
/// (non-blocking reads): what each transport costs without the kernel wake-up that the
/// event-driven figures above pay. The runtime never polls (it would spin a core per
/// service); these lines only split the event-driven hop into transport and wake-up. Printed
/// as `peer: ...-polled` lines, after the event-driven ones.
fn polled_reference(_: &mut Criterion) {
    let run = run_ipc("poll");
    let stop = Arc::new(AtomicBool::new(false));
    let echo = spawn_stage(&run, "echo", &stop, |node, stop| {
        let frames = open::<SonarFrame>(&node, Topic::SonarFrame);
        let guid = open::<Guidance>(&node, Topic::Guidance);
        let inbox = frames.inbox(16, false).expect("inbox");
        let mut out = guid.outbox().expect("outbox");
        while !stop.load(Ordering::Relaxed) {
            let mut last = None;
            inbox.drain(|f| last = Some(f.cycle)).expect("drain");
            if let Some(k) = last {
                out.publish_quiet(Guidance { cycle: k, ..Default::default() }).expect("publish");
            } else {
                std::hint::spin_loop();
            }
        }
    });
    {
        let node = run.node("client", false).expect("node");
        let frames = open::<SonarFrame>(&node, Topic::SonarFrame);
        let guid = open::<Guidance>(&node, Topic::Guidance);
        let mut out = frames.outbox().expect("outbox");
        let inbox = guid.inbox(16, false).expect("inbox");
        std::thread::sleep(Duration::from_millis(100));
        let mut k = 0u64;
        per_hop("iceoryx2-polled", PER_HOP_SAMPLES, || {
            k += 1;
            out.publish_quiet(SonarFrame { cycle: k, ..Default::default() }).expect("publish");
            let mut got = false;
            while !got {
                inbox.drain(|r| got |= r.cycle == k).expect("drain");
                std::hint::spin_loop();
            }
        });
        stop.store(true, Ordering::Relaxed);
        let _ = echo.join();
    }
    run.remove_leftovers();

    let (once, echo) = uds_echo(read_spinning, true);
    per_hop("uds-polled", PER_HOP_SAMPLES, once);
    let _ = echo.join();
}

/// `UUV_MULTIBEAM_BYTES`: the multibeam image of [`lockstep_cycle`], bytes (0: none).
fn multibeam_bytes() -> usize {
    std::env::var("UUV_MULTIBEAM_BYTES").ok().and_then(|v| v.parse().ok()).unwrap_or(0)
}

/// The multibeam image's service, the same settings at both ends: one chunk in flight.
fn multibeam_service(
    node: &Node<iceoryx2::service::ipc::Service>,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    iceoryx2::service::ipc::Service,
    [u8],
    (),
> {
    node.service_builder(&ServiceName::new("uuv/bench/multibeam").expect("service name"))
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .open_or_create()
        .expect("multibeam service")
}

/// What the inference stage reads of the image: one u64 per 4 KiB page, or every byte.
fn read_image(image: &[u8], all: bool) -> u64 {
    if all {
        // Word by word (memory-bound, like a consumer that uses the whole frame).
        image.chunks_exact(8).fold(0u64, |acc, c| {
            acc.wrapping_add(u64::from_le_bytes(c.try_into().expect("8 bytes")))
        })
    } else {
        image.chunks(4096).map(|c| u64::from(c[0])).sum()
    }
}

fn lockstep_cycle(c: &mut Criterion) {
    let run = run_ipc("ls");
    let image_bytes = multibeam_bytes();
    let read_all = std::env::var("UUV_MULTIBEAM_READ").is_ok_and(|v| v == "all");
    let stop = Arc::new(AtomicBool::new(false));
    let ticks = CONTROL_TICKS_PER_DECISION;
    let mut threads = Vec::new();
    // dynamics: clock -> VS(k,0); actuation (k,j) -> VS(k,j+1)
    threads.push(spawn_stage(&run, "dyn", &stop, move |node, stop| {
        let clock = open::<ClockTick>(&node, Topic::Clock).inbox(16, true).expect("inbox");
        let act = open::<Actuation>(&node, Topic::Actuation).inbox(16, true).expect("inbox");
        let mut vs = open::<VehicleState>(&node, Topic::VehicleState).outbox().expect("outbox");
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let (_a, _b) = (attach(&ws, &clock), attach(&ws, &act));
        while !stop.load(Ordering::Relaxed) {
            wait(&ws);
            let mut k = None;
            clock.take(|t| k = Some(t.cycle)).expect("take");
            if let Some(k) = k {
                vs.publish(VehicleState { cycle: k, tick: 0, ..Default::default() })
                    .expect("publish");
            }
            let mut acts = [(0u64, 0u32); 16];
            let mut n = 0;
            act.take(|a| {
                acts[n] = (a.cycle, a.tick);
                n += 1;
            })
            .expect("take");
            for &(c, j) in &acts[..n] {
                vs.publish(VehicleState { cycle: c, tick: j + 1, ..Default::default() })
                    .expect("publish");
            }
        }
    }));
    // sonar: VS(k,0) -> SonarFrame(k); VS(k,10) -> WorldStatus (end of cycle)
    threads.push(spawn_stage(&run, "sonar", &stop, move |node, stop| {
        let vs = open::<VehicleState>(&node, Topic::VehicleState).inbox(32, true).expect("inbox");
        let mut frame = open::<SonarFrame>(&node, Topic::SonarFrame).outbox().expect("outbox");
        let mut world = open::<WorldStatus>(&node, Topic::WorldStatus).outbox().expect("outbox");
        let image = (image_bytes > 0).then(|| {
            multibeam_service(&node)
                .publisher_builder()
                .initial_max_slice_len(image_bytes)
                .allocation_strategy(AllocationStrategy::Static)
                .max_loaned_samples(1)
                .create()
                .expect("multibeam publisher")
        });
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let _a = attach(&ws, &vs);
        while !stop.load(Ordering::Relaxed) {
            wait(&ws);
            let mut got = [(0u64, 0u32); 32];
            let mut n = 0;
            vs.take(|v| {
                got[n] = (v.cycle, v.tick);
                n += 1;
            })
            .expect("take");
            for &(k, j) in &got[..n] {
                if j == 0 {
                    if let Some(p) = &image {
                        let mut sample = p.loan_slice_uninit(image_bytes).expect("loan");
                        let buf = sample.payload_mut();
                        // SAFETY: `buf` is the loaned slice of `image_bytes` bytes; every byte
                        // is written before `assume_init`.
                        let sample = unsafe {
                            std::ptr::write_bytes(buf.as_mut_ptr(), k as u8, image_bytes);
                            sample.assume_init()
                        };
                        sample.send().expect("send the image");
                    }
                    frame.publish(SonarFrame { cycle: k, ..Default::default() }).expect("publish");
                } else if j == ticks {
                    world
                        .publish(WorldStatus { cycle: k, sim_time_s: 1.0, ..Default::default() })
                        .expect("publish");
                } else {
                    world
                        .publish_quiet(WorldStatus { cycle: k, ..Default::default() })
                        .expect("publish");
                }
            }
        }
    }));
    // inference: SonarFrame(k) -> Guidance(k)
    threads.push(spawn_stage(&run, "inference", &stop, move |node, stop| {
        let frames = open::<SonarFrame>(&node, Topic::SonarFrame).inbox(16, true).expect("inbox");
        let mut guid = open::<Guidance>(&node, Topic::Guidance).outbox().expect("outbox");
        let images = (image_bytes > 0).then(|| {
            multibeam_service(&node).subscriber_builder().create().expect("multibeam subscriber")
        });
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let _a = attach(&ws, &frames);
        let mut sink = 0u64;
        while !stop.load(Ordering::Relaxed) {
            wait(&ws);
            let mut k = None;
            frames.take(|f| k = Some(f.cycle)).expect("take");
            if let Some(k) = k {
                if let Some(sub) = &images {
                    // The image of this cycle was sent before its frame.
                    let s = sub.receive().expect("receive").expect("the cycle's image");
                    assert_eq!(s.payload().first(), Some(&(k as u8)), "image of cycle {k}");
                    sink = sink.wrapping_add(read_image(s.payload(), read_all));
                }
                guid.publish(Guidance { cycle: k, ..Default::default() }).expect("publish");
            }
        }
        std::hint::black_box(sink);
    }));
    // control: Guidance(k) + VS(k,j) -> Actuation(k,j), j < 10
    threads.push(spawn_stage(&run, "control", &stop, move |node, stop| {
        let guid = open::<Guidance>(&node, Topic::Guidance).inbox(16, true).expect("inbox");
        let vs = open::<VehicleState>(&node, Topic::VehicleState).inbox(32, true).expect("inbox");
        let mut act = open::<Actuation>(&node, Topic::Actuation).outbox().expect("outbox");
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let (_a, _b) = (attach(&ws, &guid), attach(&ws, &vs));
        let mut have_guidance: Option<u64> = None;
        let mut pending: Option<(u64, u32)> = None;
        while !stop.load(Ordering::Relaxed) {
            wait(&ws);
            vs.take(|v| {
                if v.tick < ticks {
                    pending = Some((v.cycle, v.tick));
                }
            })
            .expect("take");
            guid.take(|g| have_guidance = Some(g.cycle)).expect("take");
            if let (Some(g), Some((k, j))) = (have_guidance, pending)
                && g == k
            {
                pending = None;
                act.publish(Actuation { cycle: k, tick: j, ..Default::default() })
                    .expect("publish");
            }
        }
    }));
    {
        let node = run.node("supervisor", false).expect("node");
        let mut clock = open::<ClockTick>(&node, Topic::Clock).outbox().expect("outbox");
        let world = open::<WorldStatus>(&node, Topic::WorldStatus).inbox(64, true).expect("inbox");
        let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().expect("ws");
        let _g = attach(&ws, &world);
        std::thread::sleep(Duration::from_millis(200));
        let mut k = 0u64;
        let mut g = c.benchmark_group("ipc");
        g.measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
        let id = if image_bytes == 0 {
            "lockstep_cycle_no_compute".to_string()
        } else {
            format!(
                "lockstep_cycle_multibeam_{}KiB{}",
                image_bytes / 1024,
                if read_all { "_read_all" } else { "" }
            )
        };
        g.bench_function(&id, |b| {
            b.iter_custom(|iters| {
                let start = Instant::now();
                for _ in 0..iters {
                    k += 1;
                    clock.publish(ClockTick { cycle: k, ..Default::default() }).expect("publish");
                    let mut done = false;
                    while !done {
                        wait(&ws);
                        world.take(|w| done |= w.cycle == k && w.sim_time_s == 1.0).expect("take");
                    }
                }
                start.elapsed()
            })
        });
        g.finish();
        stop.store(true, Ordering::Relaxed);
        for t in threads {
            let _ = t.join();
        }
    }
    run.remove_leftovers();
}

/// Starts `UUV_HOG` busy threads (none when unset); they spin until the process ends.
fn hog(_: &mut Criterion) {
    let n: usize = std::env::var("UUV_HOG").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    for _ in 0..n {
        std::thread::spawn(|| {
            let mut x = 0u64;
            loop {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        });
    }
    if n > 0 {
        println!("CPU hog: {n} busy threads");
    }
}

criterion_group!(
    benches,
    hog,
    round_trip,
    round_trip_uds,
    round_trip_crossbeam,
    polled_reference,
    lockstep_cycle
);
criterion_main!(benches);
