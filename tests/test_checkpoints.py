"""Checkpoints that never lose work and inputs that are never misread.

Each test reproduces one failure: a run killed (SIGKILL) before its first checkpoint or
while one is written, a damaged step, a resume with another config or seed list, a
directory given relative, with a trailing slash or after a move, a mistyped directory
given to ``load`` / ``evaluate``, an overflow that the NaN guard missed, an infinite
config value.
"""

import dataclasses
import glob
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import warnings

import jax
import numpy as np
import pytest

from mjx_picker import ConfigError, cli, make_env
from mjx_picker.agents.base import LearnerConfig
from mjx_picker.potential import RewardConfig
from mjx_picker.scenes import TargetSpaceConfig
from mjx_picker.training import (CheckpointError, Checkpoints, CheckpointWarning, TrainConfig, TrainingDiverged, load,
                                 load_many, preset, train, train_many)
from mjx_picker.training.driver import _first_nonfinite

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
quiet = lambda row: None  # noqa: E731
stop = lambda row: row["env_steps"] > 0  # noqa: E731  (stops after the first evaluation chunk)


def _config(directory, **fields):
    """SAC on the bandit probe: 16 envs, an evaluation every 10 iterations, 3 evaluations."""
    fields = {"total_steps": 480, "eval_interval": 160, **fields}
    return preset("sac", "probe_bandit", checkpoint_dir=str(directory), **fields)


def _same_rows(a, b):
    """Metrics rows equal, NaN (no update yet) included."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _same_params(a, b):
    for x, y in zip(jax.tree.leaves(a.agent_state), jax.tree.leaves(b.agent_state)):
        np.testing.assert_array_equal(x, y)


# ----- a run killed at the worst moment --------------------------------------------------
_KILL_SCRIPT = """
import json, sys, time
from mjx_picker.training import TrainConfig, checkpoints, train
config, hook, call, flags = TrainConfig.from_dict(json.loads(sys.argv[1])), sys.argv[2], int(sys.argv[3]), sys.argv[4]
original = getattr(checkpoints.Checkpoints, hook)
calls = []

def stall(self, *args, **kwargs):
    calls.append(1)
    if len(calls) == call:
        print("READY", flush=True)
        time.sleep(600)
    return original(self, *args, **kwargs)

setattr(checkpoints.Checkpoints, hook, stall)
train(config, progress_fn=lambda row: None, **json.loads(flags))
print("FINISHED", flush=True)
"""


def _train_killed_at(tmp_path, config, hook: str, call: int, **flags):
    """Runs ``train(config, **flags)`` in a subprocess and SIGKILLs it inside the ``call``-th ``Checkpoints.<hook>``."""
    script = tmp_path / "killed_run.py"
    script.write_text(_KILL_SCRIPT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")])}
    with open(tmp_path / "killed_run.err", "w") as err:
        proc = subprocess.Popen([sys.executable, str(script), json.dumps(config.to_dict()), hook, str(call),
                                 json.dumps(flags)], stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        try:
            lines = []
            while (line := proc.stdout.readline()) and line.strip() != "READY":
                lines.append(line)
            assert line.strip() == "READY", "".join(lines) + (tmp_path / "killed_run.err").read_text()
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
            proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL


def test_starting_again_refuses_a_directory_that_holds_a_run(tmp_path):
    config = _config(tmp_path / "run")
    first = train(config, progress_fn=quiet)
    with pytest.raises(CheckpointError, match=r"already holds a sac run on probe_bandit .*--resume.*--overwrite"):
        train(config, progress_fn=quiet)
    _same_params(first, load(str(tmp_path / "run")))
    assert Checkpoints(str(tmp_path / "run")).steps() == [2, 3]  # the last two are kept


def test_a_run_killed_before_its_first_checkpoint_leaves_the_old_one(tmp_path):
    # Before: starting again deleted the old checkpoints at start-up; a kill before the new
    # run's first checkpoint left the directory empty and a later resume started from scratch.
    config = _config(tmp_path / "run")
    first = train(config, progress_fn=quiet)
    _train_killed_at(tmp_path, dataclasses.replace(config, seed=1), "save", call=1, overwrite=True)
    kept = load(str(tmp_path / "run"))
    assert kept.config.seed == 0 and _same_rows(kept.metrics, first.metrics)
    _same_params(first, kept)
    with pytest.raises(CheckpointError, match=r"seed: 0 in the checkpoint, 1 now"):
        train(dataclasses.replace(config, seed=1), progress_fn=quiet, resume=True)


def test_a_run_killed_while_writing_a_step_resumes_from_the_one_before(tmp_path):
    config = _config(tmp_path / "run")
    # Killed inside the second step's rename: its files are written under a temporary name.
    _train_killed_at(tmp_path, config, "_publish", call=2)
    ckpt = Checkpoints(str(tmp_path / "run"))
    assert ckpt.steps() == [1]
    assert glob.glob(str(tmp_path / "run" / "run-*" / ".tmp-step-000002-*"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", CheckpointWarning)
        resumed = train(config, progress_fn=quiet, resume=True)
    assert len(resumed.metrics) == 1 + config.num_evals  # the initial policy's evaluation first
    assert ckpt.steps() == [2, 3]
    assert not glob.glob(str(tmp_path / "run" / "run-*" / ".tmp-*"))


def test_overwrite_deletes_the_old_run_once_the_new_one_has_a_checkpoint(tmp_path):
    directory = tmp_path / "run"
    train(_config(directory), progress_fn=quiet)
    seen = []

    def first_chunk(row):
        # At step 0 (the initial policy's evaluation, before any checkpoint) the old run alone
        # is there; after the new run's first checkpoint, only now, the old run is gone.
        seen.append(sorted(os.listdir(directory)))
        return row["env_steps"] > 0
    train(_config(directory, seed=7), progress_fn=first_chunk, overwrite=True)
    assert seen == [["run-000001"], ["run-000002"]]
    assert load(str(directory), allow_unfinished=True).config.seed == 7
    with pytest.raises(ConfigError, match="one of them"):
        train(_config(directory), progress_fn=quiet, resume=True, overwrite=True)


def test_cli_train_refuses_a_used_directory_without_resume_or_overwrite(tmp_path, capsys):
    args = ["train", "--algorithm", "sac", "--env", "probe_bandit", "--steps", "160", "--set", "eval_interval=160",
            "--checkpoint-dir", str(tmp_path / "run")]
    assert cli.main(args) == 0
    capsys.readouterr()
    assert cli.main(args) == 2
    err_text = capsys.readouterr().err
    assert err_text.startswith("mjx-picker: error: checkpoint_dir") and "--resume" in err_text
    assert "--overwrite" in err_text and len(err_text.strip().splitlines()) == 1
    assert cli.main(args + ["--resume", "--overwrite"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


# ----- resuming: which run, which config ---------------------------------------------------
def test_resume_refuses_another_config_and_names_the_fields(tmp_path):
    # Before: another num_envs failed inside orbax with a shape error and hundreds of lines
    # of asyncio noise; another algorithm with a tree-structure error.
    config = _config(tmp_path / "run")
    train(config, progress_fn=stop)
    with pytest.raises(CheckpointError) as err:
        train(dataclasses.replace(config, num_envs=32), progress_fn=quiet, resume=True)
    message = str(err.value)
    assert "num_envs: 16 in the checkpoint, 32 now" in message and len(message.splitlines()) == 1
    with pytest.raises(CheckpointError, match=r"algorithm: 'sac' in the checkpoint, 'ddpg' now"):
        train(preset("ddpg", "probe_bandit", total_steps=480, eval_interval=160, checkpoint_dir=config.checkpoint_dir),
              progress_fn=quiet, resume=True)
    with pytest.raises(CheckpointError, match=r"learner\.critic_lr: 0\.001 in the checkpoint, 0\.002 now"):
        train(dataclasses.replace(config, learner=dataclasses.replace(config.learner, critic_lr=2e-3)),
              progress_fn=quiet, resume=True)
    assert Checkpoints(config.checkpoint_dir).steps() == [1]  # nothing was written


def test_train_many_resume_with_another_seed_list_is_refused(tmp_path):
    # Before: resumed with seeds [0, 2] after [0, 1], the result said seed 2 and held seed 1's run.
    config = _config(tmp_path / "many")
    train_many(config, [0, 1], progress_fn=stop)
    with pytest.raises(CheckpointError, match=r"seeds: \[0, 1\] in the checkpoint, \[0, 2\] now"):
        train_many(config, [0, 2], progress_fn=quiet, resume=True)
    with pytest.raises(CheckpointError, match=r"seeds: \[0, 1\] in the checkpoint, none \(a train run\) now"):
        train(config, progress_fn=quiet, resume=True)
    runs = train_many(config, [0, 1], progress_fn=quiet, resume=True)
    assert [r.config.seed for r in runs] == [0, 1] and all(len(r.metrics) == 1 + config.num_evals for r in runs)
    assert [r.config.seed for r in load_many(config.checkpoint_dir)] == [0, 1]


def test_resume_accepts_the_directory_relative_with_a_slash_and_after_a_move(tmp_path, monkeypatch):
    # Before: the path was part of the compared config, so each of these was "a different config".
    monkeypatch.chdir(tmp_path)
    train(_config(tmp_path / "a"), progress_fn=stop)
    second = train(_config("a/"), progress_fn=stop, resume=True)
    assert len(second.metrics) == 3  # step 0 and two chunks
    shutil.move(str(tmp_path / "a"), str(tmp_path / "moved"))
    done = train(_config("./moved"), progress_fn=quiet, resume=True)
    assert len(done.metrics) == 4 and _same_rows(done.metrics[:3], second.metrics)
    _same_params(done, load(str(tmp_path / "moved")))


def test_resume_without_a_checkpoint_says_so(tmp_path, capsys):
    with pytest.raises(ConfigError, match="resume=True needs checkpoint_dir"):
        train(preset("sac", "probe_bandit", total_steps=160), progress_fn=quiet, resume=True)
    assert cli.main(["train", "--algorithm", "sac", "--env", "probe_bandit", "--resume"]) == 2
    assert "--resume needs --checkpoint-dir" in capsys.readouterr().err
    with pytest.warns(CheckpointWarning, match="holds no checkpoint to resume; starting a new run"):
        result = train(_config(tmp_path / "empty", total_steps=160), progress_fn=quiet, resume=True)
    assert len(result.metrics) == 2  # step 0 and the one chunk


# ----- damaged checkpoints --------------------------------------------------------------------
def _flip_a_state_byte(step_dir):
    files = [f for f in glob.glob(os.path.join(step_dir, "state", "**", "*"), recursive=True)
             if os.path.isfile(f) and "d" in os.path.relpath(f, step_dir).split(os.sep)[:-1]]  # orbax's data
    path = max(files, key=os.path.getsize)
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(path, "wb").write(bytes(data))


def _truncate_meta(step_dir):
    path = os.path.join(step_dir, "meta.json")
    text = open(path).read()
    open(path, "w").write(text[:len(text) // 2])


@pytest.mark.parametrize("damage, reason", [(_flip_a_state_byte, "does not match its sha256"),
                                            (_truncate_meta, "meta.json does not match its sha256")])
def test_a_damaged_latest_step_falls_back_to_the_one_before(tmp_path, damage, reason):
    # Before: flipped bytes in a data file restored silently; a truncated JSON failed with a raw error.
    config = _config(tmp_path / "run")
    full = train(config, progress_fn=quiet)
    ckpt = Checkpoints(config.checkpoint_dir)
    damage(ckpt._step_dir(ckpt.current_run(), 3))
    with pytest.warns(CheckpointWarning, match=f"checkpoint step 3 in .* is damaged \\(.*{reason}\\); falling back "
                                               f"to step 2"):
        with pytest.raises(CheckpointError, match=r"unfinished run \(2 of 3 evaluations; its newest step 3 is "
                                                  r"damaged\)"):
            load(config.checkpoint_dir)
    with pytest.warns(CheckpointWarning, match="step 3"):
        resumed = train(config, progress_fn=quiet, resume=True)
    assert _same_rows(resumed.metrics[:3], full.metrics[:3]) and len(resumed.metrics) == 4
    with warnings.catch_warnings():
        warnings.simplefilter("error", CheckpointWarning)
        assert Checkpoints(config.checkpoint_dir).steps() == [2, 3]
        _same_params(resumed, load(config.checkpoint_dir))


def test_a_run_whose_every_step_is_damaged_is_not_started_over(tmp_path):
    config = _config(tmp_path / "run", total_steps=320)
    train(config, progress_fn=quiet)
    ckpt = Checkpoints(config.checkpoint_dir)
    for step in ckpt.steps():
        os.remove(os.path.join(ckpt._step_dir(ckpt.current_run(), step), "SHA256SUMS"))
    with pytest.warns(CheckpointWarning, match="SHA256SUMS is missing"):
        with pytest.raises(CheckpointError, match=r"holds no intact checkpoint: every step of .* \(1, 2\) is damaged"):
            train(config, progress_fn=quiet, resume=True)
    with pytest.warns(CheckpointWarning), pytest.raises(CheckpointError, match="no intact checkpoint"):
        load(config.checkpoint_dir)
    with pytest.raises(CheckpointError, match="already holds"):
        train(config, progress_fn=quiet)


# ----- loading never trains ----------------------------------------------------------------
def test_loading_a_missing_or_empty_directory_is_an_error_naming_it(tmp_path, capsys):
    typo = tmp_path / "typo"
    with pytest.raises(CheckpointError, match=f"checkpoint_dir {typo} does not exist"):
        load(str(typo))
    assert not typo.exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=f"checkpoint_dir {tmp_path / 'empty'} holds no checkpoint"):
        load_many(str(tmp_path / "empty"))
    assert cli.main(["evaluate", "--checkpoint-dir", str(typo), "--queries", "2", "--planners", ""]) == 2
    assert f"--checkpoint-dir {typo}: no such directory" in capsys.readouterr().err
    assert not typo.exists()
    assert cli.main(["evaluate", "--checkpoint-dir", str(tmp_path / "empty"), "--queries", "2", "--planners", ""]) == 2
    assert "holds no checkpoint" in capsys.readouterr().err


# ----- the non-finite guard -----------------------------------------------------------------------
def test_an_overflow_in_the_learner_state_stops_the_run_and_names_it(tmp_path):
    # Before: SAC trained to the end with critic_loss=inf in its history and no TrainingDiverged.
    config = preset("sac", "probe_bandit", env_overrides={"reward_scale": 3e18}, total_steps=3_000,
                    checkpoint_dir=str(tmp_path))
    with pytest.raises(TrainingDiverged) as err:
        train(config, progress_fn=quiet)
    assert any(q.startswith("learner state .critic") for q in err.value.quantities), err.value.quantities
    assert str(err.value).startswith(err.value.quantities[0])
    assert "became NaN or infinite" in str(err.value)


def test_first_nonfinite_finds_the_first_bad_update_over_seeds():
    state_finite = np.ones((2, 4), bool)
    state_finite[1, 2] = False
    losses = {"critic_loss": np.zeros((2, 4)), "actor_loss": np.zeros((2, 4))}
    losses["critic_loss"][0, 3] = np.inf
    losses["actor_loss"][0, 0] = np.nan  # a skipped iteration: not an update
    updated = np.array([[False, True, True, True]] * 2)
    iterations = {"losses": losses, "updated": updated, "state_finite": state_finite}
    assert _first_nonfinite(iterations) == (2, [], True)
    state_finite[1, 2] = True
    assert _first_nonfinite(iterations) == (3, ["critic_loss (inf)"], False)
    losses["critic_loss"][0, 3] = 0.0
    assert _first_nonfinite(iterations) is None


@pytest.mark.parametrize("make, field", [
    (lambda: RewardConfig(k_att=math.inf), "reward.k_att"),
    (lambda: RewardConfig(k_rep=math.inf), "reward.k_rep"),
    (lambda: RewardConfig(repulsion_cap=math.inf), "reward.repulsion_cap"),
    (lambda: make_env("citrus_a", reward={"k_att": math.inf}), "reward.k_att"),
    (lambda: TargetSpaceConfig(center=(0.6, math.inf, 0.75)), r"target_space.center\[1\]"),
    (lambda: make_env("citrus_a", scene={"trunk_xy": (-math.inf, 0.0)}), r"scene.trunk_xy\[0\]"),
    (lambda: LearnerConfig(grad_clip=math.inf), "grad_clip"),
    (lambda: TrainConfig(update_to_data=math.inf), "update_to_data"),
])
def test_infinite_config_values_are_refused_naming_the_field(make, field):
    with pytest.raises(ConfigError, match=f"{field} must be in .*got -?inf"):
        make()


def test_a_checkpoint_written_before_a_field_existed_counts_it_as_its_default():
    from mjx_picker.training.checkpoints import config_differences
    config = TrainConfig(algorithm="sac", env="citrus_a", mode="paper")
    saved = config.to_dict()
    del saved["her_ratio"]                      # fields added to the code after the run was written
    del saved["learner"]["critic_layer_norm"]
    assert config_differences(saved, config.to_dict()) == []
    now = dataclasses.replace(config, her_ratio=0.5, learner=dataclasses.replace(config.learner,
                                                                                   critic_layer_norm=True))
    assert config_differences(saved, now.to_dict()) == [
        "her_ratio: 0.0 in the checkpoint, 0.5 now", "learner.critic_layer_norm: False in the checkpoint, True now"]
