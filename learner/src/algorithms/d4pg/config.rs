//! `[d4pg]`: D4PG's own settings (Barth-Maron et al. 2018: 51 atoms, N = 5; the exploration is
//! `[actor]`'s Gaussian noise, the rest the shared `[learner]` settings). N reaches the actors'
//! N-step adder through `[acting]`.

use cocrit_protocol::config::check;
use cocrit_protocol::messages::TransitionRow;
use cocrit_protocol::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct D4pgConfig {
    /// Env steps each transition row spans (the actors' N-step adder). Default 5.
    pub n_step: u32,
    /// Atoms of the categorical critic, evenly spaced on [v_min, v_max]. Default 51.
    pub atoms: usize,
    /// The support's bounds: returns beyond them count as at them. Set them per env to cover
    /// its discounted returns (rewards / (1 - gamma) at most: 20 per unit of reward at gamma
    /// 0.95). Default -100 and 100 (our envs' discounted returns at gamma 0.95 stay within
    /// them; the paper's suite used -150 and 150).
    pub v_min: f64,
    pub v_max: f64,
}

impl Default for D4pgConfig {
    fn default() -> Self {
        Self { n_step: 5, atoms: 51, v_min: -100.0, v_max: 100.0 }
    }
}

impl D4pgConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("d4pg.n_step", self.n_step as f64, (1..=TransitionRow::MAX_STEPS).contains(&self.n_step), "an integer in 1..=100")?;
        check("d4pg.atoms", self.atoms as f64, (2..=1001).contains(&self.atoms), "an integer in 2..=1001")?;
        check("d4pg.v_min", self.v_min, self.v_min.is_finite() && self.v_min < self.v_max, "a finite number below d4pg.v_max")?;
        check("d4pg.v_max", self.v_max, self.v_max.is_finite(), "a finite number")
    }
}
