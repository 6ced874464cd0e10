"""Every public function and method of jaxtele is annotated (parameters and return): a count from
the source (no module is imported, so no JAX is compiled), held at zero in the modules that are
done and below a ceiling elsewhere, which only goes down."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent

# the modules whose public functions and methods are all annotated: every module of the package
DONE = ("jaxtele/**/*.py",)
CEILING = 0
"""Unannotated public functions and methods allowed outside DONE (none: DONE is the whole package)."""


def unannotated(path: pathlib.Path, root: pathlib.Path = ROOT) -> list[str]:
    """The public functions and methods of a module (module level, and methods of its public
    classes) with a parameter (self / cls aside) or the return (``__init__`` aside) unannotated."""
    out = []
    tree = ast.parse(path.read_text())

    def check(fn, name, method):
        a = fn.args
        params = a.posonlyargs + a.args + a.kwonlyargs
        static = any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in fn.decorator_list)
        if method and not static and params and params[0].arg in ("self", "cls"):
            params = params[1:]
        params += [p for p in (a.vararg, a.kwarg) if p is not None]
        missing = [p.arg for p in params if p.annotation is None]
        if fn.returns is None and fn.name != "__init__":
            missing.append("return")
        if missing:
            out.append(f"{path.relative_to(root)}:{fn.lineno} {name} ({', '.join(missing)})")

    functions = (ast.FunctionDef, ast.AsyncFunctionDef)
    for n in tree.body:
        if isinstance(n, functions) and not n.name.startswith("_"):
            check(n, n.name, False)
        elif isinstance(n, ast.ClassDef) and not n.name.startswith("_"):
            for m in n.body:
                if isinstance(m, functions) and not m.name.startswith("_"):
                    check(m, f"{n.name}.{m.name}", True)
    return out


def test_the_counter_sees_what_it_counts(tmp_path):
    f = tmp_path / "m.py"
    f.write_text(
        "def a(x: int) -> int: ...\ndef b(x, y: int): ...\ndef _c(x): ...\n"
        "class K:\n    def __init__(self, v: int): ...\n    def m(self, w) -> None: ...\n"
        "    @staticmethod\n    def s(self: int) -> int: ...\n"
        "class _P:\n    def m(self, w): ...\n"
    )
    assert unannotated(f, tmp_path) == ["m.py:2 b (x, return)", "m.py:6 K.m (w)"]


def test_public_functions_are_annotated():
    done = {p for pattern in DONE for p in ROOT.glob(pattern)}
    assert len(done) > 80
    missing = [u for p in sorted(done) for u in unannotated(p)]
    assert not missing, "\n".join(missing)
    rest = [u for p in sorted(ROOT.glob("jaxtele/**/*.py")) if p not in done for u in unannotated(p)]
    assert len(rest) <= CEILING, f"{len(rest)} unannotated public functions (ceiling {CEILING}):\n" + "\n".join(rest)
