//! The lane graph's own queries: exact projection, neighbours, waypoints by (road, lane, s).

mod common;

use indrive_world::map::reading::Reading;
use indrive_world::map::{angle_diff, LaneType};
use indrive_world::RoadMap;

fn town(name: &str) -> Option<(RoadMap, Reading)> {
    let shared = common::shared_dir()?;
    let maps = shared.join("maps");
    let map = RoadMap::load(&maps.join(format!("{name}.xodr"))).unwrap();
    let text = std::fs::read_to_string(maps.join(format!("{name}.carla-waypoints.json"))).unwrap();
    Some((map, serde_json::from_str(&text).unwrap()))
}

/// A point 0.8 m left of every CARLA waypoint outside junctions projects back onto the same
/// lane at the same s, 0.8 m off the centre: the projection is the true foot point.
#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn exact_projection_recovers_offset_points() {
    for name in ["Town01", "Town02"] {
        let Some((map, reading)) = town(name) else {
            return;
        };
        let mut checked = 0;
        // At a lane's very ends the next lane is just as near, so both answers are right.
        let inside = |w: &&indrive_world::map::reading::ReadingWaypoint| {
            let len = map.road(w.road).unwrap().length;
            !w.junction && w.s > 0.5 && w.s < len - 0.5
        };
        for w in reading.waypoints.iter().filter(inside) {
            let off = 0.8;
            let (qx, qy) = (w.x - off * w.heading.sin(), w.y + off * w.heading.cos());
            let p = map.project(qx, qy).expect("a lane is near");
            assert_eq!(
                (p.waypoint.road_id, p.waypoint.lane),
                (w.road, w.lane),
                "{name} {w:?}"
            );
            assert!(
                (p.waypoint.s - w.s).abs() < 0.01,
                "{name}: s {} vs {}",
                p.waypoint.s,
                w.s
            );
            assert!(
                (p.lateral - off).abs() < 0.01,
                "{name}: lateral {}",
                p.lateral
            );
            assert!((p.distance - off).abs() < 0.01);
            checked += 1;
        }
        assert!(checked > 1000);
    }
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn waypoint_xodr_matches_carla() {
    let Some((map, reading)) = town("Town01") else {
        return;
    };
    for w in reading.waypoints.iter().step_by(7) {
        let ours = map.waypoint_xodr(w.road, w.lane, w.s).unwrap();
        assert!((ours.x - w.x).hypot(ours.y - w.y) < 0.02);
        assert!(angle_diff(ours.heading, w.heading) < 0.2f64.to_radians());
    }
    assert!(
        map.waypoint_xodr(10, -1, 1.0e4).is_none(),
        "s beyond the road"
    );
    assert!(map.waypoint_xodr(10, -7, 1.0).is_none(), "no such lane");
    assert!(
        map.waypoint_xodr(123_456, -1, 1.0).is_none(),
        "no such road"
    );
}

#[test]
#[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
fn neighbours_of_a_two_way_road() {
    let Some((map, _)) = town("Town01") else {
        return;
    };
    let wp = map.waypoint_xodr(10, -1, 20.0).unwrap();
    let left = map.left_lane(&wp).unwrap();
    assert_eq!(
        (left.lane, left.kind, left.same_direction),
        (1, LaneType::Driving, false)
    );
    let lw = left.waypoint.unwrap();
    // The opposite lane is 4 m to the left and runs the other way.
    assert!(((lw.x - wp.x).hypot(lw.y - wp.y) - 4.0).abs() < 1e-6);
    assert!((angle_diff(lw.heading, wp.heading) - std::f64::consts::PI).abs() < 1e-6);
    let right = map.right_lane(&wp).unwrap();
    assert_eq!((right.lane, right.kind), (-2, LaneType::Shoulder));
    assert!(
        right.waypoint.is_none(),
        "a shoulder is not in the driving graph"
    );
}

#[test]
fn multi_lane_neighbours_run_the_same_way() {
    let map = RoadMap::load(&common::data_dir().join("poly.xodr")).unwrap();
    let wp = map.waypoint_xodr(1, -1, 10.0).unwrap();
    let right = map.right_lane(&wp).unwrap();
    assert_eq!((right.lane, right.same_direction), (-2, true));
    let wp2 = map.waypoint_xodr(1, 2, 10.0).unwrap();
    let left = map.left_lane(&wp2).unwrap();
    assert_eq!((left.lane, left.same_direction), (1, true));
}

#[test]
fn projection_far_from_any_road_still_answers() {
    let map = RoadMap::load(&common::data_dir().join("loop.xodr")).unwrap();
    // The ring has radius 30 around the origin: from the centre, every lane is far.
    let p = map.project(0.0, 0.0).unwrap();
    assert!(p.distance > 20.0);
    let p = map.project(5000.0, -3000.0).unwrap();
    assert!(p.distance > 5000.0);
    assert!(map.project(f64::NAN, 0.0).is_none());
}

/// The lane's turn around a place, by hand on the built-in town-seen's road 0 (a straight
/// of 77.07 m, then an arc of curvature -0.1 for 15.71 m: a right-hand quarter turn for
/// lane -1, a left-hand one for lane 1, which drives against s). The turn is over s, the
/// road's length, so 10 m of s in the arc turn either lane by 1 rad.
#[test]
fn a_lane_turns_by_its_arc_and_its_direction() {
    let map = indrive_world::map::towns::builtin("town-seen");
    let map = map.unwrap().unwrap();
    let check = |lane, s, half, want: f64| {
        let got = map.lane_turn(0, lane, s, half).unwrap();
        assert!(
            (got - want).abs() < 1e-6,
            "lane {lane} at {s}: {got} against {want}"
        );
    };
    check(-1, 85.0, 5.0, -1.0);
    check(1, 85.0, 5.0, 1.0);
    // Half in the arc: from s 72 to 82, the last 4.93 m of it.
    check(-1, 77.0, 5.0, -0.1 * (82.0 - 77.074_569_909_945_44));
    // The whole arc and more: a quarter turn, whatever lies beyond on the straights.
    let quarter = std::f64::consts::FRAC_PI_2;
    check(-1, 85.0, 30.0, -quarter);
    check(1, 85.0, 30.0, quarter);
    // On the straight, none.
    check(-1, 40.0, 5.0, 0.0);
    // No such lane or road, or s beyond the road: no answer.
    assert!(map.lane_turn(0, -2, 40.0, 5.0).is_none());
    assert!(map.lane_turn(9999, -1, 40.0, 5.0).is_none());
    assert!(map.lane_turn(0, -1, 400.0, 5.0).is_none());
}

/// The interpolated pose of the simulation's hot loop stays within a chord's reach of the
/// exact lane pose on every lane of the built-in towns and CARLA's: between two samples h
/// apart whose exact headings differ by θ, at most hθ/4 off the centre line (the sagitta
/// of an arc is hθ/8; a kink between geometries peaks at hθ/4) plus the chord's cut of a
/// cubic lane offset t(s), the heading between the ends' and
/// the width within the two samples' difference, and under 5 cm along the lane. A pose taken from the wrong pair of
/// samples breaks these bounds by metres.
#[test]
fn interpolated_poses_follow_the_exact_centre_line() {
    use indrive_world::map::{lane_pose, towns};
    let mut maps: Vec<(String, RoadMap)> = towns::NAMES
        .iter()
        .map(|n| (n.to_string(), towns::load(n).unwrap()))
        .collect();
    if let Some(shared) = common::shared_dir() {
        for name in ["Town01", "Town02", "Town06"] {
            let path = shared.join("maps").join(format!("{name}.xodr"));
            maps.push((name.into(), RoadMap::load(&path).unwrap()));
        }
    }
    for (name, map) in &maps {
        let mut worst = 0f64;
        for gl in &map.graph.lanes {
            let road = &map.roads[gl.road];
            let exact = |s: f64| lane_pose(road, gl.section, gl.lane, s).unwrap();
            for w in gl.samples.windows(2) {
                let (a, b) = (exact(w[0].s), exact(w[1].s));
                let h = (w[1].s - w[0].s).max((a.x - b.x).hypot(a.y - b.y));
                let turn = angle_diff(a.heading, b.heading);
                for f in [0.1, 0.25, 0.5, 0.75, 0.9] {
                    let s = w[0].s + f * (w[1].s - w[0].s);
                    let (p, e) = (gl.pose_at(s), exact(s));
                    // Across the lane and along it: s runs at the reference line's pace,
                    // which on a curve differs from the lane centre's, so the pose may slip
                    // a few millimetres along the lane where a line meets an arc.
                    let (dx, dy) = (p.x - e.x, p.y - e.y);
                    let off = (dy * e.heading.cos() - dx * e.heading.sin()).abs();
                    let slip = (dx * e.heading.cos() + dy * e.heading.sin()).abs();
                    let at = format!("{name} road {} lane {} s {s:.2}", gl.road_id, gl.lane);
                    // Where a lane opens, closes or steps in width, t is not linear in s, and
                    // the chord cuts it too.
                    let t_cut = (a.t + f * (b.t - a.t) - e.t).abs();
                    assert!(off <= h * turn / 4.0 + t_cut + 1e-3, "{at}: {off:.4} m off");
                    assert!(slip < 0.05, "{at}: {slip:.4} m along");
                    let spread =
                        angle_diff(a.heading, e.heading).max(angle_diff(b.heading, e.heading));
                    assert!(angle_diff(p.heading, e.heading) <= spread + 1e-6, "{at}");
                    assert!(
                        (p.width - e.width).abs() <= (a.width - b.width).abs() + 1e-6,
                        "{at}"
                    );
                    worst = worst.max(off);
                }
            }
            // At a sample the pose is the exact one.
            let s = gl.samples[1].s;
            assert!((gl.pose_at(s).x - exact(s).x).abs() < 1e-9, "{name}");
        }
        eprintln!(
            "{name}: interpolated poses at most {:.1} cm off",
            100.0 * worst
        );
    }
}
