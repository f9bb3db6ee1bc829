"""The reproduction scripts end to end at their smallest size, and their pieces."""

import mjx_picker  # noqa: F401

import json
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from mjx_picker import ConfigError, planners, stats
from mjx_picker import reproduce as rp
from mjx_picker.reproduce import analysis
from mjx_picker.reproduce import runner
from mjx_picker.reproduce.runner import APF_PRIOR, learn, train_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

TINY = ["--quick", "--steps", "2000", "--eval-interval", "1000", "--queries", "4", "--num-envs", "16",
        "--set", "learning_starts=256", "--set", "scene_pool=32", "--set", "eval_episodes=8"]


def is_png(path) -> bool:
    with open(path, "rb") as f:
        head = f.read(24)
    return head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24])[0] > 0


def curve(values, interval=50_000):
    return [{"env_steps": interval * (i + 1), "eval_success": v, "eval_collision": 0.0, "wall_time": float(i)}
            for i, v in enumerate(values)]


def fake_cell(env, method, seed, success, *, config=None, curve_values=None, planner=None, path=0.4):
    """A finished cell as the runner writes it, with made-up per-query values."""
    success = [bool(x) for x in success]
    n = len(success)
    rng = np.random.default_rng(zlib.crc32(f"{env}/{method}/{seed}".encode()))
    per_query = {"success": success, "found": [True] * n, "collision": [False] * n,
                 "path_length_m": (path + 0.05 * rng.random(n)).tolist(), "joint_path_length": rng.random(n).tolist(),
                 "final_offset_m": (0.02 * rng.random(n)).tolist(), "planning_time_s": [1e-4] * n,
                 "min_clearance_m": [0.1] * n, "waypoints": [10] * n}
    cell = {"env": env, "method": method, "seed": seed, "device": "test device", "per_query": per_query,
            "summary": {"success_rate": float(np.mean(success)), "latency_s": 0.01},
            "curve": curve(curve_values) if curve_values is not None else None}
    if config is not None:
        cell["config"] = config
    if planner is not None:
        cell["planner"] = planner
    return cell


def rates(k, n=200):
    return [True] * k + [False] * (n - k)


def test_rows_are_means_over_seeds_with_seed_intervals():
    # The issue's example: seeds at 80.5 / 56.5 / 98.0 % on the same 200 queries.
    residual = {"env_overrides": {"reward": {"apf": "reward+prior"}}}
    cells = [fake_cell("citrus_a", "LSTM-DDPG", s, rates(k), config=residual) for s, k in enumerate((161, 113, 196))]
    row = rp.summarize_cells(cells)
    assert row["seeds"] == [0, 1, 2] and row["runs"] == 3 and row["mode"] == "residual"
    assert row["seed_success_rates"] == [0.805, 0.565, 0.98]
    assert row["success_rate"] == pytest.approx(0.78333, abs=1e-5)
    ref = stats.seed_interval([0.805, 0.565, 0.98], bounds=(0, 1))
    assert row["success_rate_seed_ci"] == [pytest.approx(ref.low), 1.0]
    # The pooled Wilson interval (600 "independent" trials) is kept beside it, labelled.
    assert row["success_rate_pooled_ci"] == [pytest.approx(x) for x in stats.wilson(470, 600)]
    assert row["success_rate_pooled_ci"][0] > 0.74 > row["success_rate_seed_ci"][0] + 0.4
    # One run (a planner): no seeds, no seed interval, mode null.
    plan = rp.summarize_cells([fake_cell("citrus_a", "RRT", None, rates(199))])
    assert plan["seeds"] == [] and plan["mode"] is None and all(np.isnan(plan["success_rate_seed_ci"]))


def test_cell_mode():
    assert analysis.cell_mode({"config": {"mode": "paper", "env_overrides": {"reward": {"apf": "reward+prior"}}}}) \
        == "paper"
    assert analysis.cell_mode({"config": {"env_overrides": {"mode": "residual"}}}) == "residual"
    assert analysis.cell_mode({"config": {"env_overrides": {"reward": {"apf": "reward+prior"}}}}) == "residual"
    assert analysis.cell_mode({"config": {"env_overrides": {"observe_prior": True}}}) is None
    assert analysis.cell_mode({"config": None}) is None and analysis.cell_mode({}) is None


def test_convergence_counts_censored_seeds_and_reports_auc():
    cells = [fake_cell("grid_ur10", "DDPG", 0, rates(5, 10), curve_values=[0.1, 0.85, 0.95, 0.9]),
             fake_cell("grid_ur10", "DDPG", 1, rates(5, 10), curve_values=[0.1, 0.5, 0.82, 0.88])]
    c = rp.convergence({"DDPG": cells, "RRT": [fake_cell("grid_ur10", "RRT", None, rates(5, 10))]})
    assert list(c) == ["DDPG"]  # planners have no curve
    d = c["DDPG"]
    assert d["steps_to_80pct_success"] == [100_000, 150_000] and d["seeds_reaching_80pct"] == 2
    assert d["steps_to_90pct_success"] == [150_000, None] and d["seeds_reaching_90pct"] == 1
    assert d["reach_90pct"] == "1/2 seeds reach 90 %"
    # Restricted mean: the censored seed counts at its last evaluation (200k).
    assert d["restricted_mean_steps_to_90pct_success"] == pytest.approx(175_000)
    auc0 = stats.area_under_curve([50_000, 100_000, 150_000, 200_000], [0.1, 0.85, 0.95, 0.9])
    assert d["auc_per_seed"][0] == pytest.approx(auc0) and d["auc"] == pytest.approx(np.mean(d["auc_per_seed"]))


def test_paper_values_are_kept_as_data():
    table = rp.paper_a_table()
    assert len(table) == 18 and table[("A", "LSTM-SAC")] == {"planning_time_s": 0.03, "path_length_m": 0.721,
                                                            "success_rate": 0.96}


def test_bad_reproduce_configs():
    with pytest.raises(ConfigError, match="planners"):
        rp.ReproduceConfig(planners=("prm",))
    with pytest.raises(ConfigError, match="seeds"):
        rp.ReproduceConfig(seeds=0)
    with pytest.raises(ConfigError, match="algorithms"):
        rp.ReproduceConfig(algorithms=("ppo",))
    with pytest.raises(ConfigError, match="'ppo'"):
        rp.ReproduceConfig(ablation_algorithm="ppo")
    with pytest.raises(ConfigError, match="unknown environment 'citrus_z'.*citrus_a"):
        rp.ReproduceConfig(envs=("citrus_z",))
    with pytest.raises(ConfigError, match="certify_time_limit_s"):
        rp.ReproduceConfig(certify_time_limit_s=0.0)
    with pytest.raises(ConfigError, match="certified_dir: 'no/such/folder' is not a folder"):
        rp.ReproduceConfig(certified_dir="no/such/folder")
    import reproduce_paper_a
    with pytest.raises(ConfigError, match="seeds must be in"):
        reproduce_paper_a.main(["--seeds", "0"])
    with pytest.raises(ConfigError, match="unknown environment"):
        reproduce_paper_a.main(["--envs", "citrus_a,orchard"])


def write_queries(cells_dir, env, num, **meta):
    """A query file with its metadata and one array (what the folder checks read)."""
    cells_dir.mkdir(parents=True, exist_ok=True)
    m = {"env": env, "seed": 0, "env_overrides": {}, "fields": [".start_q", ".target"], **meta}
    np.savez_compressed(cells_dir / f"queries_{env}.npz", meta=np.array(json.dumps(m)),
                        leaf0=np.zeros((num, 6)), leaf1=np.zeros((num, 3)))


def test_a_results_folder_of_another_config_is_refused(tmp_path):
    cells = rp.Cells(tmp_path / "cells")
    write_queries(cells.dir, "citrus_a", 200)
    cells.check_queries("citrus_a", 200)  # the same: fine
    with pytest.raises(ConfigError, match="queries: 200 in the folder vs 16 in this run"):
        cells.check_queries("citrus_a", 16)
    with pytest.raises(ConfigError, match="queries: 200 in the folder vs 16"):
        cells.queries("citrus_a", 16)  # never silently redrawn over the old set
    write_queries(cells.dir, "citrus_a", 200, seed=3, env_overrides={"max_steps": 50})
    with pytest.raises(ConfigError, match="query seed: 3.*max_steps"):
        cells.check_queries("citrus_a", 200)
    with pytest.raises(ConfigError, match="missing"):
        cells.check_queries("citrus_b", 200, must_exist=True)
    # A learner cell trained with other settings names the fields that differ.
    cfg = rp.ReproduceConfig(envs=("citrus_a",), algorithms=("sac",), planners=(), ablation=False, seeds=1,
                             queries=4)
    config = train_config(cfg, "sac", "citrus_a").to_dict()
    other = {**config, "total_steps": 5_000, "learner": {**config["learner"], "critic_lr": 1.0}}
    cells.put("citrus_a", "SAC", 0, fake_cell("citrus_a", "SAC", 0, rates(3, 4), config=other, curve_values=[0.5]))
    with pytest.raises(ConfigError, match=r"learner.critic_lr: 1.0 in the folder.*total_steps: 5000 in the folder"):
        learn(cfg, cells, "citrus_a", "sac", "SAC", None, print)
    # ... and one on another number of queries.
    cells.put("citrus_a", "SAC", 0, fake_cell("citrus_a", "SAC", 0, rates(3, 5), config=config, curve_values=[0.5]))
    with pytest.raises(ConfigError, match="queries: 5 in the folder vs 4 in this run"):
        learn(cfg, cells, "citrus_a", "sac", "SAC", None, print)
    # A field the cell does not record (added to the code later) is not held against it.
    legacy = {k: v for k, v in config.items() if k != "per"}
    assert rp.cells.config_differences(legacy, config) == []
    # OMPL cells that record their settings are checked too.
    cell = fake_cell("citrus_a", "RRT", None, rates(4, 4), planner={"algorithm": "rrt", "time_limit_s": 1.0})
    assert rp.cells.cell_differences(cell, env="citrus_a", num_queries=4,
                                     planner={"algorithm": "rrt", "time_limit_s": 10.0}) == \
        ["planner time_limit_s: 1.0 in the folder vs 10.0 in this run"]


CERTIFIED = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "certified"


def test_a_hard_tier_plays_on_its_certified_queries(tmp_path):
    # The committed set of 200 candidates is copied in, not certified again.
    cells = rp.Cells(tmp_path / "cells", certify_time_limit_s=10.0, certified_source=CERTIFIED)
    assert cells.query_set_differences("citrus_dense", 200) is None
    q = cells.queries("citrus_dense", 200)
    source = CERTIFIED / "citrus_dense_seed0_200.npz"
    assert cells.query_path("citrus_dense").read_bytes() == source.read_bytes()
    kept = len(planners.load_certified(str(source)).kept)
    assert len(q) == kept == cells.query_count("citrus_dense", 200) < 200
    assert cells.query_summary("citrus_dense", 200) == {"queries": kept, "certified": True, "candidates": 200,
                                                       "kept": kept, "time_limit_s": 10.0, "resolution": 0.05}
    # Another candidate count or certificate budget is refused by name.
    with pytest.raises(ConfigError, match="candidates: 200 in queries_citrus_dense.npz vs 100 wanted"):
        cells.check_queries("citrus_dense", 100)
    with pytest.raises(ConfigError, match="time_limit_s: 10.0 in queries_citrus_dense.npz vs 1.0 wanted"):
        rp.Cells(cells.dir, certify_time_limit_s=1.0).check_queries("citrus_dense", 200)
    # A cell holds one outcome per certified query, not per candidate.
    cells.put("citrus_dense", APF_PRIOR, None, fake_cell("citrus_dense", APF_PRIOR, None, rates(3, kept)))
    assert cells.checked("citrus_dense", APF_PRIOR, None, 200) is not None
    cells.put("citrus_dense", APF_PRIOR, None, fake_cell("citrus_dense", APF_PRIOR, None, rates(3, 200)))
    with pytest.raises(ConfigError, match=f"queries: 200 in the folder vs {kept} in this run"):
        cells.checked("citrus_dense", APF_PRIOR, None, 200)
    cfg = rp.ReproduceConfig(envs=("citrus_dense",), queries=200)
    assert f"citrus_dense {kept} of 200 (10 s)" in rp.render.queries_text(cfg, {"citrus_dense": cells.query_summary(
        "citrus_dense", 200)})


def fake_paper_a_folder(out, cfg, env="citrus_a", queries=40):
    """Finished cells of LSTM-SAC, SAC (cfg.seeds seeds, in cfg.mode and, for
    cfg.residual_algorithms, in residual mode) and RRT-Connect on ``env``."""
    cells = rp.Cells(out / "paper_a_table2_cells")
    write_queries(cells.dir, env, queries)
    rng = np.random.default_rng(0)
    runs = [(cfg, a, rp.METHOD_NAMES[a]) for a in ("lstm_sac", "sac")]
    runs += [(runner.residual_config(cfg), a, rp.residual_method(a)) for a in cfg.residual_algorithms]
    for run_cfg, algorithm, name in runs:
        p, rise = (0.95, [0.2, 0.9, 0.95, 0.97]) if algorithm == "lstm_sac" else (0.6, [0.1, 0.3, 0.85, 0.7])
        config = train_config(run_cfg, algorithm, env).to_dict()
        for seed in range(cfg.seeds):
            cells.put(env, name, seed, fake_cell(env, name, seed, rng.random(queries) < p, config=config,
                                                 curve_values=rise, path=0.4 if algorithm == "lstm_sac" else 0.6))
    for name in ("RRT-Connect", "RRT-Connect (simplified)"):
        cells.put(env, name, None, fake_cell(env, name, None, rates(queries - 1, queries), path=2.0))
    cells.put(env, APF_PRIOR, None, fake_cell(env, APF_PRIOR, None, rates(queries - 8, queries), path=0.35))
    return cells


def test_analysis_only_rebuilds_the_tables_from_cells(tmp_path):
    import reproduce_paper_a
    args = ["--envs", "citrus_a", "--algorithms", "lstm_sac,sac", "--planners", "rrt_connect", "--no-ablation",
            "--seeds", "3", "--queries", "40", "--analysis-only", "--out", str(tmp_path)]
    cfg = rp.ReproduceConfig(envs=("citrus_a",), algorithms=("lstm_sac", "sac"), planners=("rrt_connect",),
                             ablation=False, seeds=3, queries=40)
    fake_paper_a_folder(tmp_path, cfg)
    assert reproduce_paper_a.main(args) == 0
    out = json.loads((tmp_path / "paper_a_table2.json").read_text())  # strict JSON: no NaN
    assert out["settings"]["analysis_only"]
    rows = {r["method"]: r for r in out["rows"]}
    lstm, rrt = rows["LSTM-SAC"], rows["RRT-Connect"]
    assert lstm["seeds"] == [0, 1, 2] and len(lstm["seed_success_rates"]) == 3 and lstm["mode"] == "paper"
    # The residual rows stand beside the paper-mode ones, each labelled with its mode.
    assert [r["method"] for r in out["rows"]][:4] == ["LSTM-SAC", "SAC", "LSTM-SAC (residual)", "SAC (residual)"]
    assert {rows["SAC (residual)"]["mode"], rows["LSTM-SAC (residual)"]["mode"]} == {"residual"}
    assert lstm["success_rate"] == pytest.approx(np.mean(lstm["seed_success_rates"]))
    assert lstm["success_rate_seed_ci"][0] <= lstm["success_rate"] <= lstm["success_rate_seed_ci"][1]
    assert len(lstm["success_rate_pooled_ci"]) == 2
    assert rrt["seeds"] == [] and rrt["success_rate_seed_ci"] == [None, None] and rrt["mode"] is None
    conv = out["convergence"]["citrus_a"]["SAC"]
    assert conv["steps_to_80pct_success"] == [150_000] * 3 and conv["seeds_reaching_90pct"] == 0
    claims = {c["claim"]: c for c in out["claims"]}
    for text in ("LSTM-SAC converges faster than SAC", "LSTM-SAC succeeds more often than SAC",
                 "LSTM-SAC plans shorter paths than RRT-Connect",
                 "LSTM-SAC succeeds more often than RRT-Connect (simplified)",
                 "LSTM-SAC plans shorter paths than RRT-Connect (simplified)"):
        c = claims[text]
        assert c["verdict"] in stats.VERDICTS and {"value", "ci", "env", "unit"} <= set(c)
    assert claims["LSTM-SAC plans shorter paths than RRT-Connect"]["verdict"] == "reproduced"  # 0.4 m vs 2 m
    assert claims["LSTM-SAC succeeds more often than SAC"]["verdict"] == "reproduced"  # 95 % vs 60 %
    md = (tmp_path / "paper_a_table2.md").read_text()
    assert "rebuilt from the finished cells" in md and "pooled Wilson" in md and "**reproduced**" in md
    assert " / ".join(f"{100 * v:.1f}" for v in lstm["seed_success_rates"]) in md
    assert "seeds reaching 90 %" in md and "0/3" in md
    header = (tmp_path / "paper_a_table2.csv").read_text().splitlines()[0].split(",")
    assert {"mode", "success_rate_seed_ci_low", "success_rate_pooled_ci_high", "seed_success_rates"} <= set(header)
    assert is_png(tmp_path / "paper_a_table2_curves.png")
    # A missing cell is named, not made.
    (tmp_path / "paper_a_table2_cells" / "citrus_a__sac__seed2.json").unlink()
    with pytest.raises(ConfigError, match=r"lacks citrus_a / SAC seeds \[2\]"):
        reproduce_paper_a.main(args)
    # More seeds than the folder holds is the same thing.
    with pytest.raises(ConfigError, match=r"lacks citrus_a / LSTM-SAC seeds \[3\]"):
        reproduce_paper_a.main([a if a != "3" else "4" for a in args])


def test_work_units_cover_everything_once_and_balance():
    cfg = rp.ReproduceConfig(jobs=3)
    units = rp.work_units(cfg)
    # 3 envs x 4 learners in paper mode, 3 envs x LSTM-SAC and SAC in residual mode, 3 envs x 2
    # planners, the APF prior alone on every env, 2 ablation variants of their own (the other
    # two are the table's SAC and SAC (residual) runs on citrus_a).
    assert len(units) == 12 + 6 + 6 + 3 + 2 == len(set(units))
    assert ("citrus_b", "residual", "lstm_sac") in units
    assert {u[2] for u in units if u[1] == "ablation"} == {"apf off", "apf reward, prior observed"}
    assert {u[0] for u in units if u[1] == "apf"} == {"citrus_a", "citrus_b", "citrus_c"}
    assert ("citrus_a", "learn", "sac") in units and ("citrus_c", "plan", "rrt") in units
    shares = rp.split_units(units, 3)
    assert sorted(u for s in shares for u in s) == sorted(units)
    loads = [sum(rp.unit_cost(u) for u in s) for s in shares]
    assert max(loads) - min(loads) <= max(rp.unit_cost(u) for u in units)
    # An ablation algorithm the table does not train is trained once, under its table name.
    units = rp.work_units(rp.ReproduceConfig(algorithms=("lstm_sac",), planners=(), residual_algorithms=()))
    assert ("citrus_a", "learn", "sac") in units and sum(u[1] == "learn" for u in units) == 4
    assert [u for u in units if u[1] == "residual"] == [("citrus_a", "residual", "sac")]
    # In residual mode the table's own run is the residual variant, and paper mode's is a run of its own.
    units = rp.work_units(rp.ReproduceConfig(mode="residual", residual_algorithms=(), planners=()))
    assert {u[2] for u in units if u[1] == "ablation"} == {"apf off", "apf reward", "apf reward, prior observed"}
    assert not any(u[1] == "residual" for u in units)
    with pytest.raises(ConfigError, match="jobs"):
        rp.ReproduceConfig(jobs=0)
    with pytest.raises(ConfigError, match="residual_algorithms: rows in residual mode beside a paper-mode table"):
        rp.ReproduceConfig(mode="residual")  # the default residual rows, beside a residual table
    with pytest.raises(ConfigError, match="residual_algorithms: unknown algorithm 'td3'"):
        rp.ReproduceConfig(residual_algorithms=("td3",))


def test_units_of_both_modes_train_under_their_mode_and_row_name(monkeypatch):
    # What each unit asks learn() for (learn itself runs end to end in the test below).
    calls = []
    monkeypatch.setattr(runner, "learn", lambda cfg, cells, env, alg, method, overrides, log:
                        calls.append((env, alg, method, cfg.mode, overrides)))
    monkeypatch.setattr(runner, "apf_cell", lambda *a: None)
    cfg = rp.ReproduceConfig(envs=("citrus_a",), algorithms=("ddpg",), residual_algorithms=("lstm_sac",),
                             planners=())
    units = rp.work_units(cfg)
    runner.run_units(cfg, None, units, print)
    assert calls == [("citrus_a", "ddpg", "DDPG", "paper", None),
                     ("citrus_a", "lstm_sac", "LSTM-SAC (residual)", "residual", None),
                     ("citrus_a", "sac", "SAC apf off", "paper", rp.ABLATION["apf off"]),
                     ("citrus_a", "sac", "SAC", "paper", None),  # the ablation's paper-mode run
                     ("citrus_a", "sac", "SAC apf reward, prior observed", "paper",
                      rp.ABLATION["apf reward, prior observed"]),
                     ("citrus_a", "sac", "SAC (residual)", "residual", None)]  # and its residual one


def test_reproduce_paper_a_quick_end_to_end_and_resumes(tmp_path, capsys):
    import reproduce_paper_a
    # The residual rows' units go through the same learn() (test_units_of_both_modes_...).
    args = TINY + ["--envs", "citrus_a", "--algorithms", "sac", "--no-ablation", "--out", str(tmp_path),
                   "--planners", "rrt_connect" if planners.available() else "", "--time-limit", "0.5",
                   "--residual-algorithms", ""]
    # Two worker processes (training in one, OMPL in the other), then the table in this one.
    assert reproduce_paper_a.main(args + ["--jobs", "2"]) == 0
    out = json.loads((tmp_path / "paper_a_table2_quick.json").read_text())
    assert out["settings"]["jobs"] == 2 and out["run_seconds"] > 0
    assert out["query_sets"] == {"citrus_a": {"queries": 4, "certified": False}}  # not a hard tier
    assert out["quick_smoke_run"] and "Smoke run" in (tmp_path / "paper_a_table2_quick.md").read_text()
    methods = [r["method"] for r in out["rows"]]
    assert methods[0] == "SAC" and (not planners.available() or "RRT-Connect" in methods)
    assert out["rows"][0]["mode"] == "paper"  # --quick keeps paper mode's default
    prior = next(r for r in out["rows"] if r["method"] == rp.APF_PRIOR_ROW)  # beside the learners, every env
    assert prior["mode"] is None and prior["seeds"] == [] and prior["queries"] == 4
    assert any(c["claim"] == "SAC succeeds more often than the APF prior alone" for c in out["claims"])
    sac = out["rows"][0]
    assert sac["queries"] == 4 and sac["seeds"] == [0] and sac["paper_success_rate"] == 0.9
    assert sac["success_rate_seed_ci"] == [None, None]  # one seed: no interval, said so
    assert {c["verdict"] for c in out["claims"]} <= {"not reproduced"}
    assert 0.0 <= sac["success_rate"] <= 1.0 and sac["planning_time_s"] > 0
    assert (tmp_path / "paper_a_table2_quick.csv").read_text().startswith("env,method,")
    assert is_png(tmp_path / "paper_a_table2_quick_curves.png")
    cells = tmp_path / "paper_a_table2_quick_cells"
    assert (cells / "queries_citrus_a.npz").exists() and (cells / "citrus_a__sac__seed0.json").exists()
    # A rerun finds every cell finished: nothing is trained again.
    capsys.readouterr()
    assert reproduce_paper_a.main(args) == 0
    assert "training seeds" not in capsys.readouterr().out


def test_paper_b_table_and_claims_from_cells(tmp_path):
    # Paper B's table from finished cells (training itself goes through the same runner as
    # paper A's end-to-end test above): PER-DDPG against DDPG and DQN, the prior beside.
    import reproduce_paper_b
    cfg = rp.ReproduceConfig(**{**rp.PAPER_B.defaults, "seeds": 3, "queries": 40})
    cells = rp.Cells(tmp_path / "paper_b_comparison_cells")
    write_queries(cells.dir, "grid_ur10", 40)
    rng = np.random.default_rng(1)
    for algorithm, p, rise in (("per_ddpg", 0.95, [0.3, 0.85, 0.95]), ("ddpg", 0.9, [0.1, 0.5, 0.92]),
                               ("dqn", 0.7, [0.1, 0.3, 0.6])):
        name = rp.METHOD_NAMES[algorithm]
        config = train_config(cfg, algorithm, "grid_ur10").to_dict()
        for seed in range(3):
            cells.put("grid_ur10", name, seed, fake_cell("grid_ur10", name, seed, rng.random(40) < p, config=config,
                                                         curve_values=rise))
    cells.put("grid_ur10", APF_PRIOR, None, fake_cell("grid_ur10", APF_PRIOR, None, rates(39, 40)))
    assert reproduce_paper_b.main(["--seeds", "3", "--queries", "40", "--analysis-only", "--out", str(tmp_path)]) == 0
    out = json.loads((tmp_path / "paper_b_comparison.json").read_text())
    assert [r["method"] for r in out["rows"]] == ["PER-DDPG", "DDPG", "DQN", rp.APF_PRIOR_ROW]
    per, ddpg, _, prior = out["rows"]
    assert per["queries"] == 40 and np.isfinite(per["offset_cost_m"]) and per["seeds"] == [0, 1, 2]
    assert per["steps_to_80pct_success"] == [100_000] * 3 and ddpg["seeds_reaching_90pct"] == 3
    assert per["mode"] == "paper" and prior["mode"] is None and prior["seeds"] == [] and "auc" not in prior
    claims = [c["claim"] for c in out["claims"]]
    for base in ("DDPG", "DQN"):
        assert f"PER-DDPG converges faster than {base}" in claims
        assert f"PER-DDPG has a lower offset cost than {base}" in claims
    assert claims[-3:] == [f"{m} succeeds more often than the APF prior alone" for m in ("PER-DDPG", "DDPG", "DQN")]
    md = (tmp_path / "paper_b_comparison.md").read_text()
    assert rp.APF_PRIOR_ROW in md and "rebuilt from the finished cells" in md
    assert is_png(tmp_path / "paper_b_comparison_curves.png")


def test_cells_of_another_mode_are_refused_by_name():
    import dataclasses

    cfg = rp.PAPER_A.config(quick=True)  # paper mode, with residual rows beside
    residual = runner.train_config(runner.residual_config(cfg), "sac", "citrus_a")
    assert residual.mode == "residual" and residual.env_overrides["reward"]["apf"] == "reward+prior"
    paper = runner.train_config(cfg, "sac", "citrus_a")
    assert paper.mode == "paper" and paper.env_overrides == {}
    ablation = runner.train_config(cfg, "sac", "citrus_a", rp.ABLATION["apf off"])
    assert ablation.mode is None and ablation.env_overrides == rp.ABLATION["apf off"]
    assert rp.cells.config_differences(dataclasses.replace(residual, seed=3).to_dict(), residual.to_dict()) == []
    diff = rp.cells.config_differences(residual.to_dict(), paper.to_dict())
    assert "mode: 'residual' in the folder, 'paper' in this run" in diff
    # A cell made before modes existed records no mode: its env overrides still tell them apart,
    # keys on one side only included (DQN's modes differ in them alone).
    dqn = runner.train_config(runner.residual_config(cfg), "dqn", "citrus_a").to_dict()
    legacy = {k: v for k, v in dqn.items() if k != "mode"}
    dqn_paper = runner.train_config(cfg, "dqn", "citrus_a").to_dict()
    assert rp.cells.config_differences(legacy, dqn_paper) == [
        "env_overrides: (not set) in the folder, {} in this run",
        "env_overrides.observe_prior: True in the folder, (not set) in this run"]
    with pytest.raises(ConfigError, match="mode must be one of"):
        rp.PAPER_A.config(mode="hybrid")