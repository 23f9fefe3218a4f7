"""Property-based tests (hypothesis) of what a user types: parameter files, scenarios, ``--set`` and argv.

The properties (issue 11, "Fuzzing"): whatever the input, the config and scenario loaders raise only the
package's :class:`~softarm_ros.errors.ConfigError` (one line), and a value they accept is within its spec;
the ``softarm`` entry point ends with status 0 or 2, the package's errors as one line on stderr, never a
traceback. The quick profile runs in ``make test``; ``*_long`` runs the same properties much longer
(``make long``).
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_ros.cli import main
from softarm_ros.config import SPECS, load_file, load_yaml, parse_set, validate
from softarm_ros.errors import ConfigError
from softarm_ros.sim.scenario import TOP_KEYS, parse_scenario

QUICK = settings(max_examples=40, deadline=None, database=None, suppress_health_check=list(HealthCheck))
LONG = settings(max_examples=3000, deadline=None, database=None, suppress_health_check=list(HealthCheck))
SCRATCH = Path(tempfile.mkdtemp(prefix="softarm_fuzz_"))

NAMES = sorted(SPECS)
LEAVES = sorted({n.split(".")[-1] for n in NAMES} | {n.split(".")[0] for n in NAMES})

numbers = st.one_of(
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 1e-6, 4e5, 1e300, -0.0]),
)
number_text = st.one_of(
    numbers.map(repr),
    st.sampled_from(
        ["4e5", "1.0e6", "1e-6", ".5", "-.5", "1e", "e5", "0x10", "1_000", "0o17", ".inf", "-.inf", ".nan", "1:30"]
    ),
)
scalars = st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=12), number_text)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12,
)
keys = st.one_of(st.sampled_from(NAMES), st.sampled_from(LEAVES), st.text(max_size=16))


def _tree(flat: dict) -> dict:
    """Nest dotted names as a ROS parameter file does (a clash keeps the first)."""
    out: dict = {}
    for name, value in flat.items():
        parts = str(name).split(".")
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                break
            node = nxt
        else:
            node.setdefault(parts[-1], value)
    return out


param_docs = st.one_of(
    st.dictionaries(keys, values, max_size=6).map(lambda d: {"/**": {"ros__parameters": _tree(d)}}),
    st.dictionaries(st.sampled_from(["/**", "ros__parameters", "x"]), values, max_size=3),
    values,
)
file_bytes = st.one_of(
    param_docs.map(lambda d: yaml.safe_dump(d, allow_unicode=True).encode("utf-8")),
    st.binary(max_size=200),
    st.text(max_size=200).map(lambda s: s.encode("utf-8")),
    st.sampled_from(
        [
            b"",
            b"\xff\xfe",
            b"[",
            b"{a: [",
            b"/**: {ros__parameters: 5}",
            b"&a [*a]",
            b"!!python/none ~",
            b"- - - - - - - - - - - - - - - - - - - - -",
            b"/**:\n  ros__parameters:\n    arm: {tip_mas: 1}",
        ]
    ),
)


def _write(data: bytes, name: str = "fuzz.yaml") -> Path:
    path = SCRATCH / name
    path.write_bytes(data)
    return path


def _in_spec(key: str, value) -> bool:
    spec = SPECS[key]
    items = value if spec.kind == "vec" else [value]
    if spec.kind in ("float", "vec", "int"):
        for v in items:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                return False
            if spec.lo is not None and (v < spec.lo or (spec.lo_open and v == spec.lo)):
                return False
            if spec.hi is not None and (v > spec.hi or (spec.hi_open and v == spec.hi)):
                return False
    return True


# ---- the config loader ----
def _check_parameter_file(data: bytes) -> None:
    try:
        params = load_file(_write(data))
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    for key, value in params.items():
        if key in SPECS:
            assert _in_spec(key, value), (key, value)


def _check_validate(values: dict) -> None:
    try:
        merged = validate(values)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    for key in values:
        assert _in_spec(str(key), merged[str(key)]), (key, merged[str(key)])
    assert validate(merged) == merged  # what is accepted is accepted again, unchanged


def _check_set(key: str, text: str) -> None:
    item = f"{key}={text}"
    try:
        k, v = parse_set(item)
        validate({k: v})
    except ConfigError as exc:
        assert "\n" not in str(exc)


test_parameter_files = QUICK(given(file_bytes)(_check_parameter_file))
test_parameter_files_long = pytest.mark.long(LONG(given(file_bytes)(_check_parameter_file)))
test_validate = QUICK(given(st.dictionaries(keys, values, max_size=6))(_check_validate))
test_validate_long = pytest.mark.long(LONG(given(st.dictionaries(keys, values, max_size=6))(_check_validate)))
test_set_items = QUICK(given(keys, st.one_of(number_text, st.text(max_size=20)))(_check_set))
test_set_items_long = pytest.mark.long(LONG(given(keys, st.one_of(number_text, st.text(max_size=20)))(_check_set)))


@QUICK
@given(number_text)
def test_yaml_numbers_are_never_text_where_python_reads_a_float(text):
    """A plain scalar that float() and YAML 1.2 read as a number loads as that number."""
    value = load_yaml(f"x: {text}")["x"]
    if isinstance(value, str):
        import re

        assert not re.fullmatch(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?", text), text


# ---- scenarios ----
section = st.one_of(values, st.dictionaries(st.sampled_from(NAMES + ["z", "t", "hold"]), values, max_size=3))
scenario_docs = st.one_of(
    st.dictionaries(st.sampled_from(TOP_KEYS + ("gains",)), section, max_size=5),
    st.fixed_dictionaries(
        {
            "duration": st.one_of(numbers, st.just(0.002)),
            "pressure": st.lists(st.fixed_dictionaries({"t": numbers, "value": values}), max_size=3),
        }
    ),
    st.fixed_dictionaries(
        {
            "duration": st.just(0.002),
            "controller": st.dictionaries(st.text(max_size=6), values, max_size=2),
            "trajectory": st.dictionaries(
                st.sampled_from(["type", "points", "z0", "t0", "blend"]),
                st.one_of(values, st.sampled_from(["setpoints", "double_sine"])),
                max_size=4,
            ),
        }
    ),
    values,
)


def _check_scenario(doc) -> None:
    try:
        parse_scenario(doc)
    except ConfigError as exc:  # ScenarioError is a ConfigError
        assert "\n" not in str(exc) and str(exc)


test_scenarios = QUICK(given(scenario_docs)(_check_scenario))
test_scenarios_long = pytest.mark.long(LONG(given(scenario_docs)(_check_scenario)))


# ---- the command line ----
def _run(argv: list[str]) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
            code = exc.code if isinstance(exc.code, int) else 2
            assert code in (0, 2)
            if code == 2:
                assert "error:" in err.getvalue()
            return code, err.getvalue()
    text = err.getvalue()
    assert code in (0, 2), (argv, code, text)
    if code == 2:
        lines = [line for line in text.splitlines() if line.strip()]
        assert len(lines) == 1 and "error:" in lines[0], (argv, text)
    assert "Traceback" not in text
    return code, text


tokens = st.one_of(
    st.sampled_from(
        [
            "--pressure",
            "--tip-force",
            "--tip-moment",
            "--frame",
            "base",
            "body",
            "--config",
            "--set",
            "--json",
            "--csv",
            "--out",
            "--quiet",
            "--metadata",
            "-1e5",
            "0",
            "1e4",
            "nan",
            "-inf",
            "4e5",
            "arm.tip_mass=0.1",
            "arm.tip_mas=1",
            "solver.dt=2",
            "solver.n_nodes=1.5",
            "=",
            "--",
        ]
    ),
    number_text,
    st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=10),
)
FILE = "@file"  # replaced by a random file's path


def _check_cli(command: list[str], args: list[str], data: bytes) -> None:
    path = str(_write(data, "cli.yaml"))
    argv = command + [path if a == FILE else a for a in args]
    if command == ["bag", "repair"]:
        argv += [str(SCRATCH / "repaired.mcap")]
    if command == ["plot"]:
        argv += ["--out", str(SCRATCH / "plot.png")]
    _run(argv)


COMMANDS = st.sampled_from([["statics"], ["info"], ["bag", "repair"], ["plot"], ["compare"], ["simulate"]])
cli_args = st.lists(st.one_of(tokens, st.just(FILE)), max_size=7)


test_cli = QUICK(given(COMMANDS, cli_args, file_bytes)(_check_cli))
test_cli_long = pytest.mark.long(LONG(given(COMMANDS, cli_args, file_bytes)(_check_cli)))


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@QUICK
@given(
    st.lists(
        st.one_of(number_text.filter(_is_float), st.sampled_from(["-1e5", "-.5", "-1E+3", "1e4", "0"])),
        min_size=3,
        max_size=3,
    )
)
def test_pressure_values_are_values_not_options(pressures):
    """``--pressure`` takes any three numbers, negative ones too; a bad one is a range error naming it."""
    code, err = _run(["statics", "--pressure", *pressures, "--json"])
    if code == 2:
        assert "--pressure" in err or "argument" in err
        assert "expected 3 argument" not in err
