"""No module uses another of the project's modules' `_private` names: what a client needs is public.

Every .py file of the repository is checked: the library, experiments/, lab/ and the tests too, so
that a test pins behaviour that a client can reach, not a module's internals.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIPPED = {"build", "runs", "__pycache__"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _first_party(module: str) -> bool:
    top = module.split(".")[0]
    return top in ("jaxrl_stack", "envs") or (ROOT / "experiments" / f"{top}.py").exists()


def _dotted(node):
    """'a.b.c' for a chain of attributes on a name, else None."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = _dotted(node.value)
        return inner and f"{inner}.{node.attr}"
    return None


def uses_of_private_names(source: str, where: str) -> list[str]:
    """'where:line name' for each `from M import _x`, each `m._x` (or `m.sub._x`) where m is an imported
    project module, and each `getattr(m, "_x")` / `setattr` / `monkeypatch.setattr(m, "_x", ...)`."""
    tree = ast.parse(source, where)
    found, modules = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _first_party(a.name):
                    modules[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and _first_party(node.module):
            for a in node.names:
                if _private(a.name):
                    found.append(f"{where}:{node.lineno} from {node.module} import {a.name}")
                else:
                    modules[a.asname or a.name] = f"{node.module}.{a.name}"

    def module_of(node):
        name = _dotted(node)
        root, _, rest = (name or "").partition(".")
        return root in modules and ".".join(filter(None, (modules[root], rest)))

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and module_of(node.value):
            found.append(f"{where}:{node.lineno} {module_of(node.value)}.{node.attr}")
        elif (isinstance(node, ast.Call) and _dotted(node.func) in ("getattr", "setattr", "hasattr", "delattr")
              or isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "setattr"):
            args = node.args
            if (len(args) >= 2 and module_of(args[0]) and isinstance(args[1], ast.Constant)
                    and isinstance(args[1].value, str) and _private(args[1].value)):
                found.append(f"{where}:{node.lineno} {module_of(args[0])}.{args[1].value}")
    return sorted(found, key=lambda use: int(use.split(":")[1].split()[0]))


def test_no_module_uses_another_modules_private_names():
    files = [p for p in sorted(ROOT.rglob("*.py"))
             if not any(part.startswith(".") or part in SKIPPED for part in p.relative_to(ROOT).parts)]
    assert len(files) > 20 and any(p.parent.name == "tests" and p.name.startswith("test_") for p in files)
    found = [use for p in files for use in uses_of_private_names(p.read_text(), str(p.relative_to(ROOT)))]
    assert not found, "private names used from outside their module:\n" + "\n".join(found)


def test_the_check_finds_every_form():
    source = ("from jaxrl_stack.loop import _row\nfrom jaxrl_stack.agents import slac\nslac._nets(1, 2)\n"
              "import numpy as np\nnp._private_thing\nslac.__name__\nimport jaxrl_stack.loop\n"
              "jaxrl_stack.loop._row\nfrom jaxrl_stack import loop\nloop.rb._ring\n"
              "monkeypatch.setattr(loop, '_row', None)\ngetattr(slac, '_nets')\nmonkeypatch.setattr(loop, 'build', 1)\n"
              "getattr(np, '_x')\nself._cache\n")
    assert uses_of_private_names(source, "probe.py") == [
        "probe.py:1 from jaxrl_stack.loop import _row", "probe.py:3 jaxrl_stack.agents.slac._nets",
        "probe.py:8 jaxrl_stack.loop._row", "probe.py:10 jaxrl_stack.loop.rb._ring",
        "probe.py:11 jaxrl_stack.loop._row", "probe.py:12 jaxrl_stack.agents.slac._nets"]
