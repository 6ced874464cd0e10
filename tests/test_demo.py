"""`jaxtele demo` end to end (the real reach data, float32), and its DTW alignment metric."""

import json
import re

import numpy as np
import pytest

from jaxtele import cli
from jaxtele.core.dtw import dtw_path
from jaxtele.engine import results
from jaxtele.sim import operators as ops
from jaxtele.studies import demo
from jaxtele.studies.demo import DEFAULTS, aligned_distance


def _all_paths(n, m):
    """Every monotone alignment path from (0, 0) to (n-1, m-1), by brute force."""
    if (n, m) == (1, 1):
        return [[(0, 0)]]
    out = []
    for di, dj in ((1, 1), (1, 0), (0, 1)):
        if n - di >= 1 and m - dj >= 1:
            out += [p + [(n - 1, m - 1)] for p in _all_paths(n - di, m - dj)]
    return out


def test_dtw_path_is_optimal_against_enumeration():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(4, 2)), rng.normal(size=(5, 2))
    cost = lambda p: sum(np.linalg.norm(x[i] - y[j]) for i, j in p)
    path = dtw_path(x, y)
    assert path[0] == (0, 0) and path[-1] == (3, 4)
    assert all(0 <= i2 - i1 <= 1 and 0 <= j2 - j1 <= 1 for (i1, j1), (i2, j2) in zip(path, path[1:]))
    assert cost(path) == pytest.approx(min(cost(p) for p in _all_paths(4, 5)))


def test_aligned_distance_ignores_timing():
    t = np.linspace(0, 1, 20)
    x = np.stack([t, t**2], axis=1)
    slow = np.repeat(x, 3, axis=0)  # the same path, traversed three times slower
    assert aligned_distance(x, slow) == pytest.approx(0.0)
    line = np.stack([t, 0 * t], axis=1)
    assert aligned_distance(line, line + [0.0, 0.5]) == pytest.approx(0.5)  # every distance >= 0.5


def test_cli_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo-out"
    assert cli.main(["real-demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"K={DEFAULTS['n_states']} states" in text and "float32" in text
    first, last = map(float, re.search(r"EM log-likelihood: (\S+) \(iteration 0\) -> (\S+) ", text).groups())
    assert np.isfinite(first) and np.isfinite(last) and last > first
    end_err, dist = map(
        float, re.search(r"end-point error: (\S+)\s+mean distance after DTW alignment: (\S+)", text).groups()
    )
    # Same tolerance and justification as tests/test_tphsmm.py (positions span ~100 units; float32 here).
    assert 0.0 <= end_err < 8.0 and 0.0 <= dist < 8.0
    assert f"ends nearest to demonstration {DEFAULTS['holdout']}'s end" in text
    png = out / "reach_tphsmm.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_demo_rejects_a_bad_holdout(capsys):
    assert cli.main(["real-demo", "--holdout", "9", "--no-figure"]) == 2
    assert "holdout" in capsys.readouterr().err


def test_dtw_path_breaks_ties_toward_the_diagonal():
    x = np.zeros((3, 1))
    assert dtw_path(x, np.zeros((3, 1))) == [(0, 0), (1, 1), (2, 2)]  # every step costs 0
    assert dtw_path(x, np.zeros((4, 1))) == [(0, 0), (0, 1), (1, 2), (2, 3)]


def values_json(values):
    return json.loads(json.dumps(results.to_json(values)))


def test_main_demo_at_a_tiny_size(tmp_path):
    # the tiny reach of tests/test_recipes.py (the same compiled trials within one pytest session)
    from test_recipes import tiny

    lines = []
    res = demo.run_main_demo(
        tmp_path, n_trials=6, seed=3, batch_size=4, progress=False, print_fn=lines.append, cfg=tiny("reach")
    )
    text = "\n".join(lines)
    assert "| success |" in text and "direct" in text and "assisted" in text
    assert "accuracy of the predicted object" in text
    assert not [line for line in lines if line.startswith("Failed to import")]
    assert set(res["metrics"]) == {"direct", "assisted", "hindsight"} and res["n_trials"] == 6
    assert (tmp_path / "reach" / "fig4_cases.png").is_file() and (tmp_path / "reach" / "results.json").is_file()
    # the realistic operator's groups: on the same trials, with its values reaching the loop
    real = res["realistic_operator"]["metrics"]
    assert "The realistic operator" in text and res["realistic_operator"]["table"] in text
    assert set(real) == {"direct", "assisted"} and real["direct"]["completion_time"]["n"] == 6
    assert real["direct"]["path_length"]["mean"] != res["metrics"]["direct"]["path_length"]["mean"]
    # ... and saved beside the reach folder: the printed table, its trials and its headline figure
    saved = results.load(tmp_path / demo.REALISTIC_NAME)
    assert saved.doc["table"] == res["realistic_operator"]["table"] and saved.doc["n_trials"] == 6
    assert saved.doc["operator_values"] == values_json(demo.realistic_values("reach"))
    assert saved.doc["trials_rows"] == 12 and "headline.png" in saved.doc["figures"]
    assert {(t["a"], t["b"]) for t in saved.doc["tests"]} == {("direct", "assisted")}
    over, device = ops.realistic("reach")
    values = demo.realistic_values("reach")
    assert values["operator.motor_noise_gain"] == over["motor_noise_gain"] and values["device.vr_mapping"] == 1.0
    assert len(values) == len(over) + len(device)
    with pytest.raises(ValueError, match="physics"):
        demo.run_main_demo(None, physics="euler")
