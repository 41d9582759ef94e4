"""`make bench` (experiments.bench): each benchmark writes under runs/bench/ unless told."""

import sys
import types
from pathlib import Path

import pytest

from experiments import bench
from experiments.bench import __main__ as suite


def test_the_results_go_under_runs_bench_by_default(monkeypatch):
    calls = {}
    for name in suite.BENCHES:
        module = types.SimpleNamespace(main=lambda argv, name=name: calls.setdefault(name, argv))
        monkeypatch.setitem(sys.modules, f"{bench.__name__}.{name}", module)
    suite.main(["--only", "canvas,sac"])
    assert calls == {"canvas": ["--out", "runs/bench/bench_canvas.json"],
                     "sac": ["--out", "runs/bench/bench_sac.json", "--quick"]}
    calls.clear()
    suite.main(["--only", "rollout", "--full", "--out", "experiments/results"])
    assert calls == {"rollout": ["--out", str(Path("experiments/results/bench_rollout.json"))]}


def test_an_unknown_benchmark_is_refused(capsys):
    with pytest.raises(SystemExit) as stop:
        suite.main(["--only", "canvas,painter"])
    assert stop.value.code == 2 and "painter" in capsys.readouterr().err
