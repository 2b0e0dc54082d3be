"""Distributed tuning: two worker processes on one study in a real PostgreSQL server.

Uses ``VSENSOR_TEST_POSTGRES_URL`` (exported by ``.ci/postgres``); if it is unset, tries to
start a throw-away server itself; skips only if neither works.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import optuna
import pytest
from real_data import real_windows

from zoo.tuning import SearchSpace, TuneConfig, check_storage, run_study

pytestmark = pytest.mark.postgres


def _pg_bin() -> Path | None:
    candidates = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
    if candidates:
        return candidates[-1].parent
    found = shutil.which("initdb")
    return Path(found).parent if found else None


def _start_server() -> tuple[str, callable] | None:
    bindir = _pg_bin()
    if bindir is None:
        return None
    root = os.geteuid() == 0
    as_owner = ["runuser", "-u", "postgres", "--"] if root else []
    tmp = Path(tempfile.mkdtemp(prefix="vsensor-pg-test."))
    if root:
        shutil.chown(tmp, "postgres", "postgres")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]

    def run(*cmd: str) -> None:
        subprocess.run([*as_owner, *cmd], check=True, capture_output=True, timeout=60)

    def stop() -> None:
        subprocess.run(
            [*as_owner, str(bindir / "pg_ctl"), "-D", str(tmp / "data"), "-m", "immediate", "stop"],
            capture_output=True,
        )
        shutil.rmtree(tmp, ignore_errors=True)

    try:
        run(str(bindir / "initdb"), "-D", str(tmp / "data"), "-U", "postgres", "-A", "trust",
            "--no-sync")  # fmt: skip
        opts = f"-c listen_addresses=127.0.0.1 -p {port} -k {tmp} -c fsync=off"
        run(str(bindir / "pg_ctl"), "-D", str(tmp / "data"), "-l", str(tmp / "log"), "-w",
            "-o", opts, "start")  # fmt: skip
        run(str(bindir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "vt")
    except (subprocess.SubprocessError, OSError):
        stop()
        return None
    return f"postgresql://postgres@127.0.0.1:{port}/vt", stop


@pytest.fixture(scope="module")
def postgres_url() -> Iterator[str]:
    url = os.environ.get("VSENSOR_TEST_POSTGRES_URL")
    if url:
        yield url
        return
    started = _start_server()
    if started is None:
        pytest.skip(
            "no PostgreSQL: VSENSOR_TEST_POSTGRES_URL is unset and no server could be started "
            "(run `source .ci/postgres` as root, or install postgresql)"
        )
    url, stop = started
    try:
        yield url
    finally:
        stop()


def test_two_workers_share_one_study_in_postgres(postgres_url: str) -> None:
    X, y = real_windows(600, window=5, n_episodes=1, seed=5)
    name = f"pg-{uuid.uuid4().hex[:8]}"  # a reused CI database must not resume an old study
    cfg = TuneConfig(
        model="mlp", X=X, y=y, storage=postgres_url, study_name=name,
        space=SearchSpace(batch_size=(32, 64), lr=(1e-3, 1e-2), n_layers=(1, 2), n_neurons=(8, 16)),
        fixed_params={"max_epochs": 3, "patience": 3}, n_startup_trials=2, threads=1, k=2,
    )  # fmt: skip
    study = run_study(cfg, n_trials=2, workers=2)  # one trial per worker process
    assert len(study.trials) == 2
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    pids = {t.user_attrs["worker_pid"] for t in study.trials}
    assert len(pids) == 2 and os.getpid() not in pids  # two separate worker processes
    # resuming from another "machine" (a fresh storage object) continues the count
    assert len(run_study(cfg, n_trials=1).trials) == 3


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used")
def test_heartbeat_fails_the_trial_of_a_silent_machine(postgres_url: str) -> None:
    X, y = real_windows(600, window=5, n_episodes=1, seed=5)
    name = f"hb-{uuid.uuid4().hex[:8]}"
    cfg = TuneConfig(
        model="mlp", X=X, y=y, storage=postgres_url, study_name=name,
        space=SearchSpace(batch_size=(32, 64), lr=(1e-3, 1e-2), n_layers=(1, 2), n_neurons=(8, 16)),
        fixed_params={"max_epochs": 2, "patience": 2}, n_startup_trials=1, k=2,
        heartbeat_interval=1, grace_period=1,
    )  # fmt: skip
    storage = cfg.open_storage()
    study = optuna.create_study(study_name=name, storage=storage)
    lost = study.ask()  # a worker on another machine that then lost power
    lost.set_user_attr("worker_host", "elsewhere")
    lost.set_user_attr("worker_pid", 1)
    storage.record_heartbeat(lost._trial_id)
    time.sleep(2.5)
    study = run_study(cfg, n_trials=1)
    assert [t.state.name for t in study.trials] == ["FAIL", "COMPLETE"]


def test_unknown_database_is_a_one_line_error(postgres_url: str) -> None:
    url = postgres_url.rsplit("/", 1)[0] + "/no_such_db"
    with pytest.raises(ValueError, match='cannot open storage .*database "no_such_db" does not'):
        check_storage(url)


def test_tune_never_prints_or_writes_the_password(postgres_url: str, tmp_path, capsys) -> None:
    """Issue 26 probe 2: the password was on tune's first line, in the optuna-dashboard hint
    and in the best-parameters JSON (mode 0644). The server trusts loopback: any password."""
    import json
    import stat

    from vsensor_env.cli import main

    X, y = real_windows(120, window=5, n_episodes=1, seed=2)
    windows = tmp_path / "win.npz"
    np.savez(windows, X=X, y=y)
    url = postgres_url.replace("postgres@", "postgres:S3CRET@", 1)
    out = tmp_path / "best.json"
    args = ["tune", "--data", str(windows), "--storage", url, "--out", str(out), "--trials", "1",
            "--k", "2", "--space", "n_layers=1:1", "--space", "n_neurons=4:4",
            "--max-epochs", "1", "--study-name", f"mask-{os.getpid()}"]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "S3CRET" not in printed.out + printed.err
    assert "postgres:***@" in printed.out.splitlines()[0]
    assert "optuna-dashboard postgresql://postgres:***@" in printed.out
    assert "S3CRET" not in out.read_text()
    assert json.loads(out.read_text())["storage"].startswith("postgresql://postgres:***@")
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    # vsensor perf tune --study URL@NAME parses the URL (it split at the first @).
    study = json.loads(out.read_text())["study_name"]
    assert main(["bench", "tune", "--study", f"{url}@{study}"]) in (0, 2)
    printed = capsys.readouterr()
    assert "S3CRET" not in printed.out + printed.err
    assert "invalid literal for int()" not in printed.err
