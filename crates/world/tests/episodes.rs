//! Episodes of the driving world: every end cause on purpose, determinism, the rule-based
//! driver.

mod common;

use std::sync::Arc;

use indrive_world::env::{
    slot, Action, Collider, Density, DrivingEnv, Env, Town, WorldConfig, BEARING_AHEAD, GAP_RANGE,
    VECTOR_STATE,
};
use indrive_world::map::towns;
use indrive_world::task::EndCause;

fn town(name: &str) -> Arc<Town> {
    Town::new(towns::builtin(name).unwrap().unwrap(), 0.25)
}

fn env(cfg: WorldConfig) -> DrivingEnv {
    DrivingEnv::new(town("town-unseen"), cfg).unwrap()
}

fn empty() -> WorldConfig {
    WorldConfig {
        density: Density::Empty,
        ..Default::default()
    }
}

/// A straight lane at least `len` long outside junctions.
fn straight_lane(e: &DrivingEnv, len: f64) -> usize {
    let g = &e.map().graph;
    (0..g.lanes.len())
        .find(|&i| {
            g.lanes[i].junction.is_none() && g.lanes[i].straight && g.lanes[i].length() >= len
        })
        .expect("a long straight lane")
}

/// A lane that ends at a light's stop line, at least `len` long.
fn lane_to_a_light(e: &DrivingEnv, len: f64) -> usize {
    let g = &e.map().graph;
    e.lights()
        .approaches
        .iter()
        .map(|a| a.lane)
        .find(|&l| g.lanes[l].length() >= len)
        .expect("a lane with a light, long enough")
}

fn run(e: &mut DrivingEnv, a: Action, max: usize) -> (EndCause, usize) {
    for k in 0..max {
        let s = e.step(&a).unwrap();
        if let Some(end) = s.end {
            return (end, k + 1);
        }
    }
    panic!("no end in {max} steps");
}

#[test]
fn driving_off_the_road_ends_off_road() {
    let mut e = env(empty());
    e.reset(1);
    let lane = straight_lane(&e, 40.0);
    e.place_ego(lane, 5.0, 5.0);
    let (end, steps) = run(
        &mut e,
        Action {
            steer: -1.0,
            throttle: 0.3,
            brake: 0.0,
        },
        100,
    );
    assert_eq!(end, EndCause::OffRoad);
    assert!(
        steps < 30,
        "took {steps} steps to leave a 4 m lane at full lock"
    );
}

#[test]
fn driving_into_a_parked_car_ends_in_collision() {
    let mut e = env(empty());
    e.reset(2);
    let lane = straight_lane(&e, 40.0);
    e.place_ego(lane, 5.0, 6.0);
    e.place_obstacle(lane, 25.0, 0.0);
    let mut last = None;
    let mut end = None;
    for _ in 0..100 {
        let s = e
            .step(&Action {
                steer: 0.0,
                throttle: 0.5,
                brake: 0.0,
            })
            .unwrap();
        // The obstacle ahead shows as a falling time to collision.
        if let Some(prev) = last {
            if s.end.is_none() {
                assert!(s.info.time_to_collision <= prev + 1e-9);
                assert_eq!(s.info.collision, None);
            }
        }
        last = Some(s.info.time_to_collision);
        if s.end.is_some() {
            end = s.end;
            assert_eq!(s.info.collision, Some(Collider::Parked));
            assert!(
                s.rewards.ca < -10.0,
                "the collision penalty scales with impact: {}",
                s.rewards.ca
            );
            break;
        }
    }
    assert_eq!(end, Some(EndCause::Collision));
}

const COAST: Action = Action {
    steer: 0.0,
    throttle: 0.0,
    brake: 0.0,
};

const BRAKE: Action = Action {
    steer: 0.0,
    throttle: 0.0,
    brake: 1.0,
};

#[test]
fn the_vector_reports_the_gap_to_the_car_ahead_and_the_route_errors() {
    let mut e = env(empty());
    e.reset(2);
    let lane = straight_lane(&e, 40.0);
    e.place_ego(lane, 5.0, 6.0);
    e.place_obstacle(lane, 25.0, 0.0);
    // A car well to the side is in nobody's path: it must not count as ahead.
    e.place_obstacle(lane, 15.0, 3.5);
    let before = e.ego.centre(&e.cfg.vehicle);
    let s = e.step(&COAST).unwrap();
    let after = e.ego.centre(&e.cfg.vehicle);
    let moved = (after.0 - before.0).hypot(after.1 - before.1);
    let v = &s.obs.vector;
    // Centres 20 m apart less the distance moved, less half of each 4.6 m car.
    let gap = 20.0 - moved - 4.6;
    assert!(
        (v[slot::GAP] as f64 - gap).abs() < 1e-3,
        "gap {} against {gap}",
        v[slot::GAP]
    );
    // Closing on a parked car at the ego's own speed.
    assert!(
        (v[slot::CLOSING] - v[slot::SPEED]).abs() < 1e-5 && v[slot::CLOSING] > 5.0,
        "{v:?}"
    );
    // Straight down the lane's centre: no offset, no heading error, the route dead ahead.
    let (lateral, heading, bearing) = (v[slot::LATERAL], v[slot::HEADING_ERROR], v[slot::BEARING]);
    assert!(
        lateral.abs() < 1e-3 && heading.abs() < 1e-3 && bearing.abs() < 1e-3,
        "{v:?}"
    );
    assert_eq!(lateral, s.info.lateral_offset as f32);
    assert_eq!(heading, s.info.heading_error as f32);

    // Beyond the gap's range, or with the driving state off, the vector says so.
    e.clear_traffic();
    let s = e.step(&COAST).unwrap();
    assert_eq!(s.obs.vector[slot::GAP] as f64, GAP_RANGE);
    assert_eq!(s.obs.vector[slot::CLOSING], 0.0);
    let mut off = env(WorldConfig {
        driving_state: false,
        ..empty()
    });
    let o = off.reset(2);
    assert!(o.vector[VECTOR_STATE..].iter().all(|&x| x == 0.0));
    assert!(o.vector[..VECTOR_STATE].iter().all(|x| x.is_finite()));
}

#[test]
fn the_vector_bearing_turns_with_the_route() {
    // On a turning lane (a corner, a turn through a junction) the route 8 m on lies off the car's nose, to
    // the side the lane turns to, by the chord's angle: half the heading the arc turns
    // through over those 8 m.
    let mut e = env(empty());
    e.reset(4);
    let map = e.map();
    let g = &map.graph;
    let (lane, turn) = (0..g.lanes.len())
        .filter(|&i| g.lanes[i].length() > BEARING_AHEAD + 0.5)
        .map(|i| {
            let h0 = map.pose_along(i, 0.0).heading;
            let h1 = map.pose_along(i, BEARING_AHEAD).heading;
            let turn = (h1 - h0 + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            (i, turn)
        })
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .expect("a junction with a turn");
    assert!(
        turn.abs() > 0.3,
        "the sharpest turn found: {turn} rad over 8 m"
    );
    e.place_ego(lane, 0.0, 0.0);
    let s = e.step(&COAST).unwrap();
    let bearing = s.obs.vector[slot::BEARING] as f64;
    assert!(
        (bearing - turn / 2.0).abs() < 0.05,
        "bearing {bearing} rad, half the turn {}",
        turn / 2.0
    );
}

#[test]
fn driving_against_the_lane_ends_wrong_way() {
    let mut e = env(empty());
    e.reset(3);
    let lane = straight_lane(&e, 40.0);
    // On the left lane of the same road, facing against its traffic.
    let map = e.map();
    let gl = &map.graph.lanes[lane];
    let other = map
        .graph
        .lane(gl.road, gl.section, -gl.lane)
        .expect("two-way road");
    let len = map.graph.lanes[other].length();
    e.place_ego(lane, 10.0, 3.0);
    // Turn the car around onto the opposite lane's centre, heading the way the ego lane goes.
    let p = e.map().pose_along(other, len - 10.0);
    e.ego = indrive_world::sim::vehicle::VehicleState::from_centre(
        p.x,
        p.y,
        p.heading + std::f64::consts::PI,
        3.0,
        &e.cfg.vehicle,
    );
    let (end, steps) = run(
        &mut e,
        Action {
            steer: 0.0,
            throttle: 0.2,
            brake: 0.0,
        },
        50,
    );
    assert_eq!(end, EndCause::WrongWay);
    assert_eq!(steps, 10, "one second against the lane");
}

#[test]
fn standing_still_ends_in_a_stall() {
    let cfg = WorldConfig {
        stall_seconds: 5.0,
        ..empty()
    };
    let mut e = env(cfg);
    e.reset(4);
    let (end, steps) = run(
        &mut e,
        Action {
            steer: 0.0,
            throttle: 0.0,
            brake: 1.0,
        },
        100,
    );
    assert_eq!(end, EndCause::Stall);
    assert_eq!(steps, 50);
}

#[test]
fn where_only_standing_free_counts_waiting_behind_a_car_or_at_a_red_light_is_no_stall() {
    use indrive_world::sim::lights::LightState;
    let world = |free_only| {
        env(WorldConfig {
            stall_seconds: 5.0,
            stall_free_only: free_only,
            ..empty()
        })
    };
    // Behind a parked car 2.4 m ahead: a stall after 5 s only where all standing counts.
    for free_only in [false, true] {
        let mut e = world(free_only);
        e.reset(4);
        let lane = straight_lane(&e, 40.0);
        e.place_ego(lane, 5.0, 0.0);
        e.place_obstacle(lane, 12.0, 0.0);
        let ended = (1..=100).find(|_| e.step(&BRAKE).unwrap().end.is_some());
        if free_only {
            assert_eq!(ended, None, "waiting behind a car");
            // With the road cleared the clock starts then: 5 s to the stall.
            e.clear_traffic();
            assert_eq!(run(&mut e, BRAKE, 100), (EndCause::Stall, 50));
        } else {
            assert_eq!(ended, Some(50));
        }
    }
    // 8 m (centre) before a light's line: the clock runs from the green on.
    let mut e = world(true);
    e.reset(3);
    let g = &e.map().graph;
    let lane = lane_to_a_light(&e, 20.0);
    let light = e.lights().approach_of(lane).unwrap();
    let at = g.lanes[lane].length() - 8.0;
    e.place_ego(lane, at, 0.0);
    let mut green_for = 0;
    let mut stalled = false;
    for _ in 0..700 {
        let s = e.step(&BRAKE).unwrap();
        let green = e.lights().state(light, e.time()) == LightState::Green;
        green_for = if green { green_for + 1 } else { 0 };
        if let Some(end) = s.end {
            assert_eq!((end, green_for), (EndCause::Stall, 50), "5 s of green");
            stalled = true;
            break;
        }
    }
    assert!(stalled, "standing through a green light is a stall");
}

#[test]
fn the_vector_counts_the_seconds_stood_free() {
    let world = |clock| {
        env(WorldConfig {
            stall_seconds: 1e6,
            standing_clock: clock,
            ..empty()
        })
    };
    // Behind a parked car 2.4 m ahead the clock stands at 0; with the road cleared it
    // counts a tenth of a second a step; driving off puts it back to 0.
    for clock in [true, false] {
        let mut e = world(clock);
        e.reset(4);
        let lane = straight_lane(&e, 40.0);
        e.place_ego(lane, 5.0, 0.0);
        e.place_obstacle(lane, 12.0, 0.0);
        for _ in 0..30 {
            assert_eq!(e.step(&BRAKE).unwrap().obs.vector[slot::STOOD_FREE], 0.0);
        }
        e.clear_traffic();
        let mut last = 0.0;
        for k in 1..=40 {
            let v = e.step(&BRAKE).unwrap().obs.vector[slot::STOOD_FREE] as f64;
            let want = if clock { 0.1 * k as f64 } else { 0.0 };
            assert!((v - want).abs() < 1e-4, "step {k}: {v} s, want {want}");
            assert!((e.stood_free() - 0.1 * k as f64).abs() < 1e-9);
            last = v;
        }
        assert_eq!(last > 3.9, clock);
        let go = Action {
            steer: 0.0,
            throttle: 1.0,
            brake: 0.0,
        };
        let moved = (0..30).map(|_| e.step(&go).unwrap()).last().unwrap();
        assert_eq!(moved.obs.vector[slot::STOOD_FREE], 0.0, "moving");
    }
    // 8 m (centre) before a red light's line the clock waits for the green.
    use indrive_world::sim::lights::LightState;
    let mut e = world(true);
    e.reset(3);
    let lane = lane_to_a_light(&e, 20.0);
    let light = e.lights().approach_of(lane).unwrap();
    let at = e.map().graph.lanes[lane].length() - 8.0;
    e.place_ego(lane, at, 0.0);
    let mut green_for = 0;
    let mut seen_green = false;
    for _ in 0..400 {
        let v = e.step(&BRAKE).unwrap().obs.vector[slot::STOOD_FREE] as f64;
        let green = e.lights().state(light, e.time()) == LightState::Green;
        green_for = if green { green_for + 1 } else { 0 };
        seen_green |= green;
        assert!(
            (v - 0.1 * green_for as f64).abs() < 1e-4,
            "{v} s, {green_for} steps of green"
        );
    }
    assert!(seen_green);
}

#[test]
fn route_progress_counts_the_metres_driven_since_the_start() {
    let mut e = env(empty());
    for seed in 0..5 {
        e.reset(seed);
        let (mut driven, mut last) = (0.0, 0.0);
        for _ in 0..40 {
            let s = e
                .step(&Action {
                    steer: 0.0,
                    throttle: 0.5,
                    brake: 0.0,
                })
                .unwrap();
            driven += s.info.distance;
            last = s.info.route_progress;
            if s.end.is_some() {
                break;
            }
        }
        // Straight on from the spawn point, along the lane: the progress is the distance.
        assert!(
            driven > 5.0 && (last - driven).abs() < 0.05 * driven,
            "{last} {driven}"
        );
    }
}

#[test]
fn finishing_the_budget_is_success() {
    let cfg = WorldConfig {
        episode_steps: 30,
        ..empty()
    };
    let mut e = env(cfg);
    e.reset(5);
    let lane = straight_lane(&e, 40.0);
    e.place_ego(lane, 5.0, 0.0);
    let mut last = None;
    for _ in 0..30 {
        last = Some(
            e.step(&Action {
                steer: 0.0,
                throttle: 0.2,
                brake: 0.0,
            })
            .unwrap(),
        );
    }
    let last = last.unwrap();
    assert_eq!(last.end, Some(EndCause::Success));
    assert!(last.truncated && !last.terminated);
    assert!(
        e.step(&Action::default()).is_err(),
        "an ended episode takes no more steps"
    );
}

#[test]
fn nan_actions_are_errors_and_out_of_range_is_clipped() {
    let mut e = env(empty());
    e.reset(6);
    assert!(e
        .step(&Action {
            steer: f64::NAN,
            throttle: 0.0,
            brake: 0.0
        })
        .is_err());
    let s = e
        .step(&Action {
            steer: 5.0,
            throttle: 2.0,
            brake: -1.0,
        })
        .unwrap();
    assert_eq!(&s.obs.vector[slot::STEER..=slot::BRAKE], &[1.0, 1.0, 0.0]);
}

fn episode_hash(seed: u64, steps: usize) -> (u64, usize) {
    use std::hash::{Hash, Hasher};
    let cfg = WorldConfig {
        density: Density::Moderate,
        ..Default::default()
    };
    let mut e = env(cfg);
    let mut h = std::collections::hash_map::DefaultHasher::new();
    e.reset(seed).bev.hash(&mut h);
    let mut n = 0;
    for k in 0..steps {
        let a = if k % 7 == 0 {
            Action {
                steer: 0.1,
                throttle: 0.4,
                brake: 0.0,
            }
        } else {
            e.autopilot()
        };
        let s = e.step(&a).unwrap();
        s.obs.bev.hash(&mut h);
        s.rewards.lfca.to_bits().hash(&mut h);
        n += 1;
        if s.end.is_some() {
            break;
        }
    }
    (h.finish(), n)
}

#[test]
fn same_seed_same_episode_bit_for_bit() {
    let a = episode_hash(11, 600);
    let b = episode_hash(11, 600);
    assert_eq!(a, b);
    assert!(a.1 > 100);
    assert_ne!(
        episode_hash(12, 600).0,
        a.0,
        "another seed, another episode"
    );
}

/// CARLA's Town06, highways of up to six lanes a side with merges and ramps: the
/// rule-based driver keeps to lanes it can drive, meets no parked car (there is no room
/// for one beside Town06's lanes) and succeeds as in the one-lane towns.
#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn autopilot_drives_carla_town06_in_moderate_traffic() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let map = indrive_world::RoadMap::load(&shared.join("maps/Town06.xodr")).unwrap();
    let mut e = DrivingEnv::new(Town::new(map, 0.25), WorldConfig::default()).unwrap();
    let (n, mut ok) = (10, 0);
    for ep in 0..n {
        e.reset(7 * 7919 + ep);
        loop {
            let a = e.autopilot();
            let s = e.step(&a).unwrap();
            assert_ne!(s.info.collision, Some(Collider::Parked), "episode {ep}");
            if let Some(end) = s.end {
                ok += (end == EndCause::Success) as usize;
                if end != EndCause::Success {
                    eprintln!("Town06 episode {ep}: {end:?} at step {}", s.info.step);
                }
                break;
            }
        }
    }
    assert!(ok >= n as usize - 1, "Town06: {ok} of {n} successes");
}

#[test]
fn autopilot_succeeds_in_moderate_traffic() {
    for name in towns::NAMES {
        let t = town(name);
        let mut e = DrivingEnv::new(t, WorldConfig::default()).unwrap();
        let mut ok = 0;
        let n = 10;
        for ep in 0..n {
            e.reset(100 + ep);
            loop {
                let a = e.autopilot();
                let s = e.step(&a).unwrap();
                if let Some(end) = s.end {
                    if end == EndCause::Success {
                        ok += 1;
                    } else {
                        eprintln!("{name} episode {ep}: {end:?} at step {}", s.info.step);
                    }
                    break;
                }
            }
        }
        assert!(ok >= n - 1, "{name}: {ok} of {n} successes");
    }
}

#[test]
fn the_schedule_redraws_weather_and_density() {
    use indrive_world::sim::weather::Weather;
    let cfg = WorldConfig {
        schedule_every: 20,
        episode_steps: 25,
        ..empty()
    };
    let mut e = env(cfg);
    let mut seen = std::collections::HashSet::new();
    for ep in 0..12 {
        e.reset(ep);
        // Before any schedule is due the configured weather and density hold.
        if ep == 0 {
            assert_eq!((e.weather, e.density), (Weather::Clear, Density::Empty));
        }
        seen.insert((e.weather, e.density));
        for _ in 0..25 {
            let a = e.autopilot();
            if e.step(&a).unwrap().end.is_some() {
                break;
            }
        }
    }
    assert!(
        seen.len() >= 3,
        "weather and density were redrawn: {seen:?}"
    );
    // Rain takes grip: the same full brake from 10 m/s stops later than on a dry road.
    let stop = |w: Weather| {
        let mut e = env(WorldConfig {
            weather: w,
            ..empty()
        });
        e.reset(1);
        let lane = straight_lane(&e, 40.0);
        e.place_ego(lane, 2.0, 10.0);
        let x0 = e.route_progress();
        while e.ego.speed > 0.0 {
            e.step(&Action {
                steer: 0.0,
                throttle: 0.0,
                brake: 1.0,
            })
            .unwrap();
        }
        e.route_progress() - x0
    };
    let (dry, rain) = (stop(Weather::Clear), stop(Weather::Rain));
    assert!(
        rain > 1.3 * dry,
        "stopping distance dry {dry:.2} m, rain {rain:.2} m"
    );
}

/// What crossing a stop line did: steps that said the ego ran a red light, and the end
/// and lane-following reward of the step that crossed.
struct Crossing {
    ran: usize,
    end: Option<EndCause>,
}

/// Drives through the stop line of a lit approach once its light shows `want`, in a world
/// of `cfg` (no traffic).
fn cross_stop_line_at(want: indrive_world::sim::lights::LightState, cfg: WorldConfig) -> Crossing {
    let mut e = env(cfg);
    e.reset(4);
    let a = e
        .lights()
        .approaches
        .iter()
        .position(|a| {
            e.map().graph.lanes[a.lane].straight && e.map().graph.lanes[a.lane].length() > 20.0
        })
        .expect("a straight lit approach");
    let lane = e.lights().approaches[a].lane;
    let len = e.map().graph.lanes[lane].length();
    e.place_ego(lane, len - 2.0, 0.0);
    let hold = Action {
        steer: 0.0,
        throttle: 0.0,
        brake: 1.0,
    };
    // Wait, standing, for the light; the stall limit is 60 s and a cycle is shorter.
    let mut waited = 0;
    while e.lights().state(a, e.time()) != want {
        let s = e.step(&hold).unwrap();
        assert!(s.end.is_none() && !s.info.ran_red_light);
        waited += 1;
        assert!(waited < 590, "the light never turned {want:?}");
    }
    let go = Action {
        steer: 0.0,
        throttle: 1.0,
        brake: 0.0,
    };
    // 2 m to the line at full throttle: well within the phase that has just begun.
    let mut out = Crossing { ran: 0, end: None };
    let mut crossed = false;
    for _ in 0..20 {
        let s = e.step(&go).unwrap();
        out.ran += s.info.ran_red_light as usize;
        if !crossed && e.route_ahead()[0] != lane {
            crossed = true;
            out.end = s.end;
        }
        if s.end.is_some() {
            break;
        }
    }
    assert!(e.route_ahead()[0] != lane, "the ego never crossed the line");
    out
}

#[test]
fn crossing_a_stop_line_on_red_is_reported_once_and_on_green_never() {
    use indrive_world::sim::lights::LightState;
    let red = cross_stop_line_at(LightState::Red, empty());
    assert_eq!((red.ran, red.end), (1, None), "the paper's episodes go on");
    assert_eq!(cross_stop_line_at(LightState::Green, empty()).ran, 0);
}

#[test]
fn the_steps_report_the_metres_driven_under_any_action_repeat() {
    let drive = Action {
        steer: 0.0,
        throttle: 0.2,
        brake: 0.0,
    };
    let mut e = env(empty());
    e.reset(8);
    let lane = straight_lane(&e, 40.0);
    e.place_ego(lane, 2.0, 6.0);
    let start = e.route_progress();
    let mut metres = 0.0;
    for _ in 0..30 {
        let s = e.step(&drive).unwrap();
        assert_eq!(s.info.periods, 1);
        assert!(s.info.distance >= 0.0);
        metres += s.info.distance;
    }
    // Straight down the lane's centre the route advances as far as the car drove.
    let along = e.route_progress() - start;
    assert!(along > 10.0, "{along} m");
    assert!(
        (metres - along).abs() < 0.01 * along,
        "{metres} m against {along} m"
    );
    // The same 30 periods as 10 decisions of 3: the same metres, counted in 30 periods.
    let mut inner = env(empty());
    inner.reset(8);
    inner.place_ego(lane, 2.0, 6.0);
    let mut e3 = indrive_world::repeat::ActionRepeat::new(inner, 3).unwrap();
    let (mut metres3, mut periods3) = (0.0, 0);
    for _ in 0..10 {
        let s = e3.step(&drive).unwrap();
        metres3 += s.info.distance;
        periods3 += s.info.periods;
    }
    assert_eq!(periods3, 30);
    assert!(
        (metres3 - metres).abs() < 1e-9,
        "{metres3} m against {metres} m"
    );
}
