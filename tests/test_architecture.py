"""The house of docs/architecture.md against the code: every import of lowg's rooms, at the
top of a module or inside a function, is one the page's table allows; no module imports
in a circle."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("core", "recording", "rig", "identify", "tune", "reports", "pipeline")
FOLDER = {"core": ROOT / "lowg" / "core",  # the namespace's own rooms; the others: ROOT/room
          "recording": ROOT / "lowg" / "recording"}


def _folder(room: str) -> Path:
    return FOLDER.get(room, ROOT / room)


def _allowed() -> dict[str, set[str]]:
    """The page's table: each room and the rooms it may import."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    allowed = {}
    for room, may in re.findall(r"^\| `(\w+)/` \| .*? \| ([^|]+) \|$", text, re.MULTILINE):
        allowed[room] = (set() if may.strip() == "nothing of lowg" else
                         set(ROOMS) - {room} if may.strip() == "every room" else
                         set(re.findall(r"`(\w+)`", may)))
    return allowed


def _imports(room: str) -> dict[str, set[str]]:
    """The other rooms each module of ``room`` imports, by module path."""
    found = {}
    for path in sorted(_folder(room).rglob("*.py")):
        others = set()
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and not node.level else
                     [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            others |= {n.split(".")[1] for n in names
                       if n.startswith("lowg.") and n.split(".")[1] != room}
        found[str(path.relative_to(ROOT))] = others
    return found


def test_the_page_names_every_room():
    assert sorted(_allowed()) == sorted(ROOMS)


def test_every_import_is_one_the_page_allows():
    allowed = _allowed()
    wrong = {module: sorted(others - allowed[room]) for room in ROOMS
             for module, others in _imports(room).items() if others - allowed[room]}
    assert wrong == {}


def test_no_arrow_runs_back_up():
    # the floors: with every import within the table (above), the table has no circle, so
    # neither has the code between rooms (a room leaves once all it imports have left)
    allowed, left = _allowed(), set()
    while len(left) < len(allowed):
        ground = {r for r, may in allowed.items() if r not in left and may <= left}
        assert ground, f"a circle among {sorted(set(allowed) - left)}"
        left |= ground


def _module_graph() -> dict[str, set[str]]:
    """Every lowg module (``room.sub.name``) and the lowg modules it imports, relative
    imports resolved, at the top or inside functions."""
    graph = {}
    for room in ROOMS:
        for path in _folder(room).rglob("*.py"):
            parts = [room, *path.relative_to(_folder(room)).with_suffix("").parts]
            package = parts if parts[-1] == "__init__" else parts[:-1]
            package = [p for p in package if p != "__init__"]
            name = ".".join(p for p in parts if p != "__init__")
            found = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = package[:len(package) - node.level + 1]
                        target = ".".join([*base, *(node.module or "").split(".")]).strip(".")
                    elif (node.module or "").startswith("lowg."):
                        target = node.module.removeprefix("lowg.")
                    else:
                        continue
                    found.add(target)
                    found |= {f"{target}.{a.name}" for a in node.names}
                elif isinstance(node, ast.Import):
                    found |= {a.name.removeprefix("lowg.") for a in node.names
                              if a.name.startswith("lowg.")}
            graph[name] = found
    return {m: {t for t in ts if t in graph and t != m} for m, ts in graph.items()}


def test_no_module_imports_in_a_circle():
    # a package's __init__ importing its own modules is how a package is made: left out
    graph = {m: {t for t in ts if not m.startswith(t + ".") and not t.startswith(m + ".")}
             for m, ts in _module_graph().items()}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            assert state.get(t) != 1, f"a circle: {' -> '.join([*path, m, t])}"
            if t not in state:
                visit(t, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def _code_strings(path: Path) -> set[str]:
    """The string literals of a module's code (its docstrings and comments aside)."""
    tree = ast.parse(path.read_text())
    docs = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)
            and isinstance(n.value, ast.Constant)}
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
            and isinstance(n.value, str) and id(n) not in docs}


def test_a_family_is_named_in_one_place():
    # Issue 22, item 1 (the controller-family seam): a family beyond the paper's is named by
    # tune/families.py alone; everything else reads its Family (table, reader, header,
    # tuner, report). The paper's name is also the controller kind "rbf_pid" of rig/.
    from lowg.tune.families import FAMILY, PAPER

    beyond = set(FAMILY) - {PAPER.name}
    named = {str(path.relative_to(ROOT)): sorted(beyond & _code_strings(path))
             for room in ROOMS for path in _folder(room).rglob("*.py")}
    assert {m: names for m, names in named.items() if names} == {
        "tune/families.py": sorted(beyond)}
