"""The library's three layers keep their borders (read from the source with `ast`, so no
import runs):

* hrp4_mjx.control: the robot, plans, swing, estimator, kinematics, QP solvers, IS-MPC,
  ID, controller, disturbances, residual observer. It imports neither rl nor harness,
  and no brax.
* hrp4_mjx.rl: the environment, rewards, curriculum, displacement, policy, training. It
  does not import harness.
* hrp4_mjx.harness: walk, bench, evaluation, scenarios, oracle, render, plots, report.
* `jax.jit` is called in the harness only; no library module imports the command-line
  shims `train` or `eval`.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LIB = ROOT / "hrp4_mjx"
LAYERS = ("control", "rl", "harness")
# what each layer may import from the package (besides itself and the top-level helpers)
ALLOWED = {"control": set(), "rl": {"control"}, "harness": {"control", "rl"}}
TOP_LEVEL = {"hrp4_mjx", "hrp4_mjx.compat"}  # version shims, importable from anywhere


def _modules():
    for path in sorted(LIB.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def _layer(module: str):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def _imports(module: str, tree: ast.AST, is_package: bool = False):
    """Absolute names of every module imported anywhere in the file (function bodies too)."""
    package = module if is_package or "." not in module else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            yield name, node.lineno
            for alias in node.names:  # `from hrp4_mjx.rl import env` imports hrp4_mjx.rl.env
                yield f"{name}.{alias.name}", node.lineno


def _jit_calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "jit" and isinstance(node.value, ast.Name) \
                and node.value.id == "jax":
            yield node.lineno
        if isinstance(node, ast.ImportFrom) and node.module == "jax" and any(
                a.name == "jit" for a in node.names):
            yield node.lineno


MODULES = list(_modules())


def test_every_library_module_is_in_a_layer():
    loose = [m for m, _ in MODULES if _layer(m) is None and m not in TOP_LEVEL and m.count(".") > 0
             and m.split(".")[1] not in LAYERS]
    assert loose == [], f"modules outside control / rl / harness: {loose}"


@pytest.mark.parametrize("module, path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_respect_the_layers(module, path):
    tree = ast.parse(path.read_text(), filename=str(path))
    layer = _layer(module)
    crossings = []
    for name, line in _imports(module, tree, path.name == "__init__.py"):
        root = name.split(".")[0]
        if root in ("train", "eval"):
            crossings.append(f"line {line}: imports the command-line shim {name}")
        if layer == "control" and root == "brax":
            crossings.append(f"line {line}: control imports brax ({name})")
        target = _layer(name) if root == "hrp4_mjx" else None
        if layer and target and target != layer and target not in ALLOWED[layer]:
            crossings.append(f"line {line}: {layer} imports {target} ({name})")
    if layer != "harness":
        crossings += [f"line {line}: jax.jit outside the harness" for line in _jit_calls(tree)]
    assert crossings == [], f"{module}: " + "; ".join(crossings)


def test_the_border_check_can_fail(tmp_path):
    """The checks above see a crossing when there is one (a control module importing rl, a
    jit in rl, an rl module importing the eval shim)."""
    bad_control = ast.parse("from hrp4_mjx.rl import env\n")
    assert any(_layer(n) == "rl" for n, _ in _imports("hrp4_mjx.control.x", bad_control))
    assert list(_jit_calls(ast.parse("import jax\nf = jax.jit(g)\n"))) == [2]
    shim = ast.parse("import eval.__main__\n")
    assert any(n.split(".")[0] == "eval" for n, _ in _imports("hrp4_mjx.rl.x", shim))
    rel = ast.parse("from ..harness import evaluate\n")
    assert any(_layer(n) == "harness" for n, _ in _imports("hrp4_mjx.rl.env", rel))
