//! Our reading of CARLA's Town01 and Town02 against CARLA 0.9.16's own; the built-in
//! `carla-town01` and `carla-town02` are those very files.

mod common;

use indrive_world::map::agreement::compare;
use indrive_world::map::reading::Reading;
use indrive_world::map::towns;
use indrive_world::RoadMap;

fn check_town(name: &str) {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let maps = shared.join("maps");
    let map = RoadMap::load(&maps.join(format!("{name}.xodr"))).expect("loads");
    let text = std::fs::read_to_string(maps.join(format!("{name}.carla-waypoints.json"))).unwrap();
    let reading: Reading = serde_json::from_str(&text).unwrap();
    let a = compare(&map, &reading);
    eprintln!("{name}: {}", a.summary());
    assert!(a.passes(), "{name} disagrees with CARLA:\n{}", a.summary());
    assert_eq!(a.missing_ours + a.extra_ours, 0, "waypoint sets differ");
    assert!(a.waypoints > 1000 && a.edges_theirs > 50 && a.projections == 500);
    let builtin = format!("carla-town{}", &name[4..]);
    let file = std::fs::read_to_string(maps.join(format!("{name}.xodr"))).unwrap();
    assert!(
        towns::xodr(&builtin).unwrap() == file,
        "{builtin} is not CARLA's {name}.xodr as ../shared/maps holds it"
    );
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn town01_agrees_with_carla() {
    check_town("Town01");
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn town02_agrees_with_carla() {
    check_town("Town02");
}

/// Town06's many-lane highways: every waypoint and every topology edge agree, the edge of
/// road 48's lane -3 that ends without a successor among them, and its projections as
/// Town01's and Town02's do (lanes that start from zero width, lane offsets that jump
/// where a section ends, straight roads whose elevation bends).
#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn town06_waypoints_and_topology_agree_with_carla() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let maps = shared.join("maps");
    let map = RoadMap::load(&maps.join("Town06.xodr")).expect("loads");
    let text = std::fs::read_to_string(maps.join("Town06.carla-waypoints.json")).unwrap();
    let reading: Reading = serde_json::from_str(&text).unwrap();
    let a = compare(&map, &reading);
    assert_eq!(
        a.missing_ours + a.extra_ours + a.unmatched,
        0,
        "waypoint sets differ"
    );
    assert_eq!(
        a.position_failures + a.heading_failures + a.width_failures,
        0,
        "{}",
        a.summary()
    );
    assert!(
        a.edges_missing.is_empty() && a.edges_extra.is_empty(),
        "topology differs: missing {:?}, extra {:?}",
        a.edges_missing,
        a.edges_extra
    );
    assert_eq!((a.edges_theirs, a.waypoints), (484, 12958));
    assert!(a.passes(), "Town06 disagrees with CARLA:\n{}", a.summary());
}
