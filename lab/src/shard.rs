//! Sharding of the heavy lab commands (`uuv-lab eval`, `uuv-lab dataset`) over the tasks of
//! an array job, and what a partial result carries so `uuv-lab merge` can join the parts into
//! exactly what one process would have written.
//!
//! A [`Shard`] `I/N` owns the work items `k` with `k % N == I` (missions in case order,
//! episodes in seed order): interleaving spreads the expensive maps (80 obstacles, the last
//! obstacle count) over every task. `--shard auto` reads the array task from the environment
//! ([`Shard::from_env`]): Slurm's `SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT` (the id
//! taken relative to `SLURM_ARRAY_TASK_MIN`), or a Kubernetes Indexed Job's
//! `JOB_COMPLETION_INDEX` with the count in [`SHARD_COUNT_ENV`].
//!
//! Every partial result carries a fingerprint of its run (code version, policy, model hash,
//! cases, configurations; [`code_version`], [`fnv1a64_json`]); the merge refuses parts whose
//! fingerprints differ and names the fields ([`describe_differences`]).

use std::path::Path;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

/// Environment variable holding the shard count for `--shard auto` under a Kubernetes Indexed
/// Job (set it to the Job's `completions`); also read under Slurm when
/// `SLURM_ARRAY_TASK_COUNT` is missing.
pub const SHARD_COUNT_ENV: &str = "UUV_SHARD_COUNT";

/// Errors of parsing a shard specification.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShardError {
    /// `--shard` is not `I/N` with `0 <= I < N`, nor `auto`.
    #[error("--shard `{spec}`: {reason}")]
    Spec {
        /// What was given.
        spec: String,
        /// What is wrong.
        reason: String,
    },
    /// `--shard auto` found no usable array-task variables.
    #[error("--shard auto: {0}")]
    Env(String),
}

/// One part `index` of `count` (0-based, `index < count`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shard {
    /// This part, 0-based.
    pub index: usize,
    /// Number of parts.
    pub count: usize,
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// The whole run as one part.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Parses `I/N`, or `auto` (then `env` supplies the variables, see [`Shard::from_env`]).
    pub fn parse(spec: &str, env: &dyn Fn(&str) -> Option<String>) -> Result<Shard, ShardError> {
        let s = spec.trim();
        if s == "auto" {
            return Shard::from_env(env);
        }
        let bad = |reason: &str| ShardError::Spec { spec: spec.to_string(), reason: reason.into() };
        let (i, n) = s.split_once('/').ok_or_else(|| bad("expected I/N (e.g. 0/4) or `auto`"))?;
        let i: usize = i.trim().parse().map_err(|_| bad("the index I is not a whole number"))?;
        let n: usize = n.trim().parse().map_err(|_| bad("the count N is not a whole number"))?;
        Shard::new(i, n).map_err(|reason| bad(&reason))
    }

    /// `I/N` checked: `N >= 1`, `I < N`.
    pub fn new(index: usize, count: usize) -> Result<Shard, String> {
        if count == 0 {
            return Err("the count N must be at least 1".into());
        }
        if index >= count {
            return Err(format!("the index {index} must be below the count {count} (0-based)"));
        }
        Ok(Shard { index, count })
    }

    /// The array task of the environment: Slurm (`SLURM_ARRAY_TASK_ID` minus
    /// `SLURM_ARRAY_TASK_MIN` if set, of `SLURM_ARRAY_TASK_COUNT`, else of
    /// [`SHARD_COUNT_ENV`]) or a Kubernetes Indexed Job (`JOB_COMPLETION_INDEX` of
    /// [`SHARD_COUNT_ENV`]).
    pub fn from_env(env: &dyn Fn(&str) -> Option<String>) -> Result<Shard, ShardError> {
        let num = |var: &str| -> Result<Option<usize>, ShardError> {
            match env(var) {
                None => Ok(None),
                Some(v) if v.trim().is_empty() => Ok(None),
                Some(v) => v
                    .trim()
                    .parse()
                    .map(Some)
                    .map_err(|_| ShardError::Env(format!("{var}=`{v}` is not a whole number"))),
            }
        };
        let (var, index, count_var, count) = if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let index = id.checked_sub(min).ok_or_else(|| {
                ShardError::Env(format!(
                    "SLURM_ARRAY_TASK_ID={id} is below SLURM_ARRAY_TASK_MIN={min}"
                ))
            })?;
            match num("SLURM_ARRAY_TASK_COUNT")? {
                Some(n) => ("SLURM_ARRAY_TASK_ID", index, "SLURM_ARRAY_TASK_COUNT", n),
                None => match num(SHARD_COUNT_ENV)? {
                    Some(n) => ("SLURM_ARRAY_TASK_ID", index, SHARD_COUNT_ENV, n),
                    None => {
                        return Err(ShardError::Env(format!(
                            "SLURM_ARRAY_TASK_ID is set but neither SLURM_ARRAY_TASK_COUNT nor \
                             {SHARD_COUNT_ENV} gives the shard count"
                        )));
                    }
                },
            }
        } else if let Some(index) = num("JOB_COMPLETION_INDEX")? {
            match num(SHARD_COUNT_ENV)? {
                Some(n) => ("JOB_COMPLETION_INDEX", index, SHARD_COUNT_ENV, n),
                None => {
                    return Err(ShardError::Env(format!(
                        "JOB_COMPLETION_INDEX is set but {SHARD_COUNT_ENV} (the Job's \
                         completions) is not"
                    )));
                }
            }
        } else {
            return Err(ShardError::Env(format!(
                "no array task found: set SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT (a Slurm \
                 array job) or JOB_COMPLETION_INDEX and {SHARD_COUNT_ENV} (a Kubernetes Indexed \
                 Job), or give --shard I/N"
            )));
        };
        Shard::new(index, count)
            .map_err(|reason| ShardError::Env(format!("{var} of {count_var}: {reason}")))
    }

    /// Whether work item `k` belongs to this part.
    pub fn owns(&self, k: usize) -> bool {
        k % self.count == self.index
    }

    /// How many of `total` work items belong to this part.
    pub fn len_of(&self, total: usize) -> usize {
        total.saturating_sub(self.index).div_ceil(self.count)
    }

    /// The global index of this part's `j`-th item.
    pub fn global(&self, j: usize) -> usize {
        self.index + j * self.count
    }
}

/// FNV-1a 64 of a byte string.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// FNV-1a 64 (hex) of a value's JSON form: a fingerprint of a configuration.
pub fn fnv1a64_json<T: Serialize + ?Sized>(value: &T) -> String {
    let json = serde_json::to_vec(value).unwrap_or_default();
    format!("{:016x}", fnv1a64(&json))
}

/// Identifies the code that computes a result, so shards of different builds never merge:
/// `uuv-lab <crate version> (<git describe at build, if the build set UUV_GIT_DESCRIBE>,
/// exe <hash of the running executable>)`. The executable's hash changes with any change of
/// code, dependency, compiler or profile, and needs no git checkout (a fresh clone, a container
/// image): the tasks of one array job run the same binary from the shared directory or image.
pub fn code_version() -> &'static str {
    static VERSION: OnceLock<String> = OnceLock::new();
    VERSION.get_or_init(|| {
        let exe = std::env::current_exe()
            .ok()
            .and_then(|p| std::fs::read(p).ok())
            .map(|b| format!("{:016x}", word_hash(&b)))
            .unwrap_or_else(|| "unreadable".into());
        match option_env!("UUV_GIT_DESCRIBE") {
            Some(g) => format!("uuv-lab {} ({g}, exe {exe})", env!("CARGO_PKG_VERSION")),
            None => format!("uuv-lab {} (exe {exe})", env!("CARGO_PKG_VERSION")),
        }
    })
}

/// A fast FNV-style hash over 8-byte words (the executable is tens of MB).
fn word_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ bytes.len() as u64;
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let w = u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
        h = (h ^ w).wrapping_mul(0x0100_0000_01b3).rotate_left(29);
    }
    for &b in chunks.remainder() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The top-level fields in which two fingerprints differ (alphabetical): `(field, a's value,
/// b's value)` as compact JSON; empty when they are equal.
pub fn differences<T: Serialize>(a: &T, b: &T) -> Vec<(String, String, String)> {
    let (va, vb) = match (serde_json::to_value(a), serde_json::to_value(b)) {
        (Ok(x), Ok(y)) => (x, y),
        _ => return vec![("(value)".into(), "unserialisable".into(), "unserialisable".into())],
    };
    let null = serde_json::Value::Null;
    match (&va, &vb) {
        (serde_json::Value::Object(ma), serde_json::Value::Object(mb)) => {
            let mut keys: Vec<&String> = ma.keys().chain(mb.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter()
                .filter_map(|k| {
                    let (x, y) = (ma.get(k).unwrap_or(&null), mb.get(k).unwrap_or(&null));
                    (x != y).then(|| (k.clone(), x.to_string(), y.to_string()))
                })
                .collect()
        }
        _ if va != vb => vec![("(value)".into(), va.to_string(), vb.to_string())],
        _ => Vec::new(),
    }
}

/// `differences(first, other)` as one sentence: "`field` is B here but A in FIRST; ...", or
/// `None` when the fingerprints are equal.
pub fn describe_differences<T: Serialize>(
    first: &T,
    other: &T,
    first_name: &str,
) -> Option<String> {
    let d = differences(first, other);
    (!d.is_empty()).then(|| {
        d.iter()
            .map(|(field, a, b)| format!("`{field}` is {b} here but {a} in {first_name}"))
            .collect::<Vec<_>>()
            .join("; ")
    })
}

/// Puts the parts of one sharded `what` ("run", "round") in shard order: `parts[k]` is
/// (the folder it was read from, its shard, its fingerprint). Every part must have the first
/// one's count and fingerprint, each index must appear once, none may be missing. Returns the
/// part indices in shard order, or the folder at fault and the reason.
pub fn shard_order<'a, F: Serialize>(
    parts: &[(&'a Path, Shard, &F)],
    what: &str,
) -> Result<Vec<usize>, (&'a Path, String)> {
    let Some(&(first_dir, s0, f0)) = parts.first() else {
        return Ok(Vec::new());
    };
    let count = s0.count;
    let first_name = format!("shard {s0} ({})", first_dir.display());
    let mut slots: Vec<Option<usize>> = vec![None; count];
    for (k, &(dir, s, f)) in parts.iter().enumerate() {
        if s.count != count {
            return Err((
                dir,
                format!(
                    "shard {s} is of a {what} in {} shards, but {} is shard {s0} of {count}",
                    s.count,
                    first_dir.display()
                ),
            ));
        }
        if let Some(d) = describe_differences(f0, f, &first_name) {
            return Err((dir, format!("shard {s} is of another run: {d}")));
        }
        let i = s.index;
        if i >= count {
            return Err((dir, format!("shard index {i} is not below the count {count}")));
        }
        if let Some(other) = slots[i] {
            return Err((
                dir,
                format!("shard {s} is given twice: also {}", parts[other].0.display()),
            ));
        }
        slots[i] = Some(k);
    }
    let missing: Vec<String> =
        (0..count).filter(|&i| slots[i].is_none()).map(|i| format!("{i}/{count}")).collect();
    if !missing.is_empty() {
        return Err((
            first_dir,
            format!(
                "shard(s) {} of this {what} missing from the inputs ({} given)",
                missing.join(", "),
                parts.len()
            ),
        ));
    }
    Ok(slots.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(vars: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let owned: Vec<(String, String)> =
            vars.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k: &str| owned.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone())
    }

    #[test]
    fn parses_index_and_count_and_rejects_bad_specs() {
        let none = env_of(&[]);
        assert_eq!(Shard::parse("2/7", &none), Ok(Shard { index: 2, count: 7 }));
        assert_eq!(Shard::parse("0/1", &none), Ok(Shard::WHOLE));
        for (spec, needle) in [
            ("3/3", "below the count 3"),
            ("0/0", "at least 1"),
            ("a/3", "index I"),
            ("1/x", "count N"),
            ("5", "expected I/N"),
            ("-1/3", "index I"),
        ] {
            let e = Shard::parse(spec, &none).unwrap_err().to_string();
            assert!(e.contains(spec) && e.contains(needle), "{spec}: {e}");
        }
    }

    #[test]
    fn auto_reads_slurm_then_kubernetes_and_names_what_is_missing() {
        let slurm = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "12"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert_eq!(Shard::parse("auto", &slurm), Ok(Shard { index: 2, count: 4 }));
        let k8s = env_of(&[("JOB_COMPLETION_INDEX", "3"), (SHARD_COUNT_ENV, "5")]);
        assert_eq!(Shard::parse("auto", &k8s), Ok(Shard { index: 3, count: 5 }));
        let e = Shard::parse("auto", &env_of(&[("JOB_COMPLETION_INDEX", "3")])).unwrap_err();
        assert!(e.to_string().contains(SHARD_COUNT_ENV), "{e}");
        let e = Shard::parse("auto", &env_of(&[])).unwrap_err();
        assert!(e.to_string().contains("SLURM_ARRAY_TASK_ID"), "{e}");
        let e = Shard::parse(
            "auto",
            &env_of(&[("SLURM_ARRAY_TASK_ID", "4"), ("SLURM_ARRAY_TASK_COUNT", "4")]),
        )
        .unwrap_err();
        assert!(e.to_string().contains("below the count 4"), "{e}");
        let e = Shard::parse("auto", &env_of(&[("SLURM_ARRAY_TASK_ID", "x")])).unwrap_err();
        assert!(e.to_string().contains("SLURM_ARRAY_TASK_ID=`x`"), "{e}");
    }

    #[test]
    fn parts_partition_the_items() {
        for total in [0usize, 1, 5, 23] {
            for count in [1usize, 3, 7] {
                let mut seen = vec![0; total];
                for index in 0..count {
                    let s = Shard { index, count };
                    let mine: Vec<usize> = (0..total).filter(|&k| s.owns(k)).collect();
                    assert_eq!(mine.len(), s.len_of(total));
                    for (j, &k) in mine.iter().enumerate() {
                        assert_eq!(s.global(j), k);
                        seen[k] += 1;
                    }
                }
                assert!(seen.iter().all(|&c| c == 1), "{total} {count}");
            }
        }
    }

    #[test]
    fn differences_name_every_differing_field() {
        #[derive(Serialize)]
        struct F {
            a: u32,
            b: String,
        }
        let x = F { a: 1, b: "m".into() };
        assert!(differences(&x, &F { a: 1, b: "m".into() }).is_empty());
        assert_eq!(describe_differences(&x, &F { a: 1, b: "m".into() }, "x"), None);
        assert_eq!(
            differences(&x, &F { a: 2, b: "n".into() }),
            vec![
                ("a".into(), "1".into(), "2".into()),
                ("b".into(), "\"m\"".into(), "\"n\"".into())
            ]
        );
        assert_eq!(
            describe_differences(&x, &F { a: 1, b: "n".into() }, "shard 0").as_deref(),
            Some("`b` is \"n\" here but \"m\" in shard 0")
        );
    }

    #[test]
    fn code_version_names_the_crate_and_is_stable() {
        let v = code_version();
        assert!(v.starts_with(concat!("uuv-lab ", env!("CARGO_PKG_VERSION"))), "{v}");
        assert_eq!(v, code_version());
        assert_ne!(word_hash(b"abcdefgh1"), word_hash(b"abcdefgh2"));
    }
}
