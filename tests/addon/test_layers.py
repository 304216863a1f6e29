"""Imports run down the layers only: nothing imports a module of a higher layer, sample_rigs/ never
imports the add-on, and the tracker never imports Blender (read from the source, so a lazy import
inside a function counts too)."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGE = "video_animation_studio"

# Lowest first: a module may import its own layer and the layers before it.
LAYERS = (
    ("solver",),
    ("sample_rigs",),
    ("addon.errors", "addon.files", "addon.terminal"),
    ("addon.coords", "addon.draw_tool", "addon.features_io", "addon.keypoints", "addon.feature_store", "addon.hint_store", "addon.keying", "addon.rig", "addon.body",
     "addon.tracker", "addon.properties"),
    ("addon.overlay", "addon.rendering", "addon.sample_rig", "addon.status", "addon.retarget"),
    ("addon.ops_video", "addon.ops_features", "addon.ops_keypoints", "addon.ops_solve", "addon.ops_hints", "addon.ops_track", "addon.ops_sample_rig",
     "addon.ops_retarget"),
    ("addon.panels", "addon.line_list", "addon.menus", "addon.keymaps"),
    ("addon.demo", "addon.demo_footage"),
    ("addon.cli", "addon.commands", "addon", ""),
)
OPERATORS = LAYERS[5]


def _layer(module):
    """The layer of a dotted module name below the package ('addon.tracker.lines')."""
    best = None
    for rank, names in enumerate(LAYERS):
        for name in names:
            if module == name or (name and module.startswith(name + ".")):
                if best is None or len(name) > best[1]:
                    best = (rank, len(name))
    assert best is not None, f"{module} is in no layer: add it to LAYERS"
    return best[0]


def _sources():
    for folder in ("addon", "sample_rigs"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            yield path, ".".join(parts[:-1] if parts[-1] == "__init__" else parts), parts[-1] == "__init__"


def _imports(path, module, is_package):
    """(line, imported module below the package, or a top-level module name) of every import."""
    here = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, None, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                yield node.lineno, None, node.module
                continue
            base = here[: len(here) - (node.level - 1)] if node.level > 1 else here
            target = ".".join(base + ([node.module] if node.module else []))
            if node.module is None:  # from . import a, b: each name may be a module
                for alias in node.names:
                    yield node.lineno, ".".join(filter(None, [target, alias.name])), None
            else:
                yield node.lineno, target, None


def test_every_module_is_in_a_layer():
    for _path, module, _ in _sources():
        _layer(module)


def test_no_import_runs_back_up_a_layer():
    offenders = []
    for path, module, is_package in _sources():
        for line, target, _absolute in _imports(path, module, is_package):
            if target is None:
                continue
            # "from . import coords" names a module; "from .properties import X" names its module.
            try:
                rank = _layer(target)
            except AssertionError:
                rank = _layer(target.rpartition(".")[0])
            if rank > _layer(module):
                offenders.append(f"{path.relative_to(ROOT)}:{line} ({module}) imports {target}")
    assert not offenders, offenders


def test_operator_modules_share_through_lower_layers_not_each_other():
    offenders = []
    for path, module, is_package in _sources():
        if module not in OPERATORS:
            continue
        for line, target, _absolute in _imports(path, module, is_package):
            if target is not None and target != module and any(target == m or target.startswith(m + ".") for m in OPERATORS):
                offenders.append(f"{path.relative_to(ROOT)}:{line} ({module}) imports {target}")
    assert not offenders, offenders


@pytest.mark.parametrize("folder, forbidden", [("sample_rigs", ("bpy", "addon")), ("addon/tracker", ("bpy", "mathutils"))])
def test_pure_folders_import_neither_blender_nor_the_add_on(folder, forbidden):
    offenders = []
    for path, module, is_package in _sources():
        if not str(path.relative_to(ROOT)).startswith(folder + "/"):
            continue
        for line, target, absolute in _imports(path, module, is_package):
            name = absolute.split(".")[0] if absolute else target.split(".")[0]
            if name in forbidden:
                offenders.append(f"{path.relative_to(ROOT)}:{line} imports {absolute or target}")
    assert not offenders, offenders
