//! Deletion that never follows a symbolic link and never leaves the directory it was asked
//! to clean, and directories that only their owner can write.
//!
//! Every removal the runtime does (a run's iceoryx2 root, its `/dev/shm` files, the roots of
//! crashed earlier runs) goes through [`remove_tree`] or [`remove_entries`]. They walk with
//! directory file descriptors: each directory is opened relative to its parent's descriptor
//! with `O_DIRECTORY | O_NOFOLLOW`, each entry is examined with `fstatat(AT_SYMLINK_NOFOLLOW)`
//! and removed with `unlinkat` relative to the descriptor of the directory that holds it. So
//!
//! - a symbolic link is never followed: it is skipped and reported ([`SkipReason::Link`]),
//!   wherever it is (the root asked for, an entry, a link deep in the tree);
//! - a directory swapped for a link between the check and the descent cannot be entered
//!   (`O_NOFOLLOW` refuses it), and one swapped for another directory is detected (the opened
//!   descriptor's device and inode differ from the checked ones) and skipped;
//! - `unlinkat` never follows a link, so a file swapped for a link after its check loses only
//!   that link, never the link's target;
//! - anything not owned by the effective user, or on another file system than the root of
//!   the walk, is skipped and reported.
//!
//! Nothing here panics; what could not be removed is in the returned [`Removal`].

use std::ffi::{CStr, CString, OsStr, OsString};
use std::os::fd::{AsFd, BorrowedFd};
use std::os::unix::ffi::{OsStrExt, OsStringExt};
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};

use rustix::fs::{AtFlags, CWD, Dir, FileType, Mode, OFlags, Stat};
use rustix::io::Errno;

/// Deepest directory level a walk descends to (iceoryx2's roots are 2-3 levels deep).
pub const MAX_DEPTH: usize = 32;

/// Why an entry was left alone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SkipReason {
    /// It is a symbolic link (never followed, never removed).
    Link,
    /// It is owned by another user.
    ForeignOwner {
        /// Its owner.
        uid: u32,
    },
    /// It is on another file system than the root of the walk (a mount point).
    OtherFileSystem,
    /// It changed between the check and its use (swapped for a link or another directory).
    Changed,
    /// It is deeper than [`MAX_DEPTH`].
    TooDeep,
    /// The system refused an operation on it.
    Io(String),
}

impl std::fmt::Display for SkipReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Link => write!(f, "a symbolic link (not followed)"),
            Self::ForeignOwner { uid } => write!(f, "owned by uid {uid}, not by this user"),
            Self::OtherFileSystem => write!(f, "on another file system"),
            Self::Changed => write!(f, "changed between the check and the removal"),
            Self::TooDeep => write!(f, "deeper than {MAX_DEPTH} levels"),
            Self::Io(e) => write!(f, "{e}"),
        }
    }
}

/// An entry a walk left alone, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// The entry (as reached through its parents, never through a link).
    pub path: PathBuf,
    /// Why it was left.
    pub reason: SkipReason,
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.reason)
    }
}

/// What a removal did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Removal {
    /// Files (anything but directories) removed.
    pub files: usize,
    /// Directories removed.
    pub dirs: usize,
    /// Entries left alone (each also logged as a warning).
    pub skipped: Vec<Skipped>,
}

/// What a listing found: the files (non-directories) that a removal would remove, and the
/// entries it would leave alone.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Listing {
    /// Files reached without following a link.
    pub files: Vec<PathBuf>,
    /// Entries a removal would skip.
    pub skipped: Vec<Skipped>,
}

/// Removes `path` and everything under it, without following links or leaving the tree.
/// `path` itself is examined without following a link: a link there is skipped. A path that
/// does not exist is nothing to do.
pub fn remove_tree(path: &Path) -> Removal {
    let mut w = Walk::new(true, &|_: &Path| {});
    w.top(path);
    w.done()
}

/// Removes the entries of `dir` whose names satisfy `selected` (each as [`remove_tree`]
/// would), never `dir` itself.
pub fn remove_entries(dir: &Path, selected: &dyn Fn(&OsStr) -> bool) -> Removal {
    let mut w = Walk::new(true, &|_: &Path| {});
    w.entries(dir, selected);
    w.done()
}

/// What [`remove_tree`] would remove and skip under `path`.
pub fn list_tree(path: &Path) -> Listing {
    let mut w = Walk::new(false, &|_: &Path| {});
    w.top(path);
    w.listing()
}

/// What [`remove_entries`] would remove and skip in `dir`.
pub fn list_entries(dir: &Path, selected: &dyn Fn(&OsStr) -> bool) -> Listing {
    let mut w = Walk::new(false, &|_: &Path| {});
    w.entries(dir, selected);
    w.listing()
}

/// Takes every right of group and others off the selected regular files of `dir` that this
/// user owns (never through a link: each is opened `O_NOFOLLOW` and changed with `fchmod`);
/// returns how many were changed.
pub fn restrict_entries(dir: &Path, selected: &dyn Fn(&OsStr) -> bool) -> usize {
    let Ok(fd) = open_dir(CWD, dir.as_os_str(), true) else { return 0 };
    let Ok(names) = read_names(fd.as_fd()) else { return 0 };
    let me = effective_uid();
    let mut changed = 0;
    for name in names.iter().filter(|n| selected(n)) {
        let Ok(cname) = CString::new(name.as_bytes()) else { continue };
        let Ok(st) = rustix::fs::statat(&fd, cname.as_c_str(), AtFlags::SYMLINK_NOFOLLOW) else {
            continue;
        };
        let mode = st.st_mode;
        if FileType::from_raw_mode(st.st_mode as _) != FileType::RegularFile
            || st.st_uid != me
            || mode & 0o077 == 0
        {
            continue;
        }
        let flags = OFlags::RDONLY | OFlags::NOFOLLOW | OFlags::NONBLOCK | OFlags::CLOEXEC;
        let Ok(f) = rustix::fs::openat(&fd, cname.as_c_str(), flags, Mode::empty()) else {
            continue;
        };
        if rustix::fs::fchmod(&f, Mode::from_raw_mode((mode & 0o700) as _)).is_ok() {
            changed += 1;
        }
    }
    changed
}

/// The effective user id of this process.
pub fn effective_uid() -> u32 {
    rustix::process::geteuid().as_raw()
}

/// Why a directory cannot be trusted to hold a run's files.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("refusing {what} {path}: {why}")]
pub struct UnsafeDir {
    /// What the directory is for (e.g. "iceoryx2 root base").
    pub what: &'static str,
    /// The directory.
    pub path: PathBuf,
    /// What is wrong, with its owner and mode where they matter.
    pub why: String,
}

/// Makes sure `path` is a directory only its owner can write: creates it with mode `0700`
/// (and its missing parents with the default mode) when absent; refuses one that is a
/// symbolic link, not a directory, owned by another user, or group- or world-writable, and
/// one whose parent is world-writable without the sticky bit (anyone could swap it). The
/// error names the path, the owner and the mode.
pub fn ensure_private_dir(path: &Path, what: &'static str) -> Result<(), UnsafeDir> {
    let err = |why: String| UnsafeDir { what, path: path.to_path_buf(), why };
    if !path.is_absolute() {
        return Err(err("the path must be absolute".into()));
    }
    match std::fs::symlink_metadata(path) {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| err(format!("cannot create its parent: {e}")))?;
            }
            match std::fs::DirBuilder::new().mode(0o700).create(path) {
                Ok(()) => {}
                // created meanwhile by someone else: checked below like any existing one
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(err(format!("cannot create it: {e}"))),
            }
        }
        Err(e) => return Err(err(format!("cannot examine it: {e}"))),
    }
    let meta =
        std::fs::symlink_metadata(path).map_err(|e| err(format!("cannot examine it: {e}")))?;
    let owner = meta.uid();
    let mode = meta.mode() & 0o7777;
    let me = effective_uid();
    if meta.file_type().is_symlink() {
        return Err(err(format!("it is a symbolic link (owner uid {owner})")));
    }
    if !meta.is_dir() {
        return Err(err(format!("it is not a directory (owner uid {owner}, mode {mode:04o})")));
    }
    if owner != me {
        return Err(err(format!(
            "it is owned by uid {owner}, not by the current user (uid {me}); mode {mode:04o}"
        )));
    }
    if mode & 0o022 != 0 {
        return Err(err(format!(
            "it is group- or world-writable (owner uid {owner}, mode {mode:04o}); \
             use a directory only its owner can write (chmod 0700)"
        )));
    }
    if let Some(parent) = path.parent()
        && let Ok(p) = std::fs::metadata(parent)
    {
        let pm = p.mode() & 0o7777;
        if pm & 0o002 != 0 && pm & 0o1000 == 0 {
            return Err(err(format!(
                "its parent {} is world-writable without the sticky bit (mode {pm:04o}): \
                 anyone could replace it",
                parent.display()
            )));
        }
    }
    Ok(())
}

/// The file-descriptor walk behind every function of this module.
struct Walk<'h> {
    remove: bool,
    euid: u32,
    /// Device of the root of the walk (set at the first level).
    dev: Option<u64>,
    out: Removal,
    files: Vec<PathBuf>,
    /// Called between an entry's check and its use: tests swap entries there.
    hook: &'h dyn Fn(&Path),
}

impl<'h> Walk<'h> {
    fn new(remove: bool, hook: &'h dyn Fn(&Path)) -> Self {
        Self {
            remove,
            euid: effective_uid(),
            dev: None,
            out: Removal::default(),
            files: Vec::new(),
            hook,
        }
    }

    fn done(self) -> Removal {
        self.out
    }

    fn listing(self) -> Listing {
        Listing { files: self.files, skipped: self.out.skipped }
    }

    fn skip(&mut self, path: PathBuf, reason: SkipReason) {
        if self.remove {
            tracing::warn!(path = %path.display(), %reason, "left alone by the cleanup");
        }
        self.out.skipped.push(Skipped { path, reason });
    }

    /// `path` itself and everything under it.
    fn top(&mut self, path: &Path) {
        let (parent, name) = match (path.parent(), path.file_name()) {
            (Some(p), Some(n)) => (if p.as_os_str().is_empty() { Path::new(".") } else { p }, n),
            _ => {
                return self
                    .skip(path.to_path_buf(), SkipReason::Io("not a removable path".into()));
            }
        };
        let fd = match open_dir(CWD, parent.as_os_str(), true) {
            Ok(fd) => fd,
            Err(Errno::NOENT) => return,
            Err(e) => {
                return self
                    .skip(parent.to_path_buf(), SkipReason::Io(format!("cannot open: {e}")));
            }
        };
        self.dev = None;
        self.entry(fd.as_fd(), parent, name, 0);
    }

    /// The selected entries of `dir`.
    fn entries(&mut self, dir: &Path, selected: &dyn Fn(&OsStr) -> bool) {
        let fd = match open_dir(CWD, dir.as_os_str(), true) {
            Ok(fd) => fd,
            Err(Errno::NOENT) => return,
            Err(e) => {
                return self.skip(dir.to_path_buf(), SkipReason::Io(format!("cannot open: {e}")));
            }
        };
        let names = match read_names(fd.as_fd()) {
            Ok(n) => n,
            Err(e) => {
                return self.skip(dir.to_path_buf(), SkipReason::Io(format!("cannot list: {e}")));
            }
        };
        for name in names.iter().filter(|n| selected(n)) {
            self.dev = None;
            self.entry(fd.as_fd(), dir, name, 0);
        }
    }

    /// One entry `name` of the directory open as `dir` (reached as `dir_path`).
    fn entry(&mut self, dir: BorrowedFd<'_>, dir_path: &Path, name: &OsStr, depth: usize) {
        let path = dir_path.join(name);
        let Ok(cname) = CString::new(name.as_bytes()) else {
            return self.skip(path, SkipReason::Io("name holds a NUL byte".into()));
        };
        let st = match rustix::fs::statat(dir, cname.as_c_str(), AtFlags::SYMLINK_NOFOLLOW) {
            Ok(st) => st,
            Err(Errno::NOENT) => return,
            Err(e) => return self.skip(path, SkipReason::Io(format!("cannot examine: {e}"))),
        };
        let kind = FileType::from_raw_mode(st.st_mode as _);
        if kind == FileType::Symlink {
            return self.skip(path, SkipReason::Link);
        }
        if st.st_uid != self.euid {
            return self.skip(path, SkipReason::ForeignOwner { uid: st.st_uid });
        }
        let dev = st.st_dev;
        match self.dev {
            None => self.dev = Some(dev),
            Some(d) if d != dev => return self.skip(path, SkipReason::OtherFileSystem),
            Some(_) => {}
        }
        (self.hook)(&path);
        if kind == FileType::Directory {
            self.directory(dir, &path, &cname, &st, depth);
        } else if self.remove {
            // unlinkat never follows a link: a swapped-in link loses only itself
            match rustix::fs::unlinkat(dir, cname.as_c_str(), AtFlags::empty()) {
                Ok(()) => self.out.files += 1,
                Err(Errno::NOENT) => {}
                Err(Errno::ISDIR) => self.skip(path, SkipReason::Changed),
                Err(e) => self.skip(path, SkipReason::Io(format!("cannot remove: {e}"))),
            }
        } else {
            self.files.push(path);
        }
    }

    fn directory(
        &mut self,
        parent: BorrowedFd<'_>,
        path: &Path,
        name: &CStr,
        st: &Stat,
        depth: usize,
    ) {
        if depth >= MAX_DEPTH {
            return self.skip(path.to_path_buf(), SkipReason::TooDeep);
        }
        let fd = match open_dir(parent, name, false) {
            Ok(fd) => fd,
            Err(Errno::NOENT) => return,
            // O_NOFOLLOW met a link, or O_DIRECTORY a file: swapped since the check
            Err(Errno::LOOP) | Err(Errno::NOTDIR) => {
                return self.skip(path.to_path_buf(), SkipReason::Changed);
            }
            Err(e) => {
                return self.skip(path.to_path_buf(), SkipReason::Io(format!("cannot open: {e}")));
            }
        };
        match rustix::fs::fstat(&fd) {
            Ok(now) if now.st_dev == st.st_dev && now.st_ino == st.st_ino => {}
            Ok(_) => return self.skip(path.to_path_buf(), SkipReason::Changed),
            Err(e) => {
                return self
                    .skip(path.to_path_buf(), SkipReason::Io(format!("cannot examine: {e}")));
            }
        }
        let names = match read_names(fd.as_fd()) {
            Ok(n) => n,
            Err(e) => {
                return self.skip(path.to_path_buf(), SkipReason::Io(format!("cannot list: {e}")));
            }
        };
        for n in &names {
            self.entry(fd.as_fd(), path, n, depth + 1);
        }
        if self.remove {
            match rustix::fs::unlinkat(parent, name, AtFlags::REMOVEDIR) {
                Ok(()) => self.out.dirs += 1,
                // something inside was skipped (already reported) or appeared meanwhile
                Err(Errno::NOENT) | Err(Errno::NOTEMPTY) | Err(Errno::EXIST) => {}
                Err(Errno::NOTDIR) => self.skip(path.to_path_buf(), SkipReason::Changed),
                Err(e) => {
                    self.skip(path.to_path_buf(), SkipReason::Io(format!("cannot remove: {e}")))
                }
            }
        }
    }
}

/// Opens a directory relative to `at`; `follow` only for the caller's own starting path.
fn open_dir<Fd: AsFd, P: rustix::path::Arg>(
    at: Fd,
    path: P,
    follow: bool,
) -> rustix::io::Result<std::os::fd::OwnedFd> {
    let mut flags = OFlags::RDONLY | OFlags::DIRECTORY | OFlags::CLOEXEC;
    if !follow {
        flags |= OFlags::NOFOLLOW;
    }
    rustix::fs::openat(at, path, flags, Mode::empty())
}

/// The names in a directory, `.` and `..` excluded, read before anything is removed.
fn read_names(fd: BorrowedFd<'_>) -> rustix::io::Result<Vec<OsString>> {
    let mut dir = Dir::read_from(fd)?;
    let mut names = Vec::new();
    while let Some(e) = dir.read() {
        let e = e?;
        let n = e.file_name().to_bytes();
        if n != b"." && n != b".." {
            names.push(OsString::from_vec(n.to_vec()));
        }
    }
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::{PermissionsExt, symlink};

    /// A tree to clean and, beside it, a directory that must survive every test.
    struct Fixture {
        _tmp: tempfile::TempDir,
        base: PathBuf,
        outside: PathBuf,
    }

    fn fixture() -> Fixture {
        let tmp = tempfile::tempdir().expect("tmp");
        let base = tmp.path().join("base");
        let outside = tmp.path().join("outside");
        std::fs::create_dir_all(outside.join("sub")).unwrap();
        std::fs::write(outside.join("a.txt"), "keep").unwrap();
        std::fs::write(outside.join("sub/b.txt"), "keep").unwrap();
        std::fs::create_dir_all(&base).unwrap();
        Fixture { _tmp: tmp, base, outside }
    }

    impl Fixture {
        fn outside_intact(&self) {
            assert_eq!(std::fs::read_to_string(self.outside.join("a.txt")).unwrap(), "keep");
            assert_eq!(std::fs::read_to_string(self.outside.join("sub/b.txt")).unwrap(), "keep");
        }
        /// `run/` with two files, a nested directory and a file in it.
        fn run_tree(&self) -> PathBuf {
            let run = self.base.join("run");
            std::fs::create_dir_all(run.join("d/e")).unwrap();
            std::fs::write(run.join("f1"), "x").unwrap();
            std::fs::write(run.join("d/f2"), "x").unwrap();
            std::fs::write(run.join("d/e/f3"), "x").unwrap();
            run
        }
    }

    #[test]
    fn a_plain_tree_is_removed_entirely() {
        let fx = fixture();
        let run = fx.run_tree();
        let listed = list_tree(&run);
        assert_eq!(listed.files.len(), 3, "{listed:?}");
        assert!(listed.skipped.is_empty());
        let r = remove_tree(&run);
        assert_eq!((r.files, r.dirs), (3, 3), "{r:?}");
        assert!(r.skipped.is_empty());
        assert!(!run.exists());
        assert!(remove_tree(&run) == Removal::default(), "a missing path is nothing to do");
    }

    #[test]
    fn a_link_to_a_directory_inside_the_tree_is_not_followed() {
        let fx = fixture();
        let run = fx.run_tree();
        symlink(&fx.outside, run.join("planted")).unwrap();
        let r = remove_tree(&run);
        fx.outside_intact();
        assert_eq!(r.files, 3);
        assert_eq!(
            r.skipped,
            vec![Skipped { path: run.join("planted"), reason: SkipReason::Link }]
        );
        // the link itself is left (and reported), so its directory stays
        assert!(std::fs::symlink_metadata(run.join("planted")).unwrap().file_type().is_symlink());
    }

    #[test]
    fn a_link_to_a_file_is_not_followed() {
        let fx = fixture();
        let run = fx.run_tree();
        symlink(fx.outside.join("a.txt"), run.join("d/file-link")).unwrap();
        let r = remove_tree(&run);
        fx.outside_intact();
        assert_eq!(r.skipped.len(), 1);
        assert_eq!(r.skipped[0].reason, SkipReason::Link);
    }

    #[test]
    fn a_link_as_the_root_is_not_followed() {
        let fx = fixture();
        let root = fx.base.join("20260101T000000Z-999999");
        symlink(&fx.outside, &root).unwrap();
        assert_eq!(list_tree(&root).files, Vec::<PathBuf>::new());
        let r = remove_tree(&root);
        fx.outside_intact();
        assert_eq!((r.files, r.dirs), (0, 0));
        assert_eq!(r.skipped, vec![Skipped { path: root.clone(), reason: SkipReason::Link }]);
    }

    #[test]
    fn a_link_deep_in_the_tree_is_not_followed() {
        let fx = fixture();
        let run = fx.run_tree();
        let deep = run.join("d/e/g/h/i");
        std::fs::create_dir_all(&deep).unwrap();
        symlink(&fx.outside, deep.join("down")).unwrap();
        symlink(fx.outside.join("sub/b.txt"), deep.join("file")).unwrap();
        let r = remove_tree(&run);
        fx.outside_intact();
        assert_eq!(r.files, 3);
        assert_eq!(r.skipped.len(), 2, "{r:?}");
        assert!(
            r.skipped.iter().all(|s| s.reason == SkipReason::Link && s.path.starts_with(&deep))
        );
    }

    #[test]
    fn a_directory_swapped_for_a_link_after_its_check_is_not_entered() {
        let fx = fixture();
        let run = fx.run_tree();
        let d = run.join("d");
        let outside = fx.outside.clone();
        let moved = fx.base.join("moved-away");
        let hook = |p: &Path| {
            if p == d {
                std::fs::rename(&d, &moved).unwrap();
                symlink(&outside, &d).unwrap();
            }
        };
        let mut w = Walk::new(true, &hook);
        w.top(&run);
        let r = w.done();
        fx.outside_intact();
        assert_eq!(r.skipped, vec![Skipped { path: d.clone(), reason: SkipReason::Changed }]);
        // the directory moved away was not touched either
        assert!(moved.join("e/f3").exists());
    }

    #[test]
    fn a_directory_swapped_for_another_directory_after_its_check_is_not_entered() {
        let fx = fixture();
        let run = fx.run_tree();
        let d = run.join("d");
        let other = fx.base.join("other");
        std::fs::create_dir_all(&other).unwrap();
        std::fs::write(other.join("precious"), "keep").unwrap();
        let moved = fx.base.join("moved-away");
        let hook = |p: &Path| {
            if p == d {
                std::fs::rename(&d, &moved).unwrap();
                std::fs::rename(&other, &d).unwrap();
            }
        };
        let mut w = Walk::new(true, &hook);
        w.top(&run);
        let r = w.done();
        assert_eq!(r.skipped, vec![Skipped { path: d.clone(), reason: SkipReason::Changed }]);
        assert_eq!(std::fs::read_to_string(d.join("precious")).unwrap(), "keep");
    }

    #[test]
    fn a_file_swapped_for_a_link_after_its_check_loses_only_the_link() {
        let fx = fixture();
        let run = fx.run_tree();
        let f = run.join("f1");
        let target = fx.outside.join("a.txt");
        let hook = |p: &Path| {
            if p == f {
                std::fs::remove_file(&f).unwrap();
                symlink(&target, &f).unwrap();
            }
        };
        let mut w = Walk::new(true, &hook);
        w.top(&run);
        let r = w.done();
        fx.outside_intact();
        assert!(r.skipped.is_empty(), "{r:?}");
        assert!(std::fs::symlink_metadata(&f).is_err(), "the swapped-in link is gone");
        assert!(!run.exists());
    }

    #[test]
    fn the_root_swapped_for_a_link_after_its_check_is_not_entered() {
        let fx = fixture();
        let run = fx.run_tree();
        let moved = fx.base.join("moved-away");
        let outside = fx.outside.clone();
        let hook = |p: &Path| {
            if p == run {
                std::fs::rename(&run, &moved).unwrap();
                symlink(&outside, &run).unwrap();
            }
        };
        let mut w = Walk::new(true, &hook);
        w.top(&run);
        let r = w.done();
        fx.outside_intact();
        assert_eq!(r.skipped, vec![Skipped { path: run.clone(), reason: SkipReason::Changed }]);
        assert!(moved.join("d/e/f3").exists());
    }

    #[test]
    fn selected_entries_only_and_links_among_them_skipped() {
        let fx = fixture();
        let shm = fx.base.join("shm");
        std::fs::create_dir_all(&shm).unwrap();
        std::fs::write(shm.join("uuvA_1"), "x").unwrap();
        std::fs::write(shm.join("uuvA_2"), "x").unwrap();
        std::fs::write(shm.join("uuvB_1"), "x").unwrap();
        symlink(fx.outside.join("a.txt"), shm.join("uuvA_link")).unwrap();
        let sel = |n: &OsStr| n.as_bytes().starts_with(b"uuvA_");
        assert_eq!(list_entries(&shm, &sel).files.len(), 2);
        let r = remove_entries(&shm, &sel);
        fx.outside_intact();
        assert_eq!(r.files, 2);
        assert_eq!(r.skipped.len(), 1);
        assert!(shm.join("uuvB_1").exists() && shm.exists());
    }

    #[test]
    fn restrict_takes_group_and_other_rights_off_selected_files_only() {
        let fx = fixture();
        let d = fx.base.join("shm");
        std::fs::create_dir_all(&d).unwrap();
        for n in ["uuvA_wide", "uuvB_wide"] {
            std::fs::write(d.join(n), "x").unwrap();
            std::fs::set_permissions(d.join(n), std::fs::Permissions::from_mode(0o666)).unwrap();
        }
        std::fs::set_permissions(fx.outside.join("a.txt"), std::fs::Permissions::from_mode(0o666))
            .unwrap();
        symlink(fx.outside.join("a.txt"), d.join("uuvA_link")).unwrap();
        let n = restrict_entries(&d, &|n| n.as_bytes().starts_with(b"uuvA_"));
        assert_eq!(n, 1);
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&d.join("uuvA_wide")), 0o600);
        assert_eq!(mode(&d.join("uuvB_wide")), 0o666, "not selected");
        assert_eq!(mode(&fx.outside.join("a.txt")), 0o666, "a link's target is never changed");
    }

    #[test]
    fn foreign_files_are_skipped_when_running_as_root() {
        // Only root can make a file of another owner; as another user the case cannot arise
        // (and a directory the user does not own is refused by ensure_private_dir below).
        if effective_uid() != 0 {
            return;
        }
        let fx = fixture();
        let run = fx.run_tree();
        let foreign = run.join("d/foreign");
        std::fs::write(&foreign, "theirs").unwrap();
        std::os::unix::fs::chown(&foreign, Some(65534), Some(65534)).unwrap();
        let r = remove_tree(&run);
        assert_eq!(
            r.skipped,
            vec![Skipped {
                path: foreign.clone(),
                reason: SkipReason::ForeignOwner { uid: 65534 }
            }]
        );
        assert_eq!(std::fs::read_to_string(&foreign).unwrap(), "theirs");
    }

    #[test]
    fn a_private_dir_is_created_0700_and_accepted_again() {
        let fx = fixture();
        let p = fx.base.join("a/b/private");
        ensure_private_dir(&p, "test dir").unwrap();
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "mode {mode:o}");
        ensure_private_dir(&p, "test dir").unwrap();
    }

    #[test]
    fn unsafe_dirs_are_refused_with_path_owner_and_mode() {
        let fx = fixture();
        let wide = fx.base.join("wide");
        std::fs::create_dir(&wide).unwrap();
        std::fs::set_permissions(&wide, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = ensure_private_dir(&wide, "iceoryx2 root base").unwrap_err().to_string();
        assert!(
            e.contains(&wide.display().to_string()) && e.contains("0777") && e.contains("writable"),
            "{e}"
        );
        std::fs::set_permissions(&wide, std::fs::Permissions::from_mode(0o770)).unwrap();
        assert!(
            ensure_private_dir(&wide, "x").unwrap_err().why.contains("group- or world-writable")
        );

        let link = fx.base.join("link");
        symlink(&fx.outside, &link).unwrap();
        let e = ensure_private_dir(&link, "iceoryx2 root base").unwrap_err();
        assert!(e.why.contains("symbolic link"), "{e}");

        let file = fx.base.join("file");
        std::fs::write(&file, "").unwrap();
        assert!(ensure_private_dir(&file, "x").unwrap_err().why.contains("not a directory"));

        assert!(ensure_private_dir(Path::new("relative/dir"), "x").is_err());

        // inside a world-writable, non-sticky parent anyone could swap it
        std::fs::set_permissions(&wide, std::fs::Permissions::from_mode(0o777)).unwrap();
        let inner = wide.join("inner");
        let e = ensure_private_dir(&inner, "x").unwrap_err();
        assert!(e.why.contains("sticky"), "{e}");
    }

    #[test]
    fn a_dir_of_another_owner_is_refused() {
        let fx = fixture();
        let theirs = if effective_uid() == 0 {
            let d = fx.base.join("theirs");
            std::fs::create_dir(&d).unwrap();
            std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
            std::os::unix::fs::chown(&d, Some(65534), Some(65534)).unwrap();
            d
        } else {
            // not root: the root directory is someone else's (root's) and not group-writable
            PathBuf::from("/")
        };
        let e = ensure_private_dir(&theirs, "iceoryx2 root base").unwrap_err();
        assert!(e.why.contains("owned by uid") && e.why.contains("mode"), "{e}");
        assert!(e.to_string().contains(&theirs.display().to_string()));
    }
}
