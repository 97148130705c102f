"""The world as a whole, without the ego: traffic flows at lane capacity and never freezes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim import layout as L
from jaxnav.sim import params as P

pytestmark = pytest.mark.slow   # 1000 worlds x 250 steps

B, T = 1000, 250


@pytest.fixture(scope="module")
def counterfactual_rollouts():
    env = jaxnav.make("four_way")
    out = {}
    for peds in (True, False):
        p = env.default_params.replace(ego=False, pedestrians=peds)

        def roll(key):
            _, st = env.reset(key, p)

            def body(st, k):
                _, st2, *_ = env.step(k, st, 0, p)
                moved = jnp.concatenate([jnp.abs(st2.vehicles.s - st.vehicles.s),
                                         jnp.abs(st2.pedestrians.p - st.pedestrians.p)])
                present = jnp.concatenate([st.vehicles.active & st2.vehicles.active,
                                           st.pedestrians.active & st2.pedestrians.active])
                crossed = st.vehicles.active & st2.vehicles.active & (st.vehicles.s < L.LANE_HALF) \
                    & (st2.vehicles.s >= L.LANE_HALF)
                frozen = present.any() & ~jnp.any(present & (moved > 1e-3))
                return st2, (frozen, crossed)

            return jax.lax.scan(body, st, jax.random.split(jax.random.fold_in(key, 1), T))[1]

        frozen, crossed = jax.jit(jax.vmap(roll))(jax.random.split(jax.random.key(11), B))
        out[peds] = (np.asarray(frozen), np.asarray(crossed), np.asarray(env._lanes_np["lane"]))
    return out


def _longest_run(x):
    """Longest stretch of consecutive True along the last axis, per row."""
    best = np.zeros(x.shape[0], int)
    cur = np.zeros(x.shape[0], int)
    for t in range(x.shape[-1]):
        cur = np.where(x[:, t], cur + 1, 0)
        best = np.maximum(best, cur)
    return best


@pytest.mark.parametrize("peds", [True, False])
def test_no_world_freezes_without_the_ego(counterfactual_rollouts, peds):
    frozen, _, _ = counterfactual_rollouts[peds]
    assert _longest_run(frozen).max() < 50          # never 5 s with every present agent standing


def test_horizontal_traffic_runs_near_lane_capacity(counterfactual_rollouts):
    _, crossed, lane = counterfactual_rollouts[False]
    seconds = B * T * L.DT
    for l in (0, 1):
        flow = crossed[..., lane == l].sum() / seconds            # vehicles per second past the centre
        v = float(P.DESIRED_SPEED_MEAN.mean())
        capacity = v / (float(P.MIN_GAP_LOW.mean()) + 0.5 * P.MIN_GAP_WIDTH + P.IDM_T * v + L.VEHICLE_LENGTH)
        assert 0.7 * capacity < flow < 1.05 * capacity, (l, flow, capacity)
    # with pedestrians, traffic stops for them: less, but still dense
    _, crossed_p, _ = counterfactual_rollouts[True]
    for l in (0, 1):
        assert 0.5 * capacity < crossed_p[..., lane == l].sum() / seconds < crossed[..., lane == l].sum() / seconds
