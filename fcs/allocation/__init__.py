"""Control allocation: the one active-set WLS solver, the built-in allocators and the registry's factory.

Public API (docs/allocators.md): ``make_allocator(name, vehicle, fcs_settings) -> Allocator`` builds any registered
allocator (built-in or plug-in, :mod:`plumbing.methods`) outside a flight as inside one; with
``fcs.config.load_vehicle(path)`` and ``fcs.config.load_fcs(path)`` that is all a script needs. A plug-in
subclasses :class:`Allocator` and implements :meth:`Allocator.propose`. Every allocator returns an
:class:`AllocationResult` (docs/architecture.md §3).
"""

from __future__ import annotations

from fcs.allocation.base import AllocationResult, Allocator, Proposal, Sample
from fcs.allocation import kernels
from fcs.allocation.wls import warm_up
from fcs.config import FcsConfig, VehicleConfig
from plumbing.methods import METHOD_NAMES, REGISTRY

__all__ = ["AllocationResult", "Allocator", "AllocatorError", "Proposal", "Sample", "make_allocator"]


class AllocatorError(ValueError):
    """An allocator cannot be built: unknown name, its entry point fails to import, or its factory fails or
    returns no :class:`Allocator`. The message is one line naming the method, its distribution and the reason."""


def make_allocator(name: str, vehicle: VehicleConfig, fcs_settings: FcsConfig) -> Allocator:
    """Build the registered allocator ``name`` for ``vehicle`` (public API, docs/allocators.md).

    Parameters
    ----------
    name
        A registered method name (:data:`plumbing.methods.METHOD_NAMES`; may differ from
        ``fcs_settings.allocation.method``).
    vehicle
        The onboard vehicle model (``fcs.config.load_vehicle``).
    fcs_settings
        ``control_period_s`` and the ``[allocation]`` settings (``fcs.config.load_fcs``).

    Raises
    ------
    AllocatorError
        (a ``ValueError``) for an unknown name, an entry point that fails to import, or a factory that raises or
        returns something that is not an :class:`Allocator`; the message names the distribution and the reason.

    The entry point is loaded here (a plug-in is imported only now, in the FCS). Building an allocator loads the
    allocation kernels (:func:`fcs.allocation.kernels.warm_up`) and, unless it has no solver (``solver_space``
    ``"none"``), the solver's compiled kernel (:func:`fcs.allocation.wls.warm_up`), so that it happens here, before
    a flight, and never in a control step.
    """
    method = REGISTRY.get(name)
    if method is None:
        refused = [line for line in REGISTRY.refused if line.split(" ", 1)[0].strip("':") == name]
        detail = f"; refused: {refused[0]}" if refused else ""
        raise AllocatorError(f"unknown allocation method {name!r} (expected one of {', '.join(METHOD_NAMES)}){detail}")
    where = f"allocator {name} ({method.source}, {method.target})"
    try:
        factory = _load(method.target)
    except Exception as exc:  # a plug-in's import may raise anything: reported in one line
        raise AllocatorError(f"{where}: import failed: {type(exc).__name__}: {_one_line(exc)}") from exc
    kernels.warm_up()
    try:
        allocator = factory(vehicle, fcs_settings)
    except Exception as exc:
        raise AllocatorError(f"{where}: build failed: {type(exc).__name__}: {_one_line(exc)}") from exc
    if not isinstance(allocator, Allocator):
        raise AllocatorError(f"{where}: build failed: the factory returned {type(allocator).__name__}, "
                             "not an fcs.allocation.Allocator")
    if (problem := allocator.own_state_problem(vehicle)) is not None:
        raise AllocatorError(f"{where}: build failed: fcs.allocation.Allocator's own state is not as its __init__ "
                             f"left it ({problem}): call super().__init__ and give a plug-in's attributes names of "
                             f"its own (docs/allocators.md)")
    allocator.method = name
    if allocator.solver_space != "none":
        warm_up()
    return allocator


def _load(target: str):
    """The object an entry point's ``module:attribute`` names (what ``EntryPoint.load`` does)."""
    from importlib import import_module

    module_name, _, attribute = target.partition(":")
    obj = import_module(module_name.strip())
    for part in attribute.strip().split(".") if attribute.strip() else ():
        obj = getattr(obj, part)
    return obj


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."
