//! `cocrit_envs._native.Env`: one environment of the registry, for the Gymnasium class
//! `cocrit_envs.CocritEnv`. Reset and step write the observation straight into a new numpy
//! array, with the GIL released while the physics runs; drawing a frame does the same.
//! Nothing here decides Gymnasium semantics (seeding, info): that is the Python class's job.

use std::sync::{Mutex, MutexGuard};

use cocrit_envs::render::RgbFrames;
use cocrit_envs::{Env, EnvSpec};
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{bad_argument, env_error, poisoned};

/// One env and, when it was made to render, its frame drawer.
struct SingleEnv {
    env: Box<dyn Env>,
    frames: Option<RgbFrames>,
}

/// One cocrit environment, by registry name.
#[pyclass(module = "cocrit_envs._native", name = "Env", frozen)]
pub struct NativeEnv {
    spec: EnvSpec,
    state: Mutex<SingleEnv>,
}

impl NativeEnv {
    fn lock(&self) -> PyResult<MutexGuard<'_, SingleEnv>> {
        self.state.lock().map_err(|_| poisoned(self.spec.name))
    }
}

#[pymethods]
impl NativeEnv {
    /// The env called `name` (a registry name such as `hopper`); `render_size`, (width,
    /// height) in pixels, makes it able to draw frames.
    #[new]
    #[pyo3(signature = (name, render_size=None))]
    fn new(name: &str, render_size: Option<(usize, usize)>) -> PyResult<Self> {
        let env = cocrit_envs::make(name).map_err(|error| env_error(error, None))?;
        let spec = env.spec();
        let frames = render_size
            .map(|(width, height)| RgbFrames::new(spec.name, width, height))
            .transpose()
            .map_err(|error| bad_argument(format!("{name}: render_size: {error}")))?;
        Ok(Self { spec, state: Mutex::new(SingleEnv { env, frames }) })
    }

    #[getter]
    fn name(&self) -> &'static str {
        self.spec.name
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
        self.spec.max_episode_steps
    }

    /// Starts an episode from `seed` and returns its first observation (float32).
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let obs = PyArray1::<f32>::zeros(py, self.spec.obs_dim, false);
        {
            let mut obs_view = obs.readwrite();
            let obs_slice = obs_view.as_slice_mut()?;
            py.detach(|| -> PyResult<()> {
                let mut state = self.lock()?;
                state.env.reset(seed, obs_slice).map_err(|error| env_error(error, None))?;
                if let Some(frames) = &mut state.frames {
                    frames.start_episode();
                }
                Ok(())
            })?;
        }
        Ok(obs)
    }

    /// Applies `action` (float32, `act_dim` components) for one env step. Returns the next
    /// observation, the reward, terminated, truncated, whether the physics blew up, and the
    /// reward's named terms as a dict (empty for envs that name none).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool, bool, Bound<'py, PyDict>)> {
        let action = action.as_slice()?;
        let obs = PyArray1::<f32>::zeros(py, self.spec.obs_dim, false);
        let (outcome, blew_up, components) = {
            let mut obs_view = obs.readwrite();
            let obs_slice = obs_view.as_slice_mut()?;
            py.detach(|| -> PyResult<_> {
                let mut state = self.lock()?;
                let outcome = state.env.step(action, obs_slice).map_err(|error| env_error(error, None))?;
                Ok((outcome, state.env.blew_up(), state.env.reward_components().to_vec()))
            })?
        };
        let terms = PyDict::new(py);
        for (term, value) in components {
            terms.set_item(term, f64::from(value))?;
        }
        // A blow-up is no terminal state of the task: the episode is cut (truncated), as the
        // actors treat it, so that a learner does not take the state before it to be worth 0.
        Ok((obs, f64::from(outcome.reward), outcome.terminated && !blew_up, outcome.truncated || blew_up, blew_up, terms))
    }

    /// The scene now as a (height, width, 3) uint8 RGB image; the window holds every frame
    /// drawn since the episode started.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let rgb = py.detach(|| -> PyResult<_> {
            let mut state = self.lock()?;
            let SingleEnv { env, frames } = &mut *state;
            let frames = frames.as_mut().ok_or_else(|| {
                PyRuntimeError::new_err(format!("{}: made without a render_size, so it cannot draw", self.spec.name))
            })?;
            Ok((frames.draw(env.shapes()), frames.size()))
        })?;
        let (pixels, (width, height)) = rgb;
        let image = PyArray3::<u8>::zeros(py, [height, width, 3], false);
        image.readwrite().as_slice_mut()?.copy_from_slice(&pixels);
        Ok(image)
    }
}
