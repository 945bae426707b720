"""The dependency rule of docs/architecture.md, checked on every import statement (also the ones
inside functions), so a shortcut from the library back into the CLI cannot land unnoticed."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Higher layers may import lower ones (and their own); never the reverse.
LAYERS = {
    "shapegen.errors": 0, "shapegen.fileio": 0, "shapegen.crc": 0, "shapegen._version": 0,
    "shapegen.threads": 0, "shapegen.executors": 0, "shapegen.progress": 0, "shapegen.cachedir": 0,
    "shapegen.dynamics": 1, "shapegen.shaping": 1, "shapegen.settings": 1,
    "shapegen.firmware": 2, "shapegen.firmware_templates": 2,
    "shapegen.bench": 2, "shapegen.report": 2, "shapegen.hmi": 2, "emulator": 2,
    "shapegen.pipeline": 3,
    "shapegen.cli": 4, "shapegen.__main__": 4,
}
# The package's public API (shapegen/__init__.py) re-exports the library layers; it is imported by
# nothing inside the project.
API = "shapegen"
CLI_ONLY = {"argparse"}


def _layer(module: str) -> int | None:
    best = None
    for prefix, layer in LAYERS.items():
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, layer)
    return None if best is None else best[1]


def _is_module(dotted: str) -> bool:
    path = ROOT.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _modules():
    for top in ("shapegen", "emulator"):
        for path in (ROOT / top).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def _imports(module: str, path: Path):
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            for alias in node.names:  # `from shapegen import cli` imports shapegen.cli
                sub = f"{name}.{alias.name}"
                if name == API and not _is_module(sub):
                    yield node.lineno, API  # an attribute of the public API package
                else:
                    yield node.lineno, sub
            if name != API:
                yield node.lineno, name


def test_no_module_imports_a_higher_layer():
    bad = []
    for module, path in _modules():
        if module == API:
            continue
        mine = _layer(module)
        assert mine is not None, f"{module} has no layer in LAYERS (add it to docs/architecture.md too)"
        for line, name in _imports(module, path):
            if name == API:
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports the public API package {name}")
                continue
            theirs = _layer(name)
            if theirs is not None and theirs > mine:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module} (layer {mine}) imports {name} "
                           f"(layer {theirs})")
    assert not bad, "\n".join(bad)


def test_only_the_cli_parses_command_lines():
    bad = []
    for module, path in _modules():
        if _layer(module) == LAYERS["shapegen.cli"]:
            continue
        for line, name in _imports(module, path):
            if name.split(".")[0] in CLI_ONLY:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_rule_can_fail():
    # A guard against a checker that silently accepts everything: the layer map must rank
    # the CLI above the emulator, and an import back into the CLI must be found.
    assert _layer("shapegen.cli.commands.emulate") > _layer("emulator.run")
    assert _layer("emulator.virtual_bench.serve") < _layer("shapegen.cli")


# ---------------------------------------------------------------------- the library names no option

#: A command-line option as it appears in a message: ``--vtol``, ``--tick-us``.
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z-]+")
#: Modules below the CLI allowed to name an option in an error, each with its reason. Keep it short:
#: a library error names its parameter (``UserError(..., param="vtol")``) and the CLI names the
#: option (shapegen.settings.climap.PARAM_OPTIONS, shapegen.cli.parameters.describe).
OPTION_WHITELIST = {
    # `shapegen identify`/`calibrate`: hints that name the option to use next ("give --length",
    # "fewer --fit keys", "pick another column with --signal"); the parameter named first in those
    # messages is a column of the user's log file, so the CLI cannot rename them.
    "shapegen/dynamics/calibrate.py": ("--length", "--fit"),
    "shapegen/dynamics/swaylog.py": ("--signal",),
}


def _docstrings(tree) -> set[int]:
    out = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n.body:
            b = n.body[0]
            if isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
                out.add(id(b.value))
    return out


def option_literals(source: str) -> list[tuple[int, str]]:
    """Option names in error text: in ``raise`` statements, in calls of ``...Error``/``as_number``,
    and in parameter defaults (``option="--tick-us"``, a label that ends up in a message)."""
    tree = ast.parse(source)
    docs = _docstrings(tree)
    found = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Raise) and n.exc is not None:
            roots = [n.exc]
        elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
            roots = n.args.defaults + [d for d in n.args.kw_defaults if d is not None]
        elif isinstance(n, ast.Call):
            f = n.func.id if isinstance(n.func, ast.Name) else getattr(n.func, "attr", "")
            roots = [n] if f.endswith(("Error", "Mismatch", "Stop")) or f == "as_number" else []
        else:
            continue
        for root in roots:
            for c in ast.walk(root):
                if isinstance(c, ast.Constant) and isinstance(c.value, str) and id(c) not in docs:
                    found.update((c.lineno, m) for m in OPTION.findall(c.value))
    return sorted(found)


def test_the_library_names_parameters_not_options():
    bad = []
    for module, path in _modules():
        if _layer(module) is None or _layer(module) >= LAYERS["shapegen.cli"]:
            continue
        rel = path.relative_to(ROOT).as_posix()
        allowed = OPTION_WHITELIST.get(rel, ())
        for line, option in option_literals(path.read_text(encoding="utf-8")):
            if option not in allowed:
                bad.append(f"{rel}:{line}: {option} in an error of {module} (raise "
                           f"UserError(..., param=NAME) and map NAME in PARAM_OPTIONS)")
    assert not bad, "\n".join(bad)


def test_the_option_check_can_fail():
    assert option_literals('def f(x, option="--tick-us"):\n    raise UserError(f"--vtol: bad {x}")\n') \
        == [(1, "--tick-us"), (2, "--vtol")]
    assert option_literals('def f():\n    """Use --vtol."""\n    return "--x-y"\n') == []


def test_every_parameter_the_cli_maps_names_a_real_option():
    from shapegen.cli import build_parser
    from shapegen.settings.climap import PARAM_OPTIONS
    parser = build_parser()
    options = {o for a in parser._actions if hasattr(a, "choices") and isinstance(a.choices, dict)
               for sub in a.choices.values() for act in sub._actions for o in act.option_strings}
    # --hoist-scaling: the name the S7-200 hoist input's integer checks have always used for
    # --hoist-raw/--hoist-mm together; no option of its own.
    missing = {p: o for p, o in PARAM_OPTIONS.items() if o.split(" ")[0] not in options
               and o != "--hoist-scaling"}
    assert not missing, missing
