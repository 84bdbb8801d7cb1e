//! Pictures of maps: lanes by type, markings, junctions and traffic lights, as PNG.

use std::path::Path;

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, StrokeDash, Transform};

use crate::map::road::{LaneType, MarkType};
use crate::RoadMap;

/// Largest side of a rendered picture, in pixels.
const MAX_SIDE: f64 = 8192.0;
const MARGIN_M: f64 = 10.0;
const STEP_M: f64 = 0.5;

fn paint(r: u8, g: u8, b: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(r, g, b, 255);
    p.anti_alias = true;
    p
}

fn lane_colour(kind: LaneType, in_junction: bool) -> (u8, u8, u8) {
    match kind {
        LaneType::Driving if in_junction => (88, 88, 100),
        LaneType::Driving => (72, 72, 72),
        LaneType::Sidewalk => (180, 176, 168),
        LaneType::Shoulder => (110, 110, 104),
        LaneType::Parking => (90, 90, 120),
        LaneType::Biking => (120, 80, 80),
        _ => (120, 120, 112),
    }
}

/// A view of map coordinates on a pixel grid (y up in the map, down in the picture).
pub(crate) struct View {
    pub x0: f64,
    pub y1: f64,
    pub scale: f64,
}

impl View {
    pub fn px(&self, x: f64, y: f64) -> (f32, f32) {
        (
            ((x - self.x0) * self.scale) as f32,
            ((self.y1 - y) * self.scale) as f32,
        )
    }
}

/// Samples of s over [a, b] every STEP_M (both ends included).
fn steps(a: f64, b: f64) -> impl Iterator<Item = f64> {
    let n = ((b - a) / STEP_M).ceil().max(1.0) as usize;
    (0..=n).map(move |i| a + (b - a) * i as f64 / n as f64)
}

/// The outline of lane `lane` of section `si` of `road`: inner edge forward, outer edge back.
pub fn lane_outline(road: &crate::map::Road, si: usize, lane: i32) -> Vec<(f64, f64)> {
    let sec = &road.sections[si];
    let ss: Vec<f64> = steps(sec.s, sec.end).collect();
    let mut pts = Vec::with_capacity(2 * ss.len());
    for (frac, forward) in [(0.0, true), (1.0, false)] {
        let it: Box<dyn Iterator<Item = &f64>> = if forward {
            Box::new(ss.iter())
        } else {
            Box::new(ss.iter().rev())
        };
        for &s in it {
            let (t, _) = road.lane_t(si, lane, s, frac).expect("lane of the section");
            let p = road.point_at(s, t);
            pts.push((p.x, p.y));
        }
    }
    pts
}

/// A painted road mark: the polyline of a lane's outer edge over the mark's s range.
pub struct MarkLine {
    pub kind: MarkType,
    pub yellow: bool,
    pub points: Vec<(f64, f64)>,
}

/// Every painted mark of the roads outside junctions.
pub fn mark_lines(map: &RoadMap) -> Vec<MarkLine> {
    let mut out = Vec::new();
    for road in map.roads.iter().filter(|r| r.junction.is_none()) {
        for (si, sec) in road.sections.iter().enumerate() {
            for lane in &sec.lanes {
                for (mi, mark) in lane.marks.iter().enumerate() {
                    if matches!(mark.kind, MarkType::None | MarkType::Curb | MarkType::Grass) {
                        continue;
                    }
                    let a = sec.s + mark.s_offset;
                    let b = lane
                        .marks
                        .get(mi + 1)
                        .map_or(sec.end, |n| sec.s + n.s_offset)
                        .min(sec.end);
                    if b <= a {
                        continue;
                    }
                    let points = steps(a, b)
                        .map(|s| {
                            let (t, _) = road
                                .lane_t(si, lane.id, s, 1.0)
                                .expect("lane of the section");
                            let p = road.point_at(s, t);
                            (p.x, p.y)
                        })
                        .collect();
                    out.push(MarkLine {
                        kind: mark.kind,
                        yellow: mark.color.eq_ignore_ascii_case("yellow"),
                        points,
                    });
                }
            }
        }
    }
    out
}

/// A tiny-skia path through map points drawn with `view`.
pub(crate) fn path_of(view: &View, pts: &[(f64, f64)], close: bool) -> Option<tiny_skia::Path> {
    let mut pb = PathBuilder::new();
    for (i, &(x, y)) in pts.iter().enumerate() {
        let (u, v) = view.px(x, y);
        if i == 0 {
            pb.move_to(u, v);
        } else {
            pb.line_to(u, v);
        }
    }
    if close {
        pb.close();
    }
    pb.finish()
}

/// Draws `map` at `scale` pixels per metre into a picture.
pub fn render_map(map: &RoadMap, scale: f64) -> Pixmap {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for road in &map.roads {
        for sec in &road.sections {
            let outer: Vec<_> = sec
                .lanes
                .iter()
                .filter(|l| l.id != 0)
                .map(|l| l.id)
                .collect();
            for s in steps(sec.s, sec.end) {
                for &id in &outer {
                    if let Some((t, _)) =
                        road.lane_t(road.section_index(s.min(sec.end - 1e-9)), id, s, 1.0)
                    {
                        let p = road.point_at(s, t);
                        x0 = x0.min(p.x);
                        y0 = y0.min(p.y);
                        x1 = x1.max(p.x);
                        y1 = y1.max(p.y);
                    }
                }
            }
        }
    }
    let (x0, y0, x1, y1) = (x0 - MARGIN_M, y0 - MARGIN_M, x1 + MARGIN_M, y1 + MARGIN_M);
    let scale = scale.min(MAX_SIDE / (x1 - x0).max(y1 - y0)).max(0.01);
    let (w, h) = (
        ((x1 - x0) * scale).ceil() as u32,
        ((y1 - y0) * scale).ceil() as u32,
    );
    let mut pix = Pixmap::new(w.max(1), h.max(1)).expect("picture size is bounded");
    pix.fill(Color::from_rgba8(52, 70, 52, 255));
    let view = View { x0, y1, scale };
    let id = Transform::identity();

    // Lanes: a polygon between inner and outer edge, junction roads last so they lie on top.
    let mut order: Vec<_> = map.roads.iter().collect();
    order.sort_by_key(|r| r.junction.is_some());
    for road in &order {
        for (si, sec) in road.sections.iter().enumerate() {
            let mut lanes: Vec<_> = sec.lanes.iter().filter(|l| l.id != 0).collect();
            // Sidewalks first, so driving lanes of overlapping junction roads stay visible.
            lanes.sort_by_key(|l| l.kind == LaneType::Driving);
            for lane in lanes {
                if let Some(path) = path_of(&view, &lane_outline(road, si, lane.id), true) {
                    let (r, g, b) = lane_colour(lane.kind, road.junction.is_some());
                    pix.fill_path(&path, &paint(r, g, b), FillRule::Winding, id, None);
                }
            }
        }
    }
    // Markings along each lane's outer edge (the centre lane's mark along the offset line).
    for mark in mark_lines(map) {
        let Some(path) = path_of(&view, &mark.points, false) else {
            continue;
        };
        let mut stroke = Stroke {
            width: (0.15 * scale).max(1.0) as f32,
            ..Default::default()
        };
        if mark.kind.is_broken() {
            stroke.dash = StrokeDash::new(vec![(3.0 * scale) as f32, (3.0 * scale) as f32], 0.0);
        }
        let colour = if mark.yellow {
            (230, 200, 40)
        } else {
            (235, 235, 235)
        };
        pix.stroke_path(
            &path,
            &paint(colour.0, colour.1, colour.2),
            &stroke,
            id,
            None,
        );
    }
    // Traffic lights: a dark post with a yellow lamp.
    for (_, sig) in map.traffic_lights() {
        let (x, y) = view.px(sig.x, sig.y);
        let r = (0.8 * scale).max(3.0) as f32;
        if let Some(c) = PathBuilder::from_circle(x, y, r) {
            pix.fill_path(&c, &paint(20, 20, 20), FillRule::Winding, id, None);
        }
        if let Some(c) = PathBuilder::from_circle(x, y, r * 0.6) {
            pix.fill_path(&c, &paint(250, 200, 30), FillRule::Winding, id, None);
        }
    }
    pix
}

/// Renders `map` and writes it as PNG.
pub fn render_map_png(map: &RoadMap, scale: f64, out: &Path) -> std::io::Result<()> {
    let pix = render_map(map, scale);
    let png = pix.encode_png().map_err(std::io::Error::other)?;
    crate::atomic_write(out, &png)
}
