"""A validated case config written back as a plain TOML case file (exact round trip)."""
from __future__ import annotations

import math
import tomllib

from granconv.artifacts import config_hash
from granconv.case import SCHEMA, case_config, validate
from granconv.errors import InputError


def toml_string(text: str) -> str:
    """A TOML basic string: non-ASCII characters as themselves (JSON would write astral ones as
    surrogate pairs, which TOML rejects), control characters and DEL escaped."""
    if any(0xD800 <= ord(ch) <= 0xDFFF for ch in text):
        raise InputError(f"case text {text[:40]!r} holds a lone surrogate; allowed: valid Unicode text")
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append({"\n": "\\n", "\t": "\\t", "\r": "\\r"}.get(ch, f"\\u{ord(ch):04X}"))
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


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
        return toml_string(v)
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
