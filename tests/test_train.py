"""train(): probe tasks with known answers, rollout wiring, train_many, resume, NaN stop, bad configs."""

import dataclasses
import logging
import threading

import jax
import numpy as np
import pytest

from mjx_picker import ConfigError
from mjx_picker.envs import make_env
from mjx_picker.replay import make_buffer
from mjx_picker.training import (CPU_RUN, TrainConfig, TrainingDiverged, load, load_many, make_agent, make_chunk,
                                 make_pools, make_train, preset, train, train_many)
from mjx_picker.training.driver import _run

quiet = lambda row: None  # noqa: E731


def _final(result, key):
    return result.metrics[-1][key]


@pytest.mark.parametrize("algorithm", ["sac", "ddpg", "lstm_sac", "lstm_ddpg", "dqn"])
def test_constant_reward_value(algorithm):
    env = "probe_constant_discrete" if algorithm == "dqn" else "probe_constant"
    r = train(preset(algorithm, env, total_steps=2_000), progress_fn=quiet)
    assert abs(_final(r, "q") - 1.0) < 0.05, r.metrics[-1]


TD3 = {"twin_critics": True, "target_noise": 0.2}


@pytest.mark.parametrize("algorithm", ["ddpg", "lstm_ddpg"])
def test_td3_options_learn_the_constant_value(algorithm):
    # Clipped double Q and target smoothing (for LSTM-DDPG an ensemble carry): the
    # minimum of two critics still learns a known value.
    r = train(preset(algorithm, "probe_constant", total_steps=2_000, learner=TD3), progress_fn=quiet)
    assert abs(_final(r, "q") - 1.0) < 0.05, r.metrics[-1]


def test_td3_options_solve_the_bandit():
    # At the preset's 6k steps DDPG's bandit is a matter of seed with or without TD3 (seeds
    # 4-13: 6 of 10 plain, 7 of 10 with twin critics); at 12k seeds 0-4 all solve it, both ways.
    r = train(preset("ddpg", "probe_bandit", total_steps=12_000, learner=TD3), progress_fn=quiet)
    assert np.all(r.history("eval_success")[-3:] >= 0.9), r.history("eval_success")


@pytest.mark.parametrize("algorithm", ["sac", "ddpg", "lstm_sac", "lstm_ddpg", "dqn"])
@pytest.mark.parametrize("probe", ["bandit", "credit"])
def test_bandit_and_credit_assignment(algorithm, probe):
    env = f"probe_{probe}_discrete" if algorithm == "dqn" else f"probe_{probe}"
    # DDPG on the credit probe: at the preset's 6k steps 3 seeds of 0-4 still fail (its tanh
    # actor overshoots to a = +1, where the gradient vanishes); at 20k, 4 of 5 solve it.
    steps = {"total_steps": 20_000} if (algorithm, probe) == ("ddpg", "credit") else {}
    r = train(preset(algorithm, env, **steps), progress_fn=quiet)
    assert np.all(r.history("eval_success")[-3:] >= 0.9), r.history("eval_success")


@pytest.mark.parametrize("algorithm, steps", [("sac", 30_000), ("ddpg", 60_000)])
def test_six_dimensional_bandit(algorithm, steps):
    # The arms have 6 joints: every action component must reach its own optimum (+-s/2).
    # Steps, from seeds 0-4: at 12k one SAC seed of five and most DDPG seeds still fail (DDPG's
    # actor overshoots to +-1, where tanh's gradient is small); at 30k (SAC) and 60k (DDPG)
    # all five hold >= 0.9 over their last evaluations.
    r = train(preset(algorithm, "probe_bandit", env_overrides={"action_dims": 6}, total_steps=steps,
                     learner={"init_alpha": 0.01}), progress_fn=quiet)
    assert np.all(r.history("eval_success")[-3:] >= 0.9), r.history("eval_success")


@pytest.mark.parametrize("algorithm", ["lstm_sac", "lstm_ddpg"])
def test_memory_task_is_solved_by_the_lstm_agents(algorithm):
    r = train(preset(algorithm, "probe_memory"), progress_fn=quiet)
    assert _final(r, "eval_success") >= 0.9, r.history("eval_success")
    assert _final(r, "eval_return") > 0.95


@pytest.mark.parametrize("algorithm", ["sac", "ddpg"])
def test_memory_task_is_not_solved_by_the_mlp_agents(algorithm):
    # Without memory the best is a = 0 (return 0.75, success 0); guessing a sign succeeds half the time.
    r = train(preset(algorithm, "probe_memory"), progress_fn=quiet)
    assert _final(r, "eval_success") <= 0.7, r.history("eval_success")
    assert _final(r, "eval_return") < 0.9


def test_rollout_stores_episode_flags_and_true_next_observations():
    config = preset("lstm_sac", "probe_memory", num_envs=4, learning_starts=4096, eval_interval=40,
                     total_steps=40, buffer_size=4096)
    env = make_env(config.env)
    agent = make_agent(config, env)
    init, chunk = make_chunk(config, env, agent, make_buffer(config.buffer_config))
    pool, eval_states = make_pools(config, env, jax.random.PRNGKey(0))
    runner = init(jax.random.PRNGKey(1), pool)
    runner, out = jax.jit(chunk)(runner, pool, eval_states)
    data = jax.tree.map(np.asarray, runner.replay.data)
    steps = int(runner.replay.filled_rows)
    assert steps == 10
    K = env.max_episode_steps
    t = np.arange(steps)
    np.testing.assert_array_equal(data.first[:steps], np.broadcast_to((t % K == 0)[:, None], (steps, 4)))
    np.testing.assert_array_equal(data.terminal[:steps], np.broadcast_to((t % K == K - 1)[:, None], (steps, 4)))
    inside = (t[:-1] % K) != K - 1
    np.testing.assert_array_equal(data.next_obs[:steps - 1][inside], data.obs[1:steps][inside])
    # The cue is shown at the first step only; time runs 0..1 within an episode.
    np.testing.assert_allclose(data.obs[:steps, :, 1], np.broadcast_to((t % K / (K - 1))[:, None], (steps, 4)))
    assert np.all(np.abs(data.obs[:steps][~data.first[:steps]][:, 0]) == 0.0)
    # The stored carry is the one before the step: zero at the run's first step.
    assert float(np.abs(data.carry[0][0][0]).max()) == 0.0
    assert float(np.abs(data.carry[0][0][1]).max()) > 0.0
    assert int(out["iterations"]["updated"].sum()) == 0


def test_chunk_compiles_once():
    config = preset("sac", "probe_bandit", total_steps=3_000)
    run = _run(config, None, quiet, resume=False)
    assert run.chunk_fn._cache_size() == 1


@pytest.mark.parametrize("seeds", [None, [0, 1]])
def test_the_chunk_and_first_evaluation_compile_once_on_a_second_thread(seeds):
    # While the scene pools are sampled, a second thread compiles the chunk and the step-0
    # evaluation for the run's shapes; the run's calls must then find those programs (one
    # compile each, none on the main thread), for one run and for seeds trained together.
    compiles = []

    class Record(logging.Handler):
        def emit(self, record):
            message = record.getMessage()
            for name in ("chunk", "evaluate"):
                if message.startswith(f"Finished XLA compilation of jit({name})"):
                    compiles.append((name, record.threadName))
    logger, handler = logging.getLogger("jax._src.dispatch"), Record(logging.DEBUG)
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    try:  # a setting no other test builds: its programs are this call's to compile
        config = preset("ddpg", "probe_bandit", total_steps=1_536, eval_interval=768)
        run = _run(config, seeds, quiet, resume=False)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    assert len(run.history) == 3  # step 0 and two chunks
    assert sorted(compiles) == [("chunk", "mjx_picker-compile-ahead"), ("evaluate", "mjx_picker-compile-ahead")]
    assert not any(t.name == "mjx_picker-compile-ahead" for t in threading.enumerate())


def test_the_whole_run_jits_as_one_function_and_matches_train():
    config = preset("ddpg", "probe_bandit", total_steps=2_000)
    init, run = make_train(config)
    state, pools = init(jax.random.PRNGKey(config.seed))
    state, metrics = jax.jit(run)(state, pools)
    assert metrics["eval"]["eval_success"].shape == (config.num_evals,)
    reference = train(config, progress_fn=quiet)
    for a, b in zip(jax.tree.leaves(reference.params), jax.tree.leaves(state.agent.actor)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_train_many_equals_single_runs():
    config = preset("sac", "probe_bandit", total_steps=2_000)
    many = train_many(config, [3, 4], progress_fn=quiet)
    for seed, result in zip([3, 4], many):
        single = train(dataclasses.replace(config, seed=seed), progress_fn=quiet)
        for a, b in zip(jax.tree.leaves(single.params), jax.tree.leaves(result.params)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
        for row in (0, -1):  # the initial policy's evaluation and the last
            assert single.metrics[row]["eval_return"] == pytest.approx(result.metrics[row]["eval_return"], abs=1e-4)
        # each seed's own training figures, not the seeds' mean
        for key in ("critic_loss", "actor_loss", "q", "train_return", "train_success", "train_episodes"):
            assert result.metrics[-1][key] == pytest.approx(single.metrics[-1][key], rel=1e-3, abs=1e-5), key
    assert many[0].metrics[-1]["critic_loss"] != many[1].metrics[-1]["critic_loss"]


def test_a_setting_is_built_once_per_process_and_its_runs_equal_fresh_builds():
    from mjx_picker.training import loop

    config = preset("sac", "probe_bandit", total_steps=1_000, seed=2)
    first = loop.build(config)
    other_seed = loop.build(dataclasses.replace(config, seed=9))
    assert other_seed.chunk is first.chunk and other_seed.init_runner is first.init_runner
    assert other_seed.config.seed == 9 and first.config.seed == 2  # each gets its own config back
    # Nor do the driver's own fields: the directory, the run's length (uniform replay).
    elsewhere = loop.build(dataclasses.replace(config, checkpoint_dir="runs/elsewhere", total_steps=2_000))
    assert elsewhere.chunk is first.chunk and elsewhere.config.checkpoint_dir == "runs/elsewhere"
    assert elsewhere.config.total_steps == 2_000
    # A field the program reads builds another setup: the run's length sets PER's beta
    # schedule, unless per.beta_steps fixes it.
    per = dataclasses.replace(config, prioritized=True)
    assert loop.build(per).chunk is not first.chunk
    assert loop.build(dataclasses.replace(per, total_steps=2_000)).chunk is not loop.build(per).chunk
    fixed = dataclasses.replace(per, per=dataclasses.replace(per.per, beta_steps=500))
    assert loop.build(dataclasses.replace(fixed, total_steps=2_000)).chunk is loop.build(fixed).chunk
    assert loop.build(dataclasses.replace(config, batch_size=32)).chunk is not first.chunk
    reused = train(dataclasses.replace(config, seed=5), progress_fn=quiet)  # the setup built above
    loop._BUILT.clear()
    fresh = train(dataclasses.replace(config, seed=5), progress_fn=quiet)
    assert loop.build(config).chunk is not first.chunk  # the cache was emptied: built again
    for a, b in zip(jax.tree.leaves(reused.params), jax.tree.leaves(fresh.params)):
        np.testing.assert_array_equal(a, b)
    assert [r["eval_return"] for r in reused.metrics] == [r["eval_return"] for r in fresh.metrics]


def test_the_first_row_evaluates_the_initial_policy_and_changes_nothing_after_it():
    config = preset("sac", "probe_bandit", total_steps=2_000, seed=7)
    full = train(config, progress_fn=quiet)
    first = full.metrics[0]
    assert first["env_steps"] == 0 and len(full.metrics) == 1 + config.num_evals
    assert "steps_per_second" not in first and "critic_loss" not in first  # nothing trained yet
    walls = full.history("wall_time")
    assert walls[0] > 0 and np.all(np.diff(walls) > 0)  # seconds since the call
    # By hand: the bandit's episodes are one step long, so the evaluation's return is the
    # mean reward of the initial policy's action on each held-out scene.
    initial = train(config, progress_fn=lambda row: True)  # stops at step 0: nothing trained
    assert len(initial.metrics) == 1
    env = make_env(config.env)
    _, eval_states = make_pools(config, env, jax.random.fold_in(jax.random.PRNGKey(config.seed), 1))
    action, _ = initial.policy(eval_states.obs)
    reward = jax.vmap(env.step)(eval_states, action).reward
    assert first["eval_return"] == pytest.approx(float(np.mean(reward)), abs=1e-5)
    assert initial.metrics[0]["eval_return"] == first["eval_return"]
    # The evaluation takes nothing from the run: without it, the same updates and rows follow.
    without = train(dataclasses.replace(config, eval_at_start=False), progress_fn=quiet)
    assert len(without.metrics) == config.num_evals
    for a, b in zip(jax.tree.leaves(full.agent_state), jax.tree.leaves(without.agent_state)):
        np.testing.assert_array_equal(a, b)
    assert [m["eval_return"] for m in full.metrics[1:]] == [m["eval_return"] for m in without.metrics]


def test_resume_gives_the_same_params_as_an_uninterrupted_run(tmp_path):
    # Three evaluation chunks (the run is killed in the second) of small updates: exactness, not learning.
    config = preset("lstm_sac", "probe_memory", total_steps=2_900, batch_size=16, checkpoint_dir=str(tmp_path / "a"))
    full = train(config, progress_fn=quiet)
    assert len(full.metrics) == 4  # the initial policy's evaluation, then three chunks

    class Killed(Exception):
        pass

    def kill_after_two(row):
        if len(seen) == 2:  # step 0 and the first chunk seen
            raise Killed
        seen.append(row)

    seen = []
    config_b = dataclasses.replace(config, checkpoint_dir=str(tmp_path / "b"))
    with pytest.raises(Killed):
        train(config_b, progress_fn=kill_after_two)
    resumed = train(config_b, progress_fn=quiet, resume=True)
    assert len(resumed.metrics) == len(full.metrics)
    for a, b in zip(jax.tree.leaves(full.agent_state), jax.tree.leaves(resumed.agent_state)):
        np.testing.assert_array_equal(a, b)
    action, _ = resumed.policy(np.array([[0.5, 0.0]]))
    assert action.shape == (1, 1)


def test_nan_loss_stops_with_the_step_and_keeps_the_last_good_checkpoint(tmp_path):
    config = preset("ddpg", "probe_constant", env_overrides={"reward_scale": 3e38}, eval_interval=320,
                     learning_starts=400, total_steps=2_000, checkpoint_dir=str(tmp_path))
    with pytest.raises(TrainingDiverged) as err:
        train(config, progress_fn=quiet)
    # 16 envs, 20 iterations per chunk: chunk 0 holds no update and is checkpointed; the
    # first update (and the first infinite loss) follows the iteration that stores 400 transitions.
    assert err.value.step == 400
    assert err.value.checkpoint_step == 1
    assert "400" in str(err.value)


@pytest.mark.parametrize("fields, match", [
    (dict(batch_size=100_000), "batch_size"),
    (dict(learner={"critic_lr": 0.0}), "critic_lr"),
    (dict(learner={"actor_lr": -1e-3}), "actor_lr"),
    (dict(learner={"lstm_size": 0}), "lstm_size"),
    (dict(buffer_size=10), "buffer_size"),
    (dict(learner={"burn_in": 8}), "burn_in"),
    (dict(learner={"target_noise": -0.1}), r"learner.target_noise must be"),
    (dict(learner={"target_noise_clip": 0.0}), r"learner.target_noise_clip must be"),
    (dict(learner={"twin_critics": "twice"}), r"learner.twin_critics"),
])
def test_bad_configs_name_the_field(fields, match):
    with pytest.raises(ConfigError, match=match):
        preset("lstm_sac", "probe_memory", **fields)


def test_unknown_algorithm():
    with pytest.raises(ConfigError, match="algorithm"):
        preset("ppo", "probe_bandit")
    with pytest.raises(ConfigError, match="algorithm"):
        dataclasses.replace(preset("sac", "probe_bandit"), algorithm="ppo")


def test_bad_pairings_and_memory_fail_before_allocating():
    with pytest.raises(ConfigError, match="discrete"):
        train(preset("lstm_sac", "probe_bandit_discrete"), progress_fn=quiet)
    with pytest.raises(ConfigError, match="dqn"):
        train(preset("dqn", "probe_bandit"), progress_fn=quiet)
    with pytest.raises(ConfigError, match="lstm_size must be 0"):
        preset("sac", "probe_bandit", learner={"lstm_size": 16})
    with pytest.raises(ConfigError, match="buffer_size=.*GiB"):
        train(preset("lstm_sac", "citrus_a", buffer_size=2 ** 31 - 1, num_envs=1024), progress_fn=quiet)


def test_paper_mode_is_the_default_and_keeps_the_apf_in_the_reward_only():
    from mjx_picker.envs import make_env

    for algorithm, env_name in (("sac", "citrus_a"), ("lstm_ddpg", "citrus_c"), ("per_ddpg", None),
                                ("dqn", "citrus_b_discrete")):
        config = preset(algorithm, env_name, env_overrides={"max_steps": 50})
        assert config.mode == "paper" and config.env_overrides == {"max_steps": 50}
        assert config.learner.actor_final_scale == 1.0
        env = make_env(config.env, **config.env_overrides)
        names = [name for name, _ in env.observation_layout()]
        assert "apf_prior" not in names and env.config.reward.apf == "reward"
    assert preset("sac", "probe_bandit").env_overrides == {} and preset("sac", "probe_bandit").mode is None
    assert TrainConfig.from_dict(preset("sac").to_dict()).mode == "paper"


def test_residual_mode_adds_the_learners_action_to_the_apf_prior_on_the_citrus_trees():
    from mjx_picker.envs import make_env

    config = preset("lstm_sac", "citrus_c", mode="residual", env_overrides={"reward": {"k_rep": 0.004}})
    # Nested overrides merge key by key: the residual mode survives a reward tweak.
    assert config.env_overrides == {"observe_prior": True,
                                    "reward": {"apf": "reward+prior", "prior_weight": 1.0, "k_rep": 0.004}}
    assert config.learner.actor_final_scale == 0.01 and config.mode == "residual"
    env = make_env(config.env, **config.env_overrides)
    assert env.config.reward.apf == "reward+prior" and env.config.reward.k_rep == 0.004
    assert "apf_prior" in [name for name, _ in env.observation_layout()]
    # Paper B's arm and DQN keep the prior in the observation only.
    assert preset("per_ddpg", mode="residual").env_overrides == {"observe_prior": True}
    assert preset("dqn", "citrus_a_discrete", mode="residual").env_overrides == {"observe_prior": True}
    assert preset("ddpg", "grid_ur10", mode="residual").learner.actor_final_scale == 1.0


def test_presets_are_the_large_batch_recipe_and_cpu_run_resizes_them():
    mlp, lstm, lstm_ddpg = preset("sac"), preset("lstm_sac"), preset("lstm_ddpg")
    assert (mlp.num_envs, mlp.batch_size, mlp.updates_per_iteration) == (4096, 16384, 8)
    assert (lstm_ddpg.num_envs, lstm_ddpg.batch_size, lstm_ddpg.updates_per_iteration) == (2048, 1024, 4)
    assert mlp.num_evals >= 20 and lstm.num_evals >= 20 and lstm_ddpg.num_evals >= 20
    # LSTM-SAC in paper mode: twice the envs and windows, the same updates an iteration and
    # env steps, a LayerNorm critic and normalised observations; residual mode keeps the rest.
    assert (lstm.num_envs, lstm.batch_size, lstm.updates_per_iteration) == (4096, 2048, 4)
    assert lstm.total_steps == lstm_ddpg.total_steps
    assert lstm.learner.critic_layer_norm and lstm.learner.normalize_observations
    residual = preset("lstm_sac", mode="residual")
    assert (residual.num_envs, residual.batch_size) == (2048, 1024)
    assert not (residual.learner.critic_layer_norm or residual.learner.normalize_observations)
    assert not (mlp.learner.critic_layer_norm or lstm_ddpg.learner.normalize_observations)
    # Fields passed by keyword still win over the recipe's.
    assert not preset("lstm_sac", learner={"critic_layer_norm": False}).learner.critic_layer_norm
    small = preset("sac", **CPU_RUN)
    assert small.num_envs == CPU_RUN["num_envs"] and small.total_steps == CPU_RUN["total_steps"]


def test_a_mode_that_contradicts_the_env_overrides_is_refused_by_name():
    with pytest.raises(ConfigError, match="mode must be one of"):
        preset("sac", mode="hybrid")
    with pytest.raises(ConfigError, match="mode='paper'.*observe_prior=True"):
        preset("sac", env_overrides={"observe_prior": True})
    with pytest.raises(ConfigError, match="mode='paper'.*reward.apf='reward\\+prior'"):
        preset("sac", env_overrides={"reward.apf": "reward+prior"})
    with pytest.raises(ConfigError, match="mode='residual'.*observe_prior=False"):
        preset("sac", mode="residual", env_overrides={"observe_prior": False})
    with pytest.raises(ConfigError, match="mode must be None on the probe"):
        preset("sac", "probe_bandit", mode="paper")
    # mode=None labels a custom config, which may combine anything.
    custom = dataclasses.replace(preset("sac", mode="residual"), mode=None, env_overrides={"observe_prior": True})
    assert custom.mode is None


def test_load_restores_a_finished_run_without_training(tmp_path):
    config = preset("sac", "probe_bandit", total_steps=2_000, checkpoint_dir=str(tmp_path / "run"))
    trained = train(config, progress_fn=quiet)
    loaded = load(str(tmp_path / "run"))
    assert loaded.config == config and loaded.metrics == trained.metrics
    for a, b in zip(jax.tree.leaves(trained.agent_state), jax.tree.leaves(loaded.agent_state)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.policy(np.zeros((3, 1)))[0], trained.policy(np.zeros((3, 1)))[0])
    assert loaded.env == trained.env and loaded.agent is trained.agent


def test_load_refuses_missing_unfinished_and_many_seed_runs(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load(str(tmp_path / "nothing"))
    config = preset("sac", "probe_bandit", total_steps=3_000, checkpoint_dir=str(tmp_path / "cut"))

    def stop_after_first(row):
        return row["env_steps"] > 0
    train(config, progress_fn=stop_after_first)
    with pytest.raises(ConfigError, match="unfinished"):
        load(str(tmp_path / "cut"))
    assert len(load(str(tmp_path / "cut"), allow_unfinished=True).metrics) == 2
    many = preset("sac", "probe_bandit", total_steps=1_000, checkpoint_dir=str(tmp_path / "many"))
    runs = train_many(many, [5, 6], progress_fn=quiet)
    with pytest.raises(ConfigError, match="load_many"):
        load(str(tmp_path / "many"))
    loaded = load_many(str(tmp_path / "many"))
    assert [r.config.seed for r in loaded] == [5, 6]
    for run, back in zip(runs, loaded):
        for a, b in zip(jax.tree.leaves(run.params), jax.tree.leaves(back.params)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("algorithm", ["sac", "ddpg"])
def test_layer_norm_and_wider_critics_still_solve_the_bandit(algorithm):
    r = train(preset(algorithm, "probe_bandit", learner={"critic_layer_norm": True, "critic_hidden": (64, 64)}),
              progress_fn=quiet)
    assert _final(r, "eval_success") >= 0.9, r.history("eval_success")


@pytest.mark.parametrize("algorithm, prioritized", [("sac", False), ("ddpg", True), ("dqn", False)])
def test_n_step_learners_solve_the_credit_probe(algorithm, prioritized):
    # Two-step episodes: the 2-step target of the first step is the whole return.
    env = "probe_credit_discrete" if algorithm == "dqn" else "probe_credit"
    r = train(preset(algorithm, env, learner={"n_step": 2}, prioritized=prioritized), progress_fn=quiet)
    assert np.all(r.history("eval_success")[-2:] >= 0.9), r.history("eval_success")


def _same(a, b) -> bool:
    return all(jax.tree.leaves(jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), a, b)))


def test_keep_best_takes_each_runs_best_evaluation_and_the_later_one_on_ties():
    import jax.numpy as jnp

    from mjx_picker.training.driver import _first_best, _keep_best
    params = {"w": jnp.zeros((3, 2))}
    best = _first_best(params, 3)
    for step, success in ((0, [0.0, 0.5, 0.2]), (10, [0.4, 0.5, 0.1]), (20, [0.3, 0.2, 0.1])):
        best = _keep_best(best, {"w": jnp.full((3, 2), float(step))}, jnp.asarray(success), jnp.full((3,), step))
    # seed 0: best 0.4 at step 10; seed 1: 0.5 at 0 and 10, the later kept; seed 2: 0.2 at step 0
    np.testing.assert_array_equal(best.env_steps, [10, 10, 0])
    np.testing.assert_array_equal(best.params["w"][:, 0], [10.0, 10.0, 0.0])
    np.testing.assert_allclose(best.success, [0.4, 0.5, 0.2])
    one = _keep_best(_first_best({"w": jnp.zeros(2)}, None), {"w": jnp.ones(2)}, jnp.asarray(0.0), jnp.asarray(5))
    assert int(one.env_steps) == 5 and float(one.params["w"][0]) == 1.0  # any evaluation beats none


def test_keep_best_returns_the_policy_of_the_best_training_time_evaluation():
    # DDPG on the credit probe rises and falls (3 seeds of 0-4 fail it at 6k steps), so its
    # best evaluation need not be its last (seed 0 here: success 0, 0, 1, 0, 0 on jax 0.9.2).
    cfg = preset("ddpg", "probe_credit", total_steps=3_968, keep_best=True)
    r = train(cfg, progress_fn=quiet)
    success, steps = r.history("eval_success"), r.history("env_steps")
    best = len(success) - 1 - int(np.argmax(success[::-1]))  # the later one on ties
    assert r.best_env_steps == steps[best], (success, r.best_env_steps)
    last_policy = r.agent.policy_params(r.agent_state)  # the learner state stays the last
    assert _same(r.params, last_policy) == (best == len(success) - 1)
    if steps[best] > 0:  # the same run stopped at that evaluation ends with exactly that policy
        stopped = train(preset("ddpg", "probe_credit", total_steps=int(steps[best])), progress_fn=quiet)
        assert _same(r.params, stopped.params)
    many = train_many(cfg, [0, 1], progress_fn=quiet)
    for m in many:
        s = m.history("eval_success")
        assert m.best_env_steps == m.history("env_steps")[len(s) - 1 - int(np.argmax(s[::-1]))]
    assert many[0].best_env_steps == r.best_env_steps
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, atol=1e-5), many[0].params, r.params)


@pytest.mark.parametrize("field, value", [("checkpoint_dir", "ckpt"), ("devices", 1)])
def test_keep_best_refuses_checkpoints_and_a_mesh(field, value):
    with pytest.raises(ConfigError, match=f"keep_best needs {field}=None"):
        preset("ddpg", "probe_credit", keep_best=True, **{field: value})
