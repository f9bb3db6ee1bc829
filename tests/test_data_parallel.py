"""Data parallelism on a device mesh (``TrainConfig.devices``), proven on 4 CPU devices.

XLA fixes the CPU device count when its backend starts, so the mesh runs happen in one
subprocess started with ``--xla_force_host_platform_device_count=4``; it writes what it
measured as JSON and the tests below check it. The rest of the suite keeps one device.

Tolerance: a sharded run averages its gradients over the devices (``pmean``), which sums
in another order than the one-device mean; with the same random numbers everywhere
(``parallel.draw``), the learner states after a short run agree to 1e-5 absolute
(measured: about 4e-7).
"""

import json
import os
import shutil
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from mjx_picker import ConfigError
from mjx_picker.training import load, preset, train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOLERANCE = 1e-5
SMALL = dict(num_envs=8, batch_size=16, total_steps=384, eval_interval=128, learning_starts=32, buffer_size=1024,
             scene_pool=16, eval_episodes=8, update_to_data=2.0)

_SCRIPT = r"""
import dataclasses, json, shutil, sys
import jax, jax.numpy as jnp, numpy as np
from scipy import stats as sps
from mjx_picker import parallel
from mjx_picker.replay import BufferConfig, importance_weights, make_buffer
from mjx_picker.training import load, preset, train
from mjx_picker.training.loop import make_mesh

small, out_dir = json.loads(sys.argv[1]), sys.argv[2]
out = {"devices": len(jax.devices())}
quiet, stop = (lambda row: None), (lambda row: row["env_steps"] > 0)  # stop: after the first chunk

def leaves(result):
    return [np.asarray(x, np.float64) for x in jax.tree.leaves(result.agent_state)]

def gap(a, b):
    return max(float(np.max(np.abs(x - y))) if x.size else 0.0 for x, y in zip(leaves(a), leaves(b)))

def evals(result):
    return [[m["eval_return"], m["eval_success"]] for m in result.metrics]

# 1. The sharded run equals the one-device run (SAC, LSTM-SAC).
whole = {}
for algorithm, env in (("sac", "probe_bandit"), ("lstm_sac", "probe_memory")):
    config = preset(algorithm, env, **small)
    one = train(config, progress_fn=quiet)
    four = train(dataclasses.replace(config, devices=4), progress_fn=quiet)
    out[algorithm] = {"gap": gap(one, four), "one": evals(one), "four": evals(four)}
    whole[algorithm] = {None: one, 4: four}

# 2. Resume: a sharded run stopped after one evaluation and resumed equals the run
#    uninterrupted; its checkpoint continues on one device, and a one-device checkpoint
#    continues on 4 devices, each equal to the uninterrupted run of that count.
config, whole = preset("sac", "probe_bandit", **small), whole["sac"]
np.savez(f"{out_dir}/one.npz", *leaves(whole[None]))  # for the two-process tests
for first, then in ((4, 4), (4, None), (None, 4)):
    d = f"{out_dir}/run-{first}-{then}"
    train(dataclasses.replace(config, devices=first, checkpoint_dir=d), progress_fn=stop)
    if first is None:
        shutil.copytree(d, f"{out_dir}/one-stopped")  # stopped after one evaluation
    done = train(dataclasses.replace(config, devices=then, checkpoint_dir=d), progress_fn=quiet, resume=True)
    out[f"resume {first} -> {then}"] = {"gap": gap(done, whole[then]), "evaluations": len(done.metrics),
                                       "exact": all(np.array_equal(x, y) for x, y in zip(leaves(done), leaves(whole[then])))}
    out[f"load {first} -> {then}"] = gap(load(d), done)

# 3. Prioritised replay on 4 shards: proportional within each shard, IS weights by hand.
mesh = make_mesh(dataclasses.replace(config, devices=4))
P = jax.sharding.PartitionSpec
shards, n_local, rows, batch = 4, 2, 8, 256
buffer = make_buffer(BufferConfig(capacity=rows, batch_size=batch, prioritized=True, alpha=1.0), parallel.AXIS)
priority = np.random.default_rng(0).uniform(0.1, 2.0, (shards, rows * n_local)).astype(np.float32)
priority[1] *= 5.0  # shard totals differ

def shard_fn(priority, key):
    state = buffer.init({"x": jnp.zeros((n_local,))})
    state = buffer.add(state, {"x": jnp.zeros((rows, n_local))})
    leaf = jnp.arange(rows * n_local)
    state = buffer.set_priorities(state, (leaf // n_local, leaf % n_local), priority[0] - 1e-6)
    sample = buffer.sample(state, key)
    weights = importance_weights(sample.probabilities, 0.5, parallel.AXIS)
    rows_, envs = sample.indices
    return (rows_ * n_local + envs)[None], sample.probabilities[None], weights[None]

fn = jax.jit(jax.shard_map(shard_fn, mesh=mesh, in_specs=(P("data"), P()), out_specs=P("data"), check_vma=False))
counts = np.zeros((shards, rows * n_local))
for i in range(40):
    leaf, prob, weights = map(np.asarray, fn(priority, jax.random.key(i)))
    for k in range(shards):
        np.add.at(counts[k], leaf[k], 1)
    if i == 0:
        expected_p = priority[np.arange(shards)[:, None], leaf] / (shards * priority.sum(1, keepdims=True))
        w = (expected_p / expected_p.min()) ** -0.5
        out["per_probabilities_gap"] = float(np.max(np.abs(prob - expected_p) / expected_p))
        out["per_weights_gap"] = float(np.max(np.abs(weights - w)))
p64 = priority.astype(np.float64)
out["per_chi2_p"] = [float(sps.chisquare(counts[k], counts[k].sum() * p64[k] / p64[k].sum()).pvalue)
                     for k in range(shards)]
out["per_draws_per_shard"] = counts.sum(1).tolist()
out["dir"] = out_dir
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def mesh_runs(tmp_path_factory):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    done = subprocess.run([sys.executable, "-c", _SCRIPT, json.dumps(SMALL), str(tmp_path_factory.mktemp("mesh"))],
                          capture_output=True, text=True, env=env, timeout=1500)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("algorithm", ["sac", "lstm_sac"])
def test_a_run_on_4_devices_equals_the_one_device_run(mesh_runs, algorithm):
    assert mesh_runs["devices"] == 4
    run = mesh_runs[algorithm]
    assert run["gap"] < TOLERANCE, run
    np.testing.assert_allclose(run["four"], run["one"], atol=1e-4)


def test_a_sharded_run_resumes_as_if_never_stopped(mesh_runs):
    same = mesh_runs["resume 4 -> 4"]
    assert same["exact"] and same["evaluations"] == 4, same  # step 0 and three chunks
    assert mesh_runs["load 4 -> 4"] == 0.0


@pytest.mark.parametrize("first, then", [("4", "None"), ("None", "4")])
def test_a_checkpoint_continues_on_another_device_count(mesh_runs, first, then):
    moved = mesh_runs[f"resume {first} -> {then}"]
    assert moved["evaluations"] == 4 and moved["gap"] < TOLERANCE, moved
    assert mesh_runs[f"load {first} -> {then}"] == 0.0


def test_prioritized_replay_on_4_shards_is_proportional_within_each_shard(mesh_runs):
    assert mesh_runs["per_draws_per_shard"] == [40 * 256] * 4  # every shard draws its share
    assert min(mesh_runs["per_chi2_p"]) > 1e-3, mesh_runs["per_chi2_p"]
    # P(i) = p_i / (d * P_k), and w_i = (P(i) / min_j P(j))^-beta over the whole batch.
    assert mesh_runs["per_probabilities_gap"] < 1e-5
    assert mesh_runs["per_weights_gap"] < 1e-5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _two_process_env() -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_two_processes_train_one_run_over_their_devices(mesh_runs):
    # Two local processes of 2 CPU devices each, joined by jax.distributed (gloo), one
    # mesh of 4 devices: the same evaluations as the one-device run.
    port, env = _free_port(), _two_process_env()
    args = [sys.executable, "-m", "mjx_picker.cli", "train", "--algorithm", "sac", "--env", "probe_bandit",
            "--devices", "all", "--coordinator", f"localhost:{port}", "--num-processes", "2"]
    args += [a for k, v in SMALL.items() for a in ("--set", f"{k}={v}")]
    procs = [subprocess.Popen(args + ["--process-id", str(i)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, env=env, cwd=ROOT) for i in (0, 1)]
    outputs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outputs
    expected = f"return {mesh_runs['sac']['one'][-1][0]:.3f}"
    for out in outputs:
        assert [line for line in out.splitlines() if line.startswith("final:")][0].count(expected) == 1, out


_TWO_PROCESS_CHECKPOINTS = r"""
import dataclasses, json, shutil, sys
port, pid, out, small = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
from mjx_picker import parallel
parallel.initialize_distributed(f"localhost:{port}", 2, pid)
import jax, numpy as np
from jax.experimental import multihost_utils
from mjx_picker.training import preset, train

config = preset("sac", "probe_bandit", **small, devices="all")
evaluations = {}

def keep(name, result):  # process 0 writes what both processes trained (the state is replicated)
    if pid == 0:
        np.savez(f"{out}/{name}.npz", *[np.asarray(x) for x in jax.tree.leaves(result.agent_state)])
        evaluations[name] = [[m["eval_return"], m["eval_success"]] for m in result.metrics]

# Stopped after one evaluation (a copy of that checkpoint kept), then resumed to the end.
train(dataclasses.replace(config, checkpoint_dir=f"{out}/two"), progress_fn=lambda row: row["env_steps"] > 0)
multihost_utils.sync_global_devices("copy")
if pid == 0:
    shutil.copytree(f"{out}/two", f"{out}/two-stopped")
multihost_utils.sync_global_devices("copied")
keep("two", train(dataclasses.replace(config, checkpoint_dir=f"{out}/two"), progress_fn=lambda row: None,
                  resume=True))
# A one-device checkpoint stopped after one evaluation, continued on the two processes.
keep("one-to-two", train(dataclasses.replace(config, checkpoint_dir=f"{out}/one-to-two"),
                         progress_fn=lambda row: None, resume=True))
if pid == 0:
    print(json.dumps(evaluations))
"""


def _npz(path):
    with np.load(path) as z:
        return [z[f"arr_{i}"] for i in range(len(z.files))]


def _gap(a, b):
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)))) if np.size(x) else 0.0
               for x, y in zip(a, b, strict=True))


def test_checkpoints_of_two_processes_resume_there_and_on_one_device(mesh_runs, tmp_path):
    # Two processes checkpoint one run into one directory, are stopped after the first
    # evaluation and resume it; a one-device checkpoint continues on the two processes;
    # their checkpoint loads and resumes on one device. Each equals the one-device run.
    one = _npz(os.path.join(mesh_runs["dir"], "one.npz"))
    shutil.copytree(os.path.join(mesh_runs["dir"], "one-stopped"), tmp_path / "one-to-two")
    port, env = _free_port(), _two_process_env()
    procs = [subprocess.Popen([sys.executable, "-c", _TWO_PROCESS_CHECKPOINTS, str(port), str(i), str(tmp_path),
                               json.dumps(SMALL)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=env, cwd=ROOT) for i in (0, 1)]
    outputs = [p.communicate(timeout=900)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[-3000:] for o in outputs]
    evaluations = json.loads(outputs[0].strip().splitlines()[-1])
    for name in ("two", "one-to-two"):
        assert len(evaluations[name]) == 4, evaluations
        np.testing.assert_allclose(evaluations[name], mesh_runs["sac"]["one"], atol=1e-4)
        assert _gap(_npz(tmp_path / f"{name}.npz"), one) < TOLERANCE, name
    # Process 0 alone wrote the step files: no temporary or half-deleted entries are left.
    run_dirs = [n for n in os.listdir(tmp_path / "two") if n.startswith("run-")]
    assert len(run_dirs) == 1 and sorted(os.listdir(tmp_path / "two" / run_dirs[0])) == ["step-000002", "step-000003"]
    loaded = [np.asarray(x) for x in jax.tree.leaves(load(str(tmp_path / "two")).agent_state)]
    assert _gap(loaded, _npz(tmp_path / "two.npz")) == 0.0
    config = preset("sac", "probe_bandit", **SMALL, checkpoint_dir=str(tmp_path / "two-stopped"))
    moved = train(config, progress_fn=lambda row: None, resume=True)
    assert len(moved.metrics) == 4
    assert _gap([np.asarray(x) for x in jax.tree.leaves(moved.agent_state)], one) < TOLERANCE


# ----- bad input (one device is enough) ------------------------------------------------
def test_more_devices_than_exist_is_refused_naming_the_counts():
    config = preset("sac", "probe_bandit", **{**SMALL, "devices": 8})
    with pytest.raises(ConfigError, match=r"devices=8 but only 1 cpu device\(s\) exist"):
        train(config, progress_fn=lambda row: None)


@pytest.mark.parametrize("field, value", [("num_envs", 12), ("batch_size", 20), ("eval_episodes", 6)])
def test_sizes_that_do_not_split_over_the_devices_are_refused(field, value):
    with pytest.raises(ConfigError, match=rf"{field} must be divisible by the number of devices \(8, devices=8\), "
                                          rf"got {value}"):
        preset("sac", "probe_bandit", **{**SMALL, field: value, "devices": 8})


@pytest.mark.parametrize("value", [0, -1, "some", 2.5])
def test_a_bad_devices_value_is_refused(value):
    with pytest.raises(ConfigError, match="devices"):
        preset("sac", "probe_bandit", **{**SMALL, "devices": value})
