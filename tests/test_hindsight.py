"""Hindsight optimisation (jaxtele.methods.hindsight): the cost-to-go and its damped gradient against
closed forms and finite differences, the MaxEnt belief update against a float64 NumPy reference
(with the reference code's probability clip), the hindsight action against a brute-force
minimisation of the expected cost-to-go over a fine grid of actions on a 2-goal point mass, the
reduction to one goal's action under a concentrated belief, and the arbiter's jit / vmap / grad."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.methods import hindsight

P = hindsight.HindsightParams()
TAU = 0.02
GOALS = np.array([[0.30, 0.10], [0.25, -0.12]])  # a point mass in the plane, two goals


def np_value(d, p=P):
    m, delta, c0 = p.linear_multiplier, p.delta, p.constant_add
    return np.where(d <= delta, 0.5 * m / delta * d**2 + c0 * d, (m + c0) * d - 0.5 * m * delta)


def np_cost_rate(d, p=P):
    return np.where(
        d <= p.delta, p.linear_multiplier / p.delta * d + p.constant_add, p.linear_multiplier + p.constant_add
    )


def np_damped_value(d, p=P, n=4001):
    """The integral of V'(s) min(s / damping, 1) from 0 to d by the trapezoid rule (independent of
    the closed form)."""
    s = np.linspace(0.0, d, n)
    f = np_cost_rate(s, p) * np.minimum(s / p.damping_distance, 1.0)
    return np.trapezoid(f, s)


def np_belief_update(log_b, x, u, goals, p=P, tau=TAU):
    d_now = np.linalg.norm(x[None] - goals, axis=1)
    d_next = np.linalg.norm(x[None] + tau * u[None] - goals, axis=1)
    lb = log_b - (tau * np_cost_rate(d_now, p) + np_value(d_next, p) - np_value(d_now, p))
    probs = np.exp(lb - np.logaddexp.reduce(lb))
    top = np.argmax(probs)
    if probs[top] > p.max_prob:
        excess = probs[top] - p.max_prob
        probs = probs + excess / (len(probs) - 1)
        probs[top] -= excess + excess / (len(probs) - 1)
    return np.log(probs)


@pytest.mark.parametrize("d", [0.0, 0.005, 0.02, 0.05, 0.07, 0.2])
def test_the_cost_to_go_is_the_integral_of_the_cost_rate_and_the_damped_one_of_its_damped_slope(d):
    s = np.linspace(0.0, d, 20001)
    np.testing.assert_allclose(
        float(hindsight.value(jnp.asarray(d), P)), np.trapezoid(np_cost_rate(s), s), rtol=1e-6, atol=1e-10
    )
    np.testing.assert_allclose(
        float(hindsight.damped_value(jnp.asarray(d), P)), np_damped_value(d), rtol=1e-5, atol=1e-10
    )


def test_the_damped_gradient_is_the_gradient_of_the_damped_cost_to_go():
    rng = np.random.default_rng(0)
    goal = jnp.asarray([0.1, -0.2, 0.3])
    for r in (0.003, 0.015, 0.04, 0.3):
        x = goal + r * rng.normal(size=3) / np.sqrt(3)
        g = jax.grad(lambda y: hindsight.damped_value(jnp.linalg.norm(y - goal), P))(jnp.asarray(x))
        np.testing.assert_allclose(hindsight.damped_gradient(jnp.asarray(x), goal, P), g, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("u", [np.array([0.3, 0.1]), np.array([-0.2, 0.4]), np.zeros(2), np.array([5.0, 1.0])])
def test_the_belief_update_equals_a_numpy_reference(u):
    x = np.array([0.02, 0.01])
    lb = np.log(np.array([0.6, 0.4]))
    for _ in range(30):  # the strong last case drives the clip
        ref = np_belief_update(lb, x, u, GOALS)
        got = hindsight.belief_update(jnp.asarray(lb), jnp.asarray(x), jnp.asarray(u), jnp.asarray(GOALS), P, TAU)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
        lb = ref
    assert np.exp(lb).max() <= P.max_prob + 1e-12
    np.testing.assert_allclose(np.exp(lb).sum(), 1.0, rtol=1e-12)


def _np_objective(a, probs, y, goals, p=P, tau=TAU):
    """sum_g b(g) Vd_g(y + tau a) + tau k |a|^2 / 2 on a grid of actions a (..., 2)."""
    total = 0.5 * tau * p.robot_cost * np.sum(a * a, axis=-1)
    for b, g in zip(probs, goals):
        d = np.linalg.norm(y + tau * a - g, axis=-1)
        total = total + b * np.interp(d, DGRID, VD)
    return total


DGRID = np.linspace(0.0, 0.6, 6001)
VD = np.concatenate(
    [
        [0.0],
        np.cumsum(
            np.diff(DGRID)
            * 0.5
            * (
                (np_cost_rate(DGRID) * np.minimum(DGRID / P.damping_distance, 1.0))[1:]
                + (np_cost_rate(DGRID) * np.minimum(DGRID / P.damping_distance, 1.0))[:-1]
            )
        ),
    ]
)


@pytest.mark.parametrize(
    "probs, y", [([0.7, 0.3], [0.05, 0.0]), ([0.5, 0.5], [0.2, -0.01]), ([0.1, 0.9], [0.26, -0.118])]
)
def test_the_hindsight_action_is_the_brute_force_minimiser_of_the_expected_cost_to_go(probs, y):
    probs, y = np.array(probs), np.array(y)
    a = np.asarray(hindsight.hindsight_action(jnp.asarray(probs), jnp.asarray(y), jnp.asarray(GOALS), P, TAU))
    axis = np.linspace(-0.08, 0.08, 641)  # 0.25 mm/s apart
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1)
    f = _np_objective(grid, probs, y, GOALS)
    i = np.unravel_index(np.argmin(f), f.shape)
    np.testing.assert_allclose(a, grid[i], atol=2.5e-4 * 1.5)
    assert _np_objective(a, probs, y, GOALS) <= f[i] + 1e-9
    # the first-order action (one step) is the reference code's: -(1/k) sum_g b(g) grad Vd_g(y)
    first = hindsight.hindsight_action(jnp.asarray(probs), jnp.asarray(y), jnp.asarray(GOALS), P, TAU, iterations=1)
    grads = np.stack([np.asarray(hindsight.damped_gradient(jnp.asarray(y), jnp.asarray(g), P)) for g in GOALS])
    np.testing.assert_allclose(first, -(probs @ grads) / P.robot_cost, rtol=1e-12)


def test_a_belief_concentrated_on_one_goal_gives_that_goals_action():
    y = jnp.asarray([0.05, 0.02])
    both = hindsight.hindsight_action(jnp.asarray([1.0, 0.0]), y, jnp.asarray(GOALS), P, TAU)
    alone = hindsight.hindsight_action(jnp.asarray([1.0]), y, jnp.asarray(GOALS[:1]), P, TAU)
    np.testing.assert_allclose(both, alone, rtol=1e-14)
    direction = (GOALS[0] - np.asarray(y)) / np.linalg.norm(GOALS[0] - np.asarray(y))
    np.testing.assert_allclose(np.asarray(both) / np.linalg.norm(both), direction, rtol=1e-3)


def _episode(arb, goals, velocity, n=40):
    def step(carry, _):
        st, cmd, ee = carry
        cmd = cmd + TAU * velocity
        st, command, alpha = arb.update(st, None, cmd, goals, ee)
        return (st, cmd, command), (command, alpha)

    st0 = arb.init(jnp.zeros(2, goals.dtype))
    (st, _, _), (commands, alphas) = jax.lax.scan(
        step, (st0, jnp.zeros(2, goals.dtype), jnp.zeros(2, goals.dtype)), None, length=n
    )
    return st, commands, alphas


class TestArbiter(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_the_belief_follows_the_operator_and_the_assistance_pulls_toward_the_likely_goal(self):
        goals = jnp.asarray(GOALS)
        st, commands, alphas = self.variant(lambda v: _episode(hindsight.hindsight(TAU, 2), goals, v))(
            jnp.asarray([0.3, 0.1])
        )
        chex.assert_shape(commands, (40, 2))
        probs = np.asarray(hindsight.belief(st).probs)
        assert probs[0] > 0.6 > probs[1]  # from a uniform 0.5 in 0.8 s of motion toward goal 0
        operator_end = 40 * TAU * np.array([0.3, 0.1])  # short of goal 0
        pull = np.asarray(commands[-1]) - operator_end
        assert pull @ (GOALS[0] - operator_end) > 0 and np.all((np.asarray(alphas) >= 0) & (np.asarray(alphas) <= 1))

    def test_vmap_and_grad(self):
        goals = jnp.asarray(GOALS)
        vs = jnp.asarray([[0.3, 0.1], [0.2, -0.15]])
        batched = jax.vmap(lambda v: _episode(hindsight.hindsight(TAU, 2), goals, v)[1])(vs)
        for i in range(2):
            np.testing.assert_allclose(batched[i], _episode(hindsight.hindsight(TAU, 2), goals, vs[i])[1], rtol=1e-12)

        def end(k):
            return _episode(hindsight.hindsight(TAU, 2, P._replace(robot_cost=k)), goals, vs[0])[1][-1, 0]

        g = jax.grad(end)(40.0)
        fd = (end(40.0 + 1e-4) - end(40.0 - 1e-4)) / 2e-4
        assert np.isfinite(g) and g < 0  # a dearer robot action assists less
        np.testing.assert_allclose(g, fd, rtol=1e-4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_goals=0), "n_goals"),
        (dict(params=P._replace(damping_distance=0.1)), "damping_distance: expected at most delta"),
        (dict(params=P._replace(max_prob=0.0)), "max_prob"),
        (dict(params=P._replace(robot_cost=-1.0)), "robot_cost"),
        (dict(tau=0.0), "tau"),
    ],
)
def test_bad_parameters_are_refused_naming_them(kwargs, match):
    args = {"tau": TAU, "n_goals": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        hindsight.hindsight(args.pop("tau"), args.pop("n_goals"), **args)


def test_a_goal_count_that_is_not_the_arbiters_is_refused():
    arb = hindsight.hindsight(TAU, 3)
    with pytest.raises(ValueError, match="assist_cmds: expected 3 goals"):
        arb.update(arb.init(jnp.zeros(2)), None, jnp.zeros(2), jnp.asarray(GOALS), jnp.zeros(2))


# ----------------------------------------------------------------------------- one arbiter of several


def _drive(arb, cmds, goals, positions, probs=None):
    """(commands (T, C), alphas (T,), states) of arb driven by cmds (T, C) at positions (T, C)."""
    from jaxtele.methods.predictors import Belief

    G = goals.shape[0]
    b = Belief(jnp.full((G,), 1.0 / G) if probs is None else jnp.asarray(probs), jnp.asarray(0.7))
    state = arb.init(cmds[0])
    out, alphas, states = [], [], []
    for c, x in zip(cmds, positions):
        state, cmd, alpha = arb.update(state, b, c, goals, position=x)
        out.append(cmd)
        alphas.append(alpha)
        states.append(state)
    return np.asarray(out), np.asarray(alphas), states


def test_choose_gives_the_chosen_arbiters_command_and_alpha_jitted_or_not():
    from jaxtele.methods import arbitration

    rng = np.random.default_rng(0)
    cmds = jnp.asarray(np.cumsum(rng.normal(0.0, 0.01, (12, 2)), axis=0))
    pos = jnp.concatenate([cmds[:1], cmds[:-1]])
    goals = jnp.asarray(GOALS)
    parts = (arbitration.fixed(0.4), hindsight.hindsight(TAU, 2))
    for i, arb in enumerate(parts):
        want_cmd, want_alpha, _ = _drive(arb, cmds, goals, pos)
        got_cmd, got_alpha, states = _drive(arbitration.choose(i, parts), cmds, goals, pos)
        np.testing.assert_allclose(got_cmd, want_cmd, rtol=0, atol=1e-7)
        np.testing.assert_allclose(got_alpha, want_alpha, rtol=0, atol=1e-7)
        # the other arbiter's state runs along: its own state, not the chosen one's
        assert isinstance(states[-1][1], hindsight.HindsightState)

        def traced(m):
            arb_m = arbitration.choose(m, parts)
            return _drive_scan(arb_m, cmds, goals, pos)

        np.testing.assert_allclose(jax.jit(traced)(jnp.asarray(float(i))), want_cmd, rtol=0, atol=1e-6)
    # the two differ, so the selection is not vacuous
    assert np.abs(_drive(parts[0], cmds, goals, pos)[0] - _drive(parts[1], cmds, goals, pos)[0]).max() > 1e-4


def _drive_scan(arb, cmds, goals, pos):
    from jaxtele.methods.predictors import Belief

    b = Belief(jnp.full((goals.shape[0],), 0.5), jnp.asarray(0.7))

    def step(state, cx):
        state, cmd, _ = arb.update(state, b, cx[0], goals, position=cx[1])
        return state, cmd

    return jax.lax.scan(step, arb.init(cmds[0]), (cmds, pos))[1]


def test_choose_refuses_a_bad_method_or_no_arbiters():
    from jaxtele.methods import arbitration

    parts = (arbitration.fixed(0.4), hindsight.hindsight(TAU, 2))
    with pytest.raises(ValueError, match="method"):
        arbitration.choose(2, parts)
    with pytest.raises(ValueError, match="arbiters"):
        arbitration.choose(0, ())


# ----------------------------------------------------------------------------- the belief as a predictor


def _path(seed=1, T=15):
    rng = np.random.default_rng(seed)
    return np.cumsum(np.concatenate([[[0.0, 0.0]], rng.normal([0.012, 0.004], 0.004, (T - 1, 2))]), axis=0)


def test_the_predictor_is_the_arbiters_belief_and_a_numpy_reference():
    """The predictor on positions p_k: the arbiter's belief driven by the commands p_k with the robot
    at p_{k-1} (x_0 = p_0), and the float64 NumPy update with u = (p_k - p_{k-1}) / tau."""
    from jaxtele.methods.predictors import run_predictor

    path = _path()
    goals = jnp.asarray(GOALS)
    probs = np.asarray(run_predictor(hindsight.predictor(goals, TAU), jnp.asarray(path)).probs)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=0, atol=1e-6)
    pos = np.concatenate([path[:1], path[:-1]])
    _, _, states = _drive(hindsight.hindsight(TAU, 2), jnp.asarray(path), goals, jnp.asarray(pos))
    arb = np.stack([np.asarray(hindsight.belief(s).probs) for s in states])
    np.testing.assert_allclose(probs, arb, rtol=0, atol=1e-6)
    lb = np.log(np.full(2, 0.5))
    for k in range(len(path)):
        lb = np_belief_update(lb, pos[k], (path[k] - pos[k]) / TAU, GOALS)
        np.testing.assert_allclose(probs[k], np.exp(lb), rtol=0, atol=2e-6)
    # the motion heads for goal 0 (x up, y slightly up): the evidence is not vacuous
    assert probs[-1, 0] > probs[0, 0] + 0.03


def test_the_predictor_benchmarks_row_is_hindsights_belief():
    """The benchmark's "hindsight" row (cost in units of the reach length L, theta["cost"]) on a
    tiny data set, built as the benchmark builds it (its grid point, theta["scale"] = L): sums to one,
    equals hindsight.belief of the arbiter with those parameters, and its grid changes the belief."""
    from jaxtele.core.tphsmm import Frames
    from jaxtele.methods.predictors import run_predictor
    from jaxtele.studies import predictor_bench

    path = _path(2, 12)
    L = 0.3
    demos = predictor_bench.Demos(
        positions=np.stack([np.linspace([0.0, 0.0], [L, 0.0], 12)]),
        lengths=np.array([12]),
        goals=np.array([[L, 0.0]]),
        frames=Frames(np.eye(2)[None, None], np.zeros((1, 1, 2))),
    )
    ds = predictor_bench.Dataset(name="tiny", dt=TAU, fit=demos, tune=None, test=None, split="")
    spec = next(s for s in predictor_bench.make_specs(ds) if s.name == "hindsight")
    art = spec.fit(ds, jax.random.PRNGKey(0), None)
    goals = jnp.asarray(GOALS, jnp.float32)
    frames = Frames(jnp.zeros((2, 1, 2, 2)), jnp.zeros((2, 1, 2)))

    def probs_at(theta):
        pred = spec.build(art, dict(theta, scale=predictor_bench.reach_scale(demos)), goals, frames, jnp.zeros(2))
        return np.asarray(run_predictor(pred, jnp.asarray(path, jnp.float32)).probs)

    assert {"cost": 0.3} in spec.grid
    probs = probs_at({"cost": 0.3})
    assert np.abs(probs_at({"cost": 3.0}) - probs).max() > 1e-3
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=0, atol=1e-5)
    delta = predictor_bench.HINDSIGHT_DELTA * L
    p = P._replace(
        linear_multiplier=P.linear_multiplier * 0.3 / L,
        constant_add=P.constant_add * 0.3 / L,
        delta=delta,
        damping_distance=delta * P.damping_distance / P.delta,
    )
    pos = np.concatenate([path[:1], path[:-1]])
    _, _, states = _drive(
        hindsight.hindsight(TAU, 2, p), jnp.asarray(path, jnp.float32), goals, jnp.asarray(pos, jnp.float32)
    )
    arb = np.stack([np.asarray(hindsight.belief(s).probs) for s in states])
    np.testing.assert_allclose(probs, arb, rtol=0, atol=1e-5)
    assert np.abs(probs[-1] - 0.5).max() > 0.02


def test_the_predictor_refuses_bad_goals():
    with pytest.raises(ValueError, match="goals"):
        hindsight.predictor(jnp.zeros((0, 2)), TAU)
    with pytest.raises(ValueError, match="goals"):
        hindsight.predictor(jnp.zeros(3), TAU)


# ----------------------------------------------------------------------------- the recipes' group

TINY_REACH = """
experiment = "reach"
seed = 3
physics = "kinematic"
n_steps = 120
batch_size = 4

"""

TINY_HINDSIGHT_TUNE = """
[demos]
n_demos = 3

[model]
n_iter = 3

[arbiter]
method = "hindsight"

[tune]
steps = 2
batch = 2
n_test = 2
checkpoint_every = 1
learning_rate = 0.1
temperature = {temperature}

[tune.params]
"arbiter.hindsight_robot_cost" = {{low = 10.0, high = 80.0}}
"""
"""The tiny configs' tail: two Adam steps on hindsight's robot cost; temperature [m] the soft
success margin."""


def _tiny(name):
    from jaxtele.engine import config

    if name == "reach":
        return config.loads(TINY_REACH + TINY_HINDSIGHT_TUNE.format(temperature=0.005), "tiny_reach.toml")
    return config.load(name).replace(
        physics="kinematic", batch_size=4, n_steps=120, **{"demos.n_demos": 3, "model.n_iter": 3}
    )


@pytest.fixture(scope="module", params=["reach", "peg_in_hole"])
def group_records(request):
    from jaxtele import recipes
    from jaxtele.engine import pipeline
    from jaxtele.recipes import peg_in_hole, reach
    from jaxtele.sim import trial

    name = request.param
    cfg = _tiny(name)
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, 3)
    groups = reach.GROUPS if name == "reach" else peg_in_hole.groups(cfg.replace(**{"arbiter.alphas": [0.0, 0.5]}))
    cats = recipes.get(name).categorical
    return (
        name,
        loop,
        {
            g: trial.run(loop, pipeline.encode(cats, v), keys, batch_size=4, with_records=True)
            for g, v in groups.items()
        },
    )


def test_the_hindsight_group_runs_on_the_other_groups_trials(group_records):
    name, _, out = group_records
    assert "hindsight" in out and len(out) >= 3
    (_, r0, s0) = out["hindsight"]
    for _, r, s in out.values():
        for a, b in zip(jax.tree_util.tree_leaves(s0), jax.tree_util.tree_leaves(s)):  # the same scenes
            np.testing.assert_array_equal(a, b)
        # the operator's draws: the first command (before any assistance acts) and the intended goal
        np.testing.assert_array_equal(r0.operator_cmd[:, 0], r.operator_cmd[:, 0])
        np.testing.assert_array_equal(r0.true_goal, r.true_goal)
    # hindsight assists (its commands leave the operator's), unlike the unassisted group
    assert np.abs(np.asarray(r0.command) - np.asarray(r0.operator_cmd)).max() > 1e-3
    assert np.asarray(r0.alpha).max() > 0.0


def test_the_hindsight_groups_commands_are_the_arbiters_on_the_recorded_inputs(group_records):
    """The loop's commands in the hindsight group equal jaxtele.methods.hindsight's arbiter driven offline by
    the recorded operator commands and end-effector positions, with the scene's goal positions as
    its goals (not the TP-HSMM's targets) and the reference code's parameters."""
    from jaxtele.methods.predictors import Belief

    name, loop, out = group_records
    _, rec, samples = out["hindsight"]
    assert "goal_offset" not in samples.extras  # a slot that stays put: fixed goals
    arb = hindsight.hindsight(loop.control.dt, loop.task.n_goals)
    b = Belief(jnp.full((loop.task.n_goals,), 1.0 / loop.task.n_goals), jnp.asarray(0.0))

    # one compiled program for every trial (a scan per trial would compile once per trial)
    @jax.jit
    @jax.vmap
    def offline(op, ee, goals):
        def step(state, x):
            state, cmd, _ = arb.update(state, b, x[0], goals, position=x[1])
            return state, cmd

        return jax.lax.scan(step, arb.init(ee[0]), (op, ee))[1]

    want = offline(jnp.asarray(rec.operator_cmd), jnp.asarray(rec.ee), jnp.asarray(samples.goals))
    assert want.shape == rec.command.shape
    np.testing.assert_allclose(np.asarray(rec.command), np.asarray(want), rtol=0, atol=2e-5)


def test_tune_reaches_hindsights_parameters_through_the_recipe(tmp_path):
    """`jaxtele tune` on reach's hindsight group: Adam on arbiter.hindsight_robot_cost through the
    soft trials, a finite non-zero gradient that moves the parameter."""
    from jaxtele.studies import tune

    res = tune.run(_tiny("reach"), out=tmp_path)
    h = res["history"]
    g = np.asarray(h["grad.arbiter.hindsight_robot_cost"])
    x = np.asarray(h["x.arbiter.hindsight_robot_cost"])
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    assert x[-1] != x[0]


# ----------------------------------------------------------------------------- pointing: Cartesian hindsight in the joint blend


def _pointing_cfg(**over):
    """Paper 001's pointing set-up (goal layout, joint blend, the skeleton's joint error as per-trial
    bias), tiny: kinematic physics, 3 demonstrations, 3 Adam steps."""
    from jaxtele.engine import config

    return config.load("pointing").replace(
        physics="kinematic",
        batch_size=4,
        n_steps=150,
        **{
            "demos.n_demos": 3,
            "model.n_iter": 3,
            "operator.device": "ideal",
            "task.layout": "paper001",
            "task.blend": "joint",
            "task.skeleton": True,
            "task.skeleton_bias_var": 0.04,
            "task.skeleton_noise_var": 0.0,
        },
        **over,
    )


def _kinematics(task, sample, control, dtype=jnp.float32):
    """The joint blend's kinematics of one sample (the loop's: its plant's fk / ik), positions in
    dtype (the loop's)."""
    from jaxtele.methods import arbitration
    from jaxtele.sim import plants

    plant = plants.PLANTS["kinematic"](task, sample, control, dtype)
    arm = sample.arm

    def ik(seed, x):
        return plant.ik(seed, plant.fk(seed).at[arm].set(x))

    return plant, arbitration.JointKinematics(
        lambda q: plant.fk(q)[arm].astype(dtype), ik, jnp.asarray(sample.goals, dtype)
    )


@pytest.fixture(scope="module")
def pointing_records():
    from jaxtele import recipes
    from jaxtele.engine import pipeline
    from jaxtele.recipes import pointing
    from jaxtele.sim import trial

    cfg = _pointing_cfg()
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, 3)
    cats = recipes.get("pointing").categorical
    return loop, {
        g: trial.run(loop, pipeline.encode(cats, v), keys, batch_size=4, with_records=True)
        for g, v in pointing.GROUPS.items()
    }


def test_the_pointing_hindsight_group_runs_on_the_other_groups_trials(pointing_records):
    _, out = pointing_records
    assert set(out) == {"no_assist", "sigmoid", "step", "hindsight"}
    (_, r0, s0) = out["hindsight"]
    for _, r, s in out.values():
        for a, b in zip(jax.tree_util.tree_leaves(s0), jax.tree_util.tree_leaves(s)):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(r0.operator_cmd[:, 0], r.operator_cmd[:, 0])
        np.testing.assert_array_equal(r0.joint_operator[:, 0], r.joint_operator[:, 0])  # the same skeleton bias
        np.testing.assert_array_equal(r0.true_goal, r.true_goal)
    # hindsight's joint command leaves A_tel from the first step (no travel gate), no_assist's never
    assert np.abs(np.asarray(r0.joint_command[:, :5]) - np.asarray(r0.joint_operator[:, :5])).max() > 1e-4
    assert np.asarray(r0.alpha[:, 0]).min() > 0.0
    _, rn, _ = out["no_assist"]
    np.testing.assert_allclose(rn.joint_command, rn.joint_operator, atol=1e-6)


def test_the_pointing_hindsight_joint_commands_are_the_arbiter_on_the_recorded_inputs(pointing_records):
    """The loop's joint commands in pointing's hindsight group equal jaxtele.methods.hindsight's
    arbiter in the joint blend (``cartesian_in_joints``) driven offline by the recorded A_tel and
    end-effector positions, with the sample's goal positions as its goals."""
    from jaxtele.methods import arbitration
    from jaxtele.methods.predictors import Belief

    loop, out = pointing_records
    _, rec, samples = out["hindsight"]
    G = loop.task.n_goals
    arb = hindsight.hindsight(loop.control.dt, G)
    b = Belief(jnp.full((G,), 1.0 / G), jnp.asarray(0.0))

    # one compiled program for every trial (a scan per trial would compile once per trial)
    @jax.jit
    @jax.vmap
    def offline(sample, q_tel, ee, q_cmd):
        """(the arbiter's joint commands (T, nq), FK of the recorded joint commands (T, 3)) of one trial."""
        _, kin = _kinematics(loop.task, sample, loop.control, rec.ee.dtype)
        joint = arbitration.cartesian_in_joints(arb, kin)

        def step(state, x):
            state, q, _ = joint.update(state, b, x[0], None, position=x[1])
            return state, q

        return jax.lax.scan(step, arb.init(ee[0]), (q_tel, ee))[1], jax.vmap(kin.fk)(q_cmd)

    want, fk = offline(samples, jnp.asarray(rec.joint_operator), jnp.asarray(rec.ee), jnp.asarray(rec.joint_command))
    assert want.shape == rec.joint_command.shape
    np.testing.assert_allclose(np.asarray(rec.joint_command), np.asarray(want), rtol=0, atol=1e-4)
    # the recorded Cartesian command is where the joint command puts the end effector
    np.testing.assert_allclose(np.asarray(rec.command), np.asarray(fk), rtol=0, atol=1e-5)


def _mj_ee(task, arm, q):
    """The active arm's end-effector position at joints q (nq,) by MuJoCo's CPU kinematics, float64
    (independent of the MJX path of the loop)."""
    import mujoco

    from jaxtele.sim import robots

    mj_model, _, robot = robots.load_scene(task.scene)
    d = mujoco.MjData(mj_model)
    d.qpos[:] = np.asarray(q, np.float64)
    mujoco.mj_kinematics(mj_model, d)
    return d.site_xpos[robot.arms[int(arm)].ee_site].copy()


def _np_action(y, goal, p, tau, n=200):
    """The one-goal hindsight action a = -(1 / k) grad Vd(y + tau a), float64 fixed point."""
    a = np.zeros(3)
    for _ in range(n):
        diff = y + tau * a - goal
        d = np.linalg.norm(diff)
        slope = np_cost_rate(d, p) * min(d / p.damping_distance, 1.0)
        a = -slope * diff / max(d, 1e-12) / p.robot_cost
    return a


def test_pointing_hindsight_with_a_concentrated_belief_is_that_goals_assistance_in_joint_space():
    """With the belief on goal g alone, the joint command is IK(FK(A_tel) + the accumulated action
    toward g) seeded at A_tel: MuJoCo's kinematics of the command puts the end effector at the
    operator's end-effector position plus the float64 one-goal displacement, and it equals the
    one-goal arbiter's command; a goal at the operator's end effector gives A_tel itself."""
    from jaxtele.methods import arbitration
    from jaxtele.methods.predictors import Belief
    from jaxtele.sim import plants, robots, tasks

    task = tasks.pointing(layout="paper001", blend="joint")
    sample = task.sample(jax.random.PRNGKey(4))
    plant, kin = _kinematics(task, sample, plants.ControlParams())
    p = hindsight.HindsightParams(max_prob=1.0)
    G, g, K = sample.goals.shape[0], 2, 12
    q_tel = plant.joints(plant.state)  # the operator holds still at the start pose
    x_tel = _mj_ee(task, sample.arm, q_tel)
    b = Belief(jnp.full((G,), 1.0 / G), jnp.asarray(0.0))

    def drive(arb, kin, state):
        joint = arbitration.cartesian_in_joints(arb, kin)
        x = jnp.asarray(x_tel, jnp.float32)

        def step(state, _):
            state, q_cmd, _ = joint.update(state, b, q_tel, None, position=x)
            return state, q_cmd

        return jax.jit(lambda s: jax.lax.scan(step, s, None, length=K)[1][-1])(state)

    arb = hindsight.hindsight(TAU, G, p)
    s0 = arb.init(jnp.asarray(x_tel, jnp.float32))
    concentrated = s0._replace(log_belief=jnp.log(jnp.zeros(G, jnp.float32).at[g].set(1.0)))
    q_cmd = np.asarray(drive(arb, kin, concentrated), np.float64)
    one = hindsight.hindsight(TAU, 1, p)
    kin_one = kin._replace(targets=kin.targets[g : g + 1])
    q_one = np.asarray(drive(one, kin_one, one.init(jnp.asarray(x_tel, jnp.float32))), np.float64)
    np.testing.assert_allclose(q_cmd, q_one, rtol=0, atol=1e-6)
    offset = K * TAU * _np_action(x_tel, np.asarray(sample.goals[g], np.float64), p, TAU)
    assert np.linalg.norm(offset) > 0.01  # a displacement the check can see
    np.testing.assert_allclose(_mj_ee(task, sample.arm, q_cmd), x_tel + offset, rtol=0, atol=5e-4)
    # the other arm stays where A_tel has it
    active = robots.load_scene(task.scene)[2].arms[int(sample.arm)].qpos_idx
    other = np.setdiff1d(np.arange(q_cmd.size), np.asarray(active))
    np.testing.assert_allclose(q_cmd[other], np.asarray(q_tel, np.float64)[other], atol=1e-6)
    # no displacement (the goal at the operator's end effector): the command is A_tel itself
    kin_here = kin._replace(targets=jnp.asarray(x_tel[None], jnp.float32))
    q_here = np.asarray(drive(one, kin_here, one.init(jnp.asarray(x_tel, jnp.float32))), np.float64)
    np.testing.assert_allclose(q_here, np.asarray(q_tel, np.float64), atol=1e-6)


TINY_POINTING = """
experiment = "pointing"
seed = 3
physics = "kinematic"
n_steps = 100
batch_size = 2

[task]
blend = "joint"
hold_time = 0.1          # the scene layout's near goals and a short hold: trials that succeed in 2 s

[operator]
device = "ideal"

"""


def test_tune_reaches_hindsights_parameters_through_the_pointing_joint_blend(tmp_path):
    """`jaxtele tune` on pointing's hindsight group in the joint blend: a finite non-zero gradient
    of arbiter.hindsight_robot_cost through FK / IK that moves the parameter."""
    from jaxtele.engine import config
    from jaxtele.studies import tune

    text = TINY_POINTING + TINY_HINDSIGHT_TUNE.format(temperature=0.05)
    res = tune.run(config.loads(text, "tiny_pointing.toml"), out=tmp_path)
    h = res["history"]
    g = np.asarray(h["grad.arbiter.hindsight_robot_cost"])
    x = np.asarray(h["x.arbiter.hindsight_robot_cost"])
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    assert x[-1] != x[0]


def test_a_cartesian_arbiter_in_a_joint_blend_needs_the_plants_forward_kinematics():
    from jaxtele.methods.predictors import Belief
    from jaxtele.sim import plants, position_loop

    q = jnp.zeros(6)
    plant = plants.Plant(q, None, None, joints=lambda s: s, ik=lambda seed, targets: targets.reshape(-1))
    arb = hindsight.hindsight(TAU, 2)
    belief = Belief(jnp.full((2,), 0.5), jnp.asarray(0.0))
    x = jnp.zeros(3)
    with pytest.raises(ValueError, match="physics: the plant has no forward kinematics"):
        position_loop.joint_blend_step(
            plant, q, jnp.zeros((2, 3)), 0, x, x, q, arb, arb.init(x), belief, x, assist_cmds=jnp.zeros((2, 3))
        )
