"""Stable content hashes of configurations (presets, run specs).

A hash names what a result or checkpoint depends on: equal configs give equal hashes across
processes and machines, so the stage-1 anchor checkpoint can be shared by every run that
trains the same model, and result rows can say exactly which configuration produced them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

# Field metadata of an option added to a hashed dataclass after results were keyed on it: the field
# is hashed only when it differs from its default, so everything made before keeps its key.
ADDED_LATER = {"hashed_only_when_set": True}


def _hashed(obj: Any, f: dataclasses.Field) -> bool:
    return not (f.metadata.get("hashed_only_when_set") and getattr(obj, f.name) == f.default)


def canonical(obj: Any) -> Any:
    """A JSON-ready form of `obj` with a fixed layout (dataclasses → dicts, tuples → lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: canonical(getattr(obj, f.name)) for f in dataclasses.fields(obj) if _hashed(obj, f)}
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [canonical(v) for v in obj]
    if isinstance(obj, float) and obj.is_integer():
        # 1.0 and 1 describe the same setting; hash them the same.
        return int(obj)
    return obj


def config_hash(obj: Any, length: int = 12) -> str:
    """Hex digest (first `length` characters of SHA-256) of the canonical JSON of `obj`."""
    text = json.dumps(canonical(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:length]
