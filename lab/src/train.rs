//! Training driver: the paper's recipe (Section 4.1) over the CNN engine's trainer.
//!
//! Placeholder until the engine's `Trainer` lands; the sampler and the loss log are final.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// One row of the loss log (`loss.csv`): written every `test_every` iterations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossRow {
    /// Iterations completed when the row was written (0 = before the first update).
    pub iteration: u64,
    /// Mean training-batch MSE over the iterations since the previous row (normalised
    /// targets, dropout active); NaN on the row of iteration 0.
    pub train_mse: f64,
    /// MSE on the whole test split (normalised targets, no dropout).
    pub test_mse: f64,
    /// Wall-clock seconds of training so far, summed over resumed runs.
    pub elapsed_s: f64,
}

/// Header line of the loss log.
pub const LOSS_CSV_HEADER: &str = "iteration,train_mse,test_mse,elapsed_s";

/// Writes the loss log as CSV (header + one line per row).
pub fn write_loss_csv(rows: &[LossRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "{LOSS_CSV_HEADER}")?;
    for r in rows {
        writeln!(f, "{},{:e},{:e},{:.3}", r.iteration, r.train_mse, r.test_mse, r.elapsed_s)?;
    }
    f.flush()
}

/// Reads a loss log written by [`write_loss_csv`].
pub fn read_loss_csv(path: &Path) -> Result<Vec<LossRow>, TrainError> {
    let bad = |line: usize, what: &str| TrainError::LossLog {
        path: path.to_path_buf(),
        line,
        reason: what.to_string(),
    };
    let f = std::fs::File::open(path)
        .map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
    let mut rows = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
        if i == 0 {
            if line.trim() != LOSS_CSV_HEADER {
                return Err(bad(1, "header is not `iteration,train_mse,test_mse,elapsed_s`"));
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 4 {
            return Err(bad(i + 1, "expected 4 fields"));
        }
        let num = |s: &str, name: &str| -> Result<f64, TrainError> {
            s.trim()
                .parse::<f64>()
                .map_err(|_| bad(i + 1, &format!("field `{name}` is not a number")))
        };
        rows.push(LossRow {
            iteration: f[0]
                .trim()
                .parse()
                .map_err(|_| bad(i + 1, "field `iteration` is not an integer"))?,
            train_mse: num(f[1], "train_mse")?,
            test_mse: num(f[2], "test_mse")?,
            elapsed_s: num(f[3], "elapsed_s")?,
        });
    }
    Ok(rows)
}

/// Splits `n` sample indices into (train, test) with a seeded shuffle; `test_count` samples
/// go to the test split (clamped so that at least one sample stays for training).
pub fn split_indices(n: usize, test_count: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(0x5917);
    idx.shuffle(&mut rng);
    let test_count = test_count.min(n.saturating_sub(1));
    let test = idx[..test_count].to_vec();
    let mut train = idx[test_count..].to_vec();
    let mut test_sorted = test;
    train.sort_unstable();
    test_sorted.sort_unstable();
    (train, test_sorted)
}

/// Mini-batch sampler without replacement: the training split is visited in epochs, each a
/// fresh permutation drawn from `(seed, epoch)`. The batch of iteration `i` is a pure function
/// of `(seed, i)`, so a resumed run draws exactly the batches the uninterrupted run would have.
#[derive(Debug, Clone)]
pub struct BatchSampler {
    n: usize,
    batch: usize,
    seed: u64,
    epoch: u64,
    perm: Vec<usize>,
}

impl BatchSampler {
    /// A sampler over `n` training positions (`0..n`), `batch` per iteration.
    pub fn new(n: usize, batch: usize, seed: u64) -> Self {
        assert!(n > 0 && batch > 0, "sampler needs samples and a batch size");
        let mut s = BatchSampler { n, batch, seed, epoch: u64::MAX, perm: Vec::new() };
        s.load_epoch(0);
        s
    }

    fn load_epoch(&mut self, epoch: u64) {
        if self.epoch == epoch {
            return;
        }
        self.perm.clear();
        self.perm.extend(0..self.n);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(epoch.wrapping_add(1));
        self.perm.shuffle(&mut rng);
        self.epoch = epoch;
    }

    /// Fills `out` with the positions of iteration `iteration`'s batch.
    pub fn batch(&mut self, iteration: u64, out: &mut Vec<usize>) {
        out.clear();
        let start = iteration * self.batch as u64;
        for p in start..start + self.batch as u64 {
            let epoch = p / self.n as u64;
            self.load_epoch(epoch);
            out.push(self.perm[(p % self.n as u64) as usize]);
        }
    }
}

/// Errors of the training driver.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A loss log could not be parsed.
    #[error("{path}, line {line}: {reason}")]
    LossLog {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_disjoint_complete_and_seeded() {
        let (tr, te) = split_indices(100, 10, 7);
        assert_eq!((tr.len(), te.len()), (90, 10));
        let mut all: Vec<usize> = tr.iter().chain(te.iter()).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..100).collect::<Vec<_>>());
        assert_eq!(split_indices(100, 10, 7), (tr.clone(), te.clone()));
        assert_ne!(split_indices(100, 10, 8).1, te);
        assert_eq!(split_indices(3, 10, 1).0.len(), 1);
    }

    #[test]
    fn sampler_covers_each_epoch_once_and_is_a_function_of_the_iteration() {
        let mut s = BatchSampler::new(10, 4, 3);
        let mut seen = Vec::new();
        let mut b = Vec::new();
        // iterations 0..5 cover positions 0..20 = two full epochs
        for it in 0..5 {
            s.batch(it, &mut b);
            assert_eq!(b.len(), 4);
            seen.extend_from_slice(&b);
        }
        let mut e0 = seen[..10].to_vec();
        e0.sort_unstable();
        assert_eq!(e0, (0..10).collect::<Vec<_>>());
        let mut e1 = seen[10..].to_vec();
        e1.sort_unstable();
        assert_eq!(e1, (0..10).collect::<Vec<_>>());
        assert_ne!(seen[..10], seen[10..], "epochs should be reshuffled");
        // a fresh sampler asked for iteration 3 directly gives the same batch
        let mut fresh = BatchSampler::new(10, 4, 3);
        fresh.batch(3, &mut b);
        assert_eq!(b, seen[12..16].to_vec());
    }

    #[test]
    fn loss_csv_round_trips_and_rejects_garbage() {
        let dir = std::env::temp_dir().join(format!("uuv-train-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("loss.csv");
        let rows = vec![
            LossRow { iteration: 0, train_mse: f64::NAN, test_mse: 0.25, elapsed_s: 0.0 },
            LossRow { iteration: 20, train_mse: 0.125, test_mse: 0.0625, elapsed_s: 1.5 },
        ];
        write_loss_csv(&rows, &p).unwrap();
        let back = read_loss_csv(&p).unwrap();
        assert_eq!(back.len(), 2);
        assert!(back[0].train_mse.is_nan());
        assert_eq!(back[1], rows[1]);
        std::fs::write(&p, "iteration,train_mse,test_mse,elapsed_s\n20,x,1,2\n").unwrap();
        let e = read_loss_csv(&p).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("train_mse"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
