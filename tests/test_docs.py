"""The README and docs/ stay honest, fast (no simulation, no training, no torch import):

- every documented `tacsim ...` / `t3 ...` command line (code blocks and inline code of README.md, ARCHITECTURE.md,
  docs/*.md) names a sub-command that exists and only options that sub-command's parser has;
  `make X` names a Makefile target; `python bench/x.py --opt` names a script that exists and options it defines;
- every file a page links to (pictures, pages, anchors) and every repository path it names (`configs/...`,
  `bench/...`, `t3/...`, `tests/x.py::test_y`) exists; every `from tacsim... import name` and dotted
  `tacsim.x.y.name` it shows names a module and a name defined there;
- README.md is at most 200 lines and its first screen has the install, the first dataset, the first picture and
  the first fine-tune.

`tacsim`'s parser is built for real (its command modules keep heavy imports inside run()). `t3`'s command modules
import torch at the top (seconds), so their options are read from the source: the string arguments of the
`add_argument` calls in each module's `add_arguments`, following the helpers it calls. The same reader is checked
against tacsim's real parser here, and against t3's real parser in the slow test at the end.
"""
import ast
import glob
import re
import tomllib
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "ARCHITECTURE.md"] + sorted((ROOT / "docs").glob("*.md"))
README_MAX_LINES = 200
FIRST_SCREEN = 60  # lines

# repository folders whose paths the docs name (outputs such as out/, runs/, frames/ are not checked)
REPO_DIRS = (".ci", "bench", "configs", "docs", "experiments", "probes", "sensors", "tacsim", "t3", "tests")


# ------------------------------------------------------------------------------------------------------------
# Reading the pages

def strip_html_comments(text):
    return re.sub(r"<!--.*?-->", "", text, flags=re.S)


@lru_cache(maxsize=None)
def parse_page(path):
    """(code-block lines, prose lines) of a markdown page, each as (line number, text)."""
    code, prose = [], []
    fence = None
    for n, line in enumerate(strip_html_comments(Path(path).read_text()).split("\n"), 1):
        m = re.match(r"^\s*(```+|~~~+)", line)
        if m:
            fence = None if fence and m.group(1).startswith(fence) else (fence or m.group(1))
            continue
        (code if fence else prose).append((n, line))
    return tuple(code), tuple(prose)


def inline_code(line):
    return re.findall(r"(?<!`)`([^`]+)`(?!`)", line)


def snippets(path):
    """Every piece of text that may hold a command or a path: code-block lines (comments cut) and inline code."""
    code, prose = parse_page(path)
    for n, line in code:
        yield n, re.split(r"\s#\s|\s#$|^#\s", line, maxsplit=1)[0].strip(), True
    for n, line in prose:
        for span in inline_code(line):
            yield n, span.strip(), False


def where(path, n):
    return f"{Path(path).relative_to(ROOT)}:{n}"


# ------------------------------------------------------------------------------------------------------------
# Options of a command module, read from its source

@lru_cache(maxsize=None)
def package_dirs():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return cfg["tool"]["setuptools"]["package-dir"]


def module_file(name):
    """tacsim.t3.cli.train -> ROOT/t3/cli/train.py (through pyproject's package-dir), or None."""
    dirs = package_dirs()
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        prefix = ".".join(parts[:k])
        if prefix in dirs:
            base = ROOT / dirs[prefix] / Path(*parts[k:]) if parts[k:] else ROOT / dirs[prefix]
            for cand in (base.with_suffix(".py") if parts[k:] else None, base / "__init__.py"):
                if cand is not None and cand.is_file():
                    return cand
            return None
    return None


@lru_cache(maxsize=None)
def module_ast(name):
    path = module_file(name)
    return None if path is None else ast.parse(path.read_text())


def top_level_names(name):
    """Names a module defines or imports at its top level (what `from module import x` can take)."""
    return file_names(module_file(name))


@lru_cache(maxsize=None)
def file_names(path):
    tree = ast.parse(Path(path).read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                out |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
            if any(isinstance(t, ast.Name) and t.id == "__all__" for t in getattr(node, "targets", [])) and \
                    isinstance(node.value, (ast.List, ast.Tuple)):   # declared exports (a lazy __getattr__ gives them)
                out |= {c.value for c in node.value.elts if isinstance(c, ast.Constant)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            out |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.If, ast.Try)):  # definitions under if/else or try/except
            out |= {sub.name for sub in ast.walk(node) if isinstance(sub, (ast.FunctionDef, ast.ClassDef))}
        if isinstance(node, ast.FunctionDef) and node.name == "__getattr__":  # lazy names: `if name == "press"`
            out |= {c.value for c in ast.walk(node) if isinstance(c, ast.Compare)
                    for c in c.comparators if isinstance(c, ast.Constant) and isinstance(c.value, str)}
    if Path(path).name == "__init__.py":  # sub-modules of a package
        out |= {p.stem for p in Path(path).parent.iterdir() if p.suffix == ".py" or (p / "__init__.py").exists()}
    return out


def _imports(tree):
    """{local name: (module, name)} of the module's `from X import name` lines."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                out[a.asname or a.name] = (node.module, a.name)
    return out


def source_options(module, function="add_arguments", seen=None):
    """The option strings of every add_argument call in `module.function`, following the helpers it calls."""
    seen = set() if seen is None else seen
    if (module, function) in seen:
        return set()
    seen.add((module, function))
    tree = module_ast(module)
    assert tree is not None, f"module {module} not found"
    funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert function in funcs, f"{module} has no {function}()"
    imports = _imports(tree)
    opts = set()
    for node in ast.walk(funcs[function]):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr == "add_argument":
            opts |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)
                     and a.value.startswith("-")}
        elif isinstance(f, ast.Name) and f.id in funcs:
            opts |= source_options(module, f.id, seen)
        elif isinstance(f, ast.Name) and f.id in imports and imports[f.id][0].startswith("tacsim"):
            opts |= source_options(imports[f.id][0], imports[f.id][1], seen)
    return opts


def with_common(name, opts, device_commands):
    """What build_parser adds to every sub-command: -h/--help, -q/--quiet, and --device where it computes."""
    opts = set(opts) | {"-h", "--help"}
    if "--quiet" not in opts:
        opts |= {"-q", "--quiet"}
    if name in device_commands:
        opts.add("--device")
    return opts


def real_options(parser):
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return {name: set(p._option_string_actions) for name, p in sub.choices.items()}


@lru_cache(maxsize=None)
def tacsim_options():
    from tacsim.cli import COMMANDS, DESCRIPTION, build_parser

    opts = real_options(build_parser("tacsim", DESCRIPTION, COMMANDS))
    assert set(opts) == set(COMMANDS), f"sub-commands left out of the parser: {set(COMMANDS) - set(opts)}"
    return opts


@lru_cache(maxsize=None)
def t3_options():
    from tacsim.cli import DEVICE_COMMANDS
    from tacsim.t3.cli import COMMANDS

    return {name: with_common(name, source_options(module), DEVICE_COMMANDS)
            for name, (module, _) in COMMANDS.items()}


TOP_LEVEL = {"-h", "--help", "--version"}


# ------------------------------------------------------------------------------------------------------------
# Commands in the pages

CMD = re.compile(r"^(?:[A-Z_]+=\S*\s+)*"                                   # OMP_WAIT_POLICY=PASSIVE ...
                 r"(?:torchrun\s.*?\$\(which\s+(?P<tr>t3)\)"                # torchrun ... $(which t3) pretrain
                 r"|(?:\S*/)?(?P<tool>tacsim|t3)"                           # tacsim, t3, .venv/bin/tacsim
                 r"|python3?\s+-m\s+(?P<mod>tacsim(?:\.cli)?|tacsim\.t3\.cli))"
                 r"(?:\s+(?P<rest>.*))?$")
SCRIPT = re.compile(r"^(?:[A-Z_]+=\S*\s+)*(?:\S*/)?python3?\s+(?P<path>[\w./-]+\.py)(?P<rest>.*)$")
MAKE = re.compile(r"^(?:[A-Z_]+=\S*\s+)*make\s+(?P<target>[\w-]+)")
OPTION = re.compile(r"(?<![\w./=-])(--[a-z][a-z0-9-]*|-[a-zA-Z])(?![\w-])")


def documented_commands():
    """(where, tool, sub-command, options, text) for every command line the pages show."""
    out = []
    for page in PAGES:
        for n, text, in_block in snippets(page):
            m = CMD.match(text)
            if not m or not m.group("rest"):
                continue
            tool = "t3" if (m.group("tr") or m.group("tool") == "t3" or m.group("mod") == "tacsim.t3.cli") else "tacsim"
            rest = m.group("rest").strip()
            first = rest.split()[0]
            if first.startswith("-"):  # tacsim --version
                out.append((where(page, n), tool, None, OPTION.findall(rest), text))
                continue
            if not re.match(r"^[a-z][\w/-]*$|^[A-Z]+$|^<\w+>$", first):
                continue  # prose that merely starts with the tool's name
            options = OPTION.findall(rest[len(first):])
            for name in first.split("/"):
                out.append((where(page, n), tool, name, options, text))
    return out


def test_documented_commands_exist_with_their_options():
    known = {"tacsim": tacsim_options(), "t3": t3_options()}
    found, problems = 0, []
    for loc, tool, name, options, text in documented_commands():
        found += 1
        subs = known[tool]
        if name is None:
            bad = [o for o in options if o not in TOP_LEVEL]
        elif name.isupper() or name.startswith("<"):  # `tacsim COMMAND --help`: any sub-command
            bad = [o for o in options if not any(o in s for s in subs.values())]
        elif name not in subs:
            problems.append(f"{loc}: `{tool} {name}`: no such sub-command (have: {', '.join(sorted(subs))})  [{text}]")
            continue
        else:
            bad = [o for o in options if o not in subs[name]]
        if bad:
            problems.append(f"{loc}: `{tool} {name or ''}`: unknown option(s) {', '.join(bad)}  [{text}]")
    assert found > 40, f"only {found} documented commands found: is the parser of the pages broken?"
    assert not problems, "\n".join(problems)


def test_documented_make_targets_and_scripts_exist():
    targets = set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), flags=re.M))
    problems, scripts = [], 0
    for page in PAGES:
        for n, text, _ in snippets(page):
            m = MAKE.match(text)
            if m and m.group("target") not in targets:
                problems.append(f"{where(page, n)}: `make {m.group('target')}`: no such Makefile target")
            m = SCRIPT.match(text)
            if m:
                scripts += 1
                path = ROOT / m.group("path")
                if not path.is_file():
                    problems.append(f"{where(page, n)}: {m.group('path')}: no such script")
                    continue
                tree = ast.parse(path.read_text())
                opts = {"-h", "--help"} | {a.value for node in ast.walk(tree) if isinstance(node, ast.Call)
                                           and isinstance(node.func, ast.Attribute) and node.func.attr == "add_argument"
                                           for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
                bad = [o for o in OPTION.findall(m.group("rest")) if o not in opts]
                if bad:
                    problems.append(f"{where(page, n)}: {m.group('path')}: unknown option(s) {', '.join(bad)}")
    assert scripts > 10
    assert not problems, "\n".join(problems)


# ------------------------------------------------------------------------------------------------------------
# Links, pictures, paths, modules

def slug(heading):
    """GitHub's anchor of a heading: lower case, punctuation (but - and _) dropped, spaces -> hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


@lru_cache(maxsize=None)
def anchors(path):
    seen, out = {}, set()
    for _, line in parse_page(path)[1]:
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            s = slug(m.group(1))
            k = seen.get(s, 0)
            seen[s] = k + 1
            out.add(s if k == 0 else f"{s}-{k}")
    return out


def links(path):
    for n, line in parse_page(path)[1]:
        line = re.sub(r"(?<!`)`[^`]+`(?!`)", lambda m: m.group(0) if "](" not in m.group(0) else "", line)
        for target in re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", line):
            yield n, target


def test_linked_files_pictures_and_anchors_exist():
    problems, count = [], 0
    for page in PAGES:
        for n, target in links(page):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
                continue
            count += 1
            file_part, _, anchor = target.partition("#")
            dest = (page.parent / file_part).resolve() if file_part else page
            if not dest.exists():
                problems.append(f"{where(page, n)}: link to {target}: no such file")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                problems.append(f"{where(page, n)}: link to {target}: no heading with that anchor in {dest.name}")
    assert count > 20
    assert not problems, "\n".join(problems)


PATH = re.compile(r"^(?:%s)/[\w./*-]*$" % "|".join(re.escape(d) for d in REPO_DIRS))


def repo_paths():
    for page in PAGES:
        for n, text, _ in snippets(page):
            for token in text.split():
                token = token.strip(",;:()[]'\"").rstrip(".")
                path, _, test = token.partition("::")
                if PATH.match(path) and "{" not in path and "<" not in path:
                    yield page, n, path, test


def test_named_repository_paths_exist():
    problems, count = [], 0
    for page in PAGES:  # `sensors/shading.py: LearnedShading`: the name is defined in that file
        for n, text, _ in snippets(page):
            for path, name in re.findall(r"(?<![\w/.])((?:%s)/[\w/]+\.py):\s*([A-Za-z_]\w*)" % "|".join(REPO_DIRS), text):
                if (ROOT / path).is_file() and name not in file_names(ROOT / path):
                    problems.append(f"{where(page, n)}: {path}: defines no {name}")
    for page, n, path, test in repo_paths():
        count += 1
        if "*" in path:
            if not glob.glob(str(ROOT / path)):
                problems.append(f"{where(page, n)}: {path}: matches no file")
        elif not (ROOT / path).exists():
            problems.append(f"{where(page, n)}: {path}: no such file or folder")
        elif test and not re.search(rf"^def {re.escape(test.split('[')[0])}\(", (ROOT / path).read_text(), re.M):
            problems.append(f"{where(page, n)}: {path}::{test}: no such test")
    assert count > 30
    assert not problems, "\n".join(problems)


def documented_python_names():
    """(where, module, [names]) for `from tacsim... import a, b` lines and dotted `tacsim.x.y` references."""
    for page in PAGES:
        for n, text, in_block in snippets(page):
            m = re.match(r"^from\s+(tacsim[\w.]*)\s+import\s+\(?([\w\s,]+)", text)
            if m:
                yield where(page, n), m.group(1), [x.strip() for x in m.group(2).split(",") if x.strip()]
                continue
            for ref in re.findall(r"(?<![\w./])(tacsim(?:\.\w+)+)", text):
                yield where(page, n), ref, None


def test_documented_modules_and_names_exist():
    problems, count = [], 0
    for loc, ref, names in documented_python_names():
        count += 1
        if names is not None:
            if module_file(ref) is None:
                problems.append(f"{loc}: from {ref} import ...: no module {ref}")
                continue
            missing = [x for x in names if x not in top_level_names(ref)]
            if missing:
                problems.append(f"{loc}: from {ref} import {', '.join(missing)}: not defined in {ref}")
            continue
        parts = ref.split(".")
        k = max((k for k in range(1, len(parts) + 1) if module_file(".".join(parts[:k]))), default=0)
        module, rest = ".".join(parts[:k]), parts[k:]
        if k == 0:
            problems.append(f"{loc}: {ref}: no such module")
        elif rest and rest[0] not in top_level_names(module):
            problems.append(f"{loc}: {ref}: {module} defines no {rest[0]}")
    assert count > 30
    assert not problems, "\n".join(problems)


# ------------------------------------------------------------------------------------------------------------
# The README's size and first screen

def test_readme_is_short_and_its_first_screen_has_the_essentials():
    lines = (ROOT / "README.md").read_text().split("\n")
    assert len(lines) - (lines[-1] == "") <= README_MAX_LINES, f"README.md has {len(lines)} lines (max {README_MAX_LINES})"
    first = "\n".join(lines[:FIRST_SCREEN])
    for what, needle in [("install", "make demo"), ("first dataset", "tacsim generate"),
                         ("first picture", "tacsim preview"), ("first fine-tune", "t3 finetune"),
                         ("the real-vs-tacsim picture", "docs/real_vs_tacsim.png")]:
        assert needle in first, f"README's first {FIRST_SCREEN} lines lack {what} ({needle!r})"
    assert (ROOT / "docs" / "real_vs_tacsim.png").stat().st_size < 300_000


# ------------------------------------------------------------------------------------------------------------
# The source reader against the real parsers

def test_source_reader_matches_tacsim_parser():
    from tacsim.cli import COMMANDS, DEVICE_COMMANDS

    real = tacsim_options()
    for name, (module, _) in COMMANDS.items():
        assert with_common(name, source_options(module), DEVICE_COMMANDS) == real[name], name


@pytest.mark.slow
def test_source_reader_matches_t3_parser():
    """Builds t3's real parser (imports torch: seconds), so it runs with the slow tests."""
    from tacsim.cli import build_parser
    from tacsim.t3.cli import COMMANDS, DESCRIPTION

    real = real_options(build_parser("t3", DESCRIPTION, COMMANDS, pass_name=True))
    assert set(real) == set(COMMANDS)
    assert t3_options() == real
