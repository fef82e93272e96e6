//! Which model is the default: the ranking of the evaluation suites (`uuv-lab rank-suites`).
//!
//! The rule (docs/evaluation.md, "Which model is the default"): per policy, every suite
//! report `DIR/*/suite.json` is scored by its **mean success over all its groups**, each group
//! weighing the same (Table 1, rotated, dynamic speeds, noisy sonar, the designed scenarios:
//! 15 groups in the default suite); the best mean is the policy's default model. Ties go to
//! the higher lowest group, then to the suite folder's name. Suites of one policy are only
//! comparable on the same groups and maps, so a suite with another group set or map range than
//! the first of its policy is refused, not ranked. The rule is computed, never picked by hand:
//! [`check_defaults`] fails unless each policy's default file has the bytes of its best
//! suite's model.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::suite::SuiteReport;

/// Ranking the suites failed.
#[derive(Debug, thiserror::Error)]
pub enum RankError {
    /// A folder or file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The folder or file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A `suite.json` is not a suite report, or holds no usable groups.
    #[error("{path}: malformed suite report: {reason}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// No suite report was found.
    #[error("{dir}: no */suite.json found")]
    Empty {
        /// The folder searched.
        dir: PathBuf,
    },
    /// A suite is not comparable with the first suite of the same policy.
    #[error("{path}: not comparable with {reference} (policy {policy}): {reason}")]
    Incomparable {
        /// The refused suite.
        path: PathBuf,
        /// The first suite of the policy, which sets the groups and maps.
        reference: PathBuf,
        /// The policy.
        policy: String,
        /// What differs.
        reason: String,
    },
    /// A default model is not the best suite's model (or cannot be checked).
    #[error("{0}")]
    Check(String),
}

/// One suite's score.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteScore {
    /// The report file (`DIR/NAME/suite.json`).
    pub file: PathBuf,
    /// The suite's folder name (`NAME`).
    pub name: String,
    /// Policy of the suite.
    pub policy: String,
    /// Model file of the suite (as written in the report), if the policy has one.
    pub model: Option<PathBuf>,
    /// Groups scored.
    pub groups: usize,
    /// Maps per group (`config.maps`).
    pub maps: usize,
    /// Mean success over the groups, percent.
    pub mean_pct: f64,
    /// Lowest group success, percent.
    pub min_pct: f64,
    /// `section / group` of the lowest group (the first of equal minima).
    pub min_group: String,
    /// 1 = the best of its policy.
    pub rank: usize,
}

/// Every suite's score, grouped by policy (policies by name) and ranked within each.
#[derive(Debug, Clone, PartialEq)]
pub struct Ranking {
    /// The scores, policy by policy, best first.
    pub scores: Vec<SuiteScore>,
}

impl Ranking {
    /// The best suite of `policy`, if it has any.
    pub fn best(&self, policy: &str) -> Option<&SuiteScore> {
        self.scores.iter().find(|s| s.policy == policy && s.rank == 1)
    }
}

/// The group keys (`section / group`) of a report and their success, in report order.
fn groups_of(r: &SuiteReport, path: &Path) -> Result<Vec<(String, f64)>, RankError> {
    let malformed = |reason: String| RankError::Malformed { path: path.to_path_buf(), reason };
    let mut out: Vec<(String, f64)> = Vec::new();
    for sec in &r.sections {
        for g in &sec.groups {
            let key = format!("{} / {}", sec.name, g.group);
            if !(0.0..=100.0).contains(&g.success_pct) {
                return Err(malformed(format!("group `{key}`: success {} %", g.success_pct)));
            }
            if out.iter().any(|(k, _)| *k == key) {
                return Err(malformed(format!("group `{key}` appears twice")));
            }
            out.push((key, g.success_pct));
        }
    }
    if out.is_empty() {
        return Err(malformed("no groups".into()));
    }
    Ok(out)
}

/// Reads and parses one `suite.json`; an error names the file.
pub fn read_report(path: &Path) -> Result<SuiteReport, RankError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| RankError::Read { path: path.to_path_buf(), source })?;
    serde_json::from_str(&text)
        .map_err(|e| RankError::Malformed { path: path.to_path_buf(), reason: e.to_string() })
}

/// Every `DIR/*/suite.json`, sorted by folder name, parsed.
pub fn read_suites(dir: &Path) -> Result<Vec<(PathBuf, SuiteReport)>, RankError> {
    let entries =
        std::fs::read_dir(dir).map_err(|source| RankError::Read { path: dir.into(), source })?;
    let mut files = Vec::new();
    for e in entries {
        let e = e.map_err(|source| RankError::Read { path: dir.into(), source })?;
        let f = e.path().join("suite.json");
        if e.path().is_dir() && f.is_file() {
            files.push(f);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(RankError::Empty { dir: dir.into() });
    }
    files.into_iter().map(|f| read_report(&f).map(|r| (f, r))).collect()
}

/// Scores and ranks the reports (`(file, report)`, in the order given: the first of a policy
/// sets the groups and maps its others must have).
pub fn rank(reports: &[(PathBuf, SuiteReport)]) -> Result<Ranking, RankError> {
    // policy -> (reference file, its group keys, maps, first map)
    let mut reference: BTreeMap<&str, (&Path, Vec<String>, usize, usize)> = BTreeMap::new();
    let mut by_policy: BTreeMap<String, Vec<SuiteScore>> = BTreeMap::new();
    for (file, r) in reports {
        let groups = groups_of(r, file)?;
        let keys: Vec<String> = groups.iter().map(|(k, _)| k.clone()).collect();
        let (maps, first) = (r.config.maps, r.config.first_map);
        if r.policy.is_empty() {
            return Err(RankError::Malformed { path: file.clone(), reason: "empty policy".into() });
        }
        match reference.get(r.policy.as_str()) {
            None => {
                reference.insert(&r.policy, (file, keys.clone(), maps, first));
            }
            Some((ref_file, ref_keys, ref_maps, ref_first)) => {
                let refuse = |reason: String| RankError::Incomparable {
                    path: file.clone(),
                    reference: ref_file.to_path_buf(),
                    policy: r.policy.clone(),
                    reason,
                };
                if (maps, first) != (*ref_maps, *ref_first) {
                    return Err(refuse(format!(
                        "maps {first}..{} against {ref_first}..{}",
                        first + maps,
                        ref_first + ref_maps
                    )));
                }
                let mut a = keys.clone();
                let mut b = ref_keys.clone();
                a.sort();
                b.sort();
                if a != b {
                    let missing: Vec<&str> =
                        b.iter().filter(|k| !a.contains(k)).map(String::as_str).collect();
                    let extra: Vec<&str> =
                        a.iter().filter(|k| !b.contains(k)).map(String::as_str).collect();
                    return Err(refuse(format!(
                        "{} groups against {}; missing [{}], extra [{}]",
                        a.len(),
                        b.len(),
                        missing.join(", "),
                        extra.join(", ")
                    )));
                }
            }
        }
        let n = groups.len();
        let mean_pct = groups.iter().map(|(_, v)| v).sum::<f64>() / n as f64;
        let (min_group, min_pct) = groups
            .iter()
            .fold(None::<&(String, f64)>, |m, g| match m {
                Some(m) if m.1 <= g.1 => Some(m),
                _ => Some(g),
            })
            .map(|(k, v)| (k.clone(), *v))
            .expect("at least one group");
        let name = file
            .parent()
            .and_then(|d| d.file_name())
            .map(|d| d.to_string_lossy().into_owned())
            .unwrap_or_else(|| file.display().to_string());
        by_policy.entry(r.policy.clone()).or_default().push(SuiteScore {
            file: file.clone(),
            name,
            policy: r.policy.clone(),
            model: r.model.clone(),
            groups: n,
            maps,
            mean_pct,
            min_pct,
            min_group,
            rank: 0,
        });
    }
    let mut scores = Vec::new();
    for (_, mut v) in by_policy {
        v.sort_by(|a, b| {
            b.mean_pct
                .total_cmp(&a.mean_pct)
                .then(b.min_pct.total_cmp(&a.min_pct))
                .then(a.name.cmp(&b.name))
        });
        for (i, s) in v.iter_mut().enumerate() {
            s.rank = i + 1;
        }
        scores.extend(v);
    }
    Ok(Ranking { scores })
}

/// [`read_suites`] then [`rank`].
pub fn rank_dir(dir: &Path) -> Result<Ranking, RankError> {
    rank(&read_suites(dir)?)
}

/// The ranking as Markdown: the rule, one table (policy by policy, best first), and each
/// policy's best model beside the file its policy loads by default.
pub fn markdown(r: &Ranking) -> String {
    let mut s = String::from(
        "# Which model is the default: the suites ranked\n\n\
         Generated by `uuv-lab rank-suites` from the `suite.json` of every folder beside this \
         file. Rule:",
    );
    s += " per policy, the model with the best mean success over all the suite's \
          groups (each group weighs the same; ties: the higher lowest group) is the policy's \
          default. `uuv-lab rank-suites --check` fails unless each default file has the bytes \
          of its best suite's model.\n\n\
          | rank | policy | model | suite | groups | maps per group | mean success | lowest group |\n\
          |---:|---|---|---|---:|---:|---:|---|\n";
    for x in &r.scores {
        let model = x.model.as_ref().map_or("-".to_string(), |m| format!("`{}`", m.display()));
        s += &format!(
            "| {} | {} | {} | `{}` | {} | {} | {:.2} % | {} ({:.1} %) |\n",
            x.rank, x.policy, model, x.name, x.groups, x.maps, x.mean_pct, x.min_group, x.min_pct
        );
    }
    let mut defaults = String::new();
    for x in r.scores.iter().filter(|x| x.rank == 1) {
        if let (Some(d), Some(m)) = (crate_default(&x.policy), &x.model) {
            defaults += &format!(
                "- `{}`: `{d}` must have the bytes of `{}` (suite `{}`, mean {:.2} %)\n",
                x.policy,
                m.display(),
                x.name,
                x.mean_pct
            );
        }
    }
    if !defaults.is_empty() {
        s += "\nDefaults by this rule:\n\n";
        s += &defaults;
    }
    s
}

/// Checks that `out` holds exactly [`markdown`] of `r` (the committed table is current).
pub fn check_written(r: &Ranking, out: &Path) -> Result<(), RankError> {
    let want = markdown(r);
    match std::fs::read_to_string(out) {
        Ok(have) if have == want => Ok(()),
        Ok(_) => Err(RankError::Check(format!(
            "{} is out of date: rewrite it with `uuv-lab rank-suites` (without --check)",
            out.display()
        ))),
        Err(e) => Err(RankError::Check(format!(
            "reading {}: {e} (write it with `uuv-lab rank-suites`)",
            out.display()
        ))),
    }
}

fn crate_default(policy: &str) -> Option<&'static str> {
    uuv_inference::default_model_path(policy)
}

/// The policies whose default model the check verifies.
pub const CHECKED_POLICIES: [&str; 2] = ["cnn", "drl"];

/// Checks that every policy of [`CHECKED_POLICIES`] has a suite and that its default file
/// ([`uuv_inference::default_model_path`], under `root`) has exactly the bytes of its best
/// suite's model file (under `root`; a link is followed). Returns one line per policy checked.
pub fn check_defaults(r: &Ranking, root: &Path) -> Result<Vec<String>, RankError> {
    let mut lines = Vec::new();
    for policy in CHECKED_POLICIES {
        let default = crate_default(policy).expect("checked policies have a default model");
        let best = r.best(policy).ok_or_else(|| {
            RankError::Check(format!("no `{policy}` suite: cannot check {default}"))
        })?;
        let model = best.model.as_ref().ok_or_else(|| {
            RankError::Check(format!(
                "{}: the best `{policy}` suite names no model",
                best.file.display()
            ))
        })?;
        let read = |p: &Path| {
            std::fs::read(root.join(p)).map_err(|e| {
                RankError::Check(format!("reading {} (under {}): {e}", p.display(), root.display()))
            })
        };
        let (d, m) = (read(Path::new(default))?, read(model)?);
        if d != m {
            return Err(RankError::Check(format!(
                "{default} is not the best `{policy}` model: the best suite is `{}` (mean {:.2} % \
                 over {} groups, {}), whose model {} differs from {default} ({} against {} \
                 bytes{}); make {default} that model (docs/evaluation.md, \"Which model is the \
                 default\")",
                best.name,
                best.mean_pct,
                best.groups,
                best.file.display(),
                model.display(),
                m.len(),
                d.len(),
                if m.len() == d.len() { ", same length, other bytes" } else { "" }
            )));
        }
        lines.push(format!(
            "ok: {default} has the bytes of {} (policy {policy}, suite `{}`, mean {:.2} % over {} \
             groups, rank 1 of {})",
            model.display(),
            best.name,
            best.mean_pct,
            best.groups,
            r.scores.iter().filter(|s| s.policy == policy).count()
        ));
    }
    Ok(lines)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::GroupSummary;
    use crate::suite::{SuiteConfig, SuiteSection};

    fn group(name: &str, success_pct: f64) -> GroupSummary {
        GroupSummary {
            group: name.into(),
            obstacles: None,
            missions: 10,
            reached: (success_pct / 10.0) as usize,
            collisions: 0,
            out_of_map: 0,
            timeouts: 0,
            success_pct,
            mean_decision_ms: 0.0,
            max_decision_ms: 0.0,
            mean_path_cost_m: None,
            mean_abs_yaw_delta_deg: 0.0,
            yaw_reversals_per_km: 0.0,
            min_clearance_m: 0.0,
            mean_min_clearance_m: 0.0,
            foresight: None,
            mean_time_s: None,
            stopped: None,
        }
    }

    /// A suite of two sections: `table1` (30, 50) and `dynamic` (one speed).
    fn report(policy: &str, model: &str, s: [f64; 3]) -> SuiteReport {
        let section = |name: &str, groups: Vec<GroupSummary>| SuiteSection {
            name: name.into(),
            source: String::new(),
            wall_s: 0.0,
            groups,
            missions: Vec::new(),
        };
        SuiteReport {
            policy: policy.into(),
            model: Some(model.into()),
            config: SuiteConfig { maps: 10, ..SuiteConfig::default() },
            threads: 1,
            sections: vec![
                section("table1", vec![group("30 obstacles", s[0]), group("50 obstacles", s[1])]),
                section("dynamic", vec![group("at 4.12 m/s", s[2])]),
            ],
        }
    }

    /// Writes `root/suites/NAME/suite.json` for each report and `root/models/FILE` of each
    /// model name given.
    fn tree(suites: &[(&str, &SuiteReport)], models: &[(&str, &[u8])]) -> tempfile::TempDir {
        let root = tempfile::tempdir().unwrap();
        for (name, r) in suites {
            let d = root.path().join("suites").join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("suite.json"), serde_json::to_string(r).unwrap()).unwrap();
        }
        std::fs::create_dir_all(root.path().join("models")).unwrap();
        for (file, bytes) in models {
            std::fs::write(root.path().join("models").join(file), bytes).unwrap();
        }
        root
    }

    #[test]
    fn ranks_each_policy_by_its_mean_over_all_groups() {
        // b has the best Table 1 but a is best over all groups: the mean decides.
        let a = report("cnn", "models/a.safetensors", [90.0, 90.0, 90.0]);
        let b = report("cnn", "models/b.safetensors", [100.0, 100.0, 60.0]);
        let q = report("drl", "models/q.safetensors", [50.0, 40.0, 30.0]);
        let reports: Vec<(PathBuf, SuiteReport)> = [("b", &b), ("a", &a), ("q", &q)]
            .iter()
            .map(|(n, r)| (PathBuf::from(format!("s/{n}/suite.json")), (*r).clone()))
            .collect();
        let r = rank(&reports).unwrap();
        let row = |n: &str| r.scores.iter().find(|s| s.name == n).unwrap().clone();
        assert_eq!((row("a").rank, row("b").rank, row("q").rank), (1, 2, 1));
        assert!((row("b").mean_pct - 260.0 / 3.0).abs() < 1e-9);
        assert_eq!(row("b").groups, 3);
        assert_eq!(
            (row("b").min_group.as_str(), row("b").min_pct),
            ("dynamic / at 4.12 m/s", 60.0)
        );
        assert_eq!(r.best("cnn").unwrap().name, "a");
        // Policies by name, best first within each.
        let order: Vec<&str> = r.scores.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(order, ["a", "b", "q"]);
        let md = markdown(&r);
        assert!(
            md.contains("| 1 | cnn | `models/a.safetensors` | `a` | 3 | 10 | 90.00 % |"),
            "{md}"
        );
        assert!(
            md.contains(
                "`models/default.safetensors` must have the bytes of `models/a.safetensors`"
            ),
            "{md}"
        );
    }

    #[test]
    fn ties_go_to_the_higher_lowest_group() {
        let a = report("cnn", "models/a.safetensors", [100.0, 80.0, 90.0]);
        let b = report("cnn", "models/b.safetensors", [90.0, 90.0, 90.0]);
        let reports =
            vec![(PathBuf::from("s/a/suite.json"), a), (PathBuf::from("s/b/suite.json"), b)];
        assert_eq!(rank(&reports).unwrap().best("cnn").unwrap().name, "b");
    }

    #[test]
    fn the_check_fails_when_the_default_is_not_the_best() {
        let best = report("cnn", "models/best.safetensors", [100.0, 100.0, 90.0]);
        let other = report("cnn", "models/other.safetensors", [100.0, 100.0, 20.0]);
        let q = report("drl", "models/q.safetensors", [50.0, 40.0, 30.0]);
        let suites = [("best", &best), ("other", &other), ("q", &q)];
        let files = |default: &'static [u8]| -> Vec<(&'static str, &'static [u8])> {
            vec![
                ("best.safetensors", b"best model"),
                ("other.safetensors", b"other model"),
                ("q.safetensors", b"q model"),
                ("default.safetensors", default),
                ("drl.safetensors", b"q model"),
            ]
        };
        // The default is the other (worse) model: refused, naming the best suite and its file.
        let root = tree(&suites, &files(b"other model"));
        let r = rank_dir(&root.path().join("suites")).unwrap();
        let e = check_defaults(&r, root.path()).unwrap_err().to_string();
        assert!(e.contains("models/default.safetensors is not the best `cnn` model"), "{e}");
        assert!(e.contains("`best`") && e.contains("models/best.safetensors"), "{e}");
        // Same length, other bytes: still refused.
        let root = tree(&suites, &files(b"best modeL"));
        let r = rank_dir(&root.path().join("suites")).unwrap();
        let e = check_defaults(&r, root.path()).unwrap_err().to_string();
        assert!(e.contains("same length, other bytes"), "{e}");
        // The best model's bytes: passes, one line per policy.
        let root = tree(&suites, &files(b"best model"));
        let r = rank_dir(&root.path().join("suites")).unwrap();
        let ok = check_defaults(&r, root.path()).unwrap();
        assert_eq!(ok.len(), 2, "{ok:?}");
        assert!(
            ok[0].contains("models/best.safetensors") && ok[1].contains("models/q.safetensors")
        );
        // The DQN's default must be the best DRL suite's model as well.
        std::fs::write(root.path().join("models/drl.safetensors"), b"older q").unwrap();
        let e = check_defaults(&r, root.path()).unwrap_err().to_string();
        assert!(e.contains("models/drl.safetensors is not the best `drl` model"), "{e}");
        // No DRL suite at all: nothing to check the DQN's default against.
        let root = tree(&suites[..2], &files(b"best model"));
        let r = rank_dir(&root.path().join("suites")).unwrap();
        let e = check_defaults(&r, root.path()).unwrap_err().to_string();
        assert!(e.contains("no `drl` suite"), "{e}");
    }

    #[test]
    fn incomparable_and_malformed_suites_are_refused_by_name() {
        let a = report("cnn", "models/a.safetensors", [90.0, 90.0, 90.0]);
        let mut fewer = a.clone();
        fewer.sections[1].groups.clear();
        let root = tree(&[("a", &a), ("b", &fewer)], &[]);
        let e = rank_dir(&root.path().join("suites")).unwrap_err().to_string();
        assert!(e.contains("b/suite.json") && e.contains("a/suite.json"), "{e}");
        assert!(
            e.contains("2 groups against 3") && e.contains("missing [dynamic / at 4.12 m/s]"),
            "{e}"
        );

        let mut renamed = a.clone();
        renamed.sections[0].groups[1].group = "80 obstacles".into();
        let e = rank(&[("x".into(), a.clone()), ("y".into(), renamed)]).unwrap_err().to_string();
        assert!(e.contains("extra [table1 / 80 obstacles]"), "{e}");

        let mut more_maps = a.clone();
        more_maps.config.maps = 300;
        let e = rank(&[("x".into(), a.clone()), ("y".into(), more_maps)]).unwrap_err().to_string();
        assert!(
            e.starts_with("y: not comparable with x (policy cnn): maps 0..300 against 0..10"),
            "{e}"
        );

        // Another policy may have other groups: it is ranked on its own.
        let mut q = fewer.clone();
        q.policy = "drl".into();
        assert_eq!(rank(&[("x".into(), a.clone()), ("y".into(), q)]).unwrap().scores.len(), 2);

        let mut bad = a.clone();
        bad.sections[0].groups[0].success_pct = f64::NAN;
        let e = rank(&[("n".into(), bad)]).unwrap_err().to_string();
        assert!(e.starts_with("n: malformed suite report: group `table1 / 30 obstacles`"), "{e}");
        let mut twice = a.clone();
        twice.sections[1].name = "table1".into();
        twice.sections[1].groups[0].group = "30 obstacles".into();
        let e = rank(&[("t".into(), twice)]).unwrap_err().to_string();
        assert!(e.contains("appears twice"), "{e}");

        let root = tree(&[("a", &a)], &[]);
        let broken = root.path().join("suites/broken");
        std::fs::create_dir_all(&broken).unwrap();
        std::fs::write(broken.join("suite.json"), "{\"policy\": \"cnn\"").unwrap();
        let e = rank_dir(&root.path().join("suites")).unwrap_err().to_string();
        assert!(e.contains("broken/suite.json: malformed suite report"), "{e}");

        let empty = tempfile::tempdir().unwrap();
        let e = rank_dir(empty.path()).unwrap_err().to_string();
        assert!(e.contains("no */suite.json found"), "{e}");
    }
}
