"""
The ``bench`` node's parameters as a table, and the driver they choose.

Each row is a :class:`ParameterSpec`, declared in table order; the ratings (``rated_voltage``,
``rated_energy``) follow, their defaults and maxima those of the pair (or the user's driver):
a lab may lower them at start, never raise them.
"""

from __future__ import annotations

import dataclasses
from typing import Any
from typing import Callable
from typing import NamedTuple

from de_node_common.params import bool_param
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import text_param

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.driver import driver_options
from de_hw_sim.driver import make_driver
from de_hw_sim.driver import ModelDriver
from de_hw_sim.driver import TRUTH_FIELDS
from de_hw_sim.models import command_limit
from de_hw_sim.models import make_bench_model
from de_hw_sim.models import ModelOptions
from de_hw_sim.models import rated_limits
from de_hw_sim.models import UNMEASURED_TRUTH
from de_hw_sim.tube import TubeConfig


class ParameterSpec(NamedTuple):
    """A parameter: name, default (or a function of the values declared before), descriptor."""

    name: str
    default: Any | Callable[[dict], Any]
    descriptor: Any  # an rcl_interfaces ParameterDescriptor (de_node_common.params)


P = ParameterSpec
PARAMETERS = (
    P('transducer', 'rc', text_param(
        'transducer model: rc (series-RC reference load), tube, stack')),
    P('power_stage', 'ideal', text_param(
        'power stage: ideal (voltage source, with rc), hva (with tube), flyback (with stack)')),
    P('sample_rate', 1024.0, float_param('sample rate, Hz', 1.0, 1.0e7)),
    P('block_size', 32, int_param('samples per block (>= 1)', 1, 1_000_000)),
    P('duration', 0.0, float_param('sim time to run, s (0: no end)', 0.0, 1.0e9)),
    P('lockstep', True, bool_param(
        'true: wait for the answering command each block and publish /clock; '
        'false: pace to wall-clock time and use the latest command')),
    P('lockstep_timeout', 1.0, float_param(
        'wall time to wait for the answering command before holding the last one, s',
        0.001, 3600.0, read_only=False)),
    P('safe_after_timeouts', 3, int_param(
        'lockstep: consecutive timeouts without any command after which the bench '
        'commands 0 V (until a command arrives), 1', 1, 1000)),
    P('commander', '', text_param(
        'the node whose commands the bench applies (relative names in the '
        "bench's namespace); empty: the first node heard. Commands from any "
        'other node are ignored and counted')),
    P('command_timeout', 0.0, float_param(
        'real time: wall time without a command after which the bench commands 0 V, s '
        '(0: 1.5 block periods)', 0.0, 3600.0)),
    P('hold_start', False, bool_param(
        'true: do not start until this is set to false (a runner sets it once '
        'its recorder is connected); false: start once a command publisher is '
        'present', read_only=False)),
    P('exit_when_done', lambda values: not values['hold_start'], bool_param(
        'a bench process with a duration exits 0 once the run is complete and '
        'its last blocks are delivered; false: it stays up until stopped '
        '(default: true, false when hold_start is true at start: a runner '
        'that gates the start also ends the run)', read_only=False)),
    P('seed', 0, int_param('seed of the measurement noise', 0, 2**31 - 1)),
    P('scheduling', 'none', text_param(
        'real time: the process\'s scheduling from the start on (de_node_common.scheduling): '
        'fifo (SCHED_FIFO where permitted, else a lower niceness), nice, none (de_run '
        '--realtime raises its whole rig itself)')),
    P('driver', '', text_param(
        "a lab's driver instead of a model: package.module:Class or path/to/file.py:Class "
        '(de_hw_sim.driver; docs/DRIVER.md); empty: the model of transducer/power_stage')),
    P('driver_options', '', text_param(
        "the driver's constructor keyword arguments (driver only): name=value,name=value "
        '(each value read as YAML: paced=true,rated_voltage=800.0) or a JSON object')),
    P('rc_resistance', 1.0e6, float_param('RC load: series resistance R, ohm', 1e-3, 1e15)),
    P('rc_capacitance', 1.0e-9, float_param('RC load: capacitance C, F', 1e-18, 1e3)),
    P('probe_frequency', 32.0, float_param('tube/hva: probing sine frequency, Hz',
                                           0.0, 1.0e6)),
    P('probe_amplitude', 100.0, float_param('tube/hva: probing sine amplitude, V (0: off)',
                                            0.0, 1.0e4)),
    P('initial_voltage', 0.0, float_param('stack/flyback: voltage across C_p at t = 0, V',
                                          0.0, 1.0e4)),
    P('current_sampling', 'instantaneous', text_param(
        'tube/hva current monitor: instantaneous (sampled at the sample '
        'instants, the paper\'s dSPACE) or mean (each sample the mean over its '
        'interval: charge-conserving, for charge-integrating estimators)')),
    P('mechanics', 'free', text_param(
        'stack/flyback: free (the load force acts), blocked (strain held at '
        'blocked_strain; truth.force = the holding force) or position (the '
        'drive steps the strain; load ignored)')),
    P('blocked_strain', 0.0, float_param(
        'stack/flyback, mechanics blocked: compression strain held, 1', -0.4, 0.8)),
    P('drive_step_times', [0.0], text_param(
        'stack/flyback, mechanics position: times of the drive strain steps, '
        's (increasing, the first 0: the initial strain)')),
    P('drive_step_strains', [0.0], text_param(
        'stack/flyback, mechanics position: compression strain reference from '
        'each step time on, 1')),
    P('drive_time_constant', 1.0e-3, float_param(
        'stack/flyback, held mechanics: time constant of the drive\'s critically damped '
        'response, s', 1.0e-6, 10.0)),
    # the tube's viscoelastic parameters (de_hw_sim.tube; de_identify fits them to Table II)
    P('tube_set_modulus', TubeConfig.set_modulus, float_param(
        'tube/hva: modulus of the set network mu_set, Pa', 1.0e2, 1.0e7)),
    P('tube_creep_modulus', TubeConfig.creep_modulus, float_param(
        'tube/hva: modulus of the axial creep branch k_c, Pa', 1.0e2, 1.0e7)),
    P('tube_axial_viscosity', TubeConfig.axial_viscosity, float_param(
        'tube/hva: axial dashpot eta_1, Pa s', 1.0e2, 1.0e8)),
    P('tube_hoop_viscosity', TubeConfig.hoop_viscosity, float_param(
        'tube/hva: hoop dashpot eta_2, Pa s', 1.0e2, 1.0e8)),
)
del P


@dataclasses.dataclass
class BenchSetup:
    """The parameter values (``values``) and the driver they name, built at declaration."""

    values: dict
    user_driver: Any = None
    error: BenchModelError | None = None  # a pair we do not simulate, a driver that failed

    def driver(self):
        """The user's driver or the pair's model (BenchModelError: neither runs as given)."""
        p = self.values
        if self.user_driver is not None:
            if self.user_driver.paced and p['lockstep']:
                raise BenchModelError(
                    f'driver {p["driver"]} is paced by its hardware: it runs in real time only '
                    '(lockstep false, de_run --realtime)')
            return self.user_driver
        if self.error is not None and not p['driver']:
            # the pair's own message (make_bench_model knows the pairs)
            make_bench_model(p['transducer'], p['power_stage'], sample_rate=p['sample_rate'],
                             seed=p['seed'], options=ModelOptions())
        if self.error is not None:
            raise self.error
        options = ModelOptions(**{f.name: p[f.name] for f in dataclasses.fields(ModelOptions)})
        model = make_bench_model(p['transducer'], p['power_stage'], sample_rate=p['sample_rate'],
                                 seed=p['seed'], options=options)
        return ModelDriver(model, p['rated_voltage'])

    def command_limit(self, driver) -> float:
        """
        The largest VOLTAGE command applied, V: ``rated_voltage`` less the probe that rides on
        top (the tube model's ``probe_amplitude``, a user driver's optional attribute of that
        name), so the terminal stays within the rating (BenchModelError: no room is left).
        """
        p = self.values
        if p['driver']:
            probe = float(getattr(driver, 'probe_amplitude', 0.0))
        else:
            probe = p['probe_amplitude'] if p['transducer'] == 'tube' else 0.0
        return command_limit(p['rated_voltage'], probe)

    def transducer(self, driver) -> tuple[str, frozenset[str]]:
        """The transducer's name for log lines, and the truth fields the driver leaves NaN."""
        p = self.values
        if p['driver']:
            return (getattr(driver, 'transducer', 'driver'),
                    frozenset(getattr(driver, 'unmeasured', TRUTH_FIELDS)))
        return p['transducer'], UNMEASURED_TRUTH[(p['transducer'], p['power_stage'])]


def declare_parameters(node) -> BenchSetup:
    """Declare every row of :data:`PARAMETERS`, open the user's driver, declare the ratings."""
    values = {}
    for spec in PARAMETERS:
        default = spec.default(values) if callable(spec.default) else spec.default
        node.declare_parameter(spec.name, default, spec.descriptor)
        values[spec.name] = node.get_parameter(spec.name).value
    setup = BenchSetup(values)
    try:
        if values['driver']:
            setup.user_driver = _open_user_driver(values)
            voltage = setup.user_driver.rated_voltage
            energy = getattr(setup.user_driver, 'rated_energy', None)
        else:
            voltage, energy = rated_limits(values['transducer'], values['power_stage'])
    except BenchModelError as err:
        setup.error = err  # BenchSetup.driver raises it
        voltage = energy = None
    if voltage is not None:
        node.declare_parameter('rated_voltage', voltage, float_param(
            'rated terminal voltage magnitude, V, a probe included: VOLTAGE commands beyond it '
            'less the probe amplitude (tube/hva) are clipped and counted (at most this pair\'s '
            f'{voltage:g} V; stack/flyback: also the converter\'s cut-off)', 0.0, voltage))
    if energy is not None:
        node.declare_parameter('rated_energy', energy, float_param(
            'stack/flyback: rated field energy U_c,diel,max, J: the converter\'s cut-off '
            f'and over-voltage protection level (at most {energy:g} J)', 0.0, energy))
    for name in ('rated_voltage', 'rated_energy'):
        values[name] = node.get_parameter(name).value if node.has_parameter(name) else None
    return setup


def _open_user_driver(values: dict):
    spec = values['driver']
    driver = make_driver(spec, sample_rate=values['sample_rate'],
                         block_size=values['block_size'],
                         options=driver_options(values['driver_options']))
    try:
        driver.open()
    except Exception as err:  # the user's hardware: its refusal, in one line
        raise BenchModelError(f'driver {spec}: open() failed: {err}') from None
    return driver


REALTIME_BLOCK_MIN = 0.002  # s: the shortest block the stack loop held in real time (RUNNING.md)
SLOW_BLOCKS = 1.0  # s: a block longer than this is warned of (too slow to control)


def setup_lines(p: dict, driver, model, commander: str | None,
                limit: float) -> list[tuple[bool, str]]:
    """What the bench says at start about its settings: (True for a warning, line)."""
    period = p['block_size'] / p['sample_rate']
    what = (f'driver {p["driver"]} ({"paced by its hardware" if driver.paced else "unpaced"})'
            if p['driver'] else f'{p["transducer"]}/{p["power_stage"]} ({p["mechanics"]})')
    lines = [(False, (
        f'bench {what}: {p["sample_rate"]:g} Hz, {p["block_size"]} samples per block, '
        f'{"lockstep" if p["lockstep"] else "real time"}, '
        f'duration {p["duration"]:g} s (0: no end)'
        + (f'; per-sample kernel {model.kernel}' if hasattr(model, 'kernel') else '')))]
    if not p['lockstep'] and period < REALTIME_BLOCK_MIN:
        lines.append((True, (
            f'real time with {period * 1e3:.3g} ms blocks: below the '
            f'{REALTIME_BLOCK_MIN * 1e3:g} ms a real-time loop held on a 2-core host '
            '(docs/RUNNING.md, the real-time envelope): expect late blocks and watchdog trips')))
    if period > SLOW_BLOCKS:
        # accepted (an open-loop study may want it), said: a controller answers once a block
        lines.append((True, (
            f'block_size {p["block_size"]}: one block every {period:g} s; a '
            'controller answers once per block, so it corrects that seldom (the papers: '
            '31.25 ms and 50 us)')))
    lines.append((False, (
        f'commands from {commander or "the first node heard"} only; VOLTAGE '
        f'commands beyond +-{limit:g} V clipped'
        + (f' (rated {p["rated_voltage"]:g} V at the terminal, the probe included)'
           if limit < p['rated_voltage'] else '')
        + (f'; lockstep: 0 V after {p["safe_after_timeouts"]} timeouts in a row'
           if p['lockstep'] else ''))))
    return lines
