"""Checkpoints of a run: the runner state (orbax), the metrics history and the config (JSON).

Layout of a checkpoint directory ``D``::

    D/run-000002/step-000005/state/        the runner state (an orbax tree)
                             meta.json     {"step", "config", "seeds", "history"}
                             SHA256SUMS    the sha256 of every other file of the step
    D/run-000002/step-000006/...

Guarantees:

- A step is written under a hidden temporary name, checksummed, synced to disk and only
  then renamed into place, so a visible step is whole. The newest ``keep`` (at least two)
  steps of a run are kept; an older one is deleted only after a newer one is in place.
- ``run-N`` is one run. Starting over (``overwrite=True``) writes ``run-(N+1)`` and
  deletes ``run-N`` only once the new run's first step is in place: a kill at any moment
  leaves the newest finished checkpoint of one run or the other.
- Restoring checks a step's sums before reading it and falls back to the newest intact
  step, with a ``CheckpointWarning`` that names each damaged one.
- Resuming compares the saved config (and ``train_many``'s seed list) with the new one
  before anything is restored; paths (``checkpoint_dir``) are not part of the comparison,
  so a directory may be given relative, with a trailing slash or after a move.
- On several processes (``jax.distributed``) every process calls ``begin``, ``save`` and
  ``restore_latest`` together on one shared directory: orbax writes each process's part
  of the global arrays, and process 0 alone writes the metadata and sums, renames the step
  into place and deletes what it supersedes, between barriers, so that no process goes on
  before the step is whole.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import uuid
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import jax

from mjx_picker import config_utils
from mjx_picker._validate import ConfigError
from mjx_picker.training.config import TrainConfig, _jsonable

META = "meta.json"
SUMS = "SHA256SUMS"
STATE = "state"
_RUN = re.compile(r"run-(\d+)")
_STEP = re.compile(r"step-(\d+)")
_TMP, _TRASH = ".tmp-", ".trash-"
# Fields that say where a run is, not what it is: not compared on resume (a run may
# move to another directory, or continue on another number of devices).
_PATH_FIELDS = ("checkpoint_dir", "devices")


class CheckpointWarning(UserWarning):
    """A damaged checkpoint step was skipped, or ``resume`` found nothing to resume."""


class CheckpointError(ConfigError):
    """A checkpoint directory cannot be used as asked.

    It holds nothing to load, a run of another config, only damaged steps, or a run that
    starting again would replace (without ``overwrite=True``).
    """


class _Damaged(Exception):
    """One step failed its checks; the message says why."""


@dataclasses.dataclass(frozen=True)
class Restored:
    """A restored step: its number, the runner state, the history up to it and its metadata."""

    step: int
    state: Any
    history: list[dict]
    meta: dict[str, Any]


def config_differences(saved: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """``"field: A in the checkpoint, B now"`` for every (dotted) field that differs, paths excepted.

    A field the checkpoint lacks (it was written before the field existed) counts as its
    default, which keeps the behaviour of the code that wrote it.
    """
    try:
        saved = TrainConfig.from_dict(saved).to_dict()
    except (ConfigError, TypeError, ValueError):  # not a config of this code: compared as written
        pass
    return config_utils.config_differences(_jsonable(saved), _jsonable(current), ("in the checkpoint", "now"),
                                           ignore=_PATH_FIELDS)


class Checkpoints:
    """The checkpoints of one run directory (see the module docstring for the layout).

    Reading never creates anything; ``begin`` picks the run that ``save`` writes to.

    Args:
      directory: the checkpoint directory (relative paths are taken from the current one).
      keep: steps kept per run (at least 2).
    """

    def __init__(self, directory: str, keep: int = 2):
        if keep < 2:
            raise ConfigError(f"keep must be >= 2, got {keep}")
        self.directory = os.path.abspath(os.path.expanduser(os.fspath(directory)))
        self.keep = keep
        self._write_run: int | None = None
        self._meta_fields: dict[str, Any] = {}
        self._checked: dict[tuple[int, int], dict | _Damaged] = {}
        self._warned: set[tuple[int, int]] = set()
        self._checkpointer = None

    # ----- what the directory holds ---------------------------------------------------
    def _run_dir(self, run: int) -> str:
        return os.path.join(self.directory, f"run-{run:06d}")

    def _step_dir(self, run: int, step: int) -> str:
        return os.path.join(self._run_dir(run), f"step-{step:06d}")

    @staticmethod
    def _numbered(path: str, pattern: re.Pattern) -> list[int]:
        try:
            names = os.listdir(path)
        except (FileNotFoundError, NotADirectoryError):
            return []
        return sorted(int(m.group(1)) for n in names if (m := pattern.fullmatch(n))
                      and os.path.isdir(os.path.join(path, n)))

    def runs(self) -> list[int]:
        """The run numbers present (empty ones included), oldest first."""
        return self._numbered(self.directory, _RUN)

    def run_steps(self, run: int) -> list[int]:
        """The steps present in ``run`` (damaged ones included), oldest first."""
        return self._numbered(self._run_dir(run), _STEP)

    def current_run(self) -> int | None:
        """The newest run with at least one step (None: the directory holds no run)."""
        for run in reversed(self.runs()):
            if self.run_steps(run):
                return run
        return None

    def steps(self) -> list[int]:
        """The steps of the current run, oldest first (not checked)."""
        run = self.current_run()
        return [] if run is None else self.run_steps(run)

    def holds_run(self) -> bool:
        return self.current_run() is not None

    def describe(self) -> str:
        """A short account of the current run, for messages."""
        run = self.current_run()
        if run is None:
            return "no run"
        steps = self.run_steps(run)
        what = "a run"
        try:
            with open(os.path.join(self._step_dir(run, steps[-1]), META)) as f:
                config = json.load(f)["config"]
            total = config.get("total_steps")
            what = f"a {config['algorithm']} run on {config['env']} ({total} steps)"
        except Exception:  # noqa: BLE001 - only for the message; a damaged step is reported on restore
            pass
        return f"{what} with checkpoints at evaluation{'s' if len(steps) > 1 else ''} {', '.join(map(str, steps))}"

    # ----- checking and restoring -------------------------------------------------------
    def _check(self, run: int, step: int) -> dict:
        """The metadata of a step whose sums match; raises _Damaged otherwise (cached)."""
        key = (run, step)
        if key not in self._checked:
            try:
                self._checked[key] = _verify(self._step_dir(run, step))
            except _Damaged as err:
                self._checked[key] = err
        out = self._checked[key]
        if isinstance(out, _Damaged):
            raise out
        return out

    def _damaged(self, run: int, step: int, err: Exception, next_step: int | None) -> None:
        self._checked[(run, step)] = err if isinstance(err, _Damaged) else _Damaged(str(err))
        if (run, step) in self._warned:
            return
        self._warned.add((run, step))
        then = (f"falling back to step {next_step}" if next_step is not None
                else "no older step is left")
        warnings.warn(f"checkpoint step {step} in {self._run_dir(run)} is damaged ({err}); {then}",
                      CheckpointWarning, stacklevel=4)

    def find(self, config: Mapping[str, Any] | None = None,
             seeds: list[int] | None = None) -> tuple[int, dict] | None:
        """The newest intact step of the current run and its metadata (None: no run).

        Damaged newer steps are skipped with a ``CheckpointWarning``. With ``config``
        (a ``TrainConfig.to_dict()``), the saved config and seed list must match it.

        Raises:
          CheckpointError: the saved run has another config or seed list, or every step
            of it is damaged.
        """
        run = self.current_run()
        if run is None:
            return None
        steps = self.run_steps(run)
        for i in range(len(steps) - 1, -1, -1):
            try:
                meta = self._check(run, steps[i])
            except _Damaged as err:
                self._damaged(run, steps[i], err, steps[i - 1] if i else None)
                continue
            if config is not None:
                self._compare(meta, config, seeds)
            return steps[i], meta
        raise CheckpointError(f"checkpoint_dir {self.directory} holds no intact checkpoint: every step of "
                              f"{self._run_dir(run)} ({', '.join(map(str, steps))}) is damaged")

    def _compare(self, meta: dict, config: Mapping[str, Any], seeds: list[int] | None) -> None:
        diffs = config_differences(meta["config"], config)
        if meta.get("seeds") != (None if seeds is None else list(seeds)):
            diffs.append(f"seeds: {_seeds(meta.get('seeds'))} in the checkpoint, {_seeds(seeds)} now")
        if diffs:
            raise CheckpointError(
                f"checkpoint_dir {self.directory} holds a run with another config ({'; '.join(diffs)}); "
                f"resume it with the same config, or start over with overwrite=True (--overwrite) or in "
                f"another directory")

    def restore_latest(self, abstract_state: Callable[[dict], Any] | Any, config: Mapping[str, Any] | None = None,
                       seeds: list[int] | None = None) -> Restored | None:
        """The newest intact step restored (None: no run); see ``find`` for the checks.

        ``abstract_state`` is the runner state's shapes (``jax.ShapeDtypeStruct``s), or a
        function of the step's metadata that returns them. A step that passes its sums but
        cannot be read is skipped like a damaged one.
        """
        while True:
            found = self.find(config, seeds)
            if found is None:
                return None
            step, meta = found
            run = self.current_run()
            abstract = abstract_state(meta) if callable(abstract_state) else abstract_state
            try:
                state = self._orbax().restore(os.path.join(self._step_dir(run, step), STATE), abstract)
            except Exception as err:  # noqa: BLE001 - any read failure means this step is unusable
                older = [s for s in self.run_steps(run) if s < step]
                self._damaged(run, step, _Damaged(f"its state cannot be read: {_first_line(err)}"),
                              older[-1] if older else None)
                continue
            return Restored(step=step, state=state, history=meta["history"], meta=meta)

    # ----- writing -------------------------------------------------------------------------
    def begin(self, config: Mapping[str, Any], seeds: list[int] | None, *, continue_run: bool,
              shards: int | None = None) -> None:
        """Chooses where ``save`` writes: the current run (``continue_run``) or a new one after it.

        ``shards``: the devices the state is split over (None: one device, no mesh),
        recorded so that a restore on another count can convert the layout.
        """
        current = self.current_run()
        if continue_run and current is not None:
            self._write_run = current
        else:
            self._write_run = max(self.runs(), default=0) + 1
        self._meta_fields = {"config": _jsonable(dict(config)), "seeds": None if seeds is None else list(seeds),
                             "shards": shards}
        if _lead():
            self._clean_leftovers()
        _barrier("mjx_picker checkpoint begin")

    def save(self, step: int, state, history: list[dict]) -> None:
        """Writes ``step`` atomically, then drops what it supersedes (older steps, older runs).

        On several processes every process calls it with its part of the same global state.
        """
        if self._write_run is None:
            raise RuntimeError("Checkpoints.begin must be called before save")
        run_dir = self._run_dir(self._write_run)
        # One temporary name for every process: process 0's random suffix, shared.
        tmp = os.path.join(run_dir, f"{_TMP}step-{step:06d}-{_shared_token()}")
        if _lead():
            os.makedirs(tmp)
        _barrier("mjx_picker checkpoint save")
        checkpointer = self._orbax()
        checkpointer.save(os.path.join(tmp, STATE), state)
        checkpointer.wait_until_finished()
        _barrier("mjx_picker checkpoint saved")
        meta = {"step": step, **self._meta_fields, "history": history}
        final = self._step_dir(self._write_run, step)
        if _lead():
            _write(os.path.join(tmp, META), json.dumps(meta).encode())
            _write(os.path.join(tmp, SUMS), _sums(tmp).encode())
            _sync_dir(tmp)
            self._publish(tmp, final)
        _barrier("mjx_picker checkpoint published")  # every process now lists the step
        self._checked[(self._write_run, step)] = meta
        self._prune(step)

    def _publish(self, tmp: str, final: str) -> None:
        """Renames a finished step into place (a damaged step of the same number is moved out first)."""
        if os.path.exists(final):
            _discard(final)
        os.rename(tmp, final)
        _sync_dir(os.path.dirname(final))

    def _prune(self, written: int) -> None:
        run = self._write_run
        steps = self.run_steps(run)
        # Steps after the one just written are damaged ones a resume fell back over.
        stale = [s for s in steps if s > written]
        kept = [s for s in steps if s <= written][-self.keep:]
        for s in steps:
            if s in stale or s not in kept:
                if _lead():
                    _discard(self._step_dir(run, s))
                self._checked.pop((run, s), None)
        if _lead():
            for other in self.runs():
                if other != run:
                    _discard(self._run_dir(other))

    def _clean_leftovers(self) -> None:
        """Removes temporary and half-deleted entries that a killed process left."""
        for parent in [self.directory] + [self._run_dir(r) for r in self.runs()]:
            try:
                names = os.listdir(parent)
            except FileNotFoundError:
                continue
            for name in names:
                if name.startswith((_TMP, _TRASH)):
                    shutil.rmtree(os.path.join(parent, name), ignore_errors=True)

    def _orbax(self):
        if self._checkpointer is None:
            import orbax.checkpoint as ocp
            self._checkpointer = ocp.StandardCheckpointer()
        return self._checkpointer


def _lead() -> bool:
    """Whether this process writes the files that are not orbax's (always, on one process)."""
    return jax.process_index() == 0


def _barrier(name: str) -> None:
    """Waits for every process of a multi-process run (nothing on one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


def _shared_token() -> str:
    """A random hex token, process 0's on every process of a multi-process run."""
    token = uuid.uuid4().int & 0xFFFFFFFF
    if jax.process_count() > 1:
        import numpy as np
        from jax.experimental import multihost_utils
        token = int(multihost_utils.broadcast_one_to_all(np.uint32(token)))
    return f"{token:08x}"


def _seeds(seeds) -> str:
    return "none (a train run)" if seeds is None else repr(list(seeds))


def _first_line(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:200] if text else ''}"


def _files(root: str) -> list[str]:
    out = []
    for folder, _, names in os.walk(root):
        for name in names:
            out.append(os.path.relpath(os.path.join(folder, name), root).replace(os.sep, "/"))
    return sorted(out)


def _digest(path: str, sync: bool = False) -> str:
    with open(path, "rb") as f:
        if sync:
            os.fsync(f.fileno())
        return hashlib.file_digest(f, "sha256").hexdigest()


def _sums(root: str) -> str:
    """``sha256sum``-style lines for every file under ``root`` (each synced to disk first)."""
    return "".join(f"{_digest(os.path.join(root, rel), sync=True)}  {rel}\n" for rel in _files(root) if rel != SUMS)


def _verify(step_dir: str) -> dict:
    """The step's metadata once every file listed in its sums matches; raises _Damaged."""
    try:
        with open(os.path.join(step_dir, SUMS)) as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise _Damaged(f"{SUMS} is missing") from None
    except (OSError, UnicodeDecodeError) as err:
        raise _Damaged(f"{SUMS} cannot be read: {err}") from None
    listed = {}
    for line in lines:
        digest, sep, rel = line.partition("  ")
        if not sep or not re.fullmatch(r"[0-9a-f]{64}", digest) or not rel or ".." in rel.split("/"):
            raise _Damaged(f"{SUMS} is malformed")
        listed[rel] = digest
    if META not in listed or not any(rel.startswith(STATE + "/") for rel in listed):
        raise _Damaged(f"{SUMS} does not list {META} and the state")
    for rel, digest in listed.items():
        path = os.path.join(step_dir, *rel.split("/"))
        try:
            actual = _digest(path)
        except FileNotFoundError:
            raise _Damaged(f"{rel} is missing") from None
        except OSError as err:
            raise _Damaged(f"{rel} cannot be read: {err}") from None
        if actual != digest:
            raise _Damaged(f"{rel} does not match its sha256")
    try:
        with open(os.path.join(step_dir, META)) as f:
            meta = json.load(f)
        meta["config"], meta["history"]  # noqa: B018 - both must be there
    except (ValueError, KeyError, TypeError) as err:
        raise _Damaged(f"{META} is unreadable: {err}") from None
    return meta


def _write(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _sync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot sync a directory
        pass
    finally:
        os.close(fd)


def _discard(path: str) -> None:
    """Deletes a step or run directory: renamed out of sight first, so it is never seen half-deleted."""
    parent = os.path.dirname(path)
    trash = os.path.join(parent, f"{_TRASH}{os.path.basename(path)}-{uuid.uuid4().hex[:8]}")
    try:
        os.rename(path, trash)
    except FileNotFoundError:
        return
    _sync_dir(parent)
    shutil.rmtree(trash, ignore_errors=True)
