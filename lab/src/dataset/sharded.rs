//! One DAgger round generated in shards (`uuv-lab dataset --shard I/N`) and merged
//! (`uuv-lab merge`) into exactly the round one process writes.
//!
//! A round is the learning-map episodes `0, 1, 2, ..` in seed order, the last one cut at the
//! requested sample count. Shard `I/N` runs the episodes `e` with `e % N == I`, in order, whole,
//! until it holds [`PartialRound::target_samples`] samples, and writes them with the episode
//! list into a partial folder (`partial.json` plus shard files of the dataset format). The
//! merge walks the episodes in seed order across the shards and cuts at the round's count, so
//! its samples, shard files and manifest are those of the single run. How many episodes the
//! round needs depends on every earlier episode's length, which no shard knows: each shard
//! therefore runs `ceil(samples / N)` plus a slack ([`default_slack`]: 5 % more and two
//! time limits' worth of decisions), and the merge fails, naming the shard that stopped too
//! early, in the (unlikely) case the shards together still fall short; a slack of
//! `samples - ceil(samples / N)` (every shard runs the whole count) can never fall short.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{
    Dataset, DatasetError, GenerateEnv, MANIFEST_FILE, Manifest, RoundConfig, RoundEntry,
    ShardEntry, flush_pending, git_describe, io_err, load_student, read_shard, run_episode,
    validate_round,
};
use crate::mission::Outcome;
use crate::seeds;
use crate::shard::{Shard, code_version, fnv1a64_json, shard_order};
use rayon::prelude::*;

/// The file of a partial round inside its folder.
pub const PARTIAL_FILE: &str = "partial.json";
/// `format` of [`PartialRound`].
pub const PARTIAL_FORMAT: &str = "uuv-dataset-partial";

/// Everything a round's samples depend on: shards merge only when these are equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetFingerprint {
    /// [`code_version`] of the binary that ran the shard.
    pub code_version: String,
    /// The round index the samples are generated for (selects the map seeds).
    pub round: u32,
    /// The round's settings (samples, seed, obstacles, student model, beta, expert, ...).
    pub config: RoundConfig,
    /// FNV-1a 64 of the student model file.
    pub model_fnv1a64: Option<String>,
    /// CNN convolution kernel family of a student round (families agree to 1e-5 only).
    pub cnn_kernels: Option<String>,
    /// FNV-1a 64 of the vehicle model.
    pub vehicle_fnv1a64: String,
    /// FNV-1a 64 of the controller configuration.
    pub control_fnv1a64: String,
    /// FNV-1a 64 of the sonar configuration.
    pub sonar_fnv1a64: String,
}

/// One whole episode of a shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartialEpisode {
    /// Episode index within the round (`e % N` is the shard).
    pub episode: u64,
    /// Its learning-map seed.
    pub map_seed: u64,
    /// Samples (decisions) it produced, all stored.
    pub samples: usize,
    /// How it ended.
    pub outcome: String,
}

/// `partial.json`: one shard of a round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartialRound {
    /// Always [`PARTIAL_FORMAT`].
    pub format: String,
    /// [`super::FORMAT_VERSION`].
    pub format_version: u32,
    /// Which part of the episodes this is.
    pub shard: Shard,
    /// What the whole round is.
    pub fingerprint: DatasetFingerprint,
    /// Samples this shard ran to (it stops after the episode that reaches them).
    pub target_samples: usize,
    /// Its episodes in order, every one whole.
    pub episodes: Vec<PartialEpisode>,
    /// The shard files holding the episodes' samples in order.
    pub files: Vec<ShardEntry>,
    /// Samples in the files.
    pub samples: usize,
    /// Wall time of the shard, seconds.
    pub wall_s: f64,
}

/// The default slack of a shard of `count`: 5 % of `ceil(samples / count)` plus two time
/// limits' worth of decisions of a learning map (0 for one shard, which needs none).
pub fn default_slack(cfg: &RoundConfig, count: usize) -> usize {
    if count <= 1 {
        return 0;
    }
    let per = cfg.samples.div_ceil(count);
    let limit_s = uuv_sonar::scenario::learning_map(cfg.obstacles, seeds::LEARNING_SEED_START)
        .time_limit_s
        .max(0.0);
    per.div_ceil(20) + 2 * (limit_s.ceil() as usize + 1)
}

fn fingerprint(
    cfg: &RoundConfig,
    env: &GenerateEnv,
    round: u32,
    model_hash: Option<String>,
) -> DatasetFingerprint {
    DatasetFingerprint {
        code_version: code_version().to_string(),
        round,
        config: cfg.clone(),
        cnn_kernels: model_hash.as_ref().map(|_| {
            uuv_inference::engine::process_kernels()
                .map(|k| k.family.to_string())
                .unwrap_or_default()
        }),
        model_fnv1a64: model_hash,
        vehicle_fnv1a64: fnv1a64_json(&env.vehicle),
        control_fnv1a64: fnv1a64_json(&env.control),
        sonar_fnv1a64: fnv1a64_json(&env.sonar),
    }
}

/// Generates shard `shard` of round `round` into the new folder `dir`: its episodes (`e % N ==
/// I`) in order, whole, until it holds `ceil(cfg.samples / N) + slack` samples (`slack`:
/// [`default_slack`] when `None`). Round 0 must be expert-driven (no `cfg.model`).
pub fn generate_round_shard(
    dir: &Path,
    cfg: &RoundConfig,
    env: &GenerateEnv,
    round: u32,
    shard: Shard,
    slack: Option<usize>,
) -> Result<PartialRound, DatasetError> {
    validate_round(cfg)?;
    if round == 0 && cfg.model.is_some() {
        return Err(super::cerr(
            "model",
            "round 0 is expert-driven: generate it without a model first",
        ));
    }
    for f in [MANIFEST_FILE, PARTIAL_FILE] {
        if dir.join(f).exists() {
            return Err(DatasetError::Config {
                field: "out".into(),
                reason: format!(
                    "{} already holds {f}: a shard writes into a new folder",
                    dir.display()
                ),
            });
        }
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let (model, model_hash) = load_student(cfg)?;
    let started = std::time::Instant::now();
    let target =
        cfg.samples.div_ceil(shard.count) + slack.unwrap_or(default_slack(cfg, shard.count));
    let threads = rayon::current_num_threads().max(1);
    let mut scratch = Manifest::empty();
    let mut shard_index = 0usize;
    let mut pending = Dataset::default();
    let mut episodes: Vec<PartialEpisode> = Vec::new();
    let mut held = 0usize;
    let mut j = 0usize;
    while held < target {
        let chunk: Vec<(u64, u64)> = (j..j + threads)
            .map(|jj| {
                let e = shard.global(jj) as u64;
                seeds::learning_seed(cfg.seed, round as u64, e).map(|s| (e, s))
            })
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| {
                super::cerr("samples", "needs more episodes than a round's seed block")
            })?;
        j += threads;
        let results: Vec<Result<(Dataset, Outcome), DatasetError>> = chunk
            .par_iter()
            .map(|&(_, s)| run_episode(env, cfg, round, s, model.as_ref()))
            .collect();
        for (&(e, s), r) in chunk.iter().zip(results) {
            if held >= target {
                break;
            }
            let (mut d, outcome) = r?;
            held += d.len();
            episodes.push(PartialEpisode {
                episode: e,
                map_seed: s,
                samples: d.len(),
                outcome: outcome.as_str().to_string(),
            });
            pending.append(&mut d);
            flush_pending(
                dir,
                &mut pending,
                false,
                &mut scratch,
                round,
                cfg.shard_samples,
                &mut shard_index,
            )?;
        }
    }
    flush_pending(
        dir,
        &mut pending,
        true,
        &mut scratch,
        round,
        cfg.shard_samples,
        &mut shard_index,
    )?;
    let part = PartialRound {
        format: PARTIAL_FORMAT.into(),
        format_version: super::FORMAT_VERSION,
        shard,
        fingerprint: fingerprint(cfg, env, round, model_hash),
        target_samples: target,
        episodes,
        files: scratch.shards,
        samples: scratch.samples,
        wall_s: started.elapsed().as_secs_f64(),
    };
    let path = dir.join(PARTIAL_FILE);
    let text = serde_json::to_string_pretty(&part).map_err(|e| DatasetError::Manifest {
        path: path.display().to_string(),
        field: "(document)".into(),
        reason: e.to_string(),
    })?;
    // Written last and whole (a temporary file renamed over it): a folder holding
    // `partial.json` is a finished shard, which a resumed pipeline keeps.
    let tmp = dir.join(format!("{PARTIAL_FILE}.tmp"));
    std::fs::write(&tmp, text + "\n").map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io_err(&path))?;
    Ok(part)
}

/// Reads and checks `DIR/partial.json` (format, version, that the files add up).
pub fn load_partial(dir: &Path) -> Result<PartialRound, DatasetError> {
    let path = dir.join(PARTIAL_FILE);
    let p = path.display().to_string();
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    let bad = |field: &str, reason: String| DatasetError::Manifest {
        path: p.clone(),
        field: field.into(),
        reason,
    };
    let part: PartialRound =
        serde_json::from_str(&text).map_err(|e| bad("(document)", e.to_string()))?;
    if part.format != PARTIAL_FORMAT {
        return Err(bad("format", format!("`{}`, expected `{PARTIAL_FORMAT}`", part.format)));
    }
    if part.format_version != super::FORMAT_VERSION {
        return Err(bad("format_version", format!("{} not supported", part.format_version)));
    }
    let in_files: usize = part.files.iter().map(|f| f.samples).sum();
    let in_episodes: usize = part.episodes.iter().map(|e| e.samples).sum();
    if in_files != part.samples || in_episodes != part.samples {
        return Err(bad(
            "samples",
            format!(
                "{} but the files hold {in_files} and the episodes {in_episodes}",
                part.samples
            ),
        ));
    }
    for (i, f) in part.files.iter().enumerate() {
        if f.file.contains('/') || f.file.contains('\\') || f.file.starts_with('.') {
            return Err(bad(
                &format!("files[{i}].file"),
                format!("`{}` is not a plain file name", f.file),
            ));
        }
    }
    for (j, e) in part.episodes.iter().enumerate() {
        if e.episode != part.shard.global(j) as u64 {
            return Err(bad(
                &format!("episodes[{j}].episode"),
                format!(
                    "{}, but shard {} runs episode {} there",
                    e.episode,
                    part.shard,
                    part.shard.global(j)
                ),
            ));
        }
    }
    Ok(part)
}

/// Reads a shard's samples in order, file by file.
struct Cursor {
    dir: PathBuf,
    files: Vec<ShardEntry>,
    next_file: usize,
    buf: Dataset,
    pos: usize,
}

impl Cursor {
    fn take(&mut self, n: usize) -> Result<Dataset, DatasetError> {
        let mut out = Dataset::default();
        while out.len() < n {
            if self.pos == self.buf.len() {
                let f = self.files.get(self.next_file).ok_or_else(|| DatasetError::Manifest {
                    path: self.dir.join(PARTIAL_FILE).display().to_string(),
                    field: "files".into(),
                    reason: "the episodes list more samples than the files hold".into(),
                })?;
                self.buf = read_shard(&self.dir.join(&f.file), f.samples)?;
                self.pos = 0;
                self.next_file += 1;
                continue;
            }
            let k = (n - out.len()).min(self.buf.len() - self.pos);
            for i in self.pos..self.pos + k {
                out.push_from(&self.buf, i);
            }
            self.pos += k;
        }
        Ok(out)
    }
}

fn merr(dir: &Path, reason: String) -> DatasetError {
    DatasetError::Merge { path: dir.display().to_string(), reason }
}

/// Joins the partial rounds in `parts` (folders of [`generate_round_shard`]) into the dataset
/// `out`: a new folder for round 0, or the dataset holding rounds `0..R` for round `R` (the
/// round is appended, as `uuv-lab dataset` appends). The samples, shard files and round entry
/// are exactly those of generating the round in one process (the wall time is the slowest
/// shard's). Fails, naming the shard, on partials of different runs (fingerprint), a shard
/// given twice or missing, or shards that together fall short of the round's samples.
pub fn merge_rounds(parts: &[PathBuf], out: &Path) -> Result<RoundEntry, DatasetError> {
    let Some(first_dir) = parts.first() else {
        return Err(super::cerr("inputs", "no shard folders given"));
    };
    let loaded: Vec<PartialRound> =
        parts.iter().map(|d| load_partial(d)).collect::<Result<_, _>>()?;
    let p0 = &loaded[0];
    let listed: Vec<(&Path, Shard, &DatasetFingerprint)> =
        parts.iter().zip(&loaded).map(|(d, p)| (d.as_path(), p.shard, &p.fingerprint)).collect();
    let order = shard_order(&listed, "round").map_err(|(dir, reason)| merr(dir, reason))?;
    let count = p0.shard.count;
    let fp = &p0.fingerprint;
    let cfg = &fp.config;
    let round = fp.round;
    let mut manifest =
        if out.join(MANIFEST_FILE).exists() { Manifest::load(out)? } else { Manifest::empty() };
    if manifest.rounds.len() as u32 != round {
        return Err(merr(
            first_dir,
            format!(
                "the shards are of round {round}, but {} holds {} round(s): round {round} needs \
                 the dataset of rounds 0..{round} as --out",
                out.display(),
                manifest.rounds.len()
            ),
        ));
    }
    manifest.adopt_inputs(cfg)?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    manifest.generator_version = super::GENERATOR_VERSION.into();
    manifest.git_describe = git_describe();
    let mut cursors: Vec<Cursor> = order
        .iter()
        .map(|&k| Cursor {
            dir: parts[k].clone(),
            files: loaded[k].files.clone(),
            next_file: 0,
            buf: Dataset::default(),
            pos: 0,
        })
        .collect();
    let mut shard_index = manifest.shards.iter().filter(|s| s.round == round).count();
    let mut outcomes: HashMap<String, u64> = HashMap::new();
    let mut pending = Dataset::default();
    let mut written = 0usize;
    let mut e = 0usize;
    let first_seed = seeds::learning_seed(cfg.seed, round as u64, 0).ok_or_else(|| {
        super::cerr("seed", "outside the learning-seed layout (see uuv_lab::seeds)")
    })?;
    let mut last_seed = first_seed;
    while written + pending.len() < cfg.samples {
        let (s, pos) = (e % count, e / count);
        let k = order[s];
        let part = &loaded[k];
        let ep = part.episodes.get(pos).ok_or_else(|| {
            merr(
                &parts[k],
                format!(
                    "the shards fall short of the round's {} samples: episode {e} is needed but \
                     shard {} stopped after {} episodes ({} samples, target {}); generate the \
                     shards again with a larger --shard-slack",
                    cfg.samples,
                    part.shard,
                    part.episodes.len(),
                    part.samples,
                    part.target_samples
                ),
            )
        })?;
        let mut d = cursors[s].take(ep.samples)?;
        e += 1;
        last_seed = ep.map_seed;
        *outcomes.entry(ep.outcome.clone()).or_default() += 1;
        let room = cfg.samples - written - pending.len();
        if d.len() > room {
            let mut cut = Dataset::default();
            for i in 0..room {
                cut.push_from(&d, i);
            }
            d = cut;
        }
        pending.append(&mut d);
        let before = pending.len();
        flush_pending(
            out,
            &mut pending,
            false,
            &mut manifest,
            round,
            cfg.shard_samples,
            &mut shard_index,
        )?;
        written += before - pending.len();
    }
    let before = pending.len();
    flush_pending(
        out,
        &mut pending,
        true,
        &mut manifest,
        round,
        cfg.shard_samples,
        &mut shard_index,
    )?;
    written += before - pending.len();
    let entry = RoundEntry {
        round,
        driver: if cfg.model.is_some() { "student".into() } else { "expert".into() },
        samples: written,
        episodes: e as u64,
        first_map_seed: first_seed,
        last_map_seed: last_seed,
        outcomes,
        model_fnv1a64: fp.model_fnv1a64.clone(),
        wall_s: loaded.iter().map(|p| p.wall_s).fold(0.0, f64::max),
        config: cfg.clone(),
    };
    manifest.rounds.push(entry.clone());
    manifest.save(out)?;
    Ok(entry)
}

/// Checks that two dataset folders hold the same dataset apart from wall-clock fields: equal
/// manifests after zeroing every round's `wall_s`, and every shard file's tensors equal bit
/// for bit. The error names the first difference.
pub fn compare_datasets(a: &Path, b: &Path) -> Result<(), DatasetError> {
    let (ma, mb) = (Manifest::load(a)?, Manifest::load(b)?);
    let differ = |what: String| DatasetError::Differ {
        a: a.display().to_string(),
        b: b.display().to_string(),
        what,
    };
    let strip = |m: &Manifest| {
        let mut m = m.clone();
        for r in &mut m.rounds {
            r.wall_s = 0.0;
        }
        m
    };
    let (sa, sb) = (strip(&ma), strip(&mb));
    if let Some(d) = crate::shard::differences(&sa, &sb).first() {
        return Err(differ(format!(
            "manifest field `{}`: {} against {} (wall_s ignored)",
            d.0, d.1, d.2
        )));
    }
    for s in &ma.shards {
        let da = read_shard(&a.join(&s.file), s.samples)?;
        let db = read_shard(&b.join(&s.file), s.samples)?;
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
        for (name, x, y) in [
            ("grid", bits(&da.grid), bits(&db.grid)),
            ("side", bits(&da.side), bits(&db.side)),
            ("label", bits(&da.label), bits(&db.label)),
        ] {
            if x != y {
                return Err(differ(format!("{}: tensor `{name}`", s.file)));
            }
        }
        if (da.map_seed, da.cycle, da.round) != (db.map_seed, db.cycle, db.round) {
            return Err(differ(format!("{}: tensor `map_seed`, `cycle` or `round`", s.file)));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{LABEL_LEN, write_shard};
    use uuv_inference::policy_input::{GRID_LEN, SIDE_LEN};

    /// A fake episode `e` of `n` samples whose values name (episode, cycle).
    fn episode(e: u64, n: usize) -> Dataset {
        let mut d = Dataset::default();
        for i in 0..n {
            let v = (e * 1000 + i as u64) as f32;
            d.grid.extend(std::iter::repeat_n(v, GRID_LEN));
            d.side.extend(std::iter::repeat_n(v, SIDE_LEN));
            d.label.extend(std::iter::repeat_n(v, LABEL_LEN));
            d.map_seed.push(seeds::learning_seed(0, 0, e).unwrap());
            d.cycle.push(i as u32);
            d.round.push(0);
        }
        d
    }

    /// Writes a fake partial of `shard` holding `lens[j]` samples for its j-th episode.
    fn fake_partial(dir: &Path, shard: Shard, lens: &[usize], cfg: &RoundConfig) {
        std::fs::create_dir_all(dir).unwrap();
        let mut all = Dataset::default();
        let mut episodes = Vec::new();
        for (j, &n) in lens.iter().enumerate() {
            let e = shard.global(j) as u64;
            all.append(&mut episode(e, n));
            episodes.push(PartialEpisode {
                episode: e,
                map_seed: seeds::learning_seed(0, 0, e).unwrap(),
                samples: n,
                outcome: "reached".into(),
            });
        }
        let samples = all.len();
        write_shard(&dir.join("part.safetensors"), &all, 0).unwrap();
        let part = PartialRound {
            format: PARTIAL_FORMAT.into(),
            format_version: crate::dataset::FORMAT_VERSION,
            shard,
            fingerprint: DatasetFingerprint {
                code_version: "test".into(),
                round: 0,
                config: cfg.clone(),
                model_fnv1a64: None,
                cnn_kernels: None,
                vehicle_fnv1a64: "v".into(),
                control_fnv1a64: "c".into(),
                sonar_fnv1a64: "s".into(),
            },
            target_samples: 1,
            episodes,
            files: vec![ShardEntry { file: "part.safetensors".into(), samples, round: 0 }],
            samples,
            wall_s: 1.0 + shard.index as f64,
        };
        std::fs::write(dir.join(PARTIAL_FILE), serde_json::to_string(&part).unwrap()).unwrap();
    }

    #[test]
    fn merge_walks_episodes_in_seed_order_and_cuts_the_last_one() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = RoundConfig { samples: 35, shard_samples: 20, ..RoundConfig::default() };
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        fake_partial(&a, Shard { index: 0, count: 2 }, &[10, 10, 10], &cfg);
        fake_partial(&b, Shard { index: 1, count: 2 }, &[10, 10], &cfg);
        let out = tmp.path().join("out");
        let e = merge_rounds(&[b.clone(), a.clone()], &out).unwrap();
        assert_eq!((e.samples, e.episodes, e.wall_s), (35, 4, 2.0));
        assert_eq!(e.last_map_seed, seeds::learning_seed(0, 0, 3).unwrap());
        assert_eq!(e.outcomes["reached"], 4);
        let m = Manifest::load(&out).unwrap();
        assert_eq!(m.shards.iter().map(|s| s.samples).collect::<Vec<_>>(), vec![20, 15]);
        let d = crate::dataset::load_dataset(&out).unwrap();
        let eps: Vec<u64> = d.map_seed.iter().map(|s| s - seeds::LEARNING_SEED_START).collect();
        let mut want: Vec<u64> = Vec::new();
        for (ep, n) in [(0, 10), (1, 10), (2, 10), (3, 5)] {
            want.extend(std::iter::repeat_n(ep, n));
        }
        assert_eq!(eps, want);
        assert_eq!(d.label[2 * 25], 2005.0, "sample 25 is cycle 5 of episode 2");
    }

    #[test]
    fn merge_names_the_shard_that_stopped_too_early() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = RoundConfig { samples: 50, shard_samples: 20, ..RoundConfig::default() };
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        fake_partial(&a, Shard { index: 0, count: 2 }, &[10, 10], &cfg);
        fake_partial(&b, Shard { index: 1, count: 2 }, &[10, 10], &cfg);
        let err = merge_rounds(&[a.clone(), b], &tmp.path().join("out")).unwrap_err().to_string();
        assert!(err.contains(&a.display().to_string()), "{err}");
        assert!(err.contains("episode 4 is needed") && err.contains("--shard-slack"), "{err}");
    }
}
