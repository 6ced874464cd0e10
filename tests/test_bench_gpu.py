"""experiments/bench_gpu.py --render: the raw runs of a card rendered into BENCHMARKS.md sections.

A tiny fixture of two runs of one card (the second replacing one entry of the first, adding a
section), one of another card, and a file of another script that must be ignored; the rendered
file names each card, date and commit, carries the measured numbers, replaces the section that
said no run was made and leaves the other sections alone.
"""

import json
import pathlib
import sys

import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"
sys.path.insert(0, str(EXPERIMENTS))

import bench_gpu  # noqa: E402


def run(devices, date, argv, sections, commit=None):
    return {
        "machine": f"test host; 1 x {devices[0]} (gpu)",
        "date": date,
        "tiny": False,
        "devices": devices,
        "jax": "0",
        "argv": argv,
        "elapsed_s": 12.0,
        "sections": sections,
        **({"commit": commit} if commit else {}),
    }


@pytest.fixture()
def runs(tmp_path):
    floors = {
        "copy": {"bytes": 8 * 2**28, "s": 1e-3, "GBps": 2000.0},
        "matmul_f32_highest": {"n": 8192, "s": 0.02, "TFLOPs": 50.0},
        "transcendental": {"n": 1, "per_element": 64, "s": 1.0, "Gps": 1000.0},
    }
    riccati = {
        "config": {"n": 6, "m": 3, "horizon": 100, "batches": [1024]},
        "1024/sequential": {
            "first_s": 1.0,
            "s": 0.008,
            "steps": 102400,
            "floor_s": 8e-6,
            "floor_terms": {"bytes_s": 8e-6, "flops_s": 3e-6, "transc_s": 0.0},
        },
    }
    mjx_a = {
        "bare/4096": {"steps_per_s": 8.1e6},
        "loop": {"control_steps": 750, "substeps": 10},
        "closed/4096": {"skipped": "budget"},
    }
    mjx_b = {
        "closed/4096": {
            "trials": 4096,
            "first_s": 50.0,
            "s": 5.0,
            "trials_per_s": 819.2,
            "physics_steps_per_s": 6.1e6,
            "vs_bare": 0.75,
            "success": 1.0,
        },
        # the settings comparison: bare ceilings, and two closed loops on the same trials
        "bare/shipped/65536": {
            "substeps": 10,
            "timestep": 0.002,
            "disabled": [],
            "steps_per_s": 1.35e7,
            "sim_s_per_s": 27000.0,
            "max_dq_vs_shipped": 0.0,
            "s": 2.4,
            "periods": 50,
        },
        "bare/4ms/65536": {
            "substeps": 5,
            "timestep": 0.004,
            "disabled": ["contact", "constraint"],
            "steps_per_s": 1.3e7,
            "sim_s_per_s": 52000.0,
            "max_dq_vs_shipped": 0.05,
            "s": 1.3,
            "periods": 50,
        },
        "closed/shipped/65536": {
            "s": 40.0,
            "compile_s": 50.0,
            "trials_per_min": 98304.0,
            "vs_bare": 0.92,
            "success": 1.0,
            "success_ci": 0.0,
            "completion_time": 5.1,
            "completion_time_ci": 0.01,
        },
        "closed/4ms/65536": {
            "s": 20.0,
            "compile_s": 45.0,
            "trials_per_min": 196608.0,
            "vs_bare": 0.9,
            "success": 1.0,
            "success_ci": 0.0,
            "completion_time": 5.105,
            "completion_time_ci": 0.01,
            "completion_time_diff": 0.005,
            "completion_time_diff_ci": 0.002,
            "completion_time_within": True,
        },
    }
    soft = {
        "config": {"length": 128, "dim": 3, "gamma": 0.1, "sizes": [10000]},
        "10000/floor": {"value_s": 5e-4, "grad_s": 5e-4, "cells": 163840000},
        "10000/jaxtele pallas/value": {"lower_s": 2.0, "compile_s": 30.0, "first_s": 32.0, "s": 1.3e-3},
        "10000/jaxtele pallas/value+grad": {"lower_s": 3.0, "compile_s": 50.0, "first_s": 53.0, "s": 5e-3},
        "10000/jaxtele pallas/agreement": {
            "value_median": 1e-4,
            "value_p99": 2e-3,
            "value_max": 3e-3,
            "dx_median": 1e-2,
            "dx_p99": 4e-2,
            "dx_max": 5e-2,
            "dy_median": 1e-2,
            "dy_p99": 5e-2,
            "dy_max": 7e-2,
        },
        "10000/float64": {
            "pairs": [0, 1, 2],
            "reference_s": 3.0,
            "jaxtele pallas": {"value": 4e-8, "dx": 3e-7, "dy": 4e-7},
            "ott-jax": {"value": 2e-3, "dx": 5e-2, "dy": 6e-2},
            "ott-jax highest": {"value": 5e-8, "dx": 4e-7, "dy": 5e-7},
        },
    }
    folder = tmp_path / "runs"
    (folder / "a").mkdir(parents=True)
    (folder / "a" / "run1.json").write_text(
        json.dumps(
            run(
                ["NVIDIA H200"],
                "2026-12-24",
                ["--budget", "530"],
                {"floors": floors, "riccati": riccati, "mjx": mjx_a, "soft_dtw": soft},
            )
        )
    )
    (folder / "a" / "run2.json").write_text(
        json.dumps(run(["NVIDIA H200"], "2026-12-24", ["--only", "mjx"], {"mjx": mjx_b}))
    )
    (folder / "a" / "map.json").write_text(json.dumps({"points": [1, 2]}))  # another script's
    (folder / "b.json").write_text(
        json.dumps(
            run(["NVIDIA H100 80GB HBM3"], "2026-12-25", ["--only", "riccati"], {"riccati": riccati}, commit="abc1234")
        )
    )
    md = tmp_path / "BENCHMARKS.md"
    md.write_text(
        "# Benchmarks\n\n<!-- other.cpu:start -->\nCPU figures\n<!-- other.cpu:end -->\n\n"
        "<!-- bench_gpu.gpu:start -->\n**not measured**: no card\n<!-- bench_gpu.gpu:end -->\n"
    )
    return folder, md


def test_load_runs_merges_one_card_and_skips_other_files(runs):
    folder, _ = runs
    got = bench_gpu.load_runs([folder], commit="ded1b8b")
    assert [(r["date"], bench_gpu.card(r)) for r in got] == [("2026-12-24", "H200"), ("2026-12-25", "H100")]
    h200 = got[0]
    assert len(h200["runs"]) == 2
    assert h200["sections"]["mjx"]["closed/4096"]["s"] == 5.0  # the later run's entry
    assert h200["sections"]["mjx"]["bare/4096"]["steps_per_s"] == 8.1e6  # the earlier one's kept


def test_render_writes_each_card_and_drops_the_unrun_section(runs, capsys):
    folder, md = runs
    assert bench_gpu.render([folder], write=True, commit="ded1b8b", path=md) == 0
    text = md.read_text()
    assert "not measured" not in text and "bench_gpu.gpu:start" not in text
    assert "<!-- other.cpu:start -->\nCPU figures\n<!-- other.cpu:end -->" in text
    assert "## GPU benchmarks (bench_gpu.py) [H200, 2026-12-24, ded1b8b]" in text
    assert "Card: NVIDIA H200; 2026-12-24; commit ded1b8b; 2 run(s)" in text
    assert "Card: NVIDIA H100 80GB HBM3; 2026-12-25; commit abc1234; 1 run(s)" in text  # its own
    assert "| 2,000 GB/s |" in text and "| 50.0 TFLOP/s |" in text
    # 4,096 trials, 5.0 s, 8.1 M bare steps/s, 75 % of bare; Riccati 8 ms over an 8 us floor = 1,000x
    assert "| 4,096 | 8.1 M | 5.0 | 50.0 | 819 | 6.10 M | 75% | 100% |" in text
    assert "| 1,024 | 8.000 | 12,800,000 | 0.0080 / 0.0030 | 1,000x |" in text
    # a configured section: its title from the configuration, a blank line, then its table
    assert (
        "### Batched Riccati recursion (jaxtele.core.lqr.riccati vmapped), n=6, m=3, horizon 100\n\n"
        "| problems | ms |" in text
    )
    for name in ("bench_gpu.H200.ded1b8b", "bench_gpu.H100.abc1234", "bench_gpu.soft_dtw_pallas.H200"):
        assert text.count(f"<!-- {name}:start -->") == 1
    bench_gpu.render([folder], write=True, commit="ded1b8b", path=md)  # idempotent
    assert md.read_text() == text


def test_render_new_tables(runs):
    """The float64 check, the per-pair agreement, the compile split and the MJX settings."""
    folder, md = runs
    bench_gpu.render([folder], write=True, commit="ded1b8b", path=md)
    text = md.read_text()
    assert "| 10,000 (3) | ott-jax highest | 5.0e-08 | 4.0e-07 | 5.0e-07 |" in text
    assert "| 10,000 | jaxtele pallas | 1.0e-04 / 2.0e-03 / 3.0e-03 | 1.0e-02 / 4.0e-02 / 5.0e-02 |" in text
    assert "jaxtele pallas value+grad at 10,000 pairs 3.0 / 50.0" in text
    assert "| 4ms | 5 x 4 ms | limit, contact, constraint | 65,536 | 13.0 | 52,000 | 5.0e-02 |" in text
    assert (
        "| 4ms | 65,536 | 20.0 | 45.0 | 196,608 | 90% | 1.000 +- 0.000 | 5.105 +- 0.010 |  | +0.005 +- 0.002 (within) |"
    ) in text
