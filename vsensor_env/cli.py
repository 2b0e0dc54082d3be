"""The ``vsensor`` command line: a thin layer over the Python API.

Each subcommand lives in its own module under :mod:`vsensor_env.commands` with
``add_parser(subparsers)`` and ``run(args) -> int``; heavy imports (torch, cv2) happen inside
``run`` so that ``vsensor --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

__all__ = [
    "COMMANDS",
    "build_parser",
    "main",
]

#: subcommand -> module providing ``add_parser(subparsers)`` and ``run(args)``.
COMMANDS: dict[str, str] = {
    "generate": "vsensor_env.commands.generate",
    "train": "vsensor_env.commands.train",
    "tune": "vsensor_env.commands.tune",
    "evaluate": "vsensor_env.commands.evaluate",
    "reproduce": "vsensor_env.commands.reproduce",
    "render": "vsensor_env.commands.render",
    "track": "vsensor_env.commands.track",
    "watch": "vsensor_env.commands.watch",
    "sensors": "vsensor_env.commands.sensors",
    "benchmark": "vsensor_env.commands.benchmark",
    "perf": "vsensor_env.commands.perf",
    "init": "vsensor_env.commands.init",
    "check": "vsensor_env.commands.check",
    "calibrate-camera": "vsensor_env.commands.calibrate_camera",
    "calibrate-markers": "vsensor_env.commands.calibrate_markers",
    "export": "vsensor_env.commands.export",
    "completion": "vsensor_env.commands.completion",
    "bench": "vsensor_env.commands.perf",  # the old name of perf: warns
}


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env import __version__

    parser = argparse.ArgumentParser(
        prog="vsensor",
        description="FourBarVision: vision-based virtual force sensors for a four-bar linkage.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in dict.fromkeys(COMMANDS.values()):  # a module adds its old names too
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and module_name.startswith(exc.name):
                continue  # command not built yet
            raise
        module.add_parser(sub)
    for command in sub.choices.values():  # help texts are read in a terminal, not Sphinx
        command.description = plain_text(command.description)
        command.epilog = plain_text(command.epilog)
    return parser


def plain_text(text: str | None) -> str | None:
    """reStructuredText markup of the command docstrings as plain text: ``code`` -> code,
    :class:`~a.b.C` -> C, :mod:`a.b` -> a.b, a literal block's ``::`` -> ``:``."""
    if not text:
        return text
    import re

    text = re.sub(r":\w+:`~[\w.]*?\.?(\w+)`", r"\1", text)  # :class:`~pkg.mod.Name` -> Name
    text = re.sub(r":\w+:`([^`]+)`", r"\1", text)
    text = re.sub(r"``([^`]+)``", r"\1", text)
    return re.sub(r"::\n", ":\n", text)


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, systemd, ``docker stop``), raised where Ctrl-C would be, so that
    every clean-up written for Ctrl-C (no partial or hidden files, workers stopped) runs."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated


def _handle_sigterm() -> object:
    """SIGTERM handled like Ctrl-C, unless someone else (an embedding program) already
    handles it; returns the handler to put back (None: nothing changed)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    module = importlib.import_module(COMMANDS[args.command])
    from vsensor_env._files import printable

    previous = _handle_sigterm()
    try:
        return int(module.run(args) or 0)
    except Terminated:
        print("terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        from vsensor_env._extras import missing_extra_message

        message = missing_extra_message(exc, f"vsensor {args.command}")
        if message is None:
            raise
        print(f"vsensor {args.command}: error: {message}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        # Bad input, or a file that cannot be read or written (missing, unreadable, a disk
        # that is full): a clear message instead of a traceback. Printable: messages quote
        # names read from files.
        text = "\n".join(printable(line) for line in str(exc).split("\n"))
        print(f"vsensor {args.command}: error: {text}", file=sys.stderr)
        return 2
    except MemoryError as exc:  # e.g. --seconds 1e12: numpy names the allocation it refused
        print(f"vsensor {args.command}: error: out of memory ({exc})", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
