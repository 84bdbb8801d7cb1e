//! One step of the driving world with 50 cars and the full 4 x 128 x 128 observation.
//! `cargo bench -p indrive-world --bench sim`; `indrive sim bench MAP` prints steps/s
//! beside highway-env.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use indrive_world::env::{Action, DrivingEnv, Env, Town, WorldConfig};
use indrive_world::map::towns;

fn step(c: &mut Criterion) {
    let town = Town::new(towns::builtin("town-seen").unwrap().unwrap(), 0.25);
    let cfg = WorldConfig {
        cars: Some(50),
        ..Default::default()
    };
    let mut env = DrivingEnv::new(town, cfg).unwrap();
    env.reset(0);
    let mut seed = 0;
    c.bench_function("step town-seen 50 cars, autopilot", |b| {
        b.iter(|| {
            let a = env.autopilot();
            let s = env.step(&a).unwrap();
            if s.end.is_some() {
                seed += 1;
                env.reset(seed);
            }
            black_box(s.obs.bev.len())
        })
    });
    c.bench_function("step town-seen 50 cars, fixed action", |b| {
        b.iter(|| {
            let s = env
                .step(&Action {
                    steer: 0.0,
                    throttle: 0.3,
                    brake: 0.0,
                })
                .unwrap();
            if s.end.is_some() {
                seed += 1;
                env.reset(seed);
            }
            black_box(s.obs.bev.len())
        })
    });
}

criterion_group!(benches, step);
criterion_main!(benches);
