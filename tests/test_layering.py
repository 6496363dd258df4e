"""Which smolmem packages may import which (every import, lazy ones inside functions included)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "smolmem"
SHARED = {"errors", "paths", "numerics", "schema", "console"}


def imports_of(package: str) -> dict[str, set[str]]:
    """module path -> the smolmem top-level packages it imports."""
    out = {}
    for file in sorted((ROOT / package).rglob("*.py")):
        found = set()
        for node in ast.walk(ast.parse(file.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                parts = name.split(".")
                if parts[0] == "smolmem" and len(parts) > 1:
                    found.add(parts[1])
        out[str(file.relative_to(ROOT))] = found - {package}
    return out


def offenders(package: str, forbidden: set[str], allowed: dict[str, set[str]] | None = None) -> dict[str, set[str]]:
    allowed = allowed or {}
    return {m: bad for m, deps in imports_of(package).items() if (bad := (deps & forbidden) - allowed.get(m, set()))}


CAPABILITIES = {"policy", "sim", "perception", "training", "evaluate", "curate", "servo", "serve", "viz"}
JOBS_AND_UP = {"demo", "cli", "lerobot_plugins"}


def test_curation_stands_on_lerobot_alone():
    # `curate align` reads an arm's twin alignment (servo/alignment.py, numpy only)
    assert offenders("curate", (CAPABILITIES | JOBS_AND_UP) - {"curate"},
                     allowed={"curate/operations.py": {"servo"}}) == {}


def test_servos_know_nothing_of_policies_or_datasets():
    assert offenders("servo", (CAPABILITIES | JOBS_AND_UP) - {"servo"},
                     allowed={"servo/twin_coupling.py": {"sim"}}) == {}


@pytest.mark.parametrize("package", sorted(CAPABILITIES))
def test_no_capability_imports_the_cli_or_the_demo(package):
    assert offenders(package, {"cli", "demo"}) == {}


def test_serving_needs_no_simulator_trainer_or_evaluator():
    # the robot side builds LeRobot robots, the twins among them (registered by lerobot_plugins); the Rerun view
    assert offenders("serve", (CAPABILITIES | JOBS_AND_UP) - {"serve", "policy"},
                     allowed={"serve/robots.py": {"lerobot_plugins"}}) == {}


def test_the_twin_does_not_import_policies_or_training():
    assert offenders("sim", {"policy", "training", "evaluate", "curate", "servo"}) == {}


def test_policy_never_imports_the_simulator():
    assert offenders("policy", {"sim"}) == {}


def test_the_simulator_never_imports_perception():
    """A perception's view of the layout wraps the twin from outside (perception/twin.py)."""
    assert offenders("sim", {"perception"}) == {}


def test_the_schema_is_the_ground_floor():
    """The names every layer shares import nothing of smolmem's, so anything may import them."""
    for module in ("schema.py", "errors.py"):
        tree = ast.parse((ROOT / module).read_text())
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        assert not [n for n in names if n.startswith("smolmem")], module


def test_the_check_sees_a_lazy_import(tmp_path, monkeypatch):
    (tmp_path / "policy").mkdir()
    (tmp_path / "policy" / "x.py").write_text("def f():\n    from smolmem.sim.env import TwinEnv\n    return TwinEnv\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert offenders("policy", {"sim"}) == {"policy/x.py": {"sim"}}


def test_loading_a_policy_loads_no_simulator():
    """What a robot-side process imports to run a checkpoint: no MuJoCo twin comes with it."""
    code = ("import sys, smolmem.policy.modeling_smolmem, smolmem.policy.processor_smolmem; "
            "print(sorted(m for m in sys.modules if m.startswith(('smolmem.sim', 'mujoco'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", out


def test_files_are_written_whole_through_one_helper():
    """No module writes a temporary file and renames it by hand: smolmem.paths.write_atomic / atomic_file
    (whole folders, swapped in by curate/store.py and the trainers, are another matter)."""
    hand_made = {str(f.relative_to(ROOT)) for f in ROOT.rglob("*.py")
                 if f.name != "paths.py" and "tmp.replace(" in f.read_text()}
    assert hand_made == set()
