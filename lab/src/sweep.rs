//! Sweeps (`uuv-lab sweep`): a grid of evaluations (policies, models, seed ranges, obstacle
//! speeds, expert configurations, ...) expanded into one task per grid point, run as the tasks
//! of an array job on either back end (Slurm array, Kubernetes Indexed Job) or locally, and
//! gathered into one comparison table and figure.
//!
//! The sweep file (TOML, unknown keys are an error):
//!
//! ```toml
//! name = "speeds"                    # the sweep's name (table and figure caption)
//! out = "target/sweep/speeds"        # point k writes OUT/point-k/
//! [eval]                             # what every point evaluates (keys of `uuv-lab eval`)
//! obstacles = [60]
//! maps = 20
//! moving = 30
//! [grid]                             # every combination of these values is one point
//! policy = ["cnn", "expert"]
//! moving_speed_mps = [[0.0], [2.0], [4.115555555555556]]
//! ```
//!
//! Grid keys, in the order they vary (the last fastest): `policy`, `model`, `expert_config`,
//! `obstacles`, `first_map`, `maps`, `moving`, `moving_speed_mps`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Errors of reading, expanding and gathering a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The sweep file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The sweep file is not valid TOML of the sweep schema.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong (names the key).
        reason: String,
    },
    /// A task index is outside the grid, or a point's result is missing.
    #[error("{0}")]
    Task(String),
}

/// What every point evaluates: the keys of `uuv-lab eval` (all optional).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalKeys {
    /// `--policy`.
    pub policy: Option<String>,
    /// `--model`.
    pub model: Option<String>,
    /// `--expert-config`.
    pub expert_config: Option<String>,
    /// `--obstacles`.
    pub obstacles: Option<Vec<usize>>,
    /// `--first-map`.
    pub first_map: Option<usize>,
    /// `--maps`.
    pub maps: Option<usize>,
    /// `--moving`.
    pub moving: Option<usize>,
    /// `--moving-speed-mps`.
    pub moving_speed_mps: Option<Vec<f64>>,
    /// `--scenarios` (instead of random maps).
    pub scenarios: Option<String>,
    /// `--threads`.
    pub threads: Option<usize>,
}

/// The grid: each key lists the values it takes (a missing key does not vary).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Policies.
    #[serde(default)]
    pub policy: Vec<String>,
    /// Model files.
    #[serde(default)]
    pub model: Vec<String>,
    /// Expert configuration files.
    #[serde(default)]
    pub expert_config: Vec<String>,
    /// Obstacle-count lists.
    #[serde(default)]
    pub obstacles: Vec<Vec<usize>>,
    /// First maps (seed ranges).
    #[serde(default)]
    pub first_map: Vec<usize>,
    /// Map counts.
    #[serde(default)]
    pub maps: Vec<usize>,
    /// Moving-obstacle counts.
    #[serde(default)]
    pub moving: Vec<usize>,
    /// Speed lists of the moving obstacles.
    #[serde(default)]
    pub moving_speed_mps: Vec<Vec<f64>>,
}

/// A sweep file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    /// Name of the sweep.
    pub name: String,
    /// Output folder: point `k` writes `OUT/point-k/`, the gathered table and figure go to
    /// `OUT/`.
    pub out: PathBuf,
    /// What every point evaluates.
    #[serde(default)]
    pub eval: EvalKeys,
    /// The values that vary.
    #[serde(default)]
    pub grid: Grid,
}

/// One grid point: its index, a label naming the values that vary, and its `uuv-lab eval`
/// arguments (with `--out`).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPoint {
    /// Index in the grid (the array task).
    pub index: usize,
    /// E.g. `policy=cnn moving_speed_mps=2`.
    pub label: String,
    /// The evaluation's settings.
    pub eval: EvalKeys,
    /// Its output folder.
    pub out: PathBuf,
}

fn list<T: ToString>(v: &[T]) -> String {
    v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",")
}

impl EvalKeys {
    /// The `uuv-lab eval` arguments of these settings (without `eval` and `--out`).
    pub fn args(&self) -> Vec<String> {
        let mut a: Vec<String> = Vec::new();
        let mut push = |k: &str, v: Option<String>| {
            if let Some(v) = v {
                a.push(format!("--{k}"));
                a.push(v);
            }
        };
        push("policy", self.policy.clone());
        push("model", self.model.clone());
        push("expert-config", self.expert_config.clone());
        push("obstacles", self.obstacles.as_deref().map(list));
        push("first-map", self.first_map.map(|v| v.to_string()));
        push("maps", self.maps.map(|v| v.to_string()));
        push("moving", self.moving.map(|v| v.to_string()));
        push("moving-speed-mps", self.moving_speed_mps.as_deref().map(list));
        push("scenarios", self.scenarios.clone());
        push("threads", self.threads.map(|v| v.to_string()));
        a
    }
}

impl SweepConfig {
    /// Reads and checks a sweep file.
    pub fn load(path: &Path) -> Result<SweepConfig, SweepError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| SweepError::Read { path: path.to_path_buf(), source })?;
        let c: SweepConfig = toml::from_str(&text)
            .map_err(|e| SweepError::Parse { path: path.to_path_buf(), reason: e.to_string() })?;
        if c.grid.policy.is_empty() && c.eval.policy.is_none() {
            return Err(SweepError::Parse {
                path: path.to_path_buf(),
                reason: "no policy: set `eval.policy` or `grid.policy`".into(),
            });
        }
        Ok(c)
    }

    /// Every grid point, the last grid key varying fastest.
    pub fn points(&self) -> Vec<SweepPoint> {
        type Setter = Box<dyn Fn(&mut EvalKeys, usize) -> String>;
        let g = self.grid.clone();
        let mut dims: Vec<(usize, Setter)> = Vec::new();
        macro_rules! dim {
            ($field:ident, $fmt:expr) => {
                if !g.$field.is_empty() {
                    let vals = g.$field.clone();
                    dims.push((
                        vals.len(),
                        Box::new(move |e: &mut EvalKeys, i: usize| {
                            let v = vals[i].clone();
                            let shown = $fmt(&v);
                            e.$field = Some(v);
                            format!("{}={}", stringify!($field), shown)
                        }),
                    ));
                }
            };
        }
        dim!(policy, |v: &String| v.clone());
        dim!(model, |v: &String| v.clone());
        dim!(expert_config, |v: &String| v.clone());
        dim!(obstacles, |v: &Vec<usize>| list(v));
        dim!(first_map, |v: &usize| v.to_string());
        dim!(maps, |v: &usize| v.to_string());
        dim!(moving, |v: &usize| v.to_string());
        dim!(moving_speed_mps, |v: &Vec<f64>| list(v));
        let total: usize = dims.iter().map(|(n, _)| *n).product();
        (0..total)
            .map(|index| {
                let mut eval = self.eval.clone();
                let mut labels = Vec::new();
                let mut rest = index;
                let mut picks = vec![0; dims.len()];
                for (d, (n, _)) in dims.iter().enumerate().rev() {
                    picks[d] = rest % n;
                    rest /= n;
                }
                for ((_, set), &i) in dims.iter().zip(&picks) {
                    labels.push(set(&mut eval, i));
                }
                SweepPoint {
                    index,
                    label: if labels.is_empty() { self.name.clone() } else { labels.join(" ") },
                    eval,
                    out: self.out.join(format!("point-{index}")),
                }
            })
            .collect()
    }

    /// Point `index`, or an error naming the grid's size.
    pub fn point(&self, index: usize) -> Result<SweepPoint, SweepError> {
        let points = self.points();
        let n = points.len();
        points.into_iter().nth(index).ok_or_else(|| {
            SweepError::Task(format!(
                "sweep `{}`: task {index} is outside the grid of {n} points (0..{n})",
                self.name
            ))
        })
    }
}

/// The gathered sweep as a Markdown table: one row per point (its label), one column per
/// group (success %, and the mean path cost of the successful missions).
pub fn comparison_table(points: &[SweepPoint], reports: &[crate::eval::EvalReport]) -> String {
    let mut groups: Vec<String> = Vec::new();
    for r in reports {
        for g in &r.groups {
            if !groups.contains(&g.group) {
                groups.push(g.group.clone());
            }
        }
    }
    let mut s =
        format!("| point | {} |\n|---|{}\n", groups.join(" | "), "---:|".repeat(groups.len()));
    for (p, r) in points.iter().zip(reports) {
        let cells: Vec<String> = groups
            .iter()
            .map(|g| match r.groups.iter().find(|x| &x.group == g) {
                Some(x) => match x.mean_path_cost_m {
                    Some(c) => format!("{:.1} % ({c:.0} m)", x.success_pct),
                    None => format!("{:.1} %", x.success_pct),
                },
                None => "-".into(),
            })
            .collect();
        s.push_str(&format!("| {}: {} | {} |\n", p.index, p.label, cells.join(" | ")));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SweepConfig, SweepError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.toml");
        std::fs::write(&p, text).unwrap();
        SweepConfig::load(&p)
    }

    #[test]
    fn the_grid_expands_every_combination_last_key_fastest() {
        let c = parse(
            "name = \"t\"\nout = \"o\"\n[eval]\nobstacles = [30]\nmaps = 2\n\
             [grid]\npolicy = [\"gap\", \"straight\"]\nfirst_map = [0, 5, 9]\n",
        )
        .unwrap();
        let p = c.points();
        assert_eq!(p.len(), 6);
        assert_eq!(p[0].label, "policy=gap first_map=0");
        assert_eq!(p[4].label, "policy=straight first_map=5");
        assert_eq!(p[4].out, PathBuf::from("o/point-4"));
        assert_eq!(
            p[4].eval.args(),
            ["--policy", "straight", "--obstacles", "30", "--first-map", "5", "--maps", "2"]
        );
        let e = c.point(6).unwrap_err().to_string();
        assert!(e.contains("task 6") && e.contains("6 points"), "{e}");
    }

    #[test]
    fn bad_files_name_the_key() {
        let e = parse("name = \"t\"\nout = \"o\"\n[grid]\npolicies = [\"gap\"]\n").unwrap_err();
        assert!(e.to_string().contains("policies"), "{e}");
        let e = parse("name = \"t\"\nout = \"o\"\n[eval]\nmaps = 2\n").unwrap_err();
        assert!(e.to_string().contains("no policy"), "{e}");
    }
}
