"""A validated case config written back as a plain TOML case file (exact round trip)."""
from __future__ import annotations

import json
import math
import tomllib

from granconv.artifacts import config_hash
from granconv.case import SCHEMA, case_config, validate
from granconv.errors import InputError


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise InputError(f"case value {v!r} is not finite")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    raise InputError(f"case value {v!r} cannot be written as TOML")


def case_toml(config: dict) -> str:
    """The case config (no derived part) as TOML text; `validate(tomllib.loads(text))` gives it back."""
    lines = [f"# written by granconv; case hash {config_hash(config)[:12]}"]
    for k in ("name", "description"):
        lines.append(f"{k} = {_toml_value(config[k])}")
    for sec in SCHEMA:
        lines.append(f"\n[{sec}]")
        for k, v in config[sec].items():
            if v is not None:
                lines.append(f"{k} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    back = case_config(validate(tomllib.loads(text)))
    if back != config:  # round trip must be exact, or the stages would see another case
        raise InputError(f"case {config.get('name')}: TOML round trip changed the config")
    return text
