"""Message definitions (.msg texts) and the rosbag2-style concatenated schema text, without ROS.

The definitions of every contract type and its dependencies are vendored under
``msg_defs/definitions/<pkg>/msg/<Name>.msg`` (copies from the ROS Kilted wheels, checked against
the installed ones by ``test/test_bag.py``), with their RIHS01 type hashes in ``type_hashes.yaml``.
Other types are looked up in the ``share/<pkg>/msg/`` folders of ``AMENT_PREFIX_PATH`` and ``sys.prefix``.

:func:`schema_text` builds the MCAP schema data the way rosbag2's ``LocalMessageDefinitionSource``
does: the root ``.msg`` text verbatim, then, depth first, each not yet seen dependency in sorted
order as ``"\\n" + "=" * 80 + "\\nMSG: pkg/Name\\n" + text`` (the dependency named as it is written
in the field, with the package of the containing message when it has none).
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

import yaml

from ..errors import MessageDefinitionError
from ..paths import msg_defs_path

__all__ = [
    "dependencies",
    "message_text",
    "normalize_type",
    "schema_text",
    "type_hash",
    "vendored_types",
]

# rosbag2 (rosbag2_cpp local_message_definition_source.cpp): field types in a .msg text.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    (
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
    )
)
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:([a-zA-Z][a-zA-Z0-9_]*)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
DELIMITER = "=" * 80 + "\n"


def _split(type_name: str) -> tuple[str, str, str]:
    match = _TYPE_NAME.match(type_name)
    if not match:
        raise MessageDefinitionError(f"'{type_name}' is not a message type name (pkg/msg/Name or pkg/Name)")
    return match.group(1), match.group(2) or "msg", match.group(3)


def normalize_type(type_name: str) -> str:
    """Return ``pkg/msg/Name`` for ``pkg/Name`` or ``pkg/msg/Name``."""
    pkg, kind, name = _split(type_name)
    return f"{pkg}/{kind}/{name}"


def _definitions_dir() -> Path:
    return msg_defs_path("definitions")


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in dict.fromkeys(prefixes)]


def vendored_types() -> list[str]:
    """Return every vendored type as ``pkg/msg/Name``, sorted."""
    root = _definitions_dir()
    return sorted(f"{p.parent.parent.name}/msg/{p.stem}" for p in root.glob("*/msg/*.msg"))


@lru_cache(maxsize=256)
def message_text(type_name: str) -> str:
    """Return the ``.msg`` text of a type (vendored first, then the installed ROS share folders)."""
    pkg, kind, name = _split(type_name)
    candidates = [_definitions_dir() / pkg / kind / f"{name}.msg"]
    candidates += [share / pkg / kind / f"{name}.msg" for share in _share_dirs()]
    for path in candidates:
        if path.is_file():
            return path.read_text(encoding="utf-8")
    raise MessageDefinitionError(
        f"no .msg definition for {pkg}/{kind}/{name} (looked in {', '.join(str(c.parent) for c in candidates)})"
    )


def dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a ``.msg`` text, sorted, as rosbag2 names them."""
    found: set[str] = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@lru_cache(maxsize=256)
def schema_text(type_name: str) -> str:
    """Return the concatenated ``ros2msg`` schema text of a type, byte for byte as rosbag2 writes it."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise MessageDefinitionError(f"definition of {type_name} nests deeper than 50 levels")
        text = message_text(name)
        out = [text]
        for dep in dependencies(text, _split(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out.append("\n" + DELIMITER + "MSG: " + dep + "\n" + append(dep, depth - 1))
        return "".join(out)

    return append(type_name, 50)


@lru_cache(maxsize=1)
def _vendored_hashes() -> dict[str, str]:
    path = _definitions_dir() / "type_hashes.yaml"
    try:
        return {str(k): str(v) for k, v in (yaml.safe_load(path.read_text(encoding="utf-8")) or {}).items()}
    except (OSError, yaml.YAMLError):
        return {}


@lru_cache(maxsize=256)
def type_hash(type_name: str) -> str:
    """Return the RIHS01 type hash of a type (``RIHS01_<hex>``), or ``""`` when it is not known."""
    full = normalize_type(type_name)
    if full in _vendored_hashes():
        return _vendored_hashes()[full]
    pkg, kind, name = _split(type_name)
    for share in _share_dirs():
        path = share / pkg / kind / f"{name}.json"
        if path.is_file():
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            for entry in doc.get("type_hashes", []):
                if entry.get("type_name") == full:
                    return str(entry.get("hash_string", ""))
    return ""
