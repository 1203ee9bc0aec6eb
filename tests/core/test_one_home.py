"""Robot facts and occlusion levels have one home (harvest_core.robot, harvest_core.occlusion): a service that
defines one of them again, or spells out a Panda joint name, fails here."""

from __future__ import annotations

import ast
import shutil
import subprocess
from pathlib import Path

from harvest_core import occlusion, robot

SERVICES = Path(__file__).resolve().parents[2] / "services"
HOMES = {SERVICES / "core/harvest_core/robot.py", SERVICES / "core/harvest_core/occlusion.py"}
# Names that belong to the homes; defining one anywhere else (module level or in a class) is a copy.
SHARED_NAMES = {
    name
    for module in (robot, occlusion)
    for name in dir(module)
    if name.isupper() and not name.startswith("_") and name not in {"URDF_RELATIVE"}
}
# Values that identify a robot fact even under another name: a joint limit, the TCP offset, the home pose.
FACT_VALUES = {2.8973, 1.7628, 3.0718, 3.7525, 2.175, 2.61, 0.1034, 2.356}


def _python_files(root: Path) -> list[Path]:
    """The project's own Python files under ``root``: tracked by git where it is a checkout, otherwise every file
    outside build output (``pip install ./services/x`` in a clone leaves build/lib/ copies of the sources)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", "*.py"], cwd=root, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return sorted(
            p
            for p in root.rglob("*.py")
            if not {"build", "dist"} & set(p.relative_to(root).parts) and ".egg-info" not in p.as_posix()
        )
    return sorted(root / f for f in listed.split("\0") if f)


def _sources() -> list[Path]:
    return [
        p
        for p in _python_files(SERVICES)
        if p not in HOMES and not p.name.endswith("_pb2.py") and "harvest/v1" not in p.as_posix()
    ]


def _docstrings(tree: ast.Module) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def copies_in(source: str, name: str) -> list[str]:
    """Definitions of a shared name, joint-name literals and robot numbers in one module's source."""
    tree = ast.parse(source, name)
    docs = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        found += [
            f"{name}:{node.lineno} defines {t.id}" for t in targets if isinstance(t, ast.Name) and t.id in SHARED_NAMES
        ]
        if isinstance(node, ast.Constant) and id(node) not in docs:
            if (isinstance(node.value, str) and "panda_joint" in node.value) or (
                isinstance(node.value, float) and abs(node.value) in FACT_VALUES
            ):
                found.append(f"{name}:{node.lineno} spells {node.value!r}")
    return found


def test_the_homes_hold_the_facts_and_the_scan_reads_the_services() -> None:
    assert robot.ARM_JOINTS == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert SHARED_NAMES >= {"ARM_JOINTS", "Q_MIN", "TCP_OFFSET_M", "HOME_TCP_M", "T_HAND_CAMERA", "ZERO_TOLERANCE"}
    assert {2.8973, 3.7525, 3.0718} <= {abs(float(v)) for v in (*robot.Q_MIN, *robot.Q_MAX)}
    assert len(_sources()) > 50


def test_the_scan_catches_a_copy() -> None:
    copy = (
        'ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))\nq_max = [2.8973]\nZERO_TOLERANCE: float = 0.01\n'
    )
    assert sorted(copies_in(copy, "x.py")) == [
        "x.py:1 defines ARM_JOINTS",
        "x.py:1 spells 'panda_joint'",
        "x.py:2 spells 2.8973",
        "x.py:3 defines ZERO_TOLERANCE",
    ]
    assert copies_in('"""Reorders to panda_joint1..7."""\n', "doc.py") == []


def test_no_service_defines_a_robot_fact_or_an_occlusion_threshold_again() -> None:
    found = [f for path in _sources() for f in copies_in(path.read_text(), str(path.relative_to(SERVICES)))]
    assert not found, "import these from harvest_core.robot / harvest_core.occlusion:\n" + "\n".join(found)


def test_build_output_of_an_in_tree_install_is_not_scanned(tmp_path) -> None:
    """`pip install ./services/core` inside the clone leaves services/core/build/lib/harvest_core/occlusion.py;
    that copy of a home is build output, not a service defining the fact again."""
    build = SERVICES / "core/build/lib/harvest_core"
    made = not build.exists()
    build.mkdir(parents=True, exist_ok=True)
    copy = build / "copy_of_occlusion.py"
    try:
        copy.write_text("ZERO_TOLERANCE = 0.01\n")
        assert copy not in _sources()
        assert len(_sources()) > 50
    finally:
        if made:
            shutil.rmtree(SERVICES / "core/build")
        else:
            copy.unlink()
    # outside a git checkout (an unpacked sdist), build/ and dist/ are skipped by name
    (tmp_path / "svc/build/lib").mkdir(parents=True)
    (tmp_path / "svc/build/lib/a.py").write_text("")
    (tmp_path / "svc/b.py").write_text("")
    assert _python_files(tmp_path) == [tmp_path / "svc/b.py"]
