"""The contract every registered controller keeps (parametrised over controllers.names()).

Installed plugins are registered names, so they are in; a law named ``module:Class`` is
added with ``DRILLBENCH_CONTRACT_LAWS=module:Class[,…]`` (docs/howto/controller.md).
"""

from __future__ import annotations

import math
import os
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import controllers
from bench.errors import ConfigError, InputError
from controllers.base import Measurement
from tests.controllers.helpers import scenario_context

EXTRA = [n.strip() for n in os.environ.get("DRILLBENCH_CONTRACT_LAWS", "").split(",") if n.strip()]
NAMES = controllers.names() + [n for n in EXTRA if n not in controllers.names()]
CONTEXT = scenario_context("paper-b")  # friction, two sections: every feature is live
LIMIT = CONTEXT.torque_limit_nm

# (name, params) pairs: every controller as configured by default, and with the
# switching-mode disturbance rejection; and ZTorque's wave prediction and MID's wave
# absorption (which need it here)
VARIANTS = (
    [(n, {}) for n in NAMES]
    + [(n, {"disturbance_rejection": True}) for n in NAMES]
    + [("ztorque_ff", {"wave_prediction": True, "disturbance_rejection": True})]
    + [("mid", {"wave_absorption": True, "disturbance_rejection": True})]
)  # fmt: skip
IDS = [
    n
    + ("+DR" if p.get("disturbance_rejection") else "")
    + ("+WP" if p.get("wave_prediction") else "")
    + ("+WA" if p.get("wave_absorption") else "")
    for n, p in VARIANTS
]


def make(name, params=None):
    return controllers.create(name, dict(params or {}), CONTEXT)


def full_measurement(omega_td=1.0, tau=1000.0, motor=1000.0, omega_dh=1.0, d=500.0):
    return Measurement(omega_td, tau, motor, omega_dh, d)


measurements = st.lists(
    st.tuples(
        st.floats(-40, 40),  # ω_TD, rad/s
        st.floats(-4e4, 4e4),  # pipe torque, N·m
        st.floats(-3e4, 3e4),  # motor torque, N·m
        st.floats(-40, 40),  # ω_DH, rad/s
        st.floats(-3e4, 3e4),  # d, N·m
    ),
    min_size=1,
    max_size=60,
)


@pytest.mark.parametrize("name", NAMES)
def test_unknown_parameter_is_a_config_error_naming_it(name):
    with pytest.raises(ConfigError, match="no_such_gain_nms"):
        controllers.create(name, {"no_such_gain_nms": 1.0}, CONTEXT)


@pytest.mark.parametrize("name", NAMES)
def test_wrong_type_is_a_config_error(name):
    with pytest.raises(ConfigError, match="disturbance_rejection"):
        controllers.create(name, {"disturbance_rejection": "yes"}, CONTEXT)


@pytest.mark.parametrize(("name", "params"), VARIANTS, ids=IDS)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(samples=measurements, start=st.sampled_from([0.0, 19.0, 22.0, 61.0]))
def test_torque_limit_and_finiteness_for_any_finite_input(name, params, samples, start):
    ctrl = make(name, params)
    period = CONTEXT.period_s
    for k, values in enumerate(samples):
        u = ctrl.step(Measurement(*values), start + k * period)
        assert math.isfinite(u)
        assert abs(u) <= LIMIT
        assert all(math.isfinite(v) for v in ctrl.internals().values()), ctrl.internals()


@pytest.mark.parametrize(("name", "params"), VARIANTS, ids=IDS)
def test_non_finite_input_is_a_clear_input_error(name, params):
    ctrl = make(name, params)
    ctrl.step(full_measurement(), 0.0)
    required = sorted(ctrl.requires)
    for short in required:
        field = Measurement._FIELDS[short]
        values = {f: getattr(full_measurement(), f) for f in Measurement._FIELDS.values()}
        values[field] = math.nan
        with pytest.raises(InputError, match=field):
            make(name, params).step(Measurement(**values), 0.0)
    with pytest.raises(InputError, match="finite"):
        ctrl.step(full_measurement(), math.inf)
    with pytest.raises(InputError, match="increase"):
        ctrl.step(full_measurement(), 0.0)  # not after the 0.0 already taken


@pytest.mark.parametrize(("name", "params"), VARIANTS, ids=IDS)
def test_internals_are_a_read_only_mapping(name, params):
    ctrl = make(name, params)
    ctrl.step(full_measurement(), 25.0)
    terms = ctrl.internals()
    assert isinstance(terms, types.MappingProxyType)
    with pytest.raises(TypeError):
        terms["command_raw_nm"] = 0.0  # type: ignore[index]
    before = dict(terms)
    _ = ctrl.internals()  # reading does not change anything
    assert dict(ctrl.internals()) == before


@pytest.mark.parametrize(("name", "params"), VARIANTS, ids=IDS)
def test_two_fresh_instances_give_identical_commands(name, params):
    rng = np.random.default_rng(7)
    inputs = rng.uniform([-5, -2e4, -2e4, -5, 0], [15, 2e4, 2e4, 15, 2e4], size=(400, 5))
    runs = []
    for _ in range(2):
        ctrl = make(name, params)
        out = []
        for k, row in enumerate(inputs):
            out.append(ctrl.step(Measurement(*row), 18.0 + k * CONTEXT.period_s))
            out.extend(sorted(ctrl.internals().items()))
        runs.append(out)
    assert runs[0] == runs[1]


@pytest.mark.parametrize("name", NAMES)
def test_requirements_are_declared_measurement_names(name):
    for params in ({}, {"disturbance_rejection": True}):
        assert make(name, params).requires <= controllers.TRUTH
