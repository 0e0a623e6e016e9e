"""The package's layers (docs/architecture.md): each imports only the layers above it, and no
module imports another that imports it back."""

import ast
from pathlib import Path

import adaptive_ies

ROOT = Path(adaptive_ies.__file__).parent
# runtime (the plant runtime), envs (Gymnasium) and fmu (the FMU export) sit above the studies
LAYERS = ["base", "models", "control", "laws", "simulation", "online", "studies", "runtime", "envs", "fmu", "cli"]
BASE = {"exceptions", "validation", "io", "_jit_cache", "_lazy", "__init__", "__main__"}


def _layer(module: str) -> str:
    head = module.split(".")[0]
    return "base" if head in BASE else head


def _imports() -> dict[str, set[str]]:
    """Module (dotted, relative to the package) -> package modules it imports."""
    out = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        mod = ".".join(rel.parts)
        pkg = rel.parts[:-1] if rel.name != "__init__" else rel.parts[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = list(pkg[:len(pkg) - node.level + 1]) if node.level > 1 else list(pkg)
                target = ".".join(base + ([node.module] if node.module else []))
                deps.add(target)
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("adaptive_ies."):
                deps.add(node.module[len("adaptive_ies."):])
        out[mod] = {d for d in deps if d}
    return out


def test_every_layer_imports_only_the_layers_above_it():
    bad = []
    for mod, deps in _imports().items():
        if mod in ("__init__", "__main__"):
            continue  # the public API re-exports from every layer
        mine = LAYERS.index(_layer(mod))
        for d in deps:
            if LAYERS.index(_layer(d)) > mine:
                bad.append(f"{mod} imports {d}")
    assert not bad, "layer violations:\n" + "\n".join(sorted(bad))


def test_no_module_imports_one_that_imports_it_back():
    graph = _imports()
    names = set(graph)

    def resolve(d: str) -> str | None:
        return d if d in names else (d + ".__init__" if d + ".__init__" in names else None)

    edges = {m: {r for d in ds if (r := resolve(d)) and not r.endswith("__init__")} for m, ds in graph.items()}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(m: str, stack: list[str]) -> bool:
        state[m] = 1
        for d in edges.get(m, ()):
            if state.get(d) == 1:
                cycle.extend(stack[stack.index(d):] + [d] if d in stack else [m, d])
                return True
            if d not in state and visit(d, stack + [d]):
                return True
        state[m] = 2
        return False

    for m in sorted(edges):
        if m not in state and visit(m, [m]):
            break
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_the_numba_cache_stamp_covers_exactly_the_layers_compiled_code_can_reach():
    """Editing a layer above ``online`` must not clear numba's cache; editing one below must."""
    from adaptive_ies import _jit_cache

    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        layer = "base" if len(rel.parts) == 1 else rel.parts[0]
        expected = LAYERS.index(layer) <= LAYERS.index("online")
        assert _jit_cache._hashed(path) == expected, rel
