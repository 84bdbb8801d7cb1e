//! Many driving worlds stepped in Rust threads with the GIL released, as the vector
//! environment `indrive.DrivingVectorEnv` steps them: every result is written into numpy
//! arrays this object owns and the caller reads.

use indrive_world::control::Controls;
use indrive_world::env::{Action, Autoreset, Slot, VecEnv, VECTOR};
use indrive_world::task::Task;
use numpy::{PyArray1, PyArray2, PyArray4, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::info::{collider_code, end_code, numbers, NUMBERS};
use crate::options::Options;
use crate::world::{contiguous, env_error};

/// The arrays a step writes, worlds first in every one.
struct Arrays {
    view: Py<PyArray4<u8>>,
    vector: Py<PyArray2<f32>>,
    /// The last observation of an episode that ended on this step (`same_step` only).
    final_view: Py<PyArray4<u8>>,
    final_vector: Py<PyArray2<f32>>,
    reward: Py<PyArray1<f64>>,
    terminated: Py<PyArray1<bool>>,
    truncated: Py<PyArray1<bool>>,
    /// worlds x `NUMBERS`.
    numbers: Py<PyArray2<f64>>,
    /// Index in `EndCause::ALL`, -1 for none.
    end: Py<PyArray1<i8>>,
    /// Index in `info::COLLIDERS`, -1 for none.
    collision: Py<PyArray1<i8>>,
    /// The world started a new episode on this step in place of stepping (next-step
    /// autoreset).
    restarted: Py<PyArray1<bool>>,
}

#[pyclass(module = "indrive._indrive")]
pub struct Worlds {
    worlds: VecEnv,
    task: Task,
    controls: Controls,
    same_step: bool,
    arrays: Arrays,
}

#[pymethods]
impl Worlds {
    /// `num_envs` worlds of the keyword arguments `Options::from_kwargs` takes;
    /// `same_step`: a finished world restarts on the step that ended it (else on the next).
    #[new]
    #[pyo3(signature = (num_envs, same_step = false, **kwargs))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        same_step: bool,
        kwargs: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let built = Options::from_kwargs(kwargs)?.build()?;
        let (frames, image) = (built.cfg.bev.frames, built.cfg.bev.size);
        let shape = [num_envs, frames, image, image];
        let n = num_envs;
        let arrays = Arrays {
            view: PyArray4::zeros(py, shape, false).unbind(),
            vector: PyArray2::zeros(py, [n, VECTOR], false).unbind(),
            final_view: PyArray4::zeros(py, if same_step { shape } else { [0; 4] }, false).unbind(),
            final_vector: PyArray2::zeros(py, [if same_step { n } else { 0 }, VECTOR], false)
                .unbind(),
            reward: PyArray1::zeros(py, n, false).unbind(),
            terminated: PyArray1::from_vec(py, vec![false; n]).unbind(),
            truncated: PyArray1::from_vec(py, vec![false; n]).unbind(),
            numbers: PyArray2::zeros(py, [n, NUMBERS.len()], false).unbind(),
            end: PyArray1::from_vec(py, vec![-1; n]).unbind(),
            collision: PyArray1::from_vec(py, vec![-1; n]).unbind(),
            restarted: PyArray1::from_vec(py, vec![false; n]).unbind(),
        };
        let worlds = VecEnv::new(built.town, built.cfg, num_envs).map_err(env_error)?;
        Ok(Worlds {
            worlds,
            task: built.task,
            controls: built.controls,
            same_step,
            arrays,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.worlds.envs.len()
    }

    /// (frames, image, image): one world's view.
    #[getter]
    fn view_shape(&self) -> (usize, usize, usize) {
        let b = &self.worlds.envs[0].cfg.bev;
        (b.frames, b.size, b.size)
    }

    /// The arrays every call writes, by name: view, vector, final_view, final_vector,
    /// reward, terminated, truncated, numbers, end, collision, restarted.
    fn arrays(&self, py: Python<'_>) -> Vec<(&'static str, Py<PyAny>)> {
        let a = &self.arrays;
        vec![
            ("view", a.view.clone_ref(py).into_any()),
            ("vector", a.vector.clone_ref(py).into_any()),
            ("final_view", a.final_view.clone_ref(py).into_any()),
            ("final_vector", a.final_vector.clone_ref(py).into_any()),
            ("reward", a.reward.clone_ref(py).into_any()),
            ("terminated", a.terminated.clone_ref(py).into_any()),
            ("truncated", a.truncated.clone_ref(py).into_any()),
            ("numbers", a.numbers.clone_ref(py).into_any()),
            ("end", a.end.clone_ref(py).into_any()),
            ("collision", a.collision.clone_ref(py).into_any()),
            ("restarted", a.restarted.clone_ref(py).into_any()),
        ]
    }

    /// Starts every world from base seed `seed` (world i's first episode is the i-th of
    /// that seed; later ones follow in the order the worlds finish theirs).
    fn reset(&mut self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let a = &self.arrays;
        let (mut view, mut vector) = (a.view.bind(py).readwrite(), a.vector.bind(py).readwrite());
        let view = contiguous("view", view.as_slice_mut())?;
        let vector = contiguous("vector", vector.as_slice_mut())?;
        let worlds = &mut self.worlds;
        py.detach(|| worlds.reset_into(seed, view, vector));
        self.clear(py)
    }

    /// Steps every world with its row of `actions` (worlds x 2: steer, acceleration) and
    /// writes the results into the arrays.
    fn step(&mut self, py: Python<'_>, actions: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
        let n = self.worlds.envs.len();
        let acts = actions.as_array();
        if acts.shape() != [n, 2] {
            return Err(PyValueError::new_err(format!(
                "actions must have shape ({n}, 2), got {:?}",
                acts.shape()
            )));
        }
        let actions: Vec<Action> = acts
            .outer_iter()
            .zip(&self.worlds.envs)
            .map(|(a, e)| {
                self.controls
                    .action_at(&[a[0], a[1]], e.ego.speed as f32 as f64)
            })
            .collect();
        let a = &self.arrays;
        let (mut view, mut vector) = (a.view.bind(py).readwrite(), a.vector.bind(py).readwrite());
        let view = contiguous("view", view.as_slice_mut())?;
        let vector = contiguous("vector", vector.as_slice_mut())?;
        let (mut fview, mut fvector) = (
            a.final_view.bind(py).readwrite(),
            a.final_vector.bind(py).readwrite(),
        );
        let fview = contiguous("final_view", fview.as_slice_mut())?;
        let fvector = contiguous("final_vector", fvector.as_slice_mut())?;
        let autoreset = if self.same_step {
            Autoreset::SameStep {
                view: fview,
                vector: fvector,
            }
        } else {
            Autoreset::NextStep
        };
        let worlds = &mut self.worlds;
        let slots = py
            .detach(|| worlds.step_into(&actions, view, vector, autoreset))
            .map_err(env_error)?;
        self.write(py, &slots)
    }
}

impl Worlds {
    /// Zero rewards, no ends: the state after a reset.
    fn clear(&self, py: Python<'_>) -> PyResult<()> {
        let slots = vec![Slot::Restarted; self.worlds.envs.len()];
        self.write(py, &slots)?;
        self.arrays
            .restarted
            .bind(py)
            .readwrite()
            .as_slice_mut()?
            .fill(false);
        Ok(())
    }

    /// Each world's slot into the scalar arrays.
    fn write(&self, py: Python<'_>, slots: &[Slot]) -> PyResult<()> {
        let a = &self.arrays;
        let mut reward = a.reward.bind(py).readwrite();
        let mut terminated = a.terminated.bind(py).readwrite();
        let mut truncated = a.truncated.bind(py).readwrite();
        let mut numbers_out = a.numbers.bind(py).readwrite();
        let mut end = a.end.bind(py).readwrite();
        let mut collision = a.collision.bind(py).readwrite();
        let mut restarted = a.restarted.bind(py).readwrite();
        let (reward, terminated, truncated) = (
            reward.as_slice_mut()?,
            terminated.as_slice_mut()?,
            truncated.as_slice_mut()?,
        );
        let (numbers_out, end, collision, restarted) = (
            numbers_out.as_slice_mut()?,
            end.as_slice_mut()?,
            collision.as_slice_mut()?,
            restarted.as_slice_mut()?,
        );
        for (i, slot) in slots.iter().enumerate() {
            let row = &mut numbers_out[i * NUMBERS.len()..(i + 1) * NUMBERS.len()];
            let outcome = match slot {
                Slot::Stepped(o) => Some(o),
                Slot::Restarted => None,
            };
            reward[i] = outcome.map_or(0.0, |o| o.rewards.get(self.task));
            terminated[i] = outcome.is_some_and(|o| o.terminated);
            truncated[i] = outcome.is_some_and(|o| o.truncated);
            match outcome {
                Some(o) => row.copy_from_slice(&numbers(o)),
                None => row.fill(0.0),
            }
            end[i] = end_code(outcome.and_then(|o| o.end));
            collision[i] = collider_code(outcome.and_then(|o| o.info.collision));
            restarted[i] = outcome.is_none();
        }
        Ok(())
    }
}
