"""Why the per-rail HMMs commit wrongly on the test days (experiments/results/handrail.md).

    python experiments/handrail_diagnosis.py RUN_FOLDER [--n 100]

Loads a ``jaxtele run handrail`` folder's models and records fresh reaches (new trial keys) on a
training day (0) and on the test day 8, at the config's delay. For each classifier: wrong
commits on both (a training day's fresh reaches vs another day: over-fitting vs day shift), and
for the HMMs the same with the repeated samples of the waits dropped (the forward pass sees each
pose once: is the evidence of the waits the cause?).
"""
from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from jaxtele import config as C
from jaxtele import pipeline
from jaxtele.recipes import handrail as RH
from jaxtele.sim import handrail as H


def dedup(data: H.HandrailData) -> H.HandrailData:
    """The reaches with consecutive samples of (nearly) the same position dropped (the waits)."""
    poses, lengths = [], []
    for x, n in zip(data.poses, data.lengths):
        x = x[:n]
        keep = np.concatenate([[True], np.linalg.norm(np.diff(x[:, :3], axis=0), axis=1) > 1e-4])
        poses.append(x[keep])
        lengths.append(int(keep.sum()))
    T = max(lengths)
    out = np.stack([np.concatenate([p, np.repeat(p[-1:], T - len(p), 0)]) for p in poses])
    return data._replace(poses=out, lengths=np.asarray(lengths, np.int32))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--n", type=int, default=100)
    args = ap.parse_args(argv)
    doc = json.load(open(f"{args.run}/results.json"))
    cfg = C.validate(doc["config"], "handrail")
    models, settings, _ = pipeline.load_model(args.run, "handrail")
    task = RH.make_task(cfg)
    loop = RH.make_loop(task, C.operator_params(cfg), C.device_params(cfg), settings=settings)
    key = jax.random.PRNGKey(1234)
    out = {}
    for day in (0, 8):
        data = RH.record_days(loop, jax.random.fold_in(key, day), [day], args.n, values={"arbiter.alpha": 0.0})
        row = {}
        for method in H.METHODS:
            lab, _ = RH.classify(method, getattr(models, method), data)
            row[method] = int(((lab >= 0) & (lab != data.labels)).sum())
        lab, _ = RH.classify("hmm", models.hmm, dedup(data))
        row["hmm_without_waits"] = int(((lab >= 0) & (lab != data.labels)).sum())
        out[f"day {day}"] = row
        print(f"day {day} ({args.n} fresh reaches): wrong commits {row}", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
