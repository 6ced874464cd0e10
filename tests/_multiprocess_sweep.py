"""Helper of tests/test_sweep.py and tests/test_tune.py: the tiny pointing config they share (so
that the model is fitted once per pytest process: jaxtele.engine.pipeline caches the fit per settings),
and a script that runs its sweep in a fresh process with several (forced) CPU devices, optionally
as one process of a jax.distributed job, and writes the summaries as JSON.

    python tests/_multiprocess_sweep.py OUT.json CHUNK [COORDINATOR NUM_PROCESSES PROCESS_ID]

The caller sets XLA_FLAGS=--xla_force_host_platform_device_count=D and JAX_PLATFORMS=cpu, and
optionally JAXTELE_TEST_FITTED: a pickle of (model as numpy arrays, extra), the fitted model of
jaxtele.engine.pipeline.build to use instead of fitting again.
"""

import json
import os
import sys

# 4 s trials of kinematic pointing; a short hold and gate so that trials finish and the
# arbiter's parameters matter within the horizon; a tiny model fit.
TINY_TOML = """
experiment = "pointing"
seed = 0
physics = "kinematic"
n_steps = 150

[task]
hold_time = 0.5

[demos]
n_demos = 10

[model]
n_iter = 30
horizon = 60

[predictor]
beta = 5.0

[arbiter]
method = "sigmoid"
alpha_min = 0.6
gate_distance = 0.1
sigmoid_a = 2.0
sigmoid_o = 0.0

[sweep]
mode = "grid"
n_trials = 5
chunk = 8
metric = "cost"

[sweep.params]
"arbiter.alpha_min" = {values = [0.0, 0.6]}
"arbiter.sigmoid_o" = {low = 0.0, high = 4.0, n = 2}

[tune]
steps = 4
batch = 4
n_test = 8
checkpoint_every = 2
learning_rate = 0.1
temperature = 0.01

[tune.params]
"arbiter.alpha_min" = {low = 0.0, high = 0.9}
"""


def tiny_cfg(name="tiny"):
    from jaxtele.engine import config

    return config.loads(TINY_TOML, f"{name}.toml")


def main(argv):
    out, chunk = argv[0], int(argv[1])
    import jax

    jax.config.update("jax_enable_x64", True)  # as tests/conftest.py: the parent compares bitwise
    if len(argv) > 2:
        coordinator, n_proc, pid = argv[2], int(argv[3]), int(argv[4])
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=n_proc, process_id=pid)
    from jaxtele.engine import pipeline
    from jaxtele.studies import sweep

    fitted = os.environ.get("JAXTELE_TEST_FITTED")
    if fitted:
        # the parent's fitted model (the same arrays, and no second fit on a shared 2-core machine)
        import pickle

        import jax.numpy as jnp

        with open(fitted, "rb") as f:
            model, extra = pickle.load(f)
        model = jax.tree.map(jnp.asarray, model)
        pipeline.fitted = lambda *args: (model, extra)
    res = sweep.run(tiny_cfg(), chunk=chunk)
    doc = {k: res[k] for k in ("summaries", "points", "devices", "processes", "chunk", "best")}
    doc["local_devices"] = jax.local_device_count()
    doc["process_index"] = jax.process_index()
    with open(out + ".tmp", "w") as f:
        json.dump(doc, f)
    os.replace(out + ".tmp", out)


if __name__ == "__main__":
    main(sys.argv[1:])
