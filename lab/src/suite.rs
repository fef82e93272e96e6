//! The evaluation suite (`uuv-lab suite`): every experiment a policy is judged on, in one run
//! and one report (`suite.json`, `suite.md`, `suite.png`).
//!
//! Sections, all on evaluation seeds ([`crate::seeds::eval_seed`], maps `first_map ..
//! first_map + maps`, the same maps for every policy):
//! - `table1`: the paper's statistical experiment, 30 / 50 / 80 static axis-aligned rectangles;
//! - `rotated`: the same counts with every rectangle rotated (uniform in `[0, 90)` degrees),
//!   a distribution no model learns on;
//! - `dynamic`: 60 rectangles of which 30 move, one group per speed (0, 1, 2, 3, 4.12 m/s by
//!   default), with every collision classified by what the sonar showed
//!   ([`crate::foresight`]);
//! - `noise`: the Table 1 maps seen through the noisy sonar of [`SuiteConfig::noise`]
//!   ([`NOISE_LEVELS`] by default: range noise, missed returns, false returns);
//! - `scenarios`: the designed scenarios (`scenarios/*.toml`: static-1, static-2, dynamic).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::{EIGHT_KNOTS_MPS, rotated_map};

use crate::eval::{
    self, EvalCase, EvalError, GroupSummary, MissionRecord, MovingSpec, summarize_groups,
};
use crate::mission::{MissionPolicy, MissionSetup};

/// The documented noise levels of the `noise` section: 0.5 m range noise (one sigma), 5 % of
/// the returns missed, and a false return on 0.5 % of the beams (0.4 per scan), nearer than
/// the first surface.
pub const NOISE_LEVELS: SonarConfig =
    SonarConfig { range_sigma_m: 0.5, dropout_probability: 0.05, false_return_probability: 0.005 };

/// What the suite runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteConfig {
    /// Random maps per group (the paper: 300).
    pub maps: usize,
    /// Index of the first map.
    pub first_map: usize,
    /// Obstacle counts of the static, rotated and noise sections.
    pub obstacles: Vec<usize>,
    /// Rectangles of a dynamic map, and how many of them move.
    pub dynamic_obstacles: usize,
    /// Moving rectangles of a dynamic map.
    pub dynamic_moving: usize,
    /// Speeds of the dynamic section, m/s.
    pub speeds_mps: Vec<f64>,
    /// The sonar of the noise section.
    pub noise: SonarConfig,
    /// Folder of the designed scenarios (`None`: no scenario section).
    pub scenarios: Option<PathBuf>,
}

impl Default for SuiteConfig {
    fn default() -> Self {
        Self {
            maps: 300,
            first_map: 0,
            obstacles: vec![30, 50, 80],
            dynamic_obstacles: 60,
            dynamic_moving: 30,
            speeds_mps: vec![0.0, 1.0, 2.0, 3.0, EIGHT_KNOTS_MPS],
            noise: NOISE_LEVELS,
            scenarios: Some(PathBuf::from("scenarios")),
        }
    }
}

/// One section's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteSection {
    /// `table1`, `rotated`, `dynamic`, `noise` or `scenarios`.
    pub name: String,
    /// What it ran.
    pub source: String,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// One row per group.
    pub groups: Vec<GroupSummary>,
    /// The scenario section's missions (name, outcome, path, clearance); empty otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub missions: Vec<MissionRecord>,
}

/// `suite.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteReport {
    /// Policy name.
    pub policy: String,
    /// Model file of a CNN policy.
    pub model: Option<PathBuf>,
    /// The settings.
    pub config: SuiteConfig,
    /// Mission threads.
    pub threads: usize,
    /// The sections in order.
    pub sections: Vec<SuiteSection>,
}

fn rotated_cases(cfg: &SuiteConfig) -> Result<Vec<EvalCase>, EvalError> {
    let mut cases = Vec::new();
    for &n in &cfg.obstacles {
        for i in cfg.first_map..cfg.first_map + cfg.maps {
            let seed = crate::seeds::eval_seed(i as u64)
                .ok_or_else(|| EvalError::Arg(format!("map {i}: past the last evaluation seed")))?;
            cases.push(EvalCase {
                group: format!("{n} rotated obstacles"),
                scenario: rotated_map(n, seed),
                map_seed: Some(seed),
            });
        }
    }
    Ok(cases)
}

/// Runs the suite with a fresh policy from `policy_for` per mission on the current rayon
/// pool; `base` gives vehicle and controller. `progress(section, missions)` is called before
/// each section, and `bar` advances once per mission.
pub fn run_suite(
    base: &MissionSetup,
    cfg: &SuiteConfig,
    policy_for: &(dyn Fn() -> Box<dyn MissionPolicy> + Sync),
    hull_radius_m: f64,
    bar: &indicatif::ProgressBar,
    progress: &mut dyn FnMut(&str, usize),
) -> Result<Vec<SuiteSection>, EvalError> {
    if cfg.maps == 0 || cfg.obstacles.is_empty() {
        return Err(EvalError::Arg("the suite needs at least one map and obstacle count".into()));
    }
    cfg.noise.validate().map_err(|e| EvalError::Arg(e.to_string()))?;
    let counts = cfg.obstacles.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(" / ");
    let maps = format!("maps {}..{}", cfg.first_map, cfg.first_map + cfg.maps);
    let moving: Vec<MovingSpec> = cfg
        .speeds_mps
        .iter()
        .map(|&speed_mps| MovingSpec { count: cfg.dynamic_moving, speed_mps })
        .collect();
    let n = &cfg.noise;
    let mut plan: Vec<(&str, String, Vec<EvalCase>, SonarConfig, bool)> = vec![
        (
            "table1",
            format!("{counts} static rectangles, {maps}"),
            eval::statistical_cases(&cfg.obstacles, cfg.maps, cfg.first_map, &[])?,
            SonarConfig::default(),
            false,
        ),
        (
            "rotated",
            format!("{counts} rotated rectangles, {maps}"),
            rotated_cases(cfg)?,
            SonarConfig::default(),
            false,
        ),
        (
            "dynamic",
            format!("{} rectangles, {} moving, {maps}", cfg.dynamic_obstacles, cfg.dynamic_moving),
            eval::statistical_cases(&[cfg.dynamic_obstacles], cfg.maps, cfg.first_map, &moving)?,
            SonarConfig::default(),
            true,
        ),
        (
            "noise",
            format!(
                "{counts} static rectangles, {maps}, sonar noise: range sigma {} m, missed \
                 returns {} %, false returns {} % of beams",
                n.range_sigma_m,
                n.dropout_probability * 100.0,
                n.false_return_probability * 100.0
            ),
            eval::statistical_cases(&cfg.obstacles, cfg.maps, cfg.first_map, &[])?,
            cfg.noise,
            false,
        ),
    ];
    if let Some(dir) = &cfg.scenarios {
        plan.push((
            "scenarios",
            format!("designed scenarios in {}", dir.display()),
            eval::scenario_cases(dir, hull_radius_m)?,
            SonarConfig::default(),
            true,
        ));
    }
    let mut sections = Vec::with_capacity(plan.len());
    for (name, source, cases, sonar, analyse) in plan {
        progress(name, cases.len());
        let setup = MissionSetup { sonar, ..base.clone() };
        let t0 = Instant::now();
        let runs = eval::run_cases(&setup, &cases, policy_for, false, analyse, bar);
        let missions: Vec<MissionRecord> = runs.into_iter().map(|r| r.record).collect();
        sections.push(SuiteSection {
            name: name.to_string(),
            source,
            wall_s: t0.elapsed().as_secs_f64(),
            groups: summarize_groups(&missions),
            missions: if name == "scenarios" { missions } else { Vec::new() },
        });
    }
    Ok(sections)
}

/// The report as Markdown: one table per section, the scenarios' outcomes, and the collision
/// analysis of the dynamic section.
pub fn suite_markdown(r: &SuiteReport) -> String {
    let mut s = format!("# Evaluation suite: policy `{}`", r.policy);
    if let Some(m) = &r.model {
        s += &format!(", model `{}`", m.display());
    }
    s += &format!(
        "\n\nGenerated by `uuv-lab suite` on {} mission threads. Maps are evaluation maps \
         {}..{} (never learning maps).\n",
        r.threads,
        r.config.first_map,
        r.config.first_map + r.config.maps
    );
    s += "`suite.png` labels: T = Table 1, R = rotated, D = dynamic (speed, m/s), N = noisy sonar; \
          each followed by the obstacle count or the speed.\n";
    for sec in &r.sections {
        s += &format!("\n## {} ({:.0} s)\n\n{}.\n\n", sec.name, sec.wall_s, sec.source);
        s += &eval::markdown_table(&sec.groups);
        let speed = eval::speed_table(&sec.groups);
        if !speed.is_empty() {
            s += "\nMission time and stopping (slowing down costs time):\n\n";
            s += &speed;
        }
        if sec.groups.iter().any(|g| g.foresight.is_some()) && sec.name == "dynamic" {
            s += "\nCollisions by what the sonar showed of the obstacle hit:\n\n";
            s += &eval::foresight_table(&sec.groups);
        }
        if !sec.missions.is_empty() {
            s +=
                "\n| scenario | outcome | path (m) | closest approach (m) |\n|---|---|---:|---:|\n";
            for m in &sec.missions {
                s += &format!(
                    "| {} | {} | {:.0} | {:.1} |\n",
                    m.scenario,
                    m.outcome.label(),
                    m.path_length_m,
                    m.min_clearance_m
                );
            }
        }
    }
    s
}

/// Writes `suite.json`, `suite.md` and `suite.png` (success per group, one bar each) into
/// `dir`.
pub fn write_suite(r: &SuiteReport, dir: &Path) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir)
        .map_err(|source| EvalError::Write { path: dir.to_path_buf(), source })?;
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(|source| EvalError::Write { path: p, source })
    };
    write("suite.json", serde_json::to_string_pretty(r).expect("serialisable") + "\n")?;
    write("suite.md", suite_markdown(r))?;
    let bars: Vec<crate::figures::EvalBar> = r
        .sections
        .iter()
        .filter(|s| s.name != "scenarios")
        .flat_map(|s| {
            s.groups.iter().map(move |g| crate::figures::EvalBar {
                label: short_label(&s.name, &g.group),
                success_pct: g.success_pct,
                path_cost_m: g.mean_path_cost_m,
                paper_success_pct: None,
                paper_path_cost_m: None,
            })
        })
        .collect();
    let png = dir.join("suite.png");
    let caption = format!(
        "{}{}",
        r.policy,
        r.model
            .as_ref()
            .and_then(|m| m.file_name())
            .map(|m| format!(" {}", m.to_string_lossy()))
            .unwrap_or_default()
    );
    crate::figures::eval_bars_png(&png, &bars, &caption)
        .map_err(|e| EvalError::Figure { path: png, reason: e.to_string() })
}

/// A bar label: `T30` (Table 1, 30 obstacles), `R50` (rotated), `D2` (dynamic at 2 m/s),
/// `N80` (noisy sonar).
fn short_label(section: &str, group: &str) -> String {
    let head = group.split(' ').next().unwrap_or(group);
    match section {
        "dynamic" => {
            let speed = group.rsplit(" at ").next().unwrap_or(group);
            let v = speed.trim_end_matches(" m/s").trim_end_matches('0').trim_end_matches('.');
            format!("D{v}")
        }
        "table1" => format!("T{head}"),
        "rotated" => format!("R{head}"),
        "noise" => format!("N{head}"),
        other => format!("{other} {head}"),
    }
}

/// Reads a `suite.json` written by [`write_suite`].
pub fn load_suite(path: &Path) -> Result<SuiteReport, EvalError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| EvalError::Read { path: path.to_path_buf(), source })?;
    serde_json::from_str(&text).map_err(|e| EvalError::Arg(format!("{}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotated_cases_use_evaluation_seeds_and_rotate_every_rectangle() {
        let cfg = SuiteConfig { maps: 2, first_map: 5, obstacles: vec![30], ..Default::default() };
        let cases = rotated_cases(&cfg).unwrap();
        assert_eq!(cases.len(), 2);
        for (k, c) in cases.iter().enumerate() {
            assert_eq!(c.map_seed, crate::seeds::eval_seed(5 + k as u64));
            let rotated = c
                .scenario
                .obstacles
                .iter()
                .filter(|o| matches!(o, uuv_sonar::scenario::Obstacle::Rectangle { rotation_deg, .. } if *rotation_deg != 0.0))
                .count();
            assert_eq!(rotated, 30, "every rectangle of {} is rotated", c.scenario.name);
        }
    }

    #[test]
    fn labels_are_short() {
        assert_eq!(short_label("dynamic", "60 obstacles, 30 moving at 2.00 m/s"), "D2");
        assert_eq!(short_label("dynamic", "60 obstacles, 30 moving at 4.12 m/s"), "D4.12");
        assert_eq!(short_label("dynamic", "60 obstacles, 30 moving at 0.00 m/s"), "D0");
        assert_eq!(short_label("table1", "30 obstacles"), "T30");
        assert_eq!(short_label("noise", "80 obstacles"), "N80");
    }
}
