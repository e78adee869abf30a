"""No module uses another of the project's modules' `_private` names: what a client needs is public.

Every .py file of the repository is checked (the library, experiments/, lab/) except the tests,
since a unit test may pin its module's internals.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIPPED = {"tests", "build", "runs", "__pycache__"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _first_party(module: str) -> bool:
    top = module.split(".")[0]
    return top in ("jaxrl_stack", "envs") or (ROOT / "experiments" / f"{top}.py").exists()


def uses_of_private_names(source: str, where: str) -> list[str]:
    """'where:line name' for each `from M import _x`, and each `m._x` where m is an imported project module."""
    tree = ast.parse(source, where)
    found, modules = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _first_party(a.name):
                    modules[a.asname or a.name.split(".")[0]] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and _first_party(node.module):
            for a in node.names:
                if _private(a.name):
                    found.append(f"{where}:{node.lineno} from {node.module} import {a.name}")
                else:
                    modules[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Name)
                and node.value.id in modules):
            found.append(f"{where}:{node.lineno} {modules[node.value.id]}.{node.attr}")
    return found


def test_no_module_uses_another_modules_private_names():
    files = [p for p in sorted(ROOT.rglob("*.py"))
             if not any(part.startswith(".") or part in SKIPPED for part in p.relative_to(ROOT).parts)]
    assert len(files) > 20
    found = [use for p in files for use in uses_of_private_names(p.read_text(), str(p.relative_to(ROOT)))]
    assert not found, "private names used from outside their module:\n" + "\n".join(found)


def test_the_check_finds_both_forms():
    source = ("from jaxrl_stack.loop import _row\nfrom jaxrl_stack.agents import slac\nslac._nets(1, 2)\n"
              "import numpy as np\nnp._private_thing\nslac.__name__\n")
    assert uses_of_private_names(source, "probe.py") == [
        "probe.py:1 from jaxrl_stack.loop import _row", "probe.py:3 jaxrl_stack.agents.slac._nets"]
