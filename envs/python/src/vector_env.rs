//! `cocrit_envs._native.VectorEnv`: N copies of one environment stepped in one call, for the
//! Gymnasium class `cocrit_envs.CocritVectorEnv`. The whole batch runs with the GIL released and
//! writes into new numpy arrays. It owns Gymnasium 1.x's next-step autoreset: a sub-env whose
//! episode ended at one call is reset by the next, from the seed the caller drew for it, and
//! reports its first observation with reward 0, not terminated, not truncated.

use std::sync::{Mutex, MutexGuard};

use cocrit_envs::render::RgbFrames;
use cocrit_envs::{Env, EnvSpec};
use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

use crate::errors::{bad_argument, env_error, poisoned};

/// The sub-envs and what autoreset needs to know of each.
struct SubEnvs {
    envs: Vec<Box<dyn Env>>,
    /// Every sub-env's latest observation, one row of `obs_dim` each.
    observations: Vec<f32>,
    /// Steps taken in each sub-env's current episode.
    episode_steps: Vec<usize>,
    /// Sub-envs whose episode ended at the last step: the next step resets them.
    pending_reset: Vec<bool>,
    /// False until the first reset: stepping before it is refused.
    started: bool,
    /// One frame drawer per sub-env when made to render.
    frames: Option<Vec<RgbFrames>>,
}

/// Where one batched step writes its results, one entry (or row) per sub-env.
struct StepOutputs<'a> {
    observations: &'a mut [f32],
    rewards: &'a mut [f64],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
    /// The sub-envs this step reset instead of stepping.
    reset: &'a mut [bool],
    blew_up: &'a mut [bool],
    /// Rows of the reward's named terms, in [`NativeVectorEnv::reward_component_names`]' order.
    reward_components: &'a mut [f64],
}

/// N sub-envs of one cocrit environment.
#[pyclass(module = "cocrit_envs._native", name = "VectorEnv", frozen)]
pub struct NativeVectorEnv {
    spec: EnvSpec,
    num_envs: usize,
    /// The time limit the sub-envs' episodes are cut at (at most the env's own).
    max_episode_steps: usize,
    reward_component_names: Vec<&'static str>,
    state: Mutex<SubEnvs>,
}

impl NativeVectorEnv {
    fn lock(&self) -> PyResult<MutexGuard<'_, SubEnvs>> {
        self.state.lock().map_err(|_| poisoned(self.spec.name))
    }

    fn check_batch(&self, what: &str, shape: &[usize], row: Option<usize>) -> PyResult<()> {
        let expected: Vec<usize> = std::iter::once(self.num_envs).chain(row).collect();
        if shape == expected.as_slice() {
            return Ok(());
        }
        let shown = |dims: &[usize]| dims.iter().map(usize::to_string).collect::<Vec<_>>().join(", ");
        Err(bad_argument(format!(
            "{}: {what} have shape ({}), expected ({}) for {} sub-envs",
            self.spec.name,
            shown(shape),
            shown(&expected),
            self.num_envs
        )))
    }

    /// The names of the reward's terms, as the env reports them after a step.
    fn probe_reward_component_names(name: &str, spec: &EnvSpec) -> PyResult<Vec<&'static str>> {
        let mut env = cocrit_envs::make(name).map_err(|error| env_error(error, None))?;
        let mut obs = vec![0.0; spec.obs_dim];
        env.reset(0, &mut obs).map_err(|error| env_error(error, None))?;
        env.step(&vec![0.0; spec.act_dim], &mut obs).map_err(|error| env_error(error, None))?;
        Ok(env.reward_components().iter().map(|&(term, _)| term).collect())
    }

    /// One batched step under the lock; see [`NativeVectorEnv::step`].
    fn step_sub_envs(&self, actions: &[f32], next_seeds: &[u64], out: StepOutputs<'_>) -> PyResult<()> {
        let mut state = self.lock()?;
        if !state.started {
            return Err(PyRuntimeError::new_err(format!("{}: step called before reset; call reset first", self.spec.name)));
        }
        let SubEnvs { envs, observations, episode_steps, pending_reset, frames, .. } = &mut *state;
        let (obs_dim, act_dim, terms) = (self.spec.obs_dim, self.spec.act_dim, self.reward_component_names.len());
        // Every action is checked before any sub-env moves, so a refused batch changes nothing.
        for (index, action) in actions.chunks_exact(act_dim).enumerate() {
            if !pending_reset[index] {
                let obs = &observations[index * obs_dim..(index + 1) * obs_dim];
                self.spec
                    .check_step(action, obs, false, episode_steps[index])
                    .map_err(|error| env_error(error, Some(format!("sub-env {index}"))))?;
            }
        }
        for (index, env) in envs.iter_mut().enumerate() {
            let obs = &mut observations[index * obs_dim..(index + 1) * obs_dim];
            let components = &mut out.reward_components[index * terms..(index + 1) * terms];
            let context = || Some(format!("sub-env {index}"));
            out.reset[index] = pending_reset[index];
            if pending_reset[index] {
                env.reset(next_seeds[index], obs).map_err(|error| env_error(error, context()))?;
                if let Some(frames) = frames {
                    frames[index].start_episode();
                }
                episode_steps[index] = 0;
                out.rewards[index] = 0.0;
                out.terminated[index] = false;
                out.truncated[index] = false;
                out.blew_up[index] = false;
                components.fill(0.0);
            } else {
                let action = &actions[index * act_dim..(index + 1) * act_dim];
                let outcome = env.step(action, obs).map_err(|error| env_error(error, context()))?;
                episode_steps[index] += 1;
                out.rewards[index] = f64::from(outcome.reward);
                let blew_up = env.blew_up();
                // A blow-up is cut (truncated), never terminal, as in the single env.
                out.terminated[index] = outcome.terminated && !blew_up;
                // As Gymnasium's TimeLimit: the limit truncates even a step that also terminated.
                out.truncated[index] = outcome.truncated || blew_up || episode_steps[index] >= self.max_episode_steps;
                out.blew_up[index] = blew_up;
                for (slot, &(_, value)) in components.iter_mut().zip(env.reward_components()) {
                    *slot = f64::from(value);
                }
            }
            pending_reset[index] = out.terminated[index] || out.truncated[index];
        }
        out.observations.copy_from_slice(observations);
        Ok(())
    }
}

#[pymethods]
impl NativeVectorEnv {
    /// `num_envs` sub-envs of the env called `name`, their episodes cut at `max_episode_steps`
    /// (default and most: the env's own limit); `render_size`, (width, height) in pixels, makes
    /// them able to draw frames.
    #[new]
    #[pyo3(signature = (name, num_envs, max_episode_steps=None, render_size=None))]
    fn new(
        name: &str,
        num_envs: usize,
        max_episode_steps: Option<usize>,
        render_size: Option<(usize, usize)>,
    ) -> PyResult<Self> {
        let spec = cocrit_envs::spec(name).map_err(|error| env_error(error, None))?;
        if num_envs == 0 {
            return Err(bad_argument(format!("{name}: num_envs must be at least 1, got 0")));
        }
        let max_episode_steps = max_episode_steps.unwrap_or(spec.max_episode_steps);
        if !(1..=spec.max_episode_steps).contains(&max_episode_steps) {
            return Err(bad_argument(format!(
                "{name}: max_episode_steps must lie in 1..={} (the env's own time limit), got {max_episode_steps}",
                spec.max_episode_steps
            )));
        }
        let envs = (0..num_envs)
            .map(|_| cocrit_envs::make(name))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|error| env_error(error, None))?;
        let frames = render_size
            .map(|(width, height)| (0..num_envs).map(|_| RgbFrames::new(spec.name, width, height)).collect())
            .transpose()
            .map_err(|error| bad_argument(format!("{name}: render_size: {error}")))?;
        let state = SubEnvs {
            envs,
            observations: vec![0.0; num_envs * spec.obs_dim],
            episode_steps: vec![0; num_envs],
            pending_reset: vec![false; num_envs],
            started: false,
            frames,
        };
        Ok(Self {
            spec,
            num_envs,
            max_episode_steps,
            reward_component_names: Self::probe_reward_component_names(name, &spec)?,
            state: Mutex::new(state),
        })
    }

    #[getter]
    fn name(&self) -> &'static str {
        self.spec.name
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.spec.obs_dim
    }

    #[getter]
    fn act_dim(&self) -> usize {
        self.spec.act_dim
    }

    #[getter]
    fn max_episode_steps(&self) -> usize {
        self.max_episode_steps
    }

    /// The names of the reward's terms: the columns of `step`'s reward components.
    #[getter]
    fn reward_component_names(&self) -> Vec<&'static str> {
        self.reward_component_names.clone()
    }

    /// Resets the sub-envs `mask` selects (default: all), sub-env i from `seeds[i]` (uint64,
    /// one per sub-env; unselected ones' are unused). Returns every sub-env's latest
    /// observation, (num_envs, obs_dim) float32: the new first ones and the others' last ones.
    #[pyo3(signature = (seeds, mask=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seeds: PyReadonlyArray1<'py, u64>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        self.check_batch("seeds", seeds.shape(), None)?;
        if let Some(mask) = &mask {
            self.check_batch("the reset mask", mask.shape(), None)?;
        }
        let seeds = seeds.as_slice()?;
        let mask = mask.as_ref().map(|mask| mask.as_slice()).transpose()?;
        let observations = PyArray2::<f32>::zeros(py, [self.num_envs, self.spec.obs_dim], false);
        {
            let mut out = observations.readwrite();
            let out = out.as_slice_mut()?;
            py.detach(|| -> PyResult<()> {
                let mut state = self.lock()?;
                let SubEnvs { envs, observations, episode_steps, pending_reset, started, frames } = &mut *state;
                let obs_dim = self.spec.obs_dim;
                for (index, env) in envs.iter_mut().enumerate() {
                    if mask.is_some_and(|mask| !mask[index]) {
                        continue;
                    }
                    let obs = &mut observations[index * obs_dim..(index + 1) * obs_dim];
                    env.reset(seeds[index], obs).map_err(|error| env_error(error, Some(format!("sub-env {index}"))))?;
                    if let Some(frames) = frames {
                        frames[index].start_episode();
                    }
                    episode_steps[index] = 0;
                    pending_reset[index] = false;
                }
                *started = true;
                out.copy_from_slice(observations);
                Ok(())
            })?;
        }
        Ok(observations)
    }

    /// One step of every sub-env: `actions`, (num_envs, act_dim) float32, for those still in an
    /// episode; a sub-env whose episode ended at the last step is reset instead, from
    /// `next_seeds[i]` (uint64, one per sub-env), and its action ignored. Returns, one entry per
    /// sub-env: observations (float32 rows), rewards (float64), terminated, truncated, which
    /// sub-envs were reset, which blew up (bool), and the reward components (float64 rows in
    /// `reward_component_names`' order; zeros for the reset ones).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
        next_seeds: PyReadonlyArray1<'py, u64>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray2<f64>>,
    )> {
        self.check_batch("actions", actions.shape(), Some(self.spec.act_dim))?;
        self.check_batch("next_seeds", next_seeds.shape(), None)?;
        let (actions, next_seeds) = (actions.as_slice()?, next_seeds.as_slice()?);
        let n = self.num_envs;
        let observations = PyArray2::<f32>::zeros(py, [n, self.spec.obs_dim], false);
        let rewards = PyArray1::<f64>::zeros(py, n, false);
        let [terminated, truncated, reset, blew_up] = std::array::from_fn(|_| PyArray1::<bool>::zeros(py, n, false));
        let components = PyArray2::<f64>::zeros(py, [n, self.reward_component_names.len()], false);
        {
            let (mut observations, mut rewards, mut components) =
                (observations.readwrite(), rewards.readwrite(), components.readwrite());
            let (mut terminated, mut truncated, mut reset, mut blew_up) =
                (terminated.readwrite(), truncated.readwrite(), reset.readwrite(), blew_up.readwrite());
            let out = StepOutputs {
                observations: observations.as_slice_mut()?,
                rewards: rewards.as_slice_mut()?,
                terminated: terminated.as_slice_mut()?,
                truncated: truncated.as_slice_mut()?,
                reset: reset.as_slice_mut()?,
                blew_up: blew_up.as_slice_mut()?,
                reward_components: components.as_slice_mut()?,
            };
            py.detach(|| self.step_sub_envs(actions, next_seeds, out))?;
        }
        Ok((observations, rewards, terminated, truncated, reset, blew_up, components))
    }

    /// Every sub-env's scene now, as (height, width, 3) uint8 RGB images.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray3<u8>>>> {
        let drawn = py.detach(|| -> PyResult<_> {
            let mut state = self.lock()?;
            let SubEnvs { envs, frames, .. } = &mut *state;
            let frames = frames.as_mut().ok_or_else(|| {
                PyRuntimeError::new_err(format!("{}: made without a render_size, so it cannot draw", self.spec.name))
            })?;
            Ok(envs.iter().zip(frames.iter_mut()).map(|(env, frames)| (frames.draw(env.shapes()), frames.size())).collect::<Vec<_>>())
        })?;
        drawn
            .into_iter()
            .map(|(pixels, (width, height))| {
                let image = PyArray3::<u8>::zeros(py, [height, width, 3], false);
                image.readwrite().as_slice_mut()?.copy_from_slice(&pixels);
                Ok(image)
            })
            .collect()
    }
}
