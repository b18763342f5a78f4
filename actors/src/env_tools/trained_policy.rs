//! A trained actor from a run dir, for `--policy RUN_DIR`: reads `config.toml` for the env and
//! the hidden width, and `networks/actor.safetensors` (the learner's tch VarStore, tensors
//! `l1.weight` [out, in], `l1.bias` [out], then `l2.*`, `l3.*`, f32) into the flat layout of
//! `cocrit_protocol::layout`. Reads the file with the `safetensors` crate: no libtorch here.

use std::path::Path;

use anyhow::{Context, bail};
use cocrit_envs::EnvSpec;
use cocrit_protocol::{ActorLayout, RunConfig};
use safetensors::{Dtype, SafeTensors};

use crate::policy::Policy;

/// The actor's file inside a run dir.
pub const ACTOR_FILE: &str = "networks/actor.safetensors";
/// The layers of the actor, in the flat layout's order.
pub const LAYER_NAMES: [&str; 3] = ["l1", "l2", "l3"];

/// The actor trained in `run_dir`, which must have trained on `env`.
pub fn load(run_dir: &Path, env: &EnvSpec) -> anyhow::Result<Policy> {
    let config_path = run_dir.join("config.toml");
    let config = RunConfig::from_file(&config_path)?;
    if config.run.env != env.name {
        bail!(
            "{} trained on env '{}', not '{}': pass --env {}",
            run_dir.display(),
            config.run.env,
            env.name,
            config.run.env
        );
    }
    let layout = config.actor_layout(env.obs_dim, env.act_dim);
    let actor_path = run_dir.join(ACTOR_FILE);
    let bytes = std::fs::read(&actor_path).with_context(|| format!("reading {}", actor_path.display()))?;
    let mut params = flat_params(&bytes, layout).with_context(|| format!("reading {}", actor_path.display()))?;
    // A Gaussian policy's log std and its value network come after the policy's layers in the
    // flat layout; acting without noise uses neither, so they stay zero.
    params.resize(layout.param_count(), 0.0);
    let mut policy = Policy::new(layout);
    policy.load_params(&params);
    Ok(policy)
}

/// The actor trained in `run_dir`, for the env its config names.
pub fn load_for_its_env(run_dir: &Path) -> anyhow::Result<Policy> {
    let config = RunConfig::from_file(&run_dir.join("config.toml"))?;
    let env = cocrit_envs::spec(&config.run.env).with_context(|| format!("{} trained on env '{}'", run_dir.display(), config.run.env))?;
    load(run_dir, &env)
}

/// The parameters of a safetensors actor of `layout`, in the flat order: per layer its weight
/// row-major [out][in], then its bias.
pub fn flat_params(safetensors_bytes: &[u8], layout: ActorLayout) -> anyhow::Result<Vec<f32>> {
    let tensors = SafeTensors::deserialize(safetensors_bytes).context("not a safetensors file")?;
    let mut params = Vec::with_capacity(layout.param_count());
    for (name, (inputs, outputs, _)) in LAYER_NAMES.iter().zip(layout.layers()) {
        for (part, shape) in [("weight", vec![outputs, inputs]), ("bias", vec![outputs])] {
            let tensor_name = format!("{name}.{part}");
            let tensor = tensors.tensor(&tensor_name).with_context(|| format!("no tensor {tensor_name}"))?;
            if tensor.dtype() != Dtype::F32 {
                bail!("{tensor_name} is {:?}, expected F32", tensor.dtype());
            }
            if tensor.shape() != shape.as_slice() {
                bail!(
                    "{tensor_name} has shape {:?}, expected {shape:?} (obs {}, hidden {}, action {})",
                    tensor.shape(),
                    layout.obs_dim,
                    layout.hidden,
                    layout.act_dim
                );
            }
            let values = tensor.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
            params.extend(values);
        }
    }
    Ok(params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;

    /// Writes `params` (flat layout) as the learner would: one tensor per weight and bias.
    fn write_actor_safetensors(params: &[f32], layout: ActorLayout) -> Vec<u8> {
        let bytes: Vec<u8> = params.iter().flat_map(|value| value.to_le_bytes()).collect();
        let mut tensors = Vec::new();
        let mut offset = 0;
        for (name, (inputs, outputs, _)) in LAYER_NAMES.iter().zip(layout.layers()) {
            for (part, shape) in [("weight", vec![outputs, inputs]), ("bias", vec![outputs])] {
                let len = 4 * shape.iter().product::<usize>();
                let view = TensorView::new(Dtype::F32, shape, &bytes[offset..offset + len]).expect("sizes match");
                tensors.push((format!("{name}.{part}"), view));
                offset += len;
            }
        }
        safetensors::serialize(tensors, None).expect("serializes")
    }

    fn run_dir_with(env: &str, hidden: usize, params: &[f32], layout: ActorLayout) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("cocrit-trained-policy-{}-{env}-{hidden}", std::process::id()));
        std::fs::create_dir_all(dir.join("networks")).expect("temp dir");
        let mut config = RunConfig::default();
        config.run.env = env.to_string();
        config.learner.hidden = hidden;
        std::fs::write(dir.join("config.toml"), config.to_toml()).expect("config");
        std::fs::write(dir.join(ACTOR_FILE), write_actor_safetensors(params, layout)).expect("actor");
        dir
    }

    fn known_params(layout: ActorLayout) -> Vec<f32> {
        (0..layout.param_count()).map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5).collect()
    }

    #[test]
    fn a_run_dirs_actor_acts_as_its_flat_vector() {
        let spec = cocrit_envs::spec("hopper").expect("registered");
        let layout = ActorLayout::new(spec.obs_dim, 8, spec.act_dim);
        let params = known_params(layout);
        let dir = run_dir_with(spec.name, layout.hidden, &params, layout);
        let mut loaded = load(&dir, &spec).expect("loads");
        let mut reference = Policy::new(layout);
        reference.load_params(&params);
        let obs: Vec<f32> = (0..spec.obs_dim).map(|i| (i as f32 * 0.37).sin()).collect();
        let (mut got, mut expected) = (vec![0.0; spec.act_dim], vec![0.0; spec.act_dim]);
        loaded.act(&obs, &mut got);
        reference.act(&obs, &mut expected);
        assert_eq!(got, expected);
        assert!(got.iter().any(|&a| a != 0.0));
        std::fs::remove_dir_all(dir).expect("clean up");
    }

    #[test]
    fn refuses_another_env_and_wrong_shapes() {
        let spec = cocrit_envs::spec("hopper").expect("registered");
        let layout = ActorLayout::new(spec.obs_dim, 4, spec.act_dim);
        let dir = run_dir_with("walker2d", layout.hidden, &known_params(layout), layout);
        let error = load(&dir, &spec).expect_err("other env").to_string();
        assert!(error.contains("trained on env 'walker2d'"), "{error}");
        std::fs::remove_dir_all(dir).expect("clean up");

        let bytes = write_actor_safetensors(&known_params(layout), layout);
        let error = flat_params(&bytes, ActorLayout { hidden: 5, ..layout }).expect_err("wrong hidden");
        assert!(error.to_string().contains("l1.weight has shape [4, 15], expected [5, 15]"), "{error}");
        assert!(flat_params(b"not safetensors", layout).is_err());
    }
}
