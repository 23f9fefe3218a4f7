"""The arm's ground floor: its parameters derive the physics once (eq. 10, 12) and its C is shared (that it imports
nothing above it, and the model and the controller not each other, is test_layers.py's: docs/architecture.md)."""

from __future__ import annotations

import io
import math
import re
import tokenize
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from softarm_ros import config
from softarm_ros.arm import ArmParameters
from softarm_ros.arm.rotations import quaternion_xyzw
from softarm_ros.control import SlidingModeController, TipWrenchEstimator, controller_defaults
from softarm_ros.control._native import TIP as CONTROL_TIP
from softarm_ros.model import CosseratArm
from softarm_ros.model.kernel import NODE_FIELDS, NY
from softarm_ros.model.state import NODE_LAYOUT, RodState

SOURCE = Path(__file__).resolve().parent.parent / "softarm_ros"  # the C sources too (not installed)


def test_the_derived_physics_is_eq_10_and_12():
    arm = config.settings(ArmParameters, {})
    E, nu, A, eta, I = 350e3, 0.48, 0.6e-3, 1500.0, np.array([3e-6, 3e-6, 6e-6])
    G = E / (2 * (1 + nu))
    assert arm.shear_modulus == G
    np.testing.assert_allclose(arm.linear_stiffness, [G * A, G * A, E * A], rtol=1e-15)
    np.testing.assert_allclose(arm.angular_stiffness, [E * I[0], E * I[1], G * I[2]], rtol=1e-15)
    np.testing.assert_allclose(arm.linear_damping, [eta * A, eta * A, 3 * eta * A], rtol=1e-15)
    np.testing.assert_allclose(arm.angular_damping, [3 * eta * I[0], 3 * eta * I[1], eta * I[2]], rtol=1e-15)
    assert arm.chamber_area == math.pi * 0.01**2 and arm.mass_per_length == 1100.0 * A
    d = 0.03
    np.testing.assert_allclose(
        arm.chamber_positions, [[-d, 0, 0], [d / 2, math.sqrt(3) * d / 2, 0], [d / 2, -math.sqrt(3) * d / 2, 0]]
    )


def test_the_model_the_controller_and_the_estimator_read_the_one_object():
    p = controller_defaults()
    arm = config.settings(ArmParameters, p)
    rod = CosseratArm(arm)._rod
    assert list(rod.Kl) == list(arm.linear_stiffness) and list(rod.Vt) == list(arm.angular_damping)
    assert list(rod.p) == list(arm.chamber_positions.ravel()) and rod.rhoA == arm.mass_per_length
    est = TipWrenchEstimator(arm)
    assert (est.EA, est.VA) == (arm.linear_stiffness[2], arm.linear_damping[2])
    assert np.array_equal(est.K_theta, arm.angular_stiffness) and np.array_equal(est.V_theta, arm.angular_damping)
    ctl = SlidingModeController.from_config(p)
    assert list(ctl.native.areas) == [arm.chamber_area] * 3
    assert np.array_equal(ctl.chambers.positions, arm.chamber_positions)


def test_the_model_s_and_the_controller_s_tip_measurements_carry_the_same_bits():
    """Both kernels include arm/rotations.h: the model's tip() and the controller's give one result."""
    rng = np.random.default_rng(3)
    for R in Rotation.random(300, random_state=17).as_matrix():
        Y = rng.standard_normal((4, NY))
        Y[-1, NODE_FIELDS["R"]] = R.reshape(9)
        model_tip = RodState(0.0, np.zeros(4), Y, np.zeros((4, 12))).tip_values()
        control_tip = np.empty(10)
        CONTROL_TIP(Y, NODE_LAYOUT, control_tip)
        assert np.array_equal(model_tip, control_tip)
        assert np.array_equal(model_tip[:4], quaternion_xyzw(R))


# The shapes eq. 10 and eq. 12 take as code (arm/params.py writes each once; comments and strings may name them).
_PHYSICS = {
    "G = E / (2 (1 + nu))": r"/\s*\(\s*2(?:\.0*)?\s*\*\s*\(\s*1(?:\.0*)?\s*\+",
    "sqrt(3) of the chamber positions": r"sqrt\(\s*3(?:\.0*)?\s*\)|\b3(?:\.0*)?\s*\*\*\s*0?\.5\b|0\.866025",
    "3 eta of the damping": r"\b3(?:\.0*)?\s*\*\s*(?:\w+\.)*(?:eta|viscosity)\b|\b(?:eta|viscosity)\s*\*\s*3\b",
    "E I, G I33 of the stiffness": r"\b(?:E|G|youngs_modulus|shear_modulus)\s*\*\s*(?:\w+\.)*(?:I|second_moment)\b",
    "E A, G A of the stiffness": r"\b(?:E|G|youngs_modulus|shear_modulus)\s*\*\s*(?:\w+\.)*(?:A|area)\b",
    "pi r^2 of a chamber": r"\bpi\s*\*\s*(?:\w+\.)*chamber_radius|chamber_radius\s*\*\*\s*2",
}
# A YAML parse; a parameter file is parsed by config.py alone (load_parameters, parse_parameters).
_YAML_PARSE = re.compile(r"\byaml\.(?:safe_load|load|full_load|unsafe_load|load_all|safe_load_all)\b|\bload_yaml\b")
# Files that parse YAML that is no parameter file (file: what it reads).
_YAML_READERS = {
    "config.py": "the loader itself: parameter files",
    "contract.py": "the topic contract (topics.yaml)",
    "messages/qos.py": "QoS profiles as a recording's metadata holds them",
    "messages/definitions.py": "the vendored message type hashes",
    "sim/scenario.py": "the scenario reader (scenario_from_text); its overrides are validated, not loaded",
    "sim/compare.py": "the values McapSink writes into a recording's metadata (flat plant values, initial pressure)",
    "graph/params.py": "the controller keys a scenario file names itself (the names, not their values)",
    "cli/sweep.py": "a sweep file",
    "nodes/trajectory.py": "an inline trajectory section (trajectory_node.section)",
}


def _code(path: Path) -> str:
    """A source file with its comments and string literals blanked (same lines and columns): the code alone."""
    text = path.read_text(encoding="utf-8")
    if path.suffix != ".py":  # C: /* */ and // comments, "..." strings
        blank = lambda m: re.sub(r"[^\n]", " ", m.group())  # noqa: E731 - keeps the lines where they are
        return re.sub(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"', blank, text, flags=re.S)
    starts = [0]
    for line in text.splitlines(keepends=True):
        starts.append(starts[-1] + len(line))
    chars = list(text)
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type in (tokenize.COMMENT, tokenize.STRING):
            a, b = starts[tok.start[0] - 1] + tok.start[1], starts[tok.end[0] - 1] + tok.end[1]
            chars[a:b] = [c if c == "\n" else " " for c in chars[a:b]]
    return "".join(chars)


def _sources(root: Path) -> list[Path]:
    return sorted(p for ext in ("*.py", "*.c", "*.h") for p in root.rglob(ext))


def _physics_copies(root: Path) -> list[str]:
    """Every place below ``root`` outside ``arm/`` whose code has one of eq. 10's or eq. 12's shapes."""
    found = []
    for path in _sources(root):
        rel = path.relative_to(root).as_posix()
        if rel.startswith("arm/"):
            continue
        code = _code(path)
        for name, pattern in _PHYSICS.items():
            found += [f"{rel}:{code[: m.start()].count(chr(10)) + 1}: {name}" for m in re.finditer(pattern, code)]
    return found


def _yaml_parsers(root: Path) -> dict[str, int]:
    """The Python files below ``root`` whose code parses YAML, and how often."""
    counts = {p.relative_to(root).as_posix(): len(_YAML_PARSE.findall(_code(p))) for p in root.rglob("*.py")}
    return {rel: n for rel, n in counts.items() if n}


def test_eq_10_and_12_are_written_in_the_arm_alone():
    assert (SOURCE / "control" / "_smc.c").is_file() and (SOURCE / "model" / "_kernel.c").is_file()
    assert not _physics_copies(SOURCE)
    own = _code(SOURCE / "arm" / "params.py")
    missing = [name for name, pattern in _PHYSICS.items() if not re.search(pattern, own)]
    assert not missing, f"patterns that no longer match arm/params.py itself: {missing}"


def test_parameter_files_are_read_by_the_config_loader_alone():
    readers = _yaml_parsers(SOURCE)
    assert set(readers) <= set(_YAML_READERS), sorted(set(readers) - set(_YAML_READERS))
    assert set(_YAML_READERS) <= set(readers), f"no YAML read left: drop {sorted(set(_YAML_READERS) - set(readers))}"


def test_the_physics_and_loader_checks_find_a_planted_copy(tmp_path):
    (tmp_path / "arm").mkdir()
    (tmp_path / "arm" / "params.py").write_text("G = E / (2.0 * (1.0 + nu))\n", encoding="utf-8")
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "prose.py").write_text(
        '# G = E / (2.0 * (1.0 + nu)), V = 3.0 * eta * A\nMSG = "E * I and sqrt(3.0)"\n', encoding="utf-8"
    )
    assert _physics_copies(tmp_path) == [] and _yaml_parsers(tmp_path) == {}
    (tmp_path / "model" / "copy.py").write_text(
        "import yaml\n"
        "G = self.youngs_modulus / (2 * (1 + self.poisson_ratio))\n"
        "s3 = math.sqrt(3) / 2\n"
        "Vl = np.array([eta * A, eta * A, 3.0 * self.viscosity * A])\n"
        "Kt = np.array([E * I[0], E * I[1], G * I[2]])\n"
        "EA = p.youngs_modulus * p.area\n"
        "Ai = math.pi * p.chamber_radius**2\n"
        "doc = yaml.safe_load(open('arm.yaml').read())\n",
        encoding="utf-8",
    )
    (tmp_path / "control").mkdir()
    (tmp_path / "control" / "copy.c").write_text(
        "/* G = E / (2 (1 + nu)) */\ndouble G = E / (2.0 * (1.0 + nu));\n", encoding="utf-8"
    )
    found = _physics_copies(tmp_path)
    assert {f.split(": ", 1)[1] for f in found} == set(_PHYSICS), found
    assert "control/copy.c:2: G = E / (2 (1 + nu))" in found and not any(f.startswith("model/prose") for f in found)
    assert _yaml_parsers(tmp_path) == {"model/copy.py": 1}
