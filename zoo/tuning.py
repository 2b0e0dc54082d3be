"""Hyperparameter search with Optuna (paper sec. 2.4, Table 2).

* Sampler: TPE (Bayesian optimisation; ``n_startup_trials`` random trials first, as in the
  paper), ``constant_liar`` so that parallel workers do not all try the same point.
* Space (:class:`SearchSpace`, defaults = paper Table 2): batch size 16-4096 (log), learning
  rate 1e-6-0.1 (log), layers 1-100, neurons per layer 10-400, optimizer in {SGD, Adam,
  RMSprop, Adadelta, Adagrad}. Every bound can be overridden (``space.replace(...)`` or
  ``--space n_layers=1:3`` on the command line).
* Objective: K-fold (default 3) cross-validated MAE in normalised units, from
  :func:`zoo.cross_validate` (contiguous folds). The fold MAEs are aggregated with
  ``aggregate``:

  - ``"mean"`` (the **default**): the mean fold MAE;
  - ``"mean-std"``: mean minus standard deviation, **what the paper uses**. Minimising it
    rewards configurations whose folds disagree a lot, i.e. unstable ones, which is why it is
    not the default;
  - ``"mean+std"``: a pessimistic score preferring stable configurations.

* Pruning (``pruner``, see :data:`PRUNERS`):

  - ``"median"``: every epoch reports the fold model's validation loss at step
    ``fold * max_epochs + epoch``; Optuna's ``MedianPruner`` stops trials worse than the
    median of the completed trials at the same step, once 5 trials have completed;
  - ``"sha"``: asynchronous successive halving on the first fold. Fold 0 reports its best
    validation loss so far at step ``epoch``; at the rungs (epochs 10, 30, 90, 270, 810) a
    trial goes on only if it is in the best third of the trials that reached that rung, and
    the end of fold 0 is the last rung, so folds 1 and 2 are only trained for configurations
    that are competitive on fold 0. A trial that completes has run the whole protocol, so its
    value is the full K-fold CV MAE, comparable with any other pruner's;
  - ``"none"``: every trial runs all folds to the end.

* Storage: any Optuna storage URL (``sqlite:///x.db``, ``postgresql://user@host/db`` for
  several machines) or a file path, which becomes a ``JournalFileBackend`` log (safe for several
  processes on one host). Studies are created with ``load_if_exists``, so re-running resumes.
  :func:`check_storage` validates a storage before any work: a bad URL, an unreachable server
  or a file that is not an Optuna journal is a one-line ``ValueError``; a journal whose last
  record was cut off by a crash is repaired (the incomplete line is removed under the journal's
  lock, after a backup copy).
* Dead workers: each trial records its worker's host, pid and process start time. At the start
  and end of :func:`run_study`, RUNNING trials whose worker process on this host is gone are
  marked FAIL (:func:`fail_dead_trials`); RDB storages also get Optuna's heartbeat, which fails
  the trials of workers on any machine that stopped beating for ``grace_period`` seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import logging
import math
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from zoo._files import replace_on_success
from zoo.base import OPTIMIZER_NAMES, resolve_optimizer
from zoo.presets import DEFAULT_PRUNER, PRUNERS

__all__ = [
    "AGGREGATES",
    "DEFAULT_AGGREGATE",
    "DEFAULT_PRUNER",
    "JOURNAL_SUFFIX",
    "JournalLock",
    "PAPER_SPACE",
    "PRUNERS",
    "SearchSpace",
    "TuneConfig",
    "WorkerError",
    "aggregate_folds",
    "best_summary",
    "check_out_path",
    "check_storage",
    "dashboard_hint",
    "default_storage",
    "export_best",
    "fail_dead_trials",
    "make_objective",
    "make_storage",
    "masked_url",
    "rdb_url",
    "split_study_spec",
    "run_study",
    "storage_file",
    "trial_counts",
]

_log = logging.getLogger(__name__)

AGGREGATES: dict[str, Callable[[np.ndarray], float]] = {
    "mean": lambda m: float(np.mean(m)),
    "mean-std": lambda m: float(np.mean(m) - np.std(m)),
    "mean+std": lambda m: float(np.mean(m) + np.std(m)),
}
DEFAULT_AGGREGATE = "mean"


def aggregate_folds(fold_mae: Sequence[float], how: str = DEFAULT_AGGREGATE) -> float:
    """Objective value from the fold MAEs (see module docstring)."""
    if how not in AGGREGATES:
        raise ValueError(f"unknown aggregate {how!r}; allowed: {', '.join(AGGREGATES)}")
    return AGGREGATES[how](np.asarray(fold_mae, dtype=np.float64))


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """Bounds of the search (inclusive); defaults are the paper's Table 2."""

    batch_size: tuple[int, int] = (16, 4096)
    lr: tuple[float, float] = (1e-6, 0.1)
    n_layers: tuple[int, int] = (1, 100)
    n_neurons: tuple[int, int] = (10, 400)
    optimizers: tuple[str, ...] = OPTIMIZER_NAMES

    def __post_init__(self) -> None:
        for name in ("batch_size", "n_layers", "n_neurons"):
            lo, hi = getattr(self, name)
            if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi):
                raise ValueError(f"{name} bounds {(lo, hi)!r} must be integers 1 <= low <= high")
        lo, hi = self.lr
        if not (0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"lr bounds {(lo, hi)!r} must satisfy 0 < low <= high")
        if not self.optimizers:
            raise ValueError("optimizers must not be empty")
        object.__setattr__(self, "optimizers", tuple(resolve_optimizer(o) for o in self.optimizers))

    @classmethod
    def for_model(cls, model: str) -> SearchSpace:
        """Paper Table 2 for ``mlp``; the same with shallower depth for ``cnn1d`` (1-8 layers)
        and ``gru`` (1-4 layers, 8-256 units), where 100 layers make no sense."""
        if model == "cnn1d":
            return cls(n_layers=(1, 8), n_neurons=(8, 256))
        if model == "gru":
            return cls(n_layers=(1, 4), n_neurons=(8, 256))
        return cls()

    def replace(self, **overrides: Any) -> SearchSpace:
        """A copy with some bounds replaced, e.g. ``replace(n_layers=(1, 3))``."""
        fields = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f"unknown search-space field(s) {unknown}; allowed: {sorted(fields)}")
        return dataclasses.replace(self, **{k: tuple(v) for k, v in overrides.items()})

    def with_overrides(self, specs: Sequence[str]) -> SearchSpace:
        """Apply command-line overrides: ``name=low:high`` or ``optimizers=Adam,SGD``."""
        changes: dict[str, Any] = {}
        for spec in specs:
            name, sep, value = spec.partition("=")
            name = name.strip().replace("-", "_")
            if not sep:
                raise ValueError(f"bad --space {spec!r}; use name=low:high or optimizers=A,B")
            if name == "optimizers":
                changes[name] = tuple(v.strip() for v in value.split(",") if v.strip())
                continue
            lo, sep, hi = value.partition(":")
            if not sep:
                lo = hi = value  # a single value fixes the parameter
            cast = float if name == "lr" else int
            try:
                changes[name] = (cast(lo), cast(hi))
            except ValueError as exc:
                raise ValueError(f"bad --space {spec!r}: {exc}") from exc
        return self.replace(**changes)

    def suggest(self, trial: Any) -> dict[str, Any]:
        """Sample one configuration from an Optuna trial."""
        return {
            "batch_size": trial.suggest_int("batch_size", *self.batch_size, log=True),
            "lr": trial.suggest_float("lr", *self.lr, log=True),
            "n_layers": trial.suggest_int("n_layers", *self.n_layers),
            "n_neurons": trial.suggest_int("n_neurons", *self.n_neurons),
            "optimizer": trial.suggest_categorical("optimizer", list(self.optimizers)),
        }

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) for k, v in dataclasses.asdict(self).items()}


PAPER_SPACE = SearchSpace()


# ---------------------------------------------------------------------------------- storage
#: Suffix of the journal file that holds a study when no storage is given.
JOURNAL_SUFFIX = ".optuna-journal.log"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_HEAD_BYTES = 1 << 16  # a journal's first record (CREATE_STUDY) is far shorter


def default_storage(out: str | os.PathLike) -> str:
    """The embedded storage used when none is given: a journal file next to ``out``."""
    out = Path(out)
    return str(out.with_name(out.stem + JOURNAL_SUFFIX))


def rdb_url(url: str) -> str:
    """``postgresql://`` made explicit about its driver: SQLAlchemy >= 2.1 means psycopg 3 by a
    bare ``postgresql://``, while the project installs psycopg2(-binary); use whichever exists."""
    import importlib.util

    scheme, sep, rest = url.partition("://")
    if scheme in ("postgresql", "postgres"):
        driver = "psycopg" if importlib.util.find_spec("psycopg") else "psycopg2"
        return f"postgresql+{driver}://{rest}"
    return url


def _is_url(spec: str) -> bool:
    return "://" in spec


#: Query parameters that carry credentials in database URLs (libpq, SQLAlchemy drivers).
_SECRET_QUERY_KEYS = ("password", "passwd", "pwd", "secret", "token", "sslpassword")


def masked_url(spec: str) -> str:
    """Storage ``spec`` as shown in every message and written file: a URL's password (and
    any password-like query parameter) replaced by ``***``; a journal path as it is. The one
    masking function of the package: nothing prints or writes a storage URL without it."""
    import urllib.parse

    if not _is_url(spec):
        return spec
    try:
        parts = urllib.parse.urlsplit(spec)
        userinfo, at, host = parts.netloc.rpartition("@")
        if at and ":" in userinfo:
            userinfo = userinfo.partition(":")[0] + ":***"
        pairs = urllib.parse.parse_qsl(parts.query, keep_blank_values=True)
        secret = [k.lower() in _SECRET_QUERY_KEYS for k, _ in pairs]
        if not any(secret) and userinfo == parts.netloc.rpartition("@")[0]:
            return spec  # nothing to hide: exactly as given
        pairs = [(k, "***" if hide else v) for (k, v), hide in zip(pairs, secret)]
        query = urllib.parse.urlencode(pairs, safe="*") if any(secret) else parts.query
        netloc = f"{userinfo}@{host}" if at else host
        return urllib.parse.urlunsplit(parts._replace(netloc=netloc, query=query))
    except ValueError:  # unparsable: the scheme is all we show
        return spec.partition("://")[0] + "://..."


def has_credentials(spec: str) -> bool:
    """Whether storage ``spec`` names a user or a password (then files that record it are
    written readable by their owner only)."""
    return masked_url(spec) != spec or ("@" in spec.partition("://")[2].partition("/")[0])


def split_study_spec(spec: str) -> tuple[str, str]:
    """``(storage, study name)`` of ``STORAGE@NAME`` (the name may be empty). A URL is parsed
    (its user and password are not a study name): the name is an ``@`` after the host, in
    the path; a journal path that exists is taken whole."""
    import urllib.parse

    if not _is_url(spec):
        if Path(spec).exists():
            return spec, ""
        storage, at, name = spec.rpartition("@")
        return (storage, name) if at else (spec, "")
    try:
        parts = urllib.parse.urlsplit(spec)
    except ValueError as exc:
        raise ValueError(f"--study {masked_url(spec)}: bad URL ({exc})") from None
    path, at, name = parts.path.rpartition("@")
    if not at:
        return spec, ""
    return urllib.parse.urlunsplit(parts._replace(path=path)), name


def storage_file(spec: str) -> Path | None:
    """The local file holding storage ``spec``: the journal path, an SQLite URL's database
    file, or ``None`` (a server database)."""
    if not _is_url(spec):
        return Path(spec)
    if spec.startswith("sqlite"):
        try:
            from sqlalchemy.engine import make_url

            database = make_url(spec).database
        except Exception:
            return None
        if database and database != ":memory:" and not database.startswith("file:"):
            return Path(database)
    return None


def _one_line(exc: BaseException) -> str:
    """A database error as one line: the driver's own message without SQLAlchemy's notes."""
    orig = getattr(exc, "orig", None) or exc
    lines = [ln.strip() for ln in str(orig).splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith(("(Background on", "[SQL:"))]
    return " ".join(lines) or type(exc).__name__


def _open_rdb(spec: str, heartbeat_interval: int | None, grace_period: int | None) -> Any:
    import inspect

    import optuna
    import sqlalchemy.exc

    scheme = spec.partition("://")[0]
    shown = masked_url(spec)
    kwargs: dict[str, Any] = {}
    if heartbeat_interval is not None:
        kwargs["heartbeat_interval"] = int(heartbeat_interval)
        kwargs["grace_period"] = None if grace_period is None else int(grace_period)
        # optuna >= 4.9 renamed failed_trial_callback (deprecated) to heartbeat_stale_...
        params = inspect.signature(optuna.storages.RDBStorage).parameters
        name = (
            "heartbeat_stale_trial_callback"
            if "heartbeat_stale_trial_callback" in params
            else "failed_trial_callback"
        )
        kwargs[name] = _log_stale_trial
    if scheme.startswith("sqlite"):
        db = storage_file(spec)
        if db is not None and not db.parent.is_dir():
            raise ValueError(f"storage {shown}: directory {str(db.parent)!r} does not exist")
        # sqlite under several processes: wait for locks instead of failing at once
        url, engine_kwargs = spec, {"connect_args": {"timeout": 60}}
    else:
        url, engine_kwargs = rdb_url(spec), {"pool_pre_ping": True}
        if scheme.startswith("postgres"):
            # an unreachable host must fail in seconds, not after the OS's TCP timeout
            engine_kwargs["connect_args"] = {"connect_timeout": 10}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs, **kwargs)
    except sqlalchemy.exc.NoSuchModuleError:
        raise ValueError(
            f"storage {shown}: unknown database kind {scheme!r}; use sqlite:///FILE, "
            "postgresql://USER@HOST/DB, mysql+pymysql://USER@HOST/DB, or a journal file path"
        ) from None
    except sqlalchemy.exc.ArgumentError as exc:
        raise ValueError(f"storage {shown}: bad URL ({_one_line(exc)})") from None
    except ImportError as exc:
        raise ValueError(f"storage {shown}: its database driver is not installed ({exc})") from None
    except sqlalchemy.exc.SQLAlchemyError as exc:
        raise ValueError(f"cannot open storage {shown}: {_one_line(exc)}") from None
    except RuntimeError as exc:  # optuna: schema of another version ("optuna storage upgrade")
        raise ValueError(f"storage {shown}: {_one_line(exc)}") from None


def _log_stale_trial(study: Any, trial: Any) -> None:
    _log.warning("trial %d: its worker stopped sending heartbeats; marked failed", trial.number)


def _is_journal_record(line: bytes) -> bool:
    try:
        record = json.loads(line)
    except (UnicodeDecodeError, ValueError):
        return False
    return isinstance(record, dict) and "op_code" in record and "worker_id" in record


def _check_journal(path: Path) -> list[str]:
    """Refuse a file that is not an Optuna journal; repair one whose last record was cut off."""
    try:
        return _check_journal_file(path)
    except OSError as exc:
        raise ValueError(f"cannot use storage {str(path)!r}: {exc.strerror or exc}") from None


def _check_journal_file(path: Path) -> list[str]:
    if path.is_dir():
        raise ValueError(f"storage {str(path)!r} is a directory; give a journal file or a URL")
    if not path.exists() or path.stat().st_size == 0:
        return []
    with path.open("rb") as f:
        head = f.read(_HEAD_BYTES)
    if head.startswith(_SQLITE_MAGIC):
        raise ValueError(
            f"storage {str(path)!r} is an SQLite database, not an Optuna journal; "
            f"use --storage sqlite:///{path.resolve()}"
        )
    first, newline, _ = head.partition(b"\n")
    partial_only = not newline and len(head) < _HEAD_BYTES and first.startswith(b'{"op_code":')
    if not (partial_only or (newline and _is_journal_record(first))):
        raise ValueError(
            f"storage {str(path)!r} is not an Optuna journal (its first line is not a journal "
            "record); give the journal of a study or a new file name"
        )
    return _repair_tail(path)


@contextlib.contextmanager
def _signal_handler(handler: Any, signums: Sequence[int] = (signal.SIGINT,)) -> Iterator[None]:
    """Set the handler of ``signums`` for a block (main thread only; elsewhere a no-op: Python
    runs handlers in the main thread). A handler set outside Python (``getsignal`` gives None)
    cannot be put back, so it is left alone."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: h for s in signums if (h := signal.getsignal(s)) is not None}
    for signum in old:
        signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, h in old.items():
            signal.signal(signum, h)


class _HeldBackSignals:
    """Hold SIGINT and SIGTERM back from the moment this is made until :meth:`deliver`."""

    def __init__(self) -> None:
        self._caught: list[int] = []
        self._handling = contextlib.ExitStack()
        self._handling.enter_context(_signal_handler(self._record, (signal.SIGINT, signal.SIGTERM)))

    def _record(self, signum: int, frame: Any) -> None:
        self._caught.append(signum)

    def deliver(self) -> None:
        """Put the handlers back, then raise the signals that came meanwhile (once each; every
        handler runs even when an earlier one raised, and the first exception is re-raised)."""
        self._handling.close()
        first: BaseException | None = None
        for signum in dict.fromkeys(self._caught):
            try:
                signal.raise_signal(signum)
            except BaseException as exc:  # KeyboardInterrupt, SystemExit, ...
                first = first or exc
        if first is not None:
            raise first


class JournalLock:
    """Optuna's journal lock (``JournalFileSymlinkLock``) that Ctrl-C cannot leave behind.

    Optuna takes the lock with ``acquire(); try: ...; finally: release()``. A KeyboardInterrupt
    raised just after ``acquire`` made the lock link, or inside ``release`` before it removed
    it, leaves the link, and every other process then stalls for the lock's 30 s grace period.
    Here SIGINT and SIGTERM are held back from ``acquire`` to the end of ``release`` and raised
    right after it, outside the lock. Only SIGKILL can still leave a held lock.
    """

    def __init__(self, path: str, *, grace_period: int | None = 30) -> None:
        from optuna.storages.journal import JournalFileSymlinkLock

        self._lock = JournalFileSymlinkLock(path, grace_period=grace_period)
        self._held_back: _HeldBackSignals | None = None

    def acquire(self) -> bool:
        held_back = _HeldBackSignals()
        try:
            got = self._lock.acquire()
        except BaseException:
            held_back.deliver()
            raise
        self._held_back = held_back
        return got

    def release(self) -> None:
        held_back, self._held_back = self._held_back, None
        try:
            self._lock.release()
        finally:
            if held_back is not None:
                held_back.deliver()


def _repair_tail(path: Path) -> list[str]:
    """Drop an incomplete last line, which only a write that never finished leaves behind.

    Optuna's writers append whole ``\\n``-terminated records under the journal's lock and its
    readers skip an unterminated last line, so that line is an operation no process ever saw:
    removing it loses nothing that the study shows, and it is the only way to make the file
    appendable again (the next record would be glued onto it and the journal would become
    unreadable). The check is repeated under the same lock, so a record that a live process is
    writing right now is never cut. A copy of the original is kept next to it.
    """
    from optuna.storages.journal._file import get_lock_file

    if _last_byte(path) in (b"", b"\n"):
        return []
    with get_lock_file(JournalLock(str(path))):
        size = path.stat().st_size
        if _last_byte(path) in (b"", b"\n"):
            return []
        cut = _after_last_newline(path, size)
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        backup = path.with_name(f"{path.name}.{stamp}.bak")
        shutil.copy2(path, backup)
        os.truncate(path, cut)
    return [
        f"journal {str(path)!r}: removed its incomplete last record ({size - cut} bytes left by "
        f"a write that never finished, e.g. power loss or a full disk); original kept in "
        f"{str(backup)!r}"
    ]


def _last_byte(path: Path) -> bytes:
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return b""
        f.seek(-1, os.SEEK_END)
        return f.read(1)


def _after_last_newline(path: Path, size: int) -> int:
    with path.open("rb") as f:
        pos = size
        while pos > 0:
            step = min(pos, 1 << 16)
            f.seek(pos - step)
            found = f.read(step).rfind(b"\n")
            if found >= 0:
                return pos - step + found + 1
            pos -= step
    return 0


def _first_bad_line(path: Path) -> tuple[int, str] | None:
    """(1-based line number, problem) of the first line that is not a journal record."""
    with path.open("rb") as f:
        for number, line in enumerate(f, start=1):
            if not line.endswith(b"\n"):
                return number, "the line is incomplete"
            if not _is_journal_record(line):
                return number, "the line is not a journal record"
    return None


def _open_journal(path: Path) -> Any:
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path), lock_obj=JournalLock(str(path))))
    except OSError as exc:
        raise ValueError(f"cannot use storage {str(path)!r}: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        bad = _first_bad_line(path)
        where = f"line {bad[0]}: {bad[1]}" if bad else _one_line(exc)
        keep = f"head -n {bad[0] - 1} {path} > fixed.log" if bad and bad[0] > 1 else None
        hint = f"; the records before it can be saved with `{keep}`" if keep else ""
        raise ValueError(
            f"journal {str(path)!r} is damaged and cannot be loaded ({where}){hint}"
        ) from None


def check_storage(spec: str) -> list[str]:
    """Validate storage ``spec`` before any work; returns notes on repairs it made.

    URLs are opened (tables are created if missing) and closed again: an unknown scheme, a
    missing driver, an unreachable server or a missing SQLite directory is a one-line
    ``ValueError``. A path must be a new file or an Optuna journal: anything else (a JSON file,
    a dataset, an SQLite file) is refused, and an incomplete last record is removed (see
    :func:`_repair_tail`).
    """
    if _is_url(spec):
        storage = _open_rdb(spec, None, None)
        storage.engine.dispose()
        return []
    return _check_journal(Path(spec))


def make_storage(
    spec: str, *, heartbeat_interval: int | None = None, grace_period: int | None = None
) -> Any:
    """An Optuna storage from a URL (RDB) or a file path (journal file).

    heartbeat_interval, grace_period: Optuna's heartbeat for RDB storages [s]: a worker
        refreshes its running trial's heartbeat every ``heartbeat_interval``; a RUNNING trial
        whose heartbeat is older than ``grace_period`` (default: twice the interval) is marked
        FAIL by the next worker that starts a trial. Ignored for journal files, which have
        :func:`fail_dead_trials` instead.
    """
    if _is_url(spec):
        return _open_rdb(spec, heartbeat_interval, grace_period)
    return _open_journal(Path(spec))


def check_out_path(out: str | os.PathLike, storage: str, *, data: str | None = None) -> None:
    """Refuse an output path for the best-result JSON that would destroy the study or the
    data: the storage's file (by any path), an existing journal or SQLite file, ``data``."""
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a directory; give a .json file name")
    if out.name.endswith(JOURNAL_SUFFIX):
        raise ValueError(
            f"--out {str(out)!r}: names ending in {JOURNAL_SUFFIX} are for study journals; "
            "give a .json file name"
        )
    target = storage_file(storage)
    if target is not None and _same_file(out, target):
        raise ValueError(
            f"--out {str(out)!r} is the study's storage {masked_url(storage)!r}: writing the best "
            f"parameters there would destroy the study; give another --out, e.g. "
            f"{str(out.with_name(out.stem.split('.')[0] + '-best.json'))!r}"
        )
    if data is not None and _same_file(out, Path(data)):
        raise ValueError(f"--out {str(out)!r} is the data file; give another --out")
    if out.is_file() and out.stat().st_size > 0:
        with out.open("rb") as f:
            head = f.read(_HEAD_BYTES)
        if head.startswith(_SQLITE_MAGIC) or _is_journal_record(head.partition(b"\n")[0]):
            raise ValueError(
                f"--out {str(out)!r} holds an Optuna study; writing the best parameters there "
                "would destroy it; give another --out"
            )


def _same_file(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def dashboard_hint(storage: str) -> str:
    hidden = "; put your password back in for ***" if masked_url(storage) != storage else ""
    return (
        f"optuna-dashboard {masked_url(storage)}   (pip install optuna-dashboard; "
        f"fourbarvision[dashboard]{hidden})"
    )


# ---------------------------------------------------------------------------------- workers
def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state letter, start time in clock ticks after boot) from /proc, or None without it."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
    return fields[0], int(fields[19])


def _worker_identity() -> dict[str, Any]:
    stat = _proc_stat(os.getpid())
    return {
        "worker_host": socket.gethostname(),
        "worker_pid": os.getpid(),
        "worker_start": None if stat is None else stat[1],
    }


def _process_alive(pid: int, start: int | None) -> bool:
    """Whether the process ``pid`` started at ``start`` (clock ticks) still runs here."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, owned by someone else
    stat = _proc_stat(pid)
    if stat is None:
        return not Path("/proc/self/stat").exists()  # no /proc at all: trust kill(0)
    state, started = stat
    if state in ("Z", "X"):  # killed but not yet reaped by its parent
        return False
    return start is None or started == start  # another start time: the pid was reused


def _dead_reason(trial: Any, host: str, now: datetime.datetime, min_age_s: float) -> str | None:
    attrs = trial.user_attrs
    if "worker_host" not in attrs and "worker_pid" not in attrs:
        # a live worker records itself right after creating the trial
        started = trial.datetime_start
        if started is not None and (now - started).total_seconds() > min_age_s:
            return f"no worker recorded itself in {min_age_s:.0f} s"
        return None
    if attrs.get("worker_host") != host:
        return None  # another machine (or a trial from before hosts were recorded)
    pid = int(attrs["worker_pid"])
    if _process_alive(pid, attrs.get("worker_start")):
        return None
    return f"its worker (pid {pid} on {host}) is gone"


def fail_dead_trials(study: Any, *, min_age_s: float = 300.0, mine: bool = False) -> list[int]:
    """Mark FAIL the RUNNING trials whose worker is known to be gone; returns their numbers.

    Gone means: recorded by a worker on this host whose process no longer runs (a pid reused
    by another process counts as gone), or never recorded by a worker although the trial
    started more than ``min_age_s`` seconds ago. ``mine=True`` also fails the trials of this
    very process, for use after its own ``optimize`` has returned (a trial left RUNNING then
    was cut short while Optuna recorded its end). Trials of workers on other hosts are left to
    the RDB heartbeat. The reason is kept in the trial's ``fail_reason`` user attr.
    """
    import optuna
    from optuna.trial import TrialState

    host = socket.gethostname()
    now = datetime.datetime.now()
    failed = []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        attrs = trial.user_attrs
        if mine and (attrs.get("worker_host"), attrs.get("worker_pid")) == (host, os.getpid()):
            reason = "interrupted while its end was being recorded"
        else:
            reason = _dead_reason(trial, host, now, min_age_s)
        if reason is None:
            continue
        try:
            study._storage.set_trial_user_attr(trial._trial_id, "fail_reason", reason)
            study._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
        except optuna.exceptions.UpdateFinishedTrialError:
            continue  # finished meanwhile, or failed by another process
        _log.warning("trial %d marked failed: %s", trial.number, reason)
        failed.append(trial.number)
    return failed


# ---------------------------------------------------------------------------------- objective
#: Successive halving: first rung [epochs of fold 0] and reduction factor.
SHA_MIN_EPOCHS = 10
SHA_REDUCTION = 3


def _check_pruner(name: str) -> str:
    if name not in PRUNERS:
        raise ValueError(f"unknown pruner {name!r}; allowed: {', '.join(PRUNERS)}")
    return name


def make_objective(
    model: str,
    X: np.ndarray,
    y: np.ndarray,
    *,
    space: SearchSpace = PAPER_SPACE,
    k: int = 3,
    aggregate: str = DEFAULT_AGGREGATE,
    fixed_params: dict[str, Any] | None = None,
    seed: int = 0,
    pruner: str = DEFAULT_PRUNER,
) -> Callable[[Any], float]:
    """The Optuna objective: K-fold CV MAE (normalised) of ``model`` with sampled params.

    Each trial records user attrs: its worker (``worker_host``, ``worker_pid``,
    ``worker_start``), the ``pruner``, ``epochs`` per fold, ``cpu_s`` (CPU seconds of the
    worker) and, when it completes, ``fold_mae``, ``mae_mean`` and ``mae_std``.
    """
    import optuna

    from zoo.models import make, model_class
    from zoo.validation import cross_validate, kfold_indices

    # fail now on bad names or too little data, not once per trial
    model_class(model)
    aggregate_folds([0.0], aggregate)
    kfold_indices(len(X), k)
    _check_pruner(pruner)
    fixed = dict(fixed_params or {})
    identity = _worker_identity()

    def objective(trial: optuna.Trial) -> float:
        for key, value in {**identity, "pruner": pruner}.items():
            trial.set_user_attr(key, value)
        params = {**space.suggest(trial), **fixed}
        max_epochs = int(params.get("max_epochs", make(model).max_epochs))
        epochs = [0] * k
        fold0_best = math.inf

        def check(value: float, step: int, where: str) -> None:
            trial.report(value, step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned {where}")

        def on_epoch(fold: int, epoch: int, train_loss: float, val_loss: float) -> None:
            nonlocal fold0_best
            epochs[fold] += 1
            if pruner == "median":
                if math.isfinite(val_loss):
                    check(val_loss, fold * max_epochs + epoch, f"in fold {fold} at epoch {epoch}")
            elif pruner == "sha":
                if fold == 0:
                    if math.isfinite(val_loss):
                        fold0_best = min(fold0_best, val_loss)
                    value = fold0_best if math.isfinite(fold0_best) else math.nan
                    check(value, epoch, f"in fold 0 at epoch {epoch}")
                elif fold == 1 and epoch == 0 and epochs[0] < max_epochs:
                    # fold 0 stopped early: its final best meets the remaining rungs
                    value = fold0_best if math.isfinite(fold0_best) else math.nan
                    check(value, max_epochs - 1, "after fold 0")

        cpu0 = time.process_time()
        try:
            maes = cross_validate(
                lambda: make(model, **params), X, y, k=k, seed=seed, on_epoch=on_epoch
            )
        finally:
            trial.set_user_attr("epochs", epochs)
            trial.set_user_attr("cpu_s", round(time.process_time() - cpu0, 3))
        trial.set_user_attr("fold_mae", [float(m) for m in maes])
        trial.set_user_attr("mae_mean", float(maes.mean()))
        trial.set_user_attr("mae_std", float(maes.std()))
        value = aggregate_folds(maes, aggregate)
        return value if math.isfinite(value) else float("nan")  # NaN marks the trial failed

    return objective


# ---------------------------------------------------------------------------------- studies
@dataclasses.dataclass
class TuneConfig:
    """Everything a worker process needs (picklable for ``spawn``).

    pruner: one of :data:`PRUNERS`. timeout: seconds after which a worker starts no new trial
    (``None``: no limit). heartbeat_interval, grace_period: Optuna's heartbeat on RDB storages
    [s] (see :func:`make_storage`). stop_timeout: seconds a worker gets to record its trial
    after an interrupt before it is killed.
    """

    model: str
    X: np.ndarray
    y: np.ndarray
    storage: str
    study_name: str
    space: SearchSpace = PAPER_SPACE
    k: int = 3
    aggregate: str = DEFAULT_AGGREGATE
    fixed_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    seed: int = 0
    threads: int = 1
    n_startup_trials: int = 10
    pruner: str = DEFAULT_PRUNER
    timeout: float | None = None
    heartbeat_interval: int | None = 60
    grace_period: int | None = None
    stop_timeout: float = 10.0
    verbose: bool = False

    def __post_init__(self) -> None:
        _check_pruner(self.pruner)
        if self.timeout is not None and not self.timeout > 0:
            raise ValueError(f"timeout={self.timeout!r} must be > 0 seconds (or None)")

    def open_storage(self) -> Any:
        return make_storage(
            self.storage,
            heartbeat_interval=self.heartbeat_interval,
            grace_period=self.grace_period,
        )


class WorkerError(RuntimeError):
    """Some worker processes ended abnormally; the study itself is intact (``.study``)."""

    def __init__(self, problems: list[str], failed_trials: list[int], study: Any) -> None:
        self.problems, self.failed_trials, self.study = problems, failed_trials, study
        marked = f"; trial(s) {failed_trials} marked failed" if failed_trials else ""
        super().__init__(f"tuning worker(s) {', '.join(problems)}{marked}")


def _sampler(cfg: TuneConfig, worker: int, offset: int) -> Any:
    import optuna

    # distinct seeds per worker and per resumed run: no two processes replay the same trials
    return optuna.samplers.TPESampler(
        seed=cfg.seed + 1000 * worker + offset,
        n_startup_trials=cfg.n_startup_trials,
        constant_liar=True,
    )


def _pruner(name: str) -> Any:
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=10)
    if name == "sha":
        return optuna.pruners.SuccessiveHalvingPruner(
            min_resource=SHA_MIN_EPOCHS, reduction_factor=SHA_REDUCTION
        )
    return optuna.pruners.NopPruner()


class _NoInterruptTraceback(logging.Filter):
    """Optuna logs a trial failed by Ctrl-C with a traceback; its one-line message is enough."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.exc_info[0] is KeyboardInterrupt:
            record.exc_info = record.exc_text = None
        return True


def _optimize(cfg: TuneConfig, worker: int, n_trials: int, offset: int) -> None:
    import optuna
    import torch

    torch.set_num_threads(int(cfg.threads))  # on purpose: workers share the host's cores
    optuna.logging.set_verbosity(optuna.logging.INFO if cfg.verbose else optuna.logging.WARNING)
    for handler in logging.getLogger("optuna").handlers:
        if not any(isinstance(f, _NoInterruptTraceback) for f in handler.filters):
            handler.addFilter(_NoInterruptTraceback())
    study = optuna.load_study(
        study_name=cfg.study_name,
        storage=cfg.open_storage(),
        sampler=_sampler(cfg, worker, offset),
        pruner=_pruner(cfg.pruner),
    )
    objective = make_objective(
        cfg.model,
        cfg.X,
        cfg.y,
        space=cfg.space,
        k=cfg.k,
        aggregate=cfg.aggregate,
        fixed_params=cfg.fixed_params,
        seed=cfg.seed,
        pruner=cfg.pruner,
    )
    study.optimize(
        objective,
        n_trials=n_trials,
        timeout=cfg.timeout,
        catch=(ValueError, RuntimeError),  # one bad configuration must not end the search
        show_progress_bar=bool(cfg.verbose) and worker == 0,
    )


def _interrupt_once(signum: int, frame: Any) -> None:
    """First SIGINT/SIGTERM: KeyboardInterrupt, so Optuna records the trial as failed; later
    ones are ignored, so that recording is not cut short (the parent kills a stuck worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def _exit_with_parent(parent_pid: int) -> None:
    """Linux: SIGTERM this worker when its parent dies, even by SIGKILL (no orphans)."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # died before prctl took effect
        raise KeyboardInterrupt


def _worker_main(
    cfg: TuneConfig, data: str, worker: int, n_trials: int, offset: int, parent_pid: int
) -> None:
    signal.signal(signal.SIGINT, _interrupt_once)  # started with SIGINT ignored
    signal.signal(signal.SIGTERM, _interrupt_once)
    try:
        _exit_with_parent(parent_pid)
        with np.load(data) as z:
            cfg = dataclasses.replace(cfg, X=z["X"], y=z["y"])
        _optimize(cfg, worker, n_trials, offset)
    except KeyboardInterrupt:
        sys.exit(130)  # the trial cut short is already recorded as failed


def _stop_workers(procs: Sequence[Any], timeout: float) -> None:
    """Interrupt live workers, give them ``timeout`` s to record their trials, then kill."""
    for p in procs:
        if p.is_alive():
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGINT)  # a worker that already got one ignores it
    deadline = time.monotonic() + timeout
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.kill()
        p.join()


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def _run_workers(cfg: TuneConfig, shares: list[int], offset: int) -> list[str]:
    """Run ``len(shares)`` spawn workers to the end; returns the abnormal endings."""
    ctx = multiprocessing.get_context("spawn")  # fork + torch threads can deadlock
    tmp = Path(tempfile.mkdtemp(prefix="vsensor-tune-"))
    try:
        # the data go through a file: a small pickle lets start() return at once
        data = tmp / "windows.npz"
        np.savez(data, X=cfg.X, y=cfg.y)
        light = dataclasses.replace(cfg, X=np.empty(0), y=np.empty(0))
        procs = [
            ctx.Process(
                target=_worker_main,
                args=(light, str(data), i, s, offset, os.getpid()),
                name=f"tune-worker-{i}",
            )
            for i, s in enumerate(shares)
        ]
        try:
            for p in procs:
                # children inherit an ignored SIGINT until their own handler is installed,
                # so a Ctrl-C while they import torch gives no traceback
                with _signal_handler(signal.SIG_IGN):
                    p.start()
            for p in procs:
                p.join()
        except BaseException:
            with _signal_handler(signal.SIG_IGN):  # a second Ctrl-C must not leave orphans
                _stop_workers([p for p in procs if p.pid is not None], cfg.stop_timeout)
            raise
        return [f"{p.name} (pid {p.pid}) {_exit_text(p.exitcode)}" for p in procs if p.exitcode]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def trial_counts(study: Any) -> dict[str, int]:
    """Trials per state: ``complete``, ``pruned``, ``failed``, ``running``, ``waiting``."""
    from optuna.trial import TrialState

    names = {
        TrialState.COMPLETE: "complete",
        TrialState.PRUNED: "pruned",
        TrialState.FAIL: "failed",
        TrialState.RUNNING: "running",
        TrialState.WAITING: "waiting",
    }
    counts = dict.fromkeys(names.values(), 0)
    for t in study.get_trials(deepcopy=False):
        counts[names[t.state]] += 1
    return counts


def run_study(cfg: TuneConfig, n_trials: int, workers: int = 1) -> Any:
    """Run ``n_trials`` more trials (split over ``workers`` processes) and return the study.

    The study is created if missing and resumed otherwise; ``workers > 1`` starts that many
    ``spawn`` processes on this host, each with its own share of the trials. Before and after
    the run, trials of dead workers are marked failed (:func:`fail_dead_trials`). On
    KeyboardInterrupt every worker is stopped (trials cut short are recorded as failed) before
    it propagates. Raises :class:`WorkerError` if a worker ended abnormally.
    """
    import optuna

    if n_trials < 1:
        raise ValueError(f"n_trials={n_trials} must be >= 1")
    if workers < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    if not cfg.verbose:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    if not _is_url(cfg.storage):  # a URL is checked by opening it, just below
        for note in _check_journal(Path(cfg.storage)):
            _log.warning(note)
    storage = cfg.open_storage()
    # Create once here: concurrent create_study calls on an RDB race on the unique name.
    study = optuna.create_study(
        study_name=cfg.study_name, storage=storage, direction="minimize", load_if_exists=True
    )
    fail_dead_trials(study)
    with warnings.catch_warnings():  # RDB heartbeat; a no-op for journals
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    offset = len(study.trials)
    shares = [n_trials // workers + (i < n_trials % workers) for i in range(workers)]
    shares = [s for s in shares if s > 0]
    problems: list[str] = []
    try:
        if len(shares) == 1:
            _optimize(cfg, 0, shares[0], offset)
        else:
            problems = _run_workers(cfg, shares, offset)
    finally:
        with _signal_handler(signal.SIG_IGN):  # in-process: nothing of ours runs any more
            failed = fail_dead_trials(study, mine=len(shares) == 1)
    if problems:
        raise WorkerError(problems, sorted(failed), study)
    return study


def best_summary(
    study: Any, cfg: TuneConfig, *, counts: dict[str, int] | None = None
) -> dict[str, Any]:
    """The JSON-able result: best params (ready for ``vsensor train --params``) and context,
    with the number of trials per state (``n_complete``, ``n_pruned``, ``n_failed``,
    ``n_running``, ``n_waiting``). ``counts``: :func:`trial_counts` of ``study`` when the
    caller has them already."""
    counts = trial_counts(study) if counts is None else counts
    if not counts["complete"]:
        states = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
        raise ValueError(
            f"study {cfg.study_name!r} has no completed trial yet ({states or 'no trials'})"
        )
    best = study.best_trial
    return {
        "model": cfg.model,
        # device says where this study ran, not what the model is: train --params must work
        # on any machine.
        "params": {**best.params, **{k: v for k, v in cfg.fixed_params.items() if k != "device"}},
        "value": best.value,
        "aggregate": cfg.aggregate,
        "k": cfg.k,
        "fold_mae": best.user_attrs.get("fold_mae"),
        "best_trial": best.number,
        "n_trials": sum(counts.values()),
        **{f"n_{state}": n for state, n in counts.items()},
        "pruner": cfg.pruner,
        "study_name": cfg.study_name,
        "storage": masked_url(cfg.storage),  # credentials are never written
        "space": cfg.space.to_dict(),
    }


def export_best(summary: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write ``summary`` as JSON (atomically: a crash leaves the old file or the new one)."""
    path = Path(path)
    check_out_path(path, summary["storage"])
    path.parent.mkdir(parents=True, exist_ok=True)
    # Owner-only when it names a database server's user (host and user are not for everyone).
    private = 0o600 if has_credentials(summary["storage"]) else None
    with replace_on_success(path, mode=private) as (tmp,):
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    return path
