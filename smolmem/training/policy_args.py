"""`--policy.NAME=VALUE` arguments of a SmolMem training launch, checked against `SmolMemConfig` before anything
is spawned: a misspelt field or a value of the wrong type fails at once, naming the field and the fix, instead
of minutes later in lerobot-train's child process (or never, for a field draccus would take silently)."""

from __future__ import annotations

import dataclasses
import difflib
import json
import types
import typing

import yaml

from smolmem.errors import SmolMemError

POLICY_PREFIX = "--policy."
# what lerobot-train's --policy.* takes besides the config's fields
LAUNCH_ONLY = {"type", "path", "pretrained_path"}


def render(value: object) -> str:
    """A Python value as draccus reads it on the command line: true/false, null, JSON lists, plain numbers."""
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "null"
    if isinstance(value, list | tuple | dict):
        return json.dumps(list(value) if isinstance(value, tuple) else value)
    return str(value)


def policy_args(**settings: object) -> list[str]:
    """`--policy.NAME=VALUE` arguments from typed values, each name and value checked against SmolMemConfig."""
    args = [f"{POLICY_PREFIX}{name}={render(value)}" for name, value in settings.items()]
    check_policy_args(args)
    return args


def train_args(**settings: object) -> list[str]:
    """lerobot-train's own `--NAME=VALUE` options (batch_size, steps, num_workers, ...) from typed values."""
    return [f"--{name}={render(value)}" for name, value in settings.items()]


def policy_settings(args: list[str]) -> dict[str, str]:
    """The `--policy.NAME=VALUE` pairs of a lerobot-train argument list (last one wins, as draccus reads them)."""
    out = {}
    for arg in args:
        if arg.startswith(POLICY_PREFIX) and "=" in arg:
            name, value = arg[len(POLICY_PREFIX):].split("=", 1)
            out[name] = value
    return out


def _parses_as(value: str, hint) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        return (value.lower() in ("null", "none") and type(None) in options) or any(
            _parses_as(value, h) for h in options if h is not type(None))
    if origin is typing.Literal:
        return value in [str(a) for a in typing.get_args(hint)]
    if hint is bool:
        return value.lower() in ("true", "false")
    if hint is int:
        try:
            int(value)
        except ValueError:
            return False
        return True
    if hint is float:
        try:
            float(value)
        except ValueError:
            return False
        return True
    if origin is list or hint is list:
        try:
            return isinstance(yaml.safe_load(value), list)  # draccus reads lists as YAML
        except yaml.YAMLError:
            return False
    return True  # str, dicts and LeRobot's own types: draccus checks them


def check_policy_args(args: list[str]) -> None:
    """Raise SmolMemError if a `--policy.*` argument of a `--policy.type=smolmem` launch names no SmolMemConfig
    field or gives a value its type cannot take; other policy types are LeRobot's to check."""
    settings = policy_settings(args)
    if settings.get("type", "smolmem") != "smolmem" or "path" in settings:
        return
    from smolmem.policy.configuration_smolmem import SmolMemConfig

    hints = typing.get_type_hints(SmolMemConfig)
    fields = {f.name for f in dataclasses.fields(SmolMemConfig)}
    for name, value in settings.items():
        if name in LAUNCH_ONLY:
            continue
        if name not in fields:
            close = difflib.get_close_matches(name, sorted(fields), n=1)
            raise SmolMemError(f"--policy.{name} is not a SmolMem setting"
                               + (f": did you mean --policy.{close[0]}?" if close else "")
                               + " (the settings are the fields of smolmem/policy/configuration_smolmem.py)")
        if not _parses_as(value, hints[name]):
            shown = getattr(hints[name], "__name__", None) or str(hints[name]).replace("typing.", "")
            raise SmolMemError(f"--policy.{name}={value}: SmolMem's {name} is {shown}, which {value!r} is not "
                               "(booleans are true/false, lists are in brackets: '[a, b]')")
