//! A fixed amount of stepping for profilers, which want the same work on every run:
//! `cargo run --release -p indrive-world --example steps -- [TOWN] [STEPS] [WORLDS]` steps
//! one world of TOWN (default `carla-town01`) with 50 cars STEPS times (default 20,000)
//! with the driver `indrive sim bench` uses, and prints the episodes and a checksum of
//! the last view; with WORLDS, a `VecEnv` of that many worlds steps them STEPS times in
//! all, as `sim bench`'s all-threads run does.

use std::sync::Arc;

use indrive_world::env::{Autoreset, DrivingEnv, Town, VecEnv, WorldConfig, VECTOR};
use indrive_world::map::towns;
use rand::{Rng, SeedableRng};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "carla-town01".into());
    let steps: u64 = match args.next() {
        Some(s) => s.parse().map_err(|e| format!("STEPS {s:?}: {e}"))?,
        None => 20_000,
    };
    let map = towns::builtin(&name).ok_or_else(|| format!("no built-in town {name:?}"))??;
    let cfg = WorldConfig {
        cars: Some(50),
        ..Default::default()
    };
    let town = Town::new(map, cfg.bev.res);
    if let Some(w) = args.next() {
        let worlds: usize = w.parse().map_err(|e| format!("WORLDS {w:?}: {e}"))?;
        if worlds == 0 {
            return Err("WORLDS must be at least 1".into());
        }
        let mut venv = VecEnv::new(Arc::clone(&town), cfg, worlds)?;
        let (mut view, mut vector) = (
            vec![0u8; worlds * venv.view_len()],
            vec![0f32; worlds * VECTOR],
        );
        // On a thread of rayon's pool, as `indrive` runs its commands.
        rayon::scope(|_| -> Result<(), indrive_world::env::EnvError> {
            venv.reset_into(0, &mut view, &mut vector);
            for k in 0..steps / worlds as u64 {
                let policy = |e: &mut DrivingEnv, _| e.bench_action(k % 2 == 0);
                venv.step_into_with(policy, &mut view, &mut vector, Autoreset::NextStep)?;
            }
            Ok(())
        })?;
        let sum = checksum(&view);
        println!("{name}: {steps} steps in {worlds} worlds, last views' checksum {sum:016x}");
        return Ok(());
    }
    let mut env = DrivingEnv::new(town, cfg)?;
    let (mut view, mut vector) = (vec![0u8; env.view_len()], vec![0f32; VECTOR]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    env.reset_into(0, &mut view, &mut vector);
    let mut episodes = 1;
    for _ in 0..steps {
        let a = env.bench_action(rng.gen_bool(0.5));
        if env.step_into(&a, &mut view, &mut vector)?.end.is_some() {
            env.reset_into(rng.gen(), &mut view, &mut vector);
            episodes += 1;
        }
        std::hint::black_box(&view);
    }
    let sum = checksum(&view);
    println!("{name}: {steps} steps in {episodes} episodes, last view's checksum {sum:016x}");
    Ok(())
}

/// A hash of the views' bytes, to see that two builds rendered the same.
fn checksum(view: &[u8]) -> u64 {
    view.iter()
        .fold(0u64, |h, &b| h.wrapping_mul(31).wrapping_add(b.into()))
}
