"""``vsensor train`` and ``vsensor tune``: each module has ``add_parser(subparsers)`` and
``run(args) -> int``; torch and optuna are imported inside ``run``."""
