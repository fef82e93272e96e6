//! `uuv-lab plot-soak`: the figure of a soak (`uuv-supervisor soak`): reads the soak folder's
//! `samples.csv` and writes `soak.png` beside it (resident memory, file descriptors, threads
//! and the runs' `/dev/shm` files of every process of the set against time).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use uuv_lab::figures::{self, SoakSeries};

/// Arguments of `uuv-lab plot-soak`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Soak folder (holds samples.csv; soak.png is written there).
    #[arg(long)]
    pub soak: PathBuf,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let csv = args.soak.join("samples.csv");
    let text =
        std::fs::read_to_string(&csv).with_context(|| format!("reading {}", csv.display()))?;
    let mut lines = text.lines();
    let header = lines.next().with_context(|| format!("{}: empty", csv.display()))?;
    anyhow::ensure!(
        header == "t_s,mission,checking,pid,role,rss_kib,fds,threads,shm_files",
        "{}: unexpected header {header:?} (not a soak's samples.csv)",
        csv.display()
    );
    let mut by: BTreeMap<(String, usize), Vec<(f64, f64)>> = BTreeMap::new();
    let mut shm: BTreeMap<u64, f64> = BTreeMap::new();
    for (i, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let bad = || format!("{} line {}: {l:?} is not a sample row", csv.display(), i + 2);
        anyhow::ensure!(f.len() == 9, "{}", bad());
        let num = |k: usize| f[k].parse::<f64>().ok().filter(|v| v.is_finite());
        let (Some(t), Some(rss), Some(fds), Some(threads), Some(files)) =
            (num(0), num(5), num(6), num(7), num(8))
        else {
            anyhow::bail!("{}", bad());
        };
        let role = f[4].to_string();
        by.entry((role.clone(), 0)).or_default().push((t, rss / 1024.0));
        by.entry((role.clone(), 1)).or_default().push((t, fds));
        by.entry((role, 2)).or_default().push((t, threads));
        shm.insert((t * 1000.0).round() as u64, files);
    }
    let mut series: Vec<SoakSeries> =
        by.into_iter().map(|((role, panel), points)| SoakSeries { role, panel, points }).collect();
    series.push(SoakSeries {
        role: "all".into(),
        panel: 3,
        points: shm.into_iter().map(|(t, v)| (t as f64 / 1000.0, v)).collect(),
    });
    let out = args.soak.join("soak.png");
    figures::soak_png(&out, &series, &format!("soak {}", args.soak.display()))?;
    println!("{}", out.display());
    Ok(())
}
