"""Subcommands of the ``vsensor`` command line (see :mod:`vsensor_env.cli`)."""
