//! The step outputs of every registered env, pinned: each env runs a fixed stream of actions
//! from fixed seeds and the bits of every observation, reward, ending and reward term are
//! hashed. A change of the physics or the bookkeeping that moves any number by one bit changes
//! the hash; a restructuring must leave all of them as recorded here.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Steps per env: long enough that the walkers fall and reset, the Kuka moves its block and the
/// pendulums' carts reach their limits.
const STEPS: usize = 300;
/// The first episode's reset seed; episode k resets with seed `FIRST_SEED + k`.
const FIRST_SEED: u64 = 11;
/// The action stream's seed.
const ACTION_SEED: u64 = 5;

/// The hashes recorded before the Bullet layer moved into `envs/src/bullet/` (issue 31, item 3).
const RECORDED: [(&str, u64); 7] = [
    ("inverted_pendulum_swingup", 0xbe7039ba702a81a1),
    ("inverted_double_pendulum", 0x92f010687541a870),
    ("hopper", 0x04d9bce65209ec23),
    ("walker2d", 0xce1d3fd9bbfb8356),
    ("half_cheetah", 0xb3422a0f75a24363),
    ("ant", 0x9b2845fd76b47594),
    ("kuka", 0xf7957fba1355cf53),
];

/// FNV-1a, 64 bits: a hash fixed by its definition, the same on every machine and toolchain.
struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    fn write(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            self.0 = (self.0 ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
        }
    }

    fn write_f32s(&mut self, values: &[f32]) {
        for value in values {
            self.write(&value.to_bits().to_le_bytes());
        }
    }
}

/// The hash of `STEPS` steps of env `name` under actions U(−1.2, 1.2) (some beyond the action
/// range, which every env clips), resetting whenever an episode ends.
fn step_checksum(name: &str) -> u64 {
    let mut env = cocrit_envs::make(name).expect("a registered env");
    let spec = env.spec();
    let mut rng = ChaCha8Rng::seed_from_u64(ACTION_SEED);
    let mut obs = vec![0.0; spec.obs_dim];
    let mut action = vec![0.0; spec.act_dim];
    let mut hash = Fnv1a::new();
    let mut seed = FIRST_SEED;
    env.reset(seed, &mut obs).expect("resets");
    hash.write_f32s(&obs);
    for _ in 0..STEPS {
        action.iter_mut().for_each(|a| *a = rng.random_range(-1.2..1.2));
        let outcome = env.step(&action, &mut obs).expect("steps");
        hash.write_f32s(&obs);
        hash.write_f32s(&[outcome.reward]);
        hash.write(&[u8::from(outcome.terminated), u8::from(outcome.truncated), u8::from(env.blew_up())]);
        for (term, value) in env.reward_components() {
            hash.write(term.as_bytes());
            hash.write_f32s(&[*value]);
        }
        if outcome.terminated || outcome.truncated {
            seed += 1;
            env.reset(seed, &mut obs).expect("resets");
            hash.write_f32s(&obs);
        }
    }
    hash.0
}

#[test]
fn every_env_steps_exactly_as_recorded() {
    let names: Vec<&str> = RECORDED.iter().map(|(name, _)| *name).collect();
    let mut registered = cocrit_envs::names().to_vec();
    registered.sort_unstable();
    let mut pinned = names.clone();
    pinned.sort_unstable();
    assert_eq!(pinned, registered, "every registered env is pinned here");
    let measured: Vec<(&str, u64)> = names.iter().map(|&name| (name, step_checksum(name))).collect();
    for (name, hash) in &measured {
        println!("(\"{name}\", {hash:#018x}),");
    }
    assert_eq!(measured, RECORDED.to_vec(), "step outputs moved");
}
