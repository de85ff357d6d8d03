"""Where the time goes in one replay step: physics + controller vs each camera render.

python benchmarks/replay_profile.py --image-size 64 --steps 100

One row per renderer (tiny, egl) and arm mesh (``robot_meshes``: coarse = the collision
meshes, detailed = the visual meshes; see oneact_gym/envs/cameras.py).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.envs import ENV_IDS


def profile(
    task: str, renderer: str, image_size: int, steps: int, robot_meshes: str = "coarse"
) -> dict[str, float]:
    """Milliseconds per replay step of physics + controller and of each camera's render."""
    env = gym.make(
        ENV_IDS[task],
        obs_mode="state",
        image_size=image_size,
        renderer=renderer,
        robot_meshes=robot_meshes,
    )
    aug = DemoAugmentationEnv(env, oneact_gym.bundled_demo(task))
    base = env.unwrapped
    from oneact_gym.envs.cameras import Renderer

    cams = Renderer(base.sim.physics_client, image_size, renderer)
    totals = {"physics": 0.0, "wrist": 0.0, "iso": 0.0}
    n = 0
    seed = 0
    while n < steps:
        aug.reset(seed=seed)
        seed += 1
        for target in aug.plan:
            t0 = time.perf_counter()
            aug.step(target)
            t1 = time.perf_counter()
            ee = base.robot.get_ee_position()
            cams.render("wrist", ee)
            t2 = time.perf_counter()
            cams.render("iso", ee)
            t3 = time.perf_counter()
            totals["physics"] += t1 - t0
            totals["wrist"] += t2 - t1
            totals["iso"] += t3 - t2
            n += 1
    cams.close()
    aug.close()
    return {k: 1000 * v / n for k, v in totals.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="push", choices=list(ENV_IDS))
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--renderers", nargs="+", default=["tiny", "egl"])
    parser.add_argument("--robot-meshes", nargs="+", default=["detailed", "coarse"])
    args = parser.parse_args()
    print(f"task={args.task}, image_size={args.image_size}, {args.steps} replay steps each")
    print(
        "| renderer | robot meshes | physics + controller [ms] | wrist render [ms] "
        "| iso render [ms] | total [ms/step] |"
    )
    print("|---|---|---|---|---|---|")
    for renderer in args.renderers:
        for meshes in args.robot_meshes:
            r = profile(args.task, renderer, args.image_size, args.steps, meshes)
            total = sum(r.values())
            print(
                f"| {renderer} | {meshes} | {r['physics']:.2f} | {r['wrist']:.2f} "
                f"| {r['iso']:.2f} | {total:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
