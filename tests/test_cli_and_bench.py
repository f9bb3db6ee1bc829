"""The CLI and the throughput benchmark run end to end at the smallest size."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mjx_picker import cli

ROOT = Path(__file__).resolve().parents[1]


def test_cli_help():
    for argv in (["--help"], ["bench", "--help"], ["envs", "--help"], ["train", "--help"], ["evaluate", "--help"],
                 ["reproduce", "--help"], ["render", "--help"]):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 0


def test_cli_envs_lists_registry(capsys):
    assert cli.main(["envs"]) == 0
    out = capsys.readouterr().out
    assert "citrus_a" in out and "grid_ur10_discrete" in out


def test_benchmark_script_writes_json(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "env_throughput.py"), "--envs", "citrus_a",
           "--min-log2", "3", "--max-log2", "3", "--steps", "3", "--repeats", "1", "--out", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=900)
    assert "steps/s" in out.stdout
    result = json.loads((tmp_path / "env_throughput_cpu.json").read_text())
    assert result["device"]["platform"] == "cpu"
    assert {r["num_envs"] for r in result["rows"]} == {8}
    assert all(r["steps_per_second"] > 0 and r["env"] == "citrus_a" for r in result["rows"])
    assert "jax" in result["versions"] and "mujoco_mjx" in result["versions"]


def test_trace_cost_times_both_trees_and_refuses_a_folder_that_is_not_one(tmp_path):
    script = str(ROOT / "benchmarks" / "trace_cost.py")
    bad = subprocess.run([sys.executable, script, "--baseline", str(tmp_path), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "is not a source tree of mjx_picker" in bad.stderr
    bad = subprocess.run([sys.executable, script, "--programs", "reset,render", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "--programs must name some of sample_scene,reset,step" in bad.stderr
    cmd = [sys.executable, script, "--envs", "citrus_a", "--no-train", "--rounds", "1", "--baseline", str(ROOT),
           "--programs", "reset,step", "--out", str(tmp_path)]  # the sampler's lowering is the slowest: left out
    subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=900)
    result = json.loads((tmp_path / "trace_cost_cpu.json").read_text())
    keys = {f"citrus_a/{p}/{b}" for p in ("reset", "step") for b in ("first", "second")}
    assert set(result["rounds"]) == {"baseline", "this"}
    assert all(set(r) == keys and min(r.values()) > 0 for rounds in result["rounds"].values() for r in rounds)
    table = (tmp_path / "trace_cost_cpu.md").read_text().splitlines()
    assert table[2].startswith("| measurement | baseline | this tree |") and len(table) == 2 + 2 + len(keys)


def test_cli_train_runs_and_writes_history(tmp_path, capsys):
    out = tmp_path / "h.json"
    config = tmp_path / "c.json"
    config.write_text(json.dumps({"eval_interval": 512, "learner": {"critic_lr": 2e-3}}))
    assert cli.main(["train", "--algorithm", "ddpg", "--env", "probe_bandit", "--steps", "1000",
                     "--config", str(config), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "final: eval success" in printed and "collision" in printed.splitlines()[-7]  # the summary table
    assert "2 evaluations after the initial policy's" in printed.splitlines()[0]
    history = json.loads(out.read_text())
    assert history["config"]["algorithm"] == "ddpg" and len(history["metrics"]) == 3  # step 0 and 2 chunks
    assert history["metrics"][0]["env_steps"] == 0
    assert history["config"]["learner"]["critic_lr"] == 2e-3


def test_cli_evaluate_and_render_at_the_smallest_size(tmp_path, capsys):
    from mjx_picker import planners
    out = tmp_path / "e.json"
    names = "rrt_connect" if planners.available() else ""
    assert cli.main(["evaluate", "--apf", "--queries", "2", "--planners", names, "--time-limit", "0.5",
                     "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "APF" in printed and "s/query" in printed
    methods = [r["method"] for r in json.loads(out.read_text())["results"]]
    assert methods[0] == "APF" and (not names or methods[1:] == ["RRT-Connect", "RRT-Connect (simplified)"])
    frames = tmp_path / "frames"
    assert cli.main(["render", "--apf", "--max-frames", "3", "--backend", "matplotlib", "--out", str(frames)]) == 0
    pngs = sorted(frames.glob("frame_*.png"))
    assert len(pngs) == 3 and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert any(frames.glob("path.*"))
    assert cli.main(["evaluate", "--queries", "2"]) == 2
    assert "give --checkpoint-dir" in capsys.readouterr().err


def test_scene_difficulty_keeps_the_other_envs_of_a_result_with_the_same_settings():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import scene_difficulty as sd

    settings = {"queries": 512, "certify_s": 10.0}
    old = {"settings": settings, "device": "cpu", "versions": {"jax": "x"}, "run_seconds": 5.0,
           "records": [{"env": "a", "method": "m"}, {"env": "b", "method": "m"}],
           "certification": {"a": 1, "b": 2}, "scenes": {"a": 3, "b": 4}}
    new = {"settings": settings, "records": [], "certification": {}, "scenes": {}, "runs": []}
    merged = sd.keep_others(json.loads(json.dumps(old)), new, ["b", "c"])
    assert merged["records"] == [{"env": "a", "method": "m"}]
    assert merged["certification"] == {"a": 1} and merged["scenes"] == {"a": 3}
    assert merged["runs"] == [{"envs": ["a"], "device": "cpu", "versions": {"jax": "x"}, "seconds": 5.0}]
    other = {**new, "settings": {"queries": 32, "certify_s": 10.0}}
    assert sd.keep_others(old, other, ["b"]) is other  # other settings: nothing kept


def test_scene_difficulty_prior_only_refuses_a_missing_result_or_env(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import scene_difficulty as sd

    with pytest.raises(SystemExit, match="no result at"):
        sd.prior_again(tmp_path / "scene_difficulty.json", ["citrus_a"])
    path = tmp_path / "scene_difficulty.json"
    path.write_text(json.dumps({"certification": {"citrus_a": {"candidates": 4, "kept_indices": [0]}},
                                "records": [], "runs": []}))
    with pytest.raises(SystemExit, match=r"no certified set of \['citrus_dense'\]"):
        sd.prior_again(path, ["citrus_a", "citrus_dense"])


def test_learning_table_gives_seed_level_success_and_counts_seeds_that_never_reach_a_threshold():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning

    from mjx_picker import stats

    finals = [0.9, 0.95, 0.4]
    runs = [{"seed": s, "wall_seconds": 100.0, "seeds_trained_together": 3, "auc": a,
             "held_out": {"success_rate": f},
             "to_threshold": {"80%": {"env_steps": st, "seconds": sec}, "90%": {"env_steps": None, "seconds": None}}}
            for s, f, a, st, sec in zip(range(3), finals, (0.5, 0.7, 0.3), (1_000_000, 3_000_000, None),
                                        (20.0, 40.0, None))]
    record = learning.summarize("sac", "citrus_a", "paper", SimpleNamespace(to_dict=dict), runs)
    ci = stats.seed_interval(finals, bounds=(0.0, 1.0))
    assert record["final_success"] == pytest.approx(np.mean(finals))
    assert record["final_success_seed_ci"] == pytest.approx([ci.low, ci.high])
    assert record["to_threshold"]["80%"]["seeds_reaching"] == 2
    assert record["to_threshold"]["80%"]["mean_env_steps_of_those_reaching"] == 2_000_000
    prior = {"algorithm": "apf_prior", "env": "citrus_a", "final_success": 0.99, "held_out": {"path_length_m": 0.35}}
    rows = learning.table([prior, record]).splitlines()
    assert rows[2] == "| APF prior alone, citrus_a | - | 99.0 | - | - | - | - | 0.350 |"
    assert rows[3] == (f"| sac citrus_a paper | 3 | 75.0 [{100 * ci.low:.1f}, {100 * ci.high:.1f}] (90.0 / 95.0 / 40.0) "
                       f"| 2/3, 2.00M, 30 s | 0/3 | 0.500 | 100 (seeds together) | - |")
    for run, length in zip(runs, (0.4, float("nan"), 0.5)):  # a seed that solved nothing has no length
        run["held_out"]["path_length_m"] = length
    assert learning.table([record]).splitlines()[2].endswith("| 100 (seeds together) | 0.450 |")


def test_learning_scores_the_kept_policy_and_with_keep_best_the_last_one_beside_it(monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning

    from mjx_picker.training import TrainResult
    # Stand-ins: a "policy" is a number, scored as its own success rate.
    monkeypatch.setattr(learning.ev, "planner_from_result", lambda r: r.params)
    monkeypatch.setattr(learning.ev, "evaluate", lambda p, env, q, **kw: SimpleNamespace(
        summary={"success_rate": p, "collision_rate": 0.0, "path_length_m": 0.4}))
    curve = [{"env_steps": s, "wall_time": float(s), "eval_success": v, "eval_collision": 0.0}
             for s, v in ((0, 0.0), (10, 0.9), (20, 0.6))]
    agent = SimpleNamespace(policy_params=lambda state: state["actor"], policy=lambda *a: None)
    kept = TrainResult(config=SimpleNamespace(seed=3), params=0.9, agent_state={"actor": 0.6}, policy=None,
                       metrics=curve, agent=agent, best_env_steps=10)
    run = learning._measure(kept, 5.0, 1, None, "citrus_a")
    assert run["held_out"]["success_rate"] == 0.9 and run["policy_env_steps"] == 10
    assert run["held_out_last_policy"]["success_rate"] == 0.6
    record = learning.summarize("sac", "citrus_a", "paper", SimpleNamespace(to_dict=dict), [run])
    assert record["final_success"] == 0.9 and record["final_success_last_policy_per_seed"] == [0.6]
    # The table gives the last policy beside the kept one; the prior's row and a plain cell's get "-".
    prior = {"algorithm": "apf_prior", "env": "citrus_a", "final_success": 0.99, "held_out": {"path_length_m": 0.35}}
    rows = learning.table([prior, record]).splitlines()
    assert "| last policy, where the best was kept: same |" in rows[0] and rows[1] == "|" + "---|" * 9
    assert rows[2] == "| APF prior alone, citrus_a | - | 99.0 | - | - | - | - | - | 0.350 |"
    assert rows[3].startswith("| sac citrus_a paper | 1 | 90.0 [-, -] (90.0) | 60.0 [-, -] (60.0) | 1/1, ")
    plain = learning._measure(dataclasses.replace(kept, best_env_steps=None), 5.0, 1, None, "citrus_a")
    assert plain["policy_env_steps"] == 20 and "held_out_last_policy" not in plain
    plain_record = learning.summarize("sac", "citrus_a", "paper", SimpleNamespace(to_dict=dict), [plain])
    assert "final_success_last_policy" not in plain_record
    assert "last policy" not in learning.table([plain_record])
    assert learning.table([record, plain_record]).splitlines()[3].split(" | ")[3] == "-"


def test_a_learning_cell_cut_off_mid_training_leaves_its_curve_so_far_in_the_result(monkeypatch, tmp_path):
    """The JSON on disk holds a training cell's evaluations as they come (``in_progress``), so
    an outer limit that kills the run keeps the curve; a finished cell's record replaces it."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning

    monkeypatch.setattr(learning, "evaluation_queries", lambda *a: ([None] * 4, None))
    monkeypatch.setattr(learning.ev, "apf_planner", lambda env: None)
    monkeypatch.setattr(learning.ev, "evaluate", lambda *a, **kw: SimpleNamespace(
        summary={"success_rate": 0.5, "collision_rate": 0.0, "path_length_m": 0.4}))
    rows = [{"env_steps": 0, "wall_time": 0.1, "eval_success": 0.0, "eval_collision": 1.0,
             "per_seed": {"eval_success": [0.0, 0.0], "eval_collision": [1.0, 1.0], "q": [1.0, 2.0]}},
            {"env_steps": 512, "wall_time": 0.2, "eval_success": 0.25, "eval_collision": 0.5, "critic_loss": 3.0,
             "per_seed": {"eval_success": [0.5, 0.0], "eval_collision": [0.5, 0.5]}}]

    def cut_off(config, seeds, progress_fn):
        for row in rows:
            progress_fn(row)
        raise KeyboardInterrupt  # what the outer limit's signal does mid-training
    monkeypatch.setattr(learning, "train_many", cut_off)
    with pytest.raises(KeyboardInterrupt):
        learning.main(["--tiny", "--seeds", "2", "--queries", "4", "--cells", "sac:citrus_a:paper:keep_best=true",
                       "--out", str(tmp_path)])
    (path,) = tmp_path.glob("learning_*.json")
    out = json.loads(path.read_text())
    assert [r["algorithm"] for r in out["records"]] == ["apf_prior"]
    cut = out["in_progress"]
    assert cut["cell"] == "sac:citrus_a:paper:keep_best=true" and cut["seeds"] == [0, 1]
    assert cut["config"]["keep_best"] is True
    assert [r["env_steps"] for r in cut["curve"]] == [0, 512]
    assert [r["eval_success"] for r in cut["curve"]] == [0.0, 0.25]
    assert cut["curve"][1]["per_seed"] == {"eval_success": [0.5, 0.0], "eval_collision": [0.5, 0.5]}
    assert all(r["seconds"] >= 0 for r in cut["curve"]) and "critic_loss" not in cut["curve"][1]
    # combined with a finished run, the result names the cell that was cut short
    path.write_text(json.dumps({**out, "tiny": False}))  # as a full-size run (combine refuses --tiny ones)
    again = learning.combine([path], None, tmp_path)
    assert again["combined_from"][0]["cut_short"] == "sac:citrus_a:paper:keep_best=true"
    # one after the other, each row names its seed
    assert learning.progress_row(rows[1], 2.0, seed=3) == {"seed": 3, "env_steps": 512, "seconds": 2.0,
                                                           "eval_success": 0.25, "eval_collision": 0.5,
                                                           "per_seed": rows[1]["per_seed"]}


def test_learning_keeps_every_other_numeric_metric_of_a_run_aligned_with_its_curve():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning

    curve = [{"env_steps": 0, "wall_time": 1.0, "eval_success": 0.0, "eval_collision": 0.0},
             {"env_steps": 10, "wall_time": 2.0, "eval_success": 0.5, "eval_collision": 0.1, "q": np.float32(3.5),
              "critic_loss": 0.25, "train_episodes": 4, "name": "x", "flag": True}]
    assert learning.learner_metrics(curve) == {"critic_loss": [None, 0.25], "q": [None, 3.5], "train_episodes": [None, 4.0]}


def _learning_run(tmp_path, name, card, records, queries=200):
    path = tmp_path / name
    path.write_text(json.dumps({"benchmark": "learning", "device": {"platform": "gpu", "device_kind": card},
                                "versions": {"jax": "x"}, "tiny": False, "queries": queries,
                                "thresholds": [0.8, 0.9], "records": records, "run_seconds": 1.0}))
    return path


def test_learning_combine_keeps_each_records_card_and_an_envs_prior_once(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning

    runs = [{"seed": s, "wall_seconds": 50.0, "seeds_trained_together": 2, "auc": 0.5, "held_out": {"success_rate": f},
             "to_threshold": {"80%": {"env_steps": 100, "seconds": 5.0}, "90%": {"env_steps": None, "seconds": None}},
             "steps": [0, 100], "seconds": [1.0, 5.0], "success": [0.0, f]} for s, f in ((0, 0.8), (1, 1.0))]
    sac = learning.summarize("sac", "citrus_a", "paper", SimpleNamespace(to_dict=dict), runs)
    ddpg = {**sac, "algorithm": "ddpg"}
    dqn = {**sac, "algorithm": "dqn", "env": "grid_ur10"}
    prior = lambda env, x: {"algorithm": "apf_prior", "env": env, "mode": None, "seeds": [],  # noqa: E731
                            "final_success": x, "runs": []}
    a = _learning_run(tmp_path, "a.json", "H100", [prior("citrus_a", 0.99), sac])
    b = _learning_run(tmp_path, "b.json", "H200", [prior("grid_ur10", 0.995), prior("citrus_a", 0.99), dqn, ddpg])
    out = learning.combine([a, b], envs={"citrus_a"})
    assert [(r["algorithm"], r["device"], r["source"]) for r in out["records"]] == [
        ("apf_prior", "H100", "a.json"), ("sac", "H100", "a.json"), ("ddpg", "H200", "b.json")]
    assert [c["file"] for c in out["combined_from"]] == ["a.json", "b.json"] and out["queries"] == 200
    rows = learning.table(out["records"]).splitlines()
    assert rows[0].endswith("| card |") and rows[2].endswith("| - | H100 |") and rows[4].startswith("| ddpg citrus_a paper |")
    assert rows[4].endswith("| H200 |") and " 90.0 [" in rows[4]
    # a prior measured differently on another run stays, with its card
    c = _learning_run(tmp_path, "c.json", "H200", [prior("citrus_a", 0.985)])
    assert [r["final_success"] for r in learning.combine([a, c])["records"] if r["algorithm"] == "apf_prior"] == [0.99, 0.985]
    with pytest.raises(SystemExit, match="differ in 'queries'"):
        learning.combine([a, _learning_run(tmp_path, "d.json", "H200", [], queries=100)])


def test_speed_summary_reads_the_committed_gpu_call_and_checks_each_target():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import speed_summary

    folder = ROOT / "benchmarks" / "results" / "speed_h200"
    records, device = speed_summary.rows(folder)
    assert device["device_kind"] == "NVIDIA H200"
    per = json.loads(next(folder.glob("train_throughput_*_per_ddpg_grid_ur10.json")).read_text())
    ups = {t["algorithm"]: t["updates_per_second"] for t in per["throughput"]}
    by = {r["file"]: r for r in records}
    ratio = ups["ddpg"] / ups["per_ddpg"]  # time per update: the inverse of updates per second
    assert by["train_throughput (per_ddpg_grid_ur10)"]["value"] == f"{ratio:.2f}x"
    assert by["train_throughput (per_ddpg_grid_ur10)"]["met"] == (ratio <= 1.2)
    lat = json.loads(next(folder.glob("planning_latency_*.json")).read_text())
    assert by["planning_latency"]["met"] == (np.median(lat["rows"]["early"]["latency_s_per_query"]) <= 2e-3)
    env = [r for r in records if r["file"].startswith("env_throughput")]
    assert len(env) == 3 and not any(r["met"] for r in env)  # 1.5e8-1.8e8 against 3e8
    assert (folder / "speed_summary_nvidia_h200.md").read_text() == speed_summary.table(records, device)


def test_speed_summary_gives_the_env_profile_as_the_share_of_the_step_in_kinematics_and_clearance(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import speed_summary

    device = {"platform": "gpu", "device_kind": "NVIDIA H200", "device_count": 1}
    rows = [{"env": "citrus_a", "num_envs": 2 ** 20, "steps_per_second": 2e8}]
    profile = {"env": "citrus_a", "num_envs": 2 ** 20, "full_step": 2e8, "kinematics": 1e9,
               "kinematics+clearance": 2.5e8}
    path = tmp_path / "env_throughput_nvidia_h200_2e20.json"
    path.write_text(json.dumps({"device": device, "rows": rows, "profile": profile}))
    records, _ = speed_summary.rows(tmp_path)
    (prof,) = [r for r in records if r["file"] == "env_throughput (2e20, profile)"]
    assert prof["value"] == "0.80" and prof["met"] is None  # 1 / 2.5e8 of the 1 / 2e8 a step takes
    assert "kinematics alone 1e+09/s, with the clearance 2.5e+08/s, the full step 2e+08/s" in prof["figure"]
    path.write_text(json.dumps({"device": device, "rows": rows, "profile": None}))
    assert [r["file"] for r in speed_summary.rows(tmp_path)[0]] == ["env_throughput (2e20)"]


def test_speed_summary_puts_each_hard_tier_beside_its_tree_and_an_option_beside_its_tier():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import speed_summary

    folder = ROOT / "benchmarks" / "results" / "speed_h100"
    records, device = speed_summary.rows(folder)
    assert device["device_kind"] == "NVIDIA H100 80GB HBM3"
    rate = {r["env"]: r["steps_per_second"]
            for r in json.loads(next(folder.glob("env_throughput_*_hard_tiers.json")).read_text())["rows"]}
    hard = {r["figure"].split(",")[1].strip(): r for r in records if r["file"] == "env_throughput (hard_tiers)"}
    assert set(hard) == {"citrus_dense over citrus_a", "grid_ur10_dense over grid_ur10",
                         "citrus_dense@obs_rays=16 over citrus_dense"}
    for pair, r in hard.items():
        tier, base = pair.split(" over ")
        assert r["value"] == f"{rate[tier] / rate[base]:.2f}x"
        assert r["met"] == (None if "@" in tier else rate[tier] / rate[base] >= 0.5)
    (parts,) = [r for r in records if r["file"] == "sumtree (per_parts)"]
    assert parts["met"] is None and parts["target"] == "-"
    assert (folder / "speed_summary_nvidia_h100_80gb_hbm3.md").read_text() == speed_summary.table(records, device)


@pytest.mark.parametrize("combined, envs", [("paper_a_gpu/learning_paper_a.json", {"citrus_a"}),
                                            ("paper_a_gpu/learning_paper_a_trees.json", {"citrus_b", "citrus_c"}),
                                            ("paper_a_gpu/learning_normalised.json", None),
                                            ("residual_gpu/learning_residual.json", {"citrus_a", "citrus_b", "citrus_c"}),
                                            ("paper_b_gpu/learning_paper_b.json", {"grid_ur10"}),
                                            ("hard_gpu/learning_hard.json", {"citrus_dense"})])
def test_the_committed_combined_learning_results_are_their_runs_records(combined, envs):
    """A combined result holds exactly the records of the committed runs it names, so its
    table (which the README copies) has no row that no run measured."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning

    results = ROOT / "benchmarks" / "results"
    out = json.loads((results / combined).read_text())
    folder = (results / combined).parent
    again = learning.combine([folder / c["file"] for c in out["combined_from"]], envs, folder)
    assert json.loads(json.dumps(again["records"])) == out["records"]
    assert (results / combined).with_suffix(".md").read_text() == learning.table(out["records"])


def test_sumtree_parts_time_a_draw_that_leaves_priorities_alone_and_a_write_that_keeps_sums(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import jax
    import sumtree

    from mjx_picker.replay import sum_tree

    fn, state = sumtree.ours_sample(64, 16, 3)
    after, _ = fn((state, jax.random.key(0)))
    assert np.array_equal(np.asarray(sum_tree.leaves(after)), np.ones(64)) and float(after.nodes[0]) > 0
    fn, state = sumtree.ours_update(64, 16, 3)
    after, _ = fn((state, jax.random.key(1)))
    leaves = np.asarray(sum_tree.leaves(after))
    assert (leaves != 1.0).any() and float(sum_tree.total(after)) == pytest.approx(leaves.sum(), rel=1e-6)
    sumtree.main(["--min-log2", "6", "--max-log2", "6", "--batches", "16", "--iters", "2", "--repeats", "1",
                  "--parts", "--suffix", "_parts", "--out", str(tmp_path)])
    (row,) = json.loads(next(tmp_path.glob("sumtree_*_parts.json")).read_text())["rows"]
    assert row["capacity"] == 64 and row["batch"] == 16
    assert all(row[k] > 0 for k in ("ours_us_per_round", "ours_sample_us_per_round", "ours_update_us_per_round"))


def test_exploring_the_prior_with_no_noise_plans_what_the_prior_does_and_noise_differs_per_draw():
    """benchmarks/exploration.py: scale 0 is the APF prior itself (``evaluate`` of
    ``apf_planner`` is the reference), each draw of a query gets its own noise, and the
    uniform policy ignores the prior."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import exploration
    import jax
    import jax.numpy as jnp

    from mjx_picker import evaluate as ev

    # (query 2 of this set hovers out of reach for the whole episode, along which the float32
    # rounding of two programs grows until it can decide success; the first two arrive within
    # 18 steps)
    q = ev.make_queries("citrus_a", 2, seed=0)
    twice = exploration.repeated(q, 2)
    np.testing.assert_array_equal(twice.scenes.target[2:4], np.repeat(q.scenes.target[1:2], 2, 0))
    prior = ev.evaluate(ev.apf_planner("citrus_a"), "citrus_a", twice, timed=False, keep_paths=True)
    still = ev.evaluate(exploration.exploring_planner("citrus_a", 0.0), "citrus_a", twice, timed=False,
                        keep_paths=True)
    np.testing.assert_array_equal(still.per_query["success"], prior.per_query["success"])
    for a, b in zip(still.paths, prior.paths):  # float32 rounding of two programs grows along a path
        np.testing.assert_allclose(a[:10], b[:10], atol=1e-5)
    noisy = ev.evaluate(exploration.exploring_planner("citrus_a", 0.5), "citrus_a", exploration.repeated(q, 2),
                        timed=False, keep_paths=True)
    first, second = noisy.paths[0], noisy.paths[1]  # query 0, two draws
    n = min(len(first), len(second))
    assert n > 1 and np.allclose(first[0], second[0]) and not np.allclose(first[1:n], second[1:n])
    assert not np.allclose(first[1], prior.paths[0][1])
    # the same draws again: the same paths (the noise is seeded)
    again = ev.evaluate(exploration.exploring_planner("citrus_a", 0.5), "citrus_a", exploration.repeated(q, 2),
                        timed=False, keep_paths=True)
    np.testing.assert_array_equal(again.paths[0], first)
    record = exploration.measure("citrus_a", q, exploration.exploring_planner("citrus_a", 0.0), 2)
    assert record["episode_success"] == pytest.approx(prior.summary["success_rate"])
    assert record["queries_solved_by_a_draw"] == pytest.approx(prior.summary["success_rate"])
    assert record["queries"] == 2 and record["draws"] == 2
    # uniform actions move every joint by about half a step on average, whatever the prior says;
    # a steady push is drawn at an episode's first step and kept after it
    apply, carry = exploration._apply(6), exploration._carry(1, 6)(512)
    obs, first = jnp.full((512, 10), 0.25), jnp.ones(512, bool)
    box = apply(tuple(map(jnp.float32, (0.0, 1.0, 0.0))), carry, jnp.full((512, 10), 7.0), first)[0]
    assert float(jnp.abs(box).max()) <= 1.0 and abs(float(jnp.abs(box).mean()) - 0.5) < 0.02
    steady = tuple(map(jnp.float32, (0.1, 0.0, 1.0)))
    a0, carry1 = apply(steady, carry, obs, first)
    a1, _ = apply(steady, carry1, obs, ~first)
    np.testing.assert_allclose(a1, a0, atol=1e-6)
    assert 0.05 < float(jnp.std(a0)) < 0.15 and abs(float(jnp.mean(a0)) - 0.25) < 0.02
    a2, _ = apply(steady, carry1, obs, first)  # a new episode draws again
    assert not np.allclose(a2, a0)
