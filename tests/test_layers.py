"""The package's layers: a module imports only its own group and the layers below it, never a
peer group of its own layer nor a higher layer (imports inside functions included)."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "omniretarget_jax"

# Lowest first. A group is a top-level module or subpackage of omniretarget_jax; the groups of
# one layer are peers and do not import each other. "" is the package's __init__.
LAYERS = (
    ("keys", "cores", "rotations", "files", "pytrees"),
    ("body", "settings", "cache"),
    ("scene",),
    ("motion", "robot"),
    ("data_sources", "mesh"),
    ("solve",),
    ("prepare", "post", "metrics", "export"),
    (
        "",
        "__main__",
        "main",
        "batch",
        "workers",
        "result",
        "robot_setup",
        "retargeter",
        "preparation_record",
        "dataset",
        "conversion",
        "demo",
        "utils",
        "viz",
        "cli",
    ),
)
APPLICATION = len(LAYERS) - 1  # its groups may import each other


def layer_of(group: str) -> int:
    for rank, groups in enumerate(LAYERS):
        if group in groups:
            return rank
    raise AssertionError(f"omniretarget_jax group {group!r} is in no layer of tests/test_layers.py")


def module_name(path: Path) -> tuple[str, ...]:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[:-1] if parts[-1] == "__init__" else parts


def imported_modules(path: Path) -> set[tuple[str, ...]]:
    """The omniretarget_jax modules that path imports, as name parts below the package."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [tuple(a.name.split(".")) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] + tuple((node.module or "").split(".") if node.module else ())
            else:
                base = tuple((node.module or "").split("."))
            if base[:1] != ("omniretarget_jax",) and node.level == 0:
                continue
            base = base[1:] if node.level == 0 else base
            # from X import y: y is a submodule of X when such a file exists
            targets = []
            for alias in node.names:
                sub = PACKAGE.joinpath(*base, alias.name)
                targets.append(base + (alias.name,) if sub.with_suffix(".py").exists() or sub.is_dir() else base)
        else:
            continue
        for target in targets:
            if node.__class__ is ast.Import:
                if target[:1] != ("omniretarget_jax",):
                    continue
                target = target[1:]
            out.add(target)
    return out


def violations() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = module_name(path)
        group = name[0] if name else ""
        rank = layer_of(group)
        for target in sorted(imported_modules(path)):
            other = target[0] if target else ""
            if other == group:
                continue
            other_rank = layer_of(other)
            if other_rank > rank or (other_rank == rank and rank != APPLICATION):
                found.append(f"{'.'.join(('omniretarget_jax',) + name)} imports {'.'.join(('omniretarget_jax',) + target)}")
    return found


def test_lower_layers_import_no_higher_ones():
    found = violations()
    assert not found, "layering violations:\n" + "\n".join(found)


def test_the_check_sees_relative_and_absolute_imports(tmp_path):
    assert ("scene", "sdf") in imported_modules(PACKAGE / "scene" / "terrain.py")
    assert ("mesh",) in imported_modules(PACKAGE / "prepare.py")  # from . import mesh
    assert ("body", "names") in imported_modules(PACKAGE / "demo.py")  # absolute import


def test_no_module_imports_another_modules_private_names():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("omniretarget_jax")):
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                if private:
                    found.append(f"{path.relative_to(PACKAGE.parent)} imports {private} from {'.' * node.level}{node.module or ''}")
    assert not found, "private names imported across modules (make them public functions):\n" + "\n".join(found)


def test_every_public_name_of_the_package_resolves_and_an_unknown_one_is_an_attribute_error():
    """The package's names load on first use (its __getattr__): each of __all__ is the object its
    module defines; a misspelled name raises AttributeError naming it."""
    import importlib

    import pytest

    import omniretarget_jax

    for name in omniretarget_jax.__all__:
        value = getattr(omniretarget_jax, name)
        module = importlib.import_module(omniretarget_jax._EXPORTS[name], "omniretarget_jax")
        assert value is getattr(module, name), name
    with pytest.raises(AttributeError, match="from_profil"):
        omniretarget_jax.from_profil  # noqa: B018
