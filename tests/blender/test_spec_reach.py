"""The spec's reach check (issue 12, item 3): a holder beyond two arm lengths is accepted when
the mid level's gait can fly there (gait "auto" or "ricochetal"), up to the ballistic reach
(physics.ricochet.ballistic_reach_m); beyond it, or without a flight gait, a one-line error
names the holder and the reach."""
import re

import pytest


def _spec(holders, controller):
    return {"holders": holders, "controller": controller}


def test_flight_gait_accepts_a_far_holder_and_refuses_beyond_the_ballistic_reach(mods):
    reach = mods.physics.ricochet.ballistic_reach_m(mods.physics.PrimateParams())
    spec = mods.spec.parse_spec(_spec([[0.0, 0.0], [1.7, 0.0]], {"type": "mid", "gait": "auto"}))
    assert spec.holders.positions_m[1] == (1.7, 0.0) and spec.mid["gait"] == "auto"
    spec = mods.spec.parse_spec(_spec([[0.0, 0.0], [1.9, 0.1]], {"type": "mid-low", "gait": "ricochetal"}))
    assert spec.controller == "mid-low"
    far = reach + 0.05
    with pytest.raises(mods.spec.SpecError, match=re.escape(
            f"spec.holders[1]: {far:.3f} m from holders[0], beyond the primate's ballistic reach "
            f"of {reach:.3f} m")):
        mods.spec.parse_spec(_spec([[0.0, 0.0], [far, 0.0]], {"type": "mid", "gait": "auto"}))


def test_contact_gait_still_refuses_beyond_two_arm_lengths_and_names_the_flight_reach(mods):
    reach = mods.physics.ricochet.ballistic_reach_m(mods.physics.PrimateParams())
    for controller in ({"type": "mid"}, {"type": "mid", "gait": "pumping"}, {"type": "free"}):
        with pytest.raises(mods.spec.SpecError, match=re.escape(
                "spec.holders[1]: 1.700 m from holders[0], beyond the primate's reach of 1.200 m "
                f"(2 x arm_length_m); a mid-level gait with flight (gait \"auto\" or \"ricochetal\") "
                f"reaches {reach:.3f} m")):
            mods.spec.parse_spec(_spec([[0.0, 0.0], [1.7, 0.0]], controller))
