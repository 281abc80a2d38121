"""TLFSD as a LeRobot policy, evaluated by lerobot's own ``eval_policy`` (pc_success).

Fits TLFSD on the scripted labelled demos of a project env (as examples/gym_policy.py does),
wraps it as a ``PreTrainedPolicy`` (type "tlfsd"), saves it with ``save_pretrained``, loads it back
through lerobot's factory (``get_policy_class("tlfsd").from_pretrained``, processors with
``make_pre_post_processors``), and runs ``lerobot.scripts.lerobot_eval.eval_policy`` on a
``SyncVectorEnv`` with SAME_STEP autoreset. Prints lerobot's ``pc_success`` next to the success
rate of the gym evaluation (tlfsd_torch.policies.evaluate_policy) on the same seeds.

    HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 .venv/bin/python examples/lerobot_eval.py [--env ID] [--episodes 100]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # everything is local; never reach the hub

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gym_policy import fit_models  # noqa: E402

import tlfsd_torch.envs as te  # noqa: E402
from tlfsd_torch.policies import evaluate_policy  # noqa: E402
from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="tlfsd_torch/PointReach2D-v0")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--batch-size", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/lerobot_tlfsd_policy")
    args = ap.parse_args()
    te.register_envs()

    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import eval_policy

    model, _, demos, env = fit_models(args.env)
    policy = TLFSDLeRobotPolicy.from_model(model, env.unwrapped.goal, horizon=env.unwrapped.horizon, device="cpu")
    policy.save_pretrained(args.out)
    print(f"saved {args.out}: {sorted(os.listdir(args.out))}")

    loaded = get_policy_class("tlfsd").from_pretrained(args.out)
    pre, post = make_pre_post_processors(loaded.config, pretrained_path=args.out)
    identity = PolicyProcessorPipeline(steps=[])  # no env-specific processing for these envs
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(args.env) for _ in range(args.batch_size)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    info = eval_policy(venv, loaded, identity, identity, pre, post, n_episodes=args.episodes,
                       start_seed=args.seed)
    venv.close()
    agg = info["aggregated"]
    gym_eval = evaluate_policy(model, args.env, args.episodes, seed=args.seed)
    same = np.array_equal([e["success"] for e in info["per_episode"]], gym_eval.successes)
    print(f"{args.env}: lerobot eval_policy pc_success = {agg['pc_success']:.1f}% "
          f"({agg['n_success']}/{agg['n_episodes']}, 95% CI {agg['pc_success_ci95'][0]:.1f}-"
          f"{agg['pc_success_ci95'][1]:.1f}%)")
    print(f"{args.env}: gym evaluation (same seeds)  = {100 * gym_eval.success_rate:.1f}%; "
          f"identical per episode: {same}")


if __name__ == "__main__":
    main()
