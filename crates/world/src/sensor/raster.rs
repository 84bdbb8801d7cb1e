//! The static layers of a map drawn once at the sensor's resolution: a class raster (road,
//! markings; everything else off-road) and the drivable mask (driving lanes only) that the
//! off-road check reads. The sensor then only samples them, so a step costs a lookup per
//! pixel instead of geometry.

use tiny_skia::{FillRule, Paint, Pixmap, Stroke, StrokeDash, Transform};

use super::classes::Class;
use crate::map::road::LaneType;
use crate::render::{lane_outline, mark_lines, path_of, View};
use crate::RoadMap;

const MARGIN_M: f64 = 40.0;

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
    drivable: Vec<bool>,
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
        let id = Transform::identity();
        let mut classes_px = Pixmap::new(width as u32, height as u32).expect("map raster size");
        let mut drive_px = Pixmap::new(width as u32, height as u32).expect("map raster size");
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
                    let Some(path) = path_of(&view, &lane_outline(road, si, lane.id), true) else {
                        continue;
                    };
                    classes_px.fill_path(
                        &path,
                        &class_paint(Class::Road as u8),
                        FillRule::Winding,
                        id,
                        None,
                    );
                    if lane.kind == LaneType::Driving {
                        drive_px.fill_path(&path, &class_paint(1), FillRule::Winding, id, None);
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
        let classes = classes_px
            .pixels()
            .iter()
            .map(|p| if p.alpha() > 0 { p.red() } else { 0 })
            .collect();
        let drivable = drive_px.pixels().iter().map(|p| p.alpha() > 0).collect();
        StaticLayers {
            res,
            x0,
            y1,
            width,
            height,
            classes,
            drivable,
        }
    }

    /// Class at pixel (column, row), which must be inside the layers.
    #[inline]
    pub fn class_px(&self, c: usize, r: usize) -> u8 {
        self.classes[r * self.width + c]
    }

    #[inline]
    fn index(&self, x: f64, y: f64) -> Option<usize> {
        let c = (x - self.x0) / self.res;
        let r = (self.y1 - y) / self.res;
        if c >= 0.0 && r >= 0.0 && (c as usize) < self.width && (r as usize) < self.height {
            Some(r as usize * self.width + c as usize)
        } else {
            None
        }
    }

    /// The class at a map point.
    pub fn class_at(&self, x: f64, y: f64) -> u8 {
        self.index(x, y)
            .map_or(Class::OffRoad as u8, |i| self.classes[i])
    }

    /// Whether a map point lies on a driving lane.
    pub fn drivable_at(&self, x: f64, y: f64) -> bool {
        self.index(x, y).is_some_and(|i| self.drivable[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
