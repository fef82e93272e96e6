//! Zero-copy where it matters (issue 24, item 4): one payload from a producer thread to a
//! consumer thread and a one-byte acknowledgement back, over iceoryx2 (a loaned shared-memory
//! slice and an event; the producer writes the payload in place, the consumer reads it in
//! place) and over a Unix stream socket pair (the producer writes the payload into its own
//! buffer, `write` copies it into the kernel, `read` copies it out into the consumer's), for
//! payloads from 1 KiB (the project's 80-beam sonar frame is 0.7 KiB) to 4 MiB (a multibeam or
//! imaging sonar frame is 0.5-4 MiB). Both ends block (an event wake-up / a blocking read):
//! the runtime never busy-polls. Both producers fill every byte and both consumers read every
//! byte (a checksum), so the difference is the transport: the copies and the socket's
//! buffer-sized chunks.
//!
//! Per size, rounds of [`BLOCK`] round trips alternate between the transports until each has
//! its samples; each round trip is timed alone (p50 / p99 / max), and the throughput with one
//! message in flight is size / p50.
//!
//! `cargo run --release -p uuv-bench --example payload [-- OUT_DIR]` writes `payload.csv`,
//! `payload.md` and `payload.png` (default `bench/results/payload-<pid>/`).

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use plotters::prelude::*;
use shared_types::ipc::RunIpc;

type Svc = iceoryx2::service::ipc::Service;

/// Payload sizes, bytes.
const SIZES: [usize; 7] = [1 << 10, 4 << 10, 16 << 10, 64 << 10, 256 << 10, 1 << 20, 4 << 20];
/// Round trips per transport and size (fewer for the large sizes: each costs milliseconds).
fn samples(size: usize) -> usize {
    if size >= 1 << 20 { 300 } else { 2000 }
}
/// Round trips of one transport before switching to the other.
const BLOCK: usize = 50;
/// How long a wait may take before the bench gives up (a lost wake-up would hang it).
const WAIT: Duration = Duration::from_secs(5);

/// Sums the payload as u64 words: the consumer reads every byte.
fn checksum(b: &[u8]) -> u64 {
    let mut s = 0u64;
    let mut chunks = b.chunks_exact(8);
    for c in &mut chunks {
        s = s.wrapping_add(u64::from_le_bytes(c.try_into().unwrap_or([0; 8])));
    }
    for &x in chunks.remainder() {
        s = s.wrapping_add(x as u64);
    }
    s
}

/// The byte every position of message `k` holds (the producer writes the whole payload, at
/// memset speed, in both transports).
fn fill(k: u64) -> u8 {
    k as u8
}

/// How much of the payload the consumer reads.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Reads {
    /// Every byte (a checksum over u64 words): an image processed whole.
    All,
    /// One u64 per 4 KiB page: a consumer that looks at part of the frame.
    Pages,
}

/// What the consumer reads of `b`, as a sum.
fn consume(b: &[u8], how: Reads) -> u64 {
    match how {
        Reads::All => checksum(b),
        Reads::Pages => b.chunks(4096).map(|c| c[0] as u64).sum(),
    }
}

/// One transport's producer side: `round(k, size)` sends message `k` and waits for its ack.
trait Transport {
    fn round(&mut self, k: u64, size: usize) -> Result<(), String>;
}

struct Iox {
    publisher: iceoryx2::port::publisher::Publisher<Svc, [u8], ()>,
    notify: iceoryx2::port::notifier::Notifier<Svc>,
    acks: iceoryx2::port::listener::Listener<Svc>,
    _node: Node<Svc>,
}

impl Transport for Iox {
    fn round(&mut self, k: u64, size: usize) -> Result<(), String> {
        let mut sample =
            self.publisher.loan_slice_uninit(size).map_err(|e| format!("loan: {e:?}"))?;
        let buf = sample.payload_mut();
        // SAFETY: `buf` is the loaned slice of `size` bytes; every byte is written before
        // `assume_init`.
        let sample = unsafe {
            std::ptr::write_bytes(buf.as_mut_ptr(), fill(k), size);
            sample.assume_init()
        };
        sample.send().map_err(|e| format!("send: {e:?}"))?;
        self.notify.notify().map_err(|e| format!("notify: {e:?}"))?;
        let mut got = 0;
        while got == 0 {
            got = self.acks.timed_wait(|_| {}, WAIT).map_err(|e| format!("ack wait: {e:?}"))?;
            if got == 0 {
                return Err(format!("no ack of message {k} within {WAIT:?}"));
            }
        }
        Ok(())
    }
}

struct Uds {
    sock: UnixStream,
    buf: Vec<u8>,
}

impl Transport for Uds {
    fn round(&mut self, k: u64, size: usize) -> Result<(), String> {
        self.buf[..size].fill(fill(k));
        self.sock.write_all(&(size as u64).to_le_bytes()).map_err(|e| e.to_string())?;
        self.sock.write_all(&self.buf[..size]).map_err(|e| e.to_string())?;
        let mut ack = [0u8; 1];
        self.sock.read_exact(&mut ack).map_err(|e| format!("ack: {e}"))?;
        Ok(())
    }
}

/// The payload service with the same settings on both ends.
fn payload_service(
    node: &Node<Svc>,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()> {
    node.service_builder(&service_name("data"))
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .open_or_create()
        .expect("payload service")
}

fn service_name(s: &str) -> ServiceName {
    ServiceName::new(&format!("uuv/bench/payload/{s}")).expect("service name")
}

/// The iceoryx2 pair: the producer's ports (this thread's node), and the consumer thread
/// with its own node, started and subscribed before this returns.
fn iceoryx2_pair(
    run: &RunIpc,
    stop: &Arc<AtomicBool>,
    how: Reads,
) -> (Iox, std::thread::JoinHandle<()>) {
    let node = run.node("payload-producer", false).expect("node");
    let data = payload_service(&node);
    let publisher = data
        .publisher_builder()
        .initial_max_slice_len(*SIZES.last().unwrap_or(&1))
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .expect("publisher");
    let ready =
        node.service_builder(&service_name("ready")).event().open_or_create().expect("event");
    let done = node.service_builder(&service_name("ack")).event().open_or_create().expect("event");
    let notify = ready.notifier_builder().create().expect("notifier");
    let acks = done.listener_builder().create().expect("listener");
    let (run2, stop2) = (run.clone(), stop.clone());
    let (up, is_up) = std::sync::mpsc::channel::<()>();
    let consumer = std::thread::spawn(move || {
        let node = run2.node("payload-consumer", false).expect("node");
        let data = payload_service(&node);
        let subscriber = data.subscriber_builder().create().expect("subscriber");
        let ready =
            node.service_builder(&service_name("ready")).event().open_or_create().expect("event");
        let done =
            node.service_builder(&service_name("ack")).event().open_or_create().expect("event");
        let wakes = ready.listener_builder().create().expect("listener");
        let ack = done.notifier_builder().create().expect("notifier");
        let _ = up.send(());
        let mut sink = 0u64;
        while !stop2.load(Ordering::Relaxed) {
            match wakes.timed_wait(|_| {}, Duration::from_millis(100)) {
                Ok(0) => continue,
                Ok(_) => {}
                Err(e) => panic!("consumer wait: {e:?}"),
            }
            while let Some(s) = subscriber.receive().expect("receive") {
                sink = sink.wrapping_add(consume(s.payload(), how));
                drop(s);
                ack.notify().expect("ack");
            }
        }
        std::hint::black_box(sink);
    });
    is_up.recv_timeout(Duration::from_secs(30)).expect("the iceoryx2 consumer did not start");
    (Iox { publisher, notify, acks, _node: node }, consumer)
}

fn uds_pair(how: Reads) -> (Uds, std::thread::JoinHandle<()>) {
    let (client, mut server) = UnixStream::pair().expect("socket pair");
    let consumer = std::thread::spawn(move || {
        let mut buf = vec![0u8; *SIZES.last().unwrap_or(&1)];
        let mut sink = 0u64;
        loop {
            let mut len = [0u8; 8];
            if server.read_exact(&mut len).is_err() {
                break; // the producer closed the socket
            }
            let n = u64::from_le_bytes(len) as usize;
            if n > buf.len() || server.read_exact(&mut buf[..n]).is_err() {
                break;
            }
            sink = sink.wrapping_add(consume(&buf[..n], how));
            if server.write_all(&[1]).is_err() {
                break;
            }
        }
        std::hint::black_box(sink);
    });
    (Uds { sock: client, buf: vec![0u8; *SIZES.last().unwrap_or(&1)] }, consumer)
}

/// p50 / p99 / max of nanosecond samples, microseconds.
fn quantiles(ns: &mut [u64]) -> [f64; 3] {
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0;
    [q(0.5), q(0.99), q(1.0)]
}

struct Row {
    how: Reads,
    size: usize,
    iox: [f64; 3],
    uds: [f64; 3],
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // `--replot DIR`: draw DIR/payload.png again from DIR/payload.csv.
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--replot") {
        let dir = PathBuf::from(args.get(2).ok_or("--replot needs the folder")?);
        let rows = read_csv(&dir.join("payload.csv"))?;
        draw(&dir.join("payload.png"), &rows, "")?;
        println!("{}", dir.join("payload.png").display());
        return Ok(());
    }
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(format!("bench/results/payload-{}", std::process::id())));
    std::fs::create_dir_all(&out)?;
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_default();
    println!(
        "CPU: {cpu}, {} cores",
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0)
    );
    let run = RunIpc::with_default_root(&format!("bench-payload-{}", std::process::id()))?;
    run.remove_leftovers();
    run.secure_root(Some(&shared_types::ipc::default_root_base()))?;
    let mut rows = Vec::new();
    let mut k = 0u64;
    for how in [Reads::All, Reads::Pages] {
        println!("consumer reads {how:?}");
        let stop = Arc::new(AtomicBool::new(false));
        let (mut iox, iox_consumer) = iceoryx2_pair(&run, &stop, how);
        let (mut uds, uds_consumer) = uds_pair(how);
        for size in SIZES {
            let n = samples(size);
            let (mut a, mut b) = (Vec::with_capacity(n), Vec::with_capacity(n));
            // Warm-up: page in the buffers and the shared segment.
            for _ in 0..20 {
                k += 1;
                iox.round(k, size)?;
                uds.round(k, size)?;
            }
            while a.len() < n {
                for (t, into) in [(&mut iox as &mut dyn Transport, &mut a), (&mut uds, &mut b)] {
                    for _ in 0..BLOCK.min(n - into.len()) {
                        k += 1;
                        let t0 = Instant::now();
                        t.round(k, size)?;
                        into.push(t0.elapsed().as_nanos() as u64);
                    }
                }
            }
            let row = Row { how, size, iox: quantiles(&mut a), uds: quantiles(&mut b) };
            println!(
                "{:>8} B: iceoryx2 p50 {:>9.1} us p99 {:>9.1} | socket p50 {:>9.1} us p99 {:>9.1} | socket / iceoryx2 at p50 {:.2}x",
                size,
                row.iox[0],
                row.iox[1],
                row.uds[0],
                row.uds[1],
                row.uds[0] / row.iox[0]
            );
            rows.push(row);
        }
        stop.store(true, Ordering::Relaxed);
        drop(uds);
        let _ = uds_consumer.join();
        let _ = iox_consumer.join();
        drop(iox);
    }
    run.remove_leftovers();
    write_outputs(&out, &rows, &cpu)?;
    println!("{}", out.display());
    Ok(())
}

fn human(size: usize) -> String {
    if size >= 1 << 20 { format!("{} MiB", size >> 20) } else { format!("{} KiB", size >> 10) }
}

fn write_outputs(out: &Path, rows: &[Row], cpu: &str) -> Result<(), Box<dyn std::error::Error>> {
    let mut csv = String::from(
        "consumer_reads,bytes,iceoryx2_p50_us,iceoryx2_p99_us,iceoryx2_max_us,socket_p50_us,socket_p99_us,socket_max_us\n",
    );
    let mut md = format!(
        "Payload one way + 1-byte ack back, two threads, both ends blocking; {cpu}.\n\n| consumer reads | payload | iceoryx2 p50 / p99 us | Unix socket p50 / p99 us | socket / iceoryx2 (p50) | throughput, one in flight: iceoryx2 / socket MB/s |\n|---|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        csv.push_str(&format!(
            "{},{},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2}\n",
            if r.how == Reads::All { "all" } else { "pages" },
            r.size,
            r.iox[0],
            r.iox[1],
            r.iox[2],
            r.uds[0],
            r.uds[1],
            r.uds[2]
        ));
        let mbs = |us: f64| r.size as f64 / us; // bytes per microsecond = MB/s
        md.push_str(&format!(
            "| {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.2}x | {:.0} / {:.0} |\n",
            if r.how == Reads::All { "every byte" } else { "one word per 4 KiB page" },
            human(r.size),
            r.iox[0],
            r.iox[1],
            r.uds[0],
            r.uds[1],
            r.uds[0] / r.iox[0],
            mbs(r.iox[0]),
            mbs(r.uds[0])
        ));
    }
    std::fs::write(out.join("payload.csv"), csv)?;
    std::fs::write(out.join("payload.md"), md)?;
    draw(&out.join("payload.png"), rows, cpu)
}

/// The rows of a `payload.csv`.
fn read_csv(path: &Path) -> Result<Vec<Row>, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path)?;
    let mut rows = Vec::new();
    for (i, l) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let bad = || format!("{} line {}: {l:?}", path.display(), i + 1);
        if f.len() != 8 {
            return Err(bad().into());
        }
        let how = match f[0] {
            "all" => Reads::All,
            "pages" => Reads::Pages,
            _ => return Err(bad().into()),
        };
        let n = |k: usize| f[k].parse::<f64>().map_err(|_| bad());
        rows.push(Row {
            how,
            size: f[1].parse().map_err(|_| bad())?,
            iox: [n(2)?, n(3)?, n(4)?],
            uds: [n(5)?, n(6)?, n(7)?],
        });
    }
    Ok(rows)
}

/// Round trip p50 against the payload size (sizes evenly spaced, one per power of four).
fn draw(path: &Path, rows: &[Row], cpu: &str) -> Result<(), Box<dyn std::error::Error>> {
    uuv_lab::figures::register_font()?;
    let font = uuv_lab::figures::FONT;
    let root = BitMapBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let lo = rows.iter().map(|r| r.iox[0].min(r.uds[0])).fold(f64::INFINITY, f64::min) * 0.7;
    let hi = rows.iter().map(|r| r.iox[0].max(r.uds[0])).fold(1.0f64, f64::max) * 2.0;
    let at = |size: usize| SIZES.iter().position(|&s| s == size).unwrap_or(0) as f64;
    let xs = -0.3..(SIZES.len() as f64 - 0.7);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            if cpu.is_empty() {
                "payload one way + ack: iceoryx2 vs Unix socket".to_string()
            } else {
                format!("payload one way + ack: iceoryx2 vs Unix socket ({cpu})")
            },
            (font, 18),
        )
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(xs, (lo..hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("payload (bytes)")
        .y_desc("round trip (us)")
        .x_labels(SIZES.len())
        .x_label_formatter(&|v| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < SIZES.len() {
                human(SIZES[i as usize])
            } else {
                String::new()
            }
        })
        .label_style((font, 13))
        .axis_desc_style((font, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    type Get = fn(&Row) -> [f64; 3];
    let lines: [(&str, RGBColor, Get); 2] = [
        ("iceoryx2", RGBColor(30, 90, 200), |r| r.iox),
        ("Unix socket", RGBColor(200, 40, 40), |r| r.uds),
    ];
    for (how, what, width) in
        [(Reads::All, "reads every byte", 2), (Reads::Pages, "reads a word per page", 1)]
    {
        for (label, color, get) in lines {
            let p50: Vec<(f64, f64)> =
                rows.iter().filter(|r| r.how == how).map(|r| (at(r.size), get(r)[0])).collect();
            let style = if how == Reads::All {
                color.stroke_width(width)
            } else {
                color.mix(0.55).stroke_width(width)
            };
            chart
                .draw_series(LineSeries::new(p50.iter().copied(), style))?
                .label(format!("{label} p50, consumer {what}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
            chart.draw_series(p50.iter().map(|&p| Circle::new(p, 3, style.filled())))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font((font, 13))
        .draw()?;
    root.present()?;
    Ok(())
}
