//! Seeded random streams, one per purpose, derived from a key with a stable
//! mixer (SplitMix64), so that adding a draw to one purpose never shifts another
//! and no code reaches for a global generator.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a stream is for; the discriminant is part of the derivation and must not change.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Purpose {
    /// The task frame of an episode (T or NP).
    Frame = 1,
    /// The local initial state of the scene.
    Scene = 2,
    /// Depth noise of the cameras.
    Sensor = 3,
    /// Randomness of an expert or a random policy.
    Expert = 4,
    /// Network initialisation and minibatches.
    Training = 5,
    // 6 was one sampling stream per evaluation, retired for `Sampling`.
    /// A policy's sampling noise for one plan of an episode ([`plan_stream`]).
    Sampling = 7,
    /// Where a task's arms start at the object (`tasks::Start::Object`).
    Start = 8,
}

/// SplitMix64's finaliser: a bijective, well-mixed map on u64.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The stream for `purpose` of the item `key` (an episode seed, a cell hash).
pub fn stream(key: u64, purpose: Purpose) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(mix(key) ^ (purpose as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)))
}

/// The sampling noise of plan `plan` (0, 1, …) of the episode seeded `episode_seed`:
/// an episode draws the same noise whether it runs alone or batched with others,
/// and whatever ran before it.
pub fn plan_stream(episode_seed: u64, plan: usize) -> ChaCha8Rng {
    stream(mix(episode_seed).wrapping_add(plan as u64), Purpose::Sampling)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: u64 = stream(7, Purpose::Scene).r#gen();
        assert_eq!(a, stream(7, Purpose::Scene).r#gen::<u64>());
        assert_ne!(a, stream(7, Purpose::Sensor).r#gen::<u64>());
        assert_ne!(a, stream(8, Purpose::Scene).r#gen::<u64>());
    }
}
