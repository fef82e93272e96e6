//! Map seeds: the one place that says which seeds of
//! [`uuv_sonar::scenario::learning_map`] are for learning and which are for evaluation.
//!
//! Evaluation maps use seeds `EVAL_SEED_START..EVAL_SEED_END` (the statistical experiment
//! takes `0..maps` for every obstacle count); learning maps (dataset generation) use seeds from
//! `LEARNING_SEED_START` up, laid out by [`learning_seed`]. The two ranges never overlap, so no
//! evaluation map is ever seen in training.

/// First evaluation seed.
pub const EVAL_SEED_START: u64 = 0;
/// One past the last evaluation seed.
pub const EVAL_SEED_END: u64 = 1_000_000;
/// First learning seed.
pub const LEARNING_SEED_START: u64 = 1_000_000;
/// Learning maps reserved per (generator seed, round): the episode index must stay below it.
pub const LEARNING_EPISODES_PER_ROUND: u64 = 1_000_000;
/// DAgger rounds reserved per generator seed.
pub const LEARNING_ROUNDS_PER_SEED: u64 = 1_000;
/// Largest generator seed accepted by [`learning_seed`] (keeps the layout inside `u64`).
pub const MAX_GENERATOR_SEED: u64 = 1_000_000;

/// The evaluation seed of map `index` (`index < EVAL_SEED_END - EVAL_SEED_START`).
pub fn eval_seed(index: u64) -> Option<u64> {
    let s = EVAL_SEED_START.checked_add(index)?;
    (s < EVAL_SEED_END).then_some(s)
}

/// The learning-map seed of `episode` in DAgger `round` of a dataset generated with
/// `generator_seed`; `None` when any index is outside its reserved range.
///
/// Layout: `LEARNING_SEED_START + ((generator_seed * LEARNING_ROUNDS_PER_SEED + round) *
/// LEARNING_EPISODES_PER_ROUND) + episode`.
pub fn learning_seed(generator_seed: u64, round: u64, episode: u64) -> Option<u64> {
    if generator_seed > MAX_GENERATOR_SEED
        || round >= LEARNING_ROUNDS_PER_SEED
        || episode >= LEARNING_EPISODES_PER_ROUND
    {
        return None;
    }
    let block = generator_seed
        .checked_mul(LEARNING_ROUNDS_PER_SEED)?
        .checked_add(round)?
        .checked_mul(LEARNING_EPISODES_PER_ROUND)?;
    LEARNING_SEED_START.checked_add(block)?.checked_add(episode)
}

/// Generator seed whose learning maps are reserved for tuning the classical planners
/// (`uuv-lab eval --tuning-maps`, docs/baselines.md): tuning map `i` is episode `i` of its
/// round 0. Datasets use small generator seeds; this is the largest one accepted.
pub const TUNING_GENERATOR_SEED: u64 = MAX_GENERATOR_SEED;

/// The seed of tuning map `index` (a learning seed, never an evaluation seed).
pub fn tuning_seed(index: u64) -> Option<u64> {
    learning_seed(TUNING_GENERATOR_SEED, 0, index)
}

/// Whether `seed` lies in the evaluation range.
pub fn is_eval_seed(seed: u64) -> bool {
    (EVAL_SEED_START..EVAL_SEED_END).contains(&seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_and_eval_seeds_never_overlap() {
        const { assert!(EVAL_SEED_END <= LEARNING_SEED_START) };
        // Corners and a sweep of the learning layout all land outside the eval range.
        for g in [0, 1, 7, 12345, MAX_GENERATOR_SEED] {
            for r in [0, 1, 2, LEARNING_ROUNDS_PER_SEED - 1] {
                for e in [0, 1, 999, LEARNING_EPISODES_PER_ROUND - 1] {
                    let s = learning_seed(g, r, e).expect("in range");
                    assert!(!is_eval_seed(s), "learning seed {s} is an eval seed");
                    assert!(s >= LEARNING_SEED_START);
                }
            }
        }
        for i in [0, 1, 299, 999_999] {
            let s = eval_seed(i).expect("in range");
            assert!(is_eval_seed(s) && s < LEARNING_SEED_START);
        }
        assert_eq!(eval_seed(EVAL_SEED_END - EVAL_SEED_START), None);
        for i in [0, 1, 59, LEARNING_EPISODES_PER_ROUND - 1] {
            let s = tuning_seed(i).expect("in range");
            assert!(!is_eval_seed(s) && s >= LEARNING_SEED_START, "tuning seed {s}");
        }
        assert_eq!(tuning_seed(LEARNING_EPISODES_PER_ROUND), None);
    }

    #[test]
    fn learning_seeds_are_distinct_across_rounds_and_generators() {
        let a = learning_seed(0, 0, LEARNING_EPISODES_PER_ROUND - 1).unwrap();
        let b = learning_seed(0, 1, 0).unwrap();
        assert_eq!(a + 1, b);
        let c = learning_seed(0, LEARNING_ROUNDS_PER_SEED - 1, LEARNING_EPISODES_PER_ROUND - 1);
        let d = learning_seed(1, 0, 0).unwrap();
        assert_eq!(c.unwrap() + 1, d);
        assert_eq!(learning_seed(0, LEARNING_ROUNDS_PER_SEED, 0), None);
        assert_eq!(learning_seed(0, 0, LEARNING_EPISODES_PER_ROUND), None);
        assert_eq!(learning_seed(MAX_GENERATOR_SEED + 1, 0, 0), None);
        assert_eq!(learning_seed(0, 0, 0), Some(LEARNING_SEED_START));
    }
}
