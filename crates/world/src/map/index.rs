//! A uniform grid over the lane centre line segments: "which driving lane is nearest to
//! this point" in a few cell visits instead of a scan of the town.

use super::graph::LaneGraph;

/// Side of a grid cell, in metres. Lanes are 3-4 m wide; 8 m cells hold a handful of
/// segments each and one ring of cells covers the lane a car stands in. Maps wider than
/// MAX_CELLS_PER_SIDE cells get larger cells, so memory stays bounded.
const CELL: f64 = 8.0;
const MAX_CELLS_PER_SIDE: f64 = 2048.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub lane: u32,
    /// Index of the segment's first sample in the lane's samples.
    pub sample: u32,
}

#[derive(Debug, Clone, Default)]
pub struct SpatialIndex {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    /// Cell c's segments are items[starts[c]..starts[c + 1]].
    starts: Vec<u32>,
    items: Vec<Segment>,
}

/// The nearest point of a lane centre line to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    pub lane: usize,
    pub sample: usize,
    /// Position along the segment, 0 at its first sample.
    pub frac: f64,
    pub distance: f64,
}

fn point_segment(px: f64, py: f64, ax: f64, ay: f64, bx: f64, by: f64) -> (f64, f64) {
    let (dx, dy) = (bx - ax, by - ay);
    let len2 = dx * dx + dy * dy;
    let f = if len2 > 0.0 {
        (((px - ax) * dx + (py - ay) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (cx, cy) = (ax + f * dx, ay + f * dy);
    (f, (px - cx).hypot(py - cy))
}

impl SpatialIndex {
    pub fn build(graph: &LaneGraph) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for l in &graph.lanes {
            for p in &l.samples {
                x0 = x0.min(p.x);
                y0 = y0.min(p.y);
                x1 = x1.max(p.x);
                y1 = y1.max(p.y);
            }
        }
        if x0 > x1 {
            return SpatialIndex::default();
        }
        let cell = CELL.max((x1 - x0).max(y1 - y0) / MAX_CELLS_PER_SIDE);
        let nx = ((x1 - x0) / cell).floor() as usize + 1;
        let ny = ((y1 - y0) / cell).floor() as usize + 1;
        let mut cells: Vec<Vec<Segment>> = vec![Vec::new(); nx * ny];
        let cell_of =
            |v: f64, o: f64, n: usize| (((v - o) / cell).floor().max(0.0) as usize).min(n - 1);
        for (li, l) in graph.lanes.iter().enumerate() {
            for (i, w) in l.samples.windows(2).enumerate() {
                let (cx0, cx1) = (
                    cell_of(w[0].x.min(w[1].x), x0, nx),
                    cell_of(w[0].x.max(w[1].x), x0, nx),
                );
                let (cy0, cy1) = (
                    cell_of(w[0].y.min(w[1].y), y0, ny),
                    cell_of(w[0].y.max(w[1].y), y0, ny),
                );
                for cy in cy0..=cy1 {
                    for cx in cx0..=cx1 {
                        cells[cy * nx + cx].push(Segment {
                            lane: li as u32,
                            sample: i as u32,
                        });
                    }
                }
            }
        }
        let mut starts = Vec::with_capacity(cells.len() + 1);
        let mut items = Vec::new();
        for c in cells {
            starts.push(items.len() as u32);
            items.extend(c);
        }
        starts.push(items.len() as u32);
        SpatialIndex {
            x0,
            y0,
            cell,
            nx,
            ny,
            starts,
            items,
        }
    }

    /// The nearest segment to (x, y) among lanes accepted by `filter`.
    pub fn nearest(
        &self,
        graph: &LaneGraph,
        x: f64,
        y: f64,
        filter: impl Fn(usize) -> bool,
    ) -> Option<Nearest> {
        if self.nx == 0 {
            return None;
        }
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        let fx = ((x - self.x0) / self.cell).floor();
        let fy = ((y - self.y0) / self.cell).floor();
        // Distance from the query to the grid's box, in cells, is where the rings start to matter.
        let cx = fx.clamp(0.0, (self.nx - 1) as f64) as i64;
        let cy = fy.clamp(0.0, (self.ny - 1) as f64) as i64;
        let outside = ((fx - cx as f64).abs()).max((fy - cy as f64).abs());
        // How far the query sits inside its own cell from the nearest cell border, in
        // cells: ring r is at least r - 1 + this away.
        let (ux, uy) = (
            (x - self.x0) / self.cell - fx,
            (y - self.y0) / self.cell - fy,
        );
        let inner = if outside > 0.0 {
            0.0
        } else {
            ux.min(1.0 - ux).min(uy).min(1.0 - uy).max(0.0)
        };
        let max_ring = self.nx.max(self.ny) as i64;
        let mut best: Option<Nearest> = None;
        for ring in 0..=max_ring {
            // Any segment in this ring or beyond is at least this far from the query.
            let bound = (ring as f64 - 1.0 + inner).max(outside - 1.0).max(0.0) * self.cell;
            if let Some(b) = best {
                if b.distance <= bound {
                    break;
                }
            }
            for (gx, gy) in ring_cells(cx, cy, ring) {
                if gx < 0 || gy < 0 || gx >= self.nx as i64 || gy >= self.ny as i64 {
                    continue;
                }
                let c = gy as usize * self.nx + gx as usize;
                for seg in &self.items[self.starts[c] as usize..self.starts[c + 1] as usize] {
                    let lane = seg.lane as usize;
                    if !filter(lane) {
                        continue;
                    }
                    let s = &graph.lanes[lane].samples;
                    let (a, b) = (s[seg.sample as usize], s[seg.sample as usize + 1]);
                    let (frac, d) = point_segment(x, y, a.x, a.y, b.x, b.y);
                    let better = match best {
                        None => true,
                        // Ties (a point exactly between lanes) go to the lower lane index so
                        // that the answer does not depend on cell visiting order.
                        Some(bst) => {
                            d < bst.distance - 1e-12
                                || (d <= bst.distance + 1e-12 && lane < bst.lane)
                        }
                    };
                    if better {
                        best = Some(Nearest {
                            lane,
                            sample: seg.sample as usize,
                            frac,
                            distance: d,
                        });
                    }
                }
            }
        }
        best
    }
}

/// The cells at Chebyshev distance `ring` from (cx, cy).
fn ring_cells(cx: i64, cy: i64, ring: i64) -> impl Iterator<Item = (i64, i64)> {
    let r = ring;
    let side = (-r..=r).flat_map(move |d| {
        let mut v = vec![(cx + d, cy - r)];
        if r > 0 {
            v.push((cx + d, cy + r));
        }
        v
    });
    let sides = (-r + 1..r).flat_map(move |d| [(cx - r, cy + d), (cx + r, cy + d)]);
    side.chain(sides)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_cells_count() {
        assert_eq!(ring_cells(0, 0, 0).count(), 1);
        assert_eq!(ring_cells(0, 0, 1).count(), 8);
        assert_eq!(ring_cells(5, 5, 3).count(), 24);
        let mut v: Vec<_> = ring_cells(0, 0, 2).collect();
        v.sort();
        v.dedup();
        assert_eq!(v.len(), 16);
    }

    #[test]
    fn point_segment_distance() {
        let (f, d) = point_segment(1.0, 1.0, 0.0, 0.0, 2.0, 0.0);
        assert_eq!((f, d), (0.5, 1.0));
        let (f, d) = point_segment(-3.0, 4.0, 0.0, 0.0, 2.0, 0.0);
        assert_eq!((f, d), (0.0, 5.0));
    }
}
