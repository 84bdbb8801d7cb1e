//! The ego-centric bird's-eye view: class ids on a square grid, the ego pointing up.
//!
//! Static classes are sampled from the map's pre-drawn layers (a lookup per pixel, the
//! sample point walking across the map in constant steps); route, lights and cars are
//! stamped on top. Fog and night cut the view at a range; rain adds pixel noise.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::classes::Class;
use super::raster::StaticLayers;
use crate::sim::collision::OBox;
use crate::sim::lights::LightState;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BevConfig {
    /// Pixels per side.
    pub size: usize,
    /// Metres per pixel.
    pub res: f64,
    /// Distance from the ego's centre to the bottom edge, metres.
    pub ego_from_bottom: f64,
    /// Frames stacked in an observation.
    pub frames: usize,
    /// Width of the planned route as drawn, metres: a line by default (CarDreamer's way);
    /// most of a lane's width turns it into a band a small encoder can hardly miss.
    pub route_width: f64,
}

impl Default for BevConfig {
    fn default() -> Self {
        BevConfig {
            size: 128,
            res: 0.25,
            ego_from_bottom: 12.0,
            frames: 4,
            route_width: 0.75,
        }
    }
}

/// What is drawn over the static map.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    pub ego: OBox,
    pub vehicles: &'a [OBox],
    pub obstacles: &'a [OBox],
    pub lights: &'a [(OBox, LightState)],
    /// The planned route ahead, as points along it.
    pub route: &'a [(f64, f64)],
    pub range: Option<f64>,
    pub noise: f64,
}

/// Map point to view pixel coordinates (column, row), continuous.
struct Frame {
    ex: f64,
    ey: f64,
    sin: f64,
    cos: f64,
    res: f64,
    ego_row: f64,
    ego_col: f64,
}

impl Frame {
    #[inline]
    fn to_px(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.ex, y - self.ey);
        let f = dx * self.cos + dy * self.sin;
        let l = -dx * self.sin + dy * self.cos;
        (self.ego_col - l / self.res, self.ego_row - f / self.res)
    }
}

fn stamp_box(out: &mut [u8], n: usize, fr: &Frame, b: &OBox, class: u8) {
    let c: [(f64, f64); 4] = b.corners().map(|(x, y)| fr.to_px(x, y));
    let (mut c0, mut c1, mut r0, mut r1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(u, v) in &c {
        c0 = c0.min(u);
        c1 = c1.max(u);
        r0 = r0.min(v);
        r1 = r1.max(v);
    }
    if c1 < 0.0 || r1 < 0.0 || c0 >= n as f64 || r0 >= n as f64 {
        return;
    }
    let (ci0, ci1) = (c0.floor().max(0.0) as usize, (c1.ceil() as usize).min(n));
    let (ri0, ri1) = (r0.floor().max(0.0) as usize, (r1.ceil() as usize).min(n));
    for r in ri0..ri1 {
        let py = r as f64 + 0.5;
        for col in ci0..ci1 {
            let px = col as f64 + 0.5;
            // Inside a convex quad: the point is on the same side of all four edges.
            let mut pos = 0;
            let mut neg = 0;
            for k in 0..4 {
                let (ax, ay) = c[k];
                let (bx, by) = c[(k + 1) % 4];
                let cross = (bx - ax) * (py - ay) - (by - ay) * (px - ax);
                if cross > 0.0 {
                    pos += 1;
                } else if cross < 0.0 {
                    neg += 1;
                }
            }
            if pos == 0 || neg == 0 {
                out[r * n + col] = class;
            }
        }
    }
}

/// Renders the view of `scene` into `out` (size x size class ids, row-major, top row
/// farthest ahead).
pub fn render(
    layers: &StaticLayers,
    cfg: &BevConfig,
    scene: &Scene,
    rng: &mut impl Rng,
    out: &mut [u8],
) {
    let n = cfg.size;
    debug_assert_eq!(out.len(), n * n);
    let (sin, cos) = scene.ego.yaw.sin_cos();
    let fr = Frame {
        ex: scene.ego.cx,
        ey: scene.ego.cy,
        sin,
        cos,
        res: cfg.res,
        ego_row: n as f64 - cfg.ego_from_bottom / cfg.res,
        ego_col: n as f64 / 2.0,
    };
    // Static layers: the map point of pixel (r, c) moves by fixed steps along a row. The
    // walk runs in 32.32 fixed point, and a row wholly inside the layers skips the checks.
    let k = cfg.res / layers.res;
    let (w, h) = (layers.width as i64, layers.height as i64);
    const ONE: f64 = (1u64 << 32) as f64;
    // One column right is one res to the right of travel: (sin, -cos) in the map.
    let (dc, dr) = ((k * sin * ONE) as i64, (k * cos * ONE) as i64);
    for r in 0..n {
        let f = (fr.ego_row - r as f64 - 0.5) * cfg.res;
        let l = (fr.ego_col - 0.5) * cfg.res;
        let x = fr.ex + f * cos - l * sin;
        let y = fr.ey + f * sin + l * cos;
        let mut mc = ((x - layers.x0) / layers.res * ONE) as i64;
        let mut mr = ((layers.y1 - y) / layers.res * ONE) as i64;
        let row = &mut out[r * n..(r + 1) * n];
        let (end_c, end_r) = (
            (mc + dc * (n as i64 - 1)) >> 32,
            (mr + dr * (n as i64 - 1)) >> 32,
        );
        let inside = |c: i64, rr: i64| c >= 0 && rr >= 0 && c < w && rr < h;
        if inside(mc >> 32, mr >> 32) && inside(end_c, end_r) {
            for px in row.iter_mut() {
                *px = layers.class_px((mc >> 32) as usize, (mr >> 32) as usize);
                mc += dc;
                mr += dr;
            }
        } else {
            for px in row.iter_mut() {
                let (c, rr) = (mc >> 32, mr >> 32);
                *px = if inside(c, rr) {
                    layers.class_px(c as usize, rr as usize)
                } else {
                    Class::OffRoad as u8
                };
                mc += dc;
                mr += dr;
            }
        }
    }
    // The route, `route_width` wide (at least a pixel and a half), painted on the road only.
    let rad = (0.5 * cfg.route_width / cfg.res).max(0.75);
    for &(x, y) in scene.route {
        let (u, v) = fr.to_px(x, y);
        if u < -rad || v < -rad || u > n as f64 + rad || v > n as f64 + rad {
            continue;
        }
        let (c0, c1) = (
            (u - rad).floor().max(0.0) as usize,
            ((u + rad).ceil() as usize).min(n),
        );
        let (r0, r1) = (
            (v - rad).floor().max(0.0) as usize,
            ((v + rad).ceil() as usize).min(n),
        );
        for r in r0..r1 {
            for c in c0..c1 {
                let (du, dv) = (c as f64 + 0.5 - u, r as f64 + 0.5 - v);
                let px = &mut out[r * n + c];
                if du * du + dv * dv <= rad * rad && *px == Class::Road as u8 {
                    *px = Class::Route as u8;
                }
            }
        }
    }
    let visible = |b: &OBox| {
        scene
            .range
            .is_none_or(|rg| (b.cx - fr.ex).hypot(b.cy - fr.ey) <= rg + b.radius())
    };
    for (b, state) in scene.lights {
        if visible(b) {
            let class = match state {
                LightState::Red => Class::RedLight,
                LightState::Yellow => Class::YellowLight,
                LightState::Green => Class::GreenLight,
            };
            stamp_box(out, n, &fr, b, class as u8);
        }
    }
    for b in scene.obstacles.iter().filter(|b| visible(b)) {
        stamp_box(out, n, &fr, b, Class::Obstacle as u8);
    }
    for b in scene.vehicles.iter().filter(|b| visible(b)) {
        stamp_box(out, n, &fr, b, Class::Vehicle as u8);
    }
    stamp_box(out, n, &fr, &scene.ego, Class::Ego as u8);
    if let Some(range) = scene.range {
        let rr = range / cfg.res;
        for r in 0..n {
            let dv = r as f64 + 0.5 - fr.ego_row;
            for c in 0..n {
                let du = c as f64 + 0.5 - fr.ego_col;
                if du * du + dv * dv > rr * rr {
                    out[r * n + c] = Class::OffRoad as u8;
                }
            }
        }
    }
    if scene.noise > 0.0 {
        let count = (scene.noise * (n * n) as f64).round() as usize;
        for _ in 0..count {
            let i = rng.gen_range(0..n * n);
            out[i] = rng.gen_range(0..Class::Route as u8);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::towns;
    use rand::SeedableRng;

    fn setup() -> (crate::RoadMap, StaticLayers) {
        let map = towns::builtin("town-unseen").unwrap().unwrap();
        let layers = StaticLayers::build(&map, 0.25);
        (map, layers)
    }

    fn ego_at(map: &crate::RoadMap) -> OBox {
        // The middle of the first long straight lane, heading along it.
        let li = (0..map.graph.lanes.len())
            .find(|&i| {
                map.graph.lanes[i].junction.is_none()
                    && map.graph.lanes[i].length() > 40.0
                    && map.graph.lanes[i].straight
            })
            .unwrap();
        let p = map.pose_along(li, 20.0);
        OBox {
            cx: p.x,
            cy: p.y,
            yaw: p.heading,
            half_len: 2.3,
            half_wid: 1.0,
        }
    }

    fn scene<'a>(ego: OBox, vehicles: &'a [OBox]) -> Scene<'a> {
        Scene {
            ego,
            vehicles,
            obstacles: &[],
            lights: &[],
            route: &[],
            range: None,
            noise: 0.0,
        }
    }

    #[test]
    fn pixels_at_known_positions() {
        let (map, layers) = setup();
        let ego = ego_at(&map);
        let cfg = BevConfig::default();
        let mut out = vec![0u8; 128 * 128];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        // A car 10 m straight ahead: rows 80 - 40 = 40 around, columns around 64.
        let (s, c) = ego.yaw.sin_cos();
        let ahead = OBox {
            cx: ego.cx + 10.0 * c,
            cy: ego.cy + 10.0 * s,
            ..ego
        };
        render(&layers, &cfg, &scene(ego, &[ahead]), &mut rng, &mut out);
        let at = |r: usize, col: usize| out[r * 128 + col];
        // Ego centre is 12 m (48 px) above the bottom: row 80, columns 64 +- 4 (1 m).
        assert_eq!(at(79, 63), Class::Ego as u8);
        assert_eq!(at(80, 64), Class::Ego as u8);
        // Its box is 4.6 m long: 9.2 px up and down from row 80.
        assert_eq!(at(71, 64), Class::Ego as u8);
        assert_ne!(at(69, 64), Class::Ego as u8);
        assert_eq!(at(40, 64), Class::Vehicle as u8);
        assert_eq!(at(40, 60), Class::Vehicle as u8);
        assert_ne!(at(40, 59), Class::Vehicle as u8);
        // 2 m left of the centre of a right lane is the centre line (a broken marking or
        // the road between dashes); 4 m left is the opposite lane, road.
        assert_eq!(at(100, 64 - 16), Class::Road as u8);
        let centre_line = at(100, 64 - 8);
        assert!(centre_line == Class::BrokenMarking as u8 || centre_line == Class::Road as u8);
        // 2 m right is the solid edge, 5 m right the sidewalk.
        assert!((0..128).any(|r| at(r, 64 + 8) == Class::SolidMarking as u8));
        assert_eq!(at(100, 64 + 20), Class::OffRoad as u8);
    }

    #[test]
    fn fog_hides_what_is_far() {
        let (map, layers) = setup();
        let ego = ego_at(&map);
        let cfg = BevConfig::default();
        let mut out = vec![0u8; 128 * 128];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let (s, c) = ego.yaw.sin_cos();
        let far = OBox {
            cx: ego.cx + 18.0 * c,
            cy: ego.cy + 18.0 * s,
            ..ego
        };
        let sc = Scene {
            range: Some(14.0),
            ..scene(ego, std::slice::from_ref(&far))
        };
        render(&layers, &cfg, &sc, &mut rng, &mut out);
        assert!(!out.contains(&(Class::Vehicle as u8)));
        assert_eq!(out[0], Class::OffRoad as u8);
        assert_eq!(out[100 * 128 + 64 - 16], Class::Road as u8);
    }

    #[test]
    fn the_route_is_drawn_as_wide_as_asked_and_on_the_road_only() {
        let (map, layers) = setup();
        let ego = ego_at(&map);
        let (s, c) = ego.yaw.sin_cos();
        // The ego lane's centre line ahead, a point every 0.1 m for 20 m.
        let route: Vec<(f64, f64)> = (0..200)
            .map(|k| (ego.cx + 0.1 * k as f64 * c, ego.cy + 0.1 * k as f64 * s))
            .collect();
        let row40 = |width: f64| {
            let cfg = BevConfig {
                route_width: width,
                ..BevConfig::default()
            };
            let mut out = vec![0u8; 128 * 128];
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
            let sc = Scene {
                route: &route,
                ..scene(ego, &[])
            };
            render(&layers, &cfg, &sc, &mut rng, &mut out);
            out[40 * 128..41 * 128].to_vec()
        };
        let route_cols = |row: &[u8]| -> Vec<usize> {
            (0..128).filter(|&c| row[c] == Class::Route as u8).collect()
        };
        // 10 m ahead (row 40) at 0.25 m/px, the pixels whose centres lie within half the
        // width: the default 0.75 m line is 2 px (centres 0.5 px either side of the ego's
        // column, 64), a 3 m band 12 px (out to 5.5 px); both centred on the ego.
        let centred = |cols: &[usize]| (cols[0] + cols[cols.len() - 1]).abs_diff(127) <= 1;
        let plain = row40(0.75);
        let line = route_cols(&plain);
        assert!(line.len() == 2 && centred(&line), "line: {line:?}");
        let band = route_cols(&row40(3.0));
        assert!(band.len() == 12 && centred(&band), "band: {band:?}");
        // Wider than the lane, it still leaves the markings and the sidewalk as they are:
        // 2 m right is the solid edge wherever it is painted, 5 m right the sidewalk.
        let huge = row40(12.0);
        for col in 0..128 {
            if plain[col] != Class::Road as u8 {
                assert_eq!(huge[col], plain[col], "column {col}");
            }
        }
        assert_eq!(huge[64 + 20], Class::OffRoad as u8);
        assert_eq!(
            huge[64 - 16],
            Class::Route as u8,
            "the road 4 m left is painted"
        );
    }
}
