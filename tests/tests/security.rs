//! Security of the runtime's files on a shared machine (docs/security.md), through the real
//! supervisor: the start-up cleanup of crashed earlier runs never follows a link planted in
//! the root base, and a root base that others could write, that is a link or that belongs to
//! another user is refused before anything starts.

use std::os::unix::fs::{PermissionsExt, symlink};
use std::path::{Path, PathBuf};
use std::time::Duration;

use uuv_e2e::{Supervisor, fixture, run_scenario_with_faults, runtime_with};

/// A directory that must come out of every test exactly as it went in.
struct Outside {
    dir: PathBuf,
}

impl Outside {
    fn new(at: &Path) -> Self {
        let dir = at.join("unrelated");
        std::fs::create_dir_all(dir.join("nested")).unwrap();
        std::fs::write(dir.join("precious.txt"), "do not delete").unwrap();
        std::fs::write(dir.join("nested/also.txt"), "nor this").unwrap();
        Self { dir }
    }

    fn assert_intact(&self) {
        assert_eq!(
            std::fs::read_to_string(self.dir.join("precious.txt")).unwrap(),
            "do not delete"
        );
        assert_eq!(std::fs::read_to_string(self.dir.join("nested/also.txt")).unwrap(), "nor this");
    }
}

fn private_dir(p: &Path) {
    std::fs::create_dir_all(p).unwrap();
    std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o700)).unwrap();
}

#[test]
fn links_planted_in_the_root_base_are_not_followed_by_the_stale_cleanup() {
    let dir = tempfile::tempdir().expect("tmp");
    let outside = Outside::new(dir.path());
    let base = dir.path().join("iox2");
    private_dir(&base);
    // The reproduction: a link named like a crashed earlier run.
    let planted = base.join("20260101T000000Z-999999");
    symlink(&outside.dir, &planted).unwrap();
    // A crashed run's real folder with links inside it: to a directory, to a file, deep.
    let crashed = base.join("20260101T000000Z-999998");
    std::fs::create_dir_all(crashed.join("a/b")).unwrap();
    std::fs::write(crashed.join("a/stale-file"), "stale").unwrap();
    symlink(&outside.dir, crashed.join("to-dir")).unwrap();
    symlink(outside.dir.join("precious.txt"), crashed.join("a/to-file")).unwrap();
    symlink(&outside.dir, crashed.join("a/b/deep")).unwrap();

    let runtime = runtime_with(
        dir.path(),
        &[],
        &format!("[ipc]\nroot_base = {:?}\n", base.display().to_string()),
    );
    let run = dir.path().join("run");
    let (done, _) =
        run_scenario_with_faults(&run, &fixture("faults.toml"), "straight", &runtime, &[], 0);
    outside.assert_intact();
    assert!(
        std::fs::symlink_metadata(&planted).unwrap().file_type().is_symlink(),
        "the planted link is left"
    );
    let summary = done.summary();
    let skipped: Vec<String> = summary["cleanup_skipped"]
        .as_array()
        .expect("cleanup_skipped")
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    for link in [
        planted.clone(),
        crashed.join("to-dir"),
        crashed.join("a/to-file"),
        crashed.join("a/b/deep"),
    ] {
        let line = format!("{}: a symbolic link (not followed)", link.display());
        assert!(skipped.contains(&line), "{line} not in {skipped:?}");
        assert!(
            done.stdout.contains(&format!("warning: cleanup left alone {line}")),
            "{}",
            done.stdout
        );
    }
    // The crashed run's own file went; the links that kept its folders are still there.
    assert!(!crashed.join("a/stale-file").exists());
    assert_eq!(
        summary["stale_runs_removed"],
        serde_json::json!(["20260101T000000Z-999998"]),
        "{summary}"
    );
}

/// Starts a supervisor with `base` as its root base; it must refuse it at once (exit 1) with
/// every `needles` in its error.
fn assert_refused(dir: &Path, base: &Path, needles: &[&str]) {
    let runtime =
        runtime_with(dir, &[], &format!("[ipc]\nroot_base = {:?}\n", base.display().to_string()));
    let run = dir.join(format!("run-{}", base.file_name().unwrap().to_string_lossy()));
    let sc = fixture("faults.toml").display().to_string();
    let cfg = runtime.display().to_string();
    let sup = Supervisor::start(
        &run,
        &["--scenario", &sc, "--config", &cfg, "--policy", "straight", "--lockstep"],
    );
    let done = sup.finish(Duration::from_secs(60));
    let err = std::fs::read_to_string(run.join("supervisor.log")).unwrap_or_default();
    assert_eq!(done.status.code(), Some(1), "{}\n{err}", done.stdout);
    assert!(!done.stdout.contains(" ipc root "), "a run started: {}", done.stdout);
    let want = format!("refusing iceoryx2 root base {}", base.display());
    assert!(err.contains(&want), "{want:?} not in {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err}");
    }
}

#[test]
fn a_root_base_others_can_write_is_refused() {
    let dir = tempfile::tempdir().expect("tmp");
    let world = dir.path().join("world");
    std::fs::create_dir(&world).unwrap();
    std::fs::set_permissions(&world, std::fs::Permissions::from_mode(0o777)).unwrap();
    assert_refused(dir.path(), &world, &["group- or world-writable", "mode 0777"]);
    let group = dir.path().join("group");
    std::fs::create_dir(&group).unwrap();
    std::fs::set_permissions(&group, std::fs::Permissions::from_mode(0o770)).unwrap();
    assert_refused(dir.path(), &group, &["mode 0770"]);
    assert_eq!(std::fs::read_dir(&world).unwrap().count(), 0, "nothing was created in it");
}

#[test]
fn a_root_base_that_is_a_link_or_another_users_is_refused() {
    let dir = tempfile::tempdir().expect("tmp");
    let outside = Outside::new(dir.path());
    let link = dir.path().join("link");
    symlink(&outside.dir, &link).unwrap();
    assert_refused(dir.path(), &link, &["symbolic link"]);
    outside.assert_intact();
    assert_eq!(
        std::fs::read_dir(&outside.dir).unwrap().count(),
        2,
        "nothing was created through the link"
    );
    // Another user's directory: made with chown when the test runs as root; otherwise `/`
    // (root's, not writable by others) is another user's directory.
    let theirs = if shared_types::safe_fs::effective_uid() == 0 {
        let d = dir.path().join("theirs");
        private_dir(&d);
        std::os::unix::fs::chown(&d, Some(65534), Some(65534)).unwrap();
        d
    } else {
        PathBuf::from("/")
    };
    let owner = if shared_types::safe_fs::effective_uid() == 0 {
        "owned by uid 65534"
    } else {
        "owned by uid 0"
    };
    assert_refused(dir.path(), &theirs, &[owner, "mode 0"]);
}

#[test]
fn the_default_root_base_is_private_to_the_user() {
    let base = shared_types::ipc::default_root_base();
    shared_types::safe_fs::ensure_private_dir(&base, "iceoryx2 root base")
        .expect("the default base is usable");
    let meta = std::fs::symlink_metadata(&base).unwrap();
    assert!(meta.is_dir());
    assert_eq!(meta.permissions().mode() & 0o022, 0, "{}", base.display());
    assert_eq!(std::os::unix::fs::MetadataExt::uid(&meta), shared_types::safe_fs::effective_uid());
}

/// Starts a long real-time run (`long.toml` at 1x: it runs until stopped) and waits until it
/// is cycling; returns it with its iceoryx2 prefix and root.
fn long_running(run: &Path, runtime: &Path) -> (Supervisor, String, PathBuf) {
    let sc = fixture("long.toml").display().to_string();
    let cfg = runtime.display().to_string();
    let mut sup = Supervisor::start(
        run,
        &["--scenario", &sc, "--config", &cfg, "--policy", "straight", "--time-scale", "1"],
    );
    let (prefix, root) = sup.ipc_files();
    sup.wait_for_line("clock starts", Duration::from_secs(60));
    (sup, prefix, root)
}

/// Stops the long run with SIGTERM and checks it ended as interrupted, cleanly, untouched.
fn stop_long_running(sup: Supervisor, prefix: &str, root: &Path) {
    sup.signal(libc::SIGTERM);
    let done = sup.finish(Duration::from_secs(60));
    assert_eq!(done.status.code(), Some(2), "{}", done.stdout);
    let summary = done.summary();
    assert_eq!(
        summary["restarts"].as_array().unwrap().iter().map(|r| r[1].as_u64().unwrap()).sum::<u64>(),
        0,
        "{summary}"
    );
    assert_eq!(uuv_e2e::run_files(prefix, root), Vec::<PathBuf>::new());
}

#[test]
fn two_supervisors_of_one_user_run_side_by_side() {
    let dir = tempfile::tempdir().expect("tmp");
    let runtime = runtime_with(dir.path(), &[], "");
    let (a, pa, ra) = long_running(&dir.path().join("a"), &runtime);
    // B starts while A runs, under the same (default) base: its stale-run cleanup must leave
    // A's live run alone, and A must not notice B.
    let b = dir.path().join("b");
    let (done, _) =
        run_scenario_with_faults(&b, &fixture("faults.toml"), "straight", &runtime, &[], 0);
    let summary = done.summary();
    assert_eq!(summary["stale_runs_removed"], serde_json::json!([]), "{summary}");
    assert_eq!(summary["cleanup_skipped"], serde_json::json!([]), "{summary}");
    assert!(!uuv_e2e::run_files(&pa, &ra).is_empty(), "A's files went while A ran");
    assert_eq!(ra.parent(), Some(shared_types::ipc::default_root_base().as_path()));
    stop_long_running(a, &pa, &ra);
}

/// A copy of what a mission needs (binaries, scenario, vehicle, controller, runtime file) in
/// a folder any user can read, so a second user's supervisor depends on nothing of ours.
fn world_readable_kit(dir: &Path) -> (PathBuf, PathBuf) {
    let kit = dir.join("kit");
    std::fs::create_dir_all(kit.join("bin")).unwrap();
    for d in [dir, kit.as_path(), &kit.join("bin")] {
        std::fs::set_permissions(d, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let bins = uuv_e2e::bin_dir();
    for b in [
        "uuv-supervisor",
        "uuv-sonar",
        "uuv-dynamics",
        "uuv-tracker",
        "uuv-inference",
        "uuv-control",
    ] {
        let to = kit.join("bin").join(b);
        if std::fs::hard_link(bins.join(b), &to).is_err() {
            std::fs::copy(bins.join(b), &to).unwrap();
        }
    }
    let defaults = uuv_supervisor::config::RuntimeConfig::default();
    let root = uuv_e2e::workspace_root();
    std::fs::copy(fixture("faults.toml"), kit.join("scenario.toml")).unwrap();
    std::fs::copy(root.join(&defaults.mission.vehicle), kit.join("vehicle.toml")).unwrap();
    std::fs::copy(root.join(&defaults.mission.control), kit.join("control.toml")).unwrap();
    let runtime = runtime_with(&kit, &[], "");
    let text = std::fs::read_to_string(&runtime).unwrap().replace(
        "[binaries]\n",
        &format!("[binaries]\ndir = {:?}\n", kit.join("bin").display().to_string()),
    );
    let mission = format!(
        "\n[mission]\nvehicle = {:?}\ncontrol = {:?}\npolicy = \"straight\"\n",
        kit.join("vehicle.toml").display().to_string(),
        kit.join("control.toml").display().to_string()
    );
    std::fs::write(&runtime, text + &mission).unwrap();
    for e in std::fs::read_dir(&kit).unwrap().flatten() {
        let mode = if e.path().is_dir() { 0o755 } else { 0o644 };
        std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(mode)).unwrap();
    }
    (kit, runtime)
}

#[test]
fn supervisors_of_two_users_run_side_by_side() {
    // Starting a supervisor as a second user needs root (CI runs as root).
    if shared_types::safe_fs::effective_uid() != 0 {
        eprintln!("skipped: starting a second user's supervisor needs root");
        return;
    }
    const NOBODY: u32 = 65534;
    let dir = tempfile::tempdir().expect("tmp");
    let (kit, kit_runtime) = world_readable_kit(dir.path());
    let runtime = runtime_with(dir.path(), &[], "");
    let (a, pa, ra) = long_running(&dir.path().join("a"), &runtime);
    // B: user 65534, lockstep, its own default base; A (this user) keeps cycling.
    let b = kit.join("run-b");
    std::fs::create_dir_all(&b).unwrap();
    std::os::unix::fs::chown(&b, Some(NOBODY), Some(NOBODY)).unwrap();
    let sc = kit.join("scenario.toml").display().to_string();
    let cfg = kit_runtime.display().to_string();
    let mut sup = Supervisor::start_as(
        &b,
        &["--scenario", &sc, "--config", &cfg, "--lockstep"],
        Some(NOBODY),
    );
    let (pb, rb) = sup.ipc_files();
    let done = sup.finish(Duration::from_secs(180));
    let err = std::fs::read_to_string(b.join("supervisor.log")).unwrap_or_default();
    assert!(done.status.success(), "{}\n{err}", done.stdout);
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
    let base_b = rb.parent().unwrap().to_path_buf();
    assert_eq!(base_b, PathBuf::from(format!("/tmp/uuv-iox2-{NOBODY}")));
    let meta = std::fs::symlink_metadata(&base_b).unwrap();
    assert_eq!(
        (std::os::unix::fs::MetadataExt::uid(&meta), meta.permissions().mode() & 0o777),
        (NOBODY, 0o700)
    );
    assert_ne!(ra.parent(), Some(base_b.as_path()), "the two users share a base");
    assert_eq!(done.summary()["stale_runs_removed"], serde_json::json!([]));
    assert_eq!(uuv_e2e::run_files(&pb, &rb), Vec::<PathBuf>::new());
    assert!(!uuv_e2e::run_files(&pa, &ra).is_empty(), "A's files went while B ran");
    stop_long_running(a, &pa, &ra);
}

#[test]
fn realtime_refused_by_the_kernel_is_a_warning_and_the_mission_runs() {
    // A second user without CAP_SYS_NICE and with RLIMIT_RTPRIO 0 cannot get SCHED_FIFO:
    // the supervisor must say so per process and run the mission with normal scheduling.
    if shared_types::safe_fs::effective_uid() != 0 {
        eprintln!("skipped: starting a second user's supervisor needs root");
        return;
    }
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes into the struct we pass.
    let rc = unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) };
    if rc != 0 || lim.rlim_cur != 0 {
        eprintln!(
            "skipped: RLIMIT_RTPRIO is {} here, a second user could be granted SCHED_FIFO",
            lim.rlim_cur
        );
        return;
    }
    const NOBODY: u32 = 65534;
    let dir = tempfile::tempdir().expect("tmp");
    let (kit, kit_runtime) = world_readable_kit(dir.path());
    let b = kit.join("run-rt");
    std::fs::create_dir_all(&b).unwrap();
    std::os::unix::fs::chown(&b, Some(NOBODY), Some(NOBODY)).unwrap();
    let sc = kit.join("scenario.toml").display().to_string();
    let cfg = kit_runtime.display().to_string();
    let sup = Supervisor::start_as(
        &b,
        &["--scenario", &sc, "--config", &cfg, "--lockstep", "--realtime"],
        Some(NOBODY),
    );
    let done = sup.finish(Duration::from_secs(180));
    let err = std::fs::read_to_string(b.join("supervisor.log")).unwrap_or_default();
    assert!(done.status.success(), "{}\n{err}", done.stdout);
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
    let summary = done.summary();
    let entries = summary["realtime"].as_array().expect("realtime entries");
    assert_eq!(entries.len(), 6, "{entries:?}");
    for e in entries {
        assert_eq!(e["policy"], "SCHED_OTHER", "{e}");
        let w = e["warnings"].as_array().expect("warnings");
        assert!(w.iter().any(|w| w.as_str().is_some_and(|w| w.contains("SCHED_FIFO"))), "{e}");
    }
    assert!(err.contains("real-time") || done.stdout.contains("real-time"), "no refusal printed");
}
