//! indrive's driving world for Python: `World` (one world) and `Worlds` (many, stepped in
//! Rust threads with the GIL released), which the Gymnasium environments of the `indrive`
//! package wrap.

mod info;
mod options;
mod world;
mod worlds;

use indrive_world::env::{slot, Collider};
use indrive_world::map::towns;
use indrive_world::sensor::classes;
use indrive_world::sim::weather::Weather;
use indrive_world::task::{EndCause, Task};
use pyo3::prelude::*;

#[pymodule]
fn _indrive(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<world::World>()?;
    m.add_class::<worlds::Worlds>()?;
    m.add("VECTOR_SLOTS", slot::NAMES.to_vec())?;
    m.add("CLASS_NAMES", classes::NAMES.to_vec())?;
    m.add(
        "PALETTE",
        classes::PALETTE.map(|[r, g, b]| (r, g, b)).to_vec(),
    )?;
    m.add("TOWNS", towns::NAMES.to_vec())?;
    m.add("TASKS", Task::ALL.map(Task::short).to_vec())?;
    m.add(
        "DENSITIES",
        indrive_world::env::Density::ALL
            .map(indrive_world::env::Density::name)
            .to_vec(),
    )?;
    m.add("WEATHERS", Weather::ALL.map(Weather::name).to_vec())?;
    m.add("END_CAUSES", EndCause::ALL.map(EndCause::name).to_vec())?;
    m.add("COLLIDERS", info::COLLIDERS.map(Collider::name).to_vec())?;
    m.add("INFO_NUMBERS", info::NUMBERS.to_vec())?;
    Ok(())
}
