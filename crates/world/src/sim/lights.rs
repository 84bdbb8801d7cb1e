//! Traffic lights: one per approach of every junction, cycling per junction.
//!
//! An approach is a driving lane that leads into a junction; its light stands at the
//! lane's end (the stop line). The approaches of a junction are split by axis (those
//! whose headings are parallel or opposite share a phase) and the phases take turns:
//! green, yellow, all red. Each junction starts at its own seeded offset in the cycle.
//! The map's own signal records are drawn on map pictures; the cycling lights are made
//! from the lane graph so that every map, with or without signals, gets them.

use std::collections::BTreeMap;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::map::RoadMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LightState {
    Red,
    Yellow,
    Green,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LightTiming {
    pub green: f64,
    pub yellow: f64,
    pub all_red: f64,
}

impl Default for LightTiming {
    fn default() -> Self {
        LightTiming {
            green: 12.0,
            yellow: 3.0,
            all_red: 2.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Approach {
    /// The graph lane that ends at the stop line.
    pub lane: usize,
    pub junction: i64,
    /// Phase group within the junction.
    pub group: usize,
    /// Stop line centre and the lane's heading there.
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub width: f64,
}

#[derive(Debug, Clone)]
pub struct TrafficLights {
    pub approaches: Vec<Approach>,
    /// Approach index of each graph lane that has one.
    by_lane: Vec<Option<u32>>,
    /// Per junction (by order of first approach): offset in the cycle and group count.
    junction_of: Vec<usize>,
    offsets: Vec<f64>,
    groups: Vec<usize>,
    pub timing: LightTiming,
}

impl TrafficLights {
    /// Lights for every approach of every junction of `map`; cycle offsets from `rng`.
    pub fn build(map: &RoadMap, timing: LightTiming, rng: &mut impl Rng) -> Self {
        let g = &map.graph;
        // junction id -> approaches (lane, heading at its end)
        let mut per_junction: BTreeMap<i64, Vec<(usize, f64)>> = BTreeMap::new();
        for (li, lane) in g.lanes.iter().enumerate() {
            if lane.junction.is_some() {
                continue;
            }
            let junction = lane.successors.iter().find_map(|&n| g.lanes[n].junction);
            if let Some(j) = junction {
                let end = map.pose_along(li, lane.length());
                per_junction.entry(j).or_default().push((li, end.heading));
            }
        }
        let mut approaches = Vec::new();
        let mut junction_of = Vec::new();
        let mut groups = Vec::new();
        let mut offsets = Vec::new();
        let period = 2.0 * (timing.green + timing.yellow + timing.all_red);
        for (j, list) in per_junction {
            // Axis of each approach: heading modulo pi, grouped within 30 degrees.
            let mut axes: Vec<f64> = Vec::new();
            let ji = groups.len();
            for (lane, heading) in list {
                let axis = heading.rem_euclid(std::f64::consts::PI);
                let near = |a: f64| {
                    let d = (a - axis).abs();
                    d.min(std::f64::consts::PI - d) < 30f64.to_radians()
                };
                let group = match axes.iter().position(|&a| near(a)) {
                    Some(gi) => gi,
                    None => {
                        axes.push(axis);
                        axes.len() - 1
                    }
                };
                let end = map.pose_along(lane, g.lanes[lane].length());
                approaches.push(Approach {
                    lane,
                    junction: j,
                    group: group.min(1),
                    x: end.x,
                    y: end.y,
                    heading: end.heading,
                    width: end.width,
                });
                junction_of.push(ji);
            }
            groups.push(axes.len().min(2));
            offsets.push(rng.gen_range(0.0..period));
        }
        let mut by_lane = vec![None; g.lanes.len()];
        for (i, a) in approaches.iter().enumerate() {
            by_lane[a.lane] = Some(i as u32);
        }
        TrafficLights {
            approaches,
            by_lane,
            junction_of,
            offsets,
            groups,
            timing,
        }
    }

    /// The approach whose stop line ends graph lane `lane`, if any.
    pub fn approach_of(&self, lane: usize) -> Option<usize> {
        self.by_lane
            .get(lane)
            .copied()
            .flatten()
            .map(|i| i as usize)
    }

    /// State of approach `i`'s light at time `t` seconds.
    pub fn state(&self, i: usize, t: f64) -> LightState {
        let ji = self.junction_of[i];
        if self.groups[ji] < 2 {
            return LightState::Green;
        }
        let LightTiming {
            green,
            yellow,
            all_red,
        } = self.timing;
        let phase = green + yellow + all_red;
        let u = (t + self.offsets[ji]).rem_euclid(2.0 * phase);
        let own = if self.approaches[i].group == 0 {
            u
        } else {
            (u + phase).rem_euclid(2.0 * phase)
        };
        if own < green {
            LightState::Green
        } else if own < green + yellow {
            LightState::Yellow
        } else {
            LightState::Red
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn crossing_axes_are_never_green_together() {
        let map = crate::map::towns::builtin("town-seen").unwrap().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let lights = TrafficLights::build(&map, LightTiming::default(), &mut rng);
        assert!(lights.approaches.len() >= 36);
        let mut t = 0.0;
        while t < 80.0 {
            for (i, a) in lights.approaches.iter().enumerate() {
                for (k, b) in lights.approaches.iter().enumerate() {
                    if a.junction == b.junction && a.group != b.group {
                        let both = lights.state(i, t) != LightState::Red
                            && lights.state(k, t) != LightState::Red;
                        assert!(!both, "junction {} at t={t}", a.junction);
                    }
                }
            }
            t += 0.5;
        }
        // Every light is green some of the time and red some of the time.
        for i in 0..lights.approaches.len() {
            let states: Vec<_> = (0..68).map(|k| lights.state(i, k as f64 * 0.5)).collect();
            assert!(states.contains(&LightState::Green) && states.contains(&LightState::Red));
        }
    }
}
