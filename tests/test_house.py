"""The house keeps its shape: the wings never import slam or each other; the CLI imports light."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
WINGS = ("frontend", "loop_closure", "backend")
HEAVY = ("torch", "gtsam", "cv2", "open3d", "pycolmap", "kiss_icp", "onnxruntime", "sklearn", "evo")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("wing", WINGS)
def test_wing_imports_neither_slam_nor_other_wings(wing):
    forbidden = {"slam", *WINGS} - {wing}
    files = sorted((REPO / wing).rglob("*.py"))
    assert files, f"{wing}/ has no modules"
    bad = {str(f.relative_to(REPO)): sorted(_imports(f) & forbidden) for f in files}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, f"wing {wing} imports forbidden packages: {bad}"


def test_the_checker_catches_a_violation(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import numpy\nfrom slam.geometry import inverse\ndef f():\n    import backend.graph\n")
    assert {"slam", "backend"} <= _imports(f)


def test_cli_import_loads_no_heavy_library():
    code = (
        "import sys, slam.cli; "
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "", f"`slam --help` would import: {out.stdout.strip()}"


@pytest.mark.parametrize("wing", WINGS)
def test_wing_package_imports_light(wing):
    code = f"import sys, {wing}; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "", f"import {wing} pulls in: {out.stdout.strip()}"


def test_slam_modules_import_without_cycles():
    """No import cycle among slam's modules, counting the lazy imports inside functions (an
    __init__ re-exporting its package's modules and TYPE_CHECKING-only imports aside)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import code_shape
    finally:
        sys.path.pop(0)
    s = code_shape.shape()
    assert s["cycles_module_level"] == [] and s["cycles_with_function_imports"] == []
    assert len(s["modules"]) > 50 and s["modules"]["slam.cli"]["lines"] > 0
    # the checker sees a cycle when there is one
    assert code_shape.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
