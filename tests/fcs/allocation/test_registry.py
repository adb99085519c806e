"""The allocator registry in-process (docs/allocators.md): make_allocator's errors, the base class bounding any
plug-in's proposal, and the FCS's answer to a plug-in failing in flight (hold, fallback, ALLOCATOR_FAULT) or
failing to build on a CA_METHOD switch (refused, the value kept).

Test plug-ins live in a module written to a temporary directory put on this process's sys.path, registered by
replacing the registry ``fcs.allocation`` reads (monkeypatch: undone after each test)."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import fcs.allocation
from fcs.allocation import AllocatorError, make_allocator
from fcs.app import FlightControlApp
from fcs.config import load_fcs, load_vehicle
from fcs.faults import Fault
from fcs.setpoints import PitchSetpoint, VelocitySetpoint
from plumbing import methods
from plumbing.dialect import ParamValue
from plumbing.methods import RegisteredMethod, Registry, plugin_code
from tests.fcs.test_app import Loop

PLUGINS = '''
import numpy as np
from fcs.allocation import Allocator, Proposal, make_allocator


class _Ca2Inside(Allocator):
    FAIL_AT = 150

    def __init__(self, vehicle, fcs_settings):
        super().__init__(vehicle, fcs_settings)
        self._ca2 = make_allocator("ca2", vehicle, fcs_settings)
        self.calls = 0

    def propose(self, sample):
        self.calls += 1
        return self._ca2.propose(sample)


class NanAt(_Ca2Inside):
    def propose(self, sample):
        proposal = super().propose(sample)
        return proposal._replace(u=np.full_like(proposal.u, np.nan)) if self.calls >= self.FAIL_AT else proposal


class RaisesAt(_Ca2Inside):
    def propose(self, sample):
        proposal = super().propose(sample)
        if self.calls >= self.FAIL_AT:
            raise ZeroDivisionError("the plug-in divided by zero")
        return proposal


class Escapes(Allocator):
    solver_space = "none"

    def propose(self, sample):
        n = sample.u_model.size // 2
        u = np.concatenate([np.full(n, 1.0e4), np.full(n, -50.0)])  # far outside every bound
        return Proposal(u=u, iterations=0, converged=True, solver_working_set=np.zeros(2 * n, dtype=np.int8))


class OwnN(Escapes):
    def __init__(self, vehicle, fcs_settings):
        super().__init__(vehicle, fcs_settings)
        self._n = 0  # its own count, named like the base class's


class OwnStep(Escapes):
    def __init__(self, vehicle, fcs_settings):
        super().__init__(vehicle, fcs_settings)
        self._step = 0.1  # a scalar step size of its own


class NoInit(Escapes):
    def __init__(self, vehicle, fcs_settings):
        self.gain = 1.0  # Allocator.__init__ never called


def no_licence(vehicle, fcs_settings):
    raise RuntimeError("no licence for this vehicle")


def not_an_allocator(vehicle, fcs_settings):
    return object()
'''
TEST_PLUGINS = {"t_nan": "NanAt", "t_raises": "RaisesAt", "t_escapes": "Escapes", "t_no_licence": "no_licence",
                "t_not_allocator": "not_an_allocator", "t_missing": None, "t_own_n": "OwnN", "t_own_step": "OwnStep",
                "t_no_init": "NoInit"}


@pytest.fixture()
def registry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Registry:
    (tmp_path / "registry_test_plugins.py").write_text(PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "registry_test_plugins", raising=False)
    extra = tuple(
        RegisteredMethod(name, plugin_code(name), "a test plug-in",
                        f"registry_test_plugins:{attribute}" if attribute else "no_such_module_here:Nothing",
                        "test-plugins", "9.9", False)
        for name, attribute in TEST_PLUGINS.items())
    patched = Registry(methods.REGISTRY.methods + extra, ())
    monkeypatch.setattr(fcs.allocation, "REGISTRY", patched)
    for method in extra:  # the same dicts fcs.params reads (CA_METHOD codes)
        monkeypatch.setitem(methods.METHOD_CODES, method.name, method.code)
        monkeypatch.setitem(methods.METHOD_BY_CODE, method.code, method.name)
    return patched


@pytest.fixture(scope="module")
def paper():
    return load_vehicle("configs/vehicles/paper.toml"), load_fcs("configs/fcs.toml")


def test_make_allocator_builds_every_built_in_from_its_entry_point(paper) -> None:
    vehicle, settings = paper
    for method in methods.REGISTRY.methods:
        allocator = make_allocator(method.name, vehicle, settings)
        assert allocator.method == method.name and type(allocator).__module__ == method.target.split(":")[0]


@pytest.mark.parametrize("name,expected", [
    ("t_missing", "allocator t_missing (test-plugins 9.9, no_such_module_here:Nothing): import failed: "
                  "ModuleNotFoundError: No module named 'no_such_module_here'"),
    ("t_no_licence", "allocator t_no_licence (test-plugins 9.9, registry_test_plugins:no_licence): build failed: "
                     "RuntimeError: no licence for this vehicle"),
    ("t_not_allocator", "allocator t_not_allocator (test-plugins 9.9, registry_test_plugins:not_an_allocator): "
                        "build failed: the factory returned object, not an fcs.allocation.Allocator"),
    ("t_own_n", "allocator t_own_n (test-plugins 9.9, registry_test_plugins:OwnN): build failed: "
                "fcs.allocation.Allocator's own state is not as its __init__ left it (_n is 0 where the vehicle has 2 "
                "thrusters): call super().__init__ and give a plug-in's attributes names of its own"),
    ("t_own_step", "allocator t_own_step (test-plugins 9.9, registry_test_plugins:OwnStep): build failed: "
                   "fcs.allocation.Allocator's own state is not as its __init__ left it (_step is not this class's "
                   "4-vector (float))"),
    ("t_no_init", "allocator t_no_init (test-plugins 9.9, registry_test_plugins:NoInit): build failed: "
                  "fcs.allocation.Allocator's own state is not as its __init__ left it (_n is None where the vehicle "
                  "has 2 thrusters)"),
    ("nope", "unknown allocation method 'nope' (expected one of pinv, ca1, ca2, ca3"),
])
def test_an_allocator_that_cannot_be_built_is_one_line_naming_its_distribution(registry, paper, name: str,
                                                                              expected: str) -> None:
    with pytest.raises(AllocatorError) as err:
        make_allocator(name, *paper)
    assert str(err.value).startswith(expected) and "\n" not in str(err.value)


def test_a_plugin_cannot_bypass_the_limit_guarantee(registry, paper) -> None:
    vehicle, settings = paper
    allocator = make_allocator("t_escapes", vehicle, settings)
    allocator.reset(vehicle.hover_trim())
    previous = allocator.u_previous
    step = np.asarray(vehicle.rate_limit) * settings.control_period_s
    for _ in range(600):  # 6 s: the tilts' way down at their rate limit
        result = allocator.allocate(np.array([0.0, -60.0, 0.0]))
        u = np.asarray(result.u)
        assert result.projected and result.proposal_valid
        assert np.all(u >= np.asarray(vehicle.u_min) - 1e-9) and np.all(u <= np.asarray(vehicle.u_max) + 1e-9)
        assert np.all(np.abs(u - previous) <= step + 1e-9)
        previous = u.copy()
    n = vehicle.n_thrusters  # it ends where its proposal is clipped to: thrusts at the maximum, tilts at the minimum
    np.testing.assert_allclose(previous, np.concatenate([np.asarray(vehicle.u_max)[:n], np.asarray(vehicle.u_min)[n:]]))


@pytest.mark.parametrize("name,reason", [("t_nan", "t_nan proposed a non-finite or misshapen actuator vector"),
                                         ("t_raises", "t_raises raised ZeroDivisionError: the plug-in divided by zero")])
def test_a_plugin_failing_in_flight_holds_the_step_then_the_fallback_flies(registry, name: str, reason: str) -> None:
    loop = Loop(method=name)
    loop.app.submit(0.0, VelocitySetpoint(vx_m_per_s=4.0, vz_m_per_s=0.0))
    loop.app.submit(0.5, PitchSetpoint(theta_rad=math.radians(3.0)))
    loop.run(1.45)  # 145 steps: the plug-in's
    assert loop.app.method == name and not loop.app.faults.is_set(Fault.ALLOCATOR_FAULT)
    loop.run(0.1)  # its 150th proposal fails at step 149
    c = np.array(loop.commands)
    np.testing.assert_array_equal(c[149], c[148])  # that step holds the last command
    assert not np.array_equal(c[150], c[149])      # the fallback flies from the next step on
    assert loop.app.method == "ca2" and loop.app.faults.is_set(Fault.ALLOCATOR_FAULT)
    texts = [t for t in loop.texts if "ALLOCATOR_FAULT" in t]
    assert texts == [f"FAULT SET ALLOCATOR_FAULT (allocation): {reason} at step 149 (t=1.49 s): last command held, "
                     "fallback ca2"]
    assert loop.app.param_read("CA_METHOD", -1)[-1].value == 2.0  # the parameter says what flies
    loop.run(2.0)
    assert loop.max_rate_ratio() <= 1.0 + 1e-6
    c = np.array(loop.commands)
    assert np.all(c >= loop.vehicle.u_min - 1e-9) and np.all(c <= loop.vehicle.u_max + 1e-9)
    assert sum("ALLOCATOR_FAULT" in t for t in loop.texts) == 1  # said once


def test_the_fallback_is_the_settings_one(registry) -> None:
    loop = Loop(method="t_raises")
    config = dataclasses.replace(loop.config, allocation=dataclasses.replace(loop.config.allocation, fallback="pinv"))
    loop.app = FlightControlApp(loop.vehicle, config, method="t_raises", armed=True)
    loop.run(1.6)
    assert loop.app.method == "pinv" and "fallback pinv" in [t for t in loop.texts if "ALLOCATOR_FAULT" in t][0]


def test_a_switch_to_an_allocator_that_fails_to_build_is_refused(registry) -> None:
    loop = Loop(method="ca2")
    loop.run(0.5)
    before = loop.commands[-1]
    answer = loop.app.param_set("CA_METHOD", float(plugin_code("t_no_licence")))
    assert isinstance(answer[-1], ParamValue) and answer[-1].value == 2.0  # the value kept
    assert answer[0].text == ("PARAM_SET CA_METHOD refused: allocator t_no_licence (test-plugins 9.9, "
                              "registry_test_plugins:no_licence): build failed: RuntimeError: no licence for this "
                              "vehicle")
    assert loop.app.method == "ca2"
    loop.run(0.2)
    assert loop.max_rate_ratio() <= 1.0 + 1e-6 and np.all(np.isfinite(before))
