"""Paper 004: the expert action recommender (Tables IV, V, VI, Fig. 6 and a closed loop) as a recipe.

``jaxtele run ear`` (configs/ear.toml; keys in ``SCHEMA``):

1. Demonstrations of the scripted expert (``jaxtele.methods.ear_tasks``; ``[task]``: the wrist camera's
   cloud size and the plane slots) for the three tasks with the ``[demos] splits`` (Table III by
   default), generated in ``[demos] workers`` processes, or read from the ``[demos] path`` npz
   cache (written when it does not exist; a cache of other settings is refused).
2. Every cell trains ``[model] n_seeds`` models in one vmapped run (seeds vary the initialisation
   and the batch order; the demonstrations are fixed): SAP (``sap_epochs``, paper 200) and R+NN
   (``rnn_epochs``, paper 500), Adam, ``learning_rate`` (1e-3), ``batch_size`` (10). The run's
   model (``fit``, saved in the run folder's ``model/`` checkpoint like every recipe's) is the
   pair of Known-task recommenders of Table V (``Recommenders``: every seed, stacked); ``[model]
   path`` evaluates saved ones instead of training them (Table V's Known rows and the closed loop).
3. ``[analysis] tables``: "iv" single task (top 1 / 3 / 5), "v" multi-task with the task one-hot
   (Known) or not (Unknown), top 5 by action type, plus the top-5 accuracy on labels that the
   script's nominal modes explain and on the expert's off-script choices (``OFF_SCRIPT``); "vi"
   SAP ablations (Known); "fig6" few shot on the jar task (0..``few_shot`` jar demonstrations
   added to the animal and erase training sets, task unknown); "closed_loop": the operator who
   accepts the top recommendation of SAP / R+NN vs one who picks every action in the menu
   (``jaxtele.sim.ear_arena.episode_loop``, run by the trial driver: ``closed_loop``), ``n_trials``
   trials per group, on the test demonstrations of the ``[closed_loop] tasks``; the tool is a
   kinematic tool pose (physics "kinematic") or an arm in the MJX arena (physics "mjx": ``[arm]``,
   ``jaxtele.sim.ear_mjx``; "auto": MJX on an accelerator). ``jaxtele sweep ear`` / ``jaxtele tune
   ear`` vary its traced parameters (``ear_arena.TRACED``: ``closed_loop.operator``, the
   operator of sweeps and tuning, and the ``[closed_loop]`` times, speeds, tremor and tolerances).

Each cell: the mean over the seeds with its 95 % Student-t interval (``jaxtele.engine.results.mean_ci``).
results.json holds every table (per-seed values too), ``table`` the markdown beside the paper's
numbers; trials.csv the per-seed accuracies (group ``<table>/<cell>``) and the closed-loop trials;
figures: fig6_few_shot.png, closed_loop_completion.png.
"""

from __future__ import annotations

import dataclasses
import functools
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import checkpoint
from jaxtele.core.static import FrozenMap
from jaxtele.engine import pipeline, report, results
from jaxtele.engine.registry import register_module
from jaxtele.engine.schema import Config
from jaxtele.methods import ear_tasks, sap
from jaxtele.recipes import builders
from jaxtele.recipes.schemas.ear import SCHEMA
from jaxtele.sim import ear_arena, ear_mjx, trial
from jaxtele.sim.tasks import Task

__all__ = [
    "PAPER_IV",
    "PAPER_V",
    "PAPER_VI",
    "OFF_SCRIPT",
    "Recommenders",
    "splits",
    "demonstrations",
    "generate_demos",
    "save_demos",
    "load_demos",
    "arrays",
    "train_eval",
    "nominal_label",
    "snap_ranks",
    "make_task",
    "fit",
    "recommenders",
    "table_iv",
    "table_v",
    "table_vi",
    "fig6",
    "markdown",
    "closed_loop",
    "closed_loop_arm",
    "closed_loop_demos",
    "run",
    "RECIPE",
    "SCHEMA",
    "OUR_VALUES",
]

PAPER_IV = {
    "jar": {"rnn": (65.4, 67.9, 69.1), "sap": (82.7, 85.2, 87.7)},
    "animal": {"rnn": (73.2, 82.1, 84.8), "sap": (79.5, 89.3, 91.1)},
    "erase": {"rnn": (72.0, 76.0, 82.0), "sap": (84.0, 90.0, 90.0)},
}
PAPER_V = {
    ("known", "rnn"): (84.7, 56.6, 78.6),
    ("known", "sap"): (90.5, 90.6, 90.5),
    ("unknown", "rnn"): (86.3, 58.5, 80.2),
    ("unknown", "sap"): (88.9, 94.3, 90.1),
}
PAPER_VI = {"full": 90.5, "history": 65.0, "gripper": 86.8, "vision": 88.1, "outer": 89.7}
MODELS = {"rnn": "R+NN", "sap": "SAP"}
SPLIT_NAMES = ("train", "val", "test")
ABLATIONS = (
    ("Full SAP", "full", {}),
    ("No History", "history", {"drop": ("history",)}),
    ("No Gripper", "gripper", {"drop": ("gripper",)}),
    ("No Vision", "vision", {"drop": ("vision",)}),
    ("No Outer Product", "outer", {"outer": False}),
)

OFF_SCRIPT = "labels outside the script's nominal modes"
"""The teleop parameter lists the scripted expert intends (``ear_tasks``: FREE, TRANSLATE, Z_ONLY,
..., the erase strokes and the Sensitive free alignment that replaces a snap without a plane); a
teleop label outside them is one of the expert's random one-parameter flips (``p_variant``), which
no context feature can foretell."""


def _nominal_set():
    modes = (
        ear_tasks.FREE,
        ear_tasks.TRANSLATE,
        ear_tasks.Z_ONLY,
        ear_tasks.Z_ONLY_FINE,
        ear_tasks.YAW_ONLY,
        ear_tasks.XY_ONLY,
        ear_tasks.XY_ONLY_FINE,
        (0, 1, 0, 0, 1, 1, 1),
        (1, 1, 0, 0, 1, 1, 1),
        (1, 0, 0, 0, 0, 0, 0),
    )
    return frozenset(sap.teleop_index(m) for m in modes)


def nominal_label(labels: ArrayLike) -> np.ndarray:
    """(N,) bool: the label is a snap or one of the script's nominal teleop modes (``OFF_SCRIPT``)."""
    lab = np.asarray(labels)
    return (lab >= sap.N_TELEOP) | np.isin(lab, sorted(_nominal_set()))


# ---------------------------------------------------------------------------------------------
# Demonstrations


class Recommenders(NamedTuple):
    """The Known-task SAP and R+NN models of Table V, every seed stacked on the leading axis."""

    sap: sap.SAPModel
    rnn: sap.RNNModel


checkpoint.register(Recommenders)


def splits(demos_table: Any) -> dict:
    """{task: (train, val, test)} of a ``[demos]`` table."""
    return {t: tuple(int(n) for n in demos_table.splits[t]) for t in ear_tasks.TASKS}


def _demo_seed(seed, t_i, i):
    return seed * 100_000 + t_i * 10_000 + i


def _one_demo(args):
    seed, task, kw = args
    return ear_tasks.demonstration(seed, task, **kw)


def _cpu_worker_init():
    os.environ["JAX_PLATFORMS"] = "cpu"
    jax.config.update("jax_platforms", "cpu")


def generate_demos(split_counts: dict, seed: int = 0, workers: int = 1, **kw: Any) -> dict:
    """{task: {"train" | "val" | "test": [Demo]}}: demonstration i of task t from seed
    ``seed * 100000 + t * 10000 + i``, in ``workers`` CPU processes (kw: ``ear_tasks.demonstration``'s)."""
    jobs, where = [], []
    for t_i, task in enumerate(ear_tasks.TASKS):
        counts = split_counts[task]
        for i in range(sum(counts)):
            jobs.append((_demo_seed(seed, t_i, i), task, kw))
            where.append((task, SPLIT_NAMES[int(np.searchsorted(np.cumsum(counts), i, side="right"))]))
    demos = _map_demos(jobs, workers)
    out = {t: {s: [] for s in SPLIT_NAMES} for t in ear_tasks.TASKS}
    for d, (task, split) in zip(demos, where):
        out[task][split].append(d)
    return out


_FIELDS = ("x", "plane_sap", "plane_rnn", "plane_valid", "labels", "tool")


def save_demos(path: str | os.PathLike, data: dict, meta: dict) -> None:
    """Write the demonstrations to an npz (atomically); meta: the settings that made them."""
    arrays_, i = {}, 0
    for task in ear_tasks.TASKS:
        for s_i, split in enumerate(SPLIT_NAMES):
            for d in data[task][split]:
                for f in _FIELDS:
                    arrays_[f"{i}_{f}"] = getattr(d, f)
                arrays_[f"{i}_meta"] = np.array([d.task, s_i])
                i += 1
    tmp = str(path) + ".tmp.npz"
    np.savez_compressed(tmp, n=np.array(i), settings=np.array(repr(sorted(meta.items()))), **arrays_)
    os.replace(tmp, path)


def load_demos(path: str | os.PathLike) -> tuple[dict, str | None, bool]:
    """(data {task: {split: [Demo]}}, the settings string or None (a cache written before settings
    were stored), whether every demonstration has its tool poses)."""
    z = np.load(path)
    out = {t: {s: [] for s in SPLIT_NAMES} for t in ear_tasks.TASKS}
    has_tool = True
    for i in range(int(z["n"])):
        task, split = (int(v) for v in z[f"{i}_meta"])
        tool = z[f"{i}_tool"] if f"{i}_tool" in z else None
        has_tool &= tool is not None
        if tool is None:
            tool = np.full((len(z[f"{i}_labels"]), 4, 4), np.nan, np.float32)
        d = ear_tasks.Demo(*(z[f"{i}_{f}"] for f in _FIELDS[:5]), tool=tool, task=task)
        out[ear_tasks.TASKS[task]][SPLIT_NAMES[split]].append(d)
    settings = str(z["settings"]) if "settings" in z else None
    return out, settings, has_tool


def _with_test_tools(data, meta, workers):
    """The test demonstrations regenerated (with their tool poses) into a cache that lacks them;
    each must equal the cached one in every other array (the generator is deterministic)."""
    jobs, where = [], []
    kw = {k: meta[k] for k in ("n_points", "max_planes", "p_variant", "click_sigma")}
    for t_i, task in enumerate(ear_tasks.TASKS):
        n_tr, n_va, n_te = meta["splits"][task]
        for j in range(n_te):
            jobs.append((_demo_seed(meta["seed"], t_i, n_tr + n_va + j), task, kw))
            where.append((task, j))
    demos = _map_demos(jobs, workers)
    out = {t: dict(v) for t, v in data.items()}
    for task in ear_tasks.TASKS:
        out[task]["test"] = list(out[task]["test"])
    for d, (task, j) in zip(demos, where):
        old = out[task]["test"][j]
        if not all(np.array_equal(getattr(d, f), getattr(old, f)) for f in _FIELDS[:5]):
            raise ValueError(
                f"[demos] path: the cache's {task} test demonstration {j} differs from a regenerated "
                f"one (settings changed?): delete the cache"
            )
        out[task]["test"][j] = d
    return out


def _map_demos(jobs, workers):
    if workers > 1 and len(jobs) > 1:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_cpu_worker_init) as ex:
            return list(ex.map(_one_demo, jobs))
    return [_one_demo(j) for j in jobs]


def _demo_settings(demos_table, task) -> dict:
    return {
        "seed": int(demos_table.seed),
        "splits": splits(demos_table),
        "n_points": int(task.n_points),
        "max_planes": int(task.max_planes),
        "p_variant": float(demos_table.p_variant),
        "click_sigma": float(demos_table.click_sigma),
    }


@functools.lru_cache(maxsize=2)
def demonstrations(demos_table: Any, task: Any) -> tuple[dict, dict]:
    """The demonstrations of a ``[demos]`` table on a ``[task]`` table and how they were obtained
    ({"source", "seconds", "tool_poses"}); cached per settings (the fit and the tables share them).
    Progress lines go to ``builders.say``."""
    say = builders.say
    t0 = time.perf_counter()
    meta = _demo_settings(demos_table, task)
    path = demos_table.path
    if path and os.path.exists(path):
        data, settings, has_tool = load_demos(path)
        counts = {t: tuple(len(data[t][s]) for s in SPLIT_NAMES) for t in ear_tasks.TASKS}
        if settings is not None and settings != repr(sorted(meta.items())):
            raise ValueError(
                f"[demos] path: {path} holds demonstrations of other settings ({settings}); "
                f"this config asks for {meta}: delete it or name another path"
            )
        if counts != meta["splits"]:
            raise ValueError(f"[demos] path: {path} holds splits {counts}, the config asks for {meta['splits']}")
        if not has_tool:
            say(f"{path}: a cache without tool poses; regenerating the test demonstrations for the closed loop ...")
            data = _with_test_tools(data, meta, demos_table.workers)
            save_demos(path, data, meta)
        say(f"demonstrations read from {path}")
        return data, {
            "source": str(path),
            "seconds": time.perf_counter() - t0,
            "tool_poses": "test demonstrations regenerated" if not has_tool else True,
        }
    n = sum(sum(v) for v in meta["splits"].values())
    say(f"generating {n} demonstrations of the scripted expert in {demos_table.workers} process(es) ...")
    data = generate_demos(
        meta["splits"],
        meta["seed"],
        demos_table.workers,
        n_points=meta["n_points"],
        max_planes=meta["max_planes"],
        p_variant=meta["p_variant"],
        click_sigma=meta["click_sigma"],
    )
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        save_demos(path, data, meta)
    return data, {"source": "generated", "seconds": time.perf_counter() - t0, "tool_poses": True}


# ---------------------------------------------------------------------------------------------
# Training and the tables


def arrays(
    demos: Sequence[ear_tasks.Demo], known: bool = False, drop: Sequence[str] = (), kind: str = "sap"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x (N, d + 4), plane features (N, P, n) of ``kind``, plane_valid (N, P), labels (N,)).

    x ends with the four-element task one-hot of paper 004 section V-B (jar, animal, erase,
    unknown): the demonstration's task when ``known``, else "unknown" for every example; the
    ``drop`` groups of ``sap.CONTEXT_GROUPS`` are zeroed. A column that is constant in the
    training set standardises to 0 (``sap.fit_sap``), so the model is the one without those
    inputs, and every setting of one training set keeps one shape: one compilation of the
    training run serves Table V's Known and Unknown models and the ablations of Table VI."""
    x, ps, pr, pv, lab = ear_tasks.stack(demos, task_onehot=True)
    x = x.copy()
    if not known:
        x[:, -4:] = np.eye(4, dtype=x.dtype)[3]
    keep = np.zeros(x.shape[1], bool)
    keep[sap.select_columns(drop, task_dims=4)] = True
    x[:, ~keep] = 0.0
    return x, (ps if kind == "sap" else pr), pv, lab


def _train(kind, train, model_table, key, known=False, drop=(), outer=True, pad_to=0):
    """``model_table.n_seeds`` models of ``kind`` ("sap" | "rnn") trained in one vmapped run
    (stacked); pad_to: the training set padded to that many rows (``sap.fit_sap``), so that the
    run's fits share one compilation."""
    m = model_table
    x, pf, pv, lab = arrays(train, known, drop, kind)
    keys = jax.random.split(key, m.n_seeds)
    common = dict(
        d_feature=m.d_feature, hidden=m.hidden, batch_size=m.batch_size, learning_rate=m.learning_rate, pad_to=pad_to
    )
    if kind == "sap":
        return sap.fit_sap(keys, x, pf, pv, lab, outer=outer, epochs=m.sap_epochs, **common)[0]
    return sap.fit_rnn(keys, x, pf, pv, lab, epochs=m.rnn_epochs, **common)[0]


def _evaluate(models, kind, test, known=False, drop=(), ks=(1, 3, 5)):
    tx, tpf, tpv, tlab = arrays(test, known, drop, kind)
    n = jax.tree.leaves(models)[0].shape[0]
    return [sap.evaluate(jax.tree.map(lambda a: a[s], models), tx, tpf, tpv, tlab, ks) for s in range(n)]


def train_eval(
    kind: str,
    train: Sequence[ear_tasks.Demo],
    test: Sequence[ear_tasks.Demo],
    cfg: Config,
    key: jax.Array,
    *,
    known: bool = False,
    drop: Sequence[str] = (),
    outer: bool = True,
    ks: Sequence[int] = (1, 3, 5),
    pad_to: int = 0,
) -> tuple[list, Any]:
    """Train ``cfg.model.n_seeds`` models of ``kind`` ("sap" | "rnn") on the ``train`` demonstrations
    (one vmapped run) -> (per-seed ``sap.evaluate`` dicts on ``test``, the stacked models)."""
    models = _train(kind, train, cfg.model, key, known, drop, outer, pad_to)
    return _evaluate(models, kind, test, known, drop, ks), models


def _all(data, split):
    return sum((data[t][split] for t in ear_tasks.TASKS), [])


def _pad(data) -> int:
    """The run's common training-set size: every training example of every task (the largest set)."""
    return int(sum(len(d.labels) for d in _all(data, "train")))


def closed_loop_arm(cfg: Config) -> ear_mjx.ArmPlant:
    """The ``[arm]`` that holds the tool on physics "mjx" (``jaxtele.sim.ear_mjx``)."""
    a = cfg.arm
    return ear_mjx.arm_plant(
        a.scene, a.frame, cfg.closed_loop.dt, arm=a.arm, n_iter=a.n_iter, start_ik_iters=a.start_ik_iters
    )


def closed_loop_demos(cfg: Config, data: dict) -> list:
    """The test demonstrations of the ``[closed_loop] tasks``: the closed loop's episodes."""
    tasks = tuple(cfg.closed_loop.tasks)
    test = [d for d in _all(data, "test") if ear_tasks.TASKS[int(d.task)] in tasks]
    if not test:
        raise ValueError(f"closed_loop.tasks: no test demonstrations of the tasks {list(tasks)}")
    return test


def make_task(cfg: Config) -> Task:
    """The closed loop's task (``ear_arena.ear_task``): the episodes of ``closed_loop_demos``, the
    ``[closed_loop]`` settings, the ``[arm]`` (used on physics "mjx"; in the task whatever the
    physics, so that both share one fit), and the ``[task]`` table the fit's demonstrations are
    perceived with (params["perception"])."""
    data, _ = demonstrations(cfg.demos, cfg.task)
    task = ear_arena.ear_task(
        ear_arena.episodes(closed_loop_demos(cfg, data)), ear_arena.params_from_config(cfg), arm=closed_loop_arm(cfg)
    )
    return dataclasses.replace(task, params={**task.params, "perception": cfg.task})


def _loop_control(cfg, task):
    return ear_arena.loop_control(task, cfg.physics)


def fit(key: jax.Array, demos_table: Any, model_table: Any, task: Task) -> tuple[Recommenders, dict]:
    """The run's model: the Known-task SAP and R+NN recommenders of Table V (``Recommenders``),
    ``n_seeds`` each, trained on every task's training demonstrations. Settings: {"n_seeds"}."""
    data, _ = demonstrations(demos_table, task.params["perception"])
    k_sap, k_rnn = jax.random.split(key)
    train = _all(data, "train")
    model = Recommenders(
        _train("sap", train, model_table, k_sap, known=True, pad_to=_pad(data)),
        _train("rnn", train, model_table, k_rnn, known=True, pad_to=_pad(data)),
    )
    return model, {"n_seeds": int(model_table.n_seeds)}


def recommenders(cfg: Config) -> tuple[Recommenders, str]:
    """The run's recommenders and where they came from: loaded from ``[model] path`` (a run folder
    or its model/ checkpoint) or the (cached) fit."""
    if cfg.model.path:
        model, _, _ = pipeline.load_model(cfg.model.path, "ear")
        if not isinstance(model, Recommenders):
            raise ValueError(f"[model] path: {cfg.model.path} holds a {type(model).__name__}, not ear Recommenders")
        return model, cfg.model.path
    return pipeline.fitted(cfg.experiment, int(cfg.seed), make_task(cfg), cfg.demos, cfg.model)[0], "fitted"


def _stats(per_seed, metric):
    v = np.array([r[metric] for r in per_seed], float)
    return None if not np.all(np.isfinite(v)) else {**results.mean_ci(v), "values": v.tolist()}


def _cell(per_seed, metrics, **labels):
    return {**labels, **{m: _stats(per_seed, m) for m in metrics}, "n_test": per_seed[0]["n"]}


def table_iv(data: dict, cfg: Config, key: jax.Array) -> list:
    """Single task: train and test on one task; rows {task, model, top1, top3, top5}."""
    rows = []
    for t_i, task in enumerate(ear_tasks.TASKS):
        for kind in MODELS:
            res, _ = train_eval(
                kind, data[task]["train"], data[task]["test"], cfg, jax.random.fold_in(key, t_i), pad_to=_pad(data)
            )
            rows.append(_cell(res, ("top1", "top3", "top5"), task=task, model=kind, paper=PAPER_IV[task][kind]))
            builders.say(f"Table IV {task} {MODELS[kind]}: top-5 {100 * rows[-1]['top5']['mean']:.1f} %")
    return rows


def _split_by_label(per_seed_models, test, known, kind):
    """Top-5 accuracy of each seed's model on nominal and on off-script labels of ``test``."""
    tx, tpf, tpv, tlab = arrays(test, known, (), kind)
    nominal = nominal_label(tlab)
    out = []
    for s in range(jax.tree.leaves(per_seed_models)[0].shape[0]):
        model = jax.tree.map(lambda a: a[s], per_seed_models)
        idx, _, ok = (np.asarray(a) for a in sap.top_k(model, tx, tpf, tpv, 5))
        hit = np.any((idx == tlab[:, None]) & ok, axis=1)
        out.append(
            {
                "top5_nominal": float(hit[nominal].mean()) if nominal.any() else float("nan"),
                "top5_off_script": float(hit[~nominal].mean()) if (~nominal).any() else float("nan"),
            }
        )
    return out, {"n_nominal": int(nominal.sum()), "n_off_script": int((~nominal).sum())}


def snap_ranks(
    model: sap.SAPModel | sap.RNNModel,
    x: ArrayLike,
    plane_feats: ArrayLike,
    plane_valid: ArrayLike,
    labels: ArrayLike,
) -> dict:
    """On the snap labels of x (N, d), plane_feats (N, P, n), plane_valid (N, P), labels (N,):
    {"snap_top1_teleop": the top-1 candidate is a teleop action (the action type missed),
    "snap_plane_top1" / "snap_plane_top5": the label first / within 5 among the context's valid
    planes alone (the plane scoring, whatever the type decision)}; NaN without snap labels. R+NN's
    ranking puts every candidate of its predicted type first, so its plane order is its nearest
    neighbour order (eq 7)."""
    lab = np.asarray(labels)
    snap = lab >= sap.N_TELEOP
    if not snap.any():
        return dict.fromkeys(("snap_top1_teleop", "snap_plane_top1", "snap_plane_top5"), float("nan"))
    pv = np.asarray(plane_valid, bool)[snap]
    s = np.asarray(
        jax.vmap(lambda a, b, c: sap.scores(model, a, b, c))(np.asarray(x)[snap], np.asarray(plane_feats)[snap], pv)
    )
    plane = np.where(pv, s[:, sap.N_TELEOP :], -np.inf)
    slot = lab[snap] - sap.N_TELEOP
    rank = (plane > plane[np.arange(len(slot)), slot][:, None]).sum(1)
    return {
        "snap_top1_teleop": float(np.mean(np.argmax(s, axis=1) < sap.N_TELEOP)),
        "snap_plane_top1": float(np.mean(rank == 0)),
        "snap_plane_top5": float(np.mean(rank < 5)),
    }


def _snap_ranks_per_seed(per_seed_models, test, known, kind) -> list:
    x, pf, pv, lab = arrays(test, known, (), kind)
    n = jax.tree.leaves(per_seed_models)[0].shape[0]
    return [snap_ranks(jax.tree.map(lambda a, s=s: a[s], per_seed_models), x, pf, pv, lab) for s in range(n)]


def table_v(data: dict, cfg: Config, key: jax.Array, known_models: Recommenders) -> tuple[list, list]:
    """Multi-task, Known (task one-hot; the run's ``known_models``) and Unknown (trained here);
    rows {setting, model, top5_teleop, top5_snap, top5, top5_nominal, top5_off_script}; and the
    Known SAP per-seed results (Table VI's full row)."""
    train_all, test_all = _all(data, "train"), _all(data, "test")
    rows, full_known = [], None
    for setting in ("known", "unknown"):
        for kind in MODELS:
            known = setting == "known"
            m = getattr(known_models, kind) if known else _train(kind, train_all, cfg.model, key, pad_to=_pad(data))
            res = _evaluate(m, kind, test_all, known)
            split, counts = _split_by_label(m, test_all, known, kind)
            ranks = _snap_ranks_per_seed(m, test_all, known, kind)
            res = [{**r, **s, **q} for r, s, q in zip(res, split, ranks)]
            _, _, pv, lab = arrays(test_all, known, (), kind)
            snap = lab >= sap.N_TELEOP
            n_planes = pv[snap].sum(1)
            counts = {
                **counts,
                "n_snap": int(snap.sum()),
                "snap_planes": float(n_planes.mean()) if snap.any() else float("nan"),
                # a random order of the valid planes puts the label within 5 this often
                "snap_plane_chance5": float(np.mean(np.minimum(1.0, 5.0 / np.maximum(n_planes, 1))))
                if snap.any()
                else float("nan"),
            }
            if known and kind == "sap":
                full_known = res
            rows.append(
                {
                    **_cell(
                        res,
                        (
                            "top5_teleop",
                            "top5_snap",
                            "top5",
                            "top5_nominal",
                            "top5_off_script",
                            "top1_snap",
                            "snap_top1_teleop",
                            "snap_plane_top1",
                            "snap_plane_top5",
                        ),
                        setting=setting,
                        model=kind,
                        paper=PAPER_V[(setting, kind)],
                    ),
                    **counts,
                }
            )
            builders.say(f"Table V {setting} {MODELS[kind]}: top-5 {100 * rows[-1]['top5']['mean']:.1f} %")
    return rows, full_known


def table_vi(data: dict, cfg: Config, key: jax.Array, full_known: list | None = None) -> list:
    """SAP ablations, Known task; rows {treatment, top5}."""
    train_all, test_all = _all(data, "train"), _all(data, "test")
    rows = []
    for name, k, kw in ABLATIONS:
        if k == "full" and full_known is not None:
            res = full_known
        else:
            res, _ = train_eval("sap", train_all, test_all, cfg, key, known=True, pad_to=_pad(data), **kw)
        rows.append(_cell(res, ("top5",), treatment=name, key=k, paper=PAPER_VI[k]))
        builders.say(f"Table VI {name}: top-5 {100 * rows[-1]['top5']['mean']:.1f} %")
    return rows


def fig6(data: dict, cfg: Config, key: jax.Array) -> list:
    """Few shot: SAP on the animal and erase training demonstrations plus the first k jar ones,
    tested on the jar test set (task unknown); rows {k, top1, top3, top5}."""
    base = data["animal"]["train"] + data["erase"]["train"]
    rows = []
    for k in range(min(cfg.analysis.few_shot, len(data["jar"]["train"])) + 1):
        res, _ = train_eval("sap", base + data["jar"]["train"][:k], data["jar"]["test"], cfg, key, pad_to=_pad(data))
        rows.append(_cell(res, ("top1", "top3", "top5"), k=k))
        builders.say(f"Fig. 6 k = {k}: top-5 {100 * rows[-1]['top5']['mean']:.1f} %")
    return rows


# ---------------------------------------------------------------------------------------------
# Report


def _pct(s):
    if s is None:
        return "n/a"
    if s["n"] == 1 or s["ci_low"] == s["ci_high"]:
        return f"{100 * s['mean']:.1f}"
    return f"{100 * s['mean']:.1f} [{100 * s['ci_low']:.1f}, {100 * s['ci_high']:.1f}]"


def _paper(values):
    return " / ".join(f"{v:.1f}" for v in values)


def _section(title: str, columns: str, rows) -> list:
    """A titled markdown table: the title, the header of ``columns`` ("a | b | ..."), one line per
    row of cells, a blank line."""
    n = len(columns.split(" | "))
    return [title, "", f"| {columns} |", "|" + " --- |" * n, *("| " + " | ".join(map(str, r)) + " |" for r in rows), ""]


def _v_cells(r, *cells) -> tuple:
    """A Table V row's cells: the setting and the model, then ``cells``."""
    return (r["setting"].capitalize(), MODELS[r["model"]], *cells)


def markdown(tables: dict, counts: dict | None = None) -> str:
    """The tables beside the paper's numbers (cells: mean [95 % t-interval] over the seeds, %)."""
    out = []
    if counts:
        paper_actions = {"jar": 9.4, "animal": 52.0, "erase": 8.7}
        out += _section(
            "Demonstrations (Table III splits)",
            "Task | Train | Val | Test | Avg. actions per demo | snap share",
            [
                (
                    task,
                    c["train"],
                    c["val"],
                    c["test"],
                    f"{c['actions_per_demo']:.1f} (paper {paper_actions[task]})",
                    f"{100 * c['snap_share']:.0f} %",
                )
                for task, c in counts.items()
            ],
        )
    if "v" in tables:
        rows = tables["v"]
        out += _section(
            "Table V: multi-task, top-5 test accuracy (%) by action type",
            "Task type known? | Model | teleop | snap | Total | paper teleop / snap / Total | nominal labels | "
            "off-script labels (n)",
            [
                _v_cells(
                    r,
                    *(_pct(r[k]) for k in ("top5_teleop", "top5_snap", "top5")),
                    _paper(r["paper"]),
                    _pct(r["top5_nominal"]),
                    f"{_pct(r['top5_off_script'])} ({r['n_off_script']})",
                )
                for r in rows
            ],
        )
        out += _section(
            "Table V, snap actions only: top-5 test accuracy (%) on the snap labels",
            "Task type known? | Model | snap top 5 | paper snap top 5 | snap top 1 | snap test actions | "
            "planes per snap context | top 1 a teleop action | label first among the planes alone | "
            "label within 5 among the planes alone (chance)",
            [
                _v_cells(
                    r,
                    _pct(r["top5_snap"]),
                    r["paper"][1],
                    _pct(r.get("top1_snap")),
                    r.get("n_snap", ""),
                    f"{r.get('snap_planes', float('nan')):.1f}",
                    _pct(r.get("snap_top1_teleop")),
                    _pct(r.get("snap_plane_top1")),
                    f"{_pct(r.get('snap_plane_top5'))} ({100 * r.get('snap_plane_chance5', float('nan')):.1f})",
                )
                for r in rows
            ],
        )
    if "vi" in tables:
        out += _section(
            "Table VI: SAP ablations, Known task, top-5 test accuracy (%)",
            "Treatment | Test accuracy | paper",
            [(r["treatment"], _pct(r["top5"]), r["paper"]) for r in tables["vi"]],
        )
    if "iv" in tables:
        out += _section(
            "Table IV: single task, top-1 / 3 / 5 test accuracy (%)",
            "Task | Model | Top 1 | Top 3 | Top 5 | paper Top 1 / 3 / 5",
            [
                (r["task"], MODELS[r["model"]], *(_pct(r[f"top{k}"]) for k in (1, 3, 5)), _paper(r["paper"]))
                for r in tables["iv"]
            ],
        )
    if "fig6" in tables:
        out += _section(
            "Fig. 6: few shot on the jar task (SAP, task unknown), jar test accuracy (%)",
            "jar demos k | Top 1 | Top 3 | Top 5",
            [(r["k"], *(_pct(r[f"top{k}"]) for k in (1, 3, 5))) for r in tables["fig6"]],
        )
    if "closed_loop" in tables:
        cl = tables["closed_loop"]
        plant = cl.get("plant", {"physics": "kinematic"})
        where = (
            "the kinematic tool pose"
            if plant["physics"] == "kinematic"
            else f"the arm {plant['arm']} of scene {plant['scene']} in MJX"
        )
        out += _section(
            f"Closed loop ({where}; tasks {', '.join(cl.get('tasks', ear_tasks.TASKS))}): task completion time [s] "
            "per test demonstration, mean [95 % CI]",
            "operator | completion time [s] | selection time [s] | motion time [s] | top-1 accepted and right | "
            "menu fallbacks per demo",
            [
                (
                    g,
                    *(report.format_stat(s[k], 1) for k in ("completion_time", "selection_time", "motion_time")),
                    "" if s["top1_right"] is None else report.format_stat(s["top1_right"], 3),
                    report.format_stat(s["fallbacks"], 2),
                )
                for g, s in cl["metrics"].items()
            ],
        )[:-1]
        for t in cl["tests"]:
            out.append(
                f"\n{t['name']}: completion time {t['a']} - {t['b']} = {report.format_stat(t, 2)} s "
                f"(paired, 95 % t-interval, p = {t['p']:.1e})"
            )
        out.append("")
    return "\n".join(out)


def _counts(data):
    out = {}
    for task in ear_tasks.TASKS:
        d = data[task]
        alld = d["train"] + d["val"] + d["test"]
        labels = np.concatenate([x.labels for x in alld]) if alld else np.zeros(0, int)
        out[task] = {
            "train": len(d["train"]),
            "val": len(d["val"]),
            "test": len(d["test"]),
            "actions_per_demo": float(np.mean([len(x.labels) for x in alld])) if alld else 0.0,
            "snap_share": float(np.mean(labels >= sap.N_TELEOP)) if labels.size else 0.0,
        }
    return out


def _fig6_plot(rows, path):
    plt = report.pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    k = [r["k"] for r in rows]
    for j in (1, 3, 5):
        s = [r[f"top{j}"] for r in rows]
        m = np.array([100 * v["mean"] for v in s])
        ax.plot(k, m, marker="o", label=f"top {j}")
        ax.fill_between(k, [100 * v["ci_low"] for v in s], [100 * v["ci_high"] for v in s], alpha=0.2)
    ax.set_xlabel("jar demonstrations in the training set")
    ax.set_ylabel("jar test accuracy (%)")
    ax.set_title("Fig. 6 analogue: SAP few shot (task unknown)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    report.save(fig, path)


def _closed_loop_plot(cl, path):
    plt = report.pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    names = list(cl["metrics"])
    s = [cl["metrics"][g]["completion_time"] for g in names]
    m = np.array([v["mean"] for v in s])
    err = np.array([[v["mean"] - v["ci_low"] for v in s], [v["ci_high"] - v["mean"] for v in s]])
    ax.bar(names, m, yerr=err, capsize=6, color=["0.6", "tab:blue", "tab:orange"][: len(names)])
    ax.set_ylabel("task completion time per demonstration [s]")
    ax.set_title("Closed loop: accepting the top recommendation vs the menu")
    ax.grid(alpha=0.3, axis="y")
    report.save(fig, path)


# ---------------------------------------------------------------------------------------------
# The run


def closed_loop(cfg: Config, n_trials: int, say: Callable[[str], None] = lambda *_: None) -> tuple[dict, dict]:
    """The closed loop of the recipe through the trial driver (``pipeline.build``: the Known-task
    recommenders of ``recommenders`` in ``ear_arena.episode_loop``): ``n_trials`` trials
    (``pipeline.trial_keys``; each a test demonstration drawn from its key, ``ear_arena.ear_task``)
    per operator of ``ear_arena.GROUPS``, the same trials for every operator. Returns (table
    {"metrics": {group: {metric: mean_ci}}, "tests": paired t-tests menu -> accept, "n_actions",
    "n_episodes", "params", "plant", "tasks"}, trials {group: {"demo", metric: (n_trials,)}})."""
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, n_trials)
    demo = pipeline.trial_goals(loop, keys)
    trials, metrics = {}, {}
    for i, g in enumerate(ear_arena.GROUPS):
        m = trial.run(loop, {ear_arena.OPERATOR: float(i)}, keys, batch_size=int(cfg.batch_size))
        m = {k: np.asarray(m[k], np.float64) for k in ear_arena.METRICS if not (g == "menu" and k == "top1_right")}
        trials[g] = {"demo": demo, **m}
        metrics[g] = {k: results.mean_ci(v) for k, v in m.items()}
        metrics[g].setdefault("top1_right", None)
        say(f"closed loop {g}: completion {metrics[g]['completion_time']['mean']:.1f} s")
    tests = (
        [
            results.paired_ttest(
                trials["menu"]["completion_time"],
                trials[g]["completion_time"],
                "greater",
                name=f"menu -> {g}",
                metric="completion_time",
                labels=("menu", g),
            )
            for g in ear_arena.GROUPS[1:]
        ]
        if n_trials >= 2
        else []
    )  # a paired test needs two trials
    ep, arm = loop.task.params["episodes"], loop.task.params["arm"]
    plant = {"physics": "kinematic"} if loop.physics == "kinematic" else {"physics": "mjx", **arm._asdict()}
    return (
        {
            "metrics": metrics,
            "tests": tests,
            "n_actions": int(np.asarray(ep.valid).sum()),
            "n_episodes": int(ep.label.shape[0]),
            "params": loop.task.params["arena"]._asdict(),
            "plant": plant,
            "tasks": list(cfg.closed_loop.tasks),
        },
        trials,
    )


_BANNER = "expert action recommender (paper 004)"


def _experiment(run: builders.RunContext) -> tuple[dict, dict, dict]:
    cfg = run.cfg
    data, data_info = demonstrations(cfg.demos, cfg.task)
    k_iv, k_v, k_vi, k_fig6 = jax.random.split(jax.random.split(jax.random.PRNGKey(cfg.seed))[1], 5)[:4]
    wanted = set(cfg.analysis.tables)
    tables, timings, trials = {}, {}, {}

    def timed(name, fn, *args):
        t = time.perf_counter()
        value = fn(*args)
        timings[name] = time.perf_counter() - t
        return value

    known_models, source = timed("fit", recommenders, cfg)
    full_known = None
    if "v" in wanted:
        tables["v"], full_known = timed("v", table_v, data, cfg, k_v, known_models)
    if "vi" in wanted:
        tables["vi"] = timed("vi", table_vi, data, cfg, k_vi, full_known)
    if "iv" in wanted:
        tables["iv"] = timed("iv", table_iv, data, cfg, k_iv)
    if "fig6" in wanted:
        tables["fig6"] = timed("fig6", fig6, data, cfg, k_fig6)
    if "closed_loop" in wanted:
        cl, cl_trials = timed("closed_loop", closed_loop, cfg, run.n_trials, run.say)
        tables["closed_loop"] = cl
        trials.update(cl_trials)
    for name, rows in tables.items():
        if name == "closed_loop":
            continue
        for i, r in enumerate(rows):
            label = "/".join(str(r[k]) for k in ("task", "setting", "model", "key", "k") if k in r) or str(i)
            trials[f"{name}/{label}"] = {
                m: np.asarray(s["values"]) for m, s in r.items() if isinstance(s, dict) and "values" in s
            }
    counts = _counts(data)
    entries = {
        "tables": tables,
        "demonstrations": {**data_info, "counts": counts},
        "timings": timings,
        "model": {"source": source, "n_seeds": int(jax.tree.leaves(known_models)[0].shape[0])},
        "table": markdown(tables, counts),
    }
    figures = {}
    if "fig6" in tables:
        figures["fig6_few_shot.png"] = functools.partial(_fig6_plot, tables["fig6"])
    if "closed_loop" in tables:
        figures["closed_loop_completion.png"] = functools.partial(_closed_loop_plot, tables["closed_loop"])
    return entries, trials, figures


OUR_VALUES = FrozenMap(
    {
        # the operator's values marked ours in [closed_loop], half to twice each (none to twice for
        # the jitter); paper 004 ran no user study to bound them
        "closed_loop.accept_time": (0.25, 1.0),  # s, one button press
        "closed_loop.menu_time": (2.0, 8.0),  # s, an action picked in the menu
        "closed_loop.hand_speed": (0.125, 0.5),  # m/s
        "closed_loop.hand_rot_speed": (0.5, 2.0),  # rad/s
        "closed_loop.tremor": (0.0, 0.008),  # m
        "closed_loop.tremor_rot": (0.0, 0.04),  # rad
        "closed_loop.pos_tol": (0.0025, 0.01),  # m
        "closed_loop.rot_tol": (0.025, 0.1),  # rad
    }
)
"""{parameter: (low, high)}: the closed loop's operator values marked ours with their sensitivity ranges."""

run = builders.recipe_run(_experiment, _BANNER)
RECIPE = register_module(
    __name__,
    categorical=FrozenMap({ear_arena.OPERATOR: ear_arena.GROUPS}),
    build_loop=ear_arena.episode_loop,
    traced=ear_arena.TRACED,
    make_control=_loop_control,
)
