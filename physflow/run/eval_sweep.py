"""Sweeps for ``physflow eval``: ``--set KEY=V1,V2,...`` over any dotted config key.

Each value is read as a YAML scalar (``2`` an int, ``0.5`` a float, ``true`` a bool, ``[jump]``
a list, ``"3"`` a string), so a value means what it would in a config file, and every config of
the grid is validated like one: an unknown key or a bad value is a ``SweepError`` naming the
``--set`` and the key. Several ``--set`` give the product of their values::

    --set flow.candidates=1,3 --set rigid.follow_steps=80,120   ->  4 variants of every config
"""

from __future__ import annotations

import itertools
from pathlib import Path

from physflow.run.config import ConfigError, validate_config

# Keys the evaluation owns: trial seeds come from --first-seed / --trials, folders from --out.
REFUSED = {"seed": "trial seeds are set with --first-seed and --trials",
           "output_dir": "the evaluation writes its runs under --out"}
PATH_KEYS = ("goal.keyframes", "flow.file")  # relative values are taken from the working directory

Assignment = tuple  # ((key, value), ...): one point of the grid


class SweepError(ValueError):
    """A ``--set`` is malformed, names an unknown key, or gives a value its key refuses."""


def _split_values(text: str) -> list[str]:
    """Split on commas outside brackets and quotes: ``[a,b],c`` -> ``["[a,b]", "c"]``."""
    parts, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def parse_set(text: str) -> tuple[str, tuple]:
    """``"flow.candidates=1,3"`` -> ``("flow.candidates", (1, 3))``; raises ``SweepError``."""
    import yaml

    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise SweepError(f"--set {text}: expected KEY=V1,V2,...")
    if key in REFUSED:
        raise SweepError(f"--set {key}: not a sweep key ({REFUSED[key]})")
    values = []
    for piece in _split_values(raw):
        if not piece.strip():
            raise SweepError(f"--set {text}: empty value")
        try:
            value = yaml.safe_load(piece)
        except yaml.YAMLError as err:
            raise SweepError(f"--set {key}: value {piece!r} is not valid YAML ({str(err).splitlines()[0]})") from None
        if isinstance(value, list):
            value = tuple(value)
        if any(type(v) is type(value) and v == value for v in values):
            raise SweepError(f"--set {key}: value {piece.strip()!r} given twice")
        values.append(value)
    return key, tuple(values)


def parse_sets(texts) -> tuple[tuple[str, tuple], ...]:
    """Every ``--set`` parsed, each key at most once."""
    sweep = []
    for text in texts or ():
        key, values = parse_set(text)
        if key in (k for k, _ in sweep):
            raise SweepError(f"--set {key}: given twice; list its values in one --set {key}=V1,V2")
        sweep.append((key, values))
    return tuple(sweep)


def sweep_grid(sweep) -> list[Assignment]:
    """Every assignment of the grid, first key slowest; ``[()]`` for no sweep."""
    keys = [k for k, _ in sweep]
    return [tuple(zip(keys, combo)) for combo in itertools.product(*(v for _, v in sweep))]


def _set_key(data: dict, key: str, value) -> None:
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise SweepError(f"--set {key}: {'.'.join(parts[:i + 1])} is a value, not a section")
        node = child
    if key in PATH_KEYS and isinstance(value, str):
        value = Path(value).resolve()
    node[parts[-1]] = value


def apply_assignment(cfg, assignment: Assignment):
    """A validated copy of ``cfg`` (a ``TaskConfig``) with the assignment's keys set."""
    data = cfg.model_dump(exclude_unset=True)  # only what was given: the applicability checks stay exact
    full = cfg.model_dump()  # every key: a value named as a section is refused against it
    for key, value in assignment:
        _set_key(full, key, value)
        _set_key(data, key, value)
    try:
        return validate_config(data, cfg.source_file)
    except ConfigError as err:
        shown = ", ".join(f"{k}={v}" for k, v in assignment)
        raise SweepError(f"--set {shown}: " + "; ".join(str(err).splitlines())) from None
