"""The first release's module paths still import, warn with the new place, and give the very
same objects (so isinstance checks and pickles keep working)."""

from __future__ import annotations

import importlib
import pickle
import sys

import gymnasium as gym
import pytest

from vsensor_env import _compat


@pytest.mark.parametrize("old", sorted(_compat.MOVED))
def test_old_path_warns_and_resolves(old: str) -> None:
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=_compat.MOVED[old][0].replace(".", r"\.")):
        module = importlib.import_module(old)
    for target in _compat.MOVED[old]:
        new = importlib.import_module(target)
        for name in getattr(new, "__all__", ())[:5]:
            assert getattr(module, name) is getattr(new, name)


def test_documented_old_imports() -> None:
    for old in ("vsensor_env.motion", "vsensor_env.wrappers"):
        sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning):
        from vsensor_env.motion import Steps
        from vsensor_env.wrappers import TABLE5, MeasurementUncertainty, make_uncertain_env
    from vsensor_env.envs.paper_v0 import make_uncertain_env as new_factory
    from vsensor_env.envs.wrappers import MeasurementUncertainty as NewWrapper
    from vsensor_env.physics.motion import Steps as NewSteps
    from vsensor_env.uncertainty.tables import TABLE5 as NEW_TABLE5

    assert Steps is NewSteps and TABLE5 is NEW_TABLE5
    assert MeasurementUncertainty is NewWrapper and make_uncertain_env is new_factory


def test_unknown_name_of_a_split_module_says_where_it_went() -> None:
    sys.modules.pop("vsensor_env.wrappers", None)
    with pytest.warns(DeprecationWarning):
        wrappers = importlib.import_module("vsensor_env.wrappers")
    with pytest.raises(AttributeError, match="moved to vsensor_env.envs.wrappers"):
        _ = wrappers.no_such_name


def test_envs_pickle_under_the_new_path() -> None:
    env = gym.make("FourBarVision-v0").unwrapped
    assert type(pickle.loads(pickle.dumps(env))).__module__ == "vsensor_env.envs.fourbar_v0"


def test_renamed_arguments_keep_their_old_spelling_with_a_warning(tmp_path):
    from vsensor_env._compat import renamed_argument
    from vsensor_env.apps.video import render_video, track_video

    assert renamed_argument(30.0, None, name="frame_rate", old_name="fps", where="f") == 30.0
    with pytest.warns(DeprecationWarning, match="f: fps= is deprecated; use frame_rate="):
        assert renamed_argument(None, 25.0, name="frame_rate", old_name="fps", where="f") == 25.0
    for call in (render_video, track_video):
        with pytest.raises(ValueError, match="give frame_rate= only"):
            call(tmp_path / "x.mp4", 1.0, frame_rate=30.0, fps=30.0)


def test_no_docstring_or_doc_points_at_a_deprecated_module_path() -> None:
    """Sphinx roles and dotted names (``vsensor_env.camera.CameraPose``) use the new paths;
    only the compatibility layer itself names the old ones."""
    import re
    from pathlib import Path

    from vsensor_env._compat import MOVED

    root = Path(__file__).resolve().parents[1]
    old = "|".join(re.escape(k) for k in sorted(MOVED, key=len, reverse=True))
    pattern = re.compile(rf"(:\w+:`~?({old})(?![\w])|(?<![\w.])({old})\.[A-Za-z_]\w*)")
    hits = []
    globs = ("vsensor_env/**/*.py", "zoo/*.py", "examples/*.py", "docs/*.md", "README.md")
    for path in [p for g in globs for p in root.glob(g)]:
        if path.name == "_compat.py":
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{path.relative_to(root)}:{i}: {line.strip()}")
    assert not hits, "deprecated module paths:\n" + "\n".join(hits)


def test_python_dash_m_vsensor_env_is_the_command_line() -> None:
    import subprocess
    import sys

    import vsensor_env

    proc = subprocess.run(
        [sys.executable, "-m", "vsensor_env", "--version"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stdout.strip().endswith(vsensor_env.__version__)
