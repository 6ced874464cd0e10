"""The layer packages load their submodules on first use: importing one imports no JAX, a name that is
no submodule is an AttributeError, and a submodule whose own import fails says so."""

import subprocess
import sys
import textwrap

import pytest

from jaxtele.core import lazy_submodules

PACKAGES = ("jaxtele.core", "jaxtele.methods", "jaxtele.engine", "jaxtele.studies")
FIRST = {"jaxtele.core": "gaussian", "jaxtele.methods": "goals", "jaxtele.engine": "config", "jaxtele.studies": "sweep"}


def test_the_layer_packages_import_no_jax_until_a_submodule_is_named():
    code = textwrap.dedent(
        f"""
        import sys, importlib
        for p in {PACKAGES!r}:
            importlib.import_module(p)
        assert 'jax' not in sys.modules, sorted(m for m in sys.modules if m.startswith('jax'))
        for p, name in {FIRST!r}.items():
            pkg = sys.modules[p]
            assert getattr(pkg, name) is importlib.import_module(p + '.' + name)
            assert not hasattr(pkg, 'no_such_submodule')
        print('ok')
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={"JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["ok"]


def test_a_failing_submodule_import_raises_its_own_error(tmp_path, monkeypatch):
    pkg = tmp_path / "lazy_probe"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "from jaxtele.core import lazy_submodules\n__getattr__ = lazy_submodules(__name__)\n"
    )
    (pkg / "fine.py").write_text("VALUE = 3\n")
    (pkg / "broken.py").write_text("import lazy_probe_missing_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import lazy_probe

    assert lazy_probe.fine.VALUE == 3
    with pytest.raises(ModuleNotFoundError) as e:
        _ = lazy_probe.broken
    assert e.value.name == "lazy_probe_missing_dependency"
    with pytest.raises(AttributeError, match="'lazy_probe' has no attribute 'absent'"):
        _ = lazy_probe.absent
    for m in [m for m in sys.modules if m.startswith("lazy_probe")]:
        monkeypatch.delitem(sys.modules, m)


def test_the_helper_is_the_getattr_of_every_layer_package():
    import importlib

    for p in PACKAGES:
        g = importlib.import_module(p).__getattr__
        assert g.__code__ is lazy_submodules("x").__code__, p
