"""Seed streams, as `actors/src/seeds.rs` derives them: every episode's env seed from the run
seed, training seeds with the top bit clear and evaluation seeds with it set."""

MASK = 0xFFFFFFFFFFFFFFFF
TOP_BIT = 1 << 63


def splitmix64(z):
    z = (z + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def actor_rng_seed(run_seed, actor_id, incarnation):
    return splitmix64(run_seed ^ splitmix64((actor_id << 32) | incarnation))


def training_episode_seed(run_seed, actor_id, incarnation, episode):
    return splitmix64(actor_rng_seed(run_seed, actor_id, incarnation) ^ splitmix64(episode)) & ~TOP_BIT & MASK


def evaluation_episode_seed(run_seed, episode):
    return splitmix64(splitmix64(run_seed) ^ splitmix64(~episode & MASK)) | TOP_BIT
