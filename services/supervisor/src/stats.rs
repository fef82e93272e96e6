//! Latency statistics of the summary: p50 / p99 / max over preallocated samples.

/// Samples of one stage, nanoseconds.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    values: Vec<u64>,
}

/// p50 / p99 / max of a stage, nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Percentiles {
    /// Number of samples.
    pub count: usize,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile (nearest rank).
    pub p99_ns: u64,
    /// Maximum.
    pub max_ns: u64,
}

impl Samples {
    /// Room for `n` samples without reallocating.
    pub fn with_capacity(n: usize) -> Self {
        Self { values: Vec::with_capacity(n) }
    }

    /// Adds a sample.
    pub fn push(&mut self, ns: u64) {
        self.values.push(ns);
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Percentiles (nearest rank); zeros when empty.
    pub fn percentiles(&self) -> Percentiles {
        if self.values.is_empty() {
            return Percentiles::default();
        }
        let mut v = self.values.clone();
        v.sort_unstable();
        let rank = |p: f64| {
            let r = (p * v.len() as f64).ceil() as usize;
            v[r.clamp(1, v.len()) - 1]
        };
        Percentiles {
            count: v.len(),
            p50_ns: rank(0.5),
            p99_ns: rank(0.99),
            max_ns: v[v.len() - 1],
        }
    }
}

/// Formats nanoseconds as microseconds with one decimal.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let mut s = Samples::with_capacity(100);
        for v in (1..=100).rev() {
            s.push(v * 10);
        }
        let p = s.percentiles();
        assert_eq!(p, Percentiles { count: 100, p50_ns: 500, p99_ns: 990, max_ns: 1000 });
        assert_eq!(Samples::default().percentiles(), Percentiles::default());
        let mut one = Samples::default();
        one.push(7);
        assert_eq!(one.percentiles().p99_ns, 7);
    }
}
