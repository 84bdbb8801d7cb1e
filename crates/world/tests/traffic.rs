//! Traffic on its own: no two cars collide, and cars keep moving.

mod common;

use indrive_world::map::towns;
use indrive_world::sim::lights::{LightTiming, TrafficLights};
use indrive_world::sim::traffic::{LaneRules, Traffic, TrafficParams};
use indrive_world::sim::vehicle::VehicleParams;
use indrive_world::RoadMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn run(map: &RoadMap, cars: usize, steps: usize, seed: u64) -> (usize, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let lights = TrafficLights::build(map, LightTiming::default(), &mut rng);
    let rules = LaneRules::build(map);
    let mut t = Traffic::new(map, VehicleParams::default(), TrafficParams::default());
    t.spawn(map, cars, 8, &[], &mut rng);
    assert_eq!(t.cars.len(), cars);
    let mut collisions = 0;
    let mut speed = 0.0;
    for k in 0..steps {
        t.step(
            map,
            &lights,
            &rules,
            None,
            k as f64 * 0.1,
            1.0,
            0.1,
            &mut rng,
        );
        // The boxes kept for the step are the cars' boxes now (respawned cars included).
        assert_eq!(t.boxes().len(), t.cars.len());
        for (b, c) in t.boxes().iter().zip(&t.cars) {
            assert_eq!(*b, t.car_box(c), "step {k}");
        }
        let c = t.collisions();
        if !c.is_empty() {
            collisions += 1;
            if collisions < 3 {
                for &(a, b) in &c {
                    eprintln!(
                        "step {k}: cars {a} and {b} collide: {:?} {:?}",
                        t.cars.get(a).map(|c| (&c.route, c.d, c.state)),
                        t.cars.get(b).map(|c| (&c.route, c.d, c.state))
                    );
                }
            }
        }
        let v = t.cars.iter().map(|c| c.state.speed).sum::<f64>() / cars as f64;
        if std::env::var("TRAFFIC_DEBUG").is_ok() && k % 500 == 0 {
            let stopped = t.cars.iter().filter(|c| c.state.speed < 0.1).count();
            let reserved = t.cars.iter().filter(|c| c.reserved.is_some()).count();
            eprintln!(
                "step {k}: mean speed {v:.2}, stopped {stopped}, holding reservations {reserved}"
            );
        }
        speed += v;
    }
    (collisions, speed / steps as f64)
}

#[test]
fn fifty_cars_ten_thousand_steps_no_collision() {
    let map = towns::builtin("town-seen").unwrap().unwrap();
    let (collisions, mean_speed) = run(&map, 50, 10_000, 1);
    assert_eq!(collisions, 0, "steps with a traffic collision");
    assert!(
        mean_speed > 3.0,
        "traffic is stuck: mean speed {mean_speed}"
    );
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn carla_town_traffic_no_collision() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    for town in ["Town01", "Town02"] {
        let map = RoadMap::load(&shared.join(format!("maps/{town}.xodr"))).unwrap();
        let (collisions, mean_speed) = run(&map, 50, 10_000, 2);
        assert_eq!(collisions, 0, "{town}: steps with a traffic collision");
        // Town02 is small: 50 cars queue at its lights, but the queues keep moving.
        assert!(
            mean_speed > 1.0,
            "{town}: traffic is stuck: mean speed {mean_speed}"
        );
    }
}

/// Whether a point lies inside the nearest driving lane (nearer its centre than half its
/// width).
fn in_a_driving_lane(map: &RoadMap, x: f64, y: f64) -> bool {
    map.project(x, y)
        .is_some_and(|p| p.distance < 0.5 * p.waypoint.width - 1e-6)
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn parked_cars_stand_beside_the_lanes_where_there_is_room_and_routes_keep_wide_lanes() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    for (town, parked_expected) in [("Town01", true), ("Town02", true), ("Town06", false)] {
        let map = RoadMap::load(&shared.join(format!("maps/{town}.xodr"))).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut t = Traffic::new(&map, VehicleParams::default(), TrafficParams::default());
        t.spawn(&map, 50, 40, &[], &mut rng);
        // Town06's shoulders are 1.1 m: no room for a 2 m car beside any lane.
        assert_eq!(!t.parked.is_empty(), parked_expected, "{town}: parked cars");
        for b in &t.parked {
            for (x, y) in b.corners() {
                assert!(
                    !in_a_driving_lane(&map, x, y),
                    "{town}: a parked car's corner ({x:.1}, {y:.1}) is in a driving lane"
                );
            }
        }
        for c in &t.cars {
            for &l in &c.route {
                assert!(
                    !map.narrows(l),
                    "{town}: a car's route takes narrowing lane {l}"
                );
            }
        }
    }
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn a_route_merges_off_a_lane_that_narrows_to_nothing() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let map = RoadMap::load(&shared.join("maps/Town06.xodr")).unwrap();
    // Road 48's lane -3 closes from 3.5 m to nothing (CARLA's reading agrees); whatever
    // leads into it goes on, in routes, to its neighbour -4 on the same section.
    let g = &map.graph;
    let key = |road: i64, lane: i32| {
        (0..g.lanes.len())
            .find(|&i| {
                g.lanes[i].road_id == road && g.lanes[i].lane == lane && g.lanes[i].section == 0
            })
            .unwrap()
    };
    let (closing, beside) = (key(48, -3), key(48, -4));
    assert!(map.narrows(closing) && !map.narrows(beside));
    assert!(g.lanes[closing].min_width < 0.01);
    let into: Vec<usize> = (0..g.lanes.len())
        .filter(|&i| g.lanes[i].successors.contains(&closing))
        .collect();
    assert!(!into.is_empty(), "some lane leads into road 48's lane -3");
    for i in into {
        let next = map.route_successors(i);
        assert!(
            next.contains(&beside) && !next.contains(&closing),
            "{next:?}"
        );
    }
    // Town01 has no narrowing lane: its routes are its successors.
    let t1 = RoadMap::load(&shared.join("maps/Town01.xodr")).unwrap();
    for i in 0..t1.graph.lanes.len() {
        assert!(!t1.narrows(i));
        assert_eq!(t1.route_successors(i), t1.graph.lanes[i].successors);
    }
}
