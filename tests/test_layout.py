"""The house rules that keep one home per idea: no private name is imported from another module,
imports sit at the top of files (lazily only for mujoco and matplotlib), and importing the simulator
prints no "Failed to import warp" noise."""

import ast
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
FILES = sorted(ROOT.glob("jaxtele/**/*.py")) + sorted(ROOT.glob("kernels/**/*.py"))
LAZY_OK = ("matplotlib", "mujoco", "jaxtele.kernels")  # the Pallas kernels load only where a GPU runs them
# the modules of the command line's quick commands (--version, --help, list): they import JAX, MuJoCo and
# the recipes inside the functions of the commands that need them
LAZY_FILES = ("jaxtele/cli.py", "jaxtele/engine/cache.py")


def _modules_imported(tree):
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.module:
            for a in n.names:
                yield n, n.module, a.name, a.asname
        elif isinstance(n, ast.Import):
            for a in n.names:
                yield n, a.name, None, a.asname


def _is_module(dotted):
    parts = dotted.split(".")
    if parts[:2] == ["jaxtele", "kernels"]:
        f = ROOT.joinpath("kernels", *parts[2:])
    else:
        f = ROOT.joinpath(*parts)
    return f.with_suffix(".py").exists() or (f / "__init__.py").exists()


def test_no_private_name_is_used_from_another_module():
    hits = []
    for p in FILES:
        tree = ast.parse(p.read_text())
        aliases = {}
        for _, module, name, asname in _modules_imported(tree):
            if not module.startswith("jaxtele"):
                continue
            if name is None:
                if asname:
                    aliases[asname] = module
            elif _is_module(f"{module}.{name}"):
                aliases[asname or name] = f"{module}.{name}"
            elif name.startswith("_") and not name.startswith("__"):
                hits.append(f"{p.relative_to(ROOT)}: from {module} import {name}")
        for n in ast.walk(tree):
            if (
                isinstance(n, ast.Attribute)
                and isinstance(n.value, ast.Name)
                and n.value.id in aliases
                and n.attr.startswith("_")
                and not n.attr.startswith("__")
                and n.attr not in ("_replace", "_fields", "_asdict", "_make", "_field_defaults")
            ):
                hits.append(f"{p.relative_to(ROOT)}: {aliases[n.value.id]}.{n.attr}")
    assert not hits, "\n".join(sorted(set(hits)))


def test_imports_are_at_the_top_of_files():
    hits = []
    for p in FILES:
        if str(p.relative_to(ROOT)) in LAZY_FILES:
            continue
        tree = ast.parse(p.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for n in ast.walk(fn):
                if isinstance(n, (ast.Import, ast.ImportFrom)):
                    names = [a.name for a in n.names] if isinstance(n, ast.Import) else [n.module or ""]
                    if not all(x.split(".")[0] in LAZY_OK or x in LAZY_OK for x in names):
                        hits.append(f"{p.relative_to(ROOT)}:{n.lineno} {names}")
    assert not hits, "\n".join(hits)


def test_importing_the_simulator_prints_no_warp_notice():
    out = subprocess.run(
        [sys.executable, "-c", "import jaxtele.sim.trial, jaxtele.recipes; print('done')"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={"JAX_PLATFORMS": "cpu", "PATH": ""},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines()[-1] == "done"
    assert not [line for line in out.stdout.splitlines() if line.startswith("Failed to import")]


def test_every_listed_submodule_loads_lazily():
    import jaxtele

    for name in jaxtele._SUBMODULES:
        assert getattr(jaxtele, name).__name__ == jaxtele._SUBMODULES[name]


def test_every_package_is_in_the_wheel():
    """pyproject lists the packages by hand: a subpackage missing there imports from a checkout (editable
    install) but is absent from a wheel (`pip install .`)."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(("jaxtele",) + p.parent.relative_to(ROOT / "jaxtele").parts)
        for p in (ROOT / "jaxtele").glob("**/__init__.py")
    }
    assert found <= listed, sorted(found - listed)


def _import_graph():
    """{module: the jaxtele modules its top level imports}; importing a.b.c runs a.b's __init__ too."""

    def name(p):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        parts = ["jaxtele", *parts] if parts[0] == "kernels" else parts
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    mods = {name(p): p for p in FILES}
    graph = {}
    for m, p in mods.items():
        deps = set()
        for n in ast.parse(p.read_text()).body:
            if isinstance(n, ast.ImportFrom) and n.module and not n.level:
                deps |= {f"{n.module}.{a.name}" if f"{n.module}.{a.name}" in mods else n.module for a in n.names}
            elif isinstance(n, ast.Import):
                deps |= {a.name for a in n.names}
        parents = {".".join(d.split(".")[:i]) for d in deps for i in range(2, d.count(".") + 2)}
        graph[m] = {d for d in parents if d in mods and d != m and not m.startswith(d + ".")}
    return graph


def test_the_pipeline_imports_no_recipe_and_no_import_runs_in_a_cycle():
    """The recipes sit above the pipeline: they import it, it finds a recipe by name in the registry
    (which, like the recipes package itself, imports no recipe), so the package's imports form no cycle."""
    graph = _import_graph()
    below = {
        "jaxtele.engine.pipeline",
        "jaxtele.engine.config",
        "jaxtele.engine.progress",
        "jaxtele.recipes",
        "jaxtele.engine.registry",
    }
    for m in below:
        recipes = {d for d in graph[m] if d.startswith("jaxtele.recipes.") and d != "jaxtele.engine.registry"}
        assert not recipes, f"{m} imports {sorted(recipes)}"
    assert not graph["jaxtele.engine.registry"] & {"jaxtele.engine.pipeline", "jaxtele.engine.config"}

    state, path, cycles = {}, [], []

    def visit(m):
        state[m] = "open"
        path.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                cycles.append(" -> ".join(path[path.index(d) :] + [d]))
            elif d not in state:
                visit(d)
        path.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(cycles)

    code = (
        "import sys, jaxtele.engine.pipeline, jaxtele.engine.config\n"
        "print(sorted(m for m in sys.modules if m.startswith('jaxtele.recipes.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env={"JAX_PLATFORMS": "cpu", "PATH": ""}
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines()[-1] == "[]"


SIM_MAY_NOT_IMPORT = ("jaxtele.recipes", "jaxtele.engine.results", "jaxtele.engine.config", "jaxtele.cli")


def _jaxtele_imports(tree):
    """The jaxtele modules (and module-level names) a file imports, dotted."""
    for _, module, name, _ in _modules_imported(tree):
        yield module if name is None else f"{module}.{name}"


def test_the_simulator_imports_no_recipe_result_config_or_cli():
    # the simulator runs closed loops; what an experiment is (its recipe, schema, tables) lives above it
    hits = []
    for p in sorted(ROOT.glob("jaxtele/sim/**/*.py")):
        for dotted in _jaxtele_imports(ast.parse(p.read_text())):
            if any(dotted == m or dotted.startswith(m + ".") for m in SIM_MAY_NOT_IMPORT):
                hits.append(f"{p.relative_to(ROOT)}: {dotted}")
    assert not hits, "\n".join(hits)


def test_the_trial_driver_names_no_experiment():
    from jaxtele.engine.registry import builtin
    from jaxtele.sim import trial

    names = set(builtin())  # imports every recipe module, whatever the tests before this one loaded
    assert {"reach", "peg_in_hole", "pointing", "handrail"} <= names
    words = names | {n.replace("_", "-") for n in names} | {n.replace("_", " ") for n in names}
    text = pathlib.Path(trial.__file__).read_text().lower()
    hits = sorted(w for w in words if re.search(rf"\b{re.escape(w)}\b", text))
    assert not hits, hits
    # nor imports a module of one: experiment-specific stages and plants live in their loops' modules
    sim_modules = {p.stem for p in (ROOT / "jaxtele/sim").glob("*.py")}
    allowed = {"closed_loop", "position_loop", "plants", "operators", "tasks"}
    imported = {
        d.split(".")[2]
        for d in _jaxtele_imports(ast.parse(pathlib.Path(trial.__file__).read_text()))
        if d.startswith("jaxtele.sim.") and d.split(".")[2] in sim_modules
    }
    assert imported <= allowed, sorted(imported - allowed)


# --- layering of the folders: each may import its own and the folders before it in LAYERS ---
LAYERS = (
    "jaxtele.kernels",
    "jaxtele.core",
    "jaxtele.methods",
    "jaxtele.sim",
    "jaxtele.engine",
    "jaxtele.recipes",
    "jaxtele.studies",
    "jaxtele",
)
CONTRACT = ("gaussian", "hmm", "hsmm", "dtw", "lqr", "tphsmm", "goals", "ioc")


def _layer(module):
    """The rank of a module's folder in LAYERS (a folder's modules may import each other)."""
    return next(i for i, f in enumerate(LAYERS) if module == f or module.startswith(f + "."))


def test_no_import_runs_up_the_layers():
    hits = []
    for m, deps in _import_graph().items():
        for d in deps:
            if _layer(d) > _layer(m):
                hits.append(f"{m} imports {d} ({LAYERS[_layer(m)]} sits below {LAYERS[_layer(d)]})")
    assert not hits, "\n".join(sorted(hits))


def test_the_top_level_holds_only_the_cli_and_the_contract_aliases():
    top = {p.stem for p in (ROOT / "jaxtele").glob("*.py")}
    assert top == {"__init__", "cli", *CONTRACT}, sorted(top)
    folders = {p.parent.name for p in (ROOT / "jaxtele").glob("*/__init__.py")}
    assert {f.split(".")[-1] for f in LAYERS[1:-1]} <= folders


def test_the_contract_paths_are_the_layered_modules_and_import_jaxtele_imports_no_jax():
    code = (
        "import sys, jaxtele\n"
        "v = jaxtele.__version__\n"
        "assert 'jax' not in sys.modules, 'import jaxtele imported jax'\n"
        "import importlib\n"
        f"for name in {CONTRACT!r}:\n"
        "    alias = importlib.import_module('jaxtele.' + name)\n"
        "    assert alias is getattr(jaxtele, name), name\n"
        "    assert alias.__name__.split('.')[1] in ('core', 'methods'), alias.__name__\n"
        "from jaxtele.gaussian import logpdf\n"
        "from jaxtele import hmm\n"
        "import jaxtele.ioc as ioc\n"
        "print('ok', v)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env={"JAX_PLATFORMS": "cpu", "PATH": ""}
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[0] == "ok"


# the modules of the quick commands (config show / keys read an experiment's schema): no JAX nor MuJoCo
# in them or in any jaxtele module they import
JAX_FREE = ("jaxtele.engine.schema", "jaxtele.engine.registry", "jaxtele.engine.shipped", "jaxtele.recipes.schemas")


def test_the_schema_modules_import_no_jax_nor_mujoco():
    graph = _import_graph()
    seen, todo = set(), [m for m in graph if any(m == j or m.startswith(j + ".") for j in JAX_FREE)]
    assert len(todo) > len(JAX_FREE)  # the schema of every built-in experiment is among them
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph[m])
    hits = []
    for m in sorted(seen):
        p = ROOT.joinpath(*m.split(".")).with_suffix(".py")
        p = p if p.exists() else p.with_suffix("") / "__init__.py"
        for n in ast.parse(p.read_text()).body:
            names = [a.name for a in n.names] if isinstance(n, ast.Import) else []
            names += [n.module] if isinstance(n, ast.ImportFrom) and n.module else []
            hits += [f"{m}: {x}" for x in names if x.split(".")[0] in ("jax", "jaxlib", "mujoco", "scipy")]
    assert not hits, "\n".join(hits)
