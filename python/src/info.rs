//! A step's outcome as Python sees it: the info record's keys, and the codes the vector
//! environment writes for ends and colliders.

use indrive_world::env::{Collider, Outcome};
use indrive_world::task::EndCause;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The numbers of the info record, in the order the vector environment's `numbers` array
/// holds them.
pub const NUMBERS: [&str; 12] = [
    "reward_lf",
    "reward_ca",
    "reward_lfca",
    "speed",
    "lateral_offset",
    "heading_error",
    "route_progress",
    "distance",
    "nearest_vehicle",
    "time_to_collision",
    "s",
    "step",
];

/// The values of `NUMBERS` for one outcome.
pub fn numbers(o: &Outcome) -> [f64; NUMBERS.len()] {
    let i = &o.info;
    [
        o.rewards.lf,
        o.rewards.ca,
        o.rewards.lfca,
        i.speed,
        i.lateral_offset,
        i.heading_error,
        i.route_progress,
        i.distance,
        i.nearest_vehicle,
        i.time_to_collision,
        i.s,
        i.step as f64,
    ]
}

/// Colliders by code (the vector environment's `collision` array: -1 for none).
pub const COLLIDERS: [Collider; 4] = [
    Collider::Parked,
    Collider::Ahead,
    Collider::Behind,
    Collider::Beside,
];

/// The end's index in `EndCause::ALL`, -1 for none.
pub fn end_code(end: Option<EndCause>) -> i8 {
    end.map_or(-1, |e| {
        EndCause::ALL.iter().position(|&a| a == e).unwrap() as i8
    })
}

pub fn collider_code(c: Option<Collider>) -> i8 {
    c.map_or(-1, |c| {
        COLLIDERS.iter().position(|&a| a == c).unwrap() as i8
    })
}

/// The info record of one step: every number of `NUMBERS`, the end and the collider by
/// name (None when there is none), the place in the lane graph, and two flags.
pub fn info_dict<'py>(py: Python<'py>, o: &Outcome) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in NUMBERS.iter().zip(numbers(o)) {
        if *k == "step" {
            d.set_item(k, o.info.step)?;
        } else {
            d.set_item(k, v)?;
        }
    }
    d.set_item("end", o.end.map(EndCause::name))?;
    d.set_item("collision", o.info.collision.map(Collider::name))?;
    d.set_item("road", o.info.road)?;
    d.set_item("lane", o.info.lane)?;
    d.set_item("ran_red_light", o.info.ran_red_light)?;
    d.set_item("skidding", o.info.skidding)?;
    Ok(d)
}
