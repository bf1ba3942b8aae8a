"""Helpers shared by the command modules."""

from __future__ import annotations

import typer
import yaml


def parse_set_options(sets: list[str] | None) -> dict:
    """``--set a.b=value`` pairs → {dotted path: value}; values are parsed as YAML (numbers, lists, null...)."""
    out = {}
    for s in sets or []:
        if "=" not in s:
            raise typer.BadParameter(f"--set {s!r}: expected PATH=VALUE")
        k, v = s.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out
