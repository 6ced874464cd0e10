"""Bring your own demonstrations, predictor and arbiter to a jaxtele run, then reuse the run's model.

    python experiments/examples/byo_run.py [--out DIR] [--trials N] [--demos N] [--tiny]

1. Demonstrations from plain arrays: N reaches (minimum-jerk paths from the right UR3's home pose to
   objects placed at random on the reach table, sampled every 20 ms) made with NumPy here, stand-ins
   for recordings of your own, converted by ``jaxtele.sim.demos.from_arrays`` (positions (N, T, 3)
   and the object frames) and saved as ``my_demos.npz`` (schema ``jaxtele.demos/1``).
2. A config (``my_reach.toml``, written next to them) that fits the TP-HSMM on those
   demonstrations (``[demos] path``) and runs the reach with the predictor of ``heading_example.py``
   and the arbiter of ``belief_arbiter.py`` by import path (``[predictor] builder`` /
   ``[arbiter] builder``, their parameters ``kappa`` / ``power`` in ``params``).
3. ``jaxtele run my_reach.toml``: the run folder keeps the fitted model (``model/``, orbax) and the
   demonstrations (``demos.npz``); then ``jaxtele run my_reach.toml --model <run folder>`` skips the
   fit and gives the same trials, into a new folder (the first run is kept).
4. ``jaxtele.engine.results.load`` reads both runs back.
"""

import argparse
import math
import os
import shutil
import sys

import numpy as np

from jaxtele import cli
from jaxtele.engine import results
from jaxtele.sim import demos, tasks

HERE = os.path.dirname(os.path.abspath(__file__))


def minimum_jerk(start, goal, n_steps):
    """(n_steps, 3) positions of the minimum-jerk path from start to goal (Flash & Hogan 1985)."""
    s = np.linspace(0.0, 1.0, n_steps)[:, None]
    return start + (goal - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def my_demonstrations(n: int, seed: int = 0) -> demos.Demos:
    """n reaches toward random objects of the reach scene, as plain arrays -> Demos."""
    rng = np.random.default_rng(seed)
    info = tasks.scene_info("reach")
    start = np.asarray(info.robot.arm("right").home_pos)
    height = float(info.mocap_pos[0, 2])
    paths, A, b = [], [], []
    for _ in range(n):
        goal = np.array([rng.uniform(0.25, 0.45), rng.uniform(-0.55, -0.15), height])
        yaw = rng.uniform(-math.pi, math.pi)
        duration = rng.uniform(1.2, 1.8)  # s: lengths differ
        paths.append(minimum_jerk(start, goal, int(duration / 0.02)))
        c, s_ = math.cos(yaw), math.sin(yaw)
        A.append([[[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]])  # one object frame (P = 1)
        b.append([goal])
    return demos.from_arrays(paths, (np.array(A), np.array(b)), dt=0.02, task="my_reach")


CONFIG = """experiment = "reach"
name = "my_reach"
physics = "auto"
batch_size = {batch}
n_steps = {n_steps}

[demos]
path = "my_demos.npz"          # relative to this file

[model]
n_iter = {n_iter}

[predictor]
builder = "heading_example:make_predictor"
params = {{kappa = 10.0}}

[arbiter]
builder = "belief_arbiter:make_arbiter"
params = {{power = 2.0}}
"""


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="byo-example")
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--demos", type=int, default=15)
    ap.add_argument("--tiny", action="store_true", help="CI size: 3 demonstrations, 3 EM iterations, 3 s trials")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    n_demos, n_iter, n_steps, batch = (3, 3, 150, 4) if a.tiny else (a.demos, 10, 0, 256)
    demos.save_demos(os.path.join(a.out, "my_demos.npz"), my_demonstrations(n_demos))
    for module in ("heading_example.py", "belief_arbiter.py"):  # found next to the config
        shutil.copy(os.path.join(HERE, module), a.out)
    cfg = os.path.join(a.out, "my_reach.toml")
    with open(cfg, "w") as f:
        f.write(CONFIG.format(batch=batch, n_steps=n_steps, n_iter=n_iter))
    runs = os.path.join(a.out, "runs")
    common = ["--trials", str(a.trials), "--out", runs, "--no-progress"]
    if cli.main(["run", cfg, *common]) != 0:
        sys.exit("the first run failed")
    first = os.path.join(runs, "my_reach")
    if cli.main(["run", cfg, *common, "--model", first]) != 0:
        sys.exit("the run with --model failed")
    a_, b_ = results.load(first), results.load(first + "-2")
    print(
        f"first run: {a_.folder} (artefacts {a_.doc['artefacts']}); second: {b_.folder}, the model read from "
        f"{b_.doc['config']['model']['path']}"
    )
    return {"first": a_, "second": b_}


if __name__ == "__main__":
    main()
