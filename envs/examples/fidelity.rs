//! Prints, per environment, the statistics compared with PyBullet's: random-policy return,
//! episode length, reward components and observation range, the zero-action episodes, and
//! single-thread steps per second. `cargo run --release -p cocrit-envs --example fidelity -- hopper,ant 3000`

use cocrit_envs::{Env, LocomotionEnv, Policy, make, rollout_stats};

/// Random steps of the speed measurement.
const SPEED_STEPS: usize = 30_000;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let names = args.next().unwrap_or_else(|| cocrit_envs::names().join(","));
    let steps: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3000);
    for name in names.split(',') {
        let mut env = make(name)?;
        let random = rollout_stats(env.as_mut(), Policy::Random, steps, 0)?;
        let zero = rollout_stats(env.as_mut(), Policy::Zero, 3000, 0)?;
        let speed = rollout_stats(env.as_mut(), Policy::Random, SPEED_STEPS, 1)?;
        println!(
            "{{\"env\": \"{name}\", \"episodes\": {}, \"mean_return\": {:.3}, \"mean_len\": {:.2}, \"blow_ups\": {}, \
             \"mean_components\": {:?}, \"obs_min\": {:?}, \"obs_max\": {:?}, \"obs_mean\": {:?}, \
             \"saw_non_finite\": {}, \"zero_lengths\": {:?}, \"zero_obs_mean\": {:?}, \"steps_per_s\": {:.0}}}",
            random.returns.len(),
            random.mean_return(),
            random.mean_length(),
            random.blow_ups,
            random.mean_components.iter().map(|(n, v)| format!("{n}={v:.4}")).collect::<Vec<_>>(),
            random.obs_min.iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>(),
            random.obs_max.iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>(),
            random.obs_mean.iter().map(|v| (v * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            random.saw_non_finite,
            &zero.lengths[..zero.lengths.len().min(5)],
            zero.obs_mean.iter().map(|v| (v * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            speed.steps_per_second,
        );
        if let Some(robot) = cocrit_envs::locomotion::robots::by_name(name) {
            let mut walker = LocomotionEnv::new(robot);
            let mut obs = vec![0.0; walker.spec().obs_dim];
            walker.reset(0, &mut obs)?;
            let zeros = vec![0.0; walker.spec().act_dim];
            let mut heights = Vec::new();
            for _ in 0..1000 {
                let outcome = walker.step(&zeros, &mut obs)?;
                heights.push(walker.torso_height());
                if outcome.terminated || outcome.truncated {
                    break;
                }
            }
            let tail = &heights[heights.len().saturating_sub(50)..];
            println!(
                "  zero action: {} steps, torso z min {:.3}, mean of the last 50 {:.3}",
                heights.len(),
                heights.iter().copied().fold(f32::INFINITY, f32::min),
                tail.iter().sum::<f32>() / tail.len() as f32
            );
        }
    }
    Ok(())
}
