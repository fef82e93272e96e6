//! Opt-in real-time treatment of the per-cycle processes: `SCHED_FIFO` priorities, locked
//! memory and CPU pinning, and a read-back of what the kernel actually granted.
//!
//! The supervisor sets the scheduling policy and the CPU set of each child by pid right after
//! spawning it ([`apply`]); memory can only be locked by the process itself, so a child asked
//! to lock (environment variable [`ENV_LOCK_MEMORY`]) calls [`lock_own_memory`] at start,
//! before its loop runs. [`granted`] reads back the policy, priority, CPU set and locked memory
//! of any pid from the kernel, so the summary reports what each process got rather than what
//! was asked. A refusal (no `CAP_SYS_NICE`, an `RLIMIT_RTPRIO` or `RLIMIT_MEMLOCK` too low) is
//! a warning in the result, never a failure: the run goes on with normal scheduling.

/// Environment variable: when `1`, the process locks its memory at start (`mlockall`).
pub const ENV_LOCK_MEMORY: &str = "UUV_RT_LOCK_MEMORY";

/// What to ask the kernel for, for one process.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Request {
    /// `SCHED_FIFO` priority (1..=99); `None`: leave the scheduling policy alone.
    pub fifo_priority: Option<i32>,
    /// CPUs to pin to; empty: any.
    pub cpus: Vec<usize>,
}

/// What the kernel reports for a process.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Granted {
    /// Scheduling policy (`SCHED_FIFO`, `SCHED_OTHER`, ...).
    pub policy: String,
    /// Its real-time priority (0 for the normal policies).
    pub priority: i32,
    /// CPUs the process may run on.
    pub cpus: Vec<usize>,
    /// Locked memory (`VmLck` of `/proc/<pid>/status`), KiB.
    pub locked_kib: u64,
}

/// Sets the scheduling policy and CPU set of `pid` (0: the calling thread) as `req` asks;
/// returns the warnings of
/// what was refused (each naming the call and the errno).
pub fn apply(pid: u32, req: &Request) -> Vec<String> {
    let mut warnings = Vec::new();
    let pid_t = pid as libc::pid_t;
    if let Some(p) = req.fifo_priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: sched_setscheduler(2) reads `param` only; an invalid pid is an error return.
        let r = unsafe { libc::sched_setscheduler(pid_t, libc::SCHED_FIFO, &param) };
        if r != 0 {
            warnings.push(format!(
                "SCHED_FIFO priority {p} refused for pid {pid}: {} (needs CAP_SYS_NICE or LimitRTPRIO/RLIMIT_RTPRIO >= {p})",
                std::io::Error::last_os_error()
            ));
        }
    }
    if !req.cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET write inside it only.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for &c in &req.cpus {
            if c < libc::CPU_SETSIZE as usize {
                // SAFETY: c is inside the set's size (checked above).
                unsafe { libc::CPU_SET(c, &mut set) };
            }
        }
        // SAFETY: sched_setaffinity(2) reads `set` of the size given.
        let r =
            unsafe { libc::sched_setaffinity(pid_t, std::mem::size_of::<libc::cpu_set_t>(), &set) };
        if r != 0 {
            warnings.push(format!(
                "pinning pid {pid} to CPUs {:?} refused: {}",
                req.cpus,
                std::io::Error::last_os_error()
            ));
        }
    }
    warnings
}

/// Locks this process's memory, present and future (`mlockall(MCL_CURRENT | MCL_FUTURE)`);
/// the error names the limit to raise.
pub fn lock_own_memory() -> Result<(), String> {
    // SAFETY: mlockall(2) takes flags only.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "mlockall refused: {} (needs CAP_IPC_LOCK or LimitMEMLOCK/RLIMIT_MEMLOCK above the process size)",
            std::io::Error::last_os_error()
        ))
    }
}

/// Makes the spare capacity of `v` resident now: one volatile write per page of the memory
/// past its length (its elements are untouched). A buffer reserved up front and filled as
/// the cycles go (a recording queue, a mission's track) otherwise takes its pages from the
/// kernel one first touch at a time: a page fault on the per-cycle path and a resident size
/// that climbs through the run although nothing leaks. The writes are volatile so the
/// compiler can neither drop them nor turn the reservation into a lazily zeroed one.
pub fn prefault_spare<T>(v: &mut Vec<T>) {
    const PAGE: usize = 4096;
    let spare = v.spare_capacity_mut();
    let bytes = std::mem::size_of_val(spare);
    let base = spare.as_mut_ptr().cast::<u8>();
    let mut off = 0;
    while off < bytes {
        // SAFETY: `off < bytes`, inside the Vec's allocation past its initialised elements
        // (MaybeUninit memory, any byte is valid there); `&mut v` makes the write exclusive.
        unsafe { base.add(off).write_volatile(0) };
        off += PAGE;
    }
    if bytes > 0 {
        // SAFETY: the last byte of the same spare region.
        unsafe { base.add(bytes - 1).write_volatile(0) };
    }
}

/// Locks this process's memory when the environment asks for it ([`ENV_LOCK_MEMORY`] = `1`);
/// a refusal is logged as a warning (the process runs on unlocked).
pub fn lock_memory_if_asked() {
    if std::env::var(ENV_LOCK_MEMORY).is_ok_and(|v| v == "1") {
        match lock_own_memory() {
            Ok(()) => tracing::info!("memory locked (mlockall)"),
            Err(e) => tracing::warn!("{e}"),
        }
    }
}

/// What the kernel reports for `pid` now (0: the calling thread): policy, priority, CPU set,
/// locked memory.
pub fn granted(pid: u32) -> Granted {
    let pid_t = pid as libc::pid_t;
    let mut g = Granted::default();
    // SAFETY: sched_getscheduler(2) takes a pid only.
    let policy = unsafe { libc::sched_getscheduler(pid_t) };
    g.policy = match policy {
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "unknown",
    }
    .to_string();
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_getparam(2) writes `param` only.
    if unsafe { libc::sched_getparam(pid_t, &mut param) } == 0 {
        g.priority = param.sched_priority;
    }
    // SAFETY: as in `apply`.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: sched_getaffinity(2) writes `set` of the size given.
    if unsafe { libc::sched_getaffinity(pid_t, std::mem::size_of::<libc::cpu_set_t>(), &mut set) }
        == 0
    {
        // SAFETY: reading bits inside the set's size.
        g.cpus = (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .collect();
    }
    let status_file =
        if pid == 0 { "/proc/self/status".to_string() } else { format!("/proc/{pid}/status") };
    if let Ok(status) = std::fs::read_to_string(status_file) {
        g.locked_kib = status
            .lines()
            .find_map(|l| l.strip_prefix("VmLck:"))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Resident pages of `len` bytes at `ptr` (rounded out to pages), by `mincore(2)`.
    fn resident_pages(ptr: *const u8, len: usize) -> (usize, usize) {
        let page = 4096usize;
        let start = ptr as usize & !(page - 1);
        let end = (ptr as usize + len).div_ceil(page) * page;
        let n = (end - start) / page;
        let mut vec = vec![0u8; n];
        // SAFETY: mincore(2) reads the mappings of [start, end), page aligned, and writes one
        // byte per page into `vec`, which has one per page.
        let r = unsafe { libc::mincore(start as *mut libc::c_void, end - start, vec.as_mut_ptr()) };
        assert_eq!(r, 0, "mincore: {}", std::io::Error::last_os_error());
        (vec.iter().filter(|b| **b & 1 == 1).count(), n)
    }

    #[test]
    fn prefault_spare_makes_a_fresh_reservation_resident_and_keeps_the_elements() {
        // 64 MiB: above glibc's largest mmap threshold, so a fresh mapping nobody touched.
        let mut v: Vec<u64> = Vec::with_capacity(8 << 20);
        v.extend([7, 8, 9]);
        let bytes = v.capacity() * 8;
        let (before, pages) = resident_pages(v.as_ptr().cast(), bytes);
        assert!(before * 10 < pages, "{before} of {pages} pages resident before");
        prefault_spare(&mut v);
        let (after, pages) = resident_pages(v.as_ptr().cast(), bytes);
        assert_eq!(after, pages, "every page of the reservation resident after");
        assert_eq!(v, [7, 8, 9]);
        // A full Vec has no spare capacity: nothing to write, nothing to break.
        let mut full = vec![1u8; 3];
        full.shrink_to_fit();
        prefault_spare(&mut full);
        assert_eq!(full, [1, 1, 1]);
    }
}
