"""The action stream of ``cocrit-env rollout --policy random``, re-derived in Python so that a
Python episode can replay a Rust one: rand 0.9's ``ChaCha8Rng::seed_from_u64(seed)`` (the seed
expanded by PCG32 into a ChaCha key, then the ChaCha keystream with 8 rounds, 32-bit words in
order) and ``random_range(-1.0..1.0)`` for f32 (23 random mantissa bits, in [0, 1), times 2,
minus 1). Written from the algorithms' definitions; exact, since every step is exact in f32."""

import numpy as np

MASK32 = 0xFFFFFFFF
MASK64 = 0xFFFFFFFFFFFFFFFF
PCG_MULTIPLIER = 6364136223846793005
PCG_INCREMENT = 11634580027462260723
CHACHA_CONSTANTS = (0x61707865, 0x3320646E, 0x79622D32, 0x6B206574)
CHACHA_DOUBLE_ROUNDS = 4


def _rotate_left(x: int, bits: int) -> int:
    return ((x << bits) | (x >> (32 - bits))) & MASK32


def _quarter_round(s: list[int], a: int, b: int, c: int, d: int) -> None:
    s[a] = (s[a] + s[b]) & MASK32
    s[d] = _rotate_left(s[d] ^ s[a], 16)
    s[c] = (s[c] + s[d]) & MASK32
    s[b] = _rotate_left(s[b] ^ s[c], 12)
    s[a] = (s[a] + s[b]) & MASK32
    s[d] = _rotate_left(s[d] ^ s[a], 8)
    s[c] = (s[c] + s[d]) & MASK32
    s[b] = _rotate_left(s[b] ^ s[c], 7)


def _key_from_u64(seed: int) -> list[int]:
    """rand_core's ``seed_from_u64``: eight PCG32 outputs, little-endian, as the 32-byte key."""
    state, key = seed, []
    for _ in range(8):
        state = (state * PCG_MULTIPLIER + PCG_INCREMENT) & MASK64
        xorshifted = (((state >> 18) ^ state) >> 27) & MASK32
        rotation = state >> 59
        key.append(((xorshifted >> rotation) | (xorshifted << (32 - rotation))) & MASK32)
    return key


class RustRandomActions:
    """Uniform actions in [-1, 1), one episode's stream from its seed."""

    def __init__(self, seed: int):
        self._key = _key_from_u64(seed)
        self._block_counter = 0
        self._words: list[int] = []

    def _next_block(self) -> list[int]:
        counter = self._block_counter
        self._block_counter += 1
        initial = [*CHACHA_CONSTANTS, *self._key, counter & MASK32, counter >> 32, 0, 0]
        s = list(initial)
        for _ in range(CHACHA_DOUBLE_ROUNDS):
            _quarter_round(s, 0, 4, 8, 12)
            _quarter_round(s, 1, 5, 9, 13)
            _quarter_round(s, 2, 6, 10, 14)
            _quarter_round(s, 3, 7, 11, 15)
            _quarter_round(s, 0, 5, 10, 15)
            _quarter_round(s, 1, 6, 11, 12)
            _quarter_round(s, 2, 7, 8, 13)
            _quarter_round(s, 3, 4, 9, 14)
        return [(word + start) & MASK32 for word, start in zip(s, initial)]

    def _next_u32(self) -> int:
        if not self._words:
            self._words = self._next_block()[::-1]
        return self._words.pop()

    def action(self, act_dim: int) -> np.ndarray:
        """The next action: ``act_dim`` components, each drawn as rand draws an f32 in [-1, 1)."""
        return np.array([(self._next_u32() >> 9) / 2**23 * 2.0 - 1.0 for _ in range(act_dim)], dtype=np.float32)
