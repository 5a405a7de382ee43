"""The public names of DESIGN.md exist and every lazily exported name resolves."""

from __future__ import annotations

import gymnasium

import controllers
import fcra_sim


def test_every_lazy_name_resolves():
    for name in (*fcra_sim._LAZY, *fcra_sim._SUBMODULES):
        assert getattr(fcra_sim, name) is not None, name
    for name in controllers._LAZY:
        assert getattr(controllers, name) is not None, name


def test_design_public_api():
    assert callable(fcra_sim.ArmConfig.ideal)
    assert callable(fcra_sim.build_model)
    for name in ("load", "load_all"):
        assert callable(getattr(fcra_sim.datasets, name))
    assert callable(controllers.MLPModel.load)
    assert "FCRA-v0" in gymnasium.registry
    assert fcra_sim.hardware.TwinOnBus is not None
