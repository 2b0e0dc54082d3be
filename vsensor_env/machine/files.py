"""Machine files on disk: read TOML (``tomllib``) or JSON, write a commented TOML file."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vsensor_env._files import parse_nested, read_text_file, replace_on_success
from vsensor_env.machine.schema import FORMAT, FORMAT_VERSION, POSE_KEYS, MachineFileError
from vsensor_env.machine.sections import mechanism_section
from vsensor_env.vision.camera import DISTORTION_KEYS

if TYPE_CHECKING:  # the Machine reads its files with this module
    from vsensor_env.machine.description import Machine

__all__ = ["machine_toml", "read_machine_data", "updated_machine_toml", "write_machine"]


def read_machine_data(path: str | os.PathLike) -> dict[str, Any]:
    """The contents of a machine file: TOML, or JSON for a ``.json`` suffix."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"machine file {str(p)!r} does not exist (vsensor init --out FILE writes a template)"
        )
    text = read_text_file(p, what="machine file")
    is_json = p.suffix.lower() == ".json"
    try:
        if is_json:
            data = parse_nested(json.loads, text, source=str(p))
        else:
            try:
                import tomllib
            except ModuleNotFoundError:  # Python 3.10
                import tomli as tomllib  # type: ignore[no-redef]
            data = parse_nested(tomllib.loads, text, source=str(p))
    except ValueError as exc:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        if "nested too deeply" in str(exc):
            raise MachineFileError(str(exc)) from None
        raise MachineFileError(f"{p}: not valid {'JSON' if is_json else 'TOML'}: {exc}") from None
    if not isinstance(data, dict):
        raise MachineFileError(f"{p}: a machine file holds a table (JSON object), not a list")
    if not data:
        # Decided (issue 26): an empty file is a mistake (a truncated copy, the wrong file),
        # not a request for the default linkage: a machine file says what it describes.
        raise MachineFileError(
            f"{p}: the machine file is empty (no key at all), which is refused rather than "
            "taken as the default machine; vsensor init --out FILE writes a template"
        )
    return data


def _value(value: Any) -> str:
    """A TOML value (the types a machine description holds)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r} cannot be written to TOML")
        return repr(value)  # the shortest text that reads back to the same float
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise ValueError(f"{value!r} cannot be written to TOML")


def _line(key: str, value: Any, note: str = "", *, off: bool = False) -> str:
    """``key = value  # note``, commented out when ``off``."""
    text = ("# " if off else "") + f"{key} = {_value(value)}"
    return f"{text:<34} # {note}" if note else text


def machine_toml(machine: Machine, *, header: str = "") -> str:
    """The machine as a commented TOML file; it reads back to an equal machine.

    ``vsensor init`` writes the default machine with it, ``vsensor calibrate-camera`` the
    calibrated one (``header`` adds comment lines at the top).
    """
    d = machine.to_dict()
    m, c, drive = d["mechanism"], d["camera"], d["drive"]
    mech = machine.mechanism
    explicit = "masses" in m
    kind = m.get("type", mech.type)
    out = [
        f"# FourBarVision machine file: one {kind} linkage, its camera and its markers.",
        "# Check it with `vsensor check FILE`. Keys and ranges: docs/your_machine.md.",
        "# SI units (m, kg, s) unless a key or its comment says otherwise; unknown keys are",
        "# errors.",
        *(f"# {h}" for h in header.splitlines()),
        _line("format", FORMAT),
        _line("version", FORMAT_VERSION),
        _line("name", d["name"]),
        "",
    ]
    section = mechanism_section(kind)
    out += section.toml(m, mech, _line)
    if section.mass_notes is not None:
        out += _mass_lines(m, mech, explicit, section.mass_notes)
    out += _camera_drive_markers_toml(d, c, drive)
    return "\n".join(out) + "\n"


def _mass_lines(m: dict[str, Any], mech: Any, explicit: bool, notes: dict[str, str]) -> list[str]:
    """The mass keys of any linkage's ``[mechanism]`` (commented out when the masses come
    from ``[mechanism.bars]``), then that table; ``notes`` says what each key holds."""
    values = {
        "masses": m["masses"] if explicit else [float(f"{v:.6g}") for v in mech.masses],
        "inertias": m["inertias"] if explicit else [float(f"{v:.6g}") for v in mech.inertias],
        "com_fractions": m["com_fractions"] if explicit else list(mech.com_fractions),
    }
    out = [_line(k, v, notes[k], off=not explicit) for k, v in values.items()]
    if not explicit:
        out += [
            "",
            "[mechanism.bars]",
            _line("section", m["bars"]["section"], "[m] in-plane width x thickness"),
            _line("density", m["bars"]["density"], "[kg/m^3] steel 7850, aluminium 2700"),
        ]
    return out


def _camera_drive_markers_toml(d: dict[str, Any], c: dict[str, Any], drive: dict[str, Any]):
    pinhole = c["model"] == "pinhole"
    # Commented-out examples show the values in force: the AFOV's focal length, the centre.
    focal = c.get("focal_px", round(c["width"] / 2 / math.tan(math.radians(c["afov_deg"]) / 2), 1))
    centre = c.get("principal_px", [(c["width"] - 1) / 2, (c["height"] - 1) / 2])
    out = [
        "",
        "[camera]",
        _line("model", c["model"], '"orthographic" (the paper\'s) or "pinhole"'),
        _line("width", c["width"], "[px]"),
        _line("height", c["height"], "[px]"),
        _line("frame_rate", c["frame_rate"], "[Hz]"),
        _line("afov_deg", c["afov_deg"], "[deg] horizontal view (pinhole: if no focal_px)"),
        _line("focal_px", focal, "[px] pinhole only", off="focal_px" not in c),
        _line("principal_px", centre, "[px] pinhole (cx, cy), OpenCV's convention",
              off="principal_px" not in c),
        "# (principal_px: OpenCV's pixel centres are integers; default: the image centre)",
        _line("readout_s", c.get("readout_s", 0.0), "[s] rolling shutter: row v at "
              "t + readout_s v / height", off="readout_s" not in c),
        *([_line("exposure_s", c["exposure_s"], "[s] exposure: motion blur over "
                 "[t - exposure_s, t]")] if "exposure_s" in c else []),
        "",
        "[camera.distortion]  # OpenCV's k1, k2, p1, p2, k3" + ("" if pinhole else " (pinhole)"),
        *(_line(k, c["distortion"][k]) for k in DISTORTION_KEYS),
        "",
        "[camera.pose]  # camera C, roll, target T as in the paper's Table 1",
        *(_line(k, c["pose"][k], "[deg]" if k == "roll" else "[mm]") for k in POSE_KEYS),
    ]  # fmt: skip
    if "calibration" in c:
        out += ["", "[camera.calibration]  # what vsensor calibrate-camera measured"]
        out += [_line(k, v) for k, v in c["calibration"].items()]
    out += [
        "",
        "[drive]",
        _line("min_crank_speed_rev_s", drive["min_crank_speed_rev_s"], "[rev/s] command range"),
        _line("max_crank_speed_rev_s", drive["max_crank_speed_rev_s"], "[rev/s] < fps / 2"),
        "",
        "[markers]",
        _line("colors", d["markers"]["colors"], "P0, P1, P2: names, #RRGGBB, [R, G, B]"),
    ]
    notes = {"type": '"color" or "aruco"', "dictionary": "cv2.aruco dictionary",
             "size_mm": "[mm] printed black square", "ids": "P0, P1, P2"}  # fmt: skip
    out += [_line(k, d["markers"][k], notes[k]) for k in notes if k in d["markers"]]
    return out


def updated_machine_toml(text: str, machine: Machine, *, keys: dict[str, tuple[str, ...]],
                         header: str = "") -> str | None:  # fmt: skip
    """The user's TOML machine file ``text`` with ``machine``'s values of ``keys`` (table ->
    key names, e.g. ``{"camera": ("focal_px", ...)}``) written in, and everything else (their
    comments, order, commented-out lines) as it was; tomlkit edits the document in place.

    ``header`` replaces an earlier comment line of the same first word at the top. None when
    the result would not read back as ``machine`` (then rewrite the file whole).
    """
    import tomlkit

    doc = tomlkit.parse(text)
    new = machine.to_dict()
    for table, names in keys.items():
        target = doc.setdefault(table, tomlkit.table())
        for name in names:
            value = new[table].get(name)
            if value is None:
                target.pop(name, None)
            elif isinstance(value, dict) and isinstance(target.get(name), dict):
                for k, v in value.items():  # key by key: the table's comments stay
                    target[name][k] = v
            else:
                target[name] = value
    out = tomlkit.dumps(doc)
    if header:
        first = header.split()[0]
        lines = out.splitlines(keepends=True)
        top = 0
        while top < len(lines) and lines[top].startswith("#"):
            top += 1
        kept = [ln for ln in lines[:top] if not ln.startswith(f"# {first} ")]
        out = "".join(kept + [f"# {h}\n" for h in header.splitlines()] + lines[top:])
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    # The machine's own class reads it back: importing it here would close an import cycle.
    back = type(machine).from_dict(tomllib.loads(out), source=machine.source)
    return out if back.to_dict() == new else None


def write_machine(machine: Machine, path: str | os.PathLike, *, header: str = "") -> Path:
    """Write ``machine`` to ``path`` (atomically): commented TOML, or JSON for ``.json``."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        text = json.dumps(machine.to_dict(), indent=2) + "\n"
    else:
        text = machine_toml(machine, header=header)
    with replace_on_success(p) as (tmp,):
        tmp.write_text(text, encoding="utf-8")
    return p
