"""
``de_docs``: write ``docs/NODES.md``, every node's parameters from the descriptors it declares.

Each node class is built with its defaults in a private context (as ``EXE --help``,
:func:`de_node_common.node_main.parameter_help`) and its parameters read back; the bench once per
model pair. ``test/test_nodes_doc.py`` fails when the file differs.
"""

from __future__ import annotations

import argparse
import ast
from dataclasses import dataclass
import importlib
import os
from pathlib import Path
import re
import sys
import tempfile

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_bringup.graph.spec import NODE_REGISTRY
from de_node_common.node_main import range_text
from de_node_common.node_main import ROS_PARAMETERS
from de_node_common.node_main import value_text

# Every node executable: name, package, 'module:Class': the ones the runner composes, and the
# recorder it adds itself.
NODES = (
    *((name, package, target) for name, (package, target) in NODE_REGISTRY.items()),
    ('recorder', 'de_bringup', 'de_bringup.nodes.recorder_node:RecorderNode'),
)
# Nodes whose declared parameters depend on a start parameter: the overrides of each variant,
# the first one the node's defaults.
VARIANTS = {
    'bench': ({'transducer': 'rc', 'power_stage': 'ideal'},
              {'transducer': 'tube', 'power_stage': 'hva'},
              {'transducer': 'stack', 'power_stage': 'flyback'}),
}
# A default that holds the start time (the recorder's bag name) is shown as its pattern.
_START_TIME = re.compile(r'\d{8}_\d{6}')
OUT = Path('docs/NODES.md')


@dataclass(frozen=True)
class ParameterRow:
    """One declared parameter as its descriptor and default give it."""

    name: str
    kind: str  # 'double', 'integer', 'string array', ...
    default: str  # as written after -p NAME:=
    range: str  # 'range A .. B' or ''
    read_only: bool
    description: str

    def cells(self) -> str:
        """The row of the page's table."""
        def cell(text: str) -> str:
            return text.replace('|', '\\|')
        return (f'| `{self.name}` | {self.kind} | `{cell(self.default)}` | '
                f'{cell(self.range.removeprefix("range "))} | '
                f'{"yes" if self.read_only else "no"} | {cell(self.description)} |')


def parameter_rows(node: Node) -> list[ParameterRow]:
    """Every parameter ``node`` declares, its own first, ROS 2's last."""
    names = list(node.list_parameters([], 0).names)
    names.sort(key=lambda name: name in ROS_PARAMETERS)
    rows = []
    for name, param, descriptor in zip(names, node.get_parameters(names),
                                       node.describe_parameters(names)):
        kind = Parameter.Type(descriptor.type or param.type_.value).name.lower()
        about = descriptor.description or ROS_PARAMETERS.get(name, '(no description)')
        if descriptor.additional_constraints:
            about += f' ({descriptor.additional_constraints})'
        rows.append(ParameterRow(
            name=name, kind=kind.replace('_', ' '),
            default=_START_TIME.sub('YYYYMMDD_HHMMSS', value_text(param.value)),
            range=range_text(descriptor), read_only=bool(descriptor.read_only),
            description=' '.join(about.split())))
    return rows


def build_node(target: str, context: Context, overrides: dict) -> Node:
    """The node class ``module:Class`` built with ``overrides``, not spun."""
    module, cls = target.split(':')
    return getattr(importlib.import_module(module), cls)(
        context=context, enable_rosout=False, start_parameter_services=False,
        parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def describe_node(target: str, context: Context,
                  overrides: dict) -> tuple[str, list[ParameterRow]]:
    """(first paragraph of the class docstring, its parameter rows)."""
    node = build_node(target, context, overrides)
    try:
        doc = (type(node).__doc__ or '').strip().split('\n\n')[0]
        return ' '.join(doc.split()), parameter_rows(node)
    finally:
        node.destroy_node()


HEADER = '| name | type | default | range | read-only | description (unit) |'
RULE = '| --- | --- | --- | --- | --- | --- |'


def _table(rows: list[ParameterRow]) -> list[str]:
    return [HEADER, RULE, *(row.cells() for row in rows)]


def _overrides_text(overrides: dict) -> str:
    return ', '.join(f'`{k}:={v}`' for k, v in overrides.items())


def node_section(name: str, package: str, target: str, context: Context) -> list[str]:
    """The page's section of one executable (a table per variant where it has several)."""
    variants = VARIANTS.get(name, ({},))
    doc, rows = describe_node(target, context, variants[0])
    own = [row for row in rows if row.name not in ROS_PARAMETERS]
    lines = [f'## `{name}` ({package})', '', doc, '',
             f'`install/{package}/lib/{package}/{name} --help` prints the same.', '']
    if variants[0]:
        lines += [f'With its defaults ({_overrides_text(variants[0])}):', '']
    lines += _table(own) + ['']
    base = {row.name: row for row in own}
    for overrides in variants[1:]:
        _, other = describe_node(target, context, overrides)
        other = [row for row in other if row.name not in ROS_PARAMETERS]
        changed = [row for row in other
                   if row.name not in overrides and base.get(row.name) != row]
        gone = [n for n in base if n not in {row.name for row in other}]
        lines += [f'With {_overrides_text(overrides)}, these differ'
                  + (f' (and {", ".join(f"`{n}`" for n in gone)} is not declared)'
                     if gone else '') + ':', '']
        lines += _table(changed) + ['']
    return lines


def nodes_page() -> str:
    """The whole ``docs/NODES.md``."""
    lines = [
        '# Node parameters', '',
        '<!-- generated by ./de docs (de_docs) from the parameter descriptors; do not edit -->',
        '',
        'Every parameter every node executable declares, read from the node itself: name, '
        'type, default, the range rclpy enforces, whether it is read-only (set at start only) '
        'and the description with the unit. Set them with `--ros-args -p NAME:=VALUE` or '
        '`--params-file FILE` (with `de_run`: `-p NODE:NAME=VALUE`, `--params-file '
        'NODE:FILE`); those not read-only also while the node runs (`./de param set`, as `ros2 param set`). A '
        'value out of range or an inconsistent combination is refused at start with a '
        'message that names the parameter (exit status 2 for a node process, 1 and one line '
        'for `de_run`), and on a live change with the reason. `./de docs` rewrites this page; '
        '`test/test_nodes_doc.py` fails when it and the nodes differ.', '',
        'The controllers (`constant_command`, `pi_controller`, `smc_controller`) command 0 V '
        '(mode VOLTAGE, `last_index` 2^63 - 1: it answers no block) when SIGINT or SIGTERM '
        'stops them, and when a runner ends the run (`command_safe_output`), and send nothing '
        'after it: a bench that keeps running goes to 0 V at once instead of holding their '
        'last command until its watchdog acts ([SAFETY.md](SAFETY.md)).', '',
        'Every node also has the two parameters rclpy declares on each node:', '']
    lines += [f'- `{name}`: {about}' for name, about in ROS_PARAMETERS.items()]
    lines.append('')
    context = Context()
    rclpy.init(args=[], context=context)
    here = os.getcwd()
    try:
        with tempfile.TemporaryDirectory(prefix='de_docs_') as scratch:
            os.chdir(scratch)  # a recorder built here names a bag relative to it
            try:
                for name, package, target in NODES:
                    lines += node_section(name, package, target, context)
            finally:
                os.chdir(here)
    finally:
        rclpy.try_shutdown(context=context)
    return '\n'.join(lines).rstrip('\n') + '\n'


LAYOUT = Path('docs/LAYOUT.md')
MODULES_BEGIN = '<!-- modules:begin (generated by ./de docs from the modules\' docstrings) -->'
MODULES_END = '<!-- modules:end -->'
PACKAGES = ('de_node_common', 'de_models', 'de_hw_sim', 'de_self_sensing', 'de_controllers',
            'de_rosbag', 'de_bringup')


def module_lines(src: Path) -> list[str]:
    """One line per module of every Python package: its path and its docstring's first sentence."""
    lines = []
    for package in PACKAGES:
        base = src / package / package
        lines += ['', f'`{package}/`', '']
        for path in sorted(base.rglob('*.py')):
            rel = path.relative_to(base)
            if path.name == '__init__.py' and rel.parent == Path('.'):
                continue
            text = path.read_text()
            doc = ast.get_docstring(ast.parse(text)) or ''
            first = ' '.join(doc.strip().split('\n\n')[0].split())
            name = f'{rel.parent}/' if path.name == '__init__.py' else str(rel)
            lines.append(f'- `{name}`: {first}')
    return lines


def layout_page(current: str, src: Path) -> str:
    """``docs/LAYOUT.md`` with its module list made anew from the code."""
    head, rest = current.split(MODULES_BEGIN, 1)
    tail = rest.split(MODULES_END, 1)[1]
    return head + '\n'.join([MODULES_BEGIN, *module_lines(src), '', MODULES_END]) + tail


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='de_docs', description='Write docs/NODES.md (every node\'s parameters from the '
                                    'descriptors it declares) and the module list of '
                                    'docs/LAYOUT.md (from the modules\' docstrings).')
    parser.add_argument('--out', type=Path, default=OUT, help=f'the page (default {OUT})')
    parser.add_argument('--check', action='store_true',
                        help='write nothing; exit 1 when the page differs from the nodes')
    args = parser.parse_args(argv)
    page = nodes_page()
    layout = layout_page(LAYOUT.read_text(), Path('src')) if LAYOUT.is_file() else None
    if args.check:
        same = args.out.is_file() and args.out.read_text() == page
        print(f'de_docs: {args.out} ' + ('is up to date' if same else
                                          'differs from the nodes: run ./de docs'))
        layout_same = layout is None or LAYOUT.read_text() == layout
        print(f'de_docs: {LAYOUT} ' + ('is up to date' if layout_same else
                                       'differs from the modules: run ./de docs'))
        return 0 if same and layout_same else 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page)
    print(f'de_docs: wrote {args.out}')
    if layout is not None:
        LAYOUT.write_text(layout)
        print(f'de_docs: wrote the module list of {LAYOUT}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
