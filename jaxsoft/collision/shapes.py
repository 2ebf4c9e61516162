"""Collision shapes as small pytrees of arrays (every field broadcasts over leading dims).

- :class:`Capsules`: a segment ``a -> b`` swept by a ball of ``radius`` (a sphere is a
  capsule with ``a == b``). Arm links, inflated soft links and fitted link volumes are
  capsules: their distance has a closed form and is cheap enough to batch over designs,
  poses and link pairs.
- :class:`Boxes`: an oriented box, its pose ``T_w_b`` (centre and axes) and half sizes.
  A table top, a shelf, a wall, the object carried.
- :class:`HalfSpaces`: the solid side ``n . x <= offset`` of a plane (unit normal ``n``
  pointing out of the solid): the floor.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Capsules(NamedTuple):
    """a, b: (..., 3) the segment's ends [m]; radius: (...) [m]."""

    a: object
    b: object
    radius: object

    def transformed(self, T):
        """The capsules moved by rigid transforms T (..., 4, 4) (broadcast against them)."""
        R, p = T[..., :3, :3], T[..., :3, 3]
        return Capsules(jnp.einsum("...ij,...j->...i", R, self.a) + p,
                        jnp.einsum("...ij,...j->...i", R, self.b) + p, self.radius)


class Boxes(NamedTuple):
    """T_w_b: (..., 4, 4) pose of the box (its centre and axes); half: (..., 3) half sizes [m]."""

    T_w_b: object
    half: object


class HalfSpaces(NamedTuple):
    """normal: (..., 3) unit normal pointing out of the solid; offset: (...) [m]. The solid
    is ``normal . x <= offset``."""

    normal: object
    offset: object
