//! The ego-centric bird's-eye view: class ids on a square grid, the ego pointing up.
//!
//! Static classes are sampled from the map's pre-drawn layers (the sample point walking
//! across the map in constant steps; a block of pixels that falls in one class at once,
//! the rest a lookup per pixel); route, lights and cars are stamped on top. Fog and night
//! cut the view at a range; rain adds pixel noise.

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
    /// The planned route ahead, a polyline through points along it.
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
    let edges: [(f64, f64, f64, f64); 4] =
        std::array::from_fn(|k| (c[k].0, c[k].1, c[(k + 1) % 4].0, c[(k + 1) % 4].1));
    for r in ri0..ri1 {
        let py = r as f64 + 0.5;
        for (col, px_out) in out[r * n + ci0..r * n + ci1].iter_mut().enumerate() {
            let px = (ci0 + col) as f64 + 0.5;
            // Inside a convex quad: the point is on no edge's other side (no cross product
            // of one sign beside one of the other). Branch-free, so that it vectorises.
            let (mut lo, mut hi) = (f64::MAX, f64::MIN);
            for &(ax, ay, bx, by) in &edges {
                let cross = (bx - ax) * (py - ay) - (by - ay) * (px - ax);
                (lo, hi) = (lo.min(cross), hi.max(cross));
            }
            *px_out = if (lo >= 0.0) | (hi <= 0.0) {
                class
            } else {
                *px_out
            };
        }
    }
}

/// Paints as the route the road pixels whose centres lie within `rad` pixels of the segment
/// from `a` to `b` (view pixel coordinates, column and row). A centre exactly on the band's
/// edge, as where the route runs along a pixel edge, is outside: the margin keeps rounding
/// from deciding. Each row tests only the columns within `rad` of the part of the segment
/// within `rad` of the row, which holds every pixel of the band.
fn paint_band(out: &mut [u8], n: usize, a: (f64, f64), b: (f64, f64), rad: f64) {
    let inside2 = rad * rad - 1e-9;
    let (lo_v, hi_v) = (a.1.min(b.1) - rad, a.1.max(b.1) + rad);
    if hi_v < 0.0 || lo_v > n as f64 || a.0.max(b.0) + rad < 0.0 || a.0.min(b.0) - rad > n as f64 {
        return;
    }
    let (r0, r1) = (
        lo_v.floor().max(0.0) as usize,
        (hi_v.ceil() as usize).min(n),
    );
    let (du, dv) = (b.0 - a.0, b.1 - a.1);
    let inv_len2 = 1.0 / (du * du + dv * dv).max(1e-12);
    for r in r0..r1 {
        let v = r as f64 + 0.5;
        // The segment's points within rad of the row: t where |a.v + t dv - v| <= rad.
        let (t0, t1) = if dv.abs() > 1e-12 {
            let (p, q) = ((v - rad - a.1) / dv, (v + rad - a.1) / dv);
            (p.min(q).max(0.0), p.max(q).min(1.0))
        } else {
            (0.0, 1.0)
        };
        if t0 > t1 {
            continue;
        }
        let (u0, u1) = (a.0 + t0 * du, a.0 + t1 * du);
        // Columns whose centres c + 0.5 lie within rad of [u0, u1], and a hair beyond
        // against rounding (the test below decides).
        let lo = (u0.min(u1) - rad - 0.5 - 1e-6).clamp(-1.0, n as f64);
        let hi = (u0.max(u1) + rad - 0.5 + 1e-6).clamp(-1.0, n as f64);
        let c0 = floor_to_int(lo).max(0) as usize;
        let c1 = ((floor_to_int(hi) + 1).max(0) as usize).min(n);
        if c0 >= c1 {
            continue;
        }
        let pv = v - a.1;
        for (c, px) in out[r * n + c0..r * n + c1].iter_mut().enumerate() {
            let pu = (c0 + c) as f64 + 0.5 - a.0;
            let t = ((pu * du + pv * dv) * inv_len2).clamp(0.0, 1.0);
            let (eu, ev) = (pu - t * du, pv - t * dv);
            // `&`, not `&&`: a select, not a branch the predictor misses at the edges.
            let hit = (eu * eu + ev * ev < inside2) & (*px == Class::Road as u8);
            *px = if hit { Class::Route as u8 } else { *px };
        }
    }
}

/// The largest integer not above x, for |x| well within i64's range: a truncation and a
/// compare, where `f64::floor` is a call to libm on the baseline x86-64.
#[inline]
fn floor_to_int(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

/// How far (pixels) a point may lie off a chord and still count as on it when knots are
/// joined: the route's knots along a straight lane lie on one line up to rounding.
const COLLINEAR: f64 = 1e-6;

/// The knots of a polyline that end its straight runs: a knot is dropped where the next
/// one lies on the line of the run so far (within `COLLINEAR`) and beyond it, so that a
/// straight stretch is painted as one band rather than one per chord. Repeated knots go.
fn straight_runs(knots: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(knots.len());
    for &k in knots {
        if let [.., start, last] = out[..] {
            let (du, dv) = (last.0 - start.0, last.1 - start.1);
            let len = (du * du + dv * dv).sqrt();
            let (pu, pv) = (k.0 - start.0, k.1 - start.1);
            let (off, along) = ((pu * dv - pv * du) / len, (pu * du + pv * dv) / len);
            if off.abs() <= COLLINEAR && along > len {
                *out.last_mut().expect("a run has two knots") = k;
                continue;
            }
        }
        if out.last() != Some(&k) {
            out.push(k);
        }
    }
    out
}

/// Sides of the square blocks of view pixels that `sample_static` tries to fill at once:
/// a block that is not of one class is split in four, down to the smallest.
const BLOCK: usize = 32;
const SMALLEST_BLOCK: usize = 8;

/// Sets every byte of a block's row: as one store for the blocks' widths, where `fill` on
/// a row this short calls memset.
#[inline]
fn fill_row(row: &mut [u8], class: u8) {
    if let Ok(whole) = <&mut [u8; BLOCK]>::try_from(&mut *row) {
        *whole = [class; BLOCK];
    } else if let Ok(whole) = <&mut [u8; BLOCK / 2]>::try_from(&mut *row) {
        *whole = [class; BLOCK / 2];
    } else if let Ok(whole) = <&mut [u8; SMALLEST_BLOCK]>::try_from(&mut *row) {
        *whole = [class; SMALLEST_BLOCK];
    } else {
        row.fill(class);
    }
}

/// The layer pixel each view pixel samples: an origin plus c column steps and r row
/// steps, in 32.32 fixed point, so that it is exactly linear in (r, c).
struct Walk<'a> {
    layers: &'a StaticLayers,
    /// The view's side, pixels.
    n: usize,
    origin: (i64, i64),
    column: (i64, i64),
    row: (i64, i64),
}

impl Walk<'_> {
    /// The layer's (column, row) in fixed point that view pixel (r, c) samples.
    #[inline]
    fn at(&self, r: usize, c: usize) -> (i64, i64) {
        let (r, c) = (r as i64, c as i64);
        (
            self.origin.0 + c * self.column.0 + r * self.row.0,
            self.origin.1 + c * self.column.1 + r * self.row.1,
        )
    }

    /// Fills view rows r0..r1, columns c0..c1 of `out`. The samples of a linear walk lie
    /// within the bounds of the block's corners' samples; where the layers' square of one
    /// class ending at the bounds' far corner covers them, the block is that class.
    fn fill(
        &self,
        out: &mut [u8],
        (r0, r1): (usize, usize),
        (c0, c1): (usize, usize),
        side: usize,
    ) {
        let (mut lo_c, mut hi_c, mut lo_r, mut hi_r) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
        for (mc, mr) in [
            self.at(r0, c0),
            self.at(r0, c1 - 1),
            self.at(r1 - 1, c0),
            self.at(r1 - 1, c1 - 1),
        ] {
            (lo_c, hi_c) = (lo_c.min(mc >> 32), hi_c.max(mc >> 32));
            (lo_r, hi_r) = (lo_r.min(mr >> 32), hi_r.max(mr >> 32));
        }
        let l = self.layers;
        let inside = lo_c >= 0 && lo_r >= 0 && hi_c < l.width as i64 && hi_r < l.height as i64;
        if inside {
            let (c, r) = (hi_c as usize, hi_r as usize);
            let extent = (hi_c - lo_c).max(hi_r - lo_r) + 1;
            if i64::from(l.square_px(c, r)) >= extent {
                let class = l.class_px(c, r);
                for r in r0..r1 {
                    fill_row(&mut out[r * self.n + c0..r * self.n + c1], class);
                }
                return;
            }
        }
        if side > SMALLEST_BLOCK {
            let half = side / 2;
            let (rm, cm) = ((r0 + half).min(r1), (c0 + half).min(c1));
            for rows in [(r0, rm), (rm, r1)].into_iter().filter(|(a, b)| a < b) {
                for cols in [(c0, cm), (cm, c1)].into_iter().filter(|(a, b)| a < b) {
                    self.fill(out, rows, cols, half);
                }
            }
            return;
        }
        self.sample_each(out, (r0, r1), (c0, c1), inside);
    }

    /// Samples view rows r0..r1, columns c0..c1 pixel by pixel; `inside`: all within the
    /// layers, so no pixel needs the check.
    fn sample_each(
        &self,
        out: &mut [u8],
        (r0, r1): (usize, usize),
        (c0, c1): (usize, usize),
        inside: bool,
    ) {
        let l = self.layers;
        let (w, h) = (l.width as i64, l.height as i64);
        let (dc, dr) = self.column;
        for r in r0..r1 {
            let (mut mc, mut mr) = self.at(r, c0);
            let row = &mut out[r * self.n + c0..r * self.n + c1];
            if inside {
                for px in row {
                    *px = l.class_px((mc >> 32) as usize, (mr >> 32) as usize);
                    mc += dc;
                    mr += dr;
                }
                continue;
            }
            for px in row {
                let (c, rr) = (mc >> 32, mr >> 32);
                *px = if c >= 0 && rr >= 0 && c < w && rr < h {
                    l.class_px(c as usize, rr as usize)
                } else {
                    Class::OffRoad as u8
                };
                mc += dc;
                mr += dr;
            }
        }
    }
}

/// Samples the static layers into the view (`Walk`). With `fill_uniform`, blocks whose
/// samples all fall in one square of one class are filled with it, pixel for pixel what
/// sampling each would give; without it, every pixel is sampled.
fn sample_static(
    layers: &StaticLayers,
    cfg: &BevConfig,
    fr: &Frame,
    out: &mut [u8],
    fill_uniform: bool,
) {
    let n = cfg.size;
    let k = cfg.res / layers.res;
    const ONE: f64 = (1u64 << 32) as f64;
    // One column right is one res to the right of travel, (sin, -cos) in the map, which is
    // (sin, cos) in the layer's (column, row); one row down is one res back, (-cos, sin).
    let (dc, dr) = ((k * fr.sin * ONE) as i64, (k * fr.cos * ONE) as i64);
    // The map point of pixel (0, 0)'s centre.
    let (f, l) = ((fr.ego_row - 0.5) * cfg.res, (fr.ego_col - 0.5) * cfg.res);
    let x = fr.ex + f * fr.cos - l * fr.sin;
    let y = fr.ey + f * fr.sin + l * fr.cos;
    let walk = Walk {
        layers,
        n,
        origin: (
            ((x - layers.x0) / layers.res * ONE) as i64,
            ((layers.y1 - y) / layers.res * ONE) as i64,
        ),
        column: (dc, dr),
        row: (-dr, dc),
    };
    if !fill_uniform {
        walk.sample_each(out, (0, n), (0, n), false);
        return;
    }
    for r0 in (0..n).step_by(BLOCK) {
        for c0 in (0..n).step_by(BLOCK) {
            walk.fill(
                out,
                (r0, (r0 + BLOCK).min(n)),
                (c0, (c0 + BLOCK).min(n)),
                BLOCK,
            );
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
    sample_static(layers, cfg, &fr, out, true);
    // The route, `route_width` wide (at least a pixel and a half), painted on the road only.
    let rad = (0.5 * cfg.route_width / cfg.res).max(0.75);
    let knots: Vec<(f64, f64)> = scene.route.iter().map(|&(x, y)| fr.to_px(x, y)).collect();
    for pair in straight_runs(&knots).windows(2) {
        paint_band(out, n, pair[0], pair[1], rad);
    }
    // Boxes wholly beyond the range are skipped; the range's mask below would cover them.
    let visible = |b: &OBox| {
        scene.range.is_none_or(|rg| {
            let (dx, dy, reach) = (b.cx - fr.ex, b.cy - fr.ey, rg + b.radius());
            dx * dx + dy * dy <= reach * reach
        })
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
    use std::f64::consts::{FRAC_PI_2, PI};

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

    /// The route band by definition: every road pixel whose centre lies within `rad` of
    /// some chord of the polyline, less the margin.
    fn band_by_definition(out: &mut [u8], n: usize, knots: &[(f64, f64)], rad: f64) {
        for r in 0..n {
            for c in 0..n {
                let (u, v) = (c as f64 + 0.5, r as f64 + 0.5);
                let near = knots.windows(2).any(|w| {
                    let ((au, av), (bu, bv)) = (w[0], w[1]);
                    let (du, dv) = (bu - au, bv - av);
                    let t = (((u - au) * du + (v - av) * dv) / (du * du + dv * dv).max(1e-12))
                        .clamp(0.0, 1.0);
                    let (eu, ev) = (u - au - t * du, v - av - t * dv);
                    eu * eu + ev * ev < rad * rad - 1e-9
                });
                if near && out[r * n + c] == Class::Road as u8 {
                    out[r * n + c] = Class::Route as u8;
                }
            }
        }
    }

    #[test]
    fn the_route_band_covers_the_pixels_near_its_chords_and_no_others() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 64;
        let mut routes = 0;
        for case in 0..300 {
            // Knots every 1 to 5 px from somewhere in or around the view: straight lines
            // (joined into runs), arcs (not joined), and a mix with repeated knots.
            let (mut u, mut v) = (rng.gen_range(-10.0..74.0), rng.gen_range(-10.0..74.0));
            let mut heading = rng.gen_range(-3.2..3.2f64);
            let step = rng.gen_range(1.0..5.0);
            let turn = match case % 3 {
                0 => 0.0,
                1 => rng.gen_range(-0.3..0.3),
                _ => 0.0,
            };
            if case % 10 == 9 {
                // Along the pixel grid from a pixel's centre or corner, where rounding and
                // the margin decide the band's edges.
                (u, v) = (
                    (u as i32) as f64 + 0.5 * (case % 4) as f64,
                    (v as i32) as f64,
                );
                heading = [0.0, FRAC_PI_2, PI, -FRAC_PI_2][case % 4];
            }
            let mut knots = vec![];
            for k in 0..40 {
                knots.push((u, v));
                if case % 3 == 2 && k % 7 == 3 {
                    knots.push((u, v));
                    heading += rng.gen_range(-1.0..1.0);
                }
                heading += turn;
                (u, v) = (u + step * heading.cos(), v + step * heading.sin());
            }
            let rad = [0.75, 1.5, 3.0][case % 3];
            // A view of road with other classes scattered over it.
            let base: Vec<u8> = (0..n * n)
                .map(|_| {
                    if rng.gen_bool(0.8) {
                        Class::Road as u8
                    } else {
                        Class::BrokenMarking as u8
                    }
                })
                .collect();
            let (mut fast, mut want) = (base.clone(), base.clone());
            for pair in straight_runs(&knots).windows(2) {
                paint_band(&mut fast, n, pair[0], pair[1], rad);
            }
            band_by_definition(&mut want, n, &knots, rad);
            assert_eq!(fast, want, "case {case}: {knots:?}");
            routes += usize::from(want.contains(&(Class::Route as u8)));
        }
        assert!(routes > 150, "{routes} of 300 views hold some route");
    }

    #[test]
    fn straight_runs_join_the_knots_of_a_line_and_keep_its_corners() {
        let line: Vec<(f64, f64)> = (0..10).map(|k| (64.0, 96.0 - 4.0 * k as f64)).collect();
        assert_eq!(straight_runs(&line), vec![(64.0, 96.0), (64.0, 60.0)]);
        // An L: the corner stays; a repeated knot goes; a step back is a new run.
        let l = [
            (0.0, 0.0),
            (1.0, 0.0),
            (1.0, 0.0),
            (2.0, 0.0),
            (2.0, 1.0),
            (2.0, 2.0),
        ];
        assert_eq!(straight_runs(&l), vec![(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)]);
        let back = [(0.0, 0.0), (2.0, 0.0), (1.0, 0.0)];
        assert_eq!(straight_runs(&back), back.to_vec());
    }

    #[test]
    fn filling_uniform_blocks_gives_every_pixel_its_own_sample() {
        use rand::Rng;
        let map = towns::builtin("carla-town01").unwrap().unwrap();
        let layers = StaticLayers::build(&map, 0.25);
        let e = map.extent();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // The view as rendered, one whose side is not a multiple of the block, and a
        // coarser one that steps over layer pixels; poses anywhere over the map and up to
        // 60 m beyond it, where blocks fall partly outside the layers.
        let views = [
            BevConfig::default(),
            BevConfig {
                size: 100,
                ..BevConfig::default()
            },
            BevConfig {
                size: 32,
                res: 1.0,
                ego_from_bottom: 12.0,
                ..BevConfig::default()
            },
        ];
        let (mut filled, mut total) = (0usize, 0usize);
        for cfg in &views {
            let n = cfg.size;
            for _ in 0..150 {
                let (sin, cos) = rng.gen_range(-3.2..3.2f64).sin_cos();
                let fr = Frame {
                    ex: rng.gen_range(e[0] - 60.0..e[2] + 60.0),
                    ey: rng.gen_range(e[1] - 60.0..e[3] + 60.0),
                    sin,
                    cos,
                    res: cfg.res,
                    ego_row: n as f64 - cfg.ego_from_bottom / cfg.res,
                    ego_col: n as f64 / 2.0,
                };
                let (mut fast, mut each) = (vec![255u8; n * n], vec![255u8; n * n]);
                sample_static(&layers, cfg, &fr, &mut fast, true);
                sample_static(&layers, cfg, &fr, &mut each, false);
                assert_eq!(fast, each, "view {n} px at ({:.1}, {:.1})", fr.ex, fr.ey);
                total += n * n;
                filled += (0..n * n)
                    .filter(|&i| i % n < n - 1 && fast[i] == fast[i + 1])
                    .count();
            }
        }
        // The views are not all one class: most neighbours agree, many do not.
        assert!(filled < total && filled > total / 2, "{filled} of {total}");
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
