"""The layout stays legible: no import circles (function-level imports included), no module over 500 lines, and
every package folder is in the wheel."""
import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# source folder -> the package it installs as (pyproject's package-dir)
PACKAGES = {"tacsim": "tacsim", "sensors": "tacsim.sensors", "probes": "tacsim.probes", "t3": "tacsim.t3",
            "configs": "tacsim.configs"}
MAX_LINES = 500


def project_modules() -> dict:
    """dotted name -> file, for the installed packages and the experiments/ scripts (imported by file name)."""
    mods = {}
    for folder, package in PACKAGES.items():
        for f in (ROOT / folder).rglob("*.py"):
            parts = [package, *f.relative_to(ROOT / folder).with_suffix("").parts]
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    for f in (ROOT / "experiments").glob("*.py"):
        mods[f"experiments:{f.stem}"] = f
    return mods


def imported(module: str, node, path: Path, mods: dict) -> set:
    """The project modules an import statement loads (the deepest known prefix of each name)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            here = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
            base = ".".join(here[:len(here) - node.level + 1] + ([base] if base else []))
        subs = [f"{base}.{a.name}" for a in node.names]
        names = [s for s in subs if s in mods]
        if len(names) < len(subs):   # some names are attributes of `base` itself
            names.append(base)
        if module.startswith("experiments:") and not node.level:
            names.append(f"experiments:{base}")
    out = set()
    for name in names:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        if name and name != module:
            out.add(name)
    return out


def import_graph() -> dict:
    mods = project_modules()
    graph = {}
    for module, path in mods.items():
        graph[module] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[module] |= imported(module, node, path, mods)
    return graph


def circles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_no_import_circles():
    assert circles(import_graph()) == []


def test_the_circle_finder_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert circles(graph) == [["a", "b", "c"]]


def test_no_module_over_500_lines():
    long = {str(f.relative_to(ROOT)): n for f in project_modules().values()
            if (n := len(f.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def test_every_package_folder_is_in_the_wheel():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join([PACKAGES[f.relative_to(ROOT).parts[0]], *f.relative_to(ROOT).parts[1:-1]])
             for folder in PACKAGES for f in (ROOT / folder).rglob("__init__.py")}
    assert found - listed == set()
