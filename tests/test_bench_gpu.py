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
    return {"machine": f"test host; 1 x {devices[0]} (gpu)", "date": date, "tiny": False,
            "devices": devices, "jax": "0", "argv": argv, "elapsed_s": 12.0, "sections": sections,
            **({"commit": commit} if commit else {})}


@pytest.fixture()
def runs(tmp_path):
    floors = {"copy": {"bytes": 8 * 2 ** 28, "s": 1e-3, "GBps": 2000.0},
              "matmul_f32_highest": {"n": 8192, "s": 0.02, "TFLOPs": 50.0},
              "transcendental": {"n": 1, "per_element": 64, "s": 1.0, "Gps": 1000.0}}
    riccati = {"config": {"n": 6, "m": 3, "horizon": 100, "batches": [1024]},
               "1024/sequential": {"first_s": 1.0, "s": 0.008, "steps": 102400, "floor_s": 8e-6,
                                   "floor_terms": {"bytes_s": 8e-6, "flops_s": 3e-6, "transc_s": 0.0}}}
    mjx_a = {"bare/4096": {"steps_per_s": 8.1e6}, "loop": {"control_steps": 750, "substeps": 10},
             "closed/4096": {"skipped": "budget"}}
    mjx_b = {"closed/4096": {"trials": 4096, "first_s": 50.0, "s": 5.0, "trials_per_s": 819.2,
                             "physics_steps_per_s": 6.1e6, "vs_bare": 0.75, "success": 1.0}}
    folder = tmp_path / "runs"
    (folder / "a").mkdir(parents=True)
    (folder / "a" / "run1.json").write_text(json.dumps(run(["NVIDIA H200"], "2026-12-24", ["--budget", "530"],
                                                           {"floors": floors, "riccati": riccati, "mjx": mjx_a})))
    (folder / "a" / "run2.json").write_text(json.dumps(run(["NVIDIA H200"], "2026-12-24", ["--only", "mjx"],
                                                           {"mjx": mjx_b})))
    (folder / "a" / "map.json").write_text(json.dumps({"points": [1, 2]}))      # another script's
    (folder / "b.json").write_text(json.dumps(run(["NVIDIA H100 80GB HBM3"], "2026-12-25", ["--only", "riccati"],
                                                  {"riccati": riccati}, commit="abc1234")))
    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# Benchmarks\n\n<!-- other.cpu:start -->\nCPU figures\n<!-- other.cpu:end -->\n\n"
                  "<!-- bench_gpu.gpu:start -->\n**not measured**: no card\n<!-- bench_gpu.gpu:end -->\n")
    return folder, md


def test_load_runs_merges_one_card_and_skips_other_files(runs):
    folder, _ = runs
    got = bench_gpu.load_runs([folder])
    assert [(r["date"], bench_gpu.card(r)) for r in got] == [("2026-12-24", "H200"), ("2026-12-25", "H100")]
    h200 = got[0]
    assert len(h200["runs"]) == 2
    assert h200["sections"]["mjx"]["closed/4096"]["s"] == 5.0            # the later run's entry
    assert h200["sections"]["mjx"]["bare/4096"]["steps_per_s"] == 8.1e6  # the earlier one's kept


def test_render_writes_each_card_and_drops_the_unrun_section(runs, capsys):
    folder, md = runs
    assert bench_gpu.render([folder], write=True, commit="ded1b8b", path=md) == 0
    text = md.read_text()
    assert "not measured" not in text and "bench_gpu.gpu:start" not in text
    assert "<!-- other.cpu:start -->\nCPU figures\n<!-- other.cpu:end -->" in text
    assert "## GPU benchmarks (bench_gpu.py) [H200, 2026-12-24]" in text
    assert "Card: NVIDIA H200; 2026-12-24; commit ded1b8b; 2 run(s)" in text
    assert "Card: NVIDIA H100 80GB HBM3; 2026-12-25; commit abc1234; 1 run(s)" in text   # its own
    assert "| 2,000 GB/s |" in text and "| 50.0 TFLOP/s |" in text
    # 4,096 trials, 5.0 s, 8.1 M bare steps/s, 75 % of bare; Riccati 8 ms over an 8 us floor = 1,000x
    assert "| 4,096 | 8.1 M | 5.0 | 50.0 | 819 | 6.10 M | 75% | 100% |" in text
    assert "| 1,024 | 8.000 | 12,800,000 | 0.0080 / 0.0030 | 1,000x |" in text
    for name in ("bench_gpu.H200", "bench_gpu.H100", "bench_gpu.soft_dtw_pallas.H200"):
        assert text.count(f"<!-- {name}:start -->") == 1
    bench_gpu.render([folder], write=True, commit="ded1b8b", path=md)   # idempotent
    assert md.read_text() == text
