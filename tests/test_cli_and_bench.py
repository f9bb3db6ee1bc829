"""The CLI and the throughput benchmark run end to end at the smallest size."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_picker import cli

ROOT = Path(__file__).resolve().parents[1]


def test_cli_help():
    for argv in (["--help"], ["bench", "--help"], ["envs", "--help"], ["train", "--help"]):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 0


def test_cli_envs_lists_registry(capsys):
    assert cli.main(["envs"]) == 0
    out = capsys.readouterr().out
    assert "citrus_a" in out and "grid_ur10_discrete" in out


def test_benchmark_script_writes_json(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "env_throughput.py"), "--envs", "citrus_a",
           "--min-log2", "3", "--max-log2", "4", "--steps", "3", "--repeats", "1", "--out", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=900)
    assert "steps/s" in out.stdout
    result = json.loads((tmp_path / "env_throughput_cpu.json").read_text())
    assert result["device"]["platform"] == "cpu"
    assert {r["num_envs"] for r in result["rows"]} == {8, 16}
    assert all(r["steps_per_second"] > 0 and r["env"] == "citrus_a" for r in result["rows"])
    assert "jax" in result["versions"] and "mujoco_mjx" in result["versions"]


def test_cli_train_runs_and_writes_history(tmp_path, capsys):
    out = tmp_path / "h.json"
    assert cli.main(["train", "--algorithm", "ddpg", "--env", "probe_bandit", "--steps", "1000",
                     "--set", "eval_interval=512", "--out", str(out)]) == 0
    assert "final: eval success" in capsys.readouterr().out
    history = json.loads(out.read_text())
    assert history["config"]["algorithm"] == "ddpg" and len(history["metrics"]) == 2
