"""The config loader as a user meets it (issue 11 point 6, issue 16 "Numbers as ROS 2 reads them").

Unknown keys name the closest known key; directories, binary and non-UTF-8 files are one-line errors
(exit 2, never a traceback) for ``--config`` and for scenarios (``simulate``, ``bringup``); negative
numbers in ``--pressure`` reach validation; and ``4e5``, ``1.0e6``, ``1e-6``, ``.5`` are floats with the
value ROS 2's own parameter parser (rcl_yaml_param_parser, what ``--params-file`` uses) gives them.
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from softarm_ros.cli import main
from softarm_ros.config import SPECS, closest_key, load_file, load_yaml, parse_set, validate
from softarm_ros.errors import ConfigError, ScenarioError
from softarm_ros.sim import load_scenario

SOFTARM = str(Path(sys.executable).with_name("softarm"))

# the number forms of issue 16, each with the value Python's float() (C strtod, as rcl) gives its text
FORMS = ["4e5", "1.0e6", "1e-6", ".5", "-.5", "+1e3", "4E5", "1.5e+2", "2.", "-3.25"]


def _softarm(*args: str, **kw) -> subprocess.CompletedProcess:
    """The console script in its own process (as a user runs it)."""
    return subprocess.run([SOFTARM, *map(str, args)], capture_output=True, text=True, timeout=120, **kw)


def _cli(*args: str) -> subprocess.CompletedProcess:
    """The same ``softarm`` entry point in this process (quick: the imports are paid once); any exception
    that is not one of the package's errors propagates and fails the test, as a traceback would."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _one_line_error(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, p.stderr
    return lines[0]


def _params_file(path: Path, body: str) -> Path:
    path.write_text("/**:\n  ros__parameters:\n" + body, encoding="utf-8")
    return path


# ---- unknown keys ----
def test_misspelt_key_in_a_config_file_names_the_closest_key(tmp_path):
    f = _params_file(tmp_path / "arm.yaml", "    arm:\n      tip_mas: 0.1\n")
    line = _one_line_error(_softarm("statics", "--pressure", "0", "0", "0", "--config", f))
    assert "unknown parameter 'arm.tip_mas'" in line and "did you mean 'arm.tip_mass'" in line
    with pytest.raises(ConfigError, match=r"arm\.tip_mas.*arm\.tip_mass"):
        load_file(f)


@pytest.mark.parametrize(
    ("key", "near"),
    [
        ("solver.dtt", "solver.dt"),
        ("arm.youngs_modul", "arm.youngs_modulus"),
        ("controler.k1", "controller.k1"),
        ("rod.tip_mass", "arm.tip_mass"),
    ],
)
def test_closest_key(key, near):
    assert closest_key(key) == near
    with pytest.raises(ConfigError, match=f"did you mean '{near}'"):
        validate({key: 1.0})


def test_a_key_far_from_every_known_one_says_where_to_look():
    with pytest.raises(ConfigError, match="unknown parameter 'zzz' \\(see docs/configuration.md"):
        validate({"zzz": 1})


def test_ros_node_parameters_pass_through(tmp_path):
    f = _params_file(tmp_path / "p.yaml", "    use_sim_time: true\n    arm:\n      tip_mass: 0.1\n")
    params = load_file(f)
    assert params["arm.tip_mass"] == 0.1 and params["use_sim_time"] is True


def test_misspelt_key_in_scenario_overrides_names_the_closest_key():
    from softarm_ros.sim import parse_scenario

    doc = {"duration": 0.01, "overrides": {"arm.tip_mas": 0.1}, "pressure": [{"t": 0.0, "value": [0, 0, 0]}]}
    with pytest.raises(ScenarioError, match="did you mean 'arm.tip_mass'"):
        parse_scenario(doc)


# ---- directories, binary and non-UTF-8 files ----
BAD_FILES = {
    "directory": (None, "is a directory"),
    "binary": (b"\x7fELF\x02\x01\x01\x00\x00\x00duration: 1\n", "is a binary file"),
    "latin1": ("duration: 1.0  # d\xe9j\xe0 vu\n".encode("latin-1"), "is not UTF-8 text"),
    "utf16": ("duration: 1.0\n".encode("utf-16"), "is a binary file"),  # NUL bytes
}


def _bad_file(tmp_path: Path, kind: str) -> Path:
    data, _ = BAD_FILES[kind]
    path = tmp_path / f"{kind}.yaml"
    if data is None:
        path.mkdir()
    else:
        path.write_bytes(data)
    return path


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_config_file_that_is_no_text_is_a_one_line_error(tmp_path, kind):
    path = _bad_file(tmp_path, kind)
    line = _one_line_error(_cli("statics", "--pressure", "0", "0", "0", "--config", path))
    assert str(path) in line and BAD_FILES[kind][1] in line


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_scenario_file_that_is_no_text_is_a_one_line_error(tmp_path, kind):
    path = _bad_file(tmp_path, kind)
    line = _one_line_error(_cli("simulate", path))
    assert str(path) in line and BAD_FILES[kind][1] in line
    with pytest.raises(ScenarioError, match=BAD_FILES[kind][1]):
        load_scenario(path)


@pytest.mark.parametrize("kind", ["binary", "latin1"])
def test_bringup_refuses_a_scenario_that_is_no_text_before_starting_anything(tmp_path, kind):
    path = _bad_file(tmp_path, kind)
    line = _one_line_error(_cli("bringup", path))
    assert str(path) in line and BAD_FILES[kind][1] in line


# ---- negative numbers in --pressure ----
@pytest.mark.parametrize("value", ["-1e5", "-100000", "-1.5e+4", "-.5"])
def test_negative_pressure_is_a_bad_value_not_a_parse_error(value):
    line = _one_line_error(_cli("statics", "--pressure", value, "0", "0"))
    assert "--pressure" in line and "[0, 100000] Pa" in line and "controller.p_min" in line
    assert "expected 3 argument" not in line


def test_negative_pressure_within_a_widened_range_is_accepted():
    p = _cli("statics", "--pressure", "-1e3", "0", "0", "--set", "controller.p_min=-2e3", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["converged"]


# ---- number forms (issue 16) ----
@pytest.mark.parametrize("text", FORMS)
def test_number_forms_are_floats(text):
    assert load_yaml(f"x: {text}") == {"x": float(text)}
    assert isinstance(load_yaml(f"x: {text}")["x"], float)
    assert parse_set(f"arm.viscosity={text}") == ("arm.viscosity", float(text))


def test_other_scalars_keep_their_yaml_types():
    doc = load_yaml("a: 150\nb: '4e5'\nc: \"1e-6\"\nd: [1e5, 0, 2.5e4]\ne: true\nf: auto\ng: .inf\nh: 1e\n")
    assert doc["a"] == 150 and isinstance(doc["a"], int)
    assert doc["b"] == "4e5" and doc["c"] == "1e-6"  # quoted: text, as in ROS 2
    assert doc["d"] == [1e5, 0, 2.5e4] and isinstance(doc["d"][0], float)
    assert doc["e"] is True and doc["f"] == "auto" and doc["g"] == float("inf") and doc["h"] == "1e"


def test_quoted_number_for_a_float_parameter_says_it_is_text():
    with pytest.raises(ConfigError, match="quoted"):
        validate({"arm.youngs_modulus": "4e5"})


def test_integer_for_a_float_parameter_is_the_same_float():
    assert validate({"arm.youngs_modulus": 400000})["arm.youngs_modulus"] == 400000.0
    assert isinstance(validate({"arm.youngs_modulus": 400000})["arm.youngs_modulus"], float)


def test_number_forms_read_as_ros2_reads_a_params_file(tmp_path, ros_domain):
    """The reference: rcl_yaml_param_parser (``--params-file``) in a real rclpy node, in its own process."""
    body = "".join(f"    p{i}: {text}\n" for i, text in enumerate(FORMS)) + "    q: 150\n"
    f = _params_file(tmp_path / "forms.yaml", body)
    names = [f"p{i}" for i in range(len(FORMS))] + ["q"]
    script = (
        "import json, sys, rclpy\n"
        "from rclpy.node import Node\n"
        "rclpy.init(args=['x', '--ros-args', '--params-file', sys.argv[1]])\n"
        "n = Node('forms', automatically_declare_parameters_from_overrides=True)\n"
        "print(json.dumps({p.name: [type(p.value).__name__, p.value] for p in n.get_parameters(sys.argv[2:])}))\n"
        "n.destroy_node()\n"
        "rclpy.shutdown()\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", script, str(f), *names], capture_output=True, text=True, timeout=120, env=ros_domain
    )
    assert p.returncode == 0, p.stderr
    ros = json.loads(p.stdout.strip().splitlines()[-1])
    ours = load_yaml(f.read_text(encoding="utf-8"))["/**"]["ros__parameters"]
    assert sorted(ros) == sorted(names)
    for name, (kind, value) in ros.items():
        assert (type(ours[name]).__name__, ours[name]) == (kind, value), name


def test_4e5_gives_the_same_tip_to_the_last_bit_in_set_file_and_scenario(tmp_path):
    """Issue 16, acceptance 4: ``4e5`` and ``400000.0`` in ``--set``, a parameter file and a scenario."""
    assert "arm.youngs_modulus" in SPECS
    tips = {}
    for text in ("4e5", "400000.0"):
        p = _cli("statics", "--pressure", "3e4", "0", "1e4", "--set", f"arm.youngs_modulus={text}", "--json")
        assert p.returncode == 0, p.stderr
        tips[("set", text)] = json.loads(p.stdout)["tip_position"]
        f = _params_file(tmp_path / f"e_{text}.yaml", f"    arm:\n      youngs_modulus: {text}\n")
        p = _cli("statics", "--pressure", "3e4", "0", "1e4", "--config", f, "--json")
        assert p.returncode == 0, p.stderr
        tips[("file", text)] = json.loads(p.stdout)["tip_position"]
        sc = tmp_path / f"s_{text}.yaml"
        sc.write_text(
            f"duration: 0.005\noverrides: {{arm.youngs_modulus: {text}}}\n"
            "pressure:\n  - {t: 0.0, value: [3e4, 0, 1e4]}\n",
            encoding="utf-8",
        )
        csv = tmp_path / f"s_{text}.csv"
        p = _cli("simulate", sc, "--csv", csv, "--quiet")
        assert p.returncode == 0, p.stderr
        last = csv.read_text().splitlines()[-1].split(",")
        tips[("scenario", text)] = [float(v) for v in last[1:4]]  # repr round-trips: the exact doubles
    for where in ("set", "file", "scenario"):
        assert tips[(where, "4e5")] == tips[(where, "400000.0")], where
    assert tips[("set", "4e5")] == tips[("file", "4e5")]
    # the value matters (so the comparison could fail): a different modulus moves the tip
    p = _cli("statics", "--pressure", "3e4", "0", "1e4", "--set", "arm.youngs_modulus=4.1e5", "--json")
    assert json.loads(p.stdout)["tip_position"] != tips[("set", "4e5")]


def test_inline_trajectory_section_reads_the_same_number_forms():
    """The trajectory node's inline section (``trajectory_node.section``) is read like a scenario file."""
    import numpy as np

    from softarm_ros import config
    from softarm_ros.nodes.trajectory import TrajectoryNodeSettings, load_trajectory

    home = np.array([0.0, 0.0, 0.17])
    trajs = [
        load_trajectory(
            config.settings(
                TrajectoryNodeSettings,
                {
                    "trajectory_node.scenario": "",
                    "trajectory_node.section": f"{{type: setpoints, t0: 0.0, blend: 1e-1, "
                    f"points: [{{z: {z}, hold: 1e0}}]}}",
                },
            ),
            home,
        )
        for z in ("1.8e-1", "0.18")
    ]
    a, b = (t.sample(0.5).position for t in trajs)
    assert a[2] == b[2] and abs(a[2] - 0.18) < 1e-12
