"""`vsensor tune` never loses a study: guarded --out, checked and repaired storages, trials of
dead workers marked failed, clean Ctrl-C. The fault-injection tests run the real command in a
subprocess and kill it (SIGKILL, SIGINT to its process group) in the middle of a trial."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch
from real_data import real_windows

from vsensor_env import cli
from vsensor_env.commands import tune as tune_cmd
from zoo.tuning import (
    JournalLock,
    SearchSpace,
    TuneConfig,
    best_summary,
    check_storage,
    fail_dead_trials,
    make_storage,
    run_study,
)

torch.set_num_threads(1)
RUNNING, FAIL = optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.FAIL
TINY = SearchSpace(batch_size=(16, 16), lr=(1e-3, 1e-2), n_layers=(1, 2), n_neurons=(8, 16))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def windows(tmp_path_factory) -> Path:
    X, y = real_windows(700, window=5, n_episodes=1, seed=4)
    path = tmp_path_factory.mktemp("data") / "win.npz"
    np.savez(path, X=X, y=y)
    return path


def _argv(data: Path, out: Path, *extra: str) -> list[str]:
    return [
        "tune", "--data", str(data), "--out", str(out), "--quiet", "--startup-trials", "2",
        "--space", "n_layers=1:2", "--space", "n_neurons=8:16", "--space", "batch_size=16:16",
        *extra,
    ]  # fmt: skip


def _run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="vsensor")
    tune_cmd.add_parser(parser.add_subparsers(dest="command"))
    return tune_cmd.run(parser.parse_args(argv))


def _short(data: Path, out: Path, *extra: str) -> list[str]:
    return _argv(data, out, "--trials", "1", "--max-epochs", "2", "--patience", "2", *extra)


def _study(journal: Path, name: str = "vsensor-mlp-win") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=make_storage(str(journal)))


# ------------------------------------------------------------------ 1. --out vs the storage
@pytest.mark.parametrize(
    "case", ["same", "other-spelling", "hard-link", "journal-name", "sqlite", "the-data"]
)
def test_out_that_would_overwrite_the_study_is_refused_before_any_work(
    case: str, windows: Path, tmp_path: Path
) -> None:
    journal = tmp_path / "best.optuna-journal.log"  # the default journal of --out best.json
    assert _run_cli(_short(windows, tmp_path / "best.json")) == 0
    before = journal.read_bytes()
    storage, out = str(journal), journal
    if case == "other-spelling":
        (tmp_path / "sub").mkdir()
        out = tmp_path / "sub" / ".." / "." / journal.name
    elif case == "hard-link":
        out = tmp_path / "alias.json"
        os.link(journal, out)
    elif case == "journal-name":  # --out given the default journal's name, no --storage
        storage = None
    elif case == "sqlite":
        storage, out = f"sqlite:///{tmp_path / 'study.db'}", tmp_path / "x" / ".." / "study.db"
    elif case == "the-data":
        out = windows
    argv = _argv(windows, out, "--trials", "1") + (["--storage", storage] if storage else [])
    with pytest.raises(ValueError, match="--out") as err:
        _run_cli(argv)
    assert "\n" not in str(err.value)
    assert journal.read_bytes() == before  # the study is intact
    assert not (tmp_path / "study.db").exists()  # refused before the storage was touched
    assert not (tmp_path / "best.optuna-journal.optuna-journal.log").exists()


# ------------------------------------------------------------------ 2. cut-off last record
def test_journal_lock_holds_ctrl_c_and_sigterm_back_until_it_is_released(tmp_path: Path) -> None:
    link = tmp_path / "j.log.lock"  # Optuna's symlink lock
    got: list[int] = []
    old_term = signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    try:
        lock = JournalLock(str(tmp_path / "j.log"))
        assert lock.acquire() and link.is_symlink()
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the plain lock raises KeyboardInterrupt here, with the link left
        assert link.is_symlink() and got == []
        with pytest.raises(KeyboardInterrupt):
            lock.release()
        assert not link.is_symlink() and got == [signal.SIGTERM]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        lock.acquire()  # nothing held back: a quiet release
        lock.release()
        assert got == [signal.SIGTERM] and not link.is_symlink()
    finally:
        signal.signal(signal.SIGTERM, old_term)


def test_journal_with_an_incomplete_last_record_is_repaired_and_resumes(
    windows: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "best.json"
    journal = tmp_path / "best.optuna-journal.log"
    assert _run_cli(_short(windows, out, "--trials", "2")) == 0
    whole = journal.read_bytes()
    cut = whole[:-25]  # power loss in the middle of the last record
    journal.write_bytes(cut)
    capsys.readouterr()

    assert _run_cli(_short(windows, out)) == 0
    err = capsys.readouterr().err
    assert "removed its incomplete last record" in err
    backups = list(tmp_path.glob("best.optuna-journal.log.*.bak"))
    assert len(backups) == 1 and backups[0].read_bytes() == cut
    repaired = journal.read_bytes()
    assert repaired.startswith(cut[: cut.rindex(b"\n") + 1]) and repaired.endswith(b"\n")
    # a fresh reader loads every record, and the study went on with a third trial
    study = _study(journal)
    assert len(study.trials) == 3 and study.trials[2].state == optuna.trial.TrialState.COMPLETE
    assert all(t.state != RUNNING for t in study.trials)
    assert json.loads(out.read_text())["n_trials"] == 3


def test_journal_damaged_in_the_middle_is_refused_with_the_line(
    windows: Path, tmp_path: Path
) -> None:
    out = tmp_path / "best.json"
    journal = tmp_path / "best.optuna-journal.log"
    assert _run_cli(_short(windows, out)) == 0
    lines = journal.read_bytes().splitlines(keepends=True)
    lines[3] = lines[3][:20] + lines[4]  # what appending onto a cut record used to produce
    journal.write_bytes(b"".join(lines[:4] + lines[5:]))
    with pytest.raises(ValueError, match=r"is damaged and cannot be loaded \(line 4") as err:
        _run_cli(_short(windows, out))
    assert "head -n 3" in str(err.value) and "\n" not in str(err.value)


# ------------------------------------------------------------------ 5. bad storages
def _not_a_journal(tmp_path: Path, kind: str, windows: Path) -> str:
    path = tmp_path / f"storage-{kind}"
    if kind == "json":
        path.write_text(json.dumps({"model": "mlp", "value": 0.1}, indent=2) + "\n")
    elif kind == "one-line-json":  # no newline: today's code appended the study to it
        path.write_text('{"model": "mlp"}')
    elif kind == "dataset":
        path.write_bytes(windows.read_bytes())
    elif kind == "sqlite-as-path":
        run_study(
            TuneConfig(
                model="mlp",
                X=np.zeros((12, 5, 4)),
                y=np.zeros((12, 4)),
                space=TINY,
                storage=f"sqlite:///{path}",
                study_name="s",
                fixed_params={"max_epochs": 1},
            ),  # fmt: skip
            n_trials=1,
        )
    return str(path)


@pytest.mark.parametrize(
    ("storage", "message"),
    [
        ("postgresql://nobody@127.0.0.1:1/x", "cannot open storage postgresql://nobody@127.0.0.1"),
        ("sqlite:////no/such/dir/x.db", "directory '/no/such/dir' does not exist"),
        ("foo://bar", "unknown database kind 'foo'"),
        ("json", "is not an Optuna journal"),
        ("one-line-json", "is not an Optuna journal"),
        ("dataset", "is not an Optuna journal"),
        ("sqlite-as-path", "is an SQLite database, not an Optuna journal; use --storage sqlite:"),
    ],
)
def test_bad_storage_is_a_one_line_error_before_any_work(
    storage: str, message: str, windows: Path, tmp_path: Path, capsys
) -> None:
    if "://" not in storage:
        storage = _not_a_journal(tmp_path, storage, windows)
    before = Path(storage).read_bytes() if "://" not in storage else None
    t0 = time.perf_counter()
    rc = cli.main(["tune", *_argv(windows, tmp_path / "best.json")[1:], "--storage", storage])
    err = capsys.readouterr().err
    assert rc == 2 and time.perf_counter() - t0 < 30
    assert err.startswith("vsensor tune: error: ") and err.count("\n") == 1, err
    assert message in err
    if before is not None:
        assert Path(storage).read_bytes() == before  # not written to
    assert not (tmp_path / "best.json").exists()


def test_check_storage_accepts_new_and_empty_journals(tmp_path: Path) -> None:
    assert check_storage(str(tmp_path / "new" / "study.log")) == []
    (tmp_path / "empty.log").touch()
    assert check_storage(str(tmp_path / "empty.log")) == []
    with pytest.raises(ValueError, match="is a directory"):
        check_storage(str(tmp_path))


# ------------------------------------------------------------------ 3. dead workers
def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_running_trials_of_dead_workers_are_marked_failed(tmp_path: Path) -> None:
    study = optuna.create_study(storage=make_storage(str(tmp_path / "s.log")), study_name="s")
    me = {"worker_host": socket.gethostname(), "worker_pid": os.getpid()}
    start = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
    attrs = [
        {**me, "worker_pid": _dead_pid(), "worker_start": None},  # killed
        {**me, "worker_start": start},  # alive: this process
        {**me, "worker_host": "elsewhere", "worker_start": None},  # not ours to judge
        {**me, "worker_start": start + 1},  # the pid now belongs to another process
        {},  # never recorded by a worker
    ]
    for a in attrs:
        trial = study.ask()
        for key, value in a.items():
            trial.set_user_attr(key, value)
    assert fail_dead_trials(study, min_age_s=0.0) == [0, 3, 4]
    assert [t.state for t in study.trials] == [FAIL, RUNNING, RUNNING, FAIL, FAIL]
    assert "is gone" in study.trials[0].user_attrs["fail_reason"]
    assert fail_dead_trials(study, min_age_s=0.0) == []  # idempotent


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used")
def test_rdb_heartbeat_fails_trials_of_silent_workers_on_other_hosts(tmp_path: Path) -> None:
    X, y = real_windows(700, window=5, n_episodes=1, seed=4)
    cfg = TuneConfig(
        model="mlp", X=X, y=y, storage=f"sqlite:///{tmp_path / 's.db'}", study_name="s",
        space=TINY, fixed_params={"max_epochs": 2, "patience": 2}, n_startup_trials=1,
        heartbeat_interval=1, grace_period=1,
    )  # fmt: skip
    storage = cfg.open_storage()
    study = optuna.create_study(study_name="s", storage=storage)
    lost = study.ask()
    lost.set_user_attr("worker_host", "a-machine-that-lost-power")
    lost.set_user_attr("worker_pid", 1)
    storage.record_heartbeat(lost._trial_id)
    time.sleep(2.5)
    study = run_study(cfg, n_trials=1)
    assert [t.state.name for t in study.trials] == ["FAIL", "COMPLETE"]
    summary = best_summary(study, cfg)
    assert (summary["n_failed"], summary["n_running"], summary["n_complete"]) == (1, 0, 1)


# ------------------------------------------------------------------ 6. fault injection
def _spawn(argv: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "vsensor_env.cli", *argv],
        cwd=REPO,
        env=env,
        start_new_session=True,  # its own process group, as a terminal job
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_running(
    journal: Path, n: int, proc: subprocess.Popen, *, reports: int = 3, timeout: float = 90
) -> list:
    """The RUNNING trials once ``n`` of them are training (``reports`` epochs reported)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.3)
        if not journal.exists() or not journal.stat().st_size:
            continue
        try:
            running = _study(journal).get_trials(states=(RUNNING,))
        except (KeyError, ValueError):  # the study is being created
            continue
        running = [
            t
            for t in running
            if "worker_pid" in t.user_attrs and len(t.intermediate_values) >= reports
        ]
        if len(running) >= n:
            if not reports:
                time.sleep(0.5)  # well into training
            return running
    raise AssertionError(f"no {n} running trial(s) after {timeout} s")


def _group_alive(pgid: int) -> list[str]:
    """Processes of the group that still run (zombies waiting for init do not)."""
    ps = subprocess.run(["ps", "-o", "pid=,stat=", "-g", str(pgid)], capture_output=True, text=True)
    return [ln for ln in ps.stdout.splitlines() if ln.split()[1][0] not in "ZX"]


LONG = ("--max-epochs", "300", "--patience", "300")
# A worker killed while it holds the journal's lock stalls the others for the lock's 30 s grace
# period (Optuna's symlink lock). Without a pruner a training worker writes nothing, so the
# SIGKILL tests kill it outside the lock.
SILENT = ("--pruner", "none")


def test_sigkilled_worker_trial_is_failed_on_resume_and_the_study_goes_on(
    windows: Path, tmp_path: Path
) -> None:
    out, journal = tmp_path / "best.json", tmp_path / "best.optuna-journal.log"
    proc = _spawn(_argv(windows, out, "--trials", "1", *LONG, *SILENT))
    (trial,) = _wait_running(journal, 1, proc, reports=0)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert _study(journal).trials[0].state == RUNNING  # what the old code kept for ever

    resume = subprocess.run(
        [sys.executable, "-m", "vsensor_env.cli", *_short(windows, out)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert resume.returncode == 0, resume.stderr
    assert f"trial 0 marked failed: its worker (pid {proc.pid} on" in resume.stderr
    best = json.loads(out.read_text())
    assert (best["n_trials"], best["n_failed"], best["n_running"], best["n_complete"]) == (
        2,
        1,
        0,
        1,
    )
    assert "1 failed, 0 running" in resume.stdout
    study = _study(journal)
    assert study.trials[0].state == FAIL and study.best_trial.number == 1


@pytest.mark.parametrize("how", ["ctrl-c", "sigint-to-parent", "sigkill-to-parent"])
def test_stopping_a_parallel_run_stops_every_worker_and_records_their_trials(
    how: str, windows: Path, tmp_path: Path
) -> None:
    out, journal = tmp_path / "best.json", tmp_path / "best.optuna-journal.log"
    proc = _spawn(_argv(windows, out, "--trials", "4", "--workers", "2", *LONG))
    _wait_running(journal, 2, proc)
    t0 = time.monotonic()
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
    else:  # `kill -INT PID` or the OOM killer: the workers are not signalled by anyone else
        os.kill(proc.pid, signal.SIGINT if how == "sigint-to-parent" else signal.SIGKILL)
    _, err = proc.communicate(timeout=30)
    while _group_alive(proc.pid) and time.monotonic() - t0 < 10:
        time.sleep(0.2)
    assert time.monotonic() - t0 < 10
    assert _group_alive(proc.pid) == []  # no orphan worker
    if how == "sigkill-to-parent":
        assert proc.returncode == -signal.SIGKILL
    else:
        assert proc.returncode == 130
        assert err.rstrip().endswith("interrupted") and "Traceback" not in err, err
    time.sleep(0.5)  # let the workers' last journal records land
    states = [t.state for t in _study(journal).trials]
    assert len(states) >= 2 and RUNNING not in states and states.count(FAIL) >= 2


def test_killed_worker_of_a_parallel_run_is_reported_and_its_trial_failed(
    windows: Path, tmp_path: Path
) -> None:
    out, journal = tmp_path / "best.json", tmp_path / "best.optuna-journal.log"
    # trials long enough to be killed mid-way, short enough for the survivor to finish soon
    short = ("--max-epochs", "100", "--patience", "100")
    proc = _spawn(_argv(windows, out, "--trials", "2", "--workers", "2", *short, *SILENT))
    victim, *_ = _wait_running(journal, 2, proc, reports=0)
    os.kill(victim.user_attrs["worker_pid"], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)  # the other worker finishes its trial
    assert proc.returncode == 1
    assert "was killed by SIGKILL" in err and f"trial(s) [{victim.number}] marked failed" in err
    best = json.loads(out.read_text())
    assert (best["n_complete"], best["n_failed"], best["n_running"]) == (1, 1, 0)
