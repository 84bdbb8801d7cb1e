//! Many driving worlds side by side, stepped in parallel threads: `step` hands back each
//! world's step (a finished episode starts the next at once); `step_into` writes the
//! observations into the caller's arrays, restarting finished worlds on the same step or
//! on the next, as a binding's conventions ask.

use std::sync::Arc;

use rayon::prelude::*;

use super::*;

/// Many worlds stepped in parallel threads, each with its own seed; a finished episode
/// starts the next at once (its first observation in `Vectored::reset_obs`).
pub struct VecEnv {
    pub envs: Vec<DrivingEnv>,
    seed: u64,
    episodes: u64,
    /// Worlds whose last `step_into` ended an episode under `Autoreset::NextStep`.
    ended: Vec<bool>,
    /// Steps of all the worlds together since `new`: the schedule's clock (`Env::set_clock`).
    steps: u64,
}

/// When `VecEnv::step_into` starts a finished world's next episode.
pub enum Autoreset<'a> {
    /// On the step after the one that ended it, in place of stepping (Gymnasium's
    /// default): that step's observation is the new episode's first.
    NextStep,
    /// On the step that ended it: its observation is the new episode's first, and the
    /// last observation of the one that ended is written into these arrays, laid out as
    /// the observation's (Stable-Baselines3's convention; Gymnasium's `SAME_STEP`).
    SameStep {
        view: &'a mut [u8],
        vector: &'a mut [f32],
    },
}

/// What `VecEnv::step_into` did with one world.
#[derive(Debug, Clone, PartialEq)]
pub enum Slot {
    /// The world stepped under its action. Under `Autoreset::SameStep` a step that ended
    /// the episode also started the next.
    Stepped(Outcome),
    /// The world started its next episode in place of a step (`Autoreset::NextStep`).
    Restarted,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Vectored {
    pub step: Step,
    /// When the step ended an episode: the first observation of the next one.
    pub reset_obs: Option<Observation>,
}

/// One world's part of a `step_into`: the world, its rows of the caller's arrays, and the
/// seed of the episode it starts instead of stepping, if it does.
struct World<'a> {
    index: usize,
    env: &'a mut DrivingEnv,
    view: &'a mut [u8],
    vector: &'a mut [f32],
    seed: Option<u64>,
}

/// `work` on every item, handed out one at a time to the calling thread and to one task
/// per other thread of the pool, whichever asks first: the caller starts at once
/// instead of waiting for the pool to wake, and a slow item holds up no one else's.
/// The results are in the items' order.
fn shared_out<T: Send, R: Send>(items: Vec<T>, work: &(impl Fn(T) -> R + Sync)) -> Vec<R> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Mutex;
    let n = items.len();
    let items: Vec<Mutex<Option<T>>> = items.into_iter().map(|t| Mutex::new(Some(t))).collect();
    let results: Vec<Mutex<Option<R>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let drain = || loop {
        let i = next.fetch_add(1, Ordering::Relaxed);
        let Some(cell) = items.get(i) else { break };
        let item = cell.lock().expect("no panic holds it").take();
        let result = work(item.expect("each item is taken once"));
        *results[i].lock().expect("no panic holds it") = Some(result);
    };
    let helpers = rayon::current_num_threads()
        .saturating_sub(1)
        .min(n.saturating_sub(1));
    rayon::in_place_scope(|scope| {
        for _ in 0..helpers {
            scope.spawn(|_| drain());
        }
        drain();
    });
    results
        .into_iter()
        .map(|r| {
            r.into_inner()
                .expect("no panic holds it")
                .expect("every item ran")
        })
        .collect()
}

impl VecEnv {
    pub fn new(town: Arc<Town>, cfg: WorldConfig, n: usize) -> Result<Self, EnvError> {
        let envs = (0..n)
            .map(|_| DrivingEnv::new(Arc::clone(&town), cfg.clone()))
            .collect::<Result<_, _>>()?;
        Ok(VecEnv {
            ended: vec![false; n],
            steps: 0,
            envs,
            seed: 0,
            episodes: 0,
        })
    }

    /// Seed of the k-th episode started from base seed `seed`.
    fn episode_seed(&self, k: u64) -> u64 {
        self.seed.wrapping_mul(1_000_003).wrapping_add(k)
    }

    /// The seed of the next episode to start, counted over all worlds.
    fn next_seed(&mut self) -> u64 {
        let s = self.episode_seed(self.episodes);
        self.episodes += 1;
        s
    }

    /// Starts every world afresh from base seed `seed`: world i's first episode is the
    /// i-th; later episodes take the next in the order the worlds finish them (by index
    /// within a step).
    fn restart(&mut self, seed: u64) -> Vec<u64> {
        self.seed = seed;
        self.episodes = 0;
        self.ended.fill(false);
        for e in &mut self.envs {
            e.set_clock(self.steps);
        }
        (0..self.envs.len()).map(|_| self.next_seed()).collect()
    }

    pub fn reset(&mut self, seed: u64) -> Vec<Observation> {
        let seeds = self.restart(seed);
        self.envs
            .par_iter_mut()
            .zip(seeds)
            .map(|(e, s)| e.reset(s))
            .collect()
    }

    /// `reset` with the observations written into `view` (worlds x frames x size x size)
    /// and `vector` (worlds x `VECTOR`).
    pub fn reset_into(&mut self, seed: u64, view: &mut [u8], vector: &mut [f32]) {
        let len = self.view_len();
        let seeds = self.restart(seed);
        self.envs
            .par_iter_mut()
            .zip(view.par_chunks_exact_mut(len))
            .zip(vector.par_chunks_exact_mut(VECTOR))
            .zip(seeds)
            .for_each(|(((e, b), v), s)| e.reset_into(s, b, v));
    }

    /// Bytes of one world's view.
    pub fn view_len(&self) -> usize {
        self.envs.first().map_or(0, DrivingEnv::view_len)
    }

    /// Steps every world in parallel with its action, the observations written into
    /// `view` and `vector` as `reset_into` lays them out, finished worlds restarted as
    /// `autoreset` says. A NaN in any action is an error before any world steps.
    pub fn step_into(
        &mut self,
        actions: &[Action],
        view: &mut [u8],
        vector: &mut [f32],
        autoreset: Autoreset,
    ) -> Result<Vec<Slot>, EnvError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per world");
        for a in actions {
            a.clipped()?;
        }
        self.step_into_with(|_, i| actions[i], view, vector, autoreset)
    }

    /// `step_into` with each world's action from `policy` (world, index), computed in the
    /// world's own thread, as `step_with` does.
    pub fn step_into_with(
        &mut self,
        policy: impl Fn(&mut DrivingEnv, usize) -> Action + Sync,
        view: &mut [u8],
        vector: &mut [f32],
        autoreset: Autoreset,
    ) -> Result<Vec<Slot>, EnvError> {
        let len = self.view_len();
        let restarting = std::mem::replace(&mut self.ended, vec![false; self.envs.len()]);
        let seeds: Vec<Option<u64>> = restarting
            .iter()
            .map(|&r| r.then(|| self.next_seed()))
            .collect();
        let clock = self.steps;
        self.steps += self.envs.len() as u64;
        let worlds: Vec<World> = self
            .envs
            .iter_mut()
            .zip(view.chunks_exact_mut(len))
            .zip(vector.chunks_exact_mut(VECTOR))
            .zip(seeds)
            .enumerate()
            .map(|(index, (((env, view), vector), seed))| World {
                index,
                env,
                view,
                vector,
                seed,
            })
            .collect();
        let slots = shared_out(worlds, &|w: World| match w.seed {
            Some(s) => {
                w.env.set_clock(clock);
                w.env.reset_into(s, w.view, w.vector);
                Ok(Slot::Restarted)
            }
            None => {
                let a = policy(w.env, w.index);
                w.env.step_into(&a, w.view, w.vector).map(Slot::Stepped)
            }
        });
        let slots = slots.into_iter().collect::<Result<Vec<Slot>, EnvError>>()?;
        let ended: Vec<bool> = slots
            .iter()
            .map(|s| matches!(s, Slot::Stepped(o) if o.end.is_some()))
            .collect();
        match autoreset {
            Autoreset::NextStep => self.ended = ended,
            Autoreset::SameStep {
                view: last_view,
                vector: last_vector,
            } => {
                let seeds: Vec<Option<u64>> =
                    ended.iter().map(|&e| e.then(|| self.next_seed())).collect();
                let clock = self.steps;
                self.envs
                    .par_iter_mut()
                    .zip(view.par_chunks_exact_mut(len))
                    .zip(vector.par_chunks_exact_mut(VECTOR))
                    .zip(last_view.par_chunks_exact_mut(len))
                    .zip(last_vector.par_chunks_exact_mut(VECTOR))
                    .zip(seeds)
                    .for_each(|(((((e, b), v), lb), lv), seed)| {
                        if let Some(s) = seed {
                            lb.copy_from_slice(b);
                            lv.copy_from_slice(v);
                            e.set_clock(clock);
                            e.reset_into(s, b, v);
                        }
                    });
            }
        }
        Ok(slots)
    }

    pub fn step(&mut self, actions: &[Action]) -> Result<Vec<Vectored>, EnvError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per world");
        self.step_with(|_, i| actions[i])
    }

    /// Steps every world with the action `policy` gives for it (world, index), computed in
    /// the world's own thread: for drivers that read the world, like the rule-based one.
    pub fn step_with(
        &mut self,
        policy: impl Fn(&mut DrivingEnv, usize) -> Action + Sync,
    ) -> Result<Vec<Vectored>, EnvError> {
        let worlds: Vec<(usize, &mut DrivingEnv)> = self.envs.iter_mut().enumerate().collect();
        let results = shared_out(worlds, &|(i, e): (usize, &mut DrivingEnv)| {
            let a = policy(e, i);
            e.step(&a)
        });
        self.steps += self.envs.len() as u64;
        let mut out = Vec::with_capacity(results.len());
        for (i, r) in results.into_iter().enumerate() {
            let step = r?;
            let reset_obs = if step.end.is_some() {
                let s = self.next_seed();
                self.envs[i].set_clock(self.steps);
                Some(self.envs[i].reset(s))
            } else {
                None
            };
            out.push(Vectored { step, reset_obs });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::towns;

    #[test]
    fn shared_out_returns_each_items_result_in_the_items_order() {
        // Items of uneven cost, so the threads take them out of order.
        let items: Vec<u64> = (0..37).collect();
        let out = shared_out(items, &|i: u64| {
            std::hint::black_box((0..(i % 5) * 20_000).sum::<u64>());
            i * i
        });
        assert_eq!(out, (0..37).map(|i| i * i).collect::<Vec<u64>>());
        assert!(shared_out(Vec::<u64>::new(), &|i: u64| i).is_empty());
    }

    /// Worlds whose episodes end every 5 steps, with a small view.
    fn worlds(n: usize) -> VecEnv {
        let town = Town::new(towns::load("town-unseen").unwrap(), 0.5);
        let mut cfg = WorldConfig {
            episode_steps: 5,
            ..WorldConfig::default()
        };
        cfg.bev.size = 16;
        cfg.bev.res = 0.5;
        cfg.bev.frames = 2;
        VecEnv::new(town, cfg, n).unwrap()
    }

    fn actions(t: usize, n: usize) -> Vec<Action> {
        (0..n)
            .map(|i| Action {
                steer: 0.3 * ((t + i) as f64).sin(),
                throttle: 0.6,
                brake: 0.0,
            })
            .collect()
    }

    fn flatten(obs: &[Observation]) -> (Vec<u8>, Vec<f32>) {
        (
            obs.iter().flat_map(|o| o.bev.clone()).collect(),
            obs.iter().flat_map(|o| o.vector).collect(),
        )
    }

    #[test]
    fn into_arrays_same_step_is_step_with_the_observations_laid_out() {
        let (n, mut a, mut b) = (3, worlds(3), worlds(3));
        let len = a.view_len();
        let (mut view, mut vector) = (vec![0; n * len], vec![0.0; n * VECTOR]);
        let (mut last_view, mut last_vector) = (vec![0; n * len], vec![0.0; n * VECTOR]);
        assert_eq!(flatten(&a.reset(11)), {
            b.reset_into(11, &mut view, &mut vector);
            (view.clone(), vector.clone())
        });
        for t in 0..12 {
            let steps = a.step(&actions(t, n)).unwrap();
            let autoreset = Autoreset::SameStep {
                view: &mut last_view,
                vector: &mut last_vector,
            };
            let slots = b
                .step_into(&actions(t, n), &mut view, &mut vector, autoreset)
                .unwrap();
            let next: Vec<Observation> = steps
                .iter()
                .map(|s| s.reset_obs.clone().unwrap_or_else(|| s.step.obs.clone()))
                .collect();
            assert_eq!(flatten(&next), (view.clone(), vector.clone()), "step {t}");
            for (i, (s, slot)) in steps.iter().zip(&slots).enumerate() {
                let Slot::Stepped(o) = slot else {
                    panic!("same-step worlds always step")
                };
                assert_eq!(
                    (o.rewards, o.end, o.info),
                    (s.step.rewards, s.step.end, s.step.info)
                );
                if s.reset_obs.is_some() {
                    assert_eq!(&last_view[i * len..(i + 1) * len], &s.step.obs.bev[..]);
                    assert_eq!(
                        &last_vector[i * VECTOR..(i + 1) * VECTOR],
                        &s.step.obs.vector
                    );
                }
            }
        }
    }

    #[test]
    fn next_step_restarts_a_finished_world_one_step_later_with_the_same_episode() {
        let (n, mut same, mut next) = (2, worlds(2), worlds(2));
        let len = same.view_len();
        let buffers = || (vec![0u8; n * len], vec![0f32; n * VECTOR]);
        let ((mut sv, mut sx), (mut lv, mut lx), (mut nv, mut nx)) =
            (buffers(), buffers(), buffers());
        same.reset_into(5, &mut sv, &mut sx);
        next.reset_into(5, &mut nv, &mut nx);
        // Episodes last 5 steps: both end on step 5 (t = 4); under NextStep step 6 restarts
        // them, showing the first observation that SameStep showed after step 5.
        for t in 0..5 {
            let autoreset = Autoreset::SameStep {
                view: &mut lv,
                vector: &mut lx,
            };
            same.step_into(&actions(t, n), &mut sv, &mut sx, autoreset)
                .unwrap();
            let slots = next
                .step_into(&actions(t, n), &mut nv, &mut nx, Autoreset::NextStep)
                .unwrap();
            assert!(slots.iter().all(|s| matches!(s, Slot::Stepped(_))));
        }
        assert_eq!((&lv, &lx), (&nv, &nx), "the last observations agree");
        let slots = next
            .step_into(&actions(5, n), &mut nv, &mut nx, Autoreset::NextStep)
            .unwrap();
        assert_eq!(slots, vec![Slot::Restarted; n]);
        assert_eq!(
            (&sv, &sx),
            (&nv, &nx),
            "the new episodes' first observations agree"
        );
    }

    #[test]
    fn the_schedule_counts_the_steps_of_all_the_worlds() {
        use crate::sim::weather::Weather;
        // Four worlds, episodes of 5 steps, a redraw due every 40 steps: 10 rounds of all
        // four worlds make 40, where one world alone would need 40 rounds.
        let town = Town::new(towns::load("town-unseen").unwrap(), 0.5);
        let mut cfg = WorldConfig {
            episode_steps: 5,
            schedule_every: 40,
            density: Density::Empty,
            ..WorldConfig::default()
        };
        cfg.bev.size = 16;
        cfg.bev.res = 0.5;
        let n = 4;
        let mut w = VecEnv::new(town, cfg, n).unwrap();
        let len = w.view_len();
        let (mut view, mut vector) = (vec![0; n * len], vec![0.0; n * VECTOR]);
        w.reset_into(3, &mut view, &mut vector);
        let drawn = |w: &VecEnv| {
            w.envs
                .iter()
                .filter(|e| (e.weather, e.density) != (Weather::Clear, Density::Empty))
                .count()
        };
        for t in 0..20 {
            w.step_into(
                &[Action::default(); 4],
                &mut view,
                &mut vector,
                Autoreset::NextStep,
            )
            .unwrap();
            if t < 10 {
                assert_eq!(drawn(&w), 0, "nothing is due before 40 steps (round {t})");
            }
        }
        assert!(
            drawn(&w) > 0,
            "the restarts after 40 steps of all worlds redrew"
        );
    }

    #[test]
    fn a_policy_that_reads_each_world_steps_as_its_actions_would() {
        // The rule-based driver asked in each world's thread gives what its actions, asked
        // beforehand, give: same observations, same outcomes, across a restart.
        let (n, mut a, mut b) = (3, worlds(3), worlds(3));
        let len = a.view_len();
        let buffers = || (vec![0u8; n * len], vec![0f32; n * VECTOR]);
        let ((mut av, mut ax), (mut bv, mut bx)) = (buffers(), buffers());
        a.reset_into(9, &mut av, &mut ax);
        b.reset_into(9, &mut bv, &mut bx);
        for t in 0..8 {
            let acts: Vec<Action> = a.envs.iter_mut().map(|e| e.autopilot()).collect();
            let sa = a
                .step_into(&acts, &mut av, &mut ax, Autoreset::NextStep)
                .unwrap();
            let sb = b
                .step_into_with(|e, _| e.autopilot(), &mut bv, &mut bx, Autoreset::NextStep)
                .unwrap();
            assert_eq!(sa, sb, "step {t}");
            assert_eq!((&av, &ax), (&bv, &bx), "step {t}");
        }
    }

    #[test]
    fn a_nan_in_any_action_steps_no_world() {
        let (n, mut w) = (2, worlds(2));
        let len = w.view_len();
        let (mut view, mut vector) = (vec![0; n * len], vec![0.0; n * VECTOR]);
        w.reset_into(1, &mut view, &mut vector);
        let mut acts = actions(0, n);
        acts[1].steer = f64::NAN;
        let e = w.step_into(&acts, &mut view, &mut vector, Autoreset::NextStep);
        assert_eq!(e, Err(EnvError::NanAction("steer")));
        assert!(w.envs.iter().all(|e| e.steps == 0));
    }
}
