"""Random motor babbling on the Gymnasium environment: uniform random targets, one move each.

    python examples/random_babbling.py --steps 200 --seed 0 --out runs/babbling.npz

Prints how much of the workspace the babbling covered and how long the moves took (simulated),
and with ``--out`` saves the (position, frame) pairs it saw: a visuo-motor dataset of the kind a
learner would pretrain on. Needs ``pip install 'pemj[gym]'``.
"""

import argparse

import pemj  # first: it pins the numeric kernels before NumPy loads (README, "Reproducible to the bit")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

COVERAGE_CELLS = 10
"""The workspace is cut into COVERAGE_CELLS × COVERAGE_CELLS cells to measure coverage."""
TARGET_STREAM = 1
"""The targets come from their own stream of the seed: an action space seeded with the environment's own
seed would draw, as its first target, the very start position the environment drew."""


def babble(steps: int, seed: int, scene: str | None) -> dict[str, np.ndarray]:
    """``steps`` random moves from a seeded start; every settled position and frame, and each move's duration."""
    env = gym.make(pemj.GYMNASIUM_ENV_ID, frame_channel_axis=False,  # (64, 64) frames, as pemj's scans hold them
                   **({"scene": scene} if scene else {}))
    try:
        env.action_space.seed(int(np.random.SeedSequence([seed, TARGET_STREAM]).generate_state(1)[0]))
        observation, _ = env.reset(seed=seed)
        positions, frames, durations = [observation["position"]], [observation["frame"]], []
        for _ in range(steps):
            observation, _, _, _, info = env.step(env.action_space.sample())
            positions.append(observation["position"])
            frames.append(observation["frame"])
            durations.append(info["duration_s"])
    finally:
        env.close()
    return {"positions": np.array(positions), "frames": np.array(frames), "durations_s": np.array(durations)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="random moves (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the start and of the targets")
    parser.add_argument("--scene", help="another MJCF scene (default: pemj's default world)")
    parser.add_argument("--out", help="save positions and frames to this .npz file")
    args = parser.parse_args()
    data = babble(args.steps, args.seed, args.scene)
    cells = np.clip((data["positions"] * COVERAGE_CELLS).astype(int), 0, COVERAGE_CELLS - 1)
    visited = len({tuple(cell) for cell in cells}) / COVERAGE_CELLS ** 2
    print(f"{args.steps} random moves: {visited:.0%} of the {COVERAGE_CELLS}x{COVERAGE_CELLS} workspace cells "
          f"visited, {data['durations_s'].sum():.1f} s of simulated motion "
          f"({data['durations_s'].mean():.2f} s a move)")
    if args.out:
        np.savez_compressed(args.out, **data)
        print(f"wrote {args.out} ({len(data['frames'])} frames)")


if __name__ == "__main__":
    main()
