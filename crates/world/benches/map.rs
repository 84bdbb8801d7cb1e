//! Map loading (parse, lane graph, index) and projection queries.
//! `cargo bench -p indrive-world --bench map`; `indrive bench map MAP` prints the same
//! figures beside CARLA's client library.

use std::path::PathBuf;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use indrive_world::map::towns;
use indrive_world::RoadMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn maps() -> Vec<(String, String)> {
    let mut v = vec![("town-seen".to_string(), towns::xodr("town-seen").unwrap())];
    let town01 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/maps/Town01.xodr");
    if let Ok(text) = std::fs::read_to_string(town01) {
        v.push(("Town01".to_string(), text));
    }
    v
}

fn load(c: &mut Criterion) {
    for (name, text) in maps() {
        c.bench_function(&format!("load {name}"), |b| {
            b.iter(|| RoadMap::from_xodr(black_box(&text), "bench").unwrap())
        });
    }
}

fn project(c: &mut Criterion) {
    for (name, text) in maps() {
        let map = RoadMap::from_xodr(&text, "bench").unwrap();
        let centres = map.generate_waypoints(2.0);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let pts: Vec<(f64, f64)> = (0..4096)
            .map(|_| {
                let w = &centres[rng.gen_range(0..centres.len())];
                (
                    w.x + rng.gen_range(-3.0..3.0),
                    w.y + rng.gen_range(-3.0..3.0),
                )
            })
            .collect();
        let mut i = 0;
        c.bench_function(&format!("project {name}"), |b| {
            b.iter(|| {
                i = (i + 1) % pts.len();
                black_box(map.project(pts[i].0, pts[i].1))
            })
        });
    }
}

criterion_group!(benches, load, project);
criterion_main!(benches);
