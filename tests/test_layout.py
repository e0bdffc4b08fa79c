"""The package reads by concern: every env type lives in `envs/`, no module imports itself back through
others, and sibling subpackages never import each other both ways."""

import ast
import itertools
from pathlib import Path

from lerobot.envs.configs import EnvConfig

import lerobot_cotinyvla

PACKAGE_ROOT = Path(lerobot_cotinyvla.__file__).parent
GYM_REGISTER = {
    "gym.register",
    "gymnasium.register",
    "gym.envs.registration.register",
    "gymnasium.envs.registration.register",
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_ROOT).with_suffix("").parts
    return ".".join(("lerobot_cotinyvla", *(parts[:-1] if parts[-1] == "__init__" else parts)))


MODULES = {module_name(path): path for path in PACKAGE_ROOT.rglob("*.py")}


def imported_modules(path: Path) -> set[str]:
    """Every `lerobot_cotinyvla...` module a file imports, at module level, inside functions or for type checking
    (`from package import module` counts as the module)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            submodules = {f"{node.module}.{alias.name}" for alias in node.names} & MODULES.keys()
            names.update(submodules or {node.module})
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {name for name in names if name.startswith("lerobot_cotinyvla.")}


def import_graph() -> dict[str, set[str]]:
    """Each module of the package and the package's modules it names in an import."""
    return {name: (imported_modules(path) & MODULES.keys()) - {name} for name, path in MODULES.items()}


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    """The modules ``start`` imports, directly or through others."""
    seen, todo = set(), [start]
    while todo:
        for module in graph[todo.pop()] - seen:
            seen.add(module)
            todo.append(module)
    return seen


def test_every_env_type_is_registered_in_envs():
    registered = {
        name: config.__module__
        for name, config in EnvConfig.get_known_choices().items()
        if config.__module__.startswith("lerobot_cotinyvla.")
    }
    assert set(registered) == {"cotinyvla_libero", "cotinyvla_libero_robust", "cotinyvla_kitchen"}
    assert {name: m for name, m in registered.items() if not m.startswith("lerobot_cotinyvla.envs.")} == {}


def test_env_registrations_are_written_only_under_envs():
    """`EnvConfig.register_subclass` and Gymnasium's `register`: where a user's `--env.type` or env id comes from."""
    registering = set()
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            called = ast.unparse(node.func) if isinstance(node, ast.Call) else ""
            if called == "EnvConfig.register_subclass" or called in GYM_REGISTER:
                registering.add(name)
    assert registering
    assert {name for name in registering if not name.startswith("lerobot_cotinyvla.envs.")} == set()


def test_no_two_modules_import_each_other():
    graph = import_graph()
    pairs = sorted((a, b) for a in graph for b in graph[a] if a < b and a in graph[b])
    assert not pairs, f"modules that import each other: {pairs}"


def test_no_module_imports_itself_through_others():
    graph = import_graph()
    reach = {module: reachable(graph, module) for module in graph}
    circles = {frozenset(m for m in reach[module] if module in reach[m]) for module in graph if module in reach[module]}
    assert not circles, f"import circles: {[sorted(circle) for circle in circles]}"


def sibling_dependencies(package: Path) -> dict[str, set[str]]:
    """For each subpackage of ``package``: the sibling subpackages its files import."""
    prefix = ".".join(("lerobot_cotinyvla", *package.relative_to(PACKAGE_ROOT).parts)).rstrip(".")
    children = sorted(p.name for p in package.iterdir() if (p / "__init__.py").is_file())
    dependencies = {}
    for child in children:
        imported = set().union(*(imported_modules(f) for f in (package / child).rglob("*.py")))
        dependencies[child] = {
            other for other in children if other != child and any(m.startswith(f"{prefix}.{other}") for m in imported)
        }
    return dependencies


def test_no_two_sibling_subpackages_import_each_other():
    packages = [PACKAGE_ROOT] + [p.parent for p in PACKAGE_ROOT.rglob("__init__.py") if p.parent != PACKAGE_ROOT]
    for package in packages:
        dependencies = sibling_dependencies(package)
        for a, b in itertools.combinations(dependencies, 2):
            assert not (b in dependencies[a] and a in dependencies[b]), f"{package.name}: {a} and {b} import each other"
    top = sibling_dependencies(PACKAGE_ROOT)
    assert set(top) == {"bench", "data", "envs", "eval", "policy", "report"}
    assert top["envs"] == {"eval"}  # the env types write eval's episode records, and need nothing else
    assert "policy" not in top["data"]  # the data tools stand without the policy


def test_every_subpackage_says_what_it_is_and_no_module_is_long():
    for init in PACKAGE_ROOT.rglob("__init__.py"):
        assert ast.get_docstring(ast.parse(init.read_text())), f"{init} has no docstring"
    long = {
        str(p.relative_to(PACKAGE_ROOT)): n
        for p in PACKAGE_ROOT.rglob("*.py")
        if (n := len(p.read_text().splitlines())) > 420
    }
    assert not long, f"modules over 420 lines: {long}"


def string_constants(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}


def suite_lists(path: Path) -> int:
    """How many list or tuple literals in a file name the LIBERO suites."""
    suites = {"libero_spatial", "libero_object", "libero_goal", "libero_10"}
    sequences = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, (ast.List, ast.Tuple))]
    return sum({getattr(e, "value", None) for e in n.elts} >= suites for n in sequences)


def test_each_fact_of_the_libero_layout_is_written_in_one_place():
    """The suite list and the camera keys come from `envs/libero.py` (the keys from LeRobot's LIBERO env)."""
    camera_keys = {"observation.images.image", "observation.images.image2"}
    modules = {str(p.relative_to(PACKAGE_ROOT)): p for p in PACKAGE_ROOT.rglob("*.py")}
    assert not [name for name, path in modules.items() if string_constants(path) & camera_keys]
    assert {name: n for name, path in modules.items() if (n := suite_lists(path))} == {"envs/libero.py": 1}


def finger_gap_formulas(path: Path) -> int:
    """How many ``x[0] - x[1]`` differences (also through ``float(...)``) a file computes: the Panda's finger gap."""

    def indexed(node: ast.AST) -> tuple[str, int] | None:
        if isinstance(node, ast.Call) and len(node.args) == 1:
            node = node.args[0]
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
            return ast.unparse(node.value), node.slice.value
        return None

    differences = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.BinOp)]
    pairs = [(indexed(n.left), indexed(n.right)) for n in differences if isinstance(n.op, ast.Sub)]
    return sum(a is not None and b is not None and a[0] == b[0] and (a[1], b[1]) == (0, 1) for a, b in pairs)


def test_the_finger_gap_and_the_multimodal_token_ids_are_each_written_in_one_place():
    """`reasoning.panda_finger_gap` is the one finger-gap formula, `policy/backbone.py` the one module that
    names the backbone config's multimodal token ids (the tiny backbone takes them from there)."""
    modules = {str(p.relative_to(PACKAGE_ROOT)): p for p in PACKAGE_ROOT.rglob("*.py")}
    assert {name: n for name, path in modules.items() if (n := finger_gap_formulas(path))} == {"reasoning.py": 1}
    token_ids = {"image_token_id", "vision_start_token_id", "vision_end_token_id"}
    naming = [name for name, path in modules.items() if (string_constants(path) | keyword_names(path)) & token_ids]
    assert naming == ["policy/backbone.py"]


def keyword_names(path: Path) -> set[str]:
    return {n.arg for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.keyword) and n.arg}
