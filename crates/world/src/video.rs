//! Animated GIFs of episodes: the bird's-eye view in the CityScapes palette beside an
//! overview of the town with every car on it.

use std::borrow::Cow;
use std::path::Path;

use crate::env::DrivingEnv;
use crate::sensor::classes::{Class, NUM_CLASSES, PALETTE};

/// Height of the overview and of the enlarged view, pixels.
const PANEL: usize = 256;
/// Extra palette entries after the classes.
const SEPARATOR: u8 = NUM_CLASSES as u8;

/// Collects frames of episodes and writes them as one GIF.
pub struct GifRecorder {
    overview: Vec<u8>,
    ow: usize,
    /// Map metres per overview pixel and the overview's origin.
    scale: f64,
    x0: f64,
    y1: f64,
    width: usize,
    frames: Vec<Vec<u8>>,
    pub max_frames: usize,
}

impl GifRecorder {
    pub fn new(env: &DrivingEnv) -> Self {
        let l = &env.town.layers;
        let f = (l.height as f64 / PANEL as f64).max(l.width as f64 / (2 * PANEL) as f64);
        let ow = ((l.width as f64 / f) as usize).max(1);
        let mut overview = vec![Class::OffRoad as u8; ow * PANEL];
        for r in 0..PANEL {
            for c in 0..ow {
                // Keep markings visible when shrinking: take the most specific class of the block.
                let (r0, c0) = ((r as f64 * f) as usize, (c as f64 * f) as usize);
                let mut best = Class::OffRoad as u8;
                for rr in r0..((r0 as f64 + f) as usize).min(l.height) {
                    for cc in c0..((c0 as f64 + f) as usize).min(l.width) {
                        best = best.max(l.class_px(cc, rr).min(Class::Road as u8));
                    }
                }
                overview[r * ow + c] = best;
            }
        }
        let width = 2 * env.cfg.bev.size.max(PANEL / 2) + 4 + ow;
        GifRecorder {
            overview,
            ow,
            scale: f * l.res,
            x0: l.x0,
            y1: l.y1,
            width,
            frames: vec![],
            max_frames: 3000,
        }
    }

    /// Records the present state of `env`.
    pub fn push(&mut self, env: &DrivingEnv) {
        if self.frames.len() >= self.max_frames {
            return;
        }
        let n = env.cfg.bev.size;
        let zoom = (PANEL / n).max(1);
        let left = n * zoom;
        let mut img = vec![SEPARATOR; self.width * PANEL];
        let bev = env.latest_frame();
        for r in 0..(n * zoom).min(PANEL) {
            for c in 0..left {
                img[r * self.width + c] = bev[(r / zoom) * n + c / zoom];
            }
        }
        let off = left + 4;
        for r in 0..PANEL {
            img[r * self.width + off..r * self.width + off + self.ow]
                .copy_from_slice(&self.overview[r * self.ow..(r + 1) * self.ow]);
        }
        let mut dot = |x: f64, y: f64, half: i64, class: Class| {
            let c = ((x - self.x0) / self.scale) as i64;
            let r = ((self.y1 - y) / self.scale) as i64;
            for rr in r - half..=r + half {
                for cc in c - half..=c + half {
                    if rr >= 0 && cc >= 0 && (rr as usize) < PANEL && (cc as usize) < self.ow {
                        img[rr as usize * self.width + off + cc as usize] = class as u8;
                    }
                }
            }
        };
        for b in &env.traffic.parked {
            dot(b.cx, b.cy, 1, Class::Obstacle);
        }
        for car in &env.traffic.cars {
            let (x, y) = car.state.centre(&env.cfg.vehicle);
            dot(x, y, 1, Class::Vehicle);
        }
        let e = env.ego_box();
        dot(e.cx, e.cy, 3, Class::Ego);
        self.frames.push(img);
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Writes the frames at 10 per second (real time at the 0.1 s control period).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let mut palette: Vec<u8> = PALETTE.iter().flatten().copied().collect();
        palette.extend_from_slice(&[30, 30, 30]);
        let mut bytes = Vec::new();
        {
            let mut enc = gif::Encoder::new(&mut bytes, self.width as u16, PANEL as u16, &palette)
                .map_err(std::io::Error::other)?;
            enc.set_repeat(gif::Repeat::Infinite)
                .map_err(std::io::Error::other)?;
            for f in &self.frames {
                let frame = gif::Frame {
                    width: self.width as u16,
                    height: PANEL as u16,
                    buffer: Cow::Borrowed(f),
                    delay: 10,
                    ..Default::default()
                };
                enc.write_frame(&frame).map_err(std::io::Error::other)?;
            }
        }
        crate::atomic_write(path, &bytes)
    }
}

/// Writes frames of class ids side by side (each `size` x `size`, enlarged to fill 256
/// pixels), e.g. what really happened beside what a model predicted, as an animated GIF.
pub fn write_side_by_side(
    path: &Path,
    size: usize,
    frames: &[Vec<Vec<u8>>],
) -> std::io::Result<()> {
    let zoom = (PANEL / size).max(1);
    let side = size * zoom;
    let panels = frames.first().map_or(1, |f| f.len()).max(1);
    let width = panels * side + (panels - 1) * 4;
    let mut palette: Vec<u8> = PALETTE.iter().flatten().copied().collect();
    palette.extend_from_slice(&[30, 30, 30]);
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, width as u16, side as u16, &palette)
            .map_err(std::io::Error::other)?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(std::io::Error::other)?;
        for f in frames {
            let mut img = vec![SEPARATOR; width * side];
            for (p, ids) in f.iter().enumerate() {
                let off = p * (side + 4);
                for r in 0..side {
                    for c in 0..side {
                        img[r * width + off + c] =
                            ids[(r / zoom) * size + c / zoom].min(NUM_CLASSES as u8 - 1);
                    }
                }
            }
            let frame = gif::Frame {
                width: width as u16,
                height: side as u16,
                buffer: Cow::Owned(img),
                delay: 10,
                ..Default::default()
            };
            enc.write_frame(&frame).map_err(std::io::Error::other)?;
        }
    }
    crate::atomic_write(path, &bytes)
}
