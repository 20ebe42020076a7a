"""Imports run one way (``sumo_scenarios -> gen -> model -> study``) and form no cycle, lazy imports
inside functions included (imports under ``TYPE_CHECKING`` are annotations only and not counted)."""

import ast
from pathlib import Path

ORDER = ("sumo_scenarios", "gen", "model", "study")
ROOT = Path(__file__).resolve().parent.parent


def _graph() -> dict[str, set[str]]:
    mods = {}
    for pkg in ORDER:
        for f in (ROOT / pkg).rglob("*.py"):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = f

    def resolve(target: str) -> str | None:
        while target and target not in mods:
            target = target.rpartition(".")[0]
        return target or None

    graph = {m: set() for m in mods}
    for m, f in mods.items():
        tree = ast.parse(f.read_text())
        typing_only = {id(x) for n in ast.walk(tree) if isinstance(n, ast.If) and ast.unparse(n.test).endswith("TYPE_CHECKING")
                       for b in n.body for x in ast.walk(b)}
        for n in ast.walk(tree):
            if id(n) in typing_only:
                continue
            if isinstance(n, ast.Import):
                names = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                names = [n.module] + [f"{n.module}.{a.name}" for a in n.names]
            else:
                continue
            for t in names:
                r = resolve(t)
                # a module's own package (its ``__init__``) is no edge
                if r and r != m and not m.startswith(r + "."):
                    graph[m].add(r)
    return graph


def test_imports_run_one_way_and_form_no_cycle():
    graph = _graph()
    upward = [(m, t) for m, ts in graph.items() for t in ts if ORDER.index(t.split(".")[0]) > ORDER.index(m.split(".")[0])]
    assert not upward
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            assert state.get(t) != 1, "import cycle: " + " -> ".join(path[path.index(t):] + [t])
            if t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
