//! The keyword arguments of an environment, checked and turned into the world's
//! configuration; towns loaded once per process.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use indrive_world::control::Controls;
use indrive_world::env::{Density, Town, WorldConfig};
use indrive_world::map::towns;
use indrive_world::sim::weather::Weather;
use indrive_world::task::Task;
use pyo3::exceptions::PyValueError;
use pyo3::PyResult;

/// What an environment is made of, as its keyword arguments give it.
#[derive(Debug, Clone)]
pub struct Options {
    pub map: String,
    pub task: String,
    pub density: String,
    pub weather: String,
    pub image: usize,
    pub frames: usize,
    pub meters_per_pixel: f64,
    pub episode_steps: u64,
    pub cruise_speed: f64,
    /// Moving cars, overriding the density's count.
    pub cars: Option<usize>,
}

/// A world's settings, its task, how its actions become pedals, and its town.
pub struct Built {
    pub cfg: WorldConfig,
    pub task: Task,
    pub controls: Controls,
    pub town: Arc<Town>,
}

fn bad<T>(message: String) -> PyResult<T> {
    Err(PyValueError::new_err(message))
}

/// One of `names`, or an error that lists them.
fn one_of<T>(what: &str, given: &str, parsed: Option<T>, names: &[&str]) -> PyResult<T> {
    match parsed {
        Some(v) => Ok(v),
        None => bad(format!(
            "unknown {what} '{given}' (one of: {})",
            names.join(", ")
        )),
    }
}

impl Options {
    pub fn build(&self) -> PyResult<Built> {
        let task = one_of(
            "task",
            &self.task,
            Task::parse(&self.task),
            &Task::ALL.map(Task::short),
        )?;
        let density = one_of(
            "density",
            &self.density,
            Density::parse(&self.density),
            &Density::ALL.map(Density::name),
        )?;
        let weather = one_of(
            "weather",
            &self.weather,
            Weather::parse(&self.weather),
            &Weather::ALL.map(Weather::name),
        )?;
        if !(self.cruise_speed >= 0.0 && self.cruise_speed.is_finite()) {
            return bad(format!(
                "cruise_speed must be 0 (pedals) or a positive speed in m/s, got {}",
                self.cruise_speed
            ));
        }
        let mut cfg = WorldConfig {
            density,
            weather,
            episode_steps: self.episode_steps,
            cars: self.cars,
            ..WorldConfig::default()
        };
        cfg.bev.size = self.image;
        cfg.bev.frames = self.frames;
        cfg.bev.res = self.meters_per_pixel;
        cfg.check().or_else(|e| {
            bad(format!(
                "{e} (image, frames, meters_per_pixel, episode_steps)"
            ))
        })?;
        let controls = Controls {
            cruise: self.cruise_speed,
            vehicle: cfg.vehicle,
        };
        let town = town(&self.map, cfg.bev.res)?;
        Ok(Built {
            cfg,
            task,
            controls,
            town,
        })
    }
}

/// The town of MAP at a raster resolution: a built-in town is built once per process and
/// resolution and shared by every environment on it; a file is read each time.
fn town(map: &str, res: f64) -> PyResult<Arc<Town>> {
    /// Built-in towns by (name, resolution's bits).
    type Cache = HashMap<(String, u64), Arc<Town>>;
    static BUILT: OnceLock<Mutex<Cache>> = OnceLock::new();
    let builtin = towns::NAMES.contains(&map);
    let key = (map.to_string(), res.to_bits());
    if builtin {
        if let Some(t) = BUILT
            .get_or_init(Default::default)
            .lock()
            .unwrap()
            .get(&key)
        {
            return Ok(Arc::clone(t));
        }
    }
    let loaded = towns::load(map).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let town = Town::new(loaded, res);
    if builtin {
        BUILT
            .get_or_init(Default::default)
            .lock()
            .unwrap()
            .insert(key, Arc::clone(&town));
    }
    Ok(town)
}
