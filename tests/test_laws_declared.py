"""The laws' declarations against what they describe: the named scalars against the designs'
``packed()`` built from known settings, the L1 scenario keys against ``L1Settings``' fields, and
the scenario's refusal of one controller kind's keys under another."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from adaptive_ies.control.concurrent import ConcurrentSettings
from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.exceptions import ScenarioError
from adaptive_ies.laws import concurrent as cl_law
from adaptive_ies.laws import l1 as l1_law
from adaptive_ies.laws.base import offsets
from adaptive_ies.studies.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _doc(name: str) -> dict:
    return tomllib.loads((EXAMPLES / f"{name}.toml").read_text(encoding="utf-8"))


def test_l1_scalars_are_where_the_design_packs_them():
    """Each name of laws.l1.SCALARS reads the setting of that name from L1Design.packed()."""
    doc = _doc("l1_book")
    doc["controller"].update(gamma=123.0, theta_max=7.5, sigma_max=0.25, eps=0.3, zeta=0.9, filter_order=2,
                             law="piecewise", sample_period=0.01)
    design = parse_scenario(doc, EXAMPLES).controller.l1
    d = {"n": 2, "m": 1, "order": 2}
    packed = design.packed()
    at = offsets(l1_law.CONSTANTS, d)
    assert at["size"] == packed.size
    want = {"gain": 123.0, "theta_max": 7.5, "sigma_max": 0.25, "eps": 0.3, "zeta": 0.9, "law": 1.0}
    for name, value in want.items():
        assert packed[at["scalars"] + l1_law.SCALARS.index(name)] == value, name
    assert packed[at["input"]] == 0.0  # predictor_input = "command" by default
    np.testing.assert_array_equal(packed[at["omega"]:at["omega"] + 1], [160.0])


def test_concurrent_scalars_are_where_the_design_packs_them():
    """Each name of laws.concurrent.SCALARS reads the setting of that name from ConcurrentLaw.packed()."""
    doc = _doc("wing_rock")
    doc["controller"]["concurrent"].update(gain=2.5, record_threshold=0.125, rank_rtol=1e-6)
    law = parse_scenario(doc, EXAMPLES).controller.concurrent
    packed = law.packed()
    for name, value in {"gain": 2.5, "record_threshold": 0.125, "rank_rtol": 1e-6}.items():
        assert packed[cl_law.SCALARS.index(name)] == value, name


def test_l1_scenario_keys_set_l1_settings_fields():
    """Every key of kind = "l1" names a field of L1Settings, and every field but the basis has a key."""
    fields = {f.name for f in dataclasses.fields(L1Settings)}
    targets = {field for _, field in l1_law.SCENARIO_KEYS.values()}
    assert targets <= fields
    assert fields - targets <= {"basis"}


def test_concurrent_table_keys_are_concurrent_settings_fields():
    """The keys of [controller.concurrent] that concurrent learning declares are exactly
    ConcurrentSettings' fields, each typed as the field's default is (int or float)."""
    fields = {f.name: f.default for f in dataclasses.fields(ConcurrentSettings)}
    assert set(cl_law.OPTION_KEYS) == set(fields)
    for key, kind in cl_law.OPTION_KEYS.items():
        assert kind == ("int" if type(fields[key]) is int else "number"), key


def test_the_concurrent_table_is_parsed_and_refused_by_its_declaration():
    doc = _doc("wing_rock")
    doc["controller"]["concurrent"] = {"stack_size": 12, "window": 7, "gain": 3, "record_threshold": 0.5}
    s = parse_scenario(doc, EXAMPLES).controller.concurrent.settings
    assert (s.stack_size, s.window, s.gain, s.record_threshold) == (12, 7, 3.0, 0.5)
    doc["controller"]["concurrent"] = {"stack": 12}
    with pytest.raises(ScenarioError, match=r"controller\.concurrent\.stack: unknown key; allowed keys: stack_size, "):
        parse_scenario(doc, EXAMPLES)
    doc["controller"]["concurrent"] = {"window": 7.5}
    with pytest.raises(ScenarioError, match=r"controller\.concurrent\.window: expected an integer, got 7\.5"):
        parse_scenario(doc, EXAMPLES)
    doc["controller"]["concurrent"] = {"gain": True}
    with pytest.raises(ScenarioError, match=r"controller\.concurrent\.gain: expected a number, got True"):
        parse_scenario(doc, EXAMPLES)


def test_a_kind_refuses_the_other_kinds_keys():
    doc = _doc("l1_book")
    doc["controller"]["sigma"] = 0.1
    with pytest.raises(ScenarioError, match=r"controller\.sigma: is a key of kind = 'mrac'"):
        parse_scenario(doc, EXAMPLES)
    doc = _doc("scalar_mrac")
    doc["controller"]["bandwidth"] = 10.0
    with pytest.raises(ScenarioError, match=r"controller\.bandwidth: is a key of kind = 'l1'"):
        parse_scenario(doc, EXAMPLES)
    doc["controller"].pop("bandwidth")
    doc["controller"]["kind"] = "pid"
    with pytest.raises(ScenarioError, match=r"expected 'lqr', 'mrac' or 'l1', got 'pid'"):
        parse_scenario(doc, EXAMPLES)


def test_the_shipped_l1_example_still_parses_to_its_settings():
    sc = load_scenario(EXAMPLES / "l1_book.toml")
    s = sc.controller.l1.settings
    assert (s.gain, s.theta_max, s.eps) == (1e4, 10.0, 0.1)
