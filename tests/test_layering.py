"""The direction of imports between the packages (docs/architecture.md draws it): each may import only from a lower
layer. ``calib`` and ``drivers`` share a layer, so neither imports the other; so do the rooms of ``station`` that
must not know each other. Inside ``calib`` the same rule orders its parts: the pose pipeline (the modules at the
package root) below the vision modules, the comparison baselines and the motion planner, which do not know each
other."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: lower numbers are lower layers; an import must go strictly down
LAYERS = {
    "common": 0,
    "calib": 1,
    "drivers": 1,
    "station": 2,  # the package root: its version only
    "station.errors": 2,
    "station.config": 3,
    "station.recording": 4,
    "station.sources": 5,
    "station.sim": 5,
    "station.devices": 6,
    "station.calibration": 6,
    "station.motion": 6,  # plan files, exports, execution: below capture, which records while a plan runs
    "station.capture": 7,
    "station.report": 7,
    "station.bench": 7,
    "station.tui": 8,
    "station.commands": 9,
    "station.cli": 10,
}

#: the order inside ``calib`` (its layer 1 above): the package root is the pose pipeline, the subpackages sit on it
CALIB_LAYERS = {
    "calib": 0,  # the pose pipeline and what it is built from: se3, streams, sync, recovery, solvers, refinement
    "calib.vision": 1,  # images to poses: board, target, tracking, detection, intrinsics, exposure (OpenCV)
    "calib.baselines": 1,  # the comparison methods: batch, ethz
    "calib.motion": 1,  # the motion planner
}


def _unit(module: str) -> str | None:
    """The layered unit a dotted module name belongs to: ``station.<room>`` or a top-level package."""
    parts = module.split(".")
    if parts[0] not in ("common", "calib", "drivers", "station"):
        return None
    if parts[0] == "station" and len(parts) > 1:
        return "station." + parts[1]
    return parts[0]


def _calib_part(module: str) -> str:
    """The part of ``calib`` a dotted module inside it belongs to: ``calib.<subpackage>``, or ``calib`` for the
    modules at the package root."""
    parts = module.split(".")
    if len(parts) > 1 and (ROOT / "calib" / parts[1]).is_dir():
        return "calib." + parts[1]
    return "calib"


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in ``path``, inside functions and TYPE_CHECKING blocks too."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module in ("station", "calib"):  # `from station import x` imports the room x (or the version)
                out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def _sources() -> list[Path]:
    return sorted(p for pkg in ("common", "calib", "drivers", "station") for p in (ROOT / pkg).rglob("*.py"))


def test_every_unit_has_a_layer() -> None:
    units = {_unit(".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")) for p in _sources()}
    units = {u for u in units if u is not None} - {"station.__version__"}
    assert units - LAYERS.keys() == set(), "add the new package to LAYERS and to docs/architecture.md"


def test_imports_go_down_the_layers() -> None:
    wrong = []
    for path in _sources():
        own = _unit(".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"))
        assert own is not None
        for line, module in _imports(path):
            target = _unit(module)
            if target is None or target == own or module == "station.__version__":
                continue
            if LAYERS[target] >= LAYERS[own]:
                rel = path.relative_to(ROOT)
                wrong.append(f"{rel}:{line}: {own} (layer {LAYERS[own]}) imports {module} (layer {LAYERS[target]})")
    assert wrong == []


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def test_every_calib_part_has_a_layer() -> None:
    parts = {_calib_part(_module(p)) for p in sorted((ROOT / "calib").rglob("*.py"))}
    assert parts - CALIB_LAYERS.keys() == set(), "add the new subpackage of calib to CALIB_LAYERS"


def test_imports_inside_calib_go_down() -> None:
    wrong = []
    for path in sorted((ROOT / "calib").rglob("*.py")):
        own = _calib_part(_module(path))
        for line, module in _imports(path):
            if module.split(".")[0] != "calib":
                continue
            target = _calib_part(module)
            if target != own and CALIB_LAYERS[target] >= CALIB_LAYERS[own]:
                rel = path.relative_to(ROOT)
                wrong.append(
                    f"{rel}:{line}: {own} (layer {CALIB_LAYERS[own]}) imports {module} (layer {CALIB_LAYERS[target]})"
                )
    assert wrong == []


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph`` (module -> modules it imports): its strongly connected parts of two or
    more modules (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                out.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _run_time_imports(path: Path, modules: set[str]) -> set[str]:
    """The modules of ``modules`` that ``path`` imports when it runs (function-level imports too), not those only
    a type checker reads (``if TYPE_CHECKING:``). ``from pkg import name`` imports the module ``pkg.name`` when
    there is one, else ``pkg`` itself (a name its ``__init__`` defines); the packages above a module, which Python
    initialises first, are not edges of their own."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            node.body = []
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                out.add(sub if sub in modules else node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out & modules


def _import_graph(paths: list[Path]) -> dict[str, set[str]]:
    modules = {_module(p) for p in paths}
    return {_module(p): _run_time_imports(p, modules) - {_module(p)} for p in paths}


def test_no_import_circle() -> None:
    # every module of common, calib, drivers and station, subpackages included, function-level imports included:
    # each rests on the ones below it (calib.setups is a leaf of calib.pipeline, not its caller; the results live
    # in calib.result, the convention retry in calib.convention; one image's detection in calib.vision.target, used
    # by the tracking and by a stream's detection; a command's recording in station.commands.record_print, used by
    # record, its --motion and demo)
    assert _circles(_import_graph(_sources())) == []


def test_the_circle_test_sees_a_circle(tmp_path: Path) -> None:
    assert _circles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    # a function-level import that closes a circle between two modules of a subpackage is one
    pkg = tmp_path / "station" / "room"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "one.py").write_text("from station.room.two import g\n\ndef f():\n    return g()\n")
    (pkg / "two.py").write_text("def g():\n    from station.room import one\n\n    return one\n")
    paths = sorted(pkg.glob("*.py"))
    modules = {".".join(p.relative_to(tmp_path).with_suffix("").parts).removesuffix(".__init__") for p in paths}
    graph = {
        ".".join(p.relative_to(tmp_path).with_suffix("").parts).removesuffix(".__init__"): _run_time_imports(p, modules)
        for p in paths
    }
    assert _circles(graph) == [["station.room.one", "station.room.two"]]
