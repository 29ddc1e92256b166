"""The architecture as tests: one-way layers, no private names across modules, host layers without JAX.

Layers, lowest first (`docs/architecture.md`); a module may import modules of its own layer or below:

0. `_errors`, `_inputs`, `_types`, `_memory`: errors, input checks, type aliases, the allocator setting
1. `_topology`: the `Mesh` value (numpy)
2. `_refinement`: rules, one level, hierarchies (numpy/scipy)
3. `_operators`: bucketed tables (numpy) and the JAX operators
4. `_ptex`: Ptex charts (numpy)
5. `_limit`: limit masks, patches, patch tables (numpy) and exact evaluation (JAX)
6. `_layers`: equinox layers for pipelines (`Subdivide`, `LimitSurface`, geometry, sharpness, sharding)
7. `_fit`: fitting
8. `io`: files, bundled data, pictures
9. `_scan_fit`: `fit_scan`, from a raw scan (file, bundled name, points) to a fitted cage
10. `cli`, `__main__`, `__init__`
"""

import ast
import pathlib
import subprocess
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "ccjax"
LAYERS = [
    ("_errors", "_inputs", "_types", "_memory"),
    ("_topology",),
    ("_refinement",),
    ("_operators",),
    ("_ptex",),
    ("_limit",),
    ("_layers",),
    ("_fit",),
    ("io",),
    ("_scan_fit",),
    ("cli", "__main__", "__init__"),
]
DEVICE_PACKAGES = ("jax", "jaxlib", "equinox", "optimistix", "lineax", "optax")


def _modules() -> dict[str, pathlib.Path]:
    """`dotted name -> file` of every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _layer(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for index, names in enumerate(LAYERS):
        if top in names:
            return index
    raise AssertionError(f"module {module} is in no layer: add it to LAYERS and docs/architecture.md")


def _imports(module: str, path: pathlib.Path):
    """`(imported module, names, line)` for every import of `module`, relative ones resolved, lazy ones too."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield target, [alias.name for alias in node.names], node.lineno


MODULES = _modules()
HOST_MODULES = sorted(
    name
    for name, path in MODULES.items()
    if name not in ("ccjax", "ccjax.__main__")
    and not any(
        target.split(".")[0] in DEVICE_PACKAGES
        for target, _, _ in _imports(name, path)
    )
)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers_only(module):
    mine = _layer(module)
    for target, _, line in _imports(module, MODULES[module]):
        if not target.startswith("ccjax.") or target == "ccjax":
            continue
        # `from ..pkg import module` names a module: resolve to the deepest existing module.
        assert _layer(target) <= mine, f"{module}:{line} imports {target}, a higher layer"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_private_names_cross_modules(module):
    for target, names, line in _imports(module, MODULES[module]):
        if not target.startswith("ccjax"):
            continue
        private = [n for n in names if n.startswith("_") and f"{target}.{n}" not in MODULES]
        assert not private, f"{module}:{line} imports private names {private} from {target}"


def test_no_import_cycles_between_modules():
    graph = {name: set() for name in MODULES}
    for name, path in MODULES.items():
        for target, names, _ in _imports(name, path):
            for candidate in [target] + [f"{target}.{n}" for n in names]:
                if candidate in MODULES and candidate != name and not MODULES[candidate].name == "__init__.py":
                    graph[name].add(candidate)
    done, stack = set(), []

    def visit(node):
        if node in stack:
            raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(node):] + [node]))
        if node in done:
            return
        stack.append(node)
        for child in sorted(graph[node]):
            visit(child)
        stack.pop()
        done.add(node)

    for name in sorted(graph):
        visit(name)


def test_the_host_layers_import_without_jax():
    must_be_host = [
        "ccjax",
        "ccjax._topology.mesh",
        "ccjax._refinement.refine",
        "ccjax._refinement.hierarchy",
        "ccjax._operators.tables",
        "ccjax._ptex",
        "ccjax._limit.masks",
        "ccjax._limit.patch_tables",
        "ccjax._limit.patches",
        "ccjax._limit.stam",
        "ccjax.io",
        "ccjax.cli",
    ]
    missing = [name for name in must_be_host if name != "ccjax" and name not in HOST_MODULES]
    assert not missing, f"these modules must stay host-only (no JAX imports): {missing}"
    script = f"""
import importlib, sys
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {DEVICE_PACKAGES!r}:
            raise ImportError(f"{{name}} is blocked: host modules must not import it")
sys.meta_path.insert(0, Blocker())
for name in {["ccjax"] + HOST_MODULES!r}:
    importlib.import_module(name)
import ccjax
mesh = ccjax.Mesh([[0, 1, 2, 3]])
_, points = ccjax.subdivide(mesh, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], 2)
assert points.shape == (25, 3)
print("ok", len({HOST_MODULES!r}))
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("ok")


def test_every_public_name_is_exported_and_resolves():
    import ccjax

    for name in ccjax.__all__:
        assert getattr(ccjax, name) is not None
