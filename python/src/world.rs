//! One driving world, as the Gymnasium environment `indrive.DrivingEnv` steps it.

use indrive_world::control::Controls;
use indrive_world::env::{DrivingEnv, Env, EnvError, VECTOR};
use indrive_world::sensor::classes;
use indrive_world::task::Task;
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadwriteArray1, PyReadwriteArrayDyn};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::info::info_dict;
use crate::options::Options;

/// One world: `reset` and `step` write the observation into arrays the caller passes
/// (view: uint8, frames x image x image; vector: float32, VECTOR values).
#[pyclass(module = "indrive._indrive")]
pub struct World {
    env: DrivingEnv,
    task: Task,
    controls: Controls,
}

pub fn env_error(e: EnvError) -> PyErr {
    match e {
        EnvError::EpisodeOver => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// A C-contiguous array's values, or a ValueError naming `what`.
pub fn contiguous<'a, T>(
    what: &str,
    a: Result<&'a mut [T], numpy::AsSliceError>,
) -> PyResult<&'a mut [T]> {
    a.map_err(|_| PyValueError::new_err(format!("{what} must be a C-contiguous array")))
}

/// `values` must hold exactly `len` elements.
fn sized<'a, T>(what: &str, values: &'a mut [T], len: usize) -> PyResult<&'a mut [T]> {
    if values.len() != len {
        return Err(PyValueError::new_err(format!(
            "{what} holds {} values, expected {len}",
            values.len()
        )));
    }
    Ok(values)
}

/// The caller's view and vector arrays as the world's buffers, checked.
fn buffers<'a>(
    env: &DrivingEnv,
    view: &'a mut PyReadwriteArrayDyn<'_, u8>,
    vector: &'a mut PyReadwriteArray1<'_, f32>,
) -> PyResult<(&'a mut [u8], &'a mut [f32])> {
    let view = sized(
        "view",
        contiguous("view", view.as_slice_mut())?,
        env.view_len(),
    )?;
    let vector = sized(
        "vector",
        contiguous("vector", vector.as_slice_mut())?,
        VECTOR,
    )?;
    Ok((view, vector))
}

#[pymethods]
impl World {
    /// A world of the keyword arguments `Options::from_kwargs` takes.
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let built = Options::from_kwargs(kwargs)?.build()?;
        let env = DrivingEnv::new(built.town, built.cfg).map_err(env_error)?;
        Ok(World {
            env,
            task: built.task,
            controls: built.controls,
        })
    }

    /// (frames, image, image): the view's shape.
    #[getter]
    fn view_shape(&self) -> (usize, usize, usize) {
        let b = &self.env.cfg.bev;
        (b.frames, b.size, b.size)
    }

    /// The town's name as its map gives it.
    #[getter]
    fn town(&self) -> String {
        self.env.map().source.clone()
    }

    /// Starts an episode from `seed`, its first observation written into `view` and
    /// `vector`.
    fn reset(
        &mut self,
        py: Python<'_>,
        seed: u64,
        mut view: PyReadwriteArrayDyn<'_, u8>,
        mut vector: PyReadwriteArray1<'_, f32>,
    ) -> PyResult<()> {
        let (view, vector) = buffers(&self.env, &mut view, &mut vector)?;
        let env = &mut self.env;
        py.detach(|| env.reset_into(seed, view, vector));
        Ok(())
    }

    /// One step under (steer, acceleration), the observation written into `view` and
    /// `vector`: (the task's reward, terminated, truncated, info).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        steer: f32,
        acceleration: f32,
        mut view: PyReadwriteArrayDyn<'_, u8>,
        mut vector: PyReadwriteArray1<'_, f32>,
    ) -> PyResult<(f64, bool, bool, Bound<'py, PyDict>)> {
        let (view, vector) = buffers(&self.env, &mut view, &mut vector)?;
        let action = self
            .controls
            .action_at(&[steer, acceleration], self.env.ego.speed as f32 as f64);
        let env = &mut self.env;
        let o = py
            .detach(|| env.step_into(&action, view, vector))
            .map_err(env_error)?;
        let info = info_dict(py, &o)?;
        Ok((o.rewards.get(self.task), o.terminated, o.truncated, info))
    }

    /// The latest frame in the palette of CARLA's semantic camera: image x image x 3.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let size = self.env.cfg.bev.size;
        let rgb = classes::to_rgb(self.env.latest_frame());
        PyArray1::from_vec(py, rgb).reshape([size, size, 3])
    }

    /// Figures about the world by name (the share of the town's lanes the ego has
    /// driven this episode, the junction turns it took).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in self.env.stats() {
            d.set_item(k, v)?;
        }
        Ok(d)
    }
}
