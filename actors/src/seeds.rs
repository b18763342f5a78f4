//! Seed streams: every episode's env seed derived from the run seed, so that runs reproduce,
//! restarted actors do not replay their predecessor's episodes, and evaluation seeds never
//! coincide with training seeds (training seeds have the top bit clear, evaluation seeds set).

/// SplitMix64: a well-mixed 64-bit hash of one word.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

const TOP_BIT: u64 = 1 << 63;

/// Seed of the RNG driving actor `actor_id` (its `incarnation`-th start) in a run of `run_seed`.
pub fn actor_rng_seed(run_seed: u64, actor_id: u32, incarnation: u32) -> u64 {
    splitmix64(run_seed ^ splitmix64(u64::from(actor_id) << 32 | u64::from(incarnation)))
}

/// Env seed of the `episode`-th training episode of that actor.
pub fn training_episode_seed(run_seed: u64, actor_id: u32, incarnation: u32, episode: u64) -> u64 {
    splitmix64(actor_rng_seed(run_seed, actor_id, incarnation) ^ splitmix64(episode)) & !TOP_BIT
}

/// Env seed of the `episode`-th test episode of every evaluation (the same test set each time).
pub fn evaluation_episode_seed(run_seed: u64, episode: u64) -> u64 {
    splitmix64(splitmix64(run_seed) ^ splitmix64(!episode)) | TOP_BIT
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn training_and_evaluation_seeds_are_disjoint_and_distinct() {
        let mut seen = HashSet::new();
        for actor in 0..4 {
            for inc in 0..3 {
                for ep in 0..200 {
                    let s = training_episode_seed(7, actor, inc, ep);
                    assert_eq!(s & TOP_BIT, 0);
                    assert!(seen.insert(s), "duplicate training seed");
                }
            }
        }
        for ep in 0..100 {
            let s = evaluation_episode_seed(7, ep);
            assert_ne!(s & TOP_BIT, 0);
            assert!(seen.insert(s));
        }
        assert_eq!(training_episode_seed(7, 1, 0, 5), training_episode_seed(7, 1, 0, 5));
        assert_ne!(training_episode_seed(7, 1, 0, 5), training_episode_seed(8, 1, 0, 5));
    }
}
