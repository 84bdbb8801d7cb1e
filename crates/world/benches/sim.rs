//! One step of the driving world with 50 cars and the full 4 x 128 x 128 observation, and
//! the view's rendering alone at four headings (the raster walk runs along the layer's rows
//! heading east and across them heading north), and an episode's start.
//! `cargo bench -p indrive-world --bench sim`; `indrive sim bench MAP` prints steps/s
//! beside highway-env.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use indrive_world::env::{Action, DrivingEnv, Env, Town, WorldConfig, VECTOR};
use indrive_world::map::towns;
use rand::{Rng, SeedableRng};

/// A world of the built-in `town` with 50 cars and the default observation.
fn world_with_50_cars(town: &str) -> DrivingEnv {
    let town = Town::new(towns::builtin(town).unwrap().unwrap(), 0.25);
    let cfg = WorldConfig {
        cars: Some(50),
        ..Default::default()
    };
    DrivingEnv::new(town, cfg).unwrap()
}

fn step(c: &mut Criterion) {
    let mut env = world_with_50_cars("town-seen");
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

/// The loop `indrive sim bench` times: CARLA's Town01, the observation written into kept
/// buffers, the autopilot on half the steps at random and a steady cruise on the others.
fn step_as_sim_bench(c: &mut Criterion) {
    let mut env = world_with_50_cars("carla-town01");
    let (mut view, mut vector) = (vec![0u8; env.view_len()], vec![0f32; VECTOR]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    env.reset_into(0, &mut view, &mut vector);
    c.bench_function("step carla-town01 50 cars, sim bench's driver", |b| {
        b.iter(|| {
            let a = env.bench_action(rng.gen_bool(0.5));
            let out = env.step_into(&a, &mut view, &mut vector).unwrap();
            if out.end.is_some() {
                env.reset_into(rng.gen(), &mut view, &mut vector);
            }
            black_box(view[0])
        })
    });
}

/// An episode's start in CARLA's Town01: spawning the 50 cars, planning the route and
/// drawing the first frames. `VecEnv` steps a world that starts an episode beside the
/// others that step, so a start far above a step leaves the other threads waiting.
fn reset_as_sim_bench(c: &mut Criterion) {
    let mut env = world_with_50_cars("carla-town01");
    let (mut view, mut vector) = (vec![0u8; env.view_len()], vec![0f32; VECTOR]);
    let mut seed = 0;
    c.bench_function("reset carla-town01 50 cars", |b| {
        b.iter(|| {
            seed += 1;
            env.reset_into(seed, &mut view, &mut vector);
            black_box(view[0])
        })
    });
}

fn render(c: &mut Criterion) {
    use indrive_world::sensor::bev::{render, BevConfig, Scene};
    use indrive_world::sensor::raster::StaticLayers;
    use indrive_world::sim::collision::OBox;
    use rand::SeedableRng;
    let map = towns::builtin("carla-town01").unwrap().unwrap();
    let cfg = BevConfig::default();
    let layers = StaticLayers::build(&map, cfg.res);
    // The middle of the longest lane outside junctions.
    let lane = (0..map.graph.lanes.len())
        .filter(|&i| map.graph.lanes[i].junction.is_none())
        .max_by(|&a, &b| {
            let len = |i: usize| map.graph.lanes[i].length();
            len(a).total_cmp(&len(b))
        })
        .unwrap();
    let p = map.pose_along(lane, 0.5 * map.graph.lanes[lane].length());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut out = vec![0u8; cfg.size * cfg.size];
    for (name, yaw) in [
        ("east", 0.0),
        ("north-east", 0.785),
        ("north", 1.571),
        ("west", 3.1),
    ] {
        let scene = Scene {
            ego: OBox {
                cx: p.x,
                cy: p.y,
                yaw,
                half_len: 2.3,
                half_wid: 1.0,
            },
            vehicles: &[],
            obstacles: &[],
            lights: &[],
            route: &[],
            range: None,
            noise: 0.0,
        };
        c.bench_function(&format!("render carla-town01 view, heading {name}"), |b| {
            b.iter(|| {
                render(&layers, &cfg, &scene, &mut rng, &mut out);
                black_box(out[0])
            })
        });
    }
}

criterion_group!(benches, step, step_as_sim_bench, reset_as_sim_bench, render);
criterion_main!(benches);
