"""Layout checks over every module of ``torchik/``: no import cycle (imports inside functions and under
``TYPE_CHECKING`` included), no import of another module's private names, the study's model names
written only in its registry and its reference data, and every file written through ``torchik._io``; and no
import circle among ``scripts/``."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import torchik.models
from torchik.study.registry import MODEL_NAMES

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "torchik"


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PKG.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _resolve(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> list[tuple[str, str]]:
    """``(imported torchik module, imported name or "")`` for every import statement of ``module``, anywhere."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(r, "") for a in node.names if (r := _resolve(a.name))]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                keep = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(keep + ([node.module] if node.module else []))
            for a in node.names:
                full = f"{base}.{a.name}"
                if full in MODULES:
                    out.append((full, ""))
                elif (r := _resolve(base)) is not None:
                    out.append((r, a.name))
    return out


def _graph() -> dict[str, set[str]]:
    return {m: {t for t, _ in _imports(m)} - {m} for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    found, state, stack = [], {}, []

    def visit(u):
        state[u] = "open"
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                found.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return found


def test_the_checker_sees_lazy_imports_and_finds_cycles():
    # The checker itself: a cycle hidden inside a function is found.
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert _cycles(graph) == [["a", "b", "c", "a"]]
    assert "torchik.study.runner" in _graph()["torchik.cli.study"]  # imported inside a function only


def test_no_import_cycle():
    assert _cycles(_graph()) == []


def test_no_private_names_imported_across_modules():
    leaks = [f"{m} imports {name} from {target}" for m in MODULES for target, name in _imports(m)
             if name.startswith("_") and not name.startswith("__") and target != m]
    assert leaks == []


def test_registry_covers_every_model():
    # Every exported model is one of the study's models or one of its baselines.
    from torchik.study.registry import BASELINES

    assert sorted([*MODEL_NAMES, *BASELINES]) == sorted(n for n in torchik.models.__all__ if n != "LocalModel")


def test_model_names_live_in_the_registry_and_the_reference_data():
    # A quoted model name outside models/ is a place that switches on it; only the study's registry entry and
    # the reference tables may hold one.
    holders = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG).as_posix()
        if rel.startswith("models/"):
            continue
        text = path.read_text()
        for name in MODEL_NAMES:
            if re.search(rf"[\"']{name}[\"']", text):
                holders.setdefault(name, set()).add(rel)
    for name in MODEL_NAMES:
        assert holders.get(name, set()) <= {"study/registry.py", "study/reference.py"}, name


def _calls(tree: ast.AST):
    """``(call, inside a lambda)`` for every call in ``tree``."""
    def walk(node, in_lambda):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Call):
                yield child, in_lambda
            yield from walk(child, in_lambda or isinstance(child, ast.Lambda))
    yield from walk(tree, False)


def _dotted(func: ast.AST) -> str:
    parts = []
    while isinstance(func, ast.Attribute):
        parts.append(func.attr)
        func = func.value
    if isinstance(func, ast.Name):
        parts.append(func.id)
    return ".".join(reversed(parts))


def test_every_file_is_written_through_the_one_writer():
    # torchik._io writes every file atomically (unique temporary name, fsync, rename, clean-up); a module that
    # renames, saves or opens for writing itself is a second writer. A figure is drawn into the file object that
    # atomic_write hands to its lambda.
    banned = {"os.replace", "os.rename", "torch.save", "tempfile.mkstemp", "tempfile.NamedTemporaryFile"}
    writers = []
    for module, path in MODULES.items():
        if module == "torchik._io":
            continue
        for call, in_lambda in _calls(ast.parse(path.read_text(), str(path))):
            name = _dotted(call.func)
            mode = call.args[1] if name == "open" and len(call.args) > 1 else None
            if (name in banned or name.endswith((".write_text", ".write_bytes"))
                    or (isinstance(mode, ast.Constant) and set(str(mode.value)) & set("wax+"))
                    or (name.endswith(".savefig") and not in_lambda)):
                writers.append(f"{module}:{call.lineno} {name}")
    assert writers == []


def test_scripts_import_each_other_without_a_circle():
    scripts = {p.stem: p for p in (ROOT / "scripts").glob("*.py")}
    graph = {}
    for name, path in scripts.items():
        names = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names.add(node.module or "")
        graph[name] = (names & set(scripts)) - {name}
    assert _cycles(graph) == []
    assert graph["bench_kmeans"] == {"_bench_data"}  # the checker sees an import inside a function
