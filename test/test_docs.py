"""The documentation stays true: generated references current, the README's commands and example run as written.

What a newcomer does after ``make demo`` is run in a temporary folder exactly as the README writes it (its
Quickstart block and its Python example). ``make demo`` itself (``softarm demo``: the 8 s set-point scenario
through the ROS graph, recorded and plotted, about a minute of wall time) is too slow for ``make test``; its
parts are tested on their own: the lockstep graph (``test_graph.py``), a bringup recording read by rosbags
(``test_recorder.py::test_bringup_recording_is_read_by_rosbags``) and ``softarm plot`` (``test_simulate_cli.py``).
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from softarm_ros import config, contract, docgen

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
README = REPO / "README.md"
BIN = Path(sys.executable).parent

# docs/ files the README links that other parts of issue 13 write (they exist once those are merged)
WRITTEN_ELSEWHERE = {
    "engine.md",
    "closed-loop-speed.md",
    "graph.md",
    "hil.md",
    "visualization.md",
    "ros.md",
    "recordings.md",
    "configuration.md",
    "calibration.md",
    "sweep.md",
}


def _block(text: str, heading: str, lang: str) -> str:
    """The first ```lang code block after the line ``heading``."""
    after = text.split(f"\n{heading}\n", 1)[1]
    match = re.search(rf"```{lang}\n(.*?)```", after, re.S)
    assert match, f"no {lang} block under {heading!r}"
    return match.group(1)


def _quickstart_commands() -> list[list[str]]:
    lines = _block(README.read_text(encoding="utf-8"), "## Quickstart", "sh").splitlines()
    cmds = [shlex.split(line, comments=True) for line in lines]
    return [c for c in cmds if c and c[0] != "."]  # `. .venv/bin/activate`: the PATH below does that


@pytest.mark.parametrize("name", sorted(docgen.GENERATED))
def test_generated_reference_is_current(name):
    assert name not in docgen.stale(DOCS), (
        f"docs/{name} is stale: run `{docgen.REGENERATE}` (after `make install`) and commit the result"
    )


def test_parameter_reference_names_every_parameter_and_its_range():
    text = (DOCS / "parameters.md").read_text(encoding="utf-8")
    for key in config.SPECS:
        row = next((ln for ln in text.splitlines() if ln.startswith(f"| `{key}` |")), None)
        assert row is not None, key
        assert config.SPECS[key].unit in row
    # a parameter added to SPECS changes the reference, so the check above cannot pass on a stale file
    extra = {**config.SPECS, "solver.new_knob": config.Spec("int", 1, 9, unit="steps", doc="a new knob")}
    assert "| `solver.new_knob` | int | [1, 9] | steps |" in docgen.parameters_markdown(extra)
    assert docgen.parameters_markdown(extra) != text


def test_the_allowed_column_and_softarm_params_say_what_each_kind_holds():
    """A text parameter's range is "any text" (or its choices), never "a finite number": in docs/parameters.md, in
    ``softarm params`` and in the error for a value of the wrong kind.

    With Spec.describe_range calling every choice-less parameter a number it failed on the 11 text parameters
    (bridge.port, sensor.frame_id, the nodes' scenario, section, status_file and wait_for_subscriber)."""
    rows = {
        ln.split("`")[1]: ln
        for ln in (DOCS / "parameters.md").read_text(encoding="utf-8").splitlines()
        if ln[:3] == "| `"
    }
    params = subprocess.run([str(BIN / "softarm"), "params"], capture_output=True, text=True, timeout=60).stdout
    lines = {ln.split()[0]: ln for ln in params.splitlines() if ln.strip()}
    text_keys = [k for k, spec in config.SPECS.items() if spec.kind == "str" and not spec.choices]
    assert len(text_keys) >= 11, text_keys
    for key, spec in config.SPECS.items():
        allowed = [c.strip() for c in rows[key].split(" | ")][2]
        if spec.kind == "str":
            expected = f"one of {', '.join(spec.choices)}" if spec.choices else "any text"
            assert allowed == expected, rows[key]
            assert f"({expected})" in lines[key], lines[key]
        elif spec.kind == "bool":
            assert allowed == "true or false", rows[key]
        else:
            assert allowed[0] in "[(" or allowed.startswith("each in "), rows[key]
        if spec.kind in ("str", "bool"):
            assert "number" not in rows[key].split(" | ")[2] and "finite number" not in lines[key], key
    with pytest.raises(config.ConfigError, match=r"^bridge\.port = 5: must be any text$"):
        config.validate_value("bridge.port", 5)


def test_topic_table_holds_every_contract_topic():
    text = (DOCS / "architecture.md").read_text(encoding="utf-8")
    for t in contract.topics().values():
        assert f"| `{t.name}` | `{t.type}` |" in text, t.name


def test_readme_is_short_and_starts_with_the_two_commands():
    text = README.read_text(encoding="utf-8")
    assert len(text.encode("utf-8")) < 8192
    first = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    assert "make demo" in first and "make test" in first


def test_readme_quickstart_runs_as_written(tmp_path):
    """clone, make demo, then the Quickstart block in the repository: each command exits 0 and writes its files."""
    (tmp_path / "config").symlink_to(REPO / "config")  # the commands name config/scenarios/... of the checkout
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg"}
    outputs = {}
    commands = _quickstart_commands()
    assert [c[:2] for c in commands][:4] == [
        ["softarm", "statics"],
        ["softarm", "simulate"],
        ["softarm", "info"],
        ["softarm", "plot"],
    ]
    for cmd in commands:
        res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, f"{shlex.join(cmd)}: exit {res.returncode}\n{res.stderr[-2000:]}"
        outputs[cmd[1]] = res.stdout
    # statics at 30 kPa: a straight arm under the end-cap force, the tip mass and its own weight (docs/model.md
    # numbers 1 and 3 together): z_L = L0 + (3 P A_i + m_t g) L0 / (EA) + rho A g L0^2 / (2 EA)
    E, A, L0, rho, g, mt, Ai = 350e3, 0.6e-3, 0.17, 1100.0, 9.81, 0.2, 3.141592653589793e-4
    z = L0 + (3 * 30e3 * Ai + mt * g) * L0 / (E * A) + rho * A * g * L0**2 / (2 * E * A)
    tip_z = float(re.search(r"z = ([0-9.]+) mm", outputs["statics"]).group(1)) * 1e-3
    assert abs(tip_z - z) < 1e-8
    for name in ("step.csv", "step.mcap", "step.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert contract.topic("tip_pose").name in outputs["info"]
    assert "arm.youngs_modulus" in outputs["params"]


def _tip_after_the_step(stdout: str) -> tuple[float, float]:
    match = re.search(r"t = ([0-9.]+) s, tip z = ([0-9.]+) m", stdout)
    assert match, stdout
    return float(match.group(1)), float(match.group(2))


@pytest.mark.parametrize("where", ["repository", "elsewhere"])
def test_readme_python_example_runs_where_it_says_and_reaches_the_closed_form(tmp_path, where):
    """The README's Python example, with the venv's Python, in the repository (its folder first on sys.path, where
    the source tree's softarm_ros/ has no compiled kernel) and in any other folder: it runs and the tip
    0.2 s after a 30 kPa step is at the static closed form.

    In the repository it failed before the package took its submodules from the installed copy there
    (softarm_ros/__init__.py): "the compiled rod kernel softarm_ros/model/_kernel*.so is missing"."""
    text = README.read_text(encoding="utf-8")
    code = _block(text, "## Python API", "python")
    assert len(code.strip().splitlines()) <= 6
    assert "in the repository too" in text.split("## Python API", 1)[1].split("```", 1)[0]
    cwd = REPO if where == "repository" else tmp_path
    assert (cwd / "softarm_ros" / "__init__.py").is_file() == (where == "repository")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    t, tip_z = _tip_after_the_step(res.stdout)
    assert t == 0.2
    # 0.2 s after the 30 kPa step the axial mode (zeta = 0.46 at eta = 1500) has decayed to ~1e-3 of the
    # 22 mm stretch: the tip is at the static closed form of the quickstart test within 0.1 mm
    E, A, L0, rho, g, mt, Ai = 350e3, 0.6e-3, 0.17, 1100.0, 9.81, 0.2, 3.141592653589793e-4
    z = L0 + (3 * 30e3 * Ai + mt * g) * L0 / (E * A) + rho * A * g * L0**2 / (2 * E * A)
    assert abs(tip_z - z) < 1e-4


def test_a_source_tree_imports_the_installed_build_and_warns_when_edited_since(tmp_path):
    """A folder holding the source tree's softarm_ros/__init__.py (no compiled kernel beside it) takes its submodules
    from the installed copy; a source file newer than that install is named in a warning, none when there is none."""
    tree = tmp_path / "softarm_ros"
    tree.mkdir()
    (tree / "__init__.py").write_text((REPO / "softarm_ros" / "__init__.py").read_text(encoding="utf-8"))
    installed = Path(config.__file__).resolve().parent
    probe = "import softarm_ros.model.kernel as k; print(k.__file__)"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def run() -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True)

    old = (installed / "__init__.py").stat().st_mtime - 10.0
    os.utime(tree / "__init__.py", (old, old))
    res = run()
    assert res.returncode == 0, res.stderr
    assert Path(res.stdout.strip()).resolve() == installed / "model" / "kernel.py"
    assert "changed after the install" not in res.stderr, res.stderr
    (tree / "edited.py").write_text("x = 1\n")  # now: newer than the install
    res = run()
    assert res.returncode == 0, res.stderr
    assert "edited.py changed after the install" in res.stderr and "make install" in res.stderr, res.stderr


def _defined_tests(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}


def test_every_test_the_docs_cite_exists():
    cited = set()
    for path in [README, *DOCS.glob("*.md")]:
        cited |= set(re.findall(r"(test_\w+\.py)::(test_\w+)", path.read_text(encoding="utf-8")))
    assert len(cited) > 40
    missing = [
        f"{f}::{t}"
        for f, t in sorted(cited)
        if not (REPO / "test" / f).is_file() or t not in _defined_tests(REPO / "test" / f)
    ]
    assert not missing, missing


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_links_between_the_docs_resolve():
    bad = []
    for path in [README, *DOCS.glob("*.md")]:
        for target in re.findall(r"\]\(([^)\s]+)\)", path.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            if not dest.exists():
                if dest.name not in WRITTEN_ELSEWHERE:
                    bad.append(f"{path.name}: {target}")
                continue
            if anchor and dest.suffix == ".md":
                headings = re.findall(r"^#+ (.+)$", dest.read_text(encoding="utf-8"), re.M)
                if anchor not in {_anchor(h) for h in headings}:
                    bad.append(f"{path.name}: {target}")
    assert not bad, bad


def test_docs_stand_on_their_own():
    # the repository cites only itself: README, docs, the package (as installed, and the source tree), the tests,
    # config and launch files
    banned = ("../" + "shared", "MODEL" + "-NOTES", "ENGINE" + "_API")
    root = Path(__file__).resolve().parent.parent
    files = [
        README,
        *DOCS.glob("*.md"),
        *Path(docgen.__file__).parent.rglob("*.py"),
        *Path(docgen.__file__).parent.rglob("*.c"),
        *(root / "test").glob("*.py"),
        *(root / "config").rglob("*.yaml"),
        *(root / "launch").glob("*.py"),
    ]
    hits = [f"{p}: {b}" for p in files for b in banned if b in p.read_text(encoding="utf-8")]
    assert not hits, hits


# A citation of a section of the docs in the code: `docs/model.md "Boundary conditions"`, `docs/model.md, Conditioning`,
# `docs/model.md number 5`, `docs/architecture.md "Lockstep semantics"`.
CITATION = re.compile(
    r"docs/(\w[\w-]*\.md)(?:'s)?[,:]?\s+"  # a space after the file: `docs/x.md")` is a file name, not a citation
    r"(?:\"([^\"\n]+)\"|numbers? (\d+(?:(?:,| and|, and) \d+)*)|([A-Z][\w ]+))"
)


def _unresolved(text: str) -> list[str]:
    bad = []
    for m in CITATION.finditer(text):
        dest = DOCS / m.group(1)
        if not dest.is_file():
            bad.append(m.group(0))
            continue
        doc = dest.read_text(encoding="utf-8")
        headings = [h.lower() for h in re.findall(r"^#+ (.+)$", doc, re.M)]
        if m.group(3):
            wanted = [f"number {n}" for n in re.findall(r"\d+", m.group(3))]
        else:
            wanted = [(m.group(2) or m.group(4)).strip().lower()]
        if not all(any(h.startswith(w) or w in h for h in headings) for w in wanted):
            bad.append(m.group(0))
    return bad


def test_citations_of_the_docs_in_the_code_name_existing_sections():
    assert _unresolved('docs/model.md number 9, docs/model.md "No such part"') == [
        "docs/model.md number 9",
        'docs/model.md "No such part"',
    ]
    assert _unresolved("docs/model.md numbers 1, 2 and 7; docs/model.md, Conditioning of the shooting problem") == []
    bad = []
    for folder in ("softarm_ros", "test", "config", "launch"):
        for path in (REPO / folder).rglob("*"):
            if path.suffix in (".py", ".c", ".yaml") and path != Path(__file__):
                bad += [f"{path.relative_to(REPO)}: {b}" for b in _unresolved(path.read_text(encoding="utf-8"))]
    assert not bad, bad


# subcommands the README names that other parts of issue 13 add (registered once those are merged)
ADDED_ELSEWHERE = {"calibrate", "table2", "sweep"}


def test_commands_and_paths_the_docs_name_exist():
    from softarm_ros.cli import COMMANDS

    bad = []
    for path in [README, *DOCS.glob("*.md")]:
        text = path.read_text(encoding="utf-8")
        for sub in re.findall(r"`softarm ([a-z][a-z0-9-]*)", text):
            if sub not in COMMANDS and sub not in ADDED_ELSEWHERE:
                bad.append(f"{path.name}: softarm {sub}")
        for name in re.findall(r"`((?:softarm_ros|config|test|msg_defs|launch)/[^`<*\s]*)`", text):
            if not (REPO / name.split("::")[0]).exists():
                bad.append(f"{path.name}: {name}")
    assert not bad, bad
