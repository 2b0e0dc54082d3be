"""Command-line arguments from a dataclass, for the examples (CleanRL style: the dataclass of
arguments is the single source of truth, its field docs are the help texts).

    @dataclass
    class Args:
        seed: int = 0
        \"\"\"seeds everything\"\"\"
        smoke: bool = False
        \"\"\"tiny run for CI\"\"\"

    args = parse_dataclass_args(Args, smoke={"seed": 1})

``--smoke`` applies its values only to the fields not given on the command line: an explicit
flag always wins.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

__all__ = ["field_docs", "parse_dataclass_args"]

T = TypeVar("T")

_TYPES = {"int": int, "float": float, "str": str}


def field_docs(cls: type) -> dict[str, str]:
    """The string literal under each field of a dataclass (its "attribute docstring")."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # no source (frozen, interactive): no help texts
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for stmt, nxt in zip(body, body[1:], strict=False):
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(getattr(nxt, "value", None), ast.Constant):
                if isinstance(nxt.value.value, str):
                    docs[stmt.target.id] = " ".join(nxt.value.value.split())
    return docs


def parse_dataclass_args(
    cls: type[T],
    argv: Sequence[str] | None = None,
    *,
    description: str | None = None,
    smoke: Mapping[str, Any] | None = None,
) -> T:
    """``cls`` filled from ``argv`` (default ``sys.argv[1:]``): one ``--kebab-case`` flag per
    field (bools are switches), help from the field docs with the default.

    smoke: field values for ``--smoke`` (``cls`` must have a ``smoke: bool`` field); they
        replace the defaults, never a flag the user gave.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if smoke is not None:
        if "smoke" not in fields:
            raise ValueError(f"{cls.__name__} has no 'smoke' field for the smoke values")
        unknown = sorted(set(smoke) - set(fields))
        if unknown:
            raise ValueError(f"smoke values for unknown fields: {', '.join(unknown)}")
    docs = field_docs(cls)
    # SUPPRESS: only the flags actually given land in the namespace, so --smoke can tell them
    parser = argparse.ArgumentParser(
        description=description or (cls.__doc__ or "").strip() or None,
        argument_default=argparse.SUPPRESS,
    )
    for name, f in fields.items():
        flag = "--" + name.replace("_", "-")
        help_text = f"{docs.get(name, '')} (default: {f.default!r})".strip()
        if f.type in ("bool", bool):
            parser.add_argument(flag, action="store_true", help=docs.get(name))
            continue
        kind = _TYPES.get(f.type if isinstance(f.type, str) else f.type.__name__)
        if kind is None:
            raise TypeError(f"field {name!r}: type {f.type!r} is not one of int, float, str, bool")
        parser.add_argument(flag, type=kind, help=help_text, metavar=name.upper())
    given = vars(parser.parse_args(argv))
    values = {name: f.default for name, f in fields.items()}
    if smoke is not None and given.get("smoke"):
        values.update(smoke)
    values.update(given)
    return cls(**values)
