"""
The import rule of DESIGN.md, read from the code's own imports.

bench, self-sensing, controllers -> node runtime -> interfaces; the models (the physics, ROS
free) are a floor beside the node runtime that everyone may import and that imports nothing of
ours but ``de_node_common.jit``; the bag library (de_rosbag) -> node runtime -> interfaces;
bringup on top. The bench never imports an estimator or a controller package (they must run
against real hardware), the controllers no estimator, and algorithm modules (every module of a
node package that is not a ``*_node.py``) stay free of rclpy.
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PROJECT = ('de_interfaces', 'de_node_common', 'de_models', 'de_hw_sim', 'de_self_sensing',
           'de_controllers', 'de_rosbag', 'de_bringup')
ALLOWED = {
    'de_node_common': {'de_interfaces'},
    'de_models': {'de_node_common.jit'},
    'de_hw_sim': {'de_models', 'de_node_common', 'de_interfaces'},
    'de_self_sensing': {'de_models', 'de_node_common', 'de_interfaces'},
    'de_controllers': {'de_models', 'de_node_common', 'de_interfaces'},
    'de_rosbag': {'de_node_common', 'de_interfaces'},
    'de_bringup': set(PROJECT),
}
# Node-side modules that are not node executables but talk to rcl/rclpy by design.
RCLPY_BY_DESIGN = {'command_inbox.py', 'block_publisher.py'}


def imported_modules(path: Path) -> set[str]:
    """
    Every module a file imports: ``import a.b`` and ``from a.b import c`` give ``a.b``;
    ``from a import b`` gives ``a.b`` (a module of a package named as a name).
    """
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if '.' in node.module:
                names.add(node.module)
            else:
                names.update(f'{node.module}.{alias.name}' for alias in node.names)
    return names


def package_modules(package: str) -> list[Path]:
    return sorted((SRC / package / package).rglob('*.py'))


def allowed(package: str, module: str) -> bool:
    top = module.split('.')[0]
    if top not in PROJECT or top == package:
        return True
    return any(module == rule or module.startswith(rule + '.') for rule in ALLOWED[package])


@pytest.mark.parametrize('package', [p for p in PROJECT if p != 'de_interfaces'])
def test_imports_go_one_way(package):
    wrong = [f'{path.relative_to(SRC)} imports {module}'
             for path in package_modules(package)
             for module in sorted(imported_modules(path)) if not allowed(package, module)]
    assert not wrong, '\n'.join(wrong)


@pytest.mark.parametrize('package', ['de_models', 'de_hw_sim', 'de_self_sensing',
                                     'de_controllers'])
def test_algorithm_modules_are_free_of_rclpy(package):
    wrong = [str(path.relative_to(SRC)) for path in package_modules(package)
             if not path.name.endswith('_node.py') and path.name not in RCLPY_BY_DESIGN
             and any(m.split('.')[0] in ('rclpy', 'rcl_interfaces', 'builtin_interfaces',
                                         'de_interfaces') for m in imported_modules(path))]
    assert not wrong, f'ROS imports in algorithm modules: {wrong}'
