"""The learner learns (muzero-general's CI idea): on a Shapes2D whose every episode starts from the same layout,
a short ObjectZero run on ground-truth slots must beat the random policy by a margin that a learner that does
not learn cannot reach. About 1-2 minutes on 2 CPU cores."""
import numpy as np

from minizero import selfplay, train
from minizero.envs import Shapes2DEnv

LAYOUT = np.array([[2, 1], [0, 4], [4, 0], [4, 4], [2, 2]])  # (row, col) of the 4 movable shapes and the goal
STEPS = 30


class FixedLayoutShapes2D(Shapes2DEnv):
    """Shapes2D that starts every episode from LAYOUT: one path to learn, so a few hundred updates suffice."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._pos, self._t = LAYOUT.copy(), 0
        return self._observe()


def random_return(episodes=200, seed=0):
    rng, total = np.random.default_rng(seed), 0.0
    for _ in range(episodes):
        env = FixedLayoutShapes2D(max_steps=STEPS)
        env.reset()
        while True:
            _, r, terminated, truncated, _ = env.step(int(rng.integers(16)))
            total += r
            if terminated or truncated:
                break
    return total / episodes


def test_objectzero_learns_a_fixed_layout(monkeypatch, tmp_path):
    monkeypatch.setattr(selfplay, "make_env", lambda name, **kw: FixedLayoutShapes2D(max_steps=STEPS))
    baseline = random_return()
    assert -1.0 < baseline < 0.0  # about -0.45: mostly steps and bumps, a goal now and then
    cfg = train.parse_config(["--env", "Shapes2D", "--slots", "oracle", "--max-episode-steps", str(STEPS),
                              "--hidden", "64", "--batch-size", "64", "--value-max", "5", "--no-zero-init-heads",
                              "--lr", "1e-3",
                              "--replay-ratio", "0.5", "--w-consistency", "50", "--num-candidates", "16",
                              "--start-training", "500", "--start-mix-step", "20000", "--env-steps", "1000",
                              "--eval-interval", "500", "--eval-episodes", "2", "--checkpoint-interval", "5000",
                              "--device", "cpu", "--run-dir", str(tmp_path)])
    train.train(cfg)
    rows = train_rows(tmp_path / "progress.csv")
    assert [r["updates"] for r in rows] == ["0", "250"]
    final = float(rows[-1]["mean_return"])
    # one goal (+0.99) and no more than a few bumps; before learning the greedy policy scores about -3
    assert final > baseline + 1.0, (final, baseline, [r["mean_return"] for r in rows])


def train_rows(path):
    import csv
    with open(path) as f:
        return list(csv.DictReader(f))
