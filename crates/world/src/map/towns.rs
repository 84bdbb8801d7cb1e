//! The built-in towns: generated from fixed parameters, so they need no files; and MAP, the
//! argument that names either one of them or an .xodr file.

use std::path::{Path, PathBuf};

use super::error::MapError;
use super::generate::{generate_xodr, TownParams};
use super::RoadMap;

/// Names `indrive` accepts for MAP, with what each is for.
pub const NAMES: [&str; 5] = [
    "town-seen",
    "town-unseen",
    "town-val",
    "carla-town01",
    "carla-town02",
];
pub const ABOUT: [&str; 5] = [
    "training town, like CARLA's Town01: about 400 m across, 5 x 4 grid, T- and X-junctions",
    "evaluation town, like CARLA's Town02: smaller, 4 x 4 grid of shorter blocks, another layout",
    "validation town, for choosing settings: 4 x 5 grid of 85 m blocks, a third layout",
    "CARLA's Town01 (CC-BY, CARLA team), the paper's training town: 12 T-junctions",
    "CARLA's Town02 (CC-BY, CARLA team), the paper's evaluation town: 8 T-junctions",
];
/// The built-in towns this project generates (the others are CARLA's own files).
pub const GENERATED: [&str; 3] = ["town-seen", "town-unseen", "town-val"];

/// CARLA's OpenDRIVE files of the towns it names `carla-town01` and `carla-town02`, as
/// CARLA ships them (maps/carla/README.md gives their licence).
fn carla_xodr(name: &str) -> Option<&'static str> {
    match name {
        "carla-town01" => Some(include_str!("../../maps/carla/Town01.xodr")),
        "carla-town02" => Some(include_str!("../../maps/carla/Town02.xodr")),
        _ => None,
    }
}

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
        // Settings are chosen on town-seen and here; town-unseen and CARLA's Town02 are
        // for the final evaluation only.
        "town-val" => Some(TownParams {
            seed: 3,
            cols: 4,
            rows: 5,
            block: 85.0,
            jitter: 0.15,
            drop: 0.12,
            ..Default::default()
        }),
        _ => None,
    }
}

/// OpenDRIVE text of a built-in town.
pub fn xodr(name: &str) -> Option<String> {
    if let Some(text) = carla_xodr(name) {
        return Some(text.to_string());
    }
    params(name).map(|p| generate_xodr(&p, name))
}

/// A built-in town, loaded; `None` when `name` is not one.
pub fn builtin(name: &str) -> Option<Result<RoadMap, MapError>> {
    xodr(name).map(|text| RoadMap::from_xodr(&text, name))
}

/// The OpenDRIVE text of MAP (a built-in town's name, else an .xodr path) and its path when
/// it is a file. The error names MAP and the built-in towns, or the file and why it could not
/// be read.
pub fn source(spec: &str) -> Result<(String, Option<PathBuf>), MapError> {
    if let Some(text) = xodr(spec) {
        return Ok((text, None));
    }
    let path = Path::new(spec);
    if !path.exists() {
        return Err(MapError::new(
            spec,
            None,
            "",
            format!(
                "neither a file nor a built-in town (built-in: {})",
                NAMES.join(", ")
            ),
        ));
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| MapError::new(spec, None, "", format!("cannot be read: {e}")))?;
    Ok((text, Some(path.to_path_buf())))
}

/// MAP loaded: a built-in town by name, otherwise an .xodr file.
pub fn load(spec: &str) -> Result<RoadMap, MapError> {
    let (text, _) = source(spec)?;
    RoadMap::from_xodr(&text, spec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_names_a_town_or_a_readable_file() {
        assert_eq!(load("town-seen").unwrap().source, "town-seen");
        let e = load("town-nowhere").unwrap_err().to_string();
        assert!(
            e.starts_with("town-nowhere: neither a file nor a built-in town")
                && e.contains("town-seen, town-unseen, town-val, carla-town01, carla-town02"),
            "{e}"
        );
        let dir = std::env::temp_dir().join(format!("indrive-towns-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = load(dir.to_str().unwrap()).unwrap_err().to_string();
        assert!(e.contains("cannot be read"), "{e}");
        let bad = dir.join("bad.xodr");
        std::fs::write(&bad, "<OpenDRIVE><road").unwrap();
        let e = load(bad.to_str().unwrap()).unwrap_err().to_string();
        assert!(e.starts_with(bad.to_str().unwrap()), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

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
        let val = builtin("town-val").unwrap().unwrap().info();
        eprintln!("{val:?}");
        assert!((280.0..=420.0).contains(&val.width_m.max(val.height_m)));
        assert!(
            (8..=14).contains(&val.junctions),
            "{} junctions",
            val.junctions
        );
        assert!(builtin("Town99").is_none());
    }
}
