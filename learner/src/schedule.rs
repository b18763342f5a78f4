//! "Every K env steps" schedules of the learner loop (logging, checkpoints, the compatible
//! critic's baseline): when a periodic job is next due, checkpointed as that one number.

/// A periodic job: due once the run's env steps reach `next_at`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    pub every: u64,
    pub next_at: u64,
}

impl Schedule {
    /// A job every `every` env steps (at least 1), first due at `next_at`.
    pub fn new(every: u64, next_at: u64) -> Self {
        Self { every: every.max(1), next_at }
    }

    pub fn due(&self, env_steps: u64) -> bool {
        env_steps >= self.next_at
    }

    /// Next due at the first multiple of `every` after `env_steps` (a late job does not run
    /// twice to catch up).
    pub fn advance_aligned(&mut self, env_steps: u64) {
        self.next_at = (env_steps / self.every + 1) * self.every;
    }

    /// Next due `wait` env steps after `env_steps`.
    pub fn advance_by(&mut self, env_steps: u64, wait: u64) {
        self.next_at = env_steps + wait;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_schedules_skip_to_the_next_multiple_and_relative_ones_count_from_now() {
        let mut s = Schedule::new(1000, 1000);
        assert!(!s.due(999) && s.due(1000));
        s.advance_aligned(1016);
        assert_eq!(s.next_at, 2000);
        s.advance_aligned(4500);
        assert_eq!(s.next_at, 5000, "a late job runs once, at the next multiple");
        s.advance_by(4500, 1);
        assert_eq!(s.next_at, 4501);
        assert_eq!(Schedule::new(0, 0).every, 1, "never a division by zero");
    }
}
