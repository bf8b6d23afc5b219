"""The controller registry: the one place the rest of the package asks about a controller.

A controller is a :class:`ControllerSpec`: its gains dataclass (with default
values), the bounds of its gains for the gain map, its label and colour for
reports and figures, and three compiled functions the kernel inlines::

    law(gains, nom, qm, dqm, ref, cs, pre, ts, tau, s, e, de)   # one control step
    prepare(gains, ts, method, pre)                             # once per segment
    init(gains, cs)                                             # at step 0

``gains`` is the (NGAIN, 3) gain array (rows in the dataclass's field order),
``nom`` the nominal model vector, ``qm``/``dqm`` what the controller measures,
``ref`` (NREF, 3) rows q_d, dq_d, ddq_d, then the transmission (motor-side angle and rate,
stiffness, damping, motor inertia; all 0 for a rigid transmission:
:data:`exo_gym.fields.REF_ROWS`), ``cs`` (NCTRL_STATE,) the controller's own
state, carried through the kernel's state vector (filters, integrators,
adaptive gains: continuous across the env's gain changes), ``pre`` (NPRE,) data
``prepare`` derived from the gains (discrete filter matrices).  The law writes
the command ``tau`` and the signals ``s``, ``e``, ``de`` (3,) the metrics and
observations read.

:func:`register_controller` adds a spec; the kernel for it is compiled on first
use (:mod:`exo_gym.sim.kernel`).  A new controller is one module that defines
a spec and registers it: ``examples/custom_controller.py`` does that from
outside the package.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

from exo_gym.control.common import no_init, no_prepare
from exo_gym.control.gains import Gains, read_gains_json
from exo_gym.fields import NCTRL_STATE, NGAIN

__all__ = ["ControllerSpec", "register_controller", "get_controller", "controller_names",
           "make_gains", "table3", "load_gains_file", "CONTROLLERS", "PAPER_CONTROLLERS"]

#: The paper's three controllers (Hamza et al. 2026), in its order.  ``exo-gym compare`` (the
#: paper's comparison) and the ``--controller all`` defaults of the commands whose saved results
#: predate the other built-in controllers (``convergence``, ``robustness``, ``pareto``) mean these;
#: ``exo-gym benchmark --controllers all`` means every registered controller.
PAPER_CONTROLLERS = ("smc", "stsmc", "smc_irc")

#: Filter discretisations a controller's ``prepare`` receives as ``method``.
METHODS = {"zoh": 0, "euler": 1}


@dataclass(frozen=True)
class ControllerSpec:
    """Everything the package needs to know about one controller.

    Parameters
    ----------
    name : str
        Registry key (``controller=`` everywhere).
    label, colour : str
        For tables and figures.
    gains : type
        Frozen dataclass derived from :class:`~exo_gym.control.gains.Gains`; its field
        defaults are the reference gains.
    bounds : dict
        ``{gain: (low, high)}``: the gain map's box (every gain must have one).
    law, prepare, init : numba functions
        See the module docstring; ``prepare`` and ``init`` default to no-ops.  Anything but an
        ``@njit`` function is refused (ValueError naming the field).
    state_width : int
        Slots of the controller state ``cs`` the law uses (<= NCTRL_STATE).
    default_free : tuple of str, optional
        Gains a :class:`~exo_gym.control.gainspace.GainSpace` frees by default (all if empty).
    check : callable, optional
        ``check(gains, ts, method)`` raises ``ValueError`` (naming the gains) for a design
        that is unstable or otherwise invalid at this control period.
    adjust_bounds : callable, optional
        ``adjust_bounds(bounds, user_bounds, base, ts, method) -> bounds``: shrinks the
        default box of the gain map so that every point of it passes ``check``.
    python_law : callable, optional
        Plain-numpy version of one control step for :mod:`exo_gym.sim.pyref`:
        ``python_law(g, tau_eq, s, ts, state) -> tau`` with ``g`` a dict of per-joint
        gain arrays and ``state`` a dict it may keep between calls.
    python_init : callable, optional
        ``python_init(g, ts, method) -> state`` for ``python_law``.
    design_report : callable, optional
        ``design_report(gains, ts, method) -> dict`` of named design checks (bound, value,
        ok) that the tuners add to their constraint reports.
    c_code : callable, optional
        ``c_code(method) -> dict`` of C99 pieces for ``exo-gym export --target c``
        (:mod:`exo_gym.export.c`), for filter discretisation ``method`` (``"zoh"``/``"euler"``):
        ``doc`` (comment lines: the equations), ``gains`` (``{gain: comment}``), ``state`` and
        ``derived`` (struct member declarations: the law's own state, zeroed by ``reset``, and
        data ``prepare`` computes from the gains), ``prepare``, ``reset`` and ``law`` (statements;
        ``law`` sees ``c``, ``q``, ``dq``, ``rd`` (rows q_d, dq_d, ddq_d) and writes ``tau``),
        ``helpers`` (static functions), ``inputs`` (lines of struct member declarations: what the
        device writes into ``c->in`` besides q and dq, a motor encoder say) and ``init`` (statements
        of ``exo_ctrl_init`` that set them).  Without it the controller does not export to C.
    description, reference : str
        One line on what it is, and the source it follows.
    """

    name: str
    label: str
    colour: str
    gains: type
    bounds: dict
    law: Callable
    prepare: Callable = no_prepare
    init: Callable = no_init
    state_width: int = 0
    default_free: tuple = ()
    check: Callable | None = None
    adjust_bounds: Callable | None = None
    python_law: Callable | None = None
    python_init: Callable | None = None
    design_report: Callable | None = None
    c_code: Callable | None = None
    description: str = ""
    reference: str = ""
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        self._check_functions()
        if not (isinstance(self.gains, type) and issubclass(self.gains, Gains)):
            raise ValueError(f"controller {self.name}: gains must be a Gains dataclass")
        names = self.gains.gain_names()
        if not names or len(names) > NGAIN:
            raise ValueError(f"controller {self.name}: 1 to {NGAIN} gains, got {len(names)}")
        missing = [n for n in names if n not in self.bounds]
        if missing:
            raise ValueError(f"controller {self.name}: no bounds for gain(s) {missing}")
        for n, (lo, hi) in self.bounds.items():
            if not 0 < lo < hi:
                raise ValueError(f"controller {self.name}: bounds[{n}] must satisfy 0 < low < high")
        if not 0 <= self.state_width <= NCTRL_STATE:
            raise ValueError(f"controller {self.name}: state_width must be in [0, {NCTRL_STATE}]")
        for n in self.default_free:
            if n not in names:
                raise ValueError(f"controller {self.name}: default_free names unknown gain {n!r}")
        if self.gains.controller != self.name:
            raise ValueError(f"controller {self.name}: its gains class says controller "
                             f"{self.gains.controller!r}")

    def _check_functions(self) -> None:
        """``law``, ``prepare``, ``init``: numba functions (``@njit``: the kernel compiles them in);
        the optional hooks: None or callables."""
        from numba.core.dispatcher import Dispatcher

        for n in ("law", "prepare", "init"):
            f = getattr(self, n)
            if not isinstance(f, Dispatcher):
                raise ValueError(f"controller {self.name}: {n} must be a numba function (@njit), "
                                 f"got {type(f).__name__}")
        for n in ("check", "adjust_bounds", "python_law", "python_init", "design_report", "c_code"):
            f = getattr(self, n)
            if f is not None and not callable(f):
                raise ValueError(f"controller {self.name}: {n} must be None or a callable, "
                                 f"got {type(f).__name__}")

    @property
    def gain_names(self) -> tuple[str, ...]:
        return self.gains.gain_names()

    def table3(self) -> Gains:
        """The reference (default) gains."""
        return self.gains()

    def validate(self, gains: Gains, ts: float, method: str = "zoh") -> None:
        """Raise ``ValueError`` if ``gains`` is not a valid design at control period ``ts``."""
        if self.check is not None:
            self.check(gains, ts, method)


_REGISTRY: dict[str, ControllerSpec] = {}


def register_controller(spec: ControllerSpec, *, replace: bool = False) -> ControllerSpec:
    """Add ``spec`` to the registry (``replace=True`` to redefine a name)."""
    if spec.name in _REGISTRY and not replace and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"controller {spec.name!r} is already registered (pass replace=True)")
    _REGISTRY[spec.name] = spec
    return spec


def _discover() -> None:
    """Load the installed plug-ins (entry points) once, before the first answer about names
    (:func:`exo_gym.control.plugins.discover`)."""
    from exo_gym.control import plugins

    plugins.discover()


def get_controller(name: str) -> ControllerSpec:
    """The spec registered as ``name`` (built-in, registered in this process, or a plug-in)."""
    if name not in _REGISTRY:
        _discover()
    if name not in _REGISTRY:
        raise ValueError(f"controller must be one of {list(_REGISTRY)}, got {name!r} (a plug-in's "
                         "controller: exo-gym --plugin FILE.py, or install its package)")
    return _REGISTRY[name]


def controller_names() -> tuple[str, ...]:
    """Registered controllers, the built-in ones first."""
    _discover()
    return tuple(_REGISTRY)


class _Names:
    """Live view of the registry's names (``name in CONTROLLERS``, ``list(CONTROLLERS)``)."""

    def __iter__(self):
        return iter(controller_names())

    def __contains__(self, name) -> bool:
        return name in controller_names()

    def __len__(self) -> int:
        return len(controller_names())

    def __repr__(self) -> str:
        return repr(list(controller_names()))


CONTROLLERS = _Names()
def table3(controller: str) -> Gains:
    """The paper's Table 3 gains (a controller's default gains)."""
    return get_controller(controller).table3()


def make_gains(controller: str, gains=None, **overrides) -> Gains:
    """Gains for ``controller`` from a gains object, a dict, a result file or the defaults.

    ``overrides`` replace single gains (``None`` values are ignored).
    """
    cls = get_controller(controller).gains
    if gains is None:
        g = cls()
    elif isinstance(gains, Gains):
        if not isinstance(gains, cls):
            raise ValueError(f"gains are for {gains.controller}, not {controller}")
        g = gains
    elif isinstance(gains, (str, Path)):
        g = load_gains_file(gains, controller)
    elif isinstance(gains, dict):
        valid = {f.name for f in fields(cls)}
        unknown = set(gains) - valid
        if unknown:
            raise ValueError(f"unknown gain(s) {sorted(unknown)} for {controller}; valid: {sorted(valid)}")
        g = cls(**gains)
    else:
        raise ValueError(f"gains must be a gains object, a dict or a file path, got {type(gains).__name__}")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return g.replace(**overrides) if overrides else g


def load_gains_file(path, controller: str | None = None) -> Gains:
    """Read gains from a JSON file: a tuning result (key ``gains``) or a plain dict."""
    data = read_gains_json(path)
    settings = data.get("settings", {})
    file_ctrl = data.get("controller") or (settings.get("controller") if isinstance(settings, dict) else None)
    ctrl = controller or file_ctrl
    if ctrl is None:
        raise ValueError(f"gains file {path} does not say which controller it is for")
    if file_ctrl is not None and controller is not None and file_ctrl != controller:
        raise ValueError(f"gains file {path} is for controller {file_ctrl}, not {controller}")
    if "gains" in data:
        gains = data["gains"]
        if not isinstance(gains, dict):
            raise ValueError(f"gains file {path}: 'gains' must be an object, got {type(gains).__name__}")
    else:                                  # a plain dict: gain names plus the controller's name
        gains = {k: v for k, v in data.items() if k not in _PLAIN_KEYS}
    if not gains:
        raise ValueError(f"gains file {path} holds no gains (expected keys such as "
                         f"{', '.join(get_controller(ctrl).gain_names)})")
    valid = set(get_controller(ctrl).gain_names)
    unknown = sorted(set(gains) - valid)
    if unknown:
        raise ValueError(f"gains file {path}: unknown gain(s) {unknown} for {ctrl} "
                         f"(its gains: {', '.join(sorted(valid))})")
    try:
        return make_gains(ctrl, gains)
    except ValueError as exc:            # a gain that is no number, out of its range: name the file
        raise ValueError(f"gains file {path}: {exc}") from None


_PLAIN_KEYS = frozenset({"controller", "settings"})


def method_code(method: str) -> int:
    if method not in METHODS:
        raise ValueError(f"irc_method must be one of {list(METHODS)}, got {method!r}")
    return METHODS[method]


def defaults_label(controller: str) -> str:
    """What reports call the controller's default gains: "Table 3" for the paper's three (its
    Table 3 lists them), "default" for every other controller (built-in or a plug-in)."""
    get_controller(controller)
    return "Table 3" if controller in PAPER_CONTROLLERS else "default"


def label(controller: str) -> str:
    """The controller's name in tables and figures."""
    return get_controller(controller).label


def colour(controller: str) -> str:
    """The controller's colour in figures."""
    return get_controller(controller).colour


def all_gain_names() -> tuple[str, ...]:
    """Every registered controller's gain names, in registration order, each once."""
    out: list[str] = []
    for c in controller_names():
        out += [n for n in get_controller(c).gain_names if n not in out]
    return tuple(out)
