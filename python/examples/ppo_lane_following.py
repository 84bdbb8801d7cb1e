"""Stable-Baselines3 PPO learns lane following in `town-seen` on indrive's vector
environment, then is evaluated by the rules of `indrive eval` (50 episodes of the greedy
policy, episode i from world seed `seed * 1_000_033 + i`, a success being an episode that
spends its 1,000-step budget without an infraction or a stall).

    pip install ./python stable-baselines3
    python python/examples/ppo_lane_following.py [--steps 1000000] [--seed 0]

The policy sees the observation's vector (speed, last controls, the offset and heading
against the route's lane, the route's bearing ahead, the gap to the car ahead and the
speed it closes at): an MLP learns from it in minutes on a CPU. The second action is a
target speed under the cruise control (``cruise_speed``), as in indrive's `cpu` preset.
Prints the evaluation as one JSON line and writes the model beside ``--out``.
"""

import argparse
import json
import time

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

import indrive
from indrive.sb3 import IndriveVecEnv


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1_000_000, help="environment steps to train for")
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map", default="town-seen")
    p.add_argument("--eval-map", action="append", help="towns to evaluate in (default: --map)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--cruise-speed", type=float, default=6.0)
    p.add_argument("--out", default="ppo_lane_following")
    p.add_argument("--load", help="evaluate this saved model (a --out of an earlier run) instead of training")
    args = p.parse_args()

    world = dict(task="lf", density="moderate", cruise_speed=args.cruise_speed,
                 image=32, frames=1, meters_per_pixel=0.5)
    train_s = None
    if args.load:
        model = PPO.load(args.load, device="cpu")
    else:
        env = VecMonitor(IndriveVecEnv(args.num_envs, keys=("vector",), map=args.map, **world))
        env.seed(args.seed)
        model = PPO("MlpPolicy", env, n_steps=256, batch_size=512, n_epochs=5, gamma=0.99,
                    learning_rate=3e-4, ent_coef=0.0, seed=args.seed, device="cpu", verbose=0)
        t0 = time.perf_counter()
        model.learn(total_timesteps=args.steps, progress_bar=False)
        train_s = time.perf_counter() - t0
        model.save(args.out)

    def policy(obs):
        action, _ = model.predict(obs["vector"], deterministic=True)
        return action

    results = {}
    for town in args.eval_map or [args.map]:
        t1 = time.perf_counter()
        r = indrive.evaluate(policy, episodes=args.episodes, seed=args.seed, map=town, **world)
        r["seconds"] = round(time.perf_counter() - t1, 1)
        results[town] = r
        print(f"{town}: success {r['success_rate']:.0%}, infractions {r['infraction_rate']:.0%}, "
              f"{r['mean_distance_m']:.0f} m per episode at {r['mean_speed_m_s']:.2f} m/s, "
              f"ends {r['end_causes']}", flush=True)
    summary = {"seed": args.seed, "eval": results}
    if train_s is not None:
        summary.update(steps=args.steps, train_seconds=round(train_s, 1),
                       steps_per_s=round(args.steps / train_s, 1))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
