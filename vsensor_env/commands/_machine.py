"""``--machine machine.toml``: the one option every command that simulates or estimates takes.

Use::

    add_machine_argument(parser)          # in add_parser
    machine = machine_from_args(args)     # in run: a Machine, or None without --machine

The machine file (``vsensor init`` writes one) then sets the mechanism, the camera, the frame
rate, the crank-speed range and the marker colours of whatever the command builds:
``machine.env_kwargs()`` for an env or a dataset, ``machine.mechanism`` and
``machine.frame_rate`` for a built-in sensor (``make_sensor(name, mechanism=...,
frame_rate=...)``), ``machine.camera()`` for a lens to undistort with. The checks of a
dataset or a sensor against the machine are :func:`vsensor_env.datasets.check_machine_matches`
and :func:`vsensor_env.machine.sensor_machine_warning`. Only argparse is imported here, so
``vsensor --help`` stays fast.
"""

from __future__ import annotations

import argparse

__all__ = ["add_machine_argument", "machine_from_args"]


def add_machine_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--machine FILE`` to a subcommand's parser."""
    parser.add_argument(
        "--machine",
        default=None,
        metavar="FILE",
        help="machine file (vsensor init writes one): your linkage, camera and markers",
    )


def machine_from_args(args: argparse.Namespace):
    """The :class:`~vsensor_env.machine.Machine` of ``--machine``, or None if not given.

    A bad file raises a ``ValueError`` (``MachineFileError``) that names the key, which the
    command line prints as a one-line error.
    """
    path = getattr(args, "machine", None)
    if path is None:
        return None
    from vsensor_env.machine import Machine

    return Machine.from_file(path)
