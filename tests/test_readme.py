"""Every name the README uses works as written.

- Its Python code blocks run, in order, at tiny sizes: `scenes.cornell_box` is made to
  build an 8 x 8 box and `mcrender.render` to take at most 2 samples per pixel (the
  code itself is unchanged; files it writes go to a temporary folder).
- Every inline code span that names mcrender's API (`mcrender.x.y(...)`, a class or a
  call such as `PathTracer(adjoint="replay")`) resolves the way a user's code would,
  attribute by attribute from the `mcrender` package, and its keyword arguments are
  accepted by the signature.

About 80 s on 2 cores, almost all of it jit compiles: a render and a gradient (~40 s), and
the photon-mapping example's photon tracing and camera pass (~40 s).
"""

import ast
import importlib
import inspect
import pathlib
import re

import pytest

import mcrender
from mcrender import scenes

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()

_NAMESPACES = (
    "mcrender",
    "mcrender.scene",
    "mcrender.integrators",
    "mcrender.geometry",
    "mcrender.inverse",
    "mcrender.bsdf",
    "mcrender.stats",
    "mcrender.io",
    "mcrender.image",
)
"""Where a name used without its module (`Scene`, `build_bvh`, `chi2_test`) is looked up."""


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README, re.S)


def _api_spans() -> list[str]:
    """Inline code spans naming mcrender's API: `mcrender.*`, `Capitalized...`, `name(...)`."""
    spans = set(re.findall(r"(?<!`)`([^`\n]+)`(?!`)", README))
    keep = []
    for span in sorted(spans):
        if re.fullmatch(r"mcrender(?:\.\w+)+(?:\(.*\))?", span):
            keep.append(span)
        elif re.fullmatch(r"[A-Z]\w*(?:\.\w+)*(?:\(.*\))?", span):
            keep.append(span)
        elif re.fullmatch(r"[a-z_]\w*\(.*\)", span):  # a function: `build_bvh(dense=...)`
            keep.append(span)
    return keep


def _resolve(path: str):
    """The object a dotted name denotes for a user: attributes from `mcrender` (importing
    submodules only where the attribute is not already there), or from a namespace."""
    parts = path.split(".")
    if parts[0] == "mcrender":
        obj, where = mcrender, "mcrender"
        for part in parts[1:]:
            if not hasattr(obj, part) and inspect.ismodule(obj):
                importlib.import_module(f"{where}.{part}")
            obj, where = getattr(obj, part), f"{where}.{part}"
        return obj
    for namespace in _NAMESPACES:
        module = importlib.import_module(namespace)
        if hasattr(module, parts[0]):
            obj = getattr(module, parts[0])
            for part in parts[1:]:
                obj = getattr(obj, part)
            return obj
    raise AttributeError(f"{parts[0]!r} is not a name of {', '.join(_NAMESPACES)}")


def _check_call(obj, call: ast.Call) -> None:
    """The call's positional count and keyword names fit `obj`'s signature."""
    signature = inspect.signature(obj)
    if inspect.isfunction(obj) and next(iter(signature.parameters), None) == "self":
        signature = signature.replace(parameters=list(signature.parameters.values())[1:])
    signature.bind_partial(*([None] * len(call.args)), **{k.arg: None for k in call.keywords})


@pytest.mark.parametrize("span", _api_spans())
def test_every_api_name_in_the_readme_resolves(span):
    name = span.split("(", 1)[0]
    obj = _resolve(name)
    if "(" not in span:
        return
    try:
        call = ast.parse(span, mode="eval").body
    except SyntaxError:  # a signature like `render(scene, integrator, *, spp, key)`
        params = [p.strip() for p in span[len(name) + 1 : -1].split(",")]
        keyword_only = params[params.index("*") + 1 :] if "*" in params else []
        sig = inspect.signature(obj).parameters
        for p in keyword_only:
            assert sig[p].kind is inspect.Parameter.KEYWORD_ONLY, (span, p)
        return
    assert isinstance(call, ast.Call), span
    _check_call(obj, call)


def test_the_name_check_can_fail():
    with pytest.raises(AttributeError):
        _resolve("mcrender.render.use_cpu_cores")  # the README's old spelling
    with pytest.raises(TypeError):
        _check_call(mcrender.integrators.PathTracer, ast.parse("f(depth=3)", mode="eval").body)


def test_the_readme_python_blocks_run(monkeypatch, tmp_path):
    blocks = _python_blocks()
    assert len(blocks) >= 4
    box, render = scenes.cornell_box, mcrender.render

    def tiny_box(resolution=None, **kwargs):
        return box((8, 8), **kwargs)

    def few_samples(scene, integrator, *, spp, key, **kwargs):
        return render(scene, integrator, spp=min(spp, 2), key=key, **kwargs)

    monkeypatch.setattr(scenes, "cornell_box", tiny_box)
    monkeypatch.setattr(mcrender, "render", few_samples)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tests").symlink_to(ROOT / "tests")  # the README names files in tests/data
    for k, block in enumerate(blocks):
        exec(compile(block, f"README.md python block {k}", "exec"), {"__name__": "__readme__"})
    assert (tmp_path / "box.exr").exists()
