//! The static layers of a map drawn once: a class raster at the sensor's resolution (road,
//! markings; everything else off-road) and the drivable mask (driving lanes only) that the
//! off-road check reads, at `DRIVABLE_RES_M` or finer. The sensor then only samples them,
//! so a step costs lookups instead of geometry; the squares of one class ending at each
//! pixel let it fill a block of its view with one.

use tiny_skia::{FillRule, Mask as Coverage, Paint, Pixmap, Stroke, StrokeDash, Transform};

use super::classes::Class;
use crate::map::road::LaneType;
use crate::render::{lane_outline, mark_lines, path_of, View};
use crate::RoadMap;

const MARGIN_M: f64 = 40.0;

/// The coarsest the drivable mask is drawn at, metres per pixel, whatever the sensor's
/// resolution. The off-road check reads the car's corners from it, and a pixel is drivable
/// where its centre is: drawn at the `cpu` preset's 1 m per pixel, a corner up to 0.7 m
/// inside a lane's edge could read off the road and one as far outside on it (a car on
/// its lane's centre, 11-13 degrees out of line, all four corners inside the lane, was
/// judged off the road). At 0.25 m the error is under 0.18 m.
pub const DRIVABLE_RES_M: f64 = 0.25;
/// Widest seam closed between paved areas, metres: lanes drawn one by one (a junction's
/// connecting roads, lanes whose sampled edges differ on a curve) leave slivers between
/// them that no road has.
const SEAM_M: f64 = 0.5;
/// Widest gap closed between a junction's own lanes, metres: the wedges its connecting
/// roads leave between them are paved (CARLA fills them so), a kerb's corner is not.
const JUNCTION_SEAM_M: f64 = 2.0;

#[derive(Debug, Clone)]
pub struct StaticLayers {
    /// Metres per pixel.
    pub res: f64,
    pub x0: f64,
    pub y1: f64,
    pub width: usize,
    pub height: usize,
    /// Class ids, row-major. (Storing them in 8 x 8 tiles, one cache line each, was
    /// measured slower: the index arithmetic costs more than the misses it saves.)
    classes: Vec<u8>,
    /// Per pixel, the side of the largest square of one class whose bottom-right pixel it
    /// is (at most 255): the sensor fills a block of its view at once where the block's
    /// samples all fall in such a square.
    squares: Vec<u8>,
    /// The drivable mask over the same extent, at its own resolution.
    drivable: Mask,
}

/// A boolean raster over the layers' extent (from `x0`, down from `y1`).
#[derive(Debug, Clone)]
struct Mask {
    res: f64,
    width: usize,
    height: usize,
    cells: Vec<bool>,
}

fn class_paint(c: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c, 0, 0, 255);
    p.anti_alias = false;
    p
}

impl StaticLayers {
    pub fn build(map: &RoadMap, res: f64) -> Self {
        let e = map.extent();
        let (x0, y0, x1, y1) = (
            e[0] - MARGIN_M,
            e[1] - MARGIN_M,
            e[2] + MARGIN_M,
            e[3] + MARGIN_M,
        );
        let width = ((x1 - x0) / res).ceil() as usize;
        let height = ((y1 - y0) / res).ceil() as usize;
        let view = View {
            x0,
            y1,
            scale: 1.0 / res,
        };
        let dres = res.min(DRIVABLE_RES_M);
        let (dwidth, dheight) = (
            ((x1 - x0) / dres).ceil() as usize,
            ((y1 - y0) / dres).ceil() as usize,
        );
        let drive_view = View {
            x0,
            y1,
            scale: 1.0 / dres,
        };
        let id = Transform::identity();
        // The class layer needs colours; the masks need a byte a cell, not a pixel's four.
        let mut classes_px = Pixmap::new(width as u32, height as u32).expect("map raster size");
        let coverage = |w: usize, h: usize| Coverage::new(w as u32, h as u32).expect("mask size");
        let mut drive_px = coverage(dwidth, dheight);
        let mut junction_px = coverage(width, height);
        // At one resolution the drivable mask's junction lanes are the class layer's.
        let mut junction_drive_px = (dres != res).then(|| coverage(dwidth, dheight));
        for road in &map.roads {
            for (si, sec) in road.sections.iter().enumerate() {
                for lane in sec.lanes.iter().filter(|l| l.id != 0) {
                    let road_like = matches!(
                        lane.kind,
                        LaneType::Driving | LaneType::Shoulder | LaneType::Parking | LaneType::Stop
                    );
                    if !road_like {
                        continue;
                    }
                    let outline = lane_outline(road, si, lane.id);
                    let Some(path) = path_of(&view, &outline, true) else {
                        continue;
                    };
                    classes_px.fill_path(
                        &path,
                        &class_paint(Class::Road as u8),
                        FillRule::Winding,
                        id,
                        None,
                    );
                    if lane.kind != LaneType::Driving {
                        continue;
                    }
                    let in_junction = road.junction.is_some();
                    if in_junction {
                        junction_px.fill_path(&path, FillRule::Winding, false, id);
                    }
                    if let Some(path) = path_of(&drive_view, &outline, true) {
                        drive_px.fill_path(&path, FillRule::Winding, false, id);
                        if let Some(j) = junction_drive_px.as_mut().filter(|_| in_junction) {
                            j.fill_path(&path, FillRule::Winding, false, id);
                        }
                    }
                }
            }
        }
        let line = (0.15 / res).max(1.0) as f32;
        for mark in mark_lines(map) {
            let Some(path) = path_of(&view, &mark.points, false) else {
                continue;
            };
            let mut stroke = Stroke {
                width: line,
                ..Default::default()
            };
            let class = if mark.kind.is_broken() {
                stroke.dash = StrokeDash::new(vec![(3.0 / res) as f32, (3.0 / res) as f32], 0.0);
                Class::BrokenMarking
            } else {
                Class::SolidMarking
            };
            classes_px.stroke_path(&path, &class_paint(class as u8), &stroke, id, None);
        }
        let mut classes: Vec<u8> = classes_px
            .pixels()
            .iter()
            .map(|p| if p.alpha() > 0 { p.red() } else { 0 })
            .collect();
        drop(classes_px);
        let mut paved: Vec<bool> = classes.iter().map(|&c| c != 0).collect();
        close_seams(&mut paved, width, height, (SEAM_M / res) as usize, &|_| {
            true
        });
        let junction = junction_px.data();
        let k = (JUNCTION_SEAM_M / res) as usize;
        close_seams(&mut paved, width, height, k, &|i| junction[i] > 0);
        for (c, p) in classes.iter_mut().zip(paved) {
            if p && *c == 0 {
                *c = Class::Road as u8;
            }
        }
        let squares = uniform_squares(&classes, width, height);
        let mut cells: Vec<bool> = drive_px.data().iter().map(|&a| a > 0).collect();
        drop(drive_px);
        close_seams(
            &mut cells,
            dwidth,
            dheight,
            (SEAM_M / dres) as usize,
            &|_| true,
        );
        let junction = junction_drive_px.as_ref().unwrap_or(&junction_px).data();
        let k = (JUNCTION_SEAM_M / dres) as usize;
        close_seams(&mut cells, dwidth, dheight, k, &|i| junction[i] > 0);
        let drivable = Mask {
            res: dres,
            width: dwidth,
            height: dheight,
            cells,
        };
        StaticLayers {
            res,
            x0,
            y1,
            width,
            height,
            classes,
            squares,
            drivable,
        }
    }

    /// Class at pixel (column, row), which must be inside the layers.
    #[inline]
    pub fn class_px(&self, c: usize, r: usize) -> u8 {
        self.classes[r * self.width + c]
    }

    /// The side of the largest square of pixels of one class whose bottom-right pixel is
    /// (column, row), which must be inside the layers; at most 255.
    #[inline]
    pub fn square_px(&self, c: usize, r: usize) -> u8 {
        self.squares[r * self.width + c]
    }

    #[inline]
    fn index(&self, x: f64, y: f64) -> Option<usize> {
        cell(self.x0, self.y1, self.res, self.width, self.height, x, y)
    }

    /// The class at a map point.
    pub fn class_at(&self, x: f64, y: f64) -> u8 {
        self.index(x, y)
            .map_or(Class::OffRoad as u8, |i| self.classes[i])
    }

    /// Whether a map point lies on a driving lane.
    pub fn drivable_at(&self, x: f64, y: f64) -> bool {
        let d = &self.drivable;
        cell(self.x0, self.y1, d.res, d.width, d.height, x, y).is_some_and(|i| d.cells[i])
    }
}

/// Per pixel of a `width` x `height` class raster, the side of the largest square of its
/// class whose bottom-right pixel it is, saturated at 255: one more than the least of its
/// left, upper and upper-left neighbours' where all three are of its class, else 1.
fn uniform_squares(classes: &[u8], width: usize, height: usize) -> Vec<u8> {
    let mut sq = vec![1u8; classes.len()];
    for r in 1..height {
        for c in 1..width {
            let i = r * width + c;
            let (up, left, diag) = (i - width, i - 1, i - width - 1);
            let k = classes[i];
            if classes[up] == k && classes[left] == k && classes[diag] == k {
                sq[i] = sq[up].min(sq[left]).min(sq[diag]).saturating_add(1);
            }
        }
    }
    sq
}

/// Sets every run of at most `k` unset cells, along a row or a column of a `width` x
/// `height` raster, that has set cells at both ends, both of them `bound`: a seam of up to
/// `k` cells across at any angle closes (its narrower crossing is a row or a column); an
/// edge, a corner or a wider gap stays.
fn close_seams(
    cells: &mut [bool],
    width: usize,
    height: usize,
    k: usize,
    bound: &dyn Fn(usize) -> bool,
) {
    if k == 0 {
        return;
    }
    let before = cells.to_vec();
    let mut fill_runs = |line: &mut dyn Iterator<Item = usize>| {
        let (mut last_set, mut run): (Option<usize>, Vec<usize>) = (None, Vec::new());
        for i in line {
            if before[i] {
                let ends = last_set.is_some_and(bound) && bound(i);
                if ends && !run.is_empty() && run.len() <= k {
                    for &j in &run {
                        cells[j] = true;
                    }
                }
                last_set = Some(i);
                run.clear();
            } else {
                run.push(i);
            }
        }
    };
    for r in 0..height {
        fill_runs(&mut (r * width..(r + 1) * width));
    }
    for c in 0..width {
        fill_runs(&mut (0..height).map(|r| r * width + c));
    }
}

/// The row-major index of the pixel holding map point (x, y) in a raster of `width` x
/// `height` pixels of `res` m from `x0` and down from `y1`, if it is inside.
#[inline]
fn cell(x0: f64, y1: f64, res: f64, width: usize, height: usize, x: f64, y: f64) -> Option<usize> {
    let c = (x - x0) / res;
    let r = (y1 - y) / res;
    if c >= 0.0 && r >= 0.0 && (c as usize) < width && (r as usize) < height {
        Some(r as usize * width + c as usize)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seams_of_up_to_k_cells_close_and_edges_and_wider_gaps_stay() {
        // 9 x 5: paved columns 0-2 and 4-5 (a 1-cell seam at 3), 8 (a 2-cell gap at 6-7).
        let (w, h) = (9, 5);
        let mut cells: Vec<bool> = (0..w * h)
            .map(|i| matches!(i % w, 0..=2 | 4 | 5 | 8))
            .collect();
        close_seams(&mut cells, w, h, 1, &|_| true);
        for r in 0..h {
            let row: String = (0..w)
                .map(|c| if cells[r * w + c] { '#' } else { '.' })
                .collect();
            assert_eq!(row, "######..#", "row {r}");
        }
        close_seams(&mut cells, w, h, 2, &|_| true);
        assert!(cells.iter().all(|&c| c), "a 2-cell gap closes at k = 2");
        // A corner (paved above and to the left only) and an open edge stay unpaved.
        let mut corner = vec![true, true, true, false];
        close_seams(&mut corner, 2, 2, 2, &|_| true);
        // Bounded only where `bound` holds: a run between unbounded ends stays open.
        let mut cells: Vec<bool> = vec![true, false, true, true, false, true];
        close_seams(&mut cells, 6, 1, 1, &|i| i >= 3);
        assert_eq!(cells, vec![true, false, true, true, true, true]);
        assert_eq!(corner, vec![true, true, true, false]);
    }

    #[test]
    fn uniform_squares_are_the_largest_of_one_class_ending_at_each_pixel() {
        // 5 x 4, class 1 except a 2 at (column 3, row 1).
        let (w, h) = (5, 4);
        let mut classes = vec![1u8; w * h];
        classes[w + 3] = 2;
        let sq = uniform_squares(&classes, w, h);
        let rows: Vec<&[u8]> = sq.chunks(w).collect();
        assert_eq!(rows[0], [1, 1, 1, 1, 1]);
        assert_eq!(rows[1], [1, 2, 2, 1, 1]);
        assert_eq!(rows[2], [1, 2, 3, 1, 1]);
        assert_eq!(rows[3], [1, 2, 3, 2, 2]);
        // Saturates: a 300 x 300 raster of one class.
        let big = uniform_squares(&vec![0u8; 300 * 300], 300, 300);
        assert_eq!(big[299 * 300 + 299], 255);
        assert_eq!(big[100 * 300 + 299], 101);
    }

    #[test]
    fn the_drivable_mask_keeps_the_lanes_edges_whatever_the_sensors_resolution() {
        // The built-in towns have one driving lane each way: right of a lane's centre
        // (in its direction of travel) lies its outer edge, then the 0.3 m shoulder.
        for town in ["town-seen", "town-unseen"] {
            let map = crate::map::towns::builtin(town).unwrap().unwrap();
            for res in [1.0, 0.5, 0.25] {
                let layers = StaticLayers::build(&map, res);
                for w in map.generate_waypoints(2.0) {
                    // Away from a lane's ends, where a junction's lanes go on from it.
                    let gl = &map.graph.lanes[w.lane_index];
                    let inner = gl.s_start + 1.0..=gl.s_end - 1.0;
                    if w.junction.is_some() || !inner.contains(&w.s) {
                        continue;
                    }
                    let (rx, ry) = (w.heading.sin(), -w.heading.cos());
                    let at = |t: f64| layers.drivable_at(w.x + t * rx, w.y + t * ry);
                    let edge = 0.5 * w.width;
                    assert!(
                        at(edge - 0.2),
                        "{town} at {res} m/px: road {} lane {} s {:.1}, 0.2 m inside the edge",
                        w.road_id,
                        w.lane,
                        w.s
                    );
                    assert!(
                        !at(edge + 0.2),
                        "{town} at {res} m/px: road {} lane {} s {:.1}, 0.2 m outside",
                        w.road_id,
                        w.lane,
                        w.s
                    );
                }
            }
        }
    }

    #[test]
    fn lane_centres_are_drivable_road_and_sidewalks_are_not() {
        let map = crate::map::towns::builtin("town-unseen").unwrap().unwrap();
        let layers = StaticLayers::build(&map, 0.25);
        for w in map.generate_waypoints(5.0) {
            assert!(layers.drivable_at(w.x, w.y));
            assert_eq!(layers.class_at(w.x, w.y), Class::Road as u8);
            // 2 m out of a 4 m lane lies the solid edge line, then 0.3 m shoulder and the
            // sidewalk; 4 m out is sidewalk, not drivable.
            if w.junction.is_none() {
                let (rx, ry) = (w.heading.sin(), -w.heading.cos());
                assert!(!layers.drivable_at(w.x + 4.0 * rx, w.y + 4.0 * ry));
                assert_eq!(
                    layers.class_at(w.x + 4.0 * rx, w.y + 4.0 * ry),
                    Class::OffRoad as u8
                );
            }
        }
    }
}
