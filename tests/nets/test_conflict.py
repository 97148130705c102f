"""The policy's optional timing columns (``jaxnav.nets.conflict``) against hand-computed values,
and a policy that reads them."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import nets
from jaxnav.nets import conflict as C
from jaxnav.sim import layout as L

R, CX, CY = L.ARC_RADIUS, *L.ARC_CENTRE


def _obs(rows):
    """``[A, 7]`` from ``(x, y, vx, vy, kind)`` rows, kind ``"v"`` vehicle, ``"p"`` pedestrian,
    ``None`` an empty slot; row 0 the ego."""
    out = np.zeros((len(rows), 7), np.float32)
    for i, (x, y, vx, vy, kind) in enumerate(rows):
        if kind is not None:
            out[i] = (x, y, vx, vy, kind != "p", kind == "p", 1.0)
    return jnp.asarray(out)


def test_ego_path_coordinate_on_the_stem_the_arc_and_after_it():
    s = lambda x, y: float(C.ego_path_s(jnp.float32(x), jnp.float32(y)))
    assert s(1.75, -7.0) == pytest.approx(-3.5)
    assert s(1.75, CY) == pytest.approx(0.0, abs=1e-6)
    a = math.pi / 4
    assert s(CX + R * math.cos(a), CY + R * math.sin(a)) == pytest.approx(R * a, rel=1e-5)
    assert s(-8.0, 1.75) == pytest.approx(L.ARC_LENGTH + 4.5, rel=1e-6)
    # the conflict points: the east-bound lane at the arc's start, the other two where the arc
    # crosses the road's centre lines (x = 0.41 at y = 0, y = 0.41 at x = 0)
    assert C.WEST_X == pytest.approx(-3.5 + math.sqrt(5.25 ** 2 - 3.5 ** 2))
    assert C.SOUTH_Y == pytest.approx(C.WEST_X)
    assert s(C.WEST_X, 0.0) == pytest.approx(C.EGO_S["west"], rel=1e-5)
    assert s(0.0, C.SOUTH_Y) == pytest.approx(C.EGO_S["south"], rel=1e-5)


def test_each_vehicle_row_by_hand():
    ego = (1.75, -7.0, 0.0, 0.0, "v")                      # at its stop line: path coordinate -3.5
    rows = [ego,
            (-20.0, -1.75, 10.0, 0.0, "v"),                # east-bound, 21.75 m at 10 m/s
            (C.WEST_X + 30.0, 1.75, -5.0, 0.0, "v"),       # west-bound, 30 m at 5 m/s
            (-1.75, C.SOUTH_Y + 20.0, 0.0, -10.0, "v"),    # south-bound, 20 m at 10 m/s
            (-1.75, 9.25, 0.0, 0.0, "v"),                  # south-bound, stopped at its line
            (10.0, -1.75, 8.0, 0.0, "v"),                  # east-bound, 8.25 m past
            (-1.75, 1.75, 0.1, -6.0, "v"),                 # in the box, moving south
            (-1.75, 1.75, -6.0, 0.1, "v"),                 # in the box, moving west
            (-0.85, -1.75, 0.0, 0.02, "v"),                # in the box, stopped in the east-bound lane
            (0.0, -5.0, 1.2, 0.0, "p"),                    # a pedestrian
            (0.0, 0.0, 0.0, 0.0, None)]                    # an empty slot
    got = np.asarray(C.conflict_features(_obs(rows)))
    assert got.shape == (len(rows), C.NUM_CONFLICT_FEATURES)
    d_e = {k: v + 3.5 for k, v in C.EGO_S.items()}
    want = [(0.0, 0.0, 0.0),
            (21.75, 2.175, d_e["east"]),
            (30.0, 6.0, d_e["west"]),
            (20.0, 2.0, d_e["south"]),
            (9.25 - C.SOUTH_Y, C.T_MAX, d_e["south"]),     # 17.7 s at the 0.5 m/s floor, clipped
            (-8.25, -8.25 / 8.0, d_e["east"]),
            (1.75 - C.SOUTH_Y, (1.75 - C.SOUTH_Y) / 6.0, d_e["south"]),
            (-1.75 - C.WEST_X, (-1.75 - C.WEST_X) / 6.0, d_e["west"]),
            (2.6, 2.6 / C.V_MIN, d_e["east"]),
            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]
    scale = np.array([C.D_VEHICLE_SCALE, C.T_SCALE, C.D_EGO_SCALE])
    np.testing.assert_allclose(got * scale, np.array(want), rtol=1e-5, atol=1e-5)
    assert d_e["west"] == pytest.approx(3.5 + R * math.asin(2 / 3))
    # a vehicle long past its point reads T_PAST at most
    far = np.asarray(C.conflict_features(_obs([ego, (40.0, -1.75, 2.0, 0.0, "v")])))
    assert far[1, 1] * C.T_SCALE == pytest.approx(-C.T_PAST)


def test_a_policy_reading_the_columns_sees_the_timing():
    """Both archs: each row is 3 columns wider; with the attention's weights on every other
    column zeroed, a change of a vehicle's speed alone still moves the logits (through t_v)."""
    obs = _obs([(1.75, -7.0, 0.0, 0.0, "v"), (-20.0, -1.75, 10.0, 0.0, "v"), (0.0, -5.0, 1.2, 0.0, "p")])
    carry, reset = nets.Policy(hidden=8).initial_carry(), jnp.bool_(True)
    for arch, first, width in (("ego_attention", ("attention", "row_in"), nets.ATTENTION_ROW_FEATURES + 3),
                               ("flat", ("lstm", "ii"), 3 * (nets.POLICY_ROW_FEATURES + 3))):
        pol = nets.Policy(hidden=8, arch=arch, conflict_inputs=True)
        params = pol.init(jax.random.PRNGKey(0), carry, obs, reset)
        layer = params["params"]["actor"][first[0]][first[1]]
        assert layer["kernel"].shape[0] == width, (arch, layer["kernel"].shape)
    pol = nets.Policy(hidden=8, arch="ego_attention", conflict_inputs=True)
    params = pol.init(jax.random.PRNGKey(0), carry, obs, reset)
    row_in = params["params"]["actor"]["attention"]["row_in"]
    row_in["kernel"] = row_in["kernel"].at[:nets.ATTENTION_ROW_FEATURES].set(0.0)
    logits = lambda o: np.asarray(pol.apply(params, carry, o, reset)[1])
    assert not np.allclose(logits(obs), logits(obs.at[1, 2].set(4.0)))
    assert np.allclose(logits(obs), logits(obs.at[1, 3].set(0.05)))      # vy: not an east-bound timing


def test_the_config_switch_builds_the_policy_with_the_columns():
    from jaxnav.learn.variants import build_networks
    from tests.learn.conftest import tiny

    assert build_networks(tiny(conflict_inputs=True)).policy.conflict_inputs
    assert not build_networks(tiny()).policy.conflict_inputs
