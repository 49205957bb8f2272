"""The project's modules and their imports, read from the source (ast, nothing is imported),
and the module map of ``docs/ARCHITECTURE.md``: shared by test_architecture and
test_app_imports."""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: Import name -> folder (``pyproject.toml``'s package-dir).
ROOTS = {"asgpose": "asgpose", "asgapp": "app", "asgexport": "export"}
ARCHITECTURE = REPO / "docs" / "ARCHITECTURE.md"


@dataclass(frozen=True)
class Import:
    importer: str
    #: A project module (the most specific one the statement names) or an external top name.
    target: str
    #: Inside a function or class body, not at module level: runs only when called.
    lazy: bool
    line: int


def modules() -> dict[str, Path]:
    """Every module of the three packages: dotted name -> file."""
    out = {}
    for name, folder in ROOTS.items():
        for path in sorted((REPO / folder).rglob("*.py")):
            parts = [name, *path.relative_to(REPO / folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imports(mods: dict[str, Path] | None = None) -> list[Import]:
    """Every import statement of every module, wherever it stands.

    ``from a.b import c`` names the module ``a.b.c`` when that is one, else ``a.b``; a relative
    import is resolved against the importer's package. External imports keep their top name.
    """
    mods = modules() if mods is None else mods
    out = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        top_level = {id(node) for node in tree.body}
        for stmt in _module_level_blocks(tree):
            top_level.add(id(stmt))
        for node in ast.walk(tree):
            lazy = id(node) not in top_level
            if isinstance(node, ast.Import):
                for alias in node.names:
                    out.append(Import(name, _project_or_top(alias.name, mods), lazy,
                                      node.lineno))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    target = sub if sub in mods else _project_or_top(source, mods)
                    out.append(Import(name, target, lazy, node.lineno))
    return out


def _module_level_blocks(tree: ast.Module) -> list[ast.stmt]:
    """Statements that run at import although nested: inside module-level ``if`` / ``try``
    / ``with`` blocks (``if TYPE_CHECKING:``, ``try: import x except ImportError``)."""
    out: list[ast.stmt] = []
    todo = list(tree.body)
    while todo:
        stmt = todo.pop()
        if isinstance(stmt, ast.If | ast.Try | ast.With):
            for field in ("body", "orelse", "finalbody"):
                inner = getattr(stmt, field, [])
                out.extend(inner)
                todo.extend(inner)
            for handler in getattr(stmt, "handlers", []):
                out.extend(handler.body)
                todo.extend(handler.body)
    return out


def _project_or_top(name: str, mods: dict[str, Path]) -> str:
    if name.split(".")[0] not in ROOTS:
        return name.split(".")[0]
    # ``import a.b.c`` of a module, or a name inside a module: the longest module prefix.
    parts = name.split(".")
    while parts and ".".join(parts) not in mods:
        parts.pop()
    return ".".join(parts) or name


@dataclass(frozen=True)
class Rule:
    """Who may import a module: name prefixes, each allowed at module level or only lazily."""

    anyone: bool
    eager: tuple[str, ...]
    lazy: tuple[str, ...]

    def allows(self, importer: str, lazy: bool) -> bool:
        if self.anyone or any(_covers(p, importer) for p in self.eager):
            return True
        return lazy and any(_covers(p, importer) for p in self.lazy)


def _covers(prefix: str, module: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


_ROW = re.compile(r"^\| `([\w.]+)` \|(.*)\|(.*)\|\s*$")


def module_map() -> dict[str, Rule]:
    """``docs/ARCHITECTURE.md``'s module map: module -> who may import it. Raises on a row
    listed twice or a cell outside the vocabulary (``any``, ``—``, names, ``(lazily)``)."""
    text = ARCHITECTURE.read_text(encoding="utf-8")
    section = text.split("## Module map", 1)[1].split("\n## ", 1)[0]
    rules: dict[str, Rule] = {}
    for line in section.splitlines():
        m = _ROW.match(line)
        if m is None:
            continue
        module, cell = m.group(1), m.group(3).strip()
        if module in rules:
            raise ValueError(f"{module} is listed twice in the module map")
        rules[module] = _rule(module, cell)
    return rules


def _rule(module: str, cell: str) -> Rule:
    if cell == "any":
        return Rule(True, (), ())
    if cell == "—":
        return Rule(False, (), ())
    eager, lazy = [], []
    for item in (x.strip() for x in cell.split(",")):
        name, _, how = item.partition(" ")
        if how not in ("", "(lazily)") or name.split(".")[0] not in ROOTS:
            raise ValueError(f"module map, {module}: cannot read {item!r} in {cell!r}")
        (lazy if how else eager).append(name)
    return Rule(False, tuple(eager), tuple(lazy))
