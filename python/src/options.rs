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
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// What an environment is made of, as its keyword arguments give it (`from_kwargs`).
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

impl Default for Options {
    fn default() -> Self {
        Options {
            map: "town-seen".into(),
            task: "lf".into(),
            density: "moderate".into(),
            weather: "clear".into(),
            image: 128,
            frames: 4,
            meters_per_pixel: 0.25,
            episode_steps: 1000,
            cruise_speed: 0.0,
            cars: None,
        }
    }
}

/// The keywords `Options::from_kwargs` takes.
pub const KEYWORDS: [&str; 10] = [
    "map",
    "task",
    "density",
    "weather",
    "image",
    "frames",
    "meters_per_pixel",
    "episode_steps",
    "cruise_speed",
    "cars",
];

/// `value` as a `T`, or a ValueError naming the keyword and the type it takes.
fn keyword<'py, T: FromPyObjectOwned<'py>>(
    key: &str,
    value: &Bound<'py, PyAny>,
    takes: &str,
) -> PyResult<T> {
    value.extract().map_err(|_| {
        let given = value
            .get_type()
            .name()
            .map_or_else(|_| "?".to_string(), |n| n.to_string());
        PyValueError::new_err(format!("{key} must be {takes}, got {given}: {value}"))
    })
}

impl Options {
    /// The defaults, overridden by `kwargs`; an unknown keyword or a value of the wrong
    /// type is a ValueError that names it.
    pub fn from_kwargs(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Options> {
        let mut o = Options::default();
        let Some(kwargs) = kwargs else {
            return Ok(o);
        };
        for (k, v) in kwargs.iter() {
            let key: String = k.extract()?;
            match key.as_str() {
                "map" => {
                    let path: std::path::PathBuf = keyword(&key, &v, "a town's name or a path")?;
                    o.map = path.to_string_lossy().into_owned();
                }
                "task" => o.task = keyword(&key, &v, "a str")?,
                "density" => o.density = keyword(&key, &v, "a str")?,
                "weather" => o.weather = keyword(&key, &v, "a str")?,
                "image" => o.image = keyword(&key, &v, "a non-negative int")?,
                "frames" => o.frames = keyword(&key, &v, "a non-negative int")?,
                "meters_per_pixel" => o.meters_per_pixel = keyword(&key, &v, "a float")?,
                "episode_steps" => o.episode_steps = keyword(&key, &v, "a non-negative int")?,
                "cruise_speed" => o.cruise_speed = keyword(&key, &v, "a float")?,
                "cars" => o.cars = keyword(&key, &v, "a non-negative int or None")?,
                _ => {
                    return bad(format!(
                        "unknown keyword '{key}' (the world takes: {})",
                        KEYWORDS.join(", ")
                    ))
                }
            }
        }
        Ok(o)
    }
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
