//! Each algorithm's own settings, chosen by `run.algo`: the run config carries the algorithm's
//! section as TOML (`protocol` does not know its fields); here it is read into the algorithm's
//! config struct (`<algo>/config.rs`: its fields, defaults and checks), and turned into what the
//! rest of the run needs of it: the complete section config.toml records and `[acting]`, what
//! the actors need.

use super::a2c::config::A2cConfig;
use super::d4pg::config::D4pgConfig;
use super::ddpg::config::DdpgConfig;
use super::ppo::config::PpoConfig;
use super::sac::config::SacConfig;
use super::td3::config::Td3Config;
use cocrit_protocol::{ActingSection, Algo, ConfigError, RunConfig};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// The chosen algorithm's settings, every field set (the defaults where the section is silent).
#[derive(Debug, Clone, PartialEq)]
pub enum AlgorithmSettings {
    /// DDPG and its three variants (`[ddpg]`).
    Ddpg(DdpgConfig),
    Td3(Td3Config),
    Sac(SacConfig),
    D4pg(D4pgConfig),
    A2c(A2cConfig),
    Ppo(PpoConfig),
}

impl AlgorithmSettings {
    /// The settings of `config.run.algo` from its section, checked.
    pub fn of(config: &RunConfig) -> Result<Self, ConfigError> {
        let section = config.run.algo.section();
        let table = &config.algorithm;
        let settings = match config.run.algo {
            Algo::Ddpg | Algo::DdpgC | Algo::DdpgOs | Algo::DdpgCos => Self::Ddpg(parse(section, table)?),
            Algo::Td3 => Self::Td3(parse(section, table)?),
            Algo::Sac => Self::Sac(parse(section, table)?),
            Algo::D4pg => Self::D4pg(parse(section, table)?),
            Algo::A2c => Self::A2c(parse(section, table)?),
            Algo::Ppo => Self::Ppo(parse(section, table)?),
        };
        settings.validate()?;
        Ok(settings)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        match self {
            Self::Ddpg(c) => c.validate(),
            Self::Td3(c) => c.validate(),
            Self::Sac(c) => c.validate(),
            Self::D4pg(c) => c.validate(),
            Self::A2c(c) => c.validate(),
            Self::Ppo(c) => c.validate(),
        }
    }

    /// The section with every field, as config.toml records it.
    pub fn to_section(&self) -> toml::Table {
        match self {
            Self::Ddpg(c) => table(c),
            Self::Td3(c) => table(c),
            Self::Sac(c) => table(c),
            Self::D4pg(c) => table(c),
            Self::A2c(c) => table(c),
            Self::Ppo(c) => table(c),
        }
    }

    /// What the actors need of the algorithm: D4PG's N-step rows, the on-policy segments and
    /// their allowed lag, SAC's log std clamp.
    pub fn acting(&self) -> ActingSection {
        let single = ActingSection::SINGLE_STEPS;
        match self {
            Self::Ddpg(_) | Self::Td3(_) => single,
            Self::Sac(c) => ActingSection { log_std_min: c.log_std_min, log_std_max: c.log_std_max, ..single },
            Self::D4pg(c) => ActingSection { n_step: c.n_step, ..single },
            Self::A2c(c) => ActingSection { segment_steps: c.segment_steps, max_policy_lag: c.max_policy_lag, ..single },
            Self::Ppo(c) => ActingSection { segment_steps: c.segment_steps, max_policy_lag: c.max_policy_lag, ..single },
        }
    }

    /// Env steps between the algorithm's refreshes over the whole replay buffer: the compatible
    /// critic's baseline (`[ddpg]` `baseline_every`); None for the algorithms with no such work.
    pub fn refresh_every(&self) -> Option<u64> {
        match self {
            Self::Ddpg(c) => Some(c.baseline_every),
            _ => None,
        }
    }

    /// GAE's lambda, for the on-policy algorithms.
    pub fn gae_lambda(&self) -> Option<f64> {
        match self {
            Self::A2c(c) => Some(c.gae_lambda),
            Self::Ppo(c) => Some(c.gae_lambda),
            _ => None,
        }
    }
}

/// The run config as the launcher writes it into the run dir: the algorithm's section complete
/// and checked, `[acting]` computed from it. A config that sets `[acting]` itself is refused.
pub fn resolve(mut config: RunConfig) -> Result<RunConfig, ConfigError> {
    if config.acting.is_some() {
        return Err(ConfigError::Unknown {
            field: "acting",
            message: format!("[acting] is computed from the algorithm's settings and cannot be set: remove it and set [{}] instead", config.run.algo.section()),
        });
    }
    let settings = AlgorithmSettings::of(&config)?;
    config.algorithm = settings.to_section();
    config.acting = Some(settings.acting());
    config.validate()?;
    Ok(config)
}

fn parse<T: DeserializeOwned>(section: &'static str, table: &toml::Table) -> Result<T, ConfigError> {
    toml::Value::Table(table.clone()).try_into().map_err(|e| ConfigError::Unknown { field: section, message: format!("[{section}]: {e}") })
}

fn table<T: Serialize>(settings: &T) -> toml::Table {
    toml::Table::try_from(settings).expect("an algorithm's settings serialize as a TOML table")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::sac::config::EntropyTarget;

    fn config(text: &str) -> RunConfig {
        RunConfig::from_toml(text, "test").unwrap()
    }

    #[test]
    fn a_silent_section_takes_the_algorithms_defaults_and_the_resolved_config_records_them() {
        let resolved = resolve(config("[run]\nalgo = \"td3\"\n")).unwrap();
        assert_eq!(AlgorithmSettings::of(&resolved).unwrap(), AlgorithmSettings::Td3(Td3Config::default()));
        let text = resolved.to_toml();
        assert!(text.contains("[td3]") && text.contains("policy_delay = 2") && text.contains("[acting]"), "{text}");
        assert_eq!(RunConfig::from_toml(&text, "x").unwrap(), resolved, "config.toml reads back the same");
        assert!(resolve(resolved.clone()).unwrap_err().to_string().contains("[acting] is computed"), "a resolved config is not resolved again");
    }

    #[test]
    fn each_algorithm_reads_its_own_fields_and_tells_the_actors_what_they_need() {
        let sac = config("[run]\nalgo = \"sac\"\n[sac]\ntarget_entropy = -1.5\nlog_std_min = -5.0\n");
        let AlgorithmSettings::Sac(s) = AlgorithmSettings::of(&sac).unwrap() else { panic!("sac") };
        assert_eq!((s.target_entropy, s.target_entropy_for(6), s.initial_alpha), (EntropyTarget::Nats(-1.5), -1.5, 1.0));
        assert_eq!(AlgorithmSettings::Sac(s).acting(), ActingSection { log_std_min: -5.0, ..ActingSection::SINGLE_STEPS });
        let auto = config("[run]\nalgo = \"sac\"\n[sac]\ntarget_entropy = \"auto\"\n");
        let AlgorithmSettings::Sac(s) = AlgorithmSettings::of(&auto).unwrap() else { panic!("sac") };
        assert_eq!(s.target_entropy_for(6), -6.0);
        let d4pg = AlgorithmSettings::of(&config("[run]\nalgo = \"d4pg\"\n")).unwrap();
        assert_eq!((d4pg.acting().n_step, d4pg.acting().segment_steps), (5, 0));
        let ppo = AlgorithmSettings::of(&config("[run]\nalgo = \"ppo\"\n[ppo]\nsegment_steps = 512\nmax_policy_lag = 1\n")).unwrap();
        assert_eq!((ppo.acting().on_policy_segments(), ppo.gae_lambda()), (Some((512, 1)), Some(0.95)));
        let a2c = AlgorithmSettings::of(&config("[run]\nalgo = \"a2c\"\n")).unwrap();
        assert_eq!(a2c.acting().on_policy_segments(), Some((5, 0)));
        let cos = AlgorithmSettings::of(&config("[ddpg]\ncompat_lambda = 0.4\nbaseline_every = 500\n")).unwrap();
        assert_eq!((cos.refresh_every(), cos.acting()), (Some(500), ActingSection::SINGLE_STEPS));
        assert_eq!(AlgorithmSettings::of(&config("[run]\nalgo = \"td3\"\n")).unwrap().refresh_every(), None);
    }

    #[test]
    fn unknown_fields_wrong_types_and_out_of_range_values_are_refused_with_the_field_named() {
        for (text, needle) in [
            ("[run]\nalgo = \"td3\"\n[td3]\ndelay = 2\n", "policy_delay"),
            ("[run]\nalgo = \"sac\"\n[sac]\ntarget_entropy = \"high\"\n", "target_entropy"),
            ("[run]\nalgo = \"ppo\"\n[ppo]\nclip = 0.1\n", "clip_range"),
            ("[ddpg]\nenergy_reduction = \"max\"\n", "elementwise"),
            ("[run]\nalgo = \"td3\"\n[td3]\npolicy_delay = 0\n", "td3.policy_delay"),
            ("[run]\nalgo = \"sac\"\n[sac]\nlog_std_min = 3.0\n", "below sac.log_std_max"),
            ("[run]\nalgo = \"d4pg\"\n[d4pg]\nv_min = 100.0\n", "d4pg.v_min"),
            ("[run]\nalgo = \"d4pg\"\n[d4pg]\nn_step = 0\n", "d4pg.n_step"),
            ("[run]\nalgo = \"ppo\"\n[ppo]\nclip_range = 0.0\n", "ppo.clip_range"),
            ("[run]\nalgo = \"ppo\"\n[ppo]\nminibatch_size = 0\n", "ppo.minibatch_size"),
            ("[run]\nalgo = \"a2c\"\n[a2c]\ngae_lambda = 1.5\n", "a2c.gae_lambda"),
            ("[run]\nalgo = \"a2c\"\n[a2c]\nsegment_steps = 0\n", "a2c.segment_steps"),
            ("[ddpg]\ncompat_lambda = 1.2\n", "ddpg.compat_lambda"),
        ] {
            let e = resolve(config(text)).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }
}
