"""What each paper's reproduction runs and what the paper reported: declarative, no logic.

A ``PaperSpec`` names a paper's environments, learners, planners and ablation, the
stem of its result files and where its reported values live (``mjx_picker/data/``);
``ReproduceConfig`` is one run of it (seeds, sizes, which cells). The methods' display
names are in ``METHOD_NAMES``, the one table every output uses.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mjx_picker import planners
from mjx_picker._validate import ConfigError, check_choice, check_int_range, check_range, coerce_fields
from mjx_picker.training.config import MODES

# The row of the APF prior followed alone, in every table beside the learners: a success
# a learner only matches is not a learning result.
APF_PRIOR_ROW = "APF prior"
# Display name of every learner (``per_ddpg`` = DDPG + prioritised replay) and planner.
METHOD_NAMES = {"lstm_sac": "LSTM-SAC", "lstm_ddpg": "LSTM-DDPG", "sac": "SAC", "ddpg": "DDPG", "dqn": "DQN",
                "per_ddpg": "PER-DDPG", **planners.PLANNER_NAMES}
PAPER_A_ENVS = {"citrus_a": "A", "citrus_b": "B", "citrus_c": "C"}
PAPER_A_ALGORITHMS = ("lstm_sac", "lstm_ddpg", "sac", "ddpg")
PAPER_B_ALGORITHMS = ("per_ddpg", "ddpg", "dqn")
LSTM_PAIRS = (("lstm_sac", "sac"), ("lstm_ddpg", "ddpg"))
# A learner's row in the other mode than the table's (``residual_algorithms``): its name
# and this suffix, e.g. "SAC (residual)".
RESIDUAL_SUFFIX = " (residual)"
# APF ablation variants: name -> env overrides of the paper-mode learner (the actor at normal
# scale); None: the residual-mode run of the ablation learner (the table's own run in
# residual mode; in paper mode its residual row, shared with it). ``ABLATION_PAPER_RUN`` is
# what paper mode itself sets: in paper mode that variant is the table's own run, shared.
ABLATION = {
    "apf off": {"observe_prior": False, "reward": {"apf": "off"}},
    "apf reward": {"observe_prior": False, "reward": {"apf": "reward"}},
    "apf reward, prior observed": {"observe_prior": True, "reward": {"apf": "reward"}},
    "apf reward, prior observed and added to the action (residual mode)": None,
}
ABLATION_PAPER_RUN = "apf reward"
PAPER_DATA = Path(__file__).resolve().parent.parent / "data"


def residual_method(algorithm: str) -> str:
    """The row name of ``algorithm`` trained in residual mode beside a paper-mode table."""
    return METHOD_NAMES[algorithm] + RESIDUAL_SUFFIX


def reproducible_envs() -> list[str]:
    """The environments a reproduction can run: the picking envs with scenes to plan in
    (DQN's discrete variant is chosen by the learner, not named here)."""
    from mjx_picker.envs.registry import list_envs
    return [e for e in list_envs() if not e.endswith("_discrete")]


def paper_a_table() -> dict[tuple[str, str], dict[str, float]]:
    """Paper A's Table 2 as ``{(env letter, method): {t, l, success}}``."""
    out = {}
    with open(PAPER_DATA / "paper_a_table2.csv") as f:
        for row in csv.DictReader(f):
            out[(row["env"], row["algorithm"])] = {"planning_time_s": float(row["planning_time_s"]),
                                                   "path_length_m": float(row["path_length_m"]),
                                                   "success_rate": float(row["success_rate_pct"]) / 100}
    return out


def paper_claims(paper: str) -> dict[str, Any]:
    """The headline numbers a paper's abstract claims (``data/paper_claims.json``)."""
    return json.loads((PAPER_DATA / "paper_claims.json").read_text())[paper]


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """One reproduction run.

    Attributes:
      envs: environments (paper A: citrus_a/b/c; paper B: grid_ur10).
      algorithms: learners to train (``per_ddpg`` = DDPG + prioritised replay).
      seeds: seeds per (env, algorithm), vmapped in one run.
      total_steps: env steps per run (None: the preset's).
      num_envs: parallel envs per run (None: the preset's).
      eval_interval: env steps between evaluations (None: the preset's).
      queries: planning queries per env (same set for every method).
      planners: OMPL baselines ("rrt", "rrt_connect"); empty to skip.
      planner_time_limit_s: OMPL's budget per query.
      certify_time_limit_s: on a hard tier, RRT-Connect's budget per candidate query when
        the query set is certified (the queries it solves are kept).
      certified_dir: a folder of certified sets (``<env>_seed0_<queries>.npz``) to reuse
        where one holds the same candidates and budget (None: certified in the run).
      ablation: run the APF ablation on the first env.
      ablation_algorithm: the learner of the ablation.
      train_overrides: further TrainConfig overrides for every run.
      mode: the learners' mode (``training.MODES``): ``"paper"`` (the papers' method: the
        APF in the reward only) or ``"residual"`` (our extension: the action added to the
        APF prior; the committed CPU-era tables).
      residual_algorithms: learners also trained in residual mode beside a paper-mode
        table, as rows of their own (``residual_method``: "SAC (residual)"); only with
        ``mode="paper"``.
      quick: a smoke run (marked so in every output).
      jobs: worker processes sharing the device; each takes a share of the (env, method)
        cells. Compilation is single-threaded and dominates a run on a GPU, so a few
        workers overlap it (1: everything in this process).
      analysis_only: rebuild the tables from the finished cells only: nothing is trained
        or planned, and a missing cell is an error naming it.
    """

    envs: tuple[str, ...] = tuple(PAPER_A_ENVS)
    algorithms: tuple[str, ...] = PAPER_A_ALGORITHMS
    seeds: int = 5
    total_steps: int | None = None
    num_envs: int | None = None
    eval_interval: int | None = None
    queries: int = 200
    planners: tuple[str, ...] = ("rrt_connect", "rrt")
    planner_time_limit_s: float = 10.0
    certify_time_limit_s: float = 10.0
    certified_dir: str | None = None
    ablation: bool = True
    ablation_algorithm: str = "sac"
    train_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    mode: str = "paper"
    residual_algorithms: tuple[str, ...] = ("lstm_sac", "sac")
    quick: bool = False
    jobs: int = 1
    analysis_only: bool = False

    def __post_init__(self):
        coerce_fields(self)
        check_int_range("seeds", self.seeds, 1, 64)
        check_choice("mode", self.mode, MODES)
        check_int_range("jobs", self.jobs, 1, 64)
        check_int_range("queries", self.queries, 1, 100_000)
        check_range("planner_time_limit_s", self.planner_time_limit_s, 0.0, 3600.0, low_inclusive=False)
        check_range("certify_time_limit_s", self.certify_time_limit_s, 0.0, 3600.0, low_inclusive=False)
        if self.certified_dir is not None and not Path(self.certified_dir).is_dir():
            raise ConfigError(f"certified_dir: {self.certified_dir!r} is not a folder")
        if not self.envs:
            raise ConfigError("envs must list at least one environment")
        known = reproducible_envs()
        for e in self.envs:
            if e not in known:
                raise ConfigError(f"envs: unknown environment {e!r}; allowed: {known}")
        for p in self.planners:
            if p not in planners.PLANNER_NAMES:
                raise ConfigError(f"planners: unknown planner {p!r}; allowed: {list(planners.PLANNER_NAMES)}")
        learners = sorted(set(METHOD_NAMES) - set(planners.PLANNER_NAMES))
        for field, names in (("algorithms", self.algorithms + (self.ablation_algorithm,)),
                             ("residual_algorithms", self.residual_algorithms)):
            for a in names:
                if a not in learners:
                    raise ConfigError(f"{field}: unknown algorithm {a!r}; allowed: {learners}")
        if self.residual_algorithms and self.mode != "paper":
            raise ConfigError(f"residual_algorithms: rows in residual mode beside a paper-mode table; with "
                              f"mode={self.mode!r} the table's own rows are residual: give () (got "
                              f"{self.residual_algorithms})")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @classmethod
    def from_json(cls, text: str) -> ReproduceConfig:
        d = json.loads(text)
        for k in ("envs", "algorithms", "planners", "residual_algorithms"):
            d[k] = tuple(d[k])
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class PaperSpec:
    """A paper's comparison.

    Attributes:
      key: ``"a"`` or ``"b"`` (the CLI's ``paper-a`` / ``paper-b``).
      stem: file stem of the results (``<stem>.{json,csv,md}``, ``<stem>_cells/``).
      title: the Markdown title.
      defaults: the ``ReproduceConfig`` fields of a full run.
      quick: the fields of ``--quick`` (a CPU smoke run).
      env_labels: the paper's name of each environment.
    """

    key: str
    stem: str
    title: str
    defaults: Mapping[str, Any]
    quick: Mapping[str, Any]
    env_labels: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def config(self, quick: bool = False, **fields) -> ReproduceConfig:
        return ReproduceConfig(**{**self.defaults, **(self.quick if quick else {}), **fields})


# Sizes of --quick: CPU, minutes.
# A batch of 64 (windows for the LSTM agents: one update per iteration either way) keeps the
# LSTM cells, most of the run's training time, about 3.5x cheaper than 256 on 2 CPU cores;
# 64 training scenes sample in one chunk of the sampler.
QUICK_A = dict(seeds=1, total_steps=10_000, num_envs=64, eval_interval=2_500, queries=16,
               planner_time_limit_s=1.0, certify_time_limit_s=1.0, quick=True, residual_algorithms=("sac",),
               train_overrides={"learning_starts": 1_000, "scene_pool": 64, "eval_episodes": 32,
                                "buffer_size": 50_000, "batch_size": 64, "update_to_data": 4.0})
QUICK_B = dict(QUICK_A, envs=("grid_ur10",), algorithms=PAPER_B_ALGORITHMS, planners=(), ablation=False,
               residual_algorithms=())

PAPER_A = PaperSpec(key="a", stem="paper_a_table2", title="Paper A, Table 2: ours beside the paper's",
                    defaults={}, quick=QUICK_A, env_labels=PAPER_A_ENVS)
PAPER_B = PaperSpec(key="b", stem="paper_b_comparison", title="Paper B: PER-DDPG vs DDPG vs DQN",
                    defaults=dict(envs=("grid_ur10",), algorithms=PAPER_B_ALGORITHMS, planners=(), ablation=False,
                                  residual_algorithms=()),
                    quick=QUICK_B)
PAPERS = {"a": PAPER_A, "b": PAPER_B}
