"""Differentiable trials (jaxtele.engine.pipeline) and gradient tuning (jaxtele.studies.tune) on the tiny kinematic
pointing config of tests/_multiprocess_sweep.py.

Gradients: jax.grad of the soft cost (the trial driver's soft evaluation, which pipeline.cost
averages) with respect to arbiter.alpha_min, arbiter.sigmoid_o and predictor.beta, with an ideal
device, against central finite differences of the same soft cost in float64, per trial, on the
trials where the soft cost is locally smooth (two step sizes agree, no kink; see locally_smooth);
the tuning default's biased gradient still a descent direction; both gradients and the finite
differences from one compiled program (a traced Soft.belief_gradient). Tuning: [tune.params]
validation; a run killed after 3 steps (stop_after) and resumed from its orbax checkpoint ends
exactly where an uninterrupted run ends (history, tuned parameters, held-out metrics); a checkpoint
folder of another setup is refused; the results and the output folder; Adam's first step goes
against the first gradient by the learning rate (in units of the range); gradients stay finite
with the default noisy depth-camera device."""

import json
import math
import re

import _multiprocess_sweep
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.engine import pipeline as PL
from jaxtele.sim import trial
from jaxtele.studies import tune

IDEAL = {"device.noise_std": 0.0, "device.dropout_prob": 0.0, "device.offset_std": 0.0, "device.sample_rate": 0.0}
NAMES = ("arbiter.alpha_min", "arbiter.sigmoid_o", "predictor.beta")
STEPS = {"arbiter.alpha_min": (1e-3, 3e-4), "arbiter.sigmoid_o": (1e-2, 3e-3), "predictor.beta": (1e-2, 3e-3)}
N_TRIALS = 12
PATH_WEIGHT = 0.5  # the finite-difference evaluation's soft cost adds 0.5 x the soft path length


@pytest.fixture(scope="module")
def setup():
    cfg = _multiprocess_sweep.tiny_cfg()
    return cfg, PL.build(cfg), tune.soft_settings(cfg)


# ----------------------------------------------------------------------------- gradients


def test_pipeline_validation(setup):
    cfg, pipe, _ = setup
    assert set(NAMES) | set(IDEAL) <= set(pipe.base) and pipe.base["arbiter.sigmoid_a"] == 2.0
    with pytest.raises(ValueError, match="arbiter.bogus"):
        PL.evaluate(pipe, {"arbiter.bogus": 0.0}, PL.trial_keys(cfg, 0, 2))
    with pytest.raises(ValueError, match=r"values\['arbiter.method'\]: expected one of"):
        PL.evaluate(pipe, {"arbiter.method": "bogus"}, PL.trial_keys(cfg, 0, 2))
    with pytest.raises(ValueError, match="physics"):
        PL.build(cfg, physics="bogus")
    with pytest.raises(ValueError, match="cfg"):
        PL.build({"seed": 0})


@pytest.fixture(scope="module")
def derivatives(setup):
    """Per trial: the soft cost at x0 and at x0 +- h for two step sizes h of each name (every point
    of every trial, E evaluations) and its gradient at every evaluation, for belief_gradient False
    and True, all from ONE compiled program: jax.grad of the evaluations' summed soft cost (the
    trial driver's soft evaluation, which pipeline.cost averages and tuning differentiates) with
    respect to per-evaluation values (E,) is each evaluation's own gradient (the trials of a batch
    are independent), and belief_gradient is a traced switch (Soft; bitwise the gradients of the
    two static settings). The FD values are the program's forward values."""
    cfg, pipe, soft = setup
    keys = np.asarray(PL.trial_keys(cfg, 0, N_TRIALS))
    x0 = {n: float(pipe.base[n]) for n in NAMES}
    pts = [x0] + [{**x0, n: x0[n] + s * h} for n in NAMES for h in STEPS[n] for s in (1, -1)]
    values = {n: jnp.asarray(np.repeat([p[n] for p in pts], N_TRIALS)) for n in NAMES}
    keys = jnp.asarray(np.tile(keys, (len(pts), 1)))

    @jax.jit
    def soft_grad(values, keys, exact, path_weight):
        def total(v):
            full = trial.full_values(pipe, {**IDEAL, **v}, keys.shape[0])
            m = trial.evaluate_traced(pipe, full, keys, soft._replace(belief_gradient=exact), path_weight=path_weight)
            return jnp.sum(m["soft_cost"]), m

        return jax.grad(total, has_aux=True)(values)

    g, metrics = {}, {}
    for exact in (False, True):  # the gradients are of the cost at path weight 0: the soft completion time
        grads, metrics[exact] = soft_grad(values, keys, jnp.asarray(exact), 0.0)
        g[exact] = {n: np.asarray(grads[n][:N_TRIALS]) for n in NAMES}  # at x0
    _, m = soft_grad(values, keys, jnp.asarray(True), PATH_WEIGHT)
    for k in ("soft_completion_time", "soft_path_length"):  # the switch and the path weight leave them alone
        np.testing.assert_array_equal(np.asarray(metrics[False][k]), np.asarray(metrics[True][k]), err_msg=k)
        np.testing.assert_array_equal(np.asarray(m[k]), np.asarray(metrics[True][k]), err_msg=k)
    c = np.asarray(m["soft_completion_time"]).reshape(len(pts), N_TRIALS)
    weighted = np.asarray(m["soft_completion_time"], np.float64) + PATH_WEIGHT * np.asarray(m["soft_path_length"])
    np.testing.assert_allclose(np.asarray(m["soft_cost"]), weighted, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(metrics[True]["soft_cost"]), np.asarray(m["soft_completion_time"]))
    assert np.asarray(m["soft_path_length"]).min() > 0.1
    c0, c = c[0], c[1:].reshape(len(NAMES), 2, 2, N_TRIALS)  # (name, h, sign, trial)
    h = {n: np.asarray(STEPS[n])[:, None] for n in NAMES}
    sides = {n: ((c[i, :, 0] - c0) / h[n], (c0 - c[i, :, 1]) / h[n]) for i, n in enumerate(NAMES)}  # right, left
    horizon = pipe.n_steps * pipe.control.dt
    return g, sides, c, horizon


def locally_smooth(right, left):
    """(trial,) True where the soft cost is differentiable within the steps: the central differences
    of both step sizes agree within 2 %, and the right and left slopes of the smaller step agree
    within 25 % (a kink, such as a clamp switching inside the step, makes central differences of
    any size agree on the mean of two slopes that jax.grad does not see). Tolerances are relative
    to the name's largest slope, so trials with a near-zero slope count as smooth."""
    central = (right + left) / 2
    scale = 1e-3 * np.abs(central).max()
    agree = np.abs(central[0] - central[1]) <= 0.02 * np.abs(central).max(0) + scale
    no_kink = np.abs(right[1] - left[1]) <= 0.25 * np.maximum(np.abs(right[1]), np.abs(left[1])) + scale
    return agree & no_kink


@pytest.mark.parametrize("name", NAMES)
def test_grad_of_soft_cost_matches_finite_differences(derivatives, name):
    """The soft cost of a closed-loop trial is smooth almost everywhere but not everywhere: the
    simulated operator has discrete events (a trial whose cost jumps between two nearby parameter
    values). On the trials where it is locally smooth (``locally_smooth``), at least 4 of 12, the
    mean exact gradient (Soft.belief_gradient=True) matches the mean finite difference within 5 %
    (the same surrogate, float64)."""
    g, sides, c, horizon = derivatives
    right, left = sides[name]
    smooth = locally_smooth(right, left)
    fd = (right[0] + left[0]) / 2
    assert smooth.sum() >= 4, (name, right, left)
    assert np.all(np.isfinite(g[True][name]))
    want, got = fd[smooth].mean(), g[True][name][smooth].mean()
    assert abs(want) > {"arbiter.alpha_min": 1e-2}.get(name, 1e-6), (name, want)  # not a vacuous check
    np.testing.assert_allclose(got, want, rtol=0.05, err_msg=f"{name}: grad {g[True][name]}, fd {fd}, smooth {smooth}")
    # the soft completion time is in (0, horizon]
    assert np.all((0 < c) & (c <= horizon + 1e-9))


@pytest.mark.parametrize("name", NAMES)
def test_default_gradient_is_a_biased_descent_direction(derivatives, name):
    """belief_gradient=False (the tuning default) stop_gradient()s the belief's dependence on the path,
    so on trials where that path matters jax.grad is not the derivative of the soft cost (e.g. the
    alpha_min slope of a trial: -0.21 against -0.76 by finite differences). Over the smooth trials it
    still points the way of the finite differences (cosine > 0.8), and the exact gradient is the
    closer of the two."""
    g, sides, _, _ = derivatives
    right, left = sides[name]
    smooth = locally_smooth(right, left)
    fd = ((right[0] + left[0]) / 2)[smooth]
    biased, exact = g[False][name][smooth], g[True][name][smooth]
    assert np.all(np.isfinite(g[False][name]))
    assert biased @ fd / (np.linalg.norm(biased) * np.linalg.norm(fd)) > 0.8, (name, biased, fd)
    assert np.abs(exact - fd).sum() <= np.abs(biased - fd).sum(), (name, exact, biased, fd)


def test_a_python_false_belief_gradient_is_the_traced_switch(setup, derivatives):
    """A Python False (the tuning default: the code path of a tune's compiled step, its soft settings
    from the config) cuts the belief's path gradient as the fixture's traced switch does: the mean
    over the trials of the cost's gradient at x0 equals the traced False one to the float32 model's
    rounding across batch widths (12 evaluations here, 156 there, on an AMD EPYC 0.1-3 %; test_sweep's
    ACROSS_BATCH_RTOL), and not the exact one (there 7.6 against -0.06 for alpha_min)."""
    cfg, pipe, soft = setup
    g = derivatives[0]
    keys = PL.trial_keys(cfg, 0, N_TRIALS)
    x0 = {n: jnp.asarray(float(pipe.base[n])) for n in NAMES}
    s = soft._replace(belief_gradient=False)
    got = jax.jit(jax.grad(lambda v, k: PL.cost(pipe, {**IDEAL, **v}, k, s)))(x0, keys)
    for n in NAMES:
        np.testing.assert_allclose(float(got[n]), g[False][n].mean(), rtol=0.1, err_msg=n)
        assert abs(float(got[n]) - g[False][n].mean()) < 0.1 * abs(g[True][n].mean() - g[False][n].mean()), n


# ----------------------------------------------------------------------------- tuning


@pytest.mark.parametrize(
    "params, key, msg",
    [
        ({}, "[tune] params", "at least one"),
        ({"arbiter.bogus": {"low": 0.0, "high": 1.0}}, "arbiter.bogus", "unknown"),
        ({"arbiter.method": {"low": 0.0, "high": 1.0}}, "arbiter.method", "non-continuous"),
        ({"arbiter.alpha_min": {"low": 0.0}}, "arbiter.alpha_min", "{low, high}"),
        ({"arbiter.alpha_min": {"low": 0.0, "high": 1.0, "n": 3}}, "arbiter.alpha_min", "{low, high}"),
        ({"arbiter.alpha_min": [0.0, 1.0]}, "arbiter.alpha_min", "{low, high}"),
        ({"arbiter.alpha_min": {"low": 0.5, "high": 0.5}}, "arbiter.alpha_min", "low < high"),
        ({"arbiter.alpha_min": {"low": 0.0, "high": math.nan}}, "arbiter.alpha_min", "finite"),
        ({"arbiter.alpha_min": {"low": True, "high": 1.0}}, "arbiter.alpha_min", "finite"),
    ],
)
def test_space_validation_names_the_key(params, key, msg):
    cfg = _multiprocess_sweep.tiny_cfg().replace(**{"tune.params": params})
    with pytest.raises(ValueError, match=re.escape(key) + ".*" + re.escape(msg)):
        tune.space(cfg)
    with pytest.raises(ValueError, match=re.escape(key)):
        tune.run(cfg)


def test_bad_steps_raise():
    with pytest.raises(ValueError, match="steps"):
        tune.run(_multiprocess_sweep.tiny_cfg(), steps=0)


@pytest.fixture(scope="module")
def runs(setup, tmp_path_factory):
    cfg = setup[0]
    a, b = tmp_path_factory.mktemp("killed"), tmp_path_factory.mktemp("straight")
    killed = tune.run(cfg, out=a, stop_after=3)  # checkpoint at step 2; step 3 is lost
    compiled = [(tune.compiled_steps(), trial.compiled_loops())]
    resumed = tune.run(cfg, out=a, keep_state=True)
    compiled.append((tune.compiled_steps(), trial.compiled_loops()))
    straight = tune.run(cfg, out=b, keep_state=True)
    compiled.append((tune.compiled_steps(), trial.compiled_loops()))
    return {
        "cfg": cfg,
        "a": a,
        "b": b,
        "killed": killed,
        "resumed": resumed,
        "straight": straight,
        "compiled": compiled,
    }


def test_resumed_run_equals_uninterrupted(runs):
    killed, resumed, straight = runs["killed"], runs["resumed"], runs["straight"]
    assert killed["stopped"] and killed["steps_done"] == 3 and "metrics" not in killed
    assert killed["history"]["step"] == [0, 1, 2]
    assert resumed["resumed_from"] == 2 and resumed["steps_done"] == 4 and straight["resumed_from"] == 0
    assert resumed["history"] == straight["history"] and resumed["history"]["step"] == [0, 1, 2, 3]
    assert killed["history"]["loss"] == straight["history"]["loss"][:3]
    assert resumed["tuned"] == straight["tuned"] and resumed["initial"] == straight["initial"]
    for g in ("initial", "tuned"):
        assert resumed["metrics"][g] == straight["metrics"][g]
    # (tuning steps, trial loops) compiled after each run: the resumed run compiles no step (a resume
    # from orbax's committed arrays would be another jit entry), the second run nothing at all
    after_killed, after_resumed, after_straight = runs["compiled"]
    assert after_resumed[0] == after_killed[0] and after_straight == after_resumed, runs["compiled"]


def test_results_and_output_folder(runs):
    res = runs["straight"]
    assert res["initial"] == {"arbiter.alpha_min": 0.6} and res["steps"] == 4
    assert res["train_evaluations"] == 16 and res["test_evaluations"] == 16
    for g in ("initial", "tuned"):
        for k in ("cost", "success", "completion_time", "path_length"):
            assert res["metrics"][g][k]["n"] == 8
        assert res["metrics"][g]["success"]["kind"] == "proportion"
    assert {t["metric"] for t in res["tests"]} == {"cost", "completion_time"}
    assert {(t["a"], t["b"]) for t in res["tests"]} == {("initial", "tuned")}
    assert res["verdict"] == tune.verdict(res["tests"][0]) and res["verdict"]["message"] in res["table"]
    folder = runs["b"] / "tiny-tune"
    assert res["out"] == str(folder)
    doc = json.loads((folder / "results.json").read_text())
    assert doc["kind"] == "tune" and doc["tuned"] == res["tuned"] and doc["history"] == res["history"]
    assert len((folder / "trials.csv").read_text().splitlines()) == 1 + 2 * 8
    assert (folder / "tune_history.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| initial |" in res["table"] and "| tuned |" in res["table"]
    assert sorted(p.name for p in (runs["b"] / "tiny-tune-checkpoints").iterdir() if p.is_dir()) == ["2", "4"]


def test_adam_steps_against_the_gradient(runs):
    """Adam's first update is -lr sign(g) (m / sqrt(v) = g / |g|): in units of the range
    [0, 0.9], x1 = x0 - 0.1 * 0.9 * sign(g0); later steps stay in bounds."""
    h = runs["straight"]["history"]
    x, g = h["x.arbiter.alpha_min"], h["grad.arbiter.alpha_min"]
    assert x[0] == 0.6 and len(x) == 4
    assert all(np.isfinite(h["loss"])) and all(np.isfinite(g))  # the noisy depth-camera device
    assert abs(g[0]) > 1e-6
    np.testing.assert_allclose(x[1] - x[0], -0.1 * 0.9 * np.sign(g[0]), rtol=1e-6)
    assert all(0.0 <= v <= 0.9 for v in x) and 0.0 <= runs["straight"]["tuned"]["arbiter.alpha_min"] <= 0.9


@pytest.mark.parametrize("change", ["learning_rate", "params", "temperature"])
def test_checkpoints_of_another_setup_are_refused(runs, change):
    cfg = _multiprocess_sweep.tiny_cfg()
    if change == "learning_rate":
        cfg = cfg.replace(**{"tune.learning_rate": 0.2})
    elif change == "params":
        cfg = cfg.replace(**{"tune.params": {"arbiter.alpha_min": {"low": 0.0, "high": 0.8}}})
    else:
        cfg = cfg.replace(**{"tune.temperature": 0.02})
    with pytest.raises(ValueError, match="out: .*different"):
        tune.run(cfg, out=runs["a"])


def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_one(runs, tmp_path):
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(runs["b"], d)
    ck = d / "tiny-tune-checkpoints"
    steps = sorted(int(p.name) for p in ck.iterdir() if p.name.isdigit())
    assert len(steps) == 2
    shutil.rmtree(ck / str(steps[-1]) / "state")  # the newest lacks its state
    lines = []
    res = tune.run(runs["cfg"], out=d, stop_after=0, print_fn=lines.append)
    assert res["resumed_from"] == steps[0] and res["history"]["step"] == list(range(steps[0]))
    assert any("damaged" in line and str(steps[-1]) in line for line in lines)


def _copy_of(runs, tmp_path):
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(runs["b"], d)
    ck = d / "tiny-tune-checkpoints"
    return d, ck, sorted(int(p.name) for p in ck.iterdir() if p.name.isdigit())


def test_an_edited_history_is_refused_and_the_previous_checkpoint_used(runs, tmp_path):
    """The newest checkpoint's loss history edited (its state untouched): the whole-checkpoint
    checksum does not match, so the run resumes from the previous checkpoint, says why, and the
    edited numbers appear nowhere."""
    d, ck, steps = _copy_of(runs, tmp_path)
    edited = 0
    for f in (ck / str(steps[-1]) / "history").rglob("*"):
        try:
            doc = json.loads(f.read_text())
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(doc, dict) and "loss" in doc:
            doc["loss"][0] += 1.0
            f.write_text(json.dumps(doc))
            edited += 1
    assert edited == 1
    lines = []
    res = tune.run(runs["cfg"], out=d, stop_after=0, print_fn=lines.append)
    assert res["resumed_from"] == steps[0]
    assert res["history"]["loss"] == runs["straight"]["history"]["loss"][: steps[0]]
    assert any("damaged" in line and "checksum" in line and str(steps[-1]) in line for line in lines)


def test_fewer_steps_than_the_folder_holds_are_refused(runs, tmp_path):
    d, _, steps = _copy_of(runs, tmp_path)
    with pytest.raises(ValueError, match=f"steps: .*already holds {steps[-1]} steps.*--steps {steps[-1]} or more"):
        tune.run(runs["cfg"], out=d, steps=steps[-1] - 1)


def test_bounds_outside_a_parameters_range_are_refused():
    cfg = _multiprocess_sweep.tiny_cfg().replace(**{"tune.params": {"arbiter.alpha_min": {"low": 0.0, "high": 1.5}}})
    with pytest.raises(ValueError, match=r"\[tune.params\].*arbiter.alpha_min"):
        tune.run(cfg)
