"""
A run's node parameters: from the command line and ROS 2 parameter files, typed as each node declares them.

``--params-file`` sections are read by rclpy's parser and matched as ROS 2 matches them (the
node's full name, ``/**`` and ``/*``; later sections win). An integer given for a float
parameter is given as that float, in the runner's copy of a node only (:func:`as_declared`).
"""

from __future__ import annotations

from pathlib import Path
import re

from rclpy.parameter import Parameter
from rclpy.parameter import parameter_dict_from_yaml_file
import yaml

from de_bringup.graph.spec import COMMANDING
from de_bringup.graph.spec import ESTIMATING
from de_bringup.graph.spec import ESTIMATORS
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec
from de_bringup.graph.spec import value_problem
from de_node_common.node_main import one_line_error


def as_declared(default, value):
    """
    ``value`` in the type of a parameter declared with ``default``: an integer (or list) given for
    a float parameter (or list) becomes that float; anything else is unchanged.
    """
    def is_int(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    def is_float(v) -> bool:
        return isinstance(v, float)

    if default is Parameter.Type.DOUBLE or is_float(default):
        return float(value) if is_int(value) else value
    floats = default is Parameter.Type.DOUBLE_ARRAY or (
        isinstance(default, (list, tuple)) and default and all(map(is_float, default)))
    if floats and isinstance(value, (list, tuple)) and value and all(map(is_int, value)):
        return [float(v) for v in value]
    return value


def converting(cls: type) -> type:
    """``cls`` applying :func:`as_declared` in ``declare_parameters`` (the runner's copy)."""
    def declare_parameters(self, namespace, parameters, ignore_override=False):
        overrides = self._parameter_overrides
        for item in parameters:
            name = f'{namespace}.{item[0]}' if namespace else item[0]
            if len(item) > 1 and name in overrides:
                value = as_declared(item[1], overrides[name].value)
                if value is not overrides[name].value:
                    overrides[name] = Parameter(name, value=value)
        return cls.declare_parameters(self, namespace, parameters, ignore_override)

    return type(cls.__name__, (cls,), {'declare_parameters': declare_parameters,
                                        '__module__': cls.__module__, '__doc__': cls.__doc__})


def node_parameters(spec: RunSpec, node: NodeSpec) -> dict:
    """
    A node's parameters with the run's: the bench's duration, time mode, start gate and commander;
    a controller's estimator; in real time a waveform on the system clock (each unless given).
    """
    params = dict(node.parameters)
    if node.executable == 'bench':
        params.update(duration=float(spec.duration), hold_start=True, lockstep=spec.lockstep)
        controllers = [n.executable for n in spec.nodes if n.executable in COMMANDING]
        if len(controllers) == 1:  # the composed controller, not whoever is heard first
            params.setdefault('commander', controllers[0])
    if node.executable in ESTIMATING:
        estimators = [n.executable for n in spec.nodes if n.executable in ESTIMATORS]
        if len(estimators) == 1:  # the composed estimator, not whoever publishes strain first
            params.setdefault('estimator', estimators[0])
    if node.executable == 'setpoint_waveform' and not spec.lockstep:
        params.setdefault('clock', 'system')
    return params


def as_overrides(params: dict) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in params.items()]


def _yaml11_float(value):
    """A string YAML 1.1 reads for a float written without a dot ('1e7', '1.0e9'), as float."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def parameter_value(value):
    """A YAML value as rclpy needs it (``1e7`` and mixed int/float lists floats), else RunError."""
    if isinstance(value, list):
        value = [_yaml11_float(v) for v in value]
        if (any(isinstance(v, float) for v in value)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        for v in value)):
            value = [float(v) for v in value]
    else:
        value = _yaml11_float(value)
    problem = value_problem(value)
    if problem:
        raise RunError(problem)
    return value


def parse_value(text: str):
    """A command-line value as YAML (:func:`parameter_value`); RunError if none."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise RunError(f'not a YAML value ({" ".join(str(err).split())})') from None
    return parameter_value(value)


def _flatten(params: dict, prefix: str = '') -> dict:
    """Nested mappings of a ROS 2 parameter file as dotted names (``a: {b: 1}`` -> ``a.b``)."""
    out = {}
    for key, value in params.items():
        if not isinstance(key, str) or not key:
            raise RunError(f'parameter name {key!r} is not a name')
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            try:
                out[prefix + key] = parameter_value(value)
            except RunError as err:
                raise RunError(f'{prefix + key}: {err}') from None
    return out


def section_matches(key: str, node_fqn: str) -> bool:
    """
    Whether the parameter-file section ``key`` applies to the node ``node_fqn``, as rclcpp's
    ``parameter_map_from`` matches (leading ``/`` implied, ``/*`` one name, ``/**`` any number).
    """
    key = key if key.startswith('/') else '/' + key
    pattern = ''.join(r'(/\w+)*' if part == '/**' else r'(/\w+)' if part == '/*'
                      else re.escape(part) for part in re.split(r'(/\*\*|/\*)', key))
    return re.fullmatch(pattern, node_fqn) is not None


def node_fqn(node: str, namespace: str = '') -> str:
    """The fully qualified name of node ``node`` in ``namespace`` ('' the root, relative ok)."""
    namespace = namespace.strip('/')
    return f'/{namespace}/{node}' if namespace else f'/{node}'


# The largest parameter file read, bytes: ours are a few kB (a calibration, a load profile);
# without a bound /dev/zero was read until memory ran out, and 2 M list elements took 105 s.
PARAMS_FILE_MAX = 1 << 20


def _read_yaml(path: Path):
    try:
        with open(path, 'rb') as stream:
            data = stream.read(PARAMS_FILE_MAX + 1)
        if len(data) > PARAMS_FILE_MAX:
            raise RunError(f'params file {path}: larger than {PARAMS_FILE_MAX >> 20} MiB, not '
                           'read (a parameter file is a few kB)')
        return yaml.safe_load(data.decode()) or {}
    except (OSError, yaml.YAMLError) as err:
        reason = f'{err.strerror} ' if isinstance(err, OSError) and err.strerror else str(err)
        raise RunError(f'params file {path}: {" ".join(reason.split())}') from None
    except ValueError:  # UnicodeDecodeError: a binary file
        raise RunError(f'params file {path}: not a text (YAML) file') from None


def _sections(loaded) -> list:
    """The node sections (``NODE: {ros__parameters: ...}``) of a parameter file, in order."""
    if not isinstance(loaded, dict):
        return []
    return [k for k, v in loaded.items() if isinstance(v, dict) and 'ros__parameters' in v]


def params_file_sections(path: Path) -> list[str]:
    """The node sections of the ROS 2 parameter file ``path``, in file order."""
    return [str(k) for k in _sections(_read_yaml(Path(path)))]


def load_params_file(path: Path, node: str, namespace: str = '') -> dict:
    """
    A node's parameters from a YAML file: a flat ``name: value`` mapping, or the sections of a ROS
    2 parameter file that apply to ``node`` in ``namespace``, each value through
    :func:`parameter_value`.

    :raises RunError: unreadable, not YAML, not a mapping, or a value no parameter can hold.
    """
    path = Path(path)
    loaded = _read_yaml(path)
    if not isinstance(loaded, dict):
        raise RunError(f'params file {path}: expected a mapping of name: value')
    sections = _sections(loaded)
    try:
        if not sections:
            return _flatten(loaded)
        out: dict = {}
        fqn = node_fqn(node, namespace)
        for key in (k for k in sections if section_matches(str(k), fqn)):
            params = loaded[key]['ros__parameters'] or {}
            if not isinstance(params, dict):
                raise RunError(f'{key}: ros__parameters is not a mapping of name: value')
            values = _flatten(params)
            try:
                names = parameter_dict_from_yaml_file(str(path), target_nodes=[key])
            except (RuntimeError, ValueError, TypeError, yaml.YAMLError) as err:
                raise RunError(f'{key}: {one_line_error(err)}') from None
            out.update((name, values[name]) for name in names)
        return out
    except RunError as err:
        raise RunError(f'params file {path}: {err}') from None

