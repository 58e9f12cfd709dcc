"""The Backend protocol is the engine's whole view of a backend: it lists every member the engine
uses, and both backends have each, with signatures the engine's calls fit. The GPU's class is
read, not instantiated, so the check needs no GPU (only numba-cuda to import it)."""

import inspect
import re
from pathlib import Path

import pytest

import siloflow as sf
from siloflow.engine import engine as engine_module
from siloflow.engine.backend import Backend
from siloflow.engine.cpu import CpuBackend


def gpu_backend():
    return pytest.importorskip("siloflow.engine.gpu", reason="numba-cuda is not installed").GpuBackend


BACKENDS = [pytest.param(lambda: CpuBackend, id="cpu"), pytest.param(gpu_backend, id="gpu")]


def members() -> dict[str, str]:
    """Each member of the protocol and its kind: "attribute", "property" or "method"."""
    kinds = {name: "attribute" for name in Backend.__annotations__}
    for name, value in vars(Backend).items():
        if isinstance(value, property):
            kinds[name] = "property"
        elif inspect.isfunction(value) and not name.startswith("_"):
            kinds[name] = "method"
    return kinds


def test_the_protocol_lists_every_member_the_engine_uses():
    used = set(re.findall(r"self\._backend\.(\w+)", Path(engine_module.__file__).read_text()))
    assert used, "the engine's calls on its backend were not found"
    assert used <= set(members()), f"used by the engine but not in Backend: {sorted(used - set(members()))}"
    assert engine_module.Engine.__annotations__["_backend"] in ("Backend", Backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_class_has_every_member_of_the_protocol(backend):
    cls = backend()
    for name, kind in members().items():
        if kind == "attribute":  # class attributes, or instance attributes declared on the class
            assert hasattr(cls, name) or name in cls.__annotations__, f"{cls.__name__} lacks {name}"
            continue
        value = inspect.getattr_static(cls, name, None)
        if kind == "property":
            assert isinstance(value, property), f"{cls.__name__}.{name} should be a property"
            continue
        assert inspect.isfunction(value), f"{cls.__name__}.{name} should be a method"
        want = list(inspect.signature(getattr(Backend, name)).parameters.values())
        got = list(inspect.signature(value).parameters.values())
        # the protocol's parameters in the same places and under the same names (the engine passes
        # some by name), with a default where the protocol has one; any extra one has a default
        assert [p.name for p in got[: len(want)]] == [p.name for p in want], f"{cls.__name__}.{name}"
        for w, g in zip(want, got):
            assert w.default is inspect.Parameter.empty or g.default is not inspect.Parameter.empty, \
                f"{cls.__name__}.{name}: {g.name} needs a default"
        assert all(g.default is not inspect.Parameter.empty for g in got[len(want):]), f"{cls.__name__}.{name}"


def test_an_engine_s_backend_is_a_backend():
    engine = sf.Engine([[0.0, 0.0, 0.0]], radii=[0.01], gravity=(0.0, 0.0, 0.0))
    assert isinstance(engine.backend, Backend) and isinstance(engine.backend, CpuBackend)
