//! The restart rule of every process cocrit supervises: the launcher's learner, actors,
//! evaluator and gateway, and a remote host's actors. A process that dies is started again,
//! unless it keeps dying right after its start, which no restart mends: then its supervisor
//! gives up. Only the rule lives here; starting, stopping and the error message are the
//! supervisor's.

use std::collections::HashMap;
use std::hash::Hash;
use std::time::Duration;

/// A process that lived shorter than this died right after its start.
pub const EARLY_DEATH: Duration = Duration::from_secs(3);
/// Early deaths in a row after which a process is not started again.
pub const MAX_EARLY_DEATHS: u32 = 5;
/// The exit status of a process that stopped for a reason no restart mends (a config that does
/// not match the run's checkpoint, no checkpoint to resume, no GPU for `learner.device =
/// "cuda"`, a full disk): its supervisor stops the run with the cause instead of starting it
/// again. The launcher exits with it too when it refuses a run.
pub const EXIT_REFUSED: i32 = 2;

/// What to do with a process that died.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Start it again.
    Restart,
    /// It died [`MAX_EARLY_DEATHS`] times in a row right after its start: stop.
    GiveUp,
}

/// Each process's early deaths in a row, keyed by whatever names a process to its supervisor
/// (a role, an actor id).
#[derive(Debug)]
pub struct RestartRule<P> {
    early_deaths: HashMap<P, u32>,
}

impl<P> Default for RestartRule<P> {
    fn default() -> Self {
        Self { early_deaths: HashMap::new() }
    }
}

impl<P: Eq + Hash> RestartRule<P> {
    /// Judges a death of `process` after it `lived` this long: an early death adds to its run
    /// of early deaths, a later one ends the run.
    pub fn judge(&mut self, process: P, lived: Duration) -> Verdict {
        let early = self.early_deaths.entry(process).or_insert(0);
        *early = if lived < EARLY_DEATH { *early + 1 } else { 0 };
        if *early >= MAX_EARLY_DEATHS { Verdict::GiveUp } else { Verdict::Restart }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EARLY: Duration = Duration::from_millis(100);
    const LATE: Duration = Duration::from_secs(60);

    fn verdicts(rule: &mut RestartRule<&'static str>, process: &'static str, lives: &[Duration]) -> Vec<Verdict> {
        lives.iter().map(|&lived| rule.judge(process, lived)).collect()
    }

    #[test]
    fn the_fifth_early_death_in_a_row_gives_up() {
        let mut rule = RestartRule::default();
        let got = verdicts(&mut rule, "actor", &[EARLY; 5]);
        assert_eq!(got, [Verdict::Restart, Verdict::Restart, Verdict::Restart, Verdict::Restart, Verdict::GiveUp]);
    }

    #[test]
    fn a_process_that_lived_past_the_threshold_starts_its_count_again() {
        let mut rule = RestartRule::default();
        // Four early deaths, one after a long life, then four early again: never five in a row.
        let lives = [[EARLY; 4].as_slice(), &[LATE], &[EARLY; 4]].concat();
        assert!(verdicts(&mut rule, "actor", &lives).iter().all(|&v| v == Verdict::Restart));
        assert_eq!(rule.judge("actor", EARLY), Verdict::GiveUp, "the fifth early death since the long life");
    }

    #[test]
    fn the_threshold_itself_counts_as_a_life_not_an_early_death() {
        let mut rule = RestartRule::default();
        let just_short = EARLY_DEATH - Duration::from_nanos(1);
        assert_eq!(verdicts(&mut rule, "learner", &[just_short; 4]), [Verdict::Restart; 4]);
        assert_eq!(rule.judge("learner", EARLY_DEATH), Verdict::Restart, "exactly EARLY_DEATH ends the run of early deaths");
        assert_eq!(verdicts(&mut rule, "learner", &[just_short; 5]).last(), Some(&Verdict::GiveUp), "five more to give up");
    }

    #[test]
    fn each_process_has_its_own_count() {
        let mut rule = RestartRule::default();
        assert_eq!(verdicts(&mut rule, "actor-0", &[EARLY; 4]), [Verdict::Restart; 4]);
        assert_eq!(verdicts(&mut rule, "actor-1", &[EARLY; 4]), [Verdict::Restart; 4]);
        assert_eq!(rule.judge("actor-1", EARLY), Verdict::GiveUp);
        assert_eq!(rule.judge("actor-0", LATE), Verdict::Restart, "actor-1's deaths are not actor-0's");
    }
}
