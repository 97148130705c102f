"""Pictures: a state to PNG, a rollout to GIF."""

import jax
import numpy as np
from PIL import Image

import jaxnav
from jaxnav.sim import render


def test_render_state_and_rollout(tmp_path):
    env = jaxnav.make("four_way")
    _, st = env.reset(jax.random.key(0))
    img = render.render_state(st, str(tmp_path / "s.png"), labels=[f"{i}" for i in range(8)], title="t")
    assert img.ndim == 3 and img.shape[2] == 3 and img.std() > 10      # not a blank image
    assert Image.open(tmp_path / "s.png").size[0] > 100

    def body(s, k):
        _, s2, *_ = env.step(k, s, 2, env.default_params)
        return s2, s2
    _, states = jax.lax.scan(body, st, jax.random.split(jax.random.key(1), 12))
    n = render.render_rollout(states, str(tmp_path / "r.gif"), every=3)
    assert n == 4
    gif = Image.open(tmp_path / "r.gif")
    assert gif.n_frames == 4
    # the T-junction draws without the north branch
    env_t = jaxnav.make("t_junction")
    _, st_t = env_t.reset(jax.random.key(0))
    img_t = render.render_state(st_t, None, layout="t_junction")
    assert not np.array_equal(img_t, img)
