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
