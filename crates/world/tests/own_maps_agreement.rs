//! Our reading of our own maps against CARLA 0.9.16's reading of the same files.
//!
//! The readings in tests/data were made with `shared/tools/carla_oracle.py` (carla==0.9.16)
//! from the .xodr files beside them: the built-in towns as `indrive map xodr` writes them
//! and the hand-made maps of `make_test_maps.py` (spirals, cubic lane offset, a lane that
//! opens with a cubic width, multi-lane roads, paramPoly3 both ways, poly3, a ring linked
//! end to end with one road drawn backwards).

mod common;

use indrive_world::map::agreement::compare;
use indrive_world::map::reading::Reading;
use indrive_world::map::towns;
use indrive_world::RoadMap;

fn check(name: &str) {
    let dir = common::data_dir();
    let map = RoadMap::load(&dir.join(format!("{name}.xodr"))).expect("loads");
    let text = std::fs::read_to_string(dir.join(format!("{name}.carla-waypoints.json"))).unwrap();
    let reading: Reading = serde_json::from_str(&text).unwrap();
    let a = compare(&map, &reading);
    assert!(a.passes(), "{name} disagrees with CARLA:\n{}", a.summary());
    assert_eq!(
        a.missing_ours + a.extra_ours,
        0,
        "{name}: waypoint sets differ\n{}",
        a.summary()
    );
    assert!(a.waypoints > 100 && a.projections == 500);
}

#[test]
fn spirals_offsets_and_opening_lane_agree() {
    check("curves");
}

#[test]
fn param_poly3_and_poly3_agree() {
    check("poly");
}

#[test]
fn ring_with_reversed_road_agrees() {
    check("loop");
}

#[test]
fn builtin_towns_agree_and_are_what_the_files_hold() {
    for name in towns::GENERATED {
        // The committed file is exactly the built-in town, so CARLA's reading is of it.
        let file =
            std::fs::read_to_string(common::data_dir().join(format!("{name}.xodr"))).unwrap();
        assert_eq!(
            file,
            towns::xodr(name).unwrap(),
            "{name}.xodr is stale: rewrite it with `indrive map xodr`"
        );
        check(name);
    }
}
