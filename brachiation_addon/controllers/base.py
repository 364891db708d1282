"""The controller interface and its registry (in the spirit of dm_control's suite and Rigify's
rig types): every controller is one module that builds a :class:`Controller` and one line in
``controllers/__init__.py`` that registers it.

A controller declares:

* ``name`` (the spec's and the command line's ``--controller`` name, the sidebar enum's
  identifier), ``label``, ``description`` and ``number``, the enum value a .blend stores for
  it (never reuse or change a number: saved files refer to it);
* ``make_source(scene, rig, problem, step_times_s)``: the torque source for one run, either what
  ``physics.Simulator.run`` takes (None, a ``SampledTorque``, a callable controller) or an
  object with ``run_bake(problem, duration_s, sample_dt_s) -> Trajectory`` that runs itself;
* its settings: ``settings`` (dataclasses whose fields are the settings; the PropertyGroup at
  ``rig.brachiation.<name>`` is generated from them) or a ready ``property_group`` class;
* what it adds to a bake: ``writes_torque_keys`` (the source's ``curves`` become the rig's
  torque F-curves, with ``sample_labels`` and ``transitions`` for the state output and
  markers), ``summary(source)`` (fields for the bake's summary), ``report(rig, result)``
  (REPORT.json's section), ``results_lines(results)`` (the Results panel's lines) and
  ``message(summary)`` (the operator's closing line);
* ``resumable``: re-simulating from a baked frame is possible (open loop);
  ``background``: the sidebar runs it in a worker thread (the modal bake,
  :class:`..highlevel_job.HighLevelJob`): its source then has ``optimise(problem)`` (run in the
  thread, with ``progress`` and ``cancel`` set) besides ``run_bake``.

The combinations (the paper's M-L and H-L) are data: :data:`COMBINATIONS`.

While the extension is enabled, :func:`bind` has given every registered controller's settings
a pointer on the rig settings class; :func:`register` attaches a controller registered later
(a test's throw-away controller, another extension's) the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import bpy
from bpy.props import PointerProperty

from ..errors import BrachiationError
from ..propgen import property_group


def _nothing(*_args) -> Dict[str, object]:
    return {}


def _no_lines(_results) -> List[str]:
    return []


@dataclass
class Controller:
    name: str
    label: str
    description: str
    number: int
    make_source: Callable[..., Any]
    settings: Sequence[type] = ()
    property_group: Optional[type] = None
    descriptions: Dict[str, str] = field(default_factory=dict)
    #: The sidebar's settings rows: (heading, property names) per section; empty: every
    #: property of the settings group under one heading.
    settings_sections: Tuple[Tuple[str, Tuple[str, ...]], ...] = ()
    writes_torque_keys: bool = False
    resumable: bool = False
    background: bool = False
    summary: Callable[[Any], Dict[str, object]] = _nothing
    report: Optional[Callable[[Any, Any], Dict[str, object]]] = None
    results_lines: Callable[[Any], List[str]] = _no_lines
    message: Optional[Callable[[Dict[str, object]], str]] = None

    def __post_init__(self) -> None:
        if self.property_group is None and self.settings:
            title = "".join(w.capitalize() for w in self.name.replace("-", "_").split("_"))
            self.property_group = property_group(
                f"Brachiation{title}ControllerSettings",
                f"The {self.label} controller's settings (rig.brachiation.{self.name}).",
                self.settings, self.descriptions)


#: name -> Controller, in registration order (the sidebar's and the command line's order).
_REGISTRY: Dict[str, Controller] = {}

#: Combinations (paper: M-L, H-L): name -> the controllers baked one after the other.  The
#: headless command runs them (``--controller mid-low`` / ``high-low``); in the sidebar: bake Mid
#: (or High) level, edit the torque curves, bake Low level.
COMBINATIONS: Dict[str, Tuple[str, ...]] = {
    "mid-low": ("mid", "low"),
    "high-low": ("high", "low"),
    # issue 9: the edited stretch open loop, then the mid-level controller takes back over
    "mid-handback": ("mid", "handback"),
}

_owner: Optional[type] = None  # the PropertyGroup holding the settings pointers, while bound
_attached: List[str] = []


def register(controller: Controller) -> Controller:
    """Add ``controller`` to the registry (and, while the extension is enabled, its settings to
    every rig).  A name or enum number already taken is refused."""
    if controller.name in _REGISTRY or controller.name in COMBINATIONS:
        raise ValueError(f"controller name {controller.name!r} is already registered")
    if any(c.number == controller.number for c in _REGISTRY.values()):
        raise ValueError(f"controller number {controller.number} is already taken")
    _REGISTRY[controller.name] = controller
    _ENUM_CACHE.clear()
    if _owner is not None:
        _attach(controller)
    return controller


def unregister(name: str) -> None:
    """Remove the controller ``name`` (and its settings pointer)."""
    controller = _REGISTRY.pop(name)
    _ENUM_CACHE.clear()
    if _owner is not None and name in _attached:
        _detach(controller)


def get(name: str) -> Controller:
    """The registered controller ``name``; BrachiationError lists the known ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise BrachiationError(f"unknown controller {name!r}; available: "
                               f"{', '.join(_REGISTRY)}") from None


def names() -> Tuple[str, ...]:
    return tuple(_REGISTRY)


def controllers() -> Tuple[Controller, ...]:
    return tuple(_REGISTRY.values())


def choices() -> List[str]:
    """What ``--controller`` accepts: every controller, then every combination."""
    return list(_REGISTRY) + list(COMBINATIONS)


def stages(name: str) -> Tuple[str, ...]:
    """The controllers a name runs: ``("mid", "low")`` for ``mid-low``, ``("mid",)`` for mid."""
    if name in COMBINATIONS:
        return COMBINATIONS[name]
    return (get(name).name,)


# Blender keeps no reference to the strings an items callback returns: keep them here.
_ENUM_CACHE: List[Tuple[str, str, str, int]] = []


def enum_items(_self=None, _context=None) -> List[Tuple[str, str, str, int]]:
    """The sidebar's Controller enum items, one per registered controller."""
    if not _ENUM_CACHE:
        _ENUM_CACHE.extend((c.name, c.label, c.description, c.number) for c in _REGISTRY.values())
    return _ENUM_CACHE


def settings_sections(controller: Controller) -> Tuple[Tuple[str, Tuple[str, ...]], ...]:
    """The sidebar's (heading, property names) sections of ``controller``'s settings."""
    if controller.settings_sections or controller.property_group is None:
        return controller.settings_sections
    return (("Settings", tuple(controller.property_group.__annotations__)),)


def _attach(controller: Controller) -> None:
    group = controller.property_group
    if group is None:
        return
    bpy.utils.register_class(group)
    setattr(_owner, controller.name, PointerProperty(type=group))
    _attached.append(controller.name)


def _detach(controller: Controller) -> None:
    delattr(_owner, controller.name)
    _attached.remove(controller.name)
    bpy.utils.unregister_class(controller.property_group)


def bind(owner: type) -> None:
    """Give every registered controller's settings a pointer on ``owner`` (the registered rig
    settings class): ``rig.brachiation.<name>``.  Called when the extension is enabled."""
    global _owner
    _owner = owner
    for controller in _REGISTRY.values():
        _attach(controller)


def unbind() -> None:
    """Undo :func:`bind` (the extension is disabled)."""
    global _owner
    for name in list(reversed(_attached)):
        _detach(_REGISTRY[name])
    _owner = None
