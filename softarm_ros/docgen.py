"""Reference documents generated from their sources, so that they cannot drift from the code.

- ``docs/parameters.md``: every parameter of :data:`softarm_ros.config.SPECS` (type, range, unit, meaning)
  with its default from the package's parameter files (``config/*.yaml``);
- the topic table of ``docs/architecture.md`` (between ``<!-- BEGIN generated:topics -->`` and
  ``<!-- END generated:topics -->``), from the topic contract ``msg_defs/topics.yaml``.

``python -m softarm_ros.docgen [DOCS_DIR]`` rewrites both; ``--check`` only reports what is stale (exit 1).
``test/test_docs.py`` runs the check, so a parameter added to ``SPECS`` without regenerating fails a test.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from . import config, contract
from .errors import ConfigError
from .paths import config_path

__all__ = [
    "GENERATED",
    "parameter_defaults",
    "parameters_markdown",
    "parameters_text",
    "replace_block",
    "stale",
    "topics_markdown",
    "write",
]

# Parameter groups (the key's first part) in the order of the reference, each with a heading.
GROUPS: dict[str, str] = {
    "arm": "The arm (paper Table 3)",
    "solver": "The solver",
    "controller": "The controller (paper section 3)",
    "simulator": "The simulator node",
    "controller_node": "The controller node",
    "trajectory_node": "The trajectory node",
    "bridge": "The regulator bridge",
}
BEGIN = "<!-- BEGIN generated:{name} -->"
END = "<!-- END generated:{name} -->"
REGENERATE = "python -m softarm_ros.docgen docs"


def parameter_defaults() -> dict[str, tuple[Any, str]]:
    """Return ``{key: (default, file)}`` for every parameter set in a top-level ``config/*.yaml`` file."""
    out: dict[str, tuple[Any, str]] = {}
    for path in sorted(config_path("").glob("*.yaml")):
        try:
            values = config.load_parameters(path)
        except ConfigError:
            continue  # not a ROS parameter file
        for key, value in values.items():
            out.setdefault(key, (value, path.name))
    return out


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'`"{value}"`' if value == "" else f"`{value}`"
    if isinstance(value, (list, tuple)):
        return "`[" + ", ".join(f"{float(v):g}" for v in value) + "]`"
    if isinstance(value, float):
        return f"`{value:g}`"
    return f"`{value}`"


def _allowed(spec: config.Spec) -> str:
    """The range without the words the type column already says ("a finite number in [0, 1]" -> "[0, 1]")."""
    text = spec.describe_range()
    if spec.kind in ("float", "int"):
        return text.split(" in ", 1)[1]
    if spec.kind == "vec":
        return "each in " + text.split(" each in ", 1)[1]
    return text


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def parameters_markdown(specs: Mapping[str, config.Spec] | None = None) -> str:
    """Return the parameter reference (``docs/parameters.md``) as Markdown."""
    specs = config.SPECS if specs is None else specs
    defaults = parameter_defaults()
    groups: dict[str, list[str]] = {}
    for key in sorted(specs):
        groups.setdefault(key.split(".", 1)[0], []).append(key)
    order = [g for g in GROUPS if g in groups] + sorted(g for g in groups if g not in GROUPS)
    lines = [
        "# Parameter reference",
        "",
        f"Generated from `softarm_ros/config.py` `SPECS` by `{REGENERATE}` (do not edit by hand;",
        "`test/test_docs.py` fails when it is stale). Every parameter is a ROS 2 parameter: set it in a parameter",
        "file (`/**: ros__parameters:`), with `--set KEY=VALUE` on the `softarm` commands, in a scenario's",
        "`overrides:`, or with `--ros-args -p KEY:=VALUE` on a node. Every value is checked against the range",
        "below when it is loaded; a bad one is refused with a one-line error naming the key and the range.",
        "Units are SI, pressures Pa gauge. The default is the value in the named file under `config/`",
        "(\u2014: none of them sets it; the code or the scenario decides).",
        "",
        "Also on the command line: `softarm params` (plain text) and `softarm params --markdown` (this file).",
    ]
    for group in order:
        lines += [
            "",
            f"## {GROUPS.get(group, f'`{group}.*`')}",
            "",
            "| parameter | type | allowed | unit | default | meaning |",
            "|---|---|---|---|---|---|",
        ]
        for key in groups[group]:
            spec = specs[key]
            kind = f"{spec.size} floats" if spec.kind == "vec" else spec.kind
            default = defaults.get(key)
            shown = "\u2014" if default is None else f"{_value(default[0])} ({default[1]})"
            lines.append(
                f"| `{key}` | {kind} | {_cell(_allowed(spec))} | {_cell(spec.unit) or '-'} | "
                f"{shown} | {_cell(spec.doc)} |"
            )
    return "\n".join(lines) + "\n"


def parameters_text(specs: Mapping[str, config.Spec] | None = None) -> str:
    """Return the parameters as plain text, one line each (``softarm params``)."""
    specs = config.SPECS if specs is None else specs
    defaults = parameter_defaults()
    width = max(map(len, specs))
    rows = []
    for key in sorted(specs):
        spec = specs[key]
        default = defaults.get(key)
        shown = "-" if default is None else _value(default[0]).strip("`")
        unit = f" {spec.unit}" if spec.unit else ""
        rows.append(f"{key:<{width}}  {shown}{unit}  ({spec.describe_range()}): {' '.join(spec.doc.split())}")
    return "\n".join(rows) + "\n"


def topics_markdown() -> str:
    """Return the topic table of the contract: name, type, QoS, units, frame and what each topic carries."""
    rows = ["| topic | type | QoS | units | frame | what it carries |", "|---|---|---|---|---|---|"]
    for t in contract.topics().values():
        q = t.qos
        qos = f"{q.reliability}, {q.history}({q.depth}), {q.durability}"
        rows.append(
            f"| `{t.name}` | `{t.type}` | {qos} | {_cell(t.units)} | {t.frame or '-'} | {_cell(t.description)} |"
        )
    return "\n".join(rows) + "\n"


def replace_block(text: str, name: str, body: str) -> str:
    """Return ``text`` with the block between the ``generated:name`` markers replaced by ``body``."""
    begin, end = BEGIN.format(name=name), END.format(name=name)
    head, sep, rest = text.partition(begin)
    _, sep2, tail = rest.partition(end)
    if not sep or not sep2:
        raise ValueError(f"no '{begin}' ... '{end}' block")
    return f"{head}{begin}\n{body}{end}{tail}"


def _parameters_doc(text: str) -> str:
    return parameters_markdown()


def _architecture_doc(text: str) -> str:
    return replace_block(text, "topics", topics_markdown())


# file under docs/ -> how it is made from its current text
GENERATED: dict[str, Callable[[str], str]] = {"parameters.md": _parameters_doc, "architecture.md": _architecture_doc}


def stale(docs: Path) -> list[str]:
    """Return the generated files under ``docs`` whose text is not what the sources give."""
    out = []
    for name, make in GENERATED.items():
        path = docs / name
        text = path.read_text(encoding="utf-8") if path.is_file() else ""
        try:
            if make(text) != text:
                out.append(name)
        except ValueError:
            out.append(name)
    return out


def write(docs: Path) -> list[str]:
    """Regenerate the files under ``docs``; return the names of those that changed."""
    changed = []
    for name, make in GENERATED.items():
        path = docs / name
        text = path.read_text(encoding="utf-8") if path.is_file() else ""
        new = make(text)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed.append(name)
    return changed


def main(argv: list[str] | None = None) -> int:
    """``python -m softarm_ros.docgen [DOCS_DIR] [--check]``."""
    parser = argparse.ArgumentParser(prog="python -m softarm_ros.docgen", description="regenerate the reference docs")
    parser.add_argument("docs", nargs="?", default="docs", help="the docs/ folder of a source tree (default docs)")
    parser.add_argument("--check", action="store_true", help="only report stale files (exit 1 if any)")
    args = parser.parse_args(argv)
    docs = Path(args.docs)
    if not docs.is_dir():
        print(f"docgen: error: {docs}: no such folder", file=sys.stderr)
        return 2
    try:
        names = stale(docs) if args.check else write(docs)
    except ValueError as exc:
        print(f"docgen: error: {docs / 'architecture.md'}: {exc}", file=sys.stderr)
        return 2
    for name in names:
        print(f"{docs / name}: {'stale' if args.check else 'rewritten'}")
    return 1 if (args.check and names) else 0


if __name__ == "__main__":
    sys.exit(main())
