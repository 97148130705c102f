"""A SHA-256 fingerprint of the simulator's outputs, to show a change leaves the dynamics as
they were: 16 four-way environments x 300 steps of random actions from fixed keys (observations,
rewards, end flags, final observations, labels, collisions, goals and the final state).

    python bench/sim_fingerprint.py                    # this tree
    PYTHONPATH=/path/to/other/checkout python bench/sim_fingerprint.py    # another version

Equal digests: bitwise the same simulation.
"""

import hashlib

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav


def fingerprint(batch: int = 16, steps: int = 300) -> str:
    env = jaxnav.make("four_way")
    p = env.default_params
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), batch), p)

    def body(st, k):
        a = jax.random.randint(k, (batch,), 0, 3).astype(jnp.int32)
        o, st, r, te, tr, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k, batch), st, a, p)
        return st, (o, r, te, tr, info["final_observation"], info["trait"], info["collision"], info["goal"])

    state, out = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(1), steps)))(state)
    h = hashlib.sha256()
    for x in jax.tree.leaves((out, state)):
        h.update(np.asarray(x).tobytes())
    return h.hexdigest()


if __name__ == "__main__":
    print(fingerprint())
