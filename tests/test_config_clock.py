import msgspec
import pytest

from albatross.clock import SimClock, WallClock
from albatross.config import ConfigError, decode_toml


class Inner(msgspec.Struct, forbid_unknown_fields=True):
    gain: float = 1.0


class Outer(msgspec.Struct, forbid_unknown_fields=True):
    name: str
    inner: Inner = msgspec.field(default_factory=Inner)


def test_decode_valid():
    cfg = decode_toml('name = "fw1"\n[inner]\ngain = 2.5\n', Outer)
    assert cfg.name == "fw1" and cfg.inner.gain == 2.5


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match="gian"):
        decode_toml('name = "x"\n[inner]\ngian = 2.5\n', Outer, "v.toml")


def test_wrong_type_names_key():
    with pytest.raises(ConfigError, match="inner.gain"):
        decode_toml('name = "x"\n[inner]\ngain = "fast"\n', Outer, "v.toml")


def test_sim_clock_monotonic():
    c = SimClock()
    c.advance(0.5)
    c.set(1.0)
    assert c.now() == 1.0
    with pytest.raises(ValueError):
        c.set(0.2)


def test_wall_clock_moves():
    c = WallClock()
    t = c.now()
    c.sleep_until(t + 0.01)
    assert c.now() >= t + 0.01


def test_shipped_vehicle_flies_the_default_scenarios_turns_and_refuses_steeper():
    from albatross.scenario import default_scenario
    from companion.vehicle import load_vehicle_config

    v = load_vehicle_config()
    bank = default_scenario().fixed_wing.bank_limit_deg
    v.check_planned_bank(bank, "scenario")  # the shipped pair is consistent
    with pytest.raises(ConfigError, match="fixed_wing.bank_limit_deg.*lateral.bank_limit_deg"):
        v.check_planned_bank(v.lateral.bank_limit_deg + 1, "scenario")
    # the turn lead: the configured time at the speed, at most half the radius
    assert v.turn_lead(25.0, 76.0) == pytest.approx(min(v.path.turn_lead_s * 25.0, 38.0))
    assert v.turn_lead(25.0, 10.0) == 5.0
