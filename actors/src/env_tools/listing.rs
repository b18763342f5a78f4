//! `deploy/env.sh list`: every registered environment with its observation and action sizes and
//! its time limit.

use std::fmt::Write;

/// The table of every registry name, one row per env, as plain aligned text.
pub fn env_table() -> anyhow::Result<String> {
    let mut table = format!("{:<28} {:>7} {:>7} {:>10}\n", "env", "obs", "action", "max_steps");
    for &name in cocrit_envs::names() {
        let spec = cocrit_envs::spec(name)?;
        writeln!(table, "{:<28} {:>7} {:>7} {:>10}", name, spec.obs_dim, spec.act_dim, spec.max_episode_steps)?;
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_every_registry_name_with_its_sizes() {
        let table = env_table().expect("table");
        for &name in cocrit_envs::names() {
            let spec = cocrit_envs::spec(name).expect("registered");
            let row = table.lines().find(|line| line.split_whitespace().next() == Some(name)).expect(name);
            let fields: Vec<&str> = row.split_whitespace().collect();
            assert_eq!(fields[1..], [spec.obs_dim, spec.act_dim, spec.max_episode_steps].map(|n| n.to_string()));
        }
    }
}
