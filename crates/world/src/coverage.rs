//! How much of a town a driver has covered: the share of driving-lane length driven (in
//! 5 m bins of every lane) and the distinct junction turns taken (entering a junction
//! lane from a given lane). A bin counts once the car has driven into it from another bin
//! of the same episode: where an episode puts the car down is not covered by being put
//! there, so a driver that crashes and respawns covers no more than it drove.

use std::collections::HashSet;

use serde::{Deserialize, Serialize};

use crate::RoadMap;

/// What a run's coverage has gathered, as a checkpoint keeps it.
#[derive(Serialize, Deserialize)]
struct Record {
    visited: Vec<Vec<bool>>,
    driven: f64,
    turns: Vec<(usize, usize)>,
}

/// Length of the bins lanes are cut into, metres.
pub const BIN_M: f64 = 5.0;

#[derive(Debug, Clone)]
pub struct Coverage {
    visited: Vec<Vec<bool>>,
    lengths: Vec<f64>,
    driven: f64,
    total: f64,
    turns: HashSet<(usize, usize)>,
    all_turns: usize,
    last: Option<usize>,
    /// The lane and bin of the episode's last visit.
    last_bin: Option<(usize, usize)>,
}

impl Coverage {
    pub fn new(map: &RoadMap) -> Self {
        let g = &map.graph;
        let visited = g
            .lanes
            .iter()
            .map(|l| vec![false; (l.length() / BIN_M).ceil().max(1.0) as usize])
            .collect();
        let lengths = g.lanes.iter().map(|l| l.length()).collect();
        let total = g.lanes.iter().map(|l| l.length()).sum();
        let all_turns = g
            .lanes
            .iter()
            .filter(|l| l.junction.is_none())
            .map(|l| {
                l.successors
                    .iter()
                    .filter(|&&n| g.lanes[n].junction.is_some())
                    .count()
            })
            .sum();
        Coverage {
            visited,
            lengths,
            driven: 0.0,
            total,
            turns: HashSet::new(),
            all_turns,
            last: None,
            last_bin: None,
        }
    }

    /// Records the driver at graph lane `lane`, travel distance `d` along it.
    pub fn visit(&mut self, map: &RoadMap, lane: usize, d: f64) {
        let bins = &mut self.visited[lane];
        let k = ((d.max(0.0) / BIN_M) as usize).min(bins.len() - 1);
        let entered = self.last_bin.is_some_and(|b| b != (lane, k));
        if entered && !bins[k] {
            bins[k] = true;
            let len = self.lengths[lane];
            self.driven += BIN_M.min(len - k as f64 * BIN_M);
        }
        self.last_bin = Some((lane, k));
        if let Some(prev) = self.last {
            if prev != lane
                && map.graph.lanes[lane].junction.is_some()
                && map.graph.lanes[prev].junction.is_none()
            {
                self.turns.insert((prev, lane));
            }
        }
        self.last = Some(lane);
    }

    /// A new episode: the next visit starts no turn and covers no bin.
    pub fn restart(&mut self) {
        self.last = None;
        self.last_bin = None;
    }

    /// The bins and turns covered so far, for a checkpoint (JSON).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut turns: Vec<(usize, usize)> = self.turns.iter().copied().collect();
        turns.sort_unstable();
        let r = Record {
            visited: self.visited.clone(),
            driven: self.driven,
            turns,
        };
        serde_json::to_vec(&r).expect("a coverage record is plain data")
    }

    /// Takes back what `to_bytes` gave for the same town; the episode under way is not
    /// part of it (a resumed run starts new episodes).
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        let r: Record =
            serde_json::from_slice(bytes).map_err(|e| format!("not a coverage record: {e}"))?;
        let shape = |v: &[Vec<bool>]| v.iter().map(Vec::len).collect::<Vec<_>>();
        if shape(&r.visited) != shape(&self.visited) {
            return Err(format!(
                "the coverage record has {} lanes of bins where this town has {}: another town's",
                r.visited.len(),
                self.visited.len()
            ));
        }
        let lanes = self.visited.len();
        if let Some(t) = r.turns.iter().find(|t| t.0 >= lanes || t.1 >= lanes) {
            return Err(format!(
                "the coverage record names lane {} of {lanes}",
                t.0.max(t.1)
            ));
        }
        self.visited = r.visited;
        self.driven = r.driven;
        self.turns = r.turns.into_iter().collect();
        self.restart();
        Ok(())
    }

    /// Share of the town's driving-lane length driven, in [0, 1].
    pub fn share(&self) -> f64 {
        if self.total > 0.0 {
            self.driven / self.total
        } else {
            0.0
        }
    }

    /// Distinct junction turns taken, and how many the town has.
    pub fn turns(&self) -> (usize, usize) {
        (self.turns.len(), self.all_turns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn driving_a_whole_lane_covers_its_share() {
        let map = crate::map::towns::builtin("town-unseen").unwrap().unwrap();
        let mut c = Coverage::new(&map);
        assert_eq!(c.share(), 0.0);
        let lane = (0..map.graph.lanes.len())
            .find(|&i| map.graph.lanes[i].junction.is_none())
            .unwrap();
        let len = map.graph.lanes[lane].length();
        let mut d = 0.0;
        while d <= len {
            c.visit(&map, lane, d);
            d += 1.0;
        }
        let total: f64 = map.graph.lanes.iter().map(|l| l.length()).sum();
        // The first bin was where the drive began: not entered, not covered.
        let first = BIN_M.min(len);
        assert!((c.share() - (len - first) / total).abs() < 1e-9);
        // Into the junction: one turn.
        let next = map.graph.lanes[lane].successors[0];
        c.visit(&map, next, 0.5);
        assert_eq!(c.turns().0, 1);
        assert!(c.turns().1 >= 16);
        // Twice the same: still one.
        c.restart();
        c.visit(&map, lane, len - 1.0);
        c.visit(&map, next, 0.5);
        assert_eq!(c.turns().0, 1);
        // Put down somewhere new, again and again, without driving: nothing more covered.
        let before = c.share();
        for other in (0..map.graph.lanes.len()).filter(|&i| i != lane).take(20) {
            c.restart();
            c.visit(&map, other, 2.0);
            c.visit(&map, other, 2.5);
        }
        assert_eq!(c.share(), before);
        // Driving back into the first bin from the second covers it.
        c.restart();
        c.visit(&map, lane, BIN_M + 1.0);
        c.visit(&map, lane, 1.0);
        assert!((c.share() - (before + first / total)).abs() < 1e-9);
        // A checkpoint's record gives the same figures back in a new run's coverage.
        let mut back = Coverage::new(&map);
        back.restore(&c.to_bytes()).unwrap();
        assert_eq!((back.share(), back.turns()), (c.share(), c.turns()));
        // Its first visit after the resume covers nothing: the episode is new.
        back.visit(&map, next, 0.5);
        assert_eq!(back.share(), c.share());
    }

    #[test]
    fn another_towns_coverage_record_is_refused() {
        let seen = crate::map::towns::builtin("town-seen").unwrap().unwrap();
        let unseen = crate::map::towns::builtin("town-unseen").unwrap().unwrap();
        let record = Coverage::new(&seen).to_bytes();
        let err = Coverage::new(&unseen).restore(&record).unwrap_err();
        assert!(err.contains("another town's"), "{err}");
        let err = Coverage::new(&unseen).restore(b"{").unwrap_err();
        assert!(err.contains("not a coverage record"), "{err}");
    }
}
