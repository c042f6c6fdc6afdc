"""The house: core's packages import only downward, with no circle, and few modules stay loose."""
import ast
import re
from pathlib import Path

CORE = Path(__file__).resolve().parent.parent / "core"
# lowest first: a module may import from its own layer and the ones before it
LAYERS = ["base", "speech", "motion", "rig", "models", "pipeline", "training", "evaluation", "commands", "entry"]
ENTRY = {"core.__main__", "core.flow_style_eval"}


def modules():
    for path in sorted(CORE.rglob("*.py")):
        parts = path.relative_to(CORE.parent).with_suffix("").parts
        yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


def layer(module: str) -> int:
    if module in ENTRY:
        return LAYERS.index("entry")
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else 0


def imports(module: str, path: Path):
    """Every core module `module` imports, at the top or inside a function."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    known = dict(modules())
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")[:len(package.split(".")) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                yield f"{target}.{alias.name}" if f"{target}.{alias.name}" in known else target


def test_packages_import_only_downward_and_without_circles():
    graph = {module: set(imports(module, path)) - {module} for module, path in modules()}
    upward = [(m, t) for m, targets in graph.items() for t in targets if layer(t) > layer(m)]
    assert not upward, f"upward imports: {upward}"
    # no circle between modules (function-level imports included)
    state = {}

    def visit(module, stack):
        state[module] = "open"
        for target in graph.get(module, ()):
            if state.get(target) == "open":
                raise AssertionError(f"import circle: {' -> '.join(stack[stack.index(target):] + [target])}")
            if target not in state:
                visit(target, stack + [target])
        state[module] = "done"

    for module in graph:
        if module not in state:
            visit(module, [module])


def test_at_most_twelve_modules_stay_directly_in_core():
    loose = sorted(p.name for p in CORE.glob("*.py"))
    assert len(loose) <= 12, loose


def test_every_package_opens_with_a_one_line_docstring():
    for init in CORE.rglob("__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and "\n" not in doc.strip(), init


def test_core_never_imports_bpy():
    for _module, path in modules():
        assert not re.search(r"^\s*(import bpy|from bpy)", path.read_text(), re.M), path
