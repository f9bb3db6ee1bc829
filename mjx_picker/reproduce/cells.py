"""Finished cells of a reproduction: one JSON file per (env, method, seed), plus the query sets.

A cell is written once, atomically, the moment it is finished; a rerun skips the
cells that exist, so an interrupted run picks up where it stopped. The query sets
(``queries_<env>.npz``) are saved in the same folder and reused, so every method and
every rerun sees the identical queries. On a hard tier (``envs.is_hard_tier``) the set
is the certified queries of the candidates (``planners.certified_set``: RRT-Connect found
a path the env's collision model finds free), saved with their paths.

A folder belongs to one set of settings: a query set of another size, or a cell trained
or planned with other settings, is refused with a message naming what differs
(``query_set_differences``, ``cell_differences``), never silently replaced or mixed in.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mjx_picker import config_utils
from mjx_picker import evaluate as ev
from mjx_picker import planners
from mjx_picker._validate import ConfigError
from mjx_picker.envs import is_hard_tier

# Fields of a training config that may differ between the cells of one (env, method):
# every seed of a ``train_many`` call records the call's config.
_IGNORED_CONFIG_FIELDS = ("seed", "checkpoint_dir")
QUERY_SEED = 0


def config_differences(recorded: Mapping, expected: Mapping) -> list[str]:
    """``"field: recorded in the folder, expected in this run"`` for every field of a cell's
    training config that differs from this run's (nested fields dotted). A field the cell
    does not record is not compared (it was added to the code after the cell was made),
    except under ``env_overrides``, where a key on one side only is a difference."""
    return config_utils.config_differences(recorded, json.loads(json.dumps(expected)),
                                           ("in the folder", "in this run"), ignore=_IGNORED_CONFIG_FIELDS,
                                           compare_absent=("env_overrides",))


def cell_differences(cell: Mapping, *, env: str, num_queries: int, config: Mapping | None = None,
                     planner: Mapping | None = None) -> list[str]:
    """What makes a finished cell unfit for this run (empty: it fits).

    Args:
      cell: the cell as read from its file.
      env: the environment this run expects it to be of.
      num_queries: the size of this run's query set.
      config: the training config this run would train the cell with (learners).
      planner: this run's planner settings (OMPL cells that record theirs).
    """
    out = []
    if cell.get("env") != env:
        out.append(f"env: {cell.get('env')!r} in the folder vs {env!r} in this run")
    n = len(cell["per_query"]["success"])
    if n != num_queries:
        out.append(f"queries: {n} in the folder vs {num_queries} in this run")
    if config is not None and cell.get("config") is not None:
        out += config_differences(cell["config"], config)
    if planner is not None and cell.get("planner") is not None:
        out += [f"planner {k}: {cell['planner'][k]!r} in the folder vs {v!r} in this run"
                for k, v in planner.items() if k in cell["planner"] and cell["planner"][k] != v]
    return out


class Cells:
    """Finished (env, method, seed) cells as JSON files in one folder."""

    def __init__(self, directory: Path, certify_time_limit_s: float = 10.0, certified_source: Path | None = None):
        """``directory``: the folder. A hard tier's query set is the certified queries of its
        candidates (``planners.certified_set`` with RRT-Connect at ``certify_time_limit_s``),
        copied from ``certified_source`` (a folder of ``<env>_seed0_<n>.npz`` sets) where
        that holds the same set, certified here otherwise."""
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.certify_time_limit_s = float(certify_time_limit_s)
        self.certified_source = None if certified_source is None else Path(certified_source)

    @classmethod
    def of(cls, directory: Path, cfg) -> Cells:
        """The cells folder of a ``ReproduceConfig``'s run."""
        return cls(directory, cfg.certify_time_limit_s, cfg.certified_dir and Path(cfg.certified_dir))

    def _path(self, env: str, method: str, seed: int | None) -> Path:
        slug = method.lower().replace(" ", "_").replace("(", "").replace(")", "").replace("+", "plus")
        return self.dir / f"{env}__{slug}__{'seed' + str(seed) if seed is not None else 'all'}.json"

    def get(self, env: str, method: str, seed: int | None = None) -> dict | None:
        p = self._path(env, method, seed)
        return json.loads(p.read_text()) if p.exists() else None

    def checked(self, env: str, method: str, seed: int | None, num_queries: int, **expected) -> dict | None:
        """``get``, refusing a cell made with other settings (``cell_differences``)."""
        cell = self.get(env, method, seed)
        if cell is not None:
            differs = cell_differences(cell, env=env, num_queries=self.query_count(env, num_queries), **expected)
            if differs:
                raise ConfigError(f"{self._path(env, method, seed)} was made with other settings than this run: "
                                  + "; ".join(differs) + ". Rerun with the folder's settings, or write to "
                                  "another results folder (--out).")
        return cell

    def put(self, env: str, method: str, seed: int | None, cell: dict) -> None:
        p = self._path(env, method, seed)
        tmp = p.with_suffix(".tmp")
        tmp.write_text(json.dumps(cell))
        tmp.replace(p)

    def query_path(self, env: str) -> Path:
        return self.dir / f"queries_{env}.npz"

    def query_set_differences(self, env: str, num: int) -> list[str] | None:
        """What differs between the saved query set of ``env`` and ``num`` queries drawn
        (on a hard tier: certified) for this run (None: no saved set; empty: it fits).
        Reads the file's metadata and one array's length only."""
        p = self.query_path(env)
        if is_hard_tier(env):
            return planners.certified_differences(p, env, num, QUERY_SEED, self.certify_time_limit_s)
        if not p.exists():
            return None
        with np.load(p) as data:
            meta = json.loads(str(data["meta"]))
            fields = meta["fields"]
            i = next((j for j, f in enumerate(fields) if f.endswith("target")), 0)
            count = int(data[f"leaf{i}"].shape[0])
        out = []
        if meta["env"] != env:
            out.append(f"env: {meta['env']!r} in the folder vs {env!r} in this run")
        if count != num:
            out.append(f"queries: {count} in the folder vs {num} in this run (--queries)")
        if int(meta["seed"]) != QUERY_SEED:
            out.append(f"query seed: {meta['seed']} in the folder vs {QUERY_SEED} in this run")
        if meta.get("env_overrides"):
            out.append(f"query env overrides: {meta['env_overrides']!r} in the folder vs none in this run")
        return out

    def check_queries(self, env: str, num: int, *, must_exist: bool = False) -> None:
        """Refuses a saved query set unlike this run's (or a missing one, if ``must_exist``)."""
        differs = self.query_set_differences(env, num)
        if differs is None and must_exist:
            raise ConfigError(f"{self.query_path(env)} is missing: the cells of {env} cannot be checked "
                              "against their queries")
        if differs:
            raise ConfigError(f"{self.query_path(env)} was made for another config: " + "; ".join(differs)
                              + ". Rerun with the folder's settings, or write to another results folder (--out).")

    def queries(self, env: str, num: int) -> ev.Queries:
        """The folder's query set of ``env`` (drawn, on a hard tier certified, and saved the
        first time)."""
        self.check_queries(env, num)
        p = self.query_path(env)
        if is_hard_tier(env):
            return self.certified(env, num).queries
        if p.exists():
            return ev.load_queries(str(p))
        q = ev.make_queries(env, num, seed=QUERY_SEED)
        ev.save_queries(q, str(p))
        return q

    def certified(self, env: str, num: int, log=None) -> planners.CertifiedQueries:
        """A hard tier's certified set of ``num`` candidates (made the first time)."""
        source = self.certified_source and self.certified_source / planners.certified_name(env, num, QUERY_SEED)
        return planners.certified_set(env, num, self.query_path(env), seed=QUERY_SEED,
                                      time_limit_s=self.certify_time_limit_s, source=source, log=log)

    def query_count(self, env: str, num: int) -> int:
        """How many queries the cells of ``env`` hold: ``num``, or on a hard tier the
        certified ones among ``num`` candidates (``num`` while no set is saved)."""
        p = self.query_path(env)
        if not (is_hard_tier(env) and p.exists()):
            return num
        return planners.certificate_summary(p)["kept"]

    def query_summary(self, env: str, num: int) -> dict:
        """What a result file records of ``env``'s query set (its certified set saved)."""
        if not is_hard_tier(env):
            return {"queries": num, "certified": False}
        summary = planners.certificate_summary(self.query_path(env))
        return {"queries": summary["kept"], "certified": True, **summary}
