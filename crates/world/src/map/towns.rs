//! The built-in towns: generated from fixed parameters, so they need no files.

use super::error::MapError;
use super::generate::{generate_xodr, TownParams};
use super::RoadMap;

/// Names `indrive` accepts for MAP, with what each is for.
pub const NAMES: [&str; 2] = ["town-seen", "town-unseen"];
pub const ABOUT: [&str; 2] = [
    "training town, like CARLA's Town01: about 400 m across, 5 x 4 grid, T- and X-junctions",
    "evaluation town, like CARLA's Town02: smaller, 4 x 4 grid of shorter blocks, another layout",
];

/// The parameters of a built-in town.
pub fn params(name: &str) -> Option<TownParams> {
    match name {
        "town-seen" => Some(TownParams {
            seed: 1,
            cols: 5,
            rows: 4,
            block: 100.0,
            jitter: 0.15,
            drop: 0.1,
            ..Default::default()
        }),
        "town-unseen" => Some(TownParams {
            seed: 1,
            cols: 4,
            rows: 4,
            block: 62.0,
            jitter: 0.1,
            drop: 0.15,
            ..Default::default()
        }),
        _ => None,
    }
}

/// OpenDRIVE text of a built-in town.
pub fn xodr(name: &str) -> Option<String> {
    params(name).map(|p| generate_xodr(&p, name))
}

/// A built-in town, loaded; `None` when `name` is not one.
pub fn builtin(name: &str) -> Option<Result<RoadMap, MapError>> {
    xodr(name).map(|text| RoadMap::from_xodr(&text, name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_towns_have_the_promised_size() {
        let seen = builtin("town-seen").unwrap().unwrap().info();
        let unseen = builtin("town-unseen").unwrap().unwrap().info();
        eprintln!("{seen:?}\n{unseen:?}");
        assert!((350.0..=480.0).contains(&seen.width_m.max(seen.height_m)));
        assert!(
            (10..=14).contains(&seen.junctions),
            "{} junctions",
            seen.junctions
        );
        assert!(unseen.width_m.max(unseen.height_m) < seen.width_m.max(seen.height_m) * 0.7);
        assert!((6..=12).contains(&unseen.junctions));
        assert!(seen.traffic_lights >= 3 * seen.junctions);
        assert!(builtin("Town99").is_none());
    }
}
