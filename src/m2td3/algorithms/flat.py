"""Parameters as one flat float32 vector per network.

A jitted call pays a few microseconds for every array it takes and returns; a learner state of
flat vectors has ~20 arrays instead of ~60, which cut the per-step dispatch cost by about 3×
and lets Adam run as one fused kernel per network.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp


class Flattener:
    """Maps a pytree of arrays with fixed shapes to a flat vector and back (traceable)."""

    def __init__(self, template: Any):
        leaves, self.treedef = jax.tree.flatten(template)
        self.shapes = [tuple(leaf.shape) for leaf in leaves]
        self.sizes = [math.prod(shape) for shape in self.shapes]
        self.size = sum(self.sizes)

    def ravel(self, tree: Any) -> jax.Array:
        return jnp.concatenate([jnp.ravel(leaf) for leaf in jax.tree.leaves(tree)])

    def unravel(self, flat: jax.Array) -> Any:
        leaves, offset = [], 0
        for shape, size in zip(self.shapes, self.sizes):
            leaves.append(flat[offset : offset + size].reshape(shape))
            offset += size
        return jax.tree.unflatten(self.treedef, leaves)
