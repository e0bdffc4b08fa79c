"""The package reads by concern: every env type lives in `envs/`, no module imports itself back through
others, sibling subpackages never import each other both ways, and each fact is written in one place."""

import ast
import itertools
import re
from pathlib import Path

from lerobot.envs.configs import EnvConfig

import lerobot_cotinyvla
from lerobot_cotinyvla.data.paraphrase import PARAPHRASES_PER_INSTRUCTION
from lerobot_cotinyvla.envs.libero import LIBERO_FPS, PROTOCOL_EPISODE_LENGTHS, PROTOCOL_SEED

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


REPOSITORY = Path(__file__).resolve().parents[1]


def python_files(*folders: str) -> dict[str, Path]:
    """The Python files under ``folders`` of the repository, by their path in it."""
    return {
        str(path.relative_to(REPOSITORY)): path
        for folder in folders
        for path in sorted((REPOSITORY / folder).rglob("*.py"))
    }


# The code a user runs: the package, the benchmarks and the examples.
CODE = python_files("src", "benchmarks", "examples")
LIBERO_MODULE = "src/lerobot_cotinyvla/envs/libero.py"


def literals_holding(path: Path, values: set[int]) -> int:
    """How many list, tuple, set or dict literals of a file hold every one of ``values`` (nested ones too)."""
    collections = (ast.List, ast.Tuple, ast.Set, ast.Dict)
    literals = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, collections)]
    held = [{c.value for c in ast.walk(n) if isinstance(c, ast.Constant) and type(c.value) is int} for n in literals]
    return sum(constants >= values for constants in held)


def literal_bindings(path: Path) -> list[tuple[str, object, int]]:
    """(name, value, line) of each literal a file binds to a name: an assignment, a keyword argument, a
    parameter's default, a dict entry under a string key."""
    pairs = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            pairs += [(ast.unparse(target), node.value) for target in targets]
        elif isinstance(node, ast.keyword) and node.arg:
            pairs.append((node.arg, node.value))
        elif isinstance(node, ast.arguments):
            positional = node.posonlyargs + node.args
            pairs += [
                (a.arg, d)
                for a, d in zip(positional[len(positional) - len(node.defaults) :], node.defaults, strict=True)
            ]
            pairs += [(a.arg, d) for a, d in zip(node.kwonlyargs, node.kw_defaults, strict=True) if d is not None]
        elif isinstance(node, ast.Dict):
            pairs += [(k.value, v) for k, v in zip(node.keys, node.values, strict=True) if isinstance(k, ast.Constant)]
    return [(str(name), v.value, v.lineno) for name, v in pairs if isinstance(v, ast.Constant)]


def bound_copies(files: dict[str, Path], word: str, value: int) -> list[str]:
    """``file:line`` of each int literal ``value`` bound to a name containing ``word`` (any case)."""
    return [
        f"{name}:{line}"
        for name, path in files.items()
        for bound, literal, line in literal_bindings(path)
        if word in bound.lower() and type(literal) is int and literal == value
    ]


def mentions(files: dict[str, Path], pattern: str) -> list[str]:
    """``file:line`` of each line of text (code, comment or docstring) that matches ``pattern``."""
    return [
        f"{name}:{number}"
        for name, path in files.items()
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if re.search(pattern, line)
    ]


def test_the_protocols_step_budgets_are_written_in_one_place():
    """`PROTOCOL_EPISODE_LENGTHS`; the configs' copies are checked against it in test_configs.py. The quickstart
    and the closed-loop benchmark leave their cap to LeRobot's own `TASK_SUITE_MAX_STEPS`."""
    budgets = set(PROTOCOL_EPISODE_LENGTHS.values())
    files = CODE | python_files("tests")
    assert {name: n for name, path in files.items() if (n := literals_holding(path, budgets))} == {LIBERO_MODULE: 1}
    written = "|".join(str(budget) for budget in sorted(budgets))
    assert mentions(CODE, rf"\b({written})[- ]steps?\b") == []


def definition(file: str, name: str) -> str:
    """``file:line`` where ``file`` binds ``name`` to a literal."""
    return next(f"{file}:{line}" for bound, _, line in literal_bindings(REPOSITORY / file) if bound == name)


def test_the_protocol_seed_is_written_in_one_place():
    """`PROTOCOL_SEED`; the configs' copies are checked against it in test_configs.py."""
    assert bound_copies(CODE, "seed", PROTOCOL_SEED) == [definition(LIBERO_MODULE, "PROTOCOL_SEED")]
    assert mentions(CODE, rf"\bseed:? {PROTOCOL_SEED}\b|\bprotocol's {PROTOCOL_SEED}\b") == []


def test_libero_control_rate_is_read_from_lerobot_and_written_nowhere():
    """`LIBERO_FPS` is LeRobot's `libero` default; no file writes its value beside an fps or as a rate in Hz."""
    assert bound_copies(CODE, "fps", LIBERO_FPS) == []
    assert mentions(CODE, rf"\b{LIBERO_FPS} ?Hz\b") == []


def test_the_paraphrase_count_is_written_in_one_place():
    count, defined = PARAPHRASES_PER_INSTRUCTION, "src/lerobot_cotinyvla/data/paraphrase.py"
    assert bound_copies(CODE, "paraphrase", count) == [definition(defined, "PARAPHRASES_PER_INSTRUCTION")]
    assert mentions(CODE, rf"\b{count} (paraphrases|per instruction)\b") == []


def test_no_code_restates_the_experts_measured_episode_lengths():
    """The expert's episode lengths are measurements of one recording: they belong in benchmarks/results, not
    beside the code, where the next change to the expert leaves them stale."""
    assert mentions(CODE, r"expert\b.*\b\d+-\d+ (control )?steps\b") == []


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
